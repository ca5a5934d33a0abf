//! The road table: uniform arc-length samples joined by exact circular arcs, and the
//! projection of a point onto it.

use std::f64::consts::TAU;
use std::fmt;

use carpool_dynamics::Real;
use carpool_dynamics::math::{atan2, sin_cos};
use rand::{Rng, RngExt};

use super::error::{RoadError, positive};
use crate::limits::{
    MAX_COORDINATE_M, MAX_CURVATURE_1PM, MAX_ROAD_LENGTH_M, MAX_ROAD_PIECES, MAX_START_HEADING_RAD, MAX_TABLE_SAMPLES,
};

/// Most interval steps the per-step walk takes before it gives up and falls back to the
/// global search. A vehicle at 40 m/s with a 0.1 s period moves 4 m = 8 intervals at the
/// default 0.5 m spacing, so 16 keeps every plausible step on the fast path.
pub const MAX_WALK_STEPS: u32 = 16;

/// A projection whose |e_y| exceeds this many lane widths is re-checked by the global search:
/// on a curved road a far point can sit in the normal slab of a nearby interval (across an
/// oval, say) after a teleport the walk cannot see, and the walk alone would accept it.
pub const FALLBACK_LATERAL_LANES: f64 = 2.0;

/// Below this |κ| (1/m) a projection off the series takes `a/(1−κb)` for
/// `atan2(κa, 1−κb)/κ`, which would divide 0 by 0 at κ = 0.
const TINY_CURVATURE_1PM: f64 = 1e-9;

/// Below this |κ·s| the local projection takes atan's series to t⁸: the first term it
/// drops, t¹⁰/11, is below 9e-18 of the result (an interval has |κ·s| ≤ κ_max·ds ≈ 0.01).
const ARC_SERIES_MAX: f64 = 0.025;

/// Largest turn per table interval, rad (|κ|·ds). Beyond it the piecewise-arc table stops
/// being a useful approximation of a clothoid and the walk's slabs get thin.
pub const MAX_TURN_PER_INTERVAL_RAD: f64 = 0.5;

/// Wraps an angle to (−π, π], rad, lane-wise for a lane group. NaN in, NaN out.
#[inline(always)]
pub fn wrap_angle<T: Real>(rad: T) -> T {
    let (pi, tau) = (T::splat(std::f64::consts::PI), T::splat(TAU));
    // floor instead of rem_euclid: one instruction rather than a libm fmod call.
    let r = rad - tau * ((rad + pi) * T::splat(1.0 / TAU)).floor();
    T::select(r.gt(-pi), r, r + tau)
}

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
    fn turn(&self, u: f64) -> f64 {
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

/// A vehicle point projected onto the road (EQUATIONS §5).
/// `T = f64` for one vehicle; [`F64x8`] for a lane group, each lane on its own road
/// ([`project_lanes`](super::project_lanes)).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection<T: Real = f64> {
    /// Arc length of the foot point, m. Closed roads: in [0, length). Open roads: may be < 0
    /// or > length when the point is past an end (then `beyond_end`).
    pub s_m: T,
    /// Signed lateral distance from the centreline to the point, left positive, m.
    pub e_y_m: T,
    /// Road heading at the foot point, rad (continuous along the road, not wrapped); the
    /// heading error is `wrap_angle(psi - heading_rad)`.
    pub heading_rad: T,
    /// Road curvature at the foot point, 1/m.
    pub curvature_1pm: T,
    /// Arc length from the start of the interval the cursor now points at to the foot
    /// point, m: in [0, ds] on the road, < 0 or > ds past an open road's end. With the
    /// cursor it locates previews without a division ([`Road::curvature_ahead`]).
    pub s_local_m: T,
    /// Open roads only: the point is before the start (s < 0) or past the end (s > length);
    /// the foot point is then on the end interval's arc continued. Always false when closed.
    pub beyond_end: T::Mask,
}

impl Projection {
    const NAN: Self = Self {
        s_m: f64::NAN,
        e_y_m: f64::NAN,
        heading_rad: f64::NAN,
        curvature_1pm: f64::NAN,
        s_local_m: f64::NAN,
        beyond_end: false,
    };
}

/// The per-env hint of where on its road the vehicle was: the index of an interval. Tiny
/// and `Copy`; this is all the per-env state a road needs, whatever the road's length.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RoadCursor {
    index: u32,
}

impl RoadCursor {
    /// No hint: the next projection does the global search.
    pub const NONE: Self = Self { index: u32::MAX };

    /// Forgets the hint (after a reset or a teleport).
    pub fn reset(&mut self) {
        *self = Self::NONE;
    }

    /// The interval index of the hint, if any.
    pub fn index(&self) -> Option<usize> {
        (self.index != u32::MAX).then_some(self.index as usize)
    }
}

impl Default for RoadCursor {
    fn default() -> Self {
        Self::NONE
    }
}

/// How a projection was found (for tests and diagnostics).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ProjectTrace {
    /// Interval steps taken by the walk (both walks, if it fell back).
    pub interval_steps: u32,
    /// Whether the global search ran (no hint, the walk bound was hit, or a far lateral
    /// result was re-checked).
    pub fell_back: bool,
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
    samples: Vec<RoadSample>,
    /// The samples' curvatures again, packed: the previews read them far ahead of the
    /// vehicle, and eight to a cache line they miss a sixth as often as the samples do.
    curvature_1pm: Vec<f64>,
    intervals: usize,
    ds_m: f64,
    inv_ds: f64,
    length_m: f64,
    inv_length: f64,
    closed: bool,
    lane_width_m: f64,
    fallback_lateral_m: f64,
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

/// sin(h)/h, accurate near 0.
#[inline]
fn sinc(h: f64) -> f64 {
    if h.abs() < 1e-4 {
        let h2 = h * h;
        1.0 - h2 / 6.0 + h2 * h2 / 120.0
    } else {
        sin_cos::<f64>(h).0 / h
    }
}

/// Displacement along an arc of curvature `kappa` and length `len` from heading `theta`:
/// chord length len·sinc(κ·len/2) in direction θ + κ·len/2. Exact for arcs and straights.
#[inline]
fn arc_step(theta: f64, kappa: f64, len: f64) -> (f64, f64) {
    let half = 0.5 * kappa * len;
    let chord = len * sinc(half);
    let (s, c) = sin_cos::<f64>(theta + half);
    (chord * c, chord * s)
}

/// End pose (x, y, heading) of the exact curve of `pieces` from `start`. Arcs in closed form;
/// clothoids by 5-point Gauss–Legendre on ≤ 1 m sub-pieces (error far below 1e-12 m at road
/// curvatures), so the closure check judges the road as specified, not its table.
pub(crate) fn exact_end(start: StartPose, pieces: &[Piece]) -> (f64, f64, f64) {
    const GL_X: [f64; 5] =
        [-0.906_179_845_938_664, -0.538_469_310_105_683, 0.0, 0.538_469_310_105_683, 0.906_179_845_938_664];
    const GL_W: [f64; 5] = [
        0.236_926_885_056_189_1,
        0.478_628_670_499_366_5,
        0.568_888_888_888_888_9,
        0.478_628_670_499_366_5,
        0.236_926_885_056_189_1,
    ];
    let (mut x, mut y, mut th) = (start.x_m, start.y_m, start.heading_rad);
    for p in pieces {
        if p.kappa_start_1pm == p.kappa_end_1pm {
            let (dx, dy) = arc_step(th, p.kappa_start_1pm, p.length_m);
            x += dx;
            y += dy;
        } else {
            let m = (p.length_m.ceil() as usize).max(1);
            let h = p.length_m / m as f64;
            for k in 0..m {
                let mid = (k as f64 + 0.5) * h;
                for (gx, gw) in GL_X.iter().zip(GL_W) {
                    let u = mid + 0.5 * h * gx;
                    let (s, c) = sin_cos::<f64>(th + p.turn(u));
                    x += 0.5 * h * gw * c;
                    y += 0.5 * h * gw * s;
                }
            }
        }
        th += p.turn(p.length_m);
    }
    (x, y, th)
}

/// Intervals of the table of a road `length_m` long at requested spacing `ds_m`: the
/// fewest that keep the spacing ≤ `ds_m` (at least 3 on a closed road, 1 on an open one).
pub(crate) fn table_intervals(length_m: f64, ds_m: f64, closed: bool) -> f64 {
    (length_m / ds_m - 1e-9).ceil().max(if closed { 3.0 } else { 1.0 })
}

impl Road {
    /// Builds the table of a curvature profile. `pieces` have been validated (positive
    /// finite lengths, finite curvatures); `label` names them in errors (`segments`).
    pub(crate) fn from_pieces(
        start: StartPose,
        pieces: &[Piece],
        ds_m: f64,
        lane_width_m: f64,
        closure: Closure,
        label: &str,
    ) -> Result<Self, RoadError> {
        positive("ds_m", ds_m)?;
        positive("lane_width_m", lane_width_m)?;
        for (field, v) in [("start.x_m", start.x_m), ("start.y_m", start.y_m)] {
            super::error::finite(field, v)?;
            super::error::in_range(field, v, (-MAX_COORDINATE_M, MAX_COORDINATE_M), " m")?;
        }
        super::error::finite("start.heading_rad", start.heading_rad)?;
        super::error::in_range(
            "start.heading_rad",
            start.heading_rad,
            (-MAX_START_HEADING_RAD, MAX_START_HEADING_RAD),
            " rad",
        )?;
        if pieces.is_empty() {
            return Err(RoadError::Empty {
                field: "segments".into(),
                reason: "a road needs at least one segment".into(),
            });
        }
        if pieces.len() > MAX_ROAD_PIECES {
            return Err(RoadError::out_of_range(
                label,
                pieces.len() as f64,
                format!("a road is built from at most {MAX_ROAD_PIECES} pieces"),
            ));
        }
        let kmax = MAX_TURN_PER_INTERVAL_RAD / ds_m;
        for (j, p) in pieces.iter().enumerate() {
            for (end, k) in [("start", p.kappa_start_1pm), ("end", p.kappa_end_1pm)] {
                if k.abs() > kmax {
                    return Err(RoadError::Curvature {
                        field: format!("{label}[{j}] curvature at its {end}"),
                        value: k,
                        reason: format!(
                            "|curvature| must be <= {MAX_TURN_PER_INTERVAL_RAD}/ds_m = {kmax} \
                             (radius >= {} m) at ds_m = {ds_m}",
                            1.0 / kmax
                        ),
                    });
                }
                if k.abs() > MAX_CURVATURE_1PM {
                    return Err(RoadError::Curvature {
                        field: format!("{label}[{j}] curvature at its {end}"),
                        value: k,
                        reason: format!("|curvature| must be <= {MAX_CURVATURE_1PM} (radius >= 0.1 m)"),
                    });
                }
            }
        }
        // The length, and with it the table's size, before anything is allocated.
        let total_m: f64 = pieces.iter().map(|p| p.length_m).sum();
        if !total_m.is_finite() || total_m > MAX_ROAD_LENGTH_M {
            return Err(RoadError::out_of_range(
                format!("{label} total length_m"),
                total_m,
                format!("a road is at most {MAX_ROAD_LENGTH_M} m long"),
            ));
        }
        let closed = closure != Closure::Open;
        let n_f = table_intervals(total_m, ds_m, closed);
        if n_f + 1.0 > MAX_TABLE_SAMPLES as f64 {
            return Err(RoadError::out_of_range(
                "ds_m",
                ds_m,
                format!(
                    "length {total_m} m / ds_m = {} table samples; a road table holds at most \
                     {MAX_TABLE_SAMPLES}",
                    n_f + 1.0
                ),
            ));
        }
        // Piece start arc lengths and headings, exact.
        let mut starts = Vec::with_capacity(pieces.len() + 1);
        let (mut s_acc, mut th_acc) = (0.0_f64, start.heading_rad);
        for p in pieces {
            starts.push((s_acc, th_acc));
            s_acc += p.length_m;
            th_acc += p.turn(p.length_m);
        }
        let length_m = s_acc;
        let heading_end = th_acc;

        // Closure of the road as specified.
        let total_turn = heading_end - start.heading_rad;
        let winding = (total_turn / TAU).round();
        let heading_resid = total_turn - winding * TAU;
        if closure == Closure::Strict {
            let (xe, ye, _) = exact_end(start, pieces);
            let miss = (xe - start.x_m).hypot(ye - start.y_m);
            let (pos_tol, head_tol) = (1e-6 * length_m, 1e-9);
            if !(miss <= pos_tol && heading_resid.abs() <= head_tol) {
                return Err(RoadError::NotClosed {
                    position_miss_m: miss,
                    position_tol_m: pos_tol,
                    heading_miss_rad: heading_resid,
                    heading_tol_rad: head_tol,
                });
            }
        }

        // Uniform spacing: the largest ds ≤ the requested one that divides the length, so
        // every interval is the same length and a closed road wraps onto sample 0 exactly.
        let n = table_intervals(length_m, ds_m, closed) as usize;
        let ds = length_m / n as f64;

        // Exact headings at the samples.
        let mut theta = Vec::with_capacity(n + 1);
        let mut j = 0;
        for i in 0..n {
            let s = i as f64 * ds;
            while j + 1 < pieces.len() && s >= starts[j + 1].0 {
                j += 1;
            }
            let u = (s - starts[j].0).clamp(0.0, pieces[j].length_m);
            theta.push(starts[j].1 + pieces[j].turn(u));
        }
        theta.push(heading_end);
        if closed {
            // Spread the heading residual (≤ 1e-9 rad for Strict) so the road closes exactly.
            for (i, th) in theta.iter_mut().enumerate() {
                *th -= heading_resid * (i as f64 / n as f64);
            }
            theta[n] = theta[0] + winding * TAU;
        }

        // Integrate exact arcs between the samples.
        let mut samples = Vec::with_capacity(n + 1);
        let (mut x, mut y) = (start.x_m, start.y_m);
        for i in 0..=n {
            let th = theta[i];
            let kappa = if i < n { (theta[i + 1] - th) / ds } else { 0.0 };
            let (sn, cs) = sin_cos::<f64>(th);
            samples.push(RoadSample {
                x_m: x,
                y_m: y,
                heading_rad: th,
                cos_heading: cs,
                sin_heading: sn,
                curvature_1pm: kappa,
            });
            if i < n {
                let (dx, dy) = arc_step(th, kappa, ds);
                x += dx;
                y += dy;
            }
        }
        samples[n].curvature_1pm = if closed { samples[0].curvature_1pm } else { samples[n - 1].curvature_1pm };
        if closed {
            // The table's own closure gap (O(ds²·Δκ) per off-grid piece boundary, a fraction
            // of a millimetre): spread linearly so sample n coincides with sample 0.
            let (gx, gy) = (samples[n].x_m - samples[0].x_m, samples[n].y_m - samples[0].y_m);
            for (i, smp) in samples.iter_mut().enumerate() {
                let f = i as f64 / n as f64;
                smp.x_m -= gx * f;
                smp.y_m -= gy * f;
            }
            samples[n].x_m = samples[0].x_m;
            samples[n].y_m = samples[0].y_m;
        }
        Ok(Self {
            curvature_1pm: samples.iter().map(|smp| smp.curvature_1pm).collect(),
            samples,
            intervals: n,
            ds_m: ds,
            inv_ds: 1.0 / ds,
            length_m,
            inv_length: 1.0 / length_m,
            closed,
            lane_width_m,
            fallback_lateral_m: FALLBACK_LATERAL_LANES * lane_width_m,
        })
    }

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
    fn locate(&self, s_m: f64) -> (usize, f64) {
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

    /// A cursor pointing at arc length `s_m` (for a reset at a known start position, so that
    /// the first projection needs no global search).
    pub fn cursor_at(&self, s_m: f64) -> RoadCursor {
        Self::cursor_of(self.locate(s_m).0)
    }

    /// A cursor at interval `i`.
    #[inline(always)]
    pub(crate) fn cursor_of(i: usize) -> RoadCursor {
        RoadCursor { index: i as u32 }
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

    /// The start of interval `i` as the projection reads it.
    #[inline(always)]
    pub(crate) fn interval_start(&self, i: usize) -> IntervalStart<f64> {
        let smp = &self.samples[i];
        IntervalStart {
            s_m: i as f64 * self.ds_m,
            x_m: smp.x_m,
            y_m: smp.y_m,
            cos_heading: smp.cos_heading,
            sin_heading: smp.sin_heading,
            heading_rad: smp.heading_rad,
            curvature_1pm: smp.curvature_1pm,
        }
    }

    /// Local projection onto interval i: (s into the interval, e_y).
    #[inline(always)]
    fn local(&self, i: usize, x: f64, y: f64) -> (f64, f64) {
        self.interval_start(i).local(x, y)
    }

    /// The road's ends, as the projection's last step needs them.
    #[inline(always)]
    pub fn extent(&self) -> RoadExtent<f64> {
        RoadExtent { length_m: self.length_m, closed: self.closed }
    }

    /// |e_y| beyond which a walk's result is re-checked by the global search, m.
    #[inline(always)]
    pub(crate) fn fallback_lateral_m(&self) -> f64 {
        self.fallback_lateral_m
    }

    /// Signed distance of the point ahead of sample j's normal line, m.
    #[inline(always)]
    fn ahead_of(&self, j: usize, x: f64, y: f64) -> f64 {
        let smp = &self.samples[j];
        (x - smp.x_m) * smp.cos_heading + (y - smp.y_m) * smp.sin_heading
    }

    /// Walks from interval `i` towards the point, at most `max_steps` steps. `Ok` with the
    /// interval where it settled, or `Err(i)` where the bound was hit.
    ///
    /// Interval i holds the points between the normal lines at samples i and i + 1 (for
    /// an arc these are its radii, so this is exactly 0 ≤ s_loc ≤ ds). Neighbours share
    /// a normal line, so the walk cannot oscillate, and each step costs one dot product;
    /// the full local projection runs once, where the walk settles.
    #[inline(always)]
    fn walk(&self, mut i: usize, x: f64, y: f64, max_steps: u32, steps: &mut u32) -> Result<usize, usize> {
        let last = self.intervals - 1;
        let mut taken = 0;
        // Once the direction is known, one normal line per step: the line just crossed is
        // known to be behind (or ahead of) the point.
        if self.ahead_of(i, x, y) < 0.0 {
            while self.ahead_of(i, x, y) < 0.0 {
                if !self.closed && i == 0 {
                    break;
                }
                if taken == max_steps {
                    *steps += taken;
                    return Err(i);
                }
                i = if i == 0 { last } else { i - 1 };
                taken += 1;
            }
        } else {
            while self.ahead_of(i + 1, x, y) > 0.0 {
                if !self.closed && i == last {
                    break;
                }
                if taken == max_steps {
                    *steps += taken;
                    return Err(i);
                }
                i = if i == last { 0 } else { i + 1 };
                taken += 1;
            }
        }
        *steps += taken;
        Ok(i)
    }

    /// [`Road::walk`] followed by the local projection where it settled.
    #[inline(always)]
    fn walk_local(
        &self,
        i: usize,
        x: f64,
        y: f64,
        max_steps: u32,
        steps: &mut u32,
    ) -> Result<(usize, f64, f64), usize> {
        self.walk(i, x, y, max_steps, steps).map(|j| {
            let (s_loc, e_y) = self.local(j, x, y);
            (j, s_loc, e_y)
        })
    }

    /// The interval where the step-path walk from `cursor` settles for (x_m, y_m), or `None`
    /// where [`Road::project`] would need more than the walk (no hint, a non-finite point,
    /// the walk's bound hit); the caller then projects with [`Road::project`]. The lateral
    /// re-check against [`Road::fallback_lateral_m`] is the caller's too.
    #[inline(always)]
    pub(crate) fn walk_from(&self, cursor: RoadCursor, x_m: f64, y_m: f64) -> Option<usize> {
        if !(x_m.is_finite() && y_m.is_finite()) {
            return None;
        }
        let i = cursor.index().filter(|&i| i < self.intervals)?;
        self.walk(i, x_m, y_m, MAX_WALK_STEPS, &mut 0).ok()
    }

    /// The nearest sample's interval: the global search, O(n). Only for the fallback.
    fn nearest_interval(&self, x: f64, y: f64) -> usize {
        let mut best = (f64::INFINITY, 0usize);
        for (i, smp) in self.samples[..self.intervals].iter().enumerate() {
            let d2 = (x - smp.x_m).powi(2) + (y - smp.y_m).powi(2);
            if d2 < best.0 {
                best = (d2, i);
            }
        }
        // Open roads: the end point belongs to the last interval.
        if !self.closed {
            let e = &self.samples[self.intervals];
            if (x - e.x_m).powi(2) + (y - e.y_m).powi(2) < best.0 {
                best.1 = self.intervals - 1;
            }
        }
        best.1
    }

    #[inline(always)]
    fn finish(&self, i: usize, s_loc: f64, e_y: f64, cursor: &mut RoadCursor) -> Projection {
        cursor.index = i as u32;
        self.interval_start(i).finish(s_loc, e_y, self.extent())
    }

    /// Projects the point (x_m, y_m) onto the road, starting from `cursor` and updating it.
    ///
    /// O(1) per step: it walks interval by interval from the hint (at most
    /// [`MAX_WALK_STEPS`]). With no hint, when the bound is hit (a jump), or when the result
    /// is more than [`FALLBACK_LATERAL_LANES`] lane widths off the centreline, it falls back
    /// to a global search (nearest sample, O(n), then the walk). A non-finite point gives a
    /// NaN projection and leaves the cursor as it was.
    #[inline(always)]
    pub fn project(&self, x_m: f64, y_m: f64, cursor: &mut RoadCursor) -> Projection {
        self.project_traced(x_m, y_m, cursor).0
    }

    /// [`Road::project`] that also reports how the projection was found.
    #[inline(always)]
    pub fn project_traced(&self, x_m: f64, y_m: f64, cursor: &mut RoadCursor) -> (Projection, ProjectTrace) {
        let mut trace = ProjectTrace::default();
        if !(x_m.is_finite() && y_m.is_finite()) {
            return (Projection::NAN, trace);
        }
        let local = match cursor.index() {
            Some(i) if i < self.intervals => {
                self.walk_local(i, x_m, y_m, MAX_WALK_STEPS, &mut trace.interval_steps).ok()
            }
            _ => None,
        };
        let settled = match local {
            Some(r) if r.2.abs() <= self.fallback_lateral_m => r,
            _ => self.settle_globally(x_m, y_m, local, &mut trace),
        };
        (self.finish(settled.0, settled.1, settled.2, cursor), trace)
    }

    /// The fallback of [`Road::project_traced`]: the global search, then the better of its
    /// result and the walk's (`local`, if the walk settled at all).
    #[cold]
    #[inline(never)]
    fn settle_globally(
        &self,
        x_m: f64,
        y_m: f64,
        local: Option<(usize, f64, f64)>,
        trace: &mut ProjectTrace,
    ) -> (usize, f64, f64) {
        trace.fell_back = true;
        let start = self.nearest_interval(x_m, y_m);
        let global = match self.walk_local(start, x_m, y_m, MAX_WALK_STEPS, &mut trace.interval_steps) {
            Ok(r) => r,
            // Cannot happen from the nearest sample on a road whose intervals are
            // shorter than the walk's reach; settle where it stopped, still correct
            // to within the slab.
            Err(i) => {
                let (s_loc, e_y) = self.local(i, x_m, y_m);
                (i, s_loc, e_y)
            }
        };
        match local {
            Some(r) if r.2.abs() <= global.2.abs() => r,
            _ => global,
        }
    }

    /// Projects with no hint (after a reset): the global search, O(n). Returns the projection
    /// and the cursor to pass to the following [`Road::project`] calls.
    pub fn project_fresh(&self, x_m: f64, y_m: f64) -> (Projection, RoadCursor) {
        let mut cursor = RoadCursor::NONE;
        let p = self.project(x_m, y_m, &mut cursor);
        (p, cursor)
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

/// The start of a table interval as the projection reads it: for one vehicle (`f64`) or
/// a lane group, each lane on its own road and interval ([`F64x8`]).
#[derive(Debug, Clone, Copy)]
pub(crate) struct IntervalStart<T> {
    /// Arc length of the interval's first sample, m.
    pub s_m: T,
    /// Position of that sample, m.
    pub x_m: T,
    pub y_m: T,
    /// Road heading there, with its cosine and sine, rad.
    pub cos_heading: T,
    pub sin_heading: T,
    pub heading_rad: T,
    /// Curvature of the interval, 1/m.
    pub curvature_1pm: T,
}

/// A road's ends as arc-length arithmetic needs them (the projection's last step, the
/// progress along the road): for one road, or per lane of a group ([`F64x8`]).
#[derive(Debug, Clone, Copy)]
pub struct RoadExtent<T: Real> {
    /// Road length, m.
    pub length_m: T,
    /// Closed circuit (s wraps) or open road.
    pub closed: T::Mask,
}

impl<T: Real> IntervalStart<T> {
    /// Local projection of (x, y) onto the interval: (s into the interval, e_y). Each lane
    /// takes its path by its own values, so a lane group gives each lane the bits of the
    /// scalar call.
    #[inline(always)]
    pub fn local(&self, x: T, y: T) -> (T, T) {
        let (zero, one, two) = (T::splat(0.0), T::splat(1.0), T::splat(2.0));
        let (dx, dy) = (x - self.x_m, y - self.y_m);
        let a = dx * self.cos_heading + dy * self.sin_heading;
        let b = dy * self.cos_heading - dx * self.sin_heading;
        let k = self.curvature_1pm;
        let q = one - k * b;
        let ka = k * a;
        // s = atan2(κa, q)/κ. For q > 0 that is u·atan(t)/t with u = a/q, t = κu: within
        // an interval |t| ≤ κ·ds/q, below ARC_SERIES_MAX, so one division and a short
        // series, exactly u on a straight. Other lanes (far off the interval): atan2
        // itself, or for nearly straight ones, where it would divide 0 by 0, u (dropping
        // κ²u³/3 < 1e-18·u³).
        let u = a / q;
        let t = k * u;
        let z = t * t;
        let tail =
            ((z * T::splat(1.0 / 9.0) - T::splat(1.0 / 7.0)) * z + T::splat(1.0 / 5.0)) * z - T::splat(1.0 / 3.0);
        let by_series = u + u * z * tail;
        let series = t.abs().lt(T::splat(ARC_SERIES_MAX)) & q.gt(zero);
        let s_loc = if T::all(series) {
            by_series
        } else {
            let tiny = k.abs().lt(T::splat(TINY_CURVATURE_1PM));
            T::select(series, by_series, T::select(tiny, u, atan2(ka, q) / k))
        };
        // Signed distance to the circle through the interval, in a form that is exact for
        // κ = 0 and cancels nothing for small κ: (2b − κ(a²+b²)) / (1 + |1 − κ(b + i·a)|).
        let e_y = (two * b - k * (a * a + b * b)) / (one + (q * q + ka * ka).sqrt());
        (s_loc, e_y)
    }

    /// The projection from the local result on this interval: the arc length brought onto
    /// the road, the heading and curvature there.
    #[inline(always)]
    pub fn finish(&self, s_loc: T, e_y: T, road: RoadExtent<T>) -> Projection<T> {
        let zero = T::splat(0.0);
        let s = self.s_m + s_loc;
        let before = s.lt(zero);
        let wrapped = T::select(before, s + road.length_m, T::select(s.lt(road.length_m), s, s - road.length_m));
        Projection {
            s_m: T::select(road.closed, wrapped, s),
            e_y_m: e_y,
            heading_rad: self.heading_rad + self.curvature_1pm * s_loc,
            curvature_1pm: self.curvature_1pm,
            s_local_m: s_loc,
            beyond_end: !road.closed & (before | s.gt(road.length_m)),
        }
    }
}

#[cfg(test)]
mod tests {
    use rand::RngExt;

    use super::*;

    /// The local projection's arc length against std's atan2 over the range the walk
    /// produces and beyond it (both sides of the series bound, straights included).
    #[test]
    fn local_arc_length_matches_std_atan2() {
        let mut rng = crate::road::road_stream(3, 1);
        let mut worst: f64 = 0.0;
        for n in 0..200_000 {
            let k = match n % 4 {
                0 => 0.0,
                1 => 0.02 * (2.0 * rng.random::<f64>() - 1.0),
                _ => 0.2 * (2.0 * rng.random::<f64>() - 1.0),
            };
            let start = IntervalStart {
                s_m: 0.0,
                x_m: 0.0,
                y_m: 0.0,
                cos_heading: 1.0,
                sin_heading: 0.0,
                heading_rad: 0.0,
                curvature_1pm: k,
            };
            let (a, b) = (1.5 * rng.random::<f64>() - 0.5, 6.0 * (2.0 * rng.random::<f64>() - 1.0));
            let (s, _) = start.local(a, b);
            let q = 1.0 - k * b;
            let want = if k == 0.0 { a / q } else { (k * a).atan2(q) / k };
            let err = (s - want).abs() / want.abs().max(1e-3);
            worst = worst.max(err);
        }
        assert!(worst < 1e-15, "worst relative error {worst:e}");
    }
}
