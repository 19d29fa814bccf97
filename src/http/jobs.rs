//! `/v1/jobs`: submit (202 + Location), list, status, progress as Server-Sent Events,
//! result, cancel.

use std::convert::Infallible;
use std::time::Duration;

use axum::extract::{Path, State};
use axum::http::{StatusCode, header};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use futures_util::stream::Stream;
use serde::{Deserialize, Serialize};

use super::error::{ApiError, FieldError};
use super::extract::{JsonBody, QueryParams};
use super::models::{ModelRef, job_model, network_from, resolve};
use super::simulations::SimulationRequest;
use super::{AppState, Page, PageQuery, WriteGate, blocking};
use crate::nn::{InputTransform, ModelDocument, Network};
use crate::pipeline::spec::{InitSpec, InstrumentSpec, JobSpec};
use crate::store::{
    CancelOutcome, JobProgress, JobRecord, JobStatus, NewBatch, NewJob, Store, new_id,
};
use crate::train::CriterionKind;
use crate::train::{InstrumentKind, LmOptions};

/// The routes that answer at once.
pub fn router() -> Router<AppState> {
    Router::new()
        .route("/v1/jobs", get(list).post(submit))
        .route("/v1/jobs/{id}", get(show).delete(cancel))
        .route("/v1/jobs/{id}/result", get(result))
}

/// The event-stream route (kept apart so the request timeout does not cut it).
pub fn stream_router() -> Router<AppState> {
    Router::new().route("/v1/jobs/{id}/events", get(events))
}

/// Network architecture of a job trained from random init.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct ModelRequest {
    #[serde(default = "default_lags")]
    lags: usize,
    #[serde(default = "default_hidden")]
    hidden: Vec<usize>,
    #[serde(default)]
    input_transform: Option<TransformRequest>,
}

fn default_lags() -> usize {
    2
}
fn default_hidden() -> Vec<usize> {
    vec![10, 10]
}

#[derive(Debug, Clone, Deserialize)]
#[serde(untagged)]
enum TransformRequest {
    Named(String),
    Matrix(Vec<Vec<f64>>),
}

#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
enum InitRequest {
    Random {
        #[serde(default)]
        seed: u64,
    },
    Job {
        job_id: String,
    },
    Weights {
        model: Box<ModelDocument>,
    },
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct JobRequest {
    #[serde(default)]
    dataset_id: Option<String>,
    #[serde(default)]
    simulation: Option<SimulationRequest>,
    criterion: CriterionKind,
    #[serde(default)]
    instruments: Option<InstrumentSpec>,
    #[serde(default)]
    model: Option<ModelRequest>,
    #[serde(default)]
    init: Option<InitRequest>,
    #[serde(default)]
    optimizer: Option<LmOptions>,
    #[serde(default)]
    test_dataset_id: Option<String>,
    #[serde(default)]
    reference_model: Option<ModelRef>,
}

/// A job as the API shows it.
#[derive(Debug, Serialize)]
pub struct JobView {
    id: String,
    status: JobStatus,
    criterion: CriterionKind,
    dataset_id: String,
    attempt: u32,
    created_at: String,
    started_at: Option<String>,
    finished_at: Option<String>,
    progress: JobProgress,
    #[serde(skip_serializing_if = "Option::is_none")]
    error: Option<String>,
    cancel_requested: bool,
    links: Links,
}

#[derive(Debug, Serialize)]
struct Links {
    #[serde(rename = "self")]
    this: String,
    events: String,
    result: String,
}

impl From<JobRecord> for JobView {
    fn from(j: JobRecord) -> Self {
        let base = format!("/v1/jobs/{}", j.id);
        Self {
            links: Links {
                this: base.clone(),
                events: format!("{base}/events"),
                result: format!("{base}/result"),
            },
            id: j.id,
            status: j.status,
            criterion: j.criterion,
            dataset_id: j.dataset_id,
            attempt: j.attempt,
            created_at: j.created_at,
            started_at: j.started_at,
            finished_at: j.finished_at,
            progress: j.progress,
            error: j.error,
            cancel_requested: j.cancel_requested,
        }
    }
}

/// Signals a dataset has, loaded for validation.
struct DatasetFacts {
    n: usize,
    ts: f64,
    has_r: bool,
}

fn facts(store: &dyn Store, id: &str, field: &str) -> Result<DatasetFacts, ApiError> {
    let meta = store
        .get_dataset(id)?
        .ok_or_else(|| ApiError::field(field, format!("dataset {id} does not exist")))?;
    Ok(DatasetFacts {
        n: meta.n,
        ts: meta.ts,
        has_r: meta.columns.iter().any(|c| c == "r"),
    })
}

/// Resolves and checks a job request; returns the spec, the datasets to create first
/// (an inline simulation), and the iteration limit. Nothing is written.
fn resolve_request(
    store: &dyn Store,
    req: JobRequest,
) -> Result<(JobSpec, Option<crate::store::NewDataset>), ApiError> {
    let mut errors: Vec<FieldError> = Vec::new();
    let push = |errors: &mut Vec<FieldError>, e: ApiError| match e {
        ApiError::Validation(mut v) => errors.append(&mut v),
        other => errors.push(FieldError {
            field: String::new(),
            reason: other.to_string(),
        }),
    };
    // The training data: a stored dataset or an inline simulation (run, not yet stored).
    let (data, simulated) = match (&req.dataset_id, &req.simulation) {
        (Some(id), None) => (facts(store, id, "/dataset_id")?, None),
        (None, Some(sim)) => {
            let ds = super::simulations::run(store, sim, "/simulation")?;
            let f = DatasetFacts {
                n: ds.columns[0].1.len(),
                ts: ds.ts,
                has_r: true,
            };
            (f, Some(ds))
        }
        _ => {
            return Err(ApiError::field(
                "/dataset_id",
                "give exactly one of dataset_id and simulation",
            ));
        }
    };
    // The starting network.
    let (init, init_job_id, start): (InitSpec, Option<String>, Option<Network>) = match &req.init {
        None | Some(InitRequest::Random { .. }) => {
            let seed = match &req.init {
                Some(InitRequest::Random { seed }) => *seed,
                _ => 0,
            };
            (InitSpec::Random { seed }, None, None)
        }
        Some(InitRequest::Job { job_id }) => {
            let doc = job_model(store, job_id, "/init/job_id")?;
            let net = network_from(&doc, "/init/model")?;
            (
                InitSpec::Weights {
                    model: Box::new(doc),
                },
                Some(job_id.clone()),
                Some(net),
            )
        }
        Some(InitRequest::Weights { model }) => {
            let net = network_from(model, "/init/model")?;
            (
                InitSpec::Weights {
                    model: model.clone(),
                },
                None,
                Some(net),
            )
        }
    };
    let m = req.model.clone().unwrap_or(ModelRequest {
        lags: default_lags(),
        hidden: default_hidden(),
        input_transform: None,
    });
    let input_transform = match &m.input_transform {
        None => None,
        Some(TransformRequest::Named(n)) if n == "derivative" => None,
        Some(TransformRequest::Named(n)) => {
            return Err(ApiError::field(
                "/model/input_transform",
                format!(
                    "unknown transform {n:?}; use \"derivative\" or a (lags+1) x (lags+1) matrix"
                ),
            ));
        }
        Some(TransformRequest::Matrix(rows)) => Some(rows.clone()),
    };
    let net = match start {
        Some(net) => {
            if (net.ts - data.ts).abs() > 1e-12 * data.ts {
                errors.push(FieldError {
                    field: "/init/model/ts".into(),
                    reason: format!(
                        "model ts {} s differs from the dataset's {} s",
                        net.ts, data.ts
                    ),
                });
            }
            if let Some(mr) = &req.model {
                let hidden: Vec<usize> = net.layers[..net.layers.len() - 1]
                    .iter()
                    .map(|l| l.n_out)
                    .collect();
                if mr.lags != net.lags || mr.hidden != hidden {
                    errors.push(FieldError {
                        field: "/model".into(),
                        reason: "differs from the architecture of the init model; omit it".into(),
                    });
                }
            }
            net
        }
        None => {
            let transform = match &input_transform {
                Some(rows) => InputTransform::Matrix(rows.clone()),
                None => InputTransform::Derivative,
            };
            Network::new(data.ts, m.lags, &transform, &m.hidden).map_err(|e| {
                let field = match e.path.as_str() {
                    "/ts" => "/dataset_id".to_string(),
                    p => format!("/model{p}"),
                };
                ApiError::field(field, e.reason)
            })?
        }
    };
    if data.n <= net.lags + 1 {
        errors.push(FieldError {
            field: if simulated.is_some() {
                "/simulation/reference"
            } else {
                "/dataset_id"
            }
            .into(),
            reason: format!(
                "the dataset has {} samples; {} lags need at least {}",
                data.n,
                net.lags,
                net.lags + 2
            ),
        });
    }
    // Criterion and instruments.
    let instruments = match req.criterion {
        CriterionKind::Ls => {
            if req.instruments.is_some() {
                errors.push(FieldError {
                    field: "/instruments".into(),
                    reason: "instruments apply to criterion \"iv\" only".into(),
                });
            }
            None
        }
        CriterionKind::Iv => {
            let ins = req.instruments.clone().unwrap_or_default();
            match ins.kind {
                InstrumentKind::ReferenceLags | InstrumentKind::ReferenceJacobian => {
                    if !data.has_r {
                        errors.push(FieldError {
                            field: "/criterion".into(),
                            reason: "IV with reference instruments needs the reference r in the dataset; upload it with an r column".into(),
                        });
                    }
                    if ins.dataset_id.is_some() {
                        errors.push(FieldError {
                            field: "/instruments/dataset_id".into(),
                            reason: "only dataset_output_lags takes a dataset".into(),
                        });
                    }
                }
                InstrumentKind::DatasetOutputLags => match &ins.dataset_id {
                    None => errors.push(FieldError {
                        field: "/instruments/dataset_id".into(),
                        reason: "dataset_output_lags needs the id of another realization's dataset"
                            .into(),
                    }),
                    Some(id) => match facts(store, id, "/instruments/dataset_id") {
                        Ok(f) if f.n != data.n => errors.push(FieldError {
                            field: "/instruments/dataset_id".into(),
                            reason: format!("has {} samples, the training dataset {}", f.n, data.n),
                        }),
                        Ok(_) => {}
                        Err(e) => push(&mut errors, e),
                    },
                },
            }
            if ins.kind == InstrumentKind::ReferenceJacobian && ins.lags.is_some() {
                errors.push(FieldError {
                    field: "/instruments/lags".into(),
                    reason: "reference_jacobian has one column per parameter; lags does not apply"
                        .into(),
                });
            }
            if let Some(l) = ins.lags
                && (l == 0 || l > 10_000)
            {
                errors.push(FieldError {
                    field: "/instruments/lags".into(),
                    reason: "must be between 1 and 10000".into(),
                });
            }
            Some(ins)
        }
    };
    let optimizer = req.optimizer.unwrap_or_default();
    if let Err((name, reason)) = optimizer.validate() {
        errors.push(FieldError {
            field: format!("/optimizer/{name}"),
            reason,
        });
    }
    if let Some(id) = &req.test_dataset_id {
        match facts(store, id, "/test_dataset_id") {
            Ok(f) if f.n <= net.lags => errors.push(FieldError {
                field: "/test_dataset_id".into(),
                reason: format!("has {} samples, too few for {} lags", f.n, net.lags),
            }),
            Ok(_) => {}
            Err(e) => push(&mut errors, e),
        }
    }
    let reference_model = match &req.reference_model {
        Some(r) => match resolve(store, r, "/reference_model") {
            Ok((rnet, doc)) => {
                if rnet.n_params() != net.n_params() {
                    errors.push(FieldError {
                        field: "/reference_model".into(),
                        reason: format!(
                            "has {} parameters, the trained network {}",
                            rnet.n_params(),
                            net.n_params()
                        ),
                    });
                }
                Some(Box::new(doc))
            }
            Err(e) => {
                push(&mut errors, e);
                None
            }
        },
        None => None,
    };
    if !errors.is_empty() {
        return Err(ApiError::Validation(errors));
    }
    let spec = JobSpec {
        criterion: req.criterion,
        dataset_id: req.dataset_id.clone().unwrap_or_default(),
        instruments,
        lags: net.lags,
        hidden: net.layers[..net.layers.len() - 1]
            .iter()
            .map(|l| l.n_out)
            .collect(),
        input_transform,
        init,
        optimizer,
        test_dataset_id: req.test_dataset_id.clone(),
        reference_model,
        reference_job_id: None,
        study_run: None,
        init_job_id,
    };
    Ok((spec, simulated))
}

async fn submit(
    State(app): State<AppState>,
    gate: WriteGate,
    JsonBody(req): JsonBody<JobRequest>,
) -> Result<Response, ApiError> {
    let max_queue = app.config.max_queue;
    let state = app.clone();
    let job = blocking(move || -> Result<JobRecord, ApiError> {
        let store = state.store.as_ref();
        // A cheap early refusal before any simulation; the batch's check inside the
        // transaction is the one that decides.
        let queued = super::queued_jobs(store)?;
        if queued >= max_queue {
            return Err(ApiError::queue_full(queued, 1, max_queue));
        }
        let (mut spec, simulated) = resolve_request(store, req)?;
        // An inline simulation's dataset and the job are written together or not at all.
        let mut batch = NewBatch {
            max_queued: Some(max_queue),
            ..NewBatch::default()
        };
        if let Some(ds) = simulated {
            spec.dataset_id = new_id("ds");
            batch.datasets.push((spec.dataset_id.clone(), ds));
        }
        batch.jobs.push((
            new_id("job"),
            NewJob {
                criterion: spec.criterion,
                dataset_id: spec.dataset_id.clone(),
                uses: spec.datasets(),
                spec: serde_json::to_value(&spec).map_err(|e| ApiError::Internal(e.to_string()))?,
                max_iterations: spec.optimizer.max_iterations,
                depends_on: None,
                study_id: None,
            },
        ));
        gate.enter_or_timeout()?;
        store
            .write_batch(batch)?
            .jobs
            .into_iter()
            .next()
            .ok_or_else(|| ApiError::Internal("a written batch lost its job".into()))
    })
    .await?;
    app.pool.notify();
    let location = format!("/v1/jobs/{}", job.id);
    Ok((
        StatusCode::ACCEPTED,
        [(header::LOCATION, location)],
        Json(JobView::from(job)),
    )
        .into_response())
}

async fn list(
    State(app): State<AppState>,
    QueryParams(q): QueryParams<PageQuery>,
) -> Result<Json<Page<JobView>>, ApiError> {
    let (a, b) = (app.store.clone(), app.store.clone());
    let page = q
        .fetch(
            "job",
            move |id| Ok(a.get_job(id)?.is_some()),
            move |after, n| b.list_jobs(after, n),
            |j| j.id.clone(),
        )
        .await?;
    Ok(Json(page.map(JobView::from)))
}

fn get_job(store: &dyn Store, id: &str) -> Result<JobRecord, ApiError> {
    store
        .get_job(id)?
        .ok_or_else(|| ApiError::NotFound(format!("job {id}")))
}

async fn show(
    State(app): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<JobView>, ApiError> {
    Ok(Json(
        blocking(move || get_job(app.store.as_ref(), &id))
            .await?
            .into(),
    ))
}

async fn result(State(app): State<AppState>, Path(id): Path<String>) -> Result<Response, ApiError> {
    let store = app.store.clone();
    let key = id.clone();
    let job = blocking(move || get_job(store.as_ref(), &key)).await?;
    match job.status {
        JobStatus::Succeeded => {
            let r = blocking(move || app.store.get_result(&id)).await?;
            r.map(|v| Json(v).into_response())
                .ok_or_else(|| ApiError::Internal("succeeded job without result".into()))
        }
        JobStatus::Failed => Err(ApiError::Conflict(format!(
            "job {id} failed: {}",
            job.error.unwrap_or_default()
        ))),
        s => Err(ApiError::Conflict(format!(
            "job {id} is {}; the result exists once it has succeeded",
            s.as_str()
        ))),
    }
}

async fn cancel(
    State(app): State<AppState>,
    gate: WriteGate,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let store = app.store.clone();
    let key = id.clone();
    gate.enter_or_timeout()?;
    match blocking(move || store.request_cancel(&key)).await? {
        CancelOutcome::NotFound => Err(ApiError::NotFound(format!("job {id}"))),
        CancelOutcome::Accepted(job) => {
            app.pool.cancel(&id);
            Ok((StatusCode::ACCEPTED, Json(JobView::from(job))).into_response())
        }
        CancelOutcome::AlreadyFinal(job) => Err(ApiError::Conflict(format!(
            "job {id} already ended ({})",
            job.status.as_str()
        ))),
    }
}

/// How often the event stream looks at the job.
const POLL: Duration = Duration::from_millis(200);

async fn events(
    State(app): State<AppState>,
    Path(id): Path<String>,
) -> Result<Sse<impl Stream<Item = Result<Event, Infallible>>>, ApiError> {
    let store = app.store.clone();
    let key = id.clone();
    let first = blocking(move || get_job(store.as_ref(), &key)).await?;
    Ok(Sse::new(job_stream(app, id, first)).keep_alive(KeepAlive::default()))
}

fn event_for(job: &JobRecord) -> Event {
    let name = if job.status.is_final() {
        "end"
    } else {
        "progress"
    };
    let data = serde_json::to_string(&JobView::from(job.clone())).unwrap_or_else(|_| "{}".into());
    Event::default().event(name).data(data)
}

enum StreamState {
    Start(JobRecord),
    Watch(JobRecord),
    Done,
}

/// Emits a `progress` event whenever the job's state or iteration changes and an `end`
/// event with the final status, then closes; closes early when the server shuts down.
fn job_stream(
    app: AppState,
    id: String,
    first: JobRecord,
) -> impl Stream<Item = Result<Event, Infallible>> {
    let rx = app.shutdown.clone();
    futures_util::stream::unfold(
        (StreamState::Start(first), app, id, rx),
        |(st, app, id, mut rx)| async move {
            let emit = |job: JobRecord| {
                let ev = event_for(&job);
                let next = if job.status.is_final() {
                    StreamState::Done
                } else {
                    StreamState::Watch(job)
                };
                (ev, next)
            };
            match st {
                StreamState::Done => None,
                StreamState::Start(job) => {
                    let (ev, next) = emit(job);
                    Some((Ok(ev), (next, app, id, rx)))
                }
                StreamState::Watch(last) => loop {
                    tokio::select! {
                        _ = tokio::time::sleep(POLL) => {}
                        _ = rx.wait_for(|down| *down) => return None,
                    }
                    let (store, key) = (app.store.clone(), id.clone());
                    let job = match blocking(move || store.get_job(&key)).await {
                        Ok(Some(j)) => j,
                        _ => return None,
                    };
                    if job.status != last.status
                        || job.progress != last.progress
                        || job.attempt != last.attempt
                    {
                        let (ev, next) = emit(job);
                        return Some((Ok(ev), (next, app, id, rx)));
                    }
                },
            }
        },
    )
}
