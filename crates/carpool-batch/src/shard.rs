//! How the engine's per-env state is cut into shards and stepped in parallel: the
//! per-env arrays ([`EnvState`]), their raw parts and shards ([`RawParts`], [`Shard`]),
//! the output rows the threads write ([`Rows`], [`OutRows`]), the step and integrate of
//! one shard, and [`run_shards`]. The soundness argument is in the engine's module docs.

use std::marker::PhantomData;
use std::panic::{AssertUnwindSafe, catch_unwind};

use carpool_dynamics::LANES;
use carpool_dynamics::simd::SimdLevel;
use carpool_env::rng::EnvRng;
use carpool_env::{BlockOut, BlockTask};

use crate::pool::ShardPool;
use crate::{AutoresetMode, panic_message};

/// The per-env arrays that the parallel sections cut into shards.
pub(crate) struct EnvState<T: BlockTask> {
    pub(crate) blocks: Vec<T::Block>,
    pub(crate) lanes: Vec<T::Lane>,
    pub(crate) rngs: Vec<EnvRng>,
    pub(crate) steps: Vec<u32>,
    pub(crate) pending_reset: Vec<bool>,
}

/// A buffer borrowed mutably for `'a`, whose rows the worker threads write in parallel:
/// each parallel task forms slices only over its own rows, so no two tasks alias. The
/// borrow keeps the buffer alive and untouched by anyone else while any copy exists.
pub(crate) struct Rows<'a, P> {
    pub(crate) ptr: *mut P,
    pub(crate) len: usize,
    pub(crate) _borrow: PhantomData<&'a mut [P]>,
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
    pub(crate) fn new(buf: &'a mut [P]) -> Self {
        Self { ptr: buf.as_mut_ptr(), len: buf.len(), _borrow: PhantomData }
    }

    /// Rows `[start, start + len)`, checked to lie in the buffer (a bug panics here
    /// instead of writing out of bounds).
    ///
    /// # Safety
    /// No other live reference may overlap `[start, start + len)` while the slice lives.
    #[inline(always)]
    pub(crate) unsafe fn slice(self, start: usize, len: usize) -> &'a mut [P] {
        assert!(start <= self.len && len <= self.len - start, "rows out of bounds");
        // SAFETY: in bounds (checked above) of a buffer borrowed mutably for 'a;
        // exclusive by the caller's contract.
        unsafe { std::slice::from_raw_parts_mut(self.ptr.add(start), len) }
    }
}

/// Every output buffer of one step.
#[derive(Clone, Copy)]
pub(crate) struct OutRows<'a> {
    pub(crate) obs: Rows<'a, f32>,
    pub(crate) reward: Rows<'a, f32>,
    pub(crate) terms: Rows<'a, f32>,
    pub(crate) terminated: Rows<'a, bool>,
    pub(crate) truncated: Rows<'a, bool>,
    pub(crate) status: Rows<'a, u8>,
    pub(crate) final_obs: Option<Rows<'a, f32>>,
}

/// The engine's per-env arrays as raw parts, borrowed mutably from [`EnvState`] for
/// `'a` and cut into shards by [`RawParts::shard`]: the one place shard boundaries are
/// computed, whether one thread runs them or several claim them.
pub(crate) struct RawParts<'a, T: BlockTask> {
    pub(crate) blocks: *mut T::Block,
    pub(crate) n_blocks: usize,
    pub(crate) lanes: *mut T::Lane,
    pub(crate) rngs: *mut EnvRng,
    pub(crate) steps: *mut u32,
    pub(crate) pending_reset: *mut bool,
    /// Envs (the length of every per-env array).
    pub(crate) n: usize,
    pub(crate) _borrow: PhantomData<&'a mut EnvState<T>>,
}

// SAFETY: the parts are only turned into slices by `shard`, whose contract keeps them
// disjoint, between threads too, so a thread only ever gets exclusive access to its
// shard's values: that needs them `Send`, which blocks and lanes are by `BlockTask`'s
// bounds (and `EnvRng`, `u32`, `bool` are).
unsafe impl<T: BlockTask> Sync for RawParts<'_, T> {}

impl<T: BlockTask> EnvState<T> {
    /// Every array, borrowed mutably for as long as the parts live.
    pub(crate) fn parts(&mut self) -> RawParts<'_, T> {
        let n = self.lanes.len();
        self.parts_of(0..n)
    }

    /// The arrays of the envs of `envs` alone (a range that starts on a block, and ends
    /// on one or at the last env), borrowed mutably for as long as the parts live: their
    /// shards count envs from `envs.start`.
    pub(crate) fn parts_of(&mut self, envs: std::ops::Range<usize>) -> RawParts<'_, T> {
        assert!(
            envs.start.is_multiple_of(LANES) && envs.start < envs.end && envs.end <= self.lanes.len(),
            "bad env range"
        );
        let blocks = &mut self.blocks[envs.start / LANES..envs.end.div_ceil(LANES)];
        RawParts {
            blocks: blocks.as_mut_ptr(),
            n_blocks: blocks.len(),
            lanes: self.lanes[envs.clone()].as_mut_ptr(),
            rngs: self.rngs[envs.clone()].as_mut_ptr(),
            steps: self.steps[envs.clone()].as_mut_ptr(),
            pending_reset: self.pending_reset[envs.clone()].as_mut_ptr(),
            n: envs.len(),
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
    pub(crate) unsafe fn shard(&self, c: usize, cb: usize, cl: usize) -> Shard<'a, T> {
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
pub(crate) struct Shard<'a, T: BlockTask> {
    pub(crate) blocks: &'a mut [T::Block],
    pub(crate) lanes: &'a mut [T::Lane],
    pub(crate) rngs: &'a mut [EnvRng],
    pub(crate) steps: &'a mut [u32],
    pub(crate) pending_reset: &'a mut [bool],
}

/// Steps one shard: the task's block step (its own SIMD kernels), then the engine's
/// bookkeeping.
pub(crate) struct StepShard<'a, T: BlockTask> {
    pub(crate) task: &'a T,
    pub(crate) shard: Shard<'a, T>,
    /// Global row of the shard's first env.
    pub(crate) env0: usize,
    pub(crate) actions: &'a [f32],
    pub(crate) out: OutRows<'a>,
    pub(crate) mode: AutoresetMode,
}

impl<T: BlockTask> StepShard<'_, T> {
    /// Steps the shard's blocks with the task's code of level `simd`, then does the
    /// engine's bookkeeping (time limits, autoreset) row by row.
    pub(crate) fn run(self, simd: SimdLevel) {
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
pub(crate) struct IntegrateShard<'a, T: BlockTask> {
    pub(crate) task: &'a T,
    pub(crate) blocks: &'a mut [T::Block],
}

impl<T: BlockTask> IntegrateShard<'_, T> {
    pub(crate) fn run(self, simd: SimdLevel) {
        for b in self.blocks.iter_mut() {
            self.task.integrate_block(simd, b);
        }
    }
}

/// Runs `f` over the shards of `parts` (`cb` blocks each), in parallel when there is a
/// pool. Shards are the same whatever the thread count, so results do not depend on it.
/// A panic in any shard comes back as its message, after every thread has finished with
/// the call (the pool's contract; on this thread trivially).
pub(crate) fn run_shards<T, F>(
    pool: &mut Option<ShardPool>,
    parts: RawParts<'_, T>,
    cb: usize,
    f: F,
) -> Result<(), String>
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
