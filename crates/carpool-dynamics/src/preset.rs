//! Vehicle presets: TOML files of [`VehicleParams`] fields, built in or from disk.
//!
//! A preset file holds exactly the eight keys of [`VehicleParams`]; the preset's name
//! is the file stem. The files in the repository's `configs/vehicles/` are compiled
//! in, so the presets exist wherever the library or the Python wheel goes.

use std::path::{Path, PathBuf};

use crate::{DynamicsError, VehicleParams};

/// The built-in presets: `(name, TOML text)`.
pub const BUILTIN: &[(&str, &str)] = &[
    ("compact", include_str!("../../../configs/vehicles/compact.toml")),
    ("sedan", include_str!("../../../configs/vehicles/sedan.toml")),
    ("suv", include_str!("../../../configs/vehicles/suv.toml")),
    ("light_truck", include_str!("../../../configs/vehicles/light_truck.toml")),
];

/// Why a preset could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum PresetError {
    /// Neither a built-in name nor a readable file.
    #[error("unknown vehicle preset `{name}`: not one of {available} and not a readable file ({reason})")]
    Unknown { name: String, available: String, reason: String },
    /// The TOML did not parse into the vehicle fields (unknown key, wrong type, …).
    #[error("{path}: {message}")]
    Parse { path: String, message: String },
    /// A field parsed but its value is invalid.
    #[error("{path}: {source}")]
    Invalid { path: String, source: DynamicsError },
}

/// Names of the built-in presets.
pub fn names() -> Vec<&'static str> {
    BUILTIN.iter().map(|(n, _)| *n).collect()
}

/// Parses and validates preset TOML; `origin` names the file in errors.
pub fn parse(origin: &str, text: &str) -> Result<VehicleParams, PresetError> {
    let p: VehicleParams =
        toml::from_str(text).map_err(|e| PresetError::Parse { path: origin.to_owned(), message: e.to_string() })?;
    p.validate().map_err(|source| PresetError::Invalid { path: origin.to_owned(), source })?;
    Ok(p)
}

/// A built-in preset by name, else a TOML file at that path.
pub fn load(name_or_path: &str) -> Result<VehicleParams, PresetError> {
    if let Some((name, text)) = BUILTIN.iter().find(|(n, _)| *n == name_or_path) {
        return parse(&format!("configs/vehicles/{name}.toml"), text);
    }
    load_file(Path::new(name_or_path))
}

/// A preset from a TOML file (a regular file of at most
/// [`MAX_TOML_BYTES`](crate::textfile::MAX_TOML_BYTES)).
pub fn load_file(path: &Path) -> Result<VehicleParams, PresetError> {
    match crate::textfile::read_text_capped(path, crate::textfile::MAX_TOML_BYTES) {
        Ok(text) => parse(&path.display().to_string(), &text),
        Err(e) => {
            Err(PresetError::Unknown { name: path.display().to_string(), available: names().join(", "), reason: e })
        }
    }
}

/// Where a named preset's file lives in the repository (for messages and tools).
pub fn repository_path(name: &str) -> PathBuf {
    PathBuf::from(format!("configs/vehicles/{name}.toml"))
}
