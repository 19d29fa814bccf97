-- The tables as they were before job checkpoints. IF NOT EXISTS because a store made before
-- migrations were recorded ran this same schema at every open: applied to one, it only adds
-- what is missing.

-- Dataset metadata; `seq` orders listings (cursor pagination).
CREATE TABLE IF NOT EXISTS datasets (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    id TEXT NOT NULL UNIQUE,
    name TEXT,
    n INTEGER NOT NULL,
    ts REAL NOT NULL,
    columns TEXT NOT NULL,
    source TEXT NOT NULL,
    simulation TEXT,
    created_at TEXT NOT NULL
);

-- One row per column: its samples as little-endian f64s.
CREATE TABLE IF NOT EXISTS dataset_columns (
    dataset_id TEXT NOT NULL REFERENCES datasets(id) ON DELETE CASCADE,
    position INTEGER NOT NULL,
    name TEXT NOT NULL,
    data BLOB NOT NULL,
    PRIMARY KEY (dataset_id, name)
);

-- The queue and its history. `uses` is a JSON array of the dataset ids a job reads;
-- `lease_until` (ms since the epoch) is when a running job's worker counts as lost.
CREATE TABLE IF NOT EXISTS jobs (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    id TEXT NOT NULL UNIQUE,
    status TEXT NOT NULL,
    criterion TEXT NOT NULL,
    dataset_id TEXT NOT NULL,
    uses TEXT NOT NULL,
    spec TEXT NOT NULL,
    attempt INTEGER NOT NULL DEFAULT 0,
    created_at TEXT NOT NULL,
    started_at TEXT,
    finished_at TEXT,
    iteration INTEGER NOT NULL DEFAULT 0,
    max_iterations INTEGER NOT NULL DEFAULT 0,
    cost REAL,
    error TEXT,
    cancel_requested INTEGER NOT NULL DEFAULT 0,
    result TEXT,
    depends_on TEXT,
    study_id TEXT,
    lease_until INTEGER
);
CREATE INDEX IF NOT EXISTS jobs_status ON jobs(status, seq);
CREATE INDEX IF NOT EXISTS jobs_study ON jobs(study_id, seq);

-- Idempotency keys per request scope; `status` is 0 while the first request runs, -1 when
-- an earlier process ended before answering, else the HTTP status of the kept answer.
CREATE TABLE IF NOT EXISTS idempotency (
    key TEXT NOT NULL,
    scope TEXT NOT NULL,
    hash TEXT NOT NULL,
    status INTEGER NOT NULL DEFAULT 0,
    content_type TEXT,
    location TEXT,
    body BLOB,
    created_ms INTEGER NOT NULL,
    PRIMARY KEY (key, scope)
);
CREATE INDEX IF NOT EXISTS idempotency_age ON idempotency(created_ms);

-- Monte-Carlo studies; their runs are the jobs with their `study_id`.
CREATE TABLE IF NOT EXISTS studies (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    id TEXT NOT NULL UNIQUE,
    spec TEXT NOT NULL,
    phi0_job_id TEXT NOT NULL,
    test_dataset_id TEXT NOT NULL,
    cancelled INTEGER NOT NULL DEFAULT 0,
    created_at TEXT NOT NULL
);
