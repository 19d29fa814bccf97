//! The status page `GET /`: server-rendered HTML (no script, no build step) listing the
//! jobs (newest first) with their status, a progress bar, timestamps and links to the
//! result, figures, model document and exported code, and the studies their runs belong to.
//! It reloads itself every few seconds while a job is queued or running.
//!
//! With `--api-token` it asks for the token like the API does: an
//! `Authorization: Bearer` header works, and a browser posts the token once through the
//! page's form (`POST /`), which sets an HttpOnly, SameSite=Strict cookie holding a hash of
//! it. The token never travels in a URL, so it never reaches the access log (which records
//! method and path only), and the cookie also lets the browser follow the page's `GET` links
//! under `/v1` (only safe methods accept it: see [`cookie_grants`]).

use std::fmt::Write;

use axum::extract::{Request, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use sha2::{Digest, Sha256};
use subtle::ConstantTimeEq;

use super::error::ApiError;
use super::routes::{Routes, get};
use super::{AppState, blocking};
use crate::store::{JobRecord, JobStatus, Store};

/// The routes of the page.
pub fn routes() -> Routes {
    Routes::new().route("/", get(page).post(login))
}

/// The cookie the login form sets.
const COOKIE: &str = "ivnn_session";

/// How many jobs the page lists (the newest).
pub const SHOWN_JOBS: usize = 200;

/// Seconds between reloads while something runs.
const REFRESH_S: u32 = 3;

/// The cookie value for `token`: a SHA-256 of it (hex), so the cookie carries no
/// token characters and the token itself is never stored in the browser.
fn session_value(token: &str) -> String {
    let digest = Sha256::digest(format!("ivnn status page\0{token}").as_bytes());
    digest.iter().fold(String::with_capacity(64), |mut s, b| {
        let _ = write!(s, "{b:02x}");
        s
    })
}

/// Whether `headers` carry the session cookie of `token` (compared in constant time).
pub fn cookie_grants(headers: &HeaderMap, token: &str) -> bool {
    let want = session_value(token);
    headers
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .filter_map(|kv| kv.trim().split_once('='))
        .any(|(k, v)| k == COOKIE && bool::from(v.as_bytes().ct_eq(want.as_bytes())))
}

/// Whether the bearer header carries `token`.
fn bearer_grants(headers: &HeaderMap, token: &str) -> bool {
    let given = headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "))
        .unwrap_or("");
    given.as_bytes().ct_eq(token.as_bytes()).into()
}

fn html(status: StatusCode, body: String) -> Response {
    (
        status,
        [(header::CONTENT_TYPE, "text/html; charset=utf-8")],
        body,
    )
        .into_response()
}

/// The page, or the token form when a token is required and not given.
async fn page(State(app): State<AppState>, headers: HeaderMap) -> Result<Response, ApiError> {
    if let Some(token) = &app.config.api_token
        && !bearer_grants(&headers, token)
        && !cookie_grants(&headers, token)
    {
        return Ok(html(StatusCode::UNAUTHORIZED, login_form(false)));
    }
    let store = app.store.clone();
    let (jobs, counts) = blocking(move || -> Result<_, ApiError> {
        Ok((newest_jobs(store.as_ref())?, store.count_jobs()?))
    })
    .await?;
    Ok(html(StatusCode::OK, render(&jobs, &counts)))
}

/// `POST /` with the form field `token`: sets the session cookie and goes on to the page
/// (200), or shows the form again (401) for a wrong token.
async fn login(State(app): State<AppState>, req: Request) -> Result<Response, ApiError> {
    let bytes = axum::body::to_bytes(req.into_body(), 64 * 1024)
        .await
        .map_err(|_| ApiError::field("/token", "the form is too large"))?;
    let form: Vec<(String, String)> = serde_urlencoded::from_bytes(&bytes).map_err(|_| {
        ApiError::field(
            "/token",
            "send the form as application/x-www-form-urlencoded",
        )
    })?;
    let given = form
        .iter()
        .find(|(k, _)| k == "token")
        .map(|(_, v)| v.as_str())
        .ok_or_else(|| ApiError::field("/token", "missing: send the form field token"))?;
    let Some(token) = &app.config.api_token else {
        // No token is needed: nothing to remember.
        return Ok(see_page(None));
    };
    if bool::from(given.as_bytes().ct_eq(token.as_bytes())) {
        Ok(see_page(Some(session_value(token))))
    } else {
        Ok(html(StatusCode::UNAUTHORIZED, login_form(true)))
    }
}

/// A `200` page that sends the browser on to `/` at once (a meta refresh: the reload then
/// is a GET of `/`, never a second POST), with the session cookie when given.
fn see_page(session: Option<String>) -> Response {
    let body = String::from(
        "<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\
         <meta http-equiv=\"refresh\" content=\"0; url=/\"><title>ivnn status</title></head>\
         <body><p><a href=\"/\">Continue to the status page</a>.</p></body></html>\n",
    );
    let mut resp = html(StatusCode::OK, body);
    if let Some(v) = session {
        let cookie = format!("{COOKIE}={v}; Path=/; HttpOnly; SameSite=Strict");
        if let Ok(v) = HeaderValue::from_str(&cookie) {
            resp.headers_mut().insert(header::SET_COOKIE, v);
        }
    }
    resp
}

/// The newest [`SHOWN_JOBS`] jobs, newest first (the store lists oldest first, so this
/// pages through all of them).
fn newest_jobs(store: &dyn Store) -> Result<Vec<JobRecord>, ApiError> {
    let mut kept: std::collections::VecDeque<JobRecord> = Default::default();
    let mut after: Option<String> = None;
    loop {
        let page = store.list_jobs(after.as_deref(), 500)?;
        let last = page.last().map(|j| j.id.clone());
        let full = page.len() == 500;
        for j in page {
            if kept.len() == SHOWN_JOBS {
                kept.pop_front();
            }
            kept.push_back(j);
        }
        match last {
            Some(id) if full => after = Some(id),
            _ => break,
        }
    }
    Ok(kept.into_iter().rev().collect())
}

/// Escapes text for HTML content and attribute values.
pub fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

const STYLE: &str = "body{font-family:sans-serif;margin:1.5em;color:#222}\
table{border-collapse:collapse;margin-bottom:2em}td,th{padding:.25em .6em;border-bottom:1px solid #ddd;text-align:left;font-size:.9em}\
th{background:#f3f3f3}progress{width:9em}.succeeded{color:#1a7f37}.failed{color:#c62828}.cancelled{color:#777}\
.running{color:#1565c0}.queued{color:#8a6d00}code{font-size:.9em}";

fn head(refresh: bool) -> String {
    let meta = if refresh {
        format!("<meta http-equiv=\"refresh\" content=\"{REFRESH_S}\">")
    } else {
        String::new()
    };
    format!(
        "<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">{meta}\
         <title>ivnn status</title><style>{STYLE}</style></head><body>\n<h1>ivnn</h1>\n"
    )
}

fn login_form(wrong: bool) -> String {
    let note = if wrong {
        "<p class=\"failed\">That token is not the server's.</p>"
    } else {
        ""
    };
    format!(
        "{}<p>This server needs its API token (<code>--api-token</code>).</p>{note}\
         <form method=\"post\" action=\"/\"><label>Token <input type=\"password\" name=\"token\" \
         autocomplete=\"current-password\"></label> <button type=\"submit\">Show the status</button></form>\
         <p>Scripts send <code>Authorization: Bearer &lt;token&gt;</code> instead.</p></body></html>\n",
        head(false)
    )
}

/// The page for these jobs (newest first) and the store's counts per status.
pub fn render(jobs: &[JobRecord], counts: &[(JobStatus, u64)]) -> String {
    let active = counts
        .iter()
        .any(|(s, n)| *n > 0 && matches!(s, JobStatus::Queued | JobStatus::Running));
    let mut out = head(active);
    let summary: Vec<String> = counts
        .iter()
        .filter(|(_, n)| *n > 0)
        .map(|(s, n)| format!("<span class=\"{0}\">{n} {0}</span>", s.as_str()))
        .collect();
    let total: u64 = counts.iter().map(|(_, n)| n).sum();
    let _ = writeln!(
        out,
        "<p id=\"summary\">{total} jobs{}{}. {}</p>",
        if summary.is_empty() { "" } else { ": " },
        summary.join(", "),
        if active {
            format!("This page reloads every {REFRESH_S} s while jobs are queued or running.")
        } else {
            "Nothing is running.".to_string()
        }
    );
    studies(&mut out, jobs);
    let _ = writeln!(
        out,
        "<h2>Jobs</h2>\n<p>The newest {} of them. API: <a href=\"/openapi.yaml\">/openapi.yaml</a>.</p>",
        jobs.len()
    );
    out.push_str(
        "<table id=\"jobs\"><thead><tr><th>job</th><th>status</th><th>criterion</th><th>dataset</th>\
         <th>progress</th><th>cost</th><th>created</th><th>started</th><th>finished</th><th>links</th></tr></thead><tbody>\n",
    );
    for j in jobs {
        job_row(&mut out, j);
    }
    out.push_str("</tbody></table>\n</body></html>\n");
    out
}

fn progress_cell(iteration: usize, max: usize) -> String {
    format!(
        "<progress value=\"{}\" max=\"{}\"></progress> <span class=\"iterations\">{iteration} / {max}</span>",
        iteration.min(max),
        max.max(1)
    )
}

fn job_row(out: &mut String, j: &JobRecord) {
    let id = escape(&j.id);
    let status = j.status.as_str();
    let base = format!("/v1/jobs/{id}");
    let mut links = vec![format!("<a href=\"{base}\">job</a>")];
    if j.status == JobStatus::Succeeded {
        links.push(format!(
            "<a href=\"{base}/result\">result &amp; model document</a>"
        ));
        for f in crate::jobs::figures::JobFigure::ALL {
            let n = f.name();
            links.push(format!("<a href=\"{base}/figures/{n}.svg\">{n}</a>"));
        }
        links.push(format!("<a href=\"{base}/model.c\">model.c</a>"));
        links.push(format!("<a href=\"{base}/model.py\">model.py</a>"));
    }
    let ts = |t: &Option<String>| t.as_deref().map(escape).unwrap_or_default();
    let cost = j
        .progress
        .cost
        .map(|c| format!("{c:.4e}"))
        .unwrap_or_default();
    let error = j
        .error
        .as_deref()
        .map(|e| format!("<br><small class=\"failed\">{}</small>", escape(e)))
        .unwrap_or_default();
    let _ = writeln!(
        out,
        "<tr id=\"{id}\" data-status=\"{status}\"><td><code>{id}</code></td><td class=\"status {status}\">{status}{error}</td>\
         <td>{}</td><td><code>{}</code></td><td class=\"progress\">{}</td><td>{cost}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
        j.criterion.as_str(),
        escape(&j.dataset_id),
        progress_cell(j.progress.iteration, j.progress.max_iterations),
        escape(&j.created_at),
        ts(&j.started_at),
        ts(&j.finished_at),
        links.join(" · ")
    );
}

/// The studies the listed jobs belong to: a study's runs start from its phi0 job
/// (`init: {"kind": "job"}` with a `study_run`), so runs are grouped by that job.
fn studies(out: &mut String, jobs: &[JobRecord]) {
    let mut groups: Vec<(String, Vec<&JobRecord>)> = Vec::new();
    for j in jobs {
        let Some(phi0) = study_phi0(j) else { continue };
        match groups.iter_mut().find(|(p, _)| *p == phi0) {
            Some((_, v)) => v.push(j),
            None => groups.push((phi0, vec![j])),
        }
    }
    if groups.is_empty() {
        return;
    }
    out.push_str(
        "<h2>Studies</h2>\n<table id=\"studies\"><thead><tr><th>noiseless fit φ0</th><th>runs listed</th>\
         <th>done</th><th>statuses</th></tr></thead><tbody>\n",
    );
    for (phi0, runs) in groups {
        let done = runs.iter().filter(|j| j.status.is_final()).count();
        let mut by: Vec<(&str, usize)> = Vec::new();
        for j in &runs {
            match by.iter_mut().find(|(s, _)| *s == j.status.as_str()) {
                Some((_, n)) => *n += 1,
                None => by.push((j.status.as_str(), 1)),
            }
        }
        let statuses: Vec<String> = by
            .iter()
            .map(|(s, n)| format!("<span class=\"{s}\">{n} {s}</span>"))
            .collect();
        let p = escape(&phi0);
        let _ = writeln!(
            out,
            "<tr data-phi0=\"{p}\"><td><a href=\"/v1/jobs/{p}\"><code>{p}</code></a></td><td>{}</td><td>{}</td><td>{}</td></tr>",
            runs.len(),
            progress_cell(done, runs.len()),
            statuses.join(", ")
        );
    }
    out.push_str("</tbody></table>\n");
}

/// The phi0 job of a study run (None for jobs outside a study).
fn study_phi0(j: &JobRecord) -> Option<String> {
    j.spec.get("study_run")?;
    let init = j.spec.get("init")?;
    (init.get("kind")?.as_str()? == "job")
        .then(|| init.get("job_id")?.as_str().map(str::to_string))
        .flatten()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escaping_and_cookies() {
        assert_eq!(
            escape("<a href=\"x\">&'"),
            "&lt;a href=&quot;x&quot;&gt;&amp;&#39;"
        );
        let mut h = HeaderMap::new();
        let v = session_value("s3cret");
        assert_eq!(v.len(), 64);
        assert!(!v.contains("s3cret"));
        h.insert(
            header::COOKIE,
            HeaderValue::from_str(&format!("a=b; {COOKIE}={v}")).unwrap(),
        );
        assert!(cookie_grants(&h, "s3cret"));
        assert!(!cookie_grants(&h, "other"));
        assert!(!cookie_grants(&HeaderMap::new(), "s3cret"));
    }
}
