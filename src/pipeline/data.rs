//! What a training runs on, and why it cannot: the signals of one experiment or of several
//! (repetitions of one reference, concatenated), the average a job trains on instead of its
//! raw repetitions (the pipeline's first step, [`averaged_for`]), the leave-one-out means
//! that cross-experiment IV takes its instruments on, and the errors of the pipeline.
//! The bottom of `pipeline`: it imports no other file of it but `spec`.

use std::ops::Range;

use super::spec::{Method, Preprocess};
use crate::nn::Network;
use crate::train::criteria::experiment_ranges;
use crate::train::{
    CriterionError, CriterionKind, InvalidOption, LeastSquares, LmReport, LmStart, LmState,
};

/// The signals one training needs, already loaded.
#[derive(Clone, Copy)]
pub struct TrainingData<'a> {
    /// Controller output u, N.
    pub u: &'a [f64],
    /// Plant output y, m.
    pub y: &'a [f64],
    /// Reference r, m, when recorded.
    pub r: Option<&'a [f64]>,
    /// Another realization's y, for `dataset_output_lags`.
    pub instrument_y: Option<&'a [f64]>,
    /// Samples of each experiment, in order, summing to N (`DatasetMeta::experiment_samples`);
    /// empty for one experiment.
    pub experiments: &'a [usize],
}

impl<'a> TrainingData<'a> {
    /// One experiment's signals: u (N), y (m) and, when recorded, r (m).
    pub fn single(u: &'a [f64], y: &'a [f64], r: Option<&'a [f64]>) -> Self {
        Self {
            u,
            y,
            r,
            instrument_y: None,
            experiments: &[],
        }
    }

    /// The experiments' sample ranges of the concatenated signals (one for one experiment).
    pub fn ranges(&self) -> Vec<std::ops::Range<usize>> {
        experiment_ranges(self.u.len(), self.experiments)
    }
}

/// Owned training signals, laid out like [`TrainingData`]: a job's data after its input
/// delay's alignment ([`aligned`]) or its validation split ([`Prepared`]).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Signals {
    /// Controller output u, N.
    pub u: Vec<f64>,
    /// Plant output y, m.
    pub y: Vec<f64>,
    /// Reference r, m, when recorded.
    pub r: Option<Vec<f64>>,
    /// Another realization's y, for `dataset_output_lags`.
    pub instrument_y: Option<Vec<f64>>,
    /// Samples of each experiment (empty for one experiment given without lengths).
    pub experiments: Vec<usize>,
}

impl Signals {
    /// These signals as the training data the criteria read.
    pub fn data(&self) -> TrainingData<'_> {
        TrainingData {
            u: &self.u,
            y: &self.y,
            r: self.r.as_deref(),
            instrument_y: self.instrument_y.as_deref(),
            experiments: &self.experiments,
        }
    }
}

/// The data aligned by an input delay of `delay` samples (u(k) is explained by y up to
/// k + delay): in each experiment of m samples, u(k) is paired with y(k + delay),
/// r(k + delay) and the instrument y(k + delay) for k = 0 .. m - delay - 1, so that each
/// experiment loses its last `delay` samples of u and its first `delay` of the rest, and
/// no delay line crosses from one experiment into the next. A criterion on the result is
/// the criterion on the delayed pairing, unchanged; with delay 0 a copy of `data`.
pub fn aligned(data: &TrainingData, delay: usize) -> Signals {
    let mut out = Signals {
        r: data.r.map(|_| Vec::new()),
        instrument_y: data.instrument_y.map(|_| Vec::new()),
        ..Signals::default()
    };
    for e in data.ranges() {
        let len = e.len().saturating_sub(delay);
        let (early, late) = (e.start..e.start + len, e.end - len..e.end);
        out.u.extend_from_slice(&data.u[early]);
        out.y.extend_from_slice(&data.y[late.clone()]);
        if let (Some(o), Some(r)) = (out.r.as_mut(), data.r) {
            o.extend_from_slice(&r[late.clone()]);
        }
        if let (Some(o), Some(iy)) = (out.instrument_y.as_mut(), data.instrument_y) {
            o.extend_from_slice(&iy[late]);
        }
        if !data.experiments.is_empty() {
            out.experiments.push(len);
        }
    }
    out
}

/// The experiment lengths of a validation split of `n` samples in experiments `lengths`
/// (empty or one entry: one experiment) with held-out share `fraction` (0 < fraction < 1):
/// one experiment keeps its first `n - round(fraction n)` samples to train and holds out
/// the rest; P >= 2 experiments hold out the last `round(fraction P)`, at least one and at
/// most P - 1. Returns (training, held-out) lengths, each part's experiments in order.
pub fn split_lengths(n: usize, lengths: &[usize], fraction: f64) -> (Vec<usize>, Vec<usize>) {
    let p = lengths.len();
    if p >= 2 {
        let held = ((fraction * p as f64).round() as usize).clamp(1, p - 1);
        (lengths[..p - held].to_vec(), lengths[p - held..].to_vec())
    } else {
        let held = ((fraction * n as f64).round() as usize).min(n);
        (vec![n - held], vec![held])
    }
}

/// `data` cut by [`split_lengths`] into the part trained on and the part held out, each
/// its own experiments (no delay line crosses the cut: each part starts its own).
pub fn split<'a>(data: &TrainingData<'a>, fraction: f64) -> (TrainingData<'a>, TrainingData<'a>) {
    let (train, _) = split_lengths(data.u.len(), data.experiments, fraction);
    let cut: usize = train.iter().sum();
    let parts = if data.experiments.len() >= 2 {
        data.experiments.split_at(train.len())
    } else {
        (&[][..], &[][..])
    };
    let at = |x: &'a [f64]| x.split_at(cut);
    let (u, y) = (at(data.u), at(data.y));
    let (r, iy) = (data.r.map(at), data.instrument_y.map(at));
    let part = |first: bool, experiments| {
        let pick = |(a, b): (&'a [f64], &'a [f64])| if first { a } else { b };
        TrainingData {
            u: pick(u),
            y: pick(y),
            r: r.map(pick),
            instrument_y: iy.map(pick),
            experiments,
        }
    };
    (part(true, parts.0), part(false, parts.1))
}

/// A job's data as its spec prepares them before training: the validation split when it
/// asks for one, and each part aligned by its input delay. `None` parts are the raw data
/// unchanged (no delay, no split), so such a job trains on exactly what it trained on
/// before these options existed.
#[derive(Debug, Clone, Default)]
pub struct Prepared {
    /// What the job trains on, when it differs from the raw data.
    pub train: Option<Signals>,
    /// The held-out part of the training dataset (`validation`), aligned.
    pub held_out: Option<Signals>,
}

impl Prepared {
    /// Prepares `raw` with the input delay `delay` (samples) and the held-out share
    /// `fraction` when given.
    pub fn of(raw: &TrainingData, delay: usize, fraction: Option<f64>) -> Self {
        let (train, held) = match fraction {
            Some(f) => {
                let (t, h) = split(raw, f);
                (t, Some(h))
            }
            None => (*raw, None),
        };
        Self {
            train: (delay > 0 || held.is_some()).then(|| aligned(&train, delay)),
            held_out: held.map(|h| aligned(&h, delay)),
        }
    }

    /// The data the job trains on: the prepared part, or `raw` itself.
    pub fn train<'a>(&'a self, raw: &TrainingData<'a>) -> TrainingData<'a> {
        self.train.as_ref().map_or(*raw, Signals::data)
    }
}

/// Why a job's data cannot be trained on as asked.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PipelineError {
    /// IV with reference instruments on a dataset without r.
    #[error("IV needs the reference r in the dataset")]
    NoReference,
    /// `dataset_output_lags` without the other realization's y.
    #[error("dataset_output_lags needs the other dataset's y")]
    NoInstrumentOutput,
    /// The criterion does not fit the signals.
    #[error(transparent)]
    Criterion(#[from] CriterionError),
    /// IV on a physics-guided model (see [`trains_physics_guided`]).
    #[error("criterion {PHYSICS_IV}")]
    PhysicsIv,
    /// The requested physical part does not fit the network.
    #[error("physics: {0}")]
    Physics(#[from] crate::nn::ModelError),
    /// The experiments do not allow what was asked (averaging, cross-experiment IV).
    #[error("experiments: {0}")]
    Experiments(ExperimentsError),
    /// The job's network (its architecture or model document) is invalid.
    #[error(transparent)]
    Model(crate::nn::ModelError),
    /// A job that starts from an earlier job's model was not given that model (its caller
    /// reads it from the store before training, see `pipeline::fit`).
    #[error("init job {0}: its model was not given")]
    NoEarlierModel(String),
    /// An optimizer option out of range (a request's are checked before they reach here).
    #[error("optimizer: {0}")]
    Optimizer(#[from] InvalidOption),
}

/// Where an LM run starts: the saved state of an earlier attempt when there is one (it
/// carries its own parameters), else `params`, linearized afresh.
pub fn lm_start(obj: &impl LeastSquares, resume: Option<LmState>, params: Vec<f64>) -> LmStart {
    match resume {
        Some(saved) => LmState::resume(saved),
        None => LmState::fresh(obj, params),
    }
}

/// The rule that criterion IV does not train a physics-guided model (not provided:
/// docs/estimators.md), in words: the request's field error, and after "criterion" the
/// pipeline's [`PipelineError::PhysicsIv`].
pub const PHYSICS_IV: &str = "iv does not train physics-guided models; use ls or auto";

/// Whether criterion `kind` trains a physics-guided model (IV does not, [`PHYSICS_IV`]):
/// the one statement of the rule, which the request's validation (`domain::jobs`) and the
/// physics-guided training (`pipeline::guided`) both apply.
pub fn trains_physics_guided(kind: CriterionKind) -> bool {
    kind != CriterionKind::Iv
}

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

/// A finished training run: what the pipeline's dispatcher (`pipeline::fit`) returns.
pub struct Fitted {
    /// The network training started from (the instruments of `reference_jacobian` and the
    /// metrics' `J_IV` are taken there).
    pub start: Network,
    /// The trained network.
    pub trained: Network,
    /// The optimizer's report.
    pub report: LmReport,
    /// The steps of a physics-guided run (`metrics.method`); None for a plain network.
    pub method: Option<Method>,
    /// The average the run trained on instead of the raw experiments ([`averaged_for`]).
    pub averaged: Option<Averaged>,
    /// The delay's alignment and the validation split of the raw data ([`Prepared`]).
    pub prepared: Prepared,
}

impl Fitted {
    /// The data the run trained on: its average of `raw`, or `raw` as prepared (aligned,
    /// split), or `raw` itself.
    pub fn data<'a>(&'a self, raw: &TrainingData<'a>) -> TrainingData<'a> {
        match &self.averaged {
            Some(avg) => avg.data(),
            None => self.prepared.train(raw),
        }
    }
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

    /// The alignment on two hand-made experiments of 5 and 4 samples with delay 2: u(k) is
    /// paired with y(k + 2), r(k + 2) and the instrument y(k + 2) of its own experiment,
    /// each experiment loses 2 samples, and nothing of experiment 0 meets experiment 1.
    #[test]
    fn the_alignment_pairs_u_with_later_samples_of_its_own_experiment() {
        let u = [0.0, 1.0, 2.0, 3.0, 4.0, 10.0, 11.0, 12.0, 13.0];
        let y = [
            100.0, 101.0, 102.0, 103.0, 104.0, 110.0, 111.0, 112.0, 113.0,
        ];
        let r: Vec<f64> = y.iter().map(|v| v + 1000.0).collect();
        let iy: Vec<f64> = y.iter().map(|v| -v).collect();
        let lengths = [5, 4];
        let data = TrainingData {
            u: &u,
            y: &y,
            r: Some(&r),
            instrument_y: Some(&iy),
            experiments: &lengths,
        };
        let a = aligned(&data, 2);
        assert_eq!(a.experiments, vec![3, 2]);
        assert_eq!(a.u, vec![0.0, 1.0, 2.0, 10.0, 11.0]);
        assert_eq!(a.y, vec![102.0, 103.0, 104.0, 112.0, 113.0]);
        assert_eq!(a.r.unwrap(), vec![1102.0, 1103.0, 1104.0, 1112.0, 1113.0]);
        assert_eq!(
            a.instrument_y.unwrap(),
            vec![-102.0, -103.0, -104.0, -112.0, -113.0]
        );
        // One experiment given without lengths stays one; delay 0 is the data as given.
        let one = aligned(&TrainingData::single(&u[..5], &y[..5], None), 1);
        assert_eq!((one.u, one.y), (u[..4].to_vec(), y[1..5].to_vec()));
        assert!(one.experiments.is_empty() && one.r.is_none());
        let same = aligned(&data, 0);
        assert_eq!((same.u, same.y), (u.to_vec(), y.to_vec()));
    }

    /// The validation split: the last round(fraction n) samples of one experiment, the last
    /// round(fraction P) experiments of several (at least one, at most P - 1), each part its
    /// own experiments; with a delay each part is aligned on its own.
    #[test]
    fn the_validation_split_holds_out_the_end_of_the_data() {
        assert_eq!(split_lengths(10, &[], 0.3), (vec![7], vec![3]));
        assert_eq!(split_lengths(10, &[10], 0.25), (vec![7], vec![3]));
        assert_eq!(
            split_lengths(12, &[3, 3, 3, 3], 0.5),
            (vec![3, 3], vec![3, 3])
        );
        assert_eq!(split_lengths(12, &[4, 4, 4], 0.1), (vec![4, 4], vec![4]));
        assert_eq!(split_lengths(8, &[4, 4], 0.9), (vec![4], vec![4]));
        let u: Vec<f64> = (0..10).map(f64::from).collect();
        let y: Vec<f64> = (0..10).map(|k| 100.0 + f64::from(k)).collect();
        let (train, held) = split(&TrainingData::single(&u, &y, Some(&y)), 0.3);
        assert_eq!((train.u, train.y), (&u[..7], &y[..7]));
        assert_eq!((held.u, held.r), (&u[7..], Some(&y[7..])));
        let lengths = [4, 3, 3];
        let data = TrainingData {
            experiments: &lengths,
            ..TrainingData::single(&u, &y, None)
        };
        let (train, held) = split(&data, 0.6);
        assert_eq!((train.u, train.experiments), (&u[..4], &lengths[..1]));
        assert_eq!((held.y, held.experiments), (&y[4..], &lengths[1..]));
        let prepared = Prepared::of(&data, 1, Some(0.6));
        let t = prepared.train.unwrap();
        assert_eq!(
            (t.u, t.y, t.experiments),
            (u[..3].to_vec(), y[1..4].to_vec(), vec![3])
        );
        let h = prepared.held_out.unwrap();
        assert_eq!(h.u, vec![4.0, 5.0, 7.0, 8.0]);
        assert_eq!(h.y, vec![105.0, 106.0, 108.0, 109.0]);
        assert_eq!(h.experiments, vec![2, 2]);
        // Neither option: nothing prepared, the raw data trained on as they are.
        let none = Prepared::of(&data, 0, None);
        assert!(none.train.is_none() && none.held_out.is_none());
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
