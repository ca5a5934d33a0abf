//! A panic inside a shard (a bug in a task) poisons the engine: the call that panicked
//! and every later step get clean, typed errors naming what happened and how to recover,
//! never a write through a stale pointer or a step on half-updated envs; resetting every
//! env recovers it, to the very bits of a fresh engine. With one thread (no pool) and
//! with several (the panicking shard run by the caller or by a helper).

use std::sync::Arc;
use std::sync::atomic::Ordering;

use crate::common::{Outputs, PANIC_ACTION, PanicTask, actions};
use carpool_batch::{AutoresetMode, BatchError, Engine, EngineConfig, Seeds, StepBuffers};
use carpool_env::config::NonFiniteAction;
use carpool_env::{BlockTask, TaskConfig};

/// 4 shards of 512 envs (the last one short), so a panic hits one shard of several.
const N: usize = 1900;

fn engine(task: &Arc<PanicTask>, threads: usize, mode: AutoresetMode) -> Engine<PanicTask> {
    let mut cfg = EngineConfig::new(N);
    cfg.num_threads = Some(threads);
    cfg.autoreset = mode;
    cfg.non_finite = Some(NonFiniteAction::Zero);
    Engine::new(task.clone(), &cfg).unwrap()
}

/// Steps with the engine's own scratch standing in for terms and status (the buffers a
/// panic used to lose), then copies them out, so the comparison covers them.
fn step_into_scratch(e: &mut Engine<PanicTask>, a: &[f32], out: &mut Outputs) -> Result<(), BatchError> {
    let mut b = StepBuffers::new(&mut out.obs, &mut out.reward, &mut out.terminated, &mut out.truncated);
    b.final_obs = Some(&mut out.final_obs);
    e.step(a, b)?;
    out.terms.copy_from_slice(e.last_terms());
    out.status.copy_from_slice(e.last_status());
    Ok(())
}

fn assert_poisoned(err: BatchError, op: &str, unreset: usize) {
    let msg = err.to_string();
    match err {
        BatchError::Poisoned { op: o, unreset: u, num_envs: N, .. } if o == op && u == unreset => {}
        other => panic!("expected Poisoned {{ op: {op}, unreset: {unreset} }}, got {other:?}"),
    }
    assert!(msg.contains("panicked") && msg.contains("reset") && msg.contains("new engine"), "{msg}");
}

#[test]
fn a_panic_in_one_shard_poisons_the_engine_until_every_env_is_reset() {
    let t = PanicTask::new(TaskConfig::default());
    let spec = t.spec().clone();
    let (od, nt) = (spec.obs_dim(), spec.n_terms());
    for threads in [1, 2, 3] {
        for mode in [AutoresetMode::NextStep, AutoresetMode::SameStep] {
            // The first shard is usually the caller's, the last a helper's.
            for bad_env in [3, N / 2, N - 1] {
                let what = format!("threads={threads} {mode:?} bad env {bad_env}");
                let mut e = engine(&t, threads, mode);
                let mut fresh = engine(&t, threads, mode);
                let mut out = Outputs::new(N, od, nt);
                let mut ref_out = Outputs::new(N, od, nt);
                e.reset(Seeds::Base(11), None, &mut out.obs).unwrap();
                for s in 0..5 {
                    step_into_scratch(&mut e, &actions(N, 1, s), &mut out).unwrap();
                }

                let mut bad = actions(N, 1, 5);
                bad[bad_env] = PANIC_ACTION;
                bad[7] = f32::NAN; // the zeroed-actions scratch is in use too
                let err = step_into_scratch(&mut e, &bad, &mut out).unwrap_err();
                let msg = err.to_string();
                assert!(
                    matches!(&err, BatchError::Panicked { op: "step", message } if message.contains("injected panic in step_block")),
                    "{what}: {err:?}"
                );
                assert!(msg.contains("no longer trustworthy") && msg.contains("reset"), "{what}: {msg}");
                assert!(e.is_poisoned());

                // Every later call that would use the envs' state is refused, and changes nothing.
                assert_poisoned(step_into_scratch(&mut e, &actions(N, 1, 6), &mut out).unwrap_err(), "step", N);
                assert_poisoned(e.integrate_only().unwrap_err(), "integrate_only", N);
                let mut params = vec![0.0; N * t.param_names().len()];
                assert_poisoned(e.params(&mut params).unwrap_err(), "params", N);

                // Masked resets count: half the envs reset still leaves the rest.
                let first_half: Vec<bool> = (0..N).map(|i| i < N / 2).collect();
                let second_half: Vec<bool> = first_half.iter().map(|b| !b).collect();
                e.reset(Seeds::Base(12), Some(&first_half), &mut out.obs).unwrap();
                assert_poisoned(step_into_scratch(&mut e, &actions(N, 1, 6), &mut out).unwrap_err(), "step", N - N / 2);
                e.reset(Seeds::Base(12), Some(&second_half), &mut out.obs).unwrap();
                assert!(!e.is_poisoned(), "{what}");

                // Recovered: the same bits as a fresh engine reset with the same seed, the
                // scratch buffers included (they were never lost).
                fresh.reset(Seeds::Base(12), None, &mut ref_out.obs).unwrap();
                assert_eq!(out.obs, ref_out.obs, "{what}: observations after the reset");
                for s in 0..40 {
                    let mut a = actions(N, 1, s);
                    a[7] = f32::NAN;
                    step_into_scratch(&mut e, &a, &mut out).unwrap();
                    step_into_scratch(&mut fresh, &a, &mut ref_out).unwrap();
                    assert!(out.bits() == ref_out.bits(), "{what}: step {s} after recovery differs");
                }
                assert_eq!(e.last_terms().len(), N * nt);
                assert_eq!(e.last_status().len(), N);
            }
        }
    }
}

#[test]
fn a_panic_in_reset_poisons_and_a_later_full_reset_recovers() {
    let t = PanicTask::new(TaskConfig::default());
    let spec = t.spec().clone();
    for threads in [1, 2] {
        let mut e = engine(&t, threads, AutoresetMode::NextStep);
        let mut out = Outputs::new(N, spec.obs_dim(), spec.n_terms());
        e.reset(Seeds::Base(1), None, &mut out.obs).unwrap();
        t.panic_on_reset.store(true, Ordering::Relaxed);
        let mask: Vec<bool> = (0..N).map(|i| i % 3 == 0).collect();
        match e.reset(Seeds::Base(2), Some(&mask), &mut out.obs).unwrap_err() {
            BatchError::Panicked { op: "reset", message } => assert!(message.contains("reset_lane"), "{message}"),
            other => panic!("threads={threads}: {other:?}"),
        }
        t.panic_on_reset.store(false, Ordering::Relaxed);
        // Even envs outside the mask count as not reset: the panic says nothing about them.
        assert_poisoned(e.step(&actions(N, 1, 0), out.buffers()).unwrap_err(), "step", N);
        e.reset(Seeds::Continue, None, &mut out.obs).unwrap();
        e.step(&actions(N, 1, 0), out.buffers()).unwrap();
        assert!(out.obs.iter().all(|v| v.is_finite()));
    }
}

/// Autoreset runs inside the step: a panic there is caught the same way.
#[test]
fn a_panic_in_an_autoreset_inside_a_step_poisons_the_engine() {
    let t = PanicTask::new(TaskConfig::default());
    let spec = t.spec().clone();
    for threads in [1, 2] {
        let mut e = engine(&t, threads, AutoresetMode::NextStep);
        let mut out = Outputs::new(N, spec.obs_dim(), spec.n_terms());
        e.reset(Seeds::Base(3), None, &mut out.obs).unwrap();
        // Step until some env ended, so the next step autoresets it.
        let mut s = 0;
        while !out.terminated.iter().chain(&out.truncated).any(|d| *d) {
            e.step(&actions(N, 1, s), out.buffers()).unwrap();
            s += 1;
            assert!(s < 2000, "no episode ended");
        }
        t.panic_on_reset.store(true, Ordering::Relaxed);
        let err = e.step(&actions(N, 1, s), out.buffers()).unwrap_err();
        t.panic_on_reset.store(false, Ordering::Relaxed);
        assert!(matches!(err, BatchError::Panicked { op: "step", .. }), "threads={threads}: {err:?}");
        assert_poisoned(e.step(&actions(N, 1, s), out.buffers()).unwrap_err(), "step", N);
        e.reset(Seeds::Base(3), None, &mut out.obs).unwrap();
        e.step(&actions(N, 1, 0), out.buffers()).unwrap();
    }
}

/// The hidden hook the Python binding's tests use goes through the same path.
#[test]
fn the_test_hook_panics_in_the_named_shard_and_poisons() {
    let t = PanicTask::new(TaskConfig::default());
    for threads in [1, 2] {
        let mut e = engine(&t, threads, AutoresetMode::NextStep);
        let mut obs = vec![0.0; N * t.spec().obs_dim()];
        e.reset(Seeds::Base(0), None, &mut obs).unwrap();
        match e.panic_in_shard_for_tests(1500).unwrap_err() {
            BatchError::Panicked { message, .. } => assert!(message.contains("env 1500"), "{message}"),
            other => panic!("{other:?}"),
        }
        assert!(e.is_poisoned());
        e.reset(Seeds::Base(0), None, &mut obs).unwrap();
        assert!(!e.is_poisoned());
    }
}
