//! Datasets of several experiments through the HTTP API: JSON and CSV uploads, simulated
//! repetitions, the 422s that name the field, jobs that train on them and averaging.

use std::time::Duration;

use crate::common::TestApp;
use crate::common::bodies::tiny_sim;
use serde_json::{Value, json};

fn floats(v: &Value) -> Vec<f64> {
    serde_json::from_value(v.clone()).unwrap()
}

#[test]
fn uploads_of_several_experiments_are_checked_and_concatenated() {
    let s = TestApp::new().workers(1).start();
    let ex = |n: usize, off: f64| {
        let u: Vec<f64> = (0..n).map(|k| off + k as f64).collect();
        json!({"u": u, "y": u, "r": u})
    };
    let up = s.post(
        "/v1/datasets",
        &json!({"ts": 0.001, "name": "two", "experiments": [ex(5, 0.0), ex(4, 100.0)]}),
    );
    assert_eq!(up.status, 201, "{}", up.text());
    let m = up.json();
    assert_eq!(m["n"], 9);
    assert_eq!(m["experiments"], 2);
    assert_eq!(m["experiment_samples"], json!([5, 4]));
    let full = s
        .get(&format!(
            "/v1/datasets/{}?include=data",
            m["id"].as_str().unwrap()
        ))
        .json();
    assert_eq!(full["experiment_samples"], json!([5, 4]));
    assert_eq!(
        floats(&full["data"]["u"]),
        vec![0.0, 1.0, 2.0, 3.0, 4.0, 100.0, 101.0, 102.0, 103.0]
    );
    // Every experiment needs the columns of the first, and enough samples.
    let mut bad = ex(4, 0.0);
    bad.as_object_mut().unwrap().remove("r");
    s.post(
        "/v1/datasets",
        &json!({"ts": 0.001, "experiments": [ex(5, 0.0), ex(5, 0.0), ex(5, 0.0), bad]}),
    )
    .assert_problem(422, Some("/experiments/3/r"));
    let mut short = ex(4, 0.0);
    short["y"] = json!([1.0, 2.0]);
    s.post(
        "/v1/datasets",
        &json!({"ts": 0.001, "experiments": [ex(5, 0.0), short]}),
    )
    .assert_problem(422, Some("/experiments/1/y"));
    s.post("/v1/datasets", &json!({"ts": 0.001, "experiments": []}))
        .assert_problem(422, Some("/experiments"));
    s.post(
        "/v1/datasets",
        &json!({"ts": 0.001, "u": [1, 2, 3], "experiments": [ex(5, 0.0)]}),
    )
    .assert_problem(422, Some("/experiments"));
    // CSV: an experiment column in contiguous blocks; each block restarts its clock.
    let csv = "experiment,t,u,y\nA,0,1,0\nA,0.002,2,0.1\nA,0.004,3,0.2\nB,0,4,0.3\nB,0.002,5,0.4\nB,0.004,6,0.5\n";
    let up = s.request(
        "POST",
        "/v1/datasets",
        Some("text/csv"),
        Some(csv.as_bytes()),
    );
    assert_eq!(up.status, 201, "{}", up.text());
    let m = up.json();
    assert_eq!(m["experiment_samples"], json!([3, 3]));
    assert_eq!(m["columns"], json!(["u", "y"]));
    assert!((m["ts"].as_f64().unwrap() - 0.002).abs() < 1e-15);
    let broken = "experiment,u,y\nA,1,0\nA,2,0\nB,3,0\nB,3,0\nA,4,0\nA,4,0\n";
    let r = s.request(
        "POST",
        "/v1/datasets?ts=0.001",
        Some("text/csv"),
        Some(broken.as_bytes()),
    );
    r.assert_problem(422, Some("/experiment/4"));
}

#[test]
fn repetitions_share_the_reference_with_independent_noise() {
    let s = TestApp::new().workers(1).start();
    let mut body = tiny_sim(0.005, 7);
    let one = s.post("/v1/simulations", &body).json();
    body["repetitions"] = json!(3);
    let three = s.post("/v1/simulations", &body);
    assert_eq!(three.status, 201, "{}", three.text());
    let three = three.json();
    let n = one["n"].as_u64().unwrap() as usize;
    assert_eq!(three["n"].as_u64().unwrap() as usize, 3 * n);
    assert_eq!(three["experiments"], 3);
    assert_eq!(three["experiment_samples"], json!([n, n, n]));
    let data = |m: &Value| {
        s.get(&format!(
            "/v1/datasets/{}?include=data",
            m["id"].as_str().unwrap()
        ))
        .json()["data"]
            .clone()
    };
    let (d1, d3) = (data(&one), data(&three));
    let (y1, y3, r3) = (floats(&d1["y"]), floats(&d3["y"]), floats(&d3["r"]));
    // Repetition 0 is the plain simulation with the same seed; the others differ only by
    // the noise (the same reference, each from rest).
    assert_eq!(&y3[..n], &y1[..]);
    assert_eq!(&r3[..n], &r3[n..2 * n]);
    assert_eq!(&r3[..n], &r3[2 * n..]);
    assert_ne!(&y3[n..2 * n], &y3[..n]);
    assert_ne!(&y3[2 * n..], &y3[n..2 * n]);
    body["repetitions"] = json!(0);
    s.post("/v1/simulations", &body)
        .assert_problem(422, Some("/repetitions"));

    // A job trains on all repetitions; its tracking replays the reference once, so it
    // equals that of the one-experiment dataset without feedforward.
    let job = |dataset: &Value, extra: Value| {
        let mut j = json!({
            "dataset_id": dataset["id"], "criterion": "ls",
            "model": {"lags": 2, "hidden": [3]},
            "init": {"kind": "random", "seed": 1},
            "optimizer": {"max_iterations": 5},
            "test_dataset_id": three["id"],
        });
        for (k, v) in extra.as_object().unwrap() {
            j[k] = v.clone();
        }
        j
    };
    let run = |body: Value| {
        let r = s.post("/v1/jobs", &body);
        assert_eq!(r.status, 202, "{}", r.text());
        let done = s.wait_job(&r.id(), Duration::from_secs(120));
        assert_eq!(done["status"], "succeeded", "{done}");
        s.get(&format!("/v1/jobs/{}/result", r.id())).json()["metrics"].clone()
    };
    let m3 = run(job(&three, json!({})));
    let m1 = run(job(&one, json!({})));
    assert_eq!(
        m3["tracking_error_norm_without_feedforward"],
        m1["tracking_error_norm_without_feedforward"]
    );
    let avg = run(job(&three, json!({"preprocess": "average"})));
    assert!(avg["test_residual_norm"].as_f64().unwrap().is_finite());
    // Averaging and cross-experiment instruments need repetitions of one reference.
    s.post("/v1/jobs", &job(&one, json!({"preprocess": "average"})))
        .assert_problem(422, Some("/preprocess"));
    let cross = json!({"criterion": "iv", "instruments": {"kind": "cross_experiment"}});
    s.post("/v1/jobs", &job(&one, cross.clone()))
        .assert_problem(422, Some("/instruments/kind"));
    let ivm = run(job(&three, cross));
    assert!(ivm["test_residual_norm"].as_f64().unwrap().is_finite());
}
