//! Projecting a point onto a road: the per-env cursor, the interval walk from it, the
//! global fallback, and the projection's result (`docs/equations.md` §5).

use super::lanewise::{IntervalStart, RoadExtent};
use super::table::Road;
use carpool_dynamics::Real;

/// Most interval steps the per-step walk takes before it gives up and falls back to the
/// global search. A vehicle at 40 m/s with a 0.1 s period moves 4 m = 8 intervals at the
/// default 0.5 m spacing, so 16 keeps every plausible step on the fast path.
pub const MAX_WALK_STEPS: u32 = 16;

/// A projection whose |e_y| exceeds this many lane widths is re-checked by the global search:
/// on a curved road a far point can sit in the normal slab of a nearby interval (across an
/// oval, say) after a teleport the walk cannot see, and the walk alone would accept it.
pub const FALLBACK_LATERAL_LANES: f64 = 2.0;

/// A vehicle point projected onto the road (`docs/equations.md` §5).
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
    pub(super) index: u32,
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

impl Road {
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
