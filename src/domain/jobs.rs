//! Training jobs: a request (training data, start, criterion and instruments, optimizer,
//! judges) resolved and checked against the store into a self-contained [`JobSpec`], and
//! the write batch that enqueues it.

use serde::Deserialize;

use super::models::{ModelRef, network_from, succeeded_model};
use super::simulations::{SimulationRequest, simulate};
use super::{DomainError, FieldErrors, queued_jobs};
use crate::nn::network::MAX_DELAY;
use crate::nn::{BasisFn, Physics};
use crate::nn::{InputTransform, ModelDocument, Network};
use crate::pipeline::data::{
    ExperimentsError, PHYSICS_IV, check_repetitions, split_lengths, trains_physics_guided,
};
use crate::pipeline::guided::CONTINUATION_ITERATIONS;
use crate::pipeline::is_guided;
use crate::pipeline::spec::{
    ClosedForm, InitSpec, InstrumentSpec, JobSpec, PhysicsSpec, Preprocess, Regularization,
    ValidationSpec,
};
use crate::store::{NewBatch, NewDataset, NewJob, Store, new_id};
use crate::train::{CriterionKind, InstrumentKind, InvalidOption, LmOptions};

/// Network architecture of a job trained from random init.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelRequest {
    /// Delay-line lags p.
    #[serde(default = "default_lags")]
    pub lags: usize,
    /// Hidden layer sizes.
    #[serde(default = "default_hidden")]
    pub hidden: Vec<usize>,
    /// `"derivative"` (the default) or a (lags+1) x (lags+1) matrix, row-major.
    #[serde(default)]
    pub input_transform: Option<TransformRequest>,
    /// A physical part `theta^T b(x)` beside the network (docs/mathematics.md); trained
    /// from a physics start.
    #[serde(default)]
    pub physics: Option<PhysicsSpec>,
}

fn default_lags() -> usize {
    2
}
fn default_hidden() -> Vec<usize> {
    vec![10, 10]
}

impl Default for ModelRequest {
    fn default() -> Self {
        Self {
            lags: default_lags(),
            hidden: default_hidden(),
            input_transform: None,
            physics: None,
        }
    }
}

/// An input transform by name or as a matrix.
#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
pub enum TransformRequest {
    /// A named transform (only `"derivative"`).
    Named(String),
    /// Rows of the matrix.
    Matrix(Vec<Vec<f64>>),
}

/// Where training starts.
#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum InitRequest {
    /// Glorot-uniform from a seed; `restarts` K > 1 tries the seeds `seed .. seed + K - 1`
    /// for a few iterations each and continues the best.
    Random {
        /// Seed of the stream.
        #[serde(default)]
        seed: u64,
        /// Seeds tried (1 to [`MAX_RESTARTS`]); default 1.
        #[serde(default)]
        restarts: Option<usize>,
    },
    /// A physics-guided start: Glorot network from the seed, output layer scaled down,
    /// theta in closed form (docs/estimators.md, section 5).
    Physics {
        /// Seed of the stream.
        #[serde(default)]
        seed: u64,
    },
    /// The model of a succeeded job.
    Job {
        /// The job.
        job_id: String,
    },
    /// Given weights.
    Weights {
        /// The model document (docs/model-format.md).
        model: Box<ModelDocument>,
    },
}

/// `POST /v1/jobs`: what to train, on what, and how to judge it.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JobRequest {
    /// A stored training dataset (or give `simulation`).
    #[serde(default)]
    pub dataset_id: Option<String>,
    /// A simulation to run and store as the training dataset.
    #[serde(default)]
    pub simulation: Option<SimulationRequest>,
    /// LS or IV.
    pub criterion: CriterionKind,
    /// IV instruments.
    #[serde(default)]
    pub instruments: Option<InstrumentSpec>,
    /// Architecture, for a random init.
    #[serde(default)]
    pub model: Option<ModelRequest>,
    /// Starting point (random with seed 0 by default).
    #[serde(default)]
    pub init: Option<InitRequest>,
    /// Optimizer settings.
    #[serde(default)]
    pub optimizer: Option<LmOptions>,
    /// Dataset for `test_residual_norm`.
    #[serde(default)]
    pub test_dataset_id: Option<String>,
    /// Model for `parameter_distance`.
    #[serde(default)]
    pub reference_model: Option<ModelRef>,
    /// Penalties of a physics-guided model's objective (auto: orthogonal 1, ridge 1e-4).
    #[serde(default)]
    pub regularization: Option<Regularization>,
    /// What to do to the experiments before training (`average`).
    #[serde(default)]
    pub preprocess: Option<Preprocess>,
    /// Input delay d, samples (0 to `MAX_DELAY`, default 0): u(k) is explained by y up to
    /// k + d (a real log's computation, hold and drive latency).
    #[serde(default)]
    pub delay: usize,
    /// Hold out the last part of the training data for `validation_residual_rms`.
    #[serde(default)]
    pub validation: Option<ValidationSpec>,
    /// Another dataset (same ts) for `validation_residual_rms`.
    #[serde(default)]
    pub validation_dataset_id: Option<String>,
}

/// A checked job request: the spec, and the dataset of an inline simulation that must be
/// stored with it (the spec's `dataset_id` is then still empty).
#[derive(Debug)]
pub struct ResolvedJob {
    /// The job as a worker will run it.
    pub spec: JobSpec,
    /// The simulated training dataset, not yet stored.
    pub simulated: Option<NewDataset>,
}

/// The write batch of one job request: a cheap early refusal when the queue is full, the
/// request resolved ([`resolve_job`]), and its inline simulation's dataset and the job
/// written together. The batch re-checks the queue inside its transaction.
pub fn plan_job(
    store: &dyn Store,
    req: JobRequest,
    max_queue: usize,
) -> Result<NewBatch, DomainError> {
    let queued = queued_jobs(store)?;
    if queued >= max_queue {
        return Err(DomainError::QueueFull {
            queued,
            adding: 1,
            max_queue,
        });
    }
    let ResolvedJob {
        mut spec,
        simulated,
    } = resolve_job(store, req)?;
    let mut batch = NewBatch {
        max_queued: Some(max_queue),
        ..NewBatch::default()
    };
    if let Some(ds) = simulated {
        spec.dataset_id = new_id("ds");
        batch.datasets.push((spec.dataset_id.clone(), ds));
    }
    batch
        .jobs
        .push((new_id("job"), new_job(&spec, None, None)?));
    Ok(batch)
}

/// The store record that enqueues a job spec: after the job `depends_on` succeeds, and as
/// part of a study when given.
pub fn new_job(
    spec: &JobSpec,
    depends_on: Option<String>,
    study_id: Option<String>,
) -> Result<NewJob, DomainError> {
    Ok(NewJob {
        criterion: spec.criterion,
        dataset_id: spec.dataset_id.clone(),
        uses: spec.datasets(),
        spec: serde_json::to_value(spec)?,
        max_iterations: spec.optimizer.max_iterations,
        depends_on,
        study_id,
    })
}

/// What validation needs to know of a dataset.
struct DatasetFacts {
    /// Samples per column.
    n: usize,
    /// Sample time, s.
    ts: f64,
    /// Whether it holds the reference r.
    has_r: bool,
    /// Samples of each experiment (one entry for a single experiment).
    experiments: Vec<usize>,
    /// Whether the experiments repeat one reference (see `check_repetitions`), or why not.
    repetitions: Result<usize, ExperimentsError>,
}

/// The facts of a stored dataset; a field error at `field` when it does not exist.
fn facts(store: &dyn Store, id: &str, field: &str) -> Result<DatasetFacts, DomainError> {
    let meta = store
        .get_dataset(id)?
        .ok_or_else(|| DomainError::field(field, format!("dataset {id} does not exist")))?;
    let repetitions = if meta.experiments >= 2 {
        let cols = store.get_columns(id)?.unwrap_or_default();
        check_repetitions(&meta.experiment_samples, cols.get("r"))
    } else {
        Err(ExperimentsError::TooFew(1))
    };
    Ok(DatasetFacts {
        n: meta.n,
        ts: meta.ts,
        has_r: meta.columns.iter().any(|c| c == "r"),
        experiments: meta.experiment_samples,
        repetitions,
    })
}

/// The starting point of a job: its spec, the job it came from, and its network when
/// given (a random init's network is built from the requested architecture).
struct Start {
    init: InitSpec,
    job_id: Option<String>,
    network: Option<Network>,
}

/// Resolves and checks a job request into its spec, reading the datasets and models it
/// names (and running an inline simulation); nothing is written. Field errors are gathered
/// so that the client sees all of them, except where a later check cannot run without an
/// earlier one (the training data, the start, the architecture).
pub fn resolve_job(store: &dyn Store, req: JobRequest) -> Result<ResolvedJob, DomainError> {
    let (data, simulated) = training_data(store, &req)?;
    let start = start(store, req.init.as_ref())?;
    let model = req.model.clone().unwrap_or_default();
    let input_transform = input_transform(&model)?;
    let mut errors = FieldErrors::default();
    let net = match start.network {
        Some(net) => {
            check_start(&net, &data, req.model.as_ref(), &mut errors);
            net
        }
        None => architecture(&model, &input_transform, data.ts)?,
    };
    check_length(&data, &net, simulated.is_some(), &mut errors);
    check_repeated(&req, &data, &mut errors);
    let instruments = instruments(store, &req, &data, &mut errors)?;
    let optimizer = req.optimizer.unwrap_or_default();
    if let Err(InvalidOption {
        field: name,
        reason,
    }) = optimizer.check()
    {
        errors.push(format!("/optimizer/{name}"), reason);
    }
    if let Some(id) = &req.test_dataset_id {
        check_test_dataset(store, id, &net, &mut errors)?;
    }
    check_delay(&req, &data, &net, &mut errors);
    check_validation(&req, &data, &net, &mut errors);
    if let Some(id) = &req.validation_dataset_id {
        check_validation_dataset(store, id, &data, &net, req.delay, &mut errors)?;
    }
    let reference_model = reference_model(store, req.reference_model.as_ref(), &net, &mut errors)?;
    let init = physics_init(&req, &model, start.init, &net, data.has_r, &mut errors);
    errors.finish()?;
    let optimizer = continuation_budget(&req, &init, optimizer);
    let spec = JobSpec {
        criterion: req.criterion,
        dataset_id: req.dataset_id.unwrap_or_default(),
        instruments,
        lags: net.lags,
        hidden: hidden_sizes(&net),
        input_transform,
        init,
        optimizer,
        test_dataset_id: req.test_dataset_id,
        reference_model,
        reference_job_id: None,
        study_run: None,
        init_job_id: start.job_id,
        physics: model.physics,
        regularization: req.regularization,
        preprocess: req.preprocess,
        delay: req.delay,
        validation: req.validation,
        validation_dataset_id: req.validation_dataset_id,
    };
    Ok(ResolvedJob { spec, simulated })
}

/// An LS job from a physics start without `regularization` runs the ridge continuation
/// (`pipeline::guided::CONTINUATION`); without `optimizer` it gets that schedule's budget.
fn continuation_budget(req: &JobRequest, init: &InitSpec, given: LmOptions) -> LmOptions {
    let continuation = req.criterion == CriterionKind::Ls
        && req.regularization.is_none()
        && matches!(init, InitSpec::Physics { .. });
    match req.optimizer {
        None if continuation => LmOptions {
            max_iterations: CONTINUATION_ITERATIONS,
            ..given
        },
        _ => given,
    }
}

/// The start of a physics-guided job (`auto` and `model.physics` turn a random init into a
/// physics one), with the checks of the physics fields: the basis against the lags, the
/// regularization's values, and the criteria that do not train such a model.
fn physics_init(
    req: &JobRequest,
    model: &ModelRequest,
    init: InitSpec,
    net: &Network,
    has_r: bool,
    errors: &mut FieldErrors,
) -> InitSpec {
    let auto = req.criterion == CriterionKind::Auto;
    let init = match init {
        InitSpec::Random { seed, restarts } if auto || model.physics.is_some() => {
            if restarts > 1 {
                errors.push(
                    "/init/restarts",
                    "restarts apply to a plain network's random init, not to a physics-guided start",
                );
            }
            InitSpec::Physics { seed }
        }
        other => other,
    };
    let physics_start = matches!(init, InitSpec::Physics { .. });
    let guided = is_guided(&init, net);
    if let Some(p) = &model.physics {
        if !physics_start {
            errors.push(
                "/model/physics",
                "a given init model brings its own physical part; omit it",
            );
        }
        // eps absent means "choose by scan": check the rest with a placeholder.
        let eps = p.eps.or(p.basis.contains(&BasisFn::SignDx).then_some(1.0));
        if let Err(e) = Physics::new(p.basis.clone(), eps, net.lags) {
            errors.push(format!("/model{}", e.path), e.reason);
        }
        if p.closed_form == Some(ClosedForm::Iv) && !has_r {
            errors.push(
                "/model/physics/closed_form",
                "iv uses instruments b(r): it needs the reference r in the dataset; upload it with an r column",
            );
        }
        if !p.network && req.criterion != CriterionKind::Ls {
            errors.push(
                "/model/physics/network",
                "false keeps the closed-form physical model alone, which only criterion ls describes",
            );
        }
    }
    if auto && !guided {
        errors.push(
            "/init",
            "criterion auto builds a physics-guided model: start from init random or physics, or from a physics-guided model",
        );
    }
    if guided && !trains_physics_guided(req.criterion) {
        errors.push("/criterion", PHYSICS_IV);
    }
    match &req.regularization {
        Some(_) if !guided => errors.push(
            "/regularization",
            "applies to physics-guided models only (auto, init physics, model.physics)",
        ),
        Some(r) => {
            for (name, v) in [("orthogonal", r.orthogonal), ("ridge", r.ridge)] {
                if !(v.is_finite() && v >= 0.0) {
                    errors.push(format!("/regularization/{name}"), "must be finite and >= 0");
                }
            }
        }
        None => {}
    }
    init
}

/// The training data must be longer than the delay line (`simulated`: it comes from the
/// request's simulation).
fn check_length(data: &DatasetFacts, net: &Network, simulated: bool, errors: &mut FieldErrors) {
    check_experiment_lengths(data, net, errors);
    if data.n <= net.lags + 1 {
        let field = if simulated {
            "/simulation/reference"
        } else {
            "/dataset_id"
        };
        errors.push(
            field,
            format!(
                "the dataset has {} samples; {} lags need at least {}",
                data.n,
                net.lags,
                net.lags + 2
            ),
        );
    }
}

/// Every experiment of a dataset must be longer than the delay line.
fn check_experiment_lengths(data: &DatasetFacts, net: &Network, errors: &mut FieldErrors) {
    if data.experiments.len() < 2 {
        return;
    }
    if let Some((i, len)) = data
        .experiments
        .iter()
        .enumerate()
        .find(|(_, l)| **l <= net.lags + 1)
    {
        errors.push(
            "/dataset_id",
            format!(
                "experiment {i} has {len} samples; {} lags need at least {} in every experiment",
                net.lags,
                net.lags + 2
            ),
        );
    }
}

/// The samples each experiment needs for `lags` and an input delay of `delay`: after the
/// alignment drops `delay` samples, more than the delay line plus one.
fn needed_samples(lags: usize, delay: usize) -> usize {
    lags + 2 + delay
}

/// The experiment lengths of a dataset's facts (its whole length for one experiment).
fn lengths(data: &DatasetFacts) -> Vec<usize> {
    if data.experiments.is_empty() {
        vec![data.n]
    } else {
        data.experiments.clone()
    }
}

/// The first experiment in `lengths` too short for `lags` and `delay`, as a reason.
fn too_short(lengths: &[usize], lags: usize, delay: usize) -> Option<String> {
    let need = needed_samples(lags, delay);
    lengths
        .iter()
        .enumerate()
        .find(|(_, l)| **l < need)
        .map(|(i, l)| {
            format!(
                "experiment {i} has {l} samples; {lags} lags and a delay of {delay} need at least {need}"
            )
        })
}

/// The input delay: at most [`MAX_DELAY`], and every experiment longer than the delay line
/// after the alignment.
fn check_delay(req: &JobRequest, data: &DatasetFacts, net: &Network, errors: &mut FieldErrors) {
    if req.delay > MAX_DELAY {
        errors.push(
            "/delay",
            format!("must be between 0 and {MAX_DELAY} samples"),
        );
    } else if req.delay > 0
        && let Some(reason) = too_short(&lengths(data), net.lags, req.delay)
    {
        errors.push("/delay", reason);
    }
}

/// The held-out share: one of `validation` and `validation_dataset_id`, `0 < fraction < 1`,
/// both parts of every experiment long enough for the delay line and the delay, and two
/// training experiments left where averaging or cross-experiment instruments need them.
fn check_validation(
    req: &JobRequest,
    data: &DatasetFacts,
    net: &Network,
    errors: &mut FieldErrors,
) {
    let Some(v) = req.validation else { return };
    if req.validation_dataset_id.is_some() {
        errors.push(
            "/validation_dataset_id",
            "give at most one of validation and validation_dataset_id",
        );
    }
    let field = "/validation/fraction";
    if !(v.fraction.is_finite() && v.fraction > 0.0 && v.fraction < 1.0) {
        errors.push(field, "must be between 0 and 1, both excluded");
        return;
    }
    let (train, held) = split_lengths(data.n, &lengths(data), v.fraction);
    let delay = req.delay.min(MAX_DELAY);
    for (part, name) in [(&train, "training"), (&held, "held-out")] {
        if let Some(reason) = too_short(part, net.lags, delay) {
            errors.push(field, format!("in the {name} part, {reason}"));
        }
    }
    let cross = req
        .instruments
        .as_ref()
        .is_some_and(|i| i.kind == InstrumentKind::CrossExperiment);
    let average = req.preprocess == Some(Preprocess::Average);
    if (cross || average) && data.experiments.len() >= 2 && train.len() < 2 {
        errors.push(
            field,
            format!(
                "leaves {} experiment to train on; averaging and cross_experiment instruments need at least 2",
                train.len()
            ),
        );
    }
}

/// The validation dataset must exist, have the training data's sample time, and every
/// experiment be longer than the delay line after the alignment.
fn check_validation_dataset(
    store: &dyn Store,
    id: &str,
    data: &DatasetFacts,
    net: &Network,
    delay: usize,
    errors: &mut FieldErrors,
) -> Result<(), DomainError> {
    let field = "/validation_dataset_id";
    let Some(f) = errors.gather(facts(store, id, field))? else {
        return Ok(());
    };
    if (f.ts - data.ts).abs() > 1e-12 * data.ts {
        errors.push(
            field,
            format!("has ts {} s, the training dataset {} s", f.ts, data.ts),
        );
    }
    if let Some(reason) = too_short(&lengths(&f), net.lags, delay.min(MAX_DELAY)) {
        errors.push(field, reason);
    }
    Ok(())
}

/// `preprocess: average` and `cross_experiment` instruments need repetitions of one
/// reference.
fn check_repeated(req: &JobRequest, data: &DatasetFacts, errors: &mut FieldErrors) {
    let cross = req
        .instruments
        .as_ref()
        .is_some_and(|i| i.kind == InstrumentKind::CrossExperiment);
    for (wanted, field) in [
        (req.preprocess == Some(Preprocess::Average), "/preprocess"),
        (cross, "/instruments/kind"),
    ] {
        if let (true, Err(e)) = (wanted, &data.repetitions) {
            errors.push(
                field,
                format!("needs repetitions of one reference (same length and r): {e}"),
            );
        }
    }
}

/// The test dataset must exist and be longer than the delay line.
fn check_test_dataset(
    store: &dyn Store,
    id: &str,
    net: &Network,
    errors: &mut FieldErrors,
) -> Result<(), DomainError> {
    if let Some(f) = errors.gather(facts(store, id, "/test_dataset_id"))?
        && f.n <= net.lags
    {
        errors.push(
            "/test_dataset_id",
            format!("has {} samples, too few for {} lags", f.n, net.lags),
        );
    }
    Ok(())
}

/// The training data: a stored dataset, or an inline simulation (run, not yet stored).
fn training_data(
    store: &dyn Store,
    req: &JobRequest,
) -> Result<(DatasetFacts, Option<NewDataset>), DomainError> {
    match (&req.dataset_id, &req.simulation) {
        (Some(id), None) => Ok((facts(store, id, "/dataset_id")?, None)),
        (None, Some(sim)) => {
            let ds = simulate(store, sim).map_err(|e| e.under("/simulation"))?;
            let experiments = ds.experiment_lengths();
            let f = DatasetFacts {
                n: ds.columns.samples(),
                ts: ds.ts,
                has_r: true,
                repetitions: check_repetitions(&experiments, ds.columns.get("r")),
                experiments,
            };
            Ok((f, Some(ds)))
        }
        _ => Err(DomainError::field(
            "/dataset_id",
            "give exactly one of dataset_id and simulation",
        )),
    }
}

/// The starting point; an earlier job's model is read now and kept in the spec.
fn start(store: &dyn Store, init: Option<&InitRequest>) -> Result<Start, DomainError> {
    let given = |model: Box<ModelDocument>, job_id| -> Result<Start, DomainError> {
        let net = network_from(&model).map_err(|e| e.under("/init/model"))?;
        Ok(Start {
            init: InitSpec::Weights { model },
            job_id,
            network: Some(net),
        })
    };
    match init {
        None => Ok(random(0, DEFAULT_RESTARTS)),
        Some(InitRequest::Random { seed, restarts }) => match restarts.unwrap_or(1) {
            k @ 1..=MAX_RESTARTS => Ok(random(*seed, k)),
            _ => Err(DomainError::field(
                "/init/restarts",
                format!("must be between 1 and {MAX_RESTARTS}"),
            )),
        },
        Some(InitRequest::Physics { seed }) => Ok(Start {
            init: InitSpec::Physics { seed: *seed },
            job_id: None,
            network: None,
        }),
        Some(InitRequest::Job { job_id }) => {
            let doc = succeeded_model(store, job_id).map_err(|e| e.under("/init/job_id"))?;
            given(Box::new(doc), Some(job_id.clone()))
        }
        Some(InitRequest::Weights { model }) => given(model.clone(), None),
    }
}

/// Most seeds a random init may try (each costs up to `RESTART_ITERATIONS` iterations).
pub const MAX_RESTARTS: usize = 64;

/// Seeds tried when a request gives no `init` at all (docs/estimators.md, section 4).
pub const DEFAULT_RESTARTS: usize = 1;

fn random(seed: u64, restarts: usize) -> Start {
    Start {
        init: InitSpec::Random { seed, restarts },
        job_id: None,
        network: None,
    }
}

/// The requested input transform as matrix rows; `None` for the derivative basis.
fn input_transform(model: &ModelRequest) -> Result<Option<Vec<Vec<f64>>>, DomainError> {
    match &model.input_transform {
        None => Ok(None),
        Some(TransformRequest::Named(n)) if n == "derivative" => Ok(None),
        Some(TransformRequest::Named(n)) => Err(DomainError::field(
            "/model/input_transform",
            format!("unknown transform {n:?}; use \"derivative\" or a (lags+1) x (lags+1) matrix"),
        )),
        Some(TransformRequest::Matrix(rows)) => Ok(Some(rows.clone())),
    }
}

/// Checks a given starting network against the data's sample time and against an
/// architecture requested beside it.
fn check_start(
    net: &Network,
    data: &DatasetFacts,
    model: Option<&ModelRequest>,
    errors: &mut FieldErrors,
) {
    if (net.ts - data.ts).abs() > 1e-12 * data.ts {
        errors.push(
            "/init/model/ts",
            format!(
                "model ts {} s differs from the dataset's {} s",
                net.ts, data.ts
            ),
        );
    }
    if let Some(m) = model
        && (m.lags != net.lags || m.hidden != hidden_sizes(net))
    {
        errors.push(
            "/model",
            "differs from the architecture of the init model; omit it",
        );
    }
}

/// The network of a random init, at the data's sample time `ts` (s).
fn architecture(
    model: &ModelRequest,
    input_transform: &Option<Vec<Vec<f64>>>,
    ts: f64,
) -> Result<Network, DomainError> {
    let transform = match input_transform {
        Some(rows) => InputTransform::Matrix(rows.clone()),
        None => InputTransform::Derivative,
    };
    Network::new(ts, model.lags, &transform, &model.hidden).map_err(|e| {
        if e.path == "/ts" {
            DomainError::field("/dataset_id", e.reason)
        } else {
            DomainError::from(e).under("/model")
        }
    })
}

/// Sizes of the hidden layers of a network.
fn hidden_sizes(net: &Network) -> Vec<usize> {
    net.layers[..net.layers.len() - 1]
        .iter()
        .map(|l| l.n_out)
        .collect()
}

/// The instruments of the criterion, checked against the data.
fn instruments(
    store: &dyn Store,
    req: &JobRequest,
    data: &DatasetFacts,
    errors: &mut FieldErrors,
) -> Result<Option<InstrumentSpec>, DomainError> {
    if req.criterion != CriterionKind::Iv {
        if req.instruments.is_some() {
            errors.push("/instruments", "instruments apply to criterion \"iv\" only");
        }
        return Ok(None);
    }
    let ins = req.instruments.clone().unwrap_or_default();
    match ins.kind {
        InstrumentKind::CrossExperiment => {
            if ins.dataset_id.is_some() || ins.lags.is_some() {
                errors.push(
                    "/instruments",
                    "cross_experiment instruments come from the dataset's own experiments; dataset_id and lags do not apply",
                );
            }
        }
        InstrumentKind::ReferenceLags | InstrumentKind::ReferenceJacobian => {
            if !data.has_r {
                errors.push(
                    "/criterion",
                    "IV with reference instruments needs the reference r in the dataset; upload it with an r column",
                );
            }
            if ins.dataset_id.is_some() {
                errors.push(
                    "/instruments/dataset_id",
                    "only dataset_output_lags takes a dataset",
                );
            }
        }
        InstrumentKind::DatasetOutputLags => match &ins.dataset_id {
            None => errors.push(
                "/instruments/dataset_id",
                "dataset_output_lags needs the id of another realization's dataset",
            ),
            Some(id) => {
                if let Some(f) = errors.gather(facts(store, id, "/instruments/dataset_id"))?
                    && f.n != data.n
                {
                    errors.push(
                        "/instruments/dataset_id",
                        format!("has {} samples, the training dataset {}", f.n, data.n),
                    );
                }
            }
        },
    }
    if ins.kind == InstrumentKind::ReferenceJacobian && ins.lags.is_some() {
        errors.push(
            "/instruments/lags",
            "reference_jacobian has one column per parameter; lags does not apply",
        );
    }
    if let Some(l) = ins.lags
        && (l == 0 || l > 10_000)
    {
        errors.push("/instruments/lags", "must be between 1 and 10000");
    }
    Ok(Some(ins))
}

/// The reference model for `parameter_distance`, which must have the trained network's
/// number of parameters.
fn reference_model(
    store: &dyn Store,
    given: Option<&ModelRef>,
    net: &Network,
    errors: &mut FieldErrors,
) -> Result<Option<Box<ModelDocument>>, DomainError> {
    let Some(r) = given else {
        return Ok(None);
    };
    let resolved = r.resolve(store).map_err(|e| e.under("/reference_model"));
    let Some((rnet, doc)) = errors.gather(resolved)? else {
        return Ok(None);
    };
    if rnet.n_params() != net.n_params() {
        errors.push(
            "/reference_model",
            format!(
                "has {} parameters, the trained network {}",
                rnet.n_params(),
                net.n_params()
            ),
        );
    }
    Ok(Some(Box::new(doc)))
}

#[cfg(test)]
mod tests;

/// The delay and the held-out validation fields, checked on a dataset's facts alone.
#[cfg(test)]
mod delay_and_validation_tests {
    use super::*;

    /// A request from JSON, as a client sends it.
    fn request(extra: serde_json::Value) -> JobRequest {
        let mut v = serde_json::json!({"dataset_id": "ds", "criterion": "ls"});
        v.as_object_mut()
            .unwrap()
            .extend(extra.as_object().unwrap().clone());
        serde_json::from_value(v).unwrap()
    }

    /// The facts of a dataset of experiments `lengths` at 1 ms.
    fn dataset(lengths: &[usize]) -> DatasetFacts {
        DatasetFacts {
            n: lengths.iter().sum(),
            ts: 1e-3,
            has_r: true,
            experiments: lengths.to_vec(),
            repetitions: check_repetitions(lengths, None),
        }
    }

    /// The fields the delay and validation checks name for `extra` on `data`.
    fn fields(extra: serde_json::Value, data: &DatasetFacts) -> Vec<String> {
        let req = request(extra);
        let net = Network::new(1e-3, 2, &InputTransform::Derivative, &[3]).unwrap();
        let mut errors = FieldErrors::default();
        check_delay(&req, data, &net, &mut errors);
        check_validation(&req, data, &net, &mut errors);
        match errors.finish() {
            Ok(()) => Vec::new(),
            Err(DomainError::Invalid(v)) => v.iter().map(|f| f.field.clone()).collect(),
            Err(e) => panic!("{e}"),
        }
    }

    #[test]
    fn the_delay_is_bounded_and_needs_long_enough_experiments() {
        let long = dataset(&[1000]);
        assert!(fields(serde_json::json!({"delay": 2}), &long).is_empty());
        assert!(fields(serde_json::json!({"delay": MAX_DELAY}), &long).is_empty());
        assert_eq!(
            fields(serde_json::json!({"delay": MAX_DELAY + 1}), &long),
            ["/delay"]
        );
        // 2 lags + 2 + delay 3 = 7 samples in every experiment.
        assert!(fields(serde_json::json!({"delay": 3}), &dataset(&[7, 7])).is_empty());
        assert_eq!(
            fields(serde_json::json!({"delay": 3}), &dataset(&[7, 6])),
            ["/delay"]
        );
        // A negative delay is not a request.
        let v = serde_json::json!({"dataset_id": "ds", "criterion": "ls", "delay": -1});
        assert!(serde_json::from_value::<JobRequest>(v).is_err());
    }

    #[test]
    fn the_validation_fraction_is_checked_against_the_experiments() {
        let long = dataset(&[1000]);
        let ok = serde_json::json!({"validation": {"fraction": 0.2}, "delay": 2});
        assert!(fields(ok, &long).is_empty());
        for bad in [0.0, 1.0, -0.5, 1.5] {
            let v = serde_json::json!({"validation": {"fraction": bad}});
            assert_eq!(fields(v, &long), ["/validation/fraction"], "{bad}");
        }
        // 10 samples at 0.2: 2 held out, too few for 2 lags (4 needed).
        let v = serde_json::json!({"validation": {"fraction": 0.2}});
        assert_eq!(fields(v, &dataset(&[10])), ["/validation/fraction"]);
        // Averaging needs two training experiments: 3 experiments at 0.5 leave 1.
        let v = serde_json::json!({"validation": {"fraction": 0.5}, "preprocess": "average"});
        assert_eq!(
            fields(v.clone(), &dataset(&[50, 50, 50])),
            ["/validation/fraction"]
        );
        assert!(fields(v, &dataset(&[50, 50, 50, 50])).is_empty());
        // One of the two ways of holding data out.
        let both = serde_json::json!({
            "validation": {"fraction": 0.2},
            "validation_dataset_id": "other",
        });
        assert_eq!(fields(both, &long), ["/validation_dataset_id"]);
        let unknown = serde_json::json!({
            "dataset_id": "ds", "criterion": "ls", "validation": {"fraction": 0.2, "x": 1},
        });
        assert!(serde_json::from_value::<JobRequest>(unknown).is_err());
    }
}
