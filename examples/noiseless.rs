//! The noiseless fit of issue 10 item 5 through the service's own pipeline: the default
//! noiseless simulation, a job with `init: {kind: "physics"}` and criterion `ls` (the
//! ridge continuation, docs/estimators.md section 4) or `init: {kind: "random"}` with
//! restarts; prints tracking error, test residual (on the same noiseless data, the default
//! test set), iterations and CPU seconds of this process (one thread).
//!
//! `cargo run --release --example noiseless -- [init=physics|random] [seed=0] [restarts=1]
//! [iters=N]` (iters: physics default 6000 = the service's default budget for such a job,
//! random default 1000 = `LmOptions::default`).

use std::ops::ControlFlow;

use ivnn::control::simulation::SimulationSpec;
use ivnn::nn::{InputTransform, Network};
use ivnn::pipeline::TrainingData;
use ivnn::pipeline::guided::{CONTINUATION_ITERATIONS, physics_start, train_joint};
use ivnn::pipeline::plain::{best_restart, train};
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

/// The value of `name=value` among the arguments.
fn arg(name: &str) -> Option<String> {
    std::env::args().find_map(|a| a.strip_prefix(&format!("{name}=")).map(str::to_string))
}

fn main() {
    let init = arg("init").unwrap_or_else(|| "physics".into());
    let seed: u64 = arg("seed").and_then(|v| v.parse().ok()).unwrap_or(0);
    let restarts: usize = arg("restarts").and_then(|v| v.parse().ok()).unwrap_or(1);
    let physics = init == "physics";
    let default_iters = if physics {
        CONTINUATION_ITERATIONS
    } else {
        LmOptions::default().max_iterations
    };
    let iters = arg("iters")
        .and_then(|v| v.parse().ok())
        .unwrap_or(default_iters);
    let opts = LmOptions {
        max_iterations: iters,
        ..LmOptions::default()
    };
    let spec = SimulationSpec::default();
    assert_eq!(
        spec.disturbance.sigma, 0.0,
        "the default simulation is noiseless"
    );
    let sig = spec.run(None).expect("noiseless run");
    let cl = spec.closed_loop().expect("loop");
    let data = TrainingData {
        u: &sig.u,
        y: &sig.y,
        r: Some(&sig.r),
        instrument_y: None,
        experiments: &[],
    };
    let mut net = Network::new(spec.ts, 2, &InputTransform::Derivative, &[10, 10]).expect("net");
    let c0 = cpu_seconds();
    let go = |_: &_, _: &_| ControlFlow::Continue(());
    let (trained, rep) = if physics {
        net.randomize(seed);
        let (start, _) = physics_start(&net, None, &data).expect("physics start");
        train_joint(&start, None, CriterionKind::Ls, None, &data, &opts, go).expect("train")
    } else {
        let ls = CriterionKind::Ls;
        let best = best_restart(&net, seed, restarts, ls, None, &data, &opts).expect("restarts");
        let resume = best.map(|(n, st)| {
            net = n;
            st
        });
        if resume.is_none() {
            net.randomize(seed);
        }
        train(&net, resume, ls, None, &data, &opts, go).expect("train")
    };
    let cpu = cpu_seconds() - c0;
    let t = tracking(&cl, &trained, &sig.r).map_or(f64::NAN, |t| t.with_feedforward);
    let test = norm(&residuals(&trained, &sig.u, &sig.y));
    println!(
        "init {init} seed {seed} restarts {restarts}: tracking_error_norm {t:.3e} m, \
         test_residual_norm {test:.3e} N, {} iterations ({:?}), {cpu:.1} CPU s",
        rep.iterations, rep.termination
    );
    println!(
        "targets (tracking <= 1e-4 m, test <= 2e-5 N, <= 60 CPU s): {}",
        if t <= 1e-4 && test <= 2e-5 && cpu <= 60.0 {
            "met"
        } else {
            "not met"
        }
    );
}
