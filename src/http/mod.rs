//! The HTTP API (its contract is `openapi/openapi.yaml`): one module per resource, each
//! converting a request, calling the domain layer ([`crate::domain`]) and answering;
//! problem+json errors; the route table; and the middleware stack (tracing, request ids,
//! body limit, timeouts, auth, request metrics).

pub mod artifacts;
pub mod datasets;
pub mod error;
pub mod extract;
pub mod idempotency;
pub mod jobs;
pub mod models;
pub mod page;
pub mod problems;
pub mod routes;
pub mod server;
pub mod simulations;
pub mod studies;

use std::sync::Arc;
use std::time::Duration;

use axum::extract::{DefaultBodyLimit, MatchedPath, Request, State};
use axum::http::{HeaderName, Method, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::{Json, Router};
use serde::{Deserialize, Serialize};
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::trace::TraceLayer;

use crate::config::Config;
use crate::domain::Context;
use crate::jobs::WorkerPool;
use crate::store::{Batch, NewBatch, Store};
use error::ApiError;
use extract::BodyLimit;
use routes::{Routes, get};

/// The hand-written OpenAPI document, served at `/openapi.yaml`.
pub const OPENAPI_YAML: &str = include_str!("../../openapi/openapi.yaml");

/// What every handler can reach.
#[derive(Clone)]
pub struct AppState {
    /// Persistence.
    pub store: Arc<dyn Store>,
    /// Training workers.
    pub pool: Arc<WorkerPool>,
    /// Settings.
    pub config: Arc<Config>,
    /// Turns true when the server starts shutting down (ends event streams).
    pub shutdown: tokio::sync::watch::Receiver<bool>,
}

/// Runs a blocking store or compute call off the async runtime's threads.
pub async fn blocking<T, E>(
    f: impl FnOnce() -> Result<T, E> + Send + 'static,
) -> Result<T, ApiError>
where
    T: Send + 'static,
    E: Send + 'static,
    ApiError: From<E>,
{
    match tokio::task::spawn_blocking(f).await {
        Ok(r) => r.map_err(ApiError::from),
        Err(e) => Err(ApiError::internal(Context::new("blocking task failed", e))),
    }
}

/// Decides, for a request under the request timeout, whether it answers 408 or writes:
/// a handler calls [`WriteGate::enter`] right before its store write, and once it has, the
/// timeout waits for the write and its response instead of answering 408. So a 408 always
/// means nothing was stored, and a retry (with the same Idempotency-Key or without) cannot
/// create a duplicate.
#[derive(Clone, Debug, Default)]
pub struct WriteGate {
    state: Arc<std::sync::atomic::AtomicU8>,
    /// The request timeout it belongs to, s (for the error of a closed gate).
    timeout_s: u64,
}

impl WriteGate {
    const OPEN: u8 = 0;
    const WRITING: u8 = 1;
    const EXPIRED: u8 = 2;

    /// Claims the right to write; false when the request already timed out (its 408 is
    /// sent, so the handler must write nothing).
    pub fn enter(&self) -> bool {
        self.swap_from_open(Self::WRITING) || self.state() == Self::WRITING
    }

    /// A gate for a request timed out after `timeout`.
    fn new(timeout: Duration) -> Self {
        Self {
            state: Arc::default(),
            timeout_s: timeout.as_secs(),
        }
    }

    /// Fails once the request has been answered without its write (timed out, or dropped):
    /// long computations call it to stop early instead of working for nobody.
    pub fn ensure_open(&self) -> Result<(), ApiError> {
        if self.state() == Self::EXPIRED {
            Err(self.closed())
        } else {
            Ok(())
        }
    }

    /// What a handler whose gate closed returns; nobody receives it (the client has its 408
    /// or is gone), but an Idempotency-Key layer reads it as "not an answer to keep".
    fn closed(&self) -> ApiError {
        ApiError::Timeout(self.timeout_s)
    }

    /// The timeout fired: true when no write has started, so 408 may be answered.
    fn expire(&self) -> bool {
        self.swap_from_open(Self::EXPIRED)
    }

    fn state(&self) -> u8 {
        self.state.load(std::sync::atomic::Ordering::SeqCst)
    }

    fn swap_from_open(&self, to: u8) -> bool {
        use std::sync::atomic::Ordering::SeqCst;
        self.state
            .compare_exchange(Self::OPEN, to, SeqCst, SeqCst)
            .is_ok()
    }

    /// [`WriteGate::enter`], failing as [`WriteGate::ensure_open`] does when the gate closed.
    pub fn enter_or_timeout(&self) -> Result<(), ApiError> {
        if self.enter() {
            Ok(())
        } else {
            Err(self.closed())
        }
    }

    /// Writes a planned batch once the gate lets it (blocking: call it off the runtime).
    pub fn write_batch(&self, store: &dyn Store, batch: NewBatch) -> Result<Batch, ApiError> {
        self.enter_or_timeout()?;
        Ok(store.write_batch(batch)?)
    }
}

impl<S: Send + Sync> axum::extract::FromRequestParts<S> for WriteGate {
    type Rejection = std::convert::Infallible;

    async fn from_request_parts(
        parts: &mut axum::http::request::Parts,
        _: &S,
    ) -> Result<Self, Self::Rejection> {
        // Outside the timeout layer (never, for write routes) an open gate of its own.
        Ok(parts
            .extensions
            .get::<WriteGate>()
            .cloned()
            .unwrap_or_default())
    }
}

/// Closes the gate when the request is dropped unanswered (the client went away, or the
/// shutdown's grace period ended), so a handler still running detached writes nothing.
struct ExpireOnDrop(WriteGate);

impl Drop for ExpireOnDrop {
    fn drop(&mut self) {
        self.0.expire();
    }
}

/// Answers 408 after `timeout` unless the handler has begun its write (see [`WriteGate`]).
async fn request_timeout(timeout: Duration, mut req: Request, next: Next) -> Response {
    let gate = WriteGate::new(timeout);
    req.extensions_mut().insert(gate.clone());
    let _expire = ExpireOnDrop(gate.clone());
    let handler = next.run(req);
    tokio::pin!(handler);
    tokio::select! {
        resp = &mut handler => resp,
        _ = tokio::time::sleep(timeout) => {
            if gate.expire() {
                ApiError::Timeout(timeout.as_secs()).into_response()
            } else {
                handler.await
            }
        }
    }
}

/// Cursor pagination: `?limit=N&after=ID`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PageQuery {
    /// Page size, 1..=500, default 50.
    #[serde(default)]
    pub limit: Option<usize>,
    /// Id of the last item of the previous page.
    #[serde(default)]
    pub after: Option<String>,
}

impl PageQuery {
    /// The `after` cursor, refused when it names nothing (`exists` looks it up), so a
    /// stale cursor cannot silently restart the listing from the first page.
    pub fn cursor(
        &self,
        what: &str,
        exists: impl FnOnce(&str) -> Result<bool, crate::store::StoreError>,
    ) -> Result<Option<String>, ApiError> {
        match &self.after {
            Some(a) if !exists(a)? => Err(ApiError::field(
                "/after",
                format!("no {what} {a}: pass the next_after of the previous page"),
            )),
            other => Ok(other.clone()),
        }
    }

    /// Fetches one page off the runtime threads: checks the cursor (`exists`), then lists
    /// `limit + 1` items after it (`list(after, n)`), and cuts them into a [`Page`].
    pub async fn fetch<T: Send + 'static>(
        self,
        what: &'static str,
        exists: impl FnOnce(&str) -> Result<bool, crate::store::StoreError> + Send + 'static,
        list: impl FnOnce(Option<&str>, usize) -> Result<Vec<T>, crate::store::StoreError>
        + Send
        + 'static,
        id: impl Fn(&T) -> String,
    ) -> Result<Page<T>, ApiError> {
        let limit = self.limit()?;
        let items = blocking(move || -> Result<_, ApiError> {
            let after = self.cursor(what, exists)?;
            Ok(list(after.as_deref(), limit + 1)?)
        })
        .await?;
        Ok(Page::new(items, limit, id))
    }

    /// The checked page size.
    pub fn limit(&self) -> Result<usize, ApiError> {
        match self.limit {
            None => Ok(50),
            Some(n) if (1..=500).contains(&n) => Ok(n),
            Some(_) => Err(ApiError::field("/limit", "must be between 1 and 500")),
        }
    }
}

/// One page of a listing.
#[derive(Debug, Serialize)]
pub struct Page<T> {
    /// The items, oldest first.
    pub items: Vec<T>,
    /// Cursor for the next page (`?after=`), null on the last page.
    pub next_after: Option<String>,
}

impl<T> Page<T> {
    /// From `limit + 1` fetched items: the extra one tells whether there is a next page.
    pub fn new(mut items: Vec<T>, limit: usize, id: impl Fn(&T) -> String) -> Self {
        let more = items.len() > limit;
        items.truncate(limit);
        let next_after = if more { items.last().map(id) } else { None };
        Self { items, next_after }
    }

    /// Converts the items.
    pub fn map<U>(self, f: impl FnMut(T) -> U) -> Page<U> {
        Page {
            items: self.items.into_iter().map(f).collect(),
            next_after: self.next_after,
        }
    }
}

/// The routes under the request timeout and the Idempotency-Key layer.
fn timed_routes() -> Routes {
    datasets::routes()
        .merge(simulations::routes())
        .merge(jobs::routes())
        .merge(models::routes())
        .merge(studies::routes())
        .merge(artifacts::routes())
}

/// The routes open without a token.
fn open_routes() -> Routes {
    Routes::new()
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
        .route("/metrics", get(metrics))
        .route("/openapi.yaml", get(openapi))
        .merge(problems::routes())
}

/// Every (method, path) [`app`] mounts, from the same route table (for the OpenAPI suite,
/// which checks that the document describes exactly these).
pub fn mounted_routes() -> Vec<(Method, &'static str)> {
    [
        timed_routes(),
        jobs::stream_routes(),
        open_routes(),
        page::routes(),
    ]
    .into_iter()
    .flat_map(Routes::into_mounted)
    .collect()
}

/// The whole application: routes and middleware.
pub fn app(state: AppState) -> Router {
    let limit = state.config.max_body_bytes;
    let timeout = Duration::from_secs(state.config.request_timeout);
    let api = timed_routes()
        .into_router()
        .route_layer(middleware::from_fn_with_state(
            state.clone(),
            idempotency::idempotency,
        ))
        // Outside the idempotency layer, so its body read is under the deadline too.
        .route_layer(middleware::from_fn(move |req: Request, next: Next| {
            request_timeout(timeout, req, next)
        }))
        .merge(jobs::stream_routes().into_router())
        .route_layer(middleware::from_fn_with_state(state.clone(), require_token));
    let request_id = HeaderName::from_static("x-request-id");
    Router::new()
        .merge(api)
        .merge(open_routes().into_router())
        // The status page asks for the token itself (an HTML form rather than a problem).
        .merge(page::routes().into_router())
        .fallback(not_found)
        .method_not_allowed_fallback(method_not_allowed)
        .with_state(state)
        .layer(middleware::from_fn(count_requests))
        .layer(middleware::from_fn(
            move |mut req: Request, next: Next| async move {
                req.extensions_mut().insert(BodyLimit(limit));
                next.run(req).await
            },
        ))
        .layer(DefaultBodyLimit::max(limit))
        .layer(PropagateRequestIdLayer::new(request_id.clone()))
        .layer(TraceLayer::new_for_http())
        .layer(SetRequestIdLayer::new(request_id, MakeRequestUuid))
}

async fn not_found(req: Request) -> ApiError {
    ApiError::NotFound(format!("route {} {}", req.method(), req.uri().path()))
}

async fn method_not_allowed(req: Request) -> ApiError {
    ApiError::MethodNotAllowed(format!(
        "{} is not allowed on {}",
        req.method(),
        req.uri().path()
    ))
}

async fn require_token(State(app): State<AppState>, req: Request, next: Next) -> Response {
    if let Some(token) = &app.config.api_token {
        let given = req
            .headers()
            .get(header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer "))
            .unwrap_or("");
        use subtle::ConstantTimeEq;
        let ok: bool = given.as_bytes().ct_eq(token.as_bytes()).into();
        // The status page's session cookie opens its GET links too (never a write).
        let safe = matches!(*req.method(), Method::GET | Method::HEAD);
        let cookie = safe && page::cookie_grants(req.headers(), token);
        if !(ok || cookie) {
            return ApiError::Unauthorized.into_response();
        }
    }
    next.run(req).await
}

async fn count_requests(req: Request, next: Next) -> Response {
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map_or_else(|| "unmatched".to_string(), |m| m.as_str().to_string());
    let method = req.method().to_string();
    let resp = next.run(req).await;
    crate::telemetry::METRICS.count_request(&method, &route, resp.status().as_u16());
    resp
}

async fn healthz() -> Json<serde_json::Value> {
    Json(serde_json::json!({ "status": "ok" }))
}

/// Ready: 200 with the readiness document. Not ready (the store does not answer, or the
/// server is shutting down): 503 `unavailable` problem+json carrying the same members, so a
/// probe and an operator read the same answer as every other 503 of the service.
async fn readyz(State(app): State<AppState>) -> Response {
    let down = *app.shutdown.borrow();
    let store = app.store.clone();
    let store_ok = blocking(move || store.count_jobs()).await.is_ok();
    let mut body = serde_json::json!({
        "status": "ready",
        "store": store_ok,
        "shutting_down": down,
        "workers": app.config.worker_count(),
        "busy_workers": app.pool.busy(),
    });
    if store_ok && !down {
        return (StatusCode::OK, Json(body)).into_response();
    }
    let kind = error::Kind::UNAVAILABLE;
    body["type"] = kind.uri().into();
    body["title"] = kind.title.into();
    body["status"] = kind.status.as_u16().into();
    body["detail"] = if store_ok {
        "the server is shutting down"
    } else {
        "the store does not answer; retry later"
    }
    .into();
    (
        kind.status,
        [(header::CONTENT_TYPE, "application/problem+json")],
        body.to_string(),
    )
        .into_response()
}

async fn metrics(State(app): State<AppState>) -> Result<Response, ApiError> {
    let store = app.store.clone();
    let counts = blocking(move || store.count_jobs()).await?;
    let mut text = crate::telemetry::METRICS.render(&counts);
    text.push_str(&instance_info(&app.config));
    Ok(([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], text).into_response())
}

/// The metric naming this instance and its store, so metrics of several instances on one
/// database can be told apart.
fn instance_info(config: &crate::config::Config) -> String {
    let store = if config.database_url.is_some() {
        "postgres"
    } else {
        "sqlite"
    };
    format!(
        "# HELP ivnn_instance_info This instance (--instance-name) and its store.\n# TYPE ivnn_instance_info gauge\nivnn_instance_info{{instance=\"{}\",store=\"{store}\"}} 1\n",
        config
            .instance_name
            .replace('\\', "\\\\")
            .replace('"', "\\\"")
    )
}

async fn openapi() -> Response {
    ([(header::CONTENT_TYPE, "application/yaml")], OPENAPI_YAML).into_response()
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use axum::body::{Body, to_bytes};
    use axum::http::Request;
    use clap::Parser;
    use tower::ServiceExt;

    use super::*;

    #[derive(Parser)]
    struct Flags {
        #[command(flatten)]
        config: Config,
    }

    /// A path of the table with every `{param}` filled in.
    fn concrete(path: &str) -> String {
        path.split('/')
            .map(|s| if s.starts_with('{') { "x" } else { s })
            .collect::<Vec<_>>()
            .join("/")
    }

    /// The status of `method path` through the whole app, and whether the router's
    /// fallback (no such route) answered it.
    async fn answer(app: &Router, method: &Method, path: &str) -> (StatusCode, bool) {
        let req = Request::builder()
            .method(method)
            .uri(path)
            .body(Body::empty())
            .unwrap();
        let resp = app.clone().oneshot(req).await.unwrap();
        let status = resp.status();
        let body = to_bytes(resp.into_body(), usize::MAX).await.unwrap();
        let detail = serde_json::from_slice::<serde_json::Value>(&body)
            .ok()
            .and_then(|v| v["detail"].as_str().map(str::to_string))
            .unwrap_or_default();
        (status, detail.starts_with("route "))
    }

    #[tokio::test]
    async fn every_listed_route_is_mounted() {
        let dir = std::env::temp_dir().join(format!("ivnn-routes-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let store: Arc<dyn Store> =
            Arc::new(crate::store::sqlite::SqliteStore::open(&dir).unwrap());
        let pool = WorkerPool::start(store.clone(), 1);
        let (_tx, rx) = tokio::sync::watch::channel(false);
        let data_dir = dir.display().to_string();
        let config = Flags::parse_from(["ivnn", "--data-dir", &data_dir]).config;
        let app = app(AppState {
            store,
            pool: Arc::clone(&pool),
            config: Arc::new(config),
            shutdown: rx,
        });
        let routes = mounted_routes();
        assert!(routes.len() >= 15, "{routes:?}");
        let mut seen = std::collections::HashSet::new();
        for (method, path) in &routes {
            assert!(
                seen.insert((method.clone(), *path)),
                "{method} {path} twice"
            );
            let (status, fallback) = answer(&app, method, &concrete(path)).await;
            assert!(
                status != StatusCode::METHOD_NOT_ALLOWED && !fallback,
                "{method} {path}: {status}"
            );
        }
        // The check can fail: what is not in the table is answered by the fallbacks.
        assert_eq!(
            answer(&app, &Method::GET, "/v1/nothing").await,
            (StatusCode::NOT_FOUND, true)
        );
        let (status, _) = answer(&app, &Method::PUT, "/v1/jobs").await;
        assert_eq!(status, StatusCode::METHOD_NOT_ALLOWED);
        pool.shutdown();
        let _ = std::fs::remove_dir_all(&dir);
    }
}
