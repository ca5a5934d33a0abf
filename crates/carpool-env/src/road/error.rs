//! Typed errors of road construction and road files.

use std::path::PathBuf;

use carpool_dynamics::Num;

/// Why a road (or a road pool, or a road file) was rejected.
///
/// Every variant names the offending field or file and the value, so a config error can be
/// fixed from the message alone.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RoadError {
    /// A quantity that must be a finite number > 0 was not.
    #[error("invalid road value `{field}` = {}: must be a finite number > 0", Num(*.value))]
    NotPositive { field: String, value: f64 },
    /// A value was outside the range it must lie in.
    #[error("invalid road value `{field}` = {}: {reason}", Num(*.value))]
    OutOfRange { field: String, value: f64, reason: String },
    /// A segment's curvature exceeds what the table can represent at its spacing.
    #[error("invalid road value `{field}` = {} 1/m: {reason}", Num(*.value))]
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

    pub(crate) fn out_of_range(field: impl Into<String>, value: f64, reason: impl Into<String>) -> Self {
        Self::OutOfRange { field: field.into(), value, reason: reason.into() }
    }

    /// The config key this error is about, if it names one.
    pub fn field(&self) -> Option<&str> {
        match self {
            Self::NotPositive { field, .. }
            | Self::OutOfRange { field, .. }
            | Self::Curvature { field, .. }
            | Self::Empty { field, .. } => Some(field),
            _ => None,
        }
    }

    /// The same error with its field named under `prefix` (`road.spec.` + `ds_m`), for
    /// a road that is part of a larger config.
    pub fn under(self, prefix: &str) -> Self {
        let p = |field: String| format!("{prefix}{field}");
        match self {
            Self::NotPositive { field, value } => Self::NotPositive { field: p(field), value },
            Self::OutOfRange { field, value, reason } => Self::OutOfRange { field: p(field), value, reason },
            Self::Curvature { field, value, reason } => Self::Curvature { field: p(field), value, reason },
            Self::Empty { field, reason } => Self::Empty { field: p(field), reason },
            other => other,
        }
    }
}

/// `Ok(v)` if `v` is finite and in [min, max], else an error naming `field`, the value and
/// the range (with `unit`).
pub(crate) fn in_range(field: &str, v: f64, (min, max): (f64, f64), unit: &str) -> Result<f64, RoadError> {
    if v.is_finite() && v >= min && v <= max {
        Ok(v)
    } else {
        Err(RoadError::out_of_range(field, v, format!("must be a finite number in [{}, {}]{unit}", Num(min), Num(max))))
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
