//! Errors of the command line and the exit status each one gives.

use std::path::PathBuf;

use carpool_batch::BatchError;
use carpool_env::EnvError;

/// Exit status of an invalid configuration (as clap uses for bad arguments).
pub const EXIT_BAD_CONFIG: u8 = 2;
/// Exit status of any other failure.
pub const EXIT_FAILURE: u8 = 1;

/// Why a subcommand failed. The message names the file, key and value where there is one.
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    /// The task config did not parse or did not validate, or its task could not be built
    /// (road, vehicle preset): the message names the file, the key and the value.
    #[error("invalid config: {0}")]
    Config(EnvError),
    /// An invalid command-line value the parser cannot check.
    #[error("invalid argument `{name}` = {value}: {reason}")]
    Argument { name: &'static str, value: String, reason: &'static str },
    /// The engine rejected a setting or a call.
    #[error("engine: {0}")]
    Engine(#[from] BatchError),
    /// The shared-memory server failed (name in use, iceoryx2 error).
    #[error("shared memory: {0}")]
    Shm(#[from] carpool_shm::ShmError),
    /// A file could not be written.
    #[error("cannot write `{}`: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
}

impl CliError {
    /// The process exit status for this error.
    pub fn exit_code(&self) -> u8 {
        match self {
            CliError::Config(_) => EXIT_BAD_CONFIG,
            _ => EXIT_FAILURE,
        }
    }
}
