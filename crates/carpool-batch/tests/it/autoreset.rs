//! The three autoreset modes and the engine's time limit.

use crate::common::{Outputs, engine, task};
use carpool_batch::{AutoresetMode, BatchError, Seeds};
use carpool_env::{BlockTask, TaskConfig};

fn short_episodes() -> TaskConfig {
    let mut cfg = TaskConfig::default();
    cfg.max_episode_steps = 5;
    cfg.road.pool_size = 2;
    cfg
}

#[test]
fn time_limit_truncates_at_max_episode_steps() {
    let t = task(short_episodes());
    let spec = t.spec().clone();
    let n = 16;
    let mut e = engine(&t, n, 1, AutoresetMode::Disabled);
    let mut out = Outputs::new(n, spec.obs_dim(), spec.n_terms());
    e.reset(Seeds::Base(0), None, &mut out.obs).unwrap();
    let a = vec![0.0f32; n];
    for step in 1..=5 {
        e.step(&a, out.buffers()).unwrap();
        let expect = step == 5;
        assert!(out.truncated.iter().all(|t| *t == expect), "step {step}: {:?}", out.truncated);
        assert!(out.terminated.iter().all(|t| !t));
    }
}

#[test]
fn next_step_returns_the_reset_observation_with_zero_reward_and_ignores_the_action() {
    let t = task(short_episodes());
    let spec = t.spec().clone();
    let n = 10;
    let mut e = engine(&t, n, 1, AutoresetMode::NextStep);
    let mut out = Outputs::new(n, spec.obs_dim(), spec.n_terms());
    e.reset(Seeds::Base(4), None, &mut out.obs).unwrap();
    let a = vec![0.0f32; n];
    for _ in 0..5 {
        e.step(&a, out.buffers()).unwrap();
    }
    assert!(out.truncated.iter().all(|t| *t));
    // The step after the done: any action (even hard steering) is ignored.
    let hard = vec![1.0f32; n];
    e.step(&hard, out.buffers()).unwrap();
    assert!(out.reward.iter().all(|r| *r == 0.0), "{:?}", out.reward);
    assert!(out.terminated.iter().chain(&out.truncated).all(|f| !f));
    assert!(out.terms.iter().all(|v| *v == 0.0));
    assert!(e.episode_steps().iter().all(|s| *s == 0));
    // Its observation is a first observation: steering (component 4) is 0.
    let od = spec.obs_dim();
    assert!((0..n).all(|i| out.obs[i * od + 4] == 0.0));
    // And the next step is a normal step 1 of the new episode.
    e.step(&a, out.buffers()).unwrap();
    assert!(out.reward.iter().all(|r| *r != 0.0));
    assert!(e.episode_steps().iter().all(|s| *s == 1));
}

#[test]
fn same_step_keeps_the_final_observation_and_returns_the_reset_one() {
    let t = task(short_episodes());
    let spec = t.spec().clone();
    let (n, od) = (10, spec.obs_dim());
    let mut same = engine(&t, n, 1, AutoresetMode::SameStep);
    let mut disabled = engine(&t, n, 1, AutoresetMode::Disabled);
    let mut o1 = Outputs::new(n, od, spec.n_terms());
    let mut o2 = Outputs::new(n, od, spec.n_terms());
    same.reset(Seeds::Base(9), None, &mut o1.obs).unwrap();
    disabled.reset(Seeds::Base(9), None, &mut o2.obs).unwrap();
    let a = vec![0.02f32; n];
    for _ in 0..5 {
        same.step(&a, o1.buffers()).unwrap();
        disabled.step(&a, o2.buffers()).unwrap();
    }
    // The done step: same reward and flags as without autoreset, final obs = the
    // observation the disabled engine returned, obs = a fresh first observation.
    assert_eq!(o1.reward, o2.reward);
    assert_eq!(o1.truncated, o2.truncated);
    assert_eq!(o1.final_obs, o2.obs);
    assert_ne!(o1.obs, o2.obs);
    assert!((0..n).all(|i| o1.obs[i * od + 4] == 0.0));
    assert!(same.episode_steps().iter().all(|s| *s == 0));
}

#[test]
fn same_step_requires_a_final_obs_buffer() {
    let t = task(short_episodes());
    let spec = t.spec().clone();
    let mut e = engine(&t, 4, 1, AutoresetMode::SameStep);
    let mut out = Outputs::new(4, spec.obs_dim(), spec.n_terms());
    e.reset(Seeds::Base(0), None, &mut out.obs).unwrap();
    let mut b = out.buffers();
    b.final_obs = None;
    assert_eq!(e.step(&[0.0; 4], b).unwrap_err(), BatchError::MissingBuffer { name: "final_obs", mode: "same_step" });
}

#[test]
fn masked_reset_touches_only_the_masked_envs() {
    let t = task(short_episodes());
    let spec = t.spec().clone();
    let (n, od) = (6, spec.obs_dim());
    let mut e = engine(&t, n, 1, AutoresetMode::Disabled);
    let mut out = Outputs::new(n, od, spec.n_terms());
    e.reset(Seeds::Base(1), None, &mut out.obs).unwrap();
    e.step(&[0.1; 6], out.buffers()).unwrap();
    let before = out.obs.clone();
    let mask = [true, false, false, true, false, false];
    let mut obs = out.obs.clone();
    e.reset(Seeds::Continue, Some(&mask), &mut obs).unwrap();
    for i in 0..n {
        let (a, b) = (&obs[i * od..(i + 1) * od], &before[i * od..(i + 1) * od]);
        assert_eq!(a == b, !mask[i], "env {i}");
    }
    assert_eq!(e.episode_steps(), &[0, 1, 1, 0, 1, 1]);
    let err = e.reset(Seeds::Continue, Some(&mask[..3]), &mut obs).unwrap_err();
    assert_eq!(err, BatchError::PerEnvLength { name: "reset_mask", expected: 6, got: 3 });
}

#[test]
fn per_env_seeds_select_per_env_streams() {
    let t = task(TaskConfig::default());
    let spec = t.spec().clone();
    let od = spec.obs_dim();
    let mut e = engine(&t, 3, 1, AutoresetMode::NextStep);
    let mut obs = vec![0.0; 3 * od];
    e.reset(Seeds::PerEnv(&[5, 6, 5]), None, &mut obs).unwrap();
    assert_eq!(obs[..od], obs[2 * od..], "equal seeds, equal starts");
    assert_ne!(obs[..od], obs[od..2 * od]);
}
