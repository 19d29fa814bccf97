//! The error of an unusable model description, shared by the network and its physical part.

/// Why a network description is unusable. `path` is a JSON pointer into the model
/// document so a user can find the offending entry.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{path}: {reason}")]
pub struct ModelError {
    /// JSON pointer of the offending entry, e.g. `/layers/1/weights/3`.
    pub path: String,
    /// What is wrong.
    pub reason: String,
}

impl ModelError {
    pub(crate) fn new(path: impl Into<String>, reason: impl Into<String>) -> Self {
        Self {
            path: path.into(),
            reason: reason.into(),
        }
    }
}
