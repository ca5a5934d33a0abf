//! The stepping thread of asynchronous steps ([`Stepper`]): steps run in submission
//! order and give the bits of synchronous steps of the same ranges; tickets are collected
//! in any order, once; a panic in a step is reported at its collect and the thread serves
//! on; shutdown steps the jobs queued before it and returns, and later submits are
//! refused. (That its steps allocate nothing once warm is in `allocation`.)

use std::ops::Range;
use std::sync::atomic::Ordering;
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use carpool_batch::{
    AutoresetMode, BatchError, Engine, EngineConfig, JobOutputs, Seeds, SharedEngine, Stepper, StepperError,
};
use carpool_env::config::NonFiniteAction;
use carpool_env::{BlockTask, TaskConfig};

use crate::common::{Outputs, PANIC_ACTION, PanicTask, action, engine, task};

const N: usize = 43; // the last range ends at N, off a block boundary
const RANGES: [Range<usize>; 3] = [0..16, 16..24, 24..N];

fn short() -> TaskConfig {
    let mut cfg = TaskConfig::default();
    cfg.road.pool_size = 4;
    cfg.max_episode_steps = 7;
    cfg
}

/// The actions of range `envs` at its step `s`.
fn range_actions(envs: &Range<usize>, s: usize) -> Vec<f32> {
    envs.clone().map(|i| action(i, s)).collect()
}

/// Runs `f` on a thread of its own and fails if it has not returned within 120 s: a
/// stepper that hangs fails the test instead of hanging the test binary.
fn within_time_limit(f: impl FnOnce() + Send + 'static) {
    let (tx, rx) = mpsc::channel();
    let t = std::thread::spawn(move || {
        f();
        let _ = tx.send(());
    });
    match rx.recv_timeout(Duration::from_secs(120)) {
        Ok(()) => t.join().unwrap(),
        // The thread panicked (dropping the sender): re-raise its panic here.
        Err(mpsc::RecvTimeoutError::Disconnected) => std::panic::resume_unwind(t.join().unwrap_err()),
        Err(mpsc::RecvTimeoutError::Timeout) => panic!("the stepper test did not finish within 120 s"),
    }
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// `got` (a job's outputs) has the bits of `want` (the same step, synchronous).
fn assert_same(got: &JobOutputs, want: &Outputs, od: usize, same_step: bool, what: &str) {
    assert_eq!(bits(&got.obs), bits(&want.obs), "{what}: obs");
    assert_eq!(bits(&got.reward), bits(&want.reward), "{what}: reward");
    assert_eq!(got.terminated, want.terminated, "{what}: terminated");
    assert_eq!(got.truncated, want.truncated, "{what}: truncated");
    assert_eq!(bits(&got.terms), bits(&want.terms), "{what}: terms");
    assert_eq!(got.status, want.status, "{what}: status");
    assert_eq!(got.final_obs.is_some(), same_step, "{what}: final_obs only in same_step mode");
    if let Some(final_obs) = &got.final_obs {
        for k in 0..got.rows() {
            if got.terminated[k] || got.truncated[k] {
                let row = k * od..(k + 1) * od;
                assert_eq!(bits(&final_obs[row.clone()]), bits(&want.final_obs[row]), "{what}: final_obs row {k}");
            }
        }
    }
}

#[test]
fn submitted_steps_run_in_order_and_give_the_bits_of_synchronous_steps() {
    within_time_limit(|| {
        for mode in [AutoresetMode::NextStep, AutoresetMode::SameStep] {
            let same_step = mode == AutoresetMode::SameStep;
            let t = task(short());
            let spec = t.spec().clone();
            let (od, nt) = (spec.obs_dim(), spec.n_terms());
            let mut sync = engine(&t, N, 2, mode);
            let mut first = vec![0.0; N * od];
            sync.reset(Seeds::Base(5), None, &mut first).unwrap();
            let mut e = engine(&t, N, 2, mode);
            e.reset(Seeds::Base(5), None, &mut first).unwrap();
            let shared: SharedEngine<_> = Arc::new(Mutex::new(Some(e)));
            let stepper = Stepper::start(shared.clone(), od, nt, same_step).unwrap();
            let mut next_ticket = 0;
            for round in 0..20 {
                // Every range twice per round: its second step depends on its first, so a
                // step run out of order changes the bits.
                let submitted: Vec<(u64, Range<usize>, usize)> = (0..2)
                    .flat_map(|k| RANGES.iter().map(move |r| (r.clone(), 2 * round + k)))
                    .map(|(envs, s)| {
                        let ticket = stepper.submit(envs.clone(), &range_actions(&envs, s));
                        assert_eq!(ticket, next_ticket, "tickets count up from 0");
                        next_ticket += 1;
                        (ticket, envs, s)
                    })
                    .collect();
                let mut want = Vec::new();
                for (_, envs, s) in &submitted {
                    let mut out = Outputs::new(envs.len(), od, nt);
                    sync.step_envs(envs.clone(), &range_actions(envs, *s), out.buffers()).unwrap();
                    want.push(out);
                }
                // Collected in another order than submitted (last first), each once.
                for (k, (ticket, envs, s)) in submitted.iter().enumerate().rev() {
                    let got = stepper.collect(*ticket).unwrap();
                    assert_eq!(got.rows(), envs.len());
                    assert_same(&got, &want[k], od, same_step, &format!("{mode:?} range {envs:?} step {s}"));
                    if round % 2 == 0 {
                        stepper.recycle(got);
                    }
                    assert_eq!(stepper.collect(*ticket).unwrap_err(), StepperError::UnknownTicket { ticket: *ticket });
                }
            }
            let err = stepper.collect(1_000_000).unwrap_err();
            assert_eq!(err, StepperError::UnknownTicket { ticket: 1_000_000 });
            assert_eq!(err.to_string(), "no step with ticket 1000000 is in flight or waiting");
            // The engine is the caller's again between steps: its state is the synchronous one's.
            assert_eq!(shared.lock().unwrap().as_ref().unwrap().episode_steps(), sync.episode_steps());
        }
    });
}

#[test]
fn a_refused_or_panicking_step_is_reported_at_its_collect_and_the_thread_serves_on() {
    within_time_limit(|| {
        let t = PanicTask::new(short());
        let spec = t.spec().clone();
        let (od, nt, ad) = (spec.obs_dim(), spec.n_terms(), spec.action_dim());
        let mut cfg = EngineConfig::new(N);
        cfg.num_threads = Some(2);
        cfg.non_finite = Some(NonFiniteAction::Error);
        let mut e = Engine::new(t.clone(), &cfg).unwrap();
        let mut obs = vec![0.0; N * od];
        e.reset(Seeds::Base(1), None, &mut obs).unwrap();
        let shared: SharedEngine<PanicTask> = Arc::new(Mutex::new(Some(e)));
        let stepper = Stepper::start(shared.clone(), od, nt, false).unwrap();
        let good = |envs: &Range<usize>| vec![0.1f32; envs.len() * ad];

        // Refusals the caller did not check first: the engine's error, at collect.
        let mut nan = good(&RANGES[0]);
        nan[3 * ad] = f32::NAN;
        let refused = stepper.submit(RANGES[0].clone(), &nan);
        let misaligned = stepper.submit(4..16, &vec![0.1; 12 * ad]);
        let fine = stepper.submit(RANGES[1].clone(), &good(&RANGES[1]));
        assert!(
            matches!(stepper.collect(refused), Err(StepperError::Batch(BatchError::NonFiniteAction { env: 3, .. }))),
            "a non-finite action is the engine's refusal"
        );
        assert!(matches!(stepper.collect(misaligned), Err(StepperError::Batch(BatchError::EnvRange { .. }))));
        assert_eq!(stepper.collect(fine).unwrap().rows(), RANGES[1].len());

        // A panic inside the engine's parallel work: the engine's Panicked error at this
        // step's collect, Poisoned at the next ones until every env is reset.
        let mut bad = good(&RANGES[2]);
        bad[0] = PANIC_ACTION;
        let panicked = stepper.submit(RANGES[2].clone(), &bad);
        let after = stepper.submit(RANGES[0].clone(), &good(&RANGES[0]));
        match stepper.collect(panicked) {
            Err(StepperError::Batch(BatchError::Panicked { op: "step", message })) => {
                assert!(message.contains("injected panic in step_block"), "{message}");
            }
            other => panic!("expected the engine's Panicked error, got {other:?}"),
        }
        assert!(matches!(stepper.collect(after), Err(StepperError::Batch(BatchError::Poisoned { .. }))));
        {
            let mut guard = shared.lock().unwrap();
            let engine = guard.as_mut().unwrap();
            assert!(engine.is_poisoned());
            engine.reset(Seeds::Base(2), None, &mut obs).unwrap();
        }
        // The thread is alive and steps again.
        for envs in RANGES {
            let ticket = stepper.submit(envs.clone(), &good(&envs));
            assert_eq!(stepper.collect(ticket).unwrap().rows(), envs.len());
        }

        // A panic in reset_lane (the autoreset of an env whose episode ended) is caught the
        // same way.
        t.panic_on_reset.store(true, Ordering::Relaxed);
        let tickets: Vec<u64> =
            (0..2 * short().max_episode_steps as usize).map(|_| stepper.submit(0..N, &good(&(0..N)))).collect();
        let results: Vec<_> = tickets.iter().map(|&k| stepper.collect(k)).collect();
        t.panic_on_reset.store(false, Ordering::Relaxed);
        assert!(
            results.iter().any(|r| matches!(r, Err(StepperError::Batch(BatchError::Panicked { .. })))),
            "no step reset an env"
        );

        // A closed engine: the step is answered, not lost.
        *shared.lock().unwrap() = None;
        let closed = stepper.submit(RANGES[0].clone(), &good(&RANGES[0]));
        let err = stepper.collect(closed).unwrap_err();
        assert_eq!(err, StepperError::Closed);
        assert_eq!(err.to_string(), "the engine was closed with this step in flight");
    });
}

#[test]
fn shutdown_steps_the_queued_jobs_then_refuses_new_ones() {
    within_time_limit(|| {
        let t = task(short());
        let spec = t.spec().clone();
        let (od, nt, ad) = (spec.obs_dim(), spec.n_terms(), spec.action_dim());
        let mut e = engine(&t, N, 2, AutoresetMode::NextStep);
        let mut obs = vec![0.0; N * od];
        e.reset(Seeds::Base(3), None, &mut obs).unwrap();
        let shared: SharedEngine<_> = Arc::new(Mutex::new(Some(e)));
        let stepper = Stepper::start(shared.clone(), od, nt, false).unwrap();
        let mut sync = engine(&t, N, 2, AutoresetMode::NextStep);
        sync.reset(Seeds::Base(3), None, &mut obs).unwrap();
        let mut out = Outputs::new(N, od, nt);
        let queued: Vec<u64> = (0..50)
            .map(|s| {
                sync.step(&range_actions(&(0..N), s), out.buffers()).unwrap();
                stepper.submit(0..N, &range_actions(&(0..N), s))
            })
            .collect();
        stepper.shutdown();
        stepper.shutdown(); // idempotent
        // Every job queued before the shutdown was stepped, in order.
        assert_eq!(shared.lock().unwrap().as_ref().unwrap().episode_steps(), sync.episode_steps());
        for &k in &queued {
            assert_eq!(stepper.collect(k).unwrap().rows(), N);
        }
        let late = stepper.submit(0..N, &vec![0.0; N * ad]);
        let err = stepper.collect(late).unwrap_err();
        assert_eq!(err, StepperError::ShutDown);
        stepper.wait_idle(); // nothing queued: returns at once
        drop(stepper);

        // Dropped with jobs queued and outputs never collected: the drop steps them and
        // returns.
        let stepper = Stepper::start(shared.clone(), od, nt, false).unwrap();
        for s in 0..20 {
            stepper.submit(0..N, &range_actions(&(0..N), s));
            sync.step(&range_actions(&(0..N), s), out.buffers()).unwrap();
        }
        drop(stepper);
        let guard = shared.lock().unwrap();
        let stepped = guard.as_ref().expect("the engine stays its owner's");
        assert_eq!(stepped.episode_steps(), sync.episode_steps(), "the drop stepped every queued job");
    });
}

#[test]
fn wait_idle_waits_for_every_queued_job_and_discard_drops_their_outputs() {
    within_time_limit(|| {
        let t = task(short());
        let spec = t.spec().clone();
        let (od, nt) = (spec.obs_dim(), spec.n_terms());
        let mut e = engine(&t, N, 1, AutoresetMode::SameStep);
        let mut obs = vec![0.0; N * od];
        e.reset(Seeds::Base(4), None, &mut obs).unwrap();
        let shared: SharedEngine<_> = Arc::new(Mutex::new(Some(e)));
        let stepper = Stepper::start(shared.clone(), od, nt, true).unwrap();
        let tickets: Vec<u64> =
            (0..30).map(|s| stepper.submit(RANGES[2].clone(), &range_actions(&RANGES[2], s))).collect();
        stepper.wait_idle();
        // Idle: the engine is free (a step in flight would hold its lock).
        assert!(shared.try_lock().is_ok());
        let kept = stepper.collect(tickets[29]).unwrap();
        assert_eq!(kept.final_obs.as_ref().map(Vec::len), Some(RANGES[2].len() * od));
        stepper.discard_done();
        for &k in &tickets {
            assert_eq!(stepper.collect(k).unwrap_err(), StepperError::UnknownTicket { ticket: k });
        }
        // Nothing queued, running or kept after the discard.
        assert_eq!(format!("{stepper:?}"), "Stepper { queued: 0, running: None, done: 0, .. }");
    });
}
