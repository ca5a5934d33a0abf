//! Typed errors of road construction and road files.

use std::path::PathBuf;

/// Why a road (or a road pool, or a road file) was rejected.
///
/// Every variant names the offending field or file and the value, so a config error can be
/// fixed from the message alone.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RoadError {
    /// A quantity that must be a finite number > 0 was not.
    #[error("invalid road value `{field}` = {value}: must be a finite number > 0")]
    NotPositive { field: String, value: f64 },
    /// A value was outside the range it must lie in.
    #[error("invalid road value `{field}` = {value}: {reason}")]
    OutOfRange { field: String, value: f64, reason: String },
    /// A segment's curvature exceeds what the table can represent at its spacing.
    #[error("invalid road value `{field}` = {value} 1/m: {reason}")]
    Curvature { field: String, value: f64, reason: String },
    /// A segment list declared `closed` does not end where it starts.
    #[error(
        "road declared closed does not close: the end misses the start by {position_miss_m} m \
         (tolerance {position_tol_m} m) and {heading_miss_rad} rad of heading mod 2π \
         (tolerance {heading_tol_rad} rad)"
    )]
    NotClosed { position_miss_m: f64, position_tol_m: f64, heading_miss_rad: f64, heading_tol_rad: f64 },
    /// A road has no length, or a segment list is empty.
    #[error("road `{field}` is empty: {reason}")]
    Empty { field: String, reason: String },
    /// A file could not be read.
    #[error("cannot read road file `{}`: {message}", path.display())]
    Io { path: PathBuf, message: String },
    /// A TOML road file did not parse or did not match the schema (the message names the key).
    #[error("invalid road file `{}`: {message}", path.display())]
    Toml { path: PathBuf, message: String },
    /// A CSV point file had a malformed line or value.
    #[error("invalid point file `{}` line {line}: {message}", path.display())]
    Csv { path: PathBuf, line: u64, message: String },
    /// A point list had too few points to define a road.
    #[error("point file `{}` has {got} points; a road needs at least {needed}", path.display())]
    TooFewPoints { path: PathBuf, got: usize, needed: usize },
}

impl RoadError {
    pub(crate) fn not_positive(field: impl Into<String>, value: f64) -> Self {
        Self::NotPositive { field: field.into(), value }
    }
}

/// `Ok(v)` if `v` is finite and > 0, else [`RoadError::NotPositive`] naming `field`.
pub(crate) fn positive(field: &str, v: f64) -> Result<f64, RoadError> {
    if v.is_finite() && v > 0.0 { Ok(v) } else { Err(RoadError::not_positive(field, v)) }
}

/// `Ok(v)` if `v` is finite, else [`RoadError::OutOfRange`] naming `field`.
pub(crate) fn finite(field: &str, v: f64) -> Result<f64, RoadError> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(RoadError::OutOfRange { field: field.into(), value: v, reason: "must be finite".into() })
    }
}
