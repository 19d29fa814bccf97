//! The embedded store: one SQLite file in the data folder, WAL journal, full fsync. The
//! schema is the numbered SQL steps of `migrations/`, applied at open; each table's queries live in a module
//! of their own, and [`SqliteStore`] holds the connection and hands each call to them.

mod datasets;
mod idempotency;
mod jobs;
mod migrations;
mod studies;

use std::path::Path;
use std::sync::{Arc, Mutex, MutexGuard};

use rusqlite::types::{Assign, FromSql, FromSqlError, FromSqlResult, ToSql, ValueRef};
use rusqlite::{Connection, Params, Row, Transaction, TransactionBehavior};

use super::codec::StoredName;
use super::{
    Batch, CancelOutcome, Clock, Columns, DatasetMeta, DatasetSource, DeleteOutcome,
    IdempotencyState, JobProgress, JobRecord, JobStatus, JobWithResult, LeasePolicy, NewBatch,
    Store, StoreError, StoreResult, StoredResponse, StudyRecord, SystemClock, timestamp,
};
use crate::train::CriterionKind;

/// SQLite-backed [`Store`]. One connection behind a mutex: every call is short (a point
/// query or one transaction), so contention stays low at the request rates of this service.
pub struct SqliteStore {
    conn: Mutex<Connection>,
    clock: Arc<dyn Clock>,
    leases: LeasePolicy,
    instance: String,
}

impl SqliteStore {
    /// Opens (creating if needed) `ivnn.sqlite3` in `dir`, in WAL mode with full fsync and
    /// a busy timeout, with the system clock and default leases.
    pub fn open(dir: &Path) -> StoreResult<Self> {
        Self::open_with(dir, Arc::new(SystemClock), LeasePolicy::default())
    }

    /// As [`SqliteStore::open`] with a given clock and lease policy.
    pub fn open_with(dir: &Path, clock: Arc<dyn Clock>, leases: LeasePolicy) -> StoreResult<Self> {
        std::fs::create_dir_all(dir).map_err(|source| StoreError::CreateDir {
            path: dir.to_path_buf(),
            source,
        })?;
        let mut conn = Connection::open(dir.join("ivnn.sqlite3"))?;
        conn.busy_timeout(std::time::Duration::from_secs(5))?;
        conn.pragma_update(None, "journal_mode", "WAL")?;
        conn.pragma_update(None, "synchronous", "FULL")?;
        conn.pragma_update(None, "foreign_keys", "ON")?;
        migrations::migrate(&mut conn)?;
        idempotency::interrupt_in_flight(&conn)?;
        Ok(Self {
            conn: Mutex::new(conn),
            clock,
            leases,
            instance: "local".into(),
        })
    }

    /// Names the instance recorded on the jobs this store's workers claim
    /// (`--instance-name`; `local` by default).
    pub fn with_instance(mut self, name: impl Into<String>) -> Self {
        self.instance = name.into();
        self
    }

    fn conn(&self) -> MutexGuard<'_, Connection> {
        // A panic while holding the lock leaves SQLite consistent (transactions roll back).
        self.conn.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// A write transaction that takes the write lock at once, so what it reads (the queue's
/// length, the job to claim) cannot change before it writes.
fn immediate(conn: &mut Connection) -> rusqlite::Result<Transaction<'_>> {
    conn.transaction_with_behavior(TransactionBehavior::Immediate)
}

/// The first row of a query, mapped by `f`, or `None` when there is none.
fn first_row<T>(
    conn: &Connection,
    sql: &str,
    params: impl Params,
    f: impl FnMut(&Row<'_>) -> StoreResult<T>,
) -> StoreResult<Option<T>> {
    let mut stmt = conn.prepare(sql)?;
    let mut rows = stmt.query_and_then(params, f)?;
    rows.next().transpose()
}

/// Every row of a query, mapped by `f`.
fn all_rows<T>(
    conn: &Connection,
    sql: &str,
    params: impl Params,
    f: impl FnMut(&Row<'_>) -> StoreResult<T>,
) -> StoreResult<Vec<T>> {
    let mut stmt = conn.prepare(sql)?;
    let rows = stmt.query_and_then(params, f)?;
    rows.collect()
}

/// The stored kinds bind and read as their [`StoredName`], so no query spells one by hand.
macro_rules! sql_by_name {
    ($($kind:ty),*) => {$(
        impl ToSql for $kind {
            fn to_sql(&self, a: Assign<'_>) -> rusqlite::Result<()> {
                self.name().to_sql(a)
            }
        }

        impl FromSql for $kind {
            fn column_result(value: ValueRef<'_>) -> FromSqlResult<Self> {
                <$kind>::from_name(value.as_str()?).map_err(|e| FromSqlError::Other(Box::new(e)))
            }
        }
    )*};
}

sql_by_name!(JobStatus, CriterionKind, DatasetSource);

impl Store for SqliteStore {
    fn write_batch(&self, batch: NewBatch) -> StoreResult<Batch> {
        let mut conn = self.conn();
        let tx = immediate(&mut conn)?;
        if let Some(max) = batch.max_queued {
            let queued = jobs::count_queued(&tx)?;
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
            .map(|(id, ds)| datasets::insert(&tx, id, ds, &created_at))
            .collect::<StoreResult<Vec<_>>>()?;
        let jobs = batch
            .jobs
            .into_iter()
            .map(|(id, job)| jobs::insert(&tx, id, job, &created_at))
            .collect::<StoreResult<Vec<_>>>()?;
        let study = batch
            .study
            .map(|st| studies::insert(&tx, st, &created_at))
            .transpose()?;
        tx.commit()?;
        Ok(Batch {
            datasets,
            jobs,
            study,
        })
    }

    fn get_dataset(&self, id: &str) -> StoreResult<Option<DatasetMeta>> {
        datasets::get(&self.conn(), id)
    }

    fn get_columns(&self, id: &str) -> StoreResult<Option<Columns>> {
        datasets::columns(&self.conn(), id)
    }

    fn list_datasets(&self, after: Option<&str>, limit: usize) -> StoreResult<Vec<DatasetMeta>> {
        datasets::list(&self.conn(), after, limit)
    }

    fn delete_dataset(&self, id: &str) -> StoreResult<DeleteOutcome> {
        datasets::delete(&mut self.conn(), id)
    }

    fn get_job(&self, id: &str) -> StoreResult<Option<JobRecord>> {
        jobs::get(&self.conn(), id)
    }

    fn list_jobs(&self, after: Option<&str>, limit: usize) -> StoreResult<Vec<JobRecord>> {
        jobs::list(&self.conn(), after, limit)
    }

    fn get_result(&self, id: &str) -> StoreResult<Option<serde_json::Value>> {
        jobs::result(&self.conn(), id)
    }

    fn claim_next(&self) -> StoreResult<Option<JobRecord>> {
        jobs::claim_next(&mut self.conn(), &*self.clock, self.leases, &self.instance)
    }

    fn update_progress(&self, id: &str, attempt: u32, p: JobProgress) -> StoreResult<bool> {
        jobs::update_progress(&self.conn(), &*self.clock, self.leases, id, attempt, p)
    }

    fn finish_job(
        &self,
        id: &str,
        attempt: u32,
        status: JobStatus,
        result: Option<&serde_json::Value>,
        error: Option<&str>,
    ) -> StoreResult<bool> {
        jobs::finish(&self.conn(), id, attempt, status, result, error)
    }

    fn save_checkpoint(&self, id: &str, attempt: u32, state: &[u8]) -> StoreResult<bool> {
        jobs::save_checkpoint(&self.conn(), id, attempt, state)
    }

    fn get_checkpoint(&self, id: &str) -> StoreResult<Option<Vec<u8>>> {
        jobs::checkpoint(&self.conn(), id)
    }

    fn release_job(&self, id: &str, attempt: u32) -> StoreResult<bool> {
        jobs::release(&self.conn(), id, attempt)
    }

    fn request_cancel(&self, id: &str) -> StoreResult<CancelOutcome> {
        jobs::request_cancel(&mut self.conn(), id)
    }

    fn requeue_running(&self) -> StoreResult<usize> {
        jobs::requeue_running(&self.conn())
    }

    fn count_jobs(&self) -> StoreResult<Vec<(JobStatus, u64)>> {
        jobs::count_by_status(&self.conn())
    }

    fn get_study(&self, id: &str) -> StoreResult<Option<StudyRecord>> {
        studies::get(&self.conn(), id)
    }

    fn study_jobs(&self, id: &str) -> StoreResult<Vec<JobWithResult>> {
        jobs::of_study(&self.conn(), id)
    }

    fn cancel_study(&self, id: &str) -> StoreResult<Vec<String>> {
        studies::cancel(&mut self.conn(), id)
    }

    fn idempotency_begin(
        &self,
        key: &str,
        scope: &str,
        hash: &str,
    ) -> StoreResult<IdempotencyState> {
        idempotency::begin(&mut self.conn(), &*self.clock, key, scope, hash)
    }

    fn idempotency_finish(&self, key: &str, scope: &str, resp: &StoredResponse) -> StoreResult<()> {
        idempotency::finish(&self.conn(), key, scope, resp)
    }

    fn idempotency_abort(&self, key: &str, scope: &str) -> StoreResult<()> {
        idempotency::abort(&self.conn(), key, scope)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::conformance::{Open, store_conformance};
    use crate::store::{NewDataset, NewJob, new_id};

    /// A fresh folder under the system's temporary folder, removed when dropped.
    pub(super) struct TempDir(std::path::PathBuf);

    impl TempDir {
        pub(super) fn new() -> Self {
            let dir =
                std::env::temp_dir().join(format!("ivnn-store-{}", uuid::Uuid::new_v4().simple()));
            TempDir(dir)
        }

        pub(super) fn path(&self) -> &Path {
            &self.0
        }
    }

    impl Drop for TempDir {
        fn drop(&mut self) {
            std::fs::remove_dir_all(&self.0).ok();
        }
    }

    /// Runs a conformance check on a store in a fresh folder.
    fn with_sqlite(check: &dyn Fn(&Open<'_>)) {
        let dir = TempDir::new();
        check(&|clock, leases| {
            Box::new(SqliteStore::open_with(dir.path(), clock, leases).unwrap()) as Box<dyn Store>
        });
    }

    store_conformance!(with_sqlite);

    /// Rows in a table.
    pub(super) fn rows(s: &SqliteStore, table: &str) -> i64 {
        s.conn()
            .query_row(&format!("SELECT COUNT(*) FROM {table}"), [], |r| r.get(0))
            .unwrap()
    }

    #[test]
    fn a_failed_batch_is_an_sqlite_error_and_leaves_no_row_in_any_table() {
        let dir = TempDir::new();
        let s = SqliteStore::open(dir.path()).unwrap();
        let job = |ds: &str| NewJob {
            criterion: CriterionKind::Iv,
            dataset_id: ds.into(),
            uses: vec![],
            spec: serde_json::json!({}),
            max_iterations: 1,
            depends_on: None,
            study_id: None,
        };
        let dataset = NewDataset {
            name: None,
            ts: 1e-3,
            source: DatasetSource::Simulation,
            simulation: Some(crate::store::RecordedSimulation {
                spec: crate::control::simulation::SimulationSpec::default(),
                feedforward: None,
            }),
            columns: vec![("u".into(), vec![0.5; 3])].into(),
            experiment_samples: vec![],
        };
        let clash = new_id("job");
        let bad = NewBatch {
            datasets: vec![("ds_a".into(), dataset)],
            jobs: vec![(clash.clone(), job("ds_a")), (clash, job("ds_a"))],
            study: None,
            max_queued: None,
        };
        assert!(matches!(s.write_batch(bad), Err(StoreError::Sqlite(_))));
        for table in ["datasets", "dataset_columns", "jobs", "studies"] {
            assert_eq!(rows(&s, table), 0, "{table}");
        }
    }
}
