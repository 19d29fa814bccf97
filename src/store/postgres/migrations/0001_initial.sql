-- The schema of SQLite's steps 0001 to 0003 (tables, job checkpoints, dataset experiments)
-- in PostgreSQL's types: integers are BIGINT, samples BYTEA (little-endian f64s, the same
-- codec), flags BOOLEAN, JSON documents TEXT as in SQLite.

-- Dataset metadata; `seq` orders listings (cursor pagination).
CREATE TABLE datasets (
    seq BIGINT GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    id TEXT NOT NULL UNIQUE,
    name TEXT,
    n BIGINT NOT NULL,
    ts DOUBLE PRECISION NOT NULL,
    columns TEXT NOT NULL,
    source TEXT NOT NULL,
    simulation TEXT,
    created_at TEXT NOT NULL,
    -- A JSON array of the experiments' sample counts; NULL is one experiment of `n`.
    experiments TEXT
);

-- One row per column: its samples as little-endian f64s.
CREATE TABLE dataset_columns (
    dataset_id TEXT NOT NULL REFERENCES datasets(id) ON DELETE CASCADE,
    position BIGINT NOT NULL,
    name TEXT NOT NULL,
    data BYTEA NOT NULL,
    PRIMARY KEY (dataset_id, name)
);

-- The queue and its history. `uses` is a JSON array of the dataset ids a job reads;
-- `lease_until` (ms since the epoch) is when a running job's worker counts as lost.
CREATE TABLE jobs (
    seq BIGINT GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    id TEXT NOT NULL UNIQUE,
    status TEXT NOT NULL,
    criterion TEXT NOT NULL,
    dataset_id TEXT NOT NULL,
    uses TEXT NOT NULL,
    spec TEXT NOT NULL,
    attempt BIGINT NOT NULL DEFAULT 0,
    created_at TEXT NOT NULL,
    started_at TEXT,
    finished_at TEXT,
    iteration BIGINT NOT NULL DEFAULT 0,
    max_iterations BIGINT NOT NULL DEFAULT 0,
    cost DOUBLE PRECISION,
    error TEXT,
    cancel_requested BOOLEAN NOT NULL DEFAULT FALSE,
    result TEXT,
    depends_on TEXT,
    study_id TEXT,
    lease_until BIGINT,
    checkpoint BYTEA
);
CREATE INDEX jobs_status ON jobs(status, seq);
CREATE INDEX jobs_study ON jobs(study_id, seq);

-- Idempotency keys per request scope; `status` is 0 while the first request runs, -1 when
-- its process ended before answering, else the HTTP status of the kept answer. `instance`
-- is the instance that reserved it (only a restart of that instance interrupts it).
CREATE TABLE idempotency (
    key TEXT NOT NULL,
    scope TEXT NOT NULL,
    hash TEXT NOT NULL,
    status BIGINT NOT NULL DEFAULT 0,
    content_type TEXT,
    location TEXT,
    body BYTEA,
    created_ms BIGINT NOT NULL,
    instance TEXT NOT NULL DEFAULT '',
    PRIMARY KEY (key, scope)
);
CREATE INDEX idempotency_age ON idempotency(created_ms);

-- Monte-Carlo studies; their runs are the jobs with their `study_id`.
CREATE TABLE studies (
    seq BIGINT GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    id TEXT NOT NULL UNIQUE,
    spec TEXT NOT NULL,
    phi0_job_id TEXT NOT NULL,
    test_dataset_id TEXT NOT NULL,
    cancelled BOOLEAN NOT NULL DEFAULT FALSE,
    created_at TEXT NOT NULL
);
