//! Typed errors of the dynamics crate.

/// Why a vehicle or a model input was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DynamicsError {
    /// A parameter that must be a positive finite number was not.
    #[error("invalid value `{field}` = {value}: must be a finite number > 0")]
    NotPositive { field: &'static str, value: f64 },
    /// A parameter was outside the range it must lie in.
    #[error("invalid value `{field}` = {value}: {reason}")]
    OutOfRange { field: &'static str, value: f64, reason: &'static str },
    /// An input of a model (state, speed, steering) was NaN or infinite.
    #[error("`{field}` = {value} is not finite")]
    NotFinite { field: &'static str, value: f64 },
    /// A choice that does not go with another one (a saturating tire on a model without
    /// tires).
    #[error("invalid value `{field}` = {value:?}: {reason}")]
    Incompatible { field: &'static str, value: String, reason: &'static str },
    /// A name (model, integrator, preset) that is not known.
    #[error("unknown {kind} `{name}`; expected one of: {expected}")]
    UnknownName { kind: &'static str, name: String, expected: String },
}

/// Why a trajectory request was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimulateError {
    /// A vehicle or option was invalid.
    #[error(transparent)]
    Invalid(#[from] DynamicsError),
    /// An array had the wrong length.
    #[error("`{what}` must have {expected} columns/elements, got {got}")]
    Shape { what: &'static str, expected: usize, got: usize },
    /// An element of an input array was NaN, infinite or out of range.
    #[error("`{what}`[{row}, {col}] = {value}: {reason}")]
    BadElement { what: &'static str, row: usize, col: usize, value: f64, reason: &'static str },
}
