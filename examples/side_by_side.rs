//! ivnn's Levenberg–Marquardt against SciPy's MINPACK one, side by side (issue 12): this
//! half runs ivnn's LM for LS and for IV (the paper's reference-lag instruments) on one
//! core and writes the data, the start and its own figures to a JSON file, which
//! `scripts/scipy-lm.py` reads to run `scipy.optimize.least_squares(method="lm")` on the
//! same problem from the same start (docs/side-by-side.md).
//!
//! `cargo run --release --example side_by_side -- OUT.json [ls|iv]` (with a criterion, only
//! that one runs: for profiling one at a time with `perf record`).
//!
//! The data: the default closed loop (`SimulationSpec::default()`, N = 5435) with
//! disturbance sigma 0.005 N, seed 7. The network: the paper's (lags 2, derivative input
//! transform, hidden [10, 10], 161 parameters). The start phi0: Glorot init of seed 1 fitted
//! by 60 LS iterations on the noiseless run of the same loop (as the paper's IV starts
//! from an LS fit of noiseless data). Each criterion runs 300 iterations (`ftol`, `xtol`,
//! `gtol` = 0, so no test stops it early), one thread (faer `Par::Seq`, passes on 1
//! thread), 3 times; ms/iteration is a run's wall time over its iterations (its trial
//! evaluations included), and the median of the 3 is reported. Each run also splits its
//! time into the linearizations (the Jacobian pass with `J^T J` or `Z^T J`), the trial cost
//! passes, and the rest (the optimizer's own work: the damped Cholesky solves).

use std::cell::Cell;
use std::ops::ControlFlow;
use std::time::Instant;

use ivnn::control::simulation::SimulationSpec;
use ivnn::nn::{InputTransform, Network};
use ivnn::train::{
    Criterion, InstrumentSource, Instruments, LeastSquares, Linearization, LmOptions, LmReport,
    LmState, Objective, lm,
};
use serde_json::{Value, json};

/// Iterations of each timed run (the issue's budget).
const ITERATIONS: usize = 300;
/// Timed runs per criterion; the median is reported.
const RUNS: usize = 3;
/// Disturbance level of the training data, N.
const SIGMA: f64 = 0.005;
/// Seed of the disturbance stream.
const DATA_SEED: u64 = 7;
/// Seed of the Glorot init, and the LS iterations on noiseless data that make phi0.
const INIT_SEED: u64 = 1;
const START_ITERATIONS: usize = 60;

/// An objective that adds up the wall time of its calls, so a run's time can be split
/// between linearizations, trial costs and the optimizer itself.
struct Timed<'a, O> {
    inner: &'a O,
    cost_s: Cell<f64>,
    costs: Cell<usize>,
    linearize_s: Cell<f64>,
    linearizations: Cell<usize>,
}

impl<'a, O: LeastSquares> Timed<'a, O> {
    fn new(inner: &'a O) -> Self {
        Self {
            inner,
            cost_s: Cell::new(0.0),
            costs: Cell::new(0),
            linearize_s: Cell::new(0.0),
            linearizations: Cell::new(0),
        }
    }
}

impl<O: LeastSquares> LeastSquares for Timed<'_, O> {
    fn n_params(&self) -> usize {
        self.inner.n_params()
    }

    fn cost(&self, params: &[f64]) -> f64 {
        let t = Instant::now();
        let c = self.inner.cost(params);
        self.cost_s
            .set(self.cost_s.get() + t.elapsed().as_secs_f64());
        self.costs.set(self.costs.get() + 1);
        c
    }

    fn linearize(&self, params: &[f64]) -> Linearization {
        let t = Instant::now();
        let lin = self.inner.linearize(params);
        self.linearize_s
            .set(self.linearize_s.get() + t.elapsed().as_secs_f64());
        self.linearizations.set(self.linearizations.get() + 1);
        lin
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// One timed run of `ITERATIONS` iterations from `start`: the report, the wall time (s)
/// and the split of it, as JSON.
fn timed_run(obj: &Objective, start: &[f64]) -> (LmReport, f64, Value) {
    let opts = LmOptions {
        max_iterations: ITERATIONS,
        ftol: 0.0,
        xtol: 0.0,
        gtol: 0.0,
        ..LmOptions::default()
    }
    .check()
    .expect("options in range");
    let timed = Timed::new(obj);
    let t = Instant::now();
    let fresh = LmState::fresh(&timed, start.to_vec());
    let rep = lm::run(&timed, fresh, &opts, |_, _| ControlFlow::Continue(()));
    let wall = t.elapsed().as_secs_f64();
    let (lin_s, cost_s) = (timed.linearize_s.get(), timed.cost_s.get());
    let split = json!({
        "linearize_s": lin_s,
        "linearizations": timed.linearizations.get(),
        "cost_s": cost_s,
        "cost_evaluations": timed.costs.get(),
        "optimizer_s": wall - lin_s - cost_s,
    });
    (rep, wall, split)
}

/// Runs one criterion `RUNS` times, prints its line and returns its JSON entry.
fn bench(name: &str, obj: &Objective, start: &[f64], extra: Value) -> Value {
    let mut ms = Vec::new();
    let mut splits = Vec::new();
    let mut last: Option<LmReport> = None;
    for _ in 0..RUNS {
        let (rep, wall, split) = timed_run(obj, start);
        ms.push(wall * 1e3 / rep.iterations.max(1) as f64);
        splits.push(split);
        if let Some(prev) = &last {
            // One thread: a run is bit-for-bit repeatable.
            assert_eq!(prev.cost_final.to_bits(), rep.cost_final.to_bits());
        }
        last = Some(rep);
    }
    let rep = last.expect("at least one run");
    let med = median(ms.clone());
    // The split of the run whose time is the median.
    let mid = ms.iter().position(|&v| v == med).unwrap_or(0);
    let split = &splits[mid];
    let per_it = |key: &str| split[key].as_f64().unwrap_or(f64::NAN) * 1e3 / rep.iterations as f64;
    println!(
        "{name:3} ivnn {med:8.2} ms/iter (runs {}) iterations={} evaluations={} cost {:.6e} -> {:.6e} ({:?})",
        ms.iter()
            .map(|v| format!("{v:.2}"))
            .collect::<Vec<_>>()
            .join("/"),
        rep.iterations,
        rep.evaluations,
        rep.cost_initial,
        rep.cost_final,
        rep.termination,
    );
    println!(
        "    per iteration: linearize {:.2} ms, trial costs {:.2} ms ({:.2} per iteration), optimizer {:.2} ms",
        per_it("linearize_s"),
        per_it("cost_s"),
        rep.evaluations as f64 / rep.iterations as f64,
        per_it("optimizer_s"),
    );
    let mut entry = json!({
        "cost_start": rep.cost_initial,
        "cost_final": rep.cost_final,
        "params_final": rep.params,
        "iterations": rep.iterations,
        "evaluations": rep.evaluations,
        "termination": rep.termination,
        "ms_per_iteration": med,
        "ms_per_iteration_runs": ms,
        "split_of_median_run": split,
    });
    if let (Value::Object(e), Value::Object(x)) = (&mut entry, extra) {
        e.extend(x);
    }
    entry
}

fn main() {
    let out = std::env::args()
        .nth(1)
        .expect("usage: side_by_side OUT.json [ls|iv]");
    let only = std::env::args().nth(2);
    let wanted = |name: &str| only.as_deref().is_none_or(|o| o == name);
    ivnn::init_numerics();
    let mut spec = SimulationSpec {
        seed: DATA_SEED,
        ..SimulationSpec::default()
    };
    let clean = spec.run(None).expect("noiseless run");
    spec.disturbance.sigma = SIGMA;
    let sig = spec.run(None).expect("noisy run");
    let n = sig.u.len();

    let mut net = Network::new(spec.ts, 2, &InputTransform::Derivative, &[10, 10]).unwrap();
    net.randomize(INIT_SEED);
    let fit = Objective::new(&net, &clean.u, &clean.y, Criterion::Ls, 1).expect("objective");
    let start_opts = LmOptions {
        max_iterations: START_ITERATIONS,
        ..LmOptions::default()
    }
    .check()
    .expect("options in range");
    let fresh = LmState::fresh(&fit, net.params.clone());
    net.params = lm::run(&fit, fresh, &start_opts, |_, _| ControlFlow::Continue(())).params;
    let start = net.params.clone();
    println!(
        "N={n} parameters={} start: seed {INIT_SEED} + {START_ITERATIONS} LS iterations on noiseless data; {ITERATIONS} iterations x {RUNS} runs, 1 thread",
        net.n_params()
    );

    let mut criteria = serde_json::Map::new();
    if wanted("ls") {
        let ls = Objective::new(&net, &sig.u, &sig.y, Criterion::Ls, 1).expect("LS objective");
        let entry = bench(
            "ls",
            &ls,
            &start,
            json!({"residual": "u(k) - F(y(k), ..., y(k-p)), k = p .. N-1 (0-based)"}),
        );
        criteria.insert("ls".into(), entry);
    }

    if wanted("iv") {
        // The paper's instruments, as a job's default `reference_lags` builds them: L = N_phi
        // lags of r, no constant column, no whitening.
        let count = net.n_params();
        let ins = Instruments {
            source: InstrumentSource::Lags {
                signal: sig.r.clone(),
                count,
            },
            constant: false,
        };
        let iv = Objective::new(&net, &sig.u, &sig.y, Criterion::Iv(ins), 1).expect("IV objective");
        let entry = bench(
            "iv",
            &iv,
            &start,
            json!({
                "residual": "s_j = sum_k z_j(k) e(k), e(k) = u(k) - F(y(k), ..., y(k-p)), k = p .. N-1",
                "instruments": {
                    "kind": "reference_lags",
                    "signal": "r",
                    "count": count,
                    "constant": false,
                    "whitened": false,
                    "definition": "z_j(k) = r(max(k - j, 0)), j = 0 .. count-1 (0-based k)",
                },
            }),
        );
        criteria.insert("iv".into(), entry);
    }

    let doc = json!({
        "format": "ivnn.side_by_side.v1",
        "ts": spec.ts,
        "n": n,
        "disturbance_sigma": SIGMA,
        "data_seed": DATA_SEED,
        "start": format!("Glorot seed {INIT_SEED} + {START_ITERATIONS} LS iterations on the noiseless run"),
        "iterations": ITERATIONS,
        "runs": RUNS,
        "threads": 1,
        "u": sig.u,
        "y": sig.y,
        "r": sig.r,
        "model": net.to_document(),
        "params": start,
        "criteria": criteria,
    });
    std::fs::write(&out, serde_json::to_string(&doc).expect("JSON")).expect("write OUT.json");
    println!("wrote {out}");
}
