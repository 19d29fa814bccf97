//! `ivnn reproduce`: the study in-process, without a server, on a pool of `workers`
//! threads; writes rows (CSV), summaries (Markdown) and the figures (SVG).

use std::ops::ControlFlow;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use rayon::prelude::*;

use super::figures::{Figure, FigureError, draw};
use super::{PlannedRun, Row, StudySpec, Summary, summarize};
use crate::control::simulation::SimulationError;
use crate::nn::{ModelError, Network};
use crate::pipeline::spec::{JobMetrics, JobSpec};
use crate::pipeline::{self, Judges, PipelineError, Supervision, TrainingData, Unsupervised};
use crate::train::metrics::parameter_distance;
use crate::train::{LmState, Progress};

/// What a reproduction produced.
pub struct Reproduction {
    /// One row per run, in plan order.
    pub rows: Vec<Row>,
    /// Per (sigma, criterion, metric) statistics.
    pub summaries: Vec<Summary>,
    /// The noiseless fit.
    pub phi0: Network,
    /// Its metrics on the noiseless set and loop.
    pub phi0_metrics: JobMetrics,
    /// Its train residual rms, N.
    pub phi0_rms: f64,
    /// Seconds to fit phi0 (where it was fitted, when it was shared).
    pub phi0_seconds: f64,
    /// phi0 was taken from an earlier study ([`run_sharing_phi0`]), not fitted here.
    pub phi0_reused: bool,
    /// Seconds for everything.
    pub seconds: f64,
    /// Runs trained (phi0 not counted); the others repeat a noiseless run bit for bit and
    /// took its results ([`twins`]).
    pub trained: usize,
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
    /// The criterion's value at the run's start (N² for LS).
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
/// Every run is the job the study would queue on a server, trained by the same
/// [`pipeline::fit`] the workers call.
pub fn run(
    spec: &StudySpec,
    workers: usize,
    progress: impl Fn(usize, usize) + Sync,
) -> Result<Reproduction, ReproduceError> {
    run_traced(spec, workers, progress, |_, _| {})
}

/// As [`run`], handing `trace` each run of the grid (not phi0's fit) with its iterations'
/// costs and times, as the run ends (in completion order, from the worker threads; a run
/// that repeats an earlier one bit for bit, see [`twins`], after all trainings, with
/// that one's trace).
pub fn run_traced(
    spec: &StudySpec,
    workers: usize,
    progress: impl Fn(usize, usize) + Sync,
    trace: impl Fn(&PlannedRun, &RunTrace) + Sync,
) -> Result<Reproduction, ReproduceError> {
    run_sharing_phi0(spec, workers, &mut None, progress, trace)
}

/// The noiseless fit of a study, with the job and the experiment it was fitted from, so
/// that a study with the same two (the practical question's studies, one per P) takes it
/// instead of fitting it again: the fit is deterministic, so it would be the same to the
/// bit.
#[derive(Debug, Clone)]
pub struct Phi0 {
    job: JobSpec,
    experiment: crate::control::simulation::SimulationSpec,
    network: Network,
    metrics: JobMetrics,
    rms: f64,
    seconds: f64,
}

/// Fits phi0 on the study's noiseless experiment (`experiment`, its loop `cl` and its
/// signals `clean`, simulated once by the caller), as a server's phi0 job would.
fn fit_phi0(
    spec: &StudySpec,
    experiment: &crate::control::simulation::SimulationSpec,
    cl: &crate::control::ClosedLoop,
    clean: &crate::control::LoopSignals,
) -> Result<Phi0, ReproduceError> {
    let started = Instant::now();
    let job = spec.phi0_job(PHI0);
    let data = TrainingData::single(&clean.u, &clean.y, Some(&clean.r));
    // phi0's job starts from a seeded init: it names no earlier job.
    let f = pipeline::fit(&job, experiment.ts, None, &data, &mut Unsupervised)?;
    let seconds = started.elapsed().as_secs_f64();
    let clean_judges = Judges {
        test: Some((&clean.u, &clean.y, &[])),
        validation: None,
        reference: None,
        closed_loop: Some((cl, &clean.r)),
    };
    let metrics = f.metrics(&job, &data, &clean_judges, seconds)?;
    let rep = &f.report;
    let rms = (rep.cost_final / (clean.u.len() - spec.model.lags) as f64).sqrt();
    Ok(Phi0 {
        job,
        experiment: experiment.clone(),
        network: f.trained,
        metrics,
        rms,
        seconds,
    })
}

/// As [`run_traced`], taking phi0 from `shared` when it was fitted from the same job and
/// noiseless experiment as this study's, and leaving this study's phi0 there otherwise.
pub fn run_sharing_phi0(
    spec: &StudySpec,
    workers: usize,
    shared: &mut Option<Phi0>,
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
    let phi0_job = spec.phi0_job(PHI0);
    let reused = shared
        .as_ref()
        .is_some_and(|p| p.job == phi0_job && p.experiment == clean_spec);
    if !reused {
        *shared = Some(fit_phi0(spec, &clean_spec, &cl, &clean)?);
    }
    let Phi0 {
        network: phi0,
        metrics: phi0_metrics,
        rms: phi0_rms,
        seconds: phi0_seconds,
        ..
    } = shared.clone().expect("phi0 was fitted or shared");
    progress(1, total);
    let done = AtomicUsize::new(1);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(workers.max(1))
        .thread_name(|i| format!("ivnn-study-{i}"))
        .build()?;
    let judges = Judges {
        test: Some((&clean.u, &clean.y, &[])),
        validation: None,
        reference: Some(&phi0),
        closed_loop: Some((&cl, &clean.r)),
    };
    let twin_of = twins(spec, &runs, &phi0_job)?;
    let trained: Vec<Option<Result<Trained, ReproduceError>>> = pool.install(|| {
        runs.par_iter()
            .zip(&twin_of)
            .map(|(run, twin)| {
                twin.is_none().then(|| {
                    let t = train_run(spec, run, &phi0_job, &phi0, &judges)?;
                    trace(run, &t.trace);
                    progress(done.fetch_add(1, Ordering::Relaxed) + 1, total);
                    Ok(t)
                })
            })
            .collect()
    });
    let trained: Vec<Option<Trained>> = trained
        .into_iter()
        .map(Option::transpose)
        .collect::<Result<_, _>>()?;
    let twin_done = |run: &PlannedRun, t: &Trained| {
        trace(run, &t.trace);
        progress(done.fetch_add(1, Ordering::Relaxed) + 1, total);
    };
    let rows = rows_in_plan_order(&runs, &twin_of, &trained, twin_done);
    let summaries = summarize(spec, &rows);
    Ok(Reproduction {
        rows,
        summaries,
        phi0,
        phi0_metrics,
        phi0_rms,
        phi0_seconds,
        phi0_reused: reused,
        seconds: started.elapsed().as_secs_f64(),
        trained: twin_of.iter().filter(|t| t.is_none()).count(),
    })
}

/// The name phi0's job and dataset go by in-process (no store, no ids).
const PHI0: &str = "phi0";

/// For each run, the earlier run whose job and training data it repeats bit for bit (its
/// training would repeat that one's to the bit: the pipeline is deterministic), or `None`.
/// Only noiseless runs can repeat one another: at sigma = 0 every realization draws the
/// same zero noise, so the noiseless level's realizations are one training per estimator.
/// Noisy runs are not compared (their seeds differ by construction).
fn twins(
    spec: &StudySpec,
    runs: &[PlannedRun],
    phi0_job: &JobSpec,
) -> Result<Vec<Option<usize>>, ReproduceError> {
    // The noiseless runs trained so far: index, job (its study label cleared), data.
    let mut originals: Vec<(usize, JobSpec, Vec<u64>)> = Vec::new();
    let mut out = vec![None; runs.len()];
    for (i, run) in runs.iter().enumerate() {
        if run.sigma != 0.0 {
            continue;
        }
        let job = JobSpec {
            study_run: None,
            ..spec.job_for(run, phi0_job, PHI0, String::new())
        };
        let sim = spec.simulation_for(run.sigma, spec.noise_seed(run.sigma_index, run.realization));
        let (sig, lengths) = sim.run_repeated(spec.repetitions)?;
        let bits: Vec<u64> = [&sig.u, &sig.y, &sig.r]
            .into_iter()
            .flat_map(|v| v.iter().map(|x| x.to_bits()))
            .chain(lengths.iter().map(|&n| n as u64))
            .collect();
        match originals.iter().find(|(_, j, b)| *j == job && *b == bits) {
            Some((first, _, _)) => out[i] = Some(*first),
            None => originals.push((i, job, bits)),
        }
    }
    Ok(out)
}

/// The rows of `runs` in plan order: a trained run's from its own training, a twin's from
/// its original's, after `twin_done` is told of it (its trace and progress).
fn rows_in_plan_order(
    runs: &[PlannedRun],
    twin_of: &[Option<usize>],
    trained: &[Option<Trained>],
    twin_done: impl Fn(&PlannedRun, &Trained),
) -> Vec<Row> {
    runs.iter()
        .zip(twin_of)
        .enumerate()
        .map(|(i, (run, twin))| {
            let t = trained[twin.unwrap_or(i)]
                .as_ref()
                .expect("a run without a twin was trained");
            if twin.is_some() {
                twin_done(run, t);
            }
            Row::new(run, None, "succeeded", Some(&t.metrics))
        })
        .collect()
}

/// A trained run: its metrics and how it went.
struct Trained {
    metrics: JobMetrics,
    trace: RunTrace,
}

/// One run of the grid: its noisy realization (`repetitions` experiments), the study's job
/// for it trained from phi0 or its own start, and judged.
fn train_run(
    spec: &StudySpec,
    run: &PlannedRun,
    phi0_job: &JobSpec,
    phi0: &Network,
    judges: &Judges,
) -> Result<Trained, ReproduceError> {
    let sim = spec.simulation_for(run.sigma, spec.noise_seed(run.sigma_index, run.realization));
    let (sig, lengths) = sim.run_repeated(spec.repetitions)?;
    let experiments: &[usize] = if lengths.len() > 1 { &lengths } else { &[] };
    let raw = TrainingData {
        experiments,
        ..TrainingData::single(&sig.u, &sig.y, Some(&sig.r))
    };
    let job = spec.job_for(run, phi0_job, PHI0, String::new());
    let mut tracer = Tracer {
        started: Instant::now(),
        phi0,
        seconds: Vec::new(),
        parameter_distance: Vec::new(),
    };
    // The runs' `job` init names phi0, fitted above.
    let f = pipeline::fit(&job, sim.ts, Some(phi0), &raw, &mut tracer)?;
    let seconds = tracer.started.elapsed().as_secs_f64();
    let trace = RunTrace {
        cost_initial: f.report.cost_initial,
        cost_history: f.report.cost_history.clone(),
        seconds: tracer.seconds,
        parameter_distance: tracer.parameter_distance,
        termination: f.report.termination,
    };
    let metrics = f.metrics(&job, &raw, judges, seconds)?;
    Ok(Trained { metrics, trace })
}

/// The supervision of an in-process run: never resumes or stops it, and records the time
/// and the distance from phi0 after each iteration.
struct Tracer<'a> {
    started: Instant,
    phi0: &'a Network,
    seconds: Vec<f64>,
    parameter_distance: Vec<f64>,
}

impl Supervision for Tracer<'_> {
    fn start(&mut self, _: &Network) -> Option<LmState> {
        None
    }
    fn after_iteration(&mut self, _: &Progress, st: &LmState) -> ControlFlow<()> {
        self.seconds.push(self.started.elapsed().as_secs_f64());
        let n = self.phi0.params.len().min(st.params.len());
        let d = parameter_distance(&st.params[..n], &self.phi0.params[..n]);
        self.parameter_distance.push(d);
        ControlFlow::Continue(())
    }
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
        let phi0 = fig.phi0_value(&rep.phi0_metrics);
        write(
            &format!("{}.svg", fig.name()),
            &draw(fig, spec, &rep.rows, phi0)?,
        )?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The noiseless level's realizations of one estimator are one training; noisy runs and
    /// other estimators are never twins. (tests/api/studies.rs checks the copied rows against
    /// the same runs trained one by one on a server.)
    #[test]
    fn only_the_noiseless_realizations_of_one_estimator_are_twins() {
        let spec: StudySpec = serde_json::from_value(serde_json::json!({
            "sigmas": [0.0, 0.005],
            "realizations": 3,
            "criteria": ["ls", "iv"],
        }))
        .unwrap();
        let runs = spec.runs();
        let phi0_job = spec.phi0_job(PHI0);
        let twin_of = twins(&spec, &runs, &phi0_job).unwrap();
        for (run, twin) in runs.iter().zip(&twin_of) {
            let expected = (run.sigma == 0.0 && run.realization > 0).then(|| {
                runs.iter()
                    .position(|r| {
                        r.sigma == 0.0 && r.realization == 0 && r.criterion == run.criterion
                    })
                    .unwrap()
            });
            assert_eq!(*twin, expected, "{run:?}");
        }
        assert_eq!(twin_of.iter().filter(|t| t.is_some()).count(), 4);
    }

    /// A study of the same phi0 job and noiseless experiment takes the shared phi0 and
    /// gives the rows it gives with its own fit; another phi0 job fits anew.
    #[test]
    fn a_shared_phi0_is_taken_only_by_a_study_of_the_same_phi0() {
        let small = |p: usize, phi0_iterations: usize| -> StudySpec {
            serde_json::from_value(serde_json::json!({
                "sigmas": [0.005],
                "realizations": 1,
                "repetitions": p,
                "criteria": ["ls"],
                "optimizer": {"max_iterations": 3},
                "phi0_optimizer": {"max_iterations": phi0_iterations},
            }))
            .unwrap()
        };
        let timeless = |rows: &[Row]| -> Vec<Row> {
            let mut rows = rows.to_vec();
            rows.iter_mut().for_each(|r| r.seconds = None);
            rows
        };
        let mut shared = None;
        let first = run_sharing_phi0(&small(1, 20), 1, &mut shared, |_, _| {}, |_, _| {}).unwrap();
        assert!(!first.phi0_reused && shared.is_some());
        let spec = small(2, 20);
        let taken = run_sharing_phi0(&spec, 1, &mut shared, |_, _| {}, |_, _| {}).unwrap();
        assert!(taken.phi0_reused);
        assert_eq!(taken.phi0.params, first.phi0.params);
        let own = run(&spec, 1, |_, _| {}).unwrap();
        assert!(!own.phi0_reused);
        assert_eq!(
            own.phi0.params, taken.phi0.params,
            "the fit is deterministic"
        );
        assert_eq!(timeless(&own.rows), timeless(&taken.rows));
        let other = run_sharing_phi0(&small(2, 21), 1, &mut shared, |_, _| {}, |_, _| {}).unwrap();
        assert!(!other.phi0_reused);
        assert_ne!(other.phi0.params, first.phi0.params);
    }
}
