//! The procedural road generator: random open roads within curvature and curvature-rate
//! bounds.
//!
//! A road starts straight (κ = 0) and alternates constant-curvature stretches (a straight
//! with probability `straight_probability`, else an arc of curvature uniform in
//! [−κmax, κmax]) of length uniform in [min, max] segment length, with clothoid transitions
//! between them whose rate |dκ/ds| is uniform in [½, 1] × the bound. The last piece is cut
//! at `length_m` (a cut clothoid just ends at an intermediate curvature, still in bounds).
//! Because each table interval carries the mean curvature of the profile over it, the
//! table's |κ_i| ≤ κmax and |κ_{i+1} − κ_i|/ds ≤ the rate bound too (tested).

use rand::{Rng, RngExt};

use super::error::{RoadError, in_range, positive};
use super::table::{MAX_TURN_PER_INTERVAL_RAD, Piece};
use crate::limits::{
    MAX_CURVATURE_1PM, MAX_CURVATURE_RATE_1PM2, MAX_ROAD_LENGTH_M, MAX_ROAD_PIECES, MAX_TABLE_SAMPLES,
};

pub(crate) fn default_min_segment_length_m() -> f64 {
    20.0
}
pub(crate) fn default_max_segment_length_m() -> f64 {
    150.0
}
pub(crate) fn default_straight_probability() -> f64 {
    0.25
}

/// The generator's parameters (the fields of `RoadSpec::Generated`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Generator {
    pub length_m: f64,
    pub max_curvature_1pm: f64,
    pub max_curvature_rate_1pm2: f64,
    pub min_segment_length_m: f64,
    pub max_segment_length_m: f64,
    pub straight_probability: f64,
}

impl Generator {
    /// Checks the parameters, and the size of the road they make, before anything is
    /// drawn or allocated.
    pub(crate) fn validate(&self, ds_m: f64) -> Result<(), RoadError> {
        let length = positive("length_m", self.length_m)?;
        in_range("length_m", length, (0.0, MAX_ROAD_LENGTH_M), " m")?;
        let kmax = positive("max_curvature_1pm", self.max_curvature_1pm)?;
        in_range("max_curvature_1pm", kmax, (0.0, MAX_CURVATURE_1PM), " 1/m")?;
        let rate = positive("max_curvature_rate_1pm2", self.max_curvature_rate_1pm2)?;
        in_range("max_curvature_rate_1pm2", rate, (0.0, MAX_CURVATURE_RATE_1PM2), " 1/m²")?;
        let lo = positive("min_segment_length_m", self.min_segment_length_m)?;
        let hi = positive("max_segment_length_m", self.max_segment_length_m)?;
        in_range("max_segment_length_m", hi, (0.0, MAX_ROAD_LENGTH_M), " m")?;
        let samples = super::build::table_intervals(length, ds_m, false) + 1.0;
        if samples > MAX_TABLE_SAMPLES as f64 {
            return Err(RoadError::out_of_range(
                "length_m",
                length,
                format!(
                    "length_m / ds_m = {length} / {ds_m} = {samples} table samples; a road table holds at most \
                     {MAX_TABLE_SAMPLES}"
                ),
            ));
        }
        // Each straight or arc is at least `lo` long and is followed by at most one
        // transition: the piece list is at most 2·(length/lo + 1) long.
        let holds = (length / lo).ceil() + 1.0;
        if 2.0 * holds > MAX_ROAD_PIECES as f64 {
            return Err(RoadError::out_of_range(
                "min_segment_length_m",
                lo,
                format!(
                    "length_m / min_segment_length_m = {} stretches; a road is built from at most \
                     {MAX_ROAD_PIECES} pieces (half of them stretches)",
                    carpool_dynamics::Num(length / lo)
                ),
            ));
        }
        if hi < lo {
            return Err(RoadError::OutOfRange {
                field: "max_segment_length_m".into(),
                value: hi,
                reason: format!("must be >= min_segment_length_m = {lo}"),
            });
        }
        let p = self.straight_probability;
        if !(0.0..=1.0).contains(&p) {
            return Err(RoadError::OutOfRange {
                field: "straight_probability".into(),
                value: p,
                reason: "must be in [0, 1]".into(),
            });
        }
        let limit = MAX_TURN_PER_INTERVAL_RAD / ds_m;
        if kmax > limit {
            return Err(RoadError::Curvature {
                field: "max_curvature_1pm".into(),
                value: kmax,
                reason: format!("must be <= {MAX_TURN_PER_INTERVAL_RAD}/ds_m = {limit} at ds_m = {ds_m}"),
            });
        }
        Ok(())
    }

    /// Draws the curvature profile. `validate` has passed.
    pub(crate) fn draw_pieces<R: Rng + ?Sized>(&self, rng: &mut R) -> Vec<Piece> {
        let kmax = self.max_curvature_1pm;
        let mut pieces = Vec::new();
        let mut kappa = 0.0_f64;
        let mut total = 0.0_f64;
        // Appends up to `len` m (cut at the road's length); false once the road is full.
        let mut push = |pieces: &mut Vec<Piece>, len: f64, k0: f64, k1: f64| -> bool {
            let remaining = self.length_m - total;
            if len >= remaining {
                let k_end = k0 + (k1 - k0) * (remaining / len);
                pieces.push(Piece { length_m: remaining, kappa_start_1pm: k0, kappa_end_1pm: k_end });
                total = self.length_m;
                false
            } else {
                pieces.push(Piece { length_m: len, kappa_start_1pm: k0, kappa_end_1pm: k1 });
                total += len;
                true
            }
        };
        loop {
            let hold = rng.random_range(self.min_segment_length_m..=self.max_segment_length_m);
            if !push(&mut pieces, hold, kappa, kappa) {
                break;
            }
            let target = if rng.random_bool(self.straight_probability) { 0.0 } else { rng.random_range(-kmax..=kmax) };
            if target != kappa {
                let rate = self.max_curvature_rate_1pm2 * rng.random_range(0.5..=1.0);
                let len = (target - kappa).abs() / rate;
                if !push(&mut pieces, len, kappa, target) {
                    break;
                }
                kappa = target;
            }
        }
        pieces
    }
}
