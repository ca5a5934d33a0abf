//! The projection of a lane group: eight vehicles, each on its own road, at once.

use carpool_dynamics::{F64x8, LANES, Mask8, Real};

use super::lanewise::{IntervalStart, RoadExtent};
use super::projection::{Projection, RoadCursor};
use super::table::Road;

impl IntervalStart<F64x8> {
    fn set_lane(&mut self, i: usize, v: &IntervalStart<f64>) {
        self.s_m.set_lane(i, v.s_m);
        self.x_m.set_lane(i, v.x_m);
        self.y_m.set_lane(i, v.y_m);
        self.cos_heading.set_lane(i, v.cos_heading);
        self.sin_heading.set_lane(i, v.sin_heading);
        self.heading_rad.set_lane(i, v.heading_rad);
        self.curvature_1pm.set_lane(i, v.curvature_1pm);
    }
}

impl Projection<F64x8> {
    /// Lane `i`'s projection.
    pub fn lane(&self, i: usize) -> Projection {
        Projection {
            s_m: self.s_m.lane(i),
            e_y_m: self.e_y_m.lane(i),
            heading_rad: self.heading_rad.lane(i),
            curvature_1pm: self.curvature_1pm.lane(i),
            s_local_m: self.s_local_m.lane(i),
            beyond_end: self.beyond_end.lane(i),
        }
    }

    /// Sets lane `i`'s projection.
    pub fn set_lane(&mut self, i: usize, p: &Projection) {
        self.s_m.set_lane(i, p.s_m);
        self.e_y_m.set_lane(i, p.e_y_m);
        self.heading_rad.set_lane(i, p.heading_rad);
        self.curvature_1pm.set_lane(i, p.curvature_1pm);
        self.s_local_m.set_lane(i, p.s_local_m);
        self.beyond_end.set_lane(i, p.beyond_end);
    }
}

impl RoadExtent<F64x8> {
    /// Lane i's road's extent, for the lanes whose bit is set in `active`; a 1 m open
    /// road in the others.
    #[inline(always)]
    pub fn of_lanes(roads: &[&Road; LANES], active: u8) -> Self {
        let mut out = Self { length_m: F64x8::splat(1.0), closed: Mask8::splat(false) };
        for i in 0..LANES {
            if active & (1 << i) != 0 {
                let e = roads[i].extent();
                out.length_m.set_lane(i, e.length_m);
                out.closed.set_lane(i, e.closed);
            }
        }
        out
    }
}

/// Projects lane i's point `(x[i], y[i])` onto `roads[i]` from `cursors[i]`, for the lanes
/// whose bit is set in `active`, and moves their cursors on. Other lanes' results are
/// unspecified and their cursors stay as they are. `extent` is
/// [`RoadExtent::of_lanes`]`(roads, active)`, which the caller keeps for its own
/// arc-length arithmetic.
///
/// Each lane gets exactly the bits [`Road::project`] gives it alone: the walk (a search)
/// runs lane by lane, the geometry on the whole group with the same branch-free
/// arithmetic, and a lane the walk cannot settle, or settles too far off the centreline,
/// takes [`Road::project`] itself.
#[inline(always)]
pub fn project_lanes(
    roads: &[&Road; LANES],
    extent: &RoadExtent<F64x8>,
    x_m: F64x8,
    y_m: F64x8,
    cursors: &mut [RoadCursor; LANES],
    active: u8,
) -> Projection<F64x8> {
    let zero = F64x8::splat(0.0);
    let mut start = IntervalStart {
        s_m: zero,
        x_m: zero,
        y_m: zero,
        cos_heading: F64x8::splat(1.0),
        sin_heading: zero,
        heading_rad: zero,
        curvature_1pm: zero,
    };
    let mut settled = [None; LANES];
    for i in 0..LANES {
        if active & (1 << i) == 0 {
            continue;
        }
        let road = roads[i];
        settled[i] = road.walk_from(cursors[i], x_m.lane(i), y_m.lane(i));
        if let Some(j) = settled[i] {
            start.set_lane(i, &road.interval_start(j));
        }
    }
    let (s_loc, e_y) = start.local(x_m, y_m);
    let mut out = start.finish(s_loc, e_y, *extent);
    for i in 0..LANES {
        if active & (1 << i) == 0 {
            continue;
        }
        match settled[i] {
            Some(j) if e_y.lane(i).abs() <= roads[i].fallback_lateral_m() => cursors[i] = Road::cursor_of(j),
            _ => out.set_lane(i, &roads[i].project(x_m.lane(i), y_m.lane(i), &mut cursors[i])),
        }
    }
    out
}
