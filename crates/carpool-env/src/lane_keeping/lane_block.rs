//! A lane group of the lane-keeping task: the vehicles, and what a step reads of each
//! episode, as structure of arrays, so the step's action handling runs on the lane group
//! and touches no per-env bookkeeping.

use carpool_dynamics::{F64x8, LANES, Real, VehicleParams};

use super::vehicle_block::VehicleBlock;
use crate::road::RoadCursor;

/// [`LANES`] envs' state in the lane-keeping task.
#[derive(Debug, Clone, Copy)]
#[repr(C, align(64))]
pub struct LaneBlock {
    /// The vehicles' physics.
    pub vehicles: VehicleBlock,
    /// Arc length at the last projection, m.
    pub s_m: F64x8,
    /// Largest road-wheel angle of each episode's vehicle, rad.
    pub max_steer_rad: F64x8,
    /// Fraction of the gap to the steering command the actuator closes per period
    /// (1 = no lag).
    pub lag_alpha: F64x8,
    /// Observation noise, as a fraction of each component's scale (0 = none).
    pub obs_noise: F64x8,
    /// Index of each lane's road in the pool.
    pub road: [u32; LANES],
    /// Each lane's projection hint.
    pub cursor: [RoadCursor; LANES],
}

impl LaneBlock {
    /// Every lane parked at the origin of road 0 with `vehicle`: finite forever.
    pub fn parked(vehicle: &VehicleParams) -> Self {
        Self {
            vehicles: VehicleBlock::parked(vehicle),
            s_m: F64x8::splat(0.0),
            max_steer_rad: F64x8::splat(vehicle.max_steer_rad),
            lag_alpha: F64x8::splat(1.0),
            obs_noise: F64x8::splat(0.0),
            road: [0; LANES],
            cursor: [RoadCursor::NONE; LANES],
        }
    }
}
