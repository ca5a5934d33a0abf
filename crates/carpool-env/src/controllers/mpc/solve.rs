//! The iLQR iterations of one lane group: the derivatives along the current trajectory
//! (its rollout on dual numbers), a backward pass, and a backtracking line search over
//! step sizes, each env keeping its own step; the Levenberg–Marquardt μ per env.

use carpool_dynamics::dynamic::TireLaw;
use carpool_dynamics::{F64x8, Mask8, Real};

use super::backward::backward;
use super::forward::{Controls, Policy, Problem, Trajectory, linearize, simulate};
use super::model::Linear;

/// Step sizes the line search tries, in order: each env takes the first that lowers its
/// cost.
pub(super) const ALPHAS: [f64; 3] = [1.0, 0.5, 0.2];

/// μ after a rejected step: at least this, × [`MU_GROWTH`].
const MU_START: f64 = 1.0;
/// μ's factor after a rejected step (and divisor after a full one).
const MU_GROWTH: f64 = 4.0;
/// μ's largest value.
const MU_MAX: f64 = 1e8;
/// Below this μ is 0.
const MU_FLOOR: f64 = 1e-6;
/// An env whose expected improvement is below this is converged: no step.
const MIN_EXPECTED_IMPROVEMENT: f64 = 1e-12;

/// A lane group's scratch space over the horizon (allocated once per chunk).
#[derive(Debug, Clone)]
pub(super) struct Workspace {
    /// The current trajectory (the solution once solved).
    pub t: Trajectory,
    /// A line-search candidate.
    cand: Trajectory,
    /// The accepted candidates.
    best: Trajectory,
    /// The stage derivatives along `t`.
    lin: Vec<Linear>,
    policy: Policy,
    /// Open-loop controls of the next rollout (the warm start).
    pub u_open: Vec<F64x8>,
}

impl Workspace {
    pub fn new(horizon: usize) -> Self {
        let z = F64x8::splat(0.0);
        let zero_lin = Linear { a: [[z; 5]; 5], b: [z; 5], drate_dsteer: z, drate_du: z };
        Self {
            t: Trajectory::new(horizon),
            cand: Trajectory::new(horizon),
            best: Trajectory::new(horizon),
            lin: vec![zero_lin; horizon],
            policy: Policy::new(horizon),
            u_open: vec![z; horizon],
        }
    }

    /// The rollout of `u_open` (steering towards the steady state in `cold` lanes) into
    /// `t` with its derivatives: the forward pass and the Jacobians of one iteration.
    pub fn linearize<L: TireLaw>(&mut self, tire: L, p: &Problem<'_>, cold: Mask8) {
        linearize(tire, p, Controls::Open { u: &self.u_open, cold }, &mut self.t, &mut self.lin);
    }

    /// The rollout of `u_open` into `t` without derivatives (for timing the forward
    /// pass alone).
    pub fn simulate<L: TireLaw>(&mut self, tire: L, p: &Problem<'_>, cold: Mask8) {
        simulate(tire, p, Controls::Open { u: &self.u_open, cold }, &mut self.t);
    }

    /// Solves the group's problem from the warm start `u_open` (`cold` lanes start from
    /// the steady-state steering instead) with `iterations` iLQR iterations, updating
    /// each lane's `mu`. The solution is `t`; returns the cost of the initial guess.
    pub fn solve<L: TireLaw>(
        &mut self,
        tire: L,
        p: &Problem<'_>,
        cold: Mask8,
        iterations: usize,
        mu: &mut F64x8,
    ) -> F64x8 {
        let zero = F64x8::splat(0.0);
        *mu = F64x8::select(cold, zero, *mu);
        self.linearize(tire, p, cold);
        let cost_start = self.t.cost;
        for it in 0..iterations {
            if it > 0 {
                // The derivatives along the accepted trajectory (its controls replayed:
                // the same states, bit for bit).
                self.u_open.copy_from_slice(&self.t.u);
                self.linearize(tire, p, Mask8::splat(false));
            }
            let dv = backward(p.weights, p.refs, &self.t, &self.lin, *mu, &mut self.policy);
            let active = !(-dv).lt(F64x8::splat(MIN_EXPECTED_IMPROVEMENT));
            if F64x8::all(!active) {
                break;
            }
            let mut accepted = Mask8::splat(false);
            let mut full = Mask8::splat(false);
            for (i, alpha) in ALPHAS.iter().enumerate() {
                let controls =
                    Controls::Feedback { reference: &self.t, policy: &self.policy, alpha: F64x8::splat(*alpha) };
                simulate(tire, p, controls, &mut self.cand);
                let better = active & !accepted & self.cand.cost.lt(self.t.cost);
                self.best.take(better, &self.cand);
                accepted = accepted | better;
                if i == 0 {
                    full = better;
                }
                // Lanes that took a step ignore the smaller ones: stop once none is left.
                if F64x8::all(accepted | !active) {
                    break;
                }
            }
            self.t.take(accepted, &self.best);
            let eased = *mu / F64x8::splat(MU_GROWTH);
            let eased = F64x8::select(eased.lt(F64x8::splat(MU_FLOOR)), zero, eased);
            let grown = (*mu * F64x8::splat(MU_GROWTH)).max(F64x8::splat(MU_START)).min(F64x8::splat(MU_MAX));
            *mu = F64x8::select(full, eased, F64x8::select(active & !accepted, grown, *mu));
        }
        cost_start
    }
}
