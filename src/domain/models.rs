//! Models named in requests (an earlier job's result, or a document given inline) and the
//! evaluation of a model on a reference.

use serde::{Deserialize, Serialize};

use super::DomainError;
use super::datasets::MAX_SAMPLES;
use crate::nn::{ModelDocument, Network};
use crate::store::Store;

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
        /// The document (docs/model-format.md).
        model: Box<ModelDocument>,
    },
}

impl ModelRef {
    /// The checked network and its document; field errors point into the reference
    /// (`/job_id`, `/model/...`).
    pub fn resolve(&self, store: &dyn Store) -> Result<(Network, ModelDocument), DomainError> {
        match self {
            ModelRef::Job { job_id } => {
                let doc = succeeded_model(store, job_id).map_err(|e| e.under("/job_id"))?;
                Ok((network_from(&doc).map_err(|e| e.under("/model"))?, doc))
            }
            ModelRef::Model { model } => Ok((
                network_from(model).map_err(|e| e.under("/model"))?,
                (**model).clone(),
            )),
        }
    }
}

/// The model document of a succeeded job, read from its stored result; field errors point
/// at the job id itself (pointer `""`).
pub fn succeeded_model(store: &dyn Store, job_id: &str) -> Result<ModelDocument, DomainError> {
    use crate::jobs::JobModelError as E;
    crate::jobs::succeeded_model(store, job_id).map_err(|e| match e {
        E::NoJob(_) | E::NotSucceeded { .. } => DomainError::field("", e.to_string()),
        E::Store(s) => s.into(),
        other => DomainError::internal(other),
    })
}

/// Checks a model document; field errors point into the document.
pub fn network_from(doc: &ModelDocument) -> Result<Network, DomainError> {
    Ok(Network::from_document(doc)?)
}

/// `POST /v1/models/evaluate`: one model (`job_id` or `model`) and a reference.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvaluateRequest {
    /// A succeeded job whose model to use.
    #[serde(default)]
    pub job_id: Option<String>,
    /// A model document.
    #[serde(default)]
    pub model: Option<Box<ModelDocument>>,
    /// The reference r, m.
    pub r: Vec<f64>,
}

/// The feedforward F(r), N, a model gives on a reference (padded with r(1) before the
/// start), refused where it is not finite. `f[k]` is the force to apply at sample k: a
/// model with input delay d reads r up to k + d, so it returns `r.len() - d` values.
pub fn evaluate(store: &dyn Store, req: EvaluateRequest) -> Result<Vec<f64>, DomainError> {
    let reference = match (req.job_id, req.model) {
        (Some(job_id), None) => ModelRef::Job { job_id },
        (None, Some(model)) => ModelRef::Model { model },
        _ => {
            return Err(DomainError::field(
                "/job_id",
                "give exactly one of job_id and model",
            ));
        }
    };
    if req.r.is_empty() {
        return Err(DomainError::field("/r", "needs at least one sample"));
    }
    if req.r.len() > MAX_SAMPLES {
        return Err(DomainError::field(
            "/r",
            format!("at most {MAX_SAMPLES} samples"),
        ));
    }
    if let Some(i) = req.r.iter().position(|v| !v.is_finite()) {
        return Err(DomainError::field(format!("/r/{i}"), "must be finite"));
    }
    let (net, _) = reference.resolve(store)?;
    if req.r.len() <= net.delay {
        return Err(DomainError::field(
            "/r",
            format!(
                "the model reads the reference {} samples ahead: give more than {} samples",
                net.delay, net.delay
            ),
        ));
    }
    let f = net.feedforward(&req.r);
    match f.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(DomainError::field(
            format!("/r/{}", i + net.delay),
            "the model's output overflows here; the reference is far outside what it was trained on",
        )),
        None => Ok(f),
    }
}
