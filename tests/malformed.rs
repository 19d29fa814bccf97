//! A corpus of malformed requests (`tests/malformed/*.json`): each must get its 4xx as
//! problem+json naming the field, and none may store anything.

mod common;

use serde::Deserialize;

#[derive(Deserialize)]
struct Case {
    method: String,
    path: String,
    content_type: Option<String>,
    body: String,
    status: u16,
    field: Option<String>,
}

#[test]
fn every_malformed_request_gets_a_clear_4xx_and_stores_nothing() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/malformed");
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    assert!(files.len() >= 20, "corpus has {} requests", files.len());
    let s = common::Server::start(&["--workers", "1"]);
    for f in &files {
        let case: Case = serde_json::from_slice(&std::fs::read(f).unwrap()).unwrap();
        let body = (!case.body.is_empty() || case.method != "GET").then_some(case.body.as_bytes());
        let resp = s.request(&case.method, &case.path, case.content_type.as_deref(), body);
        let name = f.file_name().unwrap().to_string_lossy();
        assert!(resp.status < 500, "{name}: server error {}", resp.status);
        if resp.status != case.status
            || resp.content_type.as_deref() != Some("application/problem+json")
        {
            panic!(
                "{name}: got {} {:?}: {}",
                resp.status,
                resp.content_type,
                String::from_utf8_lossy(&resp.body)
            );
        }
        resp.assert_problem(case.status, case.field.as_deref());
    }
    let datasets = s.get("/v1/datasets").json();
    let jobs = s.get("/v1/jobs").json();
    assert!(
        datasets["items"].as_array().unwrap().is_empty(),
        "{datasets}"
    );
    assert!(jobs["items"].as_array().unwrap().is_empty(), "{jobs}");
}
