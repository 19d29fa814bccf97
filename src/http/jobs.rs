//! `/v1/jobs`: submit (202 + Location), list, status, progress as Server-Sent Events,
//! result, cancel.

use std::convert::Infallible;
use std::time::Duration;

use axum::Json;
use axum::extract::State;
use axum::http::{StatusCode, header};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use futures_util::stream::Stream;
use serde::Serialize;

use super::artifacts;
use super::error::ApiError;
use super::extract::{JsonBody, PathParams, QueryParams};
use super::routes::{Routes, get};
use super::{AppState, Page, PageQuery, WriteGate, blocking};
use crate::domain::jobs::{JobRequest, plan_job};
use crate::store::{CancelOutcome, JobProgress, JobRecord, JobStatus, Store};
use crate::train::CriterionKind;

/// The routes that answer at once.
pub fn routes() -> Routes {
    Routes::new()
        .route("/v1/jobs", get(list).post(submit))
        .route("/v1/jobs/{id}", get(show).delete(cancel))
        .route("/v1/jobs/{id}/result", get(result))
}

/// The event-stream route (kept apart so the request timeout does not cut it).
pub fn stream_routes() -> Routes {
    Routes::new().route("/v1/jobs/{id}/events", get(events))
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
    /// The instance that claimed its latest attempt (`--instance-name`), once claimed.
    #[serde(skip_serializing_if = "Option::is_none")]
    instance: Option<String>,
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
            instance: j.instance,
        }
    }
}

async fn submit(
    State(app): State<AppState>,
    gate: WriteGate,
    JsonBody(req): JsonBody<JobRequest>,
) -> Result<Response, ApiError> {
    let (store, max_queue) = (app.store.clone(), app.config.max_queue);
    let job = blocking(move || -> Result<JobRecord, ApiError> {
        let batch = plan_job(store.as_ref(), req, max_queue)?;
        let written = gate.write_batch(store.as_ref(), batch)?;
        written
            .jobs
            .into_iter()
            .next()
            .ok_or_else(|| ApiError::internal("a written batch lost its job"))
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
    PathParams(id): PathParams<String>,
) -> Result<Json<JobView>, ApiError> {
    Ok(Json(
        blocking(move || get_job(app.store.as_ref(), &id))
            .await?
            .into(),
    ))
}

async fn result(
    State(app): State<AppState>,
    PathParams(id): PathParams<String>,
) -> Result<Response, ApiError> {
    let v = blocking(move || -> Result<_, ApiError> {
        let store = app.store.as_ref();
        let (job, result) = artifacts::read_succeeded(store, &id, "", artifacts::RESULT)?;
        let mut v = crate::jobs::result::encode(&result);
        v["figures"] = artifacts::figure_links(store, &job)?;
        Ok(v)
    })
    .await?;
    Ok(Json(v).into_response())
}

async fn cancel(
    State(app): State<AppState>,
    gate: WriteGate,
    PathParams(id): PathParams<String>,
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
    PathParams(id): PathParams<String>,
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
