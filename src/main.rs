//! The `ivnn` command line.

use clap::{Parser, Subcommand};

/// ivnn: neural-network feedforward from closed-loop data, by least squares or
/// instrumental variables (IVNN).
#[derive(Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Simulate the paper's closed loop and print the dataset size and tracking error.
    Simulate {
        /// Standard deviation of the disturbance noise nu, N.
        #[arg(long, default_value_t = 0.0)]
        sigma: f64,
        /// Seed of the noise stream.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
}

fn main() -> std::process::ExitCode {
    ivnn::init_numerics();
    let cli = Cli::parse();
    match cli.command {
        Some(Command::Simulate { sigma, seed }) => {
            let mut spec = ivnn::control::simulation::SimulationSpec::default();
            spec.disturbance.sigma = sigma;
            spec.seed = seed;
            match spec.run(None) {
                Ok(sig) => {
                    let e: f64 = sig.r.iter().zip(&sig.y).map(|(r, y)| (r - y).powi(2)).sum();
                    println!("N = {}, ||r - y|| = {:.6e} m", sig.r.len(), e.sqrt());
                    std::process::ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("error: {e}");
                    std::process::ExitCode::from(2)
                }
            }
        }
        None => {
            use clap::CommandFactory;
            Cli::command().print_help().ok();
            std::process::ExitCode::SUCCESS
        }
    }
}
