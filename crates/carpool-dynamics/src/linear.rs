//! The linearized lateral model ẋ = A·x + B·δ with x = (Vy, r) (`docs/equations.md` §4).

use crate::dynamic::{ChassisParts, DynamicState};
use crate::math::sin_cos;
use crate::{DynamicsError, Real, VehicleParams};

/// A and B of the linear lateral model at one longitudinal speed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinearModel {
    /// Speed Vx the model is linearized at, m/s.
    pub vx_mps: f64,
    /// State matrix over (Vy, r), row-major.
    pub a: [[f64; 2]; 2],
    /// Input matrix for δ.
    pub b: [f64; 2],
}

impl LinearModel {
    /// Linearizes at `vx_mps`, which must be finite and > 0.
    pub fn new(p: &VehicleParams, vx_mps: f64) -> Result<Self, DynamicsError> {
        if !(vx_mps.is_finite() && vx_mps > 0.0) {
            return Err(DynamicsError::NotPositive { field: "vx_mps", value: vx_mps });
        }
        let (a, b) = matrices(&ChassisParts::of(p, 1.0), vx_mps);
        Ok(Self { vx_mps, a, b })
    }

    /// Steady-state yaw rate r_ss = Vx·δ/(L + K·Vx²), rad/s.
    pub fn steady_state_yaw_rate(p: &VehicleParams, vx_mps: f64, steer_rad: f64) -> f64 {
        vx_mps * steer_rad / (p.wheelbase_m() + p.understeer_gradient() * vx_mps * vx_mps)
    }

    /// ẋ of the full pose: the lateral states by A·x + B·δ, the pose as in §3.
    #[inline]
    pub fn derivative(&self, steer_rad: f64, s: &DynamicState<f64>) -> DynamicState<f64> {
        derivative(&self.a, &self.b, self.vx_mps, steer_rad, s)
    }
}

/// A and B at `vx_mps` (> 0) from the parts of a vehicle (`friction` unused: the
/// linear model's stiffnesses already include it). Generic so that the derivatives of
/// a step come from the same formulas (`crate::jacobian`).
#[inline(always)]
pub fn matrices<T: Real>(p: &ChassisParts<T>, vx_mps: T) -> ([[T; 2]; 2], [T; 2]) {
    let (m, iz, lf, lr) = (p.mass_kg, p.yaw_inertia_kgm2, p.lf_m, p.lr_m);
    let (cf, cr) = (p.c_alpha_front_n_per_rad, p.c_alpha_rear_n_per_rad);
    let a = [
        [-(cf + cr) / (m * vx_mps), (lr * cr - lf * cf) / (m * vx_mps) - vx_mps],
        [(lr * cr - lf * cf) / (iz * vx_mps), -(lf * lf * cf + lr * lr * cr) / (iz * vx_mps)],
    ];
    let b = [cf / m, lf * cf / iz];
    (a, b)
}

/// ẋ of the full pose under A, B at speed `vx_mps`: the lateral states by A·x + B·δ,
/// the pose as in §3.
#[inline(always)]
pub fn derivative<T: Real>(
    a: &[[T; 2]; 2],
    b: &[T; 2],
    vx_mps: T,
    steer_rad: T,
    s: &DynamicState<T>,
) -> DynamicState<T> {
    let (vy, r) = (s.vy_mps, s.yaw_rate_radps);
    let (sin_psi, cos_psi) = sin_cos(s.yaw_rad);
    DynamicState {
        x_m: vx_mps * cos_psi - vy * sin_psi,
        y_m: vx_mps * sin_psi + vy * cos_psi,
        yaw_rad: r,
        vy_mps: a[0][0] * vy + a[0][1] * r + b[0] * steer_rad,
        yaw_rate_radps: a[1][0] * vy + a[1][1] * r + b[1] * steer_rad,
    }
}
