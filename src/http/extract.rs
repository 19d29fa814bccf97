//! Request-body extraction with errors that name the field: JSON is decoded through
//! `serde_path_to_error`, so a wrong type deep inside a request answers with its JSON
//! pointer.

use axum::body::Bytes;
use axum::extract::{FromRequest, Request};
use axum::http::header;
use serde::de::DeserializeOwned;

use super::error::{ApiError, FieldError};

/// A JSON body decoded into `T`.
pub struct JsonBody<T>(pub T);

/// Reads the whole body, mapping the size limit to 413.
pub async fn body_bytes(req: Request, limit: usize) -> Result<Bytes, ApiError> {
    Bytes::from_request(req, &()).await.map_err(|e| {
        if e.status() == axum::http::StatusCode::PAYLOAD_TOO_LARGE {
            ApiError::TooLarge(limit)
        } else {
            ApiError::Malformed(FieldError {
                field: String::new(),
                reason: format!("could not read the body: {e}"),
            })
        }
    })
}

/// The media type of a request without parameters, lowercased.
pub fn media_type(req: &Request) -> Option<String> {
    req.headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .map(|v| {
            v.split(';')
                .next()
                .unwrap_or("")
                .trim()
                .to_ascii_lowercase()
        })
}

/// Decodes JSON, naming the failing field by JSON pointer.
pub fn decode_json<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, ApiError> {
    // Every request body of this API is an object; serde would also take a positional array.
    if let Some(first) = bytes.iter().find(|b| !b.is_ascii_whitespace())
        && *first != b'{'
    {
        return Err(ApiError::field("", "the body must be a JSON object"));
    }
    // An explicit `null` is refused rather than read as "absent": the contract has no
    // nullable request fields. A quick scan finds one; only then is the body parsed to name
    // it (a document tree costs ~10x the text, so not for a very large body).
    if has_null_literal(bytes) {
        let at = if bytes.len() <= SECOND_PASS_MAX_BYTES {
            serde_json::from_slice::<serde_json::Value>(bytes)
                .ok()
                .and_then(|v| first_null(&v, String::new()))
        } else {
            Some(String::new())
        };
        if let Some(at) = at {
            return Err(ApiError::field(
                at,
                "null is not allowed here; omit the field instead",
            ));
        }
    }
    let de = &mut serde_json::Deserializer::from_slice(bytes);
    match serde_path_to_error::deserialize::<_, T>(de) {
        Ok(v) => Ok(v),
        // JSON has one number type: `7.0` is the integer 7 to JSON Schema and to most
        // clients' encoders. Only when a float met an integer field is the body parsed
        // again with integral floats read as integers (so the common path stays one pass).
        Err(err)
            if bytes.len() <= SECOND_PASS_MAX_BYTES
                && err
                    .inner()
                    .to_string()
                    .starts_with("invalid type: floating point")
                && let Ok(v) = serde_json::from_slice::<serde_json::Value>(bytes) =>
        {
            // If the rewritten body fails at the same place, the first error is the one the
            // client can recognize (the second would quote a value it did not send).
            serde_path_to_error::deserialize::<_, T>(integral_floats_as_integers(v)).map_err(
                |second| {
                    if second.path().to_string() == err.path().to_string() {
                        field_error(err)
                    } else {
                        field_error(second)
                    }
                },
            )
        }
        Err(err) => Err(field_error(err)),
    }
}

/// The problem for a body that does not decode, naming the field by JSON pointer.
fn field_error(err: serde_path_to_error::Error<serde_json::Error>) -> ApiError {
    let mut field = pointer(err.path());
    let inner = err.into_inner();
    let msg = inner.to_string();
    // Point at an unknown field itself, whichever way the path reports it.
    if let Some(rest) = msg.strip_prefix("unknown field `")
        && let Some(name) = rest.split('`').next()
        && !field.ends_with(&format!("/{}", escape(name)))
    {
        field = format!("{field}/{}", escape(name));
    }
    let reason = strip_position(&msg);
    let fe = FieldError { field, reason };
    match inner.classify() {
        serde_json::error::Category::Data => ApiError::Validation(vec![fe]),
        _ => ApiError::Malformed(fe),
    }
}

/// Rewrites every float with an integral value that an f64 holds exactly (|x| <= 2^53, not
/// -0.0) as an integer. Float fields read such a number back bit-identically, so only
/// integer fields see a difference: they accept it.
fn integral_floats_as_integers(v: serde_json::Value) -> serde_json::Value {
    use serde_json::Value;
    const EXACT: f64 = 9_007_199_254_740_992.0; // 2^53
    match v {
        Value::Number(n) if n.is_f64() => match n.as_f64() {
            Some(x)
                if x.fract() == 0.0 && x.abs() <= EXACT && !(x == 0.0 && x.is_sign_negative()) =>
            {
                Value::Number((x as i64).into())
            }
            _ => Value::Number(n),
        },
        Value::Array(a) => Value::Array(a.into_iter().map(integral_floats_as_integers).collect()),
        Value::Object(o) => Value::Object(
            o.into_iter()
                .map(|(k, x)| (k, integral_floats_as_integers(x)))
                .collect(),
        ),
        other => other,
    }
}

/// Largest body parsed a second time as a document tree (to name a `null`, or to read
/// integral floats as integers): 16 MiB.
const SECOND_PASS_MAX_BYTES: usize = 16 * 1024 * 1024;

/// Whether the JSON text has a `null` literal outside strings.
fn has_null_literal(bytes: &[u8]) -> bool {
    let mut in_str = false;
    let mut esc = false;
    for (i, &b) in bytes.iter().enumerate() {
        if in_str {
            if esc {
                esc = false;
            } else if b == b'\\' {
                esc = true;
            } else if b == b'"' {
                in_str = false;
            }
        } else if b == b'"' {
            in_str = true;
        } else if b == b'n' && bytes[i..].starts_with(b"null") {
            return true;
        }
    }
    false
}

/// JSON pointer of the first `null` in a document.
fn first_null(v: &serde_json::Value, at: String) -> Option<String> {
    match v {
        serde_json::Value::Null => Some(at),
        serde_json::Value::Array(a) => a
            .iter()
            .enumerate()
            .find_map(|(i, x)| first_null(x, format!("{at}/{i}"))),
        serde_json::Value::Object(o) => o
            .iter()
            .find_map(|(k, x)| first_null(x, format!("{at}/{}", escape(k)))),
        _ => None,
    }
}

fn escape(s: &str) -> String {
    s.replace('~', "~0").replace('/', "~1")
}

fn pointer(path: &serde_path_to_error::Path) -> String {
    use serde_path_to_error::Segment;
    let mut out = String::new();
    for seg in path.iter() {
        match seg {
            Segment::Seq { index } => out.push_str(&format!("/{index}")),
            Segment::Map { key } => out.push_str(&format!("/{}", escape(key))),
            Segment::Enum { .. } | Segment::Unknown => {}
        }
    }
    out
}

fn strip_position(msg: &str) -> String {
    match msg.rfind(" at line ") {
        Some(i) => msg[..i].to_string(),
        None => msg.to_string(),
    }
}

impl<S, T> FromRequest<S> for JsonBody<T>
where
    S: Send + Sync,
    T: DeserializeOwned,
{
    type Rejection = ApiError;

    async fn from_request(req: Request, _state: &S) -> Result<Self, Self::Rejection> {
        match media_type(&req).as_deref() {
            Some("application/json") => {}
            Some(other) => {
                return Err(ApiError::MediaType(format!(
                    "expected application/json, got {other}"
                )));
            }
            None => {
                return Err(ApiError::MediaType(
                    "expected Content-Type: application/json".into(),
                ));
            }
        }
        let limit = req
            .extensions()
            .get::<BodyLimit>()
            .map_or(usize::MAX, |l| l.0);
        let bytes = body_bytes(req, limit).await?;
        decode_json(&bytes).map(JsonBody)
    }
}

/// The configured body limit, put into request extensions so extractors can report it.
#[derive(Debug, Clone, Copy)]
pub struct BodyLimit(pub usize);

/// Path parameters decoded into `T`. A path whose parameters do not decode (a
/// percent-encoded segment that is not UTF-8) can name no resource: it is answered 404
/// problem+json like any unknown id, instead of axum's plain-text 400.
pub struct PathParams<T>(pub T);

impl<S, T> axum::extract::FromRequestParts<S> for PathParams<T>
where
    S: Send + Sync,
    T: DeserializeOwned + Send,
{
    type Rejection = ApiError;

    async fn from_request_parts(
        parts: &mut axum::http::request::Parts,
        state: &S,
    ) -> Result<Self, Self::Rejection> {
        use axum::extract::Path;
        use axum::extract::rejection::PathRejection;
        match Path::<T>::from_request_parts(parts, state).await {
            Ok(Path(v)) => Ok(PathParams(v)),
            Err(PathRejection::FailedToDeserializePathParams(_)) => {
                Err(ApiError::NotFound(format!("resource {}", parts.uri.path())))
            }
            // Parameters the route does not have: a bug of the route table.
            Err(e) => Err(ApiError::internal(e)),
        }
    }
}

/// Query-string parameters decoded into `T`, with problem+json errors naming the parameter.
pub struct QueryParams<T>(pub T);

impl<S, T> axum::extract::FromRequestParts<S> for QueryParams<T>
where
    S: Send + Sync,
    T: DeserializeOwned,
{
    type Rejection = ApiError;

    async fn from_request_parts(
        parts: &mut axum::http::request::Parts,
        _state: &S,
    ) -> Result<Self, Self::Rejection> {
        let q = parts.uri.query().unwrap_or("");
        serde_urlencoded::from_str(q).map(QueryParams).map_err(|e| {
            let msg = e.to_string();
            // Name the parameter: the unknown one, or the first that fails on its own (every
            // query type here has only optional fields).
            let pairs: Vec<(String, String)> = serde_urlencoded::from_str(q).unwrap_or_default();
            let field = msg
                .strip_prefix("unknown field `")
                .and_then(|r| r.split('`').next())
                .map(|f| format!("/{f}"))
                .or_else(|| {
                    pairs.iter().find_map(|(k, v)| {
                        let one = serde_urlencoded::to_string([(k, v)]).ok()?;
                        serde_urlencoded::from_str::<T>(&one)
                            .is_err()
                            .then(|| format!("/{k}"))
                    })
                })
                .unwrap_or_default();
            ApiError::Validation(vec![FieldError {
                field,
                reason: format!("query string: {msg}"),
            }])
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Req {
        n: usize,
        x: f64,
        w: Vec<f64>,
        #[serde(default)]
        name: Option<String>,
    }

    fn problem_field(e: ApiError) -> (u16, String) {
        match e {
            ApiError::Validation(v) => (422, v[0].field.clone()),
            ApiError::Malformed(f) => (400, f.field),
            other => panic!("unexpected {other:?}"),
        }
    }

    #[test]
    fn integral_floats_fill_integer_fields_and_floats_stay_bit_exact() {
        let w: [f64; 5] = [1.0, 2.5, 1e300, 9_007_199_254_740_994.0, -3.0];
        let body = format!(r#"{{"n": 7.0, "x": -0.0, "w": {}}}"#, serde_json::json!(w));
        let r: Req = decode_json(body.as_bytes()).unwrap();
        assert_eq!((r.n, r.name.as_deref()), (7, None));
        assert_eq!(r.x.to_bits(), (-0.0f64).to_bits());
        for (a, b) in r.w.iter().zip(&w) {
            assert_eq!(a.to_bits(), b.to_bits());
        }
        // The same body with integers is read the same way on the one-pass path.
        let r: Req = decode_json(br#"{"n": 7, "x": 0.5, "w": []}"#).unwrap();
        assert_eq!((r.n, r.x), (7, 0.5));
    }

    #[test]
    fn non_integral_or_negative_numbers_still_name_the_integer_field() {
        for (body, field) in [
            (r#"{"n": 7.5, "x": 1, "w": []}"#, "/n"),
            (r#"{"n": -7.0, "x": 1, "w": []}"#, "/n"),
            (r#"{"n": 1e30, "x": 1, "w": []}"#, "/n"),
            (r#"{"n": 7.0, "x": 1, "w": [], "extra": 1.0}"#, "/extra"),
            (r#"{"n": 7.0, "x": "a", "w": []}"#, "/x"),
        ] {
            let e = decode_json::<Req>(body.as_bytes()).unwrap_err();
            assert_eq!(problem_field(e), (422, field.to_string()), "{body}");
        }
        // A float where a string belongs is reported as the client sent it.
        match decode_json::<Req>(br#"{"n": 1, "x": 1, "w": [], "name": 7.0}"#) {
            Err(ApiError::Validation(v)) => {
                assert_eq!(v[0].field, "/name");
                assert!(v[0].reason.contains("7.0"), "{}", v[0].reason);
            }
            other => panic!("{other:?}"),
        }
    }
}
