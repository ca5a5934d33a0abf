//! Pure pursuit (Coulter 1992) about the rear axle: the goal is the centreline point a
//! lookahead distance ahead, found from e_y, e_ψ and the previewed curvature (exact arcs
//! between previews) and expressed in the vehicle frame as (x_g, y_g) from the rear axle;
//! the arc through it has curvature κ_pp = 2·y_g / (x_g² + y_g²) and
//!
//! ```text
//! δ = atan(L·κ_pp) + u·K_us·V²·κ_pp
//! ```
//!
//! where the second term (u = 1 by default, 0 for the purely geometric law) adds the
//! understeer of the dynamic vehicle (`docs/equations.md` §4). Lookahead ℓ = max(ℓ_min, t·V).

use super::gains::{GainBound, GainSpec, NamedGains};
use super::{Common, TaskInfo};

/// Pure-pursuit gains.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PurePursuitGains {
    /// Lookahead time t, s (default 0.9).
    pub lookahead_s: f64,
    /// Shortest lookahead, m (default 6).
    pub min_lookahead_m: f64,
    /// Factor u on the understeer correction (default 1).
    pub understeer: f64,
}

impl Default for PurePursuitGains {
    fn default() -> Self {
        Self { lookahead_s: 0.9, min_lookahead_m: 6.0, understeer: 1.0 }
    }
}

impl NamedGains for PurePursuitGains {
    const CONTROLLER: &'static str = "pure_pursuit";
    const SPECS: &'static [GainSpec<Self>] = &[
        GainSpec { name: "lookahead_s", bound: GainBound::NonNegative, field: |g| &mut g.lookahead_s },
        GainSpec { name: "min_lookahead_m", bound: GainBound::Positive, field: |g| &mut g.min_lookahead_m },
        GainSpec { name: "understeer", bound: GainBound::NonNegative, field: |g| &mut g.understeer },
    ];
}

/// Pure-pursuit lane keeping (see the module docs).
#[derive(Debug, Clone)]
pub struct PurePursuit {
    pub(crate) common: Common,
    gains: PurePursuitGains,
}

impl PurePursuit {
    /// For the design vehicle of `info`.
    pub fn new(info: &TaskInfo, gains: PurePursuitGains) -> Self {
        Self { common: Common::new(info), gains }
    }

    /// The gains.
    pub fn gains(&self) -> &PurePursuitGains {
        &self.gains
    }

    /// Road-wheel angle for one observation row, rad.
    #[inline]
    pub fn steer_rad(&self, row: &[f32]) -> f64 {
        let r = &self.common.reader;
        let e = r.errors(row);
        let pv = r.preview(row);
        let v = &self.common.vehicle;
        let vx = e.speed_mps.max(0.0);
        let ld = (self.gains.lookahead_s * vx).max(self.gains.min_lookahead_m);
        let (s, c) = e.e_psi_rad.sin_cos();
        // Rear axle in the road frame; the goal ≈ ℓ ahead of it along the road.
        let (ax, ay) = (-v.lr_m * c, e.e_y_m - v.lr_m * s);
        let (gx, gy, _) = pv.walk((ld + ax).max(0.0));
        let (dx, dy) = (gx - ax, gy - ay);
        // Into the vehicle frame (x forward, y left).
        let xg = c * dx + s * dy;
        let yg = -s * dx + c * dy;
        let d2 = (xg * xg + yg * yg).max(1e-6);
        let kappa = 2.0 * yg / d2;
        (v.wheelbase_m() * kappa).atan() + self.gains.understeer * v.understeer_gradient() * vx * vx * kappa
    }
}
