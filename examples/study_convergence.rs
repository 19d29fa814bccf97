//! How fast the study's runs converge: runs the paper's grid in-process (as `ivnn
//! reproduce`) and prints, per criterion, the median over the runs of the iterations and
//! seconds each run took to come within 1 % of its own final criterion value (the first
//! iteration with `cost <= 1.01 * final`), next to the iterations and seconds it spent in
//! all, and the grid's wall time.
//!
//!     cargo build --profile test --example study_convergence
//!     nice -n 10 target/debug/examples/study_convergence [--quick] [--workers N]
//!         [--stall WINDOW TOLERANCE]
//!
//! `--stall 0 0` runs without the stall rule (the study optimizer before it had one);
//! `--out DIR` writes rows.csv, summary.md and the figures as `ivnn reproduce` does;
//! `--dump FILE` writes every run's cost history as CSV (criterion, sigma, realization,
//! iteration, cost, |phi - phi0|), to see how flat the tails are and how far the runs drift.

use std::collections::BTreeMap;
use std::sync::Mutex;

use ivnn::study::reproduce::{RunTrace, run_traced, write_outputs};
use ivnn::study::{PlannedRun, StudySpec};

/// Iterations (1-based) and seconds until a run first came within 1 % of its final cost.
fn time_to_one_percent(t: &RunTrace) -> Option<(usize, f64)> {
    let last = *t.cost_history.last()?;
    let k = t.cost_history.iter().position(|&c| c <= 1.01 * last)?;
    let s = t.seconds.get(k).or(t.seconds.last()).copied()?;
    Some((k + 1, s))
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}

/// The study, the workers and the dump file the arguments ask for.
fn spec_from_args(args: &[String]) -> (StudySpec, usize, Option<String>, Option<String>) {
    let mut spec = StudySpec::default();
    let mut workers = std::thread::available_parallelism().map_or(1, |n| n.get());
    let (mut dump, mut out) = (None, None);
    let mut i = 0;
    while i < args.len() {
        match args[i].as_str() {
            "--quick" => {
                spec.sigmas = vec![0.0, 0.005, 0.01];
                spec.realizations = 3;
            }
            "--workers" => {
                i += 1;
                workers = args[i].parse().expect("--workers N");
            }
            "--stall" => {
                spec.optimizer.stall_window = args[i + 1].parse().expect("--stall WINDOW");
                spec.optimizer.stall_tolerance = args[i + 2].parse().expect("--stall _ TOL");
                i += 2;
            }
            "--dump" => {
                i += 1;
                dump = Some(args[i].clone());
            }
            "--out" => {
                i += 1;
                out = Some(args[i].clone());
            }
            other => panic!("unknown argument {other}"),
        }
        i += 1;
    }
    (spec, workers, dump, out)
}

/// One line per iteration of every run.
fn histories_csv(traces: &[Trace]) -> String {
    let mut s = String::from("criterion,sigma,realization,iteration,cost,parameter_distance\n");
    for (run, t) in traces {
        let (name, sigma, r) = (run.criterion.as_str(), run.sigma, run.realization);
        for (k, c) in t.cost_history.iter().enumerate() {
            let d = t.parameter_distance.get(k).copied().unwrap_or(f64::NAN);
            s.push_str(&format!("{name},{sigma},{r},{},{c:e},{d:e}\n", k + 1));
        }
    }
    s
}

type Trace = (PlannedRun, RunTrace);

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (spec, workers, dump, out) = spec_from_args(&args);
    let traces: Mutex<Vec<Trace>> = Mutex::new(Vec::new());
    let rep = run_traced(
        &spec,
        workers,
        |_, _| {},
        |run, t| traces.lock().unwrap().push((*run, t.clone())),
    )
    .expect("study");
    if let Some(dir) = out {
        write_outputs(std::path::Path::new(&dir), &spec, &rep).expect("write the outputs");
    }
    let o = &spec.optimizer;
    println!(
        "{} runs + phi0 in {:.1} s wall on {workers} workers (phi0 {:.1} s); max_iterations {}, stall_window {}, stall_tolerance {:e}",
        rep.rows.len(),
        rep.seconds,
        rep.phi0_seconds,
        o.max_iterations,
        o.stall_window,
        o.stall_tolerance
    );
    println!(
        "criterion runs | to 1% of final: median iterations, median s | in all: median iterations, median s, sum s | terminations"
    );
    let traces = traces.into_inner().unwrap();
    if let Some(path) = dump {
        std::fs::write(&path, histories_csv(&traces)).expect("write the dump");
    }
    for c in &spec.criteria {
        let mine: Vec<&RunTrace> = traces
            .iter()
            .filter(|(run, _)| run.criterion == *c)
            .map(|(_, t)| t)
            .collect();
        let reach: Vec<(usize, f64)> = mine.iter().filter_map(|t| time_to_one_percent(t)).collect();
        let total_s: Vec<f64> = mine
            .iter()
            .filter_map(|t| t.seconds.last().copied())
            .collect();
        let mut ends: BTreeMap<String, usize> = BTreeMap::new();
        for t in &mine {
            let name = serde_json::to_value(t.termination).expect("serializes");
            *ends
                .entry(name.as_str().unwrap_or("?").to_string())
                .or_default() += 1;
        }
        println!(
            "{:9} {:4} | {:6.1} {:8.4} | {:6.1} {:8.4} {:8.1} | {ends:?}",
            c.as_str(),
            mine.len(),
            median(reach.iter().map(|r| r.0 as f64).collect()),
            median(reach.iter().map(|r| r.1).collect()),
            median(mine.iter().map(|t| t.cost_history.len() as f64).collect()),
            median(total_s.clone()),
            total_s.iter().sum::<f64>(),
        );
    }
}
