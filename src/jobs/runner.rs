//! Runs one training job from its stored spec: loads the datasets, builds the network and
//! the criterion, runs Levenberg–Marquardt with a hook that reports progress and obeys
//! cancellation, and computes the metrics.

use std::ops::ControlFlow;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::control::simulation::SimulationSpec;
use crate::nn::{InputTransform, Network};
use crate::pipeline::spec::{InitSpec, JobSpec};
use crate::pipeline::{Judges, TrainingData, metrics, train_from};
use crate::store::{Columns, JobProgress, Store};
use crate::train::{LmState, Termination};
use serde::{Deserialize, Serialize};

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

fn load(store: &dyn Store, id: &str) -> Result<(crate::store::DatasetMeta, Columns), String> {
    let meta = store
        .get_dataset(id)
        .map_err(|e| e.to_string())?
        .ok_or_else(|| format!("dataset {id} no longer exists"))?;
    let cols = store
        .get_columns(id)
        .map_err(|e| e.to_string())?
        .ok_or_else(|| format!("dataset {id} no longer exists"))?;
    Ok((meta, cols))
}

/// A saved optimizer state with the training time spent to reach it.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Checkpoint {
    /// The optimizer's state after an iteration.
    pub lm: LmState,
    /// Seconds of training that led to it (earlier attempts included).
    pub seconds: f64,
}

/// How a run saves and resumes its optimizer state.
pub struct Checkpoints<'a> {
    /// A checkpoint an earlier attempt saved (JSON of [`Checkpoint`]); the run continues
    /// from it when it fits the job's network, and starts afresh otherwise.
    pub resume: Option<Vec<u8>>,
    /// Time between two saves while training; a run stopped for shutdown saves at once.
    pub every: Duration,
    /// Stores a checkpoint; returns false when the job was taken away (fenced).
    pub save: &'a mut dyn FnMut(&[u8]) -> bool,
}

/// Runs a job. `report` is called with progress at most every `every`; it returns false
/// when the job was taken away (fenced), which stops the run.
pub fn run(
    store: &dyn Store,
    spec: &JobSpec,
    cancel: &AtomicBool,
    shutdown: &AtomicBool,
    every: Duration,
    checkpoints: Checkpoints<'_>,
    mut report: impl FnMut(JobProgress) -> bool,
) -> RunOutcome {
    match run_inner(
        store,
        spec,
        cancel,
        shutdown,
        every,
        checkpoints,
        &mut report,
    ) {
        Ok(outcome) => outcome,
        Err(reason) => RunOutcome::Failed(reason),
    }
}

/// Builds the initial network of a job (`Job` inits read the earlier job's stored model).
pub fn initial_network(store: &dyn Store, spec: &JobSpec, ts: f64) -> Result<Network, String> {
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
        InitSpec::Job { job_id } => stored_model(store, job_id),
    }
}

/// The model a succeeded job stored.
pub fn stored_model(store: &dyn Store, job_id: &str) -> Result<Network, String> {
    let result = store
        .get_result(job_id)
        .map_err(|e| e.to_string())?
        .ok_or_else(|| format!("job {job_id} has no result"))?;
    let doc: crate::nn::ModelDocument =
        serde_json::from_value(result["model"].clone()).map_err(|e| e.to_string())?;
    Network::from_document(&doc).map_err(|e| e.to_string())
}

/// The closed loop a simulated dataset was recorded on, from its stored settings.
pub fn recorded_loop(meta: &crate::store::DatasetMeta) -> Result<Option<SimulationSpec>, String> {
    Ok(meta.simulation.as_ref().map(|s| s.spec.clone()))
}

fn run_inner(
    store: &dyn Store,
    spec: &JobSpec,
    cancel: &AtomicBool,
    shutdown: &AtomicBool,
    every: Duration,
    checkpoints: Checkpoints<'_>,
    report: &mut dyn FnMut(JobProgress) -> bool,
) -> Result<RunOutcome, String> {
    let (meta, cols) = load(store, &spec.dataset_id)?;
    let u = cols.get("u").ok_or("dataset has no u column")?;
    let y = cols.get("y").ok_or("dataset has no y column")?;
    let r = cols.get("r");
    let other = match spec
        .instruments
        .as_ref()
        .and_then(|i| i.dataset_id.as_deref())
    {
        Some(id) => Some(load(store, id)?.1),
        None => None,
    };
    let data = TrainingData {
        u,
        y,
        r,
        instrument_y: other.as_ref().and_then(|c| c.get("y")),
    };
    let net = initial_network(store, spec, meta.ts)?;
    let opts = spec.optimizer;
    let Checkpoints {
        resume,
        every: save_every,
        save,
    } = checkpoints;
    let resume = resume.and_then(|bytes| match serde_json::from_slice::<Checkpoint>(&bytes) {
        Ok(c) if c.lm.params.len() == net.n_params() && c.lm.diag.len() == net.n_params() => {
            tracing::info!(iteration = c.lm.iterations, "resuming from a checkpoint");
            Some(c)
        }
        Ok(_) => {
            tracing::warn!("checkpoint does not fit the network; starting afresh");
            None
        }
        Err(e) => {
            tracing::warn!(error = %e, "checkpoint does not parse; starting afresh");
            None
        }
    });
    let seconds_before = resume.as_ref().map_or(0.0, |c| c.seconds);
    let started = Instant::now();
    let mut last_report = Instant::now() - every;
    let mut last_save = Instant::now();
    let mut fenced = false;
    report(JobProgress {
        iteration: resume.as_ref().map_or(0, |c| c.lm.iterations),
        max_iterations: opts.max_iterations,
        cost: resume.as_ref().map(|c| c.lm.cost),
    });
    let (trained, rep) = train_from(
        &net,
        resume.map(|c| c.lm),
        spec.criterion,
        spec.instruments.as_ref(),
        &data,
        &opts,
        |p, st| {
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
            let stopping = shutdown.load(Ordering::Relaxed);
            // Saved periodically, and when shutdown stops the run here (it resumes exactly).
            if (stopping || last_save.elapsed() >= save_every) && st.termination.is_none() {
                last_save = Instant::now();
                let c = Checkpoint {
                    lm: st.clone(),
                    seconds: seconds_before + started.elapsed().as_secs_f64(),
                };
                match serde_json::to_vec(&c) {
                    Ok(bytes) if !save(&bytes) => {
                        fenced = true;
                        return ControlFlow::Break(());
                    }
                    Ok(_) => {}
                    Err(e) => tracing::error!(error = %e, "checkpoint does not serialize"),
                }
            }
            if cancel.load(Ordering::Relaxed) || stopping {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        },
    )?;
    if !fenced && rep.termination != Termination::Cancelled {
        fenced = !report(JobProgress {
            iteration: rep.iterations,
            max_iterations: opts.max_iterations,
            cost: Some(rep.cost_final),
        });
    }
    let seconds = started.elapsed().as_secs_f64();
    crate::telemetry::METRICS.add_training_seconds(seconds);
    let seconds = seconds_before + seconds;
    if rep.termination == Termination::Cancelled || fenced {
        return Ok(if shutdown.load(Ordering::Relaxed) || fenced {
            RunOutcome::Interrupted
        } else {
            RunOutcome::Cancelled
        });
    }
    if !rep.cost_final.is_finite() || trained.params.iter().any(|v| !v.is_finite()) {
        return Ok(RunOutcome::Failed(
            "training diverged: the cost or the parameters are not finite".into(),
        ));
    }
    let test = match &spec.test_dataset_id {
        Some(id) => Some(load(store, id)?.1),
        None => None,
    };
    let test_pair = match &test {
        Some(c) => Some((
            c.get("u").ok_or("test dataset has no u")?,
            c.get("y").ok_or("test dataset has no y")?,
        )),
        None => None,
    };
    let reference = match (&spec.reference_model, &spec.reference_job_id) {
        (Some(doc), _) => Some(Network::from_document(doc).map_err(|e| e.to_string())?),
        (None, Some(job)) => Some(stored_model(store, job)?),
        _ => None,
    };
    let sim = recorded_loop(&meta)?;
    let loop_parts = match &sim {
        Some(sim) => {
            let cl = sim.closed_loop().map_err(|e| e.to_string())?;
            let reference = match r {
                Some(r) => r.to_vec(),
                None => sim.reference().map_err(|e| e.to_string())?,
            };
            Some((cl, reference))
        }
        None => None,
    };
    let judges = Judges {
        test: test_pair,
        reference: reference.as_ref(),
        closed_loop: loop_parts.as_ref().map(|(cl, r)| (cl, r.as_slice())),
    };
    let m = metrics(
        &net,
        &trained,
        &rep,
        spec.criterion,
        spec.instruments.as_ref(),
        &data,
        &judges,
        seconds,
    )?;
    Ok(RunOutcome::Succeeded(serde_json::json!({
        "model": trained.to_document(),
        "metrics": m,
    })))
}
