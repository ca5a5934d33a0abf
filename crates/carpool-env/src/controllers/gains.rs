//! Named controller gains, parsed, checked and listed in one place: each controller's gains
//! struct declares its gains once, as a table of (name, bound, field), and
//! [`NamedGains`] turns `(name, value)` pairs into the struct and back.

use super::ControllerError;

/// Named gains: `(name, value)` pairs applied over a controller's defaults.
pub type Gains<'a> = &'a [(&'a str, f64)];

/// The values a gain accepts (all must be finite).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GainBound {
    /// > 0.
    Positive,
    /// >= 0 (0 switches the term off).
    NonNegative,
    /// In (0, 1] (a filter's gain: 1 passes the input as it is).
    Fraction,
    /// A whole number in [`min`, `max`] (a count: a horizon, iterations).
    Whole {
        /// Smallest value accepted.
        min: u32,
        /// Largest value accepted.
        max: u32,
    },
}

impl GainBound {
    fn admits(self, value: f64) -> bool {
        value.is_finite()
            && match self {
                Self::Positive => value > 0.0,
                Self::NonNegative => value >= 0.0,
                Self::Fraction => value > 0.0 && value <= 1.0,
                Self::Whole { min, max } => value.fract() == 0.0 && f64::from(min) <= value && value <= f64::from(max),
            }
    }

    fn reason(self) -> String {
        match self {
            Self::Positive => "must be finite and > 0".to_owned(),
            Self::NonNegative => "must be finite and >= 0".to_owned(),
            Self::Fraction => "must be in (0, 1]".to_owned(),
            Self::Whole { min, max } => format!("must be a whole number in [{min}, {max}]"),
        }
    }
}

/// One gain of the gains struct `G`: its name, its bound, and the field that holds it.
#[derive(Debug)]
pub struct GainSpec<G> {
    /// The name configs, Python and errors use.
    pub name: &'static str,
    /// The values it accepts.
    pub bound: GainBound,
    /// Where it lives in `G`.
    pub field: fn(&mut G) -> &mut f64,
}

/// A controller's gains struct: its defaults (`Default`) and its table of gains.
pub trait NamedGains: Default + Copy + 'static {
    /// The controller's canonical name, for errors.
    const CONTROLLER: &'static str;
    /// Every gain, in listing order.
    const SPECS: &'static [GainSpec<Self>];

    /// The defaults with `pairs` applied in order; the first unknown name or bad value is
    /// the error, naming the controller, the gain and (for a bad value) the value.
    fn from_pairs(pairs: Gains<'_>) -> Result<Self, ControllerError> {
        let mut gains = Self::default();
        for &(name, value) in pairs {
            let Some(spec) = Self::SPECS.iter().find(|s| s.name == name) else {
                return Err(ControllerError::UnknownGain {
                    controller: Self::CONTROLLER,
                    name: name.to_owned(),
                    available: Self::names().join(", "),
                });
            };
            if !spec.bound.admits(value) {
                return Err(ControllerError::InvalidGain {
                    controller: Self::CONTROLLER,
                    name: name.to_owned(),
                    value,
                    reason: spec.bound.reason(),
                });
            }
            *(spec.field)(&mut gains) = value;
        }
        Ok(gains)
    }

    /// Every gain as `(name, value)`, in listing order.
    fn to_pairs(&self) -> Vec<(&'static str, f64)> {
        let mut copy = *self;
        Self::SPECS.iter().map(|s| (s.name, *(s.field)(&mut copy))).collect()
    }

    /// The gain names, in listing order.
    fn names() -> Vec<&'static str> {
        Self::SPECS.iter().map(|s| s.name).collect()
    }
}
