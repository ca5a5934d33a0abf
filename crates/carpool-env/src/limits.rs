//! The bounds a task config must stay within, as documented constants.
//!
//! Two kinds: *sizes* that scale memory or time (checked before anything is allocated or
//! run, so that an absurd value is an error naming it, never an allocation abort or a
//! hang), and *physical ranges* of finite values (so that no accepted config produces
//! inf or NaN). Each is far beyond any real task: only a typo, a unit slip or a fuzzer
//! meets them. `configs/tasks/lane_keeping.toml` and `docs/config_limits.md` state them;
//! every error that cites one prints it.
//!
//! The vehicle's own ranges are [`carpool_dynamics::params::VEHICLE_RANGES`], friction's
//! [`carpool_dynamics::tire::MIN_FRICTION`]..[`carpool_dynamics::tire::MAX_FRICTION`],
//! the sub-step bound [`carpool_dynamics::MAX_SUBSTEPS`].

use std::path::Path;

// ---------------------------------------------------------------------------
// Sizes (memory or time).

/// Most roads in a pool (`road.pool_size`). Every road costs a lookahead row (~400 B)
/// even when a fixed road shares one table.
pub const MAX_POOL_SIZE: usize = 100_000;
/// Most table samples of one road, and of all the distinct tables of a pool together
/// (length / ds per road; a fixed road counts once): ten million samples, ~640 MB, 5000
/// km at the default 0.5 m spacing.
pub const MAX_TABLE_SAMPLES: usize = 10_000_000;
/// Most pieces one road is built from: segments of a segment list, points of a CSV file,
/// and the straights, arcs and transitions of a generated road (`length_m /
/// min_segment_length_m`).
pub const MAX_ROAD_PIECES: usize = 1_000_000;
/// Largest CSV point file, bytes (64 MiB); read with this cap, so a device such as
/// `/dev/zero` or a huge file is an error, not an abort.
pub const MAX_CSV_BYTES: u64 = 64 << 20;
/// Largest TOML file (task, road or vehicle preset), bytes (16 MiB).
pub const MAX_TOML_BYTES: u64 = carpool_dynamics::textfile::MAX_TOML_BYTES;
/// Most steps of an episode (`max_episode_steps`): 1e6 steps are 14 hours at 0.05 s.
pub const MAX_EPISODE_STEPS: u32 = 1_000_000;
/// Most sub-steps per control period (`substeps`).
pub const MAX_SUBSTEPS: u32 = carpool_dynamics::MAX_SUBSTEPS;
/// Most curvature previews of an observation (`observation.preview_distances_m`).
pub const MAX_PREVIEW_DISTANCES: usize = 16;
/// Farthest curvature preview, m.
pub const MAX_PREVIEW_DISTANCE_M: f64 = 10_000.0;
/// Most past frames an observation carries (`observation.history_steps`): each frame is
/// one observation and action (at most 24 values), so a row stays under 1,600 values and
/// an env's history under 7 KB; 3.2 s of past at the default 0.05 s control period.
pub const MAX_HISTORY_STEPS: u32 = 64;
/// Most base presets a randomization draws from (`randomization.presets`).
pub const MAX_PRESETS: usize = 1024;
/// Longest environment id (`id`), bytes.
pub const MAX_ID_BYTES: usize = 256;

// ---------------------------------------------------------------------------
// Physical ranges.

/// Control period `dt_s`, s: 0.1 ms to 1 s.
pub const DT_S: (f64, f64) = (1e-4, 1.0);
/// Every speed, m/s (`speed_mps`, `action.max_speed_mps`, a randomized speed): up to
/// 150 m/s = 540 km/h.
pub const MAX_SPEED_MPS: f64 = 150.0;
/// `action.max_accel_mps2`, m/s²: above 0, at most 100 (10 g).
pub const MAX_ACCEL_MPS2: f64 = 100.0;
/// `action.steer_rate_limit_radps`, rad/s (0 = unlimited).
pub const MAX_STEER_RATE_RADPS: f64 = 100.0;
/// Every actuator time constant, s (`action.actuator_lag_s`, a randomized lag).
pub const MAX_ACTUATOR_LAG_S: f64 = 10.0;
/// `init.heading_offset_rad`, rad: at most π (a start facing backwards).
pub const MAX_HEADING_OFFSET_RAD: f64 = std::f64::consts::PI;
/// `init.lateral_offset_m` is at most this many lane widths (beyond half a lane width
/// the episode ends at once).
pub const MAX_LATERAL_OFFSET_LANES: f64 = 1.0;
/// |weight| of each reward term and `reward.off_lane_penalty`: a reward stays far inside
/// f32.
pub const MAX_REWARD_WEIGHT: f64 = 1e6;
/// Randomized observation noise std, as a fraction of each component's scale.
pub const MAX_OBS_NOISE: f64 = 10.0;
/// Weight of one randomization preset: above 0, at most this.
pub const MAX_PRESET_WEIGHT: f64 = 1e6;
/// `low_speed_blend.blend_speed_mps`, m/s (0 disables the blend).
pub const MAX_BLEND_SPEED_MPS: f64 = 50.0;
/// `low_speed_blend.relaxation_s`, s.
pub const RELAXATION_S: (f64, f64) = (1e-3, 10.0);

/// Road lane width `lane_width_m`, m.
pub const LANE_WIDTH_M: (f64, f64) = (0.1, 100.0);
/// Requested table spacing `ds_m`, m.
pub const DS_M: (f64, f64) = (1e-3, 1e3);
/// Length of one road (a generated road's `length_m`, the sum of a segment list's or a
/// point file's pieces), m: 10,000 km.
pub const MAX_ROAD_LENGTH_M: f64 = 1e7;
/// |x|, |y| of a road's start pose and of every point of a point file, m.
pub const MAX_COORDINATE_M: f64 = 1e7;
/// |heading| of a road's start pose, rad (a full turn either way).
pub const MAX_START_HEADING_RAD: f64 = std::f64::consts::TAU;
/// |curvature| anywhere on a road, 1/m (radius ≥ 0.1 m); the table also needs
/// |curvature|·ds ≤ 0.5 ([`crate::road::MAX_TURN_PER_INTERVAL_RAD`]).
pub const MAX_CURVATURE_1PM: f64 = 10.0;
/// A generated road's `max_curvature_rate_1pm2`, 1/m².
pub const MAX_CURVATURE_RATE_1PM2: f64 = 100.0;

/// Reads a text file of at most `max_bytes`, refusing anything but a regular file (a
/// FIFO would block, a device such as `/dev/zero` never ends). The error says why, the
/// caller names the file.
pub fn read_text_capped(path: &Path, max_bytes: u64) -> Result<String, String> {
    carpool_dynamics::textfile::read_text_capped(path, max_bytes)
}

/// [`read_text_capped`] for bytes (CSV files need not be UTF-8 in their comments).
pub fn read_bytes_capped(path: &Path, max_bytes: u64) -> Result<Vec<u8>, String> {
    carpool_dynamics::textfile::read_bytes_capped(path, max_bytes)
}
