//! Roads: centreline tables, their builders, and the projection of a vehicle onto its road.
//!
//! * [`Road`]: an immutable table of samples at uniform arc-length spacing joined by exact
//!   arcs, shared by all envs as `Arc<Road>`; [`Road::project`] gives the errors of
//!   `docs/equations.md` §5 (s, e_y, road heading, curvature) in O(1) per step from a per-env
//!   [`RoadCursor`]; [`Road::curvature_at`] and [`Road::pose_at`] give the preview ahead.
//! * [`RoadSpec`]: how to build one (segments, a CSV point file, or the random generator),
//!   from TOML with [`RoadSpec::from_toml_file`].
//! * [`RoadPool`]: the K roads envs draw from on reset.

mod build;
mod error;
pub mod generate;
mod lane_group;
mod lanewise;
pub mod points;
mod pool;
mod projection;
mod spec;
mod spec_de;
mod table;

pub use error::RoadError;
pub use lane_group::project_lanes;
pub use lanewise::{RoadExtent, wrap_angle};
pub use pool::{RoadPool, RoadPoolSpec, road_stream};
pub use projection::{FALLBACK_LATERAL_LANES, MAX_WALK_STEPS, ProjectTrace, Projection, RoadCursor};
pub use spec::{DEFAULT_DS_M, DEFAULT_LANE_WIDTH_M, RoadSpec, Segment, TurnDirection};
pub use table::{Lookahead, MAX_TURN_PER_INTERVAL_RAD, Road, RoadPose, RoadSample, StartPose};

impl RoadPoolSpec {
    /// A pool spec of `count` roads from `road`.
    pub fn new(road: RoadSpec, count: usize) -> Self {
        Self { count, road, min_max_curvature_1pm: None }
    }
}

// The table is shared between threads by reference: keep it so.
const _: fn() = || {
    fn assert_send_sync<T: Send + Sync>() {}
    assert_send_sync::<Road>();
    assert_send_sync::<RoadPool>();
};
