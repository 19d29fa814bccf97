//! `/v1/datasets`: upload (JSON or CSV), list, metadata (arrays on request), delete.

use axum::extract::{Path, Request, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use serde::Deserialize;

use super::error::{ApiError, FieldError};
use super::extract::{BodyLimit, QueryParams, body_bytes, decode_json, media_type};
use super::{AppState, Page, PageQuery, WriteGate, blocking};
use crate::store::{Columns, DatasetMeta, DatasetSource, DeleteOutcome, NewDataset};

/// Most samples per dataset column (10 million: 2.8 h at 1 kHz, 80 MB per column).
pub const MAX_SAMPLES: usize = 10_000_000;

/// The routes of this resource.
pub fn router() -> Router<AppState> {
    Router::new()
        .route("/v1/datasets", get(list).post(upload))
        .route("/v1/datasets/{id}", get(show).delete(remove))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct UploadJson {
    ts: f64,
    u: Vec<f64>,
    y: Vec<f64>,
    #[serde(default)]
    r: Option<Vec<f64>>,
    #[serde(default)]
    name: Option<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct UploadQuery {
    #[serde(default)]
    ts: Option<f64>,
    #[serde(default)]
    name: Option<String>,
}

/// Checks signals of a dataset: equal lengths, finite, within the limits.
pub fn validate_columns(ts: f64, columns: &Columns) -> Result<(), ApiError> {
    let mut errors = Vec::new();
    if !(ts.is_finite() && ts > 0.0) {
        errors.push(FieldError {
            field: "/ts".into(),
            reason: "sample time must be positive and finite (s)".into(),
        });
    }
    let n = columns.first().map_or(0, |c| c.1.len());
    for (name, data) in columns.iter() {
        if data.len() != n {
            errors.push(FieldError {
                field: format!("/{name}"),
                reason: format!("has {} samples, {} has {n}", data.len(), columns[0].0),
            });
        }
        if data.len() > MAX_SAMPLES {
            errors.push(FieldError {
                field: format!("/{name}"),
                reason: format!("has {} samples, at most {MAX_SAMPLES} allowed", data.len()),
            });
        }
        if let Some(i) = data.iter().position(|v| !v.is_finite()) {
            errors.push(FieldError {
                field: format!("/{name}/{i}"),
                reason: "must be a finite number".into(),
            });
        }
    }
    if n < 3 {
        errors.push(FieldError {
            field: "/u".into(),
            reason: format!("a dataset needs at least 3 samples, got {n}"),
        });
    }
    if errors.is_empty() {
        Ok(())
    } else {
        Err(ApiError::Validation(errors))
    }
}

fn parse_csv(bytes: &[u8]) -> Result<Columns, ApiError> {
    let bad = |reason: String| {
        ApiError::Malformed(FieldError {
            field: String::new(),
            reason,
        })
    };
    let mut rdr = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_reader(bytes);
    let headers: Vec<String> = rdr
        .headers()
        .map_err(|e| bad(format!("CSV header: {e}")))?
        .iter()
        .map(|h| h.to_ascii_lowercase())
        .collect();
    let mut seen = std::collections::HashSet::new();
    for h in &headers {
        if !["u", "y", "r", "t"].contains(&h.as_str()) {
            return Err(ApiError::field(
                format!("/{h}"),
                "unknown CSV column; allowed: u, y, r, t",
            ));
        }
        if !seen.insert(h.clone()) {
            return Err(ApiError::field(format!("/{h}"), "column appears twice"));
        }
    }
    for need in ["u", "y"] {
        if !seen.contains(need) {
            return Err(ApiError::field(
                format!("/{need}"),
                "required CSV column is missing",
            ));
        }
    }
    let mut cols: Vec<(String, Vec<f64>)> =
        headers.iter().map(|h| (h.clone(), Vec::new())).collect();
    for (line, rec) in rdr.records().enumerate() {
        let rec = rec.map_err(|e| bad(format!("CSV row {}: {e}", line + 1)))?;
        if rec.len() != headers.len() {
            return Err(ApiError::field(
                format!("/{}", headers[0]),
                format!(
                    "row {} has {} fields, the header {}",
                    line + 1,
                    rec.len(),
                    headers.len()
                ),
            ));
        }
        if line >= MAX_SAMPLES {
            return Err(ApiError::field(
                "/u",
                format!("at most {MAX_SAMPLES} samples allowed"),
            ));
        }
        for (j, field) in rec.iter().enumerate() {
            let v: f64 = field.parse().map_err(|_| {
                ApiError::field(
                    format!("/{}/{line}", headers[j]),
                    format!("{field:?} is not a number"),
                )
            })?;
            cols[j].1.push(v);
        }
    }
    Ok(Columns(cols))
}

/// Sample time from a `t` column: its mean step, which must be uniform to 1e-6 relative.
fn ts_from_t(t: &[f64]) -> Result<f64, ApiError> {
    if t.len() < 2 {
        return Err(ApiError::field("/t", "needs at least 2 samples to give ts"));
    }
    let ts = (t[t.len() - 1] - t[0]) / (t.len() - 1) as f64;
    for (i, w) in t.windows(2).enumerate() {
        if ((w[1] - w[0]) - ts).abs() > 1e-6 * ts.abs() {
            return Err(ApiError::field(
                format!("/t/{}", i + 1),
                format!(
                    "time steps must be uniform; step {} differs from the mean {ts}",
                    w[1] - w[0]
                ),
            ));
        }
    }
    Ok(ts)
}

async fn upload(
    State(app): State<AppState>,
    gate: WriteGate,
    QueryParams(q): QueryParams<UploadQuery>,
    req: Request,
) -> Result<Response, ApiError> {
    if let Some(ts) = q.ts
        && !(ts.is_finite() && ts > 0.0)
    {
        return Err(ApiError::field(
            "/ts",
            "sample time must be positive and finite (s)",
        ));
    }
    let limit = req
        .extensions()
        .get::<BodyLimit>()
        .map_or(usize::MAX, |l| l.0);
    let media = media_type(&req);
    let bytes = body_bytes(req, limit).await?;
    let (ts, name, columns) = match media.as_deref() {
        Some("application/json") => {
            let body: UploadJson = decode_json(&bytes)?;
            let mut cols = vec![("u".to_string(), body.u), ("y".to_string(), body.y)];
            if let Some(r) = body.r {
                cols.push(("r".to_string(), r));
            }
            (body.ts, body.name, Columns(cols))
        }
        Some("text/csv") => {
            let mut cols = parse_csv(&bytes)?;
            let t = cols
                .iter()
                .position(|c| c.0 == "t")
                .map(|i| cols.0.remove(i).1);
            let ts = match (q.ts, t) {
                (Some(ts), _) => ts,
                (None, Some(t)) => ts_from_t(&t)?,
                (None, None) => {
                    return Err(ApiError::field(
                        "/ts",
                        "give the sample time as ?ts=SECONDS or a t column",
                    ));
                }
            };
            // Store in the canonical order u, y, r.
            cols.0
                .sort_by_key(|c| ["u", "y", "r"].iter().position(|n| *n == c.0));
            (ts, q.name, cols)
        }
        other => {
            return Err(ApiError::MediaType(format!(
                "expected application/json or text/csv, got {}",
                other.unwrap_or("no Content-Type")
            )));
        }
    };
    validate_columns(ts, &columns)?;
    gate.enter_or_timeout()?;
    let meta = blocking(move || {
        app.store.insert_dataset(NewDataset {
            name,
            ts,
            source: DatasetSource::Upload,
            simulation: None,
            columns,
        })
    })
    .await?;
    Ok(created(&meta))
}

/// `201 Created` with the dataset and its Location.
pub fn created(meta: &DatasetMeta) -> Response {
    (
        StatusCode::CREATED,
        [(header::LOCATION, format!("/v1/datasets/{}", meta.id))],
        Json(meta),
    )
        .into_response()
}

async fn list(
    State(app): State<AppState>,
    QueryParams(q): QueryParams<PageQuery>,
) -> Result<Json<Page<DatasetMeta>>, ApiError> {
    let (a, b) = (app.store.clone(), app.store.clone());
    let page = q
        .fetch(
            "dataset",
            move |id| Ok(a.get_dataset(id)?.is_some()),
            move |after, n| b.list_datasets(after, n),
            |d| d.id.clone(),
        )
        .await?;
    Ok(Json(page))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ShowQuery {
    #[serde(default)]
    include: Option<String>,
}

async fn show(
    State(app): State<AppState>,
    Path(id): Path<String>,
    QueryParams(q): QueryParams<ShowQuery>,
) -> Result<Response, ApiError> {
    let with_data = match q.include.as_deref() {
        None => false,
        Some("data") => true,
        Some(other) => {
            return Err(ApiError::field(
                "/include",
                format!("unknown value {other:?}; the only option is \"data\""),
            ));
        }
    };
    let store = app.store.clone();
    let key = id.clone();
    let meta = blocking(move || store.get_dataset(&key))
        .await?
        .ok_or_else(|| ApiError::NotFound(format!("dataset {id}")))?;
    let mut value = serde_json::to_value(&meta).map_err(|e| ApiError::Internal(e.to_string()))?;
    if with_data {
        let cols = blocking(move || app.store.get_columns(&id))
            .await?
            .unwrap_or_default();
        let data: serde_json::Map<String, serde_json::Value> = cols
            .0
            .into_iter()
            .map(|(n, v)| (n, serde_json::json!(v)))
            .collect();
        value["data"] = serde_json::Value::Object(data);
    }
    Ok(Json(value).into_response())
}

async fn remove(
    State(app): State<AppState>,
    gate: WriteGate,
    Path(id): Path<String>,
) -> Result<StatusCode, ApiError> {
    let key = id.clone();
    gate.enter_or_timeout()?;
    match blocking(move || app.store.delete_dataset(&key)).await? {
        DeleteOutcome::Deleted => Ok(StatusCode::NO_CONTENT),
        DeleteOutcome::NotFound => Err(ApiError::NotFound(format!("dataset {id}"))),
        DeleteOutcome::InUse(job) => Err(ApiError::Conflict(format!(
            "dataset {id} is used by unfinished job {job}; cancel it or wait for it to end"
        ))),
    }
}
