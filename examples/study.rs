use ivnn::control::simulation::SimulationSpec;
use ivnn::nn::{InputTransform, Network};
use ivnn::train::metrics::*;
use ivnn::train::*;
use std::time::Instant;
fn fit(net: &Network, u: &[f64], y: &[f64], crit: Criterion, iters: usize) -> LmReport {
    let obj = Objective::new(net, u, y, crit, 1).unwrap();
    let opts = LmOptions {
        max_iterations: iters,
        ..Default::default()
    };
    levenberg_marquardt(&obj, net.params.clone(), &opts, |_| {
        std::ops::ControlFlow::Continue(())
    })
}
fn main() {
    ivnn::init_numerics();
    let args: Vec<String> = std::env::args().collect();
    let sigma: f64 = args.get(1).map(|s| s.parse().unwrap()).unwrap_or(0.005);
    let iters: usize = args.get(2).map(|s| s.parse().unwrap()).unwrap_or(100);
    let phi0_iters: usize = args.get(3).map(|s| s.parse().unwrap()).unwrap_or(1500);
    let base = SimulationSpec::default();
    let s0 = base.run(None).unwrap();
    let cl = base.closed_loop().unwrap();
    let mut net = Network::new(1e-3, 2, &InputTransform::Derivative, &[10, 10]).unwrap();
    net.randomize(1);
    let t = Instant::now();
    let rep = fit(&net, &s0.u, &s0.y, Criterion::Ls, phi0_iters);
    net.params = rep.params.clone();
    let phi0 = net.clone();
    let tr0 = tracking(&cl, &phi0, &s0.r).unwrap();
    println!(
        "phi0: {} it {:?} rms {:.3e} in {:.1}s; track {:.3e} (none {:.3e}) w031 {:.5}",
        rep.iterations,
        rep.termination,
        train_residual_rms(&net, &s0.u, &s0.y),
        t.elapsed().as_secs_f64(),
        tr0.with_feedforward,
        tr0.without_feedforward,
        phi0.params[phi0.w0_index(2, 0)]
    );
    for real in 0..5u64 {
        let mut spec = base.clone();
        spec.disturbance.sigma = sigma;
        spec.seed = 1000 + real;
        let s = spec.run(None).unwrap();
        for (name, crit) in [
            ("LS", Criterion::Ls),
            (
                "IV-lags",
                Criterion::Iv(Instruments {
                    source: InstrumentSource::Lags {
                        signal: s.r.clone(),
                        count: 161,
                    },
                    constant: false,
                }),
            ),
            (
                "IV-lags+c",
                Criterion::Iv(Instruments {
                    source: InstrumentSource::Lags {
                        signal: s.r.clone(),
                        count: 161,
                    },
                    constant: true,
                }),
            ),
            (
                "IV-jac",
                Criterion::Iv(Instruments {
                    source: InstrumentSource::Jacobian {
                        reference: s.r.clone(),
                        params: phi0.params.clone(),
                    },
                    constant: false,
                }),
            ),
        ] {
            let t = Instant::now();
            let rep = fit(&phi0, &s.u, &s.y, crit, iters);
            let mut m = phi0.clone();
            m.params = rep.params.clone();
            let test = norm(&residuals(&m, &s0.u, &s0.y));
            let tr = tracking(&cl, &m, &s0.r)
                .map(|t| t.with_feedforward)
                .unwrap_or(f64::NAN);
            println!(
                "r{real} {name:10} it {:4} ev {:4} {:?} test {:.4e} track {:.4e} dist {:.3e} w031 {:.5} ({:.2}s)",
                rep.iterations,
                rep.evaluations,
                rep.termination,
                test,
                tr,
                parameter_distance(&m.params, &phi0.params),
                m.params[m.w0_index(2, 0)],
                t.elapsed().as_secs_f64()
            );
        }
    }
}
