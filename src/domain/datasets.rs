//! Uploaded datasets: the checks a dataset's signals must pass before they are stored.

use super::{DomainError, FieldErrors};
use crate::store::{Columns, DatasetSource, NewDataset};

/// Most samples per dataset column (10 million: 2.8 h at 1 kHz, 80 MB per column).
pub const MAX_SAMPLES: usize = 10_000_000;

/// An uploaded dataset ready to store, once its sample time `ts` (s) and its columns
/// pass [`validate_columns`].
pub fn upload(ts: f64, name: Option<String>, columns: Columns) -> Result<NewDataset, DomainError> {
    validate_columns(ts, &columns)?;
    Ok(NewDataset {
        name,
        ts,
        source: DatasetSource::Upload,
        simulation: None,
        columns,
        experiment_samples: vec![],
    })
}

/// An uploaded dataset of several experiments (each a set of named columns, e.g. u, y and
/// r), stored concatenated with their lengths. Every experiment must have the columns of
/// the first and pass [`validate_columns`]; errors point at `/experiments/{i}/...`.
pub fn upload_experiments(
    ts: f64,
    name: Option<String>,
    experiments: Vec<Columns>,
) -> Result<NewDataset, DomainError> {
    let mut errors = FieldErrors::default();
    errors.gather(check_ts(ts))?;
    if experiments.is_empty() {
        errors.push("/experiments", "needs at least one experiment");
        return errors.finish().map(|_| unreachable!("an error was pushed"));
    }
    let names = experiments[0].names();
    let mut total = 0usize;
    for (i, ex) in experiments.iter().enumerate() {
        let at = format!("/experiments/{i}");
        for want in &names {
            if ex.get(want).is_none() {
                errors.push(
                    format!("{at}/{want}"),
                    format!(
                        "experiment 0 has a {want} column; every experiment needs the same columns"
                    ),
                );
            }
        }
        for got in ex.names().iter().filter(|n| !names.contains(n)) {
            errors.push(
                format!("{at}/{got}"),
                format!(
                    "experiment 0 has no {got} column; every experiment needs the same columns"
                ),
            );
        }
        errors.gather(validate_columns(ts, ex).map_err(|e| e.under(&at)))?;
        total = total.saturating_add(ex.samples());
    }
    if total > MAX_SAMPLES {
        errors.push(
            "/experiments",
            format!("{total} samples in all, at most {MAX_SAMPLES} allowed"),
        );
    }
    errors.finish()?;
    let experiment_samples = experiments.iter().map(Columns::samples).collect();
    Ok(NewDataset {
        name,
        ts,
        source: DatasetSource::Upload,
        simulation: None,
        columns: concatenate(&names, &experiments),
        experiment_samples,
    })
}

/// The columns `names` of every experiment, one after the other.
pub fn concatenate(names: &[String], experiments: &[Columns]) -> Columns {
    Columns(
        names
            .iter()
            .map(|n| {
                let v = experiments
                    .iter()
                    .flat_map(|ex| ex.get(n).unwrap_or_default().iter().copied())
                    .collect();
                (n.clone(), v)
            })
            .collect(),
    )
}

/// Splits columns by an experiment label per row: rows with the same label must be one
/// contiguous block. Returns the block lengths in order; the error names the first row
/// (0-based data row) whose label was already used by an earlier block.
pub fn experiment_blocks(labels: &[String]) -> Result<Vec<usize>, DomainError> {
    let mut lengths: Vec<usize> = Vec::new();
    let mut seen = std::collections::HashSet::new();
    for (row, label) in labels.iter().enumerate() {
        if row > 0 && labels[row - 1] == *label {
            if let Some(last) = lengths.last_mut() {
                *last += 1;
            }
            continue;
        }
        if !seen.insert(label.as_str()) {
            return Err(DomainError::field(
                format!("/experiment/{row}"),
                format!(
                    "experiment {label:?} appears again after another one; each experiment's rows must be one contiguous block"
                ),
            ));
        }
        lengths.push(1);
    }
    Ok(lengths)
}

/// Checks a sample time given on its own (s): positive and finite.
pub fn check_ts(ts: f64) -> Result<(), DomainError> {
    if ts.is_finite() && ts > 0.0 {
        Ok(())
    } else {
        Err(DomainError::field(
            "/ts",
            "sample time must be positive and finite (s)",
        ))
    }
}

/// Checks signals of a dataset: equal lengths, finite, within the limits; every problem
/// is reported.
pub fn validate_columns(ts: f64, columns: &Columns) -> Result<(), DomainError> {
    let mut errors = FieldErrors::default();
    errors.gather(check_ts(ts))?;
    let n = columns.samples();
    for (name, data) in columns.iter() {
        if data.len() != n {
            errors.push(
                format!("/{name}"),
                format!("has {} samples, {} has {n}", data.len(), columns[0].0),
            );
        }
        if data.len() > MAX_SAMPLES {
            errors.push(
                format!("/{name}"),
                format!("has {} samples, at most {MAX_SAMPLES} allowed", data.len()),
            );
        }
        if let Some(i) = data.iter().position(|v| !v.is_finite()) {
            errors.push(format!("/{name}/{i}"), "must be a finite number");
        }
    }
    if n < 3 {
        errors.push("/u", format!("a dataset needs at least 3 samples, got {n}"));
    }
    errors.finish()
}

/// Sample time (s) from a `t` column: its mean step, which must be uniform to 1e-6
/// relative.
pub fn ts_from_t(t: &[f64]) -> Result<f64, DomainError> {
    if t.len() < 2 {
        return Err(DomainError::field(
            "/t",
            "needs at least 2 samples to give ts",
        ));
    }
    let ts = (t[t.len() - 1] - t[0]) / (t.len() - 1) as f64;
    for (i, w) in t.windows(2).enumerate() {
        if ((w[1] - w[0]) - ts).abs() > 1e-6 * ts.abs() {
            return Err(DomainError::field(
                format!("/t/{}", i + 1),
                format!(
                    "time steps must be uniform; step {} differs from the mean {ts}",
                    w[1] - w[0]
                ),
            ));
        }
    }
    Ok(ts)
}

#[cfg(test)]
mod tests;
