//! Nonlinear model-predictive lane keeping: iLQR on the task's own vehicle model, at its
//! nominal parameters, batched over envs eight at a time on SIMD lanes.
//!
//! Every control step [`Mpc::act`] solves, for each env, the finite-horizon problem
//!
//! ```text
//! minimize over u_0 … u_{H−1} ∈ [−1, 1]:   Σ_k ℓ(x_k, u_k) + ℓ_H(x_H)
//! subject to x_{k+1} = f(x_k, u_k; κ),  x_0 = the (filtered) observation,
//! ```
//!
//! by iterative LQR, warm started from the previous step's solution shifted by one
//! step, and applies u_0.
//!
//! * **Model** ([`model`]): the one the env integrates, at the task's *nominal*
//!   parameters — the design vehicle, the task's tire model and friction, its nominal
//!   actuator lag; not the per-env randomized truth, which a baseline does not know —
//!   through the engine's own actuator, tire, integrator and sub-step code, started in
//!   the road frame at the foot point and projected onto an arc of the previewed
//!   curvature (the observation's previews, interpolated in distance, [`preview`]). The
//!   speed is held at the filtered observed speed (a longitudinal action's acceleration
//!   is 0). With a steering rate limit the control is the rate command, so that the
//!   limit is the box on u; the steering angle limit enters through a clip.
//! * **Derivatives**: exact, from dual numbers run through the same code (the values of
//!   the dual pass have the bits of the plain one), at the task's own sub-steps.
//! * **Cost** ([`cost`]): Gauss–Newton, quadratic in e_y, the heading error and steer
//!   about their steady-state values on the curvature at each state, the steering rate
//!   and the control; the weights are [`MpcGains`].
//! * **Solver** ([`solve`]): per iteration the derivatives along the trajectory, the
//!   regularized, clamped backward pass ([`backward`]), and a forward pass
//!   ([`forward`]) at step sizes 1, 0.5, 0.2 in turn, each env taking the first that
//!   lowers its cost (else keeping its trajectory, and its μ grows ×4; μ shrinks ×4
//!   after a full step). A fixed iteration budget (real-time iteration: warm started,
//!   one per step by default); an env whose expected improvement is negligible takes no
//!   step.
//! * **Filters and restarts** ([`memory`]): the held steer and the speed are filtered
//!   (the hard task's sensor noise is as large as the steering the rate limit allows
//!   per period, and the rate command is relative to the held steer); restarts are
//!   detected.
//!
//! Each env's computation depends on its own row and memory alone (the lane groups'
//! arithmetic is lane-wise and IEEE-exact), so the actions are the same bits however a
//! batch is split into [`MpcChunk`]s, and whatever thread runs each: this crate owns no
//! threads; a caller runs the chunks of [`Mpc::chunks`] where it likes.
//!
//! Limits: nominal parameters only (no estimation of μ, stiffness or lag); the speed is
//! held over the horizon; the road beyond the preview keeps its last previewed
//! curvature.

mod backward;
mod cost;
mod forward;
mod gains;
mod memory;
mod model;
mod preview;
mod solve;

use carpool_dynamics::dynamic::{FialaTire, LinearTire, TireLaw};
use carpool_dynamics::{F64x8, LANES, Mask8, Real, TireModel};

pub use gains::{DEFAULT_HORIZON, DEFAULT_ITERATIONS, MAX_HORIZON, MAX_ITERATIONS, MpcGains};

use super::gains::{Gains, NamedGains};
use super::{ControllerError, ObsReader, TaskInfo};
use cost::{References, Weights};
use forward::Problem;
use memory::{Filters, MemoryChunk, MpcMemory};
use model::{Model, NX};
use preview::{Distances, RoadAhead};
use solve::Workspace;

/// Slowest speed the model predicts at, m/s.
const MIN_SPEED_MPS: f64 = 0.1;

/// The MPC for a task's observation batches (see the module docs). Unlike the
/// stateless [`super::Controller`]s it keeps a plan per env between calls: feed it one
/// batch's consecutive observations, and [`Mpc::reset`] envs whose episodes restart
/// when that is known.
#[derive(Debug, Clone)]
pub struct Mpc {
    solver: Solver,
    memory: MpcMemory,
}

/// What the MPC knows of the task, fixed at construction.
#[derive(Debug, Clone)]
struct Solver {
    reader: ObsReader,
    obs_dim: usize,
    action_dim: usize,
    gains: MpcGains,
    horizon: usize,
    iterations: usize,
    model: Model,
    weights: Weights,
    dist: Distances,
    filters: Filters,
}

/// Which work a chunk does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MpcPass {
    /// The whole control step: the solve, the actions, the memory (the default).
    Solve,
    /// The rollout of the warm start alone, plain: the forward pass of an iteration
    /// (for timing; writes nothing).
    Forward,
    /// The rollout of the warm start on dual numbers: the forward pass and the stage
    /// Jacobians of an iteration (for timing; writes nothing).
    Jacobians,
}

/// The work of one contiguous range of envs in a control step, independent of every
/// other chunk's: run them in any order, on any threads ([`MpcChunk::run`]).
#[derive(Debug)]
pub struct MpcChunk<'a> {
    solver: &'a Solver,
    obs: &'a [f32],
    actions: &'a mut [f32],
    steps: Option<&'a [u32]>,
    memory: MemoryChunk<'a>,
    pass: MpcPass,
}

/// One period of the prediction model ([`Mpc::predict`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MpcPrediction {
    /// The state after the period (the start state where the prediction failed).
    pub x: [f64; 5],
    /// Distance travelled along the road, m.
    pub ds_m: f64,
    /// Steering rate over the period, rad/s.
    pub rate_radps: f64,
    /// Whether the prediction failed (non-finite or absurd).
    pub failed: bool,
    /// ∂x'/∂x, `a[i][j]` = ∂x'_i/∂x_j (NaN without derivatives).
    pub a: [[f64; 5]; 5],
    /// ∂x'/∂u (NaN without derivatives).
    pub b: [f64; 5],
}

/// The last solve's plan of every env, env-major.
#[derive(Debug, Clone, Copy)]
pub struct MpcPlan<'a> {
    /// Envs.
    pub n: usize,
    /// Horizon H.
    pub horizon: usize,
    /// Predicted states x_0 … x_H (e_y [m], e_ψ [rad], Vy [m/s], r [rad/s], δ [rad]),
    /// n × (H+1) × 5.
    pub x: &'a [f64],
    /// Controls u_0 … u_{H−1} in [−1, 1] (rate commands with a rate limit, else
    /// actions), n × H.
    pub u: &'a [f64],
    /// Distance along the road of each state, n × (H+1), m.
    pub s_m: &'a [f64],
    memory: &'a MpcMemory,
}

impl MpcPlan<'_> {
    /// Each env's plan cost (∞ where its prediction failed; 0 before its first solve).
    pub fn cost(&self) -> Vec<f64> {
        self.memory.envs.iter().map(|e| e.cost).collect()
    }

    /// Each env's cost of the initial guess (the warm start, or the cold guess) before
    /// the iterations.
    pub fn cost_start(&self) -> Vec<f64> {
        self.memory.envs.iter().map(|e| e.cost_start).collect()
    }
}

impl Mpc {
    /// The MPC for the task described by `info`: the defaults, then the task's tuned
    /// gains (`[controllers.mpc]`), then `gains` (names of [`MpcGains`]).
    pub fn new(info: &TaskInfo, gains: Gains<'_>) -> Result<Self, ControllerError> {
        let gains = MpcGains::from_pairs(&info.gains_for(MpcGains::CONTROLLER, gains))?;
        let reader = ObsReader::new(info);
        let dist = Distances::of(&reader.preview(&vec![0.0; info.obs_dim()]));
        let solver = Solver {
            obs_dim: info.obs_dim(),
            action_dim: info.action_dim,
            horizon: gains.horizon_steps(),
            iterations: gains.iteration_count(),
            model: Model::new(info),
            weights: Weights::new(&gains),
            dist,
            filters: Filters {
                steer: gains.steer_filter,
                speed: if info.action_dim > 1 { 1.0 } else { gains.speed_filter },
            },
            gains,
            reader,
        };
        Ok(Self { solver, memory: MpcMemory::default() })
    }

    /// The options in use.
    pub fn gains(&self) -> &MpcGains {
        &self.solver.gains
    }

    /// The horizon H, control steps.
    pub fn horizon(&self) -> usize {
        self.solver.horizon
    }

    /// iLQR iterations per control step.
    pub fn iterations(&self) -> usize {
        self.solver.iterations
    }

    /// Observation length it reads.
    pub fn obs_dim(&self) -> usize {
        self.solver.obs_dim
    }

    /// Action length it writes.
    pub fn action_dim(&self) -> usize {
        self.solver.action_dim
    }

    /// Envs of the last batch (0 before the first, and after [`Mpc::reset`] of all).
    pub fn num_envs(&self) -> usize {
        self.memory.n
    }

    /// Forgets the plan of every env (`mask` None: the next batch may have any size) or
    /// of the envs where `mask` (one per env of the last batch) is set: their next solve
    /// starts cold.
    pub fn reset(&mut self, mask: Option<&[bool]>) -> Result<(), ControllerError> {
        let Some(mask) = mask else {
            self.memory = MpcMemory::default();
            return Ok(());
        };
        if self.memory.n == 0 {
            return Ok(());
        }
        if mask.len() != self.memory.n {
            return Err(ControllerError::Shape { what: "mpc reset mask", got: mask.len(), expected: self.memory.n });
        }
        for (env, &m) in self.memory.envs.iter_mut().zip(mask) {
            env.cold |= m;
        }
        Ok(())
    }

    /// One control step for a batch: `obs` is N × obs_dim, `actions` N × action_dim
    /// (row-major; steer command, a second, acceleration component 0); `episode_steps`
    /// (N, optional) the engine's episode step count of each env (an env whose count goes
    /// back starts cold). A batch of another size than the last forgets every plan.
    pub fn act(
        &mut self,
        obs: &[f32],
        actions: &mut [f32],
        episode_steps: Option<&[u32]>,
    ) -> Result<(), ControllerError> {
        let n = obs.len() / self.solver.obs_dim.max(1);
        for chunk in self.chunks(obs, actions, episode_steps, n.max(1), MpcPass::Solve)? {
            chunk.run();
        }
        Ok(())
    }

    /// [`Mpc::act`] (or, with `pass`, a part of its work) as independent chunks of
    /// `rows` envs each (rounded up to whole lane groups of [`LANES`]; the last may be
    /// shorter): run every chunk to complete the step.
    pub fn chunks<'a>(
        &'a mut self,
        obs: &'a [f32],
        actions: &'a mut [f32],
        episode_steps: Option<&'a [u32]>,
        rows: usize,
        pass: MpcPass,
    ) -> Result<Vec<MpcChunk<'a>>, ControllerError> {
        let s = &self.solver;
        let (od, ad, h) = (s.obs_dim, s.action_dim, s.horizon);
        if !obs.len().is_multiple_of(od) {
            return Err(ControllerError::Shape { what: "obs", got: obs.len(), expected: (obs.len() / od) * od });
        }
        let n = obs.len() / od;
        if actions.len() != n * ad {
            return Err(ControllerError::Shape { what: "actions", got: actions.len(), expected: n * ad });
        }
        if let Some(steps) = episode_steps
            && steps.len() != n
        {
            return Err(ControllerError::Shape { what: "episode_steps", got: steps.len(), expected: n });
        }
        if pass == MpcPass::Solve {
            self.memory.resize(n, h);
        } else if n != self.memory.n {
            // A timing pass reads the plans of the last solve and must leave them be: it
            // runs on that solve's batch only (a resize would forget every plan).
            return Err(ControllerError::Shape {
                what: "obs of a timing pass (the last solve's batch)",
                got: obs.len(),
                expected: self.memory.n * od,
            });
        }
        if n == 0 {
            return Ok(Vec::new());
        }
        let rows = rows.max(1).div_ceil(LANES) * LANES;
        let solver = &self.solver;
        let mut out = Vec::with_capacity(n.div_ceil(rows));
        let mut steps = episode_steps.map(|s| s.chunks(rows));
        for ((memory, o), a) in
            self.memory.chunks(rows, h).zip(obs.chunks(rows * od)).zip(actions.chunks_mut(rows * ad))
        {
            let steps = steps.as_mut().and_then(|s| s.next());
            out.push(MpcChunk { solver, obs: o, actions: a, steps, memory, pass });
        }
        Ok(out)
    }

    /// One period of the prediction model from state `x` (e_y [m], e_ψ [rad], Vy [m/s],
    /// r [rad/s], held δ [rad]) with control `u` at speed `vx_mps` on a road of curvature
    /// `kappa_1pm`; with `derivatives`, from the dual pass, with its A and B (the states
    /// have the same bits either way).
    pub fn predict(&self, x: &[f64; 5], u: f64, vx_mps: f64, kappa_1pm: f64, derivatives: bool) -> MpcPrediction {
        match self.solver.model.tire() {
            TireModel::Linear => self.predict_with(LinearTire, x, u, vx_mps, kappa_1pm, derivatives),
            TireModel::Fiala => self.predict_with(FialaTire, x, u, vx_mps, kappa_1pm, derivatives),
        }
    }

    fn predict_with<L: TireLaw>(
        &self,
        tire: L,
        x: &[f64; 5],
        u: f64,
        vx: f64,
        kappa: f64,
        derivatives: bool,
    ) -> MpcPrediction {
        let m = &self.solver.model;
        let (xs, us, vs, ks) = (x.map(F64x8::splat), F64x8::splat(u), F64x8::splat(vx), F64x8::splat(kappa));
        let lane = |v: F64x8| v.lane(0);
        let (next, a, b) = if derivatives {
            let (next, lin) = m.step_linear(tire, &m.chassis(), &xs, us, vs, ks);
            (next, lin.a.map(|r| r.map(lane)), lin.b.map(lane))
        } else {
            (m.step(tire, &m.chassis(), &xs, us, vs, ks), [[f64::NAN; NX]; NX], [f64::NAN; NX])
        };
        MpcPrediction {
            x: next.x.map(lane),
            ds_m: lane(next.ds_m),
            rate_radps: lane(next.rate_radps),
            failed: next.failed.lane(0),
            a,
            b,
        }
    }

    /// The action [−1, 1] the MPC sends for control `u` with held steer `steer_rad` (the
    /// rate command with a rate limit, else `u`).
    pub fn command(&self, steer_rad: f64, u: f64) -> f64 {
        self.solver.model.command(steer_rad, u)
    }

    /// The last solve's plan.
    pub fn plan(&self) -> MpcPlan<'_> {
        let m = &self.memory;
        MpcPlan { n: m.n, horizon: self.solver.horizon, x: &m.x, u: &m.u, s_m: &m.s, memory: m }
    }
}

impl MpcChunk<'_> {
    /// Does the chunk's work (its arithmetic compiled per SIMD level; the same bits on
    /// each).
    pub fn run(self) {
        match self.solver.model.tire() {
            TireModel::Linear => self.solve(LinearTire),
            TireModel::Fiala => self.solve(FialaTire),
        }
    }

    fn solve<L: TireLaw>(self, tire: L) {
        let s = self.solver;
        let (od, ad, h) = (s.obs_dim, s.action_dim, s.horizon);
        let n = self.obs.len() / od;
        let mut ws = Workspace::new(h);
        let zero = F64x8::splat(0.0);
        let parked = s.reader.preview(&vec![0.0; od]);
        for g in 0..n.div_ceil(LANES) {
            let first = g * LANES;
            let lanes = LANES.min(n - first);
            // The group's start: each lane's observation, filtered against its plan;
            // the lanes beyond the batch hold a parked vehicle on a straight road.
            let mut x0 = [zero; NX];
            let mut vx = F64x8::splat(MIN_SPEED_MPS);
            let mut mu = zero;
            let mut cold = Mask8::splat(true);
            let mut previews = [parked; LANES];
            for (l, p) in previews.iter_mut().enumerate() {
                let Some(i) = (l < lanes).then_some(first + l) else { continue };
                let row = &self.obs[i * od..(i + 1) * od];
                let e = s.reader.errors(row);
                *p = s.reader.preview(row);
                let obs_x = [e.e_y_m, e.e_psi_rad, e.vy_mps, e.yaw_rate_radps, e.steer_rad];
                let mut env = self.memory.envs[i];
                let x1 = &self.memory.x[i * (h + 1) * NX + NX..i * (h + 1) * NX + 2 * NX];
                let steps = self.steps.map(|st| st[i]);
                let start = env.start(obs_x, e.speed_mps.max(MIN_SPEED_MPS), x1, steps, s.filters);
                if self.pass == MpcPass::Solve {
                    self.memory.envs[i] = env;
                }
                for (c, v) in start.x0.iter().enumerate() {
                    x0[c].set_lane(l, *v);
                }
                vx.set_lane(l, start.vx);
                mu.set_lane(l, env.mu);
                cold.set_lane(l, start.cold);
                let plan_u = &self.memory.u[i * h..(i + 1) * h];
                for k in 0..h {
                    // The last plan shifted by one step, its last control repeated.
                    let warm = if env.has_plan { plan_u[(k + 1).min(h - 1)] } else { 0.0 };
                    ws.u_open[k].set_lane(l, warm);
                }
            }
            let road = RoadAhead::new(&s.dist, &previews);
            let refs = References::new(&s.model.vehicle, vx);
            let p = Problem { model: &s.model, weights: &s.weights, dist: &s.dist, road: &road, refs: &refs, x0, vx };
            let cost_start = match self.pass {
                MpcPass::Solve => ws.solve(tire, &p, cold, s.iterations, &mut mu),
                MpcPass::Forward => {
                    ws.simulate(tire, &p, cold);
                    continue;
                }
                MpcPass::Jacobians => {
                    ws.linearize(tire, &p, cold);
                    continue;
                }
            };
            let t = &ws.t;
            let command = s.model.command(x0[4], t.u[0]);
            for l in 0..lanes {
                let i = first + l;
                let c = command.lane(l);
                let a = &mut self.actions[i * ad..(i + 1) * ad];
                a[0] = if c.is_finite() { c.clamp(-1.0, 1.0) as f32 } else { 0.0 };
                a[1..].fill(0.0);
                let env = &mut self.memory.envs[i];
                env.has_plan = true;
                env.cold = false;
                env.mu = mu.lane(l);
                env.cost = t.cost.lane(l);
                env.cost_start = cost_start.lane(l);
                for k in 0..h {
                    self.memory.u[i * h + k] = t.u[k].lane(l);
                }
                for k in 0..=h {
                    self.memory.s[i * (h + 1) + k] = t.s[k].lane(l);
                    for c in 0..NX {
                        self.memory.x[(i * (h + 1) + k) * NX + c] = t.x[k][c].lane(l);
                    }
                }
            }
        }
    }
}
