//! [`Engine`]: N envs of one task, stepped in parallel into the caller's buffers.
//!
//! # Panics inside a step
//!
//! The task's code runs inside the engine's parallel sections (reset, step, integrate).
//! A panic there (a bug) is caught by the engine itself, after every thread has stopped
//! working on the call, and the engine **poisons itself**: the call returns
//! [`BatchError::Panicked`], and every later `step`, `integrate_only` and `params`
//! returns [`BatchError::Poisoned`] until every env has been reset again ([`Engine::reset`]
//! with no mask, or masked resets that together cover every env), or the engine is
//! recreated. The envs' state is then trustworthy again: a reset re-initializes an env
//! whatever state the interrupted call left it in.
//!
//! Why this is sound (the reasoning `unsafe` relies on): the engine never moves its own
//! buffers out during a call (no `mem::take`: the scratch buffers are borrowed in place),
//! so every pointer a call hands to the threads points into memory that lives, unmoved,
//! for the whole call; those pointers are locals of the call ([`RawParts`] and [`Rows`]
//! borrow what they point into for their lifetime), so none survives it; and the pool
//! returns (or re-raises) only after every thread has finished with the call. What a
//! panic leaves behind is plain data in a half-updated state (a logic problem, not a
//! memory one), which the poison keeps from being used.

use std::marker::PhantomData;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::Arc;

use carpool_dynamics::LANES;
use carpool_dynamics::simd::SimdLevel;
use carpool_env::config::NonFiniteAction;
use carpool_env::rng::{EnvRng, env_stream};
use carpool_env::{BlockOut, BlockTask, EnvSpec};

use crate::buffers::check_len;
use crate::pool::{ShardPool, panic_message};
use crate::{AutoresetMode, BatchError, Seeds, SpinBudget, StepBuffers};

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
    /// How long the pool's threads busy-wait at each side of a step's hand-off before
    /// they sleep, µs (default [`SpinBudget::default`]: helpers 200, caller 50; at most
    /// [`SpinBudget::MAX_US`] each). Unused with one thread.
    pub spin: SpinBudget,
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
            spin: SpinBudget::default(),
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
    state: EnvState<T>,
    /// Reward terms when the caller gives no buffer for them (`N × n_terms`).
    terms: Vec<f32>,
    /// Status bits when the caller gives no buffer for them (`N`).
    status: Vec<u8>,
    /// The actions with non-finite components zeroed (`N × action_dim`), under the
    /// `zero` policy.
    zeroed_actions: Vec<f32>,
    /// Set by a panic inside a parallel section; see the module docs.
    poison: Option<Poison>,
}

/// The per-env arrays that the parallel sections cut into shards.
struct EnvState<T: BlockTask> {
    blocks: Vec<T::Block>,
    lanes: Vec<T::Lane>,
    rngs: Vec<EnvRng>,
    steps: Vec<u32>,
    pending_reset: Vec<bool>,
}

/// What poisoned the engine, and which envs have not been reset since.
#[derive(Debug)]
struct Poison {
    /// The call that panicked (`reset`, `step`, `integrate_only`).
    op: &'static str,
    /// The panic's message.
    message: String,
    /// Per env: not reset since the panic.
    unreset: Vec<bool>,
    /// How many entries of `unreset` are true.
    left: usize,
}

impl Poison {
    fn new(op: &'static str, message: String, n: usize) -> Self {
        Self { op, message, unreset: vec![true; n], left: n }
    }

    /// Envs of `mask` (all when `None`) have just been reset.
    fn mark_reset(&mut self, mask: Option<&[bool]>) {
        for (i, u) in self.unreset.iter_mut().enumerate() {
            if *u && mask.is_none_or(|m| m[i]) {
                *u = false;
                self.left -= 1;
            }
        }
    }
}

impl<T: BlockTask> std::fmt::Debug for Engine<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Engine")
            .field("num_envs", &self.num_envs)
            .field("num_threads", &self.num_threads)
            .field("autoreset", &self.autoreset)
            .field("simd", &self.simd)
            .field("poisoned", &self.poison.is_some())
            .finish_non_exhaustive()
    }
}

/// A buffer borrowed mutably for `'a`, whose rows the worker threads write in parallel:
/// each parallel task forms slices only over its own rows, so no two tasks alias. The
/// borrow keeps the buffer alive and untouched by anyone else while any copy exists.
struct Rows<'a, P> {
    ptr: *mut P,
    len: usize,
    _borrow: PhantomData<&'a mut [P]>,
}

impl<P> Clone for Rows<'_, P> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<P> Copy for Rows<'_, P> {}

// SAFETY: a `Rows` hands out `&mut` to disjoint rows, to whichever thread calls `slice`:
// that moves exclusive access to `P` values between threads, which is sound exactly when
// `P: Send` (as for `&mut [P]: Send`). Sharing a `&Rows` between threads gives each
// thread nothing but the same exclusive, disjoint access, never a `&P` that another
// thread also holds, so `Sync` needs `P: Send` too and not `P: Sync` (as for
// `Mutex<P>: Sync`).
unsafe impl<P: Send> Send for Rows<'_, P> {}
// SAFETY: see above.
unsafe impl<P: Send> Sync for Rows<'_, P> {}

impl<'a, P> Rows<'a, P> {
    fn new(buf: &'a mut [P]) -> Self {
        Self { ptr: buf.as_mut_ptr(), len: buf.len(), _borrow: PhantomData }
    }

    /// Rows `[start, start + len)`, checked to lie in the buffer (a bug panics here
    /// instead of writing out of bounds).
    ///
    /// # Safety
    /// No other live reference may overlap `[start, start + len)` while the slice lives.
    #[inline(always)]
    unsafe fn slice(self, start: usize, len: usize) -> &'a mut [P] {
        assert!(start <= self.len && len <= self.len - start, "rows out of bounds");
        // SAFETY: in bounds (checked above) of a buffer borrowed mutably for 'a;
        // exclusive by the caller's contract.
        unsafe { std::slice::from_raw_parts_mut(self.ptr.add(start), len) }
    }
}

/// Every output buffer of one step.
#[derive(Clone, Copy)]
struct OutRows<'a> {
    obs: Rows<'a, f32>,
    reward: Rows<'a, f32>,
    terms: Rows<'a, f32>,
    terminated: Rows<'a, bool>,
    truncated: Rows<'a, bool>,
    status: Rows<'a, u8>,
    final_obs: Option<Rows<'a, f32>>,
}

/// The engine's per-env arrays as raw parts, borrowed mutably from [`EnvState`] for
/// `'a` and cut into shards by [`RawParts::shard`]: the one place shard boundaries are
/// computed, whether one thread runs them or several claim them.
struct RawParts<'a, T: BlockTask> {
    blocks: *mut T::Block,
    n_blocks: usize,
    lanes: *mut T::Lane,
    rngs: *mut EnvRng,
    steps: *mut u32,
    pending_reset: *mut bool,
    /// Envs (the length of every per-env array).
    n: usize,
    _borrow: PhantomData<&'a mut EnvState<T>>,
}

// SAFETY: the parts are only turned into slices by `shard`, whose contract keeps them
// disjoint, between threads too, so a thread only ever gets exclusive access to its
// shard's values: that needs them `Send`, which blocks and lanes are by `BlockTask`'s
// bounds (and `EnvRng`, `u32`, `bool` are).
unsafe impl<T: BlockTask> Sync for RawParts<'_, T> {}

impl<T: BlockTask> EnvState<T> {
    /// Every array, borrowed mutably for as long as the parts live.
    fn parts(&mut self) -> RawParts<'_, T> {
        RawParts {
            blocks: self.blocks.as_mut_ptr(),
            n_blocks: self.blocks.len(),
            lanes: self.lanes.as_mut_ptr(),
            rngs: self.rngs.as_mut_ptr(),
            steps: self.steps.as_mut_ptr(),
            pending_reset: self.pending_reset.as_mut_ptr(),
            n: self.lanes.len(),
            _borrow: PhantomData,
        }
    }
}

impl<'a, T: BlockTask> RawParts<'a, T> {
    /// Shard `c`, of `cb` blocks and `cl` = `cb`·LANES envs (the last one clipped).
    ///
    /// # Safety
    /// No other live reference may overlap shard `c`'s ranges (each shard index taken by
    /// one thread at a time).
    unsafe fn shard(&self, c: usize, cb: usize, cl: usize) -> Shard<'a, T> {
        let (b0, b1) = (c * cb, ((c + 1) * cb).min(self.n_blocks));
        let (l0, l1) = (c * cl, ((c + 1) * cl).min(self.n));
        assert!(b0 < b1 && l0 < l1, "shard {c} out of range");
        // SAFETY: in bounds by the clipping and the check above, of arrays borrowed
        // mutably for 'a; disjoint by the caller's contract.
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
    out: OutRows<'a>,
    mode: AutoresetMode,
}

impl<T: BlockTask> StepShard<'_, T> {
    /// Steps the shard's blocks with the task's code of level `simd`, then does the
    /// engine's bookkeeping (time limits, autoreset) row by row.
    fn run(self, simd: SimdLevel) {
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
                simd,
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

impl<T: BlockTask> IntegrateShard<'_, T> {
    fn run(self, simd: SimdLevel) {
        for b in self.blocks.iter_mut() {
            self.task.integrate_block(simd, b);
        }
    }
}

/// Runs `f` over the shards of `parts` (`cb` blocks each), in parallel when there is a
/// pool. Shards are the same whatever the thread count, so results do not depend on it.
/// A panic in any shard comes back as its message, after every thread has finished with
/// the call (the pool's contract; on this thread trivially).
fn run_shards<T, F>(pool: &mut Option<ShardPool>, parts: RawParts<'_, T>, cb: usize, f: F) -> Result<(), String>
where
    T: BlockTask,
    F: Fn(usize, Shard<'_, T>) + Sync,
{
    let cl = cb * LANES;
    let shards = parts.n_blocks.div_ceil(cb);
    let job = |c: usize| {
        // SAFETY: each shard index is run once (by the pool's contract, or by the loop
        // below), and shard c's ranges (blocks [c·cb, (c+1)·cb), lanes [c·cl, (c+1)·cl),
        // clipped) are disjoint from every other shard's; `parts` borrows the arrays
        // mutably for the whole call.
        f(c * cl, unsafe { parts.shard(c, cb, cl) });
    };
    // Unwind safety: what a panic leaves half-done is plain data, and the caller poisons
    // the engine on `Err` so that it is not used (see the module docs).
    catch_unwind(AssertUnwindSafe(|| match pool {
        Some(pool) if shards > 1 => pool.run(shards, &job),
        // One shard, or no pool: run here, with no hand-off.
        _ => (0..shards).for_each(job),
    }))
    .map_err(|e| panic_message(&*e))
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
        config.spin.validate()?;
        let pool = if num_threads > 1 { Some(ShardPool::new(num_threads, config.spin)?) } else { None };
        let spec = task.spec();
        let n_blocks = n.div_ceil(LANES);
        Ok(Self {
            state: EnvState {
                blocks: (0..n_blocks).map(|_| task.new_block()).collect(),
                lanes: (0..n).map(|_| task.new_lane()).collect(),
                rngs: (0..n).map(|i| env_stream(0, config.env_index_offset + i as u64)).collect(),
                steps: vec![0; n],
                pending_reset: vec![false; n],
            },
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
            poison: None,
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
    /// Whether a panic poisoned the engine and not every env has been reset since (see
    /// the module docs). While poisoned, the accessors below return what the interrupted
    /// call left.
    pub fn is_poisoned(&self) -> bool {
        self.poison.is_some()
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
        &self.state.steps
    }
    /// Env i's block, its lane within the block, and its bookkeeping.
    pub fn env(&self, i: usize) -> (&T::Block, usize, &T::Lane) {
        (&self.state.blocks[i / LANES], i % LANES, &self.state.lanes[i])
    }

    /// `Err(Poisoned)` for `op` while the engine is poisoned.
    fn refuse_if_poisoned(&self, op: &'static str) -> Result<(), BatchError> {
        match &self.poison {
            None => Ok(()),
            Some(p) => Err(BatchError::Poisoned {
                op,
                panicked_in: p.op,
                message: p.message.clone(),
                unreset: p.left,
                num_envs: self.num_envs,
            }),
        }
    }

    /// Poisons the engine after a panic in `op` (every env counts as not reset, whatever
    /// an earlier poison had left) and returns the error of the call.
    fn poison(&mut self, op: &'static str, message: String) -> BatchError {
        self.poison = Some(Poison::new(op, message.clone(), self.num_envs));
        BatchError::Panicked { op, message }
    }

    /// Resets the envs selected by `mask` (all when `None`), writing their first
    /// observations into their rows of `obs` (`N × obs_dim`; other rows untouched).
    /// Also the way out of a poisoned state: once every env has been reset, the engine
    /// steps again.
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
        let obs_rows = Rows::new(obs);
        let task = &*self.task;
        let offset = self.env_index_offset;
        let ran = run_shards(&mut self.pool, self.state.parts(), self.chunk_blocks, |env0, shard| {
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
        if let Err(message) = ran {
            return Err(self.poison("reset", message));
        }
        if let Some(p) = &mut self.poison {
            p.mark_reset(mask);
            if p.left == 0 {
                self.poison = None;
            }
        }
        Ok(())
    }

    /// Steps every env with `actions` (`N × action_dim`), writing into `out`.
    /// Rejected calls (shapes, non-finite actions under the `error` policy, a poisoned
    /// engine) change nothing.
    pub fn step(&mut self, actions: &[f32], out: StepBuffers<'_>) -> Result<(), BatchError> {
        self.refuse_if_poisoned("step")?;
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
        let actions: &[f32] = match actions.iter().position(|a| !a.is_finite()) {
            None => actions,
            Some(i) => match self.non_finite {
                NonFiniteAction::Error => {
                    return Err(BatchError::NonFiniteAction { env: i / ad, component: i % ad, value: actions[i] });
                }
                NonFiniteAction::Zero => {
                    for (z, a) in self.zeroed_actions.iter_mut().zip(actions) {
                        *z = if a.is_finite() { *a } else { 0.0 };
                    }
                    &self.zeroed_actions
                }
            },
        };
        // The engine's own scratch stands in for the buffers the caller did not give; it
        // is borrowed in place (never moved out), so it cannot be lost to a panic.
        let rows = OutRows {
            obs: Rows::new(out.obs),
            reward: Rows::new(out.reward),
            terms: Rows::new(out.terms.unwrap_or(&mut self.terms)),
            terminated: Rows::new(out.terminated),
            truncated: Rows::new(out.truncated),
            status: Rows::new(out.status.unwrap_or(&mut self.status)),
            final_obs: out.final_obs.map(Rows::new),
        };
        let task = &*self.task;
        let (simd, mode) = (self.simd, self.autoreset);
        let ran = run_shards(&mut self.pool, self.state.parts(), self.chunk_blocks, |env0, shard| {
            let n_shard = shard.lanes.len();
            StepShard { task, shard, env0, actions: &actions[env0 * ad..(env0 + n_shard) * ad], out: rows, mode }
                .run(simd);
        });
        ran.map_err(|message| self.poison("step", message))
    }

    /// One control period of bare physics for every env (steering held, no road, no
    /// reward, no resets): the baseline the full step is compared with.
    pub fn integrate_only(&mut self) -> Result<(), BatchError> {
        self.refuse_if_poisoned("integrate_only")?;
        let task = &*self.task;
        let simd = self.simd;
        let ran = run_shards(&mut self.pool, self.state.parts(), self.chunk_blocks, |_, shard| {
            IntegrateShard { task, blocks: shard.blocks }.run(simd)
        });
        ran.map_err(|message| self.poison("integrate_only", message))
    }

    /// Every env's diagnostics of its current state, `N × diagnostic_names().len()`,
    /// row-major (see [`BlockTask::write_diagnostics`]).
    pub fn diagnostics(&self, out: &mut [f64]) -> Result<(), BatchError> {
        self.refuse_if_poisoned("diagnostics")?;
        let nd = self.task.diagnostic_names().len();
        check_len("diagnostics", out.len(), self.num_envs * nd)?;
        if nd == 0 {
            return Ok(());
        }
        for (i, (lane, row)) in self.state.lanes.iter().zip(out.chunks_exact_mut(nd)).enumerate() {
            self.task.write_diagnostics(&self.state.blocks[i / LANES], i % LANES, lane, row);
        }
        Ok(())
    }

    /// Every env's physics state and held inputs, `N × model_state_names().len()`,
    /// row-major (see [`BlockTask::write_model_state`]).
    pub fn model_states(&self, out: &mut [f64]) -> Result<(), BatchError> {
        self.refuse_if_poisoned("model_states")?;
        let nm = self.task.model_state_names().len();
        check_len("model_states", out.len(), self.num_envs * nm)?;
        if nm == 0 {
            return Ok(());
        }
        for (i, (lane, row)) in self.state.lanes.iter().zip(out.chunks_exact_mut(nm)).enumerate() {
            self.task.write_model_state(&self.state.blocks[i / LANES], i % LANES, lane, row);
        }
        Ok(())
    }

    /// Every env's current parameters, `N × param_names().len()`, row-major.
    pub fn params(&self, out: &mut [f64]) -> Result<(), BatchError> {
        self.refuse_if_poisoned("params")?;
        let np = self.task.param_names().len();
        check_len("params", out.len(), self.num_envs * np)?;
        for (i, (lane, row)) in self.state.lanes.iter().zip(out.chunks_exact_mut(np)).enumerate() {
            self.task.write_params(&self.state.blocks[i / LANES], i % LANES, lane, row);
        }
        Ok(())
    }

    /// Test support (hidden): runs a parallel section, through the same path as a step,
    /// in which the shard holding env `env` panics, so that callers (the Python binding's
    /// tests) can check what a panic inside the engine does to them.
    #[doc(hidden)]
    pub fn panic_in_shard_for_tests(&mut self, env: usize) -> Result<(), BatchError> {
        self.refuse_if_poisoned("panic_in_shard_for_tests")?;
        let ran = run_shards(&mut self.pool, self.state.parts(), self.chunk_blocks, |env0, shard| {
            let envs = env0..env0 + shard.lanes.len();
            assert!(!envs.contains(&env), "deliberate panic in the shard of env {env} (envs {envs:?})");
        });
        ran.map_err(|message| self.poison("panic_in_shard_for_tests", message))
    }
}
