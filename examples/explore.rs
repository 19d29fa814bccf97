use ivnn::control::simulation::SimulationSpec;
use ivnn::nn::{InputTransform, Network};
use ivnn::train::*;
use std::time::Instant;
fn main() {
    ivnn::init_numerics();
    let args: Vec<String> = std::env::args().collect();
    let seed: u64 = args.get(1).map(|s| s.parse().unwrap()).unwrap_or(1);
    let iters: usize = args.get(2).map(|s| s.parse().unwrap()).unwrap_or(300);
    let sig = SimulationSpec::default().run(None).unwrap();
    println!("N = {}", sig.r.len());
    let mut net = Network::new(1e-3, 2, &InputTransform::Derivative, &[10, 10]).unwrap();
    net.randomize(seed);
    let obj = Objective::new(&net, &sig.u, &sig.y, Criterion::Ls, 1).unwrap();
    let t = Instant::now();
    let opts = LmOptions {
        max_iterations: iters,
        ..Default::default()
    };
    let rep = levenberg_marquardt(&obj, net.params.clone(), &opts, |p| {
        if p.iteration % 50 == 0 {
            println!(
                "it {} cost {:.3e} lambda {:.2e}",
                p.iteration, p.cost, p.lambda
            );
        }
        std::ops::ControlFlow::Continue(())
    });
    let el = t.elapsed().as_secs_f64();
    let n = (sig.r.len() - 2) as f64;
    println!(
        "iters {} term {:?} cost {:.3e} rms {:.3e} time {:.2}s per-iter {:.2}ms",
        rep.iterations,
        rep.termination,
        rep.cost_final,
        (rep.cost_final / n).sqrt(),
        el,
        el * 1e3 / rep.iterations as f64
    );
}
