//! The training pipeline: data -> objective -> Levenberg-Marquardt -> metrics, shared by
//! the job workers and the in-process study (`ivnn reproduce`), and the specification of a
//! training job it runs from.

pub mod experiments;
pub mod fit;
pub mod physics;
pub mod spec;

use std::ops::ControlFlow;

use crate::control::ClosedLoop;
use crate::nn::Network;
use crate::train::criteria::experiment_ranges;
use crate::train::metrics::{norm, parameter_distance, residuals, tracking};
use crate::train::{
    Criterion, CriterionError, CriterionKind, InstrumentKind, InstrumentSource, Instruments,
    InvalidOption, LeastSquares, LmOptions, LmReport, LmState, Objective, Progress, lm,
};
use spec::{InstrumentSpec, JobMetrics};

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
    /// IV on a physics-guided model (not provided; docs/estimators.md).
    #[error("criterion iv does not train physics-guided models; use ls or auto")]
    PhysicsIv,
    /// The requested physical part does not fit the network.
    #[error("physics: {0}")]
    Physics(#[from] crate::nn::ModelError),
    /// The experiments do not allow what was asked (averaging, cross-experiment IV).
    #[error("experiments: {0}")]
    Experiments(experiments::ExperimentsError),
    /// An optimizer option out of range (a request's are checked before they reach here).
    #[error("optimizer: {0}")]
    Optimizer(#[from] InvalidOption),
}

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

/// `u - F(y)` of every experiment (each from its own delay line), concatenated, N.
pub fn residuals_in(net: &Network, u: &[f64], y: &[f64], experiments: &[usize]) -> Vec<f64> {
    if experiments.is_empty() {
        return residuals(net, u, y);
    }
    experiment_ranges(u.len(), experiments)
        .into_iter()
        .flat_map(|e| residuals(net, &u[e.clone()], &y[e]))
        .collect()
}

/// What a trained model is judged on besides its training data.
#[derive(Default)]
pub struct Judges<'a> {
    /// A test set (u, y, its experiments' samples, empty for one): `test_residual_norm`,
    /// summed over its experiments.
    pub test: Option<(&'a [f64], &'a [f64], &'a [usize])>,
    /// A reference model: `parameter_distance`.
    pub reference: Option<&'a Network>,
    /// The known closed loop and its reference: `tracking_error_norm`.
    pub closed_loop: Option<(&'a ClosedLoop, &'a [f64])>,
}

/// The criterion of a job on its data.
pub fn criterion_for(
    kind: CriterionKind,
    instruments: Option<&InstrumentSpec>,
    net: &Network,
    data: &TrainingData,
) -> Result<Criterion, PipelineError> {
    Ok(match kind {
        CriterionKind::Ls | CriterionKind::Auto => Criterion::Ls,
        CriterionKind::Iv => {
            let ins = instruments.cloned().unwrap_or_default();
            let count = ins.lags.unwrap_or(net.n_params());
            let need_r = || data.r.ok_or(PipelineError::NoReference);
            let source = match ins.kind {
                InstrumentKind::ReferenceLags => InstrumentSource::Lags {
                    signal: need_r()?.to_vec(),
                    count,
                },
                InstrumentKind::DatasetOutputLags => InstrumentSource::Lags {
                    signal: data
                        .instrument_y
                        .ok_or(PipelineError::NoInstrumentOutput)?
                        .to_vec(),
                    count,
                },
                InstrumentKind::ReferenceJacobian => InstrumentSource::Jacobian {
                    reference: need_r()?.to_vec(),
                    params: net.params.clone(),
                },
                // At `net`; training recomputes them as the parameters move.
                InstrumentKind::CrossExperiment => {
                    let m = experiments::check_repetitions(data.experiments, data.r)
                        .map_err(PipelineError::Experiments)?;
                    InstrumentSource::Jacobian {
                        reference: experiments::leave_one_out_means(
                            data.y,
                            data.experiments.len(),
                            m,
                        ),
                        params: net.params.clone(),
                    }
                }
            };
            Criterion::Iv(Instruments {
                source,
                constant: ins.constant,
            })
        }
    })
}

/// Trains `net` with LM; `hook` sees every iteration and may stop the run.
pub fn train(
    net: &Network,
    kind: CriterionKind,
    instruments: Option<&InstrumentSpec>,
    data: &TrainingData,
    opts: &LmOptions,
    mut hook: impl FnMut(&Progress) -> ControlFlow<()>,
) -> Result<(Network, LmReport), PipelineError> {
    train_from(net, None, kind, instruments, data, opts, |p, _| hook(p))
}

/// As [`train`], continuing from a saved optimizer state when given (`net` is still the
/// job's initial network: the criterion's instruments may be taken there); the hook also
/// sees the state after each iteration, to save it.
pub fn train_from(
    net: &Network,
    resume: Option<LmState>,
    kind: CriterionKind,
    instruments: Option<&InstrumentSpec>,
    data: &TrainingData,
    opts: &LmOptions,
    hook: impl FnMut(&Progress, &LmState) -> ControlFlow<()>,
) -> Result<(Network, LmReport), PipelineError> {
    if net.physics.is_some() {
        return physics::train_joint(net, resume, kind, None, data, opts, hook);
    }
    if kind == CriterionKind::Iv
        && instruments.is_some_and(|i| i.kind == InstrumentKind::CrossExperiment)
    {
        let (trained, rep, _) = experiments::train_cross(net, data, opts, hook)?;
        return Ok((trained, rep));
    }
    let criterion = criterion_for(kind, instruments, net, data)?;
    let obj = Objective::with_experiments(net, data.u, data.y, criterion, 1, data.experiments)?;
    let start = match resume {
        Some(saved) => LmState::resume(saved),
        None => LmState::fresh(&obj, net.params.clone()),
    };
    let rep = lm::run(&obj, start, &opts.check()?, hook);
    let mut trained = net.clone();
    trained.params = rep.params.clone();
    Ok((trained, rep))
}

/// The metrics of a trained model (defined in docs/mathematics.md). `start` is the initial
/// network (the IV instruments of `reference_jacobian` are taken there).
#[allow(clippy::too_many_arguments)]
pub fn metrics(
    start: &Network,
    trained: &Network,
    rep: &LmReport,
    kind: CriterionKind,
    instruments: Option<&InstrumentSpec>,
    data: &TrainingData,
    judges: &Judges,
    seconds: f64,
) -> Result<JobMetrics, PipelineError> {
    let res = residuals_in(trained, data.u, data.y, data.experiments);
    let j_ls = norm(&res).powi(2);
    let j_iv = match (kind, data.r) {
        // The paper's J_IV is not defined for a physics-guided model.
        _ if trained.physics.is_some() || start.physics.is_some() => None,
        (CriterionKind::Iv, _) => Some(iv_cost(start, trained, instruments, data)?),
        // An LS job is judged with the default (reference-lag) instruments when it can be.
        (CriterionKind::Ls, Some(_)) => Some(iv_cost(start, trained, None, data)?),
        _ => None,
    };
    let test_residual_norm = judges
        .test
        .map(|(u, y, e)| norm(&residuals_in(trained, u, y, e)));
    let parameter_distance = judges
        .reference
        .filter(|r| r.n_params() == trained.n_params())
        .map(|r| parameter_distance(&trained.params, &r.params));
    let (tracking_error_norm, without) = match judges.closed_loop {
        // An unstable loop with this feedforward has no finite tracking error: null.
        Some((cl, r)) => match tracking(cl, trained, r) {
            Ok(t) => (Some(t.with_feedforward), Some(t.without_feedforward)),
            Err(_) => (None, None),
        },
        None => (None, None),
    };
    Ok(JobMetrics {
        criterion: kind,
        iterations: rep.iterations,
        termination: rep.termination,
        cost_initial: rep.cost_initial,
        cost_final: rep.cost_final,
        j_ls,
        train_residual_rms: (j_ls / res.len().max(1) as f64).sqrt(),
        j_iv,
        test_residual_norm,
        parameter_distance,
        tracking_error_norm,
        tracking_error_norm_without_feedforward: without,
        w0_31: trained.w0_31(),
        cost_history: rep.cost_history.clone(),
        training_seconds: seconds,
        method: None,
    })
}

/// The IV criterion `J_IV` at the trained parameters, with the instruments built at `start`.
fn iv_cost(
    start: &Network,
    trained: &Network,
    instruments: Option<&InstrumentSpec>,
    data: &TrainingData,
) -> Result<f64, PipelineError> {
    let c = criterion_for(CriterionKind::Iv, instruments, start, data)?;
    let obj = Objective::with_experiments(start, data.u, data.y, c, 1, data.experiments)?;
    Ok(obj.cost(&trained.params))
}

/// Seeds a study's phi0 tries (`seed .. seed + 5`, the best after [`RESTART_ITERATIONS`]
/// continued): the seed alone can land in a basin 20 times worse (docs/estimators.md, 4).
pub const PHI0_RESTARTS: usize = 6;

/// LM iterations of each short run when a random init has restarts (capped by the job's
/// `max_iterations`): enough to tell the seeds' basins apart (docs/estimators.md, section 4).
pub const RESTART_ITERATIONS: usize = 100;

/// The best of `restarts` short runs: `template` (an architecture) randomized from each seed
/// `seed .. seed + restarts - 1`, trained [`RESTART_ITERATIONS`] LM iterations with the job's
/// criterion, the lowest final cost kept (the first seed on a tie). Returns that seed's
/// initial network and its optimizer state, which the job continues with [`train_from`];
/// `None` when the job allows no iteration at all.
pub fn best_restart(
    template: &Network,
    seed: u64,
    restarts: usize,
    kind: CriterionKind,
    instruments: Option<&InstrumentSpec>,
    data: &TrainingData,
    opts: &LmOptions,
) -> Result<Option<(Network, LmState)>, PipelineError> {
    let short = LmOptions {
        max_iterations: opts.max_iterations.min(RESTART_ITERATIONS),
        ..*opts
    };
    let mut best: Option<(Network, LmState)> = None;
    for s in seed..seed.saturating_add(restarts.max(1) as u64) {
        let mut net = template.clone();
        net.randomize(s);
        let mut last = None;
        let continue_ = |_: &Progress, st: &LmState| {
            last = Some(st.clone());
            ControlFlow::Continue(())
        };
        train_from(&net, None, kind, instruments, data, &short, continue_)?;
        let Some(st) = last else { return Ok(None) };
        let better = best.as_ref().is_none_or(|(_, b)| st.cost < b.cost);
        if st.cost.is_finite() && better {
            best = Some((net, st));
        }
    }
    Ok(best)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::simulation::SimulationSpec;
    use crate::nn::InputTransform;

    /// The restarts keep the seed whose short run ends lowest, its network is that seed's
    /// Glorot start, and its state is the short run's (continued by `train_from`).
    #[test]
    fn restarts_keep_the_best_short_run() {
        let sig = SimulationSpec::default().run(None).unwrap();
        let template = Network::new(0.001, 2, &InputTransform::Derivative, &[3]).unwrap();
        let data = TrainingData {
            u: &sig.u,
            y: &sig.y,
            r: Some(&sig.r),
            instrument_y: None,
            experiments: &[],
        };
        let opts = LmOptions {
            max_iterations: 4,
            ..LmOptions::default()
        };
        let short = |s: u64| {
            let mut net = template.clone();
            net.randomize(s);
            let go = |_: &Progress| ControlFlow::Continue(());
            train(&net, CriterionKind::Ls, None, &data, &opts, go)
                .unwrap()
                .1
                .cost_final
        };
        let costs: Vec<f64> = (5..9).map(short).collect();
        let ls = CriterionKind::Ls;
        let (net, st) = best_restart(&template, 5, 4, ls, None, &data, &opts)
            .unwrap()
            .unwrap();
        let best = (0..4)
            .min_by(|&a, &b| costs[a].total_cmp(&costs[b]))
            .unwrap();
        assert_eq!(st.cost, costs[best], "{costs:?}");
        let mut expected = template.clone();
        expected.randomize(5 + best as u64);
        assert_eq!(net.params, expected.params);
        assert_eq!(st.iterations, 4);
        let none = LmOptions {
            max_iterations: 0,
            ..opts
        };
        assert!(
            best_restart(&template, 5, 2, ls, None, &data, &none)
                .unwrap()
                .is_none()
        );
    }
}
