//! The paper's findings as tests, at fixed seeds (Kon, Heertjes, Oomen, section 5):
//! a noiseless fit reaches a near-perfect inverse, and from that fit (phi0), at
//! sigma = 0.005, IV's mean test residual and tracking error are below LS's.
//!
//! Margins measured with these seeds (`cargo test --test api paper:: -- --nocapture` prints them): test residual LS ~5.6e-2
//! vs IV ~4.7e-3 (reference lags) and ~7.8e-3 (Jacobian instruments); tracking error LS
//! ~4.7e-2 m vs IV ~1.58e-2 m. The assertions only require IV < LS.

use std::ops::ControlFlow;
use std::sync::OnceLock;

use ivnn::control::LoopSignals;
use ivnn::control::simulation::SimulationSpec;
use ivnn::nn::{InputTransform, Network};
use ivnn::train::metrics::{norm, parameter_distance, residuals, tracking, train_residual_rms};
use ivnn::train::{Criterion, InstrumentSource, Instruments, LmOptions, LmState, Objective, lm};

struct Phi0 {
    net: Network,
    noiseless: LoopSignals,
}

fn fit(start: &Network, sig: &LoopSignals, criterion: Criterion, iterations: usize) -> Network {
    let obj = Objective::new(start, &sig.u, &sig.y, criterion, 1).unwrap();
    let opts = LmOptions {
        max_iterations: iterations,
        ..LmOptions::default()
    }
    .check()
    .unwrap();
    let fresh = LmState::fresh(&obj, start.params.clone());
    let rep = lm::run(&obj, fresh, &opts, |_, _| ControlFlow::Continue(()));
    let mut out = start.clone();
    out.params = rep.params;
    out
}

/// The noiseless fit from Glorot init (seed 1), stopped when rms <= 1e-5 N.
fn phi0() -> &'static Phi0 {
    static CELL: OnceLock<Phi0> = OnceLock::new();
    CELL.get_or_init(|| {
        ivnn::init_numerics();
        let noiseless = SimulationSpec::default().run(None).unwrap();
        let mut net = Network::new(1e-3, 2, &InputTransform::Derivative, &[10, 10]).unwrap();
        net.randomize(1);
        let obj = Objective::new(&net, &noiseless.u, &noiseless.y, Criterion::Ls, 1).unwrap();
        let m = (noiseless.u.len() - 2) as f64;
        let opts = LmOptions {
            max_iterations: 5000,
            ..LmOptions::default()
        }
        .check()
        .unwrap();
        // Train well past the threshold so phi0 is a converged noiseless fit.
        let fresh = LmState::fresh(&obj, net.params.clone());
        let rep = lm::run(&obj, fresh, &opts, |p, _| {
            if (p.cost / m).sqrt() <= 2e-6 {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        });
        net.params = rep.params;
        Phi0 { net, noiseless }
    })
}

#[test]
fn noiseless_fit_from_random_init_is_a_near_perfect_inverse() {
    let p = phi0();
    let rms = train_residual_rms(&p.net, &p.noiseless.u, &p.noiseless.y);
    assert!(rms <= 1e-5, "train_residual_rms = {rms:e} N");
    // The learned feedforward cuts the feedback-only tracking error by well over 10x.
    let cl = SimulationSpec::default().closed_loop().unwrap();
    let t = tracking(&cl, &p.net, &p.noiseless.r).unwrap();
    assert!(t.with_feedforward < t.without_feedforward / 10.0, "{t:?}");
}

struct Outcome {
    test_residual: f64,
    tracking: f64,
    w0_31_offset: f64,
    distance: f64,
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

#[test]
fn iv_beats_ls_at_sigma_0_005() {
    let p = phi0();
    let base = SimulationSpec::default();
    let cl = base.closed_loop().unwrap();
    let w = p.net.w0_index(2, 0);
    let mut outcomes: Vec<[Outcome; 3]> = Vec::new();
    for realization in 0..5u64 {
        let mut spec = base.clone();
        spec.disturbance.sigma = 0.005;
        spec.seed = 1000 + realization;
        let sig = spec.run(None).unwrap();
        let criteria = [
            Criterion::Ls,
            Criterion::Iv(Instruments {
                source: InstrumentSource::Lags {
                    signal: sig.r.clone(),
                    count: p.net.n_params(),
                },
                constant: false,
            }),
            Criterion::Iv(Instruments {
                source: InstrumentSource::Jacobian {
                    reference: sig.r.clone(),
                    params: p.net.params.clone(),
                },
                constant: false,
            }),
        ];
        outcomes.push(criteria.map(|c| {
            let m = fit(&p.net, &sig, c, 60);
            Outcome {
                test_residual: norm(&residuals(&m, &p.noiseless.u, &p.noiseless.y)),
                tracking: tracking(&cl, &m, &p.noiseless.r).unwrap().with_feedforward,
                w0_31_offset: (m.params[w] - p.net.params[w]).abs(),
                distance: parameter_distance(&m.params, &p.net.params),
            }
        }));
    }
    let stat = |c: usize, f: fn(&Outcome) -> f64| {
        mean(&outcomes.iter().map(|o| f(&o[c])).collect::<Vec<_>>())
    };
    let names = ["LS", "IV reference_lags", "IV reference_jacobian"];
    for (c, name) in names.iter().enumerate() {
        eprintln!(
            "{name}: test_residual {:.4e}, tracking {:.4e} m, |dW0(3,1)| {:.3e}, |phi - phi0| {:.3e}",
            stat(c, |o| o.test_residual),
            stat(c, |o| o.tracking),
            stat(c, |o| o.w0_31_offset),
            stat(c, |o| o.distance)
        );
    }
    for iv in [1, 2] {
        assert!(
            stat(iv, |o| o.test_residual) < stat(0, |o| o.test_residual),
            "{} test residual",
            names[iv]
        );
        assert!(
            stat(iv, |o| o.tracking) < stat(0, |o| o.tracking),
            "{} tracking",
            names[iv]
        );
    }
    // The paper's Fig. 5: W0(3,1) stays at phi0 under IV, drifts under LS.
    assert!(stat(1, |o| o.w0_31_offset) < stat(0, |o| o.w0_31_offset));
}

#[test]
fn true_inverse_as_feedforward_tracks_exactly() {
    // f = P^{-1}(r) makes e = 0 in the noiseless loop: checks the loop and plant together.
    let spec = SimulationSpec::default();
    let cl = spec.closed_loop().unwrap();
    let r = spec.reference().unwrap();
    let f = cl.plant.inverse_sequence(&r);
    let sig = cl.simulate(&r, Some(&f), 0.0, 0).unwrap();
    let e = norm(&r.iter().zip(&sig.y).map(|(a, b)| a - b).collect::<Vec<_>>());
    assert!(e < 1e-9, "|r - y| = {e:e}");
    assert!(sig.u.iter().all(|u| u.abs() < 1e-3));
}

#[test]
fn inverse_form_returns_the_plant_input_over_the_default_reference() {
    let mut spec = SimulationSpec::default();
    spec.disturbance.sigma = 0.01;
    spec.seed = 3;
    let sig = spec.run(None).unwrap();
    let plant = spec.closed_loop().unwrap().plant;
    let back = plant.inverse_sequence(&sig.y);
    let input: Vec<f64> = sig.u.iter().zip(&sig.d).map(|(u, d)| u + d).collect();
    let err = norm(
        &back
            .iter()
            .zip(&input)
            .map(|(a, b)| a - b)
            .collect::<Vec<_>>(),
    );
    assert!(
        err <= 1e-9 * norm(&input),
        "relative {:e}",
        err / norm(&input)
    );
}
