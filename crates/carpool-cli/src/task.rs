//! Loading the task a subcommand runs.

use std::path::Path;
use std::sync::Arc;

use carpool_env::{LaneKeeping, TaskConfig};

use crate::CliError;

/// The config of `path`, or the default task when none is given. Errors name the file
/// and quote the offending line (key and value).
pub fn load_config(path: Option<&Path>) -> Result<TaskConfig, CliError> {
    path.map_or_else(|| Ok(TaskConfig::default()), |p| TaskConfig::from_file(p).map_err(CliError::Config))
}

/// Builds the task (roads, vehicles) of a config; `path` names its file in errors (with
/// the key and the value).
pub fn build_task(config: TaskConfig, path: Option<&Path>) -> Result<Arc<LaneKeeping>, CliError> {
    let origin = path.map_or_else(|| "<default config>".to_owned(), |p| p.display().to_string());
    LaneKeeping::with_origin(&origin, config).map(Arc::new).map_err(CliError::Config)
}
