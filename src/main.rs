//! The `ivnn` command line: `serve` (the default), `healthcheck`, `simulate`, `reproduce`,
//! `export`. It parses the flags and calls the library ([`ivnn::startup`] serves).

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use ivnn::config::Config;
use ivnn::export::command::{ExportArgs, export_command};
use ivnn::study::command::{ReproduceArgs, reproduce_command};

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
    Reproduce(ReproduceArgs),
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
    Export(ExportArgs),
}

fn main() -> ExitCode {
    ivnn::init_numerics();
    let cli = Cli::parse();
    match cli.command.unwrap_or(Command::Serve) {
        Command::Serve => exit(ivnn::startup::serve(cli.config), ExitCode::FAILURE),
        Command::Healthcheck => match ivnn::startup::healthcheck(&cli.config) {
            Ok(()) => ExitCode::SUCCESS,
            Err(line) => {
                eprintln!("{line}");
                ExitCode::FAILURE
            }
        },
        Command::Reproduce(args) => exit(
            reproduce_command(&args, cli.config.worker_count()),
            ExitCode::FAILURE,
        ),
        Command::Simulate { sigma, seed } => exit(simulate(sigma, seed), ExitCode::from(2)),
        Command::Export(args) => exit(
            export_command(&args).map(|source| print!("{source}")),
            ExitCode::from(2),
        ),
    }
}

/// Success, or `error: <why>` on stderr and the exit code `failure`.
fn exit(result: Result<(), String>, failure: ExitCode) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            failure
        }
    }
}

/// `ivnn simulate`: the paper's experiment at noise level `sigma` (N), checked and run by
/// the domain layer as `POST /v1/simulations` would, without storing it.
fn simulate(sigma: f64, seed: u64) -> Result<(), String> {
    use ivnn::domain::simulations::{Experiment, tracking_error_norm};
    let mut spec = ivnn::control::simulation::SimulationSpec::default();
    spec.disturbance.sigma = sigma;
    spec.seed = seed;
    let sig = Experiment::new(spec)
        .and_then(|e| e.run(None))
        .map_err(|e| e.to_string())?;
    let e = tracking_error_norm(&sig);
    println!("N = {}, ||r - y|| = {e:.6e} m", sig.r.len());
    Ok(())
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
