//! `POST /v1/simulations`: a closed-loop simulation stored as a dataset that also holds the
//! true disturbance d and the settings used.

use axum::Router;
use axum::extract::State;
use axum::response::Response;
use axum::routing::post;
use serde::{Deserialize, Serialize};

use super::error::ApiError;
use super::extract::JsonBody;
use super::models::{ModelRef, resolve};
use super::{AppState, WriteGate, blocking};
use crate::control::PlantParams;
use crate::control::TransferFunction;
use crate::control::simulation::{DisturbanceSpec, ReferenceSpec, SimulationSpec};
use crate::store::{DatasetSource, NewDataset, Store};

/// The routes of this resource.
pub fn router() -> Router<AppState> {
    Router::new().route("/v1/simulations", post(simulate))
}

/// A simulation request: every field optional with the paper's defaults.
#[derive(Debug, Clone, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SimulationRequest {
    /// Sample time, s.
    #[serde(default)]
    pub ts: Option<f64>,
    /// Noise seed.
    #[serde(default)]
    pub seed: Option<u64>,
    /// Plant parameters.
    #[serde(default)]
    pub plant: Option<PlantParams>,
    /// Feedback controller.
    #[serde(default)]
    pub controller: Option<TransferFunction>,
    /// Disturbance filter and sigma.
    #[serde(default)]
    pub disturbance: Option<DisturbanceSpec>,
    /// Reference.
    #[serde(default)]
    pub reference: Option<ReferenceSpec>,
    /// Feedforward applied during the experiment.
    #[serde(default)]
    pub feedforward: Option<ModelRef>,
    /// Name of the resulting dataset.
    #[serde(default)]
    pub name: Option<String>,
}

impl SimulationRequest {
    /// The spec with defaults filled in.
    pub fn spec(&self) -> SimulationSpec {
        let d = SimulationSpec::default();
        SimulationSpec {
            ts: self.ts.unwrap_or(d.ts),
            seed: self.seed.unwrap_or(d.seed),
            plant: self.plant.unwrap_or(d.plant),
            controller: self.controller.clone().unwrap_or(d.controller),
            disturbance: self.disturbance.clone().unwrap_or(d.disturbance),
            reference: self.reference.clone().unwrap_or(d.reference),
        }
    }
}

/// Runs a simulation request into a dataset ready to store (nothing is stored). Errors
/// point into the request under `prefix`.
pub fn run(
    store: &dyn Store,
    req: &SimulationRequest,
    prefix: &str,
) -> Result<NewDataset, ApiError> {
    let spec = req.spec();
    let cl = spec
        .closed_loop()
        .map_err(|e| ApiError::field(format!("{prefix}{}", e.field), e.reason))?;
    let r = spec
        .reference()
        .map_err(|e| ApiError::field(format!("{prefix}{}", e.field), e.reason))?;
    if r.len() < 3 {
        return Err(ApiError::field(
            format!("{prefix}/reference"),
            format!(
                "the reference has {} samples; at least 3 are needed",
                r.len()
            ),
        ));
    }
    if r.len() > super::datasets::MAX_SAMPLES {
        return Err(ApiError::field(
            format!("{prefix}/reference"),
            format!("at most {} samples", super::datasets::MAX_SAMPLES),
        ));
    }
    let f = match &req.feedforward {
        Some(m) => {
            let (net, _) = resolve(store, m, &format!("{prefix}/feedforward"))?;
            Some(net.evaluate(&r))
        }
        None => None,
    };
    let sig = cl
        .simulate(&r, f.as_deref(), spec.disturbance.sigma, spec.seed)
        .map_err(|e| ApiError::field(prefix.to_string(), e.to_string()))?;
    let mut settings =
        serde_json::to_value(&spec).map_err(|e| ApiError::Internal(e.to_string()))?;
    if let Some(ff) = &req.feedforward {
        settings["feedforward"] = match ff {
            ModelRef::Job { job_id } => serde_json::json!({ "job_id": job_id }),
            ModelRef::Model { .. } => serde_json::json!({ "model": "given inline" }),
        };
    }
    let mut columns = vec![
        ("u".to_string(), sig.u),
        ("y".to_string(), sig.y),
        ("r".to_string(), sig.r),
        ("d".to_string(), sig.d),
    ];
    if f.is_some() {
        columns.push(("f".to_string(), sig.f));
    }
    Ok(NewDataset {
        name: req.name.clone(),
        ts: spec.ts,
        source: DatasetSource::Simulation,
        simulation: Some(settings),
        columns: columns.into(),
    })
}

async fn simulate(
    State(app): State<AppState>,
    gate: WriteGate,
    JsonBody(req): JsonBody<SimulationRequest>,
) -> Result<Response, ApiError> {
    let meta = blocking(move || -> Result<_, ApiError> {
        let ds = run(app.store.as_ref(), &req, "")?;
        gate.enter_or_timeout()?;
        Ok(app.store.insert_dataset(ds)?)
    })
    .await?;
    Ok(super::datasets::created(&meta))
}
