//! The batch engine: N independent envs of one [`BlockTask`], stepped in parallel by the
//! calling thread and the engine's own rayon pool, writing straight into buffers the
//! caller owns.
//!
//! * [`engine`]: [`Engine`], `reset` and `step`.
//! * [`autoreset`]: the three autoreset modes.
//! * [`buffers`]: the caller's output buffers and their checks.
//! * [`seeding`]: how reset seeds map to per-env streams.
//! * [`spin`]: how long the pool's threads busy-wait before they sleep.
//! * [`stepper`]: the thread of asynchronous steps ([`Stepper`]).
//! * [`panic`]: the text of a caught panic ([`panic_message`]).
//!
//! [`BlockTask`]: carpool_env::BlockTask

pub mod autoreset;
pub mod buffers;
pub mod engine;
pub mod error;
pub mod panic;
mod pool;
pub mod seeding;
mod shard;
pub mod spin;
pub mod stepper;

pub use autoreset::AutoresetMode;
pub use buffers::StepBuffers;
pub use engine::{Engine, EngineConfig, check_env_range, check_step_actions};
pub use error::BatchError;
pub use panic::panic_message;
pub use seeding::Seeds;
pub use spin::SpinBudget;
pub use stepper::{JobOutputs, SharedEngine, Stepper, StepperError};
