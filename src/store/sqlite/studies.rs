//! The `studies` table: one row per Monte-Carlo study; its runs are rows of `jobs`.

use rusqlite::{Connection, params};

use super::{first_row, immediate, jobs};
use crate::store::{NewStudy, StoreResult, StudyRecord};

/// Stores a study's row (part of a batch's transaction); the record as written.
pub(super) fn insert(
    conn: &Connection,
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
    conn.execute(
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

/// One study.
pub(super) fn get(conn: &Connection, id: &str) -> StoreResult<Option<StudyRecord>> {
    first_row(
        conn,
        "SELECT id, spec, phi0_job_id, test_dataset_id, cancelled, created_at FROM studies WHERE id = ?1",
        [id],
        |r| {
            Ok(StudyRecord {
                id: r.get(0)?,
                spec: serde_json::from_str(&r.get::<_, String>(1)?)?,
                phi0_job_id: r.get(2)?,
                test_dataset_id: r.get(3)?,
                cancelled: r.get::<_, i64>(4)? != 0,
                created_at: r.get(5)?,
            })
        },
    )
}

/// Marks a study cancelled, cancels its queued jobs and flags its running ones, in one
/// transaction; the ids of the running ones.
pub(super) fn cancel(conn: &mut Connection, id: &str) -> StoreResult<Vec<String>> {
    let tx = immediate(conn)?;
    tx.execute("UPDATE studies SET cancelled = 1 WHERE id = ?1", [id])?;
    let running = jobs::cancel_of_study(&tx, id)?;
    tx.commit()?;
    Ok(running)
}
