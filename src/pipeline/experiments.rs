//! Datasets of several experiments (docs/estimators.md, sections 1, 3 and 5): averaging
//! repetitions that share a reference, the noise variance estimated from their spread, the
//! ridge `mu` that falls with it, and cross-experiment IV with leave-one-out instruments.

use std::ops::{ControlFlow, Range};

use super::physics::AUTO_REGULARIZATION;
use super::spec::{MethodStep, Preprocess, Regularization};
use super::{PipelineError, TrainingData};
use crate::nn::Network;
use crate::train::criteria::experiment_ranges;
use crate::train::{
    Criterion, CriterionKind, InstrumentSource, Instruments, LmOptions, LmReport, LmState,
    Objective, Progress, lm,
};

/// Largest difference (m) two experiments' references may have to count as one reference.
pub const SAME_REFERENCE: f64 = 1e-12;

/// Why experiments cannot be averaged or used as each other's instruments.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ExperimentsError {
    /// Fewer than two experiments.
    #[error("needs at least 2 experiments, the dataset has {0}")]
    TooFew(usize),
    /// Experiments of different lengths.
    #[error("experiment {index} has {got} samples, experiment 0 has {expected}")]
    Length {
        /// 0-based experiment.
        index: usize,
        /// Samples of experiment 0.
        expected: usize,
        /// Its samples.
        got: usize,
    },
    /// References that differ.
    #[error(
        "experiment {index} has another reference than experiment 0 (|r_i - r_0| = {diff:.3e} m at sample {sample})"
    )]
    Reference {
        /// 0-based experiment.
        index: usize,
        /// 0-based sample within the experiment.
        sample: usize,
        /// The difference, m.
        diff: f64,
    },
}

/// Checks that the experiments (lengths `lengths` of the concatenated signals) repeat one
/// reference: at least two, equal lengths, and `r` equal to [`SAME_REFERENCE`] when given.
/// Returns the common length.
pub fn check_repetitions(lengths: &[usize], r: Option<&[f64]>) -> Result<usize, ExperimentsError> {
    if lengths.len() < 2 {
        return Err(ExperimentsError::TooFew(lengths.len().max(1)));
    }
    let m = lengths[0];
    if let Some((index, &got)) = lengths.iter().enumerate().find(|(_, l)| **l != m) {
        return Err(ExperimentsError::Length {
            index,
            expected: m,
            got,
        });
    }
    if let Some(r) = r {
        for index in 1..lengths.len() {
            let ri = &r[index * m..(index + 1) * m];
            if let Some((sample, diff)) = ri
                .iter()
                .zip(&r[..m])
                .map(|(a, b)| (a - b).abs())
                .enumerate()
                .find(|(_, d)| d.is_nan() || *d > SAME_REFERENCE)
            {
                return Err(ExperimentsError::Reference {
                    index,
                    sample,
                    diff,
                });
            }
        }
    }
    Ok(m)
}

/// The sample-wise mean of `p` experiments of `m` samples each, concatenated in `x`.
pub fn mean_of(x: &[f64], p: usize, m: usize) -> Vec<f64> {
    let mut out = vec![0.0; m];
    for i in 0..p {
        for (o, v) in out.iter_mut().zip(&x[i * m..(i + 1) * m]) {
            *o += v;
        }
    }
    out.iter_mut().for_each(|o| *o /= p as f64);
    out
}

/// Averaged repetitions: one experiment of `m` samples whose noise has variance / P.
#[derive(Debug, Clone)]
pub struct Averaged {
    /// Mean u, N.
    pub u: Vec<f64>,
    /// Mean y, m.
    pub y: Vec<f64>,
    /// The common reference, m, when recorded.
    pub r: Option<Vec<f64>>,
    /// Experiments averaged, P.
    pub count: usize,
}

impl Averaged {
    /// Averages the experiments of `data` (checked by [`check_repetitions`]).
    pub fn of(data: &TrainingData) -> Result<Self, ExperimentsError> {
        let m = check_repetitions(data.experiments, data.r)?;
        let p = data.experiments.len();
        Ok(Self {
            u: mean_of(data.u, p, m),
            y: mean_of(data.y, p, m),
            r: data.r.map(|r| r[..m].to_vec()),
            count: p,
        })
    }

    /// The averaged data as one experiment.
    pub fn data(&self) -> TrainingData<'_> {
        TrainingData {
            u: &self.u,
            y: &self.y,
            r: self.r.as_deref(),
            instrument_y: None,
            experiments: &[],
        }
    }
}

/// The per-sample variance of the disturbance d (N^2) from the spread of P repetitions:
/// with `e_i = u_i - F(y_i)` the residuals of a model `F` fitted to the data,
/// `e_i = -d_i + (model error)`, and the model error is the same in every repetition of one
/// reference (the outputs differ only by the noise response), so
/// `sigma_d^2 = P / (P - 1) * mean_{i,k} (e_i(k) - ebar(k))^2`. The first `lags` samples
/// of each repetition are left out (no delay line there).
pub fn noise_variance(net: &Network, data: &TrainingData) -> Result<f64, ExperimentsError> {
    let m = check_repetitions(data.experiments, data.r)?;
    let p = data.experiments.len();
    let res: Vec<Vec<f64>> = experiment_ranges(data.u.len(), data.experiments)
        .into_iter()
        .map(|e: Range<usize>| {
            crate::train::metrics::residuals(net, &data.u[e.clone()], &data.y[e])
        })
        .collect();
    let len = m - net.lags.min(m);
    let mut sum = 0.0;
    for k in 0..len {
        let mean = res.iter().map(|e| e[k]).sum::<f64>() / p as f64;
        sum += res.iter().map(|e| (e[k] - mean).powi(2)).sum::<f64>();
    }
    Ok(sum / (len.max(1) * (p - 1)) as f64)
}

/// kappa of `mu = kappa sigma_d^2 / P`, 1/N^2 x N^2 per parameter^2: measured so that the
/// default plant at sigma = 0.005 gives mu = 1e-4 at P = 1 and 1e-5 near P = 8
/// (docs/estimators.md, section 3).
pub const KAPPA: f64 = 4.0;

/// The smallest ridge `auto` uses: the unregularized physics-guided fit tracks 20x worse
/// (docs/estimators.md, section 5: keep mu >= 1e-6).
pub const MIN_RIDGE: f64 = 1e-6;

/// The ridge for P averaged repetitions with per-sample noise variance `sigma_d2` (N^2).
pub fn ridge_for(sigma_d2: f64, p: usize) -> f64 {
    (KAPPA * sigma_d2 / p.max(1) as f64).max(MIN_RIDGE)
}

/// For each experiment i, the mean of the *other* experiments' y (P >= 2 repetitions of
/// `m` samples): a signal independent of experiment i's noise, concatenated like `y`.
pub fn leave_one_out_means(y: &[f64], p: usize, m: usize) -> Vec<f64> {
    let total = mean_of(y, p, m);
    let mut out = Vec::with_capacity(p * m);
    for i in 0..p {
        let yi = &y[i * m..(i + 1) * m];
        out.extend(
            total
                .iter()
                .zip(yi)
                .map(|(t, v)| (t * p as f64 - v) / (p - 1) as f64),
        );
    }
    out
}

/// The average a job trains on instead of its raw experiments: with `preprocess: average`
/// (an error when the experiments do not repeat one reference), and for `auto` on
/// repetitions of one reference (docs/estimators.md, section 5 (c)). None otherwise.
pub fn averaged_for(
    kind: CriterionKind,
    preprocess: Option<Preprocess>,
    data: &TrainingData,
) -> Result<Option<Averaged>, PipelineError> {
    match preprocess {
        Some(Preprocess::Average) => Averaged::of(data)
            .map(Some)
            .map_err(PipelineError::Experiments),
        None if kind == CriterionKind::Auto && data.experiments.len() >= 2 => {
            Ok(Averaged::of(data).ok())
        }
        None => Ok(None),
    }
}

/// `auto` on P averaged repetitions: the penalties (orthogonal as for one experiment, the
/// ridge `mu = kappa sigma_d^2 / P` from the noise variance of the raw experiments around
/// the physics start `start`) and the steps that chose them.
pub fn auto_repeated(
    start: &Network,
    raw: &TrainingData,
    averaged: &Averaged,
) -> Result<(Regularization, Vec<MethodStep>), PipelineError> {
    let sigma_d2 = noise_variance(start, raw).map_err(PipelineError::Experiments)?;
    let ridge = ridge_for(sigma_d2, averaged.count);
    let steps = vec![
        MethodStep {
            step: "average".into(),
            criterion: "mean".into(),
            iterations: averaged.count,
            cost: 0.0,
        },
        MethodStep {
            step: "noise_variance".into(),
            criterion: "repetition_spread".into(),
            iterations: averaged.count,
            cost: sigma_d2,
        },
    ];
    let reg = Regularization {
        orthogonal: AUTO_REGULARIZATION.orthogonal,
        ridge,
    };
    Ok((reg, steps))
}

/// What `auto` on P averaged repetitions could not correct, in words.
pub fn repeated_limitations(reg: Regularization, p: usize, sigma_d2: f64) -> Vec<String> {
    vec![
        format!(
            "{p} repetitions of one reference were averaged: the noise variance falls by {p}, \
             so the errors-in-variables bias of LS falls with it but does not vanish"
        ),
        format!(
            "noise variance sigma_d^2 = {sigma_d2:.3e} N^2 estimated from the spread of the \
             repetitions around the physics fit; ridge mu = max({KAPPA} sigma_d^2 / {p}, \
             {MIN_RIDGE:e}) = {:.3e} toward the physics start (orthogonal penalty lambda = {})",
            reg.ridge, reg.orthogonal
        ),
    ]
}

/// Outer rounds of cross-experiment IV: the instruments are recomputed at the current
/// parameters this many times.
pub const CROSS_ROUNDS: usize = 5;

/// Cross-experiment IV (docs/estimators.md, section 1): `s = sum_i Z_i^T (u_i - F(y_i))`
/// with `Z_i = dF/dphi` on the leave-one-out mean of the other experiments' y (independent
/// of experiment i's noise, full rank), 2SLS-whitened, recomputed at the current
/// parameters for each of [`CROSS_ROUNDS`] rounds of `max_iterations / rounds` LM
/// iterations. The hook sees every iteration; a break stops all rounds.
pub fn train_cross(
    net: &Network,
    data: &TrainingData,
    opts: &LmOptions,
    mut hook: impl FnMut(&Progress, &LmState) -> ControlFlow<()>,
) -> Result<(Network, LmReport, Vec<MethodStep>), PipelineError> {
    let m = check_repetitions(data.experiments, data.r).map_err(PipelineError::Experiments)?;
    let p = data.experiments.len();
    let loo = leave_one_out_means(data.y, p, m);
    let rounds = CROSS_ROUNDS.min(opts.max_iterations.max(1));
    let mut inner = *opts;
    inner.max_iterations = (opts.max_iterations / rounds).max(1);
    let mut params = net.params.clone();
    let mut steps = Vec::new();
    let mut last: Option<LmReport> = None;
    let mut stopped = false;
    for _ in 0..rounds {
        let ins = Instruments {
            source: InstrumentSource::Jacobian {
                reference: loo.clone(),
                params: params.clone(),
            },
            constant: false,
        };
        let obj = Objective::with_experiments(
            net,
            data.u,
            data.y,
            Criterion::Iv(ins),
            1,
            data.experiments,
        )?
        .whitened();
        let start = LmState::fresh(&obj, params.clone());
        let rep = lm::run(&obj, start, &inner.check()?, |pr, st| {
            let flow = hook(pr, st);
            stopped |= flow.is_break();
            flow
        });
        params = rep.params.clone();
        steps.push(MethodStep {
            step: "cross_experiment_iv".into(),
            criterion: "iv".into(),
            iterations: rep.iterations,
            cost: rep.cost_final,
        });
        last = Some(rep);
        if stopped {
            break;
        }
    }
    let mut rep = last.expect("at least one round");
    rep.iterations = steps.iter().map(|s| s.iterations).sum();
    let mut trained = net.clone();
    trained.params = params;
    Ok((trained, rep, steps))
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::control::simulation::SimulationSpec;
    use crate::domain::simulations::repetition_seed;
    use crate::nn::InputTransform;

    /// P repetitions of the default experiment at sigma = 0.005 (seeds 11 + ...), and the
    /// noiseless output y0.
    fn repetitions(p: usize) -> (Vec<crate::control::LoopSignals>, Vec<f64>) {
        let mut sim = SimulationSpec::default();
        let y0 = sim.run(None).unwrap().y;
        sim.disturbance.sigma = 0.005;
        let runs = (0..p)
            .map(|i| {
                sim.seed = repetition_seed(11, i);
                sim.run(None).unwrap()
            })
            .collect();
        (runs, y0)
    }

    fn concat(
        runs: &[crate::control::LoopSignals],
        f: fn(&crate::control::LoopSignals) -> &Vec<f64>,
    ) -> Vec<f64> {
        runs.iter().flat_map(|r| f(r).iter().copied()).collect()
    }

    /// The averaged output's error against the noiseless output falls like 1/sqrt(P).
    #[test]
    fn averaging_divides_the_noise_by_sqrt_p() {
        let (runs, y0) = repetitions(16);
        let m = y0.len();
        let rms = |p: usize| {
            let y = concat(&runs[..p], |r| &r.y);
            let ybar = mean_of(&y, p, m);
            (ybar
                .iter()
                .zip(&y0)
                .map(|(a, b)| (a - b).powi(2))
                .sum::<f64>()
                / m as f64)
                .sqrt()
        };
        let (e1, e4, e16) = (rms(1), rms(4), rms(16));
        eprintln!("rms(ybar - y0): P=1 {e1:.3e}, P=4 {e4:.3e}, P=16 {e16:.3e} m");
        // Measured: 6.45e-9, 3.25e-9, 1.64e-9 m (ratios 1.99 and 3.94; sqrt(P) = 2 and 4).
        assert!((1.8..2.2).contains(&(e1 / e4)), "{}", e1 / e4);
        assert!((3.5..4.5).contains(&(e1 / e16)), "{}", e1 / e16);
    }

    /// `sum_k dF/dphi(s(k)) d(k)` over the samples of one experiment: the correlation of
    /// the instruments taken on signal `s` with the true disturbance d of that experiment.
    fn instrument_noise_moment(net: &Network, s: &[f64], d: &[f64]) -> Vec<f64> {
        let (p, np) = (net.lags, net.n_params());
        let (mut ws, mut window, mut grad) = (net.workspace(), vec![0.0; p + 1], vec![0.0; np]);
        let mut m = vec![0.0; np];
        for (k, dk) in d.iter().enumerate().skip(p) {
            crate::nn::network::fill_window(s, k, &mut window);
            net.forward_with(&net.params, &window, &mut ws);
            net.backprop(&net.params, &mut ws, &mut grad);
            for (mi, g) in m.iter_mut().zip(&grad) {
                *mi += g * dk;
            }
        }
        m
    }

    /// What makes cross-experiment IV consistent where LS on the raw data is not: its
    /// instruments, dF/dphi on the *other* repetition's y, are uncorrelated with this
    /// experiment's disturbance d (`E[Z_i^T d_i] = 0`), while LS's regressors dF/dphi(y_i)
    /// respond to d_i in the same sample. Over K realizations of P = 2 repetitions the
    /// per-parameter t statistics of the moment's mean give T = sum t^2, about
    /// N_phi (K-1)/(K-3) = 176 for a zero mean if the parameters' moments were independent
    /// (they are not: Jacobian columns are nearly collinear, so T scatters more widely).
    /// Measured at sigma = 0.005, K = 24, four seed bases: cross IV T = 18-217, LS
    /// 0.94e6-1.24e6.
    #[test]
    fn cross_experiment_instruments_are_uncorrelated_with_the_noise() {
        let k_real = 24;
        let mut net = Network::new(1e-3, 2, &InputTransform::Derivative, &[10, 10]).unwrap();
        net.randomize(1);
        let np = net.n_params();
        let mut sim = SimulationSpec::default();
        sim.disturbance.sigma = 0.005;
        let (mut ls, mut iv) = (Vec::new(), Vec::new());
        for k in 0..k_real as u64 {
            let runs: Vec<_> = (0..2)
                .map(|i| {
                    sim.seed = repetition_seed(1000 + k, i);
                    sim.run(None).unwrap()
                })
                .collect();
            let add = |a: Vec<f64>, b: Vec<f64>| a.iter().zip(&b).map(|(x, y)| x + y).collect();
            ls.push(add(
                instrument_noise_moment(&net, &runs[0].y, &runs[0].d),
                instrument_noise_moment(&net, &runs[1].y, &runs[1].d),
            ));
            iv.push(add(
                instrument_noise_moment(&net, &runs[1].y, &runs[0].d),
                instrument_noise_moment(&net, &runs[0].y, &runs[1].d),
            ));
        }
        let t2 = |ms: &[Vec<f64>]| -> f64 {
            let n = ms.len() as f64;
            (0..np)
                .map(|j| {
                    let mean = ms.iter().map(|m| m[j]).sum::<f64>() / n;
                    let var = ms.iter().map(|m| (m[j] - mean).powi(2)).sum::<f64>() / (n - 1.0);
                    mean * mean / (var / n)
                })
                .sum()
        };
        let (t_ls, t_iv) = (t2(&ls), t2(&iv));
        let null = np as f64 * (k_real as f64 - 1.0) / (k_real as f64 - 3.0);
        eprintln!(
            "T = sum t^2 over {np} parameters: LS {t_ls:.0}, cross IV {t_iv:.0} (zero mean: {null:.0})"
        );
        assert!(t_iv < 2.0 * null, "cross IV {t_iv} vs {null}");
        assert!(t_ls > 1e3 * null, "LS {t_ls} vs {null}");
    }

    /// The noise variance from the spread of the repetitions around the physics start
    /// matches the variance of the true disturbance d the simulation recorded.
    #[test]
    fn noise_variance_matches_the_recorded_disturbance() {
        let p = 4;
        let (runs, _) = repetitions(p);
        let (u, y, r) = (
            concat(&runs, |s| &s.u),
            concat(&runs, |s| &s.y),
            concat(&runs, |s| &s.r),
        );
        let d = concat(&runs, |s| &s.d);
        let lengths = vec![runs[0].u.len(); p];
        let raw = TrainingData {
            u: &u,
            y: &y,
            r: Some(&r),
            instrument_y: None,
            experiments: &lengths,
        };
        let avg = Averaged::of(&raw).unwrap();
        let mut net = Network::new(1e-3, 2, &InputTransform::Derivative, &[10, 10]).unwrap();
        net.randomize(1);
        let (start, _) = super::super::physics::physics_start(&net, None, &avg.data()).unwrap();
        let est = noise_variance(&start, &raw).unwrap();
        let mean_d = d.iter().sum::<f64>() / d.len() as f64;
        let var_d = d.iter().map(|v| (v - mean_d).powi(2)).sum::<f64>() / d.len() as f64;
        eprintln!("sigma_d^2: estimated {est:.4e}, recorded d {var_d:.4e} N^2 (sigma^2 = 2.5e-5)");
        // Measured: 2.238e-5 vs 2.229e-5 N^2 (0.4 %).
        assert!((est / var_d - 1.0).abs() < 0.05, "{est} vs {var_d}");
    }

    #[test]
    fn repetitions_must_share_length_and_reference() {
        let r: Vec<f64> = (0..6).map(|k| k as f64).collect();
        assert_eq!(check_repetitions(&[3, 3], None), Ok(3));
        assert_eq!(
            check_repetitions(&[6], None),
            Err(ExperimentsError::TooFew(1))
        );
        assert!(matches!(
            check_repetitions(&[2, 4], None),
            Err(ExperimentsError::Length { index: 1, .. })
        ));
        let mut same = r[..3].to_vec();
        same.extend_from_slice(&r[..3]);
        assert_eq!(check_repetitions(&[3, 3], Some(&same)), Ok(3));
        assert!(matches!(
            check_repetitions(&[3, 3], Some(&r)),
            Err(ExperimentsError::Reference {
                index: 1,
                sample: 0,
                ..
            })
        ));
    }

    #[test]
    fn leave_one_out_mean_excludes_its_own_experiment() {
        let y = [1.0, 2.0, 3.0, 10.0, 20.0, 30.0, 100.0, 200.0, 300.0];
        let loo = leave_one_out_means(&y, 3, 3);
        let want = [55.0, 110.0, 165.0, 50.5, 101.0, 151.5, 5.5, 11.0, 16.5];
        for (a, b) in loo.iter().zip(want) {
            assert!((a - b).abs() < 1e-12, "{loo:?}");
        }
        assert_eq!(mean_of(&y, 3, 3), vec![37.0, 74.0, 111.0]);
    }
}
