//! What the MPC keeps of each env between calls: its last plan (the warm start of the
//! next solve, shifted by one step), μ, and the filters of the noisy held steer and
//! speed; and when an env starts cold instead.
//!
//! An env starts cold (u from the steady-state steering guess, μ = 0, filters at the
//! observation) on its first call, after [`super::Mpc::reset`], when the engine's
//! episode step count of the env goes back, and when its observation is far from what
//! the previous plan predicted (|ΔVx| > 4 m/s, |Δe_y| > 0.5 m or |Δe_ψ| > 0.15 rad). A
//! missed restart costs a worse initial guess and a few steps of filter transient.

use crate::road::wrap_angle;

use super::model::NX;

/// Jumps between the plan's prediction and the observation beyond which an env starts
/// cold: speed m/s, lateral error m, heading error rad.
const RESET_SPEED_MPS: f64 = 4.0;
const RESET_E_Y_M: f64 = 0.5;
const RESET_E_PSI_RAD: f64 = 0.15;

/// One env's scalars.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct EnvMemory {
    /// Whether `plan` holds a solve of this env.
    pub has_plan: bool,
    /// Start the next solve cold.
    pub cold: bool,
    /// Levenberg–Marquardt μ.
    pub mu: f64,
    /// The filtered speed, m/s.
    pub vx_est: f64,
    /// The engine's episode step count at the last call, when given.
    pub steps: Option<u32>,
    /// The plan's cost.
    pub cost: f64,
    /// The cost of the plan's initial guess (warm start or cold guess).
    pub cost_start: f64,
}

/// Every env's memory; the plans as flat arrays, env-major.
#[derive(Debug, Clone, Default)]
pub(super) struct MpcMemory {
    /// Envs.
    pub n: usize,
    pub envs: Vec<EnvMemory>,
    /// Controls, n × H.
    pub u: Vec<f64>,
    /// States, n × (H+1) × 5.
    pub x: Vec<f64>,
    /// Distances along the road, n × (H+1), m.
    pub s: Vec<f64>,
}

/// A contiguous range of envs' memory.
#[derive(Debug)]
pub(super) struct MemoryChunk<'a> {
    pub envs: &'a mut [EnvMemory],
    pub u: &'a mut [f64],
    pub x: &'a mut [f64],
    pub s: &'a mut [f64],
}

impl MpcMemory {
    /// Sized for `n` envs and horizon `h`; a new size forgets every plan.
    pub fn resize(&mut self, n: usize, h: usize) {
        if n != self.n || self.u.len() != n * h {
            *self = Self {
                n,
                envs: vec![EnvMemory::default(); n],
                u: vec![0.0; n * h],
                x: vec![0.0; n * (h + 1) * NX],
                s: vec![0.0; n * (h + 1)],
            };
        }
    }

    /// The memory in chunks of `rows` envs.
    pub fn chunks(&mut self, rows: usize, h: usize) -> impl Iterator<Item = MemoryChunk<'_>> {
        self.envs
            .chunks_mut(rows)
            .zip(self.u.chunks_mut(rows * h))
            .zip(self.x.chunks_mut(rows * (h + 1) * NX))
            .zip(self.s.chunks_mut(rows * (h + 1)))
            .map(|(((envs, u), x), s)| MemoryChunk { envs, u, x, s })
    }
}

/// What one env's solve starts from.
#[derive(Debug, Clone, Copy)]
pub(super) struct Start {
    /// x_0, with the filtered held steer.
    pub x0: [f64; NX],
    /// The filtered speed, m/s.
    pub vx: f64,
    /// Start cold.
    pub cold: bool,
}

/// Filter gains.
#[derive(Debug, Clone, Copy)]
pub(super) struct Filters {
    /// Of the held steer.
    pub steer: f64,
    /// Of the speed (1 with a longitudinal action: the speed changes).
    pub speed: f64,
}

impl EnvMemory {
    /// Decides whether the env starts cold and filters its observation `x0` (speed
    /// `vx_mps`) against its last plan's predicted next state `x1`; `steps` is the
    /// engine's episode step count, when known. Updates the memory's filter and steps
    /// (not the plan).
    pub fn start(&mut self, x0: [f64; NX], vx_mps: f64, x1: &[f64], steps: Option<u32>, f: Filters) -> Start {
        let mut x0 = x0;
        let mut cold = !self.has_plan || self.cold;
        if self.has_plan {
            cold |= (vx_mps - self.vx_est).abs() > RESET_SPEED_MPS
                || (x0[0] - x1[0]).abs() > RESET_E_Y_M
                || wrap_angle(x0[1] - x1[1]).abs() > RESET_E_PSI_RAD;
            if let (Some(now), Some(before)) = (steps, self.steps) {
                cold |= now < before;
            }
        }
        let vx = if cold {
            vx_mps
        } else {
            // The held steer: the plan's prediction from the last command, corrected by
            // the observed one (with noise up to the rate limit's step per period).
            x0[4] = x1[4] + f.steer * (x0[4] - x1[4]);
            self.vx_est + f.speed * (vx_mps - self.vx_est)
        };
        self.vx_est = vx;
        self.steps = steps;
        Start { x0, vx, cold }
    }
}
