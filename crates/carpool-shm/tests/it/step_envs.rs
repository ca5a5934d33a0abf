//! Step-envs over shared memory: ranges of envs stepped alone, two requests in flight,
//! give the bits of whole-batch steps in process; bad ranges and misuse are refused and
//! change nothing.

use crate::common::{Connected, Proc, actions, bits, connected, opts, reference, unique};
use carpool_batch::{AutoresetMode, Engine, Seeds, StepBuffers};
use carpool_env::LaneKeeping;
use carpool_shm::protocol::*;
use carpool_shm::{Client, ShmError};

/// Whole-batch outputs of one reference step.
struct Outputs {
    obs: Vec<f32>,
    reward: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    terms: Vec<f32>,
    status: Vec<u8>,
    final_obs: Vec<f32>,
}

fn step_reference(e: &mut Engine<LaneKeeping>, a: &[f32], same_step: bool) -> Outputs {
    let n = e.num_envs();
    let (od, nt) = (e.spec().obs_dim(), e.spec().n_terms());
    let mut o = Outputs {
        obs: vec![0.0; n * od],
        reward: vec![0.0; n],
        terminated: vec![false; n],
        truncated: vec![false; n],
        terms: vec![0.0; n * nt],
        status: vec![0; n],
        final_obs: vec![0.0; n * od],
    };
    e.step(
        a,
        StepBuffers {
            obs: &mut o.obs,
            reward: &mut o.reward,
            terminated: &mut o.terminated,
            truncated: &mut o.truncated,
            terms: Some(&mut o.terms),
            status: Some(&mut o.status),
            final_obs: same_step.then_some(&mut o.final_obs[..]),
        },
    )
    .unwrap();
    o
}

/// Receives the oldest step-envs reply and checks its rows against `want`; the number
/// of envs that ended in it.
fn recv_and_check(c: &mut Client, want: &Outputs, od: usize, nt: usize, same_step: bool, t: usize) -> usize {
    let (envs, v) = c.recv_step_envs().unwrap();
    let (a, b) = (envs.start, envs.end);
    assert_eq!(bits(v.obs), bits(&want.obs[a * od..b * od]), "obs of {envs:?} at step {t}");
    assert_eq!(bits(v.reward), bits(&want.reward[a..b]), "reward of {envs:?} at step {t}");
    assert_eq!(v.terminated, &want.terminated[a..b]);
    assert_eq!(v.truncated, &want.truncated[a..b]);
    assert_eq!(bits(v.terms), bits(&want.terms[a * nt..b * nt]));
    assert_eq!(v.status, &want.status[a..b]);
    let mut ended = 0;
    for i in a..b {
        if want.terminated[i] || want.truncated[i] {
            ended += 1;
            if same_step {
                let f = v.final_obs.expect("final obs in same_step");
                let k = i - a;
                assert_eq!(bits(&f[k * od..(k + 1) * od]), bits(&want.final_obs[i * od..(i + 1) * od]));
            }
        }
    }
    assert_eq!(v.final_obs.is_some(), same_step);
    ended
}

fn ranges_in_flight_give_whole_step_bits(mode: &str, arm: AutoresetMode) {
    // 37 envs: two whole-block groups and one that ends at N inside a block.
    let n = 37;
    let groups = [0..16, 16..24, 24..37];
    let same_step = arm == AutoresetMode::SameStep;
    let service = unique(&format!("step-envs-{mode}"));
    let _server = Proc::server(&service, n, mode);
    let mut c = Client::connect(&service, opts()).unwrap();
    let mut e = reference(n, arm);
    let (od, nt) = (e.spec().obs_dim(), e.spec().n_terms());
    let mut obs = vec![0.0f32; n * od];
    e.reset(Seeds::Base(11), None, &mut obs).unwrap();
    assert_eq!(bits(c.reset(Seeds::Base(11), None).unwrap()), bits(&obs));
    let mut ended = 0;
    for t in 0..120 {
        let a = actions(n, t);
        let want = step_reference(&mut e, &a, same_step);
        // The groups in a rotating order, two in flight: send, send, recv, send, recv, recv.
        let order: Vec<_> = (0..3).map(|k| groups[(t + k) % 3].clone()).collect();
        let rows = |r: &std::ops::Range<usize>| &a[r.start..r.end];
        c.send_step_envs(order[0].start, rows(&order[0])).unwrap();
        c.send_step_envs(order[1].start, rows(&order[1])).unwrap();
        assert_eq!(c.step_envs_in_flight(), 2);
        ended += recv_and_check(&mut c, &want, od, nt, same_step, t);
        c.send_step_envs(order[2].start, rows(&order[2])).unwrap();
        ended += recv_and_check(&mut c, &want, od, nt, same_step, t);
        ended += recv_and_check(&mut c, &want, od, nt, same_step, t);
        assert_eq!(c.step_envs_in_flight(), 0);
    }
    assert!(ended > 0, "episodes must end within 120 steps (max 50)");
    // A whole-batch step afterwards continues the same trajectories.
    let a = actions(n, 500);
    let want = step_reference(&mut e, &a, same_step);
    assert_eq!(bits(c.step(&a).unwrap().obs), bits(&want.obs));
    // One range alone, synchronously.
    let a = actions(n, 501);
    let want = step_reference(&mut e, &a, same_step);
    for g in &groups {
        let v = c.step_envs(g.start, &a[g.clone()]).unwrap();
        assert_eq!(bits(v.reward), bits(&want.reward[g.clone()]));
    }
    c.close().unwrap();
}

#[test]
fn ranges_in_flight_give_whole_step_bits_next_step() {
    ranges_in_flight_give_whole_step_bits("next_step", AutoresetMode::NextStep);
}

#[test]
fn ranges_in_flight_give_whole_step_bits_same_step() {
    ranges_in_flight_give_whole_step_bits("same_step", AutoresetMode::SameStep);
}

#[test]
fn bad_ranges_and_misuse_are_refused_and_change_nothing() {
    let n = 24;
    let Connected { server: _server, client: mut c, reference: mut e, .. } = connected("step-envs-bad", n, 3);
    let od = e.spec().obs_dim();

    // Refused by the client, nothing sent: not on a block, past N, empty, ragged.
    for (first, count, why) in [(4, 8, "multiple of 8"), (16, 16, "within"), (8, 0, "positive whole number")] {
        let err = c.send_step_envs(first, &vec![0.0; count]).unwrap_err();
        assert!(err.to_string().contains(why), "{first}+{count}: {err}");
    }
    assert_eq!(c.step_envs_in_flight(), 0);
    // Refused by the server (a raw request past the client's checks): bad-request, named.
    let mut h = c.header(Command::StepEnvs, 0);
    (h.first_env, h.env_count, h.n_values) = (8, 4, 4);
    let err = c.raw_request(h, &[0u8; 16]).unwrap_err();
    assert!(
        matches!(&err, ShmError::Remote { status: Status::BadRequest, message, .. }
            if message.contains("env range 8..12 of an engine of 24 envs")),
        "{err}"
    );
    let mut h = c.header(Command::StepEnvs, 0);
    (h.first_env, h.env_count, h.n_values) = (8, 8, 24);
    let err = c.raw_request(h, &[0u8; 96]).unwrap_err();
    assert!(matches!(&err, ShmError::Remote { message, .. } if message.contains("carries 24 action values")), "{err}");

    // More than two outstanding, and another request meanwhile: the replies in the way
    // are received into copies first and handed out in order (docs/shm-protocol.md §8).
    let zeros = vec![0.0f32; 8];
    let seqs: Vec<u64> = (0..3).map(|g| c.send_step_envs(8 * g, &zeros).unwrap()).collect();
    assert_eq!(c.step_envs_in_flight(), 3);
    assert_eq!(c.next_step_envs_seq(), Some(seqs[0]));
    let params = c.params().unwrap();
    assert_eq!(params.len(), n * c.info().param_names.len());
    let a = vec![0.0f32; n];
    let want = step_reference(&mut e, &a, false);
    for g in 0..3 {
        let (envs, v) = c.recv_step_envs().unwrap();
        assert_eq!(envs, 8 * g..8 * g + 8);
        assert_eq!(bits(v.obs), bits(&want.obs[envs.start * od..envs.end * od]), "group {g}");
    }
    let err = c.recv_step_envs().unwrap_err();
    assert!(matches!(&err, ShmError::Protocol(m) if m.contains("no step-envs request in flight")), "{err}");

    // A NaN action: the client refuses it by the engine's rule (nothing sent), and the
    // server refuses one sent raw (the engine's message, naming the env), stepping nothing.
    let mut bad = vec![0.1f32; 8];
    bad[3] = f32::NAN;
    let err = c.send_step_envs(8, &bad).unwrap_err();
    assert!(matches!(&err, ShmError::Rejected(carpool_batch::BatchError::NonFiniteAction { env: 11, .. })), "{err}");
    assert_eq!(c.step_envs_in_flight(), 0);
    let mut h = c.header(Command::StepEnvs, 0);
    (h.first_env, h.env_count, h.n_values) = (8, 8, 8);
    let raw: Vec<u8> = bad.iter().flat_map(|v| v.to_le_bytes()).collect();
    let err = c.raw_request(h, &raw).unwrap_err();
    assert!(
        matches!(&err, ShmError::Remote { status: Status::InvalidInput, message, .. } if message.contains("env 11")),
        "{err}"
    );
    let v = c.step_envs(0, &zeros).unwrap();
    let want = step_reference(&mut e, &a, false);
    assert_eq!(bits(v.obs), bits(&want.obs[..8 * od]));
    // Envs 8..24 were not stepped by the rejected request: stepping them now matches the
    // reference, whose envs 8..24 took the one step above.
    let v = c.step_envs(8, &[0.0; 16]).unwrap();
    assert_eq!(bits(v.obs), bits(&want.obs[8 * od..]));
    c.close().unwrap();
}
