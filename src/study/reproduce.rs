//! `ivnn reproduce`: the study in-process, without a server, on a pool of `workers`
//! threads; writes rows (CSV), summaries (Markdown) and the figures (SVG).

use std::ops::ControlFlow;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use rayon::prelude::*;

use super::figures::{Figure, FigureError, draw};
use super::{PlannedRun, Row, StudySpec, Summary, summarize};
use crate::control::LoopSignals;
use crate::control::simulation::SimulationError;
use crate::nn::{ModelError, Network};
use crate::pipeline::{
    Judges, PHI0_RESTARTS, PipelineError, TrainingData, best_restart, metrics, train_from,
};
use crate::train::metrics::parameter_distance;
use crate::train::{CriterionKind, LmReport, LmState, Progress};

/// What a reproduction produced.
pub struct Reproduction {
    /// One row per run, in plan order.
    pub rows: Vec<Row>,
    /// Per (sigma, criterion, metric) statistics.
    pub summaries: Vec<Summary>,
    /// The noiseless fit.
    pub phi0: Network,
    /// Its train residual rms, N.
    pub phi0_rms: f64,
    /// Seconds to fit phi0.
    pub phi0_seconds: f64,
    /// Seconds for everything.
    pub seconds: f64,
}

/// Why the study cannot be reproduced or its outputs written.
#[derive(Debug, thiserror::Error)]
pub enum ReproduceError {
    /// The study spec is invalid at `field` (a JSON pointer).
    #[error("{field}: {reason}")]
    Spec {
        /// JSON pointer into the spec.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// A closed-loop simulation cannot run.
    #[error(transparent)]
    Simulation(#[from] SimulationError),
    /// The model architecture is invalid.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// A training cannot be set up on its data.
    #[error(transparent)]
    Pipeline(#[from] PipelineError),
    /// The worker threads cannot be started.
    #[error(transparent)]
    Threads(#[from] rayon::ThreadPoolBuildError),
    /// An output file or folder cannot be written.
    #[error("{path}: {source}")]
    Write {
        /// The folder, or the file's name.
        path: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A figure cannot be drawn.
    #[error(transparent)]
    Figure(#[from] FigureError),
}

/// How one run of the grid went, iteration by iteration: what `examples/study_convergence`
/// measures the time to convergence from.
#[derive(Debug, Clone, PartialEq)]
pub struct RunTrace {
    /// The criterion's value at phi0 (N² for LS).
    pub cost_initial: f64,
    /// The criterion's value after each iteration (N² for LS).
    pub cost_history: Vec<f64>,
    /// Seconds from the start of the training (the objective's setup included) to the end
    /// of each iteration.
    pub seconds: Vec<f64>,
    /// `|phi - phi0|` after each iteration: how far the run has drifted from phi0.
    pub parameter_distance: Vec<f64>,
    /// Why the optimizer stopped.
    pub termination: crate::train::Termination,
}

/// Runs the study. `progress(done, total)` is called after each training (phi0 included).
pub fn run(
    spec: &StudySpec,
    workers: usize,
    progress: impl Fn(usize, usize) + Sync,
) -> Result<Reproduction, ReproduceError> {
    run_traced(spec, workers, progress, |_, _| {})
}

/// As [`run`], handing `trace` each run of the grid (not phi0's fit) with its iterations'
/// costs and times, as the run ends (in completion order, from the worker threads).
pub fn run_traced(
    spec: &StudySpec,
    workers: usize,
    progress: impl Fn(usize, usize) + Sync,
    trace: impl Fn(&PlannedRun, &RunTrace) + Sync,
) -> Result<Reproduction, ReproduceError> {
    spec.validate()
        .map_err(|(field, reason)| ReproduceError::Spec { field, reason })?;
    let started = Instant::now();
    let clean_spec = spec.simulation_for(0.0, 0);
    let cl = clean_spec.closed_loop()?;
    let clean = clean_spec.run(None)?;
    let runs = spec.runs();
    let total = runs.len() + 1;
    let (phi0, rep0) = fit_phi0(spec, &clean, clean_spec.ts)?;
    let phi0_seconds = started.elapsed().as_secs_f64();
    let phi0_rms = (rep0.cost_final / (clean.u.len() - spec.model.lags) as f64).sqrt();
    progress(1, total);
    let done = AtomicUsize::new(1);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(workers.max(1))
        .thread_name(|i| format!("ivnn-study-{i}"))
        .build()?;
    let judges = Judges {
        test: Some((&clean.u, &clean.y, &[])),
        reference: Some(&phi0),
        closed_loop: Some((&cl, &clean.r)),
    };
    let rows: Vec<Result<Row, ReproduceError>> = pool.install(|| {
        runs.par_iter()
            .map(|run| {
                let row = train_run(spec, run, &phi0, &judges, &trace)?;
                progress(done.fetch_add(1, Ordering::Relaxed) + 1, total);
                Ok(row)
            })
            .collect()
    });
    let rows: Vec<Row> = rows.into_iter().collect::<Result<_, _>>()?;
    let summaries = summarize(spec, &rows);
    Ok(Reproduction {
        rows,
        summaries,
        phi0,
        phi0_rms,
        phi0_seconds,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// phi0: LS on the noiseless data from a seeded random init.
fn fit_phi0(
    spec: &StudySpec,
    clean: &LoopSignals,
    ts: f64,
) -> Result<(Network, LmReport), ReproduceError> {
    let mut start = Network::from_architecture(ts, spec.model.lags, None, &spec.model.hidden)?;
    let data = TrainingData {
        u: &clean.u,
        y: &clean.y,
        r: Some(&clean.r),
        instrument_y: None,
        experiments: &[],
    };
    let optimizer = &spec.phi0_optimizer;
    let (seed, ls) = (spec.init_seed(), CriterionKind::Ls);
    let best = best_restart(&start, seed, PHI0_RESTARTS, ls, None, &data, optimizer)?;
    let resume = best.map(|(net, st)| {
        start = net;
        st
    });
    if resume.is_none() {
        start.randomize(seed);
    }
    let continue_ = |_: &Progress, _: &LmState| ControlFlow::Continue(());
    Ok(train_from(
        &start, resume, ls, None, &data, optimizer, continue_,
    )?)
}

/// One run of the grid: its noisy realization, trained from phi0 and judged.
fn train_run(
    spec: &StudySpec,
    run: &PlannedRun,
    phi0: &Network,
    judges: &Judges,
    trace: &impl Fn(&PlannedRun, &RunTrace),
) -> Result<Row, ReproduceError> {
    let sim = spec.simulation_for(run.sigma, spec.noise_seed(run.sigma_index, run.realization));
    let sig = sim.run(None)?;
    let data = TrainingData {
        u: &sig.u,
        y: &sig.y,
        r: Some(&sig.r),
        instrument_y: None,
        experiments: &[],
    };
    let t = Instant::now();
    let ins = (run.criterion == CriterionKind::Iv).then_some(&spec.instruments);
    let (mut times, mut drift) = (Vec::new(), Vec::new());
    let record = |_: &Progress, st: &LmState| {
        times.push(t.elapsed().as_secs_f64());
        drift.push(parameter_distance(&st.params, &phi0.params));
        ControlFlow::Continue(())
    };
    let (kind, opts) = (run.criterion, &spec.optimizer);
    let (trained, rep) = train_from(phi0, None, kind, ins, &data, opts, record)?;
    let seconds = t.elapsed().as_secs_f64();
    trace(
        run,
        &RunTrace {
            cost_initial: rep.cost_initial,
            cost_history: rep.cost_history.clone(),
            seconds: times,
            parameter_distance: drift,
            termination: rep.termination,
        },
    );
    let m = metrics(
        phi0,
        &trained,
        &rep,
        run.criterion,
        ins,
        &data,
        judges,
        seconds,
    )?;
    Ok(Row::new(run, None, "succeeded", Some(&m)))
}

/// Writes `rows.csv`, `summary.md` and the three SVG figures into `dir`.
pub fn write_outputs(
    dir: &Path,
    spec: &StudySpec,
    rep: &Reproduction,
) -> Result<(), ReproduceError> {
    std::fs::create_dir_all(dir).map_err(|source| ReproduceError::Write {
        path: dir.display().to_string(),
        source,
    })?;
    let write = |name: &str, text: &str| {
        std::fs::write(dir.join(name), text).map_err(|source| ReproduceError::Write {
            path: name.to_string(),
            source,
        })
    };
    write("rows.csv", &super::rows_csv(&rep.rows))?;
    write("summary.md", &super::summary_markdown(spec, &rep.summaries))?;
    for fig in Figure::ALL {
        let phi0 = if fig == Figure::Parameter {
            rep.phi0.w0_31()
        } else {
            None
        };
        write(
            &format!("{}.svg", fig.name()),
            &draw(fig, spec, &rep.rows, phi0)?,
        )?;
    }
    Ok(())
}
