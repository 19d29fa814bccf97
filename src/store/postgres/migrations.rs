//! The schema as numbered SQL steps (`migrations/NNNN_name.sql`), applied at start in
//! order, each once, in one transaction with the record of what ran (`schema_migrations`),
//! under a transaction-level advisory lock: instances starting together on one database
//! migrate it one after the other, and the later ones find nothing left to do.

use postgres::Client;

use crate::store::{StoreError, StoreResult, timestamp};

/// One step of the schema.
struct Migration {
    /// Its number; steps run in increasing order.
    version: i64,
    /// What it does, as its file is named.
    name: &'static str,
    /// The statements.
    sql: &'static str,
}

/// Every step, in order.
const MIGRATIONS: &[Migration] = &[
    Migration {
        version: 1,
        name: "initial",
        sql: include_str!("migrations/0001_initial.sql"),
    },
    Migration {
        version: 2,
        name: "job_instance",
        sql: include_str!("migrations/0002_job_instance.sql"),
    },
];

/// The first key of every advisory lock ivnn takes (`'ivnn'` in ASCII); the second names
/// what it guards.
pub(super) const LOCK_SPACE: i32 = 0x6976_6e6e;

/// Creates the schema if needed and brings it up to date. Refuses a schema that had a
/// step this build does not know.
pub(super) fn migrate(client: &mut Client, schema: &str) -> StoreResult<()> {
    let mut tx = client.transaction()?;
    // Keyed by the schema, so stores in other schemas (parallel tests) do not wait.
    tx.execute(
        "SELECT pg_advisory_xact_lock($1, hashtext($2))",
        &[&LOCK_SPACE, &format!("migrate {schema}")],
    )?;
    tx.batch_execute(&format!(
        "CREATE SCHEMA IF NOT EXISTS \"{schema}\";
         CREATE TABLE IF NOT EXISTS \"{schema}\".schema_migrations (
             version BIGINT PRIMARY KEY,
             name TEXT NOT NULL,
             applied_at TEXT NOT NULL
         )"
    ))?;
    let applied: Vec<i64> = tx
        .query("SELECT version FROM schema_migrations", &[])?
        .iter()
        .map(|r| r.get(0))
        .collect();
    if let Some(&unknown) = applied
        .iter()
        .find(|v| !MIGRATIONS.iter().any(|m| m.version == **v))
    {
        return Err(StoreError::UnknownMigration(unknown));
    }
    for m in MIGRATIONS.iter().filter(|m| !applied.contains(&m.version)) {
        tx.batch_execute(m.sql)?;
        tx.execute(
            "INSERT INTO schema_migrations (version, name, applied_at) VALUES ($1, $2, $3)",
            &[&m.version, &m.name, &timestamp()],
        )?;
    }
    tx.commit()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::MIGRATIONS;

    #[test]
    fn steps_are_numbered_one_by_one_as_their_files() {
        for (i, m) in MIGRATIONS.iter().enumerate() {
            assert_eq!(m.version, i as i64 + 1, "{}", m.name);
            assert!(!m.sql.trim().is_empty(), "{}", m.name);
        }
    }
}
