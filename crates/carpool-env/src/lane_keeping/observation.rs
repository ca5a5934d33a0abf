//! The observation vector: named components, their scales and bounds.

use crate::history::HistoryLayout;

/// Status bit: the CG left the lane (|e_y| > half the lane width).
pub const STATUS_OFF_LANE: u8 = 1;
/// Status bit: the vehicle's state became non-finite or absurd; it was terminated.
pub const STATUS_NUMERICAL_FAILURE: u8 = 2;
/// Status bit: the vehicle passed the end of an open road; the episode was truncated.
pub const STATUS_ROAD_END: u8 = 4;

/// Index of each fixed component (curvature previews follow).
pub(crate) const E_Y: usize = 0;
pub(crate) const E_PSI: usize = 1;
pub(crate) const VY: usize = 2;
pub(crate) const YAW_RATE: usize = 3;
pub(crate) const STEER: usize = 4;
pub(crate) const SPEED: usize = 5;
pub(crate) const FIRST_PREVIEW: usize = 6;

/// The fixed components' names, in order.
const FIXED_NAMES: [&str; FIRST_PREVIEW] = ["e_y_m", "e_psi_rad", "vy_mps", "yaw_rate_radps", "steer_rad", "speed_mps"];

/// How observations are laid out and scaled: the observation proper (the fixed
/// components, then the curvature previews), then its history when the task keeps one
/// ([`crate::history`]).
#[derive(Debug, Clone)]
pub struct ObsLayout {
    /// Names, one per component of the row (history included).
    pub names: Vec<String>,
    /// Natural scale of each component of the row (what normalization divides by and
    /// what observation noise is a fraction of), in the component's unit; a history
    /// frame's observation components have the observation's scales, its actions and
    /// the count of real frames scale 1.
    pub scale: Vec<f64>,
    /// Multiplier applied on output: 1/scale when normalizing, else 1 (the history's
    /// observation components hold observations already multiplied).
    pub(crate) out_gain: Vec<f64>,
    /// Preview distances, m.
    pub(crate) preview_m: Vec<f64>,
    /// Where the history sits (k = 0: none).
    pub history: HistoryLayout,
}

impl ObsLayout {
    /// The layout for these preview distances and scales, with `history_steps` past
    /// frames of actions named `action_names`.
    pub fn new(
        preview_m: &[f64],
        normalize: bool,
        half_lane_m: f64,
        max_steer_rad: f64,
        speed_mps: f64,
        history_steps: usize,
        action_names: &[String],
    ) -> Self {
        let mut names: Vec<String> = FIXED_NAMES.iter().map(|s| (*s).to_owned()).collect();
        // Scales: the lane half-width, 0.2 rad of heading, 1 m/s, 0.5 rad/s, full steer,
        // nominal speed, and 1/50 m⁻¹ (a tight highway curve) for curvature.
        let mut scale = vec![half_lane_m, 0.2, 1.0, 0.5, max_steer_rad, speed_mps.max(1.0)];
        for d in preview_m {
            names.push(format!("curvature_{}m_1pm", fmt_distance(*d)));
            scale.push(0.02);
        }
        let history = HistoryLayout { steps: history_steps, obs_dim: names.len(), action_dim: action_names.len() };
        names.extend(history.names(&names, action_names));
        scale.extend(history.expand(&scale, &vec![1.0; action_names.len()], 1.0));
        let out_gain = scale.iter().map(|s| if normalize { 1.0 / s } else { 1.0 }).collect();
        Self { names, scale, out_gain, preview_m: preview_m.to_vec(), history }
    }

    /// Number of components of the row (history included).
    pub fn dim(&self) -> usize {
        self.names.len()
    }

    /// Number of components of the observation proper (before its history).
    pub fn obs_dim(&self) -> usize {
        self.history.obs_dim
    }

    /// Bounds `(low, high)`: e_ψ is wrapped to ±π and steering is within ±max steer;
    /// the rest are unbounded (a vehicle may leave the road by any amount). A history
    /// frame's observation has the observation's bounds, its actions [−1, 1]; the count of
    /// real frames is in [0, k].
    pub fn bounds(&self, max_steer_rad: f64) -> (Vec<f32>, Vec<f32>) {
        let d = self.obs_dim();
        let mut low = vec![f32::NEG_INFINITY; d];
        let mut high = vec![f32::INFINITY; d];
        let pi = std::f64::consts::PI;
        for (i, bound) in [(E_PSI, pi), (STEER, max_steer_rad)] {
            // Rounded outwards so the f32 observation always lies inside.
            let b = (bound * self.out_gain[i]) as f32;
            let b = if f64::from(b) < bound * self.out_gain[i] { b.next_up() } else { b };
            low[i] = -b;
            high[i] = b;
        }
        let a = self.history.action_dim;
        let (low_h, high_h) = (
            self.history.expand(&low, &vec![-1.0; a], 0.0),
            self.history.expand(&high, &vec![1.0; a], self.history.steps as f32),
        );
        low.extend(low_h);
        high.extend(high_h);
        (low, high)
    }
}

fn fmt_distance(d: f64) -> String {
    if d.fract() == 0.0 { format!("{d:.0}") } else { format!("{d}").replace('.', "p") }
}
