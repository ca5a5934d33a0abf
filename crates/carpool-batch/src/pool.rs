//! The engine's own thread pool: the caller and the pool's threads split a step's shards
//! between them, without allocating.
//!
//! The caller is one of the workers. It publishes a job (a shard count and a function of
//! the shard index), every participant claims shards from one counter until none are
//! left, and the caller returns once every helper that joined has finished. So a step
//! costs no hand-off to another thread and no wake-up of the caller at its end.
//!
//! Waking a sleeping thread costs tens of microseconds in a virtual machine. So a helper
//! watches for the next job for a bounded time ([`SpinBudget::helper_us`]) before it
//! sleeps, and the caller watches for the helpers to finish ([`SpinBudget::caller_us`])
//! before it does: steps that follow each other closely wake nobody. Watching yields the
//! core between short bursts, so a second engine (or any other thread) on the same cores
//! gets it when it needs it.
//!
//! The helpers are the threads of a rayon pool of their own, each running the helper
//! loop for the pool's lifetime. Rayon starts them through a spawn handler that keeps
//! their join handles, so dropping the pool joins them: once `drop` returns, every
//! helper thread has exited. Shards are claimed in any order, but a shard's work depends
//! on nothing outside it, so results do not depend on who ran it.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::{BatchError, SpinBudget, panic_message};

/// A job borrowed for the duration of one [`ShardPool::run`] call.
#[derive(Clone, Copy)]
struct JobRef(*const (dyn Fn(usize) + Sync + 'static));
// SAFETY: the job is `Sync`, and `run` keeps it alive until every helper that took it
// has finished with it.
unsafe impl Send for JobRef {}

#[derive(Default)]
struct Slot {
    /// The open job and its shard count; `None` once the caller has closed it.
    job: Option<(JobRef, usize)>,
    /// The first panic of the job, re-raised by the caller.
    panic: Option<String>,
}

struct Shared {
    slot: Mutex<Slot>,
    work: Condvar,
    done: Condvar,
    /// Jobs published so far; written with the slot's lock held, so that a helper that
    /// checks it under the lock before waiting misses no job. Read without it while
    /// watching.
    published: AtomicU64,
    /// The next shard to claim in the current job.
    next: AtomicUsize,
    /// Helpers working on the open (or just closed) job; changed with the slot's lock
    /// held, for the same reason as `published`.
    running: AtomicUsize,
    shutdown: AtomicBool,
    /// How long a helper watches for the next job before it sleeps.
    helper_spin: Duration,
}

/// Checks `ready` for up to `budget`, yielding the core between short bursts; whether it
/// became true. A zero budget checks once.
fn watch(ready: impl Fn() -> bool, budget: Duration) -> bool {
    if budget.is_zero() {
        return ready();
    }
    let start = Instant::now();
    loop {
        for _ in 0..64 {
            if ready() {
                return true;
            }
            std::hint::spin_loop();
        }
        if start.elapsed() >= budget {
            return ready();
        }
        std::thread::yield_now();
    }
}

/// Decrements the live-helper count when a helper thread's body ends, however it ends.
struct Alive(Arc<AtomicUsize>);
impl Drop for Alive {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::AcqRel);
    }
}

/// The caller plus `threads − 1` helper threads.
pub(crate) struct ShardPool {
    shared: Arc<Shared>,
    /// How long the caller watches for the helpers to finish before it sleeps.
    caller_spin: Duration,
    /// The rayon pool the helper loops run on; taken (dropped) in `drop` after the loops
    /// have been told to stop, so that rayon lets its threads end.
    rayon: Option<rayon::ThreadPool>,
    /// Join handles of rayon's threads, joined in `drop`.
    threads: Vec<JoinHandle<()>>,
    /// Helper threads started and not yet ended (for tests and diagnostics).
    live: Arc<AtomicUsize>,
}

impl ShardPool {
    /// A pool of `threads` ≥ 2 workers in all, the caller included, watching for work
    /// as long as `spin` says.
    pub(crate) fn new(threads: usize, spin: SpinBudget) -> Result<Self, BatchError> {
        let helpers = threads.saturating_sub(1).max(1);
        let live = Arc::new(AtomicUsize::new(0));
        let mut handles = Vec::with_capacity(helpers);
        let built = rayon::ThreadPoolBuilder::new()
            .num_threads(helpers)
            .thread_name(|i| format!("carpool-{i}"))
            // Rayon's default handler detaches its threads; this one keeps their handles
            // so that `drop` can join them.
            .spawn_handler(|thread| {
                let mut b = std::thread::Builder::new();
                if let Some(name) = thread.name() {
                    b = b.name(name.to_owned());
                }
                if let Some(size) = thread.stack_size() {
                    b = b.stack_size(size);
                }
                let alive = Alive(live.clone());
                live.fetch_add(1, Ordering::AcqRel);
                handles.push(b.spawn(move || {
                    let _alive = alive;
                    thread.run();
                })?);
                Ok(())
            })
            .build();
        let pool = match built {
            Ok(p) => p,
            Err(e) => {
                // Rayon has told the threads it started to end; wait for them.
                for h in handles {
                    let _ = h.join();
                }
                return Err(BatchError::ThreadPool(e.to_string()));
            }
        };
        let shared = Arc::new(Shared {
            slot: Mutex::new(Slot::default()),
            work: Condvar::new(),
            done: Condvar::new(),
            published: AtomicU64::new(0),
            next: AtomicUsize::new(0),
            running: AtomicUsize::new(0),
            shutdown: AtomicBool::new(false),
            helper_spin: spin.helper(),
        });
        for _ in 0..helpers {
            let shared = shared.clone();
            pool.spawn(move || help(&shared));
        }
        Ok(Self { shared, caller_spin: spin.caller(), rayon: Some(pool), threads: handles, live })
    }

    /// Helper threads started and not yet ended.
    #[cfg(test)]
    pub(crate) fn live_helpers(&self) -> Arc<AtomicUsize> {
        self.live.clone()
    }

    /// Runs `job(0) … job(shards − 1)`, each once, on this thread and the helpers, and
    /// returns when all have finished. A panic in any is re-raised here, after the rest
    /// have finished, so that nothing runs the job once this call has ended, whether it
    /// returns or unwinds. `&mut self`: one job at a time.
    pub(crate) fn run(&mut self, shards: usize, job: &(dyn Fn(usize) + Sync)) {
        // SAFETY: only the lifetime is erased; this call does not return or unwind before
        // the job is closed and no helper runs it any more (`running` back to 0 below;
        // nothing between publishing and that wait can unwind: the caller's own shards
        // run under `catch_unwind`, and `lock` and the condvar waits do not panic).
        let erased: *const (dyn Fn(usize) + Sync + 'static) =
            unsafe { std::mem::transmute(job as *const (dyn Fn(usize) + Sync)) };
        let shared = &*self.shared;
        let mut slot = lock(&shared.slot);
        shared.next.store(0, Ordering::Relaxed);
        slot.job = Some((JobRef(erased), shards));
        shared.published.fetch_add(1, Ordering::Release);
        drop(slot);
        shared.work.notify_all();

        let mine = catch_unwind(AssertUnwindSafe(|| claim(shared, shards, job)));

        // Close the job: a helper that comes for it from now on finds none. Then wait
        // for those that took it.
        let mut slot = lock(&shared.slot);
        slot.job = None;
        if shared.running.load(Ordering::Acquire) > 0 {
            drop(slot);
            watch(|| shared.running.load(Ordering::Acquire) == 0, self.caller_spin);
            slot = lock(&shared.slot);
            while shared.running.load(Ordering::Acquire) > 0 {
                slot = shared.done.wait(slot).unwrap_or_else(|e| e.into_inner());
            }
        }
        let theirs = slot.panic.take();
        drop(slot);
        if let Err(e) = mine {
            std::panic::resume_unwind(e);
        }
        if let Some(msg) = theirs {
            panic!("{msg}");
        }
    }
}

/// Claims and runs shards of `job` until none are left.
fn claim(shared: &Shared, shards: usize, job: &(dyn Fn(usize) + Sync)) {
    loop {
        let c = shared.next.fetch_add(1, Ordering::Relaxed);
        if c >= shards {
            return;
        }
        job(c);
    }
}

impl Drop for ShardPool {
    /// Stops the helper loops, lets rayon end its threads, and joins them: when this
    /// returns, no thread of the pool is left.
    fn drop(&mut self) {
        let slot = lock(&self.shared.slot);
        self.shared.shutdown.store(true, Ordering::Release);
        drop(slot);
        self.shared.work.notify_all();
        // Rayon ends its threads once the pool is dropped and its jobs (the helper loops,
        // returning now) are done.
        drop(self.rayon.take());
        for h in self.threads.drain(..) {
            // A helper's panics are caught in its loop; a join error would be rayon's own.
            let _ = h.join();
        }
        debug_assert_eq!(self.live.load(Ordering::Acquire), 0);
    }
}

fn lock(m: &Mutex<Slot>) -> std::sync::MutexGuard<'_, Slot> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// A helper's loop: join each published job while it is open, claim shards with the
/// caller, report when done.
fn help(shared: &Shared) {
    let mut seen = 0u64;
    loop {
        watch(
            || shared.published.load(Ordering::Acquire) > seen || shared.shutdown.load(Ordering::Acquire),
            shared.helper_spin,
        );
        let mut slot = lock(&shared.slot);
        let (job, shards) = loop {
            if shared.shutdown.load(Ordering::Acquire) {
                return;
            }
            let published = shared.published.load(Ordering::Acquire);
            if published > seen {
                seen = published;
                // Closed already (the caller ran every shard): wait for the next.
                if let Some(open) = slot.job {
                    break open;
                }
                continue;
            }
            slot = shared.work.wait(slot).unwrap_or_else(|e| e.into_inner());
        };
        shared.running.fetch_add(1, Ordering::AcqRel);
        drop(slot);
        // SAFETY: the caller does not return while `running` counts this helper.
        let result = catch_unwind(AssertUnwindSafe(|| claim(shared, shards, unsafe { &*job.0 })));
        slot = lock(&shared.slot);
        if let Err(e) = result
            && slot.panic.is_none()
        {
            slot.panic = Some(panic_message(&*e));
        }
        let last = shared.running.fetch_sub(1, Ordering::AcqRel) == 1;
        drop(slot);
        if last {
            shared.done.notify_all();
        }
    }
}

#[cfg(test)]
mod tests {
    use std::panic::{AssertUnwindSafe, catch_unwind};
    use std::sync::atomic::AtomicU32;
    use std::sync::mpsc;

    use super::*;

    /// Jobs published while the helper is still watching and after it has gone to sleep
    /// all run, every shard once, finished when `run` returns, and every job on both
    /// threads: shard 0 waits until another shard has run, which only the other thread
    /// can do. A lost wake-up fails the test instead of hanging it (bounded waits).
    #[test]
    fn every_shard_runs_once_on_both_threads_whether_the_helper_watches_or_sleeps() {
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            let mut pool = ShardPool::new(2, SpinBudget::default()).unwrap();
            for k in 0..300 {
                if k % 60 == 0 {
                    std::thread::sleep(SpinBudget::default().helper() * 4);
                }
                let counts: Vec<AtomicU32> = (0..16).map(|_| AtomicU32::new(0)).collect();
                let others = AtomicU32::new(0);
                let joined = AtomicBool::new(false);
                pool.run(counts.len(), &|c| {
                    counts[c].fetch_add(1, Ordering::Relaxed);
                    if c == 0 {
                        let start = Instant::now();
                        while others.load(Ordering::Acquire) == 0 && start.elapsed() < Duration::from_secs(10) {
                            std::thread::yield_now();
                        }
                        joined.store(others.load(Ordering::Acquire) > 0, Ordering::Relaxed);
                    } else {
                        others.fetch_add(1, Ordering::Release);
                    }
                });
                assert!(counts.iter().all(|n| n.load(Ordering::Relaxed) == 1), "job {k}: a shard ran twice or not");
                assert!(joined.load(Ordering::Relaxed), "job {k}: one thread did all the work");
            }
            tx.send(()).unwrap();
        });
        rx.recv_timeout(Duration::from_secs(120)).expect("the jobs did not finish in time");
    }

    /// A panic inside a shard comes back to the caller with its message, whichever thread
    /// ran it, and the pool keeps serving.
    #[test]
    fn a_panicking_shard_is_raised_in_the_caller() {
        let mut pool = ShardPool::new(2, SpinBudget::default()).unwrap();
        for bad in [0, 7] {
            let err = catch_unwind(AssertUnwindSafe(|| {
                pool.run(8, &|c| {
                    std::thread::sleep(Duration::from_micros(100));
                    assert!(c != bad, "shard {c} failed");
                })
            }))
            .unwrap_err();
            assert_eq!(panic_message(&*err), format!("shard {bad} failed"));
        }
        let ran = AtomicU32::new(0);
        pool.run(4, &|_| {
            ran.fetch_add(1, Ordering::Relaxed);
        });
        assert_eq!(ran.load(Ordering::Relaxed), 4);
    }

    /// A job that only finishes once `threads` distinct threads have each run a shard of
    /// it (bounded: gives up after 10 s), so every helper is provably alive and joined.
    fn run_on_all(pool: &mut ShardPool, threads: usize) -> bool {
        let ids = Mutex::new(Vec::new());
        pool.run(threads, &|_| {
            ids.lock().unwrap().push(std::thread::current().id());
            let start = Instant::now();
            while ids.lock().unwrap().len() < threads && start.elapsed() < Duration::from_secs(10) {
                std::thread::yield_now();
            }
        });
        let mut ids = ids.into_inner().unwrap();
        ids.sort_by_key(|id| format!("{id:?}"));
        ids.dedup();
        ids.len() == threads
    }

    /// Dropping the pool joins its helpers: once `drop` returns, every helper thread has
    /// exited (each decrements the count as its body ends, before the thread finishes,
    /// so a drop that did not join would usually leave it above zero). Also with no
    /// spinning at all, where every hand-off goes through the condvars.
    #[test]
    fn drop_returns_after_every_helper_thread_has_exited() {
        for spin in [SpinBudget::default(), SpinBudget::none(), SpinBudget::uniform(SpinBudget::MAX_US)] {
            for threads in [2, 4] {
                let mut pool = ShardPool::new(threads, spin).unwrap();
                let live = pool.live_helpers();
                for _ in 0..20 {
                    assert!(run_on_all(&mut pool, threads), "{spin:?}, {threads} threads: a helper did not join");
                }
                assert_eq!(live.load(Ordering::Acquire), threads - 1);
                drop(pool);
                assert_eq!(live.load(Ordering::Acquire), 0, "{spin:?}, {threads} threads: helpers outlived drop");
            }
        }
    }

    /// A pool dropped right after it was built (helpers perhaps not yet in their loop)
    /// still joins them all.
    #[test]
    fn a_pool_dropped_at_once_joins_its_helpers() {
        for _ in 0..50 {
            let pool = ShardPool::new(3, SpinBudget::default()).unwrap();
            let live = pool.live_helpers();
            drop(pool);
            assert_eq!(live.load(Ordering::Acquire), 0);
        }
    }
}
