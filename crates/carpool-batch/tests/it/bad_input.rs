//! Rejected calls name the problem and change nothing; failed vehicles are contained.

use crate::common::{Outputs, actions, engine, task};
use carpool_batch::{AutoresetMode, BatchError, Engine, EngineConfig, Seeds};
use carpool_env::config::NonFiniteAction;
use carpool_env::lane_keeping::observation::STATUS_NUMERICAL_FAILURE;
use carpool_env::randomization::{DistKind, ParamDist};
use carpool_env::{BlockTask, TaskConfig};

#[test]
fn non_finite_action_is_rejected_with_env_and_value_and_state_is_untouched() {
    let t = task(TaskConfig::default());
    let spec = t.spec().clone();
    let n = 20;
    let mut a = engine(&t, n, 2, AutoresetMode::NextStep);
    let mut b = engine(&t, n, 2, AutoresetMode::NextStep);
    let mut oa = Outputs::new(n, spec.obs_dim(), spec.n_terms());
    let mut ob = Outputs::new(n, spec.obs_dim(), spec.n_terms());
    a.reset(Seeds::Base(2), None, &mut oa.obs).unwrap();
    b.reset(Seeds::Base(2), None, &mut ob.obs).unwrap();
    let mut bad = actions(n, 1, 0);
    bad[13] = f32::NAN;
    match a.step(&bad, oa.buffers()).unwrap_err() {
        BatchError::NonFiniteAction { env: 13, component: 0, value } if value.is_nan() => {}
        other => panic!("unexpected error {other:?}"),
    }
    let msg = a.step(&bad, oa.buffers()).unwrap_err().to_string();
    assert!(msg.contains("env 13") && msg.contains("NaN"), "{msg}");
    bad[13] = f32::INFINITY;
    assert!(a.step(&bad, oa.buffers()).unwrap_err().to_string().contains("inf"));
    // After the rejected calls both engines step identically.
    for s in 0..30 {
        let act = actions(n, 1, s);
        a.step(&act, oa.buffers()).unwrap();
        b.step(&act, ob.buffers()).unwrap();
        assert_eq!(oa.bits(), ob.bits(), "step {s}");
    }
}

#[test]
fn zero_policy_replaces_non_finite_components() {
    let t = task(TaskConfig::default());
    let spec = t.spec().clone();
    let n = 8;
    let mut cfg = EngineConfig::new(n);
    cfg.non_finite = Some(NonFiniteAction::Zero);
    let mut a = Engine::new(t.clone(), &cfg).unwrap();
    let mut b = engine(&t, n, 1, AutoresetMode::NextStep);
    let mut oa = Outputs::new(n, spec.obs_dim(), spec.n_terms());
    let mut ob = Outputs::new(n, spec.obs_dim(), spec.n_terms());
    a.reset(Seeds::Base(3), None, &mut oa.obs).unwrap();
    b.reset(Seeds::Base(3), None, &mut ob.obs).unwrap();
    let mut bad = vec![0.3f32; n];
    bad[2] = f32::NAN;
    let mut zeroed = bad.clone();
    zeroed[2] = 0.0;
    a.step(&bad, oa.buffers()).unwrap();
    b.step(&zeroed, ob.buffers()).unwrap();
    assert_eq!(oa.bits(), ob.bits());
}

#[test]
fn wrong_shapes_are_rejected_naming_expected_and_actual() {
    let t = task(TaskConfig::default());
    let spec = t.spec().clone();
    let n = 4;
    let mut e = engine(&t, n, 1, AutoresetMode::NextStep);
    let mut out = Outputs::new(n, spec.obs_dim(), spec.n_terms());
    e.reset(Seeds::Base(0), None, &mut out.obs).unwrap();
    let err = e.step(&[0.0; 3], out.buffers()).unwrap_err();
    assert_eq!(err.to_string(), "actions must have shape (4, 1) = 4 values, got 3");
    let mut short = vec![0.0f32; 3];
    let mut b = out.buffers();
    b.reward = &mut short;
    assert_eq!(e.step(&[0.0; 4], b).unwrap_err(), BatchError::BufferShape { name: "reward", expected: 4, got: 3 });
    let err = Engine::new(t.clone(), &EngineConfig::new(0)).unwrap_err();
    assert!(err.to_string().contains("num_envs"));
}

#[test]
fn numerically_failed_vehicles_are_terminated_flagged_and_reset_alone() {
    // Yaw inertias down to 1e-4 of nominal make some vehicles far too stiff for the
    // integrator: they blow up; the others must not notice.
    let mut cfg = TaskConfig::default();
    cfg.randomization.yaw_inertia = Some(ParamDist {
        dist: DistKind::LogUniform,
        low: 1e-4,
        high: 1.0,
        mean: None,
        std: None,
        relative: true,
        exclude: None,
    });
    let t = task(cfg);
    let spec = t.spec().clone();
    let n = 64;
    let mut e = engine(&t, n, 2, AutoresetMode::NextStep);
    let mut out = Outputs::new(n, spec.obs_dim(), spec.n_terms());
    e.reset(Seeds::Base(5), None, &mut out.obs).unwrap();
    let mut failures = 0;
    for s in 0..100 {
        e.step(&actions(n, 1, s), out.buffers()).unwrap();
        assert!(out.obs.iter().all(|v| v.is_finite()), "non-finite observation at step {s}");
        assert!(out.reward.iter().all(|v| v.is_finite()));
        for i in 0..n {
            if out.status[i] & STATUS_NUMERICAL_FAILURE != 0 {
                failures += 1;
                assert!(out.terminated[i] && !out.truncated[i]);
            }
        }
    }
    assert!(failures > 0, "the test vehicles did not fail");
    // Healthy vehicles kept running: most steps were not failures.
    assert!(failures < n * 100 / 4, "{failures} failures");
}

#[test]
fn invalid_configs_name_key_and_value() {
    let err = TaskConfig::from_toml_str("t.toml", "dt_s = -0.1").unwrap_err().to_string();
    assert!(err.contains("t.toml") && err.contains("dt_s") && err.contains("-0.1"), "{err}");
    let err = TaskConfig::from_toml_str("t.toml", "sped_mps = 3.0").unwrap_err().to_string();
    assert!(err.contains("t.toml") && err.contains("sped_mps"), "{err}");
    let err = TaskConfig::from_toml_str("t.toml", "[randomization.mass]\ndist = \"uniform\"\nlow = 2.0\nhigh = 1.0")
        .unwrap_err()
        .to_string();
    assert!(err.contains("randomization.mass") && err.contains("[2, 1]"), "{err}");
    let err = TaskConfig::from_toml_str("t.toml", "vehicle = \"hovercraft\"").map(carpool_env::LaneKeeping::new);
    let msg = match err {
        Ok(Err(e)) => e.to_string(),
        other => panic!("expected a task error, got {other:?}"),
    };
    assert!(msg.contains("hovercraft"), "{msg}");
}

#[test]
fn the_task_config_chooses_the_non_finite_policy() {
    let cfg = TaskConfig::from_toml_str("t.toml", "[action]\nnon_finite = \"zero\"").unwrap();
    let t = task(cfg);
    let spec = t.spec().clone();
    let mut e = engine(&t, 2, 1, AutoresetMode::NextStep);
    let mut out = Outputs::new(2, spec.obs_dim(), spec.n_terms());
    e.reset(Seeds::Base(0), None, &mut out.obs).unwrap();
    e.step(&[f32::NAN, 0.1], out.buffers()).expect("the task's policy zeroes NaN actions");
}
