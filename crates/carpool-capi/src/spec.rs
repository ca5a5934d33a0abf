//! The server's spec as C data: sizes, names (NUL-terminated strings), bounds, time step,
//! episode length and autoreset mode, owned by the client handle.

use std::ffi::{CString, c_char};

use carpool_batch::AutoresetMode;
use carpool_shm::ServerInfo;

use crate::boundary::{Failure, c_string};
use crate::status::CarpoolStatus;

/// How the server's envs reset when an episode ends (Gymnasium's modes).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CarpoolAutoreset {
    /// An env that ended resets on the next step (whose action it ignores).
    NextStep = 0,
    /// An env that ended resets in the same step; its last observation is in the step
    /// result's `final_obs`.
    SameStep = 1,
    /// Envs never reset by themselves.
    Disabled = 2,
}

/// What a server serves: sizes, names, bounds, time step, episode length and autoreset
/// mode. Every pointer in it is owned by the client and stays valid until
/// `carpool_client_free` (closing does not free it). A name table holds its count of
/// NUL-terminated UTF-8 strings; a bounds array its count of floats (±infinity where
/// unbounded).
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct CarpoolSpec {
    /// N, the number of envs the server steps.
    pub num_envs: usize,
    /// Observation length per env (`D`).
    pub obs_dim: usize,
    /// Action length per env.
    pub action_dim: usize,
    /// Reward terms per env (`T`).
    pub n_terms: usize,
    /// Physical parameters per env (`P`, the columns of `carpool_client_get_params`).
    pub n_params: usize,
    /// `obs_dim` observation names (e.g. `"e_y_m"`), in column order.
    pub obs_names: *const *const c_char,
    /// `action_dim` action names, in column order.
    pub action_names: *const *const c_char,
    /// `n_terms` reward term names, in column order.
    pub reward_terms: *const *const c_char,
    /// `n_params` parameter names, in column order.
    pub param_names: *const *const c_char,
    /// `obs_dim` observation lower bounds.
    pub obs_low: *const f32,
    /// `obs_dim` observation upper bounds.
    pub obs_high: *const f32,
    /// `action_dim` action lower bounds.
    pub action_low: *const f32,
    /// `action_dim` action upper bounds.
    pub action_high: *const f32,
    /// Control period, s.
    pub dt_s: f64,
    /// Steps before an episode is truncated.
    pub max_episode_steps: u32,
    /// The server's autoreset mode.
    pub autoreset: CarpoolAutoreset,
    /// Whether step results carry `final_obs` (`autoreset` is `SAME_STEP`).
    pub has_final_obs: bool,
    /// The server's protocol version.
    pub protocol_version: u32,
    /// The server's process id.
    pub server_pid: u32,
    /// The server engine's worker threads.
    pub num_threads: usize,
    /// The environment id, e.g. `"carpool/LaneKeeping-v0"`.
    pub id: *const c_char,
    /// The service name.
    pub service: *const c_char,
}

/// The memory a [`CarpoolSpec`] points into.
#[derive(Debug)]
pub(crate) struct SpecStore {
    _strings: Vec<CString>,
    _tables: Vec<Vec<*const c_char>>,
    _bounds: Vec<Vec<f32>>,
    /// The spec handed out (its pointers into the fields above, whose heap buffers never
    /// move).
    pub spec: CarpoolSpec,
}

impl SpecStore {
    /// The spec of `info`; a protocol failure for an autoreset mode this client does not
    /// know.
    pub fn new(info: &ServerInfo) -> Result<Self, Failure> {
        let mode = AutoresetMode::from_name(&info.autoreset).ok_or_else(|| {
            Failure::new(
                CarpoolStatus::Protocol,
                format!("the server's autoreset mode `{}` is none of next_step, same_step, disabled", info.autoreset),
            )
        })?;
        let autoreset = match mode {
            AutoresetMode::NextStep => CarpoolAutoreset::NextStep,
            AutoresetMode::SameStep => CarpoolAutoreset::SameStep,
            AutoresetMode::Disabled => CarpoolAutoreset::Disabled,
        };
        let mut strings = Vec::new();
        let mut tables = Vec::new();
        let mut table = |names: &[String]| {
            let t: Vec<*const c_char> = names
                .iter()
                .map(|n| {
                    let s = c_string(n);
                    let p = s.as_ptr();
                    strings.push(s);
                    p
                })
                .collect();
            let p = t.as_ptr();
            tables.push(t);
            p
        };
        let (obs_names, action_names, reward_terms, param_names) =
            (table(&info.obs_names), table(&info.action_names), table(&info.reward_terms), table(&info.param_names));
        let (id, service) = (c_string(&info.id), c_string(&info.service));
        let (id_p, service_p) = (id.as_ptr(), service.as_ptr());
        strings.extend([id, service]);
        let bounds =
            vec![info.obs_low.clone(), info.obs_high.clone(), info.action_low.clone(), info.action_high.clone()];
        let spec = CarpoolSpec {
            num_envs: info.num_envs,
            obs_dim: info.obs_dim(),
            action_dim: info.action_dim(),
            n_terms: info.n_terms(),
            n_params: info.param_names.len(),
            obs_names,
            action_names,
            reward_terms,
            param_names,
            obs_low: bounds[0].as_ptr(),
            obs_high: bounds[1].as_ptr(),
            action_low: bounds[2].as_ptr(),
            action_high: bounds[3].as_ptr(),
            dt_s: info.dt_s,
            max_episode_steps: info.max_episode_steps,
            autoreset,
            has_final_obs: info.has_final_obs(),
            protocol_version: info.protocol_version,
            server_pid: info.server_pid,
            num_threads: info.num_threads,
            id: id_p,
            service: service_p,
        };
        Ok(Self { _strings: strings, _tables: tables, _bounds: bounds, spec })
    }
}
