//! `carpool`: the command line of the carpool batch-rollout environment server, as a
//! library, so that the binary (`src/main.rs`) and the Python package (the `carpool`
//! console script and `python -m carpool`, through the extension) run the same code.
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

use std::ffi::OsString;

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

/// Runs the command line on `args` (the program name first, as from
/// [`std::env::args_os`]), printing what the command prints. Returns the exit status:
/// 0, clap's for `--help`, `--version` and bad arguments (printed as clap prints them),
/// or [`CliError::exit_code`] after printing `error: …` to stderr.
pub fn run<I, T>(args: I) -> u8
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    let cli = match Cli::try_parse_from(args) {
        Ok(cli) => cli,
        Err(e) => {
            // Help and version go to stdout, usage errors to stderr, as `parse` does.
            let _ = e.print();
            return u8::try_from(e.exit_code()).unwrap_or(error::EXIT_FAILURE);
        }
    };
    match cli.command.run() {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("error: {e}");
            e.exit_code()
        }
    }
}
