//! Physics-guided models and `criterion: "auto"` through the HTTP API: a noisy single
//! experiment, auto against LS from the same random init, the v2 model document, the
//! evaluate endpoint and a job started from the auto job's model.

use std::time::Duration;

use crate::common::TestApp;
use serde_json::{Value, json};

fn result(s: &crate::common::Server, body: &Value) -> Value {
    let job = s.post("/v1/jobs", body);
    assert_eq!(job.status, 202, "{}", job.text());
    let id = job.id();
    let done = s.wait_job(&id, Duration::from_secs(300));
    assert_eq!(done["status"], "succeeded", "{done}");
    let mut r = s.get(&format!("/v1/jobs/{id}/result")).json();
    r["id"] = id.into();
    r
}

#[test]
fn auto_tracks_far_better_than_ls_on_one_noisy_experiment() {
    let s = TestApp::new().workers(2).start();
    let clean = s
        .post("/v1/simulations", &json!({"name": "noiseless"}))
        .json();
    let noisy = s
        .post(
            "/v1/simulations",
            &json!({"name": "noisy", "seed": 1, "disturbance": {"sigma": 0.005}}),
        )
        .json();
    let job = |criterion: &str| {
        json!({
            "dataset_id": noisy["id"], "criterion": criterion,
            "init": {"kind": "random", "seed": 1},
            "test_dataset_id": clean["id"],
            "optimizer": {"max_iterations": 300}
        })
    };
    let ls = result(&s, &job("ls"));
    let auto = result(&s, &job("auto"));
    let track = |r: &Value| r["metrics"]["tracking_error_norm"].as_f64().unwrap();
    let test = |r: &Value| r["metrics"]["test_residual_norm"].as_f64().unwrap();
    eprintln!(
        "LS: tracking {:.3e} m, test {:.3e} N; auto: tracking {:.3e} m, test {:.3e} N",
        track(&ls),
        test(&ls),
        track(&auto),
        test(&auto)
    );
    assert_eq!(ls["model"]["format"], "ivnn.feedforward.v1");
    assert!(ls["metrics"].get("method").is_none());
    // Measured (seed 1, 300 iterations): LS 0.153 m / 0.0548 N, auto 2.0e-4 m / 7.5e-3 N
    // (about 750x in tracking); asserted with a 10x margin.
    assert!(
        track(&auto) * 10.0 < track(&ls),
        "{} vs {}",
        track(&auto),
        track(&ls)
    );
    assert!(test(&auto) < test(&ls));
    // The v2 document and the record of what auto did.
    let model = &auto["model"];
    assert_eq!(model["format"], "ivnn.feedforward.v2");
    assert_eq!(model["physics"]["basis"], json!(["d2x", "dx", "sign_dx"]));
    let mass = model["physics"]["weights"][0].as_f64().unwrap();
    assert!((mass - 5.0).abs() < 0.05, "mass {mass}");
    let method = &auto["metrics"]["method"];
    let steps: Vec<&str> = method["steps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["step"].as_str().unwrap())
        .collect();
    assert_eq!(
        steps,
        [
            "eps_scan",
            "physics_closed_form",
            "noise_variance",
            "joint_lm"
        ]
    );
    assert_eq!(method["steps"][1]["criterion"], "iv");
    // The noise bound is the closed-form fit's SSE per residual row (N^2).
    let (sse, s2) = (&method["steps"][1]["cost"], &method["steps"][2]["cost"]);
    let rows = noisy["n"].as_f64().unwrap() - 2.0;
    assert!((sse.as_f64().unwrap() / rows - s2.as_f64().unwrap()).abs() < 1e-15);
    assert!(!method["limitations"].as_array().unwrap().is_empty());
    assert_eq!(auto["metrics"]["criterion"], "auto");
    // Evaluate works on the v2 model, by job and by document, and adds the physics.
    let r: Vec<f64> = (0..200).map(|k| 0.1 * (k as f64 * 0.01).sin()).collect();
    let by_job = s.post(
        "/v1/models/evaluate",
        &json!({"job_id": auto["id"], "r": r}),
    );
    assert_eq!(by_job.status, 200, "{}", by_job.text());
    let by_doc = s.post("/v1/models/evaluate", &json!({"model": model, "r": r}));
    assert_eq!(by_doc.status, 200, "{}", by_doc.text());
    assert_eq!(by_job.json(), by_doc.json());
    // A job can start from the auto job's physics-guided model (plain LS, few iterations).
    let next = result(
        &s,
        &json!({
            "dataset_id": noisy["id"], "criterion": "ls",
            "init": {"kind": "job", "job_id": auto["id"]},
            "regularization": {"orthogonal": 1.0, "ridge": 1e-4},
            "optimizer": {"max_iterations": 5}
        }),
    );
    assert_eq!(next["model"]["format"], "ivnn.feedforward.v2");
    assert_eq!(next["metrics"]["method"]["steps"][0]["step"], "joint_lm");
}

/// The closed-form physical model alone (`model.physics.network: false`) through the API:
/// no LM iteration, a v2 document whose network output layer is zero, theta by the closed
/// form asked for; and the field errors of the two new physics fields.
#[test]
fn the_closed_form_physical_model_alone_is_a_job() {
    let s = TestApp::new().workers(1).start();
    let noisy = s
        .post(
            "/v1/simulations",
            &json!({"name": "noisy", "seed": 2, "disturbance": {"sigma": 0.005}}),
        )
        .json();
    let job = |closed_form: &str, criterion: &str| {
        json!({
            "dataset_id": noisy["id"], "criterion": criterion,
            "model": {"physics": {"basis": ["d2x", "dx", "sign_dx"],
                                  "closed_form": closed_form, "network": false}},
        })
    };
    let iv = result(&s, &job("iv", "ls"));
    assert_eq!(iv["metrics"]["iterations"], 0);
    let model = &iv["model"];
    assert_eq!(model["format"], "ivnn.feedforward.v2");
    let mass = model["physics"]["weights"][0].as_f64().unwrap();
    assert!((mass - 5.0).abs() < 0.05, "mass {mass}");
    let last = model["layers"].as_array().unwrap().last().unwrap().clone();
    let zero = |v: &Value| {
        v.as_array()
            .unwrap()
            .iter()
            .all(|w| w.as_f64() == Some(0.0))
    };
    assert!(
        last["weights"].as_array().unwrap().iter().all(zero),
        "{last}"
    );
    assert!(zero(&last["bias"]), "{last}");
    let steps = &iv["metrics"]["method"]["steps"];
    assert_eq!(steps[1]["step"], "physics_closed_form");
    assert_eq!(steps[1]["criterion"], "iv");
    let ls = result(&s, &job("ls", "ls"));
    assert_eq!(ls["metrics"]["method"]["steps"][1]["criterion"], "ls");
    assert_ne!(
        ls["model"]["physics"]["weights"],
        model["physics"]["weights"]
    );

    // network: false trains no network: only criterion ls describes it.
    s.post("/v1/jobs", &job("iv", "auto"))
        .assert_problem(422, Some("/model/physics/network"));
    // iv needs r: a dataset uploaded without it is refused at the field.
    let n = 400;
    let y: Vec<f64> = (0..n).map(|k| 1e-3 * (k as f64 * 0.02).sin()).collect();
    let u: Vec<f64> = (0..n).map(|k| (k as f64 * 0.02).cos()).collect();
    let bare = s
        .post(
            "/v1/datasets",
            &json!({"ts": 0.001, "u": u, "y": y, "name": "bare"}),
        )
        .json();
    let mut body = job("iv", "ls");
    body["dataset_id"] = bare["id"].clone();
    s.post("/v1/jobs", &body)
        .assert_problem(422, Some("/model/physics/closed_form"));
    body["model"]["physics"]["closed_form"] = "ls".into();
    let fine = s.post("/v1/jobs", &body);
    assert_eq!(fine.status, 202, "{}", fine.text());
}
