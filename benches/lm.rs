//! Levenberg–Marquardt benchmark: milliseconds per iteration of LS, IV with the paper's
//! reference-lag instruments (`Z^T J` by FFT) and IV with `reference_jacobian` instruments,
//! on the default dataset (N = 5435, 161 parameters) and on its reference repeated to
//! N = 1e5 and 1e6, each on 1 and 2 threads; the reference-lag IV with the dense product
//! instead of the FFT (`ivdense`, N <= 1e5, 1 thread: which of the two is faster depends on
//! the machine, docs/side-by-side.md); the peak resident memory of each case; and the
//! machine's dense GEMM rate (a faer 1000 x 1000 matmul) to read the times against.
//!
//! `cargo bench --bench lm` prints the table (a few minutes on 2 cores). Each case runs in a
//! child process of its own, so its peak memory (VmHWM) is that case's; the child sets up
//! the data once and times 3 LM runs from the same start, and the table gives the median
//! of the 3 runs' ms per iteration (each run's wall time over its iterations, its trial
//! evaluations included). faer's global parallelism is `Par::Seq`, as in the service
//! (`ivnn::init_numerics`): the threads are those of the objective's passes.
//!
//! `IVNN_BENCH_EXTRA=1` adds a noiseless fit from random init (`fit`, minutes).
//! `cargo bench --bench lm -- CASE N THREADS` runs one case: CASE is `ls`, `iv`, `ivdense`,
//! `ivjac`, `fit` or `gemm` (N = matrix size).

use std::ops::ControlFlow;
use std::process::Command;
use std::time::Instant;

use faer::{Mat, Par};
use ivnn::control::simulation::{ReferenceSpec, SampledReference, SimulationSpec};
use ivnn::nn::{InputTransform, Network};
use ivnn::train::{
    Criterion, InstrumentSource, Instruments, LmOptions, LmReport, LmState, Objective, lm,
};

/// Runs per case; the table shows their median.
const RUNS: usize = 3;

fn peak_rss_mb() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find(|l| l.starts_with("VmHWM:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|kb| kb.parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / 1024.0)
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

/// GFLOP/s of an `n x n` by `n x n` faer matmul (`2 n^3` flops), median of `RUNS` after a
/// warm-up, on `threads` threads.
fn gemm(n: usize, threads: usize) {
    let par = if threads > 1 {
        Par::rayon(threads)
    } else {
        Par::Seq
    };
    let a = Mat::<f64>::from_fn(n, n, |i, j| ((i * 7 + j * 3) % 11) as f64 - 5.0);
    let b = Mat::<f64>::from_fn(n, n, |i, j| ((i * 5 + j) % 13) as f64 - 6.0);
    let mut c = Mat::<f64>::zeros(n, n);
    let mut times = Vec::new();
    for _ in 0..=RUNS {
        let t = Instant::now();
        faer::linalg::matmul::matmul(c.as_mut(), faer::Accum::Replace, &a, &b, 1.0, par);
        times.push(t.elapsed().as_secs_f64());
    }
    let s = median(times[1..].to_vec());
    println!(
        "gemm     n={n:<7} threads={threads}  {:8.1} GFLOP/s  ({:.1} ms per product, c[0,0] = {})",
        2.0 * (n as f64).powi(3) / s * 1e-9,
        s * 1e3,
        c[(0, 0)]
    );
}

/// The data of a case: the default loop, its reference repeated to `n` samples, noise
/// sigma 0.005 N (0 for `fit`).
fn signals(case: &str, n: usize) -> ivnn::control::LoopSignals {
    let mut spec = SimulationSpec::default();
    spec.disturbance.sigma = if case == "fit" { 0.0 } else { 0.005 };
    spec.seed = 7;
    let base = spec.reference().expect("default reference");
    if n > base.len() {
        let samples: Vec<f64> = base.iter().copied().cycle().take(n).collect();
        spec.reference = ReferenceSpec::Samples(SampledReference { samples });
    }
    spec.run(None).expect("simulation")
}

fn criterion(case: &str, r: &[f64], net: &Network) -> Criterion {
    let source = match case {
        "ls" | "fit" => return Criterion::Ls,
        "iv" | "ivdense" => InstrumentSource::Lags {
            signal: r.to_vec(),
            count: net.n_params(),
        },
        "ivjac" => InstrumentSource::Jacobian {
            reference: r.to_vec(),
            params: net.params.clone(),
        },
        other => panic!("unknown case {other}"),
    };
    Criterion::Iv(Instruments {
        source,
        constant: false,
    })
}

/// Iterations of one timed run: fewer on more samples, so a case takes seconds.
fn iterations(case: &str, n: usize) -> usize {
    match (case, n) {
        ("fit", _) => 20_000,
        (_, n) if n > 500_000 => 3,
        (_, n) if n > 50_000 => 6,
        _ => 30,
    }
}

/// One LM run from `start`; returns its report and its wall time, s. A `fit` stops at a
/// train rms of 1e-5 N.
fn timed_run(obj: &Objective, start: &[f64], case: &str, n: usize) -> (LmReport, f64) {
    let target = if case == "fit" {
        1e-10 * (n - 2) as f64
    } else {
        0.0
    };
    let opts = LmOptions {
        max_iterations: iterations(case, n),
        ftol: 0.0,
        xtol: 0.0,
        gtol: 0.0,
        ..LmOptions::default()
    }
    .check()
    .expect("the bench's options are in range");
    let t = Instant::now();
    let report = lm::run(obj, LmState::fresh(obj, start.to_vec()), &opts, |p, _| {
        if p.cost <= target {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    });
    (report, t.elapsed().as_secs_f64())
}

fn run_case(case: &str, n: usize, threads: usize) {
    ivnn::init_numerics();
    if case == "gemm" {
        return gemm(n, threads);
    }
    let sig = signals(case, n);
    let n = sig.r.len();
    let mut net = Network::new(1e-3, 2, &InputTransform::Derivative, &[10, 10]).unwrap();
    net.randomize(1);
    let setup = Instant::now();
    let mut obj = Objective::new(&net, &sig.u, &sig.y, criterion(case, &sig.r, &net), threads)
        .expect("objective");
    if case == "ivdense" {
        obj = obj.dense_instruments();
    }
    let setup = setup.elapsed().as_secs_f64();
    let runs = if case == "fit" { 1 } else { RUNS };
    let mut ms = Vec::new();
    let mut last = None;
    for _ in 0..runs {
        let (rep, s) = timed_run(&obj, &net.params, case, n);
        ms.push(s * 1e3 / rep.iterations.max(1) as f64);
        last = Some((rep, s));
    }
    let (rep, s) = last.expect("at least one run");
    let rms = (rep.cost_final / (n - 2) as f64).sqrt();
    println!(
        "{case:8} N={n:<7} threads={threads}  {:9.2} ms/iter (runs {}) iterations={:<5} evaluations={:<5} setup_s={setup:6.2} run_s={s:7.2} peak_mb={:7.1}{}",
        median(ms.clone()),
        ms.iter()
            .map(|v| format!("{v:.1}"))
            .collect::<Vec<_>>()
            .join("/"),
        rep.iterations,
        rep.evaluations,
        peak_rss_mb(),
        if case == "fit" {
            format!(" train_rms={rms:.2e}")
        } else {
            String::new()
        }
    );
}

/// The cases of the table: (case, N (0 = the default 5435), threads).
fn cases(extra: bool) -> Vec<(&'static str, usize, usize)> {
    let mut out = vec![("gemm", 1000, 1), ("gemm", 1000, 2)];
    for n in [0, 100_000, 1_000_000] {
        for case in ["ls", "iv", "ivjac"] {
            for threads in [1, 2] {
                out.push((case, n, threads));
            }
        }
        if n <= 100_000 {
            out.push(("ivdense", n, 1));
        }
    }
    if extra {
        out.push(("fit", 0, 1));
    }
    out
}

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .collect();
    if args.len() == 3 {
        run_case(&args[0], args[1].parse().unwrap(), args[2].parse().unwrap());
        return;
    }
    let extra = std::env::var("IVNN_BENCH_EXTRA").is_ok_and(|v| v == "1");
    let exe = std::env::current_exe().unwrap();
    let started = Instant::now();
    for (case, n, threads) in cases(extra) {
        let status = Command::new(&exe)
            .args([case.to_string(), n.to_string(), threads.to_string()])
            .status()
            .expect("spawn bench case");
        assert!(status.success(), "case {case} {n} failed");
    }
    println!("bench wall time {:.1} s", started.elapsed().as_secs_f64());
}
