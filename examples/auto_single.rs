//! `criterion: "auto"` against LS from the same random init on one simulated experiment
//! (docs/estimators.md): tracking error and test residual on the noiseless loop, CPU
//! seconds of this process. `cargo run --release --example auto_single -- [sigma] [seeds]`.

use std::ops::ControlFlow;

use ivnn::control::simulation::SimulationSpec;
use ivnn::nn::{InputTransform, Network};
use ivnn::pipeline::TrainingData;
use ivnn::pipeline::guided::{physics_start, train_joint};
use ivnn::pipeline::plain::train;
use ivnn::train::metrics::{norm, residuals, tracking};
use ivnn::train::{CriterionKind, LmOptions};

/// User + system CPU seconds of this process, from /proc/self/stat (0 elsewhere).
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = stat.rsplit(')').next().unwrap_or("");
    let f: Vec<&str> = after.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (ticks(11) + ticks(12)) / 100.0
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let sigma: f64 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(0.005);
    let seeds: u64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(3);
    let mut clean_spec = SimulationSpec::default();
    clean_spec.disturbance.sigma = 0.0;
    let clean = clean_spec.run(None).expect("noiseless run");
    let cl = clean_spec.closed_loop().expect("loop");
    let mut net =
        Network::new(clean_spec.ts, 2, &InputTransform::Derivative, &[10, 10]).expect("network");
    net.randomize(1);
    let opts = LmOptions::default();
    println!(
        "sigma {sigma}, LS {} iterations, auto <= 400",
        opts.max_iterations
    );
    for seed in 1..=seeds {
        let mut spec = SimulationSpec::default();
        spec.disturbance.sigma = sigma;
        spec.seed = seed;
        let sig = spec.run(None).expect("noisy run");
        let data = TrainingData {
            u: &sig.u,
            y: &sig.y,
            r: Some(&sig.r),
            instrument_y: None,
            experiments: &[],
        };
        let judge = |m: &Network| {
            let t = tracking(&cl, m, &clean.r).map_or(f64::NAN, |t| t.with_feedforward);
            (t, norm(&residuals(m, &clean.u, &clean.y)))
        };
        let c0 = cpu_seconds();
        let (ls, rep) = train(&net, None, CriterionKind::Ls, None, &data, &opts, |_, _| {
            ControlFlow::Continue(())
        })
        .expect("LS");
        let c1 = cpu_seconds();
        let (start, _) = physics_start(&net, None, &data).expect("physics start");
        let (auto, arep) = train_joint(
            &start,
            None,
            CriterionKind::Auto,
            None,
            &data,
            &opts,
            |_, _| ControlFlow::Continue(()),
        )
        .expect("auto");
        let c2 = cpu_seconds();
        let (lt, lr) = judge(&ls);
        let (at, ar) = judge(&auto);
        println!(
            "seed {seed}: LS tracking {lt:.3e} m test {lr:.3e} N ({} it, {:.1} CPU s) | auto tracking {at:.3e} m test {ar:.3e} N ({} it, {:.1} CPU s) theta {:?}",
            rep.iterations,
            c1 - c0,
            arep.iterations,
            c2 - c1,
            auto.physics
                .as_ref()
                .map(|p| p.weights.clone())
                .unwrap_or_default()
        );
    }
}
