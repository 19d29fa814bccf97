//! Errors as RFC 9457 `application/problem+json`, with a field-level list for validation
//! errors. Internal errors are logged with their whole chain of causes and answered
//! without it.

use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;

pub use crate::domain::FieldError;
use crate::domain::{BoxError, DomainError};

/// Everything a handler can answer besides success.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    /// The body is not valid JSON/CSV syntax (400).
    #[error("malformed request")]
    Malformed(FieldError),
    /// Fields with wrong types, values or combinations (422).
    #[error("validation failed")]
    Validation(Vec<FieldError>),
    /// No such resource (404).
    #[error("{0} not found")]
    NotFound(String),
    /// The resource is in a state that does not allow this (409).
    #[error("{0}")]
    Conflict(String),
    /// Body over the limit (413).
    #[error("request body over {0} bytes")]
    TooLarge(usize),
    /// Wrong content type (415).
    #[error("unsupported media type")]
    MediaType(String),
    /// The queue is full (429).
    #[error("queue full")]
    QueueFull {
        /// Seconds to wait.
        retry_after: u64,
        /// Jobs waiting now.
        queued: usize,
        /// Jobs the request would add.
        adding: usize,
        /// The limit.
        max_queue: usize,
    },
    /// The request took longer than `--request-timeout` (408).
    #[error("request timed out")]
    Timeout(u64),
    /// The route exists but not with this method (405).
    #[error("method not allowed")]
    MethodNotAllowed(String),
    /// Missing or wrong bearer token (401).
    #[error("unauthorized")]
    Unauthorized,
    /// A bug or an infrastructure failure (500); the cause is logged, not sent.
    #[error("internal error")]
    Internal(#[source] BoxError),
}

impl ApiError {
    /// A single-field validation error.
    pub fn field(field: impl Into<String>, reason: impl Into<String>) -> Self {
        ApiError::Validation(vec![FieldError::new(field, reason)])
    }

    /// An internal failure with its cause (any error, or a message).
    pub fn internal(cause: impl Into<BoxError>) -> Self {
        ApiError::Internal(cause.into())
    }

    /// `adding` more jobs do not fit next to the `queued` ones: retry later (longer for a
    /// large batch, whose room takes longer to free).
    pub fn queue_full(queued: usize, adding: usize, max_queue: usize) -> Self {
        ApiError::QueueFull {
            retry_after: if adding > 1 { 30 } else { 5 },
            queued,
            adding,
            max_queue,
        }
    }
}

impl From<DomainError> for ApiError {
    fn from(e: DomainError) -> Self {
        match e {
            DomainError::Invalid(fields) => ApiError::Validation(fields),
            DomainError::NotFound(what) => ApiError::NotFound(what),
            DomainError::Conflict(detail) => ApiError::Conflict(detail),
            DomainError::QueueFull {
                queued,
                adding,
                max_queue,
            } => ApiError::queue_full(queued, adding, max_queue),
            DomainError::Store(e) => ApiError::internal(e),
            DomainError::Internal(cause) => ApiError::Internal(cause),
        }
    }
}

impl From<crate::store::StoreError> for ApiError {
    fn from(e: crate::store::StoreError) -> Self {
        DomainError::from(e).into()
    }
}

/// A problem type: its status, the last segment of its `type` URI, and its title.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Kind(StatusCode, &'static str, &'static str);

impl Kind {
    const MALFORMED: Kind = Kind(StatusCode::BAD_REQUEST, "malformed", "Malformed request");
    const VALIDATION: Kind = Kind(
        StatusCode::UNPROCESSABLE_ENTITY,
        "validation",
        "Invalid request",
    );
    const NOT_FOUND: Kind = Kind(StatusCode::NOT_FOUND, "not-found", "Not found");
    const CONFLICT: Kind = Kind(StatusCode::CONFLICT, "conflict", "Conflict");
    const TOO_LARGE: Kind = Kind(
        StatusCode::PAYLOAD_TOO_LARGE,
        "too-large",
        "Request body too large",
    );
    const MEDIA_TYPE: Kind = Kind(
        StatusCode::UNSUPPORTED_MEDIA_TYPE,
        "media-type",
        "Unsupported media type",
    );
    const QUEUE_FULL: Kind = Kind(
        StatusCode::TOO_MANY_REQUESTS,
        "queue-full",
        "Too many queued jobs",
    );
    const UNAUTHORIZED: Kind = Kind(StatusCode::UNAUTHORIZED, "unauthorized", "Unauthorized");
    const TIMEOUT: Kind = Kind(StatusCode::REQUEST_TIMEOUT, "timeout", "Request timeout");
    const METHOD: Kind = Kind(
        StatusCode::METHOD_NOT_ALLOWED,
        "method-not-allowed",
        "Method not allowed",
    );
    const INTERNAL: Kind = Kind(
        StatusCode::INTERNAL_SERVER_ERROR,
        "internal",
        "Internal server error",
    );
}

/// The problem document as sent.
#[derive(Serialize)]
struct Problem<'a> {
    #[serde(rename = "type")]
    kind: String,
    title: &'static str,
    status: u16,
    detail: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    errors: Option<&'a [FieldError]>,
}

impl ApiError {
    /// The problem type, detail and field list of this error.
    fn problem(&self) -> (Kind, String, Option<&[FieldError]>) {
        let (kind, detail) = match self {
            ApiError::Malformed(f) => return fields(Kind::MALFORMED, std::slice::from_ref(f)),
            ApiError::Validation(list) => return fields(Kind::VALIDATION, list),
            ApiError::NotFound(what) => (Kind::NOT_FOUND, format!("{what} not found")),
            ApiError::Conflict(d) => (Kind::CONFLICT, d.clone()),
            ApiError::TooLarge(limit) => (
                Kind::TOO_LARGE,
                format!("the request body exceeds the limit of {limit} bytes (--max-body-bytes)"),
            ),
            ApiError::MediaType(d) => (Kind::MEDIA_TYPE, d.clone()),
            ApiError::QueueFull {
                retry_after,
                queued,
                adding,
                max_queue,
            } => (
                Kind::QUEUE_FULL,
                format!(
                    "{queued} jobs are queued and this request adds {adding}; at most {max_queue} may wait; retry in {retry_after} s"
                ),
            ),
            ApiError::Unauthorized => (
                Kind::UNAUTHORIZED,
                "a valid `Authorization: Bearer <token>` header is required".into(),
            ),
            ApiError::Timeout(s) => (
                Kind::TIMEOUT,
                format!("the request took longer than {s} s (--request-timeout)"),
            ),
            ApiError::MethodNotAllowed(d) => (Kind::METHOD, d.clone()),
            ApiError::Internal(_) => (
                Kind::INTERNAL,
                "the server failed; the cause is in its log".into(),
            ),
        };
        (kind, detail, None)
    }
}

/// A problem that lists field errors; its detail joins them.
fn fields(kind: Kind, list: &[FieldError]) -> (Kind, String, Option<&[FieldError]>) {
    let detail = list
        .iter()
        .map(|f| format!("{}: {}", pointer_or_body(&f.field), f.reason))
        .collect::<Vec<_>>()
        .join("; ");
    (kind, detail, Some(list))
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        if let ApiError::Internal(cause) = &self {
            tracing::error!(cause = %chain(cause.as_ref()), "internal error");
        }
        let (Kind(status, kind, title), detail, errors) = self.problem();
        let body = Problem {
            kind: format!("https://ivnn.dev/problems/{kind}"),
            title,
            status: status.as_u16(),
            detail,
            errors,
        };
        let mut resp = (status, axum::Json(body)).into_response();
        let headers = resp.headers_mut();
        headers.insert(
            header::CONTENT_TYPE,
            HeaderValue::from_static("application/problem+json"),
        );
        match &self {
            ApiError::QueueFull { retry_after, .. } => {
                headers.insert(header::RETRY_AFTER, HeaderValue::from(*retry_after));
            }
            ApiError::Unauthorized => {
                headers.insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
            }
            _ => {}
        }
        resp
    }
}

/// An error and its causes, outermost first, joined by ": " (for the server log).
pub fn chain(e: &(dyn std::error::Error + 'static)) -> String {
    let mut out = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        out.push_str(": ");
        out.push_str(&c.to_string());
        cause = c.source();
    }
    out
}

fn pointer_or_body(p: &str) -> &str {
    if p.is_empty() { "body" } else { p }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, thiserror::Error)]
    #[error("opening the store")]
    struct Outer(#[source] std::io::Error);

    #[test]
    fn internal_errors_keep_their_cause_for_the_log_but_not_the_body() {
        let e = ApiError::internal(Outer(std::io::Error::other("disk full")));
        let ApiError::Internal(cause) = &e else {
            panic!("{e:?}");
        };
        assert_eq!(chain(cause.as_ref()), "opening the store: disk full");
        let (kind, detail, _) = e.problem();
        assert_eq!(kind, Kind::INTERNAL);
        assert!(!detail.contains("disk"), "{detail}");
    }

    #[test]
    fn field_errors_are_listed_and_joined_in_the_detail() {
        let e = ApiError::Validation(vec![
            FieldError::new("", "the body must be a JSON object"),
            FieldError::new("/ts", "must be positive").under("/simulation"),
        ]);
        let (kind, detail, errors) = e.problem();
        assert_eq!(kind, Kind::VALIDATION);
        assert_eq!(
            detail,
            "body: the body must be a JSON object; /simulation/ts: must be positive"
        );
        assert_eq!(errors.map(<[FieldError]>::len), Some(2));
    }
}
