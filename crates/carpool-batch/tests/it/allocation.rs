//! The step path allocates nothing: a counting global allocator proves it. It counts the
//! allocations of every thread (the engine's helpers' too), so each test here runs alone
//! in a child process of the test binary ([`run_alone`]), where no other test allocates
//! meanwhile; in this binary the allocator only counts, for every test.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use std::sync::{Arc, Mutex};

use crate::common::{Outputs, actions, engine, run_alone, task};
use carpool_batch::{AutoresetMode, SharedEngine, Stepper};
use carpool_env::{BlockTask, TaskConfig};

struct Counting;
static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        // SAFETY: forwarded unchanged.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarded unchanged.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        // SAFETY: forwarded unchanged.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn steps_allocate_nothing_with_one_and_two_threads() {
    if !run_alone("allocation::steps_allocate_nothing_with_one_and_two_threads") {
        return;
    }
    let t = task(TaskConfig::default());
    let spec = t.spec().clone();
    for threads in [1, 2] {
        for mode in [AutoresetMode::NextStep, AutoresetMode::SameStep] {
            let n = 1000;
            let mut e = engine(&t, n, threads, mode);
            let mut out = Outputs::new(n, spec.obs_dim(), spec.n_terms());
            e.reset(carpool_batch::Seeds::Base(1), None, &mut out.obs).unwrap();
            let all: Vec<Vec<f32>> = (0..400).map(|s| actions(n, spec.action_dim(), s)).collect();
            // Warm up: the pool's threads and queues allocate once.
            for a in &all[..50] {
                e.step(a, out.buffers()).unwrap();
            }
            let before = ALLOCATIONS.load(Ordering::SeqCst);
            let mut dones = 0;
            for a in &all[50..] {
                e.step(a, out.buffers()).unwrap();
                dones += out.terminated.iter().filter(|d| **d).count();
            }
            let after = ALLOCATIONS.load(Ordering::SeqCst);
            assert!(dones > 0, "no episode ended: resets were not exercised");
            assert_eq!(after - before, 0, "{threads} threads, {mode:?}: {} allocations in 350 steps", after - before);
        }
    }
}

/// Asynchronous steps of two ranges in flight, collected and their buffers recycled:
/// once warm, submit, step, collect and recycle allocate nothing (on any thread).
#[test]
fn recycled_async_steps_allocate_nothing() {
    if !run_alone("allocation::recycled_async_steps_allocate_nothing") {
        return;
    }
    let t = task(TaskConfig::default());
    let spec = t.spec().clone();
    let (od, nt, ad) = (spec.obs_dim(), spec.n_terms(), spec.action_dim());
    for mode in [AutoresetMode::NextStep, AutoresetMode::SameStep] {
        let n = 1000;
        let mut e = engine(&t, n, 2, mode);
        let mut obs = vec![0.0; n * od];
        e.reset(carpool_batch::Seeds::Base(1), None, &mut obs).unwrap();
        let shared: SharedEngine<_> = Arc::new(Mutex::new(Some(e)));
        let stepper = Stepper::start(shared, od, nt, mode == AutoresetMode::SameStep).unwrap();
        let (a, b) = (0..496, 496..n);
        let all: Vec<Vec<f32>> = (0..300).map(|s| actions(n, ad, s)).collect();
        let mut dones = 0;
        let mut before = 0;
        for (s, x) in all.iter().enumerate() {
            // Warm up: the thread, the queue and the spare buffers allocate once.
            if s == 50 {
                before = ALLOCATIONS.load(Ordering::SeqCst);
            }
            let ta = stepper.submit(a.clone(), &x[a.start * ad..a.end * ad]);
            let tb = stepper.submit(b.clone(), &x[b.start * ad..b.end * ad]);
            for ticket in [ta, tb] {
                let out = stepper.collect(ticket).unwrap();
                dones += out.terminated.iter().filter(|d| **d).count();
                stepper.recycle(out);
            }
        }
        let after = ALLOCATIONS.load(Ordering::SeqCst);
        assert!(dones > 0, "no episode ended: resets were not exercised");
        assert_eq!(after - before, 0, "{mode:?}: {} allocations in 250 rounds of two async steps", after - before);
    }
}
