//! `POST /v1/models/evaluate`: the feedforward a model gives on a reference.

use axum::Json;
use axum::extract::State;
use serde::Serialize;

use super::error::ApiError;
use super::extract::JsonBody;
use super::routes::{Routes, post};
use super::{AppState, blocking};
use crate::domain::models::{EvaluateRequest, evaluate};

/// The routes of this resource.
pub fn routes() -> Routes {
    Routes::new().route("/v1/models/evaluate", post(evaluate_model))
}

/// The feedforward a model gives on a reference.
#[derive(Serialize)]
struct EvaluateResponse {
    /// F(r), N, one per reference sample (padded with r(1) before the start).
    f: Vec<f64>,
}

async fn evaluate_model(
    State(app): State<AppState>,
    JsonBody(req): JsonBody<EvaluateRequest>,
) -> Result<Json<EvaluateResponse>, ApiError> {
    let f = blocking(move || evaluate(app.store.as_ref(), req)).await?;
    Ok(Json(EvaluateResponse { f }))
}
