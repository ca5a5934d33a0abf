//! The wire protocol, defined once: payload types, commands, status codes, the service
//! names under one server name, and the byte layout of every message.
//!
//! Four iceoryx2 services make one server, all created by the server:
//!
//! | service | pattern | payload | who writes | who reads |
//! |---|---|---|---|---|
//! | `NAME/request` | publish-subscribe | `[Block64]` + [`RequestHeader`] | client | server |
//! | `NAME/response` | publish-subscribe | `[Block64]` + [`ResponseHeader`] | server | client |
//! | `NAME/to-server` | event | — | client | server (one listener: one server per name) |
//! | `NAME/to-client` | event | — | server | client |
//!
//! Every payload is a slice of [`Block64`] (64 bytes, 64-byte aligned), so every array
//! that [`StepLayout`] places at a multiple of 64 bytes is 64-byte aligned in the shared
//! memory. The tests' raw Python client (`tests/support/protocol.py`, written from the
//! spec) mirrors these types; its test checks it against [`StepLayout::to_json`] and
//! [`header_layout_json`].
//!
//! `docs/shm-protocol.md` describes the protocol for client writers (every field, the
//! session sequence, the status codes, the limits); keep it in step with this file.
//!
//! Versioning: the first 24 bytes of both headers (magic, version, command, flags or
//! status, seq) and `payload_bytes` of the response keep their offsets in every version,
//! so a client and a server of different versions can still tell each other so.

use iceoryx2::prelude::*;

/// Version of this protocol; a request of another version gets [`Status::VersionMismatch`].
///
/// 2: session ids (`session` in both headers), strict fields (flags and fields a command
/// does not use must be 0), [`Status::SessionMismatch`], no silent overflow.
/// 3: [`Command::StepEnvs`] (a step of a range of envs) and its `first_env`/`env_count`
/// header fields, in place of the `reserved` word.
/// 4: [`Status::NotReset`] (a step before the session's first reset of every env is
/// refused, as in process); get-spec carries `non_finite_actions` (clients check actions
/// by the engine's rule before sending); a request of a client that has left is not run
/// and its reply is never sent to the next client.
pub const PROTOCOL_VERSION: u32 = 4;
/// First field of every header: `"CPL1"` little-endian.
pub const MAGIC: u32 = u32::from_le_bytes(*b"CPL1");
/// Alignment (and size) of one payload element, bytes.
pub const ALIGN: usize = 64;

/// Request flag: `seed` in the header is set (reset with one base seed).
pub const FLAG_SEED: u32 = 1;
/// Request flag: the payload carries N per-env seeds (`u64`) at offset 0.
pub const FLAG_PER_ENV_SEEDS: u32 = 2;
/// Request flag: the payload carries a reset mask (N bytes, 0/1) at [`ResetLayout::mask`].
pub const FLAG_MASK: u32 = 4;
/// The request flags a reset may carry; every other command carries none.
pub const RESET_FLAGS: u32 = FLAG_SEED | FLAG_PER_ENV_SEEDS | FLAG_MASK;
/// Response flag: the step payload holds final observations (SAME_STEP mode).
pub const FLAG_FINAL_OBS: u32 = 1;

/// Event id of a "new message" notification (both directions).
pub const EVENT_MESSAGE: usize = 1;
/// Event id iceoryx2 emits when a dead peer's notifier was cleaned up.
pub const EVENT_PEER_DIED: usize = 2;

/// One payload element: 64 bytes, 64-byte aligned.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("carpool::Block64")]
#[repr(C)]
#[repr(align(64))]
pub struct Block64 {
    /// Raw bytes; the layouts below say what they hold.
    pub bytes: [u8; 64],
}

/// The header of every request (client → server). 64 bytes.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("carpool::RequestHeader")]
#[repr(C)]
pub struct RequestHeader {
    /// [`MAGIC`].
    pub magic: u32,
    /// [`PROTOCOL_VERSION`] of the client.
    pub version: u32,
    /// A [`Command`] value.
    pub command: u32,
    /// `FLAG_*` bits.
    pub flags: u32,
    /// Sequence number (the client counts 1, 2, ... within a session); the response
    /// echoes it.
    pub seq: u64,
    /// N the client expects the server to have (get-spec: 0 for any).
    pub num_envs: u64,
    /// Base seed of a reset with [`FLAG_SEED`]; 0 otherwise.
    pub seed: u64,
    /// Number of action values: step `N × action_dim`, step-envs `env_count × action_dim`;
    /// 0 otherwise.
    pub n_values: u64,
    /// The client's session id: nonzero, chosen at random by the client before its
    /// get-spec and sent in every request; the response echoes it.
    pub session: u64,
    /// Step-envs: the first env of the range (a multiple of 8); 0 otherwise.
    pub first_env: u32,
    /// Step-envs: the envs in the range (≥ 1; a multiple of 8 unless the range ends at N);
    /// 0 otherwise.
    pub env_count: u32,
}

/// The header of every response (server → client). 72 bytes.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("carpool::ResponseHeader")]
#[repr(C)]
pub struct ResponseHeader {
    /// [`MAGIC`].
    pub magic: u32,
    /// [`PROTOCOL_VERSION`] of the server.
    pub version: u32,
    /// The [`Command`] answered (0 if the request's was unreadable).
    pub command: u32,
    /// A [`Status`] value; not 0: the payload is the error message (UTF-8).
    pub status: u32,
    /// The request's sequence number.
    pub seq: u64,
    /// N of the server.
    pub num_envs: u64,
    /// Meaningful payload bytes (spec JSON, error text, params, layout total).
    pub payload_bytes: u64,
    /// `FLAG_FINAL_OBS`.
    pub flags: u32,
    /// Observation length.
    pub obs_dim: u32,
    /// Action length.
    pub action_dim: u32,
    /// Reward terms.
    pub n_terms: u32,
    /// The request's session id.
    pub session: u64,
    /// The request's `first_env`, echoed (step-envs: the reply's rows are envs
    /// `first_env..first_env + env_count`).
    pub first_env: u32,
    /// The request's `env_count`, echoed.
    pub env_count: u32,
}

/// What a request asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum Command {
    /// The spec, N, autoreset mode, layouts and server identity as JSON.
    GetSpec = 1,
    /// Reset (seed, per-env seeds, mask); the reply holds the observations.
    Reset = 2,
    /// Step with the payload's actions; the reply holds every output.
    Step = 3,
    /// Every env's current physical parameters, `N × n_params` f64.
    GetParams = 4,
    /// End this client's session (the server keeps serving).
    Close = 5,
    /// Step the envs `first_env..first_env + env_count` alone with the payload's actions
    /// (their rows); the reply holds their outputs, in the step layout for `env_count`.
    StepEnvs = 6,
}

impl Command {
    /// The command of a wire value.
    pub fn from_u32(v: u32) -> Option<Self> {
        Some(match v {
            1 => Self::GetSpec,
            2 => Self::Reset,
            3 => Self::Step,
            4 => Self::GetParams,
            5 => Self::Close,
            6 => Self::StepEnvs,
            _ => return None,
        })
    }
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Self::GetSpec => "get-spec",
            Self::Reset => "reset",
            Self::Step => "step",
            Self::GetParams => "get-params",
            Self::Close => "close",
            Self::StepEnvs => "step-envs",
        }
    }
}

/// How a request went.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum Status {
    /// Done; the payload is the result.
    Ok = 0,
    /// The request's protocol version (or magic) is not the server's.
    VersionMismatch = 1,
    /// Malformed: unknown command, wrong N, wrong or oversized payload.
    BadRequest = 2,
    /// The engine rejected the input (non-finite action, bad shape); nothing changed.
    InvalidInput = 3,
    /// A bug: the engine panicked (the server stays up but refuses further steps).
    Internal = 4,
    /// The request's session is not the server's current one (none is open, or a later
    /// get-spec opened another); nothing was done. A session begins with get-spec.
    SessionMismatch = 5,
    /// The engine's state does not allow the request: a step (or step-envs) before the
    /// session's first reset of every env, or a masked first reset; nothing changed. The
    /// in-process engine's own rule (`StateError` in Python).
    NotReset = 6,
}

impl Status {
    /// The status of a wire value (`None` for a value this version does not know).
    pub fn from_u32(v: u32) -> Option<Self> {
        Some(match v {
            0 => Self::Ok,
            1 => Self::VersionMismatch,
            2 => Self::BadRequest,
            3 => Self::InvalidInput,
            4 => Self::Internal,
            5 => Self::SessionMismatch,
            6 => Self::NotReset,
            _ => return None,
        })
    }
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Ok => "ok",
            Self::VersionMismatch => "version-mismatch",
            Self::BadRequest => "bad-request",
            Self::InvalidInput => "invalid-input",
            Self::Internal => "internal",
            Self::SessionMismatch => "session-mismatch",
            Self::NotReset => "not-reset",
        }
    }
}

/// `x` rounded up to a multiple of [`ALIGN`].
pub const fn align_up(x: usize) -> usize {
    x.div_ceil(ALIGN) * ALIGN
}

/// Blocks needed for `bytes` bytes (at least one: no message is empty).
pub const fn blocks_for(bytes: usize) -> usize {
    let b = bytes.div_ceil(ALIGN);
    if b == 0 { 1 } else { b }
}

/// Byte offsets of the arrays of a step (and reset) response, each 64-byte aligned.
/// Reset responses hold only `obs` (at offset 0, `reset_bytes` long).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StepLayout {
    /// N.
    pub num_envs: usize,
    /// Observation length.
    pub obs_dim: usize,
    /// Reward terms.
    pub n_terms: usize,
    /// `obs`: f32, `N × obs_dim`.
    pub obs: usize,
    /// `reward`: f32, `N`.
    pub reward: usize,
    /// `terminated`: u8 (0/1), `N`.
    pub terminated: usize,
    /// `truncated`: u8 (0/1), `N`.
    pub truncated: usize,
    /// `terms`: f32, `N × n_terms`.
    pub terms: usize,
    /// `status`: u8 task status bits, `N`.
    pub status: usize,
    /// `final_obs`: f32, `N × obs_dim` (SAME_STEP only); `None` otherwise.
    pub final_obs: Option<usize>,
    /// Bytes of a step response payload (a multiple of 64).
    pub total_bytes: usize,
    /// Bytes of a reset response payload (a multiple of 64).
    pub reset_bytes: usize,
}

impl StepLayout {
    /// THE layout of a step response (of `num_envs` rows: N for a step, `env_count` for a
    /// step-envs); every other place derives from this.
    pub fn new(num_envs: usize, obs_dim: usize, n_terms: usize, final_obs: bool) -> Self {
        let n = num_envs;
        let mut at = 0usize;
        let mut place = |bytes: usize| {
            let off = at;
            at = align_up(at + bytes);
            off
        };
        let obs = place(n * obs_dim * 4);
        let reward = place(n * 4);
        let terminated = place(n);
        let truncated = place(n);
        let terms = place(n * n_terms * 4);
        let status = place(n);
        let final_obs = if final_obs { Some(place(n * obs_dim * 4)) } else { None };
        Self {
            num_envs,
            obs_dim,
            n_terms,
            obs,
            reward,
            terminated,
            truncated,
            terms,
            status,
            final_obs,
            total_bytes: align_up(at.max(1)),
            reset_bytes: align_up((n * obs_dim * 4).max(1)),
        }
    }

    /// Blocks of a step response.
    pub fn total_blocks(&self) -> usize {
        self.total_bytes / ALIGN
    }

    /// The layout as JSON (what `carpool serve --print-layout` prints and get-spec carries).
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "num_envs": self.num_envs,
            "obs_dim": self.obs_dim,
            "n_terms": self.n_terms,
            "obs": self.obs,
            "reward": self.reward,
            "terminated": self.terminated,
            "truncated": self.truncated,
            "terms": self.terms,
            "status": self.status,
            "final_obs": self.final_obs,
            "total_bytes": self.total_bytes,
            "reset_bytes": self.reset_bytes,
        })
    }
}

/// Byte offsets of a reset request's payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ResetLayout {
    /// Per-env seeds, u64 × N, at 0 (with [`FLAG_PER_ENV_SEEDS`]).
    pub seeds: usize,
    /// Mask, u8 × N (with [`FLAG_MASK`]).
    pub mask: usize,
    /// Bytes of a reset request carrying seeds and/or a mask.
    pub total_bytes: usize,
}

impl ResetLayout {
    /// The reset request layout for N envs.
    pub fn new(num_envs: usize) -> Self {
        let mask = align_up(num_envs * 8);
        Self { seeds: 0, mask, total_bytes: align_up(mask + num_envs) }
    }
    /// As JSON.
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({"seeds": self.seeds, "mask": self.mask, "total_bytes": self.total_bytes})
    }
}

/// Bytes of a step (or step-envs) request's payload for `num_envs` rows (N, or the
/// range's `env_count`): the actions, f32, at offset 0.
pub fn step_request_bytes(num_envs: usize, action_dim: usize) -> usize {
    align_up((num_envs * action_dim * 4).max(1))
}

/// Sizes and field offsets of the two headers and of [`Block64`], as JSON.
pub fn header_layout_json() -> serde_json::Value {
    use std::mem::{align_of, offset_of, size_of};
    serde_json::json!({
        "Block64": {"size": size_of::<Block64>(), "align": align_of::<Block64>()},
        "RequestHeader": {
            "size": size_of::<RequestHeader>(), "align": align_of::<RequestHeader>(),
            "fields": {
                "magic": offset_of!(RequestHeader, magic),
                "version": offset_of!(RequestHeader, version),
                "command": offset_of!(RequestHeader, command),
                "flags": offset_of!(RequestHeader, flags),
                "seq": offset_of!(RequestHeader, seq),
                "num_envs": offset_of!(RequestHeader, num_envs),
                "seed": offset_of!(RequestHeader, seed),
                "n_values": offset_of!(RequestHeader, n_values),
                "session": offset_of!(RequestHeader, session),
                "first_env": offset_of!(RequestHeader, first_env),
                "env_count": offset_of!(RequestHeader, env_count),
            }
        },
        "ResponseHeader": {
            "size": size_of::<ResponseHeader>(), "align": align_of::<ResponseHeader>(),
            "fields": {
                "magic": offset_of!(ResponseHeader, magic),
                "version": offset_of!(ResponseHeader, version),
                "command": offset_of!(ResponseHeader, command),
                "status": offset_of!(ResponseHeader, status),
                "seq": offset_of!(ResponseHeader, seq),
                "num_envs": offset_of!(ResponseHeader, num_envs),
                "payload_bytes": offset_of!(ResponseHeader, payload_bytes),
                "flags": offset_of!(ResponseHeader, flags),
                "obs_dim": offset_of!(ResponseHeader, obs_dim),
                "action_dim": offset_of!(ResponseHeader, action_dim),
                "n_terms": offset_of!(ResponseHeader, n_terms),
                "session": offset_of!(ResponseHeader, session),
                "first_env": offset_of!(ResponseHeader, first_env),
                "env_count": offset_of!(ResponseHeader, env_count),
            }
        },
    })
}

/// The names of the `FLAG_*` request bits set in `flags` (unknown bits in hex), for messages.
pub fn flag_names(flags: u32) -> String {
    let mut names = Vec::new();
    for (bit, name) in [(FLAG_SEED, "FLAG_SEED"), (FLAG_PER_ENV_SEEDS, "FLAG_PER_ENV_SEEDS"), (FLAG_MASK, "FLAG_MASK")]
    {
        if flags & bit != 0 {
            names.push(name.to_owned());
        }
    }
    let unknown = flags & !RESET_FLAGS;
    if unknown != 0 {
        names.push(format!("unknown bits {unknown:#x}"));
    }
    names.join(" | ")
}

/// The names of the services of server `name`.
#[derive(Debug, Clone)]
pub struct ServiceNames {
    /// Client → server messages.
    pub request: String,
    /// Server → client messages.
    pub response: String,
    /// Wakes the server.
    pub to_server: String,
    /// Wakes the client.
    pub to_client: String,
}

impl ServiceNames {
    /// The services under `name`.
    pub fn new(name: &str) -> Self {
        Self {
            request: format!("{name}/request"),
            response: format!("{name}/response"),
            to_server: format!("{name}/to-server"),
            to_client: format!("{name}/to-client"),
        }
    }
}

/// Limits every service is created with: one server, one client at a time.
pub mod limits {
    /// Publishers and subscribers per publish-subscribe service, listeners and notifiers
    /// per event service.
    pub const PORTS: usize = 1;
    /// Samples a subscriber may hold queued. Neither service overwrites on overflow: a
    /// sample sent to a full queue is not delivered and the sender's `send` says so
    /// (0 receivers), it never replaces an unread one.
    pub const BUFFER: usize = 2;
    /// Requests a client may have in flight (sent, reply not yet received) with every
    /// one delivered and every reply kept: the server answers them in order.
    pub const MAX_IN_FLIGHT: usize = BUFFER;
    /// Samples a subscriber may hold borrowed (the client keeps the last response alive
    /// while receiving the next).
    pub const BORROWED: usize = 2;
    /// Samples a publisher may hold loaned.
    pub const LOANED: usize = 1;
    /// Nodes per service (a dead client's node counts until it is cleaned up).
    pub const NODES: usize = 8;
}

/// Reads `count` values of `T` at byte `offset` of a payload.
///
/// # Safety
/// `bytes[offset..offset + count * size_of::<T>()]` must be in bounds, `offset` aligned
/// for `T`, and every bit pattern valid for `T` (f32, u64, u8).
pub unsafe fn view<T>(bytes: &[u8], offset: usize, count: usize) -> &[T] {
    let end = offset + count * std::mem::size_of::<T>();
    assert!(end <= bytes.len(), "view out of bounds");
    // SAFETY: bounds checked above; alignment and validity by the caller.
    unsafe { std::slice::from_raw_parts(bytes.as_ptr().add(offset).cast::<T>(), count) }
}

/// Mutable counterpart of [`view`].
///
/// # Safety
/// As [`view`].
pub unsafe fn view_mut<T>(bytes: &mut [u8], offset: usize, count: usize) -> &mut [T] {
    let end = offset + count * std::mem::size_of::<T>();
    assert!(end <= bytes.len(), "view out of bounds");
    // SAFETY: bounds checked above; alignment and validity by the caller.
    unsafe { std::slice::from_raw_parts_mut(bytes.as_mut_ptr().add(offset).cast::<T>(), count) }
}

/// The bytes of a block slice.
pub fn as_bytes(blocks: &[Block64]) -> &[u8] {
    // SAFETY: Block64 is 64 plain bytes.
    unsafe { std::slice::from_raw_parts(blocks.as_ptr().cast::<u8>(), blocks.len() * ALIGN) }
}

/// The bytes of a mutable block slice.
pub fn as_bytes_mut(blocks: &mut [Block64]) -> &mut [u8] {
    // SAFETY: Block64 is 64 plain bytes.
    unsafe { std::slice::from_raw_parts_mut(blocks.as_mut_ptr().cast::<u8>(), blocks.len() * ALIGN) }
}
