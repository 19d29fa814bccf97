//! The `studies` table: one row per Monte-Carlo study; its runs are rows of `jobs`, so
//! every worker sharing the store trains them.

use super::{Param, Sql, jobs};
use crate::store::{NewStudy, StoreResult, StudyRecord};

/// Stores a study's row (part of a batch's transaction); the record as written.
pub(crate) fn insert(
    c: &mut dyn Sql,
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
            Param::text(&rec.id),
            Param::text(&serde_json::to_string(&rec.spec)?),
            Param::text(&rec.phi0_job_id),
            Param::text(&rec.test_dataset_id),
            Param::text(&rec.created_at),
        ],
    )?;
    Ok(rec)
}

/// One study.
pub(crate) fn get(c: &mut dyn Sql, id: &str) -> StoreResult<Option<StudyRecord>> {
    let row = c.query_opt(
        "SELECT id, spec, phi0_job_id, test_dataset_id, cancelled, created_at FROM studies WHERE id = $1",
        &[Param::text(id)],
    )?;
    row.map(|r| {
        Ok(StudyRecord {
            id: r.string(0)?,
            spec: r.json(1)?,
            phi0_job_id: r.string(2)?,
            test_dataset_id: r.string(3)?,
            cancelled: r.bool(4)?,
            created_at: r.string(5)?,
        })
    })
    .transpose()
}

/// Marks a study cancelled, cancels its queued jobs and flags its running ones (in one
/// transaction); the ids of the running ones.
pub(crate) fn cancel(tx: &mut dyn Sql, id: &str) -> StoreResult<Vec<String>> {
    tx.execute(
        "UPDATE studies SET cancelled = TRUE WHERE id = $1",
        &[Param::text(id)],
    )?;
    jobs::cancel_of_study(tx, id)
}
