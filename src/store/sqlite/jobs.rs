//! The `jobs` table: the queue and its history. A claim takes the oldest runnable job and
//! leases it to the claiming worker; every later write of that worker is fenced by the
//! attempt it claimed (a job taken over or cancelled meanwhile refuses it), and a lease that
//! runs out without renewal hands the job to the next claim.

use rusqlite::{Connection, Row, named_params, params};

use super::{all_rows, first_row, immediate};
use crate::store::codec::StoredName;
use crate::store::{
    CancelOutcome, Clock, JobProgress, JobRecord, JobStatus, JobWithResult, LeasePolicy, NewJob,
    StoreResult, timestamp,
};

/// The columns [`from_row`] reads, in its order.
const COLUMNS: &str = "id, status, criterion, dataset_id, spec, attempt, created_at, started_at, finished_at, iteration, max_iterations, cost, error, cancel_requested, instance";

/// A job from a row of [`COLUMNS`].
fn from_row(r: &Row<'_>) -> StoreResult<JobRecord> {
    Ok(JobRecord {
        id: r.get(0)?,
        status: r.get(1)?,
        criterion: r.get(2)?,
        dataset_id: r.get(3)?,
        spec: serde_json::from_str(&r.get::<_, String>(4)?)?,
        attempt: r.get(5)?,
        created_at: r.get(6)?,
        started_at: r.get(7)?,
        finished_at: r.get(8)?,
        progress: JobProgress {
            iteration: r.get::<_, i64>(9)? as usize,
            max_iterations: r.get::<_, i64>(10)? as usize,
            cost: r.get(11)?,
        },
        error: r.get(12)?,
        cancel_requested: r.get::<_, i64>(13)? != 0,
        instance: r.get(14)?,
    })
}

/// Enqueues a job (part of a batch's transaction); the record as written.
pub(super) fn insert(
    conn: &Connection,
    id: String,
    job: NewJob,
    created_at: &str,
) -> StoreResult<JobRecord> {
    let mut uses = job.uses.clone();
    uses.push(job.dataset_id.clone());
    conn.execute(
        "INSERT INTO jobs (id, status, criterion, dataset_id, uses, spec, created_at, max_iterations, depends_on, study_id) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10)",
        params![
            id,
            JobStatus::Queued,
            job.criterion,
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
        instance: None,
    })
}

/// How many jobs wait in the queue.
pub(super) fn count_queued(conn: &Connection) -> StoreResult<usize> {
    let queued: i64 = conn.query_row(
        "SELECT COUNT(*) FROM jobs WHERE status = ?1",
        [JobStatus::Queued],
        |r| r.get(0),
    )?;
    Ok(queued as usize)
}

/// An unfinished job that reads the dataset, if any.
pub(super) fn unfinished_user_of(
    conn: &Connection,
    dataset_id: &str,
) -> StoreResult<Option<String>> {
    first_row(
        conn,
        "SELECT id FROM jobs WHERE status IN (:queued, :running) AND EXISTS (SELECT 1 FROM json_each(jobs.uses) WHERE value = :dataset) LIMIT 1",
        named_params! {
            ":queued": JobStatus::Queued,
            ":running": JobStatus::Running,
            ":dataset": dataset_id,
        },
        |r| Ok(r.get(0)?),
    )
}

/// One job.
pub(super) fn get(conn: &Connection, id: &str) -> StoreResult<Option<JobRecord>> {
    let sql = format!("SELECT {COLUMNS} FROM jobs WHERE id = ?1");
    first_row(conn, &sql, [id], from_row)
}

/// Jobs in creation order after the job `after`, at most `limit`.
pub(super) fn list(
    conn: &Connection,
    after: Option<&str>,
    limit: usize,
) -> StoreResult<Vec<JobRecord>> {
    let sql = format!(
        "SELECT {COLUMNS} FROM jobs WHERE seq > COALESCE((SELECT seq FROM jobs WHERE id = ?1), 0) ORDER BY seq LIMIT ?2"
    );
    all_rows(
        conn,
        &sql,
        params![after.unwrap_or(""), limit as i64],
        from_row,
    )
}

/// The result document of a job, if it has one.
pub(super) fn result(conn: &Connection, id: &str) -> StoreResult<Option<serde_json::Value>> {
    let text = first_row(conn, "SELECT result FROM jobs WHERE id = ?1", [id], |r| {
        Ok(r.get::<_, Option<String>>(0)?)
    })?;
    Ok(text
        .flatten()
        .map(|t| serde_json::from_str(&t))
        .transpose()?)
}

/// The jobs of a study in creation order, with their results.
pub(super) fn of_study(conn: &Connection, study_id: &str) -> StoreResult<Vec<JobWithResult>> {
    let sql = format!("SELECT {COLUMNS}, result FROM jobs WHERE study_id = ?1 ORDER BY seq");
    all_rows(conn, &sql, [study_id], |r| {
        let result = r
            .get::<_, Option<String>>(15)?
            .map(|t| serde_json::from_str(&t))
            .transpose()?;
        Ok((from_row(r)?, result))
    })
}

/// Takes the oldest runnable job — queued with its prerequisite met, or running with its
/// lease run out — and leases it with the next attempt. On the way, fails the jobs that can
/// no longer run.
pub(super) fn claim_next(
    conn: &mut Connection,
    clock: &dyn Clock,
    leases: LeasePolicy,
    instance: &str,
) -> StoreResult<Option<JobRecord>> {
    let tx = immediate(conn)?;
    fail_orphans(&tx)?;
    let now_ms = clock.now_ms();
    fail_lost(&tx, now_ms, leases.max_attempts)?;
    let Some(id) = next_runnable(&tx, now_ms)? else {
        tx.commit()?;
        return Ok(None);
    };
    tx.execute(
        "UPDATE jobs SET status = ?2, attempt = attempt + 1, started_at = ?3, iteration = 0, cost = NULL, lease_until = ?4, instance = ?5 WHERE id = ?1",
        params![
            id,
            JobStatus::Running,
            timestamp(),
            now_ms + leases.lease_ms,
            instance
        ],
    )?;
    let job = get(&tx, &id)?;
    tx.commit()?;
    Ok(job)
}

/// Fails the queued jobs whose prerequisite ended without a model: they cannot run.
fn fail_orphans(conn: &Connection) -> StoreResult<()> {
    conn.execute(
        "UPDATE jobs SET status = :failed, finished_at = :now, error = 'the job it starts from (' || depends_on || ') did not succeed' WHERE status = :queued AND depends_on IN (SELECT id FROM jobs WHERE status IN (:failed, :cancelled))",
        named_params! {
            ":failed": JobStatus::Failed,
            ":cancelled": JobStatus::Cancelled,
            ":queued": JobStatus::Queued,
            ":now": timestamp(),
        },
    )?;
    Ok(())
}

/// Fails the running jobs whose lease ran out (their worker was lost) after their last
/// allowed attempt; the others of them are claimed again.
fn fail_lost(conn: &Connection, now_ms: i64, max_attempts: u32) -> StoreResult<()> {
    conn.execute(
        "UPDATE jobs SET status = :failed, finished_at = :now, error = 'its worker was lost ' || attempt || ' times (lease expired); giving up', checkpoint = NULL WHERE status = :running AND lease_until < :now_ms AND attempt >= :max_attempts",
        named_params! {
            ":failed": JobStatus::Failed,
            ":running": JobStatus::Running,
            ":now": timestamp(),
            ":now_ms": now_ms,
            ":max_attempts": max_attempts,
        },
    )?;
    Ok(())
}

/// The oldest job a worker may take at `now_ms`.
fn next_runnable(conn: &Connection, now_ms: i64) -> StoreResult<Option<String>> {
    first_row(
        conn,
        "SELECT id FROM jobs j WHERE (status = :queued AND (depends_on IS NULL OR EXISTS (SELECT 1 FROM jobs d WHERE d.id = j.depends_on AND d.status = :succeeded))) OR (status = :running AND lease_until < :now_ms) ORDER BY seq LIMIT 1",
        named_params! {
            ":queued": JobStatus::Queued,
            ":succeeded": JobStatus::Succeeded,
            ":running": JobStatus::Running,
            ":now_ms": now_ms,
        },
        |r| Ok(r.get(0)?),
    )
}

/// Records progress and renews the lease; false when the job is no longer this attempt's.
pub(super) fn update_progress(
    conn: &Connection,
    clock: &dyn Clock,
    leases: LeasePolicy,
    id: &str,
    attempt: u32,
    p: JobProgress,
) -> StoreResult<bool> {
    let n = conn.execute(
        "UPDATE jobs SET iteration = ?3, max_iterations = ?4, cost = ?5, lease_until = ?6 WHERE id = ?1 AND attempt = ?2 AND status = ?7",
        params![
            id,
            attempt,
            p.iteration as i64,
            p.max_iterations as i64,
            p.cost,
            clock.now_ms() + leases.lease_ms,
            JobStatus::Running
        ],
    )?;
    Ok(n == 1)
}

/// Moves a running job of this attempt to a final state and drops its checkpoint.
pub(super) fn finish(
    conn: &Connection,
    id: &str,
    attempt: u32,
    status: JobStatus,
    result: Option<&serde_json::Value>,
    error: Option<&str>,
) -> StoreResult<bool> {
    let n = conn.execute(
        "UPDATE jobs SET status = ?3, result = ?4, error = ?5, finished_at = ?6, checkpoint = NULL WHERE id = ?1 AND attempt = ?2 AND status = ?7",
        params![
            id,
            attempt,
            status,
            result.map(serde_json::to_string).transpose()?,
            error,
            timestamp(),
            JobStatus::Running
        ],
    )?;
    Ok(n == 1)
}

/// Saves a running job's optimizer state for this attempt.
pub(super) fn save_checkpoint(
    conn: &Connection,
    id: &str,
    attempt: u32,
    state: &[u8],
) -> StoreResult<bool> {
    let n = conn.execute(
        "UPDATE jobs SET checkpoint = ?3 WHERE id = ?1 AND attempt = ?2 AND status = ?4",
        params![id, attempt, state, JobStatus::Running],
    )?;
    Ok(n == 1)
}

/// The last optimizer state saved for a job.
pub(super) fn checkpoint(conn: &Connection, id: &str) -> StoreResult<Option<Vec<u8>>> {
    let state = first_row(
        conn,
        "SELECT checkpoint FROM jobs WHERE id = ?1",
        [id],
        |r| Ok(r.get::<_, Option<Vec<u8>>>(0)?),
    )?;
    Ok(state.flatten())
}

/// Gives a running job of this attempt back to the queue.
pub(super) fn release(conn: &Connection, id: &str, attempt: u32) -> StoreResult<bool> {
    let n = conn.execute(
        "UPDATE jobs SET status = ?3, started_at = NULL, lease_until = NULL WHERE id = ?1 AND attempt = ?2 AND status = ?4",
        params![id, attempt, JobStatus::Queued, JobStatus::Running],
    )?;
    Ok(n == 1)
}

/// Cancels a queued job at once, flags a running one.
pub(super) fn request_cancel(conn: &mut Connection, id: &str) -> StoreResult<CancelOutcome> {
    let tx = immediate(conn)?;
    let Some(job) = get(&tx, id)? else {
        return Ok(CancelOutcome::NotFound);
    };
    match job.status {
        JobStatus::Queued => {
            tx.execute(
                "UPDATE jobs SET status = ?2, finished_at = ?3, cancel_requested = 1, checkpoint = NULL WHERE id = ?1",
                params![id, JobStatus::Cancelled, timestamp()],
            )?;
        }
        JobStatus::Running => {
            tx.execute("UPDATE jobs SET cancel_requested = 1 WHERE id = ?1", [id])?;
        }
        _ => return Ok(CancelOutcome::AlreadyFinal(job)),
    }
    let job = get(&tx, id)?.expect("job exists in this transaction");
    tx.commit()?;
    Ok(CancelOutcome::Accepted(job))
}

/// Cancels the queued jobs of a study and flags its running ones (part of the study's
/// cancel transaction); the ids of the running ones.
pub(super) fn cancel_of_study(conn: &Connection, study_id: &str) -> StoreResult<Vec<String>> {
    conn.execute(
        "UPDATE jobs SET status = :cancelled, finished_at = :now, cancel_requested = 1, checkpoint = NULL WHERE study_id = :study AND status = :queued",
        named_params! {
            ":cancelled": JobStatus::Cancelled,
            ":queued": JobStatus::Queued,
            ":now": timestamp(),
            ":study": study_id,
        },
    )?;
    conn.execute(
        "UPDATE jobs SET cancel_requested = 1 WHERE study_id = ?1 AND status = ?2",
        params![study_id, JobStatus::Running],
    )?;
    all_rows(
        conn,
        "SELECT id FROM jobs WHERE study_id = ?1 AND status = ?2",
        params![study_id, JobStatus::Running],
        |r| Ok(r.get(0)?),
    )
}

/// One server owns a data folder, so at its start no job can have a live worker: their
/// leases are expired at once, and the next claims take them (with attempt + 1, or
/// failing them when their attempts are used up).
pub(super) fn requeue_running(conn: &Connection) -> StoreResult<usize> {
    Ok(conn.execute(
        "UPDATE jobs SET lease_until = 0 WHERE status = ?1",
        [JobStatus::Running],
    )?)
}

/// Jobs in each state, every state listed (a status no state has is not counted).
pub(super) fn count_by_status(conn: &Connection) -> StoreResult<Vec<(JobStatus, u64)>> {
    let rows = all_rows(
        conn,
        "SELECT status, COUNT(*) FROM jobs GROUP BY status",
        [],
        |r| Ok((r.get::<_, String>(0)?, r.get::<_, i64>(1)?)),
    )?;
    Ok(JobStatus::ALL
        .iter()
        .map(|&s| {
            let n = rows
                .iter()
                .find(|(name, _)| name == s.name())
                .map_or(0, |r| r.1);
            (s, n as u64)
        })
        .collect())
}
