//! The `jobs` table: the queue and its history. A claim takes the oldest runnable job and
//! leases it to the claiming worker; every later write of that worker is fenced by the
//! attempt it claimed (a job taken over or cancelled meanwhile refuses it), and a lease that
//! runs out without renewal hands the job to the next claim, on any instance sharing it.

use super::{Param, Row, Sql};
use crate::store::codec::StoredName;
use crate::store::{
    CancelOutcome, JobEnd, JobProgress, JobRecord, JobStatus, JobWithResult, NewJob, StoreResult,
    timestamp,
};

/// The columns [`from_row`] reads, in its order.
const COLUMNS: &str = "id, status, criterion, dataset_id, spec, attempt, created_at, started_at, finished_at, iteration, max_iterations, cost, error, cancel_requested, instance";

/// A status bound to a placeholder.
fn st(s: JobStatus) -> Param<'static> {
    Param::name(s)
}

/// A job from a row of [`COLUMNS`].
fn from_row(r: &Row) -> StoreResult<JobRecord> {
    Ok(JobRecord {
        id: r.string(0)?,
        status: r.name(1)?,
        criterion: r.name(2)?,
        dataset_id: r.string(3)?,
        spec: r.json(4)?,
        attempt: r.int(5)? as u32,
        created_at: r.string(6)?,
        started_at: r.opt_string(7)?,
        finished_at: r.opt_string(8)?,
        progress: JobProgress {
            iteration: r.int(9)? as usize,
            max_iterations: r.int(10)? as usize,
            cost: r.opt_real(11)?,
        },
        error: r.opt_string(12)?,
        cancel_requested: r.bool(13)?,
        instance: r.opt_string(14)?,
    })
}

/// Enqueues a job (part of a batch's transaction); the record as written.
pub(crate) fn insert(
    c: &mut dyn Sql,
    id: String,
    job: NewJob,
    created_at: &str,
) -> StoreResult<JobRecord> {
    let mut uses = job.uses.clone();
    uses.push(job.dataset_id.clone());
    c.execute(
        "INSERT INTO jobs (id, status, criterion, dataset_id, uses, spec, created_at, max_iterations, depends_on, study_id) VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10)",
        &[
            Param::text(&id),
            st(JobStatus::Queued),
            Param::name(job.criterion),
            Param::text(&job.dataset_id),
            Param::text(&serde_json::to_string(&uses)?),
            Param::text(&serde_json::to_string(&job.spec)?),
            Param::text(created_at),
            Param::count(job.max_iterations),
            Param::Text(job.depends_on.as_deref()),
            Param::Text(job.study_id.as_deref()),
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
pub(crate) fn count_queued(c: &mut dyn Sql) -> StoreResult<usize> {
    let rows = c.query(
        "SELECT COUNT(*) FROM jobs WHERE status = $1",
        &[st(JobStatus::Queued)],
    )?;
    Ok(rows.first().map_or(Ok(0), |r| r.int(0))? as usize)
}

/// An unfinished job that reads the dataset, if any.
pub(crate) fn unfinished_user_of(c: &mut dyn Sql, dataset_id: &str) -> StoreResult<Option<String>> {
    let sql = format!(
        "SELECT id FROM jobs WHERE status IN ($1, $2) AND {} LIMIT 1",
        c.dialect().uses_dataset
    );
    let params = [
        st(JobStatus::Queued),
        st(JobStatus::Running),
        Param::text(dataset_id),
    ];
    c.query_opt(&sql, &params)?.map(|r| r.string(0)).transpose()
}

/// One job.
pub(crate) fn get(c: &mut dyn Sql, id: &str) -> StoreResult<Option<JobRecord>> {
    let sql = format!("SELECT {COLUMNS} FROM jobs WHERE id = $1");
    c.query_opt(&sql, &[Param::text(id)])?
        .as_ref()
        .map(from_row)
        .transpose()
}

/// Jobs in creation order after the job `after`, at most `limit`.
pub(crate) fn list(
    c: &mut dyn Sql,
    after: Option<&str>,
    limit: usize,
) -> StoreResult<Vec<JobRecord>> {
    let sql = format!(
        "SELECT {COLUMNS} FROM jobs WHERE seq > COALESCE((SELECT seq FROM jobs WHERE id = $1), 0) ORDER BY seq LIMIT $2"
    );
    let params = [Param::text(after.unwrap_or("")), Param::count(limit)];
    c.query(&sql, &params)?.iter().map(from_row).collect()
}

/// The result document of a job, if it has one.
pub(crate) fn result(c: &mut dyn Sql, id: &str) -> StoreResult<Option<serde_json::Value>> {
    let row = c.query_opt("SELECT result FROM jobs WHERE id = $1", &[Param::text(id)])?;
    Ok(row.map(|r| r.opt_json(0)).transpose()?.flatten())
}

/// The jobs of a study in creation order, with their results.
pub(crate) fn of_study(c: &mut dyn Sql, study_id: &str) -> StoreResult<Vec<JobWithResult>> {
    let sql = format!("SELECT {COLUMNS}, result FROM jobs WHERE study_id = $1 ORDER BY seq");
    c.query(&sql, &[Param::text(study_id)])?
        .iter()
        .map(|r| Ok((from_row(r)?, r.opt_json(15)?)))
        .collect()
}

/// The first part of a claim: fails the queued jobs whose prerequisite ended without a
/// model, and the running jobs whose lease ran out (their worker was lost) after their last
/// allowed attempt; the others of those are claimed again.
pub(crate) fn fail_unrunnable(c: &mut dyn Sql, now_ms: i64, max_attempts: u32) -> StoreResult<()> {
    c.execute(
        "UPDATE jobs SET status = $1, finished_at = $3, error = 'the job it starts from (' || depends_on || ') did not succeed' WHERE status = $4 AND depends_on IN (SELECT id FROM jobs WHERE status IN ($1, $2))",
        &[
            st(JobStatus::Failed),
            st(JobStatus::Cancelled),
            Param::text(&timestamp()),
            st(JobStatus::Queued),
        ],
    )?;
    c.execute(
        "UPDATE jobs SET status = $1, finished_at = $2, error = 'its worker was lost ' || attempt || ' times (lease expired); giving up', checkpoint = NULL WHERE status = $3 AND lease_until < $4 AND attempt >= $5",
        &[
            st(JobStatus::Failed),
            Param::text(&timestamp()),
            st(JobStatus::Running),
            Param::Int(now_ms),
            Param::Int(max_attempts.into()),
        ],
    )?;
    Ok(())
}

/// The second part of a claim: takes the oldest runnable job at `now_ms` — queued with its
/// prerequisite met, or running with its lease run out — and leases it to `instance` until
/// `lease_until` with the next attempt.
pub(crate) fn take_next(
    tx: &mut dyn Sql,
    lease_until: i64,
    now_ms: i64,
    instance: &str,
) -> StoreResult<Option<JobRecord>> {
    let next = format!(
        "SELECT id FROM jobs j WHERE (status = $1 AND (depends_on IS NULL OR EXISTS (SELECT 1 FROM jobs d WHERE d.id = j.depends_on AND d.status = $2))) OR (status = $3 AND lease_until < $4) ORDER BY seq LIMIT 1{}",
        tx.dialect().claim_lock
    );
    let runnable = [
        st(JobStatus::Queued),
        st(JobStatus::Succeeded),
        st(JobStatus::Running),
        Param::Int(now_ms),
    ];
    let Some(row) = tx.query_opt(&next, &runnable)? else {
        return Ok(None);
    };
    let claim = format!(
        "UPDATE jobs SET status = $2, attempt = attempt + 1, started_at = $3, iteration = 0, cost = NULL, lease_until = $4, instance = $5 WHERE id = $1 RETURNING {COLUMNS}"
    );
    let started_at = timestamp();
    let params = [
        Param::text(row.str(0)?),
        st(JobStatus::Running),
        Param::text(&started_at),
        Param::Int(lease_until),
        Param::text(instance),
    ];
    tx.query_opt(&claim, &params)?
        .as_ref()
        .map(from_row)
        .transpose()
}

/// Records progress and renews the lease; false when the job is no longer this attempt's.
pub(crate) fn update_progress(
    c: &mut dyn Sql,
    id: &str,
    attempt: u32,
    p: JobProgress,
    lease_until: i64,
) -> StoreResult<bool> {
    let n = c.execute(
        "UPDATE jobs SET iteration = $3, max_iterations = $4, cost = $5, lease_until = $6 WHERE id = $1 AND attempt = $2 AND status = $7",
        &[
            Param::text(id),
            Param::Int(attempt.into()),
            Param::count(p.iteration),
            Param::count(p.max_iterations),
            Param::Real(p.cost),
            Param::Int(lease_until),
            st(JobStatus::Running),
        ],
    )?;
    Ok(n == 1)
}

/// Moves a running job of this attempt to a final state and drops its checkpoint.
pub(crate) fn finish(
    c: &mut dyn Sql,
    id: &str,
    attempt: u32,
    end: JobEnd<'_>,
) -> StoreResult<bool> {
    let result = end.result.map(serde_json::to_string).transpose()?;
    let n = c.execute(
        "UPDATE jobs SET status = $3, result = $4, error = $5, finished_at = $6, checkpoint = NULL WHERE id = $1 AND attempt = $2 AND status = $7",
        &[
            Param::text(id),
            Param::Int(attempt.into()),
            st(end.status),
            Param::Text(result.as_deref()),
            Param::Text(end.error),
            Param::text(&timestamp()),
            st(JobStatus::Running),
        ],
    )?;
    Ok(n == 1)
}

/// Saves a running job's optimizer state for this attempt.
pub(crate) fn save_checkpoint(
    c: &mut dyn Sql,
    id: &str,
    attempt: u32,
    state: &[u8],
) -> StoreResult<bool> {
    let n = c.execute(
        "UPDATE jobs SET checkpoint = $3 WHERE id = $1 AND attempt = $2 AND status = $4",
        &[
            Param::text(id),
            Param::Int(attempt.into()),
            Param::Blob(Some(state)),
            st(JobStatus::Running),
        ],
    )?;
    Ok(n == 1)
}

/// The last optimizer state saved for a job.
pub(crate) fn checkpoint(c: &mut dyn Sql, id: &str) -> StoreResult<Option<Vec<u8>>> {
    let row = c.query_opt(
        "SELECT checkpoint FROM jobs WHERE id = $1",
        &[Param::text(id)],
    )?;
    Ok(row.map(|mut r| r.take_opt_blob(0)).transpose()?.flatten())
}

/// Gives a running job of this attempt back to the queue.
pub(crate) fn release(c: &mut dyn Sql, id: &str, attempt: u32) -> StoreResult<bool> {
    let n = c.execute(
        "UPDATE jobs SET status = $3, started_at = NULL, lease_until = NULL WHERE id = $1 AND attempt = $2 AND status = $4",
        &[
            Param::text(id),
            Param::Int(attempt.into()),
            st(JobStatus::Queued),
            st(JobStatus::Running),
        ],
    )?;
    Ok(n == 1)
}

/// Cancels a queued job at once, flags a running one (whichever instance runs it: its
/// worker reads the flag at its next progress write).
pub(crate) fn request_cancel(tx: &mut dyn Sql, id: &str) -> StoreResult<CancelOutcome> {
    let locked = format!(
        "SELECT status FROM jobs WHERE id = $1{}",
        tx.dialect().row_lock
    );
    let Some(row) = tx.query_opt(&locked, &[Param::text(id)])? else {
        return Ok(CancelOutcome::NotFound);
    };
    let status: JobStatus = row.name(0)?;
    match status {
        JobStatus::Queued => {
            tx.execute(
                "UPDATE jobs SET status = $2, finished_at = $3, cancel_requested = TRUE, checkpoint = NULL WHERE id = $1",
                &[
                    Param::text(id),
                    st(JobStatus::Cancelled),
                    Param::text(&timestamp()),
                ],
            )?;
        }
        JobStatus::Running => {
            tx.execute(
                "UPDATE jobs SET cancel_requested = TRUE WHERE id = $1",
                &[Param::text(id)],
            )?;
        }
        _ => {}
    }
    let job = get(tx, id)?.ok_or_else(|| {
        crate::store::StoreError::Corrupt(format!("job {id} vanished in its own transaction"))
    })?;
    Ok(if status.is_final() {
        CancelOutcome::AlreadyFinal(job)
    } else {
        CancelOutcome::Accepted(job)
    })
}

/// Cancels the queued jobs of a study and flags its running ones (part of the study's
/// cancel transaction); the ids of the running ones.
pub(crate) fn cancel_of_study(c: &mut dyn Sql, study_id: &str) -> StoreResult<Vec<String>> {
    c.execute(
        "UPDATE jobs SET status = $1, finished_at = $2, cancel_requested = TRUE, checkpoint = NULL WHERE study_id = $3 AND status = $4",
        &[
            st(JobStatus::Cancelled),
            Param::text(&timestamp()),
            Param::text(study_id),
            st(JobStatus::Queued),
        ],
    )?;
    c.query(
        "UPDATE jobs SET cancel_requested = TRUE WHERE study_id = $1 AND status = $2 RETURNING id",
        &[Param::text(study_id), st(JobStatus::Running)],
    )?
    .iter()
    .map(|r| r.string(0))
    .collect()
}

/// At start-up: no job left running by this process's predecessor has a live worker, so
/// their leases are expired at once, and the next claims take them (with attempt + 1, or
/// failing them when their attempts are used up). `owner`: on a shared store, only the
/// jobs this instance's name claimed (one live process per name); the jobs other instances
/// run are theirs until their leases run out. `None`: one process owns the store, so every
/// running job is its predecessor's.
pub(crate) fn requeue_running(c: &mut dyn Sql, owner: Option<&str>) -> StoreResult<usize> {
    let n = match owner {
        Some(instance) => c.execute(
            "UPDATE jobs SET lease_until = 0 WHERE status = $1 AND instance = $2",
            &[st(JobStatus::Running), Param::text(instance)],
        )?,
        None => c.execute(
            "UPDATE jobs SET lease_until = 0 WHERE status = $1",
            &[st(JobStatus::Running)],
        )?,
    };
    Ok(n as usize)
}

/// Jobs in each state, every state listed (a status no state has is not counted).
pub(crate) fn count_by_status(c: &mut dyn Sql) -> StoreResult<Vec<(JobStatus, u64)>> {
    let rows = c.query("SELECT status, COUNT(*) FROM jobs GROUP BY status", &[])?;
    let mut counts: Vec<(JobStatus, u64)> = JobStatus::ALL.iter().map(|&s| (s, 0)).collect();
    for r in &rows {
        let name = r.str(0)?;
        if let Some(c) = counts.iter_mut().find(|(s, _)| s.name() == name) {
            c.1 = r.int(1)? as u64;
        }
    }
    Ok(counts)
}
