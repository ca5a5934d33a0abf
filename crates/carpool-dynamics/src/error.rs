//! Typed errors of the dynamics crate.

use core::fmt;

/// A number as an error message shows it: plainly in [1e-4, 1e15) (`0.05`, `1573`), in
/// exponent form beyond (`1e300`, not three hundred digits; `5e-324`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Num(pub f64);

impl fmt::Display for Num {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let a = self.0.abs();
        if a == 0.0 || !a.is_finite() || (1e-4..1e15).contains(&a) {
            write!(f, "{}", self.0)
        } else {
            write!(f, "{:e}", self.0)
        }
    }
}

/// Why a vehicle or a model input was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DynamicsError {
    /// A parameter that must be a positive finite number was not.
    #[error("invalid value `{field}` = {}: must be a finite number > 0", Num(*.value))]
    NotPositive { field: &'static str, value: f64 },
    /// A parameter was outside the range it must lie in.
    #[error("invalid value `{field}` = {}: {reason}", Num(*.value))]
    OutOfRange { field: &'static str, value: f64, reason: &'static str },
    /// A parameter was outside its physical range (the bounds are in the message).
    #[error("invalid value `{field}` = {}: must be in [{}, {}]{unit}", Num(*.value), Num(*.min), Num(*.max))]
    Range { field: &'static str, value: f64, min: f64, max: f64, unit: &'static str },
    /// An input of a model (state, speed, steering) was NaN or infinite.
    #[error("`{field}` = {} is not finite", Num(*.value))]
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
    #[error("`{what}`[{row}, {col}] = {}: {reason}", Num(*.value))]
    BadElement { what: &'static str, row: usize, col: usize, value: f64, reason: &'static str },
    /// A per-row value of a batch (a vehicle, a friction) was invalid.
    #[error("`{what}`[{row}]: {source}")]
    InRow {
        what: &'static str,
        row: usize,
        #[source]
        source: DynamicsError,
    },
}
