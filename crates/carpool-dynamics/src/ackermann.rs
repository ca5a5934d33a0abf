//! Ackermann steering geometry (`docs/equations.md` §2).

use crate::{DynamicsError, VehicleParams};

/// Outer and inner front-wheel angles `(δo, δi)` for a path of radius `radius_m`:
/// δo = L/(R + lw/2), δi = L/(R − lw/2), rad. The radius must exceed half the track.
pub fn wheel_angles(p: &VehicleParams, radius_m: f64) -> Result<(f64, f64), DynamicsError> {
    let half_track = 0.5 * p.track_width_m;
    if !(radius_m.is_finite() && radius_m > half_track) {
        return Err(DynamicsError::OutOfRange {
            field: "radius_m",
            value: radius_m,
            reason: "must be finite and larger than half the track width",
        });
    }
    let l = p.wheelbase_m();
    Ok((l / (radius_m + half_track), l / (radius_m - half_track)))
}
