//! The road ahead of a lane group as the MPC predicts it: the observation's curvature
//! previews, linearly interpolated in distance ahead, constant before the first preview
//! distance and beyond the last (the road is taken as known over the preview).

use carpool_dynamics::{F64x8, LANES, Real};

use crate::controllers::Preview;

/// Most preview distances (that of [`Preview`]).
const MAX: usize = Preview::MAX;

/// The sorted preview distances of a task, m (shared by every lane group).
#[derive(Debug, Clone)]
pub(super) struct Distances {
    d: [f64; MAX],
    len: usize,
}

impl Distances {
    /// From one observation row's [`Preview`] pieces (sorted by distance).
    pub fn of(preview: &Preview) -> Self {
        let mut d = [0.0; MAX];
        for (j, p) in preview.pieces[..preview.len].iter().enumerate() {
            d[j] = p.0;
        }
        Self { d, len: preview.len }
    }
}

/// One lane group's previewed curvature: on interval j (from distance d_j to d_{j+1})
/// κ = k0_j + slope_j·(s − d_j), 1/m.
#[derive(Debug, Clone, Copy)]
pub(super) struct RoadAhead {
    k0: [F64x8; MAX],
    slope: [F64x8; MAX],
}

impl RoadAhead {
    /// From each lane's previews (`previews[l]`, sorted by distance as `dist` is).
    pub fn new(dist: &Distances, previews: &[Preview; LANES]) -> Self {
        let mut k0 = [F64x8::splat(0.0); MAX];
        let mut slope = [F64x8::splat(0.0); MAX];
        let n = dist.len;
        for (l, p) in previews.iter().enumerate() {
            for j in 0..n {
                k0[j].set_lane(l, p.pieces[j].1);
                if j + 1 < n {
                    // Repeated distances: a step, no slope.
                    let gap = dist.d[j + 1] - dist.d[j];
                    let rise = p.pieces[j + 1].1 - p.pieces[j].1;
                    slope[j].set_lane(l, rise / if gap > 0.0 { gap } else { f64::INFINITY });
                }
            }
        }
        Self { k0, slope }
    }

    /// Curvature at distances `s_m` ahead of each lane's projection, 1/m.
    #[inline(always)]
    pub fn curvature_at(&self, dist: &Distances, s_m: F64x8) -> F64x8 {
        let n = dist.len;
        match n {
            0 => F64x8::splat(0.0),
            1 => self.k0[0],
            _ => {
                let sc = s_m.clamp(F64x8::splat(dist.d[0]), F64x8::splat(dist.d[n - 1]));
                // The last interval starting at or before the distance (the last one
                // serves the end point).
                let mut k = self.k0[0] + self.slope[0] * (sc - F64x8::splat(dist.d[0]));
                for j in 1..n - 1 {
                    let dj = F64x8::splat(dist.d[j]);
                    let on = !sc.lt(dj);
                    k = F64x8::select(on, self.k0[j] + self.slope[j] * (sc - dj), k);
                }
                k
            }
        }
    }
}
