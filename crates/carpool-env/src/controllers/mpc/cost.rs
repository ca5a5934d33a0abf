//! The MPC's cost: quadratic in residuals that are linear in (x, u) but for the clips, so
//! that its Gauss–Newton Hessian is exact where they do not act. Over the states
//! x_1 … x_H,
//!
//! ```text
//! q_e_y·e_y² + q_e_psi·(e_ψ − e_ψ,ss)² + q_steer·(δ − δ_ss)²      (× terminal at x_H)
//! ```
//!
//! and per control q_steer_rate·((δ_{k+1} − δ_k)/dt)² + r_command·u², with δ_ss and
//! e_ψ,ss the linear model's steady-state steer and sideslip heading on the curvature at
//! the state (the references of LQR's feed-forward, `docs/equations.md` §4:
//! [`steady_state_steer_rad`], [`steady_state_heading_error_rad`]).

use carpool_dynamics::{F64x8, LANES, Real, VehicleParams};

use super::gains::MpcGains;
use super::model::{NX, State};
use crate::controllers::{steady_state_heading_error_rad, steady_state_steer_rad};

/// The weights of the cost.
#[derive(Debug, Clone, Copy)]
pub(super) struct Weights {
    q_e_y: F64x8,
    q_e_psi: F64x8,
    q_steer: F64x8,
    q_rate: F64x8,
    r_command: F64x8,
    /// The terminal factor.
    pub terminal: f64,
}

impl Weights {
    pub fn new(g: &MpcGains) -> Self {
        let s = F64x8::splat;
        Self {
            q_e_y: s(g.q_e_y),
            q_e_psi: s(g.q_e_psi),
            q_steer: s(g.q_steer),
            q_rate: s(g.q_steer_rate),
            r_command: s(g.r_command),
            terminal: g.terminal,
        }
    }
}

/// A lane group's steady-state references per unit curvature: δ_ss/κ and e_ψ,ss/κ, rad·m.
#[derive(Debug, Clone, Copy)]
pub(super) struct References {
    steer: F64x8,
    heading: F64x8,
}

impl References {
    /// At each lane's speed `vx`, for `vehicle` (the model's: nominal stiffnesses).
    pub fn new(vehicle: &VehicleParams, vx: F64x8) -> Self {
        let mut r = Self { steer: vx, heading: vx };
        for l in 0..LANES {
            r.steer.set_lane(l, steady_state_steer_rad(vehicle, vx.lane(l), 1.0));
            r.heading.set_lane(l, steady_state_heading_error_rad(vehicle, vx.lane(l), 1.0));
        }
        r
    }

    /// The steady-state steer on curvature `kappa`, rad.
    #[inline(always)]
    pub fn steer(&self, kappa: F64x8) -> F64x8 {
        self.steer * kappa
    }
}

/// The state cost's residual weights and its gradient: l = Σ w_i·r_i², r linear in x.
#[derive(Debug, Clone, Copy)]
pub(super) struct StateTerms {
    /// ∂l/∂x.
    pub lx: State,
    /// The diagonal of ∂²l/∂x² (e_y, e_ψ, Vy, r, δ).
    pub lxx: State,
}

impl Weights {
    /// The state cost of `x` on curvature `kappa`, times `factor`.
    #[inline(always)]
    pub fn state(&self, refs: &References, x: &State, kappa: F64x8, factor: f64) -> F64x8 {
        let (e_psi, steer) = (x[1] - refs.heading * kappa, x[4] - refs.steer * kappa);
        let c = self.q_e_y * x[0] * x[0] + self.q_e_psi * e_psi * e_psi + self.q_steer * steer * steer;
        if factor == 1.0 { c } else { c * F64x8::splat(factor) }
    }

    /// The control cost of `u` with steering rate `rate` (rad/s).
    #[inline(always)]
    pub fn control(&self, u: F64x8, rate: F64x8) -> F64x8 {
        self.q_rate * rate * rate + self.r_command * u * u
    }

    /// The gradient and (diagonal) Hessian of [`Weights::state`].
    #[inline(always)]
    pub fn state_terms(&self, refs: &References, x: &State, kappa: F64x8, factor: f64) -> StateTerms {
        let two = F64x8::splat(2.0 * factor);
        let zero = F64x8::splat(0.0);
        let (w_y, w_psi, w_steer) = (two * self.q_e_y, two * self.q_e_psi, two * self.q_steer);
        StateTerms {
            lx: [w_y * x[0], w_psi * (x[1] - refs.heading * kappa), zero, zero, w_steer * (x[4] - refs.steer * kappa)],
            lxx: [w_y, w_psi, zero, zero, w_steer],
        }
    }

    /// The control cost's terms for control `u` at rate `rate` with ∂rate/∂δ `drd` and
    /// ∂rate/∂u `dru` (Gauss–Newton): (l_u, l_uu, l_uδ, l_δ, l_δδ).
    #[inline(always)]
    pub fn control_terms(&self, u: F64x8, rate: F64x8, drd: F64x8, dru: F64x8) -> [F64x8; 5] {
        let two_q = F64x8::splat(2.0) * self.q_rate;
        let two_r = F64x8::splat(2.0) * self.r_command;
        [
            two_q * rate * dru + two_r * u,
            two_q * dru * dru + two_r,
            two_q * dru * drd,
            two_q * rate * drd,
            two_q * drd * drd,
        ]
    }
}

const _: () = assert!(NX == 5);
