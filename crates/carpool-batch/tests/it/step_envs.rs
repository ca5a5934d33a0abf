//! `Engine::step_envs`: stepping ranges of envs gives each env the bits it has under
//! whole-batch steps, leaves the other envs untouched, and refuses bad ranges.

use crate::common::{Outputs, action, engine, task};
use carpool_batch::{AutoresetMode, BatchError, Seeds, StepBuffers, check_step_actions};
use carpool_env::config::NonFiniteAction;
use carpool_env::{BlockTask, TaskConfig};

const N: usize = 43; // the last range ends at N, off a block boundary
const STEPS: usize = 60;

fn short() -> TaskConfig {
    let mut cfg = TaskConfig::default();
    cfg.road.pool_size = 4;
    cfg.max_episode_steps = 7;
    cfg
}

/// Every env's outputs after each of its steps, under whole-batch steps.
fn whole(mode: AutoresetMode) -> Vec<Outputs> {
    let t = task(short());
    let spec = t.spec().clone();
    let mut e = engine(&t, N, 2, mode);
    let mut out = Outputs::new(N, spec.obs_dim(), spec.n_terms());
    e.reset(Seeds::Base(5), None, &mut out.obs).unwrap();
    (0..STEPS)
        .map(|s| {
            let a: Vec<f32> = (0..N).map(|i| action(i, s)).collect();
            e.step(&a, out.buffers()).unwrap();
            out.clone()
        })
        .collect()
}

#[test]
fn ranges_in_any_order_give_the_whole_batch_bits() {
    for mode in [AutoresetMode::NextStep, AutoresetMode::SameStep, AutoresetMode::Disabled] {
        let reference = whole(mode);
        let t = task(short());
        let spec = t.spec().clone();
        let (od, nt) = (spec.obs_dim(), spec.n_terms());
        let mut e = engine(&t, N, 2, mode);
        let mut first = vec![0.0; N * od];
        e.reset(Seeds::Base(5), None, &mut first).unwrap();
        // Ranges of 16, 8 and the rest (19), stepped in a rotating order; each range's
        // k-th step must equal the whole batch's k-th step on its rows.
        let ranges = [0..16, 16..24, 24..N];
        let mut done = [0usize; 3];
        for round in 0..STEPS * 3 {
            let r = (round * 2 + round / 3) % 3;
            if done[r] == STEPS {
                continue;
            }
            let envs = ranges[r].clone();
            let n = envs.len();
            let s = done[r];
            let a: Vec<f32> = envs.clone().map(|i| action(i, s)).collect();
            let mut out = Outputs::new(n, od, nt);
            e.step_envs(envs.clone(), &a, out.buffers()).unwrap();
            let want = &reference[s];
            let rows =
                |v: &[f32], w: usize| v[envs.start * w..envs.end * w].iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&out.obs), rows(&want.obs, od), "{mode:?} obs, range {envs:?}, step {s}");
            assert_eq!(bits(&out.reward), rows(&want.reward, 1), "{mode:?} reward, range {envs:?}, step {s}");
            assert_eq!(out.terminated, want.terminated[envs.clone()], "{mode:?} terminated");
            assert_eq!(out.truncated, want.truncated[envs.clone()], "{mode:?} truncated");
            assert_eq!(bits(&out.terms), rows(&want.terms, nt), "{mode:?} terms");
            assert_eq!(out.status, want.status[envs.clone()], "{mode:?} status");
            if mode == AutoresetMode::SameStep {
                for k in 0..n {
                    if out.terminated[k] || out.truncated[k] {
                        let i = envs.start + k;
                        assert_eq!(
                            bits(&out.final_obs[k * od..(k + 1) * od]),
                            bits(&want.final_obs[i * od..(i + 1) * od])
                        );
                    }
                }
            }
            done[r] += 1;
        }
        assert!(reference.iter().any(|o| o.truncated.iter().any(|&x| x)), "episodes must end in the test");
    }
}

#[test]
fn bad_ranges_and_actions_are_refused_and_change_nothing() {
    let t = task(short());
    let spec = t.spec().clone();
    let (od, nt) = (spec.obs_dim(), spec.n_terms());
    let mut e = engine(&t, N, 1, AutoresetMode::NextStep);
    let mut obs = vec![0.0; N * od];
    e.reset(Seeds::Base(1), None, &mut obs).unwrap();
    let before = e.episode_steps().to_vec();
    for envs in [4..16, 0..12, 8..8, 40..48, 16..45] {
        let n = envs.len();
        let mut out = Outputs::new(n, od, nt);
        let err = e.step_envs(envs.clone(), &vec![0.0; n], out.buffers()).unwrap_err();
        assert!(matches!(err, BatchError::EnvRange { .. }), "{envs:?}: {err}");
        assert!(err.to_string().contains(&format!("{}..{}", envs.start, envs.end)), "{err}");
    }
    // Wrong action count, NaN (naming the global env), short buffers.
    let mut out = Outputs::new(8, od, nt);
    assert!(matches!(e.step_envs(8..16, &[0.0; 7], out.buffers()), Err(BatchError::ActionShape { .. })));
    let mut a = [0.0f32; 8];
    a[3] = f32::NAN;
    let err = e.step_envs(8..16, &a, out.buffers()).unwrap_err();
    assert!(matches!(err, BatchError::NonFiniteAction { env: 11, component: 0, .. }), "{err}");
    assert_eq!(check_step_actions(N, 1, NonFiniteAction::Error, 8..16, &a).unwrap_err().to_string(), err.to_string());
    assert!(check_step_actions(N, 1, NonFiniteAction::Zero, 8..16, &a).is_ok());
    let mut obs_short = vec![0.0; 7 * od];
    let (mut r, mut te, mut tr) = (vec![0.0; 8], vec![false; 8], vec![false; 8]);
    let bufs = StepBuffers::new(&mut obs_short, &mut r, &mut te, &mut tr);
    assert!(matches!(e.step_envs(8..16, &[0.0; 8], bufs), Err(BatchError::BufferShape { name: "obs", .. })));
    assert_eq!(e.episode_steps(), &before[..], "refused calls stepped nothing");
    // A good range steps its envs alone.
    e.step_envs(8..16, &[0.0; 8], out.buffers()).unwrap();
    let steps = e.episode_steps();
    assert!(steps[8..16].iter().all(|&s| s == 1) && steps[..8].iter().chain(&steps[16..]).all(|&s| s == 0));
}
