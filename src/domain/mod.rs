//! The domain layer between the HTTP API (and the command line) and the science: requests
//! are resolved against the store and checked into what the lower layers run — a
//! [`JobSpec`](crate::pipeline::spec::JobSpec), a study's write batch, a simulated
//! dataset — with every field error pointing into the request. Nothing here knows about
//! HTTP: errors are [`DomainError`]s, which the HTTP layer maps to problem documents.
//!
//! Nothing here writes either: operations return the store records to write (a
//! [`NewBatch`](crate::store::NewBatch), a [`NewDataset`](crate::store::NewDataset)), so the
//! caller decides when the write happens (the HTTP layer, only while the request is still
//! wanted).

pub mod datasets;
mod error;
pub mod jobs;
pub mod models;
pub mod simulations;
pub mod studies;
#[cfg(test)]
mod test_support;

pub use error::{BoxError, Context, DomainError, FieldError, FieldErrors};

use crate::store::{JobStatus, Store};

/// Jobs waiting for a worker (what `--max-queue` bounds).
pub fn queued_jobs(store: &dyn Store) -> Result<usize, DomainError> {
    Ok(store
        .count_jobs()?
        .into_iter()
        .find(|(s, _)| *s == JobStatus::Queued)
        .map_or(0, |(_, n)| n as usize))
}
