//! Domain randomization: each env draws its physics from its own stream at every reset.

use carpool_dynamics::{Num, VehicleParams};
use rand::RngExt;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::EnvError;
use crate::rng::EnvRng;

/// Shape of a parameter distribution.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DistKind {
    /// Uniform on [low, high].
    Uniform,
    /// Normal(mean, std) truncated to [low, high] (by rejection).
    Normal,
    /// exp(Uniform(ln low, ln high)); low > 0.
    LogUniform,
}

/// One randomized quantity: its distribution and whether it scales the nominal value.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParamDist {
    /// Distribution shape.
    pub dist: DistKind,
    /// Lower bound (of the factor when `relative`).
    pub low: f64,
    /// Upper bound (of the factor when `relative`).
    pub high: f64,
    /// Mean of a normal; default the middle of [low, high].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mean: Option<f64>,
    /// Standard deviation of a normal; required for `normal`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub std: Option<f64>,
    /// `true` (default): the draw is a factor of the nominal value; `false`: the value.
    #[serde(default = "yes")]
    pub relative: bool,
    /// `[a, b]` inside [low, high] to leave out, so that draws lie in [low, a] ∪ [b, high]
    /// (uniform over the union; the evaluation splits use it to draw outside the training
    /// range). Uniform only; default none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub exclude: Option<[f64; 2]>,
}

fn yes() -> bool {
    true
}

impl ParamDist {
    /// A uniform factor on [low, high].
    pub fn uniform_factor(low: f64, high: f64) -> Self {
        Self { dist: DistKind::Uniform, low, high, mean: None, std: None, relative: true, exclude: None }
    }

    /// Checks bounds and shape parameters; `key` names the field in errors.
    pub fn validate(&self, origin: &str, key: &str) -> Result<(), EnvError> {
        if !(self.low.is_finite() && self.high.is_finite() && self.low <= self.high) {
            return Err(EnvError::invalid(
                origin,
                &format!("{key}.low/high"),
                format!("[{}, {}]", Num(self.low), Num(self.high)),
                "need finite low <= high",
            ));
        }
        if let Some([a, b]) = self.exclude {
            if self.dist != DistKind::Uniform {
                return Err(EnvError::invalid(
                    origin,
                    &format!("{key}.exclude"),
                    format!("[{a}, {b}]"),
                    "is only supported with dist = \"uniform\"",
                ));
            }
            if !(a.is_finite() && b.is_finite() && self.low <= a && a < b && b <= self.high && self.low < self.high)
                || (a == self.low && b == self.high)
            {
                return Err(EnvError::invalid(
                    origin,
                    &format!("{key}.exclude"),
                    format!("[{a}, {b}]"),
                    &format!(
                        "must be a gap [a, b] with low = {} <= a < b <= high = {}, leaving some of the range",
                        self.low, self.high
                    ),
                ));
            }
        }
        if self.dist == DistKind::LogUniform && self.low <= 0.0 {
            return Err(EnvError::invalid(origin, &format!("{key}.low"), Num(self.low), "log_uniform needs low > 0"));
        }
        if self.dist == DistKind::Normal {
            match self.std {
                Some(s) if s.is_finite() && s > 0.0 => {}
                other => {
                    return Err(EnvError::invalid(
                        origin,
                        &format!("{key}.std"),
                        format!("{other:?}"),
                        "normal needs std > 0",
                    ));
                }
            }
            if let Some(m) = self.mean.filter(|m| !m.is_finite()) {
                return Err(EnvError::invalid(origin, &format!("{key}.mean"), Num(m), "must be finite"));
            }
        }
        Ok(())
    }

    /// One draw; `nominal` is the value a relative draw scales.
    pub fn sample(&self, rng: &mut EnvRng, nominal: f64) -> f64 {
        let v = match self.dist {
            DistKind::Uniform => match self.exclude {
                None => self.low + (self.high - self.low) * rng.random::<f64>(),
                Some([a, b]) => {
                    // One uniform draw over the kept length, mapped across the gap.
                    let x = self.low + ((a - self.low) + (self.high - b)) * rng.random::<f64>();
                    if x < a { x } else { x - a + b }
                }
            },
            DistKind::LogUniform => {
                let (a, b) = (self.low.ln(), self.high.ln());
                (a + (b - a) * rng.random::<f64>()).exp()
            }
            DistKind::Normal => {
                let mean = self.mean.unwrap_or(0.5 * (self.low + self.high));
                let std = self.std.unwrap_or(1.0);
                // Rejection keeps the truncated shape; the cap bounds the work when the
                // window is far in a tail (then the draw is clamped into it).
                let mut x = mean;
                for _ in 0..64 {
                    let z: f64 = StandardNormal.sample(rng);
                    x = mean + std * z;
                    if (self.low..=self.high).contains(&x) {
                        break;
                    }
                }
                x.clamp(self.low, self.high)
            }
        };
        if self.relative { v * nominal } else { v }
    }
}

/// A preset and its weight in the draw.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WeightedPreset {
    /// Built-in preset name or path of a preset TOML file.
    pub name: String,
    /// Relative weight (> 0).
    #[serde(default = "one")]
    pub weight: f64,
}

fn one() -> f64 {
    1.0
}

/// What is randomized at each reset. Every quantity left out stays nominal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RandomizationConfig {
    /// Master switch; `false` gives exactly the nominal vehicle (default true).
    pub enabled: bool,
    /// Presets to draw the base vehicle from, by weight; empty: the task's vehicle.
    pub presets: Vec<WeightedPreset>,
    /// Front axle cornering stiffness Cαf.
    pub c_alpha_front: Option<ParamDist>,
    /// Rear axle cornering stiffness Cαr.
    pub c_alpha_rear: Option<ParamDist>,
    /// Mass m.
    pub mass: Option<ParamDist>,
    /// Yaw inertia Iz (a factor on top of the mass scaling when it follows mass).
    pub yaw_inertia: Option<ParamDist>,
    /// Scale Iz with m (fixed radius of gyration) before applying `yaw_inertia`.
    pub yaw_inertia_follows_mass: bool,
    /// Longitudinal speed at reset (nominal: the task's speed), m/s.
    pub speed: Option<ParamDist>,
    /// Factor on lf at fixed wheelbase (moves the CG), lr = L − lf.
    pub cg_position: Option<ParamDist>,
    /// Tire–road friction (nominal: the task's `friction`): the coefficient μ for a
    /// saturating tire; for the linear tire a factor scaling both cornering stiffnesses.
    pub friction: Option<ParamDist>,
    /// Observation noise, std as a fraction of each component's scale (absolute).
    pub obs_noise: Option<ParamDist>,
    /// First-order steering actuator time constant, s (absolute; nominal: the task's).
    pub actuator_lag_s: Option<ParamDist>,
}

impl Default for RandomizationConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            presets: Vec::new(),
            c_alpha_front: Some(ParamDist::uniform_factor(0.7, 1.3)),
            c_alpha_rear: Some(ParamDist::uniform_factor(0.7, 1.3)),
            mass: Some(ParamDist::uniform_factor(0.8, 1.25)),
            yaw_inertia: Some(ParamDist::uniform_factor(0.9, 1.1)),
            yaw_inertia_follows_mass: true,
            speed: None,
            cg_position: None,
            friction: None,
            obs_noise: None,
            actuator_lag_s: None,
        }
    }
}

/// The physical parameters one env drives an episode with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeParams {
    /// The vehicle, after randomization.
    pub vehicle: VehicleParams,
    /// Index of the base preset in the task's preset list.
    pub preset_index: u32,
    /// Speed at reset, m/s.
    pub speed_mps: f64,
    /// Tire–road friction: μ for a saturating tire; for the linear tire the factor that
    /// was applied to both stiffnesses (1 = nominal).
    pub friction: f64,
    /// Observation noise std, fraction of each component's scale.
    pub obs_noise: f64,
    /// Steering actuator time constant, s (0 = no lag).
    pub actuator_lag_s: f64,
}

/// The nominal values randomization starts from.
#[derive(Debug, Clone)]
pub struct Nominal {
    /// The task's vehicle: what every env drives with randomization off.
    pub vehicle: VehicleParams,
    /// Base vehicles to draw from and their cumulative weights (never empty).
    pub presets: Vec<(VehicleParams, f64)>,
    /// Speed, m/s.
    pub speed_mps: f64,
    /// Actuator lag, s.
    pub actuator_lag_s: f64,
    /// Friction (μ, or the linear tire's stiffness factor).
    pub friction: f64,
    /// Whether `friction` is a grip limit (a saturating tire) rather than a stiffness
    /// factor (the linear tire).
    pub friction_is_grip: bool,
}

impl RandomizationConfig {
    /// Checks every distribution and weight.
    pub fn validate(&self, origin: &str) -> Result<(), EnvError> {
        let dists = [
            ("c_alpha_front", &self.c_alpha_front),
            ("c_alpha_rear", &self.c_alpha_rear),
            ("mass", &self.mass),
            ("yaw_inertia", &self.yaw_inertia),
            ("speed", &self.speed),
            ("cg_position", &self.cg_position),
            ("friction", &self.friction),
            ("obs_noise", &self.obs_noise),
            ("actuator_lag_s", &self.actuator_lag_s),
        ];
        for (i, (key, d)) in dists.into_iter().enumerate() {
            if let Some(d) = d {
                d.validate(origin, &format!("randomization.{key}"))?;
                // The first seven scale physical quantities that must stay positive.
                if i < 7 && d.low <= 0.0 && key != "speed" {
                    return Err(EnvError::invalid(
                        origin,
                        &format!("randomization.{key}.low"),
                        Num(d.low),
                        "must be > 0 (the quantity must stay positive)",
                    ));
                }
            }
        }
        for p in &self.presets {
            if !(p.weight.is_finite() && p.weight > 0.0) {
                return Err(EnvError::invalid(
                    origin,
                    &format!("randomization.presets[{}].weight", p.name),
                    Num(p.weight),
                    "must be > 0",
                ));
            }
        }
        Ok(())
    }

    /// The nominal episode: the task's vehicle, nothing drawn.
    pub fn nominal(nominal: &Nominal) -> EpisodeParams {
        let mut vehicle = nominal.vehicle;
        if !nominal.friction_is_grip {
            vehicle.c_alpha_front_n_per_rad *= nominal.friction;
            vehicle.c_alpha_rear_n_per_rad *= nominal.friction;
        }
        EpisodeParams {
            vehicle,
            preset_index: 0,
            speed_mps: nominal.speed_mps,
            friction: nominal.friction,
            obs_noise: 0.0,
            actuator_lag_s: nominal.actuator_lag_s,
        }
    }

    /// Draws one episode's parameters. The draw order is fixed, so a stream gives the
    /// same parameters whatever else is configured off.
    pub fn draw(&self, nominal: &Nominal, rng: &mut EnvRng) -> EpisodeParams {
        if !self.enabled {
            return Self::nominal(nominal);
        }
        let total = nominal.presets.last().map_or(1.0, |p| p.1);
        let u = rng.random::<f64>() * total;
        let preset_index = nominal.presets.iter().position(|p| u < p.1).unwrap_or(nominal.presets.len() - 1);
        let base = nominal.presets[preset_index].0;
        let mut draw = |d: &Option<ParamDist>, nom: f64| -> f64 { d.as_ref().map_or(nom, |d| d.sample(rng, nom)) };
        let mut v = base;
        v.c_alpha_front_n_per_rad = draw(&self.c_alpha_front, base.c_alpha_front_n_per_rad);
        v.c_alpha_rear_n_per_rad = draw(&self.c_alpha_rear, base.c_alpha_rear_n_per_rad);
        v.mass_kg = draw(&self.mass, base.mass_kg);
        let iz_nominal = if self.yaw_inertia_follows_mass {
            base.yaw_inertia_kgm2 * v.mass_kg / base.mass_kg
        } else {
            base.yaw_inertia_kgm2
        };
        v.yaw_inertia_kgm2 = draw(&self.yaw_inertia, iz_nominal);
        let speed_mps = draw(&self.speed, nominal.speed_mps);
        let wheelbase = base.wheelbase_m();
        let lf = draw(&self.cg_position, base.lf_m).clamp(0.05 * wheelbase, 0.95 * wheelbase);
        v.lf_m = lf;
        v.lr_m = wheelbase - lf;
        let friction = draw(&self.friction, nominal.friction);
        if !nominal.friction_is_grip {
            v.c_alpha_front_n_per_rad *= friction;
            v.c_alpha_rear_n_per_rad *= friction;
        }
        let obs_noise = draw(&self.obs_noise, 0.0).max(0.0);
        let actuator_lag_s = draw(&self.actuator_lag_s, nominal.actuator_lag_s).max(0.0);
        EpisodeParams { vehicle: v, preset_index: preset_index as u32, speed_mps, friction, obs_noise, actuator_lag_s }
    }
}
