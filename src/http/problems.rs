//! `GET /problems/{slug}`: the documentation of each problem type, where the `type` URI of
//! every problem+json answer points (RFC 9457 section 3.1.1: a type URI that is
//! dereferenced should give human-readable documentation). A short HTML page per type: what
//! it means and what to do, and links to the others.

use axum::http::header;
use axum::response::{IntoResponse, Response};

use super::error::{ApiError, Kind, PROBLEMS_PATH};
use super::extract::PathParams;
use super::routes::{Routes, get};

/// The route of this resource (open, like the OpenAPI document: it is documentation).
pub fn routes() -> Routes {
    Routes::new().route("/problems/{slug}", get(show))
}

async fn show(PathParams(slug): PathParams<String>) -> Result<Response, ApiError> {
    let kind =
        Kind::by_slug(&slug).ok_or_else(|| ApiError::NotFound(format!("problem type {slug}")))?;
    Ok((
        [(header::CONTENT_TYPE, "text/html; charset=utf-8")],
        page(&kind),
    )
        .into_response())
}

/// The HTML page of one problem type.
pub fn page(kind: &Kind) -> String {
    let others: String = Kind::ALL
        .iter()
        .map(|k| {
            format!(
                "<li><a href=\"{PROBLEMS_PATH}/{slug}\"><code>{slug}</code></a> ({status}): {title}</li>\n",
                slug = k.slug,
                status = k.status.as_u16(),
                title = html(k.title),
            )
        })
        .collect();
    format!(
        "<!doctype html>
<html lang=\"en\">
<head><meta charset=\"utf-8\"><title>{title} - ivnn problem type</title></head>
<body>
<h1>{title}</h1>
<p>Problem type <code>{uri}</code> of the ivnn service, answered with HTTP status {status}
as <code>application/problem+json</code>; the answer's <code>detail</code> says what went
wrong in that request.</p>
<h2>What it means</h2>
<p>{about}</p>
<h2>What to do</h2>
<p>{remedy}</p>
<h2>Every problem type</h2>
<ul>
{others}</ul>
<p>The whole contract: <a href=\"/openapi.yaml\">/openapi.yaml</a>.</p>
</body>
</html>
",
        title = html(kind.title),
        uri = kind.uri(),
        status = kind.status.as_u16(),
        about = html(kind.about),
        remedy = html(kind.remedy),
    )
}

/// Escapes text for HTML and shows its `backtick` spans as code.
fn html(text: &str) -> String {
    let escaped = text
        .replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;");
    let mut out = String::with_capacity(escaped.len());
    for (i, part) in escaped.split('`').enumerate() {
        if i % 2 == 1 {
            out.push_str("<code>");
            out.push_str(part);
            out.push_str("</code>");
        } else {
            out.push_str(part);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_problem_type_has_a_page_that_links_the_others() {
        for kind in Kind::ALL {
            let p = page(&kind);
            assert!(p.contains(&format!("<h1>{}</h1>", html(kind.title))), "{p}");
            assert!(p.contains(&kind.uri()), "{p}");
            for other in Kind::ALL {
                assert!(p.contains(&format!("href=\"/problems/{}\"", other.slug)));
            }
        }
    }

    #[test]
    fn text_is_escaped_and_backticks_become_code() {
        assert_eq!(
            html("send `Authorization: Bearer <token>` & retry"),
            "send <code>Authorization: Bearer &lt;token&gt;</code> &amp; retry"
        );
    }
}
