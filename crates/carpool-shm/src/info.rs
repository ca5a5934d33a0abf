//! The get-spec reply: what a client needs to know about a server, as JSON.

use carpool_env::EnvSpec;
use carpool_env::config::NonFiniteAction;
use serde::{Deserialize, Serialize};

use crate::protocol::{PROTOCOL_VERSION, ResetLayout, StepLayout, header_layout_json};

/// The server's spec, N, mode, identity and layouts (the get-spec reply).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ServerInfo {
    /// [`PROTOCOL_VERSION`] of the server.
    pub protocol_version: u32,
    /// The service name served.
    pub service: String,
    /// The server's iceoryx2 node id (u128, decimal), for liveness checks.
    pub server_node_id: String,
    /// The server's process id.
    pub server_pid: u32,
    /// N.
    pub num_envs: usize,
    /// Engine worker threads.
    pub num_threads: usize,
    /// Autoreset mode (Gymnasium's name).
    pub autoreset: String,
    /// Environment id.
    pub id: String,
    /// Observation component names.
    pub obs_names: Vec<String>,
    /// Observation lower bounds (±inf written as the strings "inf"/"-inf").
    #[serde(with = "bounds")]
    pub obs_low: Vec<f32>,
    /// Observation upper bounds.
    #[serde(with = "bounds")]
    pub obs_high: Vec<f32>,
    /// Output gain of each observation component (SI value = observation / gain).
    pub obs_gain: Vec<f64>,
    /// Action component names.
    pub action_names: Vec<String>,
    /// Action lower bounds.
    #[serde(with = "bounds")]
    pub action_low: Vec<f32>,
    /// Action upper bounds.
    #[serde(with = "bounds")]
    pub action_high: Vec<f32>,
    /// Reward term names.
    pub reward_terms: Vec<String>,
    /// Episode length before truncation, steps.
    pub max_episode_steps: u32,
    /// Control period, s.
    pub dt_s: f64,
    /// What the engine does with a non-finite action (`"error"`: refuses the step;
    /// `"zero"`: steps with 0 in its place): clients check actions by this rule before
    /// they send, so that a bad action is refused where it is given, as in process.
    pub non_finite_actions: NonFiniteAction,
    /// Names of the columns of get-params.
    pub param_names: Vec<String>,
    /// [`StepLayout::to_json`] for this server.
    pub layout: serde_json::Value,
    /// [`ResetLayout::to_json`] for this server.
    pub reset_layout: serde_json::Value,
    /// [`header_layout_json`].
    pub headers: serde_json::Value,
    /// The resolved task config as TOML (empty when the server was not given it).
    #[serde(default)]
    pub config_toml: String,
}

impl ServerInfo {
    /// The info of a server of `spec`.
    pub fn new(
        service: &str,
        node_id: u128,
        spec: &EnvSpec,
        num_envs: usize,
        num_threads: usize,
        autoreset: &str,
        non_finite_actions: NonFiniteAction,
        param_names: &[&str],
    ) -> Self {
        let final_obs = autoreset == "same_step";
        Self {
            protocol_version: PROTOCOL_VERSION,
            service: service.to_owned(),
            server_node_id: node_id.to_string(),
            server_pid: std::process::id(),
            num_envs,
            num_threads,
            autoreset: autoreset.to_owned(),
            id: spec.id.clone(),
            obs_names: spec.obs_names.clone(),
            obs_low: spec.obs_low.clone(),
            obs_high: spec.obs_high.clone(),
            obs_gain: spec.obs_gain.clone(),
            action_names: spec.action_names.clone(),
            action_low: spec.action_low.clone(),
            action_high: spec.action_high.clone(),
            reward_terms: spec.reward_terms.clone(),
            max_episode_steps: spec.max_episode_steps,
            dt_s: spec.dt_s,
            non_finite_actions,
            param_names: param_names.iter().map(|s| (*s).to_owned()).collect(),
            layout: StepLayout::new(num_envs, spec.obs_dim(), spec.n_terms(), final_obs).to_json(),
            reset_layout: ResetLayout::new(num_envs).to_json(),
            headers: header_layout_json(),
            config_toml: String::new(),
        }
    }

    /// An empty info (a client's before its get-spec).
    pub(crate) fn placeholder() -> Self {
        Self {
            protocol_version: PROTOCOL_VERSION,
            service: String::new(),
            server_node_id: String::new(),
            server_pid: 0,
            num_envs: 0,
            num_threads: 0,
            autoreset: String::new(),
            id: String::new(),
            obs_names: vec![],
            obs_low: vec![],
            obs_high: vec![],
            obs_gain: vec![],
            action_names: vec![],
            action_low: vec![],
            action_high: vec![],
            reward_terms: vec![],
            max_episode_steps: 0,
            dt_s: 0.0,
            non_finite_actions: NonFiniteAction::Error,
            param_names: vec![],
            layout: serde_json::Value::Null,
            reset_layout: serde_json::Value::Null,
            headers: serde_json::Value::Null,
            config_toml: String::new(),
        }
    }

    /// Observation length.
    pub fn obs_dim(&self) -> usize {
        self.obs_names.len()
    }
    /// Action length.
    pub fn action_dim(&self) -> usize {
        self.action_names.len()
    }
    /// Reward terms.
    pub fn n_terms(&self) -> usize {
        self.reward_terms.len()
    }
    /// Whether step replies carry final observations.
    pub fn has_final_obs(&self) -> bool {
        self.autoreset == "same_step"
    }
    /// The step layout of this server.
    pub fn step_layout(&self) -> StepLayout {
        StepLayout::new(self.num_envs, self.obs_dim(), self.n_terms(), self.has_final_obs())
    }
    /// The server node id.
    pub fn node_id(&self) -> Option<u128> {
        self.server_node_id.parse().ok()
    }
}

/// f32 bounds as JSON numbers, non-finite ones as strings.
mod bounds {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    #[derive(Serialize, Deserialize)]
    #[serde(untagged)]
    enum Bound {
        Num(f64),
        Text(String),
    }

    pub fn serialize<S: Serializer>(v: &[f32], s: S) -> Result<S::Ok, S::Error> {
        let b: Vec<Bound> = v
            .iter()
            .map(|&x| {
                if x.is_finite() {
                    Bound::Num(f64::from(x))
                } else if x.is_nan() {
                    Bound::Text("nan".into())
                } else if x > 0.0 {
                    Bound::Text("inf".into())
                } else {
                    Bound::Text("-inf".into())
                }
            })
            .collect();
        b.serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f32>, D::Error> {
        let b = Vec::<Bound>::deserialize(d)?;
        b.into_iter()
            .map(|x| match x {
                Bound::Num(v) => Ok(v as f32),
                Bound::Text(t) => match t.as_str() {
                    "inf" => Ok(f32::INFINITY),
                    "-inf" => Ok(f32::NEG_INFINITY),
                    "nan" => Ok(f32::NAN),
                    other => Err(serde::de::Error::custom(format!("bad bound `{other}`"))),
                },
            })
            .collect()
    }
}
