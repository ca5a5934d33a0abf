//! The MPC's options by name: its horizon and iteration count, the cost weights and the
//! filter gains, parsed and checked by [`NamedGains`] like every controller's gains (so a
//! task's `[controllers.mpc]` table and `make("mpc", env, horizon=30)` go through one
//! path).

use crate::controllers::gains::{GainBound, GainSpec, NamedGains};

/// Default horizon, control steps (1 s at the tasks' 20 Hz).
pub const DEFAULT_HORIZON: u32 = 20;
/// Largest horizon accepted, control steps.
pub const MAX_HORIZON: u32 = 1000;
/// Default iLQR iterations per control step (warm started).
pub const DEFAULT_ITERATIONS: u32 = 1;
/// Largest iteration count accepted per control step.
pub const MAX_ITERATIONS: u32 = 100;

/// The MPC's options (see [`super`] for the formulation). The two counts are whole
/// numbers held as `f64`, as every named gain is; [`MpcGains::horizon_steps`] and
/// [`MpcGains::iteration_count`] read them as counts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MpcGains {
    /// Horizon H, control steps of the task's `dt_s`, in [1, [`MAX_HORIZON`]] (default 20).
    pub horizon: f64,
    /// iLQR iterations per control step, in [1, [`MAX_ITERATIONS`]] (default 1).
    pub iterations: f64,
    /// Weight of e_y² per state, 1/m² (default 0.5: 1.4 m costs 1).
    pub q_e_y: f64,
    /// Weight of (e_ψ − e_ψ,ss)², 1/rad² (default 200: 0.07 rad costs 1).
    pub q_e_psi: f64,
    /// Weight of (δ − δ_ss)², 1/rad² (default 1).
    pub q_steer: f64,
    /// Weight of ((δ_{k+1} − δ_k)/dt)² per step, s²/rad² (default 4: 0.5 rad/s costs 1).
    pub q_steer_rate: f64,
    /// Weight of u², u the control in [−1, 1] (default 1e-4; keeps Q_uu > 0).
    pub r_command: f64,
    /// Factor on the state cost of the last state x_H (default 20).
    pub terminal: f64,
    /// Gain of the held-steer filter, (0, 1]; 1: the observation as it is (default 0.25).
    pub steer_filter: f64,
    /// Gain of the speed filter, (0, 1]; 1: the observation as it is (default 0.2).
    pub speed_filter: f64,
}

impl Default for MpcGains {
    fn default() -> Self {
        Self {
            horizon: f64::from(DEFAULT_HORIZON),
            iterations: f64::from(DEFAULT_ITERATIONS),
            q_e_y: 0.5,
            q_e_psi: 200.0,
            q_steer: 1.0,
            q_steer_rate: 4.0,
            r_command: 1e-4,
            terminal: 20.0,
            steer_filter: 0.25,
            speed_filter: 0.2,
        }
    }
}

impl NamedGains for MpcGains {
    const CONTROLLER: &'static str = "mpc";
    const SPECS: &'static [GainSpec<Self>] = &[
        GainSpec { name: "horizon", bound: GainBound::Whole { min: 1, max: MAX_HORIZON }, field: |g| &mut g.horizon },
        GainSpec {
            name: "iterations",
            bound: GainBound::Whole { min: 1, max: MAX_ITERATIONS },
            field: |g| &mut g.iterations,
        },
        GainSpec { name: "q_e_y", bound: GainBound::Positive, field: |g| &mut g.q_e_y },
        GainSpec { name: "q_e_psi", bound: GainBound::NonNegative, field: |g| &mut g.q_e_psi },
        GainSpec { name: "q_steer", bound: GainBound::NonNegative, field: |g| &mut g.q_steer },
        GainSpec { name: "q_steer_rate", bound: GainBound::NonNegative, field: |g| &mut g.q_steer_rate },
        GainSpec { name: "r_command", bound: GainBound::NonNegative, field: |g| &mut g.r_command },
        GainSpec { name: "terminal", bound: GainBound::Positive, field: |g| &mut g.terminal },
        GainSpec { name: "steer_filter", bound: GainBound::Fraction, field: |g| &mut g.steer_filter },
        GainSpec { name: "speed_filter", bound: GainBound::Fraction, field: |g| &mut g.speed_filter },
    ];
}

impl MpcGains {
    /// The horizon H, control steps.
    pub fn horizon_steps(&self) -> usize {
        self.horizon as usize
    }

    /// iLQR iterations per control step.
    pub fn iteration_count(&self) -> usize {
        self.iterations as usize
    }
}
