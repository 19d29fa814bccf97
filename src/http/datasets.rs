//! `/v1/datasets`: upload (JSON or CSV), list, metadata (arrays on request), delete.

use axum::Json;
use axum::extract::{Request, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;

use super::error::{ApiError, FieldError};
use super::extract::{BodyLimit, PathParams, QueryParams, body_bytes, decode_json, media_type};
use super::routes::{Routes, get};
use super::{AppState, Page, PageQuery, WriteGate, blocking};
use crate::domain::datasets::{
    MAX_SAMPLES, check_ts, experiment_blocks, ts_from_t, upload as new_upload, upload_experiments,
};
use crate::store::{Columns, DatasetMeta, DeleteOutcome};

/// The routes of this resource.
pub fn routes() -> Routes {
    Routes::new()
        .route("/v1/datasets", get(list).post(upload))
        .route("/v1/datasets/{id}", get(show).delete(remove))
}

/// A JSON upload: the flat form `{ts, u, y, r?}` (one experiment) or
/// `{ts, experiments: [{u, y, r?}, ...]}`.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct UploadJson {
    ts: f64,
    #[serde(default)]
    u: Option<Vec<f64>>,
    #[serde(default)]
    y: Option<Vec<f64>>,
    #[serde(default)]
    r: Option<Vec<f64>>,
    #[serde(default)]
    experiments: Option<Vec<ExperimentJson>>,
    #[serde(default)]
    name: Option<String>,
}

/// One experiment of a JSON upload.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ExperimentJson {
    u: Vec<f64>,
    y: Vec<f64>,
    #[serde(default)]
    r: Option<Vec<f64>>,
}

impl ExperimentJson {
    fn columns(self) -> Columns {
        let mut cols = vec![("u".to_string(), self.u), ("y".to_string(), self.y)];
        if let Some(r) = self.r {
            cols.push(("r".to_string(), r));
        }
        Columns(cols)
    }
}

/// What an upload parses into: one experiment's columns, or several experiments'.
enum Parsed {
    One(Columns),
    Several(Vec<Columns>),
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct UploadQuery {
    #[serde(default)]
    ts: Option<f64>,
    #[serde(default)]
    name: Option<String>,
}

/// A CSV body that does not parse (400).
fn bad_csv(reason: String) -> ApiError {
    ApiError::Malformed(FieldError::new("", reason))
}

/// The columns of a CSV upload, named by its header row, and the `experiment` column's
/// labels when there is one (kept as text, not a signal).
fn parse_csv(bytes: &[u8]) -> Result<(Columns, Option<Vec<String>>), ApiError> {
    let mut rdr = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_reader(bytes);
    let headers = csv_headers(&mut rdr)?;
    let label_col = headers.iter().position(|h| h == "experiment");
    let mut labels = label_col.map(|_| Vec::new());
    let mut cols: Vec<(String, Vec<f64>)> =
        headers.iter().map(|h| (h.clone(), Vec::new())).collect();
    for (line, rec) in rdr.records().enumerate() {
        let rec = rec.map_err(|e| bad_csv(format!("CSV row {}: {e}", line + 1)))?;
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
            if Some(j) == label_col {
                if let Some(l) = labels.as_mut() {
                    l.push(field.to_string());
                }
                continue;
            }
            let v: f64 = field.parse().map_err(|_| {
                ApiError::field(
                    format!("/{}/{line}", headers[j]),
                    format!("{field:?} is not a number"),
                )
            })?;
            cols[j].1.push(v);
        }
    }
    if let Some(j) = label_col {
        cols.remove(j);
    }
    Ok((Columns(cols), labels))
}

/// The header row, lowercased: known columns, each once, u and y among them.
fn csv_headers(rdr: &mut csv::Reader<&[u8]>) -> Result<Vec<String>, ApiError> {
    let headers: Vec<String> = rdr
        .headers()
        .map_err(|e| bad_csv(format!("CSV header: {e}")))?
        .iter()
        .map(|h| h.to_ascii_lowercase())
        .collect();
    let mut seen = std::collections::HashSet::new();
    for h in &headers {
        if !["u", "y", "r", "t", "experiment"].contains(&h.as_str()) {
            return Err(ApiError::field(
                format!("/{h}"),
                "unknown CSV column; allowed: u, y, r, t, experiment",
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
    Ok(headers)
}

async fn upload(
    State(app): State<AppState>,
    gate: WriteGate,
    QueryParams(q): QueryParams<UploadQuery>,
    req: Request,
) -> Result<Response, ApiError> {
    if let Some(ts) = q.ts {
        check_ts(ts)?;
    }
    let limit = req
        .extensions()
        .get::<BodyLimit>()
        .map_or(usize::MAX, |l| l.0);
    let media = media_type(&req);
    let bytes = body_bytes(req, limit).await?;
    let (ts, name, parsed) = match media.as_deref() {
        Some("application/json") => from_json(&bytes)?,
        Some("text/csv") => from_csv(&bytes, q)?,
        other => {
            return Err(ApiError::MediaType(format!(
                "expected application/json or text/csv, got {}",
                other.unwrap_or("no Content-Type")
            )));
        }
    };
    let ds = match parsed {
        Parsed::One(columns) => new_upload(ts, name, columns)?,
        Parsed::Several(experiments) => upload_experiments(ts, name, experiments)?,
    };
    gate.enter_or_timeout()?;
    let meta = blocking(move || app.store.insert_dataset(ds)).await?;
    Ok(created(&meta))
}

/// Sample time (s), name and columns of a JSON upload.
fn from_json(bytes: &[u8]) -> Result<(f64, Option<String>, Parsed), ApiError> {
    let body: UploadJson = decode_json(bytes)?;
    let parsed = match (body.experiments, body.u, body.y) {
        (Some(ex), None, None) if body.r.is_none() => {
            Parsed::Several(ex.into_iter().map(ExperimentJson::columns).collect())
        }
        (Some(_), _, _) => {
            return Err(ApiError::field(
                "/experiments",
                "give either experiments or the flat u, y, r, not both",
            ));
        }
        (None, Some(u), Some(y)) => Parsed::One(ExperimentJson { u, y, r: body.r }.columns()),
        (None, u, _) => {
            let missing = if u.is_none() { "/u" } else { "/y" };
            return Err(ApiError::field(
                missing,
                "required (or give experiments: [{u, y, r?}, ...])",
            ));
        }
    };
    Ok((body.ts, body.name, parsed))
}

/// Sample time (s, from the query or a `t` column), name and columns (u, y, r) of a CSV
/// upload.
fn from_csv(bytes: &[u8], q: UploadQuery) -> Result<(f64, Option<String>, Parsed), ApiError> {
    let (mut cols, labels) = parse_csv(bytes)?;
    let blocks = labels.as_deref().map(experiment_blocks).transpose()?;
    // With experiments, each may restart its clock: ts comes from the first one's t.
    let first = blocks.as_ref().and_then(|b| b.first().copied());
    let t = cols
        .iter()
        .position(|c| c.0 == "t")
        .map(|i| cols.0.remove(i).1)
        .map(|mut t| {
            t.truncate(first.unwrap_or(t.len()));
            t
        });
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
    let parsed = match blocks {
        None => Parsed::One(cols),
        Some(lengths) => Parsed::Several(split_experiments(&cols, &lengths)),
    };
    Ok((ts, q.name, parsed))
}

/// Columns cut into consecutive experiments of the given lengths.
fn split_experiments(cols: &Columns, lengths: &[usize]) -> Vec<Columns> {
    let mut start = 0;
    lengths
        .iter()
        .map(|&len| {
            let part = cols
                .iter()
                .map(|(n, v)| (n.clone(), v[start..start + len].to_vec()))
                .collect();
            start += len;
            Columns(part)
        })
        .collect()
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
    PathParams(id): PathParams<String>,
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
    let mut value = serde_json::to_value(&meta).map_err(ApiError::internal)?;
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
    PathParams(id): PathParams<String>,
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
