//! The metrics of a trained model (defined in docs/mathematics.md): its costs on the data it
//! trained on, `J_IV`, and what its judges (a test set, a reference model, the closed loop)
//! say of it. The pipeline's last step.

use super::criterion::criterion_for;
use super::data::{Fitted, PipelineError, TrainingData, aligned};
use super::spec::{InstrumentSpec, JobMetrics, JobSpec};
use crate::control::ClosedLoop;
use crate::nn::Network;
use crate::train::criteria::experiment_ranges;
use crate::train::metrics::{norm, parameter_distance, residuals, tracking};
use crate::train::{CriterionKind, LeastSquares, LmReport, Objective};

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

/// [`residuals_in`] of a model with input delay `delay` (samples) on data recorded without
/// alignment: each experiment aligned first ([`aligned`]), so u(k) meets y up to k + delay.
pub fn delayed_residuals(
    net: &Network,
    u: &[f64],
    y: &[f64],
    experiments: &[usize],
    delay: usize,
) -> Vec<f64> {
    if delay == 0 {
        return residuals_in(net, u, y, experiments);
    }
    let raw = TrainingData {
        u,
        y,
        r: None,
        instrument_y: None,
        experiments,
    };
    let s = aligned(&raw, delay);
    residuals_in(net, &s.u, &s.y, &s.experiments)
}

/// The root mean square of the residuals `e`, N (0 for none).
fn rms(e: &[f64]) -> f64 {
    (norm(e).powi(2) / e.len().max(1) as f64).sqrt()
}

/// What a trained model is judged on besides its training data.
#[derive(Default)]
pub struct Judges<'a> {
    /// A test set (u, y, its experiments' samples, empty for one): `test_residual_norm`,
    /// summed over its experiments.
    pub test: Option<(&'a [f64], &'a [f64], &'a [usize])>,
    /// A validation dataset (u, y, its experiments' samples): `validation_residual_rms`
    /// (a job's held-out part of its own data is judged instead when it has one).
    pub validation: Option<(&'a [f64], &'a [f64], &'a [usize])>,
    /// A reference model: `parameter_distance`.
    pub reference: Option<&'a Network>,
    /// The known closed loop and its reference: `tracking_error_norm`.
    pub closed_loop: Option<(&'a ClosedLoop, &'a [f64])>,
}

impl Fitted {
    /// The metrics of this run of the job `spec` on `raw` (its training data before any
    /// averaging), with the steps of a physics-guided run; `seconds` is its training time.
    pub fn metrics(
        &self,
        spec: &JobSpec,
        raw: &TrainingData,
        judges: &Judges,
        seconds: f64,
    ) -> Result<JobMetrics, PipelineError> {
        let data = self.data(raw);
        let (kind, ins) = (spec.criterion, spec.instruments.as_ref());
        let (start, trained, rep) = (&self.start, &self.trained, &self.report);
        let mut metrics = metrics(start, trained, rep, kind, ins, &data, judges, seconds)?;
        metrics.method = self.method.clone();
        let delay = trained.delay;
        metrics.validation_residual_rms = match (&self.prepared.held_out, judges.validation) {
            (Some(held), _) => Some(rms(&residuals_in(
                trained,
                &held.u,
                &held.y,
                &held.experiments,
            ))),
            (None, Some((u, y, e))) => Some(rms(&delayed_residuals(trained, u, y, e, delay))),
            (None, None) => None,
        };
        Ok(metrics)
    }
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
        .map(|(u, y, e)| norm(&delayed_residuals(trained, u, y, e, trained.delay)));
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
        train_residual_rms: rms(&res),
        j_iv,
        test_residual_norm,
        validation_residual_rms: None,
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
