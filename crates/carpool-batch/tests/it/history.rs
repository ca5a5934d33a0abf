//! Observation history (`observation.history_steps`, issue 26 §1): the engine writes each
//! env's past frames into the step's rows. Slot t−1 of step t is exactly the observation
//! step t−1 returned and the action that answered it; a reset empties the history; the
//! bits do not depend on threads, chunks, SIMD level; and the observation proper, the
//! rewards and the trajectories are those of the task without history.

use std::sync::Arc;

use crate::common::Outputs;
use carpool_batch::{AutoresetMode, Engine, EngineConfig, Seeds};
use carpool_dynamics::simd::SimdLevel;
use carpool_env::history::VALID_FRAMES_NAME;
use carpool_env::{BlockTask, LaneKeeping, TaskConfig};

const K: usize = 3;
const N: usize = 203; // not a multiple of the lane count
const STEPS: usize = 250;
const MODES: [AutoresetMode; 3] = [AutoresetMode::NextStep, AutoresetMode::SameStep, AutoresetMode::Disabled];

/// A task with `k` frames of history, normalized and noisy observations (so that a frame
/// must be the observation as returned, not one recomputed), two action components, and
/// non-finite actions zeroed.
fn config(k: u32) -> TaskConfig {
    let text = format!(
        "[road]\npool_size = 4\n\
         [observation]\nnormalize = true\nhistory_steps = {k}\n\
         [action]\nlongitudinal = true\nnon_finite = \"zero\"\n\
         [randomization.obs_noise]\ndist = \"uniform\"\nlow = 0.0\nhigh = 0.05\nrelative = false\n"
    );
    TaskConfig::from_toml_str("history test", &text).unwrap()
}

fn task(k: u32) -> Arc<LaneKeeping> {
    Arc::new(LaneKeeping::new(config(k)).unwrap())
}

fn engine(
    task: &Arc<LaneKeeping>,
    threads: usize,
    chunk: usize,
    simd: Option<SimdLevel>,
    mode: AutoresetMode,
) -> Engine<LaneKeeping> {
    let mut ec = EngineConfig::new(N);
    ec.num_threads = Some(threads);
    ec.chunk_envs = chunk;
    ec.simd = simd;
    ec.autoreset = mode;
    Engine::new(task.clone(), &ec).unwrap()
}

/// The actions of step t: [`crate::common::actions`], with some out of [−1, 1] and some NaN
/// (zeroed by the `zero` policy), which a frame holds clamped.
fn actions(ad: usize, t: usize) -> Vec<f32> {
    let mut a = crate::common::actions(N, ad, t);
    for i in (3..N).step_by(17) {
        a[i * ad] = if t.is_multiple_of(7) { f32::NAN } else { 3.0 * a[i * ad] + 1.5 };
    }
    a
}

/// The action a frame holds for `a`: zeroed when not finite, clamped to [−1, 1].
fn held(a: f32) -> f32 {
    if a.is_finite() { a.clamp(-1.0, 1.0) } else { 0.0 }
}

/// One rollout's outputs of every step (the reset first, then `STEPS` steps) and the
/// actions given, with a masked reset of every third env at step 120 (the only resets
/// in disabled mode); final observations are NaN where no episode ended.
struct Rollout {
    steps: Vec<Outputs>,
    actions: Vec<Vec<f32>>,
    /// Step index (into `steps`) of the masked reset.
    masked_at: usize,
}

fn rollout(e: &mut Engine<LaneKeeping>) -> Rollout {
    let spec = e.spec().clone();
    let (od, ad) = (spec.obs_dim(), spec.action_dim());
    let mut out = Outputs::new(N, od, spec.n_terms());
    e.reset(Seeds::Base(11), None, &mut out.obs).unwrap();
    let (mut steps, mut all_actions) = (vec![out.clone()], vec![vec![]]);
    let masked_at = 121;
    for t in 0..STEPS {
        let a = actions(ad, t);
        out.final_obs.fill(f32::NAN);
        e.step(&a, out.buffers()).unwrap();
        steps.push(out.clone());
        all_actions.push(a);
        if steps.len() == masked_at {
            let mask: Vec<bool> = (0..N).map(|i| i.is_multiple_of(3)).collect();
            e.reset(Seeds::Continue, Some(&mask), &mut out.obs).unwrap();
            // A reset env's episode has not ended (its pending autoreset is cleared).
            for i in (0..N).step_by(3) {
                out.terminated[i] = false;
                out.truncated[i] = false;
            }
            steps.push(out.clone());
            all_actions.push(vec![]);
        }
    }
    Rollout { steps, actions: all_actions, masked_at }
}

/// The bits of a step's final observations.
fn final_bits(o: &Outputs) -> Vec<u32> {
    o.final_obs.iter().map(|v| v.to_bits()).collect()
}

/// The history part of env i's row of `obs`: (frames, valid count).
fn history(obs: &[f32], od: usize, d: usize, i: usize) -> (&[f32], f32) {
    let row = &obs[i * od..(i + 1) * od];
    (&row[d..od - 1], row[od - 1])
}

/// Asserts env i's row `row` follows `prev_row` (the observation the step before
/// returned) after the action `action`: its newest frame is that observation and the
/// action, its older frames are the previous row's shifted by one, and one more frame
/// is real (up to K).
#[track_caller]
fn assert_follows(row: &[f32], prev_row: &[f32], action: &[f32], d: usize, what: &str) {
    let (od, ad) = (row.len(), action.len());
    let f = d + ad;
    let (frames, count) = (&row[d..od - 1], row[od - 1]);
    let (prev_frames, prev_count) = (&prev_row[d..od - 1], prev_row[od - 1]);
    let newest = &frames[(K - 1) * f..];
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&newest[..d]), bits(&prev_row[..d]), "{what}: frame t-1 is not the last observation");
    let want: Vec<f32> = action.iter().map(|a| held(*a)).collect();
    assert_eq!(bits(&newest[d..]), bits(&want), "{what}: frame t-1 is not the last action");
    assert_eq!(bits(&frames[..(K - 1) * f]), bits(&prev_frames[f..]), "{what}: older frames did not shift");
    assert_eq!(count, (prev_count + 1.0).min(K as f32), "{what}: valid count");
}

/// Asserts env i's row is a reset's: every frame zero, none real.
#[track_caller]
fn assert_empty(row: &[f32], d: usize, what: &str) {
    let od = row.len();
    assert!(row[d..od - 1].iter().all(|x| x.to_bits() == 0), "{what}: history not zero after a reset");
    assert_eq!(row[od - 1], 0.0, "{what}: valid count after a reset");
}

#[test]
fn the_last_frame_is_the_last_step_in_every_mode_and_thread_count() {
    let t = task(K as u32);
    let spec = t.spec().clone();
    let (od, ad) = (spec.obs_dim(), spec.action_dim());
    let d = t.layout().obs_dim();
    assert_eq!(od, d + K * (d + ad) + 1);
    for mode in MODES {
        let reference = rollout(&mut engine(&t, 1, 512, None, mode));
        let two = rollout(&mut engine(&t, 2, 8, None, mode));
        for (s, (x, y)) in reference.steps.iter().zip(&two.steps).enumerate() {
            assert!(x.bits() == y.bits(), "{mode:?}: 2 threads differ at step {s}");
            assert!(final_bits(x) == final_bits(y), "{mode:?}: final observations differ at step {s}");
        }
        let r = &reference;
        let (mut follows, mut resets, mut finals) = (0, 0, 0);
        for i in 0..N {
            assert_empty(&r.steps[0].obs[i * od..(i + 1) * od], d, "the first reset");
        }
        for s in 1..r.steps.len() {
            let (now, before) = (&r.steps[s], &r.steps[s - 1]);
            for i in 0..N {
                let what = format!("{mode:?}, step {s}, env {i}");
                let row = &now.obs[i * od..(i + 1) * od];
                let prev_row = &before.obs[i * od..(i + 1) * od];
                let ended_before = before.terminated[i] || before.truncated[i];
                let ended = now.terminated[i] || now.truncated[i];
                if s == r.masked_at {
                    if i.is_multiple_of(3) {
                        assert_empty(row, d, &what);
                        resets += 1;
                    } else {
                        assert_eq!(row, prev_row, "{what}: a masked reset changed an env it did not reset");
                    }
                    continue;
                }
                let action = &r.actions[s][i * ad..(i + 1) * ad];
                match mode {
                    // The step after a done is the reset: its observation has no past.
                    AutoresetMode::NextStep if ended_before => {
                        assert_empty(row, d, &what);
                        resets += 1;
                    }
                    // The done step returns the new episode's first observation; the
                    // final observation carries the ended one's history.
                    AutoresetMode::SameStep if ended => {
                        assert_empty(row, d, &what);
                        let fin = &now.final_obs[i * od..(i + 1) * od];
                        assert_follows(fin, prev_row, action, d, &format!("{what} (final observation)"));
                        resets += 1;
                        finals += 1;
                    }
                    _ => {
                        assert_follows(row, prev_row, action, d, &what);
                        follows += 1;
                    }
                }
            }
        }
        let (_, full) = history(&r.steps.last().unwrap().obs, od, d, 1);
        assert!(full == K as f32 || mode != AutoresetMode::Disabled, "{mode:?}: a full history after {STEPS} steps");
        assert!(follows > 10_000, "{mode:?}: {follows} steps checked");
        // Disabled mode resets only at the masked reset (every third env).
        let want = if mode == AutoresetMode::Disabled { N.div_ceil(3) } else { 100 };
        assert!(resets >= want, "{mode:?}: only {resets} resets checked: the rollout does not exercise them");
        if mode == AutoresetMode::SameStep {
            assert!(finals > 20, "only {finals} final observations checked");
        }
    }
}

/// The SIMD levels and chunkings give the scalar bits, history included.
#[test]
fn simd_levels_and_chunks_give_the_same_history_bits() {
    let t = task(K as u32);
    for mode in MODES {
        let reference = rollout(&mut engine(&t, 1, 512, Some(SimdLevel::Baseline), mode));
        for (threads, chunk, simd) in
            [(2, 64, None), (1, 512, Some(SimdLevel::Avx2)), (2, 8, Some(SimdLevel::Baseline))]
        {
            let other = rollout(&mut engine(&t, threads, chunk, simd, mode));
            for (s, (x, y)) in reference.steps.iter().zip(&other.steps).enumerate() {
                assert!(x.bits() == y.bits(), "{mode:?}, {threads} threads, chunks of {chunk}, {simd:?}: step {s}");
                assert!(final_bits(x) == final_bits(y), "{mode:?}: final observations differ at step {s}");
            }
        }
    }
}

/// History only adds columns: the observation proper, rewards, flags and terms are the
/// bits of the same task without it (no random draw moves).
#[test]
fn history_leaves_the_observation_and_the_trajectory_alone() {
    let (plain, with) = (task(0), task(K as u32));
    let d = plain.spec().obs_dim();
    assert_eq!(with.layout().obs_dim(), d);
    for mode in MODES {
        let a = rollout(&mut engine(&plain, 2, 64, None, mode));
        let b = rollout(&mut engine(&with, 2, 64, None, mode));
        let od = with.spec().obs_dim();
        for (s, (x, y)) in a.steps.iter().zip(&b.steps).enumerate() {
            for i in 0..N {
                let (px, py) = (&x.obs[i * d..(i + 1) * d], &y.obs[i * od..i * od + d]);
                assert!(px.iter().zip(py).all(|(p, q)| p.to_bits() == q.to_bits()), "{mode:?}: step {s} env {i}");
            }
            assert_eq!(
                (&x.reward, &x.terminated, &x.truncated, &x.terms),
                (&y.reward, &y.terminated, &y.truncated, &y.terms)
            );
        }
    }
}

#[test]
fn names_and_bounds_follow_the_history() {
    let plain = task(0);
    let with = task(2);
    let (p, w) = (plain.spec(), with.spec());
    let (d, ad) = (p.obs_dim(), p.action_dim());
    assert_eq!(ad, 2);
    assert_eq!(w.obs_dim(), d + 2 * (d + ad) + 1);
    assert_eq!(w.obs_names[..d], p.obs_names[..]);
    assert_eq!(w.obs_names[d], format!("{}@t-2", p.obs_names[0]));
    assert_eq!(w.obs_names[d + d..d + d + ad], ["action_steer@t-2", "action_accel@t-2"]);
    assert_eq!(w.obs_names[d + (d + ad) + 1], "e_psi_rad@t-1");
    assert_eq!(w.obs_names.last().unwrap(), VALID_FRAMES_NAME);
    for j in 0..2 {
        let f = d + j * (d + ad);
        assert_eq!(w.obs_low[f..f + d], p.obs_low[..]);
        assert_eq!(w.obs_high[f..f + d], p.obs_high[..]);
        assert_eq!(w.obs_low[f + d..f + d + ad], [-1.0, -1.0]);
        assert_eq!(w.obs_high[f + d..f + d + ad], [1.0, 1.0]);
    }
    assert_eq!((w.obs_low[w.obs_dim() - 1], w.obs_high[w.obs_dim() - 1]), (0.0, 2.0));
    // Scales: a frame's observation has the observation's, actions and the count 1.
    let scale = &with.layout().scale;
    assert_eq!(scale.len(), w.obs_dim());
    assert_eq!(scale[d..2 * d], plain.layout().scale[..]);
    assert_eq!(scale[2 * d..2 * d + ad], [1.0, 1.0]);
    // No history (the default): the observation alone.
    let default = LaneKeeping::new(TaskConfig::default()).unwrap();
    assert_eq!(default.spec().obs_dim(), 10);
    assert_eq!(default.layout().obs_dim(), 10);
    assert!(!p.obs_names.iter().any(|n| n.contains('@') || n == VALID_FRAMES_NAME));
}
