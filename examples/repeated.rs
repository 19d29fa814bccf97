//! The practical question on P repetitions (docs/estimators.md, sections 3 and 5): LS from
//! random init on the raw experiments, LS on their average, cross-experiment IV, physics
//! LS / IV (closed form, no network) and `auto`, judged on the noiseless loop (tracking
//! `||r - y||` with F(r) applied, test residual `||u0 - F(y0)||`), CPU seconds of this
//! process.
//! `cargo run --release --example repeated -- SIGMA P1,P2,.. REALIZATIONS ITERATIONS`.

use std::ops::ControlFlow;

use ivnn::control::simulation::SimulationSpec;
use ivnn::domain::simulations::repetition_seed;
use ivnn::nn::{InputTransform, Network};
use ivnn::pipeline::TrainingData;
use ivnn::pipeline::data::Averaged;
use ivnn::pipeline::guided::auto_repeated;
use ivnn::pipeline::guided::{physics_start, train_joint};
use ivnn::pipeline::plain::train;
use ivnn::pipeline::plain::train_cross;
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

fn go<T, S>(_: &T, _: &S) -> ControlFlow<()> {
    ControlFlow::Continue(())
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let sigma: f64 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(0.005);
    let ps: Vec<usize> = args
        .get(2)
        .map_or("1,2,8", |s| s.as_str())
        .split(',')
        .filter_map(|s| s.parse().ok())
        .collect();
    let reals: u64 = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(1);
    let iters: usize = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(300);
    let clean_spec = SimulationSpec::default();
    let clean = clean_spec.run(None).expect("noiseless run");
    let cl = clean_spec.closed_loop().expect("loop");
    let mut net =
        Network::new(clean_spec.ts, 2, &InputTransform::Derivative, &[10, 10]).expect("network");
    net.randomize(1);
    let opts = LmOptions {
        max_iterations: iters,
        ..LmOptions::default()
    };
    let judge = |m: &Network| {
        let t = tracking(&cl, m, &clean.r).map_or(f64::NAN, |t| t.with_feedforward);
        (t, norm(&residuals(m, &clean.u, &clean.y)))
    };
    println!(
        "sigma {sigma}, LM budget {iters}; estimator P realization tracking[m] test[N] cpu[s]"
    );
    for &p in &ps {
        for real in 0..reals {
            let mut spec = SimulationSpec::default();
            spec.disturbance.sigma = sigma;
            let runs: Vec<_> = (0..p)
                .map(|i| {
                    spec.seed = repetition_seed(1 + 1000 * real, i);
                    spec.run(None).expect("run")
                })
                .collect();
            let cat = |f: fn(&ivnn::control::LoopSignals) -> &Vec<f64>| -> Vec<f64> {
                runs.iter().flat_map(|r| f(r).iter().copied()).collect()
            };
            let (u, y, r) = (cat(|s| &s.u), cat(|s| &s.y), cat(|s| &s.r));
            let lengths = vec![runs[0].u.len(); p];
            let raw = TrainingData {
                u: &u,
                y: &y,
                r: Some(&r),
                instrument_y: None,
                experiments: &lengths,
            };
            let averaged = Averaged::of(&raw).ok();
            let avg = averaged.as_ref().map_or(raw, |a| a.data());
            let out = |name: &str, m: &Network, c: f64| {
                let (t, e) = judge(m);
                println!("{name} {p} {real} {t:.3e} {e:.3e} {c:.1}");
            };
            let c = cpu_seconds();
            let (ls, _) = train(&net, None, CriterionKind::Ls, None, &raw, &opts, go).expect("LS");
            out("ls", &ls, cpu_seconds() - c);
            if p >= 2 {
                let c = cpu_seconds();
                let (la, _) =
                    train(&net, None, CriterionKind::Ls, None, &avg, &opts, go).expect("avg");
                out("ls_avg", &la, cpu_seconds() - c);
                let c = cpu_seconds();
                let (xi, _, _) = train_cross(&net, &raw, &opts, |_, _| ControlFlow::Continue(()))
                    .expect("cross IV");
                out("cross_iv", &xi, cpu_seconds() - c);
            }
            for (name, rr) in [("phys_ls", None), ("phys_iv", avg.r)] {
                let c = cpu_seconds();
                let d = TrainingData { r: rr, ..avg };
                let (mut ph, _) = physics_start(&net, None, &d).expect("physics");
                let last = *ph.layers.last().expect("output layer");
                ph.params[last.offset..last.offset + last.n_params()].fill(0.0);
                out(name, &ph, cpu_seconds() - c);
            }
            let c = cpu_seconds();
            let (start, _) = physics_start(&net, None, &avg).expect("physics start");
            let given = averaged
                .as_ref()
                .map(|a| auto_repeated(&start, &raw, a).expect("mu").0);
            let (auto, _) = train_joint(
                &start,
                None,
                CriterionKind::Auto,
                given,
                &avg,
                &opts,
                |_, _| ControlFlow::Continue(()),
            )
            .expect("auto");
            out("auto", &auto, cpu_seconds() - c);
        }
    }
}
