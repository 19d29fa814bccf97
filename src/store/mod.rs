//! Persistence: datasets (as compact binary columns) and jobs (spec, status, progress,
//! attempt, timestamps, result), behind a [`Store`] trait so a second backend can come
//! later. [`sqlite::SqliteStore`] is the embedded default.

mod lease;
pub mod sqlite;

pub use lease::{Clock, LeasePolicy, SystemClock};

use serde::{Deserialize, Serialize};

use crate::train::CriterionKind;

/// Where a dataset came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DatasetSource {
    /// Uploaded by a user (JSON or CSV).
    Upload,
    /// Made by `/v1/simulations` (or an inline job simulation); the plant is known.
    Simulation,
}

impl DatasetSource {
    fn as_str(self) -> &'static str {
        match self {
            DatasetSource::Upload => "upload",
            DatasetSource::Simulation => "simulation",
        }
    }
}

/// Dataset metadata: what a listing shows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetMeta {
    /// Opaque id, `ds_...`.
    pub id: String,
    /// User's name for it, if any.
    pub name: Option<String>,
    /// Samples per column.
    pub n: usize,
    /// Sample time, s.
    pub ts: f64,
    /// Column names, e.g. `["u", "y", "r"]`.
    pub columns: Vec<String>,
    /// Upload or simulation.
    pub source: DatasetSource,
    /// The simulation settings used, for simulated datasets.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub simulation: Option<RecordedSimulation>,
    /// RFC 3339 UTC.
    pub created_at: String,
}

/// A dataset to store: metadata without id/timestamp, and its columns.
#[derive(Debug, Clone)]
pub struct NewDataset {
    /// Optional name.
    pub name: Option<String>,
    /// Sample time, s.
    pub ts: f64,
    /// Upload or simulation.
    pub source: DatasetSource,
    /// Simulation settings.
    pub simulation: Option<RecordedSimulation>,
    /// Named columns, all of the same length.
    pub columns: Columns,
}

/// The settings a simulated dataset was recorded with: the experiment (its closed loop is
/// what the tracking metrics replay) and the feedforward applied while recording, which is
/// not part of the loop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordedSimulation {
    /// The experiment.
    #[serde(flatten)]
    pub spec: crate::control::simulation::SimulationSpec,
    /// The feedforward applied, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub feedforward: Option<FeedforwardRecord>,
}

/// Which feedforward a simulation applied.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum FeedforwardRecord {
    /// The model of this job.
    Job {
        /// The job's id.
        job_id: String,
    },
    /// A model document given in the request (not kept).
    Inline {
        /// Always [`InlineModel::GivenInline`].
        model: InlineModel,
    },
}

/// The record of an inline model: only that there was one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum InlineModel {
    /// Stored as `"given inline"`.
    #[serde(rename = "given inline")]
    GivenInline,
}

/// Life cycle of a job.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum JobStatus {
    /// Waiting for a worker.
    Queued,
    /// A worker is training it.
    Running,
    /// Finished with a result.
    Succeeded,
    /// Finished with an error.
    Failed,
    /// Cancelled by a user.
    Cancelled,
}

impl JobStatus {
    /// All states, for metrics.
    pub const ALL: [JobStatus; 5] = [
        JobStatus::Queued,
        JobStatus::Running,
        JobStatus::Succeeded,
        JobStatus::Failed,
        JobStatus::Cancelled,
    ];

    /// The lowercase name used in JSON and SQL.
    pub fn as_str(self) -> &'static str {
        match self {
            JobStatus::Queued => "queued",
            JobStatus::Running => "running",
            JobStatus::Succeeded => "succeeded",
            JobStatus::Failed => "failed",
            JobStatus::Cancelled => "cancelled",
        }
    }

    /// Parses the lowercase name.
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|j| j.as_str() == s)
    }

    /// Whether the job will not change any more.
    pub fn is_final(self) -> bool {
        matches!(
            self,
            JobStatus::Succeeded | JobStatus::Failed | JobStatus::Cancelled
        )
    }
}

/// Training progress as the status shows it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct JobProgress {
    /// LM iterations done.
    pub iteration: usize,
    /// The iteration limit.
    pub max_iterations: usize,
    /// Current cost, when known.
    pub cost: Option<f64>,
}

/// A job as stored.
#[derive(Debug, Clone, PartialEq)]
pub struct JobRecord {
    /// Opaque id, `job_...`.
    pub id: String,
    /// Current state.
    pub status: JobStatus,
    /// LS or IV.
    pub criterion: CriterionKind,
    /// Training dataset.
    pub dataset_id: String,
    /// The resolved job specification (JSON).
    pub spec: serde_json::Value,
    /// How many times a worker has started it.
    pub attempt: u32,
    /// RFC 3339 UTC.
    pub created_at: String,
    /// When the current attempt started.
    pub started_at: Option<String>,
    /// When it reached a final state.
    pub finished_at: Option<String>,
    /// Training progress.
    pub progress: JobProgress,
    /// Why it failed.
    pub error: Option<String>,
    /// A user asked to cancel it while it ran.
    pub cancel_requested: bool,
}

/// A job to enqueue.
#[derive(Debug, Clone)]
pub struct NewJob {
    /// LS or IV.
    pub criterion: CriterionKind,
    /// Training dataset.
    pub dataset_id: String,
    /// Datasets the job reads besides the training set (kept from deletion while it runs).
    pub uses: Vec<String>,
    /// Resolved specification.
    pub spec: serde_json::Value,
    /// Iteration limit, for the initial progress.
    pub max_iterations: usize,
    /// A job that must succeed before this one may start.
    pub depends_on: Option<String>,
    /// The study this job belongs to.
    pub study_id: Option<String>,
}

/// A fresh opaque id with a type prefix, e.g. `job_3f2a...`.
pub fn new_id(prefix: &str) -> String {
    format!("{prefix}_{}", uuid::Uuid::new_v4().simple())
}

/// A Monte-Carlo study to store.
#[derive(Debug, Clone)]
pub struct NewStudy {
    /// Its id, from [`new_id`]`("study")`, chosen first so its jobs can name it.
    pub id: String,
    /// The study request, defaults filled in.
    pub spec: serde_json::Value,
    /// The noiseless fit every run starts from.
    pub phi0_job_id: String,
    /// The noiseless dataset (the test set).
    pub test_dataset_id: String,
}

/// A study as stored; its runs are the jobs with its `study_id`.
#[derive(Debug, Clone, PartialEq)]
pub struct StudyRecord {
    /// Opaque id, `study_...`.
    pub id: String,
    /// The study request, defaults filled in.
    pub spec: serde_json::Value,
    /// The noiseless fit.
    pub phi0_job_id: String,
    /// The noiseless dataset.
    pub test_dataset_id: String,
    /// A user cancelled it.
    pub cancelled: bool,
    /// RFC 3339 UTC.
    pub created_at: String,
}

/// What deleting a dataset did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DeleteOutcome {
    /// Gone.
    Deleted,
    /// No such dataset.
    NotFound,
    /// An unfinished job still needs it.
    InUse(String),
}

/// What a cancel request did.
#[derive(Debug, Clone, PartialEq)]
pub enum CancelOutcome {
    /// No such job.
    NotFound,
    /// It was queued and is now cancelled, or it was running and will stop at its next
    /// iteration; the record as it is now.
    Accepted(JobRecord),
    /// It had already finished.
    AlreadyFinal(JobRecord),
}

/// Errors of the storage layer: always a server-side problem (logged, answered 500).
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// SQLite said no.
    #[error("sqlite: {0}")]
    Sqlite(#[from] rusqlite::Error),
    /// A stored JSON document did not parse.
    #[error("stored json: {0}")]
    Json(#[from] serde_json::Error),
    /// A stored value is not what the schema promises.
    #[error("corrupt record: {0}")]
    Corrupt(String),
    /// A batch would push the queue past its limit; nothing of it was written.
    #[error("{queued} jobs are queued; {adding} more would exceed the limit of {max}")]
    QueueFull {
        /// Jobs queued when the batch was refused.
        queued: usize,
        /// Jobs the batch would have added.
        adding: usize,
        /// The limit (`--max-queue`).
        max: usize,
    },
}

/// What one request creates — datasets, jobs, perhaps a study — written in one
/// transaction, so a crash, a full queue or a failed insert leaves all of it or none.
/// Ids are chosen by the caller ([`new_id`]) because the jobs name their datasets, each
/// other (`depends_on`) and the study.
#[derive(Debug, Default)]
pub struct NewBatch {
    /// Datasets with their ids (`ds_...`).
    pub datasets: Vec<(String, NewDataset)>,
    /// Jobs with their ids (`job_...`), enqueued in this order.
    pub jobs: Vec<(String, NewJob)>,
    /// The study the jobs belong to.
    pub study: Option<NewStudy>,
    /// Refuse the whole batch ([`StoreError::QueueFull`]) when the queued jobs plus these
    /// would exceed this many; checked inside the transaction, so concurrent requests
    /// cannot overshoot it together.
    pub max_queued: Option<usize>,
}

/// What a [`NewBatch`] became.
#[derive(Debug)]
pub struct Batch {
    /// The datasets, in the batch's order.
    pub datasets: Vec<DatasetMeta>,
    /// The jobs, in the batch's order.
    pub jobs: Vec<JobRecord>,
    /// The study.
    pub study: Option<StudyRecord>,
}

/// A response kept for an `Idempotency-Key`, replayed to a retry of the same request.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredResponse {
    /// HTTP status.
    pub status: u16,
    /// Content-Type.
    pub content_type: Option<String>,
    /// Location.
    pub location: Option<String>,
    /// Body bytes.
    pub body: Vec<u8>,
}

/// What the store knows of an idempotency key when a request arrives.
#[derive(Debug, Clone, PartialEq)]
pub enum IdempotencyState {
    /// Unseen: the request runs (the key is now reserved).
    Fresh,
    /// The first request with this key is still running.
    InFlight,
    /// The first request with this key was cut off by the end of an earlier process before
    /// its answer was kept: whether it took effect is unknown, so it is not run again.
    Interrupted,
    /// Seen with another request body.
    Mismatch,
    /// Seen with this body: the stored answer.
    Done(StoredResponse),
}

/// How long idempotency keys are kept, ms (24 h).
pub const IDEMPOTENCY_TTL_MS: i64 = 24 * 3600 * 1000;

/// Named columns of a dataset (signals of one length, e.g. `u` in N, `y` and `r` in m),
/// in stored order: the one form a dataset's samples take from upload to training.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Columns(pub Vec<(String, Vec<f64>)>);

impl Columns {
    /// The named column, if present.
    pub fn get(&self, name: &str) -> Option<&[f64]> {
        self.0.iter().find(|c| c.0 == name).map(|c| c.1.as_slice())
    }

    /// The column names, in stored order.
    pub fn names(&self) -> Vec<String> {
        self.0.iter().map(|c| c.0.clone()).collect()
    }

    /// Samples per column (that of the first; validation makes them equal).
    pub fn samples(&self) -> usize {
        self.0.first().map_or(0, |c| c.1.len())
    }
}

impl From<Vec<(String, Vec<f64>)>> for Columns {
    fn from(v: Vec<(String, Vec<f64>)>) -> Self {
        Columns(v)
    }
}

impl std::ops::Deref for Columns {
    type Target = [(String, Vec<f64>)];
    fn deref(&self) -> &Self::Target {
        &self.0
    }
}

/// A job with its stored result document, if any.
pub type JobWithResult = (JobRecord, Option<serde_json::Value>);

/// Result of a store call.
pub type StoreResult<T> = Result<T, StoreError>;

/// The persistence operations the service needs. Implementations must be safe to call
/// from many threads; every write is one transaction.
pub trait Store: Send + Sync + 'static {
    /// Writes a batch in one transaction (see [`NewBatch`]).
    fn write_batch(&self, batch: NewBatch) -> StoreResult<Batch>;
    /// Stores a dataset and its columns atomically.
    fn insert_dataset(&self, ds: NewDataset) -> StoreResult<DatasetMeta> {
        let batch = self.write_batch(NewBatch {
            datasets: vec![(new_id("ds"), ds)],
            ..NewBatch::default()
        })?;
        batch
            .datasets
            .into_iter()
            .next()
            .ok_or_else(|| StoreError::Corrupt("a written batch lost its dataset".into()))
    }
    /// Metadata of one dataset.
    fn get_dataset(&self, id: &str) -> StoreResult<Option<DatasetMeta>>;
    /// All columns of one dataset, in the stored order.
    fn get_columns(&self, id: &str) -> StoreResult<Option<Columns>>;
    /// Datasets in creation order, after the dataset `after` (cursor), at most `limit`.
    fn list_datasets(&self, after: Option<&str>, limit: usize) -> StoreResult<Vec<DatasetMeta>>;
    /// Deletes a dataset unless an unfinished job uses it.
    fn delete_dataset(&self, id: &str) -> StoreResult<DeleteOutcome>;
    /// Enqueues a job.
    fn insert_job(&self, job: NewJob) -> StoreResult<JobRecord> {
        let batch = self.write_batch(NewBatch {
            jobs: vec![(new_id("job"), job)],
            ..NewBatch::default()
        })?;
        batch
            .jobs
            .into_iter()
            .next()
            .ok_or_else(|| StoreError::Corrupt("a written batch lost its job".into()))
    }
    /// One job.
    fn get_job(&self, id: &str) -> StoreResult<Option<JobRecord>>;
    /// Jobs in creation order after the cursor.
    fn list_jobs(&self, after: Option<&str>, limit: usize) -> StoreResult<Vec<JobRecord>>;
    /// The stored result document of a finished job.
    fn get_result(&self, id: &str) -> StoreResult<Option<serde_json::Value>>;
    /// Takes the oldest queued job: marks it running, bumps its attempt, stamps started_at.
    fn claim_next(&self) -> StoreResult<Option<JobRecord>>;
    /// Records progress of a running job; false when the job is no longer this attempt's
    /// (it was taken over, cancelled or finished), so the worker must not write.
    fn update_progress(&self, id: &str, attempt: u32, progress: JobProgress) -> StoreResult<bool>;
    /// Moves a running job to a final state with its result or error; false when fenced
    /// out as in [`Store::update_progress`].
    fn finish_job(
        &self,
        id: &str,
        attempt: u32,
        status: JobStatus,
        result: Option<&serde_json::Value>,
        error: Option<&str>,
    ) -> StoreResult<bool>;
    /// Saves a running job's optimizer state (an opaque document) so a later attempt resumes
    /// from it instead of from the start; false when fenced out. Cleared when the job ends.
    fn save_checkpoint(&self, id: &str, attempt: u32, state: &[u8]) -> StoreResult<bool>;
    /// The last optimizer state saved for a job.
    fn get_checkpoint(&self, id: &str) -> StoreResult<Option<Vec<u8>>>;
    /// Gives a running job back to the queue (shutdown); false when fenced out.
    fn release_job(&self, id: &str, attempt: u32) -> StoreResult<bool>;
    /// Cancels a queued job at once, flags a running one.
    fn request_cancel(&self, id: &str) -> StoreResult<CancelOutcome>;
    /// At start-up: jobs left running by a process that died go back to the queue.
    fn requeue_running(&self) -> StoreResult<usize>;
    /// Number of jobs in each state.
    fn count_jobs(&self) -> StoreResult<Vec<(JobStatus, u64)>>;
    /// One study.
    fn get_study(&self, id: &str) -> StoreResult<Option<StudyRecord>>;
    /// The jobs of a study in creation order, with their results.
    fn study_jobs(&self, id: &str) -> StoreResult<Vec<JobWithResult>>;
    /// Cancels a study: its queued jobs at once, its running ones by flag (returned).
    fn cancel_study(&self, id: &str) -> StoreResult<Vec<String>>;
    /// Looks up (and, if unseen, reserves) an idempotency key for a request scope
    /// (`METHOD path`) and body hash; keys older than 24 h are forgotten.
    fn idempotency_begin(
        &self,
        key: &str,
        scope: &str,
        hash: &str,
    ) -> StoreResult<IdempotencyState>;
    /// Stores the answer for a reserved key.
    fn idempotency_finish(&self, key: &str, scope: &str, resp: &StoredResponse) -> StoreResult<()>;
    /// Releases a reserved key without an answer (the request failed on the server side).
    fn idempotency_abort(&self, key: &str, scope: &str) -> StoreResult<()>;
}
