//! `ivnn reproduce`: the paper's study (or the practical one) in-process from the command
//! line, with a progress bar, its outputs written to a folder and its summary printed.

use std::path::{Path, PathBuf};

use super::practical::{PracticalStudy, for_repetitions, table};
use super::reproduce::{self, Phi0, Reproduction};
use super::{Estimator, StudySpec, summary_markdown};

/// The options of `ivnn reproduce`.
#[derive(Debug, Clone, clap::Args)]
pub struct ReproduceArgs {
    /// A small grid for a first look (sigma 0, 0.005, 0.01; 3 realizations).
    #[arg(long)]
    pub quick: bool,
    /// Output folder.
    #[arg(long, default_value = "ivnn-study")]
    pub out: PathBuf,
    /// Training threads (default: the number of cores).
    #[arg(long, value_name = "N")]
    pub workers: Option<usize>,
    /// Seed all run seeds derive from (and phi0's init seed).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The practical question instead of the paper's: no phi0 to start from, P
    /// repetitions of the experiment, the estimators that need no phi0 (one study per
    /// P, written to OUT/P<p>/, and OUT/practical.md with all of them).
    #[arg(long)]
    pub practical: bool,
    /// With --practical: the repetitions P, one study each.
    #[arg(long, value_delimiter = ',', default_value = "1,2,8")]
    pub repetitions: Vec<usize>,
    /// Noise realizations per level (default 20, with --quick 3, with --practical 5).
    #[arg(long, value_name = "N")]
    pub realizations: Option<usize>,
    /// Noise levels, N (default the paper's grid; with --practical 0,0.001,0.005,0.01).
    #[arg(long, value_delimiter = ',')]
    pub sigmas: Option<Vec<f64>>,
    /// LM iterations of each run (default 100; with --practical 300).
    #[arg(long, value_name = "N")]
    pub max_iterations: Option<usize>,
    /// The estimators to run (default ls,iv; with --practical ls, ls_averaged,
    /// iv_cross, physics_ls, physics_iv, auto).
    #[arg(long, value_delimiter = ',')]
    pub criteria: Option<Vec<Estimator>>,
}

impl ReproduceArgs {
    /// The study the options describe: the paper's (or `--quick`'s, or the practical
    /// one's base), then each option given on top.
    pub fn spec(&self) -> StudySpec {
        let mut spec = StudySpec {
            seed: self.seed,
            ..Default::default()
        };
        if self.quick {
            spec.sigmas = vec![0.0, 0.005, 0.01];
            spec.realizations = 3;
        }
        if self.practical {
            spec = super::practical::spec(self.seed);
        }
        spec.realizations = self.realizations.unwrap_or(spec.realizations);
        spec.sigmas = self.sigmas.clone().unwrap_or(spec.sigmas);
        spec.criteria = self.criteria.clone().unwrap_or(spec.criteria);
        if let Some(n) = self.max_iterations {
            spec.optimizer.max_iterations = n;
        }
        spec
    }
}

/// Runs `ivnn reproduce` on `--workers` threads (else `default_workers`), writing into
/// `--out` and printing what it did; the error is the line to print.
pub fn reproduce_command(args: &ReproduceArgs, default_workers: usize) -> Result<(), String> {
    let workers = args.workers.unwrap_or(default_workers);
    let spec = args.spec();
    if args.practical {
        practical(spec, &args.repetitions, &args.out, workers)
    } else {
        paper(&spec, &args.out, workers)
    }
}

/// One study in-process with a progress bar, its outputs written to `out`.
fn reproduce_one(
    spec: &StudySpec,
    out: &Path,
    workers: usize,
    phi0: &mut Option<Phi0>,
) -> Result<Reproduction, String> {
    let total = spec.runs().len() as u64 + 1;
    let bar = indicatif::ProgressBar::new(total);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:40}] {pos}/{len} trainings, eta {eta}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let result = reproduce::run_sharing_phi0(
        spec,
        workers,
        phi0,
        |done, _| bar.set_position(done as u64),
        |_, _| {},
    );
    bar.finish();
    let rep = result.map_err(|e| e.to_string())?;
    reproduce::write_outputs(out, spec, &rep).map_err(|e| e.to_string())?;
    Ok(rep)
}

/// The paper's study: one reproduction and its summary.
fn paper(spec: &StudySpec, out: &Path, workers: usize) -> Result<(), String> {
    let rep = reproduce_one(spec, out, workers, &mut None)?;
    let iters: Vec<usize> = rep.rows.iter().filter_map(|r| r.iterations).collect();
    println!(
        "{} runs ({} trained, the others repeat a noiseless run bit for bit) + phi0 in {:.1} s on {workers} threads (phi0: {:.1} s, rms {:.2e} N; mean {:.1} iterations per run)",
        rep.rows.len(),
        rep.trained,
        rep.seconds,
        rep.phi0_seconds,
        rep.phi0_rms,
        iters.iter().sum::<usize>() as f64 / iters.len().max(1) as f64
    );
    println!("{}", summary_markdown(spec, &rep.summaries));
    println!(
        "wrote {}/rows.csv, summary.md, parameter.svg, test_residual.svg, tracking.svg",
        out.display()
    );
    Ok(())
}

/// The practical study: one reproduction per number of repetitions, in `out/P<p>/`, and
/// their table in `out/practical.md`.
fn practical(
    base: StudySpec,
    repetitions: &[usize],
    out: &Path,
    workers: usize,
) -> Result<(), String> {
    let mut studies = Vec::new();
    // The studies differ in P only: phi0 (the judges' reference) is fitted once.
    let mut phi0 = None;
    for &p in repetitions {
        let spec = for_repetitions(&base, p);
        let dir = out.join(format!("P{p}"));
        let rep = reproduce_one(&spec, &dir, workers, &mut phi0)?;
        println!(
            "P = {p}: {} runs ({} trained) + phi0 ({}) in {:.1} s on {workers} threads, wrote {}",
            rep.rows.len(),
            rep.trained,
            if rep.phi0_reused {
                "the first study's"
            } else {
                "fitted"
            },
            rep.seconds,
            dir.display()
        );
        studies.push(PracticalStudy {
            repetitions: p,
            spec,
            summaries: rep.summaries,
        });
    }
    let md = table(&studies);
    let path = out.join("practical.md");
    std::fs::write(&path, &md).map_err(|e| format!("{}: {e}", path.display()))?;
    println!("{md}\nwrote {}", path.display());
    Ok(())
}
