//! Levenberg–Marquardt benchmark: time per iteration for LS and IV on the default dataset
//! (N = 5435, 161 parameters) and on the reference repeated to N = 1e5 and 1e6, with the
//! peak resident memory of each case, plus a noiseless fit from random init.
//!
//! `cargo bench --bench lm` runs every case, each in a child process of its own so the peak
//! memory (VmHWM) is that case's. `cargo bench --bench lm -- CASE N THREADS` runs one:
//! CASE is `ls`, `iv` (the paper's reference-lag instruments, `Z^T J` by FFT), `ivdense`
//! (the same by the dense product), `ivjac` or `fit`.

use std::ops::ControlFlow;
use std::process::Command;
use std::time::Instant;

use ivnn::control::simulation::{ReferenceSpec, SampledReference, SimulationSpec};
use ivnn::nn::{InputTransform, Network};
use ivnn::train::{
    Criterion, InstrumentSource, Instruments, LmOptions, Objective, levenberg_marquardt,
};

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

fn run_case(case: &str, n: usize, threads: usize) {
    ivnn::init_numerics();
    let mut spec = SimulationSpec::default();
    spec.disturbance.sigma = if case == "fit" { 0.0 } else { 0.005 };
    spec.seed = 7;
    let base = spec.reference().expect("default reference");
    if n > base.len() {
        let samples: Vec<f64> = base.iter().copied().cycle().take(n).collect();
        spec.reference = ReferenceSpec::Samples(SampledReference { samples });
    }
    let sig = spec.run(None).expect("simulation");
    let n = sig.r.len();
    let mut net = Network::new(1e-3, 2, &InputTransform::Derivative, &[10, 10]).unwrap();
    net.randomize(1);
    let criterion = match case {
        "ls" | "fit" => Criterion::Ls,
        "iv" | "ivdense" => Criterion::Iv(Instruments {
            source: InstrumentSource::Lags {
                signal: sig.r.clone(),
                count: net.n_params(),
            },
            constant: false,
        }),
        "ivjac" => Criterion::Iv(Instruments {
            source: InstrumentSource::Jacobian {
                reference: sig.r.clone(),
                params: net.params.clone(),
            },
            constant: false,
        }),
        other => panic!("unknown case {other}"),
    };
    let mut obj = Objective::new(&net, &sig.u, &sig.y, criterion, threads).unwrap();
    if case == "ivdense" {
        obj = obj.dense_instruments();
    }
    let (iters, target) = if case == "fit" {
        (20_000, 1e-10 * (n - 2) as f64) // rms 1e-5 N
    } else {
        (
            if n > 500_000 {
                6
            } else if n > 50_000 {
                12
            } else {
                60
            },
            0.0,
        )
    };
    let opts = LmOptions {
        max_iterations: iters,
        ftol: 0.0,
        xtol: 0.0,
        gtol: 0.0,
        ..LmOptions::default()
    };
    let start = Instant::now();
    let mut last = Instant::now();
    let mut per_iter = Vec::new();
    let report = levenberg_marquardt(&obj, net.params.clone(), &opts, |p| {
        per_iter.push(last.elapsed().as_secs_f64());
        last = Instant::now();
        if p.cost <= target {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    });
    let total = start.elapsed().as_secs_f64();
    println!(
        "{case:6} N={n:8} threads={threads} iterations={:5} evaluations={:5} median_ms_per_iter={:9.2} total_s={:7.2} final_rms={:.3e} peak_rss_mb={:7.1}",
        report.iterations,
        report.evaluations,
        median(per_iter) * 1e3,
        total,
        match case {
            "iv" | "ivdense" | "ivjac" => f64::NAN,
            _ => (report.cost_final / (n - 2) as f64).sqrt(),
        },
        peak_rss_mb()
    );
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
    let exe = std::env::current_exe().unwrap();
    let cases: &[(&str, usize, usize)] = &[
        ("ls", 0, 1),
        ("iv", 0, 1),
        ("ivdense", 0, 1),
        ("ivjac", 0, 1),
        ("ls", 100_000, 1),
        ("iv", 100_000, 1),
        ("ivdense", 100_000, 1),
        ("ls", 1_000_000, 2),
        ("iv", 1_000_000, 2),
        ("fit", 0, 1),
    ];
    for (case, n, threads) in cases {
        let status = Command::new(&exe)
            .args([case.to_string(), n.to_string(), threads.to_string()])
            .status()
            .expect("spawn bench case");
        assert!(status.success(), "case {case} {n} failed");
    }
}
