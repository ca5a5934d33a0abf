//! Per-env random streams: env i's stream is derived from (seed, i) alone, so the
//! same seed gives the same draws whatever the thread count, chunking or placement.

use rand_core::SeedableRng;

/// The random generator each env owns (16 bytes of state).
pub type EnvRng = rand_pcg::Pcg64Mcg;

/// SplitMix64's finalizer: a bijection on u64 that scatters nearby inputs.
fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The stream of env `index` under `seed`. Distinct (seed, index) pairs give distinct
/// 128-bit states, so `seed + k` for a neighbouring worker never aliases another
/// worker's envs (as `seed + index` would).
pub fn env_stream(seed: u64, index: u64) -> EnvRng {
    let hi = splitmix64(seed);
    let lo = splitmix64(index ^ 0xD1B5_4A32_D192_ED03);
    let state = (u128::from(hi) << 64) | u128::from(lo);
    EnvRng::from_seed(state.to_le_bytes())
}

/// A stream for task-level construction (the road pool), apart from every env's.
pub fn task_stream(seed: u64, purpose: u64) -> EnvRng {
    env_stream(seed ^ 0xA076_1D64_78BD_642F, purpose.wrapping_add(1 << 63))
}
