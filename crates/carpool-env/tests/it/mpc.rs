//! The MPC baseline: its prediction is the engine's own step at nominal parameters, its
//! derivatives are those of its prediction, its actions do not depend on how a batch is
//! split, its options are checked by name, and its closed loop keeps the lane.

use carpool_dynamics::LANES;
use carpool_dynamics::simd::SimdLevel;
use carpool_env::controllers::mpc::{DEFAULT_HORIZON, MAX_HORIZON};
use carpool_env::controllers::{
    BASELINE_NAMES, Controller, ControllerError, ControllerKind, Mpc, MpcGains, MpcPass, NamedGains, TaskInfo,
};
use carpool_env::lane_keeping::observation::STATUS_OFF_LANE;
use carpool_env::rng::{EnvRng, env_stream};
use carpool_env::{BlockOut, BlockTask, LaneKeeping, TaskConfig, tasks};

/// `carpool/LaneKeepingHard-v0` resolved to `split`, with TOML `extra` merged on top (a
/// `[road]` there replaces the task's).
fn hard(split: &str, extra: &str) -> LaneKeeping {
    let base = tasks::builtin("carpool/LaneKeepingHard-v0").unwrap().config().unwrap();
    let cfg = base.with_split("hard", split).unwrap();
    if extra.is_empty() {
        return LaneKeeping::new(cfg).unwrap();
    }
    let mut table = cfg.to_table();
    let extra_table: toml::Table = toml::from_str(extra).unwrap();
    if extra_table.contains_key("road") {
        table.remove("road");
    }
    carpool_env::splits::merge_overrides(&mut table, &toml::from_str(extra).unwrap());
    LaneKeeping::new(TaskConfig::from_table("test", table).unwrap()).unwrap()
}

/// Envs of a task stepped by hand, one lane group per block.
struct Sim<'a> {
    task: &'a LaneKeeping,
    blocks: Vec<<LaneKeeping as BlockTask>::Block>,
    lanes: Vec<<LaneKeeping as BlockTask>::Lane>,
    rngs: Vec<EnvRng>,
    obs: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    status: Vec<u8>,
}

impl<'a> Sim<'a> {
    fn new(task: &'a LaneKeeping, blocks: usize, seed: u64) -> Self {
        let n = blocks * LANES;
        let od = task.spec().obs_dim();
        let mut s = Self {
            task,
            blocks: (0..blocks).map(|_| task.new_block()).collect(),
            lanes: (0..n).map(|_| task.new_lane()).collect(),
            rngs: (0..n).map(|i| env_stream(seed, i as u64)).collect(),
            obs: vec![0.0; n * od],
            terminated: vec![false; n],
            truncated: vec![false; n],
            status: vec![0; n],
        };
        for i in 0..n {
            task.reset_lane(
                &mut s.blocks[i / LANES],
                i % LANES,
                &mut s.lanes[i],
                &mut s.rngs[i],
                &mut s.obs[i * od..(i + 1) * od],
            );
        }
        s
    }

    fn n(&self) -> usize {
        self.lanes.len()
    }

    /// One step; envs in `done` are skipped.
    fn step(&mut self, actions: &[f32], done: &[bool]) {
        let spec = self.task.spec();
        let (od, ad, nt) = (spec.obs_dim(), spec.action_dim(), spec.n_terms());
        let mut reward = vec![0.0f32; LANES];
        let mut terms = vec![0.0f32; LANES * nt];
        for b in 0..self.blocks.len() {
            let r = b * LANES..(b + 1) * LANES;
            let skip = r.clone().enumerate().fold(0u8, |m, (k, i)| if done[i] { m | 1 << k } else { m });
            self.task.step_block(
                SimdLevel::detect(),
                &mut self.blocks[b],
                &mut self.lanes[r.clone()],
                &mut self.rngs[r.clone()],
                &actions[r.start * ad..r.end * ad],
                skip,
                BlockOut {
                    obs: &mut self.obs[r.start * od..r.end * od],
                    reward: &mut reward,
                    terms: &mut terms,
                    terminated: &mut self.terminated[r.clone()],
                    truncated: &mut self.truncated[r.clone()],
                    status: &mut self.status[r.clone()],
                },
            );
        }
    }

    /// Env `i`'s state in the MPC's terms, free of noise: (e_y, e_ψ, Vy, r, δ) and Vx.
    fn state(&self, i: usize) -> ([f64; 5], f64) {
        let (b, l) = (&self.blocks[i / LANES], i % LANES);
        let mut m = [0.0; 8];
        self.task.write_model_state(b, l, &self.lanes[i], &mut m);
        let mut d = [0.0; 6];
        self.task.write_diagnostics(b, l, &self.lanes[i], &mut d);
        ([d[4], d[5], m[3], m[4], m[6]], m[5])
    }

    /// Drives every env for `steps` steps with `mpc` (no autoreset: an ended env stops);
    /// returns the envs that left the lane.
    fn drive(&mut self, mpc: &mut Mpc, steps: usize) -> usize {
        let n = self.n();
        let mut actions = vec![0.0f32; n * mpc.action_dim()];
        let mut done = vec![false; n];
        let mut departures = 0;
        for _ in 0..steps {
            mpc.act(&self.obs, &mut actions, None).unwrap();
            self.step(&actions, &done);
            for i in 0..n {
                if !done[i] && (self.terminated[i] || self.truncated[i]) {
                    done[i] = true;
                    departures += usize::from(self.status[i] & STATUS_OFF_LANE != 0);
                }
            }
        }
        departures
    }
}

fn mpc(task: &LaneKeeping, gains: &[(&str, f64)]) -> Mpc {
    Mpc::new(&TaskInfo::from_task(task).unwrap(), gains).unwrap()
}

/// The hard task's vehicle, tire, friction, lag and sub-steps, without observation noise.
const ROAD_STRAIGHT: &str = "[road]\npool_size = 1\n[road.spec]\nkind = \"segments\"\n\
    [[road.spec.segments]]\nkind = \"straight\"\nlength_m = 3000.0\n";
const ROAD_ARC: &str = "[road]\npool_size = 1\n[road.spec]\nkind = \"segments\"\nclosed = true\n\
    [[road.spec.segments]]\nkind = \"arc\"\nradius_m = 150.0\nangle_deg = 360.0\ndirection = \"left\"\n";

/// Steps envs with varied commands, then checks each further step against the model's
/// prediction from the env's exact state: the vehicle's states (Vy, r, δ) within `tol`
/// (relative; 0: the same bits), e_y and e_ψ within `road_tol` m or rad (the engine
/// projects onto its road table, the model onto an arc of curvature `kappa`).
fn check_prediction(task: &LaneKeeping, kappa: f64, tol: f64, road_tol: f64) {
    let mpc = mpc(task, &[]);
    let rate_limited = task.rate_limit_rad_per_period() > 0.0;
    let mut sim = Sim::new(task, 1, 3);
    let n = sim.n();
    let ad = task.spec().action_dim();
    let done = vec![false; n];
    let mut actions = vec![0.0f32; n * ad];
    let mut largest_vy: f64 = 0.0;
    for step in 0..12 {
        let starts: Vec<_> = (0..n).map(|i| sim.state(i)).collect();
        let mut controls = vec![0.0; n];
        for i in 0..n {
            // Controls inside and on the box, left and right.
            let u = [0.9, -0.6, 0.3, 1.0, -1.0, 0.05, -0.2, 0.7][(i + step) % 8];
            actions[i * ad] = mpc.command(starts[i].0[4], u) as f32;
            // The control that sends that f32 action: the action itself without a rate
            // limit, else the rate command that gives it (to rounding).
            let c = f64::from(actions[i * ad]);
            controls[i] = if rate_limited { rate_control(&mpc, starts[i].0[4], c) } else { c };
        }
        sim.step(&actions, &done);
        if step < 6 {
            continue;
        }
        for i in 0..n {
            let (x, vx) = starts[i];
            let p = mpc.predict(&x, controls[i], vx, kappa, false);
            let (got, _) = sim.state(i);
            assert!(!p.failed);
            largest_vy = largest_vy.max(got[2].abs());
            for k in 2..5 {
                let err = (p.x[k] - got[k]).abs();
                assert!(err <= tol * got[k].abs(), "env {i} step {step}: x[{k}] {} vs the engine's {}", p.x[k], got[k]);
            }
            for k in 0..2 {
                assert!((p.x[k] - got[k]).abs() <= road_tol, "env {i}: x[{k}] {} vs the engine's {}", p.x[k], got[k]);
            }
        }
    }
    assert!(largest_vy > 0.01, "the vehicles barely moved sideways (|Vy| <= {largest_vy} m/s)");
}

/// The rate command u that sends action `c` from held steer `steer` (bisection on the
/// MPC's own command, monotonic in u).
fn rate_control(mpc: &Mpc, steer: f64, c: f64) -> f64 {
    let (mut lo, mut hi) = (-1.0, 1.0);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if mpc.command(steer, mid) < c {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

#[test]
fn the_prediction_is_the_engines_step_bit_for_bit_without_a_rate_limit() {
    // The hard task's nominal vehicle, Fiala tire at μ = 0.75, lag 0.1 s, 5 RK4 sub-steps;
    // no rate limit, so that the action is the control itself.
    let t = hard("nominal", &format!("[action]\nsteer_rate_limit_radps = 0.0\n{ROAD_STRAIGHT}"));
    check_prediction(&t, 0.0, 0.0, 1e-12);
    let t = hard("nominal", &format!("[action]\nsteer_rate_limit_radps = 0.0\n{ROAD_ARC}"));
    check_prediction(&t, 1.0 / 150.0, 0.0, 1e-12);
}

#[test]
fn the_prediction_is_the_engines_step_with_the_rate_limit() {
    // With the rate limit the control is the rate command: the action sent is an f32
    // rounding of the model's, so the states agree to rounding.
    let t = hard("nominal", ROAD_STRAIGHT);
    check_prediction(&t, 0.0, 1e-12, 1e-12);
    let t = hard("nominal", ROAD_ARC);
    check_prediction(&t, 1.0 / 150.0, 1e-12, 1e-12);
    // The linear tire of the default task (its friction on the stiffnesses).
    let lin = LaneKeeping::new(
        TaskConfig::from_toml_str(
            "t",
            &format!(
                "friction = 0.8\n[randomization]\nenabled = false\n[action]\nactuator_lag_s = 0.05\n{ROAD_STRAIGHT}"
            ),
        )
        .unwrap(),
    )
    .unwrap();
    check_prediction(&lin, 0.0, 0.0, 1e-12);
}

#[test]
fn the_derivatives_are_those_of_the_prediction() {
    let t = hard("nominal", "");
    let m = mpc(&t, &[]);
    let mut rng = 0x2545_f491_4f6c_dd1du64;
    let mut uniform = |lo: f64, hi: f64| {
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        lo + (hi - lo) * (rng >> 11) as f64 / (1u64 << 53) as f64
    };
    for kappa in [0.0, 0.01, -0.02, 0.03, -0.005, 1e-14] {
        for case in 0..5 {
            let mut x =
                [uniform(-0.8, 0.8), uniform(-0.1, 0.1), uniform(-0.5, 0.5), uniform(-0.3, 0.3), uniform(-0.2, 0.2)];
            let mut u = uniform(-0.8, 0.8);
            let vx = uniform(10.0, 30.0);
            if case == 0 {
                // At rest on the centreline, steering straight: no derivative may vanish
                // for being taken at zero.
                (x, u) = ([0.0; 5], 0.0);
            }
            let p = m.predict(&x, u, vx, kappa, true);
            // The dual pass's values are the plain pass's bits.
            assert_eq!(p.x, m.predict(&x, u, vx, kappa, false).x);
            let h = 1e-6;
            let f = |x: &[f64; 5], u: f64| m.predict(x, u, vx, kappa, false).x;
            for j in 0..5 {
                let (mut xp, mut xm) = (x, x);
                xp[j] += h;
                xm[j] -= h;
                let (a, b) = (f(&xp, u), f(&xm, u));
                for i in 0..5 {
                    let fd = (a[i] - b[i]) / (2.0 * h);
                    let err = (p.a[i][j] - fd).abs();
                    assert!(err <= 1e-5 * fd.abs() + 1e-7, "κ {kappa}: A[{i}][{j}] {} vs {fd}", p.a[i][j]);
                }
            }
            let (a, b) = (f(&x, u + h), f(&x, u - h));
            for i in 0..5 {
                let fd = (a[i] - b[i]) / (2.0 * h);
                assert!((p.b[i] - fd).abs() <= 1e-5 * fd.abs() + 1e-7, "κ {kappa}: B[{i}] {} vs {fd}", p.b[i]);
            }
        }
    }
}

/// Actions of `mpc` over `steps` closed-loop steps on `task`, the batch split into
/// chunks of `rows` envs run on `threads` threads (in reverse order on one thread).
fn actions_split(task: &LaneKeeping, rows: usize, threads: usize, steps: usize) -> Vec<Vec<f32>> {
    let mut m = mpc(task, &[("horizon", 8.0)]);
    let mut sim = Sim::new(task, 5, 21);
    let n = sim.n() - 3; // not a whole number of lane groups
    let od = task.spec().obs_dim();
    let mut all = Vec::new();
    let mut actions = vec![0.0f32; (n + 3) * task.spec().action_dim()];
    let done = vec![false; n + 3];
    for _ in 0..steps {
        let obs = sim.obs[..n * od].to_vec();
        let ad = task.spec().action_dim();
        let chunks = m.chunks(&obs, &mut actions[..n * ad], None, rows, MpcPass::Solve).unwrap();
        if threads == 1 {
            chunks.into_iter().rev().for_each(|c| c.run());
        } else {
            std::thread::scope(|s| {
                for c in chunks {
                    s.spawn(move || c.run());
                }
            });
        }
        all.push(actions.clone());
        sim.step(&actions, &done);
    }
    all
}

#[test]
fn actions_are_the_same_bits_however_the_batch_is_split() {
    let t = hard("train", "");
    let one = actions_split(&t, 1 << 20, 1, 30);
    for (rows, threads) in [(8, 1), (8, 4), (16, 3), (24, 2)] {
        assert_eq!(actions_split(&t, rows, threads, 30), one, "{rows} rows per chunk on {threads} threads");
    }
    assert!(one.iter().flatten().all(|a| a.is_finite() && a.abs() <= 1.0));
}

#[test]
fn more_iterations_never_raise_the_cost() {
    let t = hard("nominal", "");
    let sim = Sim::new(&t, 2, 5);
    let mut obs = sim.obs.clone();
    let od = t.spec().obs_dim();
    for i in 0..sim.n() {
        obs[i * od] = if i % 2 == 0 { 0.6 } else { -0.6 };
    }
    let mut costs = Vec::new();
    let mut start = Vec::new();
    for it in [1.0, 2.0, 4.0, 8.0] {
        let mut m = mpc(&t, &[("horizon", 25.0), ("iterations", it)]);
        let mut a = vec![0.0f32; sim.n()];
        m.act(&obs, &mut a, None).unwrap();
        costs.push(m.plan().cost());
        start = m.plan().cost_start();
    }
    for i in 0..sim.n() {
        assert!(costs[0][i] < start[i], "env {i}: {} vs start {}", costs[0][i], start[i]);
        for w in costs.windows(2) {
            assert!(w[1][i] <= w[0][i], "env {i}: {:?}", costs.iter().map(|c| c[i]).collect::<Vec<_>>());
        }
    }
    assert!(costs[3].iter().sum::<f64>() < 0.5 * start.iter().sum::<f64>());
}

#[test]
fn options_are_checked_by_name() {
    let t = hard("nominal", "");
    let info = TaskInfo::from_task(&t).unwrap();
    let m = Mpc::new(&info, &[]).unwrap();
    assert_eq!(m.horizon(), DEFAULT_HORIZON as usize);
    assert_eq!(*m.gains(), MpcGains::default());
    assert_eq!(MpcGains::from_pairs(&MpcGains::default().to_pairs()).unwrap(), MpcGains::default());
    let m = Mpc::new(&info, &[("horizon", 12.0), ("iterations", 3.0), ("q_e_y", 8.0)]).unwrap();
    assert_eq!((m.horizon(), m.iterations(), m.gains().q_e_y), (12, 3, 8.0));
    for (name, value, says) in [
        ("horizon", 0.0, "whole number in [1, 1000]"),
        ("horizon", 2.5, "whole number"),
        ("horizon", f64::from(MAX_HORIZON) + 1.0, "1000"),
        ("iterations", 0.0, "whole number in [1, 100]"),
        ("q_e_y", 0.0, "> 0"),
        ("q_steer", f64::NAN, ">= 0"),
        ("terminal", -1.0, "> 0"),
        ("steer_filter", 0.0, "(0, 1]"),
        ("speed_filter", 1.5, "(0, 1]"),
    ] {
        let e = Mpc::new(&info, &[(name, value)]).unwrap_err();
        let text = e.to_string();
        assert!(matches!(e, ControllerError::InvalidGain { .. }), "{text}");
        assert!(text.contains("mpc") && text.contains(name) && text.contains(says), "{name} = {value}: {text}");
    }
    let e = Mpc::new(&info, &[("q_lateral", 1.0)]).unwrap_err().to_string();
    assert!(e.contains("controller mpc") && e.contains("q_lateral") && e.contains("q_e_psi"), "{e}");
    // The MPC is a controller kind of its own, not a stateless `Controller`.
    assert_eq!(ControllerKind::from_name("MPC").unwrap(), ControllerKind::Mpc);
    assert!(BASELINE_NAMES.contains(&"mpc"));
    let e = Controller::new(ControllerKind::Mpc, &info, &[]).unwrap_err();
    assert!(matches!(e, ControllerError::Stateful { name: "mpc" }), "{e}");
    // Batch shapes.
    let mut m = Mpc::new(&info, &[]).unwrap();
    let od = m.obs_dim();
    assert!(matches!(m.act(&vec![0.0; od + 1], &mut [0.0], None), Err(ControllerError::Shape { .. })));
    assert!(matches!(m.act(&vec![0.0; 2 * od], &mut [0.0], None), Err(ControllerError::Shape { .. })));
    assert!(matches!(m.act(&vec![0.0; 2 * od], &mut [0.0; 2], Some(&[0])), Err(ControllerError::Shape { .. })));
    m.act(&vec![0.0; 2 * od], &mut [0.0; 2], None).unwrap();
    assert!(matches!(m.reset(Some(&[true; 3])), Err(ControllerError::Shape { .. })));
    m.reset(Some(&[true, false])).unwrap();
    m.reset(None).unwrap();
    assert_eq!(m.num_envs(), 0);
}

#[test]
fn a_task_tunes_the_mpc_in_its_controllers_table() {
    let t = hard("nominal", "[controllers.mpc]\nhorizon = 30\nq_e_y = 2.0\n");
    let m = mpc(&t, &[("q_e_y", 3.0)]);
    assert_eq!((m.horizon(), m.gains().q_e_y), (30, 3.0), "the table's horizon, the given q_e_y");
    for (toml, key, value) in [
        ("[controllers.mpc]\nhorizon = 0\n", "controllers.mpc.horizon", "0"),
        ("[controllers.mpc]\nhorizon = 2.5\n", "controllers.mpc.horizon", "2.5"),
        ("[controllers.mpc]\nq_lateral = 1.0\n", "controllers.mpc.q_lateral", "1"),
    ] {
        let err = TaskConfig::from_toml_str("t.toml", toml).unwrap_err().to_string();
        assert!(err.contains("t.toml") && err.contains(key) && err.contains(value), "{toml:?}: {err}");
    }
}

#[test]
fn a_restarted_env_starts_cold() {
    let t = hard("nominal", "");
    let mut sim = Sim::new(&t, 1, 1);
    let mut m = mpc(&t, &[]);
    let n = sim.n();
    let mut a = vec![0.0f32; n];
    let done = vec![false; n];
    for _ in 0..10 {
        m.act(&sim.obs, &mut a, None).unwrap();
        sim.step(&a, &done);
    }
    let od = t.spec().obs_dim();
    // 1 m of lateral error from one step to the next: a new episode.
    let mut jumped = sim.obs.clone();
    for i in 0..n {
        jumped[i * od] += 1.0;
    }
    let (mut warm, mut fresh) = (vec![0.0f32; n], vec![0.0f32; n]);
    m.clone().act(&jumped, &mut warm, None).unwrap();
    mpc(&t, &[]).act(&jumped, &mut fresh, None).unwrap();
    assert_eq!(warm, fresh);
    // The engine's episode counter going back restarts that env alone.
    let mut counted = m.clone();
    counted.act(&sim.obs, &mut a, Some(&vec![10; n])).unwrap();
    sim.step(&a, &done);
    let mut steps = vec![11; n];
    steps[0] = 0;
    let (mut got, mut fresh) = (vec![0.0f32; n], vec![0.0f32; n]);
    let mut plain = counted.clone();
    counted.act(&sim.obs, &mut got, Some(&steps)).unwrap();
    mpc(&t, &[]).act(&sim.obs, &mut fresh, None).unwrap();
    let mut kept = vec![0.0f32; n];
    plain.act(&sim.obs, &mut kept, Some(&vec![11; n])).unwrap();
    assert_eq!(got[0], fresh[0]);
    assert_eq!(got[1..], kept[1..]);
    assert_ne!(got[1..], fresh[1..]);
}

#[test]
fn the_nominal_car_keeps_its_lane_and_the_mpc_beats_lqr_on_the_extreme_split() {
    // The hard task's nominal split: every episode in the lane.
    let t = hard("nominal", "");
    let steps = t.spec().max_episode_steps as usize;
    let mut m = mpc(&t, &[]);
    assert_eq!(Sim::new(&t, 4, 2100).drive(&mut m, steps), 0);
    // The default task (linear tire, no actuator limits).
    let plain =
        LaneKeeping::new(TaskConfig::from_toml_str("t", "[randomization]\nenabled = false\n").unwrap()).unwrap();
    let mut m = mpc(&plain, &[]);
    assert_eq!(Sim::new(&plain, 2, 11).drive(&mut m, 400), 0);
    // The extreme split with the nominal model: fewer departures than LQR.
    let x = hard("extreme", "");
    let mut m = mpc(&x, &[]);
    let mpc_departures = Sim::new(&x, 8, 3100).drive(&mut m, steps);
    let info = TaskInfo::from_task(&x).unwrap();
    let lqr = Controller::new(ControllerKind::Lqr, &info, &[]).unwrap();
    let mut sim = Sim::new(&x, 8, 3100);
    let n = sim.n();
    let (mut a, mut done, mut lqr_departures) = (vec![0.0f32; n], vec![false; n], 0);
    for _ in 0..steps {
        lqr.act(&sim.obs, &mut a).unwrap();
        sim.step(&a, &done);
        for i in 0..n {
            if !done[i] && (sim.terminated[i] || sim.truncated[i]) {
                done[i] = true;
                lqr_departures += usize::from(sim.status[i] & STATUS_OFF_LANE != 0);
            }
        }
    }
    eprintln!("extreme split, {n} envs: mpc {mpc_departures} departures, lqr {lqr_departures}");
    assert!(mpc_departures < lqr_departures, "mpc {mpc_departures}, lqr {lqr_departures}");
}

#[test]
fn a_timing_pass_leaves_the_plans_be() {
    let t = hard("nominal", "");
    let mut sim = Sim::new(&t, 1, 1);
    let mut m = mpc(&t, &[]);
    let n = sim.n();
    let mut a = vec![0.0f32; n];
    for _ in 0..5 {
        m.act(&sim.obs, &mut a, None).unwrap();
        sim.step(&a, &vec![false; n]);
    }
    let mut untimed = m.clone();
    let mut scratch = vec![0.0f32; n];
    for pass in [MpcPass::Forward, MpcPass::Jacobians] {
        m.chunks(&sim.obs, &mut scratch, None, n, pass).unwrap().into_iter().for_each(|c| c.run());
    }
    // Another batch size would have to forget every plan: refused.
    let od = t.spec().obs_dim();
    let bigger = [sim.obs.clone(), vec![0.0; LANES * od]].concat();
    let mut more = vec![0.0f32; n + LANES];
    let Err(e) = m.chunks(&bigger, &mut more, None, n, MpcPass::Forward) else {
        panic!("another batch size is refused")
    };
    assert!(e.to_string().contains("timing pass"), "{e}");
    let (mut timed_next, mut untimed_next) = (vec![0.0f32; n], vec![0.0f32; n]);
    m.act(&sim.obs, &mut timed_next, None).unwrap();
    untimed.act(&sim.obs, &mut untimed_next, None).unwrap();
    assert_eq!(timed_next, untimed_next);
}
