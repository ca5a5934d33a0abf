//! The checks every request passes before it runs (`carpool_shm::check`): order, fields, sizes.
use carpool_shm::check::*;
use carpool_shm::protocol::*;

const N: usize = 5;
const S: u64 = 0xabc;

fn expect() -> Expect {
    Expect { num_envs: N, action_dim: 1, session: Some(S) }
}

fn hdr(command: Command, flags: u32) -> RequestHeader {
    RequestHeader {
        magic: MAGIC,
        version: PROTOCOL_VERSION,
        command: command as u32,
        flags,
        seq: 1,
        num_envs: N as u64,
        seed: 0,
        n_values: 0,
        session: S,
        first_env: 0,
        env_count: 0,
    }
}

fn reject(r: Result<Command, Reject>) -> (Status, String) {
    match r {
        Err(Reject(s, m)) => (s, m),
        Ok(c) => panic!("accepted as {c:?}"),
    }
}

fn one_block() -> Vec<u8> {
    vec![0; ALIGN]
}

fn reset_payload(mask: &[u8]) -> Vec<u8> {
    let rl = ResetLayout::new(N);
    let mut p = vec![0u8; rl.total_bytes];
    p[rl.mask..rl.mask + N].copy_from_slice(mask);
    p
}

#[test]
fn well_formed_requests_pass() {
    let e = expect();
    for c in [Command::GetSpec, Command::GetParams, Command::Close] {
        assert_eq!(check(&hdr(c, 0), &one_block(), &e), Ok(c));
    }
    let mut h = hdr(Command::Step, 0);
    h.n_values = N as u64;
    assert_eq!(check(&h, &vec![0; step_request_bytes(N, 1)], &e), Ok(Command::Step));
    let mut h = hdr(Command::Reset, FLAG_SEED);
    h.seed = 9;
    assert_eq!(check(&h, &one_block(), &e), Ok(Command::Reset));
    let h = hdr(Command::Reset, FLAG_MASK | FLAG_PER_ENV_SEEDS);
    assert_eq!(check(&h, &reset_payload(&[0, 1, 0, 0, 1]), &e), Ok(Command::Reset));
    // get-spec opens a session: any nonzero id, and num_envs 0 means any N.
    let mut h = hdr(Command::GetSpec, 0);
    h.session = 77;
    h.num_envs = 0;
    assert_eq!(check(&h, &one_block(), &Expect { session: None, ..e }), Ok(Command::GetSpec));
}

#[test]
fn flags_on_commands_without_flags_are_named() {
    let e = expect();
    let (s, m) = reject(check(&hdr(Command::GetParams, FLAG_MASK), &one_block(), &e));
    assert_eq!(s, Status::BadRequest);
    assert!(m.contains("get-params takes no flags") && m.contains("FLAG_MASK"), "{m}");
    let mut h = hdr(Command::Step, FLAG_SEED | 0x40);
    h.n_values = N as u64;
    let (_, m) = reject(check(&h, &vec![0; step_request_bytes(N, 1)], &e));
    assert!(m.contains("FLAG_SEED") && m.contains("unknown bits 0x40"), "{m}");
    let (_, m) = reject(check(&hdr(Command::Reset, 0x100), &one_block(), &e));
    assert!(m.contains("reset does not take flags 0x100"), "{m}");
    let (_, m) = reject(check(&hdr(Command::Reset, FLAG_SEED | FLAG_PER_ENV_SEEDS), &reset_payload(&[1; N]), &e));
    assert!(m.contains("both"), "{m}");
}

#[test]
fn unused_fields_must_be_zero() {
    let e = expect();
    let mut h = hdr(Command::Reset, 0);
    h.seed = 3;
    assert!(reject(check(&h, &one_block(), &e)).1.contains("seed = 3 without FLAG_SEED"));
    let mut h = hdr(Command::GetSpec, 0);
    h.n_values = 4;
    assert!(reject(check(&h, &one_block(), &e)).1.contains("n_values = 4"));
    let mut h = hdr(Command::Close, 0);
    h.env_count = 1;
    assert!(reject(check(&h, &one_block(), &e)).1.contains("first_env = 0, env_count = 1"));
    let mut h = hdr(Command::Step, 0);
    h.n_values = N as u64;
    h.first_env = 8;
    assert!(reject(check(&h, &vec![0; step_request_bytes(N, 1)], &e)).1.contains("only a step-envs"));
}

fn step_envs(first_env: u32, env_count: u32, n_values: u64) -> RequestHeader {
    RequestHeader { first_env, env_count, n_values, num_envs: 20, ..hdr(Command::StepEnvs, 0) }
}

#[test]
fn step_envs_takes_block_aligned_ranges_with_their_rows_of_actions() {
    let e = Expect { num_envs: 20, ..expect() };
    let rows = |k: usize| vec![0u8; step_request_bytes(k, 1)];
    for (first, count) in [(0, 8), (8, 8), (16, 4), (0, 20), (8, 12)] {
        let h = step_envs(first, count, u64::from(count));
        assert_eq!(check(&h, &rows(count as usize), &e), Ok(Command::StepEnvs), "{first}+{count}");
        assert_eq!(step_range(&h), first as usize..(first + count) as usize);
    }
    // Empty, past N, not on a block, ending inside a block short of N.
    for (first, count, why) in [
        (0, 0, "range 0..0 of an engine of 20 envs must be a non-empty range"),
        (16, 8, "range 16..24"),
        (4, 8, "must start at a multiple of 8"),
        (0, 12, "range 0..12"),
        (u32::MAX, 2, "non-empty range within"),
    ] {
        let (s, m) = reject(check(&step_envs(first, count, u64::from(count)), &rows(count as usize), &e));
        assert_eq!(s, Status::BadRequest, "{m}");
        assert!(m.starts_with("step-envs: env range") && m.contains(why), "{m}");
    }
    // n_values and the payload follow the range, not N.
    let (_, m) = reject(check(&step_envs(8, 8, 20), &rows(20), &e));
    assert!(m.contains("carries 20 action values; env range 8..16 needs") && m.contains("= 8"), "{m}");
    let (_, m) = reject(check(&step_envs(0, 20, 20), &rows(8), &e));
    assert!(m.contains("undersized step-envs request"), "{m}");
}

#[test]
fn all_zero_mask_is_invalid_input_like_in_process() {
    let (s, m) = reject(check(&hdr(Command::Reset, FLAG_MASK), &reset_payload(&[0; N]), &expect()));
    assert_eq!(s, Status::InvalidInput);
    assert!(m.contains("at least one true"), "{m}");
    let (s, m) = reject(check(&hdr(Command::Reset, FLAG_MASK), &reset_payload(&[0, 0, 2, 0, 0]), &expect()));
    assert_eq!(s, Status::BadRequest);
    assert!(m.contains("entry 2 is 2"), "{m}");
}

#[test]
fn sessions_are_checked_before_the_rest() {
    let e = expect();
    let mut h = hdr(Command::Step, FLAG_MASK);
    h.session = S + 1;
    let (s, m) = reject(check(&h, &[], &e));
    assert_eq!(s, Status::SessionMismatch);
    assert!(m.contains("session 0xabd") && m.contains("current one is 0xabc"), "{m}");
    let (s, m) = reject(check(&hdr(Command::Close, 0), &one_block(), &Expect { session: None, ..e }));
    assert_eq!(s, Status::SessionMismatch);
    assert!(m.contains("none is open"), "{m}");
    let mut h = hdr(Command::GetSpec, 0);
    h.session = 0;
    let (s, m) = reject(check(&h, &one_block(), &e));
    assert_eq!(s, Status::BadRequest);
    assert!(m.contains("session id 0"), "{m}");
}

#[test]
fn version_first_then_command_then_sizes() {
    let e = expect();
    let mut h = hdr(Command::Step, 0);
    h.version = 1;
    assert_eq!(reject(check(&h, &[], &e)).0, Status::VersionMismatch);
    let h = RequestHeader { command: 99, ..hdr(Command::Step, 0) };
    assert!(reject(check(&h, &[], &e)).1.contains("unknown command 99"));
    let (_, m) = reject(check(&hdr(Command::GetSpec, 0), &[], &e));
    assert!(m.contains("undersized get-spec request: payload of 0 blocks"), "{m}");
    let mut h = hdr(Command::Step, 0);
    h.n_values = N as u64;
    h.num_envs = 4;
    assert!(reject(check(&h, &one_block(), &e)).1.contains("num_envs = 4"));
}
