//! The caller's buffers one step writes into.

use crate::BatchError;

/// Where a step writes. Row i belongs to env i; every slice is row-major.
#[derive(Debug)]
pub struct StepBuffers<'a> {
    /// Observations, `N × obs_dim`.
    pub obs: &'a mut [f32],
    /// Rewards, `N`.
    pub reward: &'a mut [f32],
    /// Terminated flags, `N`.
    pub terminated: &'a mut [bool],
    /// Truncated flags, `N`.
    pub truncated: &'a mut [bool],
    /// Reward terms, `N × n_terms`; `None`: the engine's own scratch (see
    /// [`crate::Engine::last_terms`]).
    pub terms: Option<&'a mut [f32]>,
    /// Task status bits, `N`; `None`: the engine's own scratch.
    pub status: Option<&'a mut [u8]>,
    /// SAME_STEP only: final observations of the envs that ended, `N × obs_dim`
    /// (rows of envs that did not end are left as they were).
    pub final_obs: Option<&'a mut [f32]>,
}

impl<'a> StepBuffers<'a> {
    /// The four required outputs; reward terms and status go to the engine's scratch,
    /// and there is no final-observation buffer (so not for SAME_STEP).
    pub fn new(
        obs: &'a mut [f32],
        reward: &'a mut [f32],
        terminated: &'a mut [bool],
        truncated: &'a mut [bool],
    ) -> Self {
        Self { obs, reward, terminated, truncated, terms: None, status: None, final_obs: None }
    }
}

pub(crate) fn check_len(name: &'static str, got: usize, expected: usize) -> Result<(), BatchError> {
    if got == expected { Ok(()) } else { Err(BatchError::BufferShape { name, expected, got }) }
}
