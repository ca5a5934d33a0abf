//! The kinematic bicycle model with front and rear steering (`docs/equations.md` §1).

use crate::integrate::OdeState;
use crate::math::{atan, sin_cos, tan};
use crate::{Real, VehicleParams};

/// Pose of the CG: the kinematic model's state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct KinematicState<T> {
    /// Inertial X of the CG, m.
    pub x_m: T,
    /// Inertial Y of the CG, m.
    pub y_m: T,
    /// Heading ψ from the X axis, counter-clockwise positive, rad.
    pub yaw_rad: T,
}

impl<T: Real> OdeState<T> for KinematicState<T> {
    #[inline(always)]
    fn add_scaled(self, d: Self, h: T) -> Self {
        Self { x_m: self.x_m + h * d.x_m, y_m: self.y_m + h * d.y_m, yaw_rad: self.yaw_rad + h * d.yaw_rad }
    }
}

/// Speed and steering held constant over a step, with the terms that follow from them.
#[derive(Debug, Clone, Copy)]
pub struct KinematicInput<T> {
    speed_mps: T,
    cos_beta: T,
    sin_beta: T,
    yaw_rate_radps: T,
}

impl<T: Real> KinematicInput<T> {
    /// Speed V at the CG (m/s), front and rear road-wheel angles δf, δr (rad).
    #[inline(always)]
    pub fn new(lf_m: T, lr_m: T, speed_mps: T, steer_front_rad: T, steer_rear_rad: T) -> Self {
        let one = T::splat(1.0);
        let (tf, tr) = (tan(steer_front_rad), tan(steer_rear_rad));
        let inv_l = one / (lf_m + lr_m);
        // tan β = (lf·tan δr + lr·tan δf)/L; cos β = 1/√(1+tan²β) (β ∈ (−π/2, π/2)).
        let tan_beta = (lf_m * tr + lr_m * tf) * inv_l;
        let cos_beta = one / (one + tan_beta * tan_beta).sqrt();
        Self {
            speed_mps,
            cos_beta,
            sin_beta: tan_beta * cos_beta,
            yaw_rate_radps: speed_mps * cos_beta * (tf - tr) * inv_l,
        }
    }

    /// Yaw rate ψ̇ = V·cos β·(tan δf − tan δr)/L, rad/s.
    pub fn yaw_rate_radps(&self) -> T {
        self.yaw_rate_radps
    }
}

/// Slip angle β = atan((lf·tan δr + lr·tan δf)/L), rad.
pub fn slip_angle(p: &VehicleParams, steer_front_rad: f64, steer_rear_rad: f64) -> f64 {
    atan((p.lf_m * tan(steer_rear_rad) + p.lr_m * tan(steer_front_rad)) / p.wheelbase_m())
}

/// Path radius R = L / (cos β·(tan δf − tan δr)) of constant steering, m (signed: > 0 left).
pub fn turn_radius_m(p: &VehicleParams, steer_front_rad: f64, steer_rear_rad: f64) -> f64 {
    let u = KinematicInput::new(p.lf_m, p.lr_m, 1.0, steer_front_rad, steer_rear_rad);
    1.0 / u.yaw_rate_radps
}

/// ẋ of the kinematic model.
#[inline(always)]
pub fn derivative<T: Real>(u: &KinematicInput<T>, s: &KinematicState<T>) -> KinematicState<T> {
    let (sin_psi, cos_psi) = sin_cos(s.yaw_rad);
    // cos(ψ+β), sin(ψ+β) by the angle-sum identities: no second sin/cos.
    let c = cos_psi * u.cos_beta - sin_psi * u.sin_beta;
    let sn = sin_psi * u.cos_beta + cos_psi * u.sin_beta;
    KinematicState { x_m: u.speed_mps * c, y_m: u.speed_mps * sn, yaw_rad: u.yaw_rate_radps }
}
