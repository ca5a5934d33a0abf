//! What happens to an env whose episode ended (Gymnasium's three modes).

/// Autoreset mode, as Gymnasium's `AutoresetMode`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum AutoresetMode {
    /// The step after a done resets the env and returns its first observation, with
    /// reward 0 and both flags false; that step's action is ignored (Gymnasium's default).
    #[default]
    NextStep,
    /// The done step itself resets the env: it returns the first observation of the
    /// next episode and keeps the last one of the ended episode as the final observation.
    SameStep,
    /// Envs are only reset by an explicit masked reset.
    Disabled,
}

impl AutoresetMode {
    /// Parses Gymnasium's names (`next_step`, `same_step`, `disabled`).
    pub fn from_name(name: &str) -> Option<Self> {
        match name.to_ascii_lowercase().as_str() {
            "next_step" | "nextstep" => Some(Self::NextStep),
            "same_step" | "samestep" => Some(Self::SameStep),
            "disabled" => Some(Self::Disabled),
            _ => None,
        }
    }

    /// Gymnasium's name.
    pub fn name(self) -> &'static str {
        match self {
            Self::NextStep => "next_step",
            Self::SameStep => "same_step",
            Self::Disabled => "disabled",
        }
    }
}
