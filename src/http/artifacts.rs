//! What a succeeded job yields besides its result document: its feedforward as source code
//! (`GET /v1/jobs/{id}/model.c`, `model.py`, see [`crate::export`]) and its figures
//! (`GET /v1/jobs/{id}/figures/{figure}`, see [`crate::jobs::figures`]), linked from the
//! result's `figures`. An unknown job or figure is `404`; a job that has not succeeded
//! (queued, running, failed, cancelled) is `409`.

use axum::extract::State;
use axum::http::header;
use axum::response::{IntoResponse, Response};

use super::error::ApiError;
use super::extract::PathParams;
use super::routes::{Routes, get};
use super::{AppState, blocking};
use crate::export::{Provenance, c_source, python_source};
use crate::jobs::JobModelError;
use crate::jobs::figures::{self, JobFigure};
use crate::nn::Network;
use crate::pipeline::spec::JobResult;
use crate::store::{Columns, DatasetMeta, JobRecord, JobStatus, Store};

/// The routes of this resource.
pub fn routes() -> Routes {
    Routes::new()
        .route("/v1/jobs/{id}/model.c", get(model_c))
        .route("/v1/jobs/{id}/model.py", get(model_py))
        .route("/v1/jobs/{id}/figures/{figure}", get(figure))
}

/// The stored result of a succeeded job: `404` for an unknown job, `409` (saying its
/// status, and a failed job's error) for one that has not succeeded.
pub fn succeeded_result(store: &dyn Store, id: &str) -> Result<(JobRecord, JobResult), ApiError> {
    read_succeeded(store, id, ", it has no model", MODEL)
}

/// How the model's routes end the sentence about a job that has not succeeded.
const MODEL: &str = "it has a model once it has succeeded";

/// How `GET /v1/jobs/{id}/result` ends the sentence about a job that has not succeeded.
pub const RESULT: &str = "the result exists once it has succeeded";

/// A succeeded job and its result, read by the one reader
/// ([`crate::jobs::result::succeeded_result`]) and answered in HTTP terms: `404` for an
/// unknown job, `409` for one that has not succeeded: "job {id} failed{failed}: {error}",
/// or "job {id} is {status}; {pending}".
pub fn read_succeeded(
    store: &dyn Store,
    id: &str,
    failed: &str,
    pending: &str,
) -> Result<(JobRecord, JobResult), ApiError> {
    crate::jobs::result::succeeded_result(store, id)
        .map_err(|e| unsucceeded(e, id, failed, pending))
}

/// The answer to a request for the job `id`'s result when the reader refused it (see
/// [`read_succeeded`] for `failed` and `pending`).
fn unsucceeded(e: JobModelError, id: &str, failed: &str, pending: &str) -> ApiError {
    use JobModelError as E;
    match e {
        E::Store(e) => e.into(),
        E::NoJob(_) => ApiError::NotFound(format!("job {id}")),
        E::NotSucceeded {
            status: JobStatus::Failed,
            error,
            ..
        } => ApiError::Conflict(format!(
            "job {id} failed{failed}: {}",
            error.unwrap_or_default()
        )),
        E::NotSucceeded { status, .. } => {
            ApiError::Conflict(format!("job {id} is {}; {pending}", status.as_str()))
        }
        E::NoResult(_) => ApiError::internal("succeeded job without result"),
        E::Corrupt(e) => ApiError::internal(crate::domain::Context::new("stored job result", e)),
    }
}

type Generator =
    fn(&crate::nn::ModelDocument, &Provenance<'_>) -> Result<String, crate::nn::ModelError>;

/// The job's model through `generate`, answered as `content_type`.
async fn source(
    app: AppState,
    id: String,
    generate: Generator,
    content_type: &'static str,
) -> Result<Response, ApiError> {
    let text = blocking(move || -> Result<String, ApiError> {
        let (_, result) = succeeded_result(app.store.as_ref(), &id)?;
        let about = Provenance {
            job_id: Some(&id),
            metrics: Some(&result.metrics),
        };
        // A stored model always reads back; if it did not, that is a bug (500).
        generate(&result.model, &about).map_err(ApiError::internal)
    })
    .await?;
    Ok(([(header::CONTENT_TYPE, content_type)], text).into_response())
}

async fn model_c(
    State(app): State<AppState>,
    PathParams(id): PathParams<String>,
) -> Result<Response, ApiError> {
    source(app, id, c_source, "text/x-c; charset=utf-8").await
}

async fn model_py(
    State(app): State<AppState>,
    PathParams(id): PathParams<String>,
) -> Result<Response, ApiError> {
    source(app, id, python_source, "text/x-python; charset=utf-8").await
}

/// The URLs of a succeeded job's figures (the result's `figures`): `fit` while its dataset
/// exists, `tracking` when that dataset is simulated.
pub fn figure_links(store: &dyn Store, job: &JobRecord) -> Result<serde_json::Value, ApiError> {
    let meta = store.get_dataset(&job.dataset_id)?;
    let url = |f: JobFigure| format!("/v1/jobs/{}/figures/{}.svg", job.id, f.name());
    let mut links = serde_json::Map::new();
    for f in JobFigure::ALL {
        let available = match f {
            JobFigure::Convergence => true,
            JobFigure::Fit => meta.is_some(),
            JobFigure::Tracking => meta.as_ref().is_some_and(|m| m.simulation.is_some()),
        };
        if available {
            links.insert(f.name().into(), url(f).into());
        }
    }
    Ok(links.into())
}

/// The job's training dataset, `409` when it was deleted.
fn dataset(store: &dyn Store, job: &JobRecord) -> Result<(DatasetMeta, Columns), ApiError> {
    let gone = || {
        ApiError::Conflict(format!(
            "dataset {} of job {} was deleted; only convergence.svg can be drawn",
            job.dataset_id, job.id
        ))
    };
    let meta = store.get_dataset(&job.dataset_id)?.ok_or_else(gone)?;
    let cols = store.get_columns(&job.dataset_id)?.ok_or_else(gone)?;
    Ok((meta, cols))
}

/// One figure of a succeeded job as SVG.
fn job_figure(store: &dyn Store, id: &str, fig: JobFigure) -> Result<String, ApiError> {
    let (job, result) = succeeded_result(store, id)?;
    if fig == JobFigure::Convergence {
        return figures::convergence(&result.metrics).map_err(ApiError::internal);
    }
    let net = Network::from_document(&result.model).map_err(ApiError::internal)?;
    let (meta, cols) = dataset(store, &job)?;
    let svg = match fig {
        JobFigure::Tracking => {
            let sim = meta.simulation.as_ref().ok_or_else(|| {
                ApiError::NotFound(format!(
                    "figure tracking.svg of job {id}: its dataset {} is not simulated, so there is no closed loop to replay",
                    job.dataset_id
                ))
            })?;
            let (with, without) = figures::tracking_errors(&sim.spec, cols.get("r"), &net)
                .map_err(|e| {
                    ApiError::Conflict(format!(
                        "the recorded closed loop cannot be replayed with this feedforward: {e}"
                    ))
                })?;
            figures::tracking(meta.ts, &with, &without)
        }
        _ => {
            let col = |name| {
                cols.get(name).ok_or_else(|| {
                    ApiError::internal(format!("dataset {} has no {name}", job.dataset_id))
                })
            };
            figures::fit(&net, col("u")?, col("y")?)
        }
    };
    svg.map_err(ApiError::internal)
}

async fn figure(
    State(app): State<AppState>,
    PathParams((id, name)): PathParams<(String, String)>,
) -> Result<Response, ApiError> {
    let known = "convergence.svg, fit.svg, tracking.svg";
    svg_figure(&name, JobFigure::parse, known, move |fig| {
        job_figure(app.store.as_ref(), &id, fig)
    })
    .await
}

/// A figure route's answer (jobs' and studies'): the figure `name` names (`{figure}.svg`,
/// read by `parse`; `404` listing the `known` names otherwise), drawn by `draw` off the
/// async runtime, as `image/svg+xml`.
pub async fn svg_figure<F, E>(
    name: &str,
    parse: fn(&str) -> Option<F>,
    known: &str,
    draw: impl FnOnce(F) -> Result<String, E> + Send + 'static,
) -> Result<Response, ApiError>
where
    F: Send + 'static,
    E: Send + 'static,
    ApiError: From<E>,
{
    let fig = name
        .strip_suffix(".svg")
        .and_then(parse)
        .ok_or_else(|| ApiError::NotFound(format!("figure {name} ({known})")))?;
    let svg = blocking(move || draw(fig)).await?;
    Ok(([(header::CONTENT_TYPE, "image/svg+xml")], svg).into_response())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The two routes that read a succeeded job word its refusal as they did before they
    /// shared the reader: the result route and the model's source and figures.
    #[test]
    fn a_job_that_has_not_succeeded_is_refused_in_each_routes_words() {
        let not = |status, error: Option<&str>| JobModelError::NotSucceeded {
            job_id: "job_1".into(),
            status,
            error: error.map(str::to_string),
        };
        let conflict = |e, failed, pending| match unsucceeded(e, "job_1", failed, pending) {
            ApiError::Conflict(text) => text,
            other => panic!("{other:?}"),
        };
        let (model, result) = ((", it has no model", MODEL), ("", RESULT));
        assert_eq!(
            conflict(not(JobStatus::Failed, Some("diverged")), model.0, model.1),
            "job job_1 failed, it has no model: diverged"
        );
        assert_eq!(
            conflict(not(JobStatus::Failed, Some("diverged")), result.0, result.1),
            "job job_1 failed: diverged"
        );
        assert_eq!(
            conflict(not(JobStatus::Queued, None), model.0, model.1),
            "job job_1 is queued; it has a model once it has succeeded"
        );
        assert_eq!(
            conflict(not(JobStatus::Running, None), result.0, result.1),
            "job job_1 is running; the result exists once it has succeeded"
        );
        let missing = unsucceeded(JobModelError::NoJob("job_1".into()), "job_1", "", RESULT);
        assert!(matches!(missing, ApiError::NotFound(t) if t == "job job_1"));
    }
}
