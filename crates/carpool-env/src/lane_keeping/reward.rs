//! The reward: a weighted sum of named terms, each reported per env.

use carpool_dynamics::Real;

use crate::config::RewardConfig;

/// Term names, in output order.
pub const TERM_NAMES: [&str; 5] = ["lateral", "heading", "steer_rate", "progress", "off_lane"];

/// What one step's reward is computed from, for one env (`f64`) or a lane group.
#[derive(Debug, Clone, Copy)]
pub struct StepOutcome<T: Real = f64> {
    /// e_y over half the lane width.
    pub lateral_frac: T,
    /// Heading error, rad.
    pub e_psi_rad: T,
    /// Change of the road-wheel angle over the step, as a fraction of the maximum.
    pub steer_change_frac: T,
    /// Distance gained along the road over the nominal distance of a step.
    pub progress_frac: T,
    /// The episode ended by leaving the lane or by a numerical failure.
    pub failed: T::Mask,
}

impl RewardConfig {
    /// The terms, in [`TERM_NAMES`] order.
    #[inline(always)]
    pub fn terms<T: Real>(&self, o: &StepOutcome<T>) -> [T; 5] {
        [
            -T::splat(self.lateral) * o.lateral_frac * o.lateral_frac,
            -T::splat(self.heading) * o.e_psi_rad * o.e_psi_rad,
            -T::splat(self.steer_rate) * o.steer_change_frac * o.steer_change_frac,
            T::splat(self.progress) * o.progress_frac,
            T::select(o.failed, T::splat(-self.off_lane_penalty), T::splat(0.0)),
        ]
    }
}
