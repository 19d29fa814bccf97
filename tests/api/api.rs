//! Black-box tests of the HTTP API against a real server process: the README's
//! walkthrough, uploads, cancel, events, restart persistence, limits, auth. (Malformed
//! requests are the corpus of `tests/malformed/`.)

use std::time::Duration;

use crate::common::bodies::{long_job, ls_job, short_sim};
use crate::common::{Server, TestApp};
use serde_json::json;

#[test]
fn walkthrough_from_simulation_to_weights() {
    let s = TestApp::new().workers(2).start();
    assert_eq!(s.get("/healthz").status, 200);
    // 1. A noiseless experiment (the test set) and a noisy one (the training set).
    let clean = s.post("/v1/simulations", &json!({"name": "noiseless"}));
    assert_eq!(clean.status, 201);
    let clean = clean.json();
    assert_eq!(clean["n"], 5435);
    assert_eq!(clean["columns"], json!(["u", "y", "r", "d"]));
    let noisy = s.post(
        "/v1/simulations",
        &json!({"name": "noisy", "seed": 1, "disturbance": {"sigma": 0.005}}),
    );
    assert_eq!(noisy.status, 201);
    assert_eq!(
        noisy.header("location"),
        Some(format!("/v1/datasets/{}", noisy.id()).as_str())
    );
    let noisy = noisy.json();
    // 2. phi0: LS on the noiseless data from random init.
    let phi0 = s.post(
        "/v1/jobs",
        &json!({
            "dataset_id": clean["id"], "criterion": "ls",
            "init": {"kind": "random", "seed": 1}, "optimizer": {"max_iterations": 300}
        }),
    );
    assert_eq!(phi0.status, 202);
    let phi0_id = phi0.id();
    assert_eq!(
        phi0.header("location"),
        Some(format!("/v1/jobs/{phi0_id}").as_str())
    );
    let done = s.wait_job(&phi0_id, Duration::from_secs(120));
    assert_eq!(done["status"], "succeeded", "{done}");
    assert_eq!(done["attempt"], 1);
    // 3. IV and LS on the noisy data, from phi0, tested on the noiseless data.
    let mut metrics = Vec::new();
    for criterion in ["iv", "ls"] {
        let job = s.post(
            "/v1/jobs",
            &json!({
                "dataset_id": noisy["id"], "criterion": criterion,
                "init": {"kind": "job", "job_id": phi0_id},
                "test_dataset_id": clean["id"],
                "reference_model": {"job_id": phi0_id},
                "optimizer": {"max_iterations": 40}
            }),
        );
        assert_eq!(job.status, 202, "{}", job.text());
        let id = job.id();
        let done = s.wait_job(&id, Duration::from_secs(120));
        assert_eq!(done["status"], "succeeded", "{done}");
        assert_eq!(
            done["progress"]["iteration"],
            done["progress"]["max_iterations"].as_u64().unwrap().min(40)
        );
        let result = s.get(&format!("/v1/jobs/{id}/result"));
        assert_eq!(result.status, 200);
        let result = result.json();
        assert_eq!(result["model"]["format"], "ivnn.feedforward.v1");
        assert_eq!(result["model"]["layers"].as_array().unwrap().len(), 3);
        let m = result["metrics"].clone();
        for key in [
            "j_ls",
            "train_residual_rms",
            "j_iv",
            "test_residual_norm",
            "parameter_distance",
            "tracking_error_norm",
            "tracking_error_norm_without_feedforward",
            "w0_31",
        ] {
            assert!(m[key].is_number(), "{key} missing: {m}");
        }
        metrics.push(m);
    }
    // The paper's finding through the API: IV's test residual below LS's.
    assert!(
        metrics[0]["test_residual_norm"].as_f64() < metrics[1]["test_residual_norm"].as_f64(),
        "{metrics:?}"
    );
    // 4. Evaluate the learned feedforward on a new reference.
    let eval = s.post(
        "/v1/models/evaluate",
        &json!({"job_id": phi0_id, "r": [0.0, 0.0, 0.001, 0.003]}),
    );
    assert_eq!(eval.status, 200);
    assert_eq!(eval.json()["f"].as_array().unwrap().len(), 4);
    let listing = s.get("/v1/jobs?limit=2");
    assert_eq!(listing.json()["items"].as_array().unwrap().len(), 2);
    let next = listing.json()["next_after"].as_str().unwrap().to_string();
    let rest = s.get(&format!("/v1/jobs?after={next}")).json();
    assert_eq!(rest["items"].as_array().unwrap().len(), 1);
    assert!(rest["next_after"].is_null());
    let metrics_text = String::from_utf8(s.get("/metrics").body).unwrap();
    assert!(
        metrics_text.contains("ivnn_jobs{state=\"succeeded\"} 3"),
        "{metrics_text}"
    );
    assert!(metrics_text.contains("ivnn_lm_iterations_total"));
    assert!(metrics_text.contains("route=\"/v1/jobs/{id}\""));
}

#[test]
fn uploads_json_and_csv_round_trip_exactly() {
    let s = TestApp::new().start();
    let u: [f64; 4] = [0.1, 1.0 / 3.0, -2.5e-7, 4.0];
    let up = s.post("/v1/datasets", &json!({"ts": 0.001, "u": u, "y": [0.0, 1e-5, 3e-5, 6e-5], "r": [0.0, 0.0, 1e-5, 5e-5], "name": "j"}));
    assert_eq!(up.status, 201);
    let id = up.id();
    let meta = s.get(&format!("/v1/datasets/{id}")).json();
    assert!(meta.get("data").is_none());
    assert_eq!(meta["columns"], json!(["u", "y", "r"]));
    assert_eq!(meta["source"], "upload");
    let full = s.get(&format!("/v1/datasets/{id}?include=data")).json();
    let back: Vec<f64> = serde_json::from_value(full["data"]["u"].clone()).unwrap();
    assert_eq!(
        back.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
        u.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
    );
    // CSV with columns in another order and a time column giving ts.
    let csv = "t,y,u,r\n0,0,1,0\n0.002,0.1,2,0.1\n0.004,0.2,3,0.2\n0.006,0.3,4,0.3\n";
    let up = s.request(
        "POST",
        "/v1/datasets?name=csv",
        Some("text/csv"),
        Some(csv.as_bytes()),
    );
    assert_eq!(up.status, 201, "{}", up.text());
    let m = up.json();
    assert_eq!(m["n"], 4);
    assert!((m["ts"].as_f64().unwrap() - 0.002).abs() < 1e-15);
    assert_eq!(m["columns"], json!(["u", "y", "r"]));
    let data = s
        .get(&format!(
            "/v1/datasets/{}?include=data",
            m["id"].as_str().unwrap()
        ))
        .json();
    assert_eq!(data["data"]["u"], json!([1.0, 2.0, 3.0, 4.0]));
    assert_eq!(data["data"]["y"], json!([0.0, 0.1, 0.2, 0.3]));
    // List, then delete.
    assert_eq!(s.count("/v1/datasets"), 2);
    assert_eq!(s.delete(&format!("/v1/datasets/{id}")).status, 204);
    s.get(&format!("/v1/datasets/{id}"))
        .assert_problem(404, None);
    s.delete(&format!("/v1/datasets/{id}"))
        .assert_problem(404, None);
    assert_eq!(s.count("/v1/datasets"), 1);
}

#[test]
fn cancel_stops_a_running_job_and_events_end_with_the_status() {
    let s = TestApp::new().workers(1).start();
    let ds = s.post("/v1/simulations", &json!({})).id();
    let id = s.post("/v1/jobs", &long_job(&ds)).id();
    // A queued job behind it is cancelled at once.
    let qid = s.post("/v1/jobs", &long_job(&ds)).id();
    s.wait_until(&id, Duration::from_secs(30), |j| {
        j["status"] == "running" && j["progress"]["iteration"].as_u64() > Some(2)
    });
    // Progress moves at least once a second while running.
    let a = s.get(&format!("/v1/jobs/{id}")).json()["progress"]["iteration"]
        .as_u64()
        .unwrap();
    std::thread::sleep(Duration::from_millis(1100));
    let b = s.get(&format!("/v1/jobs/{id}")).json()["progress"]["iteration"]
        .as_u64()
        .unwrap();
    assert!(b > a, "progress did not move: {a} -> {b}");
    // The dataset cannot be deleted while the job needs it.
    s.delete(&format!("/v1/datasets/{ds}"))
        .assert_problem(409, None);
    let c = s.delete(&format!("/v1/jobs/{qid}"));
    assert_eq!(c.status, 202);
    assert_eq!(c.json()["status"], "cancelled");
    let c = s.delete(&format!("/v1/jobs/{id}"));
    assert_eq!(c.status, 202);
    let events = s.events(&format!("/v1/jobs/{id}/events"));
    let (last_name, last) = events.last().unwrap();
    assert_eq!(last_name, "end");
    assert_eq!(last["status"], "cancelled");
    let done = s.wait_job(&id, Duration::from_secs(10));
    assert_eq!(done["status"], "cancelled");
    s.get(&format!("/v1/jobs/{id}/result"))
        .assert_problem(409, None);
    s.delete(&format!("/v1/jobs/{id}"))
        .assert_problem(409, None);
    // A short job's stream: progress events, then the end.
    let ds = s.post("/v1/simulations", &short_sim(0.0, 0)).id();
    let job = s.post("/v1/jobs", &json!({"dataset_id": ds, "criterion": "ls", "optimizer": {"max_iterations": 200, "ftol": 0, "xtol": 0, "gtol": 0}})).id();
    let events = s.events(&format!("/v1/jobs/{job}/events"));
    assert!(events.len() >= 2, "{events:?}");
    assert_eq!(events.last().unwrap().0, "end");
    assert_eq!(events.last().unwrap().1["status"], "succeeded");
}

#[test]
fn a_job_running_when_the_process_died_runs_again_after_restart() {
    let s = TestApp::new().workers(1).start();
    let ds_id = s.post("/v1/simulations", &short_sim(0.002, 4)).id();
    let long = s.post(
        "/v1/jobs",
        &json!({
            "dataset_id": ds_id, "criterion": "ls",
            "optimizer": {"max_iterations": 3000, "ftol": 0, "xtol": 0, "gtol": 0}
        }),
    );
    let queued = s
        .post(
            "/v1/jobs",
            &json!({"dataset_id": ds_id, "criterion": "iv", "optimizer": {"max_iterations": 20}}),
        )
        .id();
    let id = long.id();
    s.wait_until(&id, Duration::from_secs(30), |j| {
        j["status"] == "running" && j["progress"]["iteration"].as_u64() > Some(1)
    });
    let dir = s.kill();
    let s = TestApp::new().workers(1).data_dir(dir).start();
    // Data and jobs survived; the interrupted job runs again as attempt 2.
    assert_eq!(s.get(&format!("/v1/datasets/{ds_id}")).status, 200);
    let done = s.wait_job(&id, Duration::from_secs(300));
    assert_eq!(done["status"], "succeeded", "{done}");
    assert_eq!(done["attempt"], 2);
    let q = s.wait_job(&queued, Duration::from_secs(120));
    assert_eq!(q["status"], "succeeded");
    assert_eq!(q["attempt"], 1);
}

#[test]
fn sigterm_gives_running_jobs_back_to_the_queue() {
    let s = TestApp::new().workers(1).start();
    let ds = s.post("/v1/simulations", &json!({})).id();
    let id = s.post("/v1/jobs", &long_job(&ds)).id();
    s.wait_until(&id, Duration::from_secs(30), |j| j["status"] == "running");
    let (status, dir) = s.terminate();
    assert!(status.success(), "exit status {status:?}");
    let s = TestApp::new().workers(1).data_dir(dir).start();
    let j = s.wait_until(&id, Duration::from_secs(30), |j| j["status"] == "running");
    assert_eq!(j["attempt"], 2);
    s.delete(&format!("/v1/jobs/{id}"));
    assert_eq!(
        s.wait_job(&id, Duration::from_secs(10))["status"],
        "cancelled"
    );
}

/// A server with `--max-queue 1`, one job running and one queued: the next job is refused.
/// Returns the server and the dataset id.
fn full_queue() -> (Server, String) {
    let s = TestApp::new().workers(1).max_queue(1).start();
    let id = s.post("/v1/simulations", &short_sim(0.0, 0)).id();
    let first = s.post("/v1/jobs", &long_job(&id)).id();
    s.wait_until(&first, Duration::from_secs(30), |j| {
        j["status"] == "running"
    });
    assert_eq!(s.post("/v1/jobs", &long_job(&id)).status, 202);
    (s, id)
}

#[test]
fn full_queue_answers_429_with_retry_after() {
    let (s, id) = full_queue();
    let id = id.as_str();
    let third = s.post("/v1/jobs", &long_job(id));
    third.assert_problem(429, None);
    assert!(third.header("retry-after").is_some());
}

#[test]
fn api_token_guards_v1_but_not_health() {
    let s = TestApp::new().token("s3cret").start();
    assert_eq!(
        s.request_with("GET", "/v1/datasets", None, None, None)
            .status,
        401
    );
    s.request_with("GET", "/v1/datasets", None, None, Some("wrong"))
        .assert_problem(401, None);
    assert_eq!(
        s.request_with("GET", "/v1/datasets", None, None, Some("s3cret"))
            .status,
        200
    );
    assert_eq!(
        s.request_with("GET", "/healthz", None, None, None).status,
        200
    );
    assert_eq!(
        s.request_with("GET", "/readyz", None, None, None).status,
        200
    );
    assert_eq!(
        s.request_with("GET", "/metrics", None, None, None).status,
        200
    );
    let spec = s.request_with("GET", "/openapi.yaml", None, None, None);
    assert_eq!(spec.status, 200);
    assert!(spec.text().contains("openapi: 3.1"));
}

#[test]
fn idempotency_key_replays_the_first_response() {
    let s = TestApp::new().start();
    let body =
        json!({"ts": 0.001, "u": [1, 2, 3, 4, 5], "y": [0, 1, 2, 3, 4], "r": [0, 1, 2, 3, 4]})
            .to_string();
    let send = |key: &str, body: &str| {
        s.request_headers(
            "POST",
            "/v1/datasets",
            Some("application/json"),
            Some(body.as_bytes()),
            &[("idempotency-key", key)],
        )
    };
    let first = send("k-1", &body);
    assert_eq!(first.status, 201);
    let again = send("k-1", &body);
    assert_eq!(again.status, 201);
    assert_eq!(again.json()["id"], first.json()["id"]);
    assert_eq!(again.header("location"), first.header("location"));
    assert_eq!(
        s.count("/v1/datasets"),
        1,
        "a replay stored a second dataset"
    );
    let other = json!({"ts": 0.001, "u": [9, 9, 9], "y": [0, 1, 2]}).to_string();
    send("k-1", &other).assert_problem(422, Some("/headers/Idempotency-Key"));
    assert_eq!(send("k-2", &other).status, 201);
    assert_eq!(s.count("/v1/datasets"), 2);
    // Jobs: one job per key.
    let ds = first.id();
    let job = ls_job(&ds, 5).to_string();
    let a = s.request_headers(
        "POST",
        "/v1/jobs",
        Some("application/json"),
        Some(job.as_bytes()),
        &[("idempotency-key", "job-1")],
    );
    let b = s.request_headers(
        "POST",
        "/v1/jobs",
        Some("application/json"),
        Some(job.as_bytes()),
        &[("idempotency-key", "job-1")],
    );
    assert_eq!(a.status, 202);
    assert_eq!(a.json()["id"], b.json()["id"]);
    assert_eq!(s.count("/v1/jobs"), 1);
}

#[test]
fn refuses_a_public_bind_without_a_token() {
    let dir = crate::common::temp_dir();
    let out = TestApp::new()
        .bind("0.0.0.0:0")
        .data_dir(&dir)
        .run_to_exit();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--api-token") && err.contains("--insecure-no-auth"),
        "{err}"
    );
    // The opt-out flag is accepted (here on loopback, where it changes nothing).
    let s = TestApp::new().insecure_no_auth().data_dir(dir).start();
    assert_eq!(s.get("/healthz").status, 200);
}

#[test]
fn a_full_queue_is_not_replayed_for_an_idempotency_key() {
    let (s, id) = full_queue();
    let id = id.as_str();
    let body = long_job(id).to_string();
    let send = || {
        s.request_headers(
            "POST",
            "/v1/jobs",
            Some("application/json"),
            Some(body.as_bytes()),
            &[("idempotency-key", "busy")],
        )
    };
    let busy = send();
    busy.assert_problem(429, None);
    assert!(busy.header("retry-after").is_some());
    // Once there is room, the same key runs the request instead of replaying the 429.
    for j in s.get("/v1/jobs").json()["items"].as_array().unwrap() {
        s.delete(&format!("/v1/jobs/{}", j["id"].as_str().unwrap()));
    }
    assert_eq!(send().status, 202);
}

#[test]
fn a_timed_out_request_stores_nothing() {
    // Creating a study of 100 realizations simulates 1100 datasets: about 5 s of work, so
    // the 1 s request timeout answers 408 first. That 408 must mean "nothing stored": the
    // creation stops and writes none of its datasets or jobs (without the write gate it
    // would finish in the background and leave a study the client was told failed).
    let s = TestApp::new().request_timeout(1).max_queue(100000).start();
    let t0 = std::time::Instant::now();
    let r = s.post("/v1/studies", &json!({"realizations": 100}));
    r.assert_problem(408, None);
    assert!(t0.elapsed() < Duration::from_secs(3), "{:?}", t0.elapsed());
    std::thread::sleep(Duration::from_secs(6));
    assert_eq!(s.count("/v1/datasets"), 0);
    assert_eq!(s.count("/v1/jobs"), 0);
    // A request that starts writing before the deadline is answered with its result.
    let r = s.post(
        "/v1/studies",
        &json!({"realizations": 1, "sigmas": [0.001]}),
    );
    assert_eq!(r.status, 202, "{}", r.json());
}

#[test]
fn a_killed_job_resumes_from_its_checkpoint_and_ends_bit_identical() {
    let app = TestApp::new().workers(1).checkpoint_seconds(0);
    let s = app.clone().start();
    let ds_id = s
        .post(
            "/v1/simulations",
            &json!({"disturbance": {"sigma": 0.002}, "seed": 3}),
        )
        .id();
    let spec = json!({
        "dataset_id": ds_id, "criterion": "iv",
        "optimizer": {"max_iterations": 600, "ftol": 0, "xtol": 0, "gtol": 0}
    });
    // The uninterrupted run.
    let whole_id = s.post("/v1/jobs", &spec).id();
    let whole = s.wait_job(&whole_id, Duration::from_secs(120));
    assert_eq!(whole["status"], "succeeded", "{whole}");
    let whole = s.get(&format!("/v1/jobs/{whole_id}/result")).json();
    // The same job, killed mid-run and restarted on the same folder.
    let id = s.post("/v1/jobs", &spec).id();
    let seen = s.wait_until(&id, Duration::from_secs(60), |j| {
        j["progress"]["iteration"].as_u64() > Some(150)
    });
    let seen = seen["progress"]["iteration"].as_u64().unwrap();
    let dir = s.kill();
    let s = app.data_dir(dir).start();
    // It continues where it was (not from iteration 0)...
    // (The claim shows iteration 0 until the worker has loaded the checkpoint and reported.)
    let resumed = s.wait_until(&id, Duration::from_secs(30), |j| {
        j["attempt"] == 2
            && (j["progress"]["iteration"].as_u64() > Some(0) || j["status"] == "succeeded")
    });
    let at = resumed["progress"]["iteration"].as_u64().unwrap();
    assert!(at + 1 >= seen, "resumed at {at}, killed after {seen}");
    // ...and ends exactly where the uninterrupted run ended.
    let done = s.wait_job(&id, Duration::from_secs(120));
    assert_eq!(done["status"], "succeeded", "{done}");
    let got = s.get(&format!("/v1/jobs/{id}/result")).json();
    assert_eq!(got["model"], whole["model"]);
    for key in [
        "iterations",
        "termination",
        "cost_final",
        "cost_history",
        "j_iv",
    ] {
        assert_eq!(got["metrics"][key], whole["metrics"][key], "{key}");
    }
}
