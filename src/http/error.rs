//! Errors as RFC 9457 `application/problem+json`, with a field-level list for validation
//! errors. Internal errors are logged with their cause and answered without it.

use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;

/// One invalid field: a JSON pointer into the request and the reason.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FieldError {
    /// JSON pointer, e.g. `/u/17`; empty for the whole body.
    pub field: String,
    /// What is wrong, in words a user can act on.
    pub reason: String,
}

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
    #[error("internal: {0}")]
    Internal(String),
}

impl ApiError {
    /// A single-field validation error.
    pub fn field(field: impl Into<String>, reason: impl Into<String>) -> Self {
        ApiError::Validation(vec![FieldError {
            field: field.into(),
            reason: reason.into(),
        }])
    }
}

impl ApiError {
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

impl From<crate::store::StoreError> for ApiError {
    fn from(e: crate::store::StoreError) -> Self {
        match e {
            crate::store::StoreError::QueueFull {
                queued,
                adding,
                max,
            } => ApiError::queue_full(queued, adding, max),
            e => ApiError::Internal(e.to_string()),
        }
    }
}

#[derive(Serialize)]
struct Problem<'a> {
    #[serde(rename = "type")]
    kind: &'a str,
    title: &'a str,
    status: u16,
    detail: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    errors: Option<&'a [FieldError]>,
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let (status, kind, title) = match &self {
            ApiError::Malformed(_) => (StatusCode::BAD_REQUEST, "malformed", "Malformed request"),
            ApiError::Validation(_) => (
                StatusCode::UNPROCESSABLE_ENTITY,
                "validation",
                "Invalid request",
            ),
            ApiError::NotFound(_) => (StatusCode::NOT_FOUND, "not-found", "Not found"),
            ApiError::Conflict(_) => (StatusCode::CONFLICT, "conflict", "Conflict"),
            ApiError::TooLarge(_) => (
                StatusCode::PAYLOAD_TOO_LARGE,
                "too-large",
                "Request body too large",
            ),
            ApiError::MediaType(_) => (
                StatusCode::UNSUPPORTED_MEDIA_TYPE,
                "media-type",
                "Unsupported media type",
            ),
            ApiError::QueueFull { .. } => (
                StatusCode::TOO_MANY_REQUESTS,
                "queue-full",
                "Too many queued jobs",
            ),
            ApiError::Unauthorized => (StatusCode::UNAUTHORIZED, "unauthorized", "Unauthorized"),
            ApiError::Timeout(_) => (StatusCode::REQUEST_TIMEOUT, "timeout", "Request timeout"),
            ApiError::MethodNotAllowed(_) => (
                StatusCode::METHOD_NOT_ALLOWED,
                "method-not-allowed",
                "Method not allowed",
            ),
            ApiError::Internal(_) => (
                StatusCode::INTERNAL_SERVER_ERROR,
                "internal",
                "Internal server error",
            ),
        };
        let one;
        let (detail, errors): (String, Option<&[FieldError]>) = match &self {
            ApiError::Malformed(f) => {
                one = [f.clone()];
                (
                    format!("{}: {}", pointer_or_body(&f.field), f.reason),
                    Some(&one),
                )
            }
            ApiError::Validation(list) => (
                list.iter()
                    .map(|f| format!("{}: {}", pointer_or_body(&f.field), f.reason))
                    .collect::<Vec<_>>()
                    .join("; "),
                Some(list.as_slice()),
            ),
            ApiError::NotFound(what) => (format!("{what} not found"), None),
            ApiError::Conflict(d) => (d.clone(), None),
            ApiError::TooLarge(limit) => (
                format!("the request body exceeds the limit of {limit} bytes (--max-body-bytes)"),
                None,
            ),
            ApiError::MediaType(d) => (d.clone(), None),
            ApiError::QueueFull {
                retry_after,
                queued,
                adding,
                max_queue,
            } => (
                format!(
                    "{queued} jobs are queued and this request adds {adding}; at most {max_queue} may wait; retry in {retry_after} s"
                ),
                None,
            ),
            ApiError::Unauthorized => (
                "a valid `Authorization: Bearer <token>` header is required".into(),
                None,
            ),
            ApiError::Timeout(s) => (
                format!("the request took longer than {s} s (--request-timeout)"),
                None,
            ),
            ApiError::MethodNotAllowed(d) => (d.clone(), None),
            ApiError::Internal(cause) => {
                tracing::error!(%cause, "internal error");
                ("the server failed; the cause is in its log".into(), None)
            }
        };
        let body = Problem {
            kind: &format!("https://ivnn.dev/problems/{kind}"),
            title,
            status: status.as_u16(),
            detail,
            errors,
        };
        let mut resp = (status, axum::Json(body)).into_response();
        resp.headers_mut().insert(
            header::CONTENT_TYPE,
            HeaderValue::from_static("application/problem+json"),
        );
        if let ApiError::QueueFull { retry_after, .. } = self {
            resp.headers_mut()
                .insert(header::RETRY_AFTER, HeaderValue::from(retry_after));
        }
        if matches!(self, ApiError::Unauthorized) {
            resp.headers_mut()
                .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
        }
        resp
    }
}

fn pointer_or_body(p: &str) -> &str {
    if p.is_empty() { "body" } else { p }
}
