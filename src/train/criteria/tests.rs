//! Tests of the LS and IV criteria: passes against dense references, derivatives against
//! differences, and the criteria's invariants.

use super::*;
use crate::nn::InputTransform;
use crate::nn::network::fill_window;

fn setup() -> (Network, Vec<f64>, Vec<f64>, Vec<f64>) {
    let mut net = Network::new(1e-3, 2, &InputTransform::Derivative, &[6, 5]).unwrap();
    net.randomize(5);
    let n = 2500;
    let r: Vec<f64> = (0..n).map(|k| 0.1 * (k as f64 * 0.004).sin()).collect();
    let y: Vec<f64> = r
        .iter()
        .enumerate()
        .map(|(k, v)| v + 1e-5 * (k as f64 * 0.7).cos())
        .collect();
    let u: Vec<f64> = (0..n).map(|k| (k as f64 * 0.01).sin()).collect();
    (net, u, y, r)
}

/// Dense residual and Jacobian by brute force, for checking the chunked sums.
fn dense(obj: &Objective, params: &[f64]) -> (Vec<f64>, Vec<Vec<f64>>) {
    let net = obj.net;
    let mut ws = net.workspace();
    let mut window = vec![0.0; net.lags + 1];
    let mut e = Vec::new();
    let mut jf = Vec::new();
    for k in obj.samples() {
        fill_window(obj.y, k, &mut window);
        let f = net.forward_with(params, &window, &mut ws);
        let mut g = vec![0.0; net.n_params()];
        net.backprop(params, &mut ws, &mut g);
        e.push(obj.u[k] - f);
        jf.push(g);
    }
    match &obj.criterion {
        Criterion::Ls => (
            e,
            jf.iter().map(|g| g.iter().map(|v| -v).collect()).collect(),
        ),
        Criterion::Iv(ins) => {
            let l = ins.len();
            let mut zws = net.workspace();
            let mut res = vec![0.0; l];
            let mut jac = vec![vec![0.0; net.n_params()]; l];
            let mut z = vec![0.0; l];
            for (s, k) in obj.samples().enumerate() {
                ins.fill(net, k..k + 1, obj.origin(k), &mut z, &mut zws);
                for i in 0..l {
                    res[i] += z[i] * e[s];
                    for (jj, g) in jac[i].iter_mut().zip(&jf[s]) {
                        *jj -= z[i] * g;
                    }
                }
            }
            (res, jac)
        }
    }
}

fn check_against_dense(obj: &Objective, params: &[f64]) {
    let lin = obj.linearize(params);
    let (res, jac) = dense(obj, params);
    let cost: f64 = res.iter().map(|v| v * v).sum();
    assert!((lin.cost - cost).abs() <= 1e-10 * cost.max(1e-300));
    assert!((obj.cost(params) - cost).abs() <= 1e-10 * cost);
    let p = obj.n_params();
    let gmax = lin.gradient.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    for j in 0..p {
        let g: f64 = jac.iter().zip(&res).map(|(row, r)| row[j] * r).sum();
        assert!((lin.gradient[j] - g).abs() <= 1e-9 * gmax, "g[{j}]");
    }
    let nmax = (0..p).map(|j| lin.normal[(j, j)]).fold(0.0f64, f64::max);
    for i in 0..p {
        for j in 0..p {
            let v: f64 = jac.iter().map(|row| row[i] * row[j]).sum();
            assert!((lin.normal[(i, j)] - v).abs() <= 1e-9 * nmax, "G[{i},{j}]");
        }
    }
}

#[test]
fn ls_chunked_sums_equal_dense_products() {
    let (net, u, y, _) = setup();
    for threads in [1, 2] {
        let obj = Objective::new(&net, &u, &y, Criterion::Ls, threads).unwrap();
        assert_eq!(obj.residual_len(), 2498);
        check_against_dense(&obj, &net.params);
    }
}

#[test]
fn iv_chunked_sums_equal_dense_products() {
    let (net, u, y, r) = setup();
    for (source, constant) in [
        (
            InstrumentSource::Lags {
                signal: r.clone(),
                count: 30,
            },
            true,
        ),
        (
            InstrumentSource::Lags {
                signal: r.clone(),
                count: 2 * FFT_MIN_LAGS + 3,
            },
            true,
        ),
        (
            InstrumentSource::Jacobian {
                reference: r.clone(),
                params: net.params.clone(),
            },
            false,
        ),
    ] {
        let ins = Instruments { source, constant };
        let obj = Objective::new(&net, &u, &y, Criterion::Iv(ins), 2).unwrap();
        check_against_dense(&obj, &net.params);
    }
}

/// `Z^T J` and `Z^T e` of the paper's instruments (L = N_phi lags of r) by FFT and by the
/// dense product, on the default closed loop and on its reference repeated to `n`
/// samples: relative Frobenius distance.
fn fft_against_dense(n: usize, constant: bool) -> (f64, f64) {
    use crate::control::simulation::{ReferenceSpec, SampledReference, SimulationSpec};
    let mut spec = SimulationSpec::default();
    let base = spec.reference().unwrap();
    if n > base.len() {
        let samples = base.iter().copied().cycle().take(n).collect();
        spec.reference = ReferenceSpec::Samples(SampledReference { samples });
    }
    let sig = spec.run(None).unwrap();
    let mut net = Network::new(1e-3, 2, &InputTransform::Derivative, &[10, 10]).unwrap();
    net.randomize(3);
    let ins = Instruments {
        source: InstrumentSource::Lags {
            signal: sig.r.clone(),
            count: net.n_params(),
        },
        constant,
    };
    let make = || Objective::new(&net, &sig.u, &sig.y, Criterion::Iv(ins.clone()), 2);
    let fft = make().unwrap();
    assert!(fft.correlation.is_some());
    let dense = make().unwrap().dense_instruments();
    let (a, b) = (fft.pass(&net.params, true), dense.pass(&net.params, true));
    let dist = |x: &[f64], y: &[f64]| {
        let d: f64 = x.iter().zip(y).map(|(p, q)| (p - q) * (p - q)).sum();
        (d / y.iter().map(|q| q * q).sum::<f64>()).sqrt()
    };
    (
        (&a.mat - &b.mat).norm_l2() / b.mat.norm_l2(),
        dist(&a.vec, &b.vec),
    )
}

#[test]
fn fft_lag_products_equal_the_dense_ones_on_the_default_loop() {
    for constant in [false, true] {
        let (mat, vec) = fft_against_dense(0, constant);
        assert!(mat < 1e-12 && vec < 1e-12, "{mat:e} {vec:e}");
    }
}

#[test]
fn lm_takes_the_same_path_with_fft_lag_products() {
    use crate::control::simulation::SimulationSpec;
    use crate::train::lm::{self, LmOptions, LmState};
    let mut spec = SimulationSpec::default();
    let clean = spec.run(None).unwrap();
    spec.disturbance.sigma = 0.005;
    let sig = spec.run(None).unwrap();
    let mut net = Network::new(1e-3, 2, &InputTransform::Derivative, &[10, 10]).unwrap();
    net.randomize(1);
    // As in the paper's study: IV starts from an LS fit of noiseless data.
    let ls = Objective::new(&net, &clean.u, &clean.y, Criterion::Ls, 1).unwrap();
    let start = LmOptions {
        max_iterations: 60,
        ..LmOptions::default()
    };
    let fresh = LmState::fresh(&ls, net.params.clone());
    net.params = lm::run(&ls, fresh, &start.check().unwrap(), |_, _| {
        std::ops::ControlFlow::Continue(())
    })
    .params;
    let ins = Instruments {
        source: InstrumentSource::Lags {
            signal: sig.r.clone(),
            count: net.n_params(),
        },
        constant: false,
    };
    let opts = LmOptions {
        max_iterations: 30,
        ftol: 0.0,
        xtol: 0.0,
        gtol: 0.0,
        ..LmOptions::default()
    }
    .check()
    .unwrap();
    let path = |obj: Objective| {
        let mut costs = Vec::new();
        lm::run(
            &obj,
            LmState::fresh(&obj, net.params.clone()),
            &opts,
            |p, _| {
                costs.push(p.cost);
                std::ops::ControlFlow::Continue(())
            },
        );
        costs
    };
    let make = |t| Objective::new(&net, &sig.u, &sig.y, Criterion::Iv(ins.clone()), t);
    let fft = path(make(1).unwrap());
    let dense = path(make(1).unwrap().dense_instruments());
    let gap = |a: &[f64], b: &[f64]| {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs() / y.abs())
            .fold(0.0, f64::max)
    };
    // The IV criterion is a small difference of large sums and its Gauss-Newton matrix
    // has the condition of J^T J squared, so rounding alone moves the path: the dense
    // product summed by one thread or two differs by 8.8e-11 after the first step and
    // 3.3e-6 after 30 (measured). The FFT's rounding (1e-12 of Z^T J's entries, not
    // 1e-16) moves the first step's criterion by 2.1e-9 from this start, and by 6.2e-10
    // from the start that LS's plain J^T J product gave (the start moves at rounding
    // level with the structured product, src/nn/gram.rs). The FFT path must agree that
    // closely in the first step and stay within the rounding spread after 30.
    let first = gap(&fft[..2], &dense[..2]);
    assert!(first <= 5e-9, "{first:e}");
    assert!(gap(&fft, &dense) <= 1e-5, "{:e}", gap(&fft, &dense));
}

#[test]
fn fft_lag_products_equal_the_dense_ones_on_1e5_samples() {
    let (mat, vec) = fft_against_dense(100_000, false);
    assert!(mat < 1e-12 && vec < 1e-12, "{mat:e} {vec:e}");
}

/// `d cost / d phi = 2 J^T res`: the linearization's gradient at `params` against central
/// differences of `obj`'s cost in the coordinates `js` and the last one, to 1e-5 relative
/// (or 1e-6 of the cost). The step is large enough that cancellation in the cost
/// difference stays far below the tolerance; the truncation error is O(h^2).
fn assert_gradient_is_half_the_cost_derivative(
    obj: &Objective,
    params: &[f64],
    lin: &Linearization,
    js: &[usize],
) {
    let h = 1e-4;
    for &j in js.iter().chain([params.len() - 1].iter()) {
        let mut pp = params.to_vec();
        pp[j] += h;
        let cp = obj.cost(&pp);
        pp[j] -= 2.0 * h;
        let cm = obj.cost(&pp);
        let fd = (cp - cm) / (2.0 * h);
        let an = 2.0 * lin.gradient[j];
        assert!(
            (fd - an).abs() <= 1e-5 * an.abs().max(1e-6 * lin.cost),
            "{j}: {fd} vs {an}"
        );
    }
}

#[test]
fn gradient_is_half_the_cost_derivative() {
    // d cost / d phi = 2 J^T res: checked by central differences on the cost itself.
    let (net, u, y, r) = setup();
    let ins = Instruments {
        source: InstrumentSource::Lags {
            signal: r,
            count: 12,
        },
        constant: false,
    };
    for crit in [Criterion::Ls, Criterion::Iv(ins)] {
        let obj = Objective::new(&net, &u, &y, crit, 1).unwrap();
        let lin = obj.linearize(&net.params);
        assert_gradient_is_half_the_cost_derivative(&obj, &net.params, &lin, &[0, 17, 40]);
    }
}

#[test]
fn lag_instruments_pad_with_first_value() {
    let (net, _, _, _) = setup();
    let ins = Instruments {
        source: InstrumentSource::Lags {
            signal: vec![5.0, 6.0, 7.0, 8.0],
            count: 4,
        },
        constant: true,
    };
    let mut z = vec![0.0; 5 * 2];
    let mut ws = net.workspace();
    ins.fill(&net, 2..4, 0, &mut z, &mut ws);
    assert_eq!(z, vec![7.0, 6.0, 5.0, 5.0, 1.0, 8.0, 7.0, 6.0, 5.0, 1.0]);
}

#[test]
fn row_major_instruments_equal_columns() {
    let (net, _, _, r) = setup();
    for (source, constant) in [
        (
            InstrumentSource::Lags {
                signal: r.clone(),
                count: 40,
            },
            true,
        ),
        (
            InstrumentSource::Jacobian {
                reference: r.clone(),
                params: net.params.clone(),
            },
            false,
        ),
    ] {
        let ins = Instruments { source, constant };
        let l = ins.len();
        for range in [2..3, 2..30, 10..100, 35..47, 600..1112] {
            let b = range.len();
            let stride = b + 5;
            let mut cols = vec![0.0; l * b];
            let mut rows = vec![f64::NAN; l * stride];
            ins.fill(&net, range.clone(), 0, &mut cols, &mut net.workspace());
            let mut bws = net.batch_workspace(b);
            ins.fill_rows(&net, range.clone(), 0, &mut rows, stride, &mut bws);
            for s in 0..b {
                for j in 0..l {
                    assert_eq!(
                        rows[j * stride + s].to_bits(),
                        cols[s * l + j].to_bits(),
                        "{range:?} z_{j} of sample {s}"
                    );
                }
            }
        }
    }
}

/// The criterion of two concatenated experiments is the sum of the criteria of the two
/// parts (no delay line crosses the boundary): LS cost, gradient and `J^T J` to 1e-12,
/// on 1 and 2 threads; experiments too short or not adding up to N are refused. The IV
/// sums: the next test.
#[test]
fn two_experiments_sum_their_parts() {
    let (net, u, y, _) = setup();
    let n1 = 1100;
    let rel = close_to_1e12;
    for threads in [1, 2] {
        let whole =
            Objective::with_experiments(&net, &u, &y, Criterion::Ls, threads, &[n1, u.len() - n1])
                .unwrap();
        let a = Objective::new(&net, &u[..n1], &y[..n1], Criterion::Ls, threads).unwrap();
        let b = Objective::new(&net, &u[n1..], &y[n1..], Criterion::Ls, threads).unwrap();
        assert_eq!(whole.residual_len(), a.residual_len() + b.residual_len());
        let (lw, la, lb) = (
            whole.linearize(&net.params),
            a.linearize(&net.params),
            b.linearize(&net.params),
        );
        assert!(rel(lw.cost, la.cost + lb.cost, lw.cost));
        let gs = lw.gradient.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        for (i, g) in lw.gradient.iter().enumerate() {
            assert!(rel(*g, la.gradient[i] + lb.gradient[i], gs), "g[{i}]");
        }
        let p = net.n_params();
        let ns = (0..p).fold(0.0f64, |m, i| m.max(lw.normal[(i, i)]));
        for i in 0..p {
            for j in 0..p {
                let sum = la.normal[(i, j)] + lb.normal[(i, j)];
                assert!(rel(lw.normal[(i, j)], sum, ns), "G[{i},{j}]");
            }
        }
    }
    // Experiments too short for the delay line, or not adding up to N, are refused.
    assert!(matches!(
        Objective::with_experiments(&net, &u, &y, Criterion::Ls, 1, &[n1, 2, u.len() - n1 - 2]),
        Err(CriterionError::TooFewSamples { n: 2, lags: 2 })
    ));
    assert!(matches!(
        Objective::with_experiments(&net, &u, &y, Criterion::Ls, 1, &[n1, 5]),
        Err(CriterionError::Length {
            field: "experiment_samples",
            ..
        })
    ));
}

/// `|a - b| <= 1e-12 scale`: sums of the same terms in another order.
fn close_to_1e12(a: f64, b: f64, scale: f64) -> bool {
    (a - b).abs() <= 1e-12 * scale.max(1e-300)
}

/// The IV sums of two experiments, `s = s1 + s2` and `A = A1 + A2` to 1e-12, the lag
/// instruments padded with each experiment's own first sample.
#[test]
fn two_experiments_sum_their_iv_parts() {
    let (net, u, y, r) = setup();
    let n1 = 1100;
    let rel = close_to_1e12;
    let lags = |signal: Vec<f64>| Instruments {
        source: InstrumentSource::Lags { signal, count: 40 },
        constant: true,
    };
    let whole = Objective::with_experiments(
        &net,
        &u,
        &y,
        Criterion::Iv(lags(r.clone())),
        2,
        &[n1, u.len() - n1],
    )
    .unwrap();
    let a = Objective::new(
        &net,
        &u[..n1],
        &y[..n1],
        Criterion::Iv(lags(r[..n1].to_vec())),
        1,
    )
    .unwrap();
    let b = Objective::new(
        &net,
        &u[n1..],
        &y[n1..],
        Criterion::Iv(lags(r[n1..].to_vec())),
        1,
    )
    .unwrap();
    let (pw, pa, pb) = (
        whole.pass(&net.params, true),
        a.pass(&net.params, true),
        b.pass(&net.params, true),
    );
    let ss = pw.vec.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    for (i, s) in pw.vec.iter().enumerate() {
        assert!(rel(*s, pa.vec[i] + pb.vec[i], ss), "s[{i}]");
    }
    let am = (0..pw.mat.nrows())
        .flat_map(|i| (0..pw.mat.ncols()).map(move |j| (i, j)))
        .fold(0.0f64, |m, ij| m.max(pw.mat[ij].abs()));
    for i in 0..pw.mat.nrows() {
        for j in 0..pw.mat.ncols() {
            assert!(
                rel(pw.mat[(i, j)], pa.mat[(i, j)] + pb.mat[(i, j)], am),
                "A[{i},{j}]"
            );
        }
    }
    // And against the dense sums, which pad per experiment through `origin`.
    check_against_dense(&whole, &net.params);
}

/// The optimizer takes an accepted trial's cost from the trial's linearization and a
/// rejected one's from the cost pass, so the two must agree to the last bit (else a run
/// resumed from a checkpoint would part from the uninterrupted one): for LS, IV with
/// few and with FFT-many lags, whitened IV, on 1 and 2 threads.
#[test]
fn the_cost_pass_and_the_linearization_agree_bit_for_bit() {
    let (net, u, y, r) = setup();
    let lags = |count| Instruments {
        source: InstrumentSource::Lags {
            signal: r.clone(),
            count,
        },
        constant: true,
    };
    let mut params = net.params.clone();
    for (i, p) in params.iter_mut().enumerate() {
        *p += 1e-3 * ((i * 37) % 11) as f64;
    }
    for threads in [1, 2] {
        let objectives = [
            Objective::new(&net, &u, &y, Criterion::Ls, threads).unwrap(),
            Objective::new(&net, &u, &y, Criterion::Iv(lags(8)), threads).unwrap(),
            Objective::new(&net, &u, &y, Criterion::Iv(lags(40)), threads).unwrap(),
            Objective::new(&net, &u, &y, Criterion::Iv(lags(8)), threads)
                .unwrap()
                .whitened(),
        ];
        for (i, obj) in objectives.iter().enumerate() {
            let (cost, lin) = (obj.cost(&params), obj.linearize(&params));
            assert_eq!(
                cost.to_bits(),
                lin.cost.to_bits(),
                "objective {i}: {cost} vs {}",
                lin.cost
            );
        }
    }
}

/// With 2SLS whitening the IV cost is `s^T (Z^T Z)^{-1} s`, checked densely, and its
/// gradient is half the cost's derivative.
#[test]
fn whitened_iv_is_the_projected_cost() {
    let (net, u, y, _) = setup();
    // A rough signal, so that Z^T Z is well conditioned and the dense solve exact.
    let signal: Vec<f64> = (0..u.len())
        .map(|k| ((k * 7919) % 1009) as f64 / 1009.0)
        .collect();
    let ins = Instruments {
        source: InstrumentSource::Lags { signal, count: 8 },
        constant: true,
    };
    let plain = Objective::new(&net, &u, &y, Criterion::Iv(ins.clone()), 1).unwrap();
    let white = Objective::new(&net, &u, &y, Criterion::Iv(ins.clone()), 1)
        .unwrap()
        .whitened();
    let l = ins.len();
    let mut gram = vec![0.0; l * l];
    let mut z = vec![0.0; l];
    let mut ws = net.workspace();
    for k in plain.samples() {
        ins.fill(&net, k..k + 1, 0, &mut z, &mut ws);
        for i in 0..l {
            for j in 0..l {
                gram[i * l + j] += z[i] * z[j];
            }
        }
    }
    let mut s = plain.pass(&net.params, false).vec;
    let s0 = s.clone();
    crate::train::normal::solve_dense(&mut gram, &mut s, l);
    let want: f64 = s0.iter().zip(&s).map(|(a, b)| a * b).sum();
    let got = white.cost(&net.params);
    assert!((got - want).abs() <= 1e-8 * want, "{got} vs {want}");
    let lin = white.linearize(&net.params);
    assert!((lin.cost - got).abs() <= 1e-12 * got);
    assert_gradient_is_half_the_cost_derivative(&white, &net.params, &lin, &[0, 20]);
}

#[test]
fn setup_errors_are_specific() {
    let (net, u, y, r) = setup();
    assert!(matches!(
        Objective::new(&net, &u[..10], &y, Criterion::Ls, 1),
        Err(CriterionError::Length { field: "y", .. })
    ));
    assert!(matches!(
        Objective::new(&net, &u[..2], &y[..2], Criterion::Ls, 1),
        Err(CriterionError::TooFewSamples { n: 2, lags: 2 })
    ));
    let mut bad = y.clone();
    bad[7] = f64::NAN;
    assert!(matches!(
        Objective::new(&net, &u, &bad, Criterion::Ls, 1),
        Err(CriterionError::NonFinite {
            field: "y",
            index: 7
        })
    ));
    let ins = Instruments {
        source: InstrumentSource::Lags {
            signal: r[..100].to_vec(),
            count: 3,
        },
        constant: false,
    };
    assert!(matches!(
        Objective::new(&net, &u, &y, Criterion::Iv(ins), 1),
        Err(CriterionError::Length {
            field: "instruments",
            ..
        })
    ));
}
