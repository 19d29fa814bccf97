//! A job's figures (`GET /v1/jobs/{id}/figures/{convergence,fit,tracking}.svg`), linked
//! from its result: SVG for a succeeded job, `tracking.svg` only for simulated datasets,
//! `409` for a job that has not succeeded, `404` for unknown names and jobs.

use std::time::Duration;

use crate::common::bodies::{long_job, small_ls_job, tiny_sim};
use crate::common::{Server, TestApp};
use serde_json::{Value, json};

const LIMIT: Duration = Duration::from_secs(120);

fn succeeded(s: &Server, body: &Value) -> (String, Value) {
    let r = s.post("/v1/jobs", body);
    assert_eq!(r.status, 202, "{}", r.text());
    let id = r.id();
    assert_eq!(s.wait_job(&id, LIMIT)["status"], "succeeded");
    let result = s.get(&format!("/v1/jobs/{id}/result"));
    assert_eq!(result.status, 200);
    (id, result.json())
}

fn svg(s: &Server, url: &str) -> String {
    let r = s.get(url);
    assert_eq!(r.status, 200, "{url}: {}", r.text());
    assert_eq!(r.header("content-type"), Some("image/svg+xml"));
    let text = r.text();
    assert!(
        text.starts_with("<svg") && text.trim_end().ends_with("</svg>"),
        "{url}"
    );
    text
}

#[test]
fn a_simulated_job_links_three_figures_that_draw() {
    let s = TestApp::new().workers(1).start();
    let sim = s.post("/v1/simulations", &tiny_sim(0.001, 1)).id();
    let (id, result) = succeeded(&s, &small_ls_job(&sim));
    let figures = &result["figures"];
    let base = format!("/v1/jobs/{id}/figures");
    assert_eq!(
        figures,
        &json!({
            "convergence": format!("{base}/convergence.svg"),
            "fit": format!("{base}/fit.svg"),
            "tracking": format!("{base}/tracking.svg"),
        })
    );
    let iterations = result["metrics"]["iterations"].as_u64().unwrap();
    let conv = svg(&s, figures["convergence"].as_str().unwrap());
    assert!(conv.contains(&format!("{iterations} iterations")), "{conv}");
    // One point per iteration plus the start: the polyline has that many vertices.
    // (the series' polyline in its colour; the legend's sample has two points).
    let line = conv
        .split("<polyline")
        .filter(|p| p.contains("stroke=\"#1F77B4\""))
        .filter_map(|p| p.split("points=\"").nth(1)?.split('"').next())
        .max_by_key(|p| p.len())
        .unwrap();
    assert_eq!(
        line.split_whitespace().count() as u64,
        iterations + 1,
        "{line}"
    );
    let fit = svg(&s, figures["fit"].as_str().unwrap());
    assert!(fit.contains("Residual u − F(y)") && fit.contains("F(y) (model)"));
    let tracking = svg(&s, figures["tracking"].as_str().unwrap());
    assert!(
        tracking.contains("without feedforward")
            && tracking.contains("with the learned feedforward")
    );
    // Unknown names are 404 problems, whatever the job.
    for bad in ["nope.svg", "convergence.png", "convergence"] {
        s.get(&format!("{base}/{bad}")).assert_problem(404, None);
    }
    s.get("/v1/jobs/job_nope/figures/fit.svg")
        .assert_problem(404, None);
}

#[test]
fn an_uploaded_dataset_has_no_tracking_figure_and_an_unfinished_job_no_figures() {
    let s = TestApp::new().workers(1).start();
    // The signals of a simulation, uploaded: no recorded closed loop.
    let sim = s.post("/v1/simulations", &tiny_sim(0.001, 3)).id();
    let detail = s.get(&format!("/v1/datasets/{sim}?include=data"));
    assert_eq!(detail.status, 200);
    let cols = detail.json()["data"].clone();
    let up = s.post(
        "/v1/datasets",
        &json!({"ts": 0.001, "u": cols["u"], "y": cols["y"], "name": "uploaded"}),
    );
    assert_eq!(up.status, 201, "{}", up.text());
    let (id, result) = succeeded(&s, &small_ls_job(&up.id()));
    assert!(
        result["figures"].get("tracking").is_none(),
        "{}",
        result["figures"]
    );
    svg(&s, result["figures"]["fit"].as_str().unwrap());
    let r = s.get(&format!("/v1/jobs/{id}/figures/tracking.svg"));
    r.assert_problem(404, None);
    assert!(
        r.json()["detail"]
            .as_str()
            .unwrap()
            .contains("not simulated")
    );
    // A running job has no figures yet: 409 for every name, 404 still for unknown ones.
    let running = s.post("/v1/jobs", &long_job(&sim)).id();
    for f in ["convergence", "fit", "tracking"] {
        s.get(&format!("/v1/jobs/{running}/figures/{f}.svg"))
            .assert_problem(409, None);
    }
    s.get(&format!("/v1/jobs/{running}/figures/other.svg"))
        .assert_problem(404, None);
    assert_eq!(s.delete(&format!("/v1/jobs/{running}")).status, 202);
}
