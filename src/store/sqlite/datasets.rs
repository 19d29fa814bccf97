//! The `datasets` and `dataset_columns` tables: a dataset's metadata in one row, each of
//! its columns in a row of its own as a blob of little-endian f64s.

use rusqlite::{Connection, Row, params};

use super::{all_rows, first_row, jobs};
use crate::store::codec::{decode_f64s, encode_f64s};
use crate::store::{Columns, DatasetMeta, DeleteOutcome, NewDataset, StoreError, StoreResult};

/// The columns [`from_row`] reads, in its order.
const COLUMNS: &str = "id, name, n, ts, columns, source, simulation, created_at, experiments";

/// Dataset metadata from a row of [`COLUMNS`].
fn from_row(r: &Row<'_>) -> StoreResult<DatasetMeta> {
    let n = r.get::<_, i64>(2)? as usize;
    let experiment_samples: Vec<usize> = match r.get::<_, Option<String>>(8)? {
        Some(s) => serde_json::from_str(&s)?,
        None => vec![n],
    };
    if experiment_samples.iter().sum::<usize>() != n {
        return Err(StoreError::Corrupt(format!(
            "dataset experiments {experiment_samples:?} do not sum to its {n} samples"
        )));
    }
    Ok(DatasetMeta {
        id: r.get(0)?,
        name: r.get(1)?,
        n,
        experiments: experiment_samples.len(),
        experiment_samples,
        ts: r.get(3)?,
        columns: serde_json::from_str(&r.get::<_, String>(4)?)?,
        source: r.get(5)?,
        simulation: r
            .get::<_, Option<String>>(6)?
            .map(|s| serde_json::from_str(&s))
            .transpose()?,
        created_at: r.get(7)?,
    })
}

/// Stores a dataset's row and its columns (part of a batch's transaction); its metadata.
pub(super) fn insert(
    conn: &Connection,
    id: String,
    ds: NewDataset,
    created_at: &str,
) -> StoreResult<DatasetMeta> {
    let n = ds.columns.samples();
    let experiment_samples = ds.experiment_lengths();
    if experiment_samples.iter().sum::<usize>() != n || experiment_samples.contains(&0) {
        return Err(StoreError::Corrupt(format!(
            "experiments {experiment_samples:?} do not split the {n} samples"
        )));
    }
    let meta = DatasetMeta {
        id,
        name: ds.name,
        n,
        experiments: experiment_samples.len(),
        experiment_samples,
        ts: ds.ts,
        columns: ds.columns.names(),
        source: ds.source,
        simulation: ds.simulation,
        created_at: created_at.to_string(),
    };
    conn.execute(
        "INSERT INTO datasets (id, name, n, ts, columns, source, simulation, created_at, experiments) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9)",
        params![
            meta.id,
            meta.name,
            meta.n as i64,
            meta.ts,
            serde_json::to_string(&meta.columns)?,
            meta.source,
            meta.simulation.as_ref().map(serde_json::to_string).transpose()?,
            meta.created_at,
            // One experiment is stored as NULL, as every dataset before experiments were.
            (meta.experiments > 1)
                .then(|| serde_json::to_string(&meta.experiment_samples))
                .transpose()?
        ],
    )?;
    for (position, (name, data)) in ds.columns.iter().enumerate() {
        conn.execute(
            "INSERT INTO dataset_columns (dataset_id, position, name, data) VALUES (?1, ?2, ?3, ?4)",
            params![meta.id, position as i64, name, encode_f64s(data)],
        )?;
    }
    Ok(meta)
}

/// Whether the dataset exists.
fn exists(conn: &Connection, id: &str) -> StoreResult<bool> {
    let one = first_row(conn, "SELECT 1 FROM datasets WHERE id = ?1", [id], |r| {
        Ok(r.get::<_, i64>(0)?)
    })?;
    Ok(one.is_some())
}

/// One dataset's metadata.
pub(super) fn get(conn: &Connection, id: &str) -> StoreResult<Option<DatasetMeta>> {
    let sql = format!("SELECT {COLUMNS} FROM datasets WHERE id = ?1");
    first_row(conn, &sql, [id], from_row)
}

/// All columns of one dataset, in stored order.
pub(super) fn columns(conn: &Connection, id: &str) -> StoreResult<Option<Columns>> {
    if !exists(conn, id)? {
        return Ok(None);
    }
    let columns = all_rows(
        conn,
        "SELECT name, data FROM dataset_columns WHERE dataset_id = ?1 ORDER BY position",
        [id],
        |r| Ok((r.get(0)?, decode_f64s(&r.get::<_, Vec<u8>>(1)?)?)),
    )?;
    Ok(Some(Columns(columns)))
}

/// Datasets in creation order after the dataset `after`, at most `limit`.
pub(super) fn list(
    conn: &Connection,
    after: Option<&str>,
    limit: usize,
) -> StoreResult<Vec<DatasetMeta>> {
    let sql = format!(
        "SELECT {COLUMNS} FROM datasets WHERE seq > COALESCE((SELECT seq FROM datasets WHERE id = ?1), 0) ORDER BY seq LIMIT ?2"
    );
    all_rows(
        conn,
        &sql,
        params![after.unwrap_or(""), limit as i64],
        from_row,
    )
}

/// Deletes a dataset and its columns unless an unfinished job reads it.
pub(super) fn delete(conn: &mut Connection, id: &str) -> StoreResult<DeleteOutcome> {
    let tx = conn.transaction()?;
    if !exists(&tx, id)? {
        return Ok(DeleteOutcome::NotFound);
    }
    if let Some(job) = jobs::unfinished_user_of(&tx, id)? {
        return Ok(DeleteOutcome::InUse(job));
    }
    tx.execute("DELETE FROM dataset_columns WHERE dataset_id = ?1", [id])?;
    tx.execute("DELETE FROM datasets WHERE id = ?1", [id])?;
    tx.commit()?;
    Ok(DeleteOutcome::Deleted)
}
