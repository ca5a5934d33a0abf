//! The lane-keeping task's configuration, read from TOML (`configs/tasks/`).
//!
//! Every field has a default (the values of `configs/tasks/lane_keeping.toml`);
//! unknown keys are errors. Overrides use dotted paths (`reward.lateral = 2.0`).

use std::collections::BTreeMap;
use std::path::Path;

use carpool_dynamics::dynamic::LowSpeedBlend;
use carpool_dynamics::{Integrator, TireModel};
use serde::{Deserialize, Serialize};

use crate::EnvError;
use crate::randomization::RandomizationConfig;
use crate::road::RoadSpec;
use crate::splits::{Split, default_splits, merge_table, validate_splits};

/// What to do with a non-finite action.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NonFiniteAction {
    /// Reject the whole step with an error naming the env and value (default).
    #[default]
    Error,
    /// Replace the bad component by 0 and step.
    Zero,
}

/// The road every env drives on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RoadConfig {
    /// How many distinct roads the pool holds (generated roads differ; fixed ones repeat).
    pub pool_size: usize,
    /// Seed of the road pool (roads are part of the task, not of the env seed).
    pub seed: u64,
    /// The road itself; it carries the lane width (default 3.5 m); the episode ends when
    /// |e_y| exceeds half of it.
    pub spec: RoadSpec,
    /// Spread the generated pool from gentle to tight roads: road k of K gets the
    /// curvature bound κ_min·(κ_max/κ_min)^(k/(K−1)), κ_min this (1/m), κ_max the spec's
    /// `max_curvature_1pm`, and its curvature-rate bound in proportion. Left out
    /// (default): every road has the spec's bounds.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_max_curvature_1pm: Option<f64>,
    /// Match each episode's road to its speed V and friction μ: a reset draws its road
    /// uniformly among those whose sharpest curvature κ has V²·κ ≤ this × μ·g (the
    /// gentlest road when none does), so that most curves can be held at constant speed.
    /// μ is the episode's friction with a saturating tire, 1 with the linear one.
    /// 0 (default): any road, whatever the speed.
    pub max_lateral_accel_fraction: f64,
    /// Episode steps an open road keeps ahead of every start, at the top speed (with the
    /// farthest preview): starts are drawn where that much road is left. Left out
    /// (default): `max_episode_steps`. `gymnasium.make` sets it to the task's limit when
    /// its `TimeLimit` takes over the time limit, so the starts stay the task's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_reserve_steps: Option<u32>,
}

impl Default for RoadConfig {
    fn default() -> Self {
        Self {
            pool_size: 16,
            seed: 0,
            spec: RoadSpec::default(),
            min_max_curvature_1pm: None,
            max_lateral_accel_fraction: 0.0,
            start_reserve_steps: None,
        }
    }
}

/// Where an episode starts relative to the road.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InitConfig {
    /// Lateral offset drawn uniformly in ±this, m (default 0.5).
    pub lateral_offset_m: f64,
    /// Heading offset drawn uniformly in ±this, rad (default 0.05).
    pub heading_offset_rad: f64,
}

impl Default for InitConfig {
    fn default() -> Self {
        Self { lateral_offset_m: 0.5, heading_offset_rad: 0.05 }
    }
}

/// How actions become steering (and acceleration).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActionConfig {
    /// Largest steering rate of the actuator, rad/s; 0 = unlimited (default 0).
    pub steer_rate_limit_radps: f64,
    /// First-order actuator time constant, s; 0 = none (default 0).
    pub actuator_lag_s: f64,
    /// Add a second action component, longitudinal acceleration (default false).
    pub longitudinal: bool,
    /// Acceleration at action 1, m/s² (default 3).
    pub max_accel_mps2: f64,
    /// Speed cap when accelerating, m/s (default 40).
    pub max_speed_mps: f64,
    /// Policy for NaN/inf actions (default error).
    pub non_finite: NonFiniteAction,
}

impl Default for ActionConfig {
    fn default() -> Self {
        Self {
            steer_rate_limit_radps: 0.0,
            actuator_lag_s: 0.0,
            longitudinal: false,
            max_accel_mps2: 3.0,
            max_speed_mps: 40.0,
            non_finite: NonFiniteAction::Error,
        }
    }
}

pub use crate::limits::MAX_PREVIEW_DISTANCES;

/// What the agent sees.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObservationConfig {
    /// Distances ahead of the projection at which road curvature is observed, m.
    pub preview_distances_m: Vec<f64>,
    /// Divide each component by its scale (`EnvSpec` documents them) (default false).
    pub normalize: bool,
    /// Past frames k appended to each observation: the k observations the policy saw
    /// before this one and the actions it answered them with, oldest first, then the
    /// count of frames that are real (the rest, after a reset, are zeros); see
    /// [`crate::history`]. 0 (default): the observation alone. At most
    /// [`MAX_HISTORY_STEPS`](crate::limits::MAX_HISTORY_STEPS).
    pub history_steps: u32,
}

impl Default for ObservationConfig {
    fn default() -> Self {
        Self { preview_distances_m: vec![0.0, 10.0, 20.0, 40.0], normalize: false, history_steps: 0 }
    }
}

/// Weights of the reward terms; the reward is their sum.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RewardConfig {
    /// Weight of −(e_y / half lane width)² (default 1).
    pub lateral: f64,
    /// Weight of −e_ψ² with e_ψ in rad (default 1).
    pub heading: f64,
    /// Weight of −(Δδ / max steer)², the change of steering per step (default 1).
    pub steer_rate: f64,
    /// Weight of distance along the road per step over the nominal distance (default 1).
    pub progress: f64,
    /// Paid once (negated) when the vehicle leaves the lane or fails (default 50).
    pub off_lane_penalty: f64,
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self { lateral: 1.0, heading: 1.0, steer_rate: 1.0, progress: 1.0, off_lane_penalty: 50.0 }
    }
}

/// The whole lane-keeping task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TaskConfig {
    /// Environment id reported in the spec.
    pub id: String,
    /// Control period, s (default 0.05).
    pub dt_s: f64,
    /// Integrator of each sub-step (default rk4).
    pub integrator: Integrator,
    /// Sub-steps per control period (default 5).
    pub substeps: u32,
    /// Episode length before truncation, steps (default 1000).
    pub max_episode_steps: u32,
    /// Low-speed blend of the dynamic model.
    pub low_speed_blend: LowSpeedBlend,
    /// Vehicle preset name or preset file (default "sedan").
    pub vehicle: String,
    /// Lateral tire model of both axles: `linear` (Fy = Cα·α, no grip limit; default) or
    /// `fiala` (the brush model, saturating at μ·Fz).
    pub tire: TireModel,
    /// Nominal tire–road friction: the coefficient μ for a saturating tire (dry asphalt
    /// ≈ 0.9–1.0, wet ≈ 0.5–0.7, snow ≈ 0.2–0.3); for the linear tire a factor on both
    /// cornering stiffnesses. Randomization `friction` draws it. > 0, default 1.
    pub friction: f64,
    /// Nominal speed, m/s (default 20).
    pub speed_mps: f64,
    /// Roads.
    pub road: RoadConfig,
    /// Start of an episode.
    pub init: InitConfig,
    /// Actions.
    pub action: ActionConfig,
    /// Observations.
    pub observation: ObservationConfig,
    /// Reward.
    pub reward: RewardConfig,
    /// Domain randomization.
    pub randomization: RandomizationConfig,
    /// Evaluation splits (`train`, `nominal`, `extreme`, ...; see [`crate::splits`]):
    /// default those of `carpool/LaneKeeping-v0`. A config resolved to one split
    /// ([`TaskConfig::with_split`]) has none.
    pub splits: BTreeMap<String, Split>,
    /// Baseline-controller gains tuned for this task: `[controllers.<name>]` tables of
    /// `gain = value` (`name` one of `stanley`, `pure_pursuit`, `lqr`; gains as
    /// `carpool.controllers.make` takes them). A controller made for this task starts from
    /// them, over its own defaults; gains given when it is made win. Default: none.
    pub controllers: BTreeMap<String, BTreeMap<String, f64>>,
}

impl Default for TaskConfig {
    fn default() -> Self {
        Self {
            id: "carpool/LaneKeeping-v0".to_owned(),
            dt_s: 0.05,
            integrator: Integrator::Rk4,
            substeps: 5,
            max_episode_steps: 1000,
            low_speed_blend: LowSpeedBlend::default(),
            vehicle: "sedan".to_owned(),
            tire: TireModel::Linear,
            friction: 1.0,
            speed_mps: 20.0,
            road: RoadConfig::default(),
            init: InitConfig::default(),
            action: ActionConfig::default(),
            observation: ObservationConfig::default(),
            reward: RewardConfig::default(),
            randomization: RandomizationConfig::default(),
            splits: default_splits(),
            controllers: BTreeMap::new(),
        }
    }
}

/// The text of a config file, capped at [`MAX_TOML_BYTES`](crate::limits::MAX_TOML_BYTES);
/// the error names the file.
pub fn read_config_file(path: &Path) -> Result<String, EnvError> {
    crate::limits::read_text_capped(path, crate::limits::MAX_TOML_BYTES)
        .map_err(|message| EnvError::Config { origin: path.display().to_string(), message })
}

/// Sets `path` (dotted) in a TOML table to `value`, creating intermediate tables.
pub fn set_path(root: &mut toml::Table, path: &str, value: toml::Value) -> Result<(), EnvError> {
    let mut parts = path.split('.').peekable();
    let mut table = root;
    while let Some(key) = parts.next() {
        if key.is_empty() {
            return Err(EnvError::invalid("override", path, "", "empty key segment"));
        }
        if parts.peek().is_none() {
            table.insert(key.to_owned(), value);
            return Ok(());
        }
        let entry = table.entry(key.to_owned()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
        table = match entry {
            toml::Value::Table(t) => t,
            other => {
                return Err(EnvError::invalid("override", path, other.to_string(), "is not a table"));
            }
        };
    }
    Ok(())
}

impl TaskConfig {
    /// Parses TOML text; `origin` names it in errors, which also name the line, the key
    /// path (`road.spec.length_m`) and the value.
    pub fn from_toml_str(origin: &str, text: &str) -> Result<Self, EnvError> {
        // Straight from the text (not via a table), so the error knows its line.
        let de = toml::Deserializer::parse(text).map_err(|e| crate::error::syntax_error(origin, e))?;
        let cfg: TaskConfig = serde_path_to_error::deserialize(de).map_err(|e| {
            let table = toml::from_str::<toml::Table>(text).ok();
            crate::error::de_error(origin, Some(text), table.as_ref(), e)
        })?;
        cfg.validate(origin)?;
        Ok(cfg)
    }

    /// From a parsed table (after overrides), validated; errors name the key path and value.
    pub fn from_table(origin: &str, table: toml::Table) -> Result<Self, EnvError> {
        let cfg: TaskConfig = serde_path_to_error::deserialize(toml::Value::Table(table.clone()))
            .map_err(|e| crate::error::de_error(origin, None, Some(&table), e))?;
        cfg.validate(origin)?;
        Ok(cfg)
    }

    /// Reads a TOML file (a regular file of at most
    /// [`MAX_TOML_BYTES`](crate::limits::MAX_TOML_BYTES)).
    pub fn from_file(path: &Path) -> Result<Self, EnvError> {
        let origin = path.display().to_string();
        let text = read_config_file(path)?;
        Self::from_toml_str(&origin, &text)
    }

    /// This config as a TOML table (to apply overrides on top of it).
    pub fn to_table(&self) -> toml::Table {
        toml::Table::try_from(self).expect("a TaskConfig always serializes")
    }

    /// The resolved config as TOML text.
    pub fn to_toml_string(&self) -> String {
        toml::to_string_pretty(self).expect("a TaskConfig always serializes")
    }

    /// Names of this config's splits.
    pub fn split_names(&self) -> Vec<&str> {
        self.splits.keys().map(String::as_str).collect()
    }

    /// This task resolved to split `name`: the split's keys set on top of the task's
    /// ([`crate::splits::Split::set`]), validated; the result has no splits of its own.
    /// `origin` names the task in errors.
    pub fn with_split(&self, origin: &str, name: &str) -> Result<TaskConfig, EnvError> {
        let split = self.splits.get(name).ok_or_else(|| {
            let known = self.split_names().join(", ");
            EnvError::invalid(origin, "split", name, &format!("unknown split; this task has: {known}"))
        })?;
        let origin = format!("{origin}, split {name}");
        let mut table = self.to_table();
        table.remove("splits");
        merge_table(&mut table, &split.set);
        table.insert("splits".to_owned(), toml::Value::Table(toml::Table::new()));
        Self::from_table(&origin, table).map_err(|e| e.in_split(name, &split.set))
    }

    /// Checks every value the types do not: sizes and physical ranges
    /// ([`crate::limits`]), randomized draws within the range of their fixed values, and
    /// every split resolved and checked in turn. The vehicle presets' own draws are checked
    /// when the task is built.
    pub fn validate(&self, origin: &str) -> Result<(), EnvError> {
        self.check(origin)?;
        if !self.splits.is_empty() {
            validate_splits(origin, &self.splits)?;
            for name in self.splits.keys() {
                self.with_split(origin, name)?;
            }
        }
        Ok(())
    }
}
