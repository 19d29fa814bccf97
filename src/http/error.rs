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

/// The problem document's fields for one error.
struct Problem<'a> {
    status: StatusCode,
    kind: &'static str,
    title: &'static str,
    detail: String,
    errors: Option<&'a [FieldError]>,
}

/// The body as sent.
#[derive(Serialize)]
struct ProblemBody<'a> {
    #[serde(rename = "type")]
    kind: String,
    title: &'static str,
    status: u16,
    detail: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    errors: Option<&'a [FieldError]>,
}

impl ApiError {
    /// Status, problem type, title, detail and field list of this error.
    fn problem(&self) -> Problem<'_> {
        use StatusCode as S;
        let p = |status, kind, title, detail: String| Problem {
            status,
            kind,
            title,
            detail,
            errors: None,
        };
        match self {
            ApiError::Malformed(f) => fields(
                S::BAD_REQUEST,
                "malformed",
                "Malformed request",
                std::slice::from_ref(f),
            ),
            ApiError::Validation(list) => fields(
                S::UNPROCESSABLE_ENTITY,
                "validation",
                "Invalid request",
                list,
            ),
            ApiError::NotFound(what) => p(
                S::NOT_FOUND,
                "not-found",
                "Not found",
                format!("{what} not found"),
            ),
            ApiError::Conflict(d) => p(S::CONFLICT, "conflict", "Conflict", d.clone()),
            ApiError::TooLarge(limit) => p(
                S::PAYLOAD_TOO_LARGE,
                "too-large",
                "Request body too large",
                format!("the request body exceeds the limit of {limit} bytes (--max-body-bytes)"),
            ),
            ApiError::MediaType(d) => p(
                S::UNSUPPORTED_MEDIA_TYPE,
                "media-type",
                "Unsupported media type",
                d.clone(),
            ),
            ApiError::QueueFull {
                retry_after,
                queued,
                adding,
                max_queue,
            } => p(
                S::TOO_MANY_REQUESTS,
                "queue-full",
                "Too many queued jobs",
                format!(
                    "{queued} jobs are queued and this request adds {adding}; at most {max_queue} may wait; retry in {retry_after} s"
                ),
            ),
            ApiError::Unauthorized => p(
                S::UNAUTHORIZED,
                "unauthorized",
                "Unauthorized",
                "a valid `Authorization: Bearer <token>` header is required".into(),
            ),
            ApiError::Timeout(s) => p(
                S::REQUEST_TIMEOUT,
                "timeout",
                "Request timeout",
                format!("the request took longer than {s} s (--request-timeout)"),
            ),
            ApiError::MethodNotAllowed(d) => p(
                S::METHOD_NOT_ALLOWED,
                "method-not-allowed",
                "Method not allowed",
                d.clone(),
            ),
            ApiError::Internal(_) => p(
                S::INTERNAL_SERVER_ERROR,
                "internal",
                "Internal server error",
                "the server failed; the cause is in its log".into(),
            ),
        }
    }
}

/// A problem that lists field errors; its detail joins them.
fn fields<'a>(
    status: StatusCode,
    kind: &'static str,
    title: &'static str,
    list: &'a [FieldError],
) -> Problem<'a> {
    let detail = list
        .iter()
        .map(|f| format!("{}: {}", pointer_or_body(&f.field), f.reason))
        .collect::<Vec<_>>()
        .join("; ");
    Problem {
        status,
        kind,
        title,
        detail,
        errors: Some(list),
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        if let ApiError::Internal(cause) = &self {
            tracing::error!(cause = %chain(cause.as_ref()), "internal error");
        }
        let p = self.problem();
        let body = ProblemBody {
            kind: format!("https://ivnn.dev/problems/{}", p.kind),
            title: p.title,
            status: p.status.as_u16(),
            detail: p.detail,
            errors: p.errors,
        };
        let mut resp = (p.status, axum::Json(body)).into_response();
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

/// An error and its causes, outermost first, joined by ": ".
fn chain(e: &(dyn std::error::Error + 'static)) -> String {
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
        let p = e.problem();
        assert_eq!(p.status, StatusCode::INTERNAL_SERVER_ERROR);
        assert!(!p.detail.contains("disk"), "{}", p.detail);
    }

    #[test]
    fn field_errors_are_listed_and_joined_in_the_detail() {
        let e = ApiError::Validation(vec![
            FieldError::new("", "the body must be a JSON object"),
            FieldError::new("/ts", "must be positive").under("/simulation"),
        ]);
        let p = e.problem();
        assert_eq!(p.status, StatusCode::UNPROCESSABLE_ENTITY);
        assert_eq!(
            p.detail,
            "body: the body must be a JSON object; /simulation/ts: must be positive"
        );
        assert_eq!(p.errors.map(<[FieldError]>::len), Some(2));
    }
}
