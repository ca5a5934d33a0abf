//! `carpool check-config FILE`: validate a task config and print it resolved.

use std::path::PathBuf;

use crate::CliError;
use crate::task::{build_task, load_config};

/// Arguments of `check-config`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The task config (TOML).
    pub file: PathBuf,
}

/// Parses and validates the file, builds the task (roads, vehicle presets), and prints the
/// resolved config as TOML.
pub fn run(args: Args) -> Result<(), CliError> {
    let config = load_config(Some(&args.file))?;
    let text = config.to_toml_string();
    build_task(config, Some(&args.file))?;
    print!("{text}");
    Ok(())
}
