//! The schema as numbered SQL steps (`migrations/NNNN_name.sql`), applied at start in
//! order, each once, in one transaction with the record of what ran (`schema_migrations`),
//! under a transaction-level advisory lock: instances starting together on one database
//! migrate it one after the other, and the later ones find nothing left to do.

use postgres::Client;

use super::Pg;
use crate::store::StoreResult;
use crate::store::sql::migrations::{self, Migration};
use crate::store::sql::{Param, Sql};

/// Every step, in order.
const MIGRATIONS: &[Migration] = migrations::steps!["0001_initial", "0002_job_instance",];

/// The first key of every advisory lock ivnn takes (`'ivnn'` in ASCII); the second names
/// what it guards.
pub(super) const LOCK_SPACE: i32 = 0x6976_6e6e;

/// Creates the schema if needed and brings it up to date. Refuses a schema that had a
/// step this build does not know.
pub(super) fn migrate(client: &mut Client, schema: &str) -> StoreResult<()> {
    let mut tx = client.transaction()?;
    let sql = &mut Pg(&mut tx);
    // Keyed by the schema, so stores in other schemas (parallel tests) do not wait.
    sql.execute(
        &format!("SELECT pg_advisory_xact_lock({LOCK_SPACE}, hashtext($1))"),
        &[Param::text(&format!("migrate {schema}"))],
    )?;
    sql.batch(&format!(
        "CREATE SCHEMA IF NOT EXISTS \"{schema}\";
         CREATE TABLE IF NOT EXISTS \"{schema}\".schema_migrations (
             version BIGINT PRIMARY KEY,
             name TEXT NOT NULL,
             applied_at TEXT NOT NULL
         )"
    ))?;
    migrations::apply(sql, MIGRATIONS)?;
    tx.commit()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn steps_are_numbered_one_by_one_as_their_files() {
        crate::store::sql::migrations::assert_numbered(super::MIGRATIONS);
    }
}
