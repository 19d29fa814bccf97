//! The `ivnn` command line: `serve` (the default), `healthcheck`, `simulate`, `reproduce`,
//! `export`.

use std::process::ExitCode;
use std::sync::Arc;

use clap::{Parser, Subcommand};
use ivnn::config::Config;

/// ivnn: neural-network feedforward from closed-loop data, by least squares or
/// instrumental variables (IVNN).
#[derive(Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    config: Config,
}

#[derive(Subcommand)]
enum Command {
    /// Serve the HTTP API (the default).
    Serve,
    /// Probe a running server's /healthz (exit 0 when healthy); for container health checks.
    Healthcheck,
    /// Run the paper's Monte-Carlo study in-process and write rows.csv, summary.md and SVGs.
    Reproduce {
        /// A small grid for a first look (sigma 0, 0.005, 0.01; 3 realizations).
        #[arg(long)]
        quick: bool,
        /// Output folder.
        #[arg(long, default_value = "ivnn-study")]
        out: std::path::PathBuf,
        /// Training threads (default: the number of cores).
        #[arg(long, value_name = "N")]
        workers: Option<usize>,
        /// Seed all run seeds derive from (and phi0's init seed).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// The practical question instead of the paper's: no phi0 to start from, P
        /// repetitions of the experiment, the estimators that need no phi0 (one study per
        /// P, written to OUT/P<p>/, and OUT/practical.md with all of them).
        #[arg(long)]
        practical: bool,
        /// With --practical: the repetitions P, one study each.
        #[arg(long, value_delimiter = ',', default_value = "1,2,8")]
        repetitions: Vec<usize>,
        /// Noise realizations per level (default 20, with --quick 3, with --practical 5).
        #[arg(long, value_name = "N")]
        realizations: Option<usize>,
        /// Noise levels, N (default the paper's grid; with --practical 0,0.001,0.005,0.01).
        #[arg(long, value_delimiter = ',')]
        sigmas: Option<Vec<f64>>,
        /// LM iterations of each run (default 100; with --practical 300).
        #[arg(long, value_name = "N")]
        max_iterations: Option<usize>,
        /// The estimators to run (default ls,iv; with --practical ls, ls_averaged,
        /// iv_cross, physics_ls, physics_iv, auto).
        #[arg(long, value_delimiter = ',')]
        criteria: Option<Vec<ivnn::study::Estimator>>,
    },
    /// Simulate the paper's closed loop and print the dataset size and tracking error.
    Simulate {
        /// Standard deviation of the disturbance noise nu, N.
        #[arg(long, default_value_t = 0.0)]
        sigma: f64,
        /// Seed of the noise stream.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Write a model as source code to stdout: a C99 file (`--c`) or a Python module
    /// (`--python`), as `GET /v1/jobs/{id}/model.c` and `model.py` serve it.
    Export {
        /// A C99 file with `ivnn_ff_reset` and `ivnn_ff_step` (docs/deploy-c.md).
        #[arg(long, conflicts_with = "python", required_unless_present = "python")]
        c: bool,
        /// A Python module (standard library only) with `Feedforward` and `evaluate`.
        #[arg(long)]
        python: bool,
        /// A model document (docs/model-format.md), or a job's result document
        /// (`GET /v1/jobs/{id}/result`, whose metrics go into the header comment).
        model: std::path::PathBuf,
    },
}

fn main() -> ExitCode {
    ivnn::init_numerics();
    let cli = Cli::parse();
    match cli.command.unwrap_or(Command::Serve) {
        Command::Serve => serve(cli.config),
        Command::Healthcheck => healthcheck(&cli.config),
        Command::Reproduce {
            quick,
            out,
            workers,
            seed,
            practical,
            repetitions,
            realizations,
            sigmas,
            max_iterations,
            criteria,
        } => {
            let workers = workers.unwrap_or_else(|| cli.config.worker_count());
            let mut spec = ivnn::study::StudySpec {
                seed,
                ..Default::default()
            };
            if quick {
                spec.sigmas = vec![0.0, 0.005, 0.01];
                spec.realizations = 3;
            }
            if practical {
                spec = ivnn::study::practical::spec(seed);
            }
            spec.realizations = realizations.unwrap_or(spec.realizations);
            spec.sigmas = sigmas.unwrap_or(spec.sigmas);
            spec.criteria = criteria.unwrap_or(spec.criteria);
            if let Some(n) = max_iterations {
                spec.optimizer.max_iterations = n;
            }
            if practical {
                reproduce_practical(spec, &repetitions, &out, workers)
            } else {
                reproduce(&spec, &out, workers)
            }
        }
        Command::Simulate { sigma, seed } => simulate(sigma, seed),
        Command::Export { c, model, .. } => export(c, &model),
    }
}

/// `ivnn simulate`: the paper's experiment at noise level `sigma` (N), checked and run by
/// the domain layer as `POST /v1/simulations` would, without storing it.
fn simulate(sigma: f64, seed: u64) -> ExitCode {
    use ivnn::domain::simulations::{Experiment, tracking_error_norm};
    let mut spec = ivnn::control::simulation::SimulationSpec::default();
    spec.disturbance.sigma = sigma;
    spec.seed = seed;
    match Experiment::new(spec).and_then(|e| e.run(None)) {
        Ok(sig) => {
            let e = tracking_error_norm(&sig);
            println!("N = {}, ||r - y|| = {e:.6e} m", sig.r.len());
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}

/// `ivnn export`: the model in `path` (a model document or a job result) as C (`c`) or
/// Python source on stdout.
fn export(c: bool, path: &std::path::Path) -> ExitCode {
    use ivnn::export::{Provenance, c_source, python_source};
    use ivnn::pipeline::spec::JobResult;
    let read = std::fs::read(path)
        .map_err(|e| e.to_string())
        .and_then(|bytes| {
            serde_json::from_slice::<serde_json::Value>(&bytes).map_err(|e| e.to_string())
        });
    let value = match read {
        Ok(v) => v,
        Err(e) => {
            eprintln!("error: {}: {e}", path.display());
            return ExitCode::from(2);
        }
    };
    let job_id = value.get("id").and_then(|v| v.as_str()).map(str::to_string);
    let parsed = if value.get("metrics").is_some() {
        serde_json::from_value::<JobResult>(value).map(|r| (r.model, Some(r.metrics)))
    } else {
        serde_json::from_value(value).map(|m| (m, None))
    };
    let (doc, metrics) = match parsed {
        Ok(p) => p,
        Err(e) => {
            eprintln!(
                "error: {}: not a model document or job result: {e}",
                path.display()
            );
            return ExitCode::from(2);
        }
    };
    let about = Provenance {
        job_id: job_id.as_deref(),
        metrics: metrics.as_ref(),
    };
    let generate = if c { c_source } else { python_source };
    match generate(&doc, &about) {
        Ok(text) => {
            print!("{text}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {}: {e}", path.display());
            ExitCode::from(2)
        }
    }
}

/// One study in-process with a progress bar; the reproduction, or the exit code of why not.
fn reproduce_one(
    spec: &ivnn::study::StudySpec,
    out: &std::path::Path,
    workers: usize,
    phi0: &mut Option<ivnn::study::reproduce::Phi0>,
) -> Result<ivnn::study::reproduce::Reproduction, ExitCode> {
    use ivnn::study::reproduce;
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
    let rep = result.map_err(|e| {
        eprintln!("error: {e}");
        ExitCode::FAILURE
    })?;
    reproduce::write_outputs(out, spec, &rep).map_err(|e| {
        eprintln!("error: {e}");
        ExitCode::FAILURE
    })?;
    Ok(rep)
}

fn reproduce(spec: &ivnn::study::StudySpec, out: &std::path::Path, workers: usize) -> ExitCode {
    let rep = match reproduce_one(spec, out, workers, &mut None) {
        Ok(r) => r,
        Err(code) => return code,
    };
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
    println!("{}", ivnn::study::summary_markdown(spec, &rep.summaries));
    println!(
        "wrote {}/rows.csv, summary.md, parameter.svg, test_residual.svg, tracking.svg",
        out.display()
    );
    ExitCode::SUCCESS
}

fn healthcheck(config: &Config) -> ExitCode {
    let mut addr = config.bind;
    if addr.ip().is_unspecified() {
        addr.set_ip(std::net::Ipv4Addr::LOCALHOST.into());
    }
    let url = format!("http://{addr}/healthz");
    match ureq::get(&url).call() {
        Ok(r) if r.status() == 200 => ExitCode::SUCCESS,
        Ok(r) => {
            eprintln!("{url}: status {}", r.status());
            ExitCode::FAILURE
        }
        Err(e) => {
            eprintln!("{url}: {e}");
            ExitCode::FAILURE
        }
    }
}

fn serve(config: Config) -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "info,tower_http=info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let runtime = match tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("error: cannot start the runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    // The store is opened and finally dropped here, outside the runtime: the PostgreSQL
    // client blocks on a runtime of its own, which may not start inside another's task.
    let store = match check_bind(&config).and_then(|()| open_store(&config)) {
        Ok(store) => store,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
    };
    let served = runtime.block_on(run(config, Arc::clone(&store)));
    // Blocking work still running past the grace period (a request cut off mid-way; its
    // write gate is closed) is abandoned rather than waited for without bound.
    runtime.shutdown_timeout(std::time::Duration::from_millis(500));
    drop(store);
    match served {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

/// Refuses a public bind without a token (unless told to).
fn check_bind(config: &Config) -> Result<(), String> {
    if !config.bind.ip().is_loopback() && config.api_token.is_none() && !config.insecure_no_auth {
        return Err(format!(
            "refusing to serve {} without --api-token (IVNN_API_TOKEN): anyone who can reach it could use it; pass --insecure-no-auth to do it anyway",
            config.bind
        ));
    }
    Ok(())
}

async fn run(config: Config, store: Arc<dyn ivnn::store::Store>) -> Result<(), String> {
    let listener = tokio::net::TcpListener::bind(config.bind)
        .await
        .map_err(|e| format!("cannot listen on {}: {e}", config.bind))?;
    let addr = listener.local_addr().map_err(|e| e.to_string())?;
    let workers = config.worker_count();
    // Off the runtime: starting requeues this instance's jobs, a blocking store call.
    let (pool_store, every) = (
        Arc::clone(&store),
        std::time::Duration::from_secs(config.checkpoint_seconds),
    );
    let pool = tokio::task::spawn_blocking(move || {
        ivnn::jobs::WorkerPool::start_with(pool_store, workers, every)
    })
    .await
    .map_err(|e| format!("starting the workers failed: {e}"))?;
    let grace = std::time::Duration::from_secs(config.shutdown_grace);
    let limits = ivnn::http::server::ConnectionLimits {
        header_read_timeout: std::time::Duration::from_secs(config.header_read_timeout.max(1)),
        max_connections: config.max_connections,
        grace,
    };
    let (tx, rx) = tokio::sync::watch::channel(false);
    let state = ivnn::http::AppState {
        store,
        pool: Arc::clone(&pool),
        config: Arc::new(config),
        shutdown: rx.clone(),
    };
    let app = ivnn::http::app(state);
    // Tests and operators read this line to learn the port (with --bind 127.0.0.1:0).
    println!("ivnn listening on http://{addr}");
    tracing::info!(%addr, workers, "serving");
    tokio::spawn(async move {
        shutdown_signal().await;
        tracing::info!(
            grace_s = grace.as_secs(),
            "shutting down: no new requests, ending event streams, giving running jobs back"
        );
        let _ = tx.send(true);
    });
    // The workers stop while the connections drain; both are bounded by the grace period.
    let mut down = rx.clone();
    let workers_stopped = tokio::spawn(async move {
        let _ = down.wait_for(|d| *d).await;
        tokio::task::spawn_blocking(move || pool.shutdown_within(grace)).await
    });
    ivnn::http::server::serve(listener, app, limits, rx).await;
    match workers_stopped.await {
        Ok(Ok(forced)) if !forced.is_empty() => {
            tracing::warn!(jobs = ?forced, "gave jobs back to the queue mid-iteration");
        }
        Ok(Ok(_)) => tracing::info!("running jobs are back in the queue"),
        Ok(Err(e)) | Err(e) => return Err(format!("stopping the workers failed: {e}")),
    }
    Ok(())
}

/// The store the flags name: PostgreSQL with `--database-url`, else the SQLite folder. A
/// database that cannot be reached is an error here, before anything is served.
fn open_store(config: &Config) -> Result<Arc<dyn ivnn::store::Store>, String> {
    let policy = ivnn::store::LeasePolicy {
        lease_ms: (config.lease_seconds.max(1) * 1000) as i64,
        max_attempts: config.max_attempts.max(1),
    };
    let clock = Arc::new(ivnn::store::SystemClock);
    let instance = config.instance_name.clone();
    if let Some(url) = &config.database_url {
        let opts = ivnn::store::postgres::PgOptions {
            url: url.clone(),
            pool_size: config.db_pool_size,
            schema: config.database_schema.clone(),
            instance,
        };
        let store = ivnn::store::postgres::PgStore::connect(&opts, clock, policy)
            .map_err(|e| format!("cannot open the PostgreSQL store: {e}"))?;
        tracing::info!(instance = %config.instance_name, "store: PostgreSQL");
        return Ok(Arc::new(store));
    }
    let store = ivnn::store::sqlite::SqliteStore::open_with(&config.data_dir, clock, policy)
        .map_err(|e| {
            format!(
                "cannot open the store in {}: {e}",
                config.data_dir.display()
            )
        })?;
    Ok(Arc::new(store.with_instance(instance)))
}

async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = term => {},
    }
}

fn reproduce_practical(
    base: ivnn::study::StudySpec,
    repetitions: &[usize],
    out: &std::path::Path,
    workers: usize,
) -> ExitCode {
    use ivnn::study::practical::{PracticalStudy, for_repetitions, table};
    let mut studies = Vec::new();
    // The studies differ in P only: phi0 (the judges' reference) is fitted once.
    let mut phi0 = None;
    for &p in repetitions {
        let spec = for_repetitions(&base, p);
        let dir = out.join(format!("P{p}"));
        let rep = match reproduce_one(&spec, &dir, workers, &mut phi0) {
            Ok(r) => r,
            Err(code) => return code,
        };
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
    if let Err(e) = std::fs::write(&path, &md) {
        eprintln!("error: {}: {e}", path.display());
        return ExitCode::FAILURE;
    }
    println!("{md}\nwrote {}", path.display());
    ExitCode::SUCCESS
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn server_options_are_accepted_before_and_after_the_subcommand() {
        for args in [
            &[
                "ivnn",
                "serve",
                "--bind",
                "127.0.0.1:9000",
                "--workers",
                "3",
            ][..],
            &[
                "ivnn",
                "--bind",
                "127.0.0.1:9000",
                "serve",
                "--workers",
                "3",
            ][..],
            &["ivnn", "--bind", "127.0.0.1:9000", "--workers", "3"][..],
        ] {
            let cli = match Cli::try_parse_from(args) {
                Ok(cli) => cli,
                Err(e) => panic!("{args:?}: {e}"),
            };
            assert_eq!(cli.config.bind.to_string(), "127.0.0.1:9000", "{args:?}");
            assert_eq!(cli.config.workers, Some(3), "{args:?}");
        }
        match Cli::try_parse_from(["ivnn", "serve", "--help"]) {
            Err(help) => assert!(help.to_string().contains("--bind"), "serve --help: {help}"),
            Ok(_) => panic!("serve --help prints help"),
        }
    }
}
