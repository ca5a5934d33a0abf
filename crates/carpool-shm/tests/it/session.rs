//! Sessions, queued requests and strict fields over shared memory: no
//! client gets another's reply, every request read gets exactly one reply.

use std::time::Duration;

use crate::common::{Connected, Proc, bits, connected, opts, remote, unique};
use carpool_batch::{AutoresetMode, Seeds};
use carpool_shm::protocol::*;
use carpool_shm::{Client, ShmError};

/// The in-process engine the tool's server runs, next_step mode.
fn reference(n: usize) -> carpool_batch::Engine<carpool_env::LaneKeeping> {
    crate::common::reference(n, AutoresetMode::NextStep)
}

fn step_header(c: &mut Client, flags: u32) -> RequestHeader {
    let mut h = c.header(Command::Step, flags);
    h.n_values = (c.num_envs() * c.info().action_dim()) as u64;
    h
}

fn zero_actions(c: &Client) -> Vec<u8> {
    vec![0u8; c.num_envs() * c.info().action_dim() * 4]
}

#[test]
fn a_client_leaving_with_slow_steps_queued_never_disturbs_the_next() {
    // Large N: each step takes long enough that the next client subscribes while the
    // leaver's steps are still being answered. Protocol 1 matched replies by seq alone,
    // and every client counts from 1: the leaver's step 1 could answer the next get-spec.
    let n = 65536;
    let service = unique("leaver");
    let _server = Proc::server(&service, n, "next_step");
    let mut e = reference(n);
    let mut want = vec![0.0f32; n * e.spec().obs_dim()];
    e.reset(Seeds::Base(5), None, &mut want).unwrap();
    for round in 0..5 {
        let mut leaver = Client::connect(&service, opts()).unwrap();
        let acts = zero_actions(&leaver);
        for seq in 1..=2 {
            let mut h = step_header(&mut leaver, 0);
            h.seq = seq;
            leaver.raw_send(h, &acts).unwrap();
        }
        leaver.leave();
        let mut next = Client::connect(&service, opts()).unwrap_or_else(|e| panic!("round {round}: {e}"));
        assert_eq!(next.num_envs(), n, "round {round}");
        assert_eq!(next.info().layout, next.info().step_layout().to_json());
        let obs = next.reset(Seeds::Base(5), None).unwrap();
        assert_eq!(bits(obs), bits(&want), "round {round}: reset after a leaver");
        next.step(&vec![0.0; n]).unwrap();
        next.close().unwrap();
    }
}

#[test]
fn requests_of_another_session_change_nothing() {
    let n = 8;
    let Connected { service, server: _server, client: mut c, reference: mut e, mut obs } = connected("session", n, 2);
    let me = c.session();
    // A step of another session: refused, the engine untouched.
    let mut h = step_header(&mut c, 0);
    h.session = me ^ 0x5555;
    let (s, m) = remote(c.raw_request(h, &zero_actions(&c)));
    assert_eq!(s, Status::SessionMismatch);
    assert!(m.contains(&format!("{:#x}", me ^ 0x5555)) && m.contains(&format!("{me:#x}")), "{m}");
    // A get-spec of another session opens it; this client's next step is refused.
    let mut h = c.header(Command::GetSpec, 0);
    h.session = 77;
    let (rh, _) = c.raw_request(h, &[]).unwrap();
    assert_eq!((rh.session, rh.status), (77, Status::Ok as u32));
    match c.step(&[0.0; 8]) {
        Err(ShmError::Remote { status: Status::SessionMismatch, message, .. }) => {
            assert!(message.contains("current one is 0x4d"), "{message}")
        }
        other => panic!("expected session-mismatch, got {other:?}"),
    }
    // Its own get-spec takes the session back, as a new session: un-reset, as a new
    // in-process env (a step is refused until a reset of every env); then the state is
    // the reference's.
    let h = c.header(Command::GetSpec, 0);
    c.raw_request(h, &[]).unwrap();
    match c.step(&[0.0; 8]) {
        Err(ShmError::Remote { status: Status::NotReset, message, .. }) => {
            assert!(message.contains("reset()"), "{message}")
        }
        other => panic!("expected not-reset, got {other:?}"),
    }
    c.reset(Seeds::Base(2), None).unwrap();
    e.reset(Seeds::Base(2), None, &mut obs).unwrap();
    let mut a = vec![0.0f32; n];
    let (mut rew, mut te, mut tr) = (vec![0.0f32; n], vec![false; n], vec![false; n]);
    for t in 0..3 {
        a.iter_mut().enumerate().for_each(|(i, v)| *v = 0.1 * ((i + t) % 3) as f32 - 0.1);
        let out = carpool_batch::StepBuffers {
            obs: &mut obs,
            reward: &mut rew,
            terminated: &mut te,
            truncated: &mut tr,
            terms: None,
            status: None,
            final_obs: None,
        };
        e.step(&a, out).unwrap();
        assert_eq!(bits(c.step(&a).unwrap().obs), bits(&obs), "step {t}");
    }
    c.close().unwrap();
    drop(c);
    // After a close, that session is gone: a request in its name is refused.
    let mut c2 = Client::connect(&service, opts()).unwrap();
    let mut h = step_header(&mut c2, 0);
    h.session = me;
    let (s, m) = remote(c2.raw_request(h, &zero_actions(&c2)));
    assert_eq!(s, Status::SessionMismatch, "{m}");
}

#[test]
fn queued_requests_are_answered_in_order() {
    let n = 16;
    let service = unique("queued");
    let _server = Proc::server(&service, n, "next_step");
    let mut c = Client::connect(&service, opts()).unwrap();
    c.reset(Seeds::Base(0), None).unwrap();
    for _ in 0..5 {
        // MAX_IN_FLIGHT requests without waiting: every one is delivered and answered.
        let step = step_header(&mut c, 0);
        let params = c.header(Command::GetParams, 0);
        c.raw_send(step, &zero_actions(&c)).unwrap();
        c.raw_send(params, &[]).unwrap();
        let mut got = vec![];
        while got.len() < 2 {
            let (rh, _) = c.raw_receive(Duration::from_secs(10)).unwrap().expect("a reply within 10 s");
            got.push((rh.session, rh.seq, rh.command, rh.status));
        }
        let me = c.session();
        assert_eq!(
            got,
            vec![
                (me, step.seq, Command::Step as u32, Status::Ok as u32),
                (me, params.seq, Command::GetParams as u32, Status::Ok as u32)
            ]
        );
        assert!(c.raw_receive(Duration::from_millis(50)).unwrap().is_none(), "exactly one reply each");
    }
    c.step(&vec![0.0; n]).unwrap();
}

#[test]
fn flags_and_fields_a_command_does_not_use_are_rejected() {
    let n = 8;
    let Connected { server: _server, client: mut c, reference: mut e, mut obs, .. } = connected("flags", n, 4);
    let acts = zero_actions(&c);
    let h = step_header(&mut c, FLAG_MASK);
    let (s, m) = remote(c.raw_request(h, &acts));
    assert_eq!(s, Status::BadRequest);
    assert!(m.contains("step takes no flags") && m.contains("FLAG_MASK"), "{m}");
    let h = c.header(Command::GetParams, 0x20);
    let (s, m) = remote(c.raw_request(h, &[]));
    assert_eq!(s, Status::BadRequest);
    assert!(m.contains("get-params takes no flags") && m.contains("unknown bits 0x20"), "{m}");
    let mut h = c.header(Command::Close, 0);
    h.seed = 12;
    let (_, m) = remote(c.raw_request(h, &[]));
    assert!(m.contains("seed = 12"), "{m}");
    // An all-zero mask: invalid input, as in process (nothing reset).
    let rl = ResetLayout::new(n);
    let h = c.header(Command::Reset, FLAG_MASK | FLAG_SEED);
    match c.raw_request(RequestHeader { seed: 99, ..h }, &vec![0u8; rl.total_bytes]) {
        Err(ShmError::Remote { status: Status::InvalidInput, message, .. }) => {
            assert!(message.contains("at least one true"), "{message}")
        }
        other => panic!("expected invalid-input, got {other:?}"),
    }
    match c.reset(Seeds::Base(99), Some(&[false; 8])) {
        Err(ShmError::Remote { status: Status::InvalidInput, .. }) => {}
        other => panic!("expected invalid-input, got {other:?}"),
    }
    // A request of the previous version: a clear version error (the reply is still
    // attributed).
    let mut h = c.header(Command::GetSpec, 0);
    h.version = PROTOCOL_VERSION - 1;
    let (s, m) = remote(c.raw_request(h, &[]));
    assert_eq!(s, Status::VersionMismatch);
    let (old, new) = (format!("protocol version {}", PROTOCOL_VERSION - 1), format!("version {PROTOCOL_VERSION}"));
    assert!(m.contains(&old) && m.contains(&new), "{m}");
    // Nothing changed.
    let a = vec![0.05f32; n];
    let (mut rew, mut te, mut tr) = (vec![0.0f32; n], vec![false; n], vec![false; n]);
    let out = carpool_batch::StepBuffers {
        obs: &mut obs,
        reward: &mut rew,
        terminated: &mut te,
        truncated: &mut tr,
        terms: None,
        status: None,
        final_obs: None,
    };
    e.step(&a, out).unwrap();
    assert_eq!(bits(c.step(&a).unwrap().obs), bits(&obs));
    assert_eq!(c.dropped_replies(), 0);
}
