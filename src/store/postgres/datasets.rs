//! The `datasets` and `dataset_columns` tables: a dataset's metadata in one row, each of
//! its columns in a row of its own as `bytea` of little-endian f64s (the shared codec).

use postgres::{GenericClient, Row};

use super::jobs;
use crate::store::codec::{StoredName, decode_f64s, encode_f64s};
use crate::store::{
    Columns, DatasetMeta, DatasetSource, DeleteOutcome, NewDataset, StoreError, StoreResult,
};

/// The columns [`from_row`] reads, in its order.
const COLUMNS: &str = "id, name, n, ts, columns, source, simulation, created_at, experiments";

/// Dataset metadata from a row of [`COLUMNS`].
fn from_row(r: &Row) -> StoreResult<DatasetMeta> {
    let n = r.try_get::<_, i64>(2)? as usize;
    let experiment_samples: Vec<usize> = match r.try_get::<_, Option<&str>>(8)? {
        Some(s) => serde_json::from_str(s)?,
        None => vec![n],
    };
    if experiment_samples.iter().sum::<usize>() != n {
        return Err(StoreError::Corrupt(format!(
            "dataset experiments {experiment_samples:?} do not sum to its {n} samples"
        )));
    }
    Ok(DatasetMeta {
        id: r.try_get(0)?,
        name: r.try_get(1)?,
        n,
        experiments: experiment_samples.len(),
        experiment_samples,
        ts: r.try_get(3)?,
        columns: serde_json::from_str(r.try_get(4)?)?,
        source: DatasetSource::from_name(r.try_get(5)?)?,
        simulation: r
            .try_get::<_, Option<&str>>(6)?
            .map(serde_json::from_str)
            .transpose()?,
        created_at: r.try_get(7)?,
    })
}

/// Stores a dataset's row and its columns (part of a batch's transaction); its metadata.
pub(super) fn insert(
    c: &mut impl GenericClient,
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
    c.execute(
        "INSERT INTO datasets (id, name, n, ts, columns, source, simulation, created_at, experiments) VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9)",
        &[
            &meta.id,
            &meta.name,
            &(meta.n as i64),
            &meta.ts,
            &serde_json::to_string(&meta.columns)?,
            &meta.source.name(),
            &meta.simulation.as_ref().map(serde_json::to_string).transpose()?,
            &meta.created_at,
            // One experiment is stored as NULL, as in SQLite.
            &(meta.experiments > 1)
                .then(|| serde_json::to_string(&meta.experiment_samples))
                .transpose()?,
        ],
    )?;
    let insert = c.prepare(
        "INSERT INTO dataset_columns (dataset_id, position, name, data) VALUES ($1, $2, $3, $4)",
    )?;
    for (position, (name, data)) in ds.columns.iter().enumerate() {
        c.execute(
            &insert,
            &[&meta.id, &(position as i64), name, &encode_f64s(data)],
        )?;
    }
    Ok(meta)
}

/// Whether the dataset exists; `lock` also locks its row until the transaction ends.
fn exists(c: &mut impl GenericClient, id: &str, lock: bool) -> StoreResult<bool> {
    let sql = if lock {
        "SELECT 1 FROM datasets WHERE id = $1 FOR UPDATE"
    } else {
        "SELECT 1 FROM datasets WHERE id = $1"
    };
    Ok(c.query_opt(sql, &[&id])?.is_some())
}

/// One dataset's metadata.
pub(super) fn get(c: &mut impl GenericClient, id: &str) -> StoreResult<Option<DatasetMeta>> {
    let sql = format!("SELECT {COLUMNS} FROM datasets WHERE id = $1");
    c.query_opt(&sql, &[&id])?
        .as_ref()
        .map(from_row)
        .transpose()
}

/// All columns of one dataset, in stored order (one snapshot: a concurrent delete shows
/// either all of them or none).
pub(super) fn columns(c: &mut postgres::Client, id: &str) -> StoreResult<Option<Columns>> {
    let mut tx = c
        .build_transaction()
        .read_only(true)
        .isolation_level(postgres::IsolationLevel::RepeatableRead)
        .start()?;
    if !exists(&mut tx, id, false)? {
        return Ok(None);
    }
    let rows = tx.query(
        "SELECT name, data FROM dataset_columns WHERE dataset_id = $1 ORDER BY position",
        &[&id],
    )?;
    tx.commit()?;
    let columns = rows
        .iter()
        .map(|r| Ok((r.try_get(0)?, decode_f64s(r.try_get(1)?)?)))
        .collect::<StoreResult<Vec<_>>>()?;
    Ok(Some(Columns(columns)))
}

/// Datasets in creation order after the dataset `after`, at most `limit`.
pub(super) fn list(
    c: &mut impl GenericClient,
    after: Option<&str>,
    limit: usize,
) -> StoreResult<Vec<DatasetMeta>> {
    let sql = format!(
        "SELECT {COLUMNS} FROM datasets WHERE seq > COALESCE((SELECT seq FROM datasets WHERE id = $1), 0) ORDER BY seq LIMIT $2"
    );
    c.query(&sql, &[&after.unwrap_or(""), &(limit as i64)])?
        .iter()
        .map(from_row)
        .collect()
}

/// Deletes a dataset and its columns unless an unfinished job reads it.
pub(super) fn delete(c: &mut impl GenericClient, id: &str) -> StoreResult<DeleteOutcome> {
    let mut tx = c.transaction()?;
    if !exists(&mut tx, id, true)? {
        return Ok(DeleteOutcome::NotFound);
    }
    if let Some(job) = jobs::unfinished_user_of(&mut tx, id)? {
        return Ok(DeleteOutcome::InUse(job));
    }
    tx.execute("DELETE FROM dataset_columns WHERE dataset_id = $1", &[&id])?;
    tx.execute("DELETE FROM datasets WHERE id = $1", &[&id])?;
    tx.commit()?;
    Ok(DeleteOutcome::Deleted)
}
