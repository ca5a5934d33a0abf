//! The Stanley law (Hoffmann, Tomlin, Montemerlo, Thrun, ACC 2007) on the front axle:
//!
//! ```text
//! δ = −(e_ψ − θ_f) − atan(k·e_f / (k_soft + V)) + k_yaw·(V·κ − r) + δ_slip
//! ```
//!
//! with e_f the signed lateral offset of the front axle from the road and θ_f the road's
//! heading change from the CG's projection to the front axle's (both from e_y, e_ψ and the
//! previewed curvature). Heading the wheels along the road at the front axle is the
//! kinematic steady state (δ = L·κ); the dynamic vehicle also needs the front tyres' slip
//! angle, δ_slip = m·V²·κ·lr / (L·Cf), fed forward.

use super::gains::{GainBound, GainSpec, NamedGains};
use super::{Common, TaskInfo};

/// Stanley gains.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StanleyGains {
    /// Cross-track gain k, 1/s (default 2.5).
    pub k: f64,
    /// Softening speed, m/s (default 1).
    pub k_soft: f64,
    /// Yaw-rate damping, s (default 0.1).
    pub k_yaw: f64,
    /// Factor on the front-slip feed-forward (default 1; 0: kinematic Stanley).
    pub slip_feedforward: f64,
}

impl Default for StanleyGains {
    fn default() -> Self {
        Self { k: 2.5, k_soft: 1.0, k_yaw: 0.1, slip_feedforward: 1.0 }
    }
}

impl NamedGains for StanleyGains {
    const CONTROLLER: &'static str = "stanley";
    const SPECS: &'static [GainSpec<Self>] = &[
        GainSpec { name: "k", bound: GainBound::Positive, field: |g| &mut g.k },
        GainSpec { name: "k_soft", bound: GainBound::Positive, field: |g| &mut g.k_soft },
        GainSpec { name: "k_yaw", bound: GainBound::NonNegative, field: |g| &mut g.k_yaw },
        GainSpec { name: "slip_feedforward", bound: GainBound::NonNegative, field: |g| &mut g.slip_feedforward },
    ];
}

/// Stanley lane keeping (see the module docs).
#[derive(Debug, Clone)]
pub struct Stanley {
    pub(crate) common: Common,
    gains: StanleyGains,
}

impl Stanley {
    /// For the design vehicle of `info`.
    pub fn new(info: &TaskInfo, gains: StanleyGains) -> Self {
        Self { common: Common::new(info), gains }
    }

    /// The gains.
    pub fn gains(&self) -> &StanleyGains {
        &self.gains
    }

    /// Road-wheel angle for one observation row, rad.
    #[inline]
    pub fn steer_rad(&self, row: &[f32]) -> f64 {
        let r = &self.common.reader;
        let e = r.errors(row);
        let pv = r.preview(row);
        let v = &self.common.vehicle;
        let g = &self.gains;
        let vx = e.speed_mps.max(0.0);
        // The front axle in the road frame at the CG's projection.
        let (s, c) = e.e_psi_rad.sin_cos();
        let (fx, fy) = (v.lf_m * c, e.e_y_m + v.lf_m * s);
        // The road point abreast of it (x ≈ fx) and the offset along the road's normal there.
        let (rx, ry, th) = pv.walk(fx);
        let (st, ct) = th.sin_cos();
        let e_f = -(fx - rx) * st + (fy - ry) * ct;
        let kappa = pv.curvature_at(fx);
        let heading = -super::super::road::wrap_angle(e.e_psi_rad - th);
        let cross = -(g.k * e_f).atan2(g.k_soft + vx);
        let yaw = g.k_yaw * (vx * kappa - e.yaw_rate_radps);
        let slip =
            g.slip_feedforward * v.mass_kg * vx * vx * kappa * v.lr_m / (v.wheelbase_m() * v.c_alpha_front_n_per_rad);
        heading + cross + yaw + slip
    }
}
