//! Checks of a request before anything runs: header, session, flags, unused fields,
//! payload size and (for a reset) the mask. A request that fails gets an error reply and
//! changes nothing; one that passes is run (the engine may still reject its values).
//!
//! The order of the checks is part of the protocol (`docs/shm-protocol.md`): version,
//! command, session id, session, flags, unused fields, N, range (step-envs), payload.

use crate::protocol::*;

/// A failed request: the status and the message of its error reply.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Reject(pub Status, pub String);

pub fn bad(msg: impl Into<String>) -> Reject {
    Reject(Status::BadRequest, msg.into())
}

/// What the server is, for the checks.
#[derive(Debug, Clone, Copy)]
pub struct Expect {
    /// N.
    pub num_envs: usize,
    /// Action length.
    pub action_dim: usize,
    /// The open session (`None` before the first get-spec and after a close).
    pub session: Option<u64>,
}

/// What a valid reset asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ResetRequest {
    /// FLAG_SEED: reset with `seed`.
    pub base_seed: bool,
    /// FLAG_PER_ENV_SEEDS: N seeds at [`ResetLayout::seeds`].
    pub per_env_seeds: bool,
    /// FLAG_MASK: N mask bytes at [`ResetLayout::mask`], each 0 or 1, at least one 1.
    pub mask: bool,
}

/// Checks `req` with its payload bytes; the command to run.
pub fn check(req: &RequestHeader, payload: &[u8], e: &Expect) -> Result<Command, Reject> {
    if req.magic != MAGIC || req.version != PROTOCOL_VERSION {
        return Err(Reject(
            Status::VersionMismatch,
            format!(
                "protocol version {} (magic {:#x}) is not this server's version {} (magic {:#x})",
                req.version, req.magic, PROTOCOL_VERSION, MAGIC
            ),
        ));
    }
    let Some(command) = Command::from_u32(req.command) else {
        return Err(bad(format!("unknown command {}", req.command)));
    };
    let name = command.name();
    if req.session == 0 {
        return Err(bad(format!(
            "{name} carries session id 0; a client picks a nonzero random session id and sends it in every request"
        )));
    }
    if command != Command::GetSpec && e.session != Some(req.session) {
        let current = e.session.map_or_else(|| "none is open".to_owned(), |s| format!("the current one is {s:#x}"));
        return Err(Reject(
            Status::SessionMismatch,
            format!("{name} of session {:#x}, but {current}; a session begins with get-spec", req.session),
        ));
    }
    let allowed = if command == Command::Reset { RESET_FLAGS } else { 0 };
    if req.flags & !allowed != 0 {
        let stray = req.flags & !allowed;
        return Err(bad(if allowed == 0 {
            format!("{name} takes no flags, got flags {:#x} ({})", req.flags, flag_names(stray))
        } else {
            format!("{name} does not take flags {stray:#x} ({})", flag_names(stray))
        }));
    }
    if req.flags & FLAG_SEED != 0 && req.flags & FLAG_PER_ENV_SEEDS != 0 {
        return Err(bad("reset carries both FLAG_SEED (one base seed) and FLAG_PER_ENV_SEEDS; give one"));
    }
    if req.seed != 0 && !(command == Command::Reset && req.flags & FLAG_SEED != 0) {
        return Err(bad(format!(
            "{name} carries seed = {} without FLAG_SEED; only a reset with FLAG_SEED takes a seed (else 0)",
            req.seed
        )));
    }
    let steps = matches!(command, Command::Step | Command::StepEnvs);
    if req.n_values != 0 && !steps {
        return Err(bad(format!("{name} carries n_values = {}; only a step or step-envs does (else 0)", req.n_values)));
    }
    if (req.first_env != 0 || req.env_count != 0) && command != Command::StepEnvs {
        return Err(bad(format!(
            "{name} carries first_env = {}, env_count = {}; only a step-envs does (else 0)",
            req.first_env, req.env_count
        )));
    }
    let n = e.num_envs;
    let n_ok = req.num_envs == n as u64 || (command == Command::GetSpec && req.num_envs == 0);
    if !n_ok {
        return Err(bad(format!("{name} is for num_envs = {}, but this server has num_envs = {n}", req.num_envs)));
    }
    match command {
        Command::GetSpec | Command::Close | Command::GetParams => expect_blocks(command, payload, 1)?,
        Command::Step => {
            let ad = e.action_dim;
            if req.n_values != (n * ad) as u64 {
                return Err(bad(format!(
                    "step carries {} action values; this server needs num_envs × action_dim = {n} × {ad} = {}",
                    req.n_values,
                    n * ad
                )));
            }
            expect_blocks(command, payload, step_request_bytes(n, ad) / ALIGN)?;
        }
        Command::StepEnvs => {
            let envs = step_range(req);
            // The engine's own rule (whole SIMD blocks), checked here so that a bad range
            // is a bad request (2), not the engine's invalid input.
            carpool_batch::check_env_range(n, &envs).map_err(|e| bad(format!("step-envs: {e}")))?;
            let (count, ad) = (envs.len(), e.action_dim);
            if req.n_values != (count * ad) as u64 {
                return Err(bad(format!(
                    "step-envs carries {} action values; env range {}..{} needs env_count × action_dim = {count} × {ad} = {}",
                    req.n_values,
                    envs.start,
                    envs.end,
                    count * ad
                )));
            }
            expect_blocks(command, payload, step_request_bytes(count, ad) / ALIGN)?;
        }
        Command::Reset => {
            let r = reset_request(req);
            let rl = ResetLayout::new(n);
            let blocks = if r.per_env_seeds || r.mask { rl.total_bytes / ALIGN } else { 1 };
            expect_blocks(command, payload, blocks)?;
            if r.mask {
                let raw = &payload[rl.mask..rl.mask + n];
                if let Some(i) = raw.iter().position(|&b| b > 1) {
                    return Err(bad(format!("reset mask entry {i} is {}, not 0 or 1", raw[i])));
                }
                if !raw.contains(&1) {
                    // As the in-process env: a masked reset must reset something.
                    return Err(Reject(
                        Status::InvalidInput,
                        format!("the reset mask must contain at least one true (1) entry, got all {n} entries 0"),
                    ));
                }
            }
        }
    }
    Ok(command)
}

/// The envs a step-envs request names (`first_env..first_env + env_count`; checked by
/// [`check`] before it runs).
pub fn step_range(req: &RequestHeader) -> std::ops::Range<usize> {
    let first = req.first_env as usize;
    first..first + req.env_count as usize
}

/// The reset options of a checked reset request.
pub fn reset_request(req: &RequestHeader) -> ResetRequest {
    ResetRequest {
        base_seed: req.flags & FLAG_SEED != 0,
        per_env_seeds: req.flags & FLAG_PER_ENV_SEEDS != 0,
        mask: req.flags & FLAG_MASK != 0,
    }
}

fn expect_blocks(command: Command, payload: &[u8], blocks: usize) -> Result<(), Reject> {
    let got = payload.len() / ALIGN;
    if got != blocks {
        let what = if got > blocks { "oversized" } else { "undersized" };
        return Err(bad(format!(
            "{what} {} request: payload of {got} blocks ({} bytes), expected {blocks} blocks",
            command.name(),
            payload.len()
        )));
    }
    Ok(())
}
