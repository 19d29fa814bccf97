//! The `studies` table: one row per Monte-Carlo study; its runs are rows of `jobs`, so
//! every instance's workers train them.

use postgres::GenericClient;

use super::jobs;
use crate::store::{NewStudy, StoreResult, StudyRecord};

/// Stores a study's row (part of a batch's transaction); the record as written.
pub(super) fn insert(
    c: &mut impl GenericClient,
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
    c.execute(
        "INSERT INTO studies (id, spec, phi0_job_id, test_dataset_id, created_at) VALUES ($1, $2, $3, $4, $5)",
        &[
            &rec.id,
            &serde_json::to_string(&rec.spec)?,
            &rec.phi0_job_id,
            &rec.test_dataset_id,
            &rec.created_at,
        ],
    )?;
    Ok(rec)
}

/// One study.
pub(super) fn get(c: &mut impl GenericClient, id: &str) -> StoreResult<Option<StudyRecord>> {
    let row = c.query_opt(
        "SELECT id, spec, phi0_job_id, test_dataset_id, cancelled, created_at FROM studies WHERE id = $1",
        &[&id],
    )?;
    row.map(|r| {
        Ok(StudyRecord {
            id: r.try_get(0)?,
            spec: serde_json::from_str(r.try_get(1)?)?,
            phi0_job_id: r.try_get(2)?,
            test_dataset_id: r.try_get(3)?,
            cancelled: r.try_get(4)?,
            created_at: r.try_get(5)?,
        })
    })
    .transpose()
}

/// Marks a study cancelled, cancels its queued jobs and flags its running ones, in one
/// transaction; the ids of the running ones.
pub(super) fn cancel(c: &mut impl GenericClient, id: &str) -> StoreResult<Vec<String>> {
    let mut tx = c.transaction()?;
    tx.execute("UPDATE studies SET cancelled = TRUE WHERE id = $1", &[&id])?;
    let running = jobs::cancel_of_study(&mut tx, id)?;
    tx.commit()?;
    Ok(running)
}
