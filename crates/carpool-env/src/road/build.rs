//! Building a road's table from its curvature profile: exact headings at uniform
//! arc-length samples, exact arcs between them, and the closure of closed roads
//! (`docs/equations.md` §5).

use std::f64::consts::TAU;

use carpool_dynamics::math::sin_cos;

use super::error::{RoadError, positive};
use super::projection::FALLBACK_LATERAL_LANES;
use super::table::{Closure, MAX_TURN_PER_INTERVAL_RAD, Piece, Road, RoadSample, StartPose};
use crate::limits::{
    MAX_COORDINATE_M, MAX_CURVATURE_1PM, MAX_ROAD_LENGTH_M, MAX_ROAD_PIECES, MAX_START_HEADING_RAD, MAX_TABLE_SAMPLES,
};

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
pub(super) fn arc_step(theta: f64, kappa: f64, len: f64) -> (f64, f64) {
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
}
