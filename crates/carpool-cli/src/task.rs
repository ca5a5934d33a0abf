//! Loading the task a subcommand runs: a TOML file or a built-in task id, optionally
//! resolved to one of its evaluation splits.

use std::path::Path;
use std::sync::Arc;

use carpool_env::{LaneKeeping, TaskConfig};

use crate::CliError;

/// The config of `path` (a TOML file, or a built-in task id such as
/// `carpool/LaneKeepingHard-v0` when no such file exists), or the default task when none
/// is given; resolved to `split` when one is named (`train`, `nominal`, `extreme`, ...).
/// Errors name the file (or split) and quote the offending key and value.
pub fn load_config(path: Option<&Path>, split: Option<&str>) -> Result<TaskConfig, CliError> {
    let config = match path {
        None => TaskConfig::default(),
        Some(p) => match p.to_str().and_then(carpool_env::tasks::builtin) {
            Some(task) if !p.exists() => task.config(),
            _ => TaskConfig::from_file(p),
        }
        .map_err(CliError::Config)?,
    };
    match split {
        None => Ok(config),
        Some(name) => config.with_split(&origin(path), name).map_err(CliError::Config),
    }
}

/// Builds the task (roads, vehicles) of a config; `path` names its file in errors (with
/// the key and the value).
pub fn build_task(config: TaskConfig, path: Option<&Path>) -> Result<Arc<LaneKeeping>, CliError> {
    LaneKeeping::with_origin(&origin(path), config).map(Arc::new).map_err(CliError::Config)
}

fn origin(path: Option<&Path>) -> String {
    path.map_or_else(|| "<default config>".to_owned(), |p| p.display().to_string())
}
