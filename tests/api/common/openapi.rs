//! Checks HTTP responses against the hand-written contract `openapi/openapi.yaml`.
//!
//! The document is read once (YAML via `serde_norway`, converted to a `serde_json::Value`)
//! and kept in a `OnceLock`. A response is checked by finding the path template that
//! matches the concrete path, the operation for the method, the response for the status
//! (or `NXX`, or `default`), the media type for the Content-Type, and — for JSON media
//! types — validating the body with `jsonschema` against that response's schema; a
//! problem+json body must also repeat the status code in `status` and carry the response's
//! `x-problem-type` as its `type` (one `Problem` schema serves every error response). Answers
//! outside the operations (an unmatched path, an undocumented method) are checked against
//! the document's `x-global-responses` the same way.
//!
//! How `$ref`s are resolved: the whole OpenAPI document is used as the JSON Schema
//! (draft 2020-12) with a root `"$ref": "#/<JSON pointer of the response schema>"`. Every
//! `#/components/...` reference inside the schemas then resolves against the document
//! itself, with no rewriting and no `$defs` copying. The pointer is percent-encoded so
//! path templates like `/v1/jobs/{id}` survive as a URI fragment. Compiled validators are
//! cached per pointer.
//!
//! What the document must cover comes from [`mounted_routes`].

use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};

use serde_json::Value;

/// Every (METHOD, path template) the application's router mounts, once each; the
/// document must describe exactly these.
///
/// Read from the crate's own route table (`ivnn::http::mounted_routes`, the same table
/// the router is built from), so it cannot drift from what is served.
pub fn mounted_routes() -> Vec<(String, String)> {
    ivnn::http::mounted_routes()
        .into_iter()
        .map(|(m, p)| (m.as_str().to_ascii_uppercase(), p.to_string()))
        .collect()
}

/// Where the contract lives.
pub const SPEC_PATH: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/openapi/openapi.yaml");

/// HTTP methods an OpenAPI path item can hold, lowercase.
pub const METHODS: [&str; 8] = [
    "get", "put", "post", "delete", "options", "head", "patch", "trace",
];

/// The parsed document (read once).
pub fn spec() -> &'static Value {
    static SPEC: OnceLock<Value> = OnceLock::new();
    SPEC.get_or_init(|| {
        let text = std::fs::read_to_string(SPEC_PATH)
            .unwrap_or_else(|e| panic!("cannot read {SPEC_PATH}: {e}"));
        parse_yaml(&text)
    })
}

/// Parses YAML into JSON values: keys become strings (an unquoted `200:` is `"200"`),
/// numbers stay numbers. Panics on YAML errors, tags and non-finite numbers.
pub fn parse_yaml(text: &str) -> Value {
    let y: serde_norway::Value = serde_norway::from_str(text)
        .unwrap_or_else(|e| panic!("{SPEC_PATH} is not valid YAML: {e}"));
    yaml_to_json(y, "")
}

fn yaml_to_json(v: serde_norway::Value, at: &str) -> Value {
    use serde_norway::Value as Y;
    match v {
        Y::Null => Value::Null,
        Y::Bool(b) => Value::Bool(b),
        Y::Number(n) => {
            if let Some(u) = n.as_u64() {
                Value::from(u)
            } else if let Some(i) = n.as_i64() {
                Value::from(i)
            } else {
                let f = n.as_f64().unwrap_or(f64::NAN);
                serde_json::Number::from_f64(f)
                    .map(Value::Number)
                    .unwrap_or_else(|| panic!("non-finite number at {at} in {SPEC_PATH}"))
            }
        }
        Y::String(s) => Value::String(s),
        Y::Sequence(seq) => Value::Array(
            seq.into_iter()
                .enumerate()
                .map(|(i, x)| yaml_to_json(x, &format!("{at}/{i}")))
                .collect(),
        ),
        Y::Mapping(m) => {
            let mut out = serde_json::Map::new();
            for (k, x) in m {
                let key = match k {
                    Y::String(s) => s,
                    Y::Number(n) => n.to_string(),
                    Y::Bool(b) => b.to_string(),
                    other => panic!("non-scalar mapping key {other:?} at {at} in {SPEC_PATH}"),
                };
                let child = yaml_to_json(x, &format!("{at}/{}", escape_pointer(&key)));
                if out.insert(key.clone(), child).is_some() {
                    panic!("duplicate key {key:?} at {at} in {SPEC_PATH}");
                }
            }
            Value::Object(out)
        }
        Y::Tagged(t) => panic!("YAML tag {} at {at} in {SPEC_PATH}", t.tag),
    }
}

/// Escapes one JSON-pointer reference token (RFC 6901).
pub fn escape_pointer(token: &str) -> String {
    token.replace('~', "~0").replace('/', "~1")
}

/// Every operation in the document as (METHOD, path template), in document order.
pub fn operations() -> Vec<(String, String)> {
    let mut out = Vec::new();
    let paths = spec()["paths"]
        .as_object()
        .unwrap_or_else(|| panic!("{SPEC_PATH} has no `paths` object"));
    for (template, item) in paths {
        for m in METHODS {
            if item.get(m).is_some() {
                out.push((m.to_ascii_uppercase(), template.clone()));
            }
        }
    }
    out
}

/// The path template of the document that matches a concrete path (query string and
/// fragment ignored). `{param}` segments match exactly one non-empty segment; with several
/// matches the one with the most literal segments wins.
pub fn match_path(path: &str) -> Option<String> {
    let path = path.split(['?', '#']).next().unwrap_or("");
    let segs: Vec<&str> = path.split('/').collect();
    let paths = spec()["paths"].as_object()?;
    let mut best: Option<(&String, usize)> = None;
    for template in paths.keys() {
        let tsegs: Vec<&str> = template.split('/').collect();
        if tsegs.len() != segs.len() {
            continue;
        }
        let mut literal = 0;
        let ok = tsegs.iter().zip(&segs).all(|(t, s)| {
            if t.len() >= 2 && t.starts_with('{') && t.ends_with('}') {
                !s.is_empty()
            } else if t == s {
                literal += 1;
                true
            } else {
                false
            }
        });
        if ok && best.is_none_or(|(_, l)| literal > l) {
            best = Some((template, literal));
        }
    }
    best.map(|(t, _)| t.clone())
}

/// Follows local `$ref`s from the object at `pointer` until a non-reference object;
/// returns its pointer and value. Panics on external or dangling references.
pub fn deref(mut pointer: String) -> (String, &'static Value) {
    for _ in 0..32 {
        let v = spec()
            .pointer(&pointer)
            .unwrap_or_else(|| panic!("{SPEC_PATH}: nothing at #{pointer}"));
        match v.get("$ref").and_then(Value::as_str) {
            Some(r) => {
                let target = r
                    .strip_prefix('#')
                    .unwrap_or_else(|| panic!("{SPEC_PATH}: non-local $ref {r:?} at #{pointer}"));
                pointer = percent_decode(target);
            }
            None => return (pointer, v),
        }
    }
    panic!("{SPEC_PATH}: $ref chain too long at #{pointer}");
}

/// Percent-decodes a URI fragment.
pub fn percent_decode(s: &str) -> String {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%'
            && i + 2 < b.len()
            && let Ok(hex) = std::str::from_utf8(&b[i + 1..i + 3])
            && let Ok(h) = u8::from_str_radix(hex, 16)
        {
            out.push(h);
            i += 3;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    String::from_utf8(out).unwrap_or_else(|e| panic!("bad percent-encoding in {s:?}: {e}"))
}

/// Percent-encodes a JSON pointer for use as a URI fragment.
fn percent_encode(pointer: &str) -> String {
    let mut out = String::with_capacity(pointer.len());
    for &c in pointer.as_bytes() {
        if c.is_ascii_alphanumeric() || b"-._~/".contains(&c) {
            out.push(c as char);
        } else {
            out.push_str(&format!("%{c:02X}"));
        }
    }
    out
}

/// A compiled validator for the schema at `pointer` (a JSON pointer into the document),
/// resolving `$ref`s against the whole document.
pub fn validator(pointer: &str) -> Arc<jsonschema::Validator> {
    static CACHE: OnceLock<Mutex<HashMap<String, Arc<jsonschema::Validator>>>> = OnceLock::new();
    let cache = CACHE.get_or_init(Default::default);
    if let Some(v) = cache.lock().unwrap_or_else(|p| p.into_inner()).get(pointer) {
        return Arc::clone(v);
    }
    assert!(
        spec().pointer(pointer).is_some(),
        "{SPEC_PATH}: no schema at #{pointer}"
    );
    let mut root = spec().clone();
    root.as_object_mut()
        .expect("the document is an object")
        .insert(
            "$ref".into(),
            Value::String(format!("#{}", percent_encode(pointer))),
        );
    let v = jsonschema::options()
        .with_draft(jsonschema::Draft::Draft202012)
        .should_validate_formats(true)
        .build(&root)
        .unwrap_or_else(|e| panic!("{SPEC_PATH}: the schema at #{pointer} does not compile: {e}"));
    let v = Arc::new(v);
    cache
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .insert(pointer.to_string(), Arc::clone(&v));
    v
}

/// The validation errors of `instance` against the schema at `pointer`, one line each
/// (`instance path: message`); empty when valid.
pub fn schema_errors(pointer: &str, instance: &Value) -> Vec<String> {
    validator(pointer)
        .iter_errors(instance)
        .map(|e| {
            let at = e.instance_path.to_string();
            format!(
                "{}: {e} (schema {})",
                if at.is_empty() { "(root)" } else { &at },
                e.schema_path
            )
        })
        .collect()
}

/// The media type without parameters, lowercase.
fn essence(content_type: &str) -> String {
    content_type
        .split(';')
        .next()
        .unwrap_or("")
        .trim()
        .to_ascii_lowercase()
}

fn is_json(media: &str) -> bool {
    media == "application/json" || media.ends_with("+json")
}

fn preview(body: &[u8]) -> String {
    let text = String::from_utf8_lossy(body);
    if text.chars().count() > 2000 {
        let cut: String = text.chars().take(2000).collect();
        format!("{cut}… ({} bytes)", body.len())
    } else {
        text.into_owned()
    }
}

/// The `responses` object that governs `method path`, as a JSON pointer: the operation's,
/// or for `HEAD` without an operation the `GET` operation's (HEAD is answered like GET
/// without a body), or one of the document's `x-global-responses` (`unmatched-path` when no
/// template matches, `undocumented-method` when the template has no such operation).
pub fn responses_pointer(method: &str, path: &str) -> String {
    let Some(template) = match_path(path) else {
        return "/x-global-responses/unmatched-path".into();
    };
    let op = |m: &str| format!("/paths/{}/{m}", escape_pointer(&template));
    let method = method.to_ascii_lowercase();
    for m in [method.as_str()]
        .into_iter()
        .chain((method == "head").then_some("get"))
    {
        if spec().pointer(&op(m)).is_some() {
            return format!("{}/responses", op(m));
        }
    }
    "/x-global-responses/undocumented-method".into()
}

/// Panics with a clear message unless the response (status, Content-Type, body) is one the
/// document allows for `method path`.
///
/// Besides the documented operations, the contract's global rules
/// (`x-global-responses`) are checked: a path no template matches must answer `404`
/// problem+json, an undocumented method on a documented path `405` problem+json; a `HEAD`
/// on a `GET` operation answers as the `GET` does, without a body.
pub fn check_response(
    method: &str,
    path: &str,
    status: u16,
    content_type: Option<&str>,
    body: &[u8],
) {
    let what = format!("{method} {path} -> {status}");
    let Some((resp_pointer, resp)) = documented_response(method, path, status) else {
        let responses_pointer = responses_pointer(method, path);
        let listed: Vec<&String> = spec()
            .pointer(&responses_pointer)
            .and_then(Value::as_object)
            .unwrap_or_else(|| panic!("{SPEC_PATH}: no responses at #{responses_pointer}"))
            .keys()
            .filter(|k| k.as_str() != "description")
            .collect();
        panic!(
            "{what}: status {status} is not documented at #{responses_pointer} of {SPEC_PATH} (documented: {listed:?}); body: {}",
            preview(body)
        );
    };
    let content = resp.get("content").and_then(Value::as_object);
    let head = method.eq_ignore_ascii_case("head");
    let Some(content) = content.filter(|c| !c.is_empty() && !head) else {
        assert!(
            body.is_empty(),
            "{what}: the documented response has no content, but the body is: {}",
            preview(body)
        );
        return;
    };
    let ct = content_type.unwrap_or_else(|| {
        panic!(
            "{what}: no Content-Type; documented: {:?}; body: {}",
            content.keys().collect::<Vec<_>>(),
            preview(body)
        )
    });
    let media = essence(ct);
    let Some(media_key) = content.keys().find(|k| essence(k) == media) else {
        panic!(
            "{what}: Content-Type {ct:?} is not documented (documented: {:?}); body: {}",
            content.keys().collect::<Vec<_>>(),
            preview(body)
        );
    };
    let media_pointer = format!("{resp_pointer}/content/{}", escape_pointer(media_key));
    let media_obj = &content[media_key];
    if is_json(&media) {
        if media_obj.get("schema").is_some() {
            check_media(
                &what,
                &format!("{media_pointer}/schema"),
                &media,
                content_type,
                body,
            );
        }
        if media == PROBLEM_JSON {
            check_problem(&what, &resp_pointer, resp, status, body);
        }
    } else if media == "text/event-stream" && media_obj.get("x-event-data-schema").is_some() {
        check_event_stream(&what, &format!("{media_pointer}/x-event-data-schema"), body);
    }
}

/// The media type of RFC 9457 problem documents.
pub const PROBLEM_JSON: &str = "application/problem+json";

/// The problem `type` a documented response carries (its `x-problem-type`), if it names one.
pub fn problem_type(resp: &Value) -> Option<&str> {
    resp.get("x-problem-type").and_then(Value::as_str)
}

/// The rules of a problem document that one shared schema cannot say per response: its
/// `status` is the response's status code (RFC 9457 section 3.1.2), and its `type` is the
/// one the response names in `x-problem-type`.
fn check_problem(what: &str, resp_pointer: &str, resp: &Value, status: u16, body: &[u8]) {
    let instance: Value = serde_json::from_slice(body)
        .unwrap_or_else(|e| panic!("{what}: the body is not JSON ({e}): {}", preview(body)));
    assert_eq!(
        instance.get("status").and_then(Value::as_u64),
        Some(u64::from(status)),
        "{what}: the problem's `status` must be the response's status code; body: {}",
        preview(body)
    );
    let expected = problem_type(resp).unwrap_or_else(|| {
        panic!("{SPEC_PATH}: the problem+json response #{resp_pointer} names no x-problem-type")
    });
    assert_eq!(
        instance.get("type").and_then(Value::as_str),
        Some(expected),
        "{what}: the problem's `type` must be {expected:?} (x-problem-type of #{resp_pointer}); body: {}",
        preview(body)
    );
}

/// Checks a JSON body of the expected media type against the schema at `schema_pointer`.
fn check_media(
    what: &str,
    schema_pointer: &str,
    expected_media: &str,
    content_type: Option<&str>,
    body: &[u8],
) {
    let media = content_type.map(essence);
    assert_eq!(
        media.as_deref(),
        Some(expected_media),
        "{what}: Content-Type must be {expected_media}; body: {}",
        preview(body)
    );
    let instance: Value = serde_json::from_slice(body)
        .unwrap_or_else(|e| panic!("{what}: the body is not JSON ({e}): {}", preview(body)));
    let errors = schema_errors(schema_pointer, &instance);
    assert!(
        errors.is_empty(),
        "{what}: the body does not match #{schema_pointer} of {SPEC_PATH}:\n  {}\nbody: {}",
        errors.join("\n  "),
        preview(body)
    );
}

/// Validates the `data` of every complete event of a Server-Sent Events body.
fn check_event_stream(what: &str, schema_pointer: &str, body: &[u8]) {
    let text = String::from_utf8_lossy(body).replace("\r\n", "\n");
    let mut blocks: Vec<&str> = text.split("\n\n").collect();
    // The last block is incomplete unless the body ends with a blank line.
    blocks.pop();
    for block in blocks {
        let data: Vec<&str> = block
            .lines()
            .filter_map(|l| l.strip_prefix("data:"))
            .map(|d| d.strip_prefix(' ').unwrap_or(d))
            .collect();
        if data.is_empty() {
            continue;
        }
        let data = data.join("\n");
        let instance: Value = serde_json::from_str(&data)
            .unwrap_or_else(|e| panic!("{what}: event data is not JSON ({e}): {data}"));
        let errors = schema_errors(schema_pointer, &instance);
        assert!(
            errors.is_empty(),
            "{what}: event data does not match #{schema_pointer} of {SPEC_PATH}:\n  {}\nevent: {block}",
            errors.join("\n  ")
        );
    }
}

/// The documented response object (after `$ref`s) for `method path status` and its JSON
/// pointer, from the responses [`responses_pointer`] names; `None` when the status (also
/// as `NXX`/`default`) is not documented there.
pub fn documented_response(
    method: &str,
    path: &str,
    status: u16,
) -> Option<(String, &'static Value)> {
    let responses_pointer = responses_pointer(method, path);
    let responses = spec().pointer(&responses_pointer)?.as_object()?;
    let code = status.to_string();
    let range = format!("{}XX", status / 100);
    let key = [code.as_str(), range.as_str(), "default"]
        .into_iter()
        .find(|k| responses.contains_key(*k))?;
    Some(deref(format!(
        "{responses_pointer}/{}",
        escape_pointer(key)
    )))
}

/// Names (lowercase) of the headers the document marks `required: true` on the response
/// for `method path status`.
pub fn required_headers(method: &str, path: &str, status: u16) -> Vec<String> {
    let Some((pointer, resp)) = documented_response(method, path, status) else {
        return Vec::new();
    };
    let Some(headers) = resp.get("headers").and_then(Value::as_object) else {
        return Vec::new();
    };
    headers
        .keys()
        .filter(|name| {
            let (_, h) = deref(format!("{pointer}/headers/{}", escape_pointer(name)));
            h.get("required").and_then(Value::as_bool) == Some(true)
        })
        .map(|name| name.to_ascii_lowercase())
        .collect()
}
