//! What a training job is, once the HTTP layer has resolved every reference in the request:
//! the stored, self-contained specification a worker runs from.

use serde::{Deserialize, Serialize};

use crate::nn::ModelDocument;
use crate::train::{CriterionKind, InstrumentKind, LmOptions};

/// Instrument choice of an IV job (the instruments are defined in docs/mathematics.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InstrumentSpec {
    /// Which instruments.
    #[serde(default = "default_kind")]
    pub kind: InstrumentKind,
    /// For `dataset_output_lags`: the other realization's dataset.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dataset_id: Option<String>,
    /// Number of lags L; default the number of parameters.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lags: Option<usize>,
    /// Adds a column of ones.
    #[serde(default)]
    pub constant: bool,
}

fn default_kind() -> InstrumentKind {
    InstrumentKind::ReferenceLags
}

impl Default for InstrumentSpec {
    fn default() -> Self {
        Self {
            kind: default_kind(),
            dataset_id: None,
            lags: None,
            constant: false,
        }
    }
}

fn one() -> usize {
    1
}

fn is_one(k: &usize) -> bool {
    *k == 1
}

/// Where training starts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum InitSpec {
    /// Glorot-uniform from a seed; with `restarts` K > 1, K short LS runs from the seeds
    /// `seed .. seed + K - 1` and the best of them continued (docs/estimators.md, section 4).
    Random {
        /// Seed of the ChaCha20 stream (the first of the restarts).
        #[serde(default)]
        seed: u64,
        /// Number of seeds tried, 1 = the seed alone (what a spec without the field means).
        #[serde(default = "one", skip_serializing_if = "is_one")]
        restarts: usize,
    },
    /// Given weights (an earlier job's result is resolved into this at submission).
    Weights {
        /// The model document.
        model: Box<ModelDocument>,
    },
    /// Glorot-uniform network from a seed with its output layer scaled down, plus a
    /// physical part with theta in closed form (docs/estimators.md, section 5).
    Physics {
        /// Seed of the ChaCha20 stream.
        #[serde(default)]
        seed: u64,
    },
    /// The model of an earlier job, read when this job starts (study runs wait for their
    /// phi0 job this way).
    Job {
        /// The earlier job.
        job_id: String,
    },
}

/// The resolved job: everything a worker needs besides the stored datasets.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobSpec {
    /// LS or IV.
    pub criterion: CriterionKind,
    /// Training dataset.
    pub dataset_id: String,
    /// IV instruments (None for LS).
    pub instruments: Option<InstrumentSpec>,
    /// Delay-line lags p (when init is random).
    pub lags: usize,
    /// Hidden layer sizes (when init is random).
    pub hidden: Vec<usize>,
    /// Input transform, row-major rows (when init is random; the derivative basis by default).
    pub input_transform: Option<Vec<Vec<f64>>>,
    /// Starting point.
    pub init: InitSpec,
    /// Optimizer settings.
    pub optimizer: LmOptions,
    /// Dataset for `test_residual_norm`.
    pub test_dataset_id: Option<String>,
    /// Model for `parameter_distance`.
    pub reference_model: Option<Box<ModelDocument>>,
    /// A job whose model is the reference for `parameter_distance`, read at run time.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference_job_id: Option<String>,
    /// Where this job sits in a study's grid, for study jobs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub study_run: Option<StudyRun>,
    /// The earlier job the init came from, for the record.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init_job_id: Option<String>,
    /// The physical part of a `physics` init (the default basis when absent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub physics: Option<PhysicsSpec>,
    /// Penalties for a physics-guided model (auto's defaults when absent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub regularization: Option<Regularization>,
    /// What is done to the experiments before training.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub preprocess: Option<Preprocess>,
    /// Input delay d, samples: u(k) is explained by y up to k + d; the data are aligned by
    /// it before training (`pipeline::data::aligned`). 0 (absent) is the paper's pairing.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub delay: usize,
    /// The part of the training dataset held out for `validation_residual_rms`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub validation: Option<ValidationSpec>,
    /// Another dataset (same ts) for `validation_residual_rms`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub validation_dataset_id: Option<String>,
}

fn is_zero(d: &usize) -> bool {
    *d == 0
}

/// Held-out validation within the training dataset: the last `fraction` of one experiment,
/// or the last `round(fraction * P)` of P experiments (at least one, and at least one left
/// to train on); see `pipeline::data::split`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ValidationSpec {
    /// Share held out, 0 < fraction < 1.
    pub fraction: f64,
}

/// A preprocessing of a dataset of several experiments.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Preprocess {
    /// Average experiments that repeat one reference (equal lengths, r equal to 1e-12):
    /// one experiment whose noise variance is the raw one / P (docs/estimators.md).
    Average,
}

impl JobSpec {
    /// Every dataset the job reads (kept from deletion while it is unfinished).
    pub fn datasets(&self) -> Vec<String> {
        let mut v = vec![self.dataset_id.clone()];
        if let Some(t) = &self.test_dataset_id {
            v.push(t.clone());
        }
        if let Some(t) = &self.validation_dataset_id {
            v.push(t.clone());
        }
        if let Some(InstrumentSpec {
            dataset_id: Some(d),
            ..
        }) = &self.instruments
        {
            v.push(d.clone());
        }
        v
    }
}

/// A study job's place in the grid.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StudyRun {
    /// Noise level, N.
    pub sigma: f64,
    /// Index of the noise level.
    pub sigma_index: usize,
    /// Realization, 0-based.
    pub realization: usize,
}

/// What a finished job reports (the metrics are defined in docs/mathematics.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobMetrics {
    /// `ls` or `iv`.
    pub criterion: CriterionKind,
    /// LM iterations.
    pub iterations: usize,
    /// Why LM stopped.
    pub termination: crate::train::Termination,
    /// Criterion value at the start.
    pub cost_initial: f64,
    /// Criterion value at the end.
    pub cost_final: f64,
    /// `sum (u - F(y))^2` at the final parameters, N^2.
    pub j_ls: f64,
    /// `sqrt(J_LS / (N - p))`, N.
    pub train_residual_rms: f64,
    /// `|Z^T (u - F(y))|^2` with the job's instruments (reference lags for LS jobs), when
    /// the dataset has r.
    pub j_iv: Option<f64>,
    /// `|u_test - F(y_test)|`, N, with a test dataset.
    pub test_residual_norm: Option<f64>,
    /// rms of `u - F(y)` over the held-out samples (`validation` or
    /// `validation_dataset_id`), N, with the trained model and its delay; absent without
    /// held-out data.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub validation_residual_rms: Option<f64>,
    /// `|phi - phi_ref|` with a reference model.
    pub parameter_distance: Option<f64>,
    /// Noiseless closed-loop `|r - y|` (m) with the learned feedforward, for simulated data.
    pub tracking_error_norm: Option<f64>,
    /// The same without feedforward, m.
    pub tracking_error_norm_without_feedforward: Option<f64>,
    /// First-layer weight W0(3,1) (the paper's Fig. 5), when the layer has at least 3 neurons.
    pub w0_31: Option<f64>,
    /// Cost after each iteration.
    pub cost_history: Vec<f64>,
    /// Wall-clock training time, s.
    pub training_seconds: f64,
    /// What a physics-guided or `auto` job did, step by step, and what it could not
    /// correct (absent for the paper's LS and IV jobs).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub method: Option<Method>,
}

/// The steps a physics-guided or `auto` job took (docs/estimators.md, section 5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Method {
    /// In order.
    pub steps: Vec<MethodStep>,
    /// What the data did not allow to correct, in words.
    pub limitations: Vec<String>,
}

/// One step of a [`Method`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MethodStep {
    /// `eps_scan`, `physics_closed_form` or `joint_lm`.
    pub step: String,
    /// The criterion of the step (`ls`, `iv`, `ls+orthogonal+ridge`).
    pub criterion: String,
    /// Iterations (eps candidates for the scan, 0 for a closed form).
    pub iterations: usize,
    /// The step's final cost, N^2.
    pub cost: f64,
}

/// The physical part a job asks for (docs/mathematics.md): basis names and, for
/// `sign_dx`, the smoothing eps (m/s; chosen by a scan when absent).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhysicsSpec {
    /// Basis functions, in the order of theta.
    pub basis: Vec<crate::nn::BasisFn>,
    /// Smoothing of `sign_dx`, m/s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub eps: Option<f64>,
    /// How theta is fitted in closed form (absent: `iv` where the dataset records r,
    /// `ls` otherwise).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub closed_form: Option<ClosedForm>,
    /// Whether a network is trained beside the physics. `false` keeps the closed-form
    /// physical model alone: the network's output layer is zero (F = theta^T b) and no LM
    /// runs, the baseline a physics-only feedforward gives (docs/estimators.md, section 2).
    #[serde(
        default = "network_default",
        skip_serializing_if = "is_network_default"
    )]
    pub network: bool,
}

fn network_default() -> bool {
    true
}

fn is_network_default(v: &bool) -> bool {
    *v
}

/// The closed-form estimator of the physical part theta (docs/estimators.md, section 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ClosedForm {
    /// Linear LS on the basis of the measured y: biased in closed loop by the noise in y,
    /// but with a handful of parameters the bias is small.
    Ls,
    /// Linear IV with instruments b(r): consistent in closed loop, globally; needs r.
    Iv,
}

/// Penalties of the physics-guided objective (docs/mathematics.md).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Regularization {
    /// lambda of `lambda |P_B NN(y)|^2`, dimensionless.
    #[serde(default)]
    pub orthogonal: f64,
    /// mu of `mu |phi - phi_init|^2`, N^2 per unit parameter^2.
    #[serde(default)]
    pub ridge: f64,
}

/// What a succeeded job stores and `GET /v1/jobs/{id}/result` returns: the trained model
/// and how it did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobResult {
    /// The trained feedforward (`ivnn.feedforward.v1`).
    pub model: ModelDocument,
    /// The figures of the run.
    pub metrics: JobMetrics,
}
