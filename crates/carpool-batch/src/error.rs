//! Typed errors of the batch engine.

/// Why a call to the engine was rejected. The engine's state is unchanged.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BatchError {
    /// The action array has the wrong number of values.
    #[error("actions must have shape ({num_envs}, {action_dim}) = {expected} values, got {got}")]
    ActionShape { num_envs: usize, action_dim: usize, expected: usize, got: usize },
    /// An action component was NaN or infinite.
    #[error("non-finite action {value} for env {env}, component {component}")]
    NonFiniteAction { env: usize, component: usize, value: f32 },
    /// An output buffer has the wrong length.
    #[error("buffer `{name}` must hold {expected} values, got {got}")]
    BufferShape { name: &'static str, expected: usize, got: usize },
    /// A buffer the mode needs was not given.
    #[error("buffer `{name}` is required in {mode} mode")]
    MissingBuffer { name: &'static str, mode: &'static str },
    /// A list of per-env seeds or a mask of the wrong length.
    #[error("`{name}` must have {expected} entries (one per env), got {got}")]
    PerEnvLength { name: &'static str, expected: usize, got: usize },
    /// An invalid engine setting.
    #[error("invalid engine setting `{name}` = {value}: {reason}")]
    InvalidSetting { name: &'static str, value: String, reason: &'static str },
    /// The thread pool could not be built.
    #[error("could not start the thread pool: {0}")]
    ThreadPool(String),
}
