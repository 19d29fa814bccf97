//! The migration runner both backends share: the schema as numbered SQL steps (a backend's
//! `migrations/NNNN_name.sql`), applied in order, each once, in the caller's transaction
//! together with the record of what ran (`schema_migrations`); a store that had a step
//! this build does not know (made by newer code) is refused. A crash during a migration
//! leaves the store as it was.

use super::{Param, Sql};
use crate::store::{StoreError, StoreResult, timestamp};

/// One step of the schema, named as its file: `NNNN_what`.
pub(crate) struct Migration {
    /// The file's name without `.sql`: its number, `_`, what it does.
    pub file: &'static str,
    /// The statements.
    pub sql: &'static str,
}

impl Migration {
    /// Its number; steps run in increasing order.
    pub(crate) fn version(&self) -> i64 {
        let digits = self.file.split('_').next().unwrap_or_default();
        digits
            .parse()
            .expect("a migration file starts with its number")
    }

    /// What it does, as its file is named.
    pub(crate) fn name(&self) -> &'static str {
        self.file
            .split_once('_')
            .map_or(self.file, |(_, name)| name)
    }
}

/// The steps of the calling backend's `migrations/` folder, named by their files (without
/// `.sql`), in order: `steps!["0001_initial", "0002_more"]`.
macro_rules! steps {
    ($($file:literal),* $(,)?) => {
        &[$($crate::store::sql::migrations::Migration {
            file: $file,
            sql: include_str!(concat!("migrations/", $file, ".sql")),
        }),*]
    };
}
pub(crate) use steps;

/// Applies to `tx` the steps it has not had, after checking it had none this build lacks.
/// The record table must exist.
pub(crate) fn apply(tx: &mut dyn Sql, steps: &[Migration]) -> StoreResult<()> {
    let applied = tx
        .query("SELECT version FROM schema_migrations", &[])?
        .iter()
        .map(|r| r.int(0))
        .collect::<StoreResult<Vec<i64>>>()?;
    if let Some(&unknown) = applied
        .iter()
        .find(|v| !steps.iter().any(|m| m.version() == **v))
    {
        return Err(StoreError::UnknownMigration(unknown));
    }
    for m in steps.iter().filter(|m| !applied.contains(&m.version())) {
        tx.batch(m.sql)?;
        record(tx, m)?;
    }
    Ok(())
}

/// Notes that a step ran.
pub(crate) fn record(tx: &mut dyn Sql, m: &Migration) -> StoreResult<()> {
    tx.execute(
        "INSERT INTO schema_migrations (version, name, applied_at) VALUES ($1, $2, $3)",
        &[
            Param::Int(m.version()),
            Param::text(m.name()),
            Param::text(&timestamp()),
        ],
    )?;
    Ok(())
}

/// Checks that a backend's steps are numbered 1, 2, … in order, each with statements.
#[cfg(test)]
pub(crate) fn assert_numbered(steps: &[Migration]) {
    for (i, m) in steps.iter().enumerate() {
        assert_eq!(m.version(), i as i64 + 1, "{}", m.file);
        assert!(
            !m.name().is_empty() && !m.sql.trim().is_empty(),
            "{}",
            m.file
        );
    }
}
