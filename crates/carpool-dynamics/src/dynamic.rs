//! The nonlinear dynamic bicycle model (`docs/equations.md` §3) with a linear or a
//! saturating tire (§6), blended towards the kinematic model at low speed so that Vx
//! may reach zero.

use crate::integrate::{OdeState, OdeSystem};
use crate::math::{SinCos, atan, tan};
use crate::tire::{FialaAxle, GRAVITY_MPS2, TireModel};
use crate::{DynamicsError, Integrator, Real, VehicleParams};

/// State of the dynamic model.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DynamicState<T> {
    /// Inertial X of the CG, m.
    pub x_m: T,
    /// Inertial Y of the CG, m.
    pub y_m: T,
    /// Heading ψ, counter-clockwise positive, rad.
    pub yaw_rad: T,
    /// Lateral velocity Vy at the CG in the vehicle frame (left positive), m/s.
    pub vy_mps: T,
    /// Yaw rate r = ψ̇, rad/s.
    pub yaw_rate_radps: T,
}

impl<T: Real> OdeState<T> for DynamicState<T> {
    #[inline(always)]
    fn add_scaled(self, d: Self, h: T) -> Self {
        Self {
            x_m: self.x_m + h * d.x_m,
            y_m: self.y_m + h * d.y_m,
            yaw_rad: self.yaw_rad + h * d.yaw_rad,
            vy_mps: self.vy_mps + h * d.vy_mps,
            yaw_rate_radps: self.yaw_rate_radps + h * d.yaw_rate_radps,
        }
    }
}

/// Below this magnitude [`DynamicState::flush_tiny`] sets Vy (m/s), r (rad/s) and ψ (rad)
/// to exactly zero.
pub const FLUSH_TO_ZERO_BELOW: f64 = 1e-60;

impl<T: Real> DynamicState<T> {
    /// This state with |Vy|, |r| and |ψ| below [`FLUSH_TO_ZERO_BELOW`] set to exactly 0.
    ///
    /// A vehicle with no steering input decays towards zero exponentially; left alone its
    /// state reaches subnormal numbers within a minute of simulated time, and their
    /// arithmetic takes microcode assists on x86 (in the bare-physics bench, with 4% of the
    /// lanes decaying below 1e-150, the whole integration ran 12% slower). Zero is a fixed
    /// point of the model, so a flushed
    /// lane stays exactly zero; 1e-60 leaves powers up to the fourth, as the kernels
    /// form them, normal numbers.
    #[inline(always)]
    pub fn flush_tiny(self) -> Self {
        let (zero, below) = (T::splat(0.0), T::splat(FLUSH_TO_ZERO_BELOW));
        let flush = |v: T| T::select(v.abs().lt(below), zero, v);
        Self {
            yaw_rad: flush(self.yaw_rad),
            vy_mps: flush(self.vy_mps),
            yaw_rate_radps: flush(self.yaw_rate_radps),
            ..self
        }
    }
}

/// The vehicle constants the derivative uses, with the reciprocals precomputed
/// (divisions are the slowest part of the derivative).
#[derive(Debug, Clone, Copy)]
pub struct Chassis<T> {
    /// lf, m.
    pub lf_m: T,
    /// lr, m.
    pub lr_m: T,
    /// Cαf, N/rad.
    pub c_front: T,
    /// Cαr, N/rad.
    pub c_rear: T,
    /// 1/m, 1/kg.
    pub inv_mass: T,
    /// 1/Iz, 1/(kg·m²).
    pub inv_yaw_inertia: T,
    /// 1/L, 1/m.
    pub inv_wheelbase: T,
    /// The front axle's grip limit, used by the saturating tire only.
    pub front_grip: FialaAxle<T>,
    /// The rear axle's grip limit, used by the saturating tire only.
    pub rear_grip: FialaAxle<T>,
}

impl Chassis<f64> {
    /// From validated parameters, with friction coefficient μ = 1.
    pub fn new(p: &VehicleParams) -> Self {
        Self::with_friction(p, 1.0)
    }

    /// From validated parameters and the tire–road friction coefficient μ (> 0), which
    /// only the saturating tire reads.
    pub fn with_friction(p: &VehicleParams, friction: f64) -> Self {
        Chassis::from_parts(&ChassisParts::of(p, friction))
    }

    /// Every lane of a lane group set to these constants.
    pub fn splat<T: Real>(&self) -> Chassis<T> {
        let axle =
            |a: &FialaAxle<f64>| FialaAxle { grip_n: T::splat(a.grip_n), inv_slide_tan: T::splat(a.inv_slide_tan) };
        Chassis {
            lf_m: T::splat(self.lf_m),
            lr_m: T::splat(self.lr_m),
            c_front: T::splat(self.c_front),
            c_rear: T::splat(self.c_rear),
            inv_mass: T::splat(self.inv_mass),
            inv_yaw_inertia: T::splat(self.inv_yaw_inertia),
            inv_wheelbase: T::splat(self.inv_wheelbase),
            front_grip: axle(&self.front_grip),
            rear_grip: axle(&self.rear_grip),
        }
    }
}

/// The parameters a [`Chassis`] is built from, as numbers of type `T` (plain, or
/// [`crate::dual::Dual`]s seeded for the derivatives of a step).
#[derive(Debug, Clone, Copy)]
pub struct ChassisParts<T> {
    /// m, kg.
    pub mass_kg: T,
    /// Iz, kg·m².
    pub yaw_inertia_kgm2: T,
    /// lf, m.
    pub lf_m: T,
    /// lr, m.
    pub lr_m: T,
    /// Cαf, N/rad.
    pub c_alpha_front_n_per_rad: T,
    /// Cαr, N/rad.
    pub c_alpha_rear_n_per_rad: T,
    /// μ of the saturating tire (> 0).
    pub friction: T,
}

impl ChassisParts<f64> {
    /// The parts of validated parameters with friction coefficient `friction`.
    pub fn of(p: &VehicleParams, friction: f64) -> Self {
        Self {
            mass_kg: p.mass_kg,
            yaw_inertia_kgm2: p.yaw_inertia_kgm2,
            lf_m: p.lf_m,
            lr_m: p.lr_m,
            c_alpha_front_n_per_rad: p.c_alpha_front_n_per_rad,
            c_alpha_rear_n_per_rad: p.c_alpha_rear_n_per_rad,
            friction,
        }
    }
}

impl<T: Real> Chassis<T> {
    /// The constants of `parts`: the static axle loads m·g·lr/L, m·g·lf/L (§6) and the
    /// reciprocals. The one place they are computed, for plain numbers and duals alike
    /// (the operations of [`crate::tire::static_axle_loads_n`] and [`FialaAxle::new`], in their order).
    #[inline(always)]
    pub fn from_parts(parts: &ChassisParts<T>) -> Self {
        let one = T::splat(1.0);
        let weight = parts.mass_kg * T::splat(GRAVITY_MPS2);
        let wheelbase = parts.lf_m + parts.lr_m;
        let (load_front_n, load_rear_n) = (weight * parts.lr_m / wheelbase, weight * parts.lf_m / wheelbase);
        let axle = |c: T, load: T| {
            let grip_n = parts.friction * load;
            FialaAxle { grip_n, inv_slide_tan: c / (T::splat(3.0) * grip_n) }
        };
        Self {
            lf_m: parts.lf_m,
            lr_m: parts.lr_m,
            c_front: parts.c_alpha_front_n_per_rad,
            c_rear: parts.c_alpha_rear_n_per_rad,
            inv_mass: one / parts.mass_kg,
            inv_yaw_inertia: one / parts.yaw_inertia_kgm2,
            inv_wheelbase: one / wheelbase,
            front_grip: axle(parts.c_alpha_front_n_per_rad, load_front_n),
            rear_grip: axle(parts.c_alpha_rear_n_per_rad, load_rear_n),
        }
    }
}

/// How the model fades to the kinematic one at low speed.
///
/// Below `blend_speed_mps` the derivative of (Vy, r) is
/// `w·f_dynamic + (1 − w)·f_kinematic`, with `w = smoothstep(Vx / blend_speed_mps)`;
/// `f_kinematic` relaxes Vy and r towards the kinematic model's values
/// (Vy = Vx·lr·tan δ / L, r = Vx·tan δ / L) with time constant `relaxation_s`.
/// At and above the blend speed, `w = 1` and the dynamic model is used unchanged.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(deny_unknown_fields, default))]
pub struct LowSpeedBlend {
    /// Speed at and above which the dynamic model is used alone; 0 disables the
    /// blend (then Vx must stay > 0). m/s, default 3.
    pub blend_speed_mps: f64,
    /// Time constant of the relaxation to the kinematic Vy and r, s, default 0.05.
    pub relaxation_s: f64,
}

impl Default for LowSpeedBlend {
    fn default() -> Self {
        Self { blend_speed_mps: 3.0, relaxation_s: 0.05 }
    }
}

/// Below this speed the velocity angles use it instead of Vx (their weight is ~0 there).
pub const VX_FLOOR_MPS: f64 = 1e-3;

impl LowSpeedBlend {
    /// No blend: the dynamic model alone.
    pub const DISABLED: Self = Self { blend_speed_mps: 0.0, relaxation_s: 0.05 };

    /// Checks the fields.
    pub fn validate(&self) -> Result<(), DynamicsError> {
        if !(self.blend_speed_mps.is_finite() && self.blend_speed_mps >= 0.0) {
            return Err(DynamicsError::OutOfRange {
                field: "blend_speed_mps",
                value: self.blend_speed_mps,
                reason: "must be a finite number >= 0",
            });
        }
        if !(self.relaxation_s.is_finite() && self.relaxation_s > 0.0) {
            return Err(DynamicsError::NotPositive { field: "relaxation_s", value: self.relaxation_s });
        }
        Ok(())
    }

    /// Whether the blend is on.
    pub fn enabled(&self) -> bool {
        self.blend_speed_mps > 0.0
    }

    /// 1/blend speed, or a huge value when the blend is off (so that w = 1 for Vx > 0).
    pub fn inv_blend_speed(&self) -> f64 {
        if self.enabled() { 1.0 / self.blend_speed_mps } else { f64::MAX }
    }
}

/// A steering angle with its tangent (computed once per control period, not per sub-step).
#[derive(Debug, Clone, Copy)]
pub struct Steer<T> {
    /// Road-wheel angle δ, rad.
    pub rad: T,
    /// tan δ.
    pub tan: T,
}

impl<T: Real> Steer<T> {
    /// δ and its tangent (|δ| < π/2).
    #[inline(always)]
    pub fn new(rad: T) -> Self {
        Self { rad, tan: tan(rad) }
    }
}

/// Speed and steering held over one sub-step, with everything that follows from them.
#[derive(Debug, Clone, Copy)]
pub struct HeldInput<T> {
    vx: T,
    inv_vx: T,
    steer: T,
    steer_tan: T,
    /// Weight of the dynamic model, in [0, 1].
    w_dynamic: T,
    /// (1 − w)/τ.
    kin_gain: T,
    /// Kinematic targets Vy and r.
    vy_kin: T,
    r_kin: T,
}

impl<T: Real> HeldInput<T> {
    /// `vx_mps` ≥ 0 and `steer` held over the next sub-step. `inv_blend_speed` and
    /// `inv_relaxation` come from [`LowSpeedBlend`].
    #[inline(always)]
    pub fn new(chassis: &Chassis<T>, vx_mps: T, steer: Steer<T>, inv_blend_speed: T, inv_relaxation: T) -> Self {
        let zero = T::splat(0.0);
        let one = T::splat(1.0);
        let t = (vx_mps * inv_blend_speed).clamp(zero, one);
        let w = t * t * (T::splat(3.0) - T::splat(2.0) * t);
        let r_kin = vx_mps * steer.tan * chassis.inv_wheelbase;
        Self {
            vx: vx_mps,
            inv_vx: one / vx_mps.max(T::splat(VX_FLOOR_MPS)),
            steer: steer.rad,
            steer_tan: steer.tan,
            w_dynamic: w,
            kin_gain: (one - w) * inv_relaxation,
            vy_kin: chassis.lr_m * r_kin,
            r_kin,
        }
    }
}

/// A lateral tire law over the whole axles: the part of the derivative that depends on
/// the tire model. Zero-sized, so the kernels are compiled once per law.
pub trait TireLaw: Copy + core::fmt::Debug + Send + Sync + 'static {
    /// The model this law implements.
    const MODEL: TireModel;
    /// (Fyf, Fyr), N, at state `s` with input `u`.
    fn lateral_forces<T: Real>(c: &Chassis<T>, u: &HeldInput<T>, s: &DynamicState<T>) -> (T, T);
}

/// Fy = Cα·α (the source's tire): α from `atan` of the velocity ratios.
#[derive(Debug, Clone, Copy, Default)]
pub struct LinearTire;

impl TireLaw for LinearTire {
    const MODEL: TireModel = TireModel::Linear;

    #[inline(always)]
    fn lateral_forces<T: Real>(c: &Chassis<T>, u: &HeldInput<T>, s: &DynamicState<T>) -> (T, T) {
        let theta_front = atan((s.vy_mps + c.lf_m * s.yaw_rate_radps) * u.inv_vx);
        let theta_rear = atan((s.vy_mps - c.lr_m * s.yaw_rate_radps) * u.inv_vx);
        (c.c_front * (u.steer - theta_front), c.c_rear * -theta_rear)
    }
}

/// The Fiala brush model with its friction limit (`docs/equations.md` §6), from tan α:
/// tan αf = (tan δ − vf)/(1 + vf·tan δ) and tan αr = −vr for the velocity ratios vf, vr,
/// so no `atan` is needed.
#[derive(Debug, Clone, Copy, Default)]
pub struct FialaTire;

impl TireLaw for FialaTire {
    const MODEL: TireModel = TireModel::Fiala;

    #[inline(always)]
    fn lateral_forces<T: Real>(c: &Chassis<T>, u: &HeldInput<T>, s: &DynamicState<T>) -> (T, T) {
        let v_front = (s.vy_mps + c.lf_m * s.yaw_rate_radps) * u.inv_vx;
        let v_rear = (s.vy_mps - c.lr_m * s.yaw_rate_radps) * u.inv_vx;
        let fy_front = c.front_grip.force_at_ratio(u.steer_tan - v_front, T::splat(1.0) + v_front * u.steer_tan);
        (fy_front, c.rear_grip.force(-v_rear))
    }
}

/// Tire forces, slip angles and grip use at one state (for diagnostics and tests).
#[derive(Debug, Clone, Copy)]
pub struct TireForces<T> {
    /// Front slip angle αf = δ − θvf, rad.
    pub alpha_front_rad: T,
    /// Rear slip angle αr = −θvr, rad.
    pub alpha_rear_rad: T,
    /// Front axle lateral force, N.
    pub fy_front_n: T,
    /// Rear axle lateral force, N.
    pub fy_rear_n: T,
    /// |Fyf| / (μ·Fzf): 1 when the front axle slides (the linear tire may exceed 1).
    pub front_utilization: T,
    /// |Fyr| / (μ·Fzr).
    pub rear_utilization: T,
}

/// Tire forces of law `L` at a state, with the slip angles (public for tests and
/// diagnostics; the kernels call [`TireLaw::lateral_forces`] alone).
pub fn tire_forces_at<T: Real, L: TireLaw>(
    _law: L,
    c: &Chassis<T>,
    u: &HeldInput<T>,
    s: &DynamicState<T>,
) -> TireForces<T> {
    let theta_front = atan((s.vy_mps + c.lf_m * s.yaw_rate_radps) * u.inv_vx);
    let theta_rear = atan((s.vy_mps - c.lr_m * s.yaw_rate_radps) * u.inv_vx);
    let (fy_front_n, fy_rear_n) = L::lateral_forces(c, u, s);
    TireForces {
        alpha_front_rad: u.steer - theta_front,
        alpha_rear_rad: -theta_rear,
        fy_front_n,
        fy_rear_n,
        front_utilization: fy_front_n.abs() / c.front_grip.grip_n,
        rear_utilization: fy_rear_n.abs() / c.rear_grip.grip_n,
    }
}

/// [`tire_forces_at`] for a run-time tire model.
pub fn tire_forces_of<T: Real>(
    tire: TireModel,
    c: &Chassis<T>,
    u: &HeldInput<T>,
    s: &DynamicState<T>,
) -> TireForces<T> {
    match tire {
        TireModel::Linear => tire_forces_at(LinearTire, c, u, s),
        TireModel::Fiala => tire_forces_at(FialaTire, c, u, s),
    }
}

/// The dynamic model with its input held and tire law `L`: an [`OdeSystem`] for the
/// integrators.
#[derive(Debug, Clone, Copy)]
pub struct HeldDynamics<'a, T, L = LinearTire> {
    /// Vehicle constants.
    pub chassis: &'a Chassis<T>,
    /// Held input.
    pub input: &'a HeldInput<T>,
    /// The tire law (zero-sized).
    pub tire: L,
}

impl<T: Real, L: TireLaw> OdeSystem<T, DynamicState<T>> for HeldDynamics<'_, T, L> {
    #[inline(always)]
    fn derivative(&self, x: &DynamicState<T>) -> DynamicState<T> {
        derivative_with_heading(self.tire, self.chassis, self.input, x, SinCos::of(x.yaw_rad))
    }
}

/// ẋ of the dynamic model with tire law `tire`, blended to the kinematic one at low speed.
#[inline(always)]
pub fn derivative<T: Real, L: TireLaw>(
    tire: L,
    c: &Chassis<T>,
    u: &HeldInput<T>,
    s: &DynamicState<T>,
) -> DynamicState<T> {
    derivative_with_heading(tire, c, u, s, SinCos::of(s.yaw_rad))
}

/// [`derivative`] for a run-time tire model.
pub fn derivative_of<T: Real>(
    tire: TireModel,
    c: &Chassis<T>,
    u: &HeldInput<T>,
    s: &DynamicState<T>,
) -> DynamicState<T> {
    match tire {
        TireModel::Linear => derivative(LinearTire, c, u, s),
        TireModel::Fiala => derivative(FialaTire, c, u, s),
    }
}

/// [`derivative`] given the sine and cosine of `s.yaw_rad` (the integrator carries them).
#[inline(always)]
pub fn derivative_with_heading<T: Real, L: TireLaw>(
    _tire: L,
    c: &Chassis<T>,
    u: &HeldInput<T>,
    s: &DynamicState<T>,
    heading: SinCos<T>,
) -> DynamicState<T> {
    let (fy_front_n, fy_rear_n) = L::lateral_forces(c, u, s);
    let vy_dot_dyn = (fy_front_n + fy_rear_n) * c.inv_mass - u.vx * s.yaw_rate_radps;
    let r_dot_dyn = (c.lf_m * fy_front_n - c.lr_m * fy_rear_n) * c.inv_yaw_inertia;
    let SinCos { sin: sin_psi, cos: cos_psi } = heading;
    DynamicState {
        x_m: u.vx * cos_psi - s.vy_mps * sin_psi,
        y_m: u.vx * sin_psi + s.vy_mps * cos_psi,
        yaw_rad: s.yaw_rate_radps,
        vy_mps: u.w_dynamic * vy_dot_dyn + u.kin_gain * (u.vy_kin - s.vy_mps),
        yaw_rate_radps: u.w_dynamic * r_dot_dyn + u.kin_gain * (u.r_kin - s.yaw_rate_radps),
    }
}

impl<T: Real, L: TireLaw> HeldDynamics<'_, T, L> {
    /// One `integrator` step of length `h` from `x`, whose heading has sine and cosine
    /// `heading`. Returns the new state and its heading's sine and cosine.
    ///
    /// The stages and their combination are those of [`Integrator::step_system`]; only the
    /// heading's sine and cosine differ in how they are found: each stage turns the step's
    /// `heading` by its own yaw increment ([`SinCos::turned`]) instead of reducing the
    /// stage's yaw from scratch, which was 40% of the model's cost. Callers start a run of
    /// steps from `SinCos::of(x.yaw_rad)` and so bound the drift to that run.
    #[inline(always)]
    pub fn step(
        &self,
        integrator: Integrator,
        x: DynamicState<T>,
        heading: SinCos<T>,
        h: T,
    ) -> (DynamicState<T>, SinCos<T>) {
        let f =
            |s: &DynamicState<T>, sc: SinCos<T>| derivative_with_heading(self.tire, self.chassis, self.input, s, sc);
        match integrator {
            Integrator::Euler => {
                let k1 = f(&x, heading);
                let next = x.add_scaled(k1, h);
                (next, heading.turned(h * k1.yaw_rad, next.yaw_rad))
            }
            Integrator::Rk4 => {
                let half = h * T::splat(0.5);
                let k1 = f(&x, heading);
                let x2 = x.add_scaled(k1, half);
                let k2 = f(&x2, heading.turned(half * k1.yaw_rad, x2.yaw_rad));
                let x3 = x.add_scaled(k2, half);
                let k3 = f(&x3, heading.turned(half * k2.yaw_rad, x3.yaw_rad));
                let x4 = x.add_scaled(k3, h);
                let k4 = f(&x4, heading.turned(h * k3.yaw_rad, x4.yaw_rad));
                let sixth = h * T::splat(1.0 / 6.0);
                let third = h * T::splat(1.0 / 3.0);
                let next = x.add_scaled(k1, sixth).add_scaled(k2, third).add_scaled(k3, third).add_scaled(k4, sixth);
                let turn = ((sixth * k1.yaw_rad + third * k2.yaw_rad) + third * k3.yaw_rad) + sixth * k4.yaw_rad;
                (next, heading.turned(turn, next.yaw_rad))
            }
        }
    }

    /// `substeps` steps of length `dt / substeps` from `x` (one control period).
    #[inline(always)]
    pub fn advance(&self, integrator: Integrator, mut x: DynamicState<T>, dt: T, substeps: u32) -> DynamicState<T> {
        let h = dt / T::splat(f64::from(substeps.max(1)));
        let mut heading = SinCos::of(x.yaw_rad);
        for _ in 0..substeps.max(1) {
            (x, heading) = self.step(integrator, x, heading, h);
        }
        x
    }
}
