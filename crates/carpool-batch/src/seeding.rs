//! Seeds given to `reset`, and the per-env streams they select.

use carpool_env::rng::{EnvRng, env_stream};

/// How a reset seeds the envs it resets.
#[derive(Debug, Clone, Copy)]
pub enum Seeds<'a> {
    /// Keep each env's stream where it is (Gymnasium's `seed=None`).
    Continue,
    /// Env i gets the stream of (seed, index_offset + i): the streams of different
    /// indices and of different seeds never coincide.
    Base(u64),
    /// Env i gets the stream of (seeds[i], 0).
    PerEnv(&'a [u64]),
}

impl Seeds<'_> {
    /// The stream env `i` (with global index `global`) starts from, if reseeded.
    pub fn stream(&self, i: usize, global: u64) -> Option<EnvRng> {
        match self {
            Seeds::Continue => None,
            Seeds::Base(seed) => Some(env_stream(*seed, global)),
            Seeds::PerEnv(seeds) => Some(env_stream(seeds[i], 0)),
        }
    }
}
