//! The observation vector: named components, their scales and bounds.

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

/// How observations are laid out and scaled.
#[derive(Debug, Clone)]
pub struct ObsLayout {
    /// Names, one per component.
    pub names: Vec<String>,
    /// Natural scale of each component (what normalization divides by and what
    /// observation noise is a fraction of), in the component's unit.
    pub scale: Vec<f64>,
    /// Multiplier applied on output: 1/scale when normalizing, else 1.
    pub(crate) out_gain: Vec<f64>,
    /// Preview distances, m.
    pub(crate) preview_m: Vec<f64>,
}

impl ObsLayout {
    /// The layout for these preview distances and scales.
    pub fn new(preview_m: &[f64], normalize: bool, half_lane_m: f64, max_steer_rad: f64, speed_mps: f64) -> Self {
        let mut names: Vec<String> = FIXED_NAMES.iter().map(|s| (*s).to_owned()).collect();
        // Scales: the lane half-width, 0.2 rad of heading, 1 m/s, 0.5 rad/s, full steer,
        // nominal speed, and 1/50 m⁻¹ (a tight highway curve) for curvature.
        let mut scale = vec![half_lane_m, 0.2, 1.0, 0.5, max_steer_rad, speed_mps.max(1.0)];
        for d in preview_m {
            names.push(format!("curvature_{}m_1pm", fmt_distance(*d)));
            scale.push(0.02);
        }
        let out_gain = scale.iter().map(|s| if normalize { 1.0 / s } else { 1.0 }).collect();
        Self { names, scale, out_gain, preview_m: preview_m.to_vec() }
    }

    /// Number of components.
    pub fn dim(&self) -> usize {
        self.names.len()
    }

    /// Bounds `(low, high)`: e_ψ is wrapped to ±π and steering is within ±max steer;
    /// the rest are unbounded (a vehicle may leave the road by any amount).
    pub fn bounds(&self, max_steer_rad: f64) -> (Vec<f32>, Vec<f32>) {
        let mut low = vec![f32::NEG_INFINITY; self.dim()];
        let mut high = vec![f32::INFINITY; self.dim()];
        let pi = std::f64::consts::PI;
        for (i, bound) in [(E_PSI, pi), (STEER, max_steer_rad)] {
            // Rounded outwards so the f32 observation always lies inside.
            let b = (bound * self.out_gain[i]) as f32;
            let b = if f64::from(b) < bound * self.out_gain[i] { b.next_up() } else { b };
            low[i] = -b;
            high[i] = b;
        }
        (low, high)
    }
}

fn fmt_distance(d: f64) -> String {
    if d.fract() == 0.0 { format!("{d:.0}") } else { format!("{d}").replace('.', "p") }
}
