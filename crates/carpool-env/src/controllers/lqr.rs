//! LQR on the road-error model (Rajamani ch. 3, from the linear model of `docs/equations.md` §4).
//!
//! State x = (e_y, ė_y, e_ψ, ė_ψ), input δ; with axle stiffnesses Cf, Cr:
//!
//! ```text
//! ẋ = A x + B δ + (curvature disturbance)
//! A = [ 0  1                 0            0                       ]
//!     [ 0  −(Cf+Cr)/(mV)     (Cf+Cr)/m    (lr·Cr − lf·Cf)/(mV)    ]
//!     [ 0  0                 0            1                       ]
//!     [ 0  (lr·Cr − lf·Cf)/(Iz·V)  (lf·Cf − lr·Cr)/Iz  −(lf²·Cf + lr²·Cr)/(Iz·V) ]
//! B = [ 0, Cf/m, 0, lf·Cf/Iz ]ᵀ
//! ```
//!
//! discretized with a zero-order hold at the control period (the task holds δ over it),
//! gain K from the discrete Riccati equation, solved by iteration. From the observation:
//! ė_y = Vy·cos e_ψ + Vx·sin e_ψ, ė_ψ = r − κ·ṡ with ṡ = (Vx·cos e_ψ − Vy·sin e_ψ)/(1 − κ·e_y).
//!
//! Feed-forward: in steady state on curvature κ the vehicle needs δ_ss = L·κ + K_us·V²·κ
//! and holds e_ψ,ss = −lr·κ + m·V²·lf·κ/(L·Cr) (its sideslip); so the law is
//! δ = δ_ss − K·(x − (0, 0, e_ψ,ss, 0)), which makes e_y → 0 on a constant-radius arc.

use carpool_dynamics::VehicleParams;

use super::gains::{GainBound, GainSpec, NamedGains};
use super::{Common, ControllerError, TaskInfo, steady_state_heading_error_rad, steady_state_steer_rad};

type M4 = [[f64; 4]; 4];
type V4 = [f64; 4];

/// The LQR weights and options.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LqrGains {
    /// Weight of e_y², 1/m² (default 4: 0.5 m is a unit of cost).
    pub q_e_y: f64,
    /// Weight of ė_y², s²/m² (default 0.5).
    pub q_e_y_rate: f64,
    /// Weight of e_ψ², 1/rad² (default 100: 0.1 rad).
    pub q_e_psi: f64,
    /// Weight of ė_ψ², s²/rad² (default 1).
    pub q_e_psi_rate: f64,
    /// Weight of δ², 1/rad² (default 50: 0.14 rad).
    pub r_steer: f64,
    /// Distance over which the feed-forward curvature is averaged ahead, s of travel
    /// (default 0.1).
    pub preview_s: f64,
    /// 1: gains scheduled by the observed speed; 0: the nominal speed's gain only
    /// (default 1).
    pub gain_schedule: f64,
}

impl Default for LqrGains {
    fn default() -> Self {
        Self {
            q_e_y: 4.0,
            q_e_y_rate: 0.5,
            q_e_psi: 100.0,
            q_e_psi_rate: 1.0,
            r_steer: 50.0,
            preview_s: 0.1,
            gain_schedule: 1.0,
        }
    }
}

impl NamedGains for LqrGains {
    const CONTROLLER: &'static str = "lqr";
    const SPECS: &'static [GainSpec<Self>] = &[
        GainSpec { name: "q_e_y", bound: GainBound::Positive, field: |g| &mut g.q_e_y },
        GainSpec { name: "q_e_y_rate", bound: GainBound::NonNegative, field: |g| &mut g.q_e_y_rate },
        GainSpec { name: "q_e_psi", bound: GainBound::NonNegative, field: |g| &mut g.q_e_psi },
        GainSpec { name: "q_e_psi_rate", bound: GainBound::NonNegative, field: |g| &mut g.q_e_psi_rate },
        GainSpec { name: "r_steer", bound: GainBound::Positive, field: |g| &mut g.r_steer },
        GainSpec { name: "preview_s", bound: GainBound::NonNegative, field: |g| &mut g.preview_s },
        GainSpec { name: "gain_schedule", bound: GainBound::NonNegative, field: |g| &mut g.gain_schedule },
    ];
}

/// Continuous-time (A, B) of the road-error model at speed `v` (> 0).
pub fn error_model(p: &VehicleParams, v: f64) -> (M4, V4) {
    let (m, iz, lf, lr) = (p.mass_kg, p.yaw_inertia_kgm2, p.lf_m, p.lr_m);
    let (cf, cr) = (p.c_alpha_front_n_per_rad, p.c_alpha_rear_n_per_rad);
    let a = [
        [0.0, 1.0, 0.0, 0.0],
        [0.0, -(cf + cr) / (m * v), (cf + cr) / m, (lr * cr - lf * cf) / (m * v)],
        [0.0, 0.0, 0.0, 1.0],
        [0.0, (lr * cr - lf * cf) / (iz * v), (lf * cf - lr * cr) / iz, -(lf * lf * cf + lr * lr * cr) / (iz * v)],
    ];
    let b = [0.0, cf / m, 0.0, lf * cf / iz];
    (a, b)
}

/// Zero-order-hold discretization over `dt`: (exp(A·dt), ∫₀^dt exp(A·t) dt · B), from the
/// exponential of the augmented 5 × 5 matrix (scaling and squaring, Taylor series).
pub fn discretize(a: &M4, b: &V4, dt: f64) -> (M4, V4) {
    const N: usize = 5;
    let mut m = [[0.0; N]; N];
    for i in 0..4 {
        for j in 0..4 {
            m[i][j] = a[i][j] * dt;
        }
        m[i][4] = b[i] * dt;
    }
    let norm = m.iter().map(|r| r.iter().map(|x| x.abs()).sum::<f64>()).fold(0.0, f64::max);
    let mut squarings = 0;
    let mut scale = 1.0;
    while norm * scale > 0.25 {
        scale *= 0.5;
        squarings += 1;
    }
    for r in &mut m {
        for x in r.iter_mut() {
            *x *= scale;
        }
    }
    let mul = |x: &[[f64; N]; N], y: &[[f64; N]; N]| {
        let mut z = [[0.0; N]; N];
        for i in 0..N {
            for k in 0..N {
                for j in 0..N {
                    z[i][j] += x[i][k] * y[k][j];
                }
            }
        }
        z
    };
    let mut e = [[0.0; N]; N];
    let mut term = [[0.0; N]; N];
    for i in 0..N {
        e[i][i] = 1.0;
        term[i][i] = 1.0;
    }
    for k in 1..=18 {
        term = mul(&term, &m);
        for r in &mut term {
            for x in r.iter_mut() {
                *x /= k as f64;
            }
        }
        for i in 0..N {
            for j in 0..N {
                e[i][j] += term[i][j];
            }
        }
    }
    for _ in 0..squarings {
        e = mul(&e, &e);
    }
    let mut ad = [[0.0; 4]; 4];
    let mut bd = [0.0; 4];
    for i in 0..4 {
        ad[i][..4].copy_from_slice(&e[i][..4]);
        bd[i] = e[i][4];
    }
    (ad, bd)
}

/// The gain K (δ = −K·x) of the discrete LQR with weights diag(`q`) and `r`, from the
/// Riccati equation iterated to convergence; None if it does not converge.
pub fn solve_dare(ad: &M4, bd: &V4, q: &V4, r: f64) -> Option<V4> {
    let mut p = [[0.0; 4]; 4];
    for i in 0..4 {
        p[i][i] = q[i];
    }
    let mut k = [0.0; 4];
    for _ in 0..200_000 {
        // pb = P·B; s = R + Bᵀ·P·B; K = (Bᵀ·P·A)/s.
        let mut pb = [0.0; 4];
        for i in 0..4 {
            pb[i] = (0..4).map(|j| p[i][j] * bd[j]).sum();
        }
        let s = r + (0..4).map(|i| bd[i] * pb[i]).sum::<f64>();
        let mut bpa = [0.0; 4];
        for j in 0..4 {
            bpa[j] = (0..4).map(|i| pb[i] * ad[i][j]).sum();
        }
        for j in 0..4 {
            k[j] = bpa[j] / s;
        }
        // P' = Q + Aᵀ·P·A − (Aᵀ·P·B)(Bᵀ·P·A)/s.
        let mut pa = [[0.0; 4]; 4];
        for i in 0..4 {
            for j in 0..4 {
                pa[i][j] = (0..4).map(|l| p[i][l] * ad[l][j]).sum();
            }
        }
        let mut next = [[0.0; 4]; 4];
        let mut change: f64 = 0.0;
        let mut size: f64 = 0.0;
        for i in 0..4 {
            for j in 0..4 {
                let apa: f64 = (0..4).map(|l| ad[l][i] * pa[l][j]).sum();
                next[i][j] = apa - bpa[i] * bpa[j] / s + if i == j { q[i] } else { 0.0 };
                change = change.max((next[i][j] - p[i][j]).abs());
                size = size.max(next[i][j].abs());
            }
        }
        if !size.is_finite() {
            return None;
        }
        p = next;
        if change <= 1e-11 * size.max(1e-300) {
            return Some(k);
        }
    }
    None
}

/// Speeds of the gain table, m/s.
const V_MIN: f64 = 2.0;
const V_STEP: f64 = 1.0;
const V_COUNT: usize = 49;

/// LQR lane keeping (see the module docs).
#[derive(Debug, Clone)]
pub struct Lqr {
    pub(crate) common: Common,
    gains: LqrGains,
    /// K at V_MIN + i·V_STEP (one entry when not scheduled).
    table: Vec<V4>,
}

impl Lqr {
    /// Solves the gains for the design vehicle at the task's control period.
    pub fn new(info: &TaskInfo, gains: LqrGains) -> Result<Self, ControllerError> {
        let q = [gains.q_e_y, gains.q_e_y_rate, gains.q_e_psi, gains.q_e_psi_rate];
        let solve = |v: f64| {
            let (a, b) = error_model(&info.vehicle, v);
            let (ad, bd) = discretize(&a, &b, info.dt_s);
            solve_dare(&ad, &bd, &q, gains.r_steer).ok_or(ControllerError::NoConvergence { speed_mps: v })
        };
        let table = if gains.gain_schedule > 0.0 {
            (0..V_COUNT).map(|i| solve(V_MIN + i as f64 * V_STEP)).collect::<Result<Vec<_>, _>>()?
        } else {
            vec![solve(info.speed_mps.max(V_MIN))?]
        };
        Ok(Self { common: Common::new(info), gains, table })
    }

    /// The weights.
    pub fn gains(&self) -> &LqrGains {
        &self.gains
    }

    /// The feedback gain at speed `v_mps` (δ = −K·x), interpolated in the table.
    pub fn gain_at(&self, v_mps: f64) -> V4 {
        if self.table.len() == 1 {
            return self.table[0];
        }
        let u = ((v_mps - V_MIN) / V_STEP).clamp(0.0, (V_COUNT - 1) as f64);
        let i = (u as usize).min(V_COUNT - 2);
        let f = u - i as f64;
        let (a, b) = (&self.table[i], &self.table[i + 1]);
        [a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]), a[2] + f * (b[2] - a[2]), a[3] + f * (b[3] - a[3])]
    }

    /// Road-wheel angle for one observation row, rad.
    #[inline]
    pub fn steer_rad(&self, row: &[f32]) -> f64 {
        let r = &self.common.reader;
        let e = r.errors(row);
        let pv = r.preview(row);
        let vx = e.speed_mps.max(0.1);
        let kappa0 = pv.curvature_at(0.0);
        let (s, c) = e.e_psi_rad.sin_cos();
        let e_y_rate = e.vy_mps * c + vx * s;
        let s_rate = (vx * c - e.vy_mps * s) / (1.0 - kappa0 * e.e_y_m).max(0.1);
        let e_psi_rate = e.yaw_rate_radps - kappa0 * s_rate;
        let kappa = pv.mean_curvature(self.gains.preview_s * vx);
        let veh = &self.common.vehicle;
        let e_psi_ss = steady_state_heading_error_rad(veh, vx, kappa);
        let k = self.gain_at(vx);
        steady_state_steer_rad(veh, vx, kappa)
            - (k[0] * e.e_y_m + k[1] * e_y_rate + k[2] * (e.e_psi_rad - e_psi_ss) + k[3] * e_psi_rate)
    }
}
