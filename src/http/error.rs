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
    /// The database cannot be reached now (503); retry later.
    #[error("store unavailable")]
    Unavailable(String),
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
            DomainError::Store(crate::store::StoreError::Unavailable(why)) => {
                ApiError::Unavailable(why)
            }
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

/// A problem type: its status, its slug (the last segment of its `type` URI
/// `/problems/{slug}`), its title, and the explanation `GET /problems/{slug}` serves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kind {
    /// The HTTP status of every answer of this type.
    pub status: StatusCode,
    /// The last segment of the type URI.
    pub slug: &'static str,
    /// The problem's `title`.
    pub title: &'static str,
    /// What the problem means.
    pub about: &'static str,
    /// What the client can do about it.
    pub remedy: &'static str,
}

impl Kind {
    const MALFORMED: Kind = Kind {
        status: StatusCode::BAD_REQUEST,
        slug: "malformed",
        title: "Malformed request",
        about: "The body is not valid JSON (or CSV) syntax, or could not be read to its end.",
        remedy: "Send well-formed JSON (a CSV upload: a header row, then one row per sample); `errors` points at where reading stopped.",
    };
    const VALIDATION: Kind = Kind {
        status: StatusCode::UNPROCESSABLE_ENTITY,
        slug: "validation",
        title: "Invalid request",
        about: "The request is well formed, but fields have wrong types, values or combinations, or name things that do not exist (a dataset, a job, a cursor).",
        remedy: "Fix each field that `errors` lists: `field` is a JSON pointer into the body (or `/name` of a query parameter), `reason` says what is wrong. Nothing was stored.",
    };
    const NOT_FOUND: Kind = Kind {
        status: StatusCode::NOT_FOUND,
        slug: "not-found",
        title: "Not found",
        about: "No resource has this id, or no route has this path.",
        remedy: "Check the id (ids are opaque: `ds_...`, `job_...`, `study_...`, as a creating request answered them) and the path against the OpenAPI document at `/openapi.yaml`.",
    };
    const CONFLICT: Kind = Kind {
        status: StatusCode::CONFLICT,
        slug: "conflict",
        title: "Conflict",
        about: "The resource is in a state that does not allow this request (a job's result before it succeeded, a dataset an unfinished job uses, cancelling a job that ended), or a request with the same `Idempotency-Key` is still running or was cut off by a restart.",
        remedy: "Read `detail`: wait for the job to end (poll it or follow its events), cancel it first, or, for an Idempotency-Key, retry later (still running) or check the listing and use a new key (cut off).",
    };
    const TOO_LARGE: Kind = Kind {
        status: StatusCode::PAYLOAD_TOO_LARGE,
        slug: "too-large",
        title: "Request body too large",
        about: "The request body exceeds the server's `--max-body-bytes`.",
        remedy: "Send less (split a long log into several datasets), or ask the operator for a larger limit.",
    };
    const MEDIA_TYPE: Kind = Kind {
        status: StatusCode::UNSUPPORTED_MEDIA_TYPE,
        slug: "media-type",
        title: "Unsupported media type",
        about: "The request's Content-Type is missing or not one this operation reads.",
        remedy: "Send `Content-Type: application/json` (a dataset upload may also be `text/csv`).",
    };
    const QUEUE_FULL: Kind = Kind {
        status: StatusCode::TOO_MANY_REQUESTS,
        slug: "queue-full",
        title: "Too many queued jobs",
        about: "The jobs already waiting and the ones this request adds would exceed the server's `--max-queue`. Nothing was stored.",
        remedy: "Retry after the `Retry-After` seconds, when jobs have started; a study that could never fit is refused with 422 instead.",
    };
    const UNAUTHORIZED: Kind = Kind {
        status: StatusCode::UNAUTHORIZED,
        slug: "unauthorized",
        title: "Unauthorized",
        about: "The server was started with an API token, and the request has none or a wrong one.",
        remedy: "Send `Authorization: Bearer <token>` with the server's token.",
    };
    const TIMEOUT: Kind = Kind {
        status: StatusCode::REQUEST_TIMEOUT,
        slug: "timeout",
        title: "Request timeout",
        about: "The request took longer than the server's `--request-timeout`; nothing it would have created or changed was stored.",
        remedy: "Retry (safe, with the same Idempotency-Key or without), with a smaller request if it was a long inline simulation or a large study.",
    };
    const METHOD: Kind = Kind {
        status: StatusCode::METHOD_NOT_ALLOWED,
        slug: "method-not-allowed",
        title: "Method not allowed",
        about: "The path exists, but not with this method.",
        remedy: "Use one of the methods the `Allow` header lists.",
    };
    const INTERNAL: Kind = Kind {
        status: StatusCode::INTERNAL_SERVER_ERROR,
        slug: "internal",
        title: "Internal server error",
        about: "A bug or an infrastructure failure (the store, the disk). The cause is in the server's log, not in the answer.",
        remedy: "Retry later; if it persists, report it with the answer's `x-request-id`, which the server's log names.",
    };

    pub const UNAVAILABLE: Kind = Kind {
        status: StatusCode::SERVICE_UNAVAILABLE,
        slug: "unavailable",
        title: "Service unavailable",
        about: "The database cannot be reached now: a PostgreSQL store that is down, restarting or out of connections. Nothing was stored.",
        remedy: "Retry later (with the same `Idempotency-Key`); the service reconnects by itself when the database is back.",
    };

    /// Every problem type the service answers with.
    pub const ALL: [Kind; 12] = [
        Kind::MALFORMED,
        Kind::UNAUTHORIZED,
        Kind::NOT_FOUND,
        Kind::METHOD,
        Kind::TIMEOUT,
        Kind::CONFLICT,
        Kind::TOO_LARGE,
        Kind::MEDIA_TYPE,
        Kind::VALIDATION,
        Kind::QUEUE_FULL,
        Kind::INTERNAL,
        Kind::UNAVAILABLE,
    ];

    /// The problem type with this slug.
    pub fn by_slug(slug: &str) -> Option<Kind> {
        Kind::ALL.into_iter().find(|k| k.slug == slug)
    }

    /// Its `type` URI: `/problems/{slug}`, a path of this service, which serves the
    /// explanation there. Relative (resolved against the request's URI, RFC 9457 3.1.1), so
    /// it stays the same identifier whatever host name or proxy the client reached the
    /// service through, and in a replayed Idempotency-Key answer.
    pub fn uri(&self) -> String {
        format!("{PROBLEMS_PATH}/{}", self.slug)
    }
}

/// Where the problem types are documented: `GET /problems/{slug}`.
pub const PROBLEMS_PATH: &str = "/problems";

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
            ApiError::Unavailable(why) => {
                tracing::warn!(cause = %why, "store unavailable");
                (
                    Kind::UNAVAILABLE,
                    "the database cannot be reached; retry later".into(),
                )
            }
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
        let (kind, detail, errors) = self.problem();
        let body = Problem {
            kind: kind.uri(),
            title: kind.title,
            status: kind.status.as_u16(),
            detail,
            errors,
        };
        let mut resp = (kind.status, axum::Json(body)).into_response();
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
    fn every_error_has_one_of_the_documented_problem_types() {
        let slugs: std::collections::BTreeSet<_> = Kind::ALL.iter().map(|k| k.slug).collect();
        assert_eq!(slugs.len(), Kind::ALL.len(), "slugs must be unique");
        for e in [
            ApiError::Malformed(FieldError::new("", "x")),
            ApiError::Validation(vec![FieldError::new("/a", "x")]),
            ApiError::NotFound("x".into()),
            ApiError::Conflict("x".into()),
            ApiError::TooLarge(1),
            ApiError::MediaType("x".into()),
            ApiError::queue_full(1, 1, 1),
            ApiError::Timeout(1),
            ApiError::MethodNotAllowed("x".into()),
            ApiError::Unauthorized,
            ApiError::internal("x"),
        ] {
            let (kind, _, _) = e.problem();
            assert_eq!(Kind::by_slug(kind.slug), Some(kind), "{e:?}");
            assert_eq!(kind.uri(), format!("/problems/{}", kind.slug));
        }
        for k in Kind::ALL {
            for text in [k.about, k.remedy] {
                assert_eq!(
                    text.matches('`').count() % 2,
                    0,
                    "unbalanced code span: {text}"
                );
            }
        }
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
