//! The records the store keeps and hands back: datasets, jobs, studies, idempotency keys,
//! and the batch that writes several of them at once. Independent of any backend.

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

/// Dataset metadata: what a listing shows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetMeta {
    /// Opaque id, `ds_...`.
    pub id: String,
    /// User's name for it, if any.
    pub name: Option<String>,
    /// Samples per column (all experiments together).
    pub n: usize,
    /// Number of experiments (repetitions of a move, each from rest) the columns hold one
    /// after the other: 1 for a single log. Always `experiment_samples.len()`.
    pub experiments: usize,
    /// Samples of each experiment, in order; they sum to `n`. No delay line or instrument
    /// lag crosses from one experiment into the next.
    pub experiment_samples: Vec<usize>,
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
    /// Samples of each experiment in the columns, in order (summing to their length);
    /// empty means one experiment of all samples.
    pub experiment_samples: Vec<usize>,
}

impl NewDataset {
    /// The experiment lengths to record: the given ones, or one experiment of all samples.
    pub fn experiment_lengths(&self) -> Vec<usize> {
        if self.experiment_samples.is_empty() {
            vec![self.columns.samples()]
        } else {
            self.experiment_samples.clone()
        }
    }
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

    /// The lowercase name used in JSON and in the store (see [`StoredName`](super::codec::StoredName)).
    pub fn as_str(self) -> &'static str {
        match self {
            JobStatus::Queued => "queued",
            JobStatus::Running => "running",
            JobStatus::Succeeded => "succeeded",
            JobStatus::Failed => "failed",
            JobStatus::Cancelled => "cancelled",
        }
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
    /// The instance (`--instance-name`) whose worker claimed its latest attempt; `None`
    /// until a worker first claims it.
    pub instance: Option<String>,
}

/// How a running job ended, as its worker writes it: the final state, and what is stored
/// with it (the result document of a success, the reason of a failure).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JobEnd<'a> {
    /// The final state.
    pub status: JobStatus,
    /// The result document to store.
    pub result: Option<&'a serde_json::Value>,
    /// Why it failed.
    pub error: Option<&'a str>,
}

impl From<JobStatus> for JobEnd<'_> {
    /// The state alone, nothing stored with it.
    fn from(status: JobStatus) -> Self {
        JobEnd {
            status,
            result: None,
            error: None,
        }
    }
}

impl<'a> JobEnd<'a> {
    /// A success with its result document.
    pub fn succeeded(result: &'a serde_json::Value) -> Self {
        JobEnd {
            result: Some(result),
            ..JobStatus::Succeeded.into()
        }
    }

    /// A failure with its reason.
    pub fn failed(reason: &'a str) -> Self {
        JobEnd {
            error: Some(reason),
            ..JobStatus::Failed.into()
        }
    }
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
    /// Refuse the whole batch ([`StoreError::QueueFull`](super::StoreError::QueueFull)) when the queued jobs plus these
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
