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
//! for the whole call; those pointers are locals of the call (`RawParts` and `Rows` of `shard.rs`
//! borrow what they point into for their lifetime), so none survives it; and the pool
//! returns (or re-raises) only after every thread has finished with the call. What a
//! panic leaves behind is plain data in a half-updated state (a logic problem, not a
//! memory one), which the poison keeps from being used.

use std::ops::Range;
use std::sync::Arc;

use carpool_dynamics::LANES;
use carpool_dynamics::simd::SimdLevel;
use carpool_env::config::NonFiniteAction;
use carpool_env::rng::env_stream;
use carpool_env::{BlockTask, EnvSpec};

use crate::buffers::check_len;
use crate::pool::ShardPool;
use crate::shard::{EnvState, IntegrateShard, OutRows, Rows, StepShard, run_shards};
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
    /// The envs not reset since the engine was made (or since [`Engine::require_reset`]):
    /// steps are refused until none is left.
    never_reset: Unreset,
}

/// Which envs have not been reset since some point (a panic, the engine's start).
#[derive(Debug)]
struct Unreset {
    /// Per env: not reset since.
    envs: Vec<bool>,
    /// How many entries of `envs` are true.
    left: usize,
}

impl Unreset {
    fn all(n: usize) -> Self {
        Self { envs: vec![true; n], left: n }
    }

    /// Envs of `mask` (all when `None`) have just been reset.
    fn mark_reset(&mut self, mask: Option<&[bool]>) {
        let Some(m) = mask else {
            self.envs.fill(false);
            self.left = 0;
            return;
        };
        for (u, &reset) in self.envs.iter_mut().zip(m) {
            if *u && reset {
                *u = false;
                self.left -= 1;
            }
        }
    }
}

/// What poisoned the engine, and which envs have not been reset since.
#[derive(Debug)]
struct Poison {
    /// The call that panicked (`reset`, `step`, `integrate_only`).
    op: &'static str,
    /// The panic's message.
    message: String,
    /// Envs not reset since the panic.
    unreset: Unreset,
}

impl Poison {
    fn new(op: &'static str, message: String, n: usize) -> Self {
        Self { op, message, unreset: Unreset::all(n) }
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
            never_reset: Unreset::all(n),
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
    /// Per env: its episode ended in the last step and the next step resets it instead
    /// of stepping it (next_step autoreset; always false in the other modes).
    pub fn pending_resets(&self) -> &[bool] {
        &self.state.pending_reset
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
                unreset: p.unreset.left,
                num_envs: self.num_envs,
            }),
        }
    }

    /// `Err(NotReset)` for `op` while some env has never been reset.
    fn refuse_if_not_reset(&self, op: &'static str) -> Result<(), BatchError> {
        match self.never_reset.left {
            0 => Ok(()),
            unreset => Err(BatchError::NotReset { op, unreset, num_envs: self.num_envs }),
        }
    }

    /// Poisons the engine after a panic in `op` (every env counts as not reset, whatever
    /// an earlier poison had left) and returns the error of the call.
    fn poison(&mut self, op: &'static str, message: String) -> BatchError {
        self.poison = Some(Poison::new(op, message.clone(), self.num_envs));
        BatchError::Panicked { op, message }
    }

    /// Whether every env has been reset since the engine was made (or since
    /// [`Engine::require_reset`]); steps are refused until then.
    pub fn is_reset(&self) -> bool {
        self.never_reset.left == 0
    }

    /// Makes the next step wait for a reset of every env again, as for a new engine: what
    /// a server does when a new client's session opens (each client starts its own
    /// episodes, as a new in-process env does).
    pub fn require_reset(&mut self) {
        self.never_reset = Unreset::all(self.num_envs);
    }

    /// Resets the envs selected by `mask` (all when `None`), writing their first
    /// observations into their rows of `obs` (`N × obs_dim`; other rows untouched).
    /// Steps are refused until every env has been reset (in one reset or several masked
    /// ones) since the engine was made or [`Engine::require_reset`]. Also the way out of
    /// a poisoned state: once every env has been reset, the engine steps again.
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
            p.unreset.mark_reset(mask);
            if p.unreset.left == 0 {
                self.poison = None;
            }
        }
        self.never_reset.mark_reset(mask);
        Ok(())
    }

    /// Steps every env with `actions` (`N × action_dim`), writing into `out`.
    /// Rejected calls (shapes, non-finite actions under the `error` policy, a poisoned
    /// engine) change nothing.
    pub fn step(&mut self, actions: &[f32], out: StepBuffers<'_>) -> Result<(), BatchError> {
        self.step_envs(0..self.num_envs, actions, out)
    }

    /// Steps the envs of `envs` alone (the others keep their state, untouched): row k of
    /// `actions` (`envs.len() × action_dim`) and of every buffer of `out` (`envs.len()`
    /// rows) is env `envs.start + k`'s. The range must start on a SIMD block (a multiple
    /// of [`LANES`]) and end on one or at N, since a block of envs is stepped whole; an
    /// env's trajectory is the same bits whichever ranges step it (each lane is its own).
    /// This is what asynchronous stepping of a group of envs runs. Rejected calls change
    /// nothing.
    pub fn step_envs(&mut self, envs: Range<usize>, actions: &[f32], out: StepBuffers<'_>) -> Result<(), BatchError> {
        self.refuse_if_poisoned("step")?;
        check_env_range(self.num_envs, &envs)?;
        let n = envs.len();
        let spec = self.task.spec();
        let (od, ad, nt) = (spec.obs_dim(), spec.action_dim(), spec.n_terms());
        let first_bad = first_non_finite(n, ad, actions)?;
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
        if let (Some(i), NonFiniteAction::Error) = (first_bad, self.non_finite) {
            return Err(non_finite_error(envs.start, ad, i, actions));
        }
        // The arguments are fine; the state must be too.
        self.refuse_if_not_reset("step")?;
        let actions: &[f32] = match first_bad {
            None => actions,
            Some(i) => match self.non_finite {
                NonFiniteAction::Error => return Err(non_finite_error(envs.start, ad, i, actions)),
                NonFiniteAction::Zero => {
                    let zeroed = &mut self.zeroed_actions[..n * ad];
                    for (z, a) in zeroed.iter_mut().zip(actions) {
                        *z = if a.is_finite() { *a } else { 0.0 };
                    }
                    zeroed
                }
            },
        };
        // The engine's own scratch stands in for the buffers the caller did not give; it
        // is borrowed in place (never moved out), so it cannot be lost to a panic.
        let rows = OutRows {
            obs: Rows::new(out.obs),
            reward: Rows::new(out.reward),
            terms: Rows::new(out.terms.unwrap_or(&mut self.terms[envs.start * nt..envs.end * nt])),
            terminated: Rows::new(out.terminated),
            truncated: Rows::new(out.truncated),
            status: Rows::new(out.status.unwrap_or(&mut self.status[envs.clone()])),
            final_obs: out.final_obs.map(Rows::new),
        };
        let task = &*self.task;
        let (simd, mode) = (self.simd, self.autoreset);
        // Shard env indices (`env0`) count from the range's first env, as the rows do.
        let ran = run_shards(&mut self.pool, self.state.parts_of(envs), self.chunk_blocks, |env0, shard| {
            let n_shard = shard.lanes.len();
            StepShard { task, shard, env0, actions: &actions[env0 * ad..(env0 + n_shard) * ad], out: rows, mode }
                .run(simd);
        });
        ran.map_err(|message| self.poison("step", message))
    }

    /// What a non-finite action does in this engine's steps.
    pub fn non_finite_policy(&self) -> NonFiniteAction {
        self.non_finite
    }

    /// One control period of bare physics for every env (steering held, no road, no
    /// reward, no resets): the baseline the full step is compared with.
    pub fn integrate_only(&mut self) -> Result<(), BatchError> {
        self.refuse_if_poisoned("integrate_only")?;
        self.refuse_if_not_reset("integrate_only")?;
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
        let width = self.task.diagnostic_names().len();
        self.env_rows("diagnostics", width, out, |_, block, k, lane, row| {
            self.task.write_diagnostics(block, k, lane, row)
        })
    }

    /// Every env's physics state and held inputs, `N × model_state_names().len()`,
    /// row-major (see [`BlockTask::write_model_state`]).
    pub fn model_states(&self, out: &mut [f64]) -> Result<(), BatchError> {
        let width = self.task.model_state_names().len();
        self.env_rows("model_states", width, out, |_, block, k, lane, row| {
            self.task.write_model_state(block, k, lane, row)
        })
    }

    /// Every env's current parameters, `N × param_names().len()`, row-major.
    pub fn params(&self, out: &mut [f64]) -> Result<(), BatchError> {
        let width = self.task.param_names().len();
        self.env_rows("params", width, out, |_, block, k, lane, row| self.task.write_params(block, k, lane, row))
    }

    /// The model inputs every env's next step would hold for `actions` (`N ×
    /// action_dim`, finite), `N × next_input_names().len()`, row-major (see
    /// [`BlockTask::write_next_input`]); the engine is unchanged.
    pub fn next_inputs(&self, actions: &[f32], out: &mut [f64]) -> Result<(), BatchError> {
        let ad = self.task.spec().action_dim();
        if let Some(i) = first_non_finite(self.num_envs, ad, actions)? {
            return Err(non_finite_error(0, ad, i, actions));
        }
        let width = self.task.next_input_names().len();
        self.env_rows("next_inputs", width, out, |i, block, k, lane, row| {
            self.task.write_next_input(block, k, lane, &actions[i * ad..(i + 1) * ad], row)
        })
    }

    /// Writes row i of `out` (`width` values per env) by `write(i, block, lane index in
    /// the block, lane, row)` for every env: the one loop of the per-env queries.
    fn env_rows(
        &self,
        what: &'static str,
        width: usize,
        out: &mut [f64],
        write: impl Fn(usize, &T::Block, usize, &T::Lane, &mut [f64]),
    ) -> Result<(), BatchError> {
        self.refuse_if_poisoned(what)?;
        check_len(what, out.len(), self.num_envs * width)?;
        if width == 0 {
            return Ok(());
        }
        for (i, (lane, row)) in self.state.lanes.iter().zip(out.chunks_exact_mut(width)).enumerate() {
            write(i, &self.state.blocks[i / LANES], i % LANES, lane, row);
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

/// Checks a range of envs of an engine of `num_envs` envs for [`Engine::step_envs`]: not
/// empty, within the engine, starting on a SIMD block and ending on one or at the last env.
pub fn check_env_range(num_envs: usize, envs: &Range<usize>) -> Result<(), BatchError> {
    let bad = |reason| Err(BatchError::EnvRange { start: envs.start, end: envs.end, num_envs, reason });
    if envs.start >= envs.end || envs.end > num_envs {
        return bad("must be a non-empty range within the engine's envs");
    }
    if !envs.start.is_multiple_of(LANES) || (!envs.end.is_multiple_of(LANES) && envs.end != num_envs) {
        return bad("must start at a multiple of 8 (a SIMD block) and end at one or at num_envs");
    }
    Ok(())
}

/// Checks `actions` for a step of the envs of `envs` (of an engine of `num_envs` envs,
/// `action_dim` components per action, non-finite actions handled by `policy`) as
/// [`Engine::step_envs`] checks them, without the engine: for a caller that must refuse
/// bad input before it hands the step to another thread, while the engine may be busy
/// with another range.
pub fn check_step_actions(
    num_envs: usize,
    action_dim: usize,
    policy: NonFiniteAction,
    envs: Range<usize>,
    actions: &[f32],
) -> Result<(), BatchError> {
    check_env_range(num_envs, &envs)?;
    match first_non_finite(envs.len(), action_dim, actions)? {
        Some(i) if policy == NonFiniteAction::Error => Err(non_finite_error(envs.start, action_dim, i, actions)),
        _ => Ok(()),
    }
}

/// Checks that `actions` holds `n × action_dim` values; the index of the first
/// non-finite one, if any (what to do with it is the caller's policy).
fn first_non_finite(n: usize, action_dim: usize, actions: &[f32]) -> Result<Option<usize>, BatchError> {
    let expected = n * action_dim;
    if actions.len() != expected {
        return Err(BatchError::ActionShape { num_envs: n, action_dim, expected, got: actions.len() });
    }
    Ok(actions.iter().position(|a| !a.is_finite()))
}

/// The error for the non-finite value `actions[i]`, of env `first_env + i / action_dim`.
fn non_finite_error(first_env: usize, action_dim: usize, i: usize, actions: &[f32]) -> BatchError {
    BatchError::NonFiniteAction { env: first_env + i / action_dim, component: i % action_dim, value: actions[i] }
}
