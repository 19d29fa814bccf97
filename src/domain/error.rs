//! What a domain operation can answer besides success: field errors that point into the
//! request (all of them at once), a missing or busy resource, a full queue, or an internal
//! failure whose cause is kept for the server log.

use serde::Serialize;

use crate::store::StoreError;

/// Any error, boxed: the cause of an internal failure.
pub type BoxError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// What was being done when a cause failed: logged as "<context>: <cause>".
#[derive(Debug, thiserror::Error)]
#[error("{context}")]
pub struct Context {
    context: &'static str,
    #[source]
    cause: BoxError,
}

impl Context {
    /// `cause` happened while doing `context` (e.g. "reading the response body").
    pub fn new(context: &'static str, cause: impl Into<BoxError>) -> Self {
        Self {
            context,
            cause: cause.into(),
        }
    }
}

/// One invalid field: a JSON pointer into the request and the reason.
#[derive(Debug, Clone, PartialEq, Serialize, thiserror::Error)]
#[error("{field}: {reason}")]
pub struct FieldError {
    /// JSON pointer, e.g. `/u/17`; empty for the whole body.
    pub field: String,
    /// What is wrong, in words a user can act on.
    pub reason: String,
}

impl FieldError {
    /// An error at the pointer `field`.
    pub fn new(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            reason: reason.into(),
        }
    }

    /// The same error seen from a document that holds the checked one at the pointer
    /// `prefix` (e.g. a simulation request's `/ts` becomes a job request's
    /// `/simulation/ts` under `"/simulation"`).
    pub fn under(mut self, prefix: &str) -> Self {
        self.field.insert_str(0, prefix);
        self
    }
}

impl From<crate::control::simulation::SimulationError> for FieldError {
    fn from(e: crate::control::simulation::SimulationError) -> Self {
        Self::new(e.field, e.reason)
    }
}

impl From<crate::nn::ModelError> for FieldError {
    fn from(e: crate::nn::ModelError) -> Self {
        Self::new(e.path, e.reason)
    }
}

/// Why a domain operation did not happen.
#[derive(Debug, thiserror::Error)]
pub enum DomainError {
    /// Fields with wrong values or combinations, every one found.
    #[error("{}", join(.0))]
    Invalid(Vec<FieldError>),
    /// No such resource (what, e.g. `job job_3f...`).
    #[error("{0} not found")]
    NotFound(String),
    /// The resource is in a state that does not allow this.
    #[error("{0}")]
    Conflict(String),
    /// `adding` more jobs do not fit next to the `queued` ones (at most `max_queue` wait).
    #[error("{queued} jobs are queued; {adding} more would exceed the limit of {max_queue}")]
    QueueFull {
        /// Jobs waiting now.
        queued: usize,
        /// Jobs the request would add.
        adding: usize,
        /// The limit (`--max-queue`).
        max_queue: usize,
    },
    /// The store failed.
    #[error("store")]
    Store(#[source] StoreError),
    /// A bug or an infrastructure failure; the cause is for the log, not the client.
    #[error("internal error")]
    Internal(#[source] BoxError),
}

fn join(errors: &[FieldError]) -> String {
    let parts: Vec<String> = errors.iter().map(FieldError::to_string).collect();
    parts.join("; ")
}

impl DomainError {
    /// A single-field validation error.
    pub fn field(field: impl Into<String>, reason: impl Into<String>) -> Self {
        DomainError::Invalid(vec![FieldError::new(field, reason)])
    }

    /// An internal failure with its cause (any error, or a message).
    pub fn internal(cause: impl Into<BoxError>) -> Self {
        DomainError::Internal(cause.into())
    }

    /// Field errors moved under the pointer `prefix` (see [`FieldError::under`]); other
    /// errors unchanged.
    pub fn under(self, prefix: &str) -> Self {
        match self {
            DomainError::Invalid(v) => {
                DomainError::Invalid(v.into_iter().map(|f| f.under(prefix)).collect())
            }
            other => other,
        }
    }
}

impl From<StoreError> for DomainError {
    fn from(e: StoreError) -> Self {
        match e {
            StoreError::QueueFull {
                queued,
                adding,
                max,
            } => DomainError::QueueFull {
                queued,
                adding,
                max_queue: max,
            },
            e => DomainError::Store(e),
        }
    }
}

impl From<FieldError> for DomainError {
    fn from(e: FieldError) -> Self {
        DomainError::Invalid(vec![e])
    }
}

impl From<crate::control::simulation::SimulationError> for DomainError {
    fn from(e: crate::control::simulation::SimulationError) -> Self {
        FieldError::from(e).into()
    }
}

impl From<crate::nn::ModelError> for DomainError {
    fn from(e: crate::nn::ModelError) -> Self {
        FieldError::from(e).into()
    }
}

impl From<serde_json::Error> for DomainError {
    fn from(e: serde_json::Error) -> Self {
        DomainError::internal(e)
    }
}

/// Field errors gathered over a whole request, so that a client sees every one at once.
#[derive(Debug, Default)]
pub struct FieldErrors(Vec<FieldError>);

impl FieldErrors {
    /// Records one.
    pub fn push(&mut self, field: impl Into<String>, reason: impl Into<String>) {
        self.0.push(FieldError::new(field, reason));
    }

    /// The value of a check that may fail on fields: its field errors are recorded (and
    /// `None` returned), any other error is returned at once.
    pub fn gather<T>(&mut self, r: Result<T, DomainError>) -> Result<Option<T>, DomainError> {
        match r {
            Ok(v) => Ok(Some(v)),
            Err(DomainError::Invalid(mut v)) => {
                self.0.append(&mut v);
                Ok(None)
            }
            Err(e) => Err(e),
        }
    }

    /// `Ok` when nothing was recorded, else all of it as one [`DomainError::Invalid`].
    pub fn finish(self) -> Result<(), DomainError> {
        if self.0.is_empty() {
            Ok(())
        } else {
            Err(DomainError::Invalid(self.0))
        }
    }
}
