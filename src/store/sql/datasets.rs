//! The `datasets` and `dataset_columns` tables: a dataset's metadata in one row, each of
//! its columns in a row of its own as a blob of little-endian f64s (the shared codec).

use super::{Param, Row, Sql, jobs};
use crate::store::codec::{decode_f64s, encode_f64s};
use crate::store::{Columns, DatasetMeta, DeleteOutcome, NewDataset, StoreError, StoreResult};

/// The columns [`from_row`] reads, in its order.
const COLUMNS: &str = "id, name, n, ts, columns, source, simulation, created_at, experiments";

/// Dataset metadata from a row of [`COLUMNS`].
fn from_row(r: &Row) -> StoreResult<DatasetMeta> {
    let n = r.int(2)? as usize;
    let experiment_samples: Vec<usize> = r.opt_json(8)?.unwrap_or_else(|| vec![n]);
    if experiment_samples.iter().sum::<usize>() != n {
        return Err(StoreError::Corrupt(format!(
            "dataset experiments {experiment_samples:?} do not sum to its {n} samples"
        )));
    }
    Ok(DatasetMeta {
        id: r.string(0)?,
        name: r.opt_string(1)?,
        n,
        experiments: experiment_samples.len(),
        experiment_samples,
        ts: r.real(3)?,
        columns: r.json(4)?,
        source: r.name(5)?,
        simulation: r.opt_json(6)?,
        created_at: r.string(7)?,
    })
}

/// Stores a dataset's row and its columns (part of a batch's transaction); its metadata.
pub(crate) fn insert(
    c: &mut dyn Sql,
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
    let simulation = meta
        .simulation
        .as_ref()
        .map(serde_json::to_string)
        .transpose()?;
    // One experiment is stored as NULL, as every dataset before experiments were.
    let experiments = (meta.experiments > 1)
        .then(|| serde_json::to_string(&meta.experiment_samples))
        .transpose()?;
    c.execute(
        "INSERT INTO datasets (id, name, n, ts, columns, source, simulation, created_at, experiments) VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9)",
        &[
            Param::text(&meta.id),
            Param::Text(meta.name.as_deref()),
            Param::count(meta.n),
            Param::Real(Some(meta.ts)),
            Param::text(&serde_json::to_string(&meta.columns)?),
            Param::name(meta.source),
            Param::Text(simulation.as_deref()),
            Param::text(&meta.created_at),
            Param::Text(experiments.as_deref()),
        ],
    )?;
    for (position, (name, data)) in ds.columns.iter().enumerate() {
        c.execute(
            "INSERT INTO dataset_columns (dataset_id, position, name, data) VALUES ($1, $2, $3, $4)",
            &[
                Param::text(&meta.id),
                Param::count(position),
                Param::text(name),
                Param::Blob(Some(&encode_f64s(data))),
            ],
        )?;
    }
    Ok(meta)
}

/// Whether the dataset exists; `lock` also locks its row until the transaction ends.
fn exists(c: &mut dyn Sql, id: &str, lock: bool) -> StoreResult<bool> {
    let lock = if lock { c.dialect().row_lock } else { "" };
    let sql = format!("SELECT 1 FROM datasets WHERE id = $1{lock}");
    Ok(c.query_opt(&sql, &[Param::text(id)])?.is_some())
}

/// One dataset's metadata.
pub(crate) fn get(c: &mut dyn Sql, id: &str) -> StoreResult<Option<DatasetMeta>> {
    let sql = format!("SELECT {COLUMNS} FROM datasets WHERE id = $1");
    c.query_opt(&sql, &[Param::text(id)])?
        .as_ref()
        .map(from_row)
        .transpose()
}

/// All columns of one dataset, in stored order (read in one snapshot: a concurrent delete
/// shows either all of them or none).
pub(crate) fn columns(c: &mut dyn Sql, id: &str) -> StoreResult<Option<Columns>> {
    if !exists(c, id, false)? {
        return Ok(None);
    }
    let rows = c.query(
        "SELECT name, data FROM dataset_columns WHERE dataset_id = $1 ORDER BY position",
        &[Param::text(id)],
    )?;
    let columns = rows
        .iter()
        .map(|r| Ok((r.string(0)?, decode_f64s(r.blob(1)?)?)))
        .collect::<StoreResult<Vec<_>>>()?;
    Ok(Some(Columns(columns)))
}

/// Datasets in creation order after the dataset `after`, at most `limit`.
pub(crate) fn list(
    c: &mut dyn Sql,
    after: Option<&str>,
    limit: usize,
) -> StoreResult<Vec<DatasetMeta>> {
    let sql = format!(
        "SELECT {COLUMNS} FROM datasets WHERE seq > COALESCE((SELECT seq FROM datasets WHERE id = $1), 0) ORDER BY seq LIMIT $2"
    );
    let params = [Param::text(after.unwrap_or("")), Param::count(limit)];
    c.query(&sql, &params)?.iter().map(from_row).collect()
}

/// Deletes a dataset and its columns unless an unfinished job reads it (in a transaction).
pub(crate) fn delete(tx: &mut dyn Sql, id: &str) -> StoreResult<DeleteOutcome> {
    if !exists(tx, id, true)? {
        return Ok(DeleteOutcome::NotFound);
    }
    if let Some(job) = jobs::unfinished_user_of(tx, id)? {
        return Ok(DeleteOutcome::InUse(job));
    }
    let params = [Param::text(id)];
    tx.execute("DELETE FROM dataset_columns WHERE dataset_id = $1", &params)?;
    tx.execute("DELETE FROM datasets WHERE id = $1", &params)?;
    Ok(DeleteOutcome::Deleted)
}
