//! The forward pass: a lane group's trajectories over the horizon, under open-loop
//! controls (the warm start, or the cold start's steering towards the steady-state
//! angle) or the iLQR policy around a reference at a step size, with their cost; on
//! dual numbers it also keeps each stage's derivatives ([`Model::step_linear`]). Each
//! kind of rollout is one kernel, compiled once per SIMD level and tire law.

use carpool_dynamics::dynamic::{Chassis, TireLaw};
use carpool_dynamics::simd::{SimdKernel, SimdLevel};
use carpool_dynamics::{F64x8, Mask8, Real};

use super::cost::{References, Weights};
use super::model::{Linear, Model, NX, Next, State, VehicleDual};
use super::preview::{Distances, RoadAhead};
use crate::road::wrap_angle;

/// A lane group's trajectory over a horizon of H stages.
#[derive(Debug, Clone)]
pub(super) struct Trajectory {
    /// States x_0 … x_H.
    pub x: Vec<State>,
    /// Controls u_0 … u_{H−1}, in [−1, 1].
    pub u: Vec<F64x8>,
    /// Distance along the road from x_0 to each state, m.
    pub s: Vec<F64x8>,
    /// Curvature at each state x_1 … x_H (its references'), 1/m.
    pub kappa_ref: Vec<F64x8>,
    /// Steering rate of each period, rad/s.
    pub rate: Vec<F64x8>,
    /// The total cost (∞ where a prediction failed).
    pub cost: F64x8,
}

impl Trajectory {
    pub fn new(horizon: usize) -> Self {
        let z = F64x8::splat(0.0);
        Self {
            x: vec![[z; NX]; horizon + 1],
            u: vec![z; horizon],
            s: vec![z; horizon + 1],
            kappa_ref: vec![z; horizon],
            rate: vec![z; horizon],
            cost: z,
        }
    }

    /// Takes `other`'s lanes where `mask` is set.
    pub fn take(&mut self, mask: Mask8, other: &Self) {
        let sel = |a: &mut F64x8, b: &F64x8| *a = F64x8::select(mask, *b, *a);
        for (a, b) in self.x.iter_mut().zip(&other.x) {
            for (p, q) in a.iter_mut().zip(b) {
                sel(p, q);
            }
        }
        for (mine, theirs) in [
            (&mut self.u, &other.u),
            (&mut self.s, &other.s),
            (&mut self.kappa_ref, &other.kappa_ref),
            (&mut self.rate, &other.rate),
        ] {
            for (a, b) in mine.iter_mut().zip(theirs) {
                sel(a, b);
            }
        }
        sel(&mut self.cost, &other.cost);
    }
}

/// The feedback policy of a backward pass: u_k = ū_k + α·k_k + K_k·(x_k − x̄_k).
#[derive(Debug, Clone)]
pub(super) struct Policy {
    /// Feed-forward steps k_k.
    pub step: Vec<F64x8>,
    /// Feedback gains K_k.
    pub gain: Vec<State>,
}

impl Policy {
    pub fn new(horizon: usize) -> Self {
        Self { step: vec![F64x8::splat(0.0); horizon], gain: vec![[F64x8::splat(0.0); NX]; horizon] }
    }
}

/// How a rollout chooses its controls.
#[derive(Debug, Clone, Copy)]
pub(super) enum Controls<'a> {
    /// These controls (per stage), except in the `cold` lanes, which steer towards the
    /// steady-state angle of the curvature ahead as fast as the box allows.
    Open { u: &'a [F64x8], cold: Mask8 },
    /// The policy around `reference` at step size `alpha`.
    Feedback { reference: &'a Trajectory, policy: &'a Policy, alpha: F64x8 },
}

/// What a rollout reads of a lane group besides its controls.
#[derive(Debug, Clone, Copy)]
pub(super) struct Problem<'a> {
    /// The model.
    pub model: &'a Model,
    /// The cost's weights.
    pub weights: &'a Weights,
    /// The preview distances.
    pub dist: &'a Distances,
    /// The group's road ahead.
    pub road: &'a RoadAhead,
    /// The group's references.
    pub refs: &'a References,
    /// The start state x_0.
    pub x0: State,
    /// The speed held over the horizon, m/s.
    pub vx: F64x8,
}

/// The model's period as a rollout takes it, plain or with its derivatives.
trait Period {
    /// Stage `k`'s period.
    fn period(&mut self, k: usize, x: &State, u: F64x8, vx: F64x8, kappa: F64x8) -> Next;
}

struct Plain<'a, L> {
    tire: L,
    model: &'a Model,
    chassis: Chassis<F64x8>,
}

impl<L: TireLaw> Period for Plain<'_, L> {
    #[inline(always)]
    fn period(&mut self, _k: usize, x: &State, u: F64x8, vx: F64x8, kappa: F64x8) -> Next {
        self.model.step(self.tire, &self.chassis, x, u, vx, kappa)
    }
}

struct Linearized<'a, L> {
    tire: L,
    model: &'a Model,
    chassis: Chassis<VehicleDual>,
    lin: &'a mut [Linear],
}

impl<L: TireLaw> Period for Linearized<'_, L> {
    #[inline(always)]
    fn period(&mut self, k: usize, x: &State, u: F64x8, vx: F64x8, kappa: F64x8) -> Next {
        let (next, lin) = self.model.step_linear(self.tire, &self.chassis, x, u, vx, kappa);
        self.lin[k] = lin;
        next
    }
}

/// Simulates `controls` from `p.x0` into `out` with its cost (compiled per SIMD level).
#[inline(always)]
pub(super) fn simulate<L: TireLaw>(tire: L, p: &Problem<'_>, controls: Controls<'_>, out: &mut Trajectory) {
    struct Kernel<'a, L> {
        tire: L,
        p: &'a Problem<'a>,
        controls: Controls<'a>,
        out: &'a mut Trajectory,
    }
    impl<L: TireLaw> SimdKernel for Kernel<'_, L> {
        type Output = ();
        #[inline(always)]
        fn run(self) {
            let period = Plain { tire: self.tire, model: self.p.model, chassis: self.p.model.chassis() };
            rollout(self.p, self.controls, self.out, period);
        }
    }
    SimdLevel::detect().run(Kernel { tire, p, controls, out });
}

/// [`simulate`] on dual numbers: also each stage's derivatives into `lin` (the states
/// have the same bits).
#[inline(always)]
pub(super) fn linearize<L: TireLaw>(
    tire: L,
    p: &Problem<'_>,
    controls: Controls<'_>,
    out: &mut Trajectory,
    lin: &mut [Linear],
) {
    struct Kernel<'a, L> {
        tire: L,
        p: &'a Problem<'a>,
        controls: Controls<'a>,
        out: &'a mut Trajectory,
        lin: &'a mut [Linear],
    }
    impl<L: TireLaw> SimdKernel for Kernel<'_, L> {
        type Output = ();
        #[inline(always)]
        fn run(self) {
            let period =
                Linearized { tire: self.tire, model: self.p.model, chassis: self.p.model.chassis(), lin: self.lin };
            rollout(self.p, self.controls, self.out, period);
        }
    }
    SimdLevel::detect().run(Kernel { tire, p, controls, out, lin });
}

#[inline(always)]
fn rollout<P: Period>(p: &Problem<'_>, controls: Controls<'_>, out: &mut Trajectory, mut period: P) {
    let h = out.u.len();
    let m = p.model;
    let half = F64x8::splat(0.5 * m.dt_s()) * p.vx;
    let (one, zero) = (F64x8::splat(1.0), F64x8::splat(0.0));
    out.x[0] = p.x0;
    out.s[0] = zero;
    let mut cost = zero;
    let mut failed = Mask8::splat(false);
    for k in 0..h {
        let xk = out.x[k];
        let sk = out.s[k];
        let kappa = p.road.curvature_at(p.dist, sk + half);
        let mut u = match controls {
            Controls::Open { u, cold } => {
                let mut u = u[k];
                if !F64x8::all(!cold) {
                    let want = p.refs.steer(p.road.curvature_at(p.dist, sk + half + half));
                    let guess = if m.rate_rad > 0.0 {
                        (want - xk[4]) / F64x8::splat(m.rate_rad)
                    } else {
                        want / F64x8::splat(m.max_steer_rad)
                    };
                    u = F64x8::select(cold, guess, u);
                }
                u
            }
            Controls::Feedback { reference, policy, alpha } => {
                let mut u = reference.u[k] + alpha * policy.step[k];
                let (xr, gain) = (&reference.x[k], &policy.gain[k]);
                for j in 0..NX {
                    let d = xk[j] - xr[j];
                    u = u + gain[j] * if j == 1 { wrap_angle(d) } else { d };
                }
                u
            }
        };
        u = u.clamp(-one, one);
        let next = period.period(k, &xk, u, p.vx, kappa);
        failed = failed | next.failed;
        let s1 = sk + next.ds_m;
        let kappa_ref = p.road.curvature_at(p.dist, s1);
        let factor = if k + 1 == h { p.weights.terminal } else { 1.0 };
        cost = cost + p.weights.state(p.refs, &next.x, kappa_ref, factor) + p.weights.control(u, next.rate_radps);
        out.x[k + 1] = next.x;
        out.s[k + 1] = s1;
        out.u[k] = u;
        out.kappa_ref[k] = kappa_ref;
        out.rate[k] = next.rate_radps;
    }
    let bad = failed | !cost.is_finite();
    out.cost = F64x8::select(bad, F64x8::splat(f64::INFINITY), cost);
}
