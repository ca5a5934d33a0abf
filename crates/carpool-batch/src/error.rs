//! Typed errors of the batch engine.

/// Why a call to the engine failed. Every variant but [`BatchError::Panicked`] is a
/// rejection that left the engine's state unchanged.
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
    /// A range of envs that a partial step cannot take.
    #[error("env range {start}..{end} of an engine of {num_envs} envs {reason}")]
    EnvRange { start: usize, end: usize, num_envs: usize, reason: &'static str },
    /// `op` (a step) before every env was reset (since the engine was made, or since a
    /// new session of a server began): envs that never were hold no episode. The same
    /// rule in every front end (in process, shared memory, C).
    #[error("{op} before reset: call reset() first ({unreset} of {num_envs} envs have not been reset yet)")]
    NotReset { op: &'static str, unreset: usize, num_envs: usize },
    /// An invalid engine setting.
    #[error("invalid engine setting `{name}` = {value}: {reason}")]
    InvalidSetting { name: &'static str, value: String, reason: &'static str },
    /// The thread pool could not be built.
    #[error("could not start the thread pool: {0}")]
    ThreadPool(String),
    /// Code inside the engine's parallel work panicked during `op` (a bug, in the task or
    /// the engine). Every thread had stopped working on the call when this was returned,
    /// but the envs may be half-updated, so the engine is now poisoned (see
    /// [`BatchError::Poisoned`]).
    #[error(
        "the engine panicked in {op}: {message}; the envs' state is no longer trustworthy, so the engine \
         refuses to step until every env has been reset: reset all envs, or create a new engine"
    )]
    Panicked { op: &'static str, message: String },
    /// `op` was refused because an earlier call panicked and `unreset` of the `num_envs`
    /// envs have not been reset since. Resetting them (a reset with no mask resets all)
    /// or creating a new engine recovers.
    #[error(
        "the engine refused {op}: an earlier {panicked_in} panicked ({message}), and {unreset} of {num_envs} \
         envs have not been reset since; reset all envs, or create a new engine"
    )]
    Poisoned { op: &'static str, panicked_in: &'static str, message: String, unreset: usize, num_envs: usize },
}
