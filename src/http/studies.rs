//! `/v1/studies`: the paper's Monte-Carlo consistency study fanned out over the worker pool
//! (planned and read back by [`crate::domain::studies`]).

use axum::Json;
use axum::extract::State;
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;

use super::artifacts::svg_figure;
use super::error::ApiError;
use super::extract::{JsonBody, PathParams};
use super::routes::{Routes, get, post};
use super::{AppState, WriteGate, blocking};
use crate::domain::studies::{
    StudyState, StudyStatus, figure as study_figure, get_study, plan_study, study_state,
};
use crate::store::{Batch, Store};
use crate::study::figures::Figure;
use crate::study::{Row, StudySpec, Summary, summarize};

/// The routes of this resource.
pub fn routes() -> Routes {
    Routes::new()
        .route("/v1/studies", post(create))
        .route("/v1/studies/{id}", get(show).delete(cancel))
        .route("/v1/studies/{id}/figures/{figure}", get(figure))
}

#[derive(Serialize)]
struct Progress {
    done: usize,
    total: usize,
}

#[derive(Serialize)]
struct Figures {
    parameter: String,
    test_residual: String,
    tracking: String,
}

#[derive(Serialize)]
struct StudyView {
    id: String,
    status: StudyStatus,
    progress: Progress,
    phi0_job_id: String,
    test_dataset_id: String,
    created_at: String,
    spec: StudySpec,
    rows: Vec<Row>,
    summary: Vec<Summary>,
    figures: Figures,
}

async fn create(
    State(app): State<AppState>,
    gate: WriteGate,
    JsonBody(spec): JsonBody<StudySpec>,
) -> Result<Response, ApiError> {
    let (store, max_queue) = (app.store.clone(), app.config.max_queue);
    let study = blocking(move || -> Result<_, ApiError> {
        let batch = plan_study(store.as_ref(), spec, max_queue, || gate.ensure_open())?;
        match gate.write_batch(store.as_ref(), batch)? {
            Batch {
                study: Some(study), ..
            } => Ok(study),
            _ => Err(ApiError::internal("a written batch lost its study")),
        }
    })
    .await?;
    app.pool.notify();
    let store = app.store.clone();
    let body = blocking(move || view(store.as_ref(), &study.id)).await?;
    Ok((
        StatusCode::ACCEPTED,
        [(header::LOCATION, format!("/v1/studies/{}", body.id))],
        Json(body),
    )
        .into_response())
}

fn view(store: &dyn Store, id: &str) -> Result<StudyView, ApiError> {
    let study = get_study(store, id)?;
    let StudyState {
        spec,
        rows,
        status,
        done,
        total,
        ..
    } = study_state(store, &study)?;
    let summary = summarize(&spec, &rows);
    let fig = |f: Figure| format!("/v1/studies/{id}/figures/{}.svg", f.name());
    Ok(StudyView {
        id: study.id,
        status,
        progress: Progress { done, total },
        phi0_job_id: study.phi0_job_id,
        test_dataset_id: study.test_dataset_id,
        created_at: study.created_at,
        spec,
        rows,
        summary,
        figures: Figures {
            parameter: fig(Figure::Parameter),
            test_residual: fig(Figure::TestResidual),
            tracking: fig(Figure::Tracking),
        },
    })
}

async fn show(
    State(app): State<AppState>,
    PathParams(id): PathParams<String>,
) -> Result<Json<StudyView>, ApiError> {
    Ok(Json(blocking(move || view(app.store.as_ref(), &id)).await?))
}

async fn cancel(
    State(app): State<AppState>,
    gate: WriteGate,
    PathParams(id): PathParams<String>,
) -> Result<Response, ApiError> {
    gate.enter_or_timeout()?;
    let v = blocking(move || -> Result<StudyView, ApiError> {
        let store = app.store.as_ref();
        get_study(store, &id)?;
        for job in store.cancel_study(&id)? {
            app.pool.cancel(&job);
        }
        view(store, &id)
    })
    .await?;
    Ok((StatusCode::ACCEPTED, Json(v)).into_response())
}

async fn figure(
    State(app): State<AppState>,
    PathParams((id, name)): PathParams<(String, String)>,
) -> Result<Response, ApiError> {
    let known = "parameter.svg, test_residual.svg, tracking.svg";
    svg_figure(&name, Figure::parse, known, move |fig| {
        study_figure(app.store.as_ref(), &id, fig)
    })
    .await
}
