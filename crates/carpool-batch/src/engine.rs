//! [`Engine`]: N envs of one task, stepped in parallel into the caller's buffers.

use std::sync::Arc;

use carpool_dynamics::LANES;
use carpool_dynamics::simd::{SimdKernel, SimdLevel};
use carpool_env::config::NonFiniteAction;
use carpool_env::rng::{EnvRng, env_stream};
use carpool_env::{BlockOut, BlockTask, EnvSpec};

use crate::buffers::check_len;
use crate::pool::ShardPool;
use crate::{AutoresetMode, BatchError, Seeds, StepBuffers};

/// How an engine is set up.
#[derive(Debug, Clone)]
pub struct EngineConfig {
    /// Number of envs N (≥ 1).
    pub num_envs: usize,
    /// Threads that step the envs, the calling thread included (it works alongside
    /// `num_threads − 1` threads of the engine's own pool); `None`: one per available
    /// core; 1 runs on the calling thread alone.
    pub num_threads: Option<usize>,
    /// What happens when an episode ends.
    pub autoreset: AutoresetMode,
    /// What a non-finite action does; `None`: what the task says
    /// ([`BlockTask::non_finite_actions`]).
    pub non_finite: Option<NonFiniteAction>,
    /// Global index of env 0 (a fleet member's first env), for the seed streams.
    pub env_index_offset: u64,
    /// Envs per parallel task (rounded up to a multiple of the lane count; default 512).
    pub chunk_envs: usize,
    /// SIMD level of the kernels; `None`: the widest the CPU has.
    pub simd: Option<SimdLevel>,
}

impl EngineConfig {
    /// Defaults for `num_envs` envs.
    pub fn new(num_envs: usize) -> Self {
        Self {
            num_envs,
            num_threads: None,
            autoreset: AutoresetMode::NextStep,
            non_finite: None,
            env_index_offset: 0,
            chunk_envs: 512,
            simd: None,
        }
    }
}

/// The batch engine.
pub struct Engine<T: BlockTask> {
    task: Arc<T>,
    num_envs: usize,
    autoreset: AutoresetMode,
    non_finite: NonFiniteAction,
    env_index_offset: u64,
    chunk_blocks: usize,
    simd: SimdLevel,
    num_threads: usize,
    pool: Option<ShardPool>,
    blocks: Vec<T::Block>,
    lanes: Vec<T::Lane>,
    rngs: Vec<EnvRng>,
    steps: Vec<u32>,
    pending_reset: Vec<bool>,
    terms: Vec<f32>,
    status: Vec<u8>,
    zeroed_actions: Vec<f32>,
}

impl<T: BlockTask> std::fmt::Debug for Engine<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Engine")
            .field("num_envs", &self.num_envs)
            .field("num_threads", &self.num_threads)
            .field("autoreset", &self.autoreset)
            .field("simd", &self.simd)
            .finish_non_exhaustive()
    }
}

/// A raw base pointer that may cross to the worker threads. Each parallel task forms
/// slices only over its own rows, so no two tasks alias.
#[derive(Clone, Copy)]
struct Rows<P>(*mut P);
unsafe impl<P> Send for Rows<P> {}
unsafe impl<P> Sync for Rows<P> {}

impl<P> Rows<P> {
    /// # Safety
    /// `[start, start + len)` must lie in the buffer and belong to the caller alone.
    #[inline(always)]
    unsafe fn slice<'a>(self, start: usize, len: usize) -> &'a mut [P] {
        // SAFETY: by the caller's contract.
        unsafe { std::slice::from_raw_parts_mut(self.0.add(start), len) }
    }
}

/// Base pointers of every output of one step.
#[derive(Clone, Copy)]
struct OutRows {
    obs: Rows<f32>,
    reward: Rows<f32>,
    terms: Rows<f32>,
    terminated: Rows<bool>,
    truncated: Rows<bool>,
    status: Rows<u8>,
    final_obs: Option<Rows<f32>>,
}

/// The engine's per-env arrays as raw parts, cut into shards by [`RawParts::shard`]: the
/// one place shard boundaries are computed, whether one thread runs them or several
/// claim them.
struct RawParts<T: BlockTask> {
    blocks: *mut T::Block,
    n_blocks: usize,
    lanes: *mut T::Lane,
    rngs: *mut EnvRng,
    steps: *mut u32,
    pending_reset: *mut bool,
    /// Envs (the length of every per-env array).
    n: usize,
}

// SAFETY: the parts are only turned into slices by `shard`, whose contract keeps them
// disjoint, between threads too; blocks and lanes are `Send + Sync` by `BlockTask`'s bounds.
unsafe impl<T: BlockTask> Sync for RawParts<T> {}

impl<T: BlockTask> RawParts<T> {
    /// Shard `c`, of `cb` blocks and `cl` = `cb`·LANES envs (the last one clipped).
    ///
    /// # Safety
    /// No other live reference may overlap shard `c`'s ranges (each shard index taken by
    /// one thread at a time), and the arrays must outlive the shard.
    unsafe fn shard<'s>(&self, c: usize, cb: usize, cl: usize) -> Shard<'s, T> {
        let (b0, b1) = (c * cb, ((c + 1) * cb).min(self.n_blocks));
        let (l0, l1) = (c * cl, ((c + 1) * cl).min(self.n));
        // SAFETY: in bounds by the clipping above; disjoint by the caller's contract.
        unsafe {
            Shard {
                blocks: std::slice::from_raw_parts_mut(self.blocks.add(b0), b1 - b0),
                lanes: std::slice::from_raw_parts_mut(self.lanes.add(l0), l1 - l0),
                rngs: std::slice::from_raw_parts_mut(self.rngs.add(l0), l1 - l0),
                steps: std::slice::from_raw_parts_mut(self.steps.add(l0), l1 - l0),
                pending_reset: std::slice::from_raw_parts_mut(self.pending_reset.add(l0), l1 - l0),
            }
        }
    }
}

/// One parallel task's share of the engine's state.
struct Shard<'a, T: BlockTask> {
    blocks: &'a mut [T::Block],
    lanes: &'a mut [T::Lane],
    rngs: &'a mut [EnvRng],
    steps: &'a mut [u32],
    pending_reset: &'a mut [bool],
}

/// Steps one shard: compiled once per SIMD level.
struct StepShard<'a, T: BlockTask> {
    task: &'a T,
    shard: Shard<'a, T>,
    /// Global row of the shard's first env.
    env0: usize,
    actions: &'a [f32],
    out: OutRows,
    mode: AutoresetMode,
}

impl<T: BlockTask> SimdKernel for StepShard<'_, T> {
    type Output = ();

    #[inline(always)]
    fn run(self) {
        let spec = self.task.spec();
        let (od, ad, nt) = (spec.obs_dim(), spec.action_dim(), spec.n_terms());
        let max_steps = spec.max_episode_steps;
        let Shard { blocks, lanes, rngs, steps, pending_reset } = self.shard;
        let n = lanes.len();
        for (bi, block) in blocks.iter_mut().enumerate() {
            let (l0, l1) = (bi * LANES, ((bi + 1) * LANES).min(n));
            let rows = l1 - l0;
            let g0 = self.env0 + l0;
            // SAFETY: rows [g0, g0 + rows) belong to this shard alone.
            let (obs, reward, terms, terminated, truncated, status) = unsafe {
                (
                    self.out.obs.slice(g0 * od, rows * od),
                    self.out.reward.slice(g0, rows),
                    self.out.terms.slice(g0 * nt, rows * nt),
                    self.out.terminated.slice(g0, rows),
                    self.out.truncated.slice(g0, rows),
                    self.out.status.slice(g0, rows),
                )
            };
            let mut skip = 0u8;
            if self.mode == AutoresetMode::NextStep {
                for k in 0..rows {
                    if pending_reset[l0 + k] {
                        skip |= 1 << k;
                    }
                }
            }
            self.task.step_block(
                block,
                &mut lanes[l0..l1],
                &mut rngs[l0..l1],
                &self.actions[l0 * ad..l1 * ad],
                skip,
                BlockOut {
                    obs: &mut *obs,
                    reward: &mut *reward,
                    terms: &mut *terms,
                    terminated: &mut *terminated,
                    truncated: &mut *truncated,
                    status: &mut *status,
                },
            );
            for k in 0..rows {
                let j = l0 + k;
                let obs_row = &mut obs[k * od..(k + 1) * od];
                if skip & (1 << k) != 0 {
                    self.task.reset_lane(block, k, &mut lanes[j], &mut rngs[j], obs_row);
                    reward[k] = 0.0;
                    terms[k * nt..(k + 1) * nt].fill(0.0);
                    terminated[k] = false;
                    truncated[k] = false;
                    status[k] = 0;
                    steps[j] = 0;
                    pending_reset[j] = false;
                    continue;
                }
                // The time limit is the engine's, not the task's.
                steps[j] += 1;
                if !terminated[k] && steps[j] >= max_steps {
                    truncated[k] = true;
                }
                let done = terminated[k] || truncated[k];
                match self.mode {
                    AutoresetMode::NextStep => pending_reset[j] = done,
                    AutoresetMode::SameStep if done => {
                        if let Some(fin) = self.out.final_obs {
                            // SAFETY: this env's row, in this shard.
                            unsafe { fin.slice((g0 + k) * od, od) }.copy_from_slice(obs_row);
                        }
                        self.task.reset_lane(block, k, &mut lanes[j], &mut rngs[j], obs_row);
                        steps[j] = 0;
                    }
                    _ => {}
                }
            }
        }
    }
}

/// Integrates one shard's physics only (the bare-dynamics baseline of the benches).
struct IntegrateShard<'a, T: BlockTask> {
    task: &'a T,
    blocks: &'a mut [T::Block],
}

impl<T: BlockTask> SimdKernel for IntegrateShard<'_, T> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        for b in self.blocks.iter_mut() {
            self.task.integrate_block(b);
        }
    }
}

impl<T: BlockTask> Engine<T> {
    /// An engine of `config.num_envs` envs of `task`. Envs start un-reset: call
    /// [`Engine::reset`] first.
    pub fn new(task: Arc<T>, config: &EngineConfig) -> Result<Self, BatchError> {
        let n = config.num_envs;
        if n == 0 {
            return Err(BatchError::InvalidSetting { name: "num_envs", value: "0".into(), reason: "must be >= 1" });
        }
        let num_threads = match config.num_threads {
            Some(0) => {
                return Err(BatchError::InvalidSetting {
                    name: "num_threads",
                    value: "0".into(),
                    reason: "must be >= 1 (or None for one per core)",
                });
            }
            Some(t) => t,
            None => std::thread::available_parallelism().map_or(1, |p| p.get()),
        };
        if config.chunk_envs == 0 {
            return Err(BatchError::InvalidSetting { name: "chunk_envs", value: "0".into(), reason: "must be >= 1" });
        }
        let pool = if num_threads > 1 { Some(ShardPool::new(num_threads)?) } else { None };
        let spec = task.spec();
        let n_blocks = n.div_ceil(LANES);
        Ok(Self {
            blocks: (0..n_blocks).map(|_| task.new_block()).collect(),
            lanes: (0..n).map(|_| task.new_lane()).collect(),
            rngs: (0..n).map(|i| env_stream(0, config.env_index_offset + i as u64)).collect(),
            steps: vec![0; n],
            pending_reset: vec![false; n],
            terms: vec![0.0; n * spec.n_terms()],
            status: vec![0; n],
            zeroed_actions: vec![0.0; n * spec.action_dim()],
            chunk_blocks: config.chunk_envs.div_ceil(LANES),
            simd: config.simd.unwrap_or_else(SimdLevel::detect).min(SimdLevel::detect()),
            num_envs: n,
            autoreset: config.autoreset,
            non_finite: config.non_finite.unwrap_or_else(|| task.non_finite_actions()),
            env_index_offset: config.env_index_offset,
            num_threads,
            pool,
            task,
        })
    }

    /// The task.
    pub fn task(&self) -> &Arc<T> {
        &self.task
    }
    /// The task's spec.
    pub fn spec(&self) -> &EnvSpec {
        self.task.spec()
    }
    /// N.
    pub fn num_envs(&self) -> usize {
        self.num_envs
    }
    /// Worker threads.
    pub fn num_threads(&self) -> usize {
        self.num_threads
    }
    /// The SIMD level the kernels run at.
    pub fn simd_level(&self) -> SimdLevel {
        self.simd
    }
    /// The autoreset mode.
    pub fn autoreset(&self) -> AutoresetMode {
        self.autoreset
    }
    /// Reward terms of the last step when the caller gave no buffer for them.
    pub fn last_terms(&self) -> &[f32] {
        &self.terms
    }
    /// Status bits of the last step when the caller gave no buffer for them.
    pub fn last_status(&self) -> &[u8] {
        &self.status
    }
    /// Steps taken in each env's current episode.
    pub fn episode_steps(&self) -> &[u32] {
        &self.steps
    }
    /// Env i's block, its lane within the block, and its bookkeeping.
    pub fn env(&self, i: usize) -> (&T::Block, usize, &T::Lane) {
        (&self.blocks[i / LANES], i % LANES, &self.lanes[i])
    }

    /// Runs `f` over shards, in parallel when the engine has a pool. Shards are the same
    /// whatever the thread count, so results do not depend on it.
    fn for_each_shard<F>(&mut self, f: F)
    where
        F: Fn(usize, Shard<'_, T>) + Sync + Send,
    {
        let (cb, cl) = (self.chunk_blocks, self.chunk_blocks * LANES);
        let shards = self.blocks.len().div_ceil(cb);
        let parts = RawParts::<T> {
            blocks: self.blocks.as_mut_ptr(),
            n_blocks: self.blocks.len(),
            lanes: self.lanes.as_mut_ptr(),
            rngs: self.rngs.as_mut_ptr(),
            steps: self.steps.as_mut_ptr(),
            pending_reset: self.pending_reset.as_mut_ptr(),
            n: self.lanes.len(),
        };
        let job = |c: usize| {
            // SAFETY: each shard index is run once (by the pool's contract, or by the loop
            // below), shard c's ranges (blocks [c·cb, (c+1)·cb), lanes [c·cl, (c+1)·cl),
            // clipped) are disjoint from every other shard's, and `self` is borrowed
            // mutably for the whole call.
            f(c * cl, unsafe { parts.shard(c, cb, cl) });
        };
        match &self.pool {
            Some(pool) if shards > 1 => pool.run(shards, &job),
            // One shard, or no pool: run here, with no hand-off.
            _ => (0..shards).for_each(job),
        }
    }

    /// Resets the envs selected by `mask` (all when `None`), writing their first
    /// observations into their rows of `obs` (`N × obs_dim`; other rows untouched).
    pub fn reset(&mut self, seeds: Seeds<'_>, mask: Option<&[bool]>, obs: &mut [f32]) -> Result<(), BatchError> {
        let n = self.num_envs;
        let od = self.spec().obs_dim();
        check_len("obs", obs.len(), n * od)?;
        if let Some(m) = mask
            && m.len() != n
        {
            return Err(BatchError::PerEnvLength { name: "reset_mask", expected: n, got: m.len() });
        }
        if let Seeds::PerEnv(s) = seeds
            && s.len() != n
        {
            return Err(BatchError::PerEnvLength { name: "seed", expected: n, got: s.len() });
        }
        let obs_rows = Rows(obs.as_mut_ptr());
        let task = self.task.clone();
        let offset = self.env_index_offset;
        self.for_each_shard(|env0, shard| {
            for (k, lane) in shard.lanes.iter_mut().enumerate() {
                let j = env0 + k;
                if mask.is_some_and(|m| !m[j]) {
                    continue;
                }
                if let Some(rng) = seeds.stream(j, offset + j as u64) {
                    shard.rngs[k] = rng;
                }
                // SAFETY: row j is in this shard.
                let row = unsafe { obs_rows.slice(j * od, od) };
                task.reset_lane(&mut shard.blocks[k / LANES], k % LANES, lane, &mut shard.rngs[k], row);
                shard.steps[k] = 0;
                shard.pending_reset[k] = false;
            }
        });
        Ok(())
    }

    /// Steps every env with `actions` (`N × action_dim`), writing into `out`.
    /// Rejected calls (shapes, non-finite actions under the `error` policy) change nothing.
    pub fn step(&mut self, actions: &[f32], out: StepBuffers<'_>) -> Result<(), BatchError> {
        let n = self.num_envs;
        let spec = self.task.spec();
        let (od, ad, nt) = (spec.obs_dim(), spec.action_dim(), spec.n_terms());
        if actions.len() != n * ad {
            return Err(BatchError::ActionShape { num_envs: n, action_dim: ad, expected: n * ad, got: actions.len() });
        }
        check_len("obs", out.obs.len(), n * od)?;
        check_len("reward", out.reward.len(), n)?;
        check_len("terminated", out.terminated.len(), n)?;
        check_len("truncated", out.truncated.len(), n)?;
        if let Some(t) = &out.terms {
            check_len("terms", t.len(), n * nt)?;
        }
        if let Some(s) = &out.status {
            check_len("status", s.len(), n)?;
        }
        match (&out.final_obs, self.autoreset) {
            (Some(f), _) => check_len("final_obs", f.len(), n * od)?,
            (None, AutoresetMode::SameStep) => {
                return Err(BatchError::MissingBuffer { name: "final_obs", mode: "same_step" });
            }
            _ => {}
        }
        let mut actions = actions;
        if let Some(i) = actions.iter().position(|a| !a.is_finite()) {
            match self.non_finite {
                NonFiniteAction::Error => {
                    return Err(BatchError::NonFiniteAction { env: i / ad, component: i % ad, value: actions[i] });
                }
                NonFiniteAction::Zero => {
                    for (z, a) in self.zeroed_actions.iter_mut().zip(actions) {
                        *z = if a.is_finite() { *a } else { 0.0 };
                    }
                    actions = &[];
                }
            }
        }
        // Take the scratch out so the closure can borrow it while `self` is borrowed.
        let zeroed = std::mem::take(&mut self.zeroed_actions);
        let actions: &[f32] = if actions.is_empty() { &zeroed } else { actions };
        let mut terms_scratch = std::mem::take(&mut self.terms);
        let mut status_scratch = std::mem::take(&mut self.status);
        let rows = OutRows {
            obs: Rows(out.obs.as_mut_ptr()),
            reward: Rows(out.reward.as_mut_ptr()),
            terms: Rows(out.terms.map_or(terms_scratch.as_mut_ptr(), |t| t.as_mut_ptr())),
            terminated: Rows(out.terminated.as_mut_ptr()),
            truncated: Rows(out.truncated.as_mut_ptr()),
            status: Rows(out.status.map_or(status_scratch.as_mut_ptr(), |s| s.as_mut_ptr())),
            final_obs: out.final_obs.map(|f| Rows(f.as_mut_ptr())),
        };
        let task = self.task.clone();
        let (simd, mode) = (self.simd, self.autoreset);
        self.for_each_shard(|env0, shard| {
            let n_shard = shard.lanes.len();
            simd.run(StepShard {
                task: &*task,
                shard,
                env0,
                actions: &actions[env0 * ad..(env0 + n_shard) * ad],
                out: rows,
                mode,
            });
        });
        self.zeroed_actions = zeroed;
        self.terms = terms_scratch;
        self.status = status_scratch;
        Ok(())
    }

    /// One control period of bare physics for every env (steering held, no road, no
    /// reward, no resets): the baseline the full step is compared with.
    pub fn integrate_only(&mut self) {
        let task = self.task.clone();
        let simd = self.simd;
        self.for_each_shard(|_, shard| simd.run(IntegrateShard { task: &*task, blocks: shard.blocks }));
    }

    /// Every env's diagnostics of its current state, `N × diagnostic_names().len()`,
    /// row-major (see [`BlockTask::write_diagnostics`]).
    pub fn diagnostics(&self, out: &mut [f64]) -> Result<(), BatchError> {
        let nd = self.task.diagnostic_names().len();
        check_len("diagnostics", out.len(), self.num_envs * nd)?;
        if nd == 0 {
            return Ok(());
        }
        for (i, (lane, row)) in self.lanes.iter().zip(out.chunks_exact_mut(nd)).enumerate() {
            self.task.write_diagnostics(&self.blocks[i / LANES], i % LANES, lane, row);
        }
        Ok(())
    }

    /// Every env's physics state and held inputs, `N × model_state_names().len()`,
    /// row-major (see [`BlockTask::write_model_state`]).
    pub fn model_states(&self, out: &mut [f64]) -> Result<(), BatchError> {
        let nm = self.task.model_state_names().len();
        check_len("model_states", out.len(), self.num_envs * nm)?;
        if nm == 0 {
            return Ok(());
        }
        for (i, (lane, row)) in self.lanes.iter().zip(out.chunks_exact_mut(nm)).enumerate() {
            self.task.write_model_state(&self.blocks[i / LANES], i % LANES, lane, row);
        }
        Ok(())
    }

    /// Every env's current parameters, `N × param_names().len()`, row-major.
    pub fn params(&self, out: &mut [f64]) -> Result<(), BatchError> {
        let np = self.task.param_names().len();
        check_len("params", out.len(), self.num_envs * np)?;
        for (i, (lane, row)) in self.lanes.iter().zip(out.chunks_exact_mut(np)).enumerate() {
            self.task.write_params(&self.blocks[i / LANES], i % LANES, lane, row);
        }
        Ok(())
    }
}
