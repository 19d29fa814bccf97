//! Models referenced in requests (`{job_id}` or `{model}`), and `POST /v1/models/evaluate`.

use axum::extract::State;
use axum::routing::post;
use axum::{Json, Router};
use serde::{Deserialize, Serialize};

use super::error::{ApiError, FieldError};
use super::extract::JsonBody;
use super::{AppState, blocking};
use crate::nn::{ModelDocument, Network};
use crate::store::{JobStatus, Store};

/// The routes of this resource.
pub fn router() -> Router<AppState> {
    Router::new().route("/v1/models/evaluate", post(evaluate))
}

/// A model given by an earlier job's result or inline.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(untagged, deny_unknown_fields)]
pub enum ModelRef {
    /// The model a succeeded job produced.
    Job {
        /// The job's id.
        job_id: String,
    },
    /// A model document.
    Model {
        /// The document (SPEC section 4).
        model: Box<ModelDocument>,
    },
}

/// The model document of a succeeded job; errors point at `field`.
pub fn job_model(store: &dyn Store, job_id: &str, field: &str) -> Result<ModelDocument, ApiError> {
    let job = store
        .get_job(job_id)?
        .ok_or_else(|| ApiError::field(field, format!("job {job_id} does not exist")))?;
    if job.status != JobStatus::Succeeded {
        return Err(ApiError::field(
            field,
            format!("job {job_id} is {}, it has no model", job.status.as_str()),
        ));
    }
    let result = store
        .get_result(job_id)?
        .ok_or_else(|| ApiError::Internal(format!("succeeded job {job_id} has no result")))?;
    serde_json::from_value(result["model"].clone()).map_err(|e| ApiError::Internal(e.to_string()))
}

/// Checks a model document, prefixing error pointers with `prefix`.
pub fn network_from(doc: &ModelDocument, prefix: &str) -> Result<Network, ApiError> {
    Network::from_document(doc)
        .map_err(|e| ApiError::field(format!("{prefix}{}", e.path), e.reason))
}

/// Resolves a model reference into a checked network.
pub fn resolve(
    store: &dyn Store,
    r: &ModelRef,
    prefix: &str,
) -> Result<(Network, ModelDocument), ApiError> {
    match r {
        ModelRef::Job { job_id } => {
            let doc = job_model(store, job_id, &format!("{prefix}/job_id"))?;
            Ok((network_from(&doc, &format!("{prefix}/model"))?, doc))
        }
        ModelRef::Model { model } => Ok((
            network_from(model, &format!("{prefix}/model"))?,
            (**model).clone(),
        )),
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct EvaluateRequest {
    #[serde(default)]
    job_id: Option<String>,
    #[serde(default)]
    model: Option<Box<ModelDocument>>,
    r: Vec<f64>,
}

/// The feedforward a model gives on a reference.
#[derive(Serialize)]
struct EvaluateResponse {
    /// F(r), N, one per reference sample (padded with r(1) before the start).
    f: Vec<f64>,
}

async fn evaluate(
    State(app): State<AppState>,
    JsonBody(req): JsonBody<EvaluateRequest>,
) -> Result<Json<EvaluateResponse>, ApiError> {
    let reference = match (req.job_id, req.model) {
        (Some(job_id), None) => ModelRef::Job { job_id },
        (None, Some(model)) => ModelRef::Model { model },
        _ => {
            return Err(ApiError::field(
                "/job_id",
                "give exactly one of job_id and model",
            ));
        }
    };
    if req.r.is_empty() {
        return Err(ApiError::field("/r", "needs at least one sample"));
    }
    if req.r.len() > super::datasets::MAX_SAMPLES {
        return Err(ApiError::field(
            "/r",
            format!("at most {} samples", super::datasets::MAX_SAMPLES),
        ));
    }
    if let Some(i) = req.r.iter().position(|v| !v.is_finite()) {
        return Err(ApiError::Validation(vec![FieldError {
            field: format!("/r/{i}"),
            reason: "must be finite".into(),
        }]));
    }
    let r = req.r;
    let f = blocking(move || -> Result<Vec<f64>, ApiError> {
        let (net, _) = resolve(app.store.as_ref(), &reference, "")?;
        let f = net.evaluate(&r);
        match f.iter().position(|v| !v.is_finite()) {
            Some(i) => Err(ApiError::field(
                format!("/r/{i}"),
                "the model's output overflows here; the reference is far outside what it was trained on",
            )),
            None => Ok(f),
        }
    })
    .await?;
    Ok(Json(EvaluateResponse { f }))
}
