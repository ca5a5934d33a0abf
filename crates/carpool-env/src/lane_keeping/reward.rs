//! The reward: a weighted sum of named terms, each reported per env.

use crate::config::RewardConfig;

/// Term names, in output order.
pub const TERM_NAMES: [&str; 5] = ["lateral", "heading", "steer_rate", "progress", "off_lane"];

/// What one step's reward is computed from.
#[derive(Debug, Clone, Copy)]
pub struct StepOutcome {
    /// e_y over half the lane width.
    pub lateral_frac: f64,
    /// Heading error, rad.
    pub e_psi_rad: f64,
    /// Change of the road-wheel angle over the step, as a fraction of the maximum.
    pub steer_change_frac: f64,
    /// Distance gained along the road over the nominal distance of a step.
    pub progress_frac: f64,
    /// The episode ended by leaving the lane or by a numerical failure.
    pub failed: bool,
}

impl RewardConfig {
    /// The terms, in [`TERM_NAMES`] order.
    #[inline]
    pub fn terms(&self, o: &StepOutcome) -> [f64; 5] {
        [
            -self.lateral * o.lateral_frac * o.lateral_frac,
            -self.heading * o.e_psi_rad * o.e_psi_rad,
            -self.steer_rate * o.steer_change_frac * o.steer_change_frac,
            self.progress * o.progress_frac,
            if o.failed { -self.off_lane_penalty } else { 0.0 },
        ]
    }
}
