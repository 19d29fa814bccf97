//! Persistence: datasets (as compact binary columns), jobs (spec, status, progress,
//! attempt, timestamps, result), studies and idempotency keys, behind a [`Store`] trait so
//! several backends serve one API. [`sqlite::SqliteStore`] is the embedded default (one
//! process owns a data folder); [`postgres::PgStore`] is the shared store that several
//! instances use at once.
//!
//! The store's capabilities are small traits, so each part of the service holds only what
//! it uses: [`BatchStore`] (what a request creates, in one transaction), [`DatasetStore`],
//! [`JobStore`] (reading jobs), [`JobQueue`] (claims, fenced writes, the queue's wake-ups),
//! [`StudyStore`] and [`IdempotencyStore`]. [`Store`] is all of them (the HTTP state);
//! [`WorkerStore`] is what the worker pool holds.
//!
//! What every backend shares lives here: the records, how values are encoded for storage
//! ([`codec`]), time and leases ([`Clock`], [`LeasePolicy`]), the traits, and the SQL
//! skeleton (`sql`: every query, the batch write, the claim, the migration runner) that
//! serves all of them over a small per-backend transaction trait. A backend holds only its
//! schema steps, its driver and what its dialect and locking need.

pub mod codec;
#[cfg(test)]
mod conformance;
mod lease;
pub mod postgres;
mod records;
mod sql;
pub mod sqlite;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

pub use lease::{Clock, LeasePolicy, SystemClock, timestamp};
pub use records::*;

/// Errors of the storage layer: always a server-side problem (logged, answered 500).
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// SQLite said no.
    #[error("sqlite: {0}")]
    Sqlite(#[from] rusqlite::Error),
    /// PostgreSQL refused a query (a bug or a schema problem, not an outage).
    #[error("postgres: {0}")]
    Postgres(::postgres::Error),
    /// The database cannot be reached now (down, restarting, out of connections): the
    /// request may be retried later. Answered 503.
    #[error("database unavailable: {0}")]
    Unavailable(String),
    /// A stored JSON document did not parse.
    #[error("stored json: {0}")]
    Json(#[from] serde_json::Error),
    /// A stored value is not what the schema promises.
    #[error("corrupt record: {0}")]
    Corrupt(String),
    /// The data folder could not be created.
    #[error("cannot create {}: {source}", path.display())]
    CreateDir {
        /// The folder.
        path: std::path::PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The store was migrated by a newer build: its schema has a step this build lacks.
    #[error(
        "the store has schema migration {0}, which this build does not know (made by newer code?)"
    )]
    UnknownMigration(i64),
    /// A batch would push the queue past its limit; nothing of it was written.
    #[error("{queued} jobs are queued; {adding} more would exceed the limit of {max}")]
    QueueFull {
        /// Jobs queued when the batch was refused.
        queued: usize,
        /// Jobs the batch would have added.
        adding: usize,
        /// The limit (`--max-queue`).
        max: usize,
    },
}

impl From<::postgres::Error> for StoreError {
    fn from(e: ::postgres::Error) -> Self {
        if postgres::is_unavailable(&e) {
            let cause = std::error::Error::source(&e).map(|s| format!(": {s}"));
            StoreError::Unavailable(format!("{e}{}", cause.unwrap_or_default()))
        } else {
            StoreError::Postgres(e)
        }
    }
}

/// Result of a store call.
pub type StoreResult<T> = Result<T, StoreError>;

/// What a worker pool hands a shared store to be woken by: called whenever a job may have
/// become claimable through another process.
pub type Wake = Box<dyn Fn() + Send + Sync>;

/// A running watch of the shared queue (see [`JobQueue::watch_queue`]): a thread of its own
/// that calls the pool's [`Wake`]. Dropping it stops the thread at its next look at the
/// flag (within [`QueueWatch::POLL`] while it listens, after the connection attempt under
/// way while it reconnects); it is not waited for, and calls `Wake` no more.
pub struct QueueWatch {
    stop: Arc<AtomicBool>,
}

impl QueueWatch {
    /// How long the watching thread blocks at most before it looks at its stop flag, and
    /// how long it waits before connecting again after a lost connection or a failed try.
    pub const POLL: Duration = Duration::from_secs(1);

    /// A watch that ends when `stop` is set (by dropping the watch).
    pub(crate) fn new(stop: Arc<AtomicBool>) -> Self {
        Self { stop }
    }
}

impl Drop for QueueWatch {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
    }
}

/// Writes what one request creates — datasets, jobs, perhaps a study — in one transaction.
/// The one way anything is inserted, so the queue limit and the all-or-nothing rule hold for
/// single inserts too.
pub trait BatchStore: Send + Sync + 'static {
    /// Writes a batch in one transaction (see [`NewBatch`]).
    fn write_batch(&self, batch: NewBatch) -> StoreResult<Batch>;
    /// Stores a dataset and its columns atomically.
    fn insert_dataset(&self, ds: NewDataset) -> StoreResult<DatasetMeta> {
        let batch = self.write_batch(NewBatch {
            datasets: vec![(new_id("ds"), ds)],
            ..NewBatch::default()
        })?;
        batch
            .datasets
            .into_iter()
            .next()
            .ok_or_else(|| StoreError::Corrupt("a written batch lost its dataset".into()))
    }
    /// Enqueues a job.
    fn insert_job(&self, job: NewJob) -> StoreResult<JobRecord> {
        let batch = self.write_batch(NewBatch {
            jobs: vec![(new_id("job"), job)],
            ..NewBatch::default()
        })?;
        batch
            .jobs
            .into_iter()
            .next()
            .ok_or_else(|| StoreError::Corrupt("a written batch lost its job".into()))
    }
}

/// Reading and deleting datasets (they are written by [`BatchStore::write_batch`]).
pub trait DatasetStore: Send + Sync + 'static {
    /// Metadata of one dataset.
    fn get_dataset(&self, id: &str) -> StoreResult<Option<DatasetMeta>>;
    /// All columns of one dataset, in the stored order.
    fn get_columns(&self, id: &str) -> StoreResult<Option<Columns>>;
    /// Datasets in creation order, after the dataset `after` (cursor), at most `limit`.
    fn list_datasets(&self, after: Option<&str>, limit: usize) -> StoreResult<Vec<DatasetMeta>>;
    /// Deletes a dataset unless an unfinished job uses it.
    fn delete_dataset(&self, id: &str) -> StoreResult<DeleteOutcome>;
}

/// Reading jobs as they are: what the API shows and what a later job starts from (a
/// succeeded job's result). Apart from [`JobQueue`] because readers that never claim or
/// write a job (the HTTP views, model look-ups) need only this.
pub trait JobStore: Send + Sync + 'static {
    /// One job.
    fn get_job(&self, id: &str) -> StoreResult<Option<JobRecord>>;
    /// Jobs in creation order after the cursor.
    fn list_jobs(&self, after: Option<&str>, limit: usize) -> StoreResult<Vec<JobRecord>>;
    /// The stored result document of a finished job.
    fn get_result(&self, id: &str) -> StoreResult<Option<serde_json::Value>>;
}

/// The queue's life cycle: claiming a job under a lease, writes fenced by the attempt
/// claimed (progress, checkpoints, the end), giving jobs back, cancelling, and the wake-ups
/// of a shared queue.
pub trait JobQueue: Send + Sync + 'static {
    /// Takes the oldest queued job: marks it running, bumps its attempt, stamps started_at.
    fn claim_next(&self) -> StoreResult<Option<JobRecord>>;
    /// Records progress of a running job; false when the job is no longer this attempt's
    /// (it was taken over, cancelled or finished), so the worker must not write.
    fn update_progress(&self, id: &str, attempt: u32, progress: JobProgress) -> StoreResult<bool>;
    /// Moves a running job to a final state with its result or error; false when fenced
    /// out as in [`JobQueue::update_progress`].
    fn finish_job(&self, id: &str, attempt: u32, end: JobEnd<'_>) -> StoreResult<bool>;
    /// Saves a running job's optimizer state (an opaque document) so a later attempt resumes
    /// from it instead of from the start; false when fenced out. Cleared when the job ends.
    fn save_checkpoint(&self, id: &str, attempt: u32, state: &[u8]) -> StoreResult<bool>;
    /// The last optimizer state saved for a job.
    fn get_checkpoint(&self, id: &str) -> StoreResult<Option<Vec<u8>>>;
    /// Gives a running job back to the queue (shutdown); false when fenced out.
    fn release_job(&self, id: &str, attempt: u32) -> StoreResult<bool>;
    /// Cancels a queued job at once, flags a running one.
    fn request_cancel(&self, id: &str) -> StoreResult<CancelOutcome>;
    /// At start-up: jobs left running by this instance's previous process go back to the
    /// queue. SQLite (one process per folder): every running job. PostgreSQL (shared): only
    /// those claimed under this instance's name; other instances' jobs come back by lease
    /// expiry alone.
    fn requeue_running(&self) -> StoreResult<usize>;
    /// Number of jobs in each state.
    fn count_jobs(&self) -> StoreResult<Vec<(JobStatus, u64)>>;
    /// Starts calling `wake` whenever another process may have made a job claimable (queued
    /// one, ended one that others wait for, gave one back), so idle workers start it at once
    /// instead of at their next poll (up to a second later). `None`: the backend has no such
    /// signal (SQLite: one process owns the folder, and its own pool wakes itself).
    fn watch_queue(&self, wake: Wake) -> Option<QueueWatch>;
}

/// Monte-Carlo studies (written by [`BatchStore::write_batch`]; their runs are jobs).
pub trait StudyStore: Send + Sync + 'static {
    /// One study.
    fn get_study(&self, id: &str) -> StoreResult<Option<StudyRecord>>;
    /// The jobs of a study in creation order, with their results.
    fn study_jobs(&self, id: &str) -> StoreResult<Vec<JobWithResult>>;
    /// Cancels a study: its queued jobs at once, its running ones by flag (returned).
    fn cancel_study(&self, id: &str) -> StoreResult<Vec<String>>;
}

/// The `Idempotency-Key`s of write requests and the answers kept for their retries.
pub trait IdempotencyStore: Send + Sync + 'static {
    /// Looks up (and, if unseen, reserves) an idempotency key for a request scope
    /// (`METHOD path`) and body hash; keys older than 24 h are forgotten.
    fn idempotency_begin(
        &self,
        key: &str,
        scope: &str,
        hash: &str,
    ) -> StoreResult<IdempotencyState>;
    /// Stores the answer for a reserved key.
    fn idempotency_finish(&self, key: &str, scope: &str, resp: &StoredResponse) -> StoreResult<()>;
    /// Releases a reserved key without an answer (the request failed on the server side).
    fn idempotency_abort(&self, key: &str, scope: &str) -> StoreResult<()>;
}

/// What the worker pool holds: the queue it claims from and writes to, and the reads a job
/// trains from (its datasets, the stored models of the jobs it starts from or is judged
/// against). Not batches, studies or idempotency keys. Implemented for every such type.
pub trait WorkerStore: JobQueue + JobStore + DatasetStore {}

impl<T: JobQueue + JobStore + DatasetStore> WorkerStore for T {}

/// Every capability at once: what the HTTP state holds. Implementations must be safe to
/// call from many threads; every write is one transaction. Implemented for every type that
/// has all the capabilities; a `&dyn Store` coerces to each capability's `&dyn`.
pub trait Store: WorkerStore + BatchStore + StudyStore + IdempotencyStore {}

impl<T: WorkerStore + BatchStore + StudyStore + IdempotencyStore> Store for T {}
