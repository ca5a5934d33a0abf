//! The lane-keeping task through the engine: exactness, randomization, parameters.

use crate::common::{Outputs, engine, task};
use carpool_batch::{AutoresetMode, Seeds};
use carpool_dynamics::preset;
use carpool_env::randomization::RandomizationConfig;
use carpool_env::road::{RoadSpec, Segment};
use carpool_env::{BlockTask, TaskConfig};

fn straight_road() -> RoadSpec {
    RoadSpec::Segments {
        segments: vec![Segment::Straight { length_m: 3000.0 }],
        closed: false,
        start: None,
        lane_width_m: 3.5,
        ds_m: 0.5,
    }
}

#[test]
fn zero_steer_on_a_straight_road_stays_exactly_on_the_centreline() {
    let mut cfg = TaskConfig::default();
    cfg.road.spec = straight_road();
    cfg.init.lateral_offset_m = 0.0;
    cfg.init.heading_offset_rad = 0.0;
    let t = task(cfg);
    let spec = t.spec().clone();
    let (n, od) = (9, spec.obs_dim());
    let mut e = engine(&t, n, 1, AutoresetMode::NextStep);
    let mut out = Outputs::new(n, od, spec.n_terms());
    e.reset(Seeds::Base(0), None, &mut out.obs).unwrap();
    for _ in 0..200 {
        e.step(&vec![0.0; n], out.buffers()).unwrap();
        for i in 0..n {
            let row = &out.obs[i * od..(i + 1) * od];
            assert_eq!(&row[..5], &[0.0; 5], "e_y, e_psi, vy, r, steer");
            // progress ≈ 1 per step at the nominal speed; no other term.
            let terms = &out.terms[i * 5..(i + 1) * 5];
            assert!((terms[3] - 1.0).abs() < 1e-6 && terms[..3] == [0.0; 3], "{terms:?}");
        }
    }
}

#[test]
fn randomization_off_gives_exactly_the_preset() {
    let mut cfg = TaskConfig::default();
    cfg.vehicle = "suv".into();
    cfg.randomization.enabled = false;
    let t = task(cfg);
    let mut e = engine(&t, 5, 1, AutoresetMode::NextStep);
    let mut obs = vec![0.0; 5 * t.spec().obs_dim()];
    e.reset(Seeds::Base(1), None, &mut obs).unwrap();
    let np = t.param_names().len();
    let mut p = vec![0.0; 5 * np];
    e.params(&mut p).unwrap();
    let suv = preset::load("suv").unwrap();
    for row in p.chunks(np) {
        for (k, (name, value)) in suv.fields().iter().enumerate() {
            assert_eq!(row[k], *value, "{name}");
        }
    }
}

#[test]
fn randomized_parameters_stay_in_bounds_vary_and_repeat() {
    let mut cfg = TaskConfig::default();
    cfg.randomization = RandomizationConfig::default();
    let t = task(cfg);
    let n = 400;
    let np = t.param_names().len();
    let draw = |seed| {
        let mut e = engine(&t, n, 2, AutoresetMode::NextStep);
        let mut obs = vec![0.0; n * t.spec().obs_dim()];
        e.reset(Seeds::Base(seed), None, &mut obs).unwrap();
        let mut p = vec![0.0; n * np];
        e.params(&mut p).unwrap();
        p
    };
    let (a, b, c) = (draw(1), draw(1), draw(2));
    assert_eq!(a, b);
    assert_ne!(a, c);
    let sedan = preset::load("sedan").unwrap();
    let column = |k: usize| a.chunks(np).map(move |r| r[k]);
    let cf: Vec<f64> = column(4).map(|v| v / sedan.c_alpha_front_n_per_rad).collect();
    assert!(cf.iter().all(|f| (0.7..=1.3).contains(f)), "front stiffness factor out of [0.7, 1.3]");
    assert!(cf.iter().cloned().fold(f64::INFINITY, f64::min) < 0.75 && cf.iter().cloned().fold(0.0, f64::max) > 1.25);
    let m: Vec<f64> = column(0).map(|v| v / sedan.mass_kg).collect();
    assert!(m.iter().all(|f| (0.8..=1.25).contains(f)));
    // Yaw inertia follows mass, times a factor in [0.9, 1.1].
    for (row, mf) in a.chunks(np).zip(&m) {
        let f = row[1] / (sedan.yaw_inertia_kgm2 * mf);
        assert!((0.9 - 1e-12..=1.1 + 1e-12).contains(&f), "{f}");
    }
}

#[test]
fn weighted_presets_are_drawn_by_weight() {
    let cfg = TaskConfig::from_toml_str(
        "t.toml",
        "[randomization]\npresets = [{ name = \"compact\", weight = 3.0 }, { name = \"light_truck\", weight = 1.0 }]",
    )
    .unwrap();
    let t = task(cfg);
    let n = 2000;
    let np = t.param_names().len();
    let mut e = engine(&t, n, 2, AutoresetMode::NextStep);
    let mut obs = vec![0.0; n * t.spec().obs_dim()];
    e.reset(Seeds::Base(8), None, &mut obs).unwrap();
    let mut p = vec![0.0; n * np];
    e.params(&mut p).unwrap();
    let idx = t.param_names().iter().position(|s| *s == "preset_index").unwrap();
    let compact = p.chunks(np).filter(|r| r[idx] == 0.0).count() as f64 / n as f64;
    assert!((compact - 0.75).abs() < 0.04, "compact fraction {compact}");
}

#[test]
fn optional_randomization_draws_speed_cg_friction_noise_and_lag() {
    let cfg = TaskConfig::from_toml_str(
        "t.toml",
        r#"
[randomization]
speed = { dist = "uniform", low = 0.5, high = 1.0 }
cg_position = { dist = "normal", low = 0.9, high = 1.1, std = 0.05 }
friction = { dist = "log_uniform", low = 0.5, high = 1.0 }
obs_noise = { dist = "uniform", low = 0.01, high = 0.02, relative = false }
actuator_lag_s = { dist = "uniform", low = 0.05, high = 0.2, relative = false }
"#,
    )
    .unwrap();
    let t = task(cfg);
    let names = t.param_names().to_vec();
    let col = |p: &[f64], name: &str| -> Vec<f64> {
        let k = names.iter().position(|n| *n == name).unwrap();
        p.chunks(names.len()).map(|r| r[k]).collect()
    };
    let n = 300;
    let mut e = engine(&t, n, 1, AutoresetMode::NextStep);
    let mut obs = vec![0.0; n * t.spec().obs_dim()];
    e.reset(Seeds::Base(2), None, &mut obs).unwrap();
    let mut p = vec![0.0; n * names.len()];
    e.params(&mut p).unwrap();
    let sedan = preset::load("sedan").unwrap();
    assert!(col(&p, "speed_mps").iter().all(|v| (10.0..=20.0).contains(v)));
    let (lf, lr) = (col(&p, "lf_m"), col(&p, "lr_m"));
    for (a, b) in lf.iter().zip(&lr) {
        assert!((a + b - sedan.wheelbase_m()).abs() < 1e-12, "wheelbase kept");
        assert!((0.9 * sedan.lf_m - 1e-12..=1.1 * sedan.lf_m + 1e-12).contains(a));
    }
    let fr = col(&p, "friction");
    assert!(fr.iter().all(|v| (0.5..=1.0).contains(v)));
    assert!(col(&p, "obs_noise").iter().all(|v| (0.01..=0.02).contains(v)));
    assert!(col(&p, "actuator_lag_s").iter().all(|v| (0.05..=0.2).contains(v)));
    // The observed speed of a noisy env is the true speed plus noise: not exactly it.
    let od = t.spec().obs_dim();
    let speeds = col(&p, "speed_mps");
    let noisy = (0..n).filter(|i| f64::from(obs[i * od + 5]) != speeds[*i] as f32 as f64).count();
    assert!(noisy > n * 9 / 10, "{noisy} of {n} observations carry noise");
}

#[test]
fn next_inputs_give_the_steer_the_step_then_holds_bit_for_bit() {
    // The hard task: rate limit and actuator lag on; large commands clip.
    let cfg = carpool_env::tasks::builtin("carpool/LaneKeepingHard-v0").unwrap().config().unwrap();
    let t = task(cfg);
    let spec = t.spec().clone();
    let n = 21;
    let names = t.next_input_names().to_vec();
    assert_eq!(names, ["vx_mps", "steer_rad", "dsteer_daction"]);
    let states = t.model_state_names().to_vec();
    let steer_col = states.iter().position(|s| *s == "steer_rad").unwrap();
    let mut e = engine(&t, n, 2, AutoresetMode::NextStep);
    let mut out = Outputs::new(n, spec.obs_dim(), spec.n_terms());
    e.reset(Seeds::Base(3), None, &mut out.obs).unwrap();
    let (mut next, mut after) = (vec![0.0; n * 3], vec![0.0; n * states.len()]);
    let mut clipped = 0;
    // NEXT_STEP autoreset: an env that ended last step is reset by this one instead.
    let mut ended = vec![false; n];
    for step in 0..40 {
        let a: Vec<f32> =
            (0..n).map(|i| 1.5 * crate::common::action(i, step) * if i % 3 == 0 { 4.0 } else { 1.0 }).collect();
        e.next_inputs(&a, &mut next).unwrap();
        e.step(&a, out.buffers()).unwrap();
        e.model_states(&mut after).unwrap();
        for i in 0..n {
            let was_reset = std::mem::replace(&mut ended[i], out.terminated[i] || out.truncated[i]);
            if was_reset {
                continue;
            }
            assert_eq!(next[i * 3 + 1].to_bits(), after[i * states.len() + steer_col].to_bits(), "env {i} step {step}");
            clipped += usize::from(next[i * 3 + 2] == 0.0);
        }
    }
    assert!(clipped > 0, "some commands clip (derivative 0)");
    let bad = vec![f32::NAN; n];
    assert!(e.next_inputs(&bad, &mut next).is_err());
    assert!(e.next_inputs(&bad[..3], &mut next).is_err());
}
