//! The engine's own rayon pool, driven without allocating.
//!
//! Work handed to a rayon pool from outside it goes through the pool's global queue,
//! which allocates a block every few dozen jobs. So one pool thread runs a *driver*
//! loop for the engine's lifetime: the caller hands it a job through a mutex and
//! condition variable (no allocation), and the driver splits the job with rayon from
//! inside the pool, where jobs go to the workers' own, reused deques.
//!
//! Waking a sleeping thread costs tens of microseconds in a virtual machine (an
//! inter-processor interrupt and a VM exit), several per step. So each side watches for
//! the other for a bounded time (see [`CALLER_SPIN`], [`DRIVER_SPIN`]) before it sleeps:
//! steps that follow each other closely hand over without a wake-up.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use crate::BatchError;

/// A job borrowed for the duration of one [`ShardPool::run`] call.
#[derive(Clone, Copy)]
struct JobRef(*mut (dyn FnMut() + Send + 'static));
// SAFETY: the job is `Send`, and `run` keeps it alive (and unused) until the driver is
// done with it.
unsafe impl Send for JobRef {}

#[derive(Default)]
struct Slot {
    job: Option<JobRef>,
    panic: Option<String>,
}

/// How long the caller watches for its job to finish before it sleeps: short, because
/// a watching caller takes a core the job could use.
const CALLER_SPIN: Duration = Duration::from_micros(20);
/// How long the driver watches for the next job before it sleeps: long enough for a
/// caller that steps in a loop, short enough to cost nothing noticeable otherwise.
const DRIVER_SPIN: Duration = Duration::from_micros(200);

struct Shared {
    slot: Mutex<Slot>,
    work: Condvar,
    done: Condvar,
    /// Jobs handed in and jobs finished so far, and the request to stop. Written with the
    /// slot's lock held, so that a thread that checks them under the lock before waiting
    /// on a condition variable misses no change; read without it while watching.
    submitted: AtomicU64,
    completed: AtomicU64,
    shutdown: AtomicBool,
}

/// Checks `ready` for up to `budget`, yielding the core between short bursts; whether it
/// became true.
fn watch(ready: impl Fn() -> bool, budget: Duration) -> bool {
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

/// A rayon pool of `threads` threads plus its driver.
pub(crate) struct ShardPool {
    shared: Arc<Shared>,
    // Kept alive for the driver; dropped after it is told to stop.
    _pool: rayon::ThreadPool,
}

impl ShardPool {
    pub(crate) fn new(threads: usize) -> Result<Self, BatchError> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(|i| format!("carpool-{i}"))
            .build()
            .map_err(|e| BatchError::ThreadPool(e.to_string()))?;
        let shared = Arc::new(Shared {
            slot: Mutex::new(Slot::default()),
            work: Condvar::new(),
            done: Condvar::new(),
            submitted: AtomicU64::new(0),
            completed: AtomicU64::new(0),
            shutdown: AtomicBool::new(false),
        });
        let driver = shared.clone();
        pool.spawn(move || drive(&driver));
        Ok(Self { shared, _pool: pool })
    }

    /// Runs `job` on a pool thread (from where it may use rayon's parallel iterators)
    /// and waits for it. A panic in the job is re-raised here.
    pub(crate) fn run(&self, job: &mut (dyn FnMut() + Send)) {
        // SAFETY: only the lifetime is erased; this call does not return before the
        // driver has finished with the job (`completed` reaches its ticket below).
        let job: *mut (dyn FnMut() + Send + 'static) = unsafe { std::mem::transmute(job as *mut (dyn FnMut() + Send)) };
        let mut slot = lock(&self.shared.slot);
        slot.job = Some(JobRef(job));
        let ticket = self.shared.submitted.load(Ordering::Relaxed) + 1;
        self.shared.submitted.store(ticket, Ordering::Release);
        drop(slot);
        self.shared.work.notify_one();
        watch(|| self.shared.completed.load(Ordering::Acquire) >= ticket, CALLER_SPIN);
        let mut slot = lock(&self.shared.slot);
        while self.shared.completed.load(Ordering::Acquire) < ticket {
            slot = self.shared.done.wait(slot).unwrap_or_else(|e| e.into_inner());
        }
        if let Some(msg) = slot.panic.take() {
            drop(slot);
            panic!("{msg}");
        }
    }
}

impl Drop for ShardPool {
    fn drop(&mut self) {
        let slot = lock(&self.shared.slot);
        self.shared.shutdown.store(true, Ordering::Release);
        drop(slot);
        self.shared.work.notify_one();
    }
}

fn lock(m: &Mutex<Slot>) -> std::sync::MutexGuard<'_, Slot> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

fn drive(shared: &Shared) {
    loop {
        // The driver alone writes `completed`: a job is waiting while `submitted` is ahead.
        let waiting = || shared.submitted.load(Ordering::Acquire) > shared.completed.load(Ordering::Relaxed);
        watch(|| waiting() || shared.shutdown.load(Ordering::Acquire), DRIVER_SPIN);
        let mut slot = lock(&shared.slot);
        let job = loop {
            if shared.shutdown.load(Ordering::Acquire) {
                return;
            }
            if let Some(job) = slot.job.take() {
                break job;
            }
            slot = shared.work.wait(slot).unwrap_or_else(|e| e.into_inner());
        };
        let ticket = shared.submitted.load(Ordering::Acquire);
        drop(slot);
        // SAFETY: `run` keeps the job alive until `completed` reaches its ticket.
        let result = catch_unwind(AssertUnwindSafe(|| unsafe { (*job.0)() }));
        slot = lock(&shared.slot);
        if let Err(e) = result {
            let msg = e
                .downcast_ref::<&str>()
                .map(|s| (*s).to_owned())
                .or_else(|| e.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "engine worker panicked".to_owned());
            slot.panic = Some(msg);
        }
        shared.completed.store(ticket, Ordering::Release);
        drop(slot);
        shared.done.notify_all();
    }
}

#[cfg(test)]
mod tests {
    use std::panic::{AssertUnwindSafe, catch_unwind};
    use std::sync::mpsc;

    use super::*;

    /// Jobs handed over while the driver is still watching and after it has gone to
    /// sleep all run, once each, and are finished when `run` returns. A lost wake-up
    /// would hang: the jobs run on a thread of their own, and the test fails if they
    /// are not done in time.
    #[test]
    fn jobs_run_whether_the_driver_watches_or_sleeps() {
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            let pool = ShardPool::new(2).unwrap();
            let mut count = 0u32;
            for k in 0..300 {
                if k % 60 == 0 {
                    std::thread::sleep(DRIVER_SPIN * 4);
                }
                let before = count;
                pool.run(&mut || count += 1);
                assert_eq!(count, before + 1);
            }
            tx.send(count).unwrap();
        });
        assert_eq!(rx.recv_timeout(Duration::from_secs(30)), Ok(300));
    }

    /// A panic inside a job comes back to the caller with its message, and the pool
    /// keeps serving.
    #[test]
    fn a_panicking_job_is_raised_in_the_caller() {
        let pool = ShardPool::new(2).unwrap();
        let err = catch_unwind(AssertUnwindSafe(|| pool.run(&mut || panic!("shard 3 failed")))).unwrap_err();
        assert_eq!(err.downcast_ref::<String>().map(String::as_str), Some("shard 3 failed"));
        let mut ran = false;
        pool.run(&mut || ran = true);
        assert!(ran);
    }
}
