//! The baseline controllers: each keeps the nominal sedan in its lane for full episodes on
//! the default generated roads; the LQR settles on a constant-radius arc; the Riccati
//! solution and discretization are right; normalization does not change the actions.

use carpool_dynamics::simd::SimdLevel;
use carpool_dynamics::{LANES, preset};
use carpool_env::controllers::{
    CONTROLLER_NAMES, Controller, ControllerError, ControllerKind, GainBound, LqrGains, NamedGains, PurePursuitGains,
    StanleyGains, TaskInfo, discretize, solve_dare, steady_state_steer_rad,
};
use carpool_env::lane_keeping::observation::STATUS_OFF_LANE;
use carpool_env::rng::env_stream;
use carpool_env::{BlockOut, BlockTask, LaneKeeping, TaskConfig};

/// The default task with randomization off, plus TOML `extra`.
fn task(extra: &str) -> LaneKeeping {
    let text = format!("[randomization]\nenabled = false\n{extra}");
    LaneKeeping::new(TaskConfig::from_toml_str("test", &text).expect("config")).expect("task")
}

struct Run {
    /// RMS of e_y over all steps of all envs, m.
    lateral_rms_m: f64,
    /// Largest |e_y|, m.
    max_abs_e_y_m: f64,
    /// Envs that left the lane.
    departures: usize,
    /// Last e_y of each env, m.
    last_e_y_m: Vec<f64>,
}

/// Drives `blocks × LANES` envs for `steps` steps (no autoreset: a departure ends the env).
fn drive(task: &LaneKeeping, ctl: &Controller, blocks: usize, steps: usize, seed: u64) -> Run {
    let spec = task.spec().clone();
    let (od, ad, nt) = (spec.obs_dim(), spec.action_dim(), spec.n_terms());
    let n = blocks * LANES;
    let mut bl: Vec<_> = (0..blocks).map(|_| task.new_block()).collect();
    let mut lanes: Vec<_> = (0..n).map(|_| task.new_lane()).collect();
    let mut rngs: Vec<_> = (0..n).map(|i| env_stream(seed, i as u64)).collect();
    let mut obs = vec![0.0f32; n * od];
    for i in 0..n {
        task.reset_lane(&mut bl[i / LANES], i % LANES, &mut lanes[i], &mut rngs[i], &mut obs[i * od..(i + 1) * od]);
    }
    let mut act = vec![0.0f32; n * ad];
    let (mut rew, mut terms) = (vec![0.0f32; n], vec![0.0f32; n * nt]);
    let (mut term, mut trunc, mut status) = (vec![false; n], vec![false; n], vec![0u8; n]);
    let mut done = vec![false; n];
    let (mut sum2, mut count, mut max_abs) = (0.0, 0usize, 0.0f64);
    let mut departures = 0;
    for _ in 0..steps {
        ctl.act(&obs, &mut act).expect("shapes");
        for b in 0..blocks {
            let r = b * LANES..(b + 1) * LANES;
            let mut skip = 0u8;
            for (k, i) in r.clone().enumerate() {
                if done[i] {
                    skip |= 1 << k;
                }
            }
            task.step_block(
                SimdLevel::detect(),
                &mut bl[b],
                &mut lanes[r.clone()],
                &mut rngs[r.clone()],
                &act[r.start * ad..r.end * ad],
                skip,
                BlockOut {
                    obs: &mut obs[r.start * od..r.end * od],
                    reward: &mut rew[r.clone()],
                    terms: &mut terms[r.start * nt..r.end * nt],
                    terminated: &mut term[r.clone()],
                    truncated: &mut trunc[r.clone()],
                    status: &mut status[r.clone()],
                },
            );
        }
        for i in 0..n {
            if done[i] {
                continue;
            }
            let e_y = f64::from(obs[i * od]);
            sum2 += e_y * e_y;
            count += 1;
            max_abs = max_abs.max(e_y.abs());
            if term[i] {
                done[i] = true;
                if status[i] & STATUS_OFF_LANE != 0 {
                    departures += 1;
                }
            }
        }
    }
    Run {
        lateral_rms_m: (sum2 / count as f64).sqrt(),
        max_abs_e_y_m: max_abs,
        departures,
        last_e_y_m: (0..n).map(|i| f64::from(obs[i * od])).collect(),
    }
}

#[test]
fn every_controller_keeps_the_sedan_in_its_lane_for_a_full_episode() {
    let t = task("");
    let info = TaskInfo::from_task(&t).expect("info");
    for name in CONTROLLER_NAMES {
        let ctl = Controller::by_name(name, &info, &[]).expect("controller");
        let run = drive(&t, &ctl, 4, t.spec().max_episode_steps as usize, 11);
        eprintln!(
            "{name}: lateral RMS {:.3} m, max |e_y| {:.3} m, departures {} of {}",
            run.lateral_rms_m,
            run.max_abs_e_y_m,
            run.departures,
            4 * LANES
        );
        assert_eq!(run.departures, 0, "{name} left the lane");
        assert!(run.max_abs_e_y_m < 1.75, "{name}: max |e_y| {}", run.max_abs_e_y_m);
        assert!(run.lateral_rms_m < 0.5, "{name}: lateral RMS {}", run.lateral_rms_m);
    }
}

#[test]
fn lqr_settles_on_a_constant_radius_arc() {
    // A closed circle of radius 100 m: 20 m/s is 4 m/s² of lateral acceleration.
    let t = task(
        "[road]\npool_size = 1\n[road.spec]\nkind = \"segments\"\nclosed = true\n\
         [[road.spec.segments]]\nkind = \"arc\"\nradius_m = 100.0\nangle_deg = 360.0\ndirection = \"left\"\n",
    );
    let info = TaskInfo::from_task(&t).expect("info");
    let ctl = Controller::by_name("lqr", &info, &[]).expect("lqr");
    let run = drive(&t, &ctl, 1, 400, 3);
    assert_eq!(run.departures, 0);
    for e in &run.last_e_y_m {
        assert!(e.abs() < 0.02, "LQR steady-state e_y on the arc: {e} m");
    }
    // Without the feed-forward's heading correction (the e_ψ steady-state term) the LQR
    // would settle off the centreline: check that the offset is what the gain predicts.
    let v = info.vehicle;
    let d_ss = steady_state_steer_rad(&v, 20.0, 0.01);
    assert!((d_ss - (v.wheelbase_m() + v.understeer_gradient() * 400.0) * 0.01).abs() < 1e-12);
}

#[test]
fn normalized_observations_give_the_same_actions() {
    let raw = task("");
    let norm = task("[observation]\nnormalize = true\n");
    for name in CONTROLLER_NAMES {
        let a = drive(&raw, &Controller::by_name(name, &TaskInfo::from_task(&raw).unwrap(), &[]).unwrap(), 1, 200, 5);
        let b = drive(&norm, &Controller::by_name(name, &TaskInfo::from_task(&norm).unwrap(), &[]).unwrap(), 1, 200, 5);
        for (x, y) in a.last_e_y_m.iter().zip(&b.last_e_y_m) {
            // b's observation is e_y / half lane.
            assert!((x - y * 1.75).abs() < 1e-3, "{name}: {x} vs {}", y * 1.75);
        }
    }
}

#[test]
fn riccati_matches_the_scalar_closed_form() {
    // x' = a x + b u, cost q x² + r u²: p = q + a²p − a²b²p²/(r + b²p).
    let (a, b, q, r) = (1.1, 0.5, 2.0, 1.0);
    let mut ad = [[0.0; 4]; 4];
    let mut bd = [0.0; 4];
    ad[0][0] = a;
    bd[0] = b;
    for i in 1..4 {
        ad[i][i] = 0.5;
    }
    let k = solve_dare(&ad, &bd, &[q, 1.0, 1.0, 1.0], r).expect("converges");
    // Closed form of the scalar DARE: b²p² + (r − a²r − qb²)p − qr = 0.
    let (qa, qb, qc) = (b * b, r - a * a * r - q * b * b, -q * r);
    let p = (-qb + (qb * qb - 4.0 * qa * qc).sqrt()) / (2.0 * qa);
    let k0 = b * p * a / (r + b * b * p);
    assert!((k[0] - k0).abs() < 1e-8, "{} vs {k0}", k[0]);
    assert!(k[1..].iter().all(|x| x.abs() < 1e-12));
}

#[test]
fn discretization_matches_a_double_integrator() {
    // ẍ = u: exp(A dt) = [[1, dt], [0, 1]], Bd = [dt²/2, dt].
    let mut a = [[0.0; 4]; 4];
    a[0][1] = 1.0;
    let b = [0.0, 1.0, 0.0, 0.0];
    let (ad, bd) = discretize(&a, &b, 0.05);
    assert!((ad[0][1] - 0.05).abs() < 1e-14 && (ad[0][0] - 1.0).abs() < 1e-14);
    assert!((bd[0] - 0.00125).abs() < 1e-14 && (bd[1] - 0.05).abs() < 1e-14);
}

#[test]
fn errors_name_the_controller_and_gain() {
    let t = task("");
    let info = TaskInfo::from_task(&t).unwrap();
    assert!(matches!(ControllerKind::from_name("pid"), Err(ControllerError::UnknownController { .. })));
    assert_eq!(ControllerKind::from_name("Pure-Pursuit").unwrap(), ControllerKind::PurePursuit);
    let e = Controller::by_name("stanley", &info, &[("kp", 1.0)]).unwrap_err();
    assert!(e.to_string().contains("kp") && e.to_string().contains("k_soft"), "{e}");
    let e = Controller::by_name("lqr", &info, &[("r_steer", -1.0)]).unwrap_err();
    assert!(e.to_string().contains("r_steer"), "{e}");
    let ctl = Controller::by_name("lqr", &info, &[]).unwrap();
    let obs = vec![0.0f32; 3 * ctl.obs_dim()];
    let mut act = vec![0.0f32; 2];
    assert!(matches!(ctl.act(&obs, &mut act), Err(ControllerError::Shape { .. })));
    // Action components beyond steering are 0; the design vehicle can be changed.
    let long = task("[action]\nlongitudinal = true\n");
    let info2 = TaskInfo::from_task(&long).unwrap().with_vehicle(preset::load("suv").unwrap());
    let ctl = Controller::by_name("stanley", &info2, &[]).unwrap();
    let mut obs = vec![0.0f32; ctl.obs_dim()];
    obs[0] = 0.5;
    obs[5] = 20.0;
    let mut act = vec![9.0f32; 2];
    ctl.act(&obs, &mut act).unwrap();
    assert!(act[0] < 0.0 && act[1] == 0.0, "{act:?}");
}

/// Each controller's gain table: the defaults listed by name round-trip through
/// `from_pairs`, every gain can be set on its own, a `Positive` gain refuses 0 and a
/// `NonNegative` one takes it, and NaN is refused everywhere, with an error naming the
/// controller, the gain and the value.
#[test]
fn gain_tables_round_trip_and_check_their_bounds() {
    fn check<G: NamedGains + PartialEq + std::fmt::Debug>() {
        let defaults = G::default().to_pairs();
        assert_eq!(defaults.iter().map(|p| p.0).collect::<Vec<_>>(), G::names());
        assert_eq!(G::from_pairs(&defaults).unwrap(), G::default());
        for spec in G::SPECS {
            let set = G::from_pairs(&[(spec.name, 0.75)]).unwrap().to_pairs();
            for (name, v) in set {
                let default = defaults.iter().find(|p| p.0 == name).unwrap().1;
                assert_eq!(v, if name == spec.name { 0.75 } else { default }, "{}: {name}", G::CONTROLLER);
            }
            let zero = G::from_pairs(&[(spec.name, 0.0)]);
            assert_eq!(zero.is_ok(), spec.bound == GainBound::NonNegative, "{}: {} = 0", G::CONTROLLER, spec.name);
            let e = G::from_pairs(&[(spec.name, f64::NAN)]).unwrap_err().to_string();
            assert!(e.contains(G::CONTROLLER) && e.contains(spec.name) && e.contains("NaN"), "{e}");
        }
        let e = G::from_pairs(&[("no_such_gain", 1.0)]).unwrap_err();
        assert!(matches!(e, ControllerError::UnknownGain { .. }), "{e}");
    }
    check::<StanleyGains>();
    check::<PurePursuitGains>();
    check::<LqrGains>();
}
