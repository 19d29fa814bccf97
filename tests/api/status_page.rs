//! The status page `GET /`: rendered in a real headless browser (Debian's `chromium`) while
//! a job runs, its row and progress found in the DOM; and with `--api-token`, the token
//! form, the session cookie it sets, and that the cookie opens reads but not writes.

use std::process::Command;
use std::time::Duration;

use crate::common::bodies::{long_job, small_ls_job, tiny_sim};
use crate::common::{Server, TestApp, temp_dir};

const LIMIT: Duration = Duration::from_secs(120);

/// The `<tr>` of `id` in `dom`, up to its end.
fn row<'a>(dom: &'a str, id: &str) -> Option<&'a str> {
    let start = dom.find(&format!("<tr id=\"{id}\""))?;
    let rest = &dom[start..];
    Some(&rest[..rest.find("</tr>")?])
}

/// The `value` of the first `<progress>` in `html`.
fn progress_value(html: &str) -> Option<f64> {
    let p = &html[html.find("<progress")?..];
    let v = &p[p.find("value=\"")? + 7..];
    v[..v.find('"')?].parse().ok()
}

/// The page as headless chromium renders it (None when chromium is not installed).
fn chromium_dom(url: &str) -> Option<String> {
    let have = Command::new("chromium")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if !have {
        return None;
    }
    let profile = temp_dir();
    let out = Command::new("chromium")
        .args(["--headless", "--no-sandbox", "--disable-gpu"])
        .arg(format!("--user-data-dir={}", profile.display()))
        .args(["--no-first-run", "--disable-dev-shm-usage", "--dump-dom"])
        .arg(url)
        .output()
        .expect("run chromium");
    let _ = std::fs::remove_dir_all(profile);
    assert!(
        out.status.success(),
        "chromium: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    Some(String::from_utf8(out.stdout).unwrap())
}

/// `POST /` with a form body, over a plain socket: the response head.
fn raw_post(base: &str, body: &str) -> String {
    use std::io::{Read, Write};
    let addr = base.trim_start_matches("http://");
    let mut conn = std::net::TcpStream::connect(addr).unwrap();
    write!(
        conn,
        "POST / HTTP/1.1\r\nhost: {addr}\r\ncontent-type: application/x-www-form-urlencoded\r\n\
         content-length: {}\r\nconnection: close\r\n\r\n{body}",
        body.len()
    )
    .unwrap();
    let mut out = String::new();
    conn.read_to_string(&mut out).unwrap();
    out
}

fn running_job(s: &Server) -> String {
    let sim = s.post("/v1/simulations", &tiny_sim(0.001, 1));
    assert_eq!(sim.status, 201);
    let job = s.post("/v1/jobs", &long_job(&sim.id()));
    assert_eq!(job.status, 202);
    let id = job.id();
    s.wait_until(&id, LIMIT, |j| {
        j["status"] == "running" && j["progress"]["iteration"].as_u64() > Some(0)
    });
    id
}

#[test]
fn a_headless_browser_finds_the_running_job_and_its_progress() {
    let s = TestApp::new().workers(2).start();
    let sim = s.post("/v1/simulations", &tiny_sim(0.001, 2)).id();
    let done = s.post("/v1/jobs", &small_ls_job(&sim)).id();
    assert_eq!(s.wait_job(&done, LIMIT)["status"], "succeeded");
    let id = running_job(&s);
    // The server's own answer first (checked against the contract by the harness).
    let page = s.get("/");
    assert_eq!(page.status, 200);
    let html = page.text();
    assert!(
        html.contains("http-equiv=\"refresh\""),
        "reloads while running"
    );
    let Some(dom) = chromium_dom(&format!("{}/", s.base)) else {
        eprintln!("skipped: chromium is not installed (apt-get install chromium)");
        return;
    };
    let r = row(&dom, &id).unwrap_or_else(|| panic!("no row for {id} in the DOM:\n{dom}"));
    assert!(r.contains("data-status=\"running\""), "{r}");
    let value = progress_value(r).unwrap_or_else(|| panic!("no progress in {r}"));
    assert!(value >= 1.0, "{r}");
    assert!(r.contains("max=\"100000\""), "{r}");
    // The finished job links its result, figures and code.
    let f = row(&dom, &done).unwrap();
    assert!(f.contains("data-status=\"succeeded\""), "{f}");
    for link in [
        "result",
        "figures/convergence.svg",
        "figures/fit.svg",
        "model.c",
        "model.py",
    ] {
        assert!(
            f.contains(&format!("/v1/jobs/{done}/{link}")),
            "{link}: {f}"
        );
    }
    assert!(dom.contains("<h1>ivnn</h1>"));
    assert_eq!(s.delete(&format!("/v1/jobs/{id}")).status, 202);
    s.wait_job(&id, LIMIT);
    // Nothing runs: the page stops reloading.
    assert!(!s.get("/").text().contains("http-equiv=\"refresh\""));
}

#[test]
fn with_a_token_the_page_asks_for_it_and_its_cookie_opens_reads_only() {
    let token = "page-test-token";
    // Given as a plain flag, so the harness's requests carry no bearer header by default.
    let s = TestApp::new().workers(1).flag("--api-token", token).start();
    let form = s.get("/");
    assert_eq!(form.status, 401);
    assert!(form.text().contains("<form method=\"post\" action=\"/\""));
    assert!(!form.text().contains("<table id=\"jobs\""));
    let post = |body: &str| {
        s.request(
            "POST",
            "/",
            Some("application/x-www-form-urlencoded"),
            Some(body.as_bytes()),
        )
    };
    let wrong = post("token=nope");
    assert_eq!(wrong.status, 401);
    assert!(wrong.header("set-cookie").is_none());
    let ok = post(&format!("token={token}"));
    assert_eq!(ok.status, 200);
    assert!(
        ok.text().contains("content=\"0; url=/\""),
        "goes on to the page"
    );
    let ok = raw_post(&s.base, &format!("token={token}"));
    assert!(ok.starts_with("HTTP/1.1 200"), "{ok}");
    let cookie = ok
        .lines()
        .find_map(|l| l.strip_prefix("set-cookie: "))
        .unwrap_or_else(|| panic!("no cookie in {ok}"))
        .to_string();
    assert!(
        cookie.contains("HttpOnly") && cookie.contains("SameSite=Strict"),
        "{cookie}"
    );
    assert!(
        !cookie.contains(token),
        "the cookie holds a hash, not the token"
    );
    let session = cookie.split(';').next().unwrap().to_string();
    let with_cookie = |method: &str, path: &str, body: Option<&[u8]>| {
        s.request_headers(
            method,
            path,
            body.map(|_| "application/json"),
            body,
            &[("cookie", session.as_str())],
        )
    };
    let page = with_cookie("GET", "/", None);
    assert_eq!(page.status, 200);
    assert!(page.text().contains("<table id=\"jobs\""));
    assert_eq!(with_cookie("GET", "/v1/jobs", None).status, 200);
    // A write with the cookie alone is refused: only the bearer header allows writes.
    let write = with_cookie("POST", "/v1/simulations", Some(br#"{}"#));
    assert_eq!(write.status, 401);
    // The bearer header opens the page as it opens the API.
    let bearer = format!("Bearer {token}");
    let page = s.request_headers(
        "GET",
        "/",
        None,
        None,
        &[("authorization", bearer.as_str())],
    );
    assert_eq!(page.status, 200);
}
