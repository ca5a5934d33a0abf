//! The commands: reset (a base seed, a seed per env, or continuing; optionally masked),
//! step, step-envs (send, receive, or both) and get-params. Each converts its C arguments
//! into the Rust client's call, and its reply into pointers into the received sample.

use carpool_batch::Seeds;
use carpool_shm::StepView;

use crate::boundary::{CallResult, Failure, check_buffer, non_null, slice_of, with_client};
use crate::client::CarpoolClient;
use crate::status::CarpoolStatus;

/// The outputs of a step (all N envs) or of a step-envs (its range alone), read in place
/// from the reply: every pointer stays valid until the next call on the same client
/// (other than `carpool_client_spec`, `carpool_client_last_error` and
/// `carpool_client_step_envs_in_flight`), which may reuse that memory. Copy what you
/// keep. Row `k` is env `first_env + k`; arrays are row-major.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct CarpoolStepResult {
    /// The first env of the rows (0 for a step).
    pub first_env: usize,
    /// Rows (`R`): N for a step, the range's envs for a step-envs.
    pub num_envs: usize,
    /// Observation length per env (`D`).
    pub obs_dim: usize,
    /// Reward terms per env (`T`).
    pub n_terms: usize,
    /// `R × D` observations.
    pub obs: *const f32,
    /// `R` rewards.
    pub reward: *const f32,
    /// `R` flags, 0 or 1: the episode ended in a terminal state.
    pub terminated: *const u8,
    /// `R` flags, 0 or 1: the episode was cut (time limit).
    pub truncated: *const u8,
    /// `R × T` reward terms (names: the spec's `reward_terms`).
    pub terms: *const f32,
    /// `R` task status bits (lane keeping: 1 off lane, 2 numerical failure, 4 road end).
    pub status: *const u8,
    /// `R × D` final observations in `SAME_STEP` mode (only the rows of envs whose
    /// episode ended this step are meaningful); NULL in the other modes.
    pub final_obs: *const f32,
}

impl CarpoolStepResult {
    fn new(first_env: usize, v: &StepView<'_>, obs_dim: usize, n_terms: usize) -> Self {
        Self {
            first_env,
            num_envs: v.reward.len(),
            obs_dim,
            n_terms,
            obs: v.obs.as_ptr(),
            reward: v.reward.as_ptr(),
            // bool is one byte, 0 or 1.
            terminated: v.terminated.as_ptr().cast(),
            truncated: v.truncated.as_ptr().cast(),
            terms: v.terms.as_ptr(),
            status: v.status.as_ptr(),
            final_obs: v.final_obs.map_or(std::ptr::null(), <[f32]>::as_ptr),
        }
    }
}

/// The optional reset mask: NULL with length 0 for none; else `num_envs` bytes, nonzero
/// for "reset this env".
///
/// # Safety
/// `mask` is NULL or points to `mask_len` readable bytes.
unsafe fn mask_of(mask: *const u8, mask_len: usize, n: usize) -> Result<Option<Vec<bool>>, Failure> {
    if mask.is_null() && mask_len == 0 {
        return Ok(None);
    }
    // SAFETY: the caller's contract.
    let m = unsafe { slice_of(mask, mask_len, "mask", Some((n, &|| format!("num_envs = {n} bytes (or NULL, 0)")))) }?;
    Ok(Some(m.iter().map(|&b| b != 0).collect()))
}

/// Resets with `seeds` (and the mask), writing the observations' address to `obs_out`.
///
/// # Safety
/// As the exported resets.
unsafe fn reset(
    h: &mut CarpoolClient,
    seeds: Seeds<'_>,
    mask: *const u8,
    mask_len: usize,
    obs_out: *mut *const f32,
) -> CallResult {
    non_null(obs_out, "obs")?;
    // SAFETY: the caller's contract.
    let mask = unsafe { mask_of(mask, mask_len, h.spec.spec.num_envs) }?;
    let obs = h.open()?.reset(seeds, mask.as_deref())?;
    // SAFETY: checked non-null; the caller's contract.
    unsafe { obs_out.write(obs.as_ptr()) };
    Ok(())
}

/// Resets every env (or those of `mask`) with base seed `seed`: env i gets the stream of
/// (seed, i), as `carpool.VectorEnv.reset(seed=seed)`.
///
/// `mask`: NULL and `mask_len` 0 to reset every env, else `num_envs` bytes, nonzero for
/// the envs to reset (at least one). Writes to `*obs` the address of the `num_envs ×
/// obs_dim` observations (with a mask, only the rows of reset envs are written; keep
/// your own copy of the others), valid until the next call on this client.
///
/// Returns `OK`, `NULL_ARGUMENT` (`client`, `obs`, or `mask` with `mask_len` > 0),
/// `WRONG_LENGTH` (`mask_len`), `CLOSED`, `INVALID_INPUT` (an all-zero mask),
/// `SERVER_DIED`, `TIMEOUT`, `NOT_DELIVERED`, `PROTOCOL`, `BAD_REQUEST`, `INTERNAL`,
/// `SESSION_MISMATCH`, `VERSION_MISMATCH`, `IPC` or `PANIC`.
///
/// # Safety
/// `client` is NULL or a live client; `mask` is NULL or points to `mask_len` bytes; `obs`
/// is NULL or points to writable storage for a pointer.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn carpool_client_reset(
    client: *mut CarpoolClient,
    seed: u64,
    mask: *const u8,
    mask_len: usize,
    obs: *mut *const f32,
) -> CarpoolStatus {
    // SAFETY: the caller's contract, passed on.
    unsafe { with_client("carpool_client_reset", client, |h| reset(h, Seeds::Base(seed), mask, mask_len, obs)) }
}

/// Resets every env (or those of `mask`) with a seed each: env i gets the stream of
/// (seeds[i], 0). `seeds`: `num_envs` values. Otherwise as `carpool_client_reset`.
///
/// Returns as `carpool_client_reset`, and `NULL_ARGUMENT` for `seeds`, `WRONG_LENGTH` for
/// `n_seeds`.
///
/// # Safety
/// As `carpool_client_reset`; `seeds` is NULL or points to `n_seeds` values.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn carpool_client_reset_per_env(
    client: *mut CarpoolClient,
    seeds: *const u64,
    n_seeds: usize,
    mask: *const u8,
    mask_len: usize,
    obs: *mut *const f32,
) -> CarpoolStatus {
    let call = |h: &mut CarpoolClient| {
        let n = h.spec.spec.num_envs;
        // SAFETY: the caller's contract.
        let s = unsafe { slice_of(seeds, n_seeds, "seeds", Some((n, &|| format!("num_envs = {n}")))) }?;
        // SAFETY: the caller's contract, passed on.
        unsafe { reset(h, Seeds::PerEnv(s), mask, mask_len, obs) }
    };
    // SAFETY: the caller's contract.
    unsafe { with_client("carpool_client_reset_per_env", client, call) }
}

/// Resets every env (or those of `mask`) continuing each env's random stream where it is
/// (Gymnasium's `seed=None`). Otherwise as `carpool_client_reset`.
///
/// # Safety
/// As `carpool_client_reset`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn carpool_client_reset_continue(
    client: *mut CarpoolClient,
    mask: *const u8,
    mask_len: usize,
    obs: *mut *const f32,
) -> CarpoolStatus {
    // SAFETY: the caller's contract, passed on.
    unsafe { with_client("carpool_client_reset_continue", client, |h| reset(h, Seeds::Continue, mask, mask_len, obs)) }
}

/// Steps every env with `actions` (`n_actions` = `num_envs × action_dim` floats,
/// row-major: env i's action j at `i·action_dim + j`), copied into the request, and
/// writes the outputs' addresses to `*out` (valid until the next call on this client).
///
/// Returns `OK`, `NULL_ARGUMENT` (`client`, `actions`, `out`), `WRONG_LENGTH`
/// (`n_actions`), `CLOSED`, `INVALID_INPUT` (e.g. a non-finite action under the task's
/// `error` policy, refused before sending), `NOT_RESET` (before this session's first
/// reset of every env), `SERVER_DIED`, `TIMEOUT`, `NOT_DELIVERED`, `PROTOCOL`,
/// `BAD_REQUEST`, `INTERNAL`, `SESSION_MISMATCH`, `VERSION_MISMATCH`, `IPC` or `PANIC`.
/// With step-envs in flight, their replies are received first into copies, for their
/// `carpool_client_recv_step_envs` (no reply is lost).
///
/// # Safety
/// `client` is NULL or a live client; `actions` is NULL or points to `n_actions` floats;
/// `out` is NULL or points to a writable `carpool_step_result`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn carpool_client_step(
    client: *mut CarpoolClient,
    actions: *const f32,
    n_actions: usize,
    out: *mut CarpoolStepResult,
) -> CarpoolStatus {
    let call = |h: &mut CarpoolClient| {
        let s = h.spec.spec;
        let want = s.num_envs * s.action_dim;
        let describe = || format!("num_envs × action_dim = {} × {} = {want}", s.num_envs, s.action_dim);
        // SAFETY: the caller's contract.
        let a = unsafe { slice_of(actions, n_actions, "actions", Some((want, &describe))) }?;
        non_null(out, "out")?;
        let v = h.open()?.step(a)?;
        let r = CarpoolStepResult::new(0, &v, s.obs_dim, s.n_terms);
        // SAFETY: checked non-null; the caller's contract.
        unsafe { out.write(r) };
        Ok(())
    };
    // SAFETY: the caller's contract.
    unsafe { with_client("carpool_client_step", client, call) }
}

/// The actions of a step-envs: a positive whole number of rows.
///
/// # Safety
/// `actions` is NULL or points to `n_actions` floats.
unsafe fn range_actions<'a>(h: &CarpoolClient, actions: *const f32, n_actions: usize) -> Result<&'a [f32], Failure> {
    let ad = h.spec.spec.action_dim;
    // SAFETY: the caller's contract.
    let a = unsafe { slice_of(actions, n_actions, "actions", None) }?;
    if n_actions == 0 || ad == 0 || !n_actions.is_multiple_of(ad) {
        return Err(Failure::new(
            CarpoolStatus::WrongLength,
            format!("actions has {n_actions} values; it needs a positive multiple of action_dim = {ad}"),
        ));
    }
    Ok(a)
}

/// Sends a step of envs `first_env .. first_env + n_actions / action_dim` alone, with
/// their actions (row-major), without waiting for the reply. The range must be whole
/// blocks of 8 envs: `first_env` a multiple of 8, its end a multiple of 8 or N. The
/// server steps them in the order sent. Receive each reply, oldest first, with
/// `carpool_client_recv_step_envs`. Any number may be outstanding: beyond 2 on the wire,
/// the oldest reply is first received into a copy, as any other request (reset, step,
/// get-params) does with every reply due. Actions are checked before sending by the
/// engine's rule (a non-finite one under the `error` policy: `INVALID_INPUT`).
/// Invalidates the previous result's pointers.
///
/// Returns `OK`, `NULL_ARGUMENT` (`client`, `actions`), `WRONG_LENGTH` (`n_actions` not a
/// positive multiple of `action_dim`), `CLOSED`, `PROTOCOL` (the range), `INVALID_INPUT`,
/// `SERVER_DIED`, `TIMEOUT`, `NOT_DELIVERED`, `IPC` or `PANIC`.
///
/// # Safety
/// `client` is NULL or a live client; `actions` is NULL or points to `n_actions` floats.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn carpool_client_send_step_envs(
    client: *mut CarpoolClient,
    first_env: usize,
    actions: *const f32,
    n_actions: usize,
) -> CarpoolStatus {
    let call = |h: &mut CarpoolClient| {
        // SAFETY: the caller's contract.
        let a = unsafe { range_actions(h, actions, n_actions) }?;
        h.open()?.send_step_envs(first_env, a)?;
        Ok(())
    };
    // SAFETY: the caller's contract.
    unsafe { with_client("carpool_client_send_step_envs", client, call) }
}

/// Waits for the reply of the oldest step-envs in flight and writes its outputs'
/// addresses to `*out` (rows of its envs alone, `out->first_env` the first; valid until
/// the next call on this client). A request the server rejected is received as its error;
/// either way it is no longer in flight.
///
/// Returns `OK`, `NULL_ARGUMENT` (`client`, `out`), `CLOSED`, `PROTOCOL` (none in flight,
/// or a reply off the protocol), `INVALID_INPUT`, `NOT_RESET`, `BAD_REQUEST`, `INTERNAL`,
/// `SESSION_MISMATCH`, `VERSION_MISMATCH`, `SERVER_DIED`, `TIMEOUT`, `IPC` or `PANIC`.
///
/// # Safety
/// `client` is NULL or a live client; `out` is NULL or points to a writable
/// `carpool_step_result`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn carpool_client_recv_step_envs(
    client: *mut CarpoolClient,
    out: *mut CarpoolStepResult,
) -> CarpoolStatus {
    let call = |h: &mut CarpoolClient| {
        non_null(out, "out")?;
        let s = h.spec.spec;
        let (envs, v) = h.open()?.recv_step_envs()?;
        let r = CarpoolStepResult::new(envs.start, &v, s.obs_dim, s.n_terms);
        // SAFETY: checked non-null; the caller's contract.
        unsafe { out.write(r) };
        Ok(())
    };
    // SAFETY: the caller's contract.
    unsafe { with_client("carpool_client_recv_step_envs", client, call) }
}

/// One step of envs `first_env ..` alone: `carpool_client_send_step_envs` then
/// `carpool_client_recv_step_envs` (which receives this request's reply only when none
/// was in flight before).
///
/// Returns what those two return.
///
/// # Safety
/// As those two.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn carpool_client_step_envs(
    client: *mut CarpoolClient,
    first_env: usize,
    actions: *const f32,
    n_actions: usize,
    out: *mut CarpoolStepResult,
) -> CarpoolStatus {
    let call = |h: &mut CarpoolClient| {
        // SAFETY: the caller's contract.
        let a = unsafe { range_actions(h, actions, n_actions) }?;
        non_null(out, "out")?;
        let s = h.spec.spec;
        let v = h.open()?.step_envs(first_env, a)?;
        let r = CarpoolStepResult::new(first_env, &v, s.obs_dim, s.n_terms);
        // SAFETY: checked non-null; the caller's contract.
        unsafe { out.write(r) };
        Ok(())
    };
    // SAFETY: the caller's contract.
    unsafe { with_client("carpool_client_step_envs", client, call) }
}

/// The number of step-envs requests sent and not yet received (0 for a NULL or closed
/// client).
///
/// # Safety
/// `client` is NULL or a live client.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn carpool_client_step_envs_in_flight(client: *const CarpoolClient) -> usize {
    crate::boundary::guard_value(0, || {
        // SAFETY: the caller's contract.
        unsafe { client.as_ref() }.and_then(|h| h.client.as_ref()).map_or(0, |c| c.step_envs_in_flight())
    })
}

/// Copies every env's current physical parameters into `out`: `n_out` = `num_envs ×
/// n_params` doubles, row-major (env i's parameter j at `i·n_params + j`; names: the
/// spec's `param_names`).
///
/// Returns `OK`, `NULL_ARGUMENT` (`client`, `out`), `WRONG_LENGTH` (`n_out`), `CLOSED`,
/// `SERVER_DIED`, `TIMEOUT`, `NOT_DELIVERED`, `BAD_REQUEST`, `INTERNAL`,
/// `SESSION_MISMATCH`, `VERSION_MISMATCH`, `IPC` or `PANIC`.
///
/// # Safety
/// `client` is NULL or a live client; `out` is NULL or points to `n_out` writable doubles.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn carpool_client_get_params(
    client: *mut CarpoolClient,
    out: *mut f64,
    n_out: usize,
) -> CarpoolStatus {
    let call = |h: &mut CarpoolClient| {
        let s = h.spec.spec;
        let want = s.num_envs * s.n_params;
        let describe = || format!("num_envs × n_params = {} × {} = {want}", s.num_envs, s.n_params);
        // `out` is the caller's, maybe uninitialized: checked, never read.
        check_buffer(out.cast_const(), n_out, "out", Some((want, &describe)))?;
        // (The client reads N × P values, the same count.)
        let p = h.open()?.params()?;
        // SAFETY: `out` holds n_out = want doubles (checked), the caller's contract.
        unsafe { std::slice::from_raw_parts_mut(out, want) }.copy_from_slice(&p);
        Ok(())
    };
    // SAFETY: the caller's contract.
    unsafe { with_client("carpool_client_get_params", client, call) }
}
