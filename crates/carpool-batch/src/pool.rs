//! The engine's own rayon pool, driven without allocating.
//!
//! Work handed to a rayon pool from outside it goes through the pool's global queue,
//! which allocates a block every few dozen jobs. So one pool thread runs a *driver*
//! loop for the engine's lifetime: the caller hands it a job through a mutex and
//! condition variable (no allocation), and the driver splits the job with rayon from
//! inside the pool, where jobs go to the workers' own, reused deques.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::{Arc, Condvar, Mutex};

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
    submitted: u64,
    completed: u64,
    panic: Option<String>,
    shutdown: bool,
}

struct Shared {
    slot: Mutex<Slot>,
    work: Condvar,
    done: Condvar,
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
        let shared = Arc::new(Shared { slot: Mutex::new(Slot::default()), work: Condvar::new(), done: Condvar::new() });
        let driver = shared.clone();
        pool.spawn(move || drive(&driver));
        Ok(Self { shared, _pool: pool })
    }

    /// Runs `job` on a pool thread (from where it may use rayon's parallel iterators)
    /// and waits for it. A panic in the job is re-raised here.
    pub(crate) fn run(&self, job: &mut (dyn FnMut() + Send)) {
        // SAFETY: only the lifetime is erased; this call does not return before the
        // driver has finished with the job (completed == submitted below).
        let job: *mut (dyn FnMut() + Send + 'static) = unsafe { std::mem::transmute(job as *mut (dyn FnMut() + Send)) };
        let mut slot = lock(&self.shared.slot);
        slot.job = Some(JobRef(job));
        slot.submitted += 1;
        let ticket = slot.submitted;
        self.shared.work.notify_one();
        while slot.completed < ticket {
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
        lock(&self.shared.slot).shutdown = true;
        self.shared.work.notify_one();
    }
}

fn lock(m: &Mutex<Slot>) -> std::sync::MutexGuard<'_, Slot> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

fn drive(shared: &Shared) {
    let mut slot = lock(&shared.slot);
    loop {
        if slot.shutdown {
            return;
        }
        let Some(job) = slot.job.take() else {
            slot = shared.work.wait(slot).unwrap_or_else(|e| e.into_inner());
            continue;
        };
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
        slot.completed = slot.submitted;
        shared.done.notify_all();
    }
}
