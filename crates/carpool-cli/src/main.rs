//! `carpool`: the command line of the carpool batch-rollout environment server.
//!
//! Each subcommand lives in its own module with an `Args` struct (clap derive) and a
//! `run(args) -> Result<(), CliError>`; adding one is a variant of [`Command`], its arm in
//! [`Command::run`], and its file.

mod bench;
mod check_config;
mod error;
mod progress;
mod rollout;
mod serve;
mod task;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

pub use error::CliError;

/// Batch-rollout RL environments of lateral vehicle dynamics.
#[derive(Debug, Parser)]
#[command(name = "carpool", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Time the batch engine: env-steps/s and vehicle sub-steps/s.
    Bench(bench::Args),
    /// Validate a task config and print it resolved (exit 2 if invalid).
    CheckConfig(check_config::Args),
    /// Run a zero-action rollout and write per-step statistics to CSV.
    Rollout(rollout::Args),
    /// Serve a batch engine over shared memory (iceoryx2) under a service name.
    Serve(serve::Args),
}

impl Command {
    fn run(self) -> Result<(), CliError> {
        match self {
            Command::Bench(a) => bench::run(a),
            Command::CheckConfig(a) => check_config::run(a),
            Command::Rollout(a) => rollout::run(a),
            Command::Serve(a) => serve::run(a),
        }
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command.run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}
