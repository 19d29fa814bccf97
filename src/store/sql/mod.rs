//! The one SQL skeleton both backends share: every table's queries, the batch write, the
//! claim and the migration runner, written once over a small per-backend [`Backend`] (how
//! it opens a transaction, locks, and announces the queue) and [`Sql`] (how it runs one
//! statement). Statements are written with PostgreSQL's `$N` placeholders; a backend
//! rewrites them to its own. Values cross as [`Param`]s and come back as one [`Row`] type
//! for every backend, so each record is read by one function.
//!
//! A backend keeps only what differs: its driver, its dialect ([`Dialect`]), its locking
//! (SQLite: one connection and `BEGIN IMMEDIATE`; PostgreSQL: row locks, advisory locks,
//! `SKIP LOCKED`) and PostgreSQL's `NOTIFY`. A new table (e.g. the API keys to come) is a
//! module of queries here, a capability trait in [`super`] with its blanket impl below, and
//! one migration step in each backend's `migrations/`: the step is the only per-backend part.

pub(super) mod datasets;
pub(super) mod idempotency;
pub(super) mod jobs;
pub(super) mod migrations;
mod row;
pub(super) mod studies;

pub(super) use row::{Param, Row, Value};

use std::sync::Arc;

use super::{
    Batch, BatchStore, CancelOutcome, Clock, Columns, DatasetMeta, DatasetStore, DeleteOutcome,
    IdempotencyState, IdempotencyStore, JobEnd, JobProgress, JobQueue, JobRecord, JobStatus,
    JobStore, JobWithResult, LeasePolicy, NewBatch, QueueWatch, StoreError, StoreResult,
    StoredResponse, StudyRecord, StudyStore, Wake, timestamp,
};

/// The SQL text that differs between backends, as fragments the shared statements splice in.
pub(crate) struct Dialect {
    /// Ends the claim's `SELECT` of the next runnable job (aliased `j`): PostgreSQL locks
    /// the row and skips rows other claims hold; SQLite's write lock already excludes them.
    pub claim_lock: &'static str,
    /// Ends a `SELECT` of one row the transaction goes on to change, so no other
    /// transaction changes it meanwhile (PostgreSQL's `FOR UPDATE`; nothing on SQLite).
    pub row_lock: &'static str,
    /// A condition on a `jobs` row: its `uses` (a JSON array of dataset ids) holds `$3`.
    pub uses_dataset: &'static str,
}

/// Who claims jobs through a store, and how: the same settings for every backend.
pub(crate) struct Claimant {
    /// The clock leases and key ages are measured by.
    pub clock: Arc<dyn Clock>,
    /// Lease length and attempt limit.
    pub leases: LeasePolicy,
    /// The name recorded on the jobs this store's workers claim (`--instance-name`).
    pub instance: String,
}

/// A connection or an open transaction of one backend: runs one statement at a time.
pub(crate) trait Sql {
    /// The backend's SQL fragments.
    fn dialect(&self) -> &'static Dialect;
    /// Runs one statement with `$N` placeholders; the rows it changed.
    fn execute(&mut self, sql: &str, params: &[Param<'_>]) -> StoreResult<u64>;
    /// Runs one query (or a statement with `RETURNING`); its rows.
    fn query(&mut self, sql: &str, params: &[Param<'_>]) -> StoreResult<Vec<Row>>;
    /// Runs several statements without parameters (a migration step).
    fn batch(&mut self, sql: &str) -> StoreResult<()>;

    /// The first row of a query, if any.
    fn query_opt(&mut self, sql: &str, params: &[Param<'_>]) -> StoreResult<Option<Row>> {
        Ok(self.query(sql, params)?.into_iter().next())
    }
}

/// What a backend provides so the shared skeleton can serve every capability of the
/// store: its transactions, its clock and leases, and the hooks where backends differ.
/// Every type implementing it is a full [`Store`](super::Store).
pub(crate) trait Backend: Send + Sync + 'static {
    /// Runs `f` in one transaction, committed when it returns `Ok` and rolled back when it
    /// fails. SQLite takes the write lock at once, so what `f` reads cannot change before it
    /// writes; PostgreSQL locks rows as the statements reach them.
    fn transaction<T>(&self, f: impl FnOnce(&mut dyn Sql) -> StoreResult<T>) -> StoreResult<T>;
    /// Runs `f` on a connection, each statement its own transaction.
    fn single<T>(&self, f: impl FnOnce(&mut dyn Sql) -> StoreResult<T>) -> StoreResult<T>;
    /// Runs the reads of `f` on one consistent view (a concurrent delete shows all of what
    /// it removes or none). SQLite: its one connection, which no one else writes meanwhile.
    fn snapshot<T>(&self, f: impl FnOnce(&mut dyn Sql) -> StoreResult<T>) -> StoreResult<T> {
        self.single(f)
    }
    /// Runs a claim: `sweep` (fail the jobs that can no longer run), then `take` (lease the
    /// next runnable job) in a transaction. By default both in one transaction.
    fn claim<T>(
        &self,
        sweep: impl FnOnce(&mut dyn Sql) -> StoreResult<()>,
        take: impl FnOnce(&mut dyn Sql) -> StoreResult<T>,
    ) -> StoreResult<T> {
        self.transaction(|tx| {
            sweep(tx)?;
            take(tx)
        })
    }

    /// Who claims, and the clock and leases claims are made by.
    fn claimant(&self) -> &Claimant;
    /// On a shared store, the instance whose leftovers (running jobs, keys in flight) a
    /// restart takes back, and the owner recorded on the keys it reserves; `None` when one
    /// process owns the store, so at a restart every leftover is its own.
    fn owner(&self) -> Option<&str>;

    /// Called in a batch that checks the queue limit, before it counts: serializes such
    /// batches where the transaction alone does not (PostgreSQL).
    fn lock_queue_limit(&self, _tx: &mut dyn Sql) -> StoreResult<()> {
        Ok(())
    }
    /// Tells other instances, in `tx`, that a job may have become claimable.
    fn announce(&self, _tx: &mut dyn Sql) -> StoreResult<()> {
        Ok(())
    }
    /// Tells other instances, in `tx`, that job `id` succeeded, if jobs wait for it.
    fn announce_dependants(&self, _tx: &mut dyn Sql, _id: &str) -> StoreResult<()> {
        Ok(())
    }
    /// See [`JobQueue::watch_queue`]; `None` by default.
    fn watch_queue(&self, _wake: Wake) -> Option<QueueWatch> {
        None
    }
}

impl<B: Backend> BatchStore for B {
    fn write_batch(&self, batch: NewBatch) -> StoreResult<Batch> {
        self.transaction(|tx| {
            if let Some(max) = batch.max_queued {
                self.lock_queue_limit(tx)?;
                let queued = jobs::count_queued(tx)?;
                if queued + batch.jobs.len() > max {
                    return Err(StoreError::QueueFull {
                        queued,
                        adding: batch.jobs.len(),
                        max,
                    });
                }
            }
            let created_at = timestamp();
            let datasets = batch
                .datasets
                .into_iter()
                .map(|(id, ds)| datasets::insert(tx, id, ds, &created_at))
                .collect::<StoreResult<Vec<_>>>()?;
            let jobs = batch
                .jobs
                .into_iter()
                .map(|(id, job)| jobs::insert(tx, id, job, &created_at))
                .collect::<StoreResult<Vec<_>>>()?;
            let study = batch
                .study
                .map(|st| studies::insert(tx, st, &created_at))
                .transpose()?;
            if !jobs.is_empty() {
                self.announce(tx)?;
            }
            Ok(Batch {
                datasets,
                jobs,
                study,
            })
        })
    }
}

impl<B: Backend> DatasetStore for B {
    fn get_dataset(&self, id: &str) -> StoreResult<Option<DatasetMeta>> {
        self.single(|c| datasets::get(c, id))
    }

    fn get_columns(&self, id: &str) -> StoreResult<Option<Columns>> {
        self.snapshot(|c| datasets::columns(c, id))
    }

    fn list_datasets(&self, after: Option<&str>, limit: usize) -> StoreResult<Vec<DatasetMeta>> {
        self.single(|c| datasets::list(c, after, limit))
    }

    fn delete_dataset(&self, id: &str) -> StoreResult<DeleteOutcome> {
        self.transaction(|tx| datasets::delete(tx, id))
    }
}

impl<B: Backend> JobStore for B {
    fn get_job(&self, id: &str) -> StoreResult<Option<JobRecord>> {
        self.single(|c| jobs::get(c, id))
    }

    fn list_jobs(&self, after: Option<&str>, limit: usize) -> StoreResult<Vec<JobRecord>> {
        self.single(|c| jobs::list(c, after, limit))
    }

    fn get_result(&self, id: &str) -> StoreResult<Option<serde_json::Value>> {
        self.single(|c| jobs::result(c, id))
    }
}

impl<B: Backend> JobQueue for B {
    fn claim_next(&self) -> StoreResult<Option<JobRecord>> {
        let who = self.claimant();
        let (now_ms, leases) = (who.clock.now_ms(), who.leases);
        self.claim(
            |c| jobs::fail_unrunnable(c, now_ms, leases.max_attempts),
            |tx| jobs::take_next(tx, now_ms + leases.lease_ms, now_ms, &who.instance),
        )
    }

    fn update_progress(&self, id: &str, attempt: u32, p: JobProgress) -> StoreResult<bool> {
        let who = self.claimant();
        let lease_until = who.clock.now_ms() + who.leases.lease_ms;
        self.single(|c| jobs::update_progress(c, id, attempt, p, lease_until))
    }

    fn finish_job(&self, id: &str, attempt: u32, end: JobEnd<'_>) -> StoreResult<bool> {
        if end.status != JobStatus::Succeeded {
            // Nothing can start from a job that failed or was cancelled: nothing to announce.
            return self.single(|c| jobs::finish(c, id, attempt, end));
        }
        self.transaction(|tx| {
            let done = jobs::finish(tx, id, attempt, end)?;
            if done {
                // The jobs that start from this one, if any, can run now.
                self.announce_dependants(tx, id)?;
            }
            Ok(done)
        })
    }

    fn save_checkpoint(&self, id: &str, attempt: u32, state: &[u8]) -> StoreResult<bool> {
        self.single(|c| jobs::save_checkpoint(c, id, attempt, state))
    }

    fn get_checkpoint(&self, id: &str) -> StoreResult<Option<Vec<u8>>> {
        self.single(|c| jobs::checkpoint(c, id))
    }

    fn release_job(&self, id: &str, attempt: u32) -> StoreResult<bool> {
        self.transaction(|tx| {
            let released = jobs::release(tx, id, attempt)?;
            if released {
                self.announce(tx)?;
            }
            Ok(released)
        })
    }

    fn request_cancel(&self, id: &str) -> StoreResult<CancelOutcome> {
        self.transaction(|tx| jobs::request_cancel(tx, id))
    }

    fn requeue_running(&self) -> StoreResult<usize> {
        self.transaction(|tx| {
            let n = jobs::requeue_running(tx, self.owner())?;
            if n > 0 {
                self.announce(tx)?;
            }
            Ok(n)
        })
    }

    fn count_jobs(&self) -> StoreResult<Vec<(JobStatus, u64)>> {
        self.single(jobs::count_by_status)
    }

    fn watch_queue(&self, wake: Wake) -> Option<QueueWatch> {
        Backend::watch_queue(self, wake)
    }
}

impl<B: Backend> StudyStore for B {
    fn get_study(&self, id: &str) -> StoreResult<Option<StudyRecord>> {
        self.single(|c| studies::get(c, id))
    }

    fn study_jobs(&self, id: &str) -> StoreResult<Vec<JobWithResult>> {
        self.single(|c| jobs::of_study(c, id))
    }

    fn cancel_study(&self, id: &str) -> StoreResult<Vec<String>> {
        self.transaction(|tx| studies::cancel(tx, id))
    }
}

impl<B: Backend> IdempotencyStore for B {
    fn idempotency_begin(
        &self,
        key: &str,
        scope: &str,
        hash: &str,
    ) -> StoreResult<IdempotencyState> {
        let now_ms = self.claimant().clock.now_ms();
        self.transaction(|tx| idempotency::begin(tx, now_ms, self.owner(), [key, scope, hash]))
    }

    fn idempotency_finish(&self, key: &str, scope: &str, resp: &StoredResponse) -> StoreResult<()> {
        self.single(|c| idempotency::finish(c, key, scope, resp))
    }

    fn idempotency_abort(&self, key: &str, scope: &str) -> StoreResult<()> {
        self.single(|c| idempotency::abort(c, key, scope))
    }
}
