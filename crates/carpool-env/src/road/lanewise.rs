//! The lane-wise arithmetic the scalar projection and the lane group's share, generic over
//! [`Real`] so that one vehicle (`f64`) and eight ([`F64x8`](carpool_dynamics::F64x8)) get
//! the same bits: angle wrapping, one interval's local projection and its finish, and a
//! road's extent (`docs/equations.md` §5).

use std::f64::consts::TAU;

use carpool_dynamics::Real;
use carpool_dynamics::math::atan2;

use super::projection::Projection;

/// Below this |κ| (1/m) a projection off the series takes `a/(1−κb)` for
/// `atan2(κa, 1−κb)/κ`, which would divide 0 by 0 at κ = 0.
const TINY_CURVATURE_1PM: f64 = 1e-9;

/// Below this |κ·s| the local projection takes atan's series to t⁸: the first term it
/// drops, t¹⁰/11, is below 9e-18 of the result (an interval has |κ·s| ≤ κ_max·ds ≈ 0.01).
const ARC_SERIES_MAX: f64 = 0.025;

/// Wraps an angle to (−π, π], rad, lane-wise for a lane group. NaN in, NaN out.
#[inline(always)]
pub fn wrap_angle<T: Real>(rad: T) -> T {
    let (pi, tau) = (T::splat(std::f64::consts::PI), T::splat(TAU));
    // floor instead of rem_euclid: one instruction rather than a libm fmod call.
    let r = rad - tau * ((rad + pi) * T::splat(1.0 / TAU)).floor();
    T::select(r.gt(-pi), r, r + tau)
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
