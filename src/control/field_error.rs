//! Field errors of a simulation's settings: a JSON pointer into the request and the reason,
//! shared by the simulation spec and the controller it builds.

use super::tf::TfError;

/// Why a simulation spec cannot run; `field` is a JSON pointer into the spec.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field}: {reason}")]
pub struct SimulationError {
    /// JSON pointer of the offending field, e.g. `/controller/den`.
    pub field: String,
    /// What is wrong.
    pub reason: String,
}

/// A field error at JSON pointer `field`.
pub(crate) fn err(field: impl Into<String>, reason: impl ToString) -> SimulationError {
    SimulationError {
        field: field.into(),
        reason: reason.to_string(),
    }
}

/// A transfer function's error as a field error under `prefix`.
pub(crate) fn tf_err(prefix: &str, e: TfError) -> SimulationError {
    let field = match &e {
        TfError::Empty { field } | TfError::NonFinite { field, .. } => format!("{prefix}/{field}"),
        TfError::LeadingZero => format!("{prefix}/den"),
        TfError::Improper { .. } => format!("{prefix}/num"),
    };
    err(field, e)
}
