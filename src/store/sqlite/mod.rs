//! The embedded store: one SQLite file in the data folder, WAL journal, full fsync. The
//! schema is the numbered SQL steps of `migrations/`, applied at open; the queries are the
//! shared ones of [`super::sql`], and this module holds only SQLite's part: one connection
//! behind a mutex, `BEGIN IMMEDIATE` transactions, `?N` placeholders and the bindings.

mod migrations;

use std::path::Path;
use std::sync::{Arc, Mutex, MutexGuard};

use rusqlite::types::{Assign, ValueRef};
use rusqlite::{Connection, ToSql, TransactionBehavior};

use super::sql::{self, Backend, Claimant, Dialect, Param, Row, Sql, Value};
use super::{Clock, LeasePolicy, StoreError, StoreResult, SystemClock};

/// SQLite-backed [`Store`](super::Store). One connection behind a mutex: every call is short
/// (a point query or one transaction), so contention stays low at the request rates of this
/// service.
pub struct SqliteStore {
    conn: Mutex<Connection>,
    claimant: Claimant,
}

/// SQLite's fragments: its one connection's write lock already excludes other claims and
/// writers, and a job's `uses` is searched with `json_each`.
static DIALECT: Dialect = Dialect {
    claim_lock: "",
    row_lock: "",
    uses_dataset: "EXISTS (SELECT 1 FROM json_each(jobs.uses) WHERE value = $3)",
};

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
        sql::idempotency::interrupt_in_flight(&mut Lite(&conn), None)?;
        Ok(Self {
            conn: Mutex::new(conn),
            claimant: Claimant {
                clock,
                leases,
                instance: "local".into(),
            },
        })
    }

    /// Names the instance recorded on the jobs this store's workers claim
    /// (`--instance-name`; `local` by default).
    pub fn with_instance(mut self, name: impl Into<String>) -> Self {
        self.claimant.instance = name.into();
        self
    }

    fn conn(&self) -> MutexGuard<'_, Connection> {
        // A panic while holding the lock leaves SQLite consistent (transactions roll back).
        self.conn.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// Runs `f` in a write transaction that takes the write lock at once, so what it reads
/// (the queue's length, the job to claim) cannot change before it writes; committed when
/// `f` returns `Ok`.
fn immediate<T>(
    conn: &mut Connection,
    f: impl FnOnce(&mut dyn Sql) -> StoreResult<T>,
) -> StoreResult<T> {
    let tx = conn.transaction_with_behavior(TransactionBehavior::Immediate)?;
    let out = f(&mut Lite(&tx))?;
    tx.commit()?;
    Ok(out)
}

impl Backend for SqliteStore {
    fn transaction<T>(&self, f: impl FnOnce(&mut dyn Sql) -> StoreResult<T>) -> StoreResult<T> {
        immediate(&mut self.conn(), f)
    }

    fn single<T>(&self, f: impl FnOnce(&mut dyn Sql) -> StoreResult<T>) -> StoreResult<T> {
        f(&mut Lite(&self.conn()))
    }

    fn claimant(&self) -> &Claimant {
        &self.claimant
    }

    fn owner(&self) -> Option<&str> {
        // One process owns the folder: whatever was left running or in flight is its
        // predecessor's, whatever name that one had.
        None
    }
}

/// A connection (or a transaction, which derefs to one) running the shared statements.
pub(crate) struct Lite<'a>(pub &'a Connection);

/// SQLite's placeholders: `?N` for the shared statements' `$N` (no shared statement has a
/// `$` elsewhere).
fn placeholders(sql: &str) -> String {
    sql.replace('$', "?")
}

impl Sql for Lite<'_> {
    fn dialect(&self) -> &'static Dialect {
        &DIALECT
    }

    fn execute(&mut self, sql: &str, params: &[Param<'_>]) -> StoreResult<u64> {
        let n = self
            .0
            .execute(&placeholders(sql), rusqlite::params_from_iter(params))?;
        Ok(n as u64)
    }

    fn query(&mut self, sql: &str, params: &[Param<'_>]) -> StoreResult<Vec<Row>> {
        let mut stmt = self.0.prepare(&placeholders(sql))?;
        let width = stmt.column_count();
        let rows = stmt.query_map(rusqlite::params_from_iter(params), |r| {
            (0..width)
                .map(|i| Ok(value(r.get_ref(i)?)))
                .collect::<rusqlite::Result<Vec<_>>>()
                .map(Row)
        })?;
        Ok(rows.collect::<rusqlite::Result<Vec<_>>>()?)
    }

    fn batch(&mut self, sql: &str) -> StoreResult<()> {
        Ok(self.0.execute_batch(sql)?)
    }
}

/// A column's value as the shared rows hold it.
fn value(v: ValueRef<'_>) -> Value {
    match v {
        ValueRef::Null => Value::Null,
        ValueRef::Integer(n) => Value::Int(n),
        ValueRef::Real(x) => Value::Real(x),
        ValueRef::Text(t) => Value::Text(String::from_utf8_lossy(t).into_owned()),
        ValueRef::Blob(b) => Value::Blob(b.to_vec()),
    }
}

impl ToSql for Param<'_> {
    fn to_sql(&self, a: Assign<'_>) -> rusqlite::Result<()> {
        let v = match *self {
            Param::Text(Some(s)) => ValueRef::Text(s.as_bytes()),
            Param::Int(n) => ValueRef::Integer(n),
            Param::Real(Some(x)) => ValueRef::Real(x),
            Param::Blob(Some(b)) => ValueRef::Blob(b),
            Param::Text(None) | Param::Real(None) | Param::Blob(None) => ValueRef::Null,
        };
        v.to_sql(a)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::conformance::{Open, store_conformance};
    use crate::store::{BatchStore, DatasetSource, NewBatch, NewDataset, NewJob, Store, new_id};
    use crate::train::CriterionKind;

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
