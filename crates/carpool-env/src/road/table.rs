//! The road table: uniform arc-length samples joined by exact circular arcs, the types
//! that describe it, and lookups along it by arc length. It is built in `build.rs` and
//! projected onto in `projection.rs` (`docs/equations.md` §5).

use std::fmt;

use carpool_dynamics::math::sin_cos;
use rand::{Rng, RngExt};

use super::build::arc_step;

/// Largest turn per table interval, rad (|κ|·ds). Beyond it the piecewise-arc table stops
/// being a useful approximation of a clothoid and the walk's slabs get thin.
pub const MAX_TURN_PER_INTERVAL_RAD: f64 = 0.5;

/// The pose the road starts at (of its first sample).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StartPose {
    /// x of the first centreline point, m.
    #[serde(default)]
    pub x_m: f64,
    /// y of the first centreline point, m.
    #[serde(default)]
    pub y_m: f64,
    /// Heading of the centreline at the start, counter-clockwise from +x, rad.
    #[serde(default)]
    pub heading_rad: f64,
}

impl Default for StartPose {
    fn default() -> Self {
        Self { x_m: 0.0, y_m: 0.0, heading_rad: 0.0 }
    }
}

/// One piece of a road's curvature profile: curvature changes linearly in arc length from
/// `kappa_start_1pm` to `kappa_end_1pm` over `length_m` (equal ends: straight or arc).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Piece {
    /// Arc length of the piece, m.
    pub length_m: f64,
    /// Curvature at the start, 1/m (left positive).
    pub kappa_start_1pm: f64,
    /// Curvature at the end, 1/m.
    pub kappa_end_1pm: f64,
}

impl Piece {
    /// Heading change over the first `u` m of the piece, rad (exact).
    #[inline]
    pub(super) fn turn(&self, u: f64) -> f64 {
        let dk = self.kappa_end_1pm - self.kappa_start_1pm;
        self.kappa_start_1pm * u + dk * u * u / (2.0 * self.length_m)
    }
}

/// How a closed road's closure is treated when the table is built.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Closure {
    /// An open road: two ends.
    Open,
    /// A closed road whose pieces must close exactly (a segment list): a miss is an error.
    Strict,
    /// A closed road whose pieces close only approximately by construction (a point list):
    /// the residual is spread along the road.
    Spread,
}

/// One table sample: the centreline pose at s = i·ds and the curvature of the interval that
/// starts here. 48 bytes, so one interval's data is one cache line's worth or less.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RoadSample {
    /// x of the centreline point, m.
    pub x_m: f64,
    /// y of the centreline point, m.
    pub y_m: f64,
    /// Heading of the centreline, rad, continuous along the road (not wrapped).
    pub heading_rad: f64,
    /// cos of the heading (stored so that a projection needs no trigonometry but one atan2).
    pub cos_heading: f64,
    /// sin of the heading.
    pub sin_heading: f64,
    /// Curvature of the interval [s_i, s_i + ds], an exact circular arc (0: straight), 1/m,
    /// left turns positive. On the last sample of an open road: that of the last interval.
    pub curvature_1pm: f64,
}

/// A centreline pose at some arc length.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RoadPose {
    /// Arc length along the road (wrapped into [0, length) on closed roads), m.
    pub s_m: f64,
    /// x of the centreline point, m.
    pub x_m: f64,
    /// y of the centreline point, m.
    pub y_m: f64,
    /// Heading of the centreline, rad (continuous along the road, not wrapped).
    pub heading_rad: f64,
    /// Curvature of the road here, 1/m, left turns positive.
    pub curvature_1pm: f64,
}

impl RoadPose {
    /// The point `offset_m` to the left of this pose (negative: right), as (x_m, y_m):
    /// lane edges are at ±lane_width/2.
    pub fn offset(&self, offset_m: f64) -> (f64, f64) {
        let (s, c) = sin_cos::<f64>(self.heading_rad);
        (self.x_m - offset_m * s, self.y_m + offset_m * c)
    }
}

/// A road: its centreline as a table of samples at uniform arc-length spacing, and its lane
/// width. Immutable; share it between envs as `Arc<Road>`.
///
/// Interval i, [s_i, s_i + ds], is an exact circular arc of curvature κ_i from sample i (a
/// straight when κ_i = 0), so straights and constant-radius arcs are represented exactly.
/// The sample headings are the exact headings of the road's curvature profile, and κ_i is
/// the mean curvature over the interval, (θ_{i+1} − θ_i)/ds: a clothoid becomes piecewise
/// arcs with its midpoint curvature (position error O(ds²) per unit length), and an interval
/// holding a boundary between pieces gets their length-weighted mean curvature (position error
/// ≤ ds²·|Δκ|/8 at that boundary, heading still exact at the samples).
#[derive(Clone)]
pub struct Road {
    /// n + 1 samples (n intervals); on a closed road the last equals the first (heading
    /// +2πk).
    pub(super) samples: Vec<RoadSample>,
    /// The samples' curvatures again, packed: the previews read them far ahead of the
    /// vehicle, and eight to a cache line they miss a sixth as often as the samples do.
    pub(super) curvature_1pm: Vec<f64>,
    pub(super) intervals: usize,
    pub(super) ds_m: f64,
    pub(super) inv_ds: f64,
    pub(super) length_m: f64,
    pub(super) inv_length: f64,
    pub(super) closed: bool,
    pub(super) lane_width_m: f64,
    pub(super) fallback_lateral_m: f64,
}

impl fmt::Debug for Road {
    // The table can be thousands of samples: summarize it.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Road")
            .field("length_m", &self.length_m)
            .field("ds_m", &self.ds_m)
            .field("intervals", &self.intervals)
            .field("closed", &self.closed)
            .field("lane_width_m", &self.lane_width_m)
            .finish_non_exhaustive()
    }
}

impl Road {
    /// Total centreline length, m.
    pub fn length_m(&self) -> f64 {
        self.length_m
    }

    /// Whether the road is a closed circuit (s wraps at `length_m`).
    pub fn is_closed(&self) -> bool {
        self.closed
    }

    /// Lane width, m: the lane edges are at e_y = ±lane_width/2.
    pub fn lane_width_m(&self) -> f64 {
        self.lane_width_m
    }

    /// Actual sample spacing, m: the largest spacing ≤ the requested one that divides the
    /// length into whole intervals.
    pub fn ds_m(&self) -> f64 {
        self.ds_m
    }

    /// Number of intervals n (there are n + 1 samples).
    pub fn interval_count(&self) -> usize {
        self.intervals
    }

    /// The raw table, n + 1 samples (on a closed road the last repeats the first).
    pub fn table(&self) -> &[RoadSample] {
        &self.samples
    }

    /// The centreline at every sample, s = 0, ds, …, length (closed: the last repeats the
    /// first, so a renderer can draw a closed polyline). Use [`RoadPose::offset`] for the lane
    /// edges.
    pub fn samples(&self) -> impl ExactSizeIterator<Item = RoadPose> + '_ {
        self.samples.iter().enumerate().map(move |(i, smp)| RoadPose {
            s_m: i as f64 * self.ds_m,
            x_m: smp.x_m,
            y_m: smp.y_m,
            heading_rad: smp.heading_rad,
            curvature_1pm: smp.curvature_1pm,
        })
    }

    /// The arc length `s_m` brought onto the road: wrapped into [0, length) when closed,
    /// clamped to [0, length] when open. NaN stays NaN.
    #[inline(always)]
    pub fn normalize_s(&self, s_m: f64) -> f64 {
        if self.closed {
            // floor instead of rem_euclid (a libm fmod call): this is on the step path.
            let s = s_m - self.length_m * (s_m * self.inv_length).floor();
            // Rounding can land on either edge of [0, length).
            if s >= self.length_m || s < 0.0 { 0.0 } else { s }
        } else {
            s_m.clamp(0.0, self.length_m)
        }
    }

    /// Interval holding the (normalized) arc length s, and the arc length into it.
    #[inline(always)]
    pub(super) fn locate(&self, s_m: f64) -> (usize, f64) {
        let s = self.normalize_s(s_m);
        // `as usize` saturates (NaN → 0), so the index is always in range.
        let i = ((s * self.inv_ds) as usize).min(self.intervals - 1);
        (i, s - i as f64 * self.ds_m)
    }

    /// Road curvature at arc length `s_m`, 1/m. O(1). Closed roads wrap s; open roads clamp
    /// it to [0, length].
    #[inline(always)]
    pub fn curvature_at(&self, s_m: f64) -> f64 {
        self.curvature_1pm[self.locate(s_m).0]
    }

    /// A fixed distance ahead on this road, split for [`Road::curvature_ahead`].
    pub fn lookahead(&self, distance_m: f64) -> Lookahead {
        let mut whole = (distance_m * self.inv_ds).floor();
        let mut rest_m = distance_m - whole * self.ds_m;
        // The rounding of the product can leave the rest just outside [0, ds).
        if rest_m >= self.ds_m {
            whole += 1.0;
            rest_m -= self.ds_m;
        } else if rest_m < 0.0 {
            whole -= 1.0;
            rest_m += self.ds_m;
        }
        // `as usize` saturates; beyond an open road's length every preview is its end.
        let intervals = whole.max(0.0) as usize;
        let intervals = if self.closed { intervals % self.intervals } else { intervals.min(self.intervals) };
        Lookahead { distance_m, intervals, rest_m }
    }

    /// Road curvature `ahead` of a projected point, 1/m: of the interval holding its
    /// s + the distance, given the interval the projection's cursor points at and its
    /// [`Projection::s_local_m`]. The same as `curvature_at(s + distance)` but for the
    /// rounding at interval boundaries, in integer arithmetic; past an open road's end it
    /// takes [`Road::curvature_at`] itself.
    #[inline(always)]
    pub fn curvature_ahead(&self, interval: usize, s_local_m: f64, ahead: &Lookahead) -> f64 {
        if !(s_local_m >= 0.0 && s_local_m < self.ds_m && interval < self.intervals) {
            return self.curvature_at(interval as f64 * self.ds_m + s_local_m + ahead.distance_m);
        }
        let k = interval + ahead.intervals + usize::from(s_local_m + ahead.rest_m >= self.ds_m);
        // Both terms are at most the interval count: closed, one wrap is enough.
        let k = if self.closed {
            if k >= self.intervals { k - self.intervals } else { k }
        } else {
            k.min(self.intervals - 1)
        };
        self.curvature_1pm[k]
    }

    /// Centreline pose at arc length `s_m`, exact on the table's arcs. O(1). Closed roads
    /// wrap s; open roads clamp it to [0, length].
    pub fn pose_at(&self, s_m: f64) -> RoadPose {
        let (i, u) = self.locate(s_m);
        let smp = &self.samples[i];
        let k = smp.curvature_1pm;
        let (dx, dy) = arc_step(smp.heading_rad, k, u);
        RoadPose {
            s_m: i as f64 * self.ds_m + u,
            x_m: smp.x_m + dx,
            y_m: smp.y_m + dy,
            heading_rad: smp.heading_rad + k * u,
            curvature_1pm: k,
        }
    }

    /// A uniformly random start arc length, m: in [0, length) on a closed road, in
    /// [0, length − reserve_m] on an open one (`reserve_m` keeps room for the episode and
    /// the preview; clamped so the range is never empty).
    pub fn random_start_s<R: Rng + ?Sized>(&self, rng: &mut R, reserve_m: f64) -> f64 {
        let u: f64 = rng.random();
        if self.closed {
            self.normalize_s(u * self.length_m)
        } else {
            u * (self.length_m - reserve_m.max(0.0)).max(0.0)
        }
    }
}

/// A distance ahead along one road as whole table intervals and the rest
/// ([`Road::lookahead`]), so that each preview is an index addition.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Lookahead {
    /// The distance, m.
    distance_m: f64,
    /// Whole intervals in it (modulo the interval count on a closed road, at most the
    /// count on an open one).
    intervals: usize,
    /// The rest, in [0, ds), m.
    rest_m: f64,
}
