//! The task suite: built-in tasks, evaluation splits, draws outside a range, and roads
//! matched to speed and grip.

use carpool_dynamics::TireModel;
use carpool_env::block_task::BlockTask;
use carpool_env::randomization::{DistKind, ParamDist};
use carpool_env::rng::env_stream;
use carpool_env::splits::{REQUIRED_SPLITS, VALIDATION_SPLIT, default_splits, merge_overrides, merge_table};
use carpool_env::tasks::{BUILTIN_TASKS, builtin};
use carpool_env::{LaneKeeping, TaskConfig};

fn hard() -> TaskConfig {
    builtin("carpool/LaneKeepingHard-v0").unwrap().config().unwrap()
}

#[test]
fn every_builtin_task_parses_builds_and_has_the_required_splits() {
    for task in BUILTIN_TASKS {
        let cfg = task.config().unwrap_or_else(|e| panic!("{}: {e}", task.id));
        assert_eq!(cfg.id, task.id, "{} declares another id", task.file);
        for split in REQUIRED_SPLITS {
            let resolved = cfg.with_split(task.file, split).unwrap_or_else(|e| panic!("{} {split}: {e}", task.id));
            assert!(resolved.splits.is_empty(), "a resolved split keeps no splits");
            LaneKeeping::new(resolved).unwrap_or_else(|e| panic!("{} {split}: {e}", task.id));
        }
    }
}

#[test]
fn the_train_split_is_the_task_as_written() {
    let cfg = hard();
    let mut train = cfg.with_split("hard", "train").unwrap();
    train.splits = cfg.splits.clone();
    assert_eq!(train, cfg);
}

#[test]
fn the_nominal_split_turns_randomization_off_and_extreme_moves_every_range() {
    let cfg = hard();
    let nominal = cfg.with_split("hard", "nominal").unwrap();
    assert!(!nominal.randomization.enabled);
    assert_eq!(nominal.tire, TireModel::Fiala);
    let extreme = cfg.with_split("hard", "extreme").unwrap();
    assert!(extreme.randomization.enabled);
    let train_mu = cfg.randomization.friction.as_ref().unwrap();
    let extreme_mu = extreme.randomization.friction.as_ref().unwrap();
    assert!(extreme_mu.high < train_mu.low, "extreme μ must lie below the train range");
    let train_presets: Vec<_> = cfg.randomization.presets.iter().map(|p| p.name.clone()).collect();
    for p in &extreme.randomization.presets {
        assert!(!train_presets.contains(&p.name), "extreme preset {} is trained on", p.name);
    }
    // Factor ranges: the extreme draw's gap covers the train range exactly.
    for (train, ext) in [
        (&cfg.randomization.c_alpha_front, &extreme.randomization.c_alpha_front),
        (&cfg.randomization.c_alpha_rear, &extreme.randomization.c_alpha_rear),
        (&cfg.randomization.mass, &extreme.randomization.mass),
        (&cfg.randomization.yaw_inertia, &extreme.randomization.yaw_inertia),
    ] {
        let (t, e) = (train.as_ref().unwrap(), ext.as_ref().unwrap());
        assert_eq!(e.exclude, Some([t.low, t.high]));
    }
}

/// A randomized quantity's range in a config: its distribution's bounds (absolute), or
/// the fixed value.
fn range(d: &Option<ParamDist>, fixed: f64, enabled: bool) -> (f64, f64) {
    match d {
        Some(d) if enabled => {
            if d.relative {
                (d.low * fixed, d.high * fixed)
            } else {
                (d.low, d.high)
            }
        }
        _ => (fixed, fixed),
    }
}

/// Whether [a, b] and [c, d] overlap in more than an end point.
fn overlap((a, b): (f64, f64), (c, d): (f64, f64)) -> bool {
    a.max(c) < b.min(d) || (a == b && c < a && a < d) || (c == d && a < c && c < b) || (a == b && a == c && c == d)
}

/// The base vehicles a config draws from.
fn vehicles(cfg: &TaskConfig) -> Vec<String> {
    if cfg.randomization.enabled && !cfg.randomization.presets.is_empty() {
        cfg.randomization.presets.iter().map(|p| p.name.clone()).collect()
    } else {
        vec![cfg.vehicle.clone()]
    }
}

#[test]
fn every_builtin_task_has_a_validation_split_outside_train_and_disjoint_from_extreme() {
    for task in BUILTIN_TASKS {
        let cfg = task.config().unwrap();
        let split = |name| cfg.with_split(task.file, name).unwrap_or_else(|e| panic!("{} {name}: {e}", task.id));
        let (train, validation, extreme) = (split("train"), split(VALIDATION_SPLIT), split("extreme"));
        LaneKeeping::new(validation.clone()).unwrap();
        let seeds: Vec<u64> = cfg.splits.values().map(|s| s.eval_seed).collect();
        assert_eq!(seeds.iter().filter(|s| **s == cfg.splits[VALIDATION_SPLIT].eval_seed).count(), 1, "{}", task.id);
        // Held-out roads: neither train's nor extreme's pool.
        assert_ne!(validation.road.seed, train.road.seed, "{}", task.id);
        assert_eq!(extreme.road.seed, train.road.seed, "{}", task.id);
        // Its vehicles are not extreme's.
        let held_out = vehicles(&extreme);
        assert!(vehicles(&validation).iter().all(|v| !held_out.contains(v)), "{}: extreme's vehicle", task.id);
        // Speed and friction: outside train's range and not inside extreme's, where set.
        let r = |c: &TaskConfig| {
            let on = c.randomization.enabled;
            [range(&c.randomization.speed, c.speed_mps, on), range(&c.randomization.friction, c.friction, on)]
        };
        let (t, v, e) = (r(&train), r(&validation), r(&extreme));
        let mut moved = 0;
        for k in 0..2 {
            if v[k] != t[k] {
                assert!(!overlap(v[k], t[k]), "{} quantity {k}: {:?} overlaps train's {:?}", task.id, v[k], t[k]);
                assert!(!overlap(v[k], e[k]), "{} quantity {k}: {:?} overlaps extreme's {:?}", task.id, v[k], e[k]);
                moved += 1;
            }
        }
        assert!(moved >= 1, "{}: validation moves neither speed nor friction", task.id);
    }
}

#[test]
fn a_validation_split_must_set_something_and_have_its_own_seed() {
    let base = "[splits.train]\neval_seed = 1\n[splits.nominal]\neval_seed = 2\n[splits.extreme]\neval_seed = 3\n";
    // Optional: a task may leave it out.
    let cfg = TaskConfig::from_toml_str("t.toml", base).unwrap();
    assert!(!cfg.splits.contains_key(VALIDATION_SPLIT));
    let empty = format!("{base}[splits.validation]\neval_seed = 4\n");
    let e = TaskConfig::from_toml_str("t.toml", &empty).unwrap_err().to_string();
    assert!(e.contains("t.toml") && e.contains("splits.validation.set"), "{e}");
    let shared = format!("{base}[splits.validation]\neval_seed = 3\n[splits.validation.set]\nspeed_mps = 21.0\n");
    let e = TaskConfig::from_toml_str("t.toml", &shared).unwrap_err().to_string();
    assert!(e.contains("`splits.validation.eval_seed` = 3") && e.contains("extreme"), "{e}");
    let good = format!("{base}[splits.validation]\neval_seed = 4\n[splits.validation.set]\nspeed_mps = 21.0\n");
    let cfg = TaskConfig::from_toml_str("t.toml", &good).unwrap();
    assert_eq!(cfg.with_split("t.toml", VALIDATION_SPLIT).unwrap().speed_mps, 21.0);
}

#[test]
fn an_unknown_split_names_the_known_ones() {
    let e = hard().with_split("configs/tasks/lane_keeping_hard.toml", "holdout").unwrap_err().to_string();
    assert!(e.contains("holdout") && e.contains("extreme") && e.contains("lane_keeping_hard.toml"), "{e}");
}

#[test]
fn a_task_without_splits_gets_the_default_ones() {
    let cfg = TaskConfig::from_toml_str("inline", "speed_mps = 15.0").unwrap();
    assert_eq!(cfg.splits, default_splits());
    let bad = TaskConfig::from_toml_str("inline", "[splits.train]\neval_seed = 1\n").unwrap_err().to_string();
    assert!(bad.contains("splits.nominal") && bad.contains("inline"), "{bad}");
    let bad = TaskConfig::from_toml_str(
        "inline",
        "[splits.train]\neval_seed = 1\n[splits.nominal]\neval_seed = 2\n[splits.extreme]\neval_seed = 3\n[splits.extreme.set]\nspeed_mps = -4.0\n",
    )
    .unwrap_err()
    .to_string();
    assert!(bad.contains("split extreme") && bad.contains("speed_mps"), "{bad}");
}

#[test]
fn an_error_in_a_value_a_split_sets_names_the_split_key() {
    let mut text = builtin("carpool/LaneKeepingHard-v0").unwrap().toml.to_owned();
    // The extreme split's speed range, past the speed limit (a fuzzed case).
    text.push_str("speed = { dist = \"uniform\", low = 24.0, high = 300.0, relative = false }\n");
    let e = TaskConfig::from_toml_str("hard.toml", &text).unwrap_err().to_string();
    assert!(e.contains("split extreme") && e.contains("`splits.extreme.set.randomization.speed`"), "{e}");
    // A task key the split leaves alone keeps its own name: the task's own check names it
    // first; through a split (on top of a valid task) the name is the task's too.
    let cfg = hard();
    let e = cfg.with_split("hard.toml", "nominal");
    assert!(e.is_ok(), "{e:?}");
    let mut bad = cfg.clone();
    bad.speed_mps = -1.0;
    let e = bad.with_split("hard.toml", "nominal").unwrap_err().to_string();
    assert!(e.contains("`speed_mps`") && !e.contains("splits.nominal.set.speed_mps"), "{e}");
}

#[test]
fn split_tables_merge_key_by_key_but_distributions_replace() {
    let mut base: toml::Table = toml::from_str(
        "[randomization]\nenabled = false\nmass = { dist = \"normal\", low = 0.5, high = 1.5, std = 0.1 }\n",
    )
    .unwrap();
    let over: toml::Table =
        toml::from_str("[randomization]\nmass = { dist = \"uniform\", low = 0.6, high = 1.4 }\n").unwrap();
    merge_table(&mut base, &over);
    let r = base["randomization"].as_table().unwrap();
    assert_eq!(r["enabled"].as_bool(), Some(false), "untouched keys stay");
    assert!(r["mass"].as_table().unwrap().get("std").is_none(), "a distribution is replaced whole");
}

#[test]
fn a_gap_in_a_uniform_draw_is_never_drawn_and_both_sides_are() {
    let d = ParamDist {
        dist: DistKind::Uniform,
        low: 0.6,
        high: 1.5,
        mean: None,
        std: None,
        relative: true,
        exclude: Some([0.8, 1.25]),
    };
    d.validate("t", "mass").unwrap();
    let mut rng = env_stream(1, 2);
    let draws: Vec<f64> = (0..20_000).map(|_| d.sample(&mut rng, 1.0)).collect();
    assert!(draws.iter().all(|&x| (0.6..=1.5).contains(&x) && !(x > 0.8 && x < 1.25)));
    let below = draws.iter().filter(|&&x| x <= 0.8).count() as f64 / draws.len() as f64;
    // Uniform over the kept length: 0.2 of 0.45 below the gap.
    assert!((below - 0.2 / 0.45).abs() < 0.02, "{below}");
    for bad in [[0.5, 1.0], [1.0, 0.9], [0.6, 1.5]] {
        let e = ParamDist { exclude: Some(bad), ..d.clone() }.validate("file.toml", "randomization.mass").unwrap_err();
        assert!(e.to_string().contains("randomization.mass.exclude"), "{e}");
    }
}

#[test]
fn the_pool_spreads_from_gentle_to_tight_roads() {
    let task = LaneKeeping::new(hard()).unwrap();
    let peaks: Vec<f64> =
        task.roads().iter().map(|r| r.table().iter().map(|p| p.curvature_1pm.abs()).fold(0.0, f64::max)).collect();
    let (gentlest, tightest) = (peaks[0], peaks.iter().copied().fold(0.0, f64::max));
    assert!(gentlest <= 0.001 + 1e-12, "gentlest road's peak curvature {gentlest}");
    assert!(tightest > 0.03 && tightest <= 0.04 + 1e-12, "tightest road's peak curvature {tightest}");
}

/// With speed matching on, the road an episode gets has its sharpest curve within
/// `max_lateral_accel_fraction` × μg at the episode's speed (or is the gentlest road).
#[test]
fn roads_are_matched_to_speed_and_grip() {
    for split in ["train", "extreme"] {
        let cfg = hard().with_split("hard", split).unwrap();
        let fraction = cfg.road.max_lateral_accel_fraction;
        let task = LaneKeeping::new(cfg).unwrap();
        let peak = |k: usize| task.roads()[k].table().iter().map(|p| p.curvature_1pm.abs()).fold(0.0, f64::max);
        let gentlest = (0..task.roads().len()).map(peak).fold(f64::INFINITY, f64::min);
        let names = task.param_names().to_vec();
        let col = |name: &str| names.iter().position(|n| *n == name).unwrap();
        let mut block = task.new_block();
        let mut lane = task.new_lane();
        let mut obs = vec![0.0f32; task.spec().obs_dim()];
        let mut params = vec![0.0; names.len()];
        let mut tight = 0;
        for i in 0..2000u64 {
            let mut rng = env_stream(7, i);
            task.reset_lane(&mut block, 0, &mut lane, &mut rng, &mut obs);
            task.write_params(&block, 0, &lane, &mut params);
            let (v, mu, road) = (params[col("speed_mps")], params[col("friction")], params[col("road_index")] as usize);
            let demand = v * v * peak(road);
            assert!(
                demand <= fraction * mu * 9.81 * (1.0 + 1e-12) || peak(road) == gentlest,
                "{split}: V = {v}, μ = {mu}, road {road}: V²κ = {demand} above {fraction}·μg"
            );
            tight += usize::from(peak(road) > 0.02);
        }
        if split == "train" {
            assert!(tight > 20, "tight roads are almost never drawn ({tight} of 2000)");
        }
    }
}

#[test]
fn a_task_tunes_its_controllers_and_gains_given_when_made_win() {
    use carpool_env::controllers::{Controller, ControllerKind, TaskInfo};
    let task = LaneKeeping::new(hard()).unwrap();
    let info = TaskInfo::from_task(&task).unwrap();
    let gain = |c: &Controller, name: &str| c.gains().into_iter().find(|(n, _)| *n == name).unwrap().1;
    let tuned = Controller::new(ControllerKind::Lqr, &info, &[]).unwrap();
    assert_eq!(gain(&tuned, "r_steer"), 1000.0, "the hard task's [controllers.lqr]");
    let given = Controller::new(ControllerKind::Lqr, &info, &[("r_steer", 20.0)]).unwrap();
    assert_eq!(gain(&given, "r_steer"), 20.0);
    // Untuned controllers and tasks keep the defaults.
    let plain = TaskInfo::from_task(&LaneKeeping::new(TaskConfig::default()).unwrap()).unwrap();
    assert_eq!(gain(&Controller::new(ControllerKind::Lqr, &plain, &[]).unwrap(), "r_steer"), 50.0);
}

#[test]
fn bad_controller_tables_name_the_key_and_value() {
    for (toml, key, value) in [
        ("[controllers.lqr]\nr_steer = -1.0\n", "controllers.lqr.r_steer", "-1"),
        ("[controllers.lqr]\nr_stear = 1.0\n", "controllers.lqr.r_stear", "1"),
        ("[controllers.pid]\nk = 1.0\n", "controllers.pid", "pid"),
        ("[controllers.pp]\nlookahead_s = 1.0\n", "controllers.pp", "pp"),
    ] {
        let err = TaskConfig::from_toml_str("t.toml", toml).unwrap_err().to_string();
        assert!(err.contains("t.toml") && err.contains(key) && err.contains(value), "{toml:?}: {err}");
    }
}

#[test]
fn overriding_a_split_of_a_task_without_splits_changes_the_default_split() {
    // Found by the config fuzz test: `splits.nominal.eval_seed = 0` on a task that writes
    // no splits left it with the nominal split alone ("splits.train missing").
    let mut task: toml::Table = toml::from_str("speed_mps = 15.0").unwrap();
    let over: toml::Table = toml::from_str("[splits.nominal]\neval_seed = 0").unwrap();
    merge_overrides(&mut task, &over);
    let cfg = TaskConfig::from_table("inline", task).unwrap();
    let mut want = default_splits();
    want.get_mut("nominal").unwrap().eval_seed = 0;
    assert_eq!(cfg.splits, want);
    // A task that writes its splits keeps them as written, the override on top.
    let mut hard = hard().to_table();
    merge_overrides(&mut hard, &over);
    let cfg = TaskConfig::from_table("hard", hard).unwrap();
    assert_eq!(cfg.splits["nominal"].eval_seed, 0);
    assert_eq!(cfg.splits["train"], self::hard().splits["train"]);
}
