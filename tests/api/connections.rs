//! Connection-level protections against a real server process: a client that trickles its
//! headers is cut off, connections beyond `--max-connections` wait for a free slot, and
//! SIGTERM ends the process within `--shutdown-grace` even while an iteration is running.

use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

use crate::common::{Server, TestApp};
use serde_json::json;

fn connect(s: &Server) -> TcpStream {
    let addr = s.base.strip_prefix("http://").unwrap();
    let c = TcpStream::connect(addr).unwrap();
    c.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    c
}

/// Sends SIGTERM; asserts a clean exit within `limit`; returns the data folder.
fn terminate_within(s: Server, limit: Duration) -> std::path::PathBuf {
    let t0 = Instant::now();
    let (status, dir) = s.terminate();
    let took = t0.elapsed();
    assert!(status.success(), "exit status {status:?}");
    assert!(took < limit, "exited {took:?} after SIGTERM");
    dir
}

/// Reads until the server closes the connection; returns what it sent and when it closed.
fn read_to_close(mut c: TcpStream, since: Instant) -> (Vec<u8>, Duration) {
    let mut got = Vec::new();
    let mut buf = [0u8; 4096];
    loop {
        match c.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => got.extend_from_slice(&buf[..n]),
            Err(e) if e.kind() == std::io::ErrorKind::ConnectionReset => break,
            Err(e) => panic!("the server kept the connection open: {e}"),
        }
    }
    (got, since.elapsed())
}

#[test]
fn a_client_trickling_its_headers_is_disconnected() {
    let s = TestApp::new().header_read_timeout(1).start();
    let mut c = connect(&s);
    let t0 = Instant::now();
    c.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\n")
        .unwrap();
    // One more header line half a second later, then nothing: headers never end.
    std::thread::sleep(Duration::from_millis(500));
    c.write_all(b"X-Slow: 1\r\n").unwrap();
    let (got, after) = read_to_close(c, t0);
    assert!(
        after >= Duration::from_millis(900) && after < Duration::from_secs(5),
        "closed after {after:?}"
    );
    // Nothing was served on it (hyper may answer 408 before closing; never a 200).
    let text = String::from_utf8_lossy(&got);
    assert!(!text.contains(" 200 "), "{text}");
    // The server serves everyone else meanwhile and after.
    assert_eq!(s.get("/healthz").status, 200);
}

#[test]
fn an_idle_connection_is_closed_and_a_prompt_one_is_served() {
    let s = TestApp::new().header_read_timeout(1).start();
    let idle = connect(&s);
    let (_, after) = read_to_close(idle, Instant::now());
    assert!(after < Duration::from_secs(5), "idle for {after:?}");
    let mut c = connect(&s);
    c.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
        .unwrap();
    let (got, _) = read_to_close(c, Instant::now());
    let text = String::from_utf8_lossy(&got);
    assert!(text.starts_with("HTTP/1.1 200"), "{text}");
}

#[test]
fn connections_beyond_the_cap_wait_for_a_free_slot() {
    let s = TestApp::new()
        .max_connections(2)
        .header_read_timeout(2)
        .start();
    // Two silent clients take both slots until their header deadline (2 s) closes them.
    let a = connect(&s);
    let b = connect(&s);
    std::thread::sleep(Duration::from_millis(200));
    let t0 = Instant::now();
    let r = s.get("/healthz");
    let waited = t0.elapsed();
    assert_eq!(r.status, 200);
    assert!(
        waited >= Duration::from_millis(1200),
        "served after {waited:?} although both slots were taken"
    );
    drop((a, b));
}

#[test]
fn sigterm_ends_within_the_grace_period_mid_iteration_and_keeps_the_job() {
    // 100 s of data (1e5 samples) and a 48x48 network: one LM iteration takes many
    // seconds on one core, far longer than the 1 s grace period.
    let s = TestApp::new().workers(1).shutdown_grace(1).start();
    let ds = s.post(
        "/v1/simulations",
        &json!({"reference": {"segments": [{"dwell": 50.0}, {"move": 0.1}, {"dwell": 50.0}]}}),
    );
    assert_eq!(ds.status, 201, "{}", ds.json());
    let ds = ds.id();
    let job = s.post(
        "/v1/jobs",
        &json!({
            "dataset_id": ds, "criterion": "ls",
            "model": {"hidden": [48, 48]},
            "optimizer": {"max_iterations": 1000, "ftol": 0, "xtol": 0, "gtol": 0}
        }),
    );
    assert_eq!(job.status, 202, "{}", job.json());
    let id = job.id();
    s.wait_until(&id, Duration::from_secs(30), |j| j["status"] == "running");
    std::thread::sleep(Duration::from_millis(500));
    let dir = terminate_within(s, Duration::from_secs(4));
    // Not lost, not failed: it is queued again and runs as attempt 2.
    let s = TestApp::new().workers(1).data_dir(dir).start();
    let j = s.wait_until(&id, Duration::from_secs(30), |j| j["status"] == "running");
    assert_eq!(j["attempt"], 2, "{j}");
    s.delete(&format!("/v1/jobs/{id}"));
}

/// Writes a request line, headers and `body` on a raw connection.
fn send_raw(c: &mut TcpStream, head: &str, body: &[u8]) {
    c.write_all(head.as_bytes()).unwrap();
    c.write_all(body).unwrap();
}

#[test]
fn a_body_trickled_under_an_idempotency_key_is_cut_off_by_the_request_timeout() {
    let s = TestApp::new().request_timeout(2).start();
    let mut c = connect(&s);
    let t0 = Instant::now();
    send_raw(
        &mut c,
        "POST /v1/simulations HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nIdempotency-Key: slow-1\r\nContent-Length: 1000\r\n\r\n",
        b"{\"seed\": ",
    );
    // One byte every half second: the body would take minutes.
    let writer = {
        let mut w = c.try_clone().unwrap();
        std::thread::spawn(move || {
            for _ in 0..40 {
                std::thread::sleep(Duration::from_millis(500));
                if w.write_all(b"1").is_err() {
                    break;
                }
            }
        })
    };
    let (got, after) = read_to_close(c, t0);
    let text = String::from_utf8_lossy(&got);
    assert!(text.starts_with("HTTP/1.1 408"), "{text}");
    assert!(after < Duration::from_secs(6), "answered after {after:?}");
    writer.join().unwrap();
    // The key was not kept: the same key with a whole body runs now.
    let r = s.request_headers(
        "POST",
        "/v1/simulations",
        Some("application/json"),
        Some(br#"{"seed": 1}"#),
        &[("idempotency-key", "slow-1")],
    );
    assert_eq!(r.status, 201, "{}", r.json());
}

#[test]
fn a_keyed_request_whose_client_went_away_frees_its_key_and_stores_nothing() {
    let s = TestApp::new().max_queue(100000).start();
    // About 5 s of simulation before anything would be written.
    let body = br#"{"realizations": 100}"#;
    let mut c = connect(&s);
    send_raw(
        &mut c,
        &format!(
            "POST /v1/studies HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nIdempotency-Key: gone-1\r\nContent-Length: {}\r\n\r\n",
            body.len()
        ),
        body,
    );
    std::thread::sleep(Duration::from_millis(500));
    drop(c);
    // The retry is told to wait while the abandoned work winds down, then runs afresh.
    let t0 = Instant::now();
    let mut statuses = Vec::new();
    let r = loop {
        let r = s.request_headers(
            "POST",
            "/v1/studies",
            Some("application/json"),
            Some(body),
            &[("idempotency-key", "gone-1")],
        );
        statuses.push(r.status);
        if r.status != 409 || t0.elapsed() > Duration::from_secs(30) {
            break r;
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    assert_eq!(r.status, 202, "statuses {statuses:?}: {}", r.json());
    assert_eq!(r.header("retry-after"), None);
    // Exactly one study's data was stored (the retry's: 1 + 11 x 100 datasets).
    assert_eq!(s.count("/v1/datasets"), 1101);
}

#[test]
fn sigterm_cuts_off_a_long_request_within_the_grace_period_and_it_stores_nothing() {
    let s = TestApp::new().shutdown_grace(1).max_queue(100000).start();
    let base = s.base.clone();
    let client = std::thread::spawn(move || {
        let agent: ureq::Agent = ureq::Agent::config_builder()
            .http_status_as_error(false)
            .build()
            .into();
        // About 7 s of simulation before its write.
        agent
            .post(&format!("{base}/v1/studies"))
            .content_type("application/json")
            .send(r#"{"realizations": 150}"#)
            .map(|r| r.status().as_u16())
    });
    std::thread::sleep(Duration::from_millis(1500));
    let dir = terminate_within(s, Duration::from_secs(4));
    // The client saw its connection end without an answer of success.
    let answer = client.join().unwrap();
    assert!(!matches!(answer, Ok(202)), "{answer:?}");
    let s = TestApp::new().data_dir(dir).start();
    assert_eq!(s.count("/v1/datasets"), 0);
    assert_eq!(s.count("/v1/jobs"), 0);
}
