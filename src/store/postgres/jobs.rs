//! The `jobs` table: the queue and its history, shared by every instance. A claim takes
//! the oldest runnable job with `FOR UPDATE SKIP LOCKED` and leases it to the claiming
//! worker; every later write of that worker is fenced by the attempt it claimed, and a lease
//! that runs out without renewal hands the job to the next claim, on any instance.

use postgres::{GenericClient, Row};

use super::st;
use crate::store::codec::StoredName;
use crate::store::{
    CancelOutcome, JobProgress, JobRecord, JobStatus, JobWithResult, LeasePolicy, NewJob,
    StoreResult, timestamp,
};
use crate::train::CriterionKind;

/// The columns [`from_row`] reads, in its order.
pub(super) const COLUMNS: &str = "id, status, criterion, dataset_id, spec, attempt, created_at, started_at, finished_at, iteration, max_iterations, cost, error, cancel_requested, instance";

/// A job from a row of [`COLUMNS`].
fn from_row(r: &Row) -> StoreResult<JobRecord> {
    Ok(JobRecord {
        id: r.try_get(0)?,
        status: JobStatus::from_name(r.try_get(1)?)?,
        criterion: CriterionKind::from_name(r.try_get(2)?)?,
        dataset_id: r.try_get(3)?,
        spec: serde_json::from_str(r.try_get(4)?)?,
        attempt: r.try_get::<_, i64>(5)? as u32,
        created_at: r.try_get(6)?,
        started_at: r.try_get(7)?,
        finished_at: r.try_get(8)?,
        progress: JobProgress {
            iteration: r.try_get::<_, i64>(9)? as usize,
            max_iterations: r.try_get::<_, i64>(10)? as usize,
            cost: r.try_get(11)?,
        },
        error: r.try_get(12)?,
        cancel_requested: r.try_get(13)?,
        instance: r.try_get(14)?,
    })
}

/// Enqueues a job (part of a batch's transaction); the record as written.
pub(super) fn insert(
    c: &mut impl GenericClient,
    id: String,
    job: NewJob,
    created_at: &str,
) -> StoreResult<JobRecord> {
    let mut uses = job.uses.clone();
    uses.push(job.dataset_id.clone());
    c.execute(
        "INSERT INTO jobs (id, status, criterion, dataset_id, uses, spec, created_at, max_iterations, depends_on, study_id) VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10)",
        &[
            &id,
            &st(JobStatus::Queued),
            &job.criterion.name(),
            &job.dataset_id,
            &serde_json::to_string(&uses)?,
            &serde_json::to_string(&job.spec)?,
            &created_at,
            &(job.max_iterations as i64),
            &job.depends_on,
            &job.study_id,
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
pub(super) fn count_queued(c: &mut impl GenericClient) -> StoreResult<usize> {
    let row = c.query_one(
        "SELECT COUNT(*) FROM jobs WHERE status = $1",
        &[&st(JobStatus::Queued)],
    )?;
    Ok(row.try_get::<_, i64>(0)? as usize)
}

/// An unfinished job that reads the dataset, if any.
pub(super) fn unfinished_user_of(
    c: &mut impl GenericClient,
    dataset_id: &str,
) -> StoreResult<Option<String>> {
    let row = c.query_opt(
        "SELECT id FROM jobs WHERE status IN ($1, $2) AND uses::jsonb ? $3 LIMIT 1",
        &[&st(JobStatus::Queued), &st(JobStatus::Running), &dataset_id],
    )?;
    Ok(row.map(|r| r.try_get(0)).transpose()?)
}

/// One job.
pub(super) fn get(c: &mut impl GenericClient, id: &str) -> StoreResult<Option<JobRecord>> {
    let sql = format!("SELECT {COLUMNS} FROM jobs WHERE id = $1");
    c.query_opt(&sql, &[&id])?
        .as_ref()
        .map(from_row)
        .transpose()
}

/// Jobs in creation order after the job `after`, at most `limit`.
pub(super) fn list(
    c: &mut impl GenericClient,
    after: Option<&str>,
    limit: usize,
) -> StoreResult<Vec<JobRecord>> {
    let sql = format!(
        "SELECT {COLUMNS} FROM jobs WHERE seq > COALESCE((SELECT seq FROM jobs WHERE id = $1), 0) ORDER BY seq LIMIT $2"
    );
    c.query(&sql, &[&after.unwrap_or(""), &(limit as i64)])?
        .iter()
        .map(from_row)
        .collect()
}

/// The result document of a job, if it has one.
pub(super) fn result(
    c: &mut impl GenericClient,
    id: &str,
) -> StoreResult<Option<serde_json::Value>> {
    let row = c.query_opt("SELECT result FROM jobs WHERE id = $1", &[&id])?;
    let text: Option<String> = row.map(|r| r.try_get(0)).transpose()?.flatten();
    Ok(text.map(|t| serde_json::from_str(&t)).transpose()?)
}

/// The jobs of a study in creation order, with their results.
pub(super) fn of_study(
    c: &mut impl GenericClient,
    study_id: &str,
) -> StoreResult<Vec<JobWithResult>> {
    let sql = format!("SELECT {COLUMNS}, result FROM jobs WHERE study_id = $1 ORDER BY seq");
    c.query(&sql, &[&study_id])?
        .iter()
        .map(|r| {
            let result = r
                .try_get::<_, Option<String>>(15)?
                .map(|t| serde_json::from_str(&t))
                .transpose()?;
            Ok((from_row(r)?, result))
        })
        .collect()
}

/// What a claim needs besides the table: the time, the lease policy, who claims.
pub(super) struct Claim<'a> {
    /// Now, ms since the epoch.
    pub now_ms: i64,
    /// Lease length and attempt limit.
    pub leases: LeasePolicy,
    /// The claiming instance's name, recorded on the job.
    pub instance: &'a str,
}

/// Takes the oldest runnable job — queued with its prerequisite met, or running with its
/// lease run out — and leases it with the next attempt. On the way, fails the jobs that can
/// no longer run. Rows another instance's claim holds are skipped, not waited for.
pub(super) fn claim_next(
    c: &mut impl GenericClient,
    claim: &Claim<'_>,
) -> StoreResult<Option<JobRecord>> {
    fail_orphans(c)?;
    fail_lost(c, claim.now_ms, claim.leases.max_attempts)?;
    let mut tx = c.transaction()?;
    let Some(row) = tx.query_opt(
        "SELECT id FROM jobs j WHERE (status = $1 AND (depends_on IS NULL OR EXISTS (SELECT 1 FROM jobs d WHERE d.id = j.depends_on AND d.status = $2))) OR (status = $3 AND lease_until < $4) ORDER BY seq LIMIT 1 FOR UPDATE OF j SKIP LOCKED",
        &[
            &st(JobStatus::Queued),
            &st(JobStatus::Succeeded),
            &st(JobStatus::Running),
            &claim.now_ms,
        ],
    )?
    else {
        tx.commit()?;
        return Ok(None);
    };
    let id: String = row.try_get(0)?;
    let sql = format!(
        "UPDATE jobs SET status = $2, attempt = attempt + 1, started_at = $3, iteration = 0, cost = NULL, lease_until = $4, instance = $5 WHERE id = $1 RETURNING {COLUMNS}"
    );
    let job = tx.query_one(
        &sql,
        &[
            &id,
            &st(JobStatus::Running),
            &timestamp(),
            &(claim.now_ms + claim.leases.lease_ms),
            &claim.instance,
        ],
    )?;
    let job = from_row(&job)?;
    tx.commit()?;
    Ok(Some(job))
}

/// Fails the queued jobs whose prerequisite ended without a model: they cannot run.
fn fail_orphans(c: &mut impl GenericClient) -> StoreResult<()> {
    c.execute(
        "UPDATE jobs SET status = $1, finished_at = $3, error = 'the job it starts from (' || depends_on || ') did not succeed' WHERE status = $4 AND depends_on IN (SELECT id FROM jobs WHERE status IN ($1, $2))",
        &[
            &st(JobStatus::Failed),
            &st(JobStatus::Cancelled),
            &timestamp(),
            &st(JobStatus::Queued),
        ],
    )?;
    Ok(())
}

/// Fails the running jobs whose lease ran out (their worker was lost) after their last
/// allowed attempt; the others of them are claimed again.
fn fail_lost(c: &mut impl GenericClient, now_ms: i64, max_attempts: u32) -> StoreResult<()> {
    c.execute(
        "UPDATE jobs SET status = $1, finished_at = $2, error = 'its worker was lost ' || attempt || ' times (lease expired); giving up', checkpoint = NULL WHERE status = $3 AND lease_until < $4 AND attempt >= $5",
        &[
            &st(JobStatus::Failed),
            &timestamp(),
            &st(JobStatus::Running),
            &now_ms,
            &(max_attempts as i64),
        ],
    )?;
    Ok(())
}

/// Records progress and renews the lease; false when the job is no longer this attempt's.
pub(super) fn update_progress(
    c: &mut impl GenericClient,
    id: &str,
    attempt: u32,
    p: JobProgress,
    lease_until: i64,
) -> StoreResult<bool> {
    let n = c.execute(
        "UPDATE jobs SET iteration = $3, max_iterations = $4, cost = $5, lease_until = $6 WHERE id = $1 AND attempt = $2 AND status = $7",
        &[
            &id,
            &(attempt as i64),
            &(p.iteration as i64),
            &(p.max_iterations as i64),
            &p.cost,
            &lease_until,
            &st(JobStatus::Running),
        ],
    )?;
    Ok(n == 1)
}

/// Moves a running job of this attempt to a final state and drops its checkpoint.
pub(super) fn finish(
    c: &mut impl GenericClient,
    id: &str,
    attempt: u32,
    status: JobStatus,
    result: Option<&serde_json::Value>,
    error: Option<&str>,
) -> StoreResult<bool> {
    let n = c.execute(
        "UPDATE jobs SET status = $3, result = $4, error = $5, finished_at = $6, checkpoint = NULL WHERE id = $1 AND attempt = $2 AND status = $7",
        &[
            &id,
            &(attempt as i64),
            &st(status),
            &result.map(serde_json::to_string).transpose()?,
            &error,
            &timestamp(),
            &st(JobStatus::Running),
        ],
    )?;
    Ok(n == 1)
}

/// Saves a running job's optimizer state for this attempt.
pub(super) fn save_checkpoint(
    c: &mut impl GenericClient,
    id: &str,
    attempt: u32,
    state: &[u8],
) -> StoreResult<bool> {
    let n = c.execute(
        "UPDATE jobs SET checkpoint = $3 WHERE id = $1 AND attempt = $2 AND status = $4",
        &[&id, &(attempt as i64), &state, &st(JobStatus::Running)],
    )?;
    Ok(n == 1)
}

/// The last optimizer state saved for a job.
pub(super) fn checkpoint(c: &mut impl GenericClient, id: &str) -> StoreResult<Option<Vec<u8>>> {
    let row = c.query_opt("SELECT checkpoint FROM jobs WHERE id = $1", &[&id])?;
    Ok(row.map(|r| r.try_get(0)).transpose()?.flatten())
}

/// Gives a running job of this attempt back to the queue.
pub(super) fn release(c: &mut impl GenericClient, id: &str, attempt: u32) -> StoreResult<bool> {
    let n = c.execute(
        "UPDATE jobs SET status = $3, started_at = NULL, lease_until = NULL WHERE id = $1 AND attempt = $2 AND status = $4",
        &[
            &id,
            &(attempt as i64),
            &st(JobStatus::Queued),
            &st(JobStatus::Running),
        ],
    )?;
    Ok(n == 1)
}

/// Cancels a queued job at once, flags a running one (whichever instance runs it: its
/// worker reads the flag at its next progress write).
pub(super) fn request_cancel(c: &mut impl GenericClient, id: &str) -> StoreResult<CancelOutcome> {
    let mut tx = c.transaction()?;
    let locked = tx.query_opt("SELECT status FROM jobs WHERE id = $1 FOR UPDATE", &[&id])?;
    let Some(row) = locked else {
        return Ok(CancelOutcome::NotFound);
    };
    match JobStatus::from_name(row.try_get(0)?)? {
        JobStatus::Queued => {
            tx.execute(
                "UPDATE jobs SET status = $2, finished_at = $3, cancel_requested = TRUE, checkpoint = NULL WHERE id = $1",
                &[&id, &st(JobStatus::Cancelled), &timestamp()],
            )?;
        }
        JobStatus::Running => {
            tx.execute(
                "UPDATE jobs SET cancel_requested = TRUE WHERE id = $1",
                &[&id],
            )?;
        }
        _ => {
            let job = get(&mut tx, id)?.expect("the locked job exists");
            return Ok(CancelOutcome::AlreadyFinal(job));
        }
    }
    let job = get(&mut tx, id)?.expect("the locked job exists");
    tx.commit()?;
    Ok(CancelOutcome::Accepted(job))
}

/// Cancels the queued jobs of a study and flags its running ones (part of the study's
/// cancel transaction); the ids of the running ones.
pub(super) fn cancel_of_study(
    c: &mut impl GenericClient,
    study_id: &str,
) -> StoreResult<Vec<String>> {
    c.execute(
        "UPDATE jobs SET status = $1, finished_at = $2, cancel_requested = TRUE, checkpoint = NULL WHERE study_id = $3 AND status = $4",
        &[
            &st(JobStatus::Cancelled),
            &timestamp(),
            &study_id,
            &st(JobStatus::Queued),
        ],
    )?;
    c.query(
        "UPDATE jobs SET cancel_requested = TRUE WHERE study_id = $1 AND status = $2 RETURNING id",
        &[&study_id, &st(JobStatus::Running)],
    )?
    .iter()
    .map(|r| Ok(r.try_get(0)?))
    .collect()
}

/// At start-up: the jobs this instance's name claimed are left by its previous process
/// (one live process per name), so their leases are expired at once. Jobs other instances
/// run are theirs until their leases run out.
pub(super) fn requeue_own(c: &mut impl GenericClient, instance: &str) -> StoreResult<usize> {
    let n = c.execute(
        "UPDATE jobs SET lease_until = 0 WHERE status = $1 AND instance = $2",
        &[&st(JobStatus::Running), &instance],
    )?;
    Ok(n as usize)
}

/// Jobs in each state, every state listed.
pub(super) fn count_by_status(c: &mut impl GenericClient) -> StoreResult<Vec<(JobStatus, u64)>> {
    let rows = c.query("SELECT status, COUNT(*) FROM jobs GROUP BY status", &[])?;
    let mut counts: Vec<(JobStatus, u64)> = JobStatus::ALL.iter().map(|&s| (s, 0)).collect();
    for r in &rows {
        let name: &str = r.try_get(0)?;
        if let Some(c) = counts.iter_mut().find(|(s, _)| s.name() == name) {
            c.1 = r.try_get::<_, i64>(1)? as u64;
        }
    }
    Ok(counts)
}
