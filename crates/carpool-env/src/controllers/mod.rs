//! Classical lateral controllers of the lane-keeping task: reference policies that read
//! the same observations as a learned policy and write the same actions.
//!
//! * [`Stanley`]: the Stanley law (Hoffmann et al. 2007) on the front-axle errors, with a
//!   front-slip curvature feed-forward and yaw-rate damping.
//! * [`PurePursuit`]: geometric pursuit of a point on the road ahead (found from e_y, e_ψ
//!   and the previewed curvature), about the rear axle, with an understeer correction.
//! * [`Lqr`]: LQR on the 4-state road-error model (Rajamani, *Vehicle Dynamics and
//!   Control*, ch. 3) built from the linear model of `docs/equations.md` §4, discretized at the
//!   task's control period and solved by Riccati iteration at construction, gain-scheduled
//!   by speed, with the steady-state curvature feed-forward.
//! * [`Mpc`]: nonlinear MPC by iLQR on the task's own model at its nominal parameters,
//!   warm started per env.
//!
//! The first three are pure functions of one observation row (SI units recovered from the
//! layout's scales when the task normalizes observations): [`Controller::act`] maps an
//! N × obs_dim batch to an N × action_dim batch without allocating. [`Mpc`] keeps a plan
//! per env between calls (its own type, [`Mpc::act`] on `&mut self`). The action is
//! δ / max steer of the design vehicle, clipped to [−1, 1]; a second (acceleration)
//! component is 0.

mod gains;
mod lqr;
pub mod mpc;
mod pure_pursuit;
mod stanley;

use std::collections::BTreeMap;

use carpool_dynamics::VehicleParams;

use crate::LaneKeeping;
use crate::lane_keeping::observation::{E_PSI, E_Y, FIRST_PREVIEW, SPEED, STEER, VY, YAW_RATE};
use crate::lane_keeping::vehicle_block::PeriodIntegrator;
use crate::randomization::Nominal;

pub use gains::{GainBound, GainSpec, Gains, NamedGains};
pub use lqr::{Lqr, LqrGains, discretize, solve_dare};
pub use mpc::{Mpc, MpcChunk, MpcGains, MpcPass, MpcPlan, MpcPrediction};
pub use pure_pursuit::{PurePursuit, PurePursuitGains};
pub use stanley::{Stanley, StanleyGains};

/// Why a controller could not be built or run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ControllerError {
    /// No controller of that name.
    #[error("unknown controller {name:?}; available: {available}")]
    UnknownController { name: String, available: String },
    /// A gain name the controller does not have.
    #[error("controller {controller}: unknown gain {name:?}; available: {available}")]
    UnknownGain { controller: &'static str, name: String, available: String },
    /// A gain value out of range.
    #[error("controller {controller}: invalid gain `{name}` = {value}: {reason}")]
    InvalidGain { controller: &'static str, name: String, value: f64, reason: String },
    /// Batch arrays of inconsistent sizes.
    #[error("controller: {what} has {got} values, expected {expected}")]
    Shape { what: &'static str, got: usize, expected: usize },
    /// The Riccati iteration did not converge (the gains make the problem ill-posed).
    #[error("controller lqr: the Riccati iteration did not converge at speed {speed_mps} m/s")]
    NoConvergence { speed_mps: f64 },
    /// A controller that keeps state between calls asked of [`Controller`].
    #[error("controller {name} keeps a plan per env between calls: build it as carpool_env::controllers::Mpc")]
    Stateful { name: &'static str },
}

/// The stateless controllers' names: the [`Controller`]s.
pub const CONTROLLER_NAMES: [&str; 3] = ["stanley", "pure_pursuit", "lqr"];

/// Every controller's name, [`ControllerKind::from_name`]'s and a task's
/// `[controllers.<name>]`'s: the [`Controller`]s and `mpc` ([`Mpc`]).
pub const BASELINE_NAMES: [&str; 4] = ["stanley", "pure_pursuit", "lqr", "mpc"];

/// Which controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControllerKind {
    /// [`Stanley`].
    Stanley,
    /// [`PurePursuit`].
    PurePursuit,
    /// [`Lqr`].
    Lqr,
    /// [`Mpc`] (not a [`Controller`]: it keeps state).
    Mpc,
}

impl ControllerKind {
    /// By name: `stanley`, `pure_pursuit` (or `pure-pursuit`, `purepursuit`), `lqr`, `mpc`.
    pub fn from_name(name: &str) -> Result<Self, ControllerError> {
        match name.trim().to_ascii_lowercase().replace('-', "_").as_str() {
            "stanley" => Ok(Self::Stanley),
            "pure_pursuit" | "purepursuit" | "pp" => Ok(Self::PurePursuit),
            "lqr" => Ok(Self::Lqr),
            "mpc" => Ok(Self::Mpc),
            _ => {
                Err(ControllerError::UnknownController { name: name.to_owned(), available: BASELINE_NAMES.join(", ") })
            }
        }
    }

    /// The canonical name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Stanley => "stanley",
            Self::PurePursuit => "pure_pursuit",
            Self::Lqr => "lqr",
            Self::Mpc => "mpc",
        }
    }

    /// Checks `gains` against this controller's gain table (names and bounds) without a
    /// task to design for.
    pub fn check_gains(self, gains: Gains<'_>) -> Result<(), ControllerError> {
        match self {
            Self::Stanley => StanleyGains::from_pairs(gains).map(drop),
            Self::PurePursuit => PurePursuitGains::from_pairs(gains).map(drop),
            Self::Lqr => LqrGains::from_pairs(gains).map(drop),
            Self::Mpc => MpcGains::from_pairs(gains).map(drop),
        }
    }
}

/// What a controller knows of the task: how to read an observation row and what vehicle
/// it is designed for.
#[derive(Debug, Clone)]
pub struct TaskInfo {
    /// Multiplier from SI units to the observation (1/scale when normalized, else 1).
    pub obs_gain: Vec<f64>,
    /// Distances of the curvature previews, m, in observation order.
    pub preview_m: Vec<f64>,
    /// Action components (1: steer; 2: steer, acceleration).
    pub action_dim: usize,
    /// Control period, s.
    pub dt_s: f64,
    /// Nominal speed, m/s.
    pub speed_mps: f64,
    /// The vehicle the controller is designed for (nominal: the task's vehicle).
    pub vehicle: VehicleParams,
    /// Gains tuned for the task, per canonical controller name (the task's
    /// `[controllers.<name>]`), applied before the gains a controller is made with.
    pub tuned_gains: BTreeMap<String, BTreeMap<String, f64>>,
    /// The task's nominal episode (friction, actuator lag; its vehicle is the task's,
    /// [`TaskInfo::vehicle`] the design vehicle): what a model of the task starts from.
    pub nominal: Nominal,
    /// How the task integrates a control period (integrator, sub-steps, blend, tire).
    pub period: PeriodIntegrator,
    /// The actuator's steering rate limit per period, rad (0: none).
    pub rate_limit_rad_per_period: f64,
}

impl TaskInfo {
    /// The gains controller `name` is made with: the task's tuned ones
    /// ([`TaskInfo::tuned_gains`]), then `gains` (a later pair of a name wins).
    pub fn gains_for<'a>(&'a self, name: &str, gains: Gains<'a>) -> Vec<(&'a str, f64)> {
        let tuned = self.tuned_gains.get(name);
        tuned.into_iter().flatten().map(|(k, v)| (k.as_str(), *v)).chain(gains.iter().copied()).collect()
    }

    /// From a task: its layout, control period, nominal speed and nominal vehicle.
    pub fn from_task(task: &LaneKeeping) -> Result<Self, crate::EnvError> {
        let layout = task.layout();
        let name = &task.config().vehicle;
        let vehicle =
            carpool_dynamics::preset::load(name).map_err(|e| crate::EnvError::preset("task", "vehicle", name, e))?;
        Ok(Self {
            obs_gain: layout.out_gain.clone(),
            preview_m: layout.preview_m.clone(),
            action_dim: if task.config().action.longitudinal { 2 } else { 1 },
            dt_s: task.config().dt_s,
            speed_mps: task.config().speed_mps,
            vehicle,
            tuned_gains: task.config().controllers.clone(),
            nominal: task.nominal().clone(),
            period: *task.period(),
            rate_limit_rad_per_period: task.rate_limit_rad_per_period(),
        })
    }

    /// The same task, with the controller designed for another vehicle.
    pub fn with_vehicle(mut self, vehicle: VehicleParams) -> Self {
        self.vehicle = vehicle;
        self
    }

    /// Observation length.
    pub fn obs_dim(&self) -> usize {
        self.obs_gain.len()
    }
}

/// Reads one observation row in SI units.
#[derive(Debug, Clone)]
pub(crate) struct ObsReader {
    inv_gain: Vec<f64>,
    /// (distance, observation index), sorted by distance.
    preview: Vec<(f64, usize)>,
}

/// One observation row in SI units (the curvature previews are read on demand).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Errors {
    pub e_y_m: f64,
    pub e_psi_rad: f64,
    pub vy_mps: f64,
    pub yaw_rate_radps: f64,
    pub steer_rad: f64,
    pub speed_mps: f64,
}

/// The road ahead as pieces of constant curvature: `(start distance, curvature)`, sorted.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Preview {
    pieces: [(f64, f64); Preview::MAX],
    len: usize,
}

impl Preview {
    const MAX: usize = 16;

    /// Curvature at distance `d_m` ahead of the projection (that of the last preview at or
    /// before it; before the first, the first), 1/m; 0 without previews.
    pub fn curvature_at(&self, d_m: f64) -> f64 {
        let mut k = if self.len > 0 { self.pieces[0].1 } else { 0.0 };
        for &(d, kk) in &self.pieces[..self.len] {
            if d <= d_m {
                k = kk;
            } else {
                break;
            }
        }
        k
    }

    /// Mean curvature over [0, d_m] ahead, 1/m.
    pub fn mean_curvature(&self, d_m: f64) -> f64 {
        if d_m <= 0.0 {
            return self.curvature_at(0.0);
        }
        // ∫κ over [0, d] of the piecewise-constant profile, without trigonometry.
        let mut theta = 0.0;
        let mut at = 0.0;
        for j in 0..self.len {
            let end = if j + 1 < self.len { self.pieces[j + 1].0.min(d_m) } else { d_m };
            if end > at {
                theta += self.pieces[j].1 * (end - at);
                at = end;
            }
            if at >= d_m {
                break;
            }
        }
        if at < d_m {
            theta += self.curvature_at(at) * (d_m - at);
        }
        theta / d_m
    }

    /// The centreline point `d_m` ahead of the projection, in the road frame there
    /// (x along the road, y to the left): `(x, y, heading)`, along exact arcs.
    pub fn walk(&self, d_m: f64) -> (f64, f64, f64) {
        let (mut x, mut y, mut th) = (0.0, 0.0, 0.0);
        let mut at = 0.0;
        let d_m = d_m.max(0.0);
        let mut i = 0;
        while at < d_m {
            let k = self.curvature_at(at);
            // The next preview start beyond `at`.
            while i < self.len && self.pieces[i].0 <= at {
                i += 1;
            }
            let end = if i < self.len { self.pieces[i].0.min(d_m) } else { d_m };
            let l = end - at;
            let (dx, dy) = arc(th, k, l);
            x += dx;
            y += dy;
            th += k * l;
            at = end;
        }
        (x, y, th)
    }
}

/// Displacement along an arc of curvature `k` and length `l` from heading `th`.
#[inline]
fn arc(th: f64, k: f64, l: f64) -> (f64, f64) {
    let a = k * l;
    // sin(a)/a and (1 − cos a)/a, stable near 0.
    let (sa, ca) = if a.abs() < 1e-4 { (1.0 - a * a / 6.0, a / 2.0) } else { (a.sin() / a, (1.0 - a.cos()) / a) };
    let (s, c) = th.sin_cos();
    (l * (c * sa - s * ca), l * (s * sa + c * ca))
}

impl ObsReader {
    pub fn new(info: &TaskInfo) -> Self {
        let inv_gain = info.obs_gain.iter().map(|g| 1.0 / g).collect();
        let mut preview: Vec<(f64, usize)> =
            info.preview_m.iter().enumerate().map(|(k, d)| (*d, FIRST_PREVIEW + k)).take(Preview::MAX).collect();
        preview.sort_by(|a, b| a.0.total_cmp(&b.0));
        Self { inv_gain, preview }
    }

    #[inline]
    fn get(&self, row: &[f32], k: usize) -> f64 {
        let v = f64::from(row[k]) * self.inv_gain[k];
        if v.is_finite() { v } else { 0.0 }
    }

    #[inline]
    pub fn errors(&self, row: &[f32]) -> Errors {
        Errors {
            e_y_m: self.get(row, E_Y),
            e_psi_rad: self.get(row, E_PSI),
            vy_mps: self.get(row, VY),
            yaw_rate_radps: self.get(row, YAW_RATE),
            steer_rad: self.get(row, STEER),
            speed_mps: self.get(row, SPEED),
        }
    }

    #[inline]
    pub fn preview(&self, row: &[f32]) -> Preview {
        let mut p = Preview { pieces: [(0.0, 0.0); Preview::MAX], len: self.preview.len() };
        for (j, &(d, k)) in self.preview.iter().enumerate() {
            p.pieces[j] = (d, self.get(row, k));
        }
        p
    }
}

/// One of the controllers, ready to run on observation batches of its task.
#[derive(Debug, Clone)]
pub enum Controller {
    /// [`Stanley`].
    Stanley(Stanley),
    /// [`PurePursuit`].
    PurePursuit(PurePursuit),
    /// [`Lqr`].
    Lqr(Lqr),
}

impl Controller {
    /// Builds `kind` for the task described by `info`: the controller's defaults, then the
    /// task's tuned gains ([`TaskInfo::tuned_gains`]), then `gains`.
    pub fn new(kind: ControllerKind, info: &TaskInfo, gains: Gains<'_>) -> Result<Self, ControllerError> {
        let merged = info.gains_for(kind.name(), gains);
        let gains = merged.as_slice();
        Ok(match kind {
            ControllerKind::Stanley => Self::Stanley(Stanley::new(info, StanleyGains::from_pairs(gains)?)),
            ControllerKind::PurePursuit => {
                Self::PurePursuit(PurePursuit::new(info, PurePursuitGains::from_pairs(gains)?))
            }
            ControllerKind::Lqr => Self::Lqr(Lqr::new(info, LqrGains::from_pairs(gains)?)?),
            ControllerKind::Mpc => return Err(ControllerError::Stateful { name: kind.name() }),
        })
    }

    /// By name (see [`ControllerKind::from_name`]).
    pub fn by_name(name: &str, info: &TaskInfo, gains: Gains<'_>) -> Result<Self, ControllerError> {
        Self::new(ControllerKind::from_name(name)?, info, gains)
    }

    /// The gains in use, as `(name, value)` in listing order.
    pub fn gains(&self) -> Vec<(&'static str, f64)> {
        match self {
            Self::Stanley(c) => c.gains().to_pairs(),
            Self::PurePursuit(c) => c.gains().to_pairs(),
            Self::Lqr(c) => c.gains().to_pairs(),
        }
    }

    /// Which controller this is.
    pub fn kind(&self) -> ControllerKind {
        match self {
            Self::Stanley(_) => ControllerKind::Stanley,
            Self::PurePursuit(_) => ControllerKind::PurePursuit,
            Self::Lqr(_) => ControllerKind::Lqr,
        }
    }

    fn common(&self) -> &Common {
        match self {
            Self::Stanley(c) => &c.common,
            Self::PurePursuit(c) => &c.common,
            Self::Lqr(c) => &c.common,
        }
    }

    /// Observation length it reads.
    pub fn obs_dim(&self) -> usize {
        self.common().obs_dim
    }

    /// Action length it writes.
    pub fn action_dim(&self) -> usize {
        self.common().action_dim
    }

    /// The road-wheel angle it commands for one observation row, rad (before clipping).
    #[inline]
    pub fn steer_rad(&self, row: &[f32]) -> f64 {
        match self {
            Self::Stanley(c) => c.steer_rad(row),
            Self::PurePursuit(c) => c.steer_rad(row),
            Self::Lqr(c) => c.steer_rad(row),
        }
    }

    /// One row: writes the action (δ / max steer clipped to [−1, 1]; acceleration 0).
    #[inline]
    pub fn act_row(&self, row: &[f32], action: &mut [f32]) {
        let c = self.common();
        let u = self.steer_rad(row) * c.inv_max_steer;
        action[0] = if u.is_finite() { u.clamp(-1.0, 1.0) as f32 } else { 0.0 };
        for a in &mut action[1..] {
            *a = 0.0;
        }
    }

    /// A batch: `obs` is N × obs_dim, `actions` N × action_dim (row-major). No allocation.
    pub fn act(&self, obs: &[f32], actions: &mut [f32]) -> Result<(), ControllerError> {
        let (od, ad) = (self.obs_dim(), self.action_dim());
        if !obs.len().is_multiple_of(od) {
            return Err(ControllerError::Shape { what: "obs", got: obs.len(), expected: (obs.len() / od) * od });
        }
        let n = obs.len() / od;
        if actions.len() != n * ad {
            return Err(ControllerError::Shape { what: "actions", got: actions.len(), expected: n * ad });
        }
        match self {
            // Monomorphized loops: the match is outside the per-row work.
            Self::Stanley(c) => run(c.common.inv_max_steer, od, ad, obs, actions, |r| c.steer_rad(r)),
            Self::PurePursuit(c) => run(c.common.inv_max_steer, od, ad, obs, actions, |r| c.steer_rad(r)),
            Self::Lqr(c) => run(c.common.inv_max_steer, od, ad, obs, actions, |r| c.steer_rad(r)),
        }
        Ok(())
    }
}

#[inline(always)]
fn run(inv_max: f64, od: usize, ad: usize, obs: &[f32], actions: &mut [f32], f: impl Fn(&[f32]) -> f64) {
    for (row, a) in obs.chunks_exact(od).zip(actions.chunks_exact_mut(ad)) {
        let u = f(row) * inv_max;
        a[0] = if u.is_finite() { u.clamp(-1.0, 1.0) as f32 } else { 0.0 };
        for x in &mut a[1..] {
            *x = 0.0;
        }
    }
}

/// What every controller keeps.
#[derive(Debug, Clone)]
pub(crate) struct Common {
    pub reader: ObsReader,
    pub obs_dim: usize,
    pub action_dim: usize,
    pub inv_max_steer: f64,
    pub vehicle: VehicleParams,
}

impl Common {
    pub fn new(info: &TaskInfo) -> Self {
        Self {
            reader: ObsReader::new(info),
            obs_dim: info.obs_dim(),
            action_dim: info.action_dim,
            inv_max_steer: 1.0 / info.vehicle.max_steer_rad,
            vehicle: info.vehicle,
        }
    }
}

/// Steering needed in steady state on curvature `k` at speed `v` (linear model):
/// δ = L·κ + K·V²·κ.
#[inline]
pub fn steady_state_steer_rad(vehicle: &VehicleParams, speed_mps: f64, curvature_1pm: f64) -> f64 {
    (vehicle.wheelbase_m() + vehicle.understeer_gradient() * speed_mps * speed_mps) * curvature_1pm
}

/// Heading error of a vehicle tracking curvature `k` exactly at speed `v` (linear model):
/// e_ψ = −Vy/Vx = −lr·κ + m·V²·lf·κ / (L·Cαr).
#[inline]
pub fn steady_state_heading_error_rad(vehicle: &VehicleParams, speed_mps: f64, curvature_1pm: f64) -> f64 {
    let v = vehicle;
    (-v.lr_m + v.mass_kg * speed_mps * speed_mps * v.lf_m / (v.wheelbase_m() * v.c_alpha_rear_n_per_rad))
        * curvature_1pm
}
