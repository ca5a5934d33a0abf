//! The MPC's prediction model: one control period of a lane group in the road frame, at
//! the task's nominal parameters, through the engine's own code (its actuator
//! [`held_steer`], its [`PeriodIntegrator::period`] with the task's tire, integrator and
//! sub-steps), then the end pose projected onto an arc of the previewed curvature; and
//! the same period on dual numbers for its exact derivatives.
//!
//! State x = (e_y [m], e_ψ [rad], Vy [m/s], r [rad/s], δ [rad]), δ the road-wheel angle
//! the actuator held over the last period. Control u ∈ [−1, 1]: with a steering rate
//! limit R [rad per period] the *rate command* — the action sent is
//! clip(δ + R·u, ±max steer) / max steer, so that the rate limit is exactly the box on
//! u — and without one the action itself. The actuator is the engine's `held_steer`
//! without its rate clamp (the box is that clamp; passing it again would only trim
//! rounding, and put a kink on the box's edge where the solver sits).

use carpool_dynamics::dual::Dual;
use carpool_dynamics::dynamic::{Chassis, DynamicState, TireLaw};
use carpool_dynamics::math::atan2;
use carpool_dynamics::{F64x8, Mask8, Real, TireModel, VehicleParams};

use crate::controllers::TaskInfo;
use crate::lane_keeping::vehicle_block::PeriodIntegrator;
use crate::lane_keeping::{grip_friction, held_steer, lag_alpha};
use crate::randomization::RandomizationConfig;
use crate::road::wrap_angle;

/// Components of the state.
pub(super) const NX: usize = 5;
/// A lane group's state.
pub(super) type State = [F64x8; NX];

/// Above these |Vy| (m/s) or |r| (rad/s) a predicted state counts as failed.
const ABSURD_VY_MPS: f64 = 1e3;
const ABSURD_YAW_RATE_RADPS: f64 = 1e2;

/// Below this |κ| (1/m) the projection takes the road as straight.
const STRAIGHT_1PM: f64 = 1e-12;

/// The numbers of the vehicle's period on dual numbers: tangents Vy, r and the held
/// steer δ'.
pub(super) type VehicleDual = Dual<F64x8, 3>;
/// Tangents of the projection: e_y, e_ψ, then those of [`VehicleDual`].
type D5 = Dual<F64x8, 5>;
/// Tangents of the actuator: δ, u.
type D2 = Dual<F64x8, 2>;

/// One period's result for a lane group.
#[derive(Debug, Clone, Copy)]
pub(super) struct Next {
    /// The state after the period.
    pub x: State,
    /// Distance travelled along the road, m.
    pub ds_m: F64x8,
    /// Steering rate over the period, (δ' − δ)/dt, rad/s.
    pub rate_radps: F64x8,
    /// Lanes whose prediction failed (non-finite or absurd): their `x` is the start state
    /// and `ds_m` 0.
    pub failed: Mask8,
}

/// The derivatives of one period: x' ≈ A·x + B·u, and of its steering rate.
#[derive(Debug, Clone, Copy)]
pub(super) struct Linear {
    /// ∂x'/∂x: `a[i][j]` = ∂x'_i/∂x_j.
    pub a: [State; NX],
    /// ∂x'/∂u.
    pub b: State,
    /// ∂rate/∂δ, 1/s.
    pub drate_dsteer: F64x8,
    /// ∂rate/∂u, rad/s.
    pub drate_du: F64x8,
}

/// The nominal model of a task (see the module docs).
#[derive(Debug, Clone)]
pub(super) struct Model {
    period: PeriodIntegrator,
    chassis: Chassis<f64>,
    /// The design vehicle as the nominal episode drives it (the linear tire's friction
    /// applied to its stiffnesses).
    pub vehicle: VehicleParams,
    /// Largest road-wheel angle of the design vehicle, rad.
    pub max_steer_rad: f64,
    lag_alpha: f64,
    /// The rate limit per period, rad; 0: none (then u is the action).
    pub rate_rad: f64,
    dt_s: f64,
}

impl Model {
    /// The task's nominal model for `info`'s design vehicle: the nominal episode a reset
    /// draws with randomization off (the linear tire's friction applied to the
    /// stiffnesses, as there), the chassis and lag the engine builds from it.
    pub fn new(info: &TaskInfo) -> Self {
        let mut nominal = info.nominal.clone();
        nominal.vehicle = info.vehicle;
        let episode = RandomizationConfig::nominal(&nominal);
        let tire = info.period.tire;
        Self {
            period: info.period,
            chassis: Chassis::with_friction(&episode.vehicle, grip_friction(tire, episode.friction)),
            vehicle: episode.vehicle,
            max_steer_rad: episode.vehicle.max_steer_rad,
            lag_alpha: lag_alpha(info.dt_s, episode.actuator_lag_s),
            rate_rad: info.rate_limit_rad_per_period,
            dt_s: info.dt_s,
        }
    }

    /// The control period, s.
    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    /// The tire model.
    pub fn tire(&self) -> TireModel {
        self.period.tire
    }

    /// The chassis constants on every lane of a group, as numbers of type `T`.
    #[inline(always)]
    pub fn chassis<T: Real>(&self) -> Chassis<T> {
        self.chassis.splat()
    }

    /// The action sent for control `u` with held steer `steer` (see the module docs), in
    /// [−1, 1].
    #[inline(always)]
    pub fn command<T: Real>(&self, steer: T, u: T) -> T {
        if self.rate_rad > 0.0 {
            let max = T::splat(self.max_steer_rad);
            (steer + T::splat(self.rate_rad) * u).clamp(-max, max) / max
        } else {
            u
        }
    }

    /// The road-wheel angle the actuator holds over the period, from `steer` held over
    /// the last one and control `u`.
    #[inline(always)]
    fn actuate<T: Real>(&self, steer: T, u: T) -> T {
        held_steer(self.command(steer, u), steer, T::splat(self.max_steer_rad), T::splat(self.lag_alpha), 0.0)
    }

    /// One period of a lane group at speed `vx` (held) on a road of curvature `kappa`.
    #[inline(always)]
    pub fn step<L: TireLaw>(
        &self,
        tire: L,
        chassis: &Chassis<F64x8>,
        x: &State,
        u: F64x8,
        vx: F64x8,
        kappa: F64x8,
    ) -> Next {
        let steer = self.actuate(x[4], u);
        let start =
            DynamicState { x_m: F64x8::splat(0.0), y_m: x[0], yaw_rad: x[1], vy_mps: x[2], yaw_rate_radps: x[3] };
        let (end, _) = self.period.period(tire, chassis, start, vx, steer, F64x8::splat(0.0));
        let (e_y, e_psi, ds) = project(end.x_m, end.y_m, end.yaw_rad, kappa);
        let rate = (steer - x[4]) / F64x8::splat(self.dt_s);
        checked(x, [e_y, e_psi, end.vy_mps, end.yaw_rate_radps, steer], ds, rate)
    }

    /// [`Model::step`] with its derivatives, from dual numbers run through the same code
    /// (their values have the bits of [`Model::step`]'s). Three passes, composed by the
    /// chain rule: the actuator (tangents δ, u); the vehicle's period (tangents Vy, r and
    /// the held steer δ'); the projection (tangents e_y, e_ψ and the vehicle's). The
    /// period is a rigid motion of its start pose: it reads neither the position nor,
    /// but through the body frame's rotation, the heading, so moving the start by dY
    /// moves the end by dY, and turning it by dψ turns the end displacement (ΔX, ΔY)
    /// about the start, by (−ΔY, ΔX)·dψ, leaving Vy and r; the vehicle's duals carry the
    /// rest. `chassis` is [`Model::chassis`] on [`VehicleDual`]s.
    #[inline(always)]
    pub fn step_linear<L: TireLaw>(
        &self,
        tire: L,
        chassis: &Chassis<VehicleDual>,
        x: &State,
        u: F64x8,
        vx: F64x8,
        kappa: F64x8,
    ) -> (Next, Linear) {
        let zero = F64x8::splat(0.0);
        let steer0 = D2::seed(x[4], 0);
        let steer = self.actuate(steer0, D2::seed(u, 1));
        let rate = (steer - steer0) / D2::splat(self.dt_s);
        let start = DynamicState {
            x_m: VehicleDual::splat(0.0),
            y_m: VehicleDual::constant(x[0]),
            yaw_rad: VehicleDual::constant(x[1]),
            vy_mps: VehicleDual::seed(x[2], 0),
            yaw_rate_radps: VehicleDual::seed(x[3], 1),
        };
        let held = VehicleDual::seed(steer.re, 2);
        let (end, _) =
            self.period.period(tire, chassis, start, VehicleDual::constant(vx), held, VehicleDual::splat(0.0));
        // Tangents (e_y, e_ψ) of the rigid motion, then the vehicle's.
        let lift = |v: VehicleDual, by_e_y: F64x8, by_e_psi: F64x8| D5 {
            re: v.re,
            eps: [by_e_y, by_e_psi, v.eps[0], v.eps[1], v.eps[2]],
        };
        let one = F64x8::splat(1.0);
        let pa = lift(end.x_m, zero, -(end.y_m.re - x[0]));
        let pb = lift(end.y_m, one, end.x_m.re);
        let yaw = lift(end.yaw_rad, zero, one);
        let (e_y, e_psi, ds) = project(pa, pb, yaw, D5::constant(kappa));
        let rows = [e_y, e_psi, lift(end.vy_mps, zero, zero), lift(end.yaw_rate_radps, zero, zero)];
        let (dsteer_dsteer, dsteer_du) = (steer.eps[0], steer.eps[1]);
        let mut a = [[zero; NX]; NX];
        let mut b = [zero; NX];
        for (i, r) in rows.iter().enumerate() {
            a[i][..4].copy_from_slice(&r.eps[..4]);
            a[i][4] = r.eps[4] * dsteer_dsteer;
            b[i] = r.eps[4] * dsteer_du;
        }
        a[4][4] = dsteer_dsteer;
        b[4] = dsteer_du;
        let next = checked(x, [e_y.re, e_psi.re, end.vy_mps.re, end.yaw_rate_radps.re, steer.re], ds.re, rate.re);
        let mut lin = Linear { a, b, drate_dsteer: rate.eps[0], drate_du: rate.eps[1] };
        if !F64x8::all(!next.failed) {
            // A failed lane holds its state: identity, no control.
            for i in 0..NX {
                for j in 0..NX {
                    let id = F64x8::splat(if i == j { 1.0 } else { 0.0 });
                    lin.a[i][j] = F64x8::select(next.failed, id, lin.a[i][j]);
                }
                lin.b[i] = F64x8::select(next.failed, zero, lin.b[i]);
            }
            lin.drate_dsteer = F64x8::select(next.failed, zero, lin.drate_dsteer);
            lin.drate_du = F64x8::select(next.failed, zero, lin.drate_du);
        }
        (next, lin)
    }
}

/// The period's end state, with failed lanes (non-finite or absurd) held at `x`.
#[inline(always)]
fn checked(x: &State, next: State, ds: F64x8, rate: F64x8) -> Next {
    let mut finite = ds.is_finite();
    for v in &next {
        finite = finite & v.is_finite();
    }
    let ok =
        finite & next[2].abs().lt(F64x8::splat(ABSURD_VY_MPS)) & next[3].abs().lt(F64x8::splat(ABSURD_YAW_RATE_RADPS));
    let mut out = *x;
    for (o, n) in out.iter_mut().zip(next) {
        *o = F64x8::select(ok, n, *o);
    }
    Next { x: out, ds_m: F64x8::select(ok, ds, F64x8::splat(0.0)), rate_radps: rate, failed: !ok }
}

/// The pose (`x`, `y`, `yaw`) in the frame of the foot point (heading 0) projected onto
/// the arc of curvature `kappa` through it (`docs/equations.md` §5's exact arc
/// projection): (e_y [m], e_ψ [rad], distance along the arc [m]).
#[inline(always)]
pub(super) fn project<T: Real>(x: T, y: T, yaw: T, kappa: T) -> (T, T, T) {
    let one = T::splat(1.0);
    let ka = kappa * x;
    let kb = one - kappa * y;
    let d2 = (ka * ka + kb * kb).max(T::splat(1e-12));
    let dist = d2.sqrt();
    let straight = kappa.abs().lt(T::splat(STRAIGHT_1PM));
    let ds = T::select(straight, x, atan2(ka, kb) / T::select(straight, one, kappa));
    let e_y = (T::splat(2.0) * y - kappa * (x * x + y * y)) / (one + dist);
    (e_y, wrap_angle(yaw - kappa * ds), ds)
}
