//! A succeeded job's stored result: the typed [`JobResult`] written as JSON for the store,
//! and read back, parsed once, by [`succeeded_result`], the one reader: for the job's model
//! (an init or reference model of a later job, a model a request names by its job) and for
//! what the HTTP layer answers (`GET /v1/jobs/{id}/result`, the model's source code, the
//! job's figures).

use crate::nn::ModelDocument;
use crate::pipeline::spec::JobResult;
use crate::store::{JobRecord, JobStatus, JobStore, StoreError};

/// Why a job's model cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum JobModelError {
    /// The store failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// No job has this id.
    #[error("job {0} does not exist")]
    NoJob(String),
    /// The job has not succeeded (yet), so it has no model.
    #[error("job {job_id} is {}, it has no model", status.as_str())]
    NotSucceeded {
        /// The job.
        job_id: String,
        /// Its state.
        status: JobStatus,
        /// Why it failed, for a failed job.
        error: Option<String>,
    },
    /// The job succeeded but its result is missing.
    #[error("job {0} has no result")]
    NoResult(String),
    /// The stored result is not a [`JobResult`].
    #[error(transparent)]
    Corrupt(#[from] serde_json::Error),
}

/// The JSON a succeeded job's result is stored as (and `GET /v1/jobs/{id}/result` returns).
pub fn encode(result: &JobResult) -> serde_json::Value {
    serde_json::to_value(result).expect("a job result is plain data: it always serializes")
}

/// A succeeded job and its result, parsed into the typed [`JobResult`]: the one way to read
/// it. Errors say whether the job does not exist, has not succeeded (with a failed job's
/// error), or has a missing or unreadable result.
pub fn succeeded_result(
    store: &dyn JobStore,
    job_id: &str,
) -> Result<(JobRecord, JobResult), JobModelError> {
    let job = store
        .get_job(job_id)?
        .ok_or_else(|| JobModelError::NoJob(job_id.to_string()))?;
    if job.status != JobStatus::Succeeded {
        return Err(JobModelError::NotSucceeded {
            job_id: job_id.to_string(),
            status: job.status,
            error: job.error,
        });
    }
    let stored = store
        .get_result(job_id)?
        .ok_or_else(|| JobModelError::NoResult(job_id.to_string()))?;
    let result: JobResult = serde_json::from_value(stored)?;
    Ok((job, result))
}

/// The model a succeeded job stored (see [`succeeded_result`]), for the job runner and the
/// request's resolution alike.
pub fn succeeded_model(store: &dyn JobStore, job_id: &str) -> Result<ModelDocument, JobModelError> {
    Ok(succeeded_result(store, job_id)?.1.model)
}
