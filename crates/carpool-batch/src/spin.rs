//! [`SpinBudget`]: how long the engine's threads busy-wait at the two sides of a step's
//! hand-off before they sleep.
//!
//! Waking a sleeping thread costs tens of microseconds in a virtual machine (an
//! inter-processor interrupt and a VM exit), about what a small step costs. So a helper
//! that has finished its share of a step watches for the next one for a while before it
//! sleeps, and the calling thread watches for the helpers to finish before it sleeps.
//! Watching costs a core for that long (yielding it between short bursts): a longer
//! budget saves wake-ups when steps follow each other closely, a shorter one leaves the
//! cores to other work (another engine, the learner) sooner. 0 sleeps at once.

use std::time::Duration;

use crate::BatchError;

/// The spin budgets of one engine's thread pool. Only engines of two or more threads
/// have a pool; with one thread there is no hand-off and nothing spins.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SpinBudget {
    /// How long a helper thread watches for the next step before it sleeps, µs
    /// (default [`SpinBudget::DEFAULT_HELPER_US`] = 200): long enough for a caller that
    /// steps in a loop, short enough to cost nothing noticeable otherwise.
    pub helper_us: u32,
    /// How long the calling thread watches for the helpers to finish a step before it
    /// sleeps, µs (default [`SpinBudget::DEFAULT_CALLER_US`] = 50): they finish about
    /// when it does, since all claim shards from one counter.
    pub caller_us: u32,
}

impl SpinBudget {
    /// Default helper budget, µs.
    pub const DEFAULT_HELPER_US: u32 = 200;
    /// Default caller budget, µs.
    pub const DEFAULT_CALLER_US: u32 = 50;
    /// Largest budget accepted, µs (10 ms): a wake-up costs tens of microseconds, so
    /// spinning longer than this saves nothing and only burns a core.
    pub const MAX_US: u32 = 10_000;

    /// The same budget `us` on both sides.
    pub const fn uniform(us: u32) -> Self {
        Self { helper_us: us, caller_us: us }
    }

    /// No spinning: both sides sleep at once.
    pub const fn none() -> Self {
        Self::uniform(0)
    }

    /// Checks both budgets against [`SpinBudget::MAX_US`].
    pub fn validate(&self) -> Result<(), BatchError> {
        for (name, us) in [("helper_spin_us", self.helper_us), ("caller_spin_us", self.caller_us)] {
            if us > Self::MAX_US {
                return Err(BatchError::InvalidSetting {
                    name,
                    value: us.to_string(),
                    reason: "must be at most 10000 µs (a wake-up costs tens of µs; longer spinning only burns a core)",
                });
            }
        }
        Ok(())
    }

    /// The helper budget as a duration.
    pub fn helper(&self) -> Duration {
        Duration::from_micros(u64::from(self.helper_us))
    }

    /// The caller budget as a duration.
    pub fn caller(&self) -> Duration {
        Duration::from_micros(u64::from(self.caller_us))
    }
}

impl Default for SpinBudget {
    fn default() -> Self {
        Self { helper_us: Self::DEFAULT_HELPER_US, caller_us: Self::DEFAULT_CALLER_US }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_todays_values_and_absurd_budgets_are_rejected_by_name_and_value() {
        assert_eq!(SpinBudget::default(), SpinBudget { helper_us: 200, caller_us: 50 });
        assert!(SpinBudget::uniform(SpinBudget::MAX_US).validate().is_ok());
        assert!(SpinBudget::none().validate().is_ok());
        let err = SpinBudget { helper_us: 200, caller_us: 20_000 }.validate().unwrap_err().to_string();
        assert!(err.contains("caller_spin_us") && err.contains("20000"), "{err}");
        let err = SpinBudget { helper_us: 10_001, caller_us: 0 }.validate().unwrap_err().to_string();
        assert!(err.contains("helper_spin_us") && err.contains("10001"), "{err}");
    }
}
