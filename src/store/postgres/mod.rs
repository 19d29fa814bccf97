//! The shared store: PostgreSQL, for several ivnn instances serving one API and sharing
//! one job queue. The schema is the numbered SQL steps of `migrations/`, applied at start
//! under an advisory lock; each table's queries live in a module of their own, as for
//! SQLite, and [`PgStore`] holds the connection pool and hands each call to them.
//!
//! Driver: the synchronous `postgres` crate with an `r2d2` pool. The [`Store`] trait is
//! synchronous and is called from `tokio::task::spawn_blocking` (HTTP handlers) and from
//! the workers' plain OS threads; a blocking client fits both without a runtime handle
//! (an async driver would need `Handle::block_on`, which the worker threads have no runtime
//! for). Each pooled `postgres::Client` drives its connection on a private current-thread
//! runtime, which is allowed on these threads because none of them is inside an async
//! task. A call waits at most [`CHECKOUT_TIMEOUT`] for a connection; a database that cannot
//! be reached is [`StoreError::Unavailable`], which the API answers 503.
//!
//! Several instances: a claim takes the oldest runnable job with `FOR UPDATE SKIP LOCKED`
//! (claims of other instances skip the row instead of waiting on it) and leases it with
//! the next attempt, so the lease and the fencing by attempt work across processes. A
//! restarting instance requeues only the jobs its own name claimed: another live instance's
//! jobs come back by lease expiry alone.

mod datasets;
mod idempotency;
mod jobs;
mod migrations;
mod queue_watch;
mod studies;

use std::sync::Arc;
use std::time::Duration;

use postgres::NoTls;
use r2d2_postgres::PostgresConnectionManager;

use super::{
    Batch, CancelOutcome, Clock, Columns, DatasetMeta, DeleteOutcome, IdempotencyState,
    JobProgress, JobRecord, JobStatus, JobWithResult, LeasePolicy, NewBatch, QueueWatch, Store,
    StoreError, StoreResult, StoredResponse, StudyRecord, Wake, timestamp,
};

/// The longest a store call waits for a pooled connection (or for a new one to be
/// made) before it reports the database unavailable.
pub const CHECKOUT_TIMEOUT: Duration = Duration::from_secs(3);

/// How a [`PgStore`] connects.
#[derive(Debug, Clone)]
pub struct PgOptions {
    /// `postgres://user@host:port/database` (libpq URL or key=value form).
    pub url: String,
    /// Most connections this instance holds open.
    pub pool_size: u32,
    /// The schema the tables live in (created if missing); `None`: `public`.
    pub schema: Option<String>,
    /// The name this instance gives the jobs it claims (`--instance-name`).
    pub instance: String,
}

/// PostgreSQL-backed [`Store`], safe to share among many instances.
pub struct PgStore {
    pool: r2d2::Pool<PostgresConnectionManager<NoTls>>,
    clock: Arc<dyn Clock>,
    leases: LeasePolicy,
    instance: String,
    /// How to connect (the queue watch holds a connection of its own, outside the pool).
    config: postgres::Config,
    /// The schema the tables live in: the payload of the queue's notifications.
    schema: String,
}

/// A pooled connection.
type Conn = r2d2::PooledConnection<PostgresConnectionManager<NoTls>>;

/// Whether `s` is a schema name used unquoted-safe: lowercase letters, digits and `_`,
/// not starting with a digit, at most 63 bytes (PostgreSQL's identifier limit).
pub fn valid_schema(s: &str) -> bool {
    !s.is_empty()
        && s.len() <= 63
        && !s.starts_with(|c: char| c.is_ascii_digit())
        && s.bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_')
}

impl PgStore {
    /// Connects (failing at once, with the reason, when the database cannot be reached),
    /// migrates the schema and marks the idempotency keys this instance's previous process
    /// left in flight as interrupted.
    pub fn connect(
        opts: &PgOptions,
        clock: Arc<dyn Clock>,
        leases: LeasePolicy,
    ) -> StoreResult<Self> {
        let schema = opts.schema.clone().unwrap_or_else(|| "public".into());
        if !valid_schema(&schema) {
            return Err(StoreError::Corrupt(format!(
                "schema name {schema:?}: use lowercase letters, digits and _"
            )));
        }
        let mut config: postgres::Config = opts
            .url
            .parse()
            .map_err(|e| StoreError::Unavailable(format!("database url: {e}")))?;
        config.connect_timeout(CHECKOUT_TIMEOUT);
        if opts.schema.is_some() {
            config.options(&format!("-csearch_path={schema}"));
        }
        // The first connection is made here, so an unreachable database is an error now.
        let mut first = config.connect(NoTls)?;
        migrations::migrate(&mut first, &schema)?;
        idempotency::interrupt_in_flight(&mut first, &opts.instance)?;
        drop(first);
        let pool = r2d2::Pool::builder()
            .max_size(opts.pool_size.max(1))
            .min_idle(Some(1))
            .connection_timeout(CHECKOUT_TIMEOUT)
            .error_handler(Box::new(r2d2::LoggingErrorHandler))
            .build_unchecked(PostgresConnectionManager::new(config.clone(), NoTls));
        Ok(Self {
            pool,
            clock,
            leases,
            instance: opts.instance.clone(),
            config,
            schema,
        })
    }

    fn conn(&self) -> StoreResult<Conn> {
        self.pool
            .get()
            .map_err(|e| StoreError::Unavailable(format!("no database connection: {e}")))
    }

    /// Runs `write` in one transaction and, when `claimable` says its result made a job
    /// claimable, announces the queue in the same transaction (delivered at commit).
    fn write_announced<T>(
        &self,
        write: impl FnOnce(&mut postgres::Transaction<'_>) -> StoreResult<T>,
        claimable: impl FnOnce(&T) -> bool,
    ) -> StoreResult<T> {
        let mut conn = self.conn()?;
        let mut tx = conn.transaction()?;
        let out = write(&mut tx)?;
        if claimable(&out) {
            queue_watch::announce(&mut tx, &self.schema)?;
        }
        tx.commit()?;
        Ok(out)
    }
}

/// Whether an error of the driver means the database is out of reach (rather than a
/// query that is wrong): a closed or failed connection, a server shutting down or full.
pub(super) fn is_unavailable(e: &postgres::Error) -> bool {
    use std::error::Error as _;
    if e.is_closed() || e.source().is_some_and(|s| s.is::<std::io::Error>()) {
        return true;
    }
    e.code().is_some_and(|c| {
        let code = c.code();
        code.starts_with("08") || matches!(code, "57P01" | "57P02" | "57P03" | "53300")
    })
}

/// The status names bound as text parameters.
fn st(s: JobStatus) -> &'static str {
    use super::codec::StoredName;
    s.name()
}

impl Store for PgStore {
    fn write_batch(&self, batch: NewBatch) -> StoreResult<Batch> {
        let mut conn = self.conn()?;
        let mut tx = conn.transaction()?;
        if let Some(max) = batch.max_queued {
            // Serializes the batches that check the limit, so together they cannot pass it.
            tx.execute(
                "SELECT pg_advisory_xact_lock($1, hashtext('queue limit'))",
                &[&migrations::LOCK_SPACE],
            )?;
            let queued = jobs::count_queued(&mut tx)?;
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
            .map(|(id, ds)| datasets::insert(&mut tx, id, ds, &created_at))
            .collect::<StoreResult<Vec<_>>>()?;
        let jobs = batch
            .jobs
            .into_iter()
            .map(|(id, job)| jobs::insert(&mut tx, id, job, &created_at))
            .collect::<StoreResult<Vec<_>>>()?;
        let study = batch
            .study
            .map(|st| studies::insert(&mut tx, st, &created_at))
            .transpose()?;
        if !jobs.is_empty() {
            queue_watch::announce(&mut tx, &self.schema)?;
        }
        tx.commit()?;
        Ok(Batch {
            datasets,
            jobs,
            study,
        })
    }

    fn get_dataset(&self, id: &str) -> StoreResult<Option<DatasetMeta>> {
        datasets::get(&mut *self.conn()?, id)
    }

    fn get_columns(&self, id: &str) -> StoreResult<Option<Columns>> {
        datasets::columns(&mut *self.conn()?, id)
    }

    fn list_datasets(&self, after: Option<&str>, limit: usize) -> StoreResult<Vec<DatasetMeta>> {
        datasets::list(&mut *self.conn()?, after, limit)
    }

    fn delete_dataset(&self, id: &str) -> StoreResult<DeleteOutcome> {
        datasets::delete(&mut *self.conn()?, id)
    }

    fn get_job(&self, id: &str) -> StoreResult<Option<JobRecord>> {
        jobs::get(&mut *self.conn()?, id)
    }

    fn list_jobs(&self, after: Option<&str>, limit: usize) -> StoreResult<Vec<JobRecord>> {
        jobs::list(&mut *self.conn()?, after, limit)
    }

    fn get_result(&self, id: &str) -> StoreResult<Option<serde_json::Value>> {
        jobs::result(&mut *self.conn()?, id)
    }

    fn claim_next(&self) -> StoreResult<Option<JobRecord>> {
        let claim = jobs::Claim {
            now_ms: self.clock.now_ms(),
            leases: self.leases,
            instance: &self.instance,
        };
        jobs::claim_next(&mut *self.conn()?, &claim)
    }

    fn update_progress(&self, id: &str, attempt: u32, p: JobProgress) -> StoreResult<bool> {
        let lease_until = self.clock.now_ms() + self.leases.lease_ms;
        jobs::update_progress(&mut *self.conn()?, id, attempt, p, lease_until)
    }

    fn finish_job(
        &self,
        id: &str,
        attempt: u32,
        status: JobStatus,
        result: Option<&serde_json::Value>,
        error: Option<&str>,
    ) -> StoreResult<bool> {
        let mut conn = self.conn()?;
        if status != JobStatus::Succeeded {
            // Nothing can start from a job that failed or was cancelled: nothing to announce.
            return jobs::finish(&mut *conn, id, attempt, status, result, error);
        }
        let mut tx = conn.transaction()?;
        let done = jobs::finish(&mut tx, id, attempt, status, result, error)?;
        if done {
            // The jobs that start from this one, if any, can run now.
            queue_watch::announce_dependants(&mut tx, &self.schema, id)?;
        }
        tx.commit()?;
        Ok(done)
    }

    fn save_checkpoint(&self, id: &str, attempt: u32, state: &[u8]) -> StoreResult<bool> {
        jobs::save_checkpoint(&mut *self.conn()?, id, attempt, state)
    }

    fn get_checkpoint(&self, id: &str) -> StoreResult<Option<Vec<u8>>> {
        jobs::checkpoint(&mut *self.conn()?, id)
    }

    fn release_job(&self, id: &str, attempt: u32) -> StoreResult<bool> {
        self.write_announced(|tx| jobs::release(tx, id, attempt), |released| *released)
    }

    fn request_cancel(&self, id: &str) -> StoreResult<CancelOutcome> {
        jobs::request_cancel(&mut *self.conn()?, id)
    }

    fn requeue_running(&self) -> StoreResult<usize> {
        self.write_announced(|tx| jobs::requeue_own(tx, &self.instance), |n| *n > 0)
    }

    fn count_jobs(&self) -> StoreResult<Vec<(JobStatus, u64)>> {
        jobs::count_by_status(&mut *self.conn()?)
    }

    fn get_study(&self, id: &str) -> StoreResult<Option<StudyRecord>> {
        studies::get(&mut *self.conn()?, id)
    }

    fn study_jobs(&self, id: &str) -> StoreResult<Vec<JobWithResult>> {
        jobs::of_study(&mut *self.conn()?, id)
    }

    fn cancel_study(&self, id: &str) -> StoreResult<Vec<String>> {
        studies::cancel(&mut *self.conn()?, id)
    }

    fn idempotency_begin(
        &self,
        key: &str,
        scope: &str,
        hash: &str,
    ) -> StoreResult<IdempotencyState> {
        let now_ms = self.clock.now_ms();
        idempotency::begin(
            &mut *self.conn()?,
            now_ms,
            &self.instance,
            [key, scope, hash],
        )
    }

    fn idempotency_finish(&self, key: &str, scope: &str, resp: &StoredResponse) -> StoreResult<()> {
        idempotency::finish(&mut *self.conn()?, key, scope, resp)
    }

    fn idempotency_abort(&self, key: &str, scope: &str) -> StoreResult<()> {
        idempotency::abort(&mut *self.conn()?, key, scope)
    }

    fn watch_queue(&self, wake: Wake) -> Option<QueueWatch> {
        Some(queue_watch::start(
            self.config.clone(),
            self.schema.clone(),
            wake,
        ))
    }
}

#[cfg(test)]
pub(crate) mod tests;
