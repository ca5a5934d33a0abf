//! Evaluation splits of a task, after the default / random / extreme protocol of Packer
//! et al. (2018, "Assessing Generalization in Deep Reinforcement Learning").
//!
//! A task's TOML carries its splits under `[splits.<name>]`: each names the seed its
//! evaluation episodes are drawn with and the config keys it sets on top of the task's
//! (`[splits.<name>.set]`, merged table by table). Every task has three
//! ([`REQUIRED_SPLITS`]):
//!
//! * `train`: the task as written, the randomization agents train on (sets nothing);
//! * `nominal`: no randomization (the nominal vehicle, speed and friction);
//! * `extreme`: parameter ranges disjoint from and outside the train ranges, and
//!   vehicles held out of training: the test of generalization.
//!
//! and, optionally, [`VALIDATION_SPLIT`]: ranges outside the train ranges and disjoint
//! from the extreme ones, with its own eval seed, on which to select checkpoints and stop
//! early, so that `extreme` stays a test that no choice was made on. Every built-in task
//! has one; a task file that writes its own splits may leave it out (it must then set
//! something, and its seed must be its own).
//!
//! A task that leaves `splits` out gets [`default_splits`], those of
//! `carpool/LaneKeeping-v0`.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::EnvError;

/// The splits every task has.
pub const REQUIRED_SPLITS: [&str; 3] = ["train", "nominal", "extreme"];

/// The split to select checkpoints and stop early on (optional; every built-in task has
/// it): outside the train ranges, disjoint from the extreme ones.
pub const VALIDATION_SPLIT: &str = "validation";

/// One evaluation split.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Split {
    /// What the split tests (for tables and docs).
    #[serde(default)]
    pub description: String,
    /// Seed of the evaluation reset: evaluations of this split draw the same episodes
    /// (env i of an evaluation draws from the stream of (eval_seed, i)).
    pub eval_seed: u64,
    /// Config keys the split sets on top of the task's, as TOML tables: merged key by
    /// key, except that a table with a `dist` key (a distribution) or a `kind` key (a
    /// road spec) replaces the task's table whole. Empty for `train`.
    #[serde(default, skip_serializing_if = "toml::Table::is_empty")]
    pub set: toml::Table,
}

/// The splits of `carpool/LaneKeeping-v0`, in the TOML of its file (and of any task
/// that leaves `splits` out). `configs/tasks/lane_keeping.toml` holds the same (tested).
pub const DEFAULT_SPLITS_TOML: &str = r#"
[train]
description = "the randomization agents train on: cornering stiffness x0.7-1.3, mass x0.8-1.25, yaw inertia x0.9-1.1 of the sedan"
eval_seed = 1000

[nominal]
description = "no randomization: the nominal sedan at 20 m/s"
eval_seed = 2000
set = { randomization = { enabled = false } }

[validation]
description = "for checkpoint selection, outside train and disjoint from extreme: the sedan at 21-24 m/s (train 20, extreme 24-30) on held-out roads (road seed 1), train's stiffness, mass and yaw inertia ranges"
eval_seed = 4000

[validation.set.road]
seed = 1

[validation.set.randomization]
enabled = true
speed = { dist = "uniform", low = 21.0, high = 24.0, relative = false }

[extreme]
description = "outside the train ranges: stiffness x0.45-0.7 or x1.3-1.6, mass x0.6-0.8 or x1.25-1.5, yaw inertia x0.75-0.9 or x1.1-1.3, held-out vehicles (compact, suv, light truck), 24-30 m/s"
eval_seed = 3000

[extreme.set.randomization]
enabled = true
presets = [{ name = "compact" }, { name = "suv" }, { name = "light_truck" }]
c_alpha_front = { dist = "uniform", low = 0.45, high = 1.6, exclude = [0.7, 1.3] }
c_alpha_rear = { dist = "uniform", low = 0.45, high = 1.6, exclude = [0.7, 1.3] }
mass = { dist = "uniform", low = 0.6, high = 1.5, exclude = [0.8, 1.25] }
yaw_inertia = { dist = "uniform", low = 0.75, high = 1.3, exclude = [0.9, 1.1] }
speed = { dist = "uniform", low = 24.0, high = 30.0, relative = false }
"#;

/// [`DEFAULT_SPLITS_TOML`], parsed.
pub fn default_splits() -> BTreeMap<String, Split> {
    toml::from_str(DEFAULT_SPLITS_TOML).expect("the default splits parse")
}

/// Checks that the required splits are there and that names are plain identifiers.
pub fn validate_splits(origin: &str, splits: &BTreeMap<String, Split>) -> Result<(), EnvError> {
    for name in REQUIRED_SPLITS {
        if !splits.contains_key(name) {
            return Err(EnvError::invalid(
                origin,
                &format!("splits.{name}"),
                "missing",
                &format!("every task needs the splits {}", REQUIRED_SPLITS.join(", ")),
            ));
        }
    }
    for (name, split) in splits {
        if name.is_empty() || !name.chars().all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_') {
            return Err(EnvError::invalid(origin, "splits", name, "split names are lower-case identifiers"));
        }
        if name == "train" && !split.set.is_empty() {
            return Err(EnvError::invalid(
                origin,
                "splits.train.set",
                toml::Value::Table(split.set.clone()),
                "the train split is the task as written: it sets nothing",
            ));
        }
        if name == VALIDATION_SPLIT {
            if split.set.is_empty() {
                return Err(EnvError::invalid(
                    origin,
                    "splits.validation.set",
                    "{}",
                    "the validation split must set ranges outside the train split's (with nothing set it is the train split)",
                ));
            }
            if let Some((other, _)) = splits.iter().find(|(n, s)| *n != name && s.eval_seed == split.eval_seed) {
                return Err(EnvError::invalid(
                    origin,
                    "splits.validation.eval_seed",
                    split.eval_seed,
                    &format!("the validation split needs its own eval seed; split `{other}` has it too"),
                ));
            }
        }
        if split.set.contains_key("splits") {
            return Err(EnvError::invalid(
                origin,
                &format!("splits.{name}.set.splits"),
                "...",
                "a split cannot set splits",
            ));
        }
    }
    Ok(())
}

/// Merges `over` into `base` as [`Split::set`] documents: tables key by key, except
/// tables with a `dist` or `kind` key, which replace; any other value replaces.
pub fn merge_table(base: &mut toml::Table, over: &toml::Table) {
    for (key, value) in over {
        match (base.get_mut(key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o))
                if !o.contains_key("dist") && !o.contains_key("kind") =>
            {
                merge_table(b, o)
            }
            _ => {
                base.insert(key.clone(), value.clone());
            }
        }
    }
}

/// Merges the overrides `over` into the task table `base` ([`merge_table`]); overrides of
/// `splits.*` on a task that writes no splits apply to the default splits it gets
/// ([`default_splits`]), so `splits.nominal.eval_seed = 7` changes one seed instead of
/// leaving a task with the nominal split alone.
pub fn merge_overrides(base: &mut toml::Table, over: &toml::Table) {
    if over.contains_key("splits") && !base.contains_key("splits") {
        let defaults = toml::Value::try_from(default_splits()).expect("the default splits serialize");
        base.insert("splits".to_owned(), defaults);
    }
    merge_table(base, over);
}
