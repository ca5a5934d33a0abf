//! Lateral tire models of a whole axle: the source's linear tire, and the Fiala brush
//! model with a friction limit (`docs/equations.md` §6).
//!
//! Both are written over [`Real`] with the sign convention of the dynamic model: a
//! positive slip angle α gives a positive lateral force. The Fiala force is written
//! in terms of t = tan α, so the dynamic model needs no `atan` to evaluate it:
//!
//! ```text
//! z  = |t|·Cα / (3·μ·Fz)                      (1 at the full-sliding slip angle)
//! Fy = μ·Fz·(1 − (1 − min(z, 1))³)·sign(t)
//! ```
//!
//! which is Fiala's cubic `Cα·t − Cα²/(3μFz)·|t|·t + Cα³/(27μ²Fz²)·t³` below the sliding
//! angle and `μ·Fz·sign(t)` beyond it, in a form that is branch-free and exact at and
//! beyond the limit.

use crate::{DynamicsError, Real, VehicleParams};

/// Gravitational acceleration g used for the static axle loads, m/s².
pub const GRAVITY_MPS2: f64 = 9.81;

/// Which lateral tire model the axles use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "lowercase"))]
pub enum TireModel {
    /// Fy = Cα·α at any slip: no grip limit (the source's model; default).
    #[default]
    Linear,
    /// The Fiala brush model: slope Cα at α = 0, saturating at μ·Fz.
    Fiala,
}

impl TireModel {
    /// Every tire name, as the configs and Python spell them.
    pub const NAMES: [&'static str; 2] = ["linear", "fiala"];

    /// Parses `"linear"` or `"fiala"`.
    pub fn from_name(name: &str) -> Result<Self, DynamicsError> {
        match name {
            "linear" => Ok(Self::Linear),
            "fiala" => Ok(Self::Fiala),
            _ => Err(DynamicsError::UnknownName {
                kind: "tire",
                name: name.to_owned(),
                expected: Self::NAMES.join(", "),
            }),
        }
    }

    /// The name configs use.
    pub fn name(self) -> &'static str {
        match self {
            Self::Linear => "linear",
            Self::Fiala => "fiala",
        }
    }

    /// Whether the model has a grip limit (then `friction` is the coefficient μ; for the
    /// linear tire it is a factor on both cornering stiffnesses).
    pub fn saturates(self) -> bool {
        self == Self::Fiala
    }
}

/// Smallest friction accepted (μ, or the linear tire's stiffness factor): 0.01, below
/// polished ice (≈ 0.05). Far smaller values make μ·Fz underflow and the Fiala force NaN.
pub const MIN_FRICTION: f64 = 0.01;
/// Largest friction accepted: 10, far above racing slicks (≈ 1.7).
pub const MAX_FRICTION: f64 = 10.0;

/// Checks a friction coefficient μ (or, for the linear tire, the stiffness factor): finite
/// and in [[`MIN_FRICTION`], [`MAX_FRICTION`]].
pub fn validate_friction(friction: f64) -> Result<(), DynamicsError> {
    if !(friction.is_finite() && friction > 0.0) {
        return Err(DynamicsError::NotPositive { field: "friction", value: friction });
    }
    if !(MIN_FRICTION..=MAX_FRICTION).contains(&friction) {
        return Err(DynamicsError::Range {
            field: "friction",
            value: friction,
            min: MIN_FRICTION,
            max: MAX_FRICTION,
            unit: "",
        });
    }
    Ok(())
}

/// Static normal loads of the front and rear axles, N: `m·g·lr/L` and `m·g·lf/L` (no
/// load transfer).
pub fn static_axle_loads_n(p: &VehicleParams) -> (f64, f64) {
    let weight = p.mass_kg * GRAVITY_MPS2;
    let l = p.wheelbase_m();
    (weight * p.lr_m / l, weight * p.lf_m / l)
}

/// One axle's Fiala constants, precomputed so that a force costs no division.
#[derive(Debug, Clone, Copy)]
pub struct FialaAxle<T> {
    /// μ·Fz, the largest lateral force of the axle, N.
    pub grip_n: T,
    /// Cα / (3·μ·Fz): 1 / tan of the full-sliding slip angle.
    pub inv_slide_tan: T,
}

impl FialaAxle<f64> {
    /// From the axle's cornering stiffness (N/rad), normal load (N) and μ.
    pub fn new(c_alpha_n_per_rad: f64, normal_load_n: f64, friction: f64) -> Self {
        let grip_n = friction * normal_load_n;
        Self { grip_n, inv_slide_tan: c_alpha_n_per_rad / (3.0 * grip_n) }
    }
}

impl<T: Real> FialaAxle<T> {
    /// The lateral force at tan α = `num / den` (`den` may be ≤ 0: |α| ≥ 90°, sliding),
    /// with the sign of `num` (which is the sign of α), N.
    #[inline(always)]
    pub fn force_at_ratio(&self, num: T, den: T) -> T {
        let zero = T::splat(0.0);
        let one = T::splat(1.0);
        let z = (num / den).abs() * self.inv_slide_tan;
        // Remaining grip fraction w = 1 − min(z, 1); none when |α| ≥ 90°.
        let w = T::select(den.gt(zero), (one - z).max(zero), zero);
        let magnitude = self.grip_n * (one - w * w * w);
        T::select(num.lt(zero), -magnitude, magnitude)
    }

    /// The lateral force at tan α = `t`, N.
    #[inline(always)]
    pub fn force(&self, t: T) -> T {
        let zero = T::splat(0.0);
        let one = T::splat(1.0);
        let w = (one - t.abs() * self.inv_slide_tan).max(zero);
        let magnitude = self.grip_n * (one - w * w * w);
        T::select(t.lt(zero), -magnitude, magnitude)
    }

    /// |Fy| / (μ·Fz) at tan α = `t`: 1 when the axle slides.
    #[inline(always)]
    pub fn utilization(&self, t: T) -> T {
        self.force(t).abs() / self.grip_n
    }
}

/// The Fiala lateral force of an axle at slip angle `alpha_rad`, N (for plotting and
/// tests; |α| ≥ π/2 slides).
pub fn fiala_force_n(alpha_rad: f64, c_alpha_n_per_rad: f64, normal_load_n: f64, friction: f64) -> f64 {
    let axle = FialaAxle::new(c_alpha_n_per_rad, normal_load_n, friction);
    let (sin, cos) = alpha_rad.sin_cos();
    axle.force_at_ratio(sin, cos)
}

/// The lateral force of `tire` at slip angle `alpha_rad`, N. For the linear tire
/// `friction` scales the stiffness (its meaning there) and the load is unused.
pub fn lateral_force_n(
    tire: TireModel,
    alpha_rad: f64,
    c_alpha_n_per_rad: f64,
    normal_load_n: f64,
    friction: f64,
) -> f64 {
    match tire {
        TireModel::Linear => friction * c_alpha_n_per_rad * alpha_rad,
        TireModel::Fiala => fiala_force_n(alpha_rad, c_alpha_n_per_rad, normal_load_n, friction),
    }
}

/// tan of the slip angle at which a Fiala axle starts to slide fully: 3·μ·Fz / Cα.
pub fn fiala_sliding_tan(c_alpha_n_per_rad: f64, normal_load_n: f64, friction: f64) -> f64 {
    3.0 * friction * normal_load_n / c_alpha_n_per_rad
}
