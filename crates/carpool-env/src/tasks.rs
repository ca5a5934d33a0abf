//! The built-in tasks: their TOML files under `configs/tasks/` compiled in, so that a
//! task id works wherever the library or the Python wheel goes.

use crate::{EnvError, TaskConfig};

/// A built-in task.
#[derive(Debug, Clone, Copy)]
pub struct BuiltinTask {
    /// The id (`carpool/LaneKeeping-v0`), as Gymnasium registers it.
    pub id: &'static str,
    /// Its file in the repository, named in errors.
    pub file: &'static str,
    /// The file's TOML.
    pub toml: &'static str,
}

/// Every built-in task.
pub const BUILTIN_TASKS: [BuiltinTask; 3] = [
    BuiltinTask {
        id: "carpool/LaneKeeping-v0",
        file: "configs/tasks/lane_keeping.toml",
        toml: include_str!("../../../configs/tasks/lane_keeping.toml"),
    },
    BuiltinTask {
        id: "carpool/LaneKeepingNominal-v0",
        file: "configs/tasks/lane_keeping_nominal.toml",
        toml: include_str!("../../../configs/tasks/lane_keeping_nominal.toml"),
    },
    BuiltinTask {
        id: "carpool/LaneKeepingHard-v0",
        file: "configs/tasks/lane_keeping_hard.toml",
        toml: include_str!("../../../configs/tasks/lane_keeping_hard.toml"),
    },
];

/// The built-in task with this id.
pub fn builtin(id: &str) -> Option<&'static BuiltinTask> {
    BUILTIN_TASKS.iter().find(|t| t.id == id)
}

impl BuiltinTask {
    /// Its config (as its file says; with every split).
    pub fn config(&self) -> Result<TaskConfig, EnvError> {
        TaskConfig::from_toml_str(self.file, self.toml)
    }
}
