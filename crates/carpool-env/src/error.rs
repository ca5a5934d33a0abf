//! Typed errors of the environment crate.

use carpool_dynamics::DynamicsError;
use carpool_dynamics::preset::PresetError;

use crate::road::RoadError;

/// Why a configuration or a call was rejected.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// A config file or text did not parse (unknown key, wrong type, bad value).
    #[error("{origin}: {message}")]
    Config { origin: String, message: String },
    /// A config value parsed but is invalid.
    #[error("{origin}: invalid `{key}` = {value}: {reason}")]
    InvalidValue { origin: String, key: String, value: String, reason: String },
    /// A vehicle preset could not be loaded.
    #[error(transparent)]
    Preset(#[from] PresetError),
    /// Invalid vehicle parameters.
    #[error(transparent)]
    Vehicle(#[from] DynamicsError),
    /// A road could not be built.
    #[error(transparent)]
    Road(#[from] RoadError),
}

impl EnvError {
    pub(crate) fn invalid(origin: &str, key: &str, value: impl std::fmt::Display, reason: &str) -> Self {
        Self::InvalidValue {
            origin: origin.to_owned(),
            key: key.to_owned(),
            value: value.to_string(),
            reason: reason.to_owned(),
        }
    }
}
