//! The Monte-Carlo study end to end over HTTP (rows, summaries, figures), its survival of a
//! restart, and reproducibility: the same seed gives the same rows, over HTTP and in-process.

use std::time::Duration;

use crate::common::TestApp;
use crate::common::bodies::{endless_optimizer, short_reference};
use ivnn::study::{StudySpec, reproduce};
use serde_json::{Value, json};

/// How long a study may take to finish.
const STUDY_LIMIT: Duration = Duration::from_secs(300);

fn small_study() -> Value {
    json!({
        "sigmas": [0.0, 0.005],
        "realizations": 2,
        "criteria": ["ls", "iv"],
        "seed": 1,
        "simulation": {"reference": short_reference()},
        "optimizer": {"max_iterations": 15},
        "phi0_optimizer": {"max_iterations": 150}
    })
}

#[test]
fn small_study_over_http_survives_a_restart_and_matches_in_process() {
    let s = TestApp::new().workers(2).start();
    let resp = s.post("/v1/studies", &small_study());
    assert_eq!(resp.status, 202, "{}", resp.text());
    let id = resp.id();
    assert_eq!(
        resp.header("location"),
        Some(format!("/v1/studies/{id}").as_str())
    );
    assert_eq!(resp.json()["progress"]["total"], 9);
    // Kill the server while the study runs; a new process finishes it.
    std::thread::sleep(Duration::from_millis(400));
    let dir = s.kill();
    let s = TestApp::new().workers(2).data_dir(dir).start();
    let v = s.wait_study(&id, STUDY_LIMIT);
    assert_eq!(v["status"], "succeeded", "{v}");
    assert_eq!(v["progress"]["done"], 9);
    let rows = v["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 8);
    for r in rows {
        assert_eq!(r["status"], "succeeded");
        for key in [
            "w0_31",
            "parameter_distance",
            "test_residual_norm",
            "tracking_error_norm",
            "iterations",
        ] {
            assert!(r[key].is_number(), "{key}: {r}");
        }
    }
    let summary = v["summary"].as_array().unwrap();
    assert_eq!(summary.len(), 2 * 2 * 6);
    assert!(summary.iter().all(|m| m["n"] == 2));
    // Figures: well-formed SVG with one marker per run (+1 in the legend).
    for (name, url) in v["figures"].as_object().unwrap() {
        let f = s.get(url.as_str().unwrap());
        assert_eq!(f.status, 200, "{name}");
        assert_eq!(f.header("content-type"), Some("image/svg+xml"));
        let svg = String::from_utf8(f.body).unwrap();
        assert!(
            svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"),
            "{name}"
        );
        assert_eq!(svg.matches("<circle").count(), 4 + 1, "{name}: IV markers");
        assert_eq!(svg.matches("<polygon").count(), 4 + 1, "{name}: LS markers");
        assert!(svg.contains("noise standard deviation σ [N]"));
        // phi0's value of each quantity is drawn as a reference line.
        assert!(svg.contains("noiseless fit φ0"), "{name}");
    }
    s.get(&format!("/v1/studies/{id}/figures/nope.svg"))
        .assert_problem(404, None);
    s.get("/v1/studies/study_nope").assert_problem(404, None);
    s.post("/v1/studies", &json!({"sigmas": []}))
        .assert_problem(422, Some("/sigmas"));
    s.post("/v1/studies", &json!({"realizations": 0}))
        .assert_problem(422, Some("/realizations"));
    s.post("/v1/studies", &json!({"sigmas": [-1.0]}))
        .assert_problem(422, Some("/sigmas/0"));

    // The same study in-process: the same numbers.
    let spec: StudySpec = serde_json::from_value(small_study()).unwrap();
    let local = reproduce::run(&spec, 2, |_, _| {}).unwrap();
    let again = reproduce::run(&spec, 1, |_, _| {}).unwrap();
    // The same numbers but the wall time of each run.
    let timeless = |rows: &[ivnn::study::Row]| -> Vec<ivnn::study::Row> {
        let mut rows = rows.to_vec();
        rows.iter_mut().for_each(|r| r.seconds = None);
        rows
    };
    assert_eq!(
        timeless(&local.rows),
        timeless(&again.rows),
        "same seed, different rows"
    );
    for (http, mine) in rows.iter().zip(&local.rows) {
        assert_eq!(http["sigma"].as_f64().unwrap(), mine.sigma);
        assert_eq!(http["criterion"].as_str().unwrap(), mine.criterion.as_str());
        assert_eq!(http["w0_31"].as_f64(), mine.w0_31, "{http}");
        assert_eq!(http["test_residual_norm"].as_f64(), mine.test_residual_norm);
        assert_eq!(
            http["iterations"].as_u64().map(|i| i as usize),
            mine.iterations
        );
    }
}

#[test]
fn cancelling_a_study_cancels_its_jobs() {
    let s = TestApp::new().workers(1).start();
    let mut spec = small_study();
    spec["phi0_optimizer"] = endless_optimizer();
    let v = s.post("/v1/studies", &spec).json();
    let id = v["id"].as_str().unwrap();
    let phi0 = v["phi0_job_id"].as_str().unwrap();
    s.wait_until(phi0, Duration::from_secs(30), |j| j["status"] == "running");
    let c = s.delete(&format!("/v1/studies/{id}"));
    assert_eq!(c.status, 202);
    let v = s.wait_study(id, STUDY_LIMIT);
    assert_eq!(v["status"], "cancelled");
    assert_eq!(
        s.wait_job(phi0, Duration::from_secs(10))["status"],
        "cancelled"
    );
    assert!(
        v["rows"]
            .as_array()
            .unwrap()
            .iter()
            .all(|r| r["status"] == "cancelled")
    );
}

/// When phi0 succeeds, every idle worker starts one of the runs that waited for it at once,
/// not only the worker that trained phi0: the other is woken by phi0's end instead of
/// waiting for its next one-second poll. The runs are made longer than the bound checked,
/// so the worker that trained phi0 cannot have started the second run itself in time.
#[test]
fn as_soon_as_phi0_succeeds_both_workers_train_its_runs() {
    let s = TestApp::new().workers(2).start();
    let mut study = small_study();
    study["optimizer"] = endless_optimizer();
    study["optimizer"]["max_iterations"] = json!(300);
    let id = s.post("/v1/studies", &study).id();
    let v = s.wait_study(&id, STUDY_LIMIT);
    assert_eq!(v["status"], "succeeded", "{v}");
    let job = |id: &Value| s.get(&format!("/v1/jobs/{}", id.as_str().unwrap())).json();
    let ms = |j: &Value, k: &str| {
        let t = chrono::DateTime::parse_from_rfc3339(j[k].as_str().unwrap()).unwrap();
        t.timestamp_millis()
    };
    let ended = ms(&job(&v["phi0_job_id"]), "finished_at");
    let mut runs: Vec<(i64, i64)> = v["rows"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            let j = job(&r["job_id"]);
            (ms(&j, "started_at") - ended, ms(&j, "finished_at") - ended)
        })
        .collect();
    runs.sort();
    eprintln!(
        "the first runs' (start, end) in ms after phi0's end: {:?}",
        &runs[..3]
    );
    assert!(runs[0].0 >= 0, "runs wait for phi0: {runs:?}");
    assert!(runs[0].1 > 250, "a run outlasts the bound: {runs:?}");
    assert!(runs[1].0 < 250, "the second run started at once: {runs:?}");
}

/// The practical study: no phi0 to start from, two repetitions per dataset, the estimators
/// that need no phi0.
fn practical_study() -> Value {
    json!({
        "sigmas": [0.005],
        "realizations": 1,
        "repetitions": 2,
        "start": "random",
        "criteria": ["ls", "ls_averaged", "iv_cross", "auto", "physics_iv"],
        "seed": 3,
        "simulation": {"reference": short_reference()},
        "optimizer": {"max_iterations": 12},
        "phi0_optimizer": {"max_iterations": 100}
    })
}

#[test]
fn a_practical_study_over_http_trains_repetitions_from_scratch_as_in_process() {
    let s = TestApp::new().workers(2).start();
    for (body, field) in [
        (json!({"criteria": ["iv_cross"]}), "/criteria/0"),
        (json!({"criteria": ["ls", "ls_averaged"]}), "/criteria/1"),
        (json!({"repetitions": 0}), "/repetitions"),
        (json!({"repetitions": 65}), "/repetitions"),
        (json!({"start": "phi1"}), "/start"),
        (json!({"criteria": ["physics"]}), "/criteria/0"),
    ] {
        s.post("/v1/studies", &body)
            .assert_problem(422, Some(field));
    }
    let resp = s.post("/v1/studies", &practical_study());
    assert_eq!(resp.status, 202, "{}", resp.text());
    let id = resp.id();
    let v = s.wait_study(&id, STUDY_LIMIT);
    assert_eq!(v["status"], "succeeded", "{v}");
    assert_eq!(v["spec"]["start"], "random");
    assert_eq!(v["spec"]["repetitions"], 2);
    let rows = v["rows"].as_array().unwrap();
    let names: Vec<&str> = rows
        .iter()
        .map(|r| r["criterion"].as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        ["ls", "ls_averaged", "iv_cross", "auto", "physics_iv"]
    );
    // Each run trained on both repetitions (its start is checked by study::tests).
    for r in rows {
        let job = s
            .get(&format!("/v1/jobs/{}", r["job_id"].as_str().unwrap()))
            .json();
        let ds = s.get(&format!(
            "/v1/datasets/{}",
            job["dataset_id"].as_str().unwrap()
        ));
        assert_eq!(ds.json()["experiments"], 2, "{}", ds.text());
        assert!(r["seconds"].as_f64().unwrap() > 0.0, "{r}");
    }
    let auto = s.get(&format!(
        "/v1/jobs/{}/result",
        rows[3]["job_id"].as_str().unwrap()
    ));
    let steps: Vec<String> = auto.json()["metrics"]["method"]["steps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|st| st["step"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(
        steps.first().map(String::as_str),
        Some("average"),
        "{steps:?}"
    );
    // The physical model alone: closed form by IV, no LM iteration.
    assert_eq!(rows[4]["iterations"], 0, "{}", rows[4]);

    // In-process, the same jobs through the same pipeline: the same numbers.
    let spec: StudySpec = serde_json::from_value(practical_study()).unwrap();
    let local = reproduce::run(&spec, 2, |_, _| {}).unwrap();
    for (http, mine) in rows.iter().zip(&local.rows) {
        assert_eq!(http["criterion"].as_str().unwrap(), mine.criterion.as_str());
        assert_eq!(
            http["test_residual_norm"].as_f64(),
            mine.test_residual_norm,
            "{http}"
        );
        assert_eq!(
            http["tracking_error_norm"].as_f64(),
            mine.tracking_error_norm
        );
        assert_eq!(
            http["iterations"].as_u64().map(|i| i as usize),
            mine.iterations
        );
    }
}
