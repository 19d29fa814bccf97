//! The embedded store: one SQLite file in the data folder, WAL journal, full fsync.
//! Dataset columns are little-endian f64 blobs, one row per column.

use std::path::Path;
use std::sync::{Arc, Mutex};

use rusqlite::{Connection, OptionalExtension, params};

use crate::train::CriterionKind;

use super::{
    Batch, CancelOutcome, Clock, Columns, DatasetMeta, DatasetSource, DeleteOutcome,
    IDEMPOTENCY_TTL_MS, IdempotencyState, JobProgress, JobRecord, JobStatus, JobWithResult,
    LeasePolicy, NewBatch, NewDataset, NewJob, NewStudy, Store, StoreError, StoreResult,
    StoredResponse, StudyRecord, SystemClock,
};

/// SQLite-backed [`Store`]. One connection behind a mutex: every call is short (a point
/// query or one transaction), so contention stays low at the request rates of this service.
pub struct SqliteStore {
    conn: Mutex<Connection>,
    clock: Arc<dyn Clock>,
    leases: LeasePolicy,
}

const SCHEMA: &str = r#"
CREATE TABLE IF NOT EXISTS datasets (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    id TEXT NOT NULL UNIQUE,
    name TEXT,
    n INTEGER NOT NULL,
    ts REAL NOT NULL,
    columns TEXT NOT NULL,
    source TEXT NOT NULL,
    simulation TEXT,
    created_at TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS dataset_columns (
    dataset_id TEXT NOT NULL REFERENCES datasets(id) ON DELETE CASCADE,
    position INTEGER NOT NULL,
    name TEXT NOT NULL,
    data BLOB NOT NULL,
    PRIMARY KEY (dataset_id, name)
);
CREATE TABLE IF NOT EXISTS jobs (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    id TEXT NOT NULL UNIQUE,
    status TEXT NOT NULL,
    criterion TEXT NOT NULL,
    dataset_id TEXT NOT NULL,
    uses TEXT NOT NULL,
    spec TEXT NOT NULL,
    attempt INTEGER NOT NULL DEFAULT 0,
    created_at TEXT NOT NULL,
    started_at TEXT,
    finished_at TEXT,
    iteration INTEGER NOT NULL DEFAULT 0,
    max_iterations INTEGER NOT NULL DEFAULT 0,
    cost REAL,
    error TEXT,
    cancel_requested INTEGER NOT NULL DEFAULT 0,
    result TEXT,
    depends_on TEXT,
    study_id TEXT,
    lease_until INTEGER,
    checkpoint BLOB
);
CREATE INDEX IF NOT EXISTS jobs_status ON jobs(status, seq);
CREATE INDEX IF NOT EXISTS jobs_study ON jobs(study_id, seq);
CREATE TABLE IF NOT EXISTS idempotency (
    key TEXT NOT NULL,
    scope TEXT NOT NULL,
    hash TEXT NOT NULL,
    status INTEGER NOT NULL DEFAULT 0,
    content_type TEXT,
    location TEXT,
    body BLOB,
    created_ms INTEGER NOT NULL,
    PRIMARY KEY (key, scope)
);
CREATE INDEX IF NOT EXISTS idempotency_age ON idempotency(created_ms);
CREATE TABLE IF NOT EXISTS studies (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    id TEXT NOT NULL UNIQUE,
    spec TEXT NOT NULL,
    phi0_job_id TEXT NOT NULL,
    test_dataset_id TEXT NOT NULL,
    cancelled INTEGER NOT NULL DEFAULT 0,
    created_at TEXT NOT NULL
);
"#;

/// Current time, RFC 3339 UTC with milliseconds.
pub fn now() -> String {
    chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Millis, true)
}

fn encode(x: &[f64]) -> Vec<u8> {
    let mut out = Vec::with_capacity(x.len() * 8);
    for v in x {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

fn decode(b: &[u8]) -> StoreResult<Vec<f64>> {
    if !b.len().is_multiple_of(8) {
        return Err(StoreError::Corrupt(format!(
            "column blob of {} bytes",
            b.len()
        )));
    }
    Ok(b.chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
        .collect())
}

const JOB_COLUMNS: &str = "id, status, criterion, dataset_id, spec, attempt, created_at, started_at, finished_at, iteration, max_iterations, cost, error, cancel_requested";

fn job_from_row(row: &rusqlite::Row<'_>) -> rusqlite::Result<(JobRecord, String, String)> {
    let status: String = row.get(1)?;
    let spec: String = row.get(4)?;
    Ok((
        JobRecord {
            id: row.get(0)?,
            status: JobStatus::Queued,
            criterion: CriterionKind::parse(&row.get::<_, String>(2)?).ok_or_else(|| {
                rusqlite::Error::FromSqlConversionFailure(
                    2,
                    rusqlite::types::Type::Text,
                    "unknown criterion".into(),
                )
            })?,
            dataset_id: row.get(3)?,
            spec: serde_json::Value::Null,
            attempt: row.get(5)?,
            created_at: row.get(6)?,
            started_at: row.get(7)?,
            finished_at: row.get(8)?,
            progress: JobProgress {
                iteration: row.get::<_, i64>(9)? as usize,
                max_iterations: row.get::<_, i64>(10)? as usize,
                cost: row.get(11)?,
            },
            error: row.get(12)?,
            cancel_requested: row.get::<_, i64>(13)? != 0,
        },
        status,
        spec,
    ))
}

fn finish_row(parts: (JobRecord, String, String)) -> StoreResult<JobRecord> {
    let (mut job, status, spec) = parts;
    job.status = JobStatus::parse(&status)
        .ok_or_else(|| StoreError::Corrupt(format!("job status {status:?}")))?;
    job.spec = serde_json::from_str(&spec)?;
    Ok(job)
}

fn meta_from_row(
    row: &rusqlite::Row<'_>,
) -> rusqlite::Result<(DatasetMeta, String, String, Option<String>)> {
    Ok((
        DatasetMeta {
            id: row.get(0)?,
            name: row.get(1)?,
            n: row.get::<_, i64>(2)? as usize,
            ts: row.get(3)?,
            columns: Vec::new(),
            source: DatasetSource::Upload,
            simulation: None,
            created_at: row.get(7)?,
        },
        row.get(4)?,
        row.get(5)?,
        row.get(6)?,
    ))
}

fn finish_meta(parts: (DatasetMeta, String, String, Option<String>)) -> StoreResult<DatasetMeta> {
    let (mut m, columns, source, simulation) = parts;
    m.columns = serde_json::from_str(&columns)?;
    m.source = match source.as_str() {
        "upload" => DatasetSource::Upload,
        "simulation" => DatasetSource::Simulation,
        other => return Err(StoreError::Corrupt(format!("dataset source {other:?}"))),
    };
    m.simulation = simulation.map(|s| serde_json::from_str(&s)).transpose()?;
    Ok(m)
}

const META_COLUMNS: &str = "id, name, n, ts, columns, source, simulation, created_at";

impl SqliteStore {
    /// Opens (creating if needed) `ivnn.sqlite3` in `dir`, in WAL mode with full fsync and
    /// a busy timeout, with the system clock and default leases.
    pub fn open(dir: &Path) -> StoreResult<Self> {
        Self::open_with(dir, Arc::new(SystemClock), LeasePolicy::default())
    }

    /// As [`SqliteStore::open`] with a given clock and lease policy.
    pub fn open_with(dir: &Path, clock: Arc<dyn Clock>, leases: LeasePolicy) -> StoreResult<Self> {
        std::fs::create_dir_all(dir)
            .map_err(|e| StoreError::Corrupt(format!("cannot create {}: {e}", dir.display())))?;
        let conn = Connection::open(dir.join("ivnn.sqlite3"))?;
        conn.busy_timeout(std::time::Duration::from_secs(5))?;
        conn.pragma_update(None, "journal_mode", "WAL")?;
        conn.pragma_update(None, "synchronous", "FULL")?;
        conn.pragma_update(None, "foreign_keys", "ON")?;
        conn.execute_batch(SCHEMA)?;
        // Stores written before checkpoints existed get the column.
        let has_checkpoint: bool = conn.query_row(
            "SELECT COUNT(*) FROM pragma_table_info('jobs') WHERE name = 'checkpoint'",
            [],
            |r| r.get::<_, i64>(0).map(|n| n > 0),
        )?;
        if !has_checkpoint {
            conn.execute_batch("ALTER TABLE jobs ADD COLUMN checkpoint BLOB")?;
        }
        // One process owns the folder: a key reserved by a request of an earlier process is
        // in flight no longer. Its write may have committed before the process ended, so a
        // retry must neither wait forever nor run again: it is marked interrupted (-1).
        conn.execute("UPDATE idempotency SET status = -1 WHERE status = 0", [])?;
        Ok(Self {
            conn: Mutex::new(conn),
            clock,
            leases,
        })
    }

    fn conn(&self) -> std::sync::MutexGuard<'_, Connection> {
        // A panic while holding the lock leaves SQLite consistent (transactions roll back).
        self.conn.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn job_where(conn: &Connection, id: &str) -> StoreResult<Option<JobRecord>> {
        let sql = format!("SELECT {JOB_COLUMNS} FROM jobs WHERE id = ?1");
        conn.query_row(&sql, [id], job_from_row)
            .optional()?
            .map(finish_row)
            .transpose()
    }
}

/// Inserts a dataset's row and its columns.
fn insert_dataset_rows(
    tx: &rusqlite::Transaction<'_>,
    id: String,
    ds: NewDataset,
    created_at: &str,
) -> StoreResult<DatasetMeta> {
    let n = ds.columns.first().map_or(0, |c| c.1.len());
    let meta = DatasetMeta {
        id,
        name: ds.name,
        n,
        ts: ds.ts,
        columns: ds.columns.iter().map(|c| c.0.clone()).collect(),
        source: ds.source,
        simulation: ds.simulation,
        created_at: created_at.to_string(),
    };
    tx.execute(
        "INSERT INTO datasets (id, name, n, ts, columns, source, simulation, created_at) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
        params![
            meta.id,
            meta.name,
            n as i64,
            meta.ts,
            serde_json::to_string(&meta.columns)?,
            meta.source.as_str(),
            meta.simulation.as_ref().map(serde_json::to_string).transpose()?,
            meta.created_at
        ],
    )?;
    for (position, (name, data)) in ds.columns.iter().enumerate() {
        tx.execute(
            "INSERT INTO dataset_columns (dataset_id, position, name, data) VALUES (?1, ?2, ?3, ?4)",
            params![meta.id, position as i64, name, encode(data)],
        )?;
    }
    Ok(meta)
}

/// Inserts a queued job.
fn insert_job_row(
    tx: &rusqlite::Transaction<'_>,
    id: String,
    job: NewJob,
    created_at: &str,
) -> StoreResult<JobRecord> {
    let mut uses = job.uses.clone();
    uses.push(job.dataset_id.clone());
    tx.execute(
        "INSERT INTO jobs (id, status, criterion, dataset_id, uses, spec, created_at, max_iterations, depends_on, study_id) VALUES (?1, 'queued', ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9)",
        params![
            id,
            job.criterion.as_str(),
            job.dataset_id,
            serde_json::to_string(&uses)?,
            serde_json::to_string(&job.spec)?,
            created_at,
            job.max_iterations as i64,
            job.depends_on,
            job.study_id
        ],
    )?;
    Ok(JobRecord {
        id,
        status: JobStatus::Queued,
        criterion: job.criterion,
        dataset_id: job.dataset_id,
        spec: job.spec,
        attempt: 0,
        created_at: created_at.to_string(),
        started_at: None,
        finished_at: None,
        progress: JobProgress {
            iteration: 0,
            max_iterations: job.max_iterations,
            cost: None,
        },
        error: None,
        cancel_requested: false,
    })
}

/// Inserts a study's row.
fn insert_study_row(
    tx: &rusqlite::Transaction<'_>,
    study: NewStudy,
    created_at: &str,
) -> StoreResult<StudyRecord> {
    let rec = StudyRecord {
        id: study.id,
        spec: study.spec,
        phi0_job_id: study.phi0_job_id,
        test_dataset_id: study.test_dataset_id,
        cancelled: false,
        created_at: created_at.to_string(),
    };
    tx.execute(
        "INSERT INTO studies (id, spec, phi0_job_id, test_dataset_id, created_at) VALUES (?1, ?2, ?3, ?4, ?5)",
        params![
            rec.id,
            serde_json::to_string(&rec.spec)?,
            rec.phi0_job_id,
            rec.test_dataset_id,
            rec.created_at
        ],
    )?;
    Ok(rec)
}

impl Store for SqliteStore {
    fn write_batch(&self, batch: NewBatch) -> StoreResult<Batch> {
        let mut conn = self.conn();
        // IMMEDIATE: the write lock is taken before the queue is counted.
        let tx = conn.transaction_with_behavior(rusqlite::TransactionBehavior::Immediate)?;
        if let Some(max) = batch.max_queued {
            let queued: i64 = tx.query_row(
                "SELECT COUNT(*) FROM jobs WHERE status = 'queued'",
                [],
                |r| r.get(0),
            )?;
            let queued = queued as usize;
            if queued + batch.jobs.len() > max {
                return Err(StoreError::QueueFull {
                    queued,
                    adding: batch.jobs.len(),
                    max,
                });
            }
        }
        let created_at = now();
        let datasets = batch
            .datasets
            .into_iter()
            .map(|(id, ds)| insert_dataset_rows(&tx, id, ds, &created_at))
            .collect::<StoreResult<Vec<_>>>()?;
        let jobs = batch
            .jobs
            .into_iter()
            .map(|(id, job)| insert_job_row(&tx, id, job, &created_at))
            .collect::<StoreResult<Vec<_>>>()?;
        let study = batch
            .study
            .map(|st| insert_study_row(&tx, st, &created_at))
            .transpose()?;
        tx.commit()?;
        Ok(Batch {
            datasets,
            jobs,
            study,
        })
    }

    fn get_dataset(&self, id: &str) -> StoreResult<Option<DatasetMeta>> {
        let conn = self.conn();
        let sql = format!("SELECT {META_COLUMNS} FROM datasets WHERE id = ?1");
        conn.query_row(&sql, [id], meta_from_row)
            .optional()?
            .map(finish_meta)
            .transpose()
    }

    fn get_columns(&self, id: &str) -> StoreResult<Option<Columns>> {
        let conn = self.conn();
        let exists: Option<i64> = conn
            .query_row("SELECT 1 FROM datasets WHERE id = ?1", [id], |r| r.get(0))
            .optional()?;
        if exists.is_none() {
            return Ok(None);
        }
        let mut stmt = conn.prepare(
            "SELECT name, data FROM dataset_columns WHERE dataset_id = ?1 ORDER BY position",
        )?;
        let rows = stmt.query_map([id], |r| {
            Ok((r.get::<_, String>(0)?, r.get::<_, Vec<u8>>(1)?))
        })?;
        let mut out = Vec::new();
        for row in rows {
            let (name, blob) = row?;
            out.push((name, decode(&blob)?));
        }
        Ok(Some(Columns(out)))
    }

    fn list_datasets(&self, after: Option<&str>, limit: usize) -> StoreResult<Vec<DatasetMeta>> {
        let conn = self.conn();
        let sql = format!(
            "SELECT {META_COLUMNS} FROM datasets WHERE seq > COALESCE((SELECT seq FROM datasets WHERE id = ?1), 0) ORDER BY seq LIMIT ?2"
        );
        let mut stmt = conn.prepare(&sql)?;
        let rows = stmt.query_map(params![after.unwrap_or(""), limit as i64], meta_from_row)?;
        rows.map(|r| finish_meta(r?)).collect()
    }

    fn delete_dataset(&self, id: &str) -> StoreResult<DeleteOutcome> {
        let mut conn = self.conn();
        let tx = conn.transaction()?;
        let exists: Option<i64> = tx
            .query_row("SELECT 1 FROM datasets WHERE id = ?1", [id], |r| r.get(0))
            .optional()?;
        if exists.is_none() {
            return Ok(DeleteOutcome::NotFound);
        }
        let user: Option<String> = tx
            .query_row(
                "SELECT id FROM jobs WHERE status IN ('queued', 'running') AND EXISTS (SELECT 1 FROM json_each(jobs.uses) WHERE value = ?1) LIMIT 1",
                [id],
                |r| r.get(0),
            )
            .optional()?;
        if let Some(job) = user {
            return Ok(DeleteOutcome::InUse(job));
        }
        tx.execute("DELETE FROM dataset_columns WHERE dataset_id = ?1", [id])?;
        tx.execute("DELETE FROM datasets WHERE id = ?1", [id])?;
        tx.commit()?;
        Ok(DeleteOutcome::Deleted)
    }

    fn get_job(&self, id: &str) -> StoreResult<Option<JobRecord>> {
        Self::job_where(&self.conn(), id)
    }

    fn list_jobs(&self, after: Option<&str>, limit: usize) -> StoreResult<Vec<JobRecord>> {
        let conn = self.conn();
        let sql = format!(
            "SELECT {JOB_COLUMNS} FROM jobs WHERE seq > COALESCE((SELECT seq FROM jobs WHERE id = ?1), 0) ORDER BY seq LIMIT ?2"
        );
        let mut stmt = conn.prepare(&sql)?;
        let rows = stmt.query_map(params![after.unwrap_or(""), limit as i64], job_from_row)?;
        rows.map(|r| finish_row(r?)).collect()
    }

    fn get_result(&self, id: &str) -> StoreResult<Option<serde_json::Value>> {
        let conn = self.conn();
        let text: Option<Option<String>> = conn
            .query_row("SELECT result FROM jobs WHERE id = ?1", [id], |r| r.get(0))
            .optional()?;
        Ok(text
            .flatten()
            .map(|t| serde_json::from_str(&t))
            .transpose()?)
    }

    fn claim_next(&self) -> StoreResult<Option<JobRecord>> {
        let mut conn = self.conn();
        let tx = conn.transaction_with_behavior(rusqlite::TransactionBehavior::Immediate)?;
        // Jobs whose prerequisite ended without a model cannot run.
        tx.execute(
            "UPDATE jobs SET status = 'failed', finished_at = ?1, error = 'the job it starts from (' || depends_on || ') did not succeed' WHERE status = 'queued' AND depends_on IN (SELECT id FROM jobs WHERE status IN ('failed', 'cancelled'))",
            [now()],
        )?;
        let now_ms = self.clock.now_ms();
        // A running job whose lease ran out lost its worker: it is claimed again, unless it
        // has used up its attempts.
        tx.execute(
            "UPDATE jobs SET status = 'failed', finished_at = ?2, error = 'its worker was lost ' || attempt || ' times (lease expired); giving up', checkpoint = NULL WHERE status = 'running' AND lease_until < ?1 AND attempt >= ?3",
            params![now_ms, now(), self.leases.max_attempts],
        )?;
        let id: Option<String> = tx
            .query_row(
                "SELECT id FROM jobs j WHERE (status = 'queued' AND (depends_on IS NULL OR EXISTS (SELECT 1 FROM jobs d WHERE d.id = j.depends_on AND d.status = 'succeeded'))) OR (status = 'running' AND lease_until < ?1) ORDER BY seq LIMIT 1",
                [now_ms],
                |r| r.get(0),
            )
            .optional()?;
        let Some(id) = id else {
            tx.commit()?;
            return Ok(None);
        };
        tx.execute(
            "UPDATE jobs SET status = 'running', attempt = attempt + 1, started_at = ?2, iteration = 0, cost = NULL, lease_until = ?3 WHERE id = ?1",
            params![id, now(), now_ms + self.leases.lease_ms],
        )?;
        let job = Self::job_where(&tx, &id)?;
        tx.commit()?;
        Ok(job)
    }

    fn update_progress(&self, id: &str, attempt: u32, p: JobProgress) -> StoreResult<bool> {
        let conn = self.conn();
        let n = conn.execute(
            "UPDATE jobs SET iteration = ?3, max_iterations = ?4, cost = ?5, lease_until = ?6 WHERE id = ?1 AND attempt = ?2 AND status = 'running'",
            params![
                id,
                attempt,
                p.iteration as i64,
                p.max_iterations as i64,
                p.cost,
                self.clock.now_ms() + self.leases.lease_ms
            ],
        )?;
        Ok(n == 1)
    }

    fn finish_job(
        &self,
        id: &str,
        attempt: u32,
        status: JobStatus,
        result: Option<&serde_json::Value>,
        error: Option<&str>,
    ) -> StoreResult<bool> {
        let conn = self.conn();
        let n = conn.execute(
            "UPDATE jobs SET status = ?3, result = ?4, error = ?5, finished_at = ?6, checkpoint = NULL WHERE id = ?1 AND attempt = ?2 AND status = 'running'",
            params![
                id,
                attempt,
                status.as_str(),
                result.map(serde_json::to_string).transpose()?,
                error,
                now()
            ],
        )?;
        Ok(n == 1)
    }

    fn save_checkpoint(&self, id: &str, attempt: u32, state: &[u8]) -> StoreResult<bool> {
        let n = self.conn().execute(
            "UPDATE jobs SET checkpoint = ?3 WHERE id = ?1 AND attempt = ?2 AND status = 'running'",
            params![id, attempt, state],
        )?;
        Ok(n == 1)
    }

    fn get_checkpoint(&self, id: &str) -> StoreResult<Option<Vec<u8>>> {
        Ok(self
            .conn()
            .query_row("SELECT checkpoint FROM jobs WHERE id = ?1", [id], |r| {
                r.get::<_, Option<Vec<u8>>>(0)
            })
            .optional()?
            .flatten())
    }

    fn release_job(&self, id: &str, attempt: u32) -> StoreResult<bool> {
        let conn = self.conn();
        let n = conn.execute(
            "UPDATE jobs SET status = 'queued', started_at = NULL, lease_until = NULL WHERE id = ?1 AND attempt = ?2 AND status = 'running'",
            params![id, attempt],
        )?;
        Ok(n == 1)
    }

    fn request_cancel(&self, id: &str) -> StoreResult<CancelOutcome> {
        let mut conn = self.conn();
        let tx = conn.transaction_with_behavior(rusqlite::TransactionBehavior::Immediate)?;
        let Some(job) = Self::job_where(&tx, id)? else {
            return Ok(CancelOutcome::NotFound);
        };
        match job.status {
            JobStatus::Queued => {
                tx.execute(
                    "UPDATE jobs SET status = 'cancelled', finished_at = ?2, cancel_requested = 1, checkpoint = NULL WHERE id = ?1",
                    params![id, now()],
                )?;
            }
            JobStatus::Running => {
                tx.execute("UPDATE jobs SET cancel_requested = 1 WHERE id = ?1", [id])?;
            }
            _ => return Ok(CancelOutcome::AlreadyFinal(job)),
        }
        let job = Self::job_where(&tx, id)?.expect("job exists in this transaction");
        tx.commit()?;
        Ok(CancelOutcome::Accepted(job))
    }

    /// One server owns a data folder, so at its start no job can have a live worker: their
    /// leases are expired at once, and the next claims take them (with attempt + 1, or
    /// failing them when their attempts are used up).
    fn requeue_running(&self) -> StoreResult<usize> {
        let conn = self.conn();
        Ok(conn.execute(
            "UPDATE jobs SET lease_until = 0 WHERE status = 'running'",
            [],
        )?)
    }

    fn get_study(&self, id: &str) -> StoreResult<Option<StudyRecord>> {
        let conn = self.conn();
        let row = conn
            .query_row(
                "SELECT id, spec, phi0_job_id, test_dataset_id, cancelled, created_at FROM studies WHERE id = ?1",
                [id],
                |r| {
                    Ok((
                        r.get::<_, String>(0)?,
                        r.get::<_, String>(1)?,
                        r.get::<_, String>(2)?,
                        r.get::<_, String>(3)?,
                        r.get::<_, i64>(4)?,
                        r.get::<_, String>(5)?,
                    ))
                },
            )
            .optional()?;
        row.map(
            |(id, spec, phi0_job_id, test_dataset_id, cancelled, created_at)| {
                Ok(StudyRecord {
                    id,
                    spec: serde_json::from_str(&spec)?,
                    phi0_job_id,
                    test_dataset_id,
                    cancelled: cancelled != 0,
                    created_at,
                })
            },
        )
        .transpose()
    }

    fn study_jobs(&self, id: &str) -> StoreResult<Vec<JobWithResult>> {
        let conn = self.conn();
        let sql =
            format!("SELECT {JOB_COLUMNS}, result FROM jobs WHERE study_id = ?1 ORDER BY seq");
        let mut stmt = conn.prepare(&sql)?;
        let rows = stmt.query_map([id], |row| {
            Ok((job_from_row(row)?, row.get::<_, Option<String>>(14)?))
        })?;
        let mut out = Vec::new();
        for row in rows {
            let (parts, result) = row?;
            let result = result.map(|t| serde_json::from_str(&t)).transpose()?;
            out.push((finish_row(parts)?, result));
        }
        Ok(out)
    }

    fn cancel_study(&self, id: &str) -> StoreResult<Vec<String>> {
        let mut conn = self.conn();
        let tx = conn.transaction_with_behavior(rusqlite::TransactionBehavior::Immediate)?;
        tx.execute("UPDATE studies SET cancelled = 1 WHERE id = ?1", [id])?;
        tx.execute(
            "UPDATE jobs SET status = 'cancelled', finished_at = ?2, cancel_requested = 1, checkpoint = NULL WHERE study_id = ?1 AND status = 'queued'",
            params![id, now()],
        )?;
        tx.execute(
            "UPDATE jobs SET cancel_requested = 1 WHERE study_id = ?1 AND status = 'running'",
            [id],
        )?;
        let running: Vec<String> = {
            let mut stmt =
                tx.prepare("SELECT id FROM jobs WHERE study_id = ?1 AND status = 'running'")?;
            let rows = stmt.query_map([id], |r| r.get(0))?;
            rows.collect::<Result<_, _>>()?
        };
        tx.commit()?;
        Ok(running)
    }

    fn idempotency_begin(
        &self,
        key: &str,
        scope: &str,
        hash: &str,
    ) -> StoreResult<IdempotencyState> {
        let now_ms = self.clock.now_ms();
        let mut conn = self.conn();
        let tx = conn.transaction_with_behavior(rusqlite::TransactionBehavior::Immediate)?;
        tx.execute(
            "DELETE FROM idempotency WHERE created_ms < ?1",
            [now_ms - IDEMPOTENCY_TTL_MS],
        )?;
        type Row = (String, i64, Option<String>, Option<String>, Option<Vec<u8>>);
        let row: Option<Row> = tx
            .query_row(
                "SELECT hash, status, content_type, location, body FROM idempotency WHERE key = ?1 AND scope = ?2",
                params![key, scope],
                |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?, r.get(4)?)),
            )
            .optional()?;
        let state = match row {
            None => {
                tx.execute(
                    "INSERT INTO idempotency (key, scope, hash, created_ms) VALUES (?1, ?2, ?3, ?4)",
                    params![key, scope, hash, now_ms],
                )?;
                IdempotencyState::Fresh
            }
            Some((h, _, _, _, _)) if h != hash => IdempotencyState::Mismatch,
            Some((_, 0, _, _, _)) => IdempotencyState::InFlight,
            Some((_, -1, _, _, _)) => IdempotencyState::Interrupted,
            Some((_, status, content_type, location, body)) => {
                IdempotencyState::Done(StoredResponse {
                    status: status as u16,
                    content_type,
                    location,
                    body: body.unwrap_or_default(),
                })
            }
        };
        tx.commit()?;
        Ok(state)
    }

    fn idempotency_finish(&self, key: &str, scope: &str, resp: &StoredResponse) -> StoreResult<()> {
        self.conn().execute(
            "UPDATE idempotency SET status = ?3, content_type = ?4, location = ?5, body = ?6 WHERE key = ?1 AND scope = ?2",
            params![key, scope, resp.status, resp.content_type, resp.location, resp.body],
        )?;
        Ok(())
    }

    fn idempotency_abort(&self, key: &str, scope: &str) -> StoreResult<()> {
        self.conn().execute(
            "DELETE FROM idempotency WHERE key = ?1 AND scope = ?2 AND status = 0",
            params![key, scope],
        )?;
        Ok(())
    }

    fn count_jobs(&self) -> StoreResult<Vec<(JobStatus, u64)>> {
        let conn = self.conn();
        let mut stmt = conn.prepare("SELECT status, COUNT(*) FROM jobs GROUP BY status")?;
        let rows = stmt.query_map([], |r| Ok((r.get::<_, String>(0)?, r.get::<_, i64>(1)?)))?;
        let mut counts: Vec<(JobStatus, u64)> = JobStatus::ALL.iter().map(|s| (*s, 0)).collect();
        for row in rows {
            let (s, c) = row?;
            if let Some(slot) = counts.iter_mut().find(|(st, _)| st.as_str() == s) {
                slot.1 = c as u64;
            }
        }
        Ok(counts)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::new_id;

    fn store() -> (SqliteStore, std::path::PathBuf) {
        let dir =
            std::env::temp_dir().join(format!("ivnn-store-{}", uuid::Uuid::new_v4().simple()));
        (SqliteStore::open(&dir).unwrap(), dir)
    }

    fn job(ds: &str) -> NewJob {
        NewJob {
            criterion: CriterionKind::Ls,
            dataset_id: ds.into(),
            uses: vec![],
            spec: serde_json::json!({"criterion": "ls"}),
            max_iterations: 10,
            depends_on: None,
            study_id: None,
        }
    }

    fn small_dataset() -> NewDataset {
        NewDataset {
            name: None,
            ts: 1e-3,
            source: DatasetSource::Upload,
            simulation: None,
            columns: vec![("u".into(), vec![1.0; 8]), ("y".into(), vec![2.0; 8])].into(),
        }
    }

    fn totals(s: &SqliteStore) -> (usize, usize, i64, i64) {
        let studies: i64 = s
            .conn()
            .query_row("SELECT COUNT(*) FROM studies", [], |r| r.get(0))
            .unwrap();
        let columns: i64 = s
            .conn()
            .query_row("SELECT COUNT(*) FROM dataset_columns", [], |r| r.get(0))
            .unwrap();
        (
            s.list_datasets(None, 1000).unwrap().len(),
            s.list_jobs(None, 1000).unwrap().len(),
            studies,
            columns,
        )
    }

    #[test]
    fn a_batch_is_written_whole_or_not_at_all() {
        let (s, dir) = store();
        let study = |phi0: &str| NewStudy {
            id: new_id("study"),
            spec: serde_json::json!({}),
            phi0_job_id: phi0.into(),
            test_dataset_id: "ds_a".into(),
        };
        // The last job reuses the first one's id: the insert fails after the datasets, the
        // first jobs and (in statement order) before the study — and nothing stays.
        let clash = new_id("job");
        let bad = NewBatch {
            datasets: vec![
                ("ds_a".into(), small_dataset()),
                ("ds_b".into(), small_dataset()),
            ],
            jobs: vec![
                (clash.clone(), job("ds_a")),
                (new_id("job"), job("ds_b")),
                (clash.clone(), job("ds_b")),
            ],
            study: Some(study(&clash)),
            max_queued: None,
        };
        assert!(matches!(s.write_batch(bad), Err(StoreError::Sqlite(_))));
        assert_eq!(totals(&s), (0, 0, 0, 0));
        // Past the queue limit: refused as a whole, nothing written.
        s.insert_job(job("ds_x")).unwrap();
        let over = NewBatch {
            datasets: vec![("ds_c".into(), small_dataset())],
            jobs: vec![(new_id("job"), job("ds_c")), (new_id("job"), job("ds_c"))],
            study: None,
            max_queued: Some(2),
        };
        match s.write_batch(over) {
            Err(StoreError::QueueFull {
                queued,
                adding,
                max,
            }) => {
                assert_eq!((queued, adding, max), (1, 2, 2));
            }
            other => panic!("expected QueueFull, got {other:?}"),
        }
        assert_eq!(totals(&s), (0, 1, 0, 0));
        // The same batch within the limit is written entirely, ids as given.
        let phi0 = new_id("job");
        let ok = NewBatch {
            datasets: vec![("ds_a".into(), small_dataset())],
            jobs: vec![(phi0.clone(), job("ds_a")), (new_id("job"), job("ds_a"))],
            study: Some(study(&phi0)),
            max_queued: Some(3),
        };
        let b = s.write_batch(ok).unwrap();
        assert_eq!(b.jobs[0].id, phi0);
        assert_eq!(b.datasets[0].id, "ds_a");
        assert_eq!(totals(&s), (1, 3, 1, 2));
        let st = b.study.unwrap();
        assert_eq!(s.get_study(&st.id).unwrap().unwrap(), st);
        std::fs::remove_dir_all(dir).ok();
    }

    #[test]
    fn dataset_columns_round_trip_bit_exact_and_delete() {
        let (s, dir) = store();
        let u = vec![1.0 / 3.0, -0.0, f64::MIN_POSITIVE, 1e300];
        let meta = s
            .insert_dataset(NewDataset {
                name: Some("a".into()),
                ts: 1e-3,
                source: DatasetSource::Upload,
                simulation: None,
                columns: vec![("u".into(), u.clone()), ("y".into(), vec![0.0; 4])].into(),
            })
            .unwrap();
        assert_eq!(meta.n, 4);
        let cols = s.get_columns(&meta.id).unwrap().unwrap();
        assert_eq!(cols[0].0, "u");
        for (a, b) in cols[0].1.iter().zip(&u) {
            assert_eq!(a.to_bits(), b.to_bits());
        }
        assert_eq!(s.get_dataset(&meta.id).unwrap().unwrap(), meta);
        let j = s.insert_job(job(&meta.id)).unwrap();
        assert!(
            matches!(s.delete_dataset(&meta.id).unwrap(), DeleteOutcome::InUse(id) if id == j.id)
        );
        assert!(
            matches!(s.request_cancel(&j.id).unwrap(), CancelOutcome::Accepted(r) if r.status == JobStatus::Cancelled)
        );
        assert_eq!(s.delete_dataset(&meta.id).unwrap(), DeleteOutcome::Deleted);
        assert_eq!(s.delete_dataset(&meta.id).unwrap(), DeleteOutcome::NotFound);
        assert!(s.get_columns(&meta.id).unwrap().is_none());
        std::fs::remove_dir_all(dir).ok();
    }

    struct FakeClock(std::sync::atomic::AtomicI64);
    impl Clock for FakeClock {
        fn now_ms(&self) -> i64 {
            self.0.load(std::sync::atomic::Ordering::SeqCst)
        }
    }

    #[test]
    fn expired_leases_are_taken_over_and_the_old_worker_is_fenced() {
        let dir =
            std::env::temp_dir().join(format!("ivnn-lease-{}", uuid::Uuid::new_v4().simple()));
        let clock = Arc::new(FakeClock(std::sync::atomic::AtomicI64::new(1_000_000)));
        let policy = LeasePolicy {
            lease_ms: 30_000,
            max_attempts: 3,
        };
        let s = SqliteStore::open_with(&dir, clock.clone(), policy).unwrap();
        let tick = |ms: i64| clock.0.fetch_add(ms, std::sync::atomic::Ordering::SeqCst);
        let a = s.insert_job(job("ds_x")).unwrap();
        let first = s.claim_next().unwrap().unwrap();
        assert_eq!(first.attempt, 1);
        let p = JobProgress {
            iteration: 1,
            max_iterations: 10,
            cost: Some(2.0),
        };
        // Renewing keeps it: 25 s, renew, 25 s more is still inside the lease.
        tick(25_000);
        assert!(s.update_progress(&a.id, 1, p).unwrap());
        tick(25_000);
        assert!(s.claim_next().unwrap().is_none());
        // No renewal for longer than the lease: another worker takes it over.
        tick(30_001);
        let second = s.claim_next().unwrap().unwrap();
        assert_eq!((second.id.as_str(), second.attempt), (a.id.as_str(), 2));
        // The first worker can no longer write progress or a result.
        assert!(!s.update_progress(&a.id, 1, p).unwrap());
        assert!(
            !s.finish_job(&a.id, 1, JobStatus::Succeeded, None, None)
                .unwrap()
        );
        // Two more lost workers: the third expiry fails it with a reason.
        tick(30_001);
        assert_eq!(s.claim_next().unwrap().unwrap().attempt, 3);
        tick(30_001);
        assert!(s.claim_next().unwrap().is_none());
        let gone = s.get_job(&a.id).unwrap().unwrap();
        assert_eq!(gone.status, JobStatus::Failed);
        assert!(gone.error.unwrap().contains("lost 3 times"));
        assert!(
            !s.finish_job(&a.id, 3, JobStatus::Succeeded, None, None)
                .unwrap()
        );
        std::fs::remove_dir_all(dir).ok();
    }

    #[test]
    fn a_key_left_in_flight_by_an_earlier_process_is_marked_interrupted_when_the_store_opens() {
        let (s, dir) = store();
        let scope = "POST /v1/studies";
        assert_eq!(
            s.idempotency_begin("k", scope, "h").unwrap(),
            IdempotencyState::Fresh
        );
        s.idempotency_begin("done", scope, "h").unwrap();
        let answer = StoredResponse {
            status: 202,
            content_type: None,
            location: None,
            body: b"{}".to_vec(),
        };
        s.idempotency_finish("done", scope, &answer).unwrap();
        assert_eq!(
            s.idempotency_begin("k", scope, "h").unwrap(),
            IdempotencyState::InFlight
        );
        drop(s);
        let s = SqliteStore::open(&dir).unwrap();
        assert_eq!(
            s.idempotency_begin("k", scope, "h").unwrap(),
            IdempotencyState::Interrupted
        );
        // The same key with another body is still a mismatch; a new key runs.
        assert_eq!(
            s.idempotency_begin("k", scope, "other").unwrap(),
            IdempotencyState::Mismatch
        );
        assert_eq!(
            s.idempotency_begin("k2", scope, "h").unwrap(),
            IdempotencyState::Fresh
        );
        // Kept answers survive the restart.
        assert_eq!(
            s.idempotency_begin("done", scope, "h").unwrap(),
            IdempotencyState::Done(answer)
        );
        std::fs::remove_dir_all(dir).ok();
    }

    #[test]
    fn idempotency_keys_replay_refuse_and_expire() {
        let dir = std::env::temp_dir().join(format!("ivnn-idem-{}", uuid::Uuid::new_v4().simple()));
        let clock = Arc::new(FakeClock(std::sync::atomic::AtomicI64::new(5_000_000)));
        let s = SqliteStore::open_with(&dir, clock.clone(), LeasePolicy::default()).unwrap();
        let scope = "POST /v1/datasets";
        assert_eq!(
            s.idempotency_begin("k", scope, "h1").unwrap(),
            IdempotencyState::Fresh
        );
        assert_eq!(
            s.idempotency_begin("k", scope, "h1").unwrap(),
            IdempotencyState::InFlight
        );
        let resp = StoredResponse {
            status: 201,
            content_type: Some("application/json".into()),
            location: Some("/v1/datasets/ds_1".into()),
            body: b"{}".to_vec(),
        };
        s.idempotency_finish("k", scope, &resp).unwrap();
        assert_eq!(
            s.idempotency_begin("k", scope, "h1").unwrap(),
            IdempotencyState::Done(resp)
        );
        assert_eq!(
            s.idempotency_begin("k", scope, "h2").unwrap(),
            IdempotencyState::Mismatch
        );
        // Another route is another scope.
        assert_eq!(
            s.idempotency_begin("k", "POST /v1/jobs", "h2").unwrap(),
            IdempotencyState::Fresh
        );
        s.idempotency_abort("k", "POST /v1/jobs").unwrap();
        assert_eq!(
            s.idempotency_begin("k", "POST /v1/jobs", "h3").unwrap(),
            IdempotencyState::Fresh
        );
        // After 24 h the key is forgotten.
        clock
            .0
            .fetch_add(IDEMPOTENCY_TTL_MS + 1, std::sync::atomic::Ordering::SeqCst);
        assert_eq!(
            s.idempotency_begin("k", scope, "h2").unwrap(),
            IdempotencyState::Fresh
        );
        std::fs::remove_dir_all(dir).ok();
    }

    #[test]
    fn checkpoints_are_fenced_cleared_at_the_end_and_migrated_into_old_stores() {
        let (s, dir) = store();
        let a = s.insert_job(job("ds_x")).unwrap();
        assert!(
            !s.save_checkpoint(&a.id, 1, b"queued").unwrap(),
            "not running yet"
        );
        let run = s.claim_next().unwrap().unwrap();
        assert!(s.save_checkpoint(&a.id, run.attempt, b"one").unwrap());
        assert!(!s.save_checkpoint(&a.id, run.attempt + 1, b"other").unwrap());
        assert_eq!(
            s.get_checkpoint(&a.id).unwrap().as_deref(),
            Some(&b"one"[..])
        );
        // A restart: the next attempt reads it and overwrites it; the old one is fenced.
        assert!(s.release_job(&a.id, run.attempt).unwrap());
        let again = s.claim_next().unwrap().unwrap();
        assert_eq!(
            s.get_checkpoint(&a.id).unwrap().as_deref(),
            Some(&b"one"[..])
        );
        assert!(!s.save_checkpoint(&a.id, run.attempt, b"stale").unwrap());
        assert!(s.save_checkpoint(&a.id, again.attempt, b"two").unwrap());
        assert!(
            s.finish_job(&a.id, again.attempt, JobStatus::Succeeded, None, None)
                .unwrap()
        );
        assert_eq!(s.get_checkpoint(&a.id).unwrap(), None);
        // A store from before checkpoints: the column is added when it is opened.
        s.conn()
            .execute_batch("ALTER TABLE jobs DROP COLUMN checkpoint")
            .unwrap();
        drop(s);
        let s = SqliteStore::open(&dir).unwrap();
        assert_eq!(
            s.get_job(&a.id).unwrap().unwrap().status,
            JobStatus::Succeeded
        );
        assert_eq!(s.get_checkpoint(&a.id).unwrap(), None);
        std::fs::remove_dir_all(dir).ok();
    }

    #[test]
    fn claim_is_fifo_and_fenced_by_attempt() {
        let (s, dir) = store();
        let a = s.insert_job(job("ds_x")).unwrap();
        let b = s.insert_job(job("ds_x")).unwrap();
        let first = s.claim_next().unwrap().unwrap();
        assert_eq!(first.id, a.id);
        assert_eq!(first.attempt, 1);
        assert_eq!(first.status, JobStatus::Running);
        // A restart gives it back; the next claim is attempt 2 and the old attempt is fenced.
        assert_eq!(s.requeue_running().unwrap(), 1);
        let again = s.claim_next().unwrap().unwrap();
        assert_eq!((again.id.as_str(), again.attempt), (a.id.as_str(), 2));
        let p = JobProgress {
            iteration: 3,
            max_iterations: 10,
            cost: Some(1.5),
        };
        assert!(!s.update_progress(&a.id, 1, p).unwrap());
        assert!(
            !s.finish_job(&a.id, 1, JobStatus::Succeeded, None, None)
                .unwrap()
        );
        assert!(s.update_progress(&a.id, 2, p).unwrap());
        assert_eq!(s.get_job(&a.id).unwrap().unwrap().progress, p);
        let result = serde_json::json!({"ok": true});
        assert!(
            s.finish_job(&a.id, 2, JobStatus::Succeeded, Some(&result), None)
                .unwrap()
        );
        assert_eq!(s.get_result(&a.id).unwrap(), Some(result));
        assert_eq!(s.claim_next().unwrap().unwrap().id, b.id);
        assert!(s.claim_next().unwrap().is_none());
        let counts: std::collections::HashMap<_, _> = s.count_jobs().unwrap().into_iter().collect();
        assert_eq!(counts[&JobStatus::Succeeded], 1);
        assert_eq!(counts[&JobStatus::Running], 1);
        // Listing with a cursor.
        let all = s.list_jobs(None, 10).unwrap();
        assert_eq!(all.len(), 2);
        assert_eq!(s.list_jobs(Some(&a.id), 10).unwrap()[0].id, b.id);
        std::fs::remove_dir_all(dir).ok();
    }
}
