//! Black-box test support: a real `ivnn` server process on an ephemeral port with a
//! temporary data folder, and a small HTTP client whose every response is checked against
//! `openapi/openapi.yaml`.

#![allow(dead_code)]

pub mod openapi;

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

/// A running server.
pub struct Server {
    child: Child,
    /// `http://127.0.0.1:PORT`.
    pub base: String,
    /// Its data folder.
    pub data_dir: PathBuf,
    args: Vec<String>,
    agent: ureq::Agent,
    token: Option<String>,
}

/// A response as the tests see it.
#[derive(Debug)]
pub struct Resp {
    /// HTTP status.
    pub status: u16,
    /// Content-Type, if any.
    pub content_type: Option<String>,
    /// Location, if any.
    pub location: Option<String>,
    /// Retry-After, if any.
    pub retry_after: Option<String>,
    /// Raw body.
    pub body: Vec<u8>,
}

impl Resp {
    /// The body as JSON.
    pub fn json(&self) -> Value {
        serde_json::from_slice(&self.body).unwrap_or_else(|e| {
            panic!(
                "body is not JSON ({e}): {}",
                String::from_utf8_lossy(&self.body)
            )
        })
    }

    /// Asserts a problem+json answer with this status whose field list names `field`.
    pub fn assert_problem(&self, status: u16, field: Option<&str>) {
        assert_eq!(
            self.status,
            status,
            "body: {}",
            String::from_utf8_lossy(&self.body)
        );
        assert_eq!(
            self.content_type.as_deref(),
            Some("application/problem+json")
        );
        let v = self.json();
        assert_eq!(v["status"], status);
        if let Some(f) = field {
            let fields: Vec<&str> = v["errors"]
                .as_array()
                .map(|a| a.iter().filter_map(|e| e["field"].as_str()).collect())
                .unwrap_or_default();
            assert!(
                fields.contains(&f),
                "expected field {f}, got {fields:?}: {v}"
            );
        }
    }
}

fn temp_dir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("ivnn-test-{}-{}", std::process::id(), uuid_like()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn uuid_like() -> String {
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos();
    format!("{t:x}-{}", N.fetch_add(1, Ordering::Relaxed))
}

impl Server {
    /// Starts a server with a fresh data folder and extra flags.
    pub fn start(extra: &[&str]) -> Server {
        Self::start_in(&temp_dir(), extra)
    }

    /// Starts a server on an existing data folder.
    pub fn start_in(dir: &Path, extra: &[&str]) -> Server {
        let mut args: Vec<String> = vec![
            "--bind".into(),
            "127.0.0.1:0".into(),
            "--data-dir".into(),
            dir.display().to_string(),
        ];
        args.extend(extra.iter().map(|s| s.to_string()));
        let mut child = Command::new(env!("CARGO_BIN_EXE_ivnn"))
            .args(&args)
            .env("RUST_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start ivnn");
        let stdout = child.stdout.take().unwrap();
        let mut line = String::new();
        BufReader::new(stdout).read_line(&mut line).unwrap();
        let base = line
            .trim()
            .strip_prefix("ivnn listening on ")
            .unwrap_or_else(|| panic!("unexpected first line {line:?}"))
            .to_string();
        let agent: ureq::Agent = ureq::Agent::config_builder()
            .http_status_as_error(false)
            .timeout_global(Some(Duration::from_secs(120)))
            .build()
            .into();
        let token = extra
            .iter()
            .position(|a| *a == "--api-token")
            .map(|i| extra[i + 1].to_string());
        Server {
            child,
            base,
            data_dir: dir.to_path_buf(),
            args,
            agent,
            token,
        }
    }

    /// Sends a request, checks the response against the OpenAPI document, returns it.
    pub fn request(
        &self,
        method: &str,
        path: &str,
        content_type: Option<&str>,
        body: Option<&[u8]>,
    ) -> Resp {
        self.request_with(method, path, content_type, body, self.token.as_deref())
    }

    /// As [`Server::request`] with extra headers.
    pub fn request_headers(
        &self,
        method: &str,
        path: &str,
        content_type: Option<&str>,
        body: Option<&[u8]>,
        headers: &[(&str, &str)],
    ) -> Resp {
        self.send(
            method,
            path,
            content_type,
            body,
            self.token.as_deref(),
            headers,
        )
    }

    /// As [`Server::request`] with an explicit bearer token (or none).
    pub fn request_with(
        &self,
        method: &str,
        path: &str,
        content_type: Option<&str>,
        body: Option<&[u8]>,
        token: Option<&str>,
    ) -> Resp {
        self.send(method, path, content_type, body, token, &[])
    }

    fn send(
        &self,
        method: &str,
        path: &str,
        content_type: Option<&str>,
        body: Option<&[u8]>,
        token: Option<&str>,
        headers: &[(&str, &str)],
    ) -> Resp {
        let url = format!("{}{}", self.base, path);
        let mut builder = ureq::http::Request::builder().method(method).uri(&url);
        if let Some(ct) = content_type {
            builder = builder.header("content-type", ct);
        }
        if let Some(t) = token {
            builder = builder.header("authorization", format!("Bearer {t}"));
        }
        for (k, v) in headers {
            builder = builder.header(*k, *v);
        }
        let req = builder
            .body(body.map(<[u8]>::to_vec).unwrap_or_default())
            .unwrap();
        let mut resp = self
            .agent
            .run(req)
            .unwrap_or_else(|e| panic!("{method} {path}: {e}"));
        let header = |n: &str| {
            resp.headers()
                .get(n)
                .and_then(|v| v.to_str().ok())
                .map(str::to_string)
        };
        let content_type = header("content-type");
        let location = header("location");
        let retry_after = header("retry-after");
        let status = resp.status().as_u16();
        let body = resp
            .body_mut()
            .with_config()
            .limit(512 * 1024 * 1024)
            .read_to_vec()
            .unwrap();
        openapi::check_response(method, path, status, content_type.as_deref(), &body);
        Resp {
            status,
            content_type,
            location,
            retry_after,
            body,
        }
    }

    /// GET.
    pub fn get(&self, path: &str) -> Resp {
        self.request("GET", path, None, None)
    }

    /// POST JSON.
    pub fn post(&self, path: &str, body: &Value) -> Resp {
        self.request(
            "POST",
            path,
            Some("application/json"),
            Some(body.to_string().as_bytes()),
        )
    }

    /// DELETE.
    pub fn delete(&self, path: &str) -> Resp {
        self.request("DELETE", path, None, None)
    }

    /// Polls a job until it reaches a final state (or panics after `limit`).
    pub fn wait_job(&self, id: &str, limit: Duration) -> Value {
        let start = Instant::now();
        loop {
            let j = self.get(&format!("/v1/jobs/{id}")).json();
            if ["succeeded", "failed", "cancelled"].contains(&j["status"].as_str().unwrap()) {
                return j;
            }
            assert!(start.elapsed() < limit, "job {id} did not finish: {j}");
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// Polls a job until `pred` holds.
    pub fn wait_until(&self, id: &str, limit: Duration, pred: impl Fn(&Value) -> bool) -> Value {
        let start = Instant::now();
        loop {
            let j = self.get(&format!("/v1/jobs/{id}")).json();
            if pred(&j) {
                return j;
            }
            assert!(
                start.elapsed() < limit,
                "condition not reached for job {id}: {j}"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Reads a Server-Sent Events stream to its end: (event name, data JSON) pairs.
    pub fn events(&self, path: &str) -> Vec<(String, Value)> {
        let url = format!("{}{}", self.base, path);
        let mut req = self.agent.get(&url);
        if let Some(t) = &self.token {
            req = req.header("authorization", format!("Bearer {t}"));
        }
        let mut resp = req.call().unwrap();
        assert_eq!(resp.status().as_u16(), 200);
        let ct = resp
            .headers()
            .get("content-type")
            .unwrap()
            .to_str()
            .unwrap()
            .to_string();
        assert!(ct.starts_with("text/event-stream"), "{ct}");
        let mut text = String::new();
        resp.body_mut()
            .as_reader()
            .read_to_string(&mut text)
            .unwrap();
        let mut out = Vec::new();
        for block in text.split("\n\n") {
            let mut name = String::from("message");
            let mut data = String::new();
            for line in block.lines() {
                if let Some(v) = line.strip_prefix("event: ") {
                    name = v.to_string();
                } else if let Some(v) = line.strip_prefix("data: ") {
                    data.push_str(v);
                }
            }
            if !data.is_empty() {
                out.push((name, serde_json::from_str(&data).unwrap()));
            }
        }
        out
    }

    /// Kills the process with SIGKILL (no cleanup at all).
    pub fn kill(mut self) -> PathBuf {
        self.child.kill().ok();
        self.child.wait().ok();
        std::mem::take(&mut self.data_dir)
    }

    /// Sends SIGTERM and waits for the process to exit; returns its exit status and folder.
    pub fn terminate(mut self) -> (std::process::ExitStatus, PathBuf) {
        let pid = self.child.id().to_string();
        Command::new("kill").args(["-TERM", &pid]).status().unwrap();
        let status = self.child.wait().unwrap();
        (status, std::mem::take(&mut self.data_dir))
    }

    /// The flags it was started with.
    pub fn args(&self) -> &[String] {
        &self.args
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.child.kill().ok();
        self.child.wait().ok();
        if !self.data_dir.as_os_str().is_empty() {
            std::fs::remove_dir_all(&self.data_dir).ok();
        }
    }
}
