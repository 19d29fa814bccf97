//! `POST /v1/simulations`: a closed-loop simulation stored as a dataset that also holds the
//! true disturbance d and the settings used.

use axum::extract::State;
use axum::response::Response;

use super::error::ApiError;
use super::extract::JsonBody;
use super::routes::{Routes, post};
use super::{AppState, WriteGate, blocking};
use crate::domain::simulations::{SimulationRequest, simulate};

/// The routes of this resource.
pub fn routes() -> Routes {
    Routes::new().route("/v1/simulations", post(create))
}

async fn create(
    State(app): State<AppState>,
    gate: WriteGate,
    JsonBody(req): JsonBody<SimulationRequest>,
) -> Result<Response, ApiError> {
    let meta = blocking(move || -> Result<_, ApiError> {
        let ds = simulate(app.store.as_ref(), &req)?;
        gate.enter_or_timeout()?;
        Ok(app.store.insert_dataset(ds)?)
    })
    .await?;
    Ok(super::datasets::created(&meta))
}
