//! Runs one training job from its stored spec: loads the datasets, builds the network and
//! the criterion, runs Levenberg–Marquardt with a hook that reports progress, saves
//! checkpoints and obeys cancellation, and computes the metrics.

use std::ops::ControlFlow;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::control::ClosedLoop;
use crate::control::simulation::{SimulationError, SimulationSpec};
use crate::nn::{ModelError, Network};
use crate::pipeline::spec::{InitSpec, JobMetrics, JobResult, JobSpec};
use crate::pipeline::{self, Fitted, Judges, PipelineError, Supervision, TrainingData};
use crate::store::{Columns, DatasetMeta, JobProgress, StoreError, WorkerStore};
use crate::train::{LmReport, LmState, Progress, Termination};
use serde::{Deserialize, Serialize};

use super::result::{JobModelError, succeeded_model};

/// How a run ended.
#[derive(Debug)]
pub enum RunOutcome {
    /// Trained; the model and its metrics.
    Succeeded(Box<JobResult>),
    /// Could not train; the reason (stored as the job's error).
    Failed(String),
    /// A user cancelled it.
    Cancelled,
    /// The process is shutting down: give the job back to the queue.
    Interrupted,
}

/// Why a job cannot be trained; its text is the failed job's stored error.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The store failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// A dataset the job reads was deleted.
    #[error("dataset {0} no longer exists")]
    DatasetGone(String),
    /// The training dataset lacks a signal.
    #[error("dataset has no {0} column")]
    NoColumn(&'static str),
    /// The test dataset lacks a signal.
    #[error("test dataset has no {0}")]
    NoTestColumn(&'static str),
    /// The validation dataset lacks a signal.
    #[error("validation dataset has no {0}")]
    NoValidationColumn(&'static str),
    /// The init or reference job's model cannot be read.
    #[error(transparent)]
    JobModel(#[from] JobModelError),
    /// A network in the spec (architecture or model document) is invalid.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The data do not fit the criterion.
    #[error(transparent)]
    Pipeline(#[from] PipelineError),
    /// The recorded closed loop cannot be rebuilt.
    #[error(transparent)]
    Simulation(#[from] SimulationError),
    /// The dataset's stored simulation settings do not parse (see [`recorded_loop`]).
    #[error("{0}")]
    RecordedLoop(String),
    /// The optimizer ended on a non-finite cost or parameters.
    #[error("training diverged: the cost or the parameters are not finite")]
    Diverged,
}

/// A dataset's metadata and columns.
fn load(store: &dyn WorkerStore, id: &str) -> Result<(DatasetMeta, Columns), RunError> {
    let gone = || RunError::DatasetGone(id.to_string());
    let meta = store.get_dataset(id)?.ok_or_else(gone)?;
    let cols = store.get_columns(id)?.ok_or_else(gone)?;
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
    store: &dyn WorkerStore,
    spec: &JobSpec,
    cancel: &AtomicBool,
    shutdown: &AtomicBool,
    every: Duration,
    checkpoints: Checkpoints<'_>,
    mut report: impl FnMut(JobProgress) -> bool,
) -> RunOutcome {
    let budget = spec.optimizer.max_iterations;
    let mut supervisor = Supervisor::new(cancel, shutdown, every, checkpoints, &mut report, budget);
    match run_inner(store, spec, &mut supervisor) {
        Ok(outcome) => outcome,
        Err(reason) => RunOutcome::Failed(reason.to_string()),
    }
}

/// The model of the earlier job a `job` init names, read before training starts (the
/// pipeline reads no store); None for the other inits.
fn earlier_model(store: &dyn WorkerStore, spec: &JobSpec) -> Result<Option<Network>, RunError> {
    match &spec.init {
        InitSpec::Job { job_id } => Ok(Some(stored_model(store, job_id)?)),
        _ => Ok(None),
    }
}

/// The network a succeeded job stored.
pub fn stored_model(store: &dyn WorkerStore, job_id: &str) -> Result<Network, RunError> {
    Ok(Network::from_document(&succeeded_model(store, job_id)?)?)
}

/// The closed loop a simulated dataset was recorded on, from its stored settings.
pub fn recorded_loop(meta: &crate::store::DatasetMeta) -> Result<Option<SimulationSpec>, String> {
    Ok(meta.simulation.as_ref().map(|s| s.spec.clone()))
}

/// Loads the job's data, trains (resuming from a checkpoint that fits) under the
/// supervisor's hook, and judges the result.
fn run_inner(
    store: &dyn WorkerStore,
    spec: &JobSpec,
    supervisor: &mut Supervisor<'_>,
) -> Result<RunOutcome, RunError> {
    let (meta, cols) = load(store, &spec.dataset_id)?;
    let column = |name| cols.get(name).ok_or(RunError::NoColumn(name));
    let (u, y) = (column("u")?, column("y")?);
    let other = match spec
        .instruments
        .as_ref()
        .and_then(|i| i.dataset_id.as_deref())
    {
        Some(id) => Some(load(store, id)?.1),
        None => None,
    };
    let raw = TrainingData {
        u,
        y,
        r: cols.get("r"),
        instrument_y: other.as_ref().and_then(|c| c.get("y")),
        experiments: &meta.experiment_samples,
    };
    let earlier = earlier_model(store, spec)?;
    let fitted = pipeline::fit(spec, meta.ts, earlier.as_ref(), &raw, supervisor)?;
    let rep = &fitted.report;
    let seconds = supervisor.finish(rep);
    if let Some(stopped) = supervisor.stopped(rep) {
        return Ok(stopped);
    }
    let trained = &fitted.trained;
    if !rep.cost_final.is_finite() || trained.params.iter().any(|v| !v.is_finite()) {
        return Err(RunError::Diverged);
    }
    let judging = Judging::load(store, spec, &meta, raw.r)?;
    let metrics = judging.metrics(spec, &fitted, &raw, seconds)?;
    Ok(RunOutcome::Succeeded(Box::new(JobResult {
        model: fitted.trained.to_document(),
        metrics,
    })))
}

/// The optimizer's hook for one run: counts iterations, reports progress at most every
/// `report_every`, saves a checkpoint every `save_every` and when shutdown stops the run,
/// and stops the run on cancellation, shutdown or a lost lease.
struct Supervisor<'a> {
    cancel: &'a AtomicBool,
    shutdown: &'a AtomicBool,
    report: &'a mut (dyn FnMut(JobProgress) -> bool + 'a),
    report_every: Duration,
    last_report: Instant,
    /// The checkpoint an earlier attempt saved, until [`Supervisor::start`] reads it.
    resume: Option<Vec<u8>>,
    save: &'a mut (dyn FnMut(&[u8]) -> bool + 'a),
    save_every: Duration,
    last_save: Instant,
    /// Training seconds of the earlier attempts that led to the checkpoint resumed.
    seconds_before: f64,
    started: Instant,
    /// The job was taken away (a write was fenced): the run stops and writes nothing more.
    fenced: bool,
    /// The job's iteration budget (`optimizer.max_iterations`), for the progress reports.
    max_iterations: usize,
}

impl<'a> Supervisor<'a> {
    fn new<'c: 'a>(
        cancel: &'a AtomicBool,
        shutdown: &'a AtomicBool,
        report_every: Duration,
        checkpoints: Checkpoints<'c>,
        report: &'a mut (dyn FnMut(JobProgress) -> bool + 'a),
        max_iterations: usize,
    ) -> Self {
        Self {
            cancel,
            shutdown,
            report,
            report_every,
            // The clocks start in `start`.
            last_report: Instant::now(),
            resume: checkpoints.resume,
            save: checkpoints.save,
            save_every: checkpoints.every,
            last_save: Instant::now(),
            seconds_before: 0.0,
            started: Instant::now(),
            fenced: false,
            max_iterations,
        }
    }

    /// Saves the state; false when the job was taken away.
    fn save_checkpoint(&mut self, st: &LmState) -> bool {
        let c = Checkpoint {
            lm: st.clone(),
            seconds: self.seconds_before + self.started.elapsed().as_secs_f64(),
        };
        match serde_json::to_vec(&c) {
            Ok(bytes) => (self.save)(&bytes),
            Err(e) => {
                tracing::error!(error = %e, "checkpoint does not serialize");
                true
            }
        }
    }

    /// After training: reports the final progress of a run that was not stopped, and books
    /// the training time. Returns the job's training seconds, earlier attempts included.
    fn finish(&mut self, rep: &LmReport) -> f64 {
        if !self.fenced && rep.termination != Termination::Cancelled {
            self.fenced = !(self.report)(JobProgress {
                iteration: rep.iterations,
                max_iterations: self.max_iterations,
                cost: Some(rep.cost_final),
            });
        }
        let seconds = self.started.elapsed().as_secs_f64();
        crate::telemetry::METRICS.add_training_seconds(seconds);
        self.seconds_before + seconds
    }

    /// How a run the hook stopped ends: back to the queue at shutdown or when the job was
    /// taken away, cancelled otherwise. None when the optimizer ended on its own.
    fn stopped(&self, rep: &LmReport) -> Option<RunOutcome> {
        if rep.termination != Termination::Cancelled && !self.fenced {
            None
        } else if self.shutdown.load(Ordering::Relaxed) || self.fenced {
            Some(RunOutcome::Interrupted)
        } else {
            Some(RunOutcome::Cancelled)
        }
    }
}

impl Supervision for Supervisor<'_> {
    /// Starts the clock and reports where training starts; returns the saved state to
    /// resume from, when there is one that fits `net`.
    fn start(&mut self, net: &Network) -> Option<LmState> {
        let resume = self
            .resume
            .take()
            .and_then(|bytes| fitting_checkpoint(&bytes, net));
        self.seconds_before = resume.as_ref().map_or(0.0, |c| c.seconds);
        self.started = Instant::now();
        self.last_report = Instant::now() - self.report_every;
        self.last_save = Instant::now();
        (self.report)(JobProgress {
            iteration: resume.as_ref().map_or(0, |c| c.lm.iterations),
            max_iterations: self.max_iterations,
            cost: resume.as_ref().map(|c| c.lm.cost),
        });
        resume.map(|c| c.lm)
    }

    /// The hook: called after every iteration with the optimizer's state.
    fn after_iteration(&mut self, p: &Progress, st: &LmState) -> ControlFlow<()> {
        crate::telemetry::METRICS
            .lm_iterations
            .fetch_add(1, Ordering::Relaxed);
        if self.last_report.elapsed() >= self.report_every {
            self.last_report = Instant::now();
            let progress = JobProgress {
                iteration: p.iteration,
                max_iterations: p.max_iterations,
                cost: Some(p.cost),
            };
            if !(self.report)(progress) {
                self.fenced = true;
                return ControlFlow::Break(());
            }
        }
        let stopping = self.shutdown.load(Ordering::Relaxed);
        // Saved periodically, and when shutdown stops the run here (it resumes exactly).
        if (stopping || self.last_save.elapsed() >= self.save_every) && st.termination.is_none() {
            self.last_save = Instant::now();
            if !self.save_checkpoint(st) {
                self.fenced = true;
                return ControlFlow::Break(());
            }
        }
        if self.cancel.load(Ordering::Relaxed) || stopping {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    }
}

/// The checkpoint to resume from, when it parses and fits `net`.
fn fitting_checkpoint(bytes: &[u8], net: &Network) -> Option<Checkpoint> {
    match serde_json::from_slice::<Checkpoint>(bytes) {
        Ok(c) if c.lm.params.len() == net.n_trainable() && c.lm.diag.len() == net.n_trainable() => {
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
    }
}

/// What a trained job is judged on besides its training data, as its spec names it: a
/// test set, a reference model, and the closed loop the data was recorded on.
struct Judging {
    /// The test dataset's columns (checked to hold u and y) and its experiments' samples.
    test: Option<(Columns, Vec<usize>)>,
    /// The validation dataset's, the same way.
    validation: Option<(Columns, Vec<usize>)>,
    reference: Option<Network>,
    /// The recorded loop and its noise-free reference r, m.
    closed_loop: Option<(ClosedLoop, Vec<f64>)>,
}

impl Judging {
    /// Loads them; `r` is the training dataset's reference, when recorded.
    fn load(
        store: &dyn WorkerStore,
        spec: &JobSpec,
        meta: &DatasetMeta,
        r: Option<&[f64]>,
    ) -> Result<Self, RunError> {
        let test = signals(
            store,
            spec.test_dataset_id.as_deref(),
            RunError::NoTestColumn,
        )?;
        let validation = signals(
            store,
            spec.validation_dataset_id.as_deref(),
            RunError::NoValidationColumn,
        )?;
        let reference = match (&spec.reference_model, &spec.reference_job_id) {
            (Some(doc), _) => Some(Network::from_document(doc)?),
            (None, Some(job)) => Some(stored_model(store, job)?),
            _ => None,
        };
        let closed_loop = match recorded_loop(meta).map_err(RunError::RecordedLoop)? {
            Some(sim) => {
                let cl = sim.closed_loop()?;
                // Repetitions replay the same reference: tracking runs it once.
                let first = meta.experiment_samples.first().copied();
                let reference = match r {
                    Some(r) => r[..first.unwrap_or(r.len()).min(r.len())].to_vec(),
                    None => sim.reference()?,
                };
                Some((cl, reference))
            }
            None => None,
        };
        Ok(Self {
            test,
            validation,
            reference,
            closed_loop,
        })
    }

    /// The metrics of the run `fitted` of `spec` on `raw`.
    fn metrics(
        &self,
        spec: &JobSpec,
        fitted: &Fitted,
        raw: &TrainingData,
        seconds: f64,
    ) -> Result<JobMetrics, PipelineError> {
        fn uy(s: &Option<(Columns, Vec<usize>)>) -> Option<(&[f64], &[f64], &[usize])> {
            s.as_ref().and_then(|(c, e)| {
                c.get("u")
                    .zip(c.get("y"))
                    .map(|(u, y)| (u, y, e.as_slice()))
            })
        }
        let judges = Judges {
            test: uy(&self.test),
            validation: uy(&self.validation),
            reference: self.reference.as_ref(),
            closed_loop: self.closed_loop.as_ref().map(|(cl, r)| (cl, r.as_slice())),
        };
        fitted.metrics(spec, raw, &judges, seconds)
    }
}

/// A judging dataset's columns, checked to hold u and y (`missing` names the one that does
/// not), and its experiments' samples; None without a dataset.
fn signals(
    store: &dyn WorkerStore,
    id: Option<&str>,
    missing: fn(&'static str) -> RunError,
) -> Result<Option<(Columns, Vec<usize>)>, RunError> {
    let Some(id) = id else { return Ok(None) };
    let (m, c) = load(store, id)?;
    for name in ["u", "y"] {
        c.get(name).ok_or_else(|| missing(name))?;
    }
    Ok(Some((c, m.experiment_samples)))
}
