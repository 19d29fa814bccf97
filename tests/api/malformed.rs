//! A corpus of malformed requests (`tests/malformed/*.json`): each must get its 4xx as
//! problem+json naming the field, and none may store anything.
//!
//! A case file holds one request and what it must get:
//! - `method`, `path`, `content_type` (or null) and `body`: the request. `body` is a string,
//!   or, for a body too long to write out, a list of parts `{"text": ..., "repeat": n}`
//!   (`repeat` defaults to 1) sent one after the other.
//! - `status`: the answer's status; `field`: a JSON pointer its `errors` must name (null:
//!   no field is required).
//! - `server_flags` (optional): the flags the server runs with, beyond `--workers 1`;
//!   cases with the same flags share one server.
//! - `setup` (optional): requests that create the datasets a case refers to, sent first;
//!   each must succeed. Each has a `name`, and `${name}` in the case's path or body stands
//!   for the `id` its answer gave.

use std::collections::BTreeMap;

use crate::common::{Resp, Server, TestApp};
use serde::Deserialize;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Case {
    method: String,
    path: String,
    content_type: Option<String>,
    body: Body,
    status: u16,
    field: Option<String>,
    #[serde(default)]
    server_flags: Vec<String>,
    #[serde(default)]
    setup: Vec<Step>,
}

#[derive(Deserialize)]
#[serde(untagged)]
enum Body {
    Text(String),
    Parts(Vec<Part>),
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Part {
    text: String,
    #[serde(default = "once")]
    repeat: usize,
}

fn once() -> usize {
    1
}

/// A request a case needs answered first (it creates what the case refers to).
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Step {
    name: String,
    method: String,
    path: String,
    content_type: Option<String>,
    body: String,
}

/// Replaces every `${name}` by the id the setup step `name` created.
fn substitute(text: &str, ids: &BTreeMap<String, String>) -> String {
    ids.iter().fold(text.to_string(), |t, (name, id)| {
        t.replace(&format!("${{{name}}}"), id)
    })
}

impl Body {
    fn bytes(&self, ids: &BTreeMap<String, String>) -> Vec<u8> {
        match self {
            Body::Text(t) => substitute(t, ids).into_bytes(),
            Body::Parts(parts) => parts
                .iter()
                .map(|p| substitute(&p.text, ids).repeat(p.repeat))
                .collect::<String>()
                .into_bytes(),
        }
    }
}

/// The corpus, sorted by file name.
fn corpus() -> Vec<(String, Case)> {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/malformed");
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    files
        .iter()
        .map(|f| {
            let name = f.file_name().unwrap().to_string_lossy().into_owned();
            let case = serde_json::from_slice(&std::fs::read(f).unwrap())
                .unwrap_or_else(|e| panic!("{name}: not a corpus case: {e}"));
            (name, case)
        })
        .collect()
}

/// What the store holds: (datasets, jobs).
fn stored(s: &Server) -> (usize, usize) {
    (s.count("/v1/datasets"), s.count("/v1/jobs"))
}

/// Sends a case's setup requests; returns the ids they created, by step name.
fn set_up(s: &Server, name: &str, steps: &[Step]) -> BTreeMap<String, String> {
    let mut ids = BTreeMap::new();
    for step in steps {
        let body = substitute(&step.body, &ids);
        let r = s.request(
            &step.method,
            &substitute(&step.path, &ids),
            step.content_type.as_deref(),
            Some(body.as_bytes()),
        );
        assert!(
            (200..300).contains(&r.status),
            "{name}: setup step {} got {}: {}",
            step.name,
            r.status,
            r.text()
        );
        ids.insert(step.name.clone(), r.id());
    }
    ids
}

/// The answer must be the case's 4xx, as problem+json naming its field.
fn check(name: &str, case: &Case, resp: &Resp) {
    assert!(resp.status < 500, "{name}: server error {}", resp.status);
    if resp.status != case.status || resp.header("content-type") != Some("application/problem+json")
    {
        panic!(
            "{name}: got {} {:?}: {}",
            resp.status,
            resp.header("content-type"),
            resp.text()
        );
    }
    if let Some(f) = &case.field {
        let fields = resp.problem_fields();
        assert!(
            fields.contains(f),
            "{name}: expected field {f}, got {fields:?}: {}",
            resp.text()
        );
    }
    resp.assert_problem(case.status, case.field.as_deref());
}

#[test]
fn every_malformed_request_gets_a_clear_4xx_and_stores_nothing() {
    let cases = corpus();
    assert!(cases.len() >= 20, "corpus has {} requests", cases.len());
    let mut by_flags: BTreeMap<Vec<String>, Vec<(String, Case)>> = BTreeMap::new();
    for (name, case) in cases {
        by_flags
            .entry(case.server_flags.clone())
            .or_default()
            .push((name, case));
    }
    for (flags, cases) in &by_flags {
        let s = TestApp::new().workers(1).flags(flags).start();
        for (name, case) in cases {
            let ids = set_up(&s, name, &case.setup);
            let before = stored(&s);
            let body = case.body.bytes(&ids);
            let body = (!body.is_empty() || case.method != "GET").then_some(body.as_slice());
            let path = substitute(&case.path, &ids);
            let resp = s.request(&case.method, &path, case.content_type.as_deref(), body);
            check(name, case, &resp);
            assert_eq!(
                stored(&s),
                before,
                "{name}: a rejected request stored something"
            );
        }
        // Nothing was written later either: only the setup steps' datasets (one each) are there.
        let setups = cases.iter().map(|(_, c)| c.setup.len()).sum::<usize>();
        assert_eq!(stored(&s), (setups, 0), "server {flags:?}");
    }
}
