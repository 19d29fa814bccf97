//! `/v1/studies`: the paper's Monte-Carlo consistency study fanned out over the worker pool.
//! A study is a noiseless dataset, a phi0 job fitted on it, and one job per (sigma,
//! realization, criterion) that waits for phi0 and starts from its model; rows, summaries
//! and figures are computed from the jobs' results when asked for.

use axum::extract::{Path, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use serde::Serialize;

use super::error::ApiError;
use super::extract::JsonBody;
use super::{AppState, WriteGate, blocking};
use crate::nn::{InputTransform, Network};
use crate::pipeline::spec::{InitSpec, JobMetrics, JobSpec, StudyRun};
use crate::store::{
    Batch, DatasetSource, JobStatus, NewBatch, NewDataset, NewJob, NewStudy, Store, StudyRecord,
    new_id,
};
use crate::study::figures::{Figure, render};
use crate::study::{PlannedRun, Row, StudySpec, Summary, summarize};
use crate::train::CriterionKind;

/// The routes of this resource.
pub fn router() -> Router<AppState> {
    Router::new()
        .route("/v1/studies", axum::routing::post(create))
        .route("/v1/studies/{id}", get(show).delete(cancel))
        .route("/v1/studies/{id}/figures/{figure}", get(figure))
}

#[derive(Serialize)]
struct Progress {
    done: usize,
    total: usize,
}

#[derive(Serialize)]
struct Figures {
    parameter: String,
    test_residual: String,
    tracking: String,
}

#[derive(Serialize)]
struct StudyView {
    id: String,
    status: &'static str,
    progress: Progress,
    phi0_job_id: String,
    test_dataset_id: String,
    created_at: String,
    spec: StudySpec,
    rows: Vec<Row>,
    summary: Vec<Summary>,
    figures: Figures,
}

fn dataset(spec: &StudySpec, sigma: f64, seed: u64, name: String) -> Result<NewDataset, ApiError> {
    let sim = spec.simulation_for(sigma, seed);
    let sig = sim
        .run(None)
        .map_err(|e| ApiError::field(format!("/simulation{}", e.field), e.reason))?;
    Ok(NewDataset {
        name: Some(name),
        ts: sim.ts,
        source: DatasetSource::Simulation,
        simulation: Some(
            serde_json::to_value(&sim).map_err(|e| ApiError::Internal(e.to_string()))?,
        ),
        columns: vec![
            ("u".into(), sig.u),
            ("y".into(), sig.y),
            ("r".into(), sig.r),
            ("d".into(), sig.d),
        ]
        .into(),
    })
}

/// Most samples one study may simulate over all its datasets (it is written in one
/// transaction, so it is held in memory at once: 1e7 samples x 4 columns = 320 MB).
pub const MAX_STUDY_SAMPLES: usize = 10_000_000;

fn create_study(
    store: &dyn Store,
    spec: StudySpec,
    max_queue: usize,
    gate: &WriteGate,
) -> Result<StudyRecord, ApiError> {
    spec.validate().map_err(|(f, r)| ApiError::field(f, r))?;
    spec.simulation
        .closed_loop()
        .map_err(|e| ApiError::field(format!("/simulation{}", e.field), e.reason))?;
    let n = spec
        .simulation
        .reference()
        .map_err(|e| ApiError::field(format!("/simulation{}", e.field), e.reason))?
        .len();
    let net = Network::new(
        spec.simulation.ts,
        spec.model.lags,
        &InputTransform::Derivative,
        &spec.model.hidden,
    )
    .map_err(|e| ApiError::field(format!("/model{}", e.path), e.reason))?;
    if n <= net.lags + 1 {
        return Err(ApiError::field(
            "/simulation/reference",
            format!("{n} samples is too few for {} lags", net.lags),
        ));
    }
    let runs = spec.runs();
    let jobs = runs.len() + 1;
    if jobs > max_queue {
        // Waiting would not help: say so instead of 429.
        return Err(ApiError::field(
            "/realizations",
            format!(
                "the study is {jobs} jobs (phi0 and the runs); the queue holds at most {max_queue} (--max-queue)"
            ),
        ));
    }
    let datasets = spec.sigmas.len() * spec.realizations + 1;
    if datasets.saturating_mul(n) > MAX_STUDY_SAMPLES {
        return Err(ApiError::field(
            "/realizations",
            format!(
                "the study simulates {datasets} datasets of {n} samples; at most {MAX_STUDY_SAMPLES} samples in all"
            ),
        ));
    }
    // Early, before the simulations; the batch re-checks inside its transaction.
    let queued = super::queued_jobs(store)?;
    if queued + jobs > max_queue {
        return Err(ApiError::queue_full(queued, jobs, max_queue));
    }
    // Everything is checked: simulate the data (the noiseless set is also the test set),
    // then write datasets, phi0, the runs and the study in one transaction.
    let id = new_id("study");
    let mut batch = NewBatch {
        max_queued: Some(max_queue),
        ..NewBatch::default()
    };
    let clean_id = new_id("ds");
    batch.datasets.push((
        clean_id.clone(),
        dataset(&spec, 0.0, 0, format!("{id} noiseless"))?,
    ));
    let base = JobSpec {
        criterion: CriterionKind::Ls,
        dataset_id: clean_id.clone(),
        instruments: None,
        lags: spec.model.lags,
        hidden: spec.model.hidden.clone(),
        input_transform: None,
        init: InitSpec::Random {
            seed: spec.init_seed(),
        },
        optimizer: spec.phi0_optimizer,
        test_dataset_id: None,
        reference_model: None,
        reference_job_id: None,
        study_run: None,
        init_job_id: None,
    };
    let mut push_job = |job: &JobSpec, depends_on: Option<String>| -> Result<String, ApiError> {
        let job_id = new_id("job");
        batch.jobs.push((
            job_id.clone(),
            NewJob {
                criterion: job.criterion,
                dataset_id: job.dataset_id.clone(),
                uses: job.datasets(),
                spec: serde_json::to_value(job).map_err(|e| ApiError::Internal(e.to_string()))?,
                max_iterations: job.optimizer.max_iterations,
                depends_on,
                study_id: Some(id.clone()),
            },
        ));
        Ok(job_id)
    };
    let phi0 = push_job(&base, None)?;
    let mut run_datasets = Vec::new();
    let mut current: Option<(usize, usize, String)> = None;
    for run in &runs {
        let key = (run.sigma_index, run.realization);
        let ds_id = match &current {
            Some((s, r, ds)) if (*s, *r) == key => ds.clone(),
            _ => {
                gate.ensure_open()?;
                let seed = spec.noise_seed(run.sigma_index, run.realization);
                let name = format!("{id} sigma={} realization={}", run.sigma, run.realization);
                let ds_id = new_id("ds");
                run_datasets.push((ds_id.clone(), dataset(&spec, run.sigma, seed, name)?));
                current = Some((key.0, key.1, ds_id.clone()));
                ds_id
            }
        };
        let job = JobSpec {
            criterion: run.criterion,
            dataset_id: ds_id,
            instruments: (run.criterion == CriterionKind::Iv).then(|| spec.instruments.clone()),
            init: InitSpec::Job {
                job_id: phi0.clone(),
            },
            optimizer: spec.optimizer,
            test_dataset_id: Some(clean_id.clone()),
            reference_job_id: Some(phi0.clone()),
            study_run: Some(StudyRun {
                sigma: run.sigma,
                sigma_index: run.sigma_index,
                realization: run.realization,
            }),
            ..base.clone()
        };
        push_job(&job, Some(phi0.clone()))?;
    }
    batch.datasets.extend(run_datasets);
    batch.study = Some(NewStudy {
        id,
        spec: serde_json::to_value(&spec).map_err(|e| ApiError::Internal(e.to_string()))?,
        phi0_job_id: phi0,
        test_dataset_id: clean_id,
    });
    gate.enter_or_timeout()?;
    match store.write_batch(batch)? {
        Batch {
            study: Some(study), ..
        } => Ok(study),
        _ => Err(ApiError::Internal("a written batch lost its study".into())),
    }
}

async fn create(
    State(app): State<AppState>,
    gate: WriteGate,
    JsonBody(spec): JsonBody<StudySpec>,
) -> Result<Response, ApiError> {
    let max_queue = app.config.max_queue;
    let state = app.clone();
    let study =
        blocking(move || create_study(state.store.as_ref(), spec, max_queue, &gate)).await?;
    app.pool.notify();
    let state = app.clone();
    let sid = study.id.clone();
    let view = blocking(move || view(state.store.as_ref(), &sid)).await?;
    Ok((
        StatusCode::ACCEPTED,
        [(header::LOCATION, format!("/v1/studies/{}", study.id))],
        Json(view),
    )
        .into_response())
}

/// What a study's jobs say about it.
struct Collected {
    spec: StudySpec,
    rows: Vec<Row>,
    status: &'static str,
    progress: Progress,
    phi0_w031: Option<f64>,
}

/// Rows, status and the phi0 value of W0(3,1), from the study's jobs.
fn collect(store: &dyn Store, study: &StudyRecord) -> Result<Collected, ApiError> {
    let spec: StudySpec = serde_json::from_value(study.spec.clone())
        .map_err(|e| ApiError::Internal(e.to_string()))?;
    let jobs = store.study_jobs(&study.id)?;
    let total = jobs.len();
    let done = jobs.iter().filter(|(j, _)| j.status.is_final()).count();
    let mut rows = Vec::new();
    let mut phi0_w031 = None;
    let mut phi0_status = JobStatus::Queued;
    for (job, result) in &jobs {
        let metrics: Option<JobMetrics> = result
            .as_ref()
            .and_then(|r| serde_json::from_value(r["metrics"].clone()).ok());
        let js: JobSpec = serde_json::from_value(job.spec.clone())
            .map_err(|e| ApiError::Internal(e.to_string()))?;
        match js.study_run {
            None => {
                phi0_status = job.status;
                phi0_w031 = metrics.as_ref().and_then(|m| m.w0_31);
            }
            Some(run) => {
                let planned = PlannedRun {
                    sigma_index: run.sigma_index,
                    sigma: run.sigma,
                    realization: run.realization,
                    criterion: js.criterion,
                };
                rows.push(Row::new(
                    &planned,
                    Some(job.id.clone()),
                    job.status.as_str(),
                    metrics.as_ref(),
                ));
            }
        }
    }
    let any_running = jobs.iter().any(|(j, _)| j.status == JobStatus::Running);
    let status = if study.cancelled {
        "cancelled"
    } else if matches!(phi0_status, JobStatus::Failed | JobStatus::Cancelled) {
        "failed"
    } else if done == total {
        if jobs.iter().all(|(j, _)| j.status == JobStatus::Succeeded) {
            "succeeded"
        } else {
            "failed"
        }
    } else if any_running || done > 0 {
        "running"
    } else {
        "queued"
    };
    Ok(Collected {
        spec,
        rows,
        status,
        progress: Progress { done, total },
        phi0_w031,
    })
}

fn view(store: &dyn Store, id: &str) -> Result<StudyView, ApiError> {
    let study = store
        .get_study(id)?
        .ok_or_else(|| ApiError::NotFound(format!("study {id}")))?;
    let Collected {
        spec,
        rows,
        status,
        progress,
        ..
    } = collect(store, &study)?;
    let summary = summarize(&spec, &rows);
    let fig = |f: Figure| format!("/v1/studies/{id}/figures/{}.svg", f.name());
    Ok(StudyView {
        id: study.id.clone(),
        status,
        progress,
        phi0_job_id: study.phi0_job_id.clone(),
        test_dataset_id: study.test_dataset_id.clone(),
        created_at: study.created_at.clone(),
        spec,
        rows,
        summary,
        figures: Figures {
            parameter: fig(Figure::Parameter),
            test_residual: fig(Figure::TestResidual),
            tracking: fig(Figure::Tracking),
        },
    })
}

async fn show(
    State(app): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<StudyView>, ApiError> {
    Ok(Json(blocking(move || view(app.store.as_ref(), &id)).await?))
}

async fn cancel(
    State(app): State<AppState>,
    gate: WriteGate,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let state = app.clone();
    let key = id.clone();
    gate.enter_or_timeout()?;
    let v = blocking(move || -> Result<StudyView, ApiError> {
        let store = state.store.as_ref();
        store
            .get_study(&key)?
            .ok_or_else(|| ApiError::NotFound(format!("study {key}")))?;
        for job in store.cancel_study(&key)? {
            state.pool.cancel(&job);
        }
        view(store, &key)
    })
    .await?;
    Ok((StatusCode::ACCEPTED, Json(v)).into_response())
}

async fn figure(
    State(app): State<AppState>,
    Path((id, name)): Path<(String, String)>,
) -> Result<Response, ApiError> {
    let fig = name
        .strip_suffix(".svg")
        .and_then(Figure::parse)
        .ok_or_else(|| {
            ApiError::NotFound(format!(
                "figure {name} (parameter.svg, test_residual.svg, tracking.svg)"
            ))
        })?;
    let svg = blocking(move || -> Result<String, ApiError> {
        let store = app.store.as_ref();
        let study = store
            .get_study(&id)?
            .ok_or_else(|| ApiError::NotFound(format!("study {id}")))?;
        let c = collect(store, &study)?;
        let phi0 = if fig == Figure::Parameter {
            c.phi0_w031
        } else {
            None
        };
        render(fig, &c.spec, &c.rows, phi0).map_err(ApiError::Internal)
    })
    .await?;
    Ok(([(header::CONTENT_TYPE, "image/svg+xml")], svg).into_response())
}
