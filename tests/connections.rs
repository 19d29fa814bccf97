//! Connection-level protections against a real server process: a client that trickles its
//! headers is cut off, connections beyond `--max-connections` wait for a free slot, and
//! SIGTERM ends the process within `--shutdown-grace` even while an iteration is running.

mod common;

use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

use common::Server;
use serde_json::json;

fn connect(s: &Server) -> TcpStream {
    let addr = s.base.strip_prefix("http://").unwrap();
    let c = TcpStream::connect(addr).unwrap();
    c.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    c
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
    let s = Server::start(&["--header-read-timeout", "1"]);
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
    let s = Server::start(&["--header-read-timeout", "1"]);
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
    let s = Server::start(&["--max-connections", "2", "--header-read-timeout", "2"]);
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
    let s = Server::start(&["--workers", "1", "--shutdown-grace", "1"]);
    let ds = s.post(
        "/v1/simulations",
        &json!({"reference": {"segments": [{"dwell": 50.0}, {"move": 0.1}, {"dwell": 50.0}]}}),
    );
    assert_eq!(ds.status, 201, "{}", ds.json());
    let ds = ds.json();
    let job = s.post(
        "/v1/jobs",
        &json!({
            "dataset_id": ds["id"], "criterion": "ls",
            "model": {"hidden": [48, 48]},
            "optimizer": {"max_iterations": 1000, "ftol": 0, "xtol": 0, "gtol": 0}
        }),
    );
    assert_eq!(job.status, 202, "{}", job.json());
    let id = job.json()["id"].as_str().unwrap().to_string();
    s.wait_until(&id, Duration::from_secs(30), |j| j["status"] == "running");
    std::thread::sleep(Duration::from_millis(500));
    let t0 = Instant::now();
    let (status, dir) = s.terminate();
    let took = t0.elapsed();
    assert!(status.success(), "exit status {status:?}");
    assert!(
        took < Duration::from_secs(4),
        "exited {took:?} after SIGTERM"
    );
    // Not lost, not failed: it is queued again and runs as attempt 2.
    let s = Server::start_in(&dir, &["--workers", "1"]);
    let j = s.wait_until(&id, Duration::from_secs(30), |j| j["status"] == "running");
    assert_eq!(j["attempt"], 2, "{j}");
    s.delete(&format!("/v1/jobs/{id}"));
}
