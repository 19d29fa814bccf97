//! Runs one training job from its stored spec: loads the datasets, builds the network and
//! the criterion, runs Levenberg–Marquardt with a hook that reports progress and obeys
//! cancellation, and computes the metrics.

use std::ops::ControlFlow;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use super::spec::{CriterionKind, InitSpec, JobMetrics, JobSpec};
use crate::control::simulation::SimulationSpec;
use crate::nn::{InputTransform, Network};
use crate::store::{JobProgress, Store};
use crate::train::metrics::{norm, parameter_distance, residuals, tracking};
use crate::train::{
    Criterion, InstrumentKind, InstrumentSource, Instruments, LeastSquares, Objective, Termination,
    levenberg_marquardt,
};

/// How a run ended.
#[derive(Debug)]
pub enum RunOutcome {
    /// Trained; the result document `{model, metrics}`.
    Succeeded(serde_json::Value),
    /// Could not train; the reason.
    Failed(String),
    /// A user cancelled it.
    Cancelled,
    /// The process is shutting down: give the job back to the queue.
    Interrupted,
}

/// A dataset's columns by name.
pub struct Columns(pub Vec<(String, Vec<f64>)>);

impl Columns {
    /// The named column, if present.
    pub fn get(&self, name: &str) -> Option<&[f64]> {
        self.0.iter().find(|c| c.0 == name).map(|c| c.1.as_slice())
    }
}

fn load(store: &dyn Store, id: &str) -> Result<(crate::store::DatasetMeta, Columns), String> {
    let meta = store
        .get_dataset(id)
        .map_err(|e| e.to_string())?
        .ok_or_else(|| format!("dataset {id} no longer exists"))?;
    let cols = store
        .get_columns(id)
        .map_err(|e| e.to_string())?
        .ok_or_else(|| format!("dataset {id} no longer exists"))?;
    Ok((meta, Columns(cols)))
}

/// Builds the initial network of a job.
pub fn initial_network(spec: &JobSpec, ts: f64) -> Result<Network, String> {
    match &spec.init {
        InitSpec::Random { seed } => {
            let transform = match &spec.input_transform {
                Some(m) => InputTransform::Matrix(m.clone()),
                None => InputTransform::Derivative,
            };
            let mut net =
                Network::new(ts, spec.lags, &transform, &spec.hidden).map_err(|e| e.to_string())?;
            net.randomize(*seed);
            Ok(net)
        }
        InitSpec::Weights { model } => Network::from_document(model).map_err(|e| e.to_string()),
    }
}

/// Runs a job. `report` is called with progress at most every `every`; it returns false
/// when the job was taken away (fenced), which stops the run.
pub fn run(
    store: &dyn Store,
    spec: &JobSpec,
    cancel: &AtomicBool,
    shutdown: &AtomicBool,
    every: Duration,
    mut report: impl FnMut(JobProgress) -> bool,
) -> RunOutcome {
    match run_inner(store, spec, cancel, shutdown, every, &mut report) {
        Ok(outcome) => outcome,
        Err(reason) => RunOutcome::Failed(reason),
    }
}

fn run_inner(
    store: &dyn Store,
    spec: &JobSpec,
    cancel: &AtomicBool,
    shutdown: &AtomicBool,
    every: Duration,
    report: &mut dyn FnMut(JobProgress) -> bool,
) -> Result<RunOutcome, String> {
    let (meta, cols) = load(store, &spec.dataset_id)?;
    let u = cols.get("u").ok_or("dataset has no u column")?;
    let y = cols.get("y").ok_or("dataset has no y column")?;
    let r = cols.get("r");
    let net = initial_network(spec, meta.ts)?;
    let criterion = match spec.criterion {
        CriterionKind::Ls => Criterion::Ls,
        CriterionKind::Iv => {
            let ins = spec.instruments.clone().unwrap_or_default();
            let count = ins.lags.unwrap_or(net.n_params());
            let source = match ins.kind {
                InstrumentKind::ReferenceLags => InstrumentSource::Lags {
                    signal: r.ok_or("IV needs the reference r in the dataset")?.to_vec(),
                    count,
                },
                InstrumentKind::DatasetOutputLags => {
                    let other = ins
                        .dataset_id
                        .as_deref()
                        .ok_or("dataset_output_lags needs instruments.dataset_id")?;
                    let (_, ocols) = load(store, other)?;
                    InstrumentSource::Lags {
                        signal: ocols
                            .get("y")
                            .ok_or("instrument dataset has no y")?
                            .to_vec(),
                        count,
                    }
                }
                InstrumentKind::ReferenceJacobian => InstrumentSource::Jacobian {
                    reference: r.ok_or("IV needs the reference r in the dataset")?.to_vec(),
                    params: net.params.clone(),
                },
            };
            Criterion::Iv(Instruments {
                source,
                constant: ins.constant,
            })
        }
    };
    let obj = Objective::new(&net, u, y, criterion, 1).map_err(|e| e.to_string())?;
    let started = Instant::now();
    let mut last_report = Instant::now() - every;
    let mut fenced = false;
    let opts = spec.optimizer;
    report(JobProgress {
        iteration: 0,
        max_iterations: opts.max_iterations,
        cost: None,
    });
    let rep = levenberg_marquardt(&obj, net.params.clone(), &opts, |p| {
        crate::telemetry::METRICS
            .lm_iterations
            .fetch_add(1, Ordering::Relaxed);
        if last_report.elapsed() >= every {
            last_report = Instant::now();
            if !report(JobProgress {
                iteration: p.iteration,
                max_iterations: p.max_iterations,
                cost: Some(p.cost),
            }) {
                fenced = true;
                return ControlFlow::Break(());
            }
        }
        if cancel.load(Ordering::Relaxed) || shutdown.load(Ordering::Relaxed) {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    });
    if !fenced && rep.termination != Termination::Cancelled {
        fenced = !report(JobProgress {
            iteration: rep.iterations,
            max_iterations: opts.max_iterations,
            cost: Some(rep.cost_final),
        });
    }
    let seconds = started.elapsed().as_secs_f64();
    crate::telemetry::METRICS.add_training_seconds(seconds);
    if rep.termination == Termination::Cancelled || fenced {
        return Ok(if shutdown.load(Ordering::Relaxed) || fenced {
            RunOutcome::Interrupted
        } else {
            RunOutcome::Cancelled
        });
    }
    let mut trained = net.clone();
    trained.params = rep.params.clone();

    let res = residuals(&trained, u, y);
    let j_ls = norm(&res).powi(2);
    let j_iv = match (&spec.criterion, r) {
        (CriterionKind::Iv, _) => Some(obj.cost(&trained.params)),
        (CriterionKind::Ls, Some(r)) => {
            let ins = Instruments {
                source: InstrumentSource::Lags {
                    signal: r.to_vec(),
                    count: net.n_params(),
                },
                constant: false,
            };
            let iv =
                Objective::new(&net, u, y, Criterion::Iv(ins), 1).map_err(|e| e.to_string())?;
            Some(iv.cost(&trained.params))
        }
        _ => None,
    };
    let test_residual_norm = match &spec.test_dataset_id {
        Some(id) => {
            let (_, tcols) = load(store, id)?;
            let tu = tcols.get("u").ok_or("test dataset has no u")?;
            let ty = tcols.get("y").ok_or("test dataset has no y")?;
            Some(norm(&residuals(&trained, tu, ty)))
        }
        None => None,
    };
    let parameter_distance = match &spec.reference_model {
        Some(doc) => {
            let reference = Network::from_document(doc).map_err(|e| e.to_string())?;
            (reference.n_params() == trained.n_params())
                .then(|| parameter_distance(&trained.params, &reference.params))
        }
        None => None,
    };
    let (tracking_error_norm, without) = match &meta.simulation {
        Some(sim) => {
            let mut sim = sim.clone();
            // The feedforward used while recording is not part of the loop itself.
            if let Some(o) = sim.as_object_mut() {
                o.remove("feedforward");
            }
            let sim: SimulationSpec = serde_json::from_value(sim).map_err(|e| e.to_string())?;
            let cl = sim.closed_loop().map_err(|e| e.to_string())?;
            let reference = r
                .map(<[f64]>::to_vec)
                .unwrap_or(sim.reference().map_err(|e| e.to_string())?);
            match tracking(&cl, &trained, &reference) {
                Ok(t) => (Some(t.with_feedforward), Some(t.without_feedforward)),
                // An unstable loop with this feedforward has no finite tracking error.
                Err(_) => (None, None),
            }
        }
        None => (None, None),
    };
    let w0_31 = (trained.layers[0].n_out >= 3).then(|| trained.params[trained.w0_index(2, 0)]);
    let metrics = JobMetrics {
        criterion: spec.criterion,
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
        w0_31,
        cost_history: rep.cost_history.clone(),
        training_seconds: seconds,
    };
    let result = serde_json::json!({
        "model": trained.to_document(),
        "metrics": metrics,
    });
    Ok(RunOutcome::Succeeded(result))
}
