//! `ivnn reproduce`: the study in-process, without a server, on a pool of `workers`
//! threads; writes rows (CSV), summaries (Markdown) and the figures (SVG).

use std::ops::ControlFlow;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use rayon::prelude::*;

use super::figures::{Figure, render};
use super::{Row, StudySpec, Summary, summarize};
use crate::nn::{InputTransform, Network};
use crate::pipeline::{Judges, TrainingData, metrics, train};
use crate::train::CriterionKind;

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

/// Runs the study. `progress(done, total)` is called after each training (phi0 included).
pub fn run(
    spec: &StudySpec,
    workers: usize,
    progress: impl Fn(usize, usize) + Sync,
) -> Result<Reproduction, String> {
    spec.validate().map_err(|(f, r)| format!("{f}: {r}"))?;
    let started = Instant::now();
    let clean_spec = spec.simulation_for(0.0, 0);
    let cl = clean_spec.closed_loop().map_err(|e| e.to_string())?;
    let clean = clean_spec.run(None).map_err(|e| e.to_string())?;
    let runs = spec.runs();
    let total = runs.len() + 1;
    // phi0: LS on the noiseless data from a seeded random init.
    let mut start = Network::new(
        clean_spec.ts,
        spec.model.lags,
        &InputTransform::Derivative,
        &spec.model.hidden,
    )
    .map_err(|e| e.to_string())?;
    start.randomize(spec.init_seed());
    let data = TrainingData {
        u: &clean.u,
        y: &clean.y,
        r: Some(&clean.r),
        instrument_y: None,
    };
    let (phi0, rep0) = train(
        &start,
        CriterionKind::Ls,
        None,
        &data,
        &spec.phi0_optimizer,
        |_| ControlFlow::Continue(()),
    )?;
    let phi0_seconds = started.elapsed().as_secs_f64();
    let phi0_rms = (rep0.cost_final / (clean.u.len() - spec.model.lags) as f64).sqrt();
    progress(1, total);
    let done = AtomicUsize::new(1);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(workers.max(1))
        .thread_name(|i| format!("ivnn-study-{i}"))
        .build()
        .map_err(|e| e.to_string())?;
    let judges = Judges {
        test: Some((&clean.u, &clean.y)),
        reference: Some(&phi0),
        closed_loop: Some((&cl, &clean.r)),
    };
    let rows: Vec<Result<Row, String>> = pool.install(|| {
        runs.par_iter()
            .map(|run| {
                let sim = spec
                    .simulation_for(run.sigma, spec.noise_seed(run.sigma_index, run.realization));
                let sig = sim.run(None).map_err(|e| e.to_string())?;
                let data = TrainingData {
                    u: &sig.u,
                    y: &sig.y,
                    r: Some(&sig.r),
                    instrument_y: None,
                };
                let t = Instant::now();
                let ins = (run.criterion == CriterionKind::Iv).then_some(&spec.instruments);
                let (trained, rep) =
                    train(&phi0, run.criterion, ins, &data, &spec.optimizer, |_| {
                        ControlFlow::Continue(())
                    })?;
                let m = metrics(
                    &phi0,
                    &trained,
                    &rep,
                    run.criterion,
                    ins,
                    &data,
                    &judges,
                    t.elapsed().as_secs_f64(),
                )?;
                progress(done.fetch_add(1, Ordering::Relaxed) + 1, total);
                Ok(Row::new(run, None, "succeeded", Some(&m)))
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

/// Writes `rows.csv`, `summary.md` and the three SVG figures into `dir`.
pub fn write_outputs(dir: &Path, spec: &StudySpec, rep: &Reproduction) -> Result<(), String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let write = |name: &str, text: &str| {
        std::fs::write(dir.join(name), text).map_err(|e| format!("{name}: {e}"))
    };
    write("rows.csv", &super::rows_csv(&rep.rows))?;
    write("summary.md", &super::summary_markdown(spec, &rep.summaries))?;
    let w031 = (rep.phi0.layers[0].n_out >= 3).then(|| rep.phi0.params[rep.phi0.w0_index(2, 0)]);
    for fig in Figure::ALL {
        let phi0 = if fig == Figure::Parameter { w031 } else { None };
        write(
            &format!("{}.svg", fig.name()),
            &render(fig, spec, &rep.rows, phi0)?,
        )?;
    }
    Ok(())
}
