//! The OpenAPI contract `openapi/openapi.yaml`: it covers exactly the routes the router
//! mounts, is well formed, its validator can fail, and the responses a real server
//! produces match it. Every request the black-box harness sends is checked against the
//! document (status, media type, body schema, required headers); the tests at the end
//! drive the server through each documented answer.

use std::collections::BTreeSet;
use std::time::Duration;

use crate::common::bodies::{endless_optimizer, small_ls_job, tiny_reference, tiny_sim};
use crate::common::{Server, TestApp, openapi};
use serde_json::{Value, json};

// ------------------------------------------------------------------ the router's routes

#[test]
fn spec_covers_exactly_the_mounted_routes() {
    let mounted = openapi::mounted_routes();
    let router: BTreeSet<(String, String)> = mounted.iter().cloned().collect();
    assert_eq!(
        router.len(),
        mounted.len(),
        "a route is mounted twice: {mounted:?}"
    );
    assert!(
        router.len() >= 15,
        "suspiciously few mounted routes: {router:?}"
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

/// One operation of the document.
struct Operation {
    /// Uppercase, e.g. `GET`.
    method: String,
    /// The path template, e.g. `/v1/jobs/{id}`.
    template: String,
    /// The path item holding it.
    item: &'static Value,
    /// The operation object.
    op: &'static Value,
}

impl Operation {
    /// `METHOD template`, for messages.
    fn what(&self) -> String {
        format!("{} {}", self.method, self.template)
    }

    /// The operation's `responses` object.
    fn responses(&self) -> &'static serde_json::Map<String, Value> {
        self.op["responses"]
            .as_object()
            .unwrap_or_else(|| panic!("{}: no responses", self.what()))
    }
}

/// Every operation of the document, in document order.
fn each_operation() -> Vec<Operation> {
    let spec = openapi::spec();
    openapi::operations()
        .into_iter()
        .map(|(method, template)| {
            let item = &spec["paths"][template.as_str()];
            let op = &item[method.to_ascii_lowercase().as_str()];
            Operation {
                method,
                template,
                item,
                op,
            }
        })
        .collect()
}

#[test]
fn document_is_openapi_31_with_a_global_bearer_scheme() {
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
    assert!(
        spec["security"]
            .as_array()
            .is_some_and(|a| a.iter().any(|s| s.get("bearerAuth").is_some())),
        "the global security must name bearerAuth"
    );
}

#[test]
fn every_operation_has_a_unique_id_a_summary_and_described_responses() {
    let mut ids = BTreeSet::new();
    for o in each_operation() {
        let (what, op) = (o.what(), o.op);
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
        let responses = o.responses();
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
                openapi::escape_pointer(&o.template),
                o.method.to_ascii_lowercase()
            ));
            assert!(
                r["description"].is_string(),
                "{what} {code}: a response needs a description"
            );
        }
    }
}

#[test]
fn every_path_parameter_is_declared_as_required() {
    // Every `{name}` of a template is declared in the path item or the operation, as a
    // required path parameter.
    for o in each_operation() {
        let declared: Vec<&Value> = o.item["parameters"]
            .as_array()
            .into_iter()
            .chain(o.op["parameters"].as_array())
            .flatten()
            .map(|p| match p.get("$ref").and_then(Value::as_str) {
                Some(r) => openapi::deref(openapi::percent_decode(&r[1..])).1,
                None => p,
            })
            .collect();
        for seg in o.template.split('/') {
            if let Some(name) = seg.strip_prefix('{').and_then(|s| s.strip_suffix('}')) {
                assert!(
                    declared
                        .iter()
                        .any(|p| p["in"] == "path" && p["name"] == name && p["required"] == true),
                    "{}: path parameter {name} is not declared",
                    o.what()
                );
            }
        }
    }
}

#[test]
fn operations_routes_are_open_and_v1_routes_need_the_token() {
    // Open routes say `security: []`; /v1 routes inherit the bearer scheme and can answer 401.
    let open_routes = [
        "/healthz",
        "/readyz",
        "/metrics",
        "/openapi.yaml",
        "/problems/{slug}",
    ];
    for o in each_operation() {
        let (what, op) = (o.what(), o.op);
        if open_routes.contains(&o.template.as_str()) {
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
                o.responses().contains_key("401"),
                "{what}: a /v1 route can answer 401"
            );
        }
    }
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
fn every_problem_response_uses_the_shared_schemas_and_names_its_type() {
    // One `Problem` schema (or `ValidationProblem` with the field list, `NotReadyProblem`
    // with readiness) for every error
    // answer, so that generators map them all; the type each carries is its x-problem-type.
    let spec = openapi::spec();
    let mut seen = 0;
    for (name, r) in spec["components"]["responses"].as_object().unwrap() {
        let Some(media) = r["content"].get(openapi::PROBLEM_JSON) else {
            continue;
        };
        let schema = media["schema"]["$ref"].as_str();
        assert!(
            matches!(
                schema,
                Some(
                    "#/components/schemas/Problem"
                        | "#/components/schemas/ValidationProblem"
                        | "#/components/schemas/NotReadyProblem"
                )
            ),
            "response {name}: schema {schema:?}, want a $ref to Problem, ValidationProblem or NotReadyProblem"
        );
        let ty = openapi::problem_type(r)
            .unwrap_or_else(|| panic!("response {name}: no x-problem-type"));
        assert!(!ty.is_empty(), "response {name}: empty x-problem-type");
        seen += 1;
    }
    assert!(seen >= 11, "only {seen} problem responses");
    // Operations refer to those components instead of spelling a problem out.
    for o in each_operation() {
        for (code, r) in o.responses() {
            assert!(
                r.get("content")
                    .and_then(|c| c.get(openapi::PROBLEM_JSON))
                    .is_none(),
                "{} {code}: a problem response belongs in components/responses",
                o.what()
            );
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

const PROBLEM: Option<&str> = Some("application/problem+json");
const JSON: Option<&str> = Some("application/json; charset=utf-8");

fn panics(f: impl FnOnce() + std::panic::UnwindSafe) -> Option<String> {
    std::panic::catch_unwind(f).err().map(|e| {
        e.downcast_ref::<String>()
            .cloned()
            .or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string()))
            .unwrap_or_default()
    })
}

/// Whether [`openapi::check_response`] rejects this response.
fn rejects(method: &str, path: &str, status: u16, ct: Option<&str>, body: &[u8]) -> bool {
    panics(|| openapi::check_response(method, path, status, ct, body)).is_some()
}

/// A validation problem as the server writes it.
fn sample_problem() -> Value {
    json!({
        "type": "/problems/validation",
        "title": "Invalid request",
        "status": 422,
        "detail": "/u: has 2 samples, u has 3",
        "errors": [{"field": "/u", "reason": "has 2 samples, u has 3"}]
    })
}

/// A queued job: started_at may be null, `error` may be absent, but progress is required.
fn sample_job() -> Value {
    json!({
        "id": "job_1", "status": "queued", "criterion": "ls", "dataset_id": "ds_1",
        "attempt": 0, "created_at": "2025-01-02T03:04:05.678Z", "started_at": null,
        "finished_at": null, "progress": {"iteration": 0, "max_iterations": 10, "cost": null},
        "cancel_requested": false,
        "links": {"self": "/v1/jobs/job_1", "events": "/v1/jobs/job_1/events", "result": "/v1/jobs/job_1/result"}
    })
}

/// A queued study: nullable metrics and job ids, a closed set of summary metrics.
fn sample_study() -> Value {
    let row = json!({"sigma": 0.001, "realization": 0, "criterion": "iv", "job_id": null,
        "status": "queued", "w0_31": null, "parameter_distance": null,
        "test_residual_norm": null, "tracking_error_norm": null, "iterations": null,
        "seconds": null});
    let summary = json!({"sigma": 0.001, "criterion": "iv", "metric": "w0_31", "n": 0,
        "mean": null, "std": null, "median": null});
    json!({
        "id": "study_1", "status": "queued", "progress": {"done": 0, "total": 2},
        "phi0_job_id": "job_1", "test_dataset_id": "ds_1",
        "created_at": "2025-01-02T03:04:05.678Z",
        "spec": {"sigmas": [0.001], "realizations": 1, "criteria": ["iv"], "start": "phi0",
            "repetitions": 1, "seed": 1,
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
    })
}

#[test]
fn check_response_accepts_a_problem_and_names_a_missing_field() {
    let body = sample_problem().to_string();
    openapi::check_response("POST", "/v1/jobs", 422, PROBLEM, body.as_bytes());
    openapi::check_response(
        "POST",
        "/v1/datasets?ts=0.001",
        422,
        PROBLEM,
        body.as_bytes(),
    );
    let mut no_status = sample_problem();
    no_status.as_object_mut().unwrap().remove("status");
    let no_status = no_status.to_string();
    let msg =
        panics(|| openapi::check_response("POST", "/v1/jobs", 422, PROBLEM, no_status.as_bytes()))
            .expect("a problem without status must be rejected");
    assert!(
        msg.contains("status"),
        "message should name the field: {msg}"
    );
}

#[test]
fn check_response_rejects_a_wrong_status_media_type_or_body() {
    let body = sample_problem().to_string();
    let wrong_status = json!({"type": "/problems/validation", "title": "x",
        "status": 400, "detail": "d", "errors": [{"field": "", "reason": "r"}]});
    let wrong_status = wrong_status.to_string();
    assert!(rejects(
        "POST",
        "/v1/jobs",
        422,
        PROBLEM,
        wrong_status.as_bytes()
    ));
    let json_ct = Some("application/json");
    assert!(rejects("POST", "/v1/jobs", 422, json_ct, body.as_bytes()));
    assert!(rejects("POST", "/v1/jobs", 418, PROBLEM, body.as_bytes()));
    assert!(rejects("POST", "/v1/jobs", 422, PROBLEM, b"not json"));
    assert!(rejects("PUT", "/v1/jobs", 200, json_ct, b"{}"));
}

#[test]
fn check_response_requires_a_jobs_progress_and_timestamps() {
    let job = sample_job();
    openapi::check_response(
        "GET",
        "/v1/jobs/job_1",
        200,
        JSON,
        job.to_string().as_bytes(),
    );
    let mut bad = job.clone();
    bad.as_object_mut().unwrap().remove("progress");
    assert!(rejects(
        "GET",
        "/v1/jobs/job_1",
        200,
        JSON,
        bad.to_string().as_bytes()
    ));
    let mut bad = job.clone();
    bad["created_at"] = json!("yesterday");
    assert!(rejects(
        "GET",
        "/v1/jobs/job_1",
        200,
        JSON,
        bad.to_string().as_bytes()
    ));
}

#[test]
fn check_response_requires_an_empty_body_where_no_content_is_documented() {
    openapi::check_response("DELETE", "/v1/datasets/ds_1", 204, None, b"");
    assert!(rejects("DELETE", "/v1/datasets/ds_1", 204, None, b"x"));
}

#[test]
fn timeouts_and_undocumented_methods_must_answer_their_own_problem() {
    // Problem+json, never an empty body, and each with its own type.
    let timeout = json!({"type": "/problems/timeout", "title": "Request timeout",
        "status": 408, "detail": "the request took longer than 60 s (--request-timeout)"});
    let timeout = timeout.to_string();
    openapi::check_response("GET", "/v1/jobs", 408, PROBLEM, timeout.as_bytes());
    assert!(rejects("GET", "/v1/jobs", 408, None, b""));
    let not_allowed = json!({"type": "/problems/method-not-allowed",
        "title": "Method not allowed", "status": 405, "detail": "PATCH is not allowed on /v1/jobs/x"});
    let na = not_allowed.to_string();
    openapi::check_response("PATCH", "/v1/jobs/x", 405, PROBLEM, na.as_bytes());
    assert!(rejects("PATCH", "/v1/jobs/x", 405, None, b""));
    assert!(rejects(
        "PATCH",
        "/v1/jobs/x",
        405,
        PROBLEM,
        timeout.as_bytes()
    ));
    assert!(rejects("PATCH", "/v1/jobs/x", 404, PROBLEM, na.as_bytes()));
    // The status matches but the type is another response's.
    let mut timeout_as_405 = serde_json::from_str::<Value>(&timeout).unwrap();
    timeout_as_405["status"] = json!(405);
    let timeout_as_405 = timeout_as_405.to_string();
    assert!(rejects(
        "PATCH",
        "/v1/jobs/x",
        405,
        PROBLEM,
        timeout_as_405.as_bytes()
    ));
    assert_eq!(
        openapi::required_headers("PUT", "/v1/studies", 405),
        ["allow", "x-request-id"]
    );
}

#[test]
fn an_unmatched_path_must_answer_a_404_problem() {
    let nf = json!({"type": "/problems/not-found", "title": "Not found", "status": 404, "detail": "route GET /v2 not found"});
    openapi::check_response("GET", "/v2", 404, PROBLEM, nf.to_string().as_bytes());
    assert!(rejects("GET", "/v2", 200, JSON, b"{}"));
    assert!(rejects("GET", "/v2", 404, None, b""));
}

#[test]
fn head_on_a_get_operation_answers_its_statuses_without_a_body() {
    openapi::check_response("HEAD", "/v1/jobs", 200, JSON, b"");
    assert!(rejects("HEAD", "/v1/jobs", 200, JSON, b"{}"));
}

#[test]
fn check_response_checks_a_studys_rows_summary_and_spec() {
    let study = sample_study();
    let path = "/v1/studies/study_1";
    openapi::check_response("GET", path, 200, JSON, study.to_string().as_bytes());
    for (pointer, bad) in [
        ("/summary/0/metric", json!("cost_final")),
        ("/rows/0/iterations", json!(1.5)),
        ("/status", json!("done")),
        ("/spec/instruments/kind", json!("dataset_output_lags")),
        ("/spec/criteria/0", json!("physics")),
        ("/spec/start", json!("phi1")),
        ("/rows/0/seconds", json!(-1.0)),
    ] {
        let mut b = study.clone();
        *b.pointer_mut(pointer).unwrap() = bad;
        assert!(
            rejects("GET", path, 200, JSON, b.to_string().as_bytes()),
            "{pointer} must be checked"
        );
    }
    let svg = Some("image/svg+xml");
    openapi::check_response(
        "GET",
        "/v1/studies/study_1/figures/tracking.svg",
        200,
        svg,
        b"<svg/>",
    );
}

#[test]
fn non_json_media_types_are_checked_by_type_only() {
    let text = Some("text/plain; version=0.0.4");
    openapi::check_response("GET", "/metrics", 200, text, b"# HELP x\n");
    assert!(rejects(
        "GET",
        "/metrics",
        200,
        Some("application/json"),
        b"{}"
    ));
}

#[test]
fn the_data_of_each_complete_event_must_be_a_job() {
    let sse = format!("event: end\ndata: {}\n\n:keep-alive\n\n", sample_job());
    let ct = Some("text/event-stream");
    openapi::check_response("GET", "/v1/jobs/job_1/events", 200, ct, sse.as_bytes());
    let bad_sse = "event: end\ndata: {\"id\": 1}\n\n";
    assert!(rejects(
        "GET",
        "/v1/jobs/job_1/events",
        200,
        ct,
        bad_sse.as_bytes()
    ));
}

#[test]
fn paths_match_their_templates_and_required_headers_are_listed() {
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

/// How long a job or study of these tests may take.
const LIMIT: Duration = Duration::from_secs(120);

/// The body limit of [`server`], bytes: above every body these tests send but one.
const BODY_LIMIT: usize = 16 * 1024;

/// A server with one worker and a [`BODY_LIMIT`].
fn server() -> Server {
    TestApp::new().workers(1).max_body_bytes(BODY_LIMIT).start()
}

/// A body twice the limit of [`server`]. (Small enough for the socket buffers: the server
/// answers 413 without reading the body and closes the connection, so a client still
/// writing a body of megabytes sees a broken pipe instead of the answer.)
fn over_the_limit() -> Vec<u8> {
    vec![b' '; 2 * BODY_LIMIT]
}

/// A tiny simulated dataset and a small LS job on it that has succeeded: (dataset, job).
fn finished_ls_job(s: &Server) -> (String, String) {
    let sim = s.post("/v1/simulations", &tiny_sim(0.001, 1));
    assert_eq!(sim.status, 201);
    let sim_id = sim.id();
    let ls = s.post("/v1/jobs", &small_ls_job(&sim_id));
    assert_eq!(ls.status, 202);
    let ls_id = ls.id();
    let done = s.wait_job(&ls_id, LIMIT);
    assert_eq!(done["status"], "succeeded", "{done}");
    (sim_id, ls_id)
}

#[test]
fn operations_routes_answer_200() {
    let s = server();
    for p in [
        "/healthz",
        "/readyz",
        "/metrics",
        "/openapi.yaml",
        "/problems/validation",
    ] {
        assert_eq!(s.get(p).status, 200, "{p}");
    }
}

#[test]
fn every_problem_type_is_served_where_its_type_uri_points() {
    // The `type` of a problem is a relative URI of this service: dereferenced against the
    // request's URL it is the problem type's page (RFC 9457 section 3.1.1).
    let s = server();
    let spec = openapi::spec();
    let mut types = BTreeSet::new();
    for r in spec["components"]["responses"]
        .as_object()
        .unwrap()
        .values()
    {
        if let Some(t) = openapi::problem_type(r) {
            types.insert(t.to_string());
        }
    }
    let slugs = spec["components"]["parameters"]["ProblemSlug"]["schema"]["enum"]
        .as_array()
        .unwrap();
    assert_eq!(types.len(), slugs.len(), "{types:?} vs {slugs:?}");
    for t in &types {
        assert!(t.starts_with("/problems/"), "{t}");
        assert!(slugs.contains(&json!(t.trim_start_matches("/problems/"))));
        let page = s.get(t);
        assert_eq!(page.status, 200, "{t}");
        assert_eq!(
            page.header("content-type"),
            Some("text/html; charset=utf-8"),
            "{t}"
        );
        assert!(page.text().contains("<h2>What to do</h2>"), "{t}");
    }
    // A problem the server sends points at one of them.
    let nf = s.get("/v1/jobs/job_nope");
    assert_eq!(nf.status, 404);
    let t = nf.json()["type"].as_str().unwrap().to_string();
    assert!(types.contains(&t), "{t}");
    assert_eq!(s.get("/problems/nope").status, 404);
}

#[test]
fn an_id_that_is_not_utf8_is_a_404_problem() {
    // Percent-encoded bytes that are not UTF-8 name no resource (not a plain-text 400).
    let s = server();
    for path in [
        "/v1/jobs/%FF",
        "/v1/datasets/%C3%28",
        "/v1/studies/%FF/figures/parameter.svg",
        "/problems/%FF",
    ] {
        let r = s.get(path);
        assert_eq!(r.status, 404, "{path}");
        assert_eq!(r.json()["type"], "/problems/not-found", "{path}");
    }
}

#[test]
fn datasets_upload_page_show_and_delete_as_documented() {
    let s = server();
    let up = s.post(
        "/v1/datasets",
        &json!({"ts": 0.001, "u": [0.0, 1.0, 2.0, 3.0], "y": [0.0, 0.1, 0.2, 0.3], "name": "j"}),
    );
    assert_eq!(up.status, 201);
    let csv = b"t,u,y,r\n0,0,0,0\n0.001,1,0.1,0.1\n0.002,2,0.2,0.2\n0.003,3,0.3,0.3\n";
    let r = s.request("POST", "/v1/datasets", Some("text/csv"), Some(csv));
    assert_eq!(r.status, 201);
    assert!(r.header("location").unwrap().starts_with("/v1/datasets/"));
    let path = "/v1/datasets?ts=0.002&name=csv";
    assert_eq!(
        s.request("POST", path, Some("text/csv"), Some(csv)).status,
        201
    );
    let page = s.get("/v1/datasets?limit=1");
    assert_eq!(page.status, 200);
    let page = page.json();
    assert!(page["next_after"].is_string());
    let after = page["next_after"].as_str().unwrap();
    assert_eq!(s.get(&format!("/v1/datasets?after={after}")).status, 200);
    let id = up.id();
    let d = s.get(&format!("/v1/datasets/{id}?include=data"));
    assert_eq!(d.status, 200);
    assert_eq!(d.json()["data"]["u"], json!([0.0, 1.0, 2.0, 3.0]));
    assert_eq!(s.delete(&format!("/v1/datasets/{id}")).status, 204);
    assert_eq!(s.get(&format!("/v1/datasets/{id}")).status, 404);
    assert_eq!(s.delete(&format!("/v1/datasets/{id}")).status, 404);
}

#[test]
fn dataset_errors_are_documented_problems() {
    let s = server();
    let json_ct = Some("application/json");
    let r = s.request("POST", "/v1/datasets", Some("text/plain"), Some(b"x"));
    assert_eq!(r.status, 415);
    assert_eq!(
        s.request("POST", "/v1/datasets", json_ct, Some(b"{"))
            .status,
        400
    );
    let bad = json!({"ts": 0.001, "u": [1, 2, 3], "y": [1, 2], "bogus": 1});
    assert_eq!(s.post("/v1/datasets", &bad).status, 422);
    let big = over_the_limit();
    assert_eq!(
        s.request("POST", "/v1/datasets", json_ct, Some(&big))
            .status,
        413
    );
    assert_eq!(s.get("/v1/datasets?limit=0").status, 422);
    assert_eq!(s.get("/v1/datasets?bogus=1").status, 422);
    let id = s
        .post(
            "/v1/datasets",
            &json!({"ts": 0.001, "u": [0, 1, 2], "y": [0, 1, 2]}),
        )
        .id();
    assert_eq!(s.get(&format!("/v1/datasets/{id}?include=all")).status, 422);
}

#[test]
fn simulations_store_their_signals_and_reject_a_bad_plant() {
    let s = server();
    let sim = s.post("/v1/simulations", &tiny_sim(0.001, 1));
    assert_eq!(sim.status, 201);
    let samples = json!({"reference": {"samples": [0.0, 0.0, 0.001, 0.002]}});
    assert_eq!(s.post("/v1/simulations", &samples).status, 201);
    let bad = json!({"plant": {"m": -1}});
    assert_eq!(s.post("/v1/simulations", &bad).status, 422);
    let d = s.get(&format!("/v1/datasets/{}?include=data", sim.id()));
    assert_eq!(d.status, 200);
    assert!(d.json()["data"]["d"].is_array());
}

#[test]
fn a_finished_ls_job_has_a_result_and_an_event_stream_and_cannot_be_cancelled() {
    let s = server();
    let (_, ls_id) = finished_ls_job(&s);
    assert_eq!(s.get(&format!("/v1/jobs/{ls_id}/result")).status, 200);
    let events = s.get(&format!("/v1/jobs/{ls_id}/events"));
    assert_eq!(events.status, 200);
    assert!(events.text().contains("event: end"));
    assert_eq!(s.delete(&format!("/v1/jobs/{ls_id}")).status, 409);
}

#[test]
fn an_iv_job_from_an_ls_start_reports_every_optional_metric() {
    let s = server();
    let (sim_id, ls_id) = finished_ls_job(&s);
    let iv_req = json!({
        "simulation": tiny_sim(0.001, 2), "criterion": "iv",
        "instruments": {"kind": "reference_lags", "constant": true},
        "init": {"kind": "job", "job_id": ls_id},
        "optimizer": {"max_iterations": 5},
        "test_dataset_id": sim_id,
        "reference_model": {"job_id": ls_id}
    });
    let iv = s.post("/v1/jobs", &iv_req);
    assert_eq!(iv.status, 202);
    let iv_id = iv.id();
    assert_eq!(s.wait_job(&iv_id, LIMIT)["status"], "succeeded");
    let iv_result = s.get(&format!("/v1/jobs/{iv_id}/result"));
    assert_eq!(iv_result.status, 200);
    let m = &iv_result.json()["metrics"];
    for k in [
        "j_iv",
        "test_residual_norm",
        "parameter_distance",
        "tracking_error_norm",
        "w0_31",
    ] {
        assert!(m[k].is_number(), "metric {k} should be set: {m}");
    }
}

#[test]
fn a_learned_model_evaluates_and_feeds_a_simulation_forward() {
    let s = server();
    let (_, ls_id) = finished_ls_job(&s);
    let result = s.get(&format!("/v1/jobs/{ls_id}/result")).json();
    let f = s.post(
        "/v1/models/evaluate",
        &json!({"job_id": ls_id, "r": [0.0, 0.001, 0.002]}),
    );
    assert_eq!(f.status, 200);
    assert_eq!(f.json()["f"].as_array().unwrap().len(), 3);
    let by_model = json!({"model": result["model"], "r": [0.0]});
    assert_eq!(s.post("/v1/models/evaluate", &by_model).status, 200);
    let neither = json!({"r": [0.0]});
    assert_eq!(s.post("/v1/models/evaluate", &neither).status, 422);
    let samples = json!({"samples": [0.0, 0.001, 0.002]});
    let by_job = json!({"feedforward": {"job_id": ls_id}, "reference": samples});
    assert_eq!(s.post("/v1/simulations", &by_job).status, 201);
    let by_model = json!({"feedforward": {"model": result["model"]}, "reference": samples});
    assert_eq!(s.post("/v1/simulations", &by_model).status, 201);
}

#[test]
fn job_errors_are_documented_problems() {
    let s = server();
    assert_eq!(s.request("POST", "/v1/jobs", None, Some(b"{}")).status, 415);
    assert_eq!(s.post("/v1/jobs", &json!({"criterion": "ls"})).status, 422);
    let missing = json!({"dataset_id": "ds_nope", "criterion": "iv"});
    assert_eq!(s.post("/v1/jobs", &missing).status, 422);
    assert_eq!(s.get("/v1/jobs/job_nope").status, 404);
    assert_eq!(s.get("/v1/jobs/job_nope/result").status, 404);
    assert_eq!(s.get("/v1/jobs/job_nope/events").status, 404);
}

#[test]
fn a_running_job_blocks_its_result_and_dataset_until_cancelled() {
    // Whether the job is still queued or already running, the answers are the same.
    let s = server();
    let long_ds = s.post("/v1/simulations", &json!({}));
    assert_eq!(long_ds.status, 201);
    let long_ds = long_ds.id();
    let long = json!({"dataset_id": long_ds, "criterion": "ls", "optimizer": endless_optimizer()});
    let long = s.post("/v1/jobs", &long);
    assert_eq!(long.status, 202);
    let long_id = long.id();
    assert_eq!(s.get(&format!("/v1/jobs/{long_id}/result")).status, 409);
    assert_eq!(s.delete(&format!("/v1/datasets/{long_ds}")).status, 409);
    assert_eq!(s.delete(&format!("/v1/jobs/{long_id}")).status, 202);
    assert_eq!(s.wait_job(&long_id, LIMIT)["status"], "cancelled");
}

#[test]
fn job_listing_pages_with_next_after() {
    let s = server();
    let ds = s.post("/v1/simulations", &tiny_sim(0.0, 1)).id();
    for _ in 0..3 {
        assert_eq!(s.post("/v1/jobs", &small_ls_job(&ds)).status, 202);
    }
    let page = s.get("/v1/jobs?limit=2");
    assert_eq!(page.status, 200);
    assert!(page.json()["next_after"].is_string());
    let page = s.get("/v1/jobs");
    assert_eq!(page.status, 200);
    assert!(page.json()["next_after"].is_null());
}

/// A study of 2 noise levels x 1 realization x 2 criteria on tiny data (5 jobs).
fn small_study() -> Value {
    json!({
        "sigmas": [0.0, 0.001], "realizations": 1, "criteria": ["ls", "iv"], "seed": 3,
        "simulation": {"reference": tiny_reference()},
        "model": {"lags": 2, "hidden": [3]},
        "optimizer": {"max_iterations": 3},
        "phi0_optimizer": {"max_iterations": 10},
        "instruments": {"kind": "reference_lags", "constant": true}
    })
}

#[test]
fn a_small_study_runs_to_its_rows_summary_and_figures() {
    let s = server();
    let r = s.post("/v1/studies", &small_study());
    assert_eq!(r.status, 202);
    let study = r.json();
    let study_id = r.id();
    assert_eq!(
        r.header("location"),
        Some(format!("/v1/studies/{study_id}").as_str())
    );
    assert_eq!(study["progress"]["total"], 5);
    let done = s.wait_study(&study_id, LIMIT);
    assert_eq!(done["status"], "succeeded", "{done}");
    assert_eq!(done["rows"].as_array().unwrap().len(), 4);
    assert_eq!(done["summary"].as_array().unwrap().len(), 2 * 2 * 6);
    for k in [
        "w0_31",
        "parameter_distance",
        "test_residual_norm",
        "iterations",
        "seconds",
    ] {
        assert!(
            done["rows"][3][k].is_number(),
            "row metric {k}: {}",
            done["rows"][3]
        );
    }
    for f in ["parameter", "test_residual", "tracking"] {
        let url = done["figures"][f].as_str().unwrap();
        let svg = s.get(url);
        assert_eq!(svg.status, 200, "{url}");
        assert_eq!(svg.header("content-type"), Some("image/svg+xml"));
        assert!(svg.text().contains("<svg"));
    }
    let nope = format!("/v1/studies/{study_id}/figures/nope.svg");
    assert_eq!(s.get(&nope).status, 404);
    // Cancelling a finished study answers with the study, marked cancelled.
    let cancelled = s.delete(&format!("/v1/studies/{study_id}"));
    assert_eq!(cancelled.status, 202);
    assert_eq!(cancelled.json()["status"], "cancelled");
}

#[test]
fn an_unknown_study_and_its_figures_are_404() {
    let s = server();
    let figure = "/v1/studies/study_nope/figures/parameter.svg";
    assert_eq!(s.get(figure).status, 404);
    assert_eq!(s.get("/v1/studies/study_nope").status, 404);
    assert_eq!(s.delete("/v1/studies/study_nope").status, 404);
}

#[test]
fn study_errors_are_documented_problems() {
    let s = server();
    let ds = s.post("/v1/simulations", &tiny_sim(0.001, 1)).id();
    let ls_id = s.post("/v1/jobs", &small_ls_job(&ds)).id();
    for bad in [
        json!({"bogus": 1}),
        json!({"sigmas": []}),
        json!({"simulation": {"feedforward": {"job_id": ls_id}}}),
        json!({"simulation": {"name": "x"}}),
        json!({"instruments": {"kind": "dataset_output_lags"}}),
        json!({"model": {"input_transform": "derivative"}}),
    ] {
        assert_eq!(s.post("/v1/studies", &bad).status, 422, "{bad}");
    }
    let json_ct = Some("application/json");
    assert_eq!(
        s.request("POST", "/v1/studies", None, Some(b"{}")).status,
        415
    );
    assert_eq!(
        s.request("POST", "/v1/studies", json_ct, Some(b"{")).status,
        400
    );
    let big = over_the_limit();
    assert_eq!(
        s.request("POST", "/v1/studies", json_ct, Some(&big)).status,
        413
    );
}

#[test]
fn unknown_routes_and_methods_and_head_follow_the_global_rules() {
    let s = server();
    assert_eq!(s.get("/v2/nothing").status, 404);
    for (method, path, allowed) in [
        ("PUT", "/v1/jobs", "POST"),
        ("PUT", "/v1/studies", "POST"),
        ("POST", "/v1/studies/study_x", "DELETE"),
        ("DELETE", "/v1/studies/study_x/figures/parameter.svg", "GET"),
    ] {
        let r = s.request(method, path, None, None);
        assert_eq!(r.status, 405, "{method} {path}");
        let allow = r.header("allow").unwrap();
        assert!(allow.contains(allowed), "{method} {path}: Allow: {allow}");
    }
    let head = s.request("HEAD", "/v1/jobs", None, None);
    assert_eq!(head.status, 200);
    assert!(head.body.is_empty());
}

#[test]
fn a_full_queue_refuses_jobs_and_studies_with_retry_after() {
    // One job may be running and two wait; the next is refused...
    let s = TestApp::new().workers(1).max_queue(2).start();
    let long = json!({"simulation": {}, "criterion": "ls", "optimizer": endless_optimizer()});
    let mut refused = None;
    for _ in 0..4 {
        let r = s.post("/v1/jobs", &long);
        if r.status == 429 {
            refused = Some(r);
            break;
        }
        assert_eq!(r.status, 202);
    }
    let refused = refused.expect("the third queued job is refused");
    assert_eq!(refused.header("retry-after"), Some("5"));
    // ...then a two-job study waits for room (429), and one that can never fit is a 422.
    let small = json!({"sigmas": [0.001], "realizations": 1, "criteria": ["ls"]});
    let r = s.post("/v1/studies", &small);
    assert_eq!(r.status, 429);
    assert_eq!(r.header("retry-after"), Some("30"));
    let r = s.post("/v1/studies", &json!({}));
    assert_eq!(r.status, 422);
    let body = r.json();
    assert_eq!(body["errors"][0]["field"], "/realizations", "{body}");
}

#[test]
fn a_token_guards_the_v1_routes_and_leaves_operations_open() {
    let s = TestApp::new().workers(1).token("s3cret").start();
    let r = s.request_with("GET", "/v1/datasets", None, None, None);
    assert_eq!(r.status, 401);
    assert_eq!(r.header("www-authenticate"), Some("Bearer"));
    let events = "/v1/jobs/x/events";
    assert_eq!(
        s.request_with("GET", events, None, None, Some("wrong"))
            .status,
        401
    );
    let r = s.request_with("GET", "/v1/datasets", None, None, Some("s3cret"));
    assert_eq!(r.status, 200);
    let r = s.request_with("GET", "/v1/studies/study_x", None, None, None);
    assert_eq!(r.status, 401);
    assert_eq!(
        s.request_with("PUT", "/v1/studies", None, None, None)
            .status,
        405
    );
    for p in [
        "/healthz",
        "/readyz",
        "/metrics",
        "/openapi.yaml",
        "/problems/unauthorized",
    ] {
        let r = s.request_with("GET", p, None, None, None);
        assert_eq!(r.status, 200, "{p} must stay open");
    }
}

#[test]
fn a_request_timeout_answers_408_with_a_problem() {
    let s = TestApp::new()
        .workers(1)
        .request_timeout(1)
        .max_queue(100000)
        .start();
    // A study of 100 realizations simulates 1101 datasets (about 5 s) before its write, so
    // the 1 s timeout fires first. The harness checks the 408 problem+json body.
    let r = s.post("/v1/studies", &json!({"realizations": 100}));
    assert_eq!(r.status, 408);
    assert_eq!(r.json()["type"], "/problems/timeout");
}
