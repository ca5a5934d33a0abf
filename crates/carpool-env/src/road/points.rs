//! Roads from point lists: a CSV file of centreline points `x_m,y_m`.
//!
//! The file has one point per line, an optional header line `x_m,y_m`, and `#` comments.
//! The points become a curvature profile: at each point the curvature is that of the circle
//! through it and its two neighbours (at an open end, the circle through the first or last
//! three points); between consecutive points it changes linearly (a clothoid) over the arc
//! length of the chord at the mean curvature of its ends. The start heading is the tangent
//! of the first point's circle. The table is then integrated from that profile, so points on
//! a straight line or a circle give that line or circle exactly; for other shapes it
//! follows the points to within the curvature-estimation error integrated along the road
//! (second order in the point spacing for smooth curves). A closed list joins its last
//! point to its first (a repeated first point at the end is dropped), and the small
//! residual of the estimate is spread along the road so that it closes exactly.

use std::path::Path;

use carpool_dynamics::Num;
use carpool_dynamics::math::atan2;

use super::error::RoadError;
use super::table::{Piece, StartPose};
use crate::limits::{MAX_COORDINATE_M, MAX_CSV_BYTES, MAX_ROAD_PIECES};

/// A point read from a file, with its line number (1-based) for errors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Point {
    pub x_m: f64,
    pub y_m: f64,
    pub line: u64,
}

/// Reads the points of a CSV file: a regular file of at most [`MAX_CSV_BYTES`] holding at
/// most [`MAX_ROAD_PIECES`] points, each within ±[`MAX_COORDINATE_M`].
pub(crate) fn read_points(path: &Path) -> Result<Vec<Point>, RoadError> {
    let bytes = crate::limits::read_bytes_capped(path, MAX_CSV_BYTES)
        .map_err(|message| RoadError::Io { path: path.to_path_buf(), message })?;
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .trim(csv::Trim::All)
        .comment(Some(b'#'))
        .from_reader(bytes.as_slice());
    let mut points = Vec::new();
    let mut first = true;
    for rec in reader.records() {
        let rec = rec.map_err(|e| {
            let line = e.position().map_or(0, |p| p.line());
            RoadError::Csv { path: path.to_path_buf(), line, message: e.to_string() }
        })?;
        let line = rec.position().map_or(0, |p| p.line());
        let bad = |message: String| RoadError::Csv { path: path.to_path_buf(), line, message };
        if rec.len() != 2 {
            return Err(bad(format!(
                "expected 2 fields `x_m,y_m`, got {}: `{}`",
                rec.len(),
                rec.iter().collect::<Vec<_>>().join(",")
            )));
        }
        if first && &rec[0] == "x_m" && &rec[1] == "y_m" {
            first = false;
            continue;
        }
        first = false;
        let mut xy = [0.0; 2];
        for (col, name) in ["x_m", "y_m"].iter().enumerate() {
            let text = &rec[col];
            let v: f64 = text.parse().map_err(|_| bad(format!("`{name}` = `{text}` is not a number")))?;
            if !v.is_finite() {
                return Err(bad(format!("`{name}` = {} is not finite", Num(v))));
            }
            if v.abs() > MAX_COORDINATE_M {
                return Err(bad(format!("`{name}` = {}: |coordinate| must be <= {} m", Num(v), Num(MAX_COORDINATE_M))));
            }
            xy[col] = v;
        }
        if points.len() == MAX_ROAD_PIECES {
            return Err(bad(format!("more than {MAX_ROAD_PIECES} points; a point file holds at most that many")));
        }
        points.push(Point { x_m: xy[0], y_m: xy[1], line });
    }
    Ok(points)
}

/// Signed curvature of the circle through a, b, c (left turn positive), 1/m.
fn menger(a: &Point, b: &Point, c: &Point) -> f64 {
    let (ux, uy) = (b.x_m - a.x_m, b.y_m - a.y_m);
    let (vx, vy) = (c.x_m - b.x_m, c.y_m - b.y_m);
    let cross = ux * vy - uy * vx;
    let den = ux.hypot(uy) * vx.hypot(vy) * (c.x_m - a.x_m).hypot(c.y_m - a.y_m);
    2.0 * cross / den
}

/// asin via the house atan2 (no libm asin needed; the argument is clamped to [−1, 1]).
fn asin(x: f64) -> f64 {
    let x = x.clamp(-1.0, 1.0);
    atan2::<f64>(x, (1.0 - x * x).sqrt())
}

/// The start pose and curvature profile of a point list.
pub(crate) fn pieces_from_points(
    path: &Path,
    points: &[Point],
    closed: bool,
) -> Result<(StartPose, Vec<Piece>), RoadError> {
    let mut pts = points.to_vec();
    if closed && pts.len() > 1 {
        let (a, b) = (pts[0], pts[pts.len() - 1]);
        if a.x_m == b.x_m && a.y_m == b.y_m {
            pts.pop();
        }
    }
    let m = pts.len();
    if m < 3 {
        return Err(RoadError::TooFewPoints { path: path.to_path_buf(), got: m, needed: 3 });
    }
    // Chords: a repeated point has no direction.
    let chords = if closed { m } else { m - 1 };
    for j in 0..chords {
        let (a, b) = (&pts[j], &pts[(j + 1) % m]);
        if a.x_m == b.x_m && a.y_m == b.y_m {
            return Err(RoadError::Csv {
                path: path.to_path_buf(),
                line: b.line,
                message: format!("point ({}, {}) repeats the one before it", b.x_m, b.y_m),
            });
        }
    }
    let triple = |j: usize| -> (usize, usize, usize) {
        if closed {
            ((j + m - 1) % m, j, (j + 1) % m)
        } else {
            let mid = j.clamp(1, m - 2);
            (mid - 1, mid, mid + 1)
        }
    };
    let mut kappa = Vec::with_capacity(m);
    for j in 0..m {
        let (a, b, c) = triple(j);
        let k = menger(&pts[a], &pts[b], &pts[c]);
        if !k.is_finite() {
            return Err(RoadError::Csv {
                path: path.to_path_buf(),
                line: pts[j].line,
                message: format!("the path turns back on itself at ({}, {})", pts[j].x_m, pts[j].y_m),
            });
        }
        kappa.push(k);
    }
    // Tangent of point 0's circle at point 0: the chord direction corrected by half the
    // angle the chord subtends, asin(κ·c/2).
    let heading = if closed {
        let (p, q) = (&pts[m - 1], &pts[0]);
        let c = (q.x_m - p.x_m).hypot(q.y_m - p.y_m);
        atan2::<f64>(q.y_m - p.y_m, q.x_m - p.x_m) + asin(0.5 * kappa[0] * c)
    } else {
        let (p, q) = (&pts[0], &pts[1]);
        let c = (q.x_m - p.x_m).hypot(q.y_m - p.y_m);
        atan2::<f64>(q.y_m - p.y_m, q.x_m - p.x_m) - asin(0.5 * kappa[0] * c)
    };
    let start = StartPose { x_m: pts[0].x_m, y_m: pts[0].y_m, heading_rad: heading };
    let mut pieces = Vec::with_capacity(chords);
    for j in 0..chords {
        let j1 = (j + 1) % m;
        let (a, b) = (&pts[j], &pts[j1]);
        let c = (b.x_m - a.x_m).hypot(b.y_m - a.y_m);
        let k_mean = 0.5 * (kappa[j] + kappa[j1]);
        let h = 0.5 * k_mean * c;
        // Arc length of a chord c at curvature κ: 2·asin(κc/2)/κ.
        let len = if h.abs() < 1e-6 { c * (1.0 + h * h / 6.0) } else { 2.0 * asin(h) / k_mean };
        pieces.push(Piece { length_m: len, kappa_start_1pm: kappa[j], kappa_end_1pm: kappa[j1] });
    }
    Ok((start, pieces))
}
