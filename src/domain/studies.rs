//! The paper's Monte-Carlo consistency study as jobs: planned into one write batch (a
//! noiseless dataset, a phi0 job fitted on it, and one job per (sigma, realization,
//! criterion) that waits for phi0 and starts from its model), and read back as rows, a
//! status and figures from the jobs' results.

use serde::Serialize;

use super::simulations::recorded;
use super::{DomainError, jobs::new_job, queued_jobs};
use crate::nn::{InputTransform, Network};
use crate::pipeline::spec::{JobMetrics, JobResult, JobSpec};
use crate::store::{JobStatus, NewBatch, NewDataset, NewStudy, Store, StudyRecord, new_id};
use crate::study::figures::{Figure, draw};
use crate::study::{Estimator, PlannedRun, Row, StudySpec};

/// Most samples one study may simulate over all its datasets (it is written in one
/// transaction, so it is held in memory at once: 1e7 samples x 4 columns = 320 MB).
pub const MAX_STUDY_SAMPLES: usize = 10_000_000;

/// The write batch of a study: every check first (with a cheap early refusal when the
/// queue is full), then the simulations (`still_wanted` is asked before each, so a request
/// given up on stops early), then datasets, phi0, the runs and the study record. The
/// batch re-checks the queue inside its transaction.
pub fn plan_study<E: From<DomainError>>(
    store: &dyn Store,
    spec: StudySpec,
    max_queue: usize,
    mut still_wanted: impl FnMut() -> Result<(), E>,
) -> Result<NewBatch, E> {
    let jobs = check_study(&spec, max_queue)?;
    let queued = queued_jobs(store)?;
    if queued + jobs > max_queue {
        return Err(DomainError::QueueFull {
            queued,
            adding: jobs,
            max_queue,
        }
        .into());
    }
    let id = new_id("study");
    let mut batch = NewBatch {
        max_queued: Some(max_queue),
        ..NewBatch::default()
    };
    // The noiseless set is also the test set.
    let clean_id = new_id("ds");
    let clean = dataset(&spec, 0.0, 0, 1, format!("{id} noiseless"))?;
    batch.datasets.push((clean_id.clone(), clean));
    let phi0_spec = spec.phi0_job(&clean_id);
    let phi0 = new_id("job");
    batch
        .jobs
        .push((phi0.clone(), new_job(&phi0_spec, None, Some(id.clone()))?));
    let mut run_datasets = Vec::new();
    let mut current: Option<((usize, usize), String)> = None;
    for run in &spec.runs() {
        let key = (run.sigma_index, run.realization);
        let ds_id = match &current {
            Some((k, ds)) if *k == key => ds.clone(),
            _ => {
                still_wanted()?;
                let seed = spec.noise_seed(run.sigma_index, run.realization);
                let name = format!("{id} sigma={} realization={}", run.sigma, run.realization);
                let ds_id = new_id("ds");
                run_datasets.push((
                    ds_id.clone(),
                    dataset(&spec, run.sigma, seed, spec.repetitions, name)?,
                ));
                current = Some((key, ds_id.clone()));
                ds_id
            }
        };
        let job = spec.job_for(run, &phi0_spec, &phi0, ds_id);
        let record = new_job(&job, Some(phi0.clone()), Some(id.clone()))?;
        batch.jobs.push((new_id("job"), record));
    }
    batch.datasets.extend(run_datasets);
    batch.study = Some(NewStudy {
        id,
        spec: serde_json::to_value(&spec).map_err(DomainError::from)?,
        phi0_job_id: phi0,
        test_dataset_id: clean_id,
    });
    Ok(batch)
}

/// Checks a study before anything runs; returns its number of jobs (phi0 and the runs).
fn check_study(spec: &StudySpec, max_queue: usize) -> Result<usize, DomainError> {
    spec.validate().map_err(|(f, r)| DomainError::field(f, r))?;
    let sim = |e| DomainError::from(e).under("/simulation");
    spec.simulation.closed_loop().map_err(sim)?;
    let n = spec.simulation.reference().map_err(sim)?.len();
    let net = Network::new(
        spec.simulation.ts,
        spec.model.lags,
        &InputTransform::Derivative,
        &spec.model.hidden,
    )
    .map_err(|e| DomainError::from(e).under("/model"))?;
    if n <= net.lags + 1 {
        return Err(DomainError::field(
            "/simulation/reference",
            format!("{n} samples is too few for {} lags", net.lags),
        ));
    }
    let jobs = spec.runs().len() + 1;
    if jobs > max_queue {
        // Waiting would not help: say so instead of 429.
        return Err(DomainError::field(
            "/realizations",
            format!(
                "the study is {jobs} jobs (phi0 and the runs); the queue holds at most {max_queue} (--max-queue)"
            ),
        ));
    }
    let datasets = spec.sigmas.len() * spec.realizations + 1;
    let each = n.saturating_mul(spec.repetitions);
    if datasets.saturating_mul(each) > MAX_STUDY_SAMPLES {
        return Err(DomainError::field(
            "/realizations",
            format!(
                "the study simulates {datasets} datasets of {each} samples ({} repetitions); at most {MAX_STUDY_SAMPLES} samples in all",
                spec.repetitions
            ),
        ));
    }
    Ok(jobs)
}

/// One dataset of the study: its experiment at noise level `sigma` (N) with noise `seed`,
/// repeated `p` times (the noiseless test set is one experiment).
fn dataset(
    spec: &StudySpec,
    sigma: f64,
    seed: u64,
    p: usize,
    name: String,
) -> Result<NewDataset, DomainError> {
    let sim = spec.simulation_for(sigma, seed);
    let (signals, lengths) = sim
        .run_repeated(p)
        .map_err(|e| DomainError::from(e).under("/simulation"))?;
    let mut ds = recorded(Some(name), sim, None, signals);
    if p > 1 {
        ds.experiment_samples = lengths;
    }
    Ok(ds)
}

/// Where a study stands, from its jobs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum StudyStatus {
    /// No job has started.
    Queued,
    /// Some jobs have started or finished.
    Running,
    /// Every job succeeded.
    Succeeded,
    /// phi0 failed, or every job ended and some did not succeed.
    Failed,
    /// A user cancelled it.
    Cancelled,
}

/// What a study's jobs say about it.
#[derive(Debug)]
pub struct StudyState {
    /// The study request, defaults filled in.
    pub spec: StudySpec,
    /// One row per run, in plan order.
    pub rows: Vec<Row>,
    /// Where it stands.
    pub status: StudyStatus,
    /// Jobs in a final state.
    pub done: usize,
    /// All its jobs (phi0 included).
    pub total: usize,
    /// phi0's metrics, once it has succeeded.
    pub phi0: Option<JobMetrics>,
}

/// A stored study; [`DomainError::NotFound`] when there is none.
pub fn get_study(store: &dyn Store, id: &str) -> Result<StudyRecord, DomainError> {
    store
        .get_study(id)?
        .ok_or_else(|| DomainError::NotFound(format!("study {id}")))
}

/// Rows, status and phi0's metrics, from the study's jobs.
pub fn study_state(store: &dyn Store, study: &StudyRecord) -> Result<StudyState, DomainError> {
    let spec: StudySpec = serde_json::from_value(study.spec.clone())?;
    let jobs = store.study_jobs(&study.id)?;
    let total = jobs.len();
    let done = jobs.iter().filter(|(j, _)| j.status.is_final()).count();
    let mut rows = Vec::new();
    let mut phi0 = None;
    let mut phi0_status = JobStatus::Queued;
    for (job, result) in &jobs {
        let metrics = result
            .as_ref()
            .and_then(|r| serde_json::from_value::<JobResult>(r.clone()).ok())
            .map(|r| r.metrics);
        let js: JobSpec = serde_json::from_value(job.spec.clone())?;
        match js.study_run {
            None => {
                phi0_status = job.status;
                phi0 = metrics.clone();
            }
            Some(run) => {
                let planned = PlannedRun {
                    sigma_index: run.sigma_index,
                    sigma: run.sigma,
                    realization: run.realization,
                    criterion: Estimator::of(&js),
                };
                let status = job.status.as_str();
                rows.push(Row::new(
                    &planned,
                    Some(job.id.clone()),
                    status,
                    metrics.as_ref(),
                ));
            }
        }
    }
    let statuses: Vec<JobStatus> = jobs.iter().map(|(j, _)| j.status).collect();
    Ok(StudyState {
        spec,
        rows,
        status: status(study.cancelled, phi0_status, &statuses),
        done,
        total,
        phi0,
    })
}

/// A study's status from its jobs' statuses (phi0's among them).
fn status(cancelled: bool, phi0: JobStatus, jobs: &[JobStatus]) -> StudyStatus {
    let done = jobs.iter().filter(|s| s.is_final()).count();
    if cancelled {
        StudyStatus::Cancelled
    } else if matches!(phi0, JobStatus::Failed | JobStatus::Cancelled) {
        StudyStatus::Failed
    } else if done == jobs.len() {
        if jobs.iter().all(|s| *s == JobStatus::Succeeded) {
            StudyStatus::Succeeded
        } else {
            StudyStatus::Failed
        }
    } else if done > 0 || jobs.contains(&JobStatus::Running) {
        StudyStatus::Running
    } else {
        StudyStatus::Queued
    }
}

/// One figure of a study as SVG, with phi0's value of its quantity as a line.
pub fn figure(store: &dyn Store, id: &str, fig: Figure) -> Result<String, DomainError> {
    let study = get_study(store, id)?;
    let state = study_state(store, &study)?;
    let phi0 = state.phi0.as_ref().and_then(|m| fig.phi0_value(m));
    draw(fig, &state.spec, &state.rows, phi0).map_err(DomainError::internal)
}

#[cfg(test)]
mod tests;
