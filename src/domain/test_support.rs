//! What the domain's unit tests share: a real SQLite store in a fresh folder, and field
//! errors as owned pairs for comparisons.

use std::ops::Deref;
use std::path::PathBuf;

use crate::store::sqlite::SqliteStore;

/// A SQLite store in a fresh temporary folder, removed on drop; derefs to the store.
pub struct TempStore {
    store: SqliteStore,
    dir: PathBuf,
}

impl TempStore {
    /// A new, empty store; `what` names the folder (`ivnn-domain-{what}-...`).
    pub fn new(what: &str) -> Self {
        let dir = std::env::temp_dir().join(format!(
            "ivnn-domain-{what}-{}-{}",
            std::process::id(),
            uuid::Uuid::new_v4().simple()
        ));
        std::fs::create_dir_all(&dir).unwrap();
        let store = SqliteStore::open(&dir).unwrap();
        Self { store, dir }
    }
}

impl Deref for TempStore {
    type Target = SqliteStore;
    fn deref(&self) -> &SqliteStore {
        &self.store
    }
}

impl Drop for TempStore {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// `(field, reason)` as owned strings, for comparisons.
pub fn at(field: &str, reason: &str) -> (String, String) {
    (field.to_string(), reason.to_string())
}
