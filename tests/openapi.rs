//! The OpenAPI contract `openapi/openapi.yaml`: it covers exactly the router's routes, is
//! well formed, its validator can fail, and the responses the real application produces
//! (driven in-process through the axum router) match it.

#[path = "common/openapi.rs"]
mod openapi;

use std::collections::BTreeSet;
use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::Router;
use axum::body::Body;
use axum::http::{HeaderMap, Request};
use serde_json::{Value, json};
use tower::ServiceExt;

// ------------------------------------------------------------------ router source parsing

/// Removes `//` and `/* */` comments, keeping string and char literals intact.
fn strip_comments(src: &str) -> String {
    let b: Vec<char> = src.chars().collect();
    let mut out = String::with_capacity(src.len());
    let mut i = 0;
    while i < b.len() {
        let c = b[i];
        if c == '"' {
            // A string literal (raw strings are not used around routes).
            out.push(c);
            i += 1;
            while i < b.len() {
                out.push(b[i]);
                if b[i] == '\\' && i + 1 < b.len() {
                    out.push(b[i + 1]);
                    i += 2;
                    continue;
                }
                i += 1;
                if b[i - 1] == '"' {
                    break;
                }
            }
        } else if c == '\'' && i + 2 < b.len() && (b[i + 2] == '\'' || b[i + 1] == '\\') {
            // A char literal such as '"' or '\''.
            let end = if b[i + 1] == '\\' {
                (i + 2..b.len())
                    .find(|&j| b[j] == '\'')
                    .unwrap_or(b.len() - 1)
            } else {
                i + 2
            };
            out.extend(&b[i..=end]);
            i = end + 1;
        } else if c == '/' && b.get(i + 1) == Some(&'/') {
            while i < b.len() && b[i] != '\n' {
                i += 1;
            }
        } else if c == '/' && b.get(i + 1) == Some(&'*') {
            i += 2;
            while i + 1 < b.len() && !(b[i] == '*' && b[i + 1] == '/') {
                i += 1;
            }
            i += 2;
        } else {
            out.push(c);
            i += 1;
        }
    }
    out
}

/// The index just past the `)` that closes the `(` just before `start`. Works on bytes:
/// the delimiters are ASCII, so UTF-8 text elsewhere does not matter.
fn closing_paren(s: &[u8], start: usize) -> usize {
    let mut depth = 1;
    let mut i = start;
    let mut in_str = false;
    while i < s.len() {
        let c = s[i];
        if in_str {
            if c == b'\\' {
                i += 1;
            } else if c == b'"' {
                in_str = false;
            }
        } else if c == b'"' {
            in_str = true;
        } else if c == b'(' {
            depth += 1;
        } else if c == b')' {
            depth -= 1;
            if depth == 0 {
                return i + 1;
            }
        }
        i += 1;
    }
    panic!("unbalanced parentheses in router source");
}

/// The HTTP methods of a method-router expression such as `get(list).post(upload)` or
/// `axum::routing::get(show)\n.delete(remove)`: the functions called at depth 0 (only the
/// last `::` segment of a path counts).
fn chain_methods(expr: &str) -> Vec<String> {
    const KNOWN: [&str; 7] = ["get", "post", "put", "delete", "patch", "head", "options"];
    let s = expr.as_bytes();
    let mut out = Vec::new();
    let mut ident = String::new();
    let mut i = 0;
    while i < s.len() {
        let c = s[i];
        if c.is_ascii_alphanumeric() || c == b'_' {
            ident.push(c as char);
            i += 1;
        } else if c == b'(' {
            let name = std::mem::take(&mut ident);
            assert!(
                KNOWN.contains(&name.as_str()),
                "unsupported routing function `{name}` in {expr:?}; extend this parser"
            );
            out.push(name.to_ascii_uppercase());
            i = closing_paren(s, i + 1);
        } else if c == b':' || c == b'.' || c.is_ascii_whitespace() {
            ident.clear();
            i += 1;
        } else {
            panic!("unexpected {:?} in method router {expr:?}", c as char);
        }
    }
    out
}

/// Every (METHOD, path) the router registers, read from the `.route("PATH", ...)` calls
/// in `src/http/*.rs`.
fn router_operations() -> BTreeSet<(String, String)> {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/src/http");
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("read {dir}: {e}"))
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "rs"))
        .collect();
    files.sort();
    let mut out = BTreeSet::new();
    for file in files {
        let src = strip_comments(&std::fs::read_to_string(&file).unwrap());
        let name = file.display();
        let mut from = 0;
        while let Some(pos) = src[from..].find(".route(") {
            let start = from + pos + ".route(".len();
            let end = closing_paren(src.as_bytes(), start);
            let args = src[start..end - 1].trim();
            let rest = args
                .strip_prefix('"')
                .unwrap_or_else(|| panic!("{name}: route path is not a literal: {args:?}"));
            let close = rest.find('"').unwrap();
            let path = rest[..close].to_string();
            let expr = rest[close + 1..]
                .trim_start()
                .strip_prefix(',')
                .unwrap_or_else(|| panic!("{name}: cannot parse .route({args})"))
                .trim()
                .trim_end_matches(',')
                .trim();
            let methods = chain_methods(expr);
            assert!(!methods.is_empty(), "{name}: no method in .route({args})");
            for m in methods {
                assert!(
                    out.insert((m.clone(), path.clone())),
                    "{name}: {m} {path} registered twice"
                );
            }
            from = end;
        }
    }
    out
}

#[test]
fn router_parser_understands_method_chains() {
    assert_eq!(chain_methods("get(list).post(upload)"), ["GET", "POST"]);
    assert_eq!(
        chain_methods("axum::routing::get(show)\n            .delete(remove)"),
        ["GET", "DELETE"]
    );
    assert_eq!(chain_methods("post(f(x, (y)))"), ["POST"]);
    assert_eq!(
        strip_comments("a // .route(\"/x\", get(y))\nb \"//not\" '\"' c"),
        "a \nb \"//not\" '\"' c"
    );
}

#[test]
fn spec_covers_exactly_the_router() {
    let router = router_operations();
    assert!(
        router.len() >= 15,
        "suspiciously few routes parsed from src/http: {router:?}"
    );
    let spec: BTreeSet<(String, String)> = openapi::operations().into_iter().collect();
    let missing: Vec<_> = router.difference(&spec).collect();
    let extra: Vec<_> = spec.difference(&router).collect();
    assert!(
        missing.is_empty() && extra.is_empty(),
        "router and openapi/openapi.yaml differ\n  in the router only: {missing:?}\n  in the spec only: {extra:?}"
    );
}

// ------------------------------------------------------------------ document shape

#[test]
fn document_is_openapi_31_and_every_operation_is_complete() {
    let spec = openapi::spec();
    let version = spec["openapi"].as_str().expect("`openapi` is a string");
    assert!(
        version.starts_with("3.1."),
        "openapi is {version}, want 3.1.x"
    );
    assert!(spec["info"]["title"].is_string() && spec["info"]["version"].is_string());
    assert_eq!(
        spec["components"]["securitySchemes"]["bearerAuth"]["scheme"],
        "bearer"
    );
    let open_routes = ["/healthz", "/readyz", "/metrics", "/openapi.yaml"];
    let mut ids = BTreeSet::new();
    for (method, template) in openapi::operations() {
        let item = &spec["paths"][template.as_str()];
        let op = &item[method.to_ascii_lowercase().as_str()];
        let what = format!("{method} {template}");
        let id = op["operationId"]
            .as_str()
            .unwrap_or_else(|| panic!("{what}: no operationId"));
        assert!(
            ids.insert(id.to_string()),
            "{what}: duplicate operationId {id}"
        );
        assert!(
            op["summary"].as_str().is_some_and(|s| !s.trim().is_empty()),
            "{what}: no summary"
        );
        let responses = op["responses"]
            .as_object()
            .unwrap_or_else(|| panic!("{what}: no responses"));
        assert!(
            responses.keys().any(|k| k.starts_with('2')),
            "{what}: no 2xx response"
        );
        for code in responses.keys() {
            assert!(
                code == "default"
                    || (code.len() == 3 && code.chars().all(|c| c.is_ascii_digit() || c == 'X')),
                "{what}: bad response key {code:?}"
            );
            let (_, r) = openapi::deref(format!(
                "/paths/{}/{}/responses/{code}",
                openapi::escape_pointer(&template),
                method.to_ascii_lowercase()
            ));
            assert!(
                r["description"].is_string(),
                "{what} {code}: a response needs a description"
            );
        }
        // Path parameters: every `{name}` of the template is declared in the path item or
        // the operation, as a required path parameter.
        let declared: Vec<&Value> = item["parameters"]
            .as_array()
            .into_iter()
            .chain(op["parameters"].as_array())
            .flatten()
            .map(|p| match p.get("$ref").and_then(Value::as_str) {
                Some(r) => openapi::deref(openapi::percent_decode(&r[1..])).1,
                None => p,
            })
            .collect();
        for seg in template.split('/') {
            if let Some(name) = seg.strip_prefix('{').and_then(|s| s.strip_suffix('}')) {
                assert!(
                    declared
                        .iter()
                        .any(|p| p["in"] == "path" && p["name"] == name && p["required"] == true),
                    "{what}: path parameter {name} is not declared"
                );
            }
        }
        // Security: open routes say `security: []`; /v1 routes inherit the bearer scheme.
        if open_routes.contains(&template.as_str()) {
            assert_eq!(
                op["security"],
                json!([]),
                "{what}: must have `security: []`"
            );
        } else {
            assert!(
                op.get("security").is_none(),
                "{what}: must inherit the global security"
            );
            assert!(
                responses.contains_key("401"),
                "{what}: a /v1 route can answer 401"
            );
        }
    }
    assert!(
        spec["security"]
            .as_array()
            .is_some_and(|a| a.iter().any(|s| s.get("bearerAuth").is_some())),
        "the global security must name bearerAuth"
    );
}

#[test]
fn every_ref_resolves_and_every_schema_compiles() {
    fn walk(v: &Value, at: &str, refs: &mut Vec<(String, String)>) {
        match v {
            Value::Object(o) => {
                if let Some(r) = o.get("$ref") {
                    let r = r
                        .as_str()
                        .unwrap_or_else(|| panic!("{at}: $ref is not a string"));
                    refs.push((at.to_string(), r.to_string()));
                }
                for (k, x) in o {
                    walk(x, &format!("{at}/{}", openapi::escape_pointer(k)), refs);
                }
            }
            Value::Array(a) => {
                for (i, x) in a.iter().enumerate() {
                    walk(x, &format!("{at}/{i}"), refs);
                }
            }
            _ => {}
        }
    }
    let spec = openapi::spec();
    let mut refs = Vec::new();
    walk(spec, "", &mut refs);
    assert!(refs.len() > 50, "only {} $refs found", refs.len());
    let mut used = BTreeSet::new();
    for (at, r) in &refs {
        let pointer = r
            .strip_prefix('#')
            .unwrap_or_else(|| panic!("#{at}: $ref {r:?} is not local to the document"));
        let pointer = openapi::percent_decode(pointer);
        assert!(
            spec.pointer(&pointer).is_some(),
            "#{at}: $ref {r:?} does not resolve"
        );
        used.insert(pointer);
    }
    // Every component is used, and every schema compiles (regexes, formats, refs).
    for kind in ["schemas", "responses", "parameters", "headers"] {
        for name in spec["components"][kind].as_object().unwrap().keys() {
            let pointer = format!("/components/{kind}/{}", openapi::escape_pointer(name));
            assert!(used.contains(&pointer), "{pointer} is never referenced");
            if kind == "schemas" {
                openapi::validator(&pointer);
            }
        }
    }
}

#[test]
fn examples_in_the_document_match_their_schemas() {
    // Media-type examples of JSON request bodies.
    let spec = openapi::spec();
    let mut checked = 0;
    for (template, item) in spec["paths"].as_object().unwrap() {
        for (method, op) in item.as_object().unwrap() {
            if !openapi::METHODS.contains(&method.as_str()) {
                continue;
            }
            let base = format!("/paths/{}/{method}", openapi::escape_pointer(template));
            let Some(content) = op["requestBody"]["content"].as_object() else {
                continue;
            };
            for (media, obj) in content {
                if let Some(example) = obj.get("example")
                    && media.ends_with("json")
                {
                    let pointer = format!(
                        "{base}/requestBody/content/{}/schema",
                        openapi::escape_pointer(media)
                    );
                    let errors = openapi::schema_errors(&pointer, example);
                    assert!(errors.is_empty(), "example of {pointer}: {errors:?}");
                    checked += 1;
                }
            }
        }
    }
    assert!(checked >= 4, "only {checked} examples checked");
}

// ------------------------------------------------------------------ the validator itself

fn panics(f: impl FnOnce() + std::panic::UnwindSafe) -> Option<String> {
    std::panic::catch_unwind(f).err().map(|e| {
        e.downcast_ref::<String>()
            .cloned()
            .or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string()))
            .unwrap_or_default()
    })
}

#[test]
fn check_response_accepts_valid_and_rejects_invalid_bodies() {
    let problem = json!({
        "type": "https://ivnn.dev/problems/validation",
        "title": "Invalid request",
        "status": 422,
        "detail": "/u: has 2 samples, u has 3",
        "errors": [{"field": "/u", "reason": "has 2 samples, u has 3"}]
    });
    let body = problem.to_string();
    let ct = Some("application/problem+json");
    openapi::check_response("POST", "/v1/jobs", 422, ct, body.as_bytes());
    openapi::check_response("POST", "/v1/datasets?ts=0.001", 422, ct, body.as_bytes());

    let mut no_status = problem.clone();
    no_status.as_object_mut().unwrap().remove("status");
    let msg = panics(|| {
        openapi::check_response(
            "POST",
            "/v1/jobs",
            422,
            ct,
            no_status.to_string().as_bytes(),
        )
    })
    .expect("a problem without status must be rejected");
    assert!(
        msg.contains("status"),
        "message should name the field: {msg}"
    );

    // Other ways to be wrong.
    let wrong_status = json!({"type": "https://ivnn.dev/problems/validation", "title": "x",
        "status": 400, "detail": "d", "errors": [{"field": "", "reason": "r"}]});
    assert!(
        panics(|| openapi::check_response(
            "POST",
            "/v1/jobs",
            422,
            ct,
            wrong_status.to_string().as_bytes()
        ))
        .is_some()
    );
    assert!(
        panics(|| openapi::check_response(
            "POST",
            "/v1/jobs",
            422,
            Some("application/json"),
            body.as_bytes()
        ))
        .is_some()
    );
    assert!(
        panics(|| openapi::check_response("POST", "/v1/jobs", 418, ct, body.as_bytes())).is_some()
    );
    assert!(panics(|| openapi::check_response("POST", "/v1/jobs", 422, ct, b"not json")).is_some());
    assert!(
        panics(|| openapi::check_response("PUT", "/v1/jobs", 200, Some("application/json"), b"{}"))
            .is_some()
    );
    // A job: started_at may be null, `error` may be absent, but progress is required.
    let job = json!({
        "id": "job_1", "status": "queued", "criterion": "ls", "dataset_id": "ds_1",
        "attempt": 0, "created_at": "2025-01-02T03:04:05.678Z", "started_at": null,
        "finished_at": null, "progress": {"iteration": 0, "max_iterations": 10, "cost": null},
        "cancel_requested": false,
        "links": {"self": "/v1/jobs/job_1", "events": "/v1/jobs/job_1/events", "result": "/v1/jobs/job_1/result"}
    });
    let jct = Some("application/json; charset=utf-8");
    openapi::check_response(
        "GET",
        "/v1/jobs/job_1",
        200,
        jct,
        job.to_string().as_bytes(),
    );
    let mut bad = job.clone();
    bad.as_object_mut().unwrap().remove("progress");
    assert!(
        panics(|| openapi::check_response(
            "GET",
            "/v1/jobs/job_1",
            200,
            jct,
            bad.to_string().as_bytes()
        ))
        .is_some()
    );
    let mut bad = job.clone();
    bad["created_at"] = json!("yesterday");
    assert!(
        panics(|| openapi::check_response(
            "GET",
            "/v1/jobs/job_1",
            200,
            jct,
            bad.to_string().as_bytes()
        ))
        .is_some()
    );
    // Empty-body responses, global rules.
    openapi::check_response("DELETE", "/v1/datasets/ds_1", 204, None, b"");
    assert!(
        panics(|| openapi::check_response("DELETE", "/v1/datasets/ds_1", 204, None, b"x"))
            .is_some()
    );
    // Timeouts and undocumented methods answer problem+json too, never an empty body.
    let timeout = json!({"type": "https://ivnn.dev/problems/timeout", "title": "Request timeout",
        "status": 408, "detail": "the request took longer than 60 s (--request-timeout)"});
    openapi::check_response("GET", "/v1/jobs", 408, ct, timeout.to_string().as_bytes());
    assert!(panics(|| openapi::check_response("GET", "/v1/jobs", 408, None, b"")).is_some());
    let not_allowed = json!({"type": "https://ivnn.dev/problems/method-not-allowed",
        "title": "Method not allowed", "status": 405, "detail": "PATCH is not allowed on /v1/jobs/x"});
    let na = not_allowed.to_string();
    openapi::check_response("PATCH", "/v1/jobs/x", 405, ct, na.as_bytes());
    assert!(panics(|| openapi::check_response("PATCH", "/v1/jobs/x", 405, None, b"")).is_some());
    assert!(
        panics(|| openapi::check_response(
            "PATCH",
            "/v1/jobs/x",
            405,
            ct,
            timeout.to_string().as_bytes()
        ))
        .is_some()
    );
    assert!(
        panics(|| openapi::check_response("PATCH", "/v1/jobs/x", 404, ct, na.as_bytes())).is_some()
    );
    assert_eq!(
        openapi::required_headers("PUT", "/v1/studies", 405),
        ["allow", "x-request-id"]
    );
    let nf = json!({"type": "https://ivnn.dev/problems/not-found", "title": "Not found", "status": 404, "detail": "route GET /v2 not found"});
    openapi::check_response("GET", "/v2", 404, ct, nf.to_string().as_bytes());
    assert!(panics(|| openapi::check_response("GET", "/v2", 200, jct, b"{}")).is_some());
    assert!(panics(|| openapi::check_response("GET", "/v2", 404, None, b"")).is_some());
    // HEAD on a GET operation: the GET's statuses, no body.
    openapi::check_response("HEAD", "/v1/jobs", 200, jct, b"");
    assert!(panics(|| openapi::check_response("HEAD", "/v1/jobs", 200, jct, b"{}")).is_some());
    // A study: nullable metrics and job ids, a closed set of summary metrics.
    let row = json!({"sigma": 0.001, "realization": 0, "criterion": "iv", "job_id": null,
        "status": "queued", "w0_31": null, "parameter_distance": null,
        "test_residual_norm": null, "tracking_error_norm": null, "iterations": null});
    let summary = json!({"sigma": 0.001, "criterion": "iv", "metric": "w0_31", "n": 0,
        "mean": null, "std": null, "median": null});
    let study = json!({
        "id": "study_1", "status": "queued", "progress": {"done": 0, "total": 2},
        "phi0_job_id": "job_1", "test_dataset_id": "ds_1",
        "created_at": "2025-01-02T03:04:05.678Z",
        "spec": {"sigmas": [0.001], "realizations": 1, "criteria": ["iv"], "seed": 1,
            "simulation": {"ts": 0.001, "seed": 0, "plant": {"m": 5, "c1": 1, "c2": 20, "alpha": 2.5},
                "controller": {"num": [1], "den": [1, -0.5]},
                "disturbance": {"num": [1], "den": [1], "sigma": 0},
                "reference": {"samples": [0, 0.001, 0.002]}},
            "model": {"lags": 2, "hidden": [3]},
            "optimizer": {"max_iterations": 100, "ftol": 1e-12, "xtol": 1e-12, "gtol": 1e-12},
            "phi0_optimizer": {"max_iterations": 3000, "ftol": 1e-12, "xtol": 1e-12, "gtol": 1e-12},
            "instruments": {"kind": "reference_lags", "constant": false}},
        "rows": [row], "summary": [summary],
        "figures": {"parameter": "/v1/studies/study_1/figures/parameter.svg",
            "test_residual": "/v1/studies/study_1/figures/test_residual.svg",
            "tracking": "/v1/studies/study_1/figures/tracking.svg"}
    });
    openapi::check_response(
        "GET",
        "/v1/studies/study_1",
        200,
        jct,
        study.to_string().as_bytes(),
    );
    for (pointer, bad) in [
        ("/summary/0/metric", json!("cost_final")),
        ("/rows/0/iterations", json!(1.5)),
        ("/status", json!("done")),
        ("/spec/instruments/kind", json!("dataset_output_lags")),
    ] {
        let mut b = study.clone();
        *b.pointer_mut(pointer).unwrap() = bad;
        assert!(
            panics(|| openapi::check_response(
                "GET",
                "/v1/studies/study_1",
                200,
                jct,
                b.to_string().as_bytes()
            ))
            .is_some(),
            "{pointer} must be checked"
        );
    }
    openapi::check_response(
        "GET",
        "/v1/studies/study_1/figures/tracking.svg",
        200,
        Some("image/svg+xml"),
        b"<svg/>",
    );
    // Non-JSON media types: only the type is checked.
    openapi::check_response(
        "GET",
        "/metrics",
        200,
        Some("text/plain; version=0.0.4"),
        b"# HELP x\n",
    );
    assert!(
        panics(|| openapi::check_response("GET", "/metrics", 200, Some("application/json"), b"{}"))
            .is_some()
    );
    // Event streams: the data of each complete event is a Job.
    let sse = format!("event: end\ndata: {job}\n\n:keep-alive\n\n");
    openapi::check_response(
        "GET",
        "/v1/jobs/job_1/events",
        200,
        Some("text/event-stream"),
        sse.as_bytes(),
    );
    let bad_sse = "event: end\ndata: {\"id\": 1}\n\n";
    assert!(
        panics(|| openapi::check_response(
            "GET",
            "/v1/jobs/job_1/events",
            200,
            Some("text/event-stream"),
            bad_sse.as_bytes()
        ))
        .is_some()
    );
    // Path matching.
    assert_eq!(
        openapi::match_path("/v1/jobs/abc/result?x=1").as_deref(),
        Some("/v1/jobs/{id}/result")
    );
    assert_eq!(openapi::match_path("/v1/jobs/"), None);
    assert_eq!(
        openapi::match_path("/v1/models/evaluate").as_deref(),
        Some("/v1/models/evaluate")
    );
    assert_eq!(
        openapi::required_headers("POST", "/v1/jobs", 429),
        ["retry-after", "x-request-id"]
    );
}

// ------------------------------------------------------------------ the real application

#[derive(clap::Parser)]
struct Flags {
    #[command(flatten)]
    config: ivnn::config::Config,
}

struct App {
    router: Router,
    pool: Arc<ivnn::jobs::WorkerPool>,
    dir: std::path::PathBuf,
    _shutdown: tokio::sync::watch::Sender<bool>,
}

fn temp_dir() -> std::path::PathBuf {
    use std::sync::atomic::{AtomicUsize, Ordering};
    static N: AtomicUsize = AtomicUsize::new(0);
    let d = std::env::temp_dir().join(format!(
        "ivnn-openapi-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ));
    std::fs::create_dir_all(&d).unwrap();
    d
}

impl App {
    fn start(flags: &[&str]) -> App {
        use clap::Parser;
        let dir = temp_dir();
        let dir_s = dir.display().to_string();
        let mut args = vec!["ivnn", "--data-dir", &dir_s, "--workers", "1"];
        args.extend_from_slice(flags);
        let config = Flags::parse_from(args).config;
        let store: Arc<dyn ivnn::store::Store> =
            Arc::new(ivnn::store::sqlite::SqliteStore::open(&dir).expect("open store"));
        let pool = ivnn::jobs::WorkerPool::start(Arc::clone(&store), 1);
        let (tx, rx) = tokio::sync::watch::channel(false);
        let router = ivnn::http::app(ivnn::http::AppState {
            store,
            pool: Arc::clone(&pool),
            config: Arc::new(config),
            shutdown: rx,
        });
        App {
            router,
            pool,
            dir,
            _shutdown: tx,
        }
    }

    /// Sends a request; checks the response against the contract (body and required
    /// headers) and returns status, headers and body.
    async fn call(
        &self,
        method: &str,
        path: &str,
        content_type: Option<&str>,
        body: Vec<u8>,
        token: Option<&str>,
    ) -> (u16, HeaderMap, Vec<u8>) {
        let mut req = Request::builder().method(method).uri(path);
        if let Some(ct) = content_type {
            req = req.header("content-type", ct);
        }
        if let Some(t) = token {
            req = req.header("authorization", format!("Bearer {t}"));
        }
        let resp = self
            .router
            .clone()
            .oneshot(req.body(Body::from(body)).unwrap())
            .await
            .unwrap();
        let status = resp.status().as_u16();
        let headers = resp.headers().clone();
        let body = axum::body::to_bytes(resp.into_body(), usize::MAX)
            .await
            .unwrap()
            .to_vec();
        let ct = headers
            .get("content-type")
            .map(|v| v.to_str().unwrap().to_string());
        openapi::check_response(method, path, status, ct.as_deref(), &body);
        for h in openapi::required_headers(method, path, status) {
            assert!(
                headers.contains_key(h.as_str()),
                "{method} {path} -> {status}: header {h} is required by the contract; got {headers:?}"
            );
        }
        assert!(headers.contains_key("x-request-id"));
        (status, headers, body)
    }

    async fn json(&self, method: &str, path: &str, body: Option<Value>) -> (u16, Value) {
        let (ct, bytes) = match body {
            Some(b) => (Some("application/json"), b.to_string().into_bytes()),
            None => (None, Vec::new()),
        };
        let (status, _, body) = self.call(method, path, ct, bytes, None).await;
        let v = if body.is_empty() {
            Value::Null
        } else {
            serde_json::from_slice(&body).unwrap_or(Value::Null)
        };
        (status, v)
    }

    async fn wait_final(&self, id: &str) -> Value {
        let start = Instant::now();
        loop {
            let (_, j) = self.json("GET", &format!("/v1/jobs/{id}"), None).await;
            if ["succeeded", "failed", "cancelled"].contains(&j["status"].as_str().unwrap()) {
                return j;
            }
            assert!(
                start.elapsed() < Duration::from_secs(120),
                "job {id} did not end: {j}"
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    async fn wait_study(&self, id: &str) -> Value {
        let start = Instant::now();
        loop {
            let (s, v) = self.json("GET", &format!("/v1/studies/{id}"), None).await;
            assert_eq!(s, 200, "{v}");
            if ["succeeded", "failed", "cancelled"].contains(&v["status"].as_str().unwrap()) {
                return v;
            }
            assert!(
                start.elapsed() < Duration::from_secs(120),
                "study {id} did not end: {}",
                v["progress"]
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    fn stop(self) {
        self.pool.shutdown();
        std::fs::remove_dir_all(&self.dir).ok();
    }
}

fn short_simulation(seed: u64, sigma: f64) -> Value {
    json!({
        "seed": seed,
        "disturbance": {"sigma": sigma},
        "reference": {"segments": [{"dwell": 0.05}, {"move": 0.01}, {"dwell": 0.05}]}
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_application_answers_as_documented() {
    let app = App::start(&["--max-body-bytes", "1048576"]);

    // Operations routes.
    for p in ["/healthz", "/readyz", "/metrics", "/openapi.yaml"] {
        let (s, _, _) = app.call("GET", p, None, Vec::new(), None).await;
        assert_eq!(s, 200, "{p}");
    }

    // Datasets: JSON and CSV uploads, listing, include=data, errors, delete.
    let (s, up) = app
        .json(
            "POST",
            "/v1/datasets",
            Some(json!({"ts": 0.001, "u": [0.0, 1.0, 2.0, 3.0], "y": [0.0, 0.1, 0.2, 0.3], "name": "j"})),
        )
        .await;
    assert_eq!(s, 201);
    let csv = b"t,u,y,r\n0,0,0,0\n0.001,1,0.1,0.1\n0.002,2,0.2,0.2\n0.003,3,0.3,0.3\n".to_vec();
    let (s, h, _) = app
        .call("POST", "/v1/datasets", Some("text/csv"), csv.clone(), None)
        .await;
    assert_eq!(s, 201);
    assert!(h["location"].to_str().unwrap().starts_with("/v1/datasets/"));
    let (s, _, _) = app
        .call(
            "POST",
            "/v1/datasets?ts=0.002&name=csv",
            Some("text/csv"),
            csv,
            None,
        )
        .await;
    assert_eq!(s, 201);
    let (s, _, _) = app
        .call(
            "POST",
            "/v1/datasets",
            Some("text/plain"),
            b"x".to_vec(),
            None,
        )
        .await;
    assert_eq!(s, 415);
    let (s, _, _) = app
        .call(
            "POST",
            "/v1/datasets",
            Some("application/json"),
            b"{".to_vec(),
            None,
        )
        .await;
    assert_eq!(s, 400);
    let (s, _) = app
        .json(
            "POST",
            "/v1/datasets",
            Some(json!({"ts": 0.001, "u": [1, 2, 3], "y": [1, 2], "bogus": 1})),
        )
        .await;
    assert_eq!(s, 422);
    let big = vec![b' '; 2 * 1024 * 1024];
    let (s, _, _) = app
        .call("POST", "/v1/datasets", Some("application/json"), big, None)
        .await;
    assert_eq!(s, 413);
    let (s, page) = app.json("GET", "/v1/datasets?limit=1", None).await;
    assert_eq!(s, 200);
    assert!(page["next_after"].is_string());
    let after = page["next_after"].as_str().unwrap().to_string();
    let (s, _) = app
        .json("GET", &format!("/v1/datasets?after={after}"), None)
        .await;
    assert_eq!(s, 200);
    let (s, _) = app.json("GET", "/v1/datasets?limit=0", None).await;
    assert_eq!(s, 422);
    let (s, _) = app.json("GET", "/v1/datasets?bogus=1", None).await;
    assert_eq!(s, 422);
    let id = up["id"].as_str().unwrap().to_string();
    let (s, d) = app
        .json("GET", &format!("/v1/datasets/{id}?include=data"), None)
        .await;
    assert_eq!(s, 200);
    assert_eq!(d["data"]["u"], json!([0.0, 1.0, 2.0, 3.0]));
    let (s, _) = app
        .json("GET", &format!("/v1/datasets/{id}?include=all"), None)
        .await;
    assert_eq!(s, 422);
    let (s, _) = app
        .json("DELETE", &format!("/v1/datasets/{id}"), None)
        .await;
    assert_eq!(s, 204);
    let (s, _) = app.json("GET", &format!("/v1/datasets/{id}"), None).await;
    assert_eq!(s, 404);
    let (s, _) = app
        .json("DELETE", &format!("/v1/datasets/{id}"), None)
        .await;
    assert_eq!(s, 404);

    // Simulations.
    let (s, sim) = app
        .json("POST", "/v1/simulations", Some(short_simulation(1, 0.001)))
        .await;
    assert_eq!(s, 201);
    let sim_id = sim["id"].as_str().unwrap().to_string();
    let (s, _) = app
        .json(
            "POST",
            "/v1/simulations",
            Some(json!({"reference": {"samples": [0.0, 0.0, 0.001, 0.002]}})),
        )
        .await;
    assert_eq!(s, 201);
    let (s, _) = app
        .json("POST", "/v1/simulations", Some(json!({"plant": {"m": -1}})))
        .await;
    assert_eq!(s, 422);
    let (s, d) = app
        .json("GET", &format!("/v1/datasets/{sim_id}?include=data"), None)
        .await;
    assert_eq!(s, 200);
    assert!(d["data"]["d"].is_array());

    // Jobs: LS, then IV from it with every optional metric, result, events, evaluate.
    let ls_req = json!({
        "dataset_id": sim_id, "criterion": "ls",
        "model": {"lags": 2, "hidden": [3]},
        "init": {"kind": "random", "seed": 1},
        "optimizer": {"max_iterations": 5}
    });
    let (s, ls) = app.json("POST", "/v1/jobs", Some(ls_req)).await;
    assert_eq!(s, 202);
    let ls_id = ls["id"].as_str().unwrap().to_string();
    let ls_done = app.wait_final(&ls_id).await;
    assert_eq!(ls_done["status"], "succeeded", "{ls_done}");
    let (s, result) = app
        .json("GET", &format!("/v1/jobs/{ls_id}/result"), None)
        .await;
    assert_eq!(s, 200);
    let (s, _, events) = app
        .call(
            "GET",
            &format!("/v1/jobs/{ls_id}/events"),
            None,
            Vec::new(),
            None,
        )
        .await;
    assert_eq!(s, 200);
    assert!(String::from_utf8_lossy(&events).contains("event: end"));
    let (s, _) = app.json("DELETE", &format!("/v1/jobs/{ls_id}"), None).await;
    assert_eq!(s, 409);

    let iv_req = json!({
        "simulation": short_simulation(2, 0.001), "criterion": "iv",
        "instruments": {"kind": "reference_lags", "constant": true},
        "init": {"kind": "job", "job_id": ls_id},
        "optimizer": {"max_iterations": 5},
        "test_dataset_id": sim_id,
        "reference_model": {"job_id": ls_id}
    });
    let (s, iv) = app.json("POST", "/v1/jobs", Some(iv_req)).await;
    assert_eq!(s, 202);
    let iv_id = iv["id"].as_str().unwrap().to_string();
    assert_eq!(app.wait_final(&iv_id).await["status"], "succeeded");
    let (s, iv_result) = app
        .json("GET", &format!("/v1/jobs/{iv_id}/result"), None)
        .await;
    assert_eq!(s, 200);
    let m = &iv_result["metrics"];
    for k in [
        "j_iv",
        "test_residual_norm",
        "parameter_distance",
        "tracking_error_norm",
        "w0_31",
    ] {
        assert!(m[k].is_number(), "metric {k} should be set: {m}");
    }
    let (s, f) = app
        .json(
            "POST",
            "/v1/models/evaluate",
            Some(json!({"job_id": ls_id, "r": [0.0, 0.001, 0.002]})),
        )
        .await;
    assert_eq!(s, 200);
    assert_eq!(f["f"].as_array().unwrap().len(), 3);
    let (s, _) = app
        .json(
            "POST",
            "/v1/models/evaluate",
            Some(json!({"model": result["model"], "r": [0.0]})),
        )
        .await;
    assert_eq!(s, 200);
    let (s, _) = app
        .json("POST", "/v1/models/evaluate", Some(json!({"r": [0.0]})))
        .await;
    assert_eq!(s, 422);
    let (s, _) = app
        .json("POST", "/v1/simulations", Some(json!({"feedforward": {"job_id": ls_id}, "reference": {"samples": [0.0, 0.001, 0.002]}})))
        .await;
    assert_eq!(s, 201);
    let (s, _) = app
        .json("POST", "/v1/simulations", Some(json!({"feedforward": {"model": result["model"]}, "reference": {"samples": [0.0, 0.001, 0.002]}})))
        .await;
    assert_eq!(s, 201);

    // Job errors and the cancellation of a long job (racy outcomes are all documented).
    let (s, _, _) = app
        .call("POST", "/v1/jobs", None, b"{}".to_vec(), None)
        .await;
    assert_eq!(s, 415);
    let (s, _) = app
        .json("POST", "/v1/jobs", Some(json!({"criterion": "ls"})))
        .await;
    assert_eq!(s, 422);
    let (s, _) = app
        .json(
            "POST",
            "/v1/jobs",
            Some(json!({"dataset_id": "ds_nope", "criterion": "iv"})),
        )
        .await;
    assert_eq!(s, 422);
    let (s, _) = app.json("GET", "/v1/jobs/job_nope", None).await;
    assert_eq!(s, 404);
    let (s, _) = app.json("GET", "/v1/jobs/job_nope/result", None).await;
    assert_eq!(s, 404);
    let (s, _, _) = app
        .call("GET", "/v1/jobs/job_nope/events", None, Vec::new(), None)
        .await;
    assert_eq!(s, 404);
    let (s, long_ds) = app.json("POST", "/v1/simulations", Some(json!({}))).await;
    assert_eq!(s, 201);
    let long_ds = long_ds["id"].as_str().unwrap().to_string();
    let (s, long) = app
        .json(
            "POST",
            "/v1/jobs",
            Some(json!({"dataset_id": long_ds, "criterion": "ls", "optimizer": {"max_iterations": 100000, "ftol": 0, "xtol": 0, "gtol": 0}})),
        )
        .await;
    assert_eq!(s, 202);
    let long_id = long["id"].as_str().unwrap().to_string();
    let (s, _) = app
        .json("GET", &format!("/v1/jobs/{long_id}/result"), None)
        .await;
    assert_eq!(s, 409);
    let (s, _) = app
        .json("DELETE", &format!("/v1/datasets/{long_ds}"), None)
        .await;
    assert_eq!(s, 409);
    let (s, _) = app
        .json("DELETE", &format!("/v1/jobs/{long_id}"), None)
        .await;
    assert_eq!(s, 202);
    assert_eq!(app.wait_final(&long_id).await["status"], "cancelled");
    let (s, page) = app.json("GET", "/v1/jobs?limit=2", None).await;
    assert_eq!(s, 200);
    assert!(page["next_after"].is_string());
    let (s, page) = app.json("GET", "/v1/jobs", None).await;
    assert_eq!(s, 200);
    assert!(page["next_after"].is_null());

    // Studies: a small one to the end (every view on the way is checked), its figures,
    // cancellation, errors.
    let study_req = json!({
        "sigmas": [0.0, 0.001], "realizations": 1, "criteria": ["ls", "iv"], "seed": 3,
        "simulation": {"reference": {"segments": [{"dwell": 0.05}, {"move": 0.01}, {"dwell": 0.05}]}},
        "model": {"lags": 2, "hidden": [3]},
        "optimizer": {"max_iterations": 3},
        "phi0_optimizer": {"max_iterations": 10},
        "instruments": {"kind": "reference_lags", "constant": true}
    });
    let (s, h, body) = app
        .call(
            "POST",
            "/v1/studies",
            Some("application/json"),
            study_req.to_string().into_bytes(),
            None,
        )
        .await;
    assert_eq!(s, 202);
    let study: Value = serde_json::from_slice(&body).unwrap();
    let study_id = study["id"].as_str().unwrap().to_string();
    assert_eq!(h["location"], format!("/v1/studies/{study_id}").as_str());
    assert_eq!(study["progress"]["total"], 5);
    let done = app.wait_study(&study_id).await;
    assert_eq!(done["status"], "succeeded", "{done}");
    assert_eq!(done["rows"].as_array().unwrap().len(), 4);
    assert_eq!(done["summary"].as_array().unwrap().len(), 2 * 2 * 5);
    for k in [
        "w0_31",
        "parameter_distance",
        "test_residual_norm",
        "iterations",
    ] {
        assert!(
            done["rows"][3][k].is_number(),
            "row metric {k}: {}",
            done["rows"][3]
        );
    }
    for f in ["parameter", "test_residual", "tracking"] {
        let url = done["figures"][f].as_str().unwrap().to_string();
        let (s, h, svg) = app.call("GET", &url, None, Vec::new(), None).await;
        assert_eq!(s, 200, "{url}");
        assert_eq!(h["content-type"], "image/svg+xml");
        assert!(String::from_utf8_lossy(&svg).contains("<svg"));
    }
    let (s, _, _) = app
        .call(
            "GET",
            &format!("/v1/studies/{study_id}/figures/nope.svg"),
            None,
            Vec::new(),
            None,
        )
        .await;
    assert_eq!(s, 404);
    let (s, _, _) = app
        .call(
            "GET",
            "/v1/studies/study_nope/figures/parameter.svg",
            None,
            Vec::new(),
            None,
        )
        .await;
    assert_eq!(s, 404);
    let (s, _) = app.json("GET", "/v1/studies/study_nope", None).await;
    assert_eq!(s, 404);
    let (s, _) = app.json("DELETE", "/v1/studies/study_nope", None).await;
    assert_eq!(s, 404);
    let (s, cancelled) = app
        .json("DELETE", &format!("/v1/studies/{study_id}"), None)
        .await;
    assert_eq!(s, 202);
    assert_eq!(cancelled["status"], "cancelled");
    for bad in [
        json!({"bogus": 1}),
        json!({"sigmas": []}),
        json!({"simulation": {"feedforward": {"job_id": ls_id}}}),
        json!({"simulation": {"name": "x"}}),
        json!({"instruments": {"kind": "dataset_output_lags"}}),
        json!({"model": {"input_transform": "derivative"}}),
    ] {
        let (s, _) = app.json("POST", "/v1/studies", Some(bad.clone())).await;
        assert_eq!(s, 422, "{bad}");
    }
    let (s, _, _) = app
        .call("POST", "/v1/studies", None, b"{}".to_vec(), None)
        .await;
    assert_eq!(s, 415);
    let (s, _, _) = app
        .call(
            "POST",
            "/v1/studies",
            Some("application/json"),
            b"{".to_vec(),
            None,
        )
        .await;
    assert_eq!(s, 400);
    let (s, _, _) = app
        .call(
            "POST",
            "/v1/studies",
            Some("application/json"),
            vec![b' '; 2 * 1024 * 1024],
            None,
        )
        .await;
    assert_eq!(s, 413);

    // Global rules: unknown route, unknown method (with Allow), HEAD.
    let (s, _) = app.json("GET", "/v2/nothing", None).await;
    assert_eq!(s, 404);
    for (method, path, allowed) in [
        ("PUT", "/v1/jobs", "POST"),
        ("PUT", "/v1/studies", "POST"),
        ("POST", "/v1/studies/study_x", "DELETE"),
        ("DELETE", "/v1/studies/study_x/figures/parameter.svg", "GET"),
    ] {
        let (s, h, _) = app.call(method, path, None, Vec::new(), None).await;
        assert_eq!(s, 405, "{method} {path}");
        let allow = h["allow"].to_str().unwrap();
        assert!(allow.contains(allowed), "{method} {path}: Allow: {allow}");
    }
    let (s, _, body) = app.call("HEAD", "/v1/jobs", None, Vec::new(), None).await;
    assert_eq!(s, 200);
    assert!(body.is_empty());
    app.stop();

    // A full queue: jobs until one is refused (one may be running, two wait)...
    let full = App::start(&["--max-queue", "2"]);
    let long = json!({"simulation": {}, "criterion": "ls",
        "optimizer": {"max_iterations": 100000, "ftol": 0, "xtol": 0, "gtol": 0}})
    .to_string()
    .into_bytes();
    let mut refused = None;
    for _ in 0..4 {
        let (s, h, _) = full
            .call(
                "POST",
                "/v1/jobs",
                Some("application/json"),
                long.clone(),
                None,
            )
            .await;
        if s == 429 {
            refused = Some(h);
            break;
        }
        assert_eq!(s, 202);
    }
    let h = refused.expect("the third queued job is refused");
    assert_eq!(h["retry-after"], "5");
    // ...then a two-job study waits for room (429), and one that can never fit is a 422.
    let small = json!({"sigmas": [0.001], "realizations": 1, "criteria": ["ls"]});
    let (s, h, _) = full
        .call(
            "POST",
            "/v1/studies",
            Some("application/json"),
            small.to_string().into_bytes(),
            None,
        )
        .await;
    assert_eq!(s, 429);
    assert_eq!(h["retry-after"], "30");
    let (s, _, body) = full
        .call(
            "POST",
            "/v1/studies",
            Some("application/json"),
            b"{}".to_vec(),
            None,
        )
        .await;
    assert_eq!(s, 422);
    let body: Value = serde_json::from_slice(&body).unwrap();
    assert_eq!(body["errors"][0]["field"], "/realizations", "{body}");
    full.stop();

    // A token.
    let locked = App::start(&["--api-token", "s3cret"]);
    let (s, h, _) = locked
        .call("GET", "/v1/datasets", None, Vec::new(), None)
        .await;
    assert_eq!(s, 401);
    assert_eq!(h["www-authenticate"], "Bearer");
    let (s, _, _) = locked
        .call("GET", "/v1/jobs/x/events", None, Vec::new(), Some("wrong"))
        .await;
    assert_eq!(s, 401);
    let (s, _, _) = locked
        .call("GET", "/v1/datasets", None, Vec::new(), Some("s3cret"))
        .await;
    assert_eq!(s, 200);
    let (s, _, _) = locked
        .call("GET", "/v1/studies/study_x", None, Vec::new(), None)
        .await;
    assert_eq!(s, 401);
    let (s, _, _) = locked
        .call("PUT", "/v1/studies", None, Vec::new(), None)
        .await;
    assert_eq!(s, 405);
    for p in ["/healthz", "/readyz", "/metrics", "/openapi.yaml"] {
        let (s, _, _) = locked.call("GET", p, None, Vec::new(), None).await;
        assert_eq!(s, 200, "{p} must stay open");
    }
    locked.stop();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_request_timeout_answers_408_with_a_problem() {
    let app = App::start(&["--request-timeout", "1", "--max-queue", "100000"]);
    // A study of 100 realizations simulates 1101 datasets (about 5 s) before its write, so
    // the 1 s timeout fires first. check_response verifies the 408 problem+json body.
    let body = json!({"realizations": 100});
    let (s, _, body) = app
        .call(
            "POST",
            "/v1/studies",
            Some("application/json"),
            body.to_string().into_bytes(),
            None,
        )
        .await;
    assert_eq!(s, 408);
    let problem: Value = serde_json::from_slice(&body).unwrap();
    assert_eq!(problem["type"], "https://ivnn.dev/problems/timeout");
    app.stop();
}
