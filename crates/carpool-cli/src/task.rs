//! Loading the task a subcommand runs.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use carpool_env::{EnvError, LaneKeeping, TaskConfig};

use crate::CliError;

/// The config of `path`, or the default task when none is given.
///
/// A parse error (unknown key, wrong type) is reported with the parser's spanned message,
/// which quotes the offending line (key and value) of the file.
pub fn load_config(path: Option<&Path>) -> Result<TaskConfig, CliError> {
    let Some(path) = path else {
        return Ok(TaskConfig::default());
    };
    let origin = path.display().to_string();
    let text = std::fs::read_to_string(path)
        .map_err(|e| CliError::Config(EnvError::Config { origin: origin.clone(), message: e.to_string() }))?;
    match TaskConfig::from_toml_str(&origin, &text) {
        Ok(c) => Ok(c),
        Err(EnvError::Config { origin, message }) => {
            // `from_toml_str` goes through a `toml::Table`, which loses the source spans;
            // deserializing the text directly gives the same error with the line quoted.
            let message = match toml::from_str::<TaskConfig>(&text) {
                Err(e) => e.to_string().trim_end().to_owned(),
                Ok(_) => message,
            };
            Err(CliError::Config(EnvError::Config { origin, message }))
        }
        Err(e) => Err(CliError::Config(e)),
    }
}

/// Builds the task (roads, vehicles) of a config; `path` names its file in errors.
pub fn build_task(config: TaskConfig, path: Option<&Path>) -> Result<Arc<LaneKeeping>, CliError> {
    LaneKeeping::new(config).map(Arc::new).map_err(|source| CliError::Task {
        path: path.map_or_else(|| PathBuf::from("<default config>"), Path::to_path_buf),
        source,
    })
}
