//! Server and Rust client over shared memory: bits, bad input, faults.
//! Each test uses its own service name and kills its processes on drop.

use std::time::{Duration, Instant};

use crate::common::{Connected, Proc, actions, bits, connected, opts, reference, remote, unique};
use carpool_batch::{AutoresetMode, Seeds, StepBuffers};
use carpool_shm::protocol::*;
use carpool_shm::{Client, ConnectOptions, ShmError};

#[test]
fn layout_is_aligned_and_disjoint() {
    for &(n, od, nt, fin) in &[(1, 10, 5, false), (37, 10, 5, true), (4096, 13, 4, true), (65536, 10, 5, false)] {
        let l = StepLayout::new(n, od, nt, fin);
        let mut regions = vec![
            (l.obs, n * od * 4),
            (l.reward, n * 4),
            (l.terminated, n),
            (l.truncated, n),
            (l.terms, n * nt * 4),
            (l.status, n),
        ];
        if let Some(f) = l.final_obs {
            regions.push((f, n * od * 4));
        }
        for (i, &(o, len)) in regions.iter().enumerate() {
            assert_eq!(o % 64, 0, "region {i} at {o}");
            assert!(o + len <= l.total_bytes);
            for &(o2, len2) in &regions[i + 1..] {
                assert!(o + len <= o2 || o2 + len2 <= o, "overlap");
            }
        }
        assert_eq!(l.total_bytes % 64, 0);
        assert_eq!(fin, l.final_obs.is_some());
    }
    assert_eq!(std::mem::size_of::<RequestHeader>(), 64);
    assert_eq!(std::mem::size_of::<ResponseHeader>(), 72);
    assert_eq!(std::mem::align_of::<Block64>(), 64);
}

fn same_bits(mode: &str, arm: AutoresetMode) {
    let n = 37;
    let service = unique(&format!("bits-{mode}"));
    let _server = Proc::server(&service, n, mode);
    let mut c = Client::connect(&service, opts()).unwrap();
    assert_eq!(c.num_envs(), n);
    assert_eq!(c.info().autoreset, mode);
    let mut e = reference(n, arm);
    let (od, nt) = (e.spec().obs_dim(), e.spec().n_terms());
    assert_eq!(c.info().obs_names, e.spec().obs_names);
    let mut obs = vec![0.0f32; n * od];
    e.reset(Seeds::Base(7), None, &mut obs).unwrap();
    assert_eq!(bits(c.reset(Seeds::Base(7), None).unwrap()), bits(&obs));
    let (mut rew, mut term, mut trunc) = (vec![0.0f32; n], vec![false; n], vec![false; n]);
    let (mut terms, mut status, mut fin) = (vec![0.0f32; n * nt], vec![0u8; n], vec![0.0f32; n * od]);
    let mut ended = 0;
    for t in 0..120 {
        let a = actions(n, t);
        e.step(
            &a,
            StepBuffers {
                obs: &mut obs,
                reward: &mut rew,
                terminated: &mut term,
                truncated: &mut trunc,
                terms: Some(&mut terms),
                status: Some(&mut status),
                final_obs: (arm == AutoresetMode::SameStep).then_some(&mut fin[..]),
            },
        )
        .unwrap();
        let v = c.step(&a).unwrap();
        assert_eq!(bits(v.obs), bits(&obs), "obs at step {t}");
        assert_eq!(bits(v.reward), bits(&rew), "reward at step {t}");
        assert_eq!(v.terminated, &term[..]);
        assert_eq!(v.truncated, &trunc[..]);
        assert_eq!(bits(v.terms), bits(&terms));
        assert_eq!(v.status, &status[..]);
        if arm == AutoresetMode::SameStep {
            let f = v.final_obs.expect("final obs in same_step");
            for i in 0..n {
                if term[i] || trunc[i] {
                    ended += 1;
                    assert_eq!(bits(&f[i * od..(i + 1) * od]), bits(&fin[i * od..(i + 1) * od]));
                }
            }
        } else {
            assert!(v.final_obs.is_none());
            ended += term.iter().chain(&trunc).filter(|&&x| x).count();
        }
    }
    assert!(ended > 0, "episodes must end within 120 steps (max 50)");
    // Params and a masked reset with per-env seeds.
    let np = c.info().param_names.len();
    let mut p = vec![0.0f64; n * np];
    e.params(&mut p).unwrap();
    assert_eq!(c.params().unwrap(), p);
    let mask: Vec<bool> = (0..n).map(|i| i % 3 == 0).collect();
    let seeds: Vec<u64> = (0..n as u64).map(|i| 1000 + i).collect();
    e.reset(Seeds::PerEnv(&seeds), Some(&mask), &mut obs).unwrap();
    let got = c.reset(Seeds::PerEnv(&seeds), Some(&mask)).unwrap().to_vec();
    for i in (0..n).filter(|&i| mask[i]) {
        assert_eq!(bits(&got[i * od..(i + 1) * od]), bits(&obs[i * od..(i + 1) * od]));
    }
    let a = actions(n, 999);
    e.step(
        &a,
        StepBuffers {
            obs: &mut obs,
            reward: &mut rew,
            terminated: &mut term,
            truncated: &mut trunc,
            terms: None,
            status: None,
            final_obs: (arm == AutoresetMode::SameStep).then_some(&mut fin[..]),
        },
    )
    .unwrap();
    assert_eq!(bits(c.step(&a).unwrap().obs), bits(&obs));
    c.close().unwrap();
}

#[test]
fn same_seed_same_bits_next_step() {
    same_bits("next_step", AutoresetMode::NextStep);
}

#[test]
fn same_seed_same_bits_same_step() {
    same_bits("same_step", AutoresetMode::SameStep);
}

#[test]
fn bad_input_gets_error_replies_and_changes_nothing() {
    let n = 8;
    let Connected { server: _server, client: mut c, reference: mut e, mut obs, .. } = connected("bad", n, 3);

    let good_actions: Vec<u8> = actions(n, 0).iter().flat_map(|a| a.to_le_bytes()).collect();
    // Wrong protocol version.
    let mut h = c.header(Command::Step, 0);
    h.version = 99;
    h.n_values = n as u64;
    let (s, m) = remote(c.raw_request(h, &good_actions));
    assert_eq!(s, Status::VersionMismatch);
    assert!(m.contains("99"), "{m}");
    // Wrong N.
    let mut h = c.header(Command::Step, 0);
    h.num_envs = 9;
    h.n_values = 9;
    let (s, m) = remote(c.raw_request(h, &good_actions));
    assert_eq!(s, Status::BadRequest);
    assert!(m.contains("num_envs = 9") && m.contains("num_envs = 8"), "{m}");
    // Oversized payload.
    let mut h = c.header(Command::Step, 0);
    h.n_values = n as u64;
    let (s, m) = remote(c.raw_request(h, &vec![0u8; 64 * 100]));
    assert_eq!(s, Status::BadRequest);
    assert!(m.contains("oversized"), "{m}");
    // Wrong action count in the header.
    let mut h = c.header(Command::Step, 0);
    h.n_values = 3;
    let (s, m) = remote(c.raw_request(h, &good_actions));
    assert_eq!(s, Status::BadRequest);
    assert!(m.contains("3 action values"), "{m}");
    // Unknown command.
    let h = RequestHeader { command: 77, ..c.header(Command::Step, 0) };
    let (s, m) = remote(c.raw_request(h, &[]));
    assert_eq!(s, Status::BadRequest);
    assert!(m.contains("unknown command 77"), "{m}");
    // Bad mask byte.
    let rl = ResetLayout::new(n);
    let mut p = vec![0u8; rl.total_bytes];
    p[rl.mask + 2] = 7;
    let h = c.header(Command::Reset, FLAG_MASK);
    let (s, m) = remote(c.raw_request(h, &p));
    assert_eq!(s, Status::BadRequest);
    assert!(m.contains("entry 2 is 7"), "{m}");
    // Non-finite action: the client refuses it by the engine's rule before sending, and
    // the server refuses one sent raw; both with the engine's message (env and value).
    let mut a = actions(n, 0);
    a[5] = f32::NAN;
    match c.step(&a) {
        Err(e @ ShmError::Rejected(carpool_batch::BatchError::NonFiniteAction { env: 5, .. })) => {
            assert!(e.to_string().contains("NaN") && e.to_string().contains("env 5"), "{e}")
        }
        other => panic!("expected the client's refusal, got {other:?}"),
    }
    let mut h = c.header(Command::Step, 0);
    h.n_values = n as u64;
    let nan_actions: Vec<u8> = a.iter().flat_map(|v| v.to_le_bytes()).collect();
    let (s, m) = remote(c.raw_request(h, &nan_actions));
    assert_eq!(s, Status::InvalidInput);
    assert!(m.contains("NaN") && m.contains("env 5"), "{m}");
    // State untouched: the next steps equal the reference that saw none of the above.
    let (mut rew, mut term, mut trunc) = (vec![0.0f32; n], vec![false; n], vec![false; n]);
    for t in 0..5 {
        let a = actions(n, t);
        e.step(
            &a,
            StepBuffers {
                obs: &mut obs,
                reward: &mut rew,
                terminated: &mut term,
                truncated: &mut trunc,
                terms: None,
                status: None,
                final_obs: None,
            },
        )
        .unwrap();
        let v = c.step(&a).unwrap();
        assert_eq!(bits(v.obs), bits(&obs));
        assert_eq!(bits(v.reward), bits(&rew));
    }
}

#[test]
fn second_server_and_second_client_are_refused() {
    let service = unique("busy");
    let _server = Proc::server(&service, 4, "next_step");
    let out = std::process::Command::new(crate::common::TOOL).args(["serve", &service, "4"]).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("already served"), "{err}");
    let mut c1 = Client::connect(&service, opts()).unwrap();
    match Client::connect(&service, opts()) {
        Err(ShmError::ServerBusy { .. }) => {}
        other => panic!("second client must be refused, got {other:?}"),
    }
    c1.reset(Seeds::Base(0), None).unwrap();
    c1.close().unwrap();
    drop(c1);
    // After a close the next client gets in.
    let mut c2 = Client::connect(&service, opts()).unwrap();
    c2.reset(Seeds::Base(0), None).unwrap();
}

#[test]
fn client_killed_mid_step_server_serves_the_next() {
    let service = unique("killclient");
    let _server = Proc::server(&service, 256, "next_step");
    let client = Proc::start(&["step-forever", &service], "stepping", Duration::from_secs(10));
    std::thread::sleep(Duration::from_millis(100));
    client.signal("KILL");
    drop(client);
    let t0 = Instant::now();
    let mut c = loop {
        match Client::connect(&service, opts()) {
            Ok(c) => break c,
            Err(ShmError::ServerBusy { .. }) if t0.elapsed() < Duration::from_secs(10) => {
                std::thread::sleep(Duration::from_millis(50))
            }
            Err(e) => panic!("next client: {e}"),
        }
    };
    c.reset(Seeds::Base(1), None).unwrap();
    let a = vec![0.0f32; 256];
    for _ in 0..10 {
        c.step(&a).unwrap();
    }
}

#[test]
fn server_killed_client_errors_within_timeout_and_restart_serves() {
    let service = unique("killserver");
    let server = Proc::server(&service, 16, "next_step");
    let mut c = Client::connect(&service, opts()).unwrap();
    c.reset(Seeds::Base(0), None).unwrap();
    server.signal("KILL");
    drop(server);
    let t0 = Instant::now();
    let r = c.step(&[0.0; 16]).map(|_| ());
    let waited = t0.elapsed();
    match r {
        Err(ShmError::ServerDied { .. }) => {}
        other => panic!("expected ServerDied, got {other:?}"),
    }
    assert!(waited < Duration::from_secs(5), "took {waited:?}");
    drop(c);
    // A restarted server on the same name cleans up and serves again.
    let mut server2 = Proc::server(&service, 16, "next_step");
    let mut c2 = Client::connect(&service, opts()).unwrap();
    c2.reset(Seeds::Base(0), None).unwrap();
    c2.step(&[0.0; 16]).unwrap();
    c2.close().unwrap();
    drop(c2);
    // SIGTERM: clean exit, services removed.
    server2.signal("TERM");
    assert_eq!(server2.wait_exit(Duration::from_secs(5)), Some(0));
    use iceoryx2::prelude::*;
    for name in [format!("{service}/request"), format!("{service}/response")] {
        let sn = ServiceName::new(&name).unwrap();
        let exists =
            ipc::Service::does_exist(&sn, Config::global_config(), MessagingPattern::PublishSubscribe).unwrap();
        assert!(!exists, "{name} still exists after SIGTERM");
    }
}

#[test]
fn no_server_times_out_clearly() {
    let t0 = Instant::now();
    let o = ConnectOptions { connect_timeout: Duration::from_millis(300), ..opts() };
    match Client::connect(&unique("nobody"), o) {
        Err(e @ ShmError::NoServer { .. }) => assert!(e.to_string().contains("no carpool server")),
        other => panic!("{other:?}"),
    }
    assert!(t0.elapsed() < Duration::from_secs(3));
}
