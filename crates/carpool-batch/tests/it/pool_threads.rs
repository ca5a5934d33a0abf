//! The engine's helper threads live exactly as long as the engine: dropping it joins
//! them (they are gone once `drop` returns and the kernel has reaped them), and the spin
//! budgets change no bits.
//!
//! Threads are counted by name (`carpool-*`, the names the pool gives them) in
//! /proc/self/task, so the test runs alone in a child process of the test binary
//! ([`run_alone`]): no other engine of that process runs meanwhile.

use crate::common::{rollout, run_alone, task};
use carpool_batch::{AutoresetMode, BatchError, Engine, EngineConfig, SpinBudget};
use carpool_env::TaskConfig;

/// Threads of this process whose name starts with `carpool-`.
#[cfg(target_os = "linux")]
fn helper_threads() -> usize {
    std::fs::read_dir("/proc/self/task")
        .expect("/proc/self/task")
        .filter_map(|t| std::fs::read_to_string(t.ok()?.path().join("comm")).ok())
        .filter(|name| name.starts_with("carpool-"))
        .count()
}

/// [`helper_threads`] once it reaches `expected`, or after 10 s. A new thread names
/// itself when it first runs, which on a loaded machine can be a while after its start;
/// and a joined thread can still be listed for a moment after `join` returns (the kernel
/// wakes the joiner when the thread clears its tid, before it removes the task), which
/// CI hit once on a loaded machine. A helper that outlives its engine (still waiting for
/// work) stays listed, and fails this.
#[cfg(target_os = "linux")]
fn helper_threads_once(expected: usize) -> usize {
    let start = std::time::Instant::now();
    loop {
        let n = helper_threads();
        if n == expected || start.elapsed() > std::time::Duration::from_secs(10) {
            return n;
        }
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
}

fn engine(threads: usize, spin: SpinBudget) -> Result<Engine<carpool_env::LaneKeeping>, BatchError> {
    let mut cfg = EngineConfig::new(1500);
    cfg.num_threads = Some(threads);
    cfg.autoreset = AutoresetMode::NextStep;
    cfg.spin = spin;
    Engine::new(task(TaskConfig::default()), &cfg)
}

#[test]
fn helpers_are_joined_on_drop_spin_budgets_keep_bits_and_absurd_budgets_are_rejected() {
    if !run_alone("pool_threads::helpers_are_joined_on_drop_spin_budgets_keep_bits_and_absurd_budgets_are_rejected") {
        return;
    }
    #[cfg(target_os = "linux")]
    {
        assert_eq!(helper_threads(), 0);
        let mut a = engine(4, SpinBudget::default()).unwrap();
        let mut b = engine(2, SpinBudget::none()).unwrap();
        rollout(&mut a, 0, 3);
        rollout(&mut b, 0, 3);
        assert_eq!(helper_threads_once(3 + 1), 3 + 1);
        drop(a);
        assert_eq!(helper_threads_once(1), 1, "an engine's helpers outlived its drop");
        // Dropped on another thread than the one that made and stepped it.
        std::thread::spawn(move || drop(b)).join().unwrap();
        assert_eq!(helper_threads_once(0), 0);
        // An engine dropped at once, before its helpers were ever used.
        for _ in 0..20 {
            drop(engine(3, SpinBudget::default()).unwrap());
            assert_eq!(helper_threads_once(0), 0);
        }
    }

    let mut reference = engine(1, SpinBudget::default()).unwrap();
    let reference = rollout(&mut reference, 5, 60);
    for spin in
        [SpinBudget::none(), SpinBudget::uniform(SpinBudget::MAX_US), SpinBudget { helper_us: 0, caller_us: 500 }]
    {
        let mut e = engine(2, spin).unwrap();
        let out = rollout(&mut e, 5, 60);
        assert!(
            out.iter().zip(&reference).all(|(x, y)| x.bits() == y.bits()),
            "spin budget {spin:?} changed the outputs"
        );
    }

    let err = engine(2, SpinBudget { helper_us: 1_000_000, caller_us: 50 }).unwrap_err();
    assert!(
        matches!(&err, BatchError::InvalidSetting { name: "helper_spin_us", value, .. } if value == "1000000"),
        "{err:?}"
    );
    assert!(err.to_string().contains("at most 10000"), "{err}");
    // Checked even where the budget is unused (one thread): a bad setting is a bad setting.
    assert!(engine(1, SpinBudget { helper_us: 0, caller_us: 10_001 }).is_err());
}
