//! SQLite's schema steps (`migrations/NNNN_name.sql`), applied at open by the shared
//! runner ([`sql::migrations`]) in one `BEGIN IMMEDIATE` transaction, so two processes
//! opening one folder at once migrate it one after the other. SQLite's own part: the record
//! table in its types, and adopting a store made before migrations were recorded.

use rusqlite::Connection;

use super::immediate;
use crate::store::StoreResult;
use crate::store::sql::migrations::{self, Migration};
use crate::store::sql::{Param, Sql};

/// Every step, in order.
const MIGRATIONS: &[Migration] = migrations::steps![
    "0001_initial",
    "0002_job_checkpoint",
    "0003_dataset_experiments",
    "0004_job_instance",
];

/// The record of the steps a store has had.
const RECORD: &str = "CREATE TABLE IF NOT EXISTS schema_migrations (
    version INTEGER PRIMARY KEY,
    name TEXT NOT NULL,
    applied_at TEXT NOT NULL
)";

/// Brings the store's schema up to date: adopts a store made before migrations were
/// recorded, then applies the steps it has not had. Refuses a store that had a step this
/// build does not know.
pub(super) fn migrate(conn: &mut Connection) -> StoreResult<()> {
    immediate(conn, |tx| {
        let unrecorded = !table_exists(tx, "schema_migrations")? && table_exists(tx, "jobs")?;
        tx.batch(RECORD)?;
        if unrecorded {
            adopt_unrecorded(tx)?;
        }
        migrations::apply(tx, MIGRATIONS)
    })
}

/// A store made before migrations were recorded: the code of that time ran the schema of
/// step 1 at every open (completing it here does the same) and added the checkpoint column
/// of step 2 when it was missing, so step 2 is recorded only when the column is there.
fn adopt_unrecorded(tx: &mut dyn Sql) -> StoreResult<()> {
    let [initial, checkpoint, ..] = MIGRATIONS else {
        unreachable!("steps 1 and 2 exist");
    };
    tx.batch(initial.sql)?;
    migrations::record(tx, initial)?;
    if column_exists(tx, "jobs", "checkpoint")? {
        migrations::record(tx, checkpoint)?;
    }
    Ok(())
}

fn table_exists(c: &mut dyn Sql, table: &str) -> StoreResult<bool> {
    let found = c.query_opt(
        "SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = $1",
        &[Param::text(table)],
    )?;
    Ok(found.is_some())
}

fn column_exists(c: &mut dyn Sql, table: &str, column: &str) -> StoreResult<bool> {
    let found = c.query_opt(
        "SELECT 1 FROM pragma_table_info($1) WHERE name = $2",
        &[Param::text(table), Param::text(column)],
    )?;
    Ok(found.is_some())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::sqlite::tests::{TempDir, rows};
    use crate::store::sqlite::{Lite, SqliteStore};
    use crate::store::{
        BatchStore, DatasetSource, DatasetStore, JobQueue, JobStatus, JobStore, NewDataset, NewJob,
        StoreError, StudyStore,
    };
    use crate::train::CriterionKind;

    /// The schema as the code before numbered migrations ran it at every open: step 1's
    /// tables with `jobs.checkpoint` (which that code added when missing); no record of
    /// migrations.
    fn schema_before_migrations(checkpoint: bool) -> String {
        let initial = MIGRATIONS[0].sql;
        if checkpoint {
            format!("{initial}\nALTER TABLE jobs ADD COLUMN checkpoint BLOB;")
        } else {
            initial.to_string()
        }
    }

    /// Makes a store by hand as the old code would have, with one dataset (a column of
    /// 1.5, −0.25 as little-endian f64s), one succeeded job and one study; `checkpoint`
    /// says whether it has the checkpoint column.
    fn old_store(dir: &TempDir, checkpoint: bool) {
        std::fs::create_dir_all(dir.path()).unwrap();
        let conn = Connection::open(dir.path().join("ivnn.sqlite3")).unwrap();
        conn.execute_batch(&schema_before_migrations(checkpoint))
            .unwrap();
        let blob: Vec<u8> = [1.5f64, -0.25]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        conn.execute_batch(
            "INSERT INTO datasets (id, name, n, ts, columns, source, simulation, created_at) VALUES ('ds_old', 'old', 2, 0.001, '[\"u\"]', 'simulation', '{\"seed\":7}', '2024-01-01T00:00:00.000Z');
             INSERT INTO jobs (id, status, criterion, dataset_id, uses, spec, attempt, created_at, finished_at, iteration, max_iterations, cost, result) VALUES ('job_old', 'succeeded', 'iv', 'ds_old', '[\"ds_old\"]', '{\"criterion\":\"iv\"}', 1, '2024-01-01T00:00:00.000Z', '2024-01-01T00:01:00.000Z', 4, 50, 0.125, '{\"ok\":true}');
             INSERT INTO studies (id, spec, phi0_job_id, test_dataset_id, created_at) VALUES ('study_old', '{}', 'job_old', 'ds_old', '2024-01-01T00:00:00.000Z');",
        )
        .unwrap();
        conn.execute(
            "INSERT INTO dataset_columns (dataset_id, position, name, data) VALUES ('ds_old', 0, 'u', ?1)",
            [blob],
        )
        .unwrap();
    }

    /// The old rows, read through the store.
    fn assert_old_rows_read_back(s: &SqliteStore) {
        let ds = s.get_dataset("ds_old").unwrap().unwrap();
        assert_eq!((ds.n, ds.source), (2, DatasetSource::Simulation));
        assert_eq!(ds.simulation.map(|s| s.spec.seed), Some(7));
        let cols = s.get_columns("ds_old").unwrap().unwrap();
        assert_eq!(cols.get("u"), Some(&[1.5, -0.25][..]));
        let job = s.get_job("job_old").unwrap().unwrap();
        assert_eq!(
            (job.status, job.criterion, job.attempt),
            (JobStatus::Succeeded, CriterionKind::Iv, 1)
        );
        assert_eq!(job.progress.cost, Some(0.125));
        assert_eq!(
            s.get_result("job_old").unwrap(),
            Some(serde_json::json!({"ok": true}))
        );
        assert_eq!(s.get_checkpoint("job_old").unwrap(), None);
        assert_eq!(
            s.get_study("study_old").unwrap().unwrap().phi0_job_id,
            "job_old"
        );
    }

    /// The versions recorded, in order.
    fn recorded(s: &SqliteStore) -> Vec<i64> {
        let conn = s.conn();
        let mut stmt = conn
            .prepare("SELECT version FROM schema_migrations ORDER BY version")
            .unwrap();
        let versions = stmt.query_map([], |r| r.get(0)).unwrap();
        versions.map(Result::unwrap).collect()
    }

    /// The schema's SQL, every table and index, by name.
    fn schema(s: &SqliteStore) -> Vec<(String, Option<String>)> {
        let conn = s.conn();
        let mut stmt = conn
            .prepare(
                "SELECT name, sql FROM sqlite_master WHERE name NOT LIKE 'sqlite_%' ORDER BY name",
            )
            .unwrap();
        let tables = stmt.query_map([], |r| Ok((r.get(0)?, r.get(1)?))).unwrap();
        tables.map(Result::unwrap).collect()
    }

    #[test]
    fn a_store_made_before_migrations_were_recorded_opens_with_its_data() {
        let dir = TempDir::new();
        old_store(&dir, true);
        let s = SqliteStore::open(dir.path()).unwrap();
        assert_eq!(recorded(&s), [1, 2, 3, 4]);
        assert_old_rows_read_back(&s);
        // It goes on working: a new job is queued after the old one.
        let job = s
            .insert_job(NewJob {
                criterion: CriterionKind::Ls,
                dataset_id: "ds_old".into(),
                uses: vec![],
                spec: serde_json::json!({}),
                max_iterations: 3,
                depends_on: None,
                study_id: None,
            })
            .unwrap();
        assert_eq!(s.list_jobs(Some("job_old"), 10).unwrap()[0].id, job.id);
    }

    #[test]
    fn a_store_from_before_checkpoints_gets_the_column() {
        let dir = TempDir::new();
        old_store(&dir, false);
        let s = SqliteStore::open(dir.path()).unwrap();
        assert_eq!(recorded(&s), [1, 2, 3, 4]);
        assert_old_rows_read_back(&s);
        assert!(column_exists(&mut Lite(&s.conn()), "jobs", "checkpoint").unwrap());
    }

    #[test]
    fn opening_twice_applies_each_step_once_and_keeps_the_data() {
        let dir = TempDir::new();
        let s = SqliteStore::open(dir.path()).unwrap();
        assert_eq!(recorded(&s), [1, 2, 3, 4]);
        let before = schema(&s);
        let ds = s
            .insert_dataset(NewDataset {
                name: Some("kept".into()),
                ts: 1e-3,
                source: DatasetSource::Upload,
                simulation: None,
                columns: vec![("y".into(), vec![2.0, 3.0])].into(),
                experiment_samples: vec![],
            })
            .unwrap();
        drop(s);
        let s = SqliteStore::open(dir.path()).unwrap();
        assert_eq!(recorded(&s), [1, 2, 3, 4]);
        assert_eq!(rows(&s, "schema_migrations"), 4);
        assert_eq!(schema(&s), before);
        assert_eq!(s.get_dataset(&ds.id).unwrap().unwrap(), ds);
    }

    #[test]
    fn a_fresh_store_has_the_schema_of_the_store_before_migrations() {
        let fresh = TempDir::new();
        let old = TempDir::new();
        old_store(&old, true);
        let fresh = SqliteStore::open(fresh.path()).unwrap();
        let old = SqliteStore::open(old.path()).unwrap();
        assert_eq!(schema(&fresh).len(), schema(&old).len());
        for table in [
            "datasets",
            "dataset_columns",
            "jobs",
            "idempotency",
            "studies",
        ] {
            let columns = |s: &SqliteStore| -> Vec<(String, String)> {
                let conn = s.conn();
                let mut stmt = conn
                    .prepare("SELECT name, type FROM pragma_table_info(?1)")
                    .unwrap();
                let columns = stmt
                    .query_map([table], |r| Ok((r.get(0)?, r.get(1)?)))
                    .unwrap();
                columns.map(Result::unwrap).collect()
            };
            assert_eq!(columns(&fresh), columns(&old), "{table}");
        }
    }

    #[test]
    fn a_store_migrated_by_newer_code_is_refused() {
        let dir = TempDir::new();
        let s = SqliteStore::open(dir.path()).unwrap();
        s.conn()
            .execute(
                "INSERT INTO schema_migrations (version, name, applied_at) VALUES (99, 'future', '')",
                [],
            )
            .unwrap();
        drop(s);
        assert!(matches!(
            SqliteStore::open(dir.path()),
            Err(StoreError::UnknownMigration(99))
        ));
    }

    #[test]
    fn steps_are_numbered_one_by_one_as_their_files() {
        migrations::assert_numbered(MIGRATIONS);
    }
}
