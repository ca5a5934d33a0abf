//! `carpool check-config FILE`: validate a task config and print it resolved.

use std::path::PathBuf;

use crate::CliError;
use crate::task::{build_task, load_config};

/// Arguments of `check-config`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The task config (TOML file or built-in task id).
    pub file: PathBuf,
    /// Evaluation split of the task (train, nominal, extreme, or one the task file adds):
    /// its keys set on top of the task's. Default: the task as written.
    #[arg(long)]
    pub split: Option<String>,
}

/// Parses and validates the file, builds the task (roads, vehicle presets), and prints the
/// resolved config as TOML.
pub fn run(args: Args) -> Result<(), CliError> {
    let config = load_config(Some(&args.file), args.split.as_deref())?;
    let text = config.to_toml_string();
    build_task(config, Some(&args.file))?;
    print!("{text}");
    Ok(())
}
