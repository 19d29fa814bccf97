//! Black-box test support: a real `ivnn` server process on an ephemeral port with a
//! temporary data folder ([`TestApp`] builds one, [`Server`] talks to it), and a small HTTP
//! client whose every response is checked against `openapi/openapi.yaml` (status, media
//! type, body schema and required headers). Request bodies the suites share are in
//! [`bodies`].

pub mod bodies;
pub mod openapi;

use std::fmt::Display;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;
use ureq::http::HeaderMap;

/// A fresh, empty folder under the system's temporary directory, unique to this process
/// and call (the time in it keeps a reused process id from meeting a stale folder).
pub fn temp_dir() -> PathBuf {
    use std::sync::atomic::{AtomicU64, Ordering};
    static N: AtomicU64 = AtomicU64::new(0);
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos();
    let n = N.fetch_add(1, Ordering::Relaxed);
    let d = std::env::temp_dir().join(format!("ivnn-test-{}-{t:x}-{n}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// How to start a server: its command-line flags, data folder and token, set one by one,
/// then [`TestApp::start`]. Without [`TestApp::data_dir`] the server gets a fresh
/// [`temp_dir`], removed when the [`Server`] is dropped.
#[derive(Debug, Clone, Default)]
pub struct TestApp {
    bind: Option<String>,
    data_dir: Option<PathBuf>,
    token: Option<String>,
    flags: Vec<String>,
    postgres: Option<Postgres>,
}

/// Where a server on PostgreSQL keeps its tables: the database and the schema.
#[derive(Debug, Clone)]
struct Postgres {
    url: String,
    /// A schema shared by several servers (the caller drops it), or `None`: one named
    /// after the data folder, dropped with it.
    shared: Option<String>,
}

/// The PostgreSQL the tests may use (`IVNN_TEST_DATABASE_URL`), if any.
pub fn test_database_url() -> Option<String> {
    std::env::var("IVNN_TEST_DATABASE_URL")
        .ok()
        .filter(|u| !u.is_empty())
}

/// The test database's URL, or `None` after printing that `test` is skipped.
pub fn postgres_or_skip(test: &str) -> Option<String> {
    let url = test_database_url();
    if url.is_none() {
        eprintln!("skipped {test}: IVNN_TEST_DATABASE_URL is not set (no PostgreSQL)");
    }
    url
}

/// A fresh schema name for tests (lowercase, a valid `--database-schema`).
pub fn fresh_schema() -> String {
    format!("ivnn_test_{}", uuid::Uuid::new_v4().simple())
}

/// The schema a server on PostgreSQL gets for its data folder: the same folder, the same
/// schema, so a restart on the folder finds its data.
fn schema_of(dir: &Path) -> String {
    use sha2::Digest;
    let h = sha2::Sha256::digest(dir.display().to_string().as_bytes());
    let hex: String = h[..12].iter().map(|b| format!("{b:02x}")).collect();
    format!("ivnn_test_{hex}")
}

/// Drops a schema and everything in it (test clean-up; errors ignored).
pub fn drop_schema(url: &str, schema: &str) {
    if let Ok(mut c) = postgres::Client::connect(url, postgres::NoTls) {
        let _ = c.batch_execute(&format!("DROP SCHEMA IF EXISTS \"{schema}\" CASCADE"));
    }
}

impl TestApp {
    /// The binary's defaults, on `127.0.0.1:0` and a fresh folder; on PostgreSQL (a schema
    /// of its own) instead of SQLite when `IVNN_TEST_STORE=postgres` and
    /// `IVNN_TEST_DATABASE_URL` are set, so a suite runs unchanged on either store.
    pub fn new() -> TestApp {
        let app = TestApp::default();
        match (
            std::env::var("IVNN_TEST_STORE").as_deref(),
            test_database_url(),
        ) {
            (Ok("postgres"), Some(url)) => app.postgres(&url),
            (Ok("postgres"), None) => {
                panic!("IVNN_TEST_STORE=postgres needs IVNN_TEST_DATABASE_URL")
            }
            _ => app,
        }
    }

    /// Runs on PostgreSQL at `url`, in a schema named after the data folder (dropped when
    /// the [`Server`] that owns the folder is dropped).
    pub fn postgres(mut self, url: &str) -> TestApp {
        self.postgres = Some(Postgres {
            url: url.to_string(),
            shared: None,
        });
        self
    }

    /// Runs on PostgreSQL at `url` in `schema`, which several servers may share (the
    /// caller drops it with [`drop_schema`]).
    pub fn shared_postgres(mut self, url: &str, schema: &str) -> TestApp {
        self.postgres = Some(Postgres {
            url: url.to_string(),
            shared: Some(schema.to_string()),
        });
        self
    }

    /// `--instance-name`.
    pub fn instance(self, name: &str) -> TestApp {
        self.flag("--instance-name", name)
    }

    /// `--lease-seconds`: how long a job is held without renewal.
    pub fn lease_seconds(self, seconds: u64) -> TestApp {
        self.flag("--lease-seconds", seconds)
    }

    /// Any flag with a value (`--name value`); the named setters below cover most.
    pub fn flag(mut self, name: &str, value: impl Display) -> TestApp {
        self.flags.push(name.to_string());
        self.flags.push(value.to_string());
        self
    }

    /// Flags given as a list of words (`["--max-queue", "2"]`), as a corpus file lists them.
    pub fn flags<S: AsRef<str>>(mut self, words: &[S]) -> TestApp {
        self.flags
            .extend(words.iter().map(|w| w.as_ref().to_string()));
        self
    }

    /// `--workers`: training worker threads.
    pub fn workers(self, n: usize) -> TestApp {
        self.flag("--workers", n)
    }

    /// `--api-token`: every `/v1` request must carry it; the [`Server`] sends it by default.
    pub fn token(mut self, token: &str) -> TestApp {
        self.token = Some(token.to_string());
        self.flag("--api-token", token)
    }

    /// `--max-queue`: most queued jobs before submissions answer 429.
    pub fn max_queue(self, n: usize) -> TestApp {
        self.flag("--max-queue", n)
    }

    /// `--max-body-bytes`: the largest request body, bytes.
    pub fn max_body_bytes(self, n: usize) -> TestApp {
        self.flag("--max-body-bytes", n)
    }

    /// `--request-timeout`: seconds before a request is answered 408.
    pub fn request_timeout(self, seconds: u64) -> TestApp {
        self.flag("--request-timeout", seconds)
    }

    /// `--header-read-timeout`: seconds a client has to send its headers.
    pub fn header_read_timeout(self, seconds: u64) -> TestApp {
        self.flag("--header-read-timeout", seconds)
    }

    /// `--max-connections`: connections served at once.
    pub fn max_connections(self, n: usize) -> TestApp {
        self.flag("--max-connections", n)
    }

    /// `--shutdown-grace`: seconds from SIGTERM to exit at the latest.
    pub fn shutdown_grace(self, seconds: u64) -> TestApp {
        self.flag("--shutdown-grace", seconds)
    }

    /// `--checkpoint-seconds`: seconds between two saves of a running job's state.
    pub fn checkpoint_seconds(self, seconds: u64) -> TestApp {
        self.flag("--checkpoint-seconds", seconds)
    }

    /// `--insecure-no-auth`: allows a public bind without a token.
    pub fn insecure_no_auth(mut self) -> TestApp {
        self.flags.push("--insecure-no-auth".into());
        self
    }

    /// `--bind` (default `127.0.0.1:0`, an ephemeral loopback port).
    pub fn bind(mut self, addr: &str) -> TestApp {
        self.bind = Some(addr.to_string());
        self
    }

    /// Runs on an existing folder (a restart after [`Server::kill`] or
    /// [`Server::terminate`]); the [`Server`] removes it when dropped.
    pub fn data_dir(mut self, dir: impl Into<PathBuf>) -> TestApp {
        self.data_dir = Some(dir.into());
        self
    }

    fn command(&self, dir: &Path) -> Command {
        let mut args: Vec<String> = vec![
            "--bind".into(),
            self.bind.clone().unwrap_or_else(|| "127.0.0.1:0".into()),
            "--data-dir".into(),
            dir.display().to_string(),
        ];
        if let Some(pg) = &self.postgres {
            let schema = pg.shared.clone().unwrap_or_else(|| schema_of(dir));
            args.extend(["--database-url".into(), pg.url.clone()]);
            if pg.shared.is_none() {
                // A stable name per folder, as a restarted instance keeps its name: it then
                // takes its own running jobs back at once, as on SQLite.
                args.extend(["--instance-name".into(), schema.clone()]);
            }
            args.extend(["--database-schema".into(), schema]);
        }
        args.extend(self.flags.iter().cloned());
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_ivnn"));
        cmd.args(&args).env("RUST_LOG", "warn");
        cmd
    }

    /// Runs a server that is expected to refuse to start; returns how it exited.
    pub fn run_to_exit(self) -> Output {
        let dir = self.data_dir.clone().unwrap_or_else(temp_dir);
        self.command(&dir).output().expect("run ivnn")
    }

    /// Starts the server and waits for its `ivnn listening on ADDR` line.
    pub fn start(self) -> Server {
        let dir = self.data_dir.clone().unwrap_or_else(temp_dir);
        let mut cmd = self.command(&dir);
        let mut child = cmd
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
        let own_schema = self
            .postgres
            .filter(|pg| pg.shared.is_none())
            .map(|pg| (pg.url, schema_of(&dir)));
        Server {
            child,
            base,
            data_dir: dir,
            agent,
            token: self.token,
            own_schema,
        }
    }
}

/// A running server.
pub struct Server {
    child: Child,
    /// `http://127.0.0.1:PORT`.
    pub base: String,
    /// Its data folder.
    pub data_dir: PathBuf,
    agent: ureq::Agent,
    token: Option<String>,
    /// On PostgreSQL in the schema of its folder: the database and that schema.
    own_schema: Option<(String, String)>,
}

/// A response as the tests see it.
#[derive(Debug)]
pub struct Resp {
    /// HTTP status.
    pub status: u16,
    /// Response headers.
    pub headers: HeaderMap,
    /// Raw body.
    pub body: Vec<u8>,
}

impl Resp {
    /// A header's value, if present and text.
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers.get(name).and_then(|v| v.to_str().ok())
    }

    /// The body as text (lossy), for messages.
    pub fn text(&self) -> String {
        String::from_utf8_lossy(&self.body).into_owned()
    }

    /// The body as JSON.
    pub fn json(&self) -> Value {
        serde_json::from_slice(&self.body)
            .unwrap_or_else(|e| panic!("body is not JSON ({e}): {}", self.text()))
    }

    /// The `id` of the resource in the body.
    pub fn id(&self) -> String {
        let v = self.json();
        v["id"]
            .as_str()
            .unwrap_or_else(|| panic!("no id in {v}"))
            .to_string()
    }

    /// Asserts a problem+json answer with this status whose field list names `field`.
    pub fn assert_problem(&self, status: u16, field: Option<&str>) {
        assert_eq!(self.status, status, "body: {}", self.text());
        assert_eq!(
            self.header("content-type"),
            Some("application/problem+json")
        );
        let v = self.json();
        assert_eq!(v["status"], status);
        if let Some(f) = field {
            let fields = self.problem_fields();
            assert!(
                fields.iter().any(|x| x == f),
                "expected field {f}, got {fields:?}: {v}"
            );
        }
    }

    /// The `field` of each entry of a problem's `errors` (none for other bodies).
    pub fn problem_fields(&self) -> Vec<String> {
        let v: Value = serde_json::from_slice(&self.body).unwrap_or_default();
        v["errors"]
            .as_array()
            .map(|a| {
                a.iter()
                    .filter_map(|e| e["field"].as_str().map(str::to_string))
                    .collect()
            })
            .unwrap_or_default()
    }
}

/// Whether a job or study document is in a final state.
pub fn is_final(doc: &Value) -> bool {
    matches!(
        doc["status"].as_str(),
        Some("succeeded" | "failed" | "cancelled")
    )
}

impl Server {
    /// Sends a request (with the server's token, if any), checks the response against the
    /// OpenAPI document, returns it.
    pub fn request(
        &self,
        method: &str,
        path: &str,
        content_type: Option<&str>,
        body: Option<&[u8]>,
    ) -> Resp {
        self.send(method, path, content_type, body, self.token.as_deref(), &[])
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

    /// Sends one request; the response must match the contract (status, media type, body
    /// schema, the headers it marks required) and carry `X-Request-Id`.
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
        let status = resp.status().as_u16();
        let headers = resp.headers().clone();
        let body = resp
            .body_mut()
            .with_config()
            .limit(512 * 1024 * 1024)
            .read_to_vec()
            .unwrap();
        let resp = Resp {
            status,
            headers,
            body,
        };
        openapi::check_response(
            method,
            path,
            status,
            resp.header("content-type"),
            &resp.body,
        );
        for h in openapi::required_headers(method, path, status) {
            assert!(
                resp.headers.contains_key(h.as_str()),
                "{method} {path} -> {status}: header {h} is required by the contract; got {:?}",
                resp.headers
            );
        }
        assert!(
            resp.headers.contains_key("x-request-id"),
            "{method} {path} -> {status}: no X-Request-Id"
        );
        resp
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

    /// GETs `path` (a JSON document) every 50 ms until `done` holds for it; panics if it
    /// does not within `limit` or if the GET fails.
    pub fn poll(&self, path: &str, limit: Duration, done: impl Fn(&Value) -> bool) -> Value {
        let start = Instant::now();
        loop {
            let r = self.get(path);
            assert_eq!(r.status, 200, "GET {path}: {}", r.text());
            let v = r.json();
            if done(&v) {
                return v;
            }
            assert!(
                start.elapsed() < limit,
                "GET {path}: condition not reached within {limit:?}: {v}"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Polls a job or study (`path`) until it reaches a final state (or panics after `limit`).
    pub fn wait_final(&self, path: &str, limit: Duration) -> Value {
        self.poll(path, limit, is_final)
    }

    /// Polls a job until it reaches a final state.
    pub fn wait_job(&self, id: &str, limit: Duration) -> Value {
        self.wait_final(&format!("/v1/jobs/{id}"), limit)
    }

    /// Polls a study until it reaches a final state.
    pub fn wait_study(&self, id: &str, limit: Duration) -> Value {
        self.wait_final(&format!("/v1/studies/{id}"), limit)
    }

    /// Polls a job until `pred` holds.
    pub fn wait_until(&self, id: &str, limit: Duration, pred: impl Fn(&Value) -> bool) -> Value {
        self.poll(&format!("/v1/jobs/{id}"), limit, pred)
    }

    /// Items of a paginated listing (`/v1/datasets`, `/v1/jobs`), all pages.
    pub fn count(&self, path: &str) -> usize {
        let mut n = 0;
        let mut after: Option<String> = None;
        loop {
            let url = match &after {
                Some(a) => format!("{path}?limit=500&after={a}"),
                None => format!("{path}?limit=500"),
            };
            let page = self.get(&url).json();
            n += page["items"].as_array().unwrap().len();
            match page["next_after"].as_str() {
                Some(a) => after = Some(a.to_string()),
                None => return n,
            }
        }
    }

    /// Reads a Server-Sent Events stream to its end (its body is checked against the
    /// contract like any other): (event name, data JSON) pairs.
    pub fn events(&self, path: &str) -> Vec<(String, Value)> {
        let resp = self.get(path);
        assert_eq!(resp.status, 200, "{}", resp.text());
        let ct = resp.header("content-type").unwrap_or_default();
        assert!(ct.starts_with("text/event-stream"), "{ct}");
        let mut out = Vec::new();
        for block in resp.text().split("\n\n") {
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

    /// Kills the process with SIGKILL (no cleanup at all); returns its folder, which the
    /// caller now owns (restart on it with [`TestApp::data_dir`]).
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
}

impl Drop for Server {
    fn drop(&mut self) {
        self.child.kill().ok();
        self.child.wait().ok();
        if !self.data_dir.as_os_str().is_empty() {
            std::fs::remove_dir_all(&self.data_dir).ok();
            if let Some((url, schema)) = &self.own_schema {
                drop_schema(url, schema);
            }
        }
    }
}
