//! What an env declares about itself: its observation, action and reward layout.

/// The spaces and names of an env, as data (clients need no config file).
#[derive(Debug, Clone, PartialEq)]
pub struct EnvSpec {
    /// Environment id, e.g. `carpool/LaneKeeping-v0`.
    pub id: String,
    /// One name per observation component, in order.
    pub obs_names: Vec<String>,
    /// Lower bound of each observation component.
    pub obs_low: Vec<f32>,
    /// Upper bound of each observation component.
    pub obs_high: Vec<f32>,
    /// Output gain of each observation component: its value in SI units is the
    /// observation divided by its gain (1/scale when the task normalizes observations,
    /// else 1).
    pub obs_gain: Vec<f64>,
    /// One name per action component, in order.
    pub action_names: Vec<String>,
    /// Lower bound of each action component.
    pub action_low: Vec<f32>,
    /// Upper bound of each action component.
    pub action_high: Vec<f32>,
    /// One name per reward term; the reward is their sum.
    pub reward_terms: Vec<String>,
    /// Steps after which an episode is truncated.
    pub max_episode_steps: u32,
    /// Control period, s.
    pub dt_s: f64,
}

impl EnvSpec {
    /// Observation length.
    pub fn obs_dim(&self) -> usize {
        self.obs_names.len()
    }
    /// Action length.
    pub fn action_dim(&self) -> usize {
        self.action_names.len()
    }
    /// Number of reward terms.
    pub fn n_terms(&self) -> usize {
        self.reward_terms.len()
    }
}
