//! `Idempotency-Key` on the POSTs that create something (IETF draft): the same key and body
//! replay the first response (`Idempotent-Replayed: true`); the same key with another body
//! is `422`; a retry while the first request still runs is `409`. Keys expire after 24 h.
//! Server errors, 408 and 429 are not stored, so a retry after them runs again.

use axum::body::{Body, to_bytes};
use axum::extract::{Request, State};
use axum::http::{HeaderValue, Method, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use sha2::{Digest, Sha256};

use super::error::{ApiError, chain};
use super::{AppState, blocking};
use crate::domain::Context;
use crate::store::{IdempotencyState, StoredResponse};

/// The request header.
pub const HEADER: &str = "idempotency-key";

fn hash(content_type: &str, body: &[u8]) -> String {
    let mut h = Sha256::new();
    h.update(content_type.as_bytes());
    h.update([0u8]);
    h.update(body);
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

/// The middleware; a no-op for requests without the header and for non-POST methods.
pub async fn idempotency(State(app): State<AppState>, req: Request, next: Next) -> Response {
    if req.method() != Method::POST {
        return next.run(req).await;
    }
    let Some(key) = req.headers().get(HEADER).cloned() else {
        return next.run(req).await;
    };
    let key = match key.to_str() {
        Ok(k) if !k.is_empty() && k.len() <= 255 => k.to_string(),
        _ => {
            return ApiError::field(
                "/headers/Idempotency-Key",
                "must be 1 to 255 visible ASCII characters",
            )
            .into_response();
        }
    };
    let scope = format!(
        "POST {}",
        req.uri().path_and_query().map_or("", |p| p.as_str())
    );
    let content_type = req
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_string();
    let limit = app.config.max_body_bytes;
    let (parts, body) = req.into_parts();
    let bytes = match to_bytes(body, limit).await {
        Ok(b) => b,
        Err(_) => return ApiError::TooLarge(limit).into_response(),
    };
    let digest = hash(&content_type, &bytes);
    // From the reservation of the key to its answer, the work runs as a task of its own: a
    // client that goes away (or a request cut off at shutdown) cannot leave the key
    // reserved with nothing to finish it. The handler then finds its write gate closed.
    let task = tokio::spawn(keyed(app, key, scope, digest, parts, bytes, next));
    match task.await {
        Ok(resp) => resp,
        Err(e) => ApiError::internal(Context::new("idempotent request failed", e)).into_response(),
    }
}

/// Reserves the key, runs the request, and keeps (or releases) its answer.
async fn keyed(
    app: AppState,
    key: String,
    scope: String,
    digest: String,
    parts: axum::http::request::Parts,
    bytes: axum::body::Bytes,
    next: Next,
) -> Response {
    let store = app.store.clone();
    let (k, s) = (key.clone(), scope.clone());
    let state = match blocking(move || store.idempotency_begin(&k, &s, &digest)).await {
        Ok(s) => s,
        Err(e) => return e.into_response(),
    };
    match state {
        IdempotencyState::Mismatch => ApiError::field(
            "/headers/Idempotency-Key",
            "this key was used with a different request body; use a new key",
        )
        .into_response(),
        IdempotencyState::InFlight => ApiError::Conflict(
            "a request with this Idempotency-Key is still being processed; retry later".into(),
        )
        .into_response(),
        IdempotencyState::Interrupted => ApiError::Conflict(
            "the first request with this Idempotency-Key was cut off by a server restart before it was answered; it may or may not have taken effect: check the listing, then use a new key".into(),
        )
        .into_response(),
        IdempotencyState::Done(stored) => replay(stored),
        IdempotencyState::Fresh => run_and_keep(app, key, scope, parts, bytes, next).await,
    }
}

/// Runs a request whose key is reserved, then keeps its answer for retries, or releases
/// the key when the answer says "not now" (server errors, timeouts, a full queue).
async fn run_and_keep(
    app: AppState,
    key: String,
    scope: String,
    parts: axum::http::request::Parts,
    bytes: axum::body::Bytes,
    next: Next,
) -> Response {
    let resp = next
        .run(Request::from_parts(parts, Body::from(bytes)))
        .await;
    let (rparts, rbody) = resp.into_parts();
    let rbytes = match to_bytes(rbody, usize::MAX).await {
        Ok(b) => b,
        Err(e) => return ApiError::internal(Context::new("response body", e)).into_response(),
    };
    let stored = StoredResponse {
        status: rparts.status.as_u16(),
        content_type: header_str(&rparts.headers, header::CONTENT_TYPE),
        location: header_str(&rparts.headers, header::LOCATION),
        body: rbytes.to_vec(),
    };
    let store = app.store.clone();
    let server_error = rparts.status.is_server_error()
        || rparts.status == axum::http::StatusCode::REQUEST_TIMEOUT
        || rparts.status == axum::http::StatusCode::TOO_MANY_REQUESTS;
    let outcome = blocking(move || {
        if server_error {
            store.idempotency_abort(&key, &scope)
        } else {
            store.idempotency_finish(&key, &scope, &stored)
        }
    })
    .await;
    if let Err(e) = outcome {
        tracing::error!(error = %chain(&e), "could not record an idempotent response");
    }
    Response::from_parts(rparts, Body::from(rbytes))
}

fn header_str(h: &axum::http::HeaderMap, name: header::HeaderName) -> Option<String> {
    h.get(name)
        .and_then(|v| v.to_str().ok())
        .map(str::to_string)
}

fn replay(stored: StoredResponse) -> Response {
    let mut resp = Response::new(Body::from(stored.body));
    *resp.status_mut() =
        axum::http::StatusCode::from_u16(stored.status).unwrap_or(axum::http::StatusCode::OK);
    let h = resp.headers_mut();
    if let Some(ct) = stored
        .content_type
        .and_then(|v| HeaderValue::from_str(&v).ok())
    {
        h.insert(header::CONTENT_TYPE, ct);
    }
    if let Some(loc) = stored.location.and_then(|v| HeaderValue::from_str(&v).ok()) {
        h.insert(header::LOCATION, loc);
    }
    h.insert("idempotent-replayed", HeaderValue::from_static("true"));
    resp
}
