//! The lane-keeping environment: roads, road errors, the task and its randomization.
//!
//! * [`road`]: centreline tables, builders, projection to road errors (`docs/equations.md` §5).
//! * [`lane_keeping`]: the task — observation, action, reward, termination.
//! * [`history`]: the past frames an observation carries (`observation.history_steps`).
//! * [`randomization`]: per-env parameter draws at reset.
//! * [`config`]: the task's TOML configuration.
//! * [`limits`]: the sizes and physical ranges a config must stay within.
//! * [`splits`]: a task's evaluation splits (train, nominal, extreme).
//! * [`tasks`]: the built-in tasks (their TOML compiled in).
//! * [`block_task`]: what the batch engine needs of a task.
//! * [`controllers`]: classical lateral controllers (Stanley, pure pursuit, LQR) on observation batches.
//! * [`render`]: top-down pictures of one env (tiny-skia).

pub mod block_task;
pub mod config;
pub mod controllers;
pub mod error;
pub mod history;
pub mod lane_keeping;
pub mod limits;
pub mod randomization;
pub mod render;
pub mod rng;
pub mod road;
pub mod spec;
pub mod splits;
pub mod tasks;
mod validate;

pub use block_task::{BlockOut, BlockTask};
pub use config::TaskConfig;
pub use error::EnvError;
pub use lane_keeping::LaneKeeping;
pub use spec::EnvSpec;
