//! The vectorizable math against the standard library, and scalar vs lanes bits.

use carpool_dynamics::math::{SinCos, TURN_SERIES_MAX_RAD, atan, atan2, sin_cos};
use carpool_dynamics::{F64x8, LANES, Real};

fn ulps(a: f64, b: f64) -> u64 {
    if a == b {
        return 0;
    }
    let (ia, ib) = (a.to_bits() as i64, b.to_bits() as i64);
    ia.abs_diff(ib)
}

fn grid(lo: f64, hi: f64, n: usize) -> impl Iterator<Item = f64> {
    (0..=n).map(move |i| lo + (hi - lo) * (i as f64) / (n as f64))
}

#[test]
fn atan_is_within_two_ulp_of_std() {
    let mut worst = 0;
    // Densely around the series' bound (|x| < 0.1) as well as far out.
    for x in grid(-50.0, 50.0, 200_001).chain(grid(-1e6, 1e6, 10_001)).chain(grid(-0.2, 0.2, 400_001)) {
        worst = worst.max(ulps(atan(x), x.atan()));
    }
    for x in [1e-300, 5e-324, 1e-8, 0.099_999_999_999_999_99] {
        assert!(ulps(atan(x), x.atan()) <= 1 && ulps(atan(-x), (-x).atan()) <= 1, "atan({x})");
    }
    // (atan(−0) is +0 here, −0 in std: the one place the sign of a zero differs.)
    assert_eq!(atan(-0.0f64), 0.0);
    assert!(worst <= 2, "atan worst error {worst} ulp");
    assert!(atan(f64::NAN).is_nan());
    assert_eq!(atan(f64::INFINITY), std::f64::consts::FRAC_PI_2);
}

#[test]
fn sin_cos_are_within_two_ulp_of_std_or_tiny_absolute() {
    let (mut worst_s, mut worst_c) = (0.0f64, 0.0f64);
    for x in grid(-1000.0, 1000.0, 400_001) {
        let (s, c) = sin_cos(x);
        // Relative to the magnitude 1 of the functions: ulps of 1.0 are 2.2e-16.
        worst_s = worst_s.max((s - x.sin()).abs());
        worst_c = worst_c.max((c - x.cos()).abs());
    }
    assert!(worst_s < 4.5e-16 && worst_c < 4.5e-16, "sin {worst_s:e}, cos {worst_c:e}");
    assert!(sin_cos(f64::NAN).0.is_nan());
}

#[test]
fn atan2_matches_std_in_every_quadrant() {
    let mut worst = 0.0f64;
    for y in grid(-3.0, 3.0, 601) {
        for x in grid(-3.0, 3.0, 601) {
            let d = (atan2(y, x) - y.atan2(x)).abs();
            // ±π at the negative x axis: both conventions are the same angle.
            let d = d.min((d - 2.0 * std::f64::consts::PI).abs());
            worst = worst.max(d);
        }
    }
    assert!(worst < 1e-15, "atan2 worst {worst:e}");
}

#[test]
fn lanes_give_the_scalar_bits() {
    // Coarse steps mix series, rational and reduced lanes in most groups.
    let xs: Vec<f64> = grid(-20.0, 20.0, 8 * 1000 + 7).chain(grid(-0.3, 0.3, 8 * 500 + 3)).collect();
    for chunk in xs.chunks_exact(LANES) {
        let v = F64x8(chunk.try_into().unwrap());
        let (vs, vc) = sin_cos(v);
        let va = atan(v);
        let v2 = atan2(v, v * F64x8::splat(-0.7) + F64x8::splat(0.3));
        let vq = v.sqrt();
        for i in 0..LANES {
            let x = chunk[i];
            let (s, c) = sin_cos(x);
            assert_eq!(vs.lane(i).to_bits(), s.to_bits());
            assert_eq!(vc.lane(i).to_bits(), c.to_bits());
            assert_eq!(va.lane(i).to_bits(), atan(x).to_bits());
            assert_eq!(v2.lane(i).to_bits(), atan2(x, x * -0.7 + 0.3).to_bits());
            assert_eq!(vq.lane(i).to_bits(), x.sqrt().to_bits());
        }
    }
}

#[test]
fn turned_sin_cos_match_a_fresh_evaluation() {
    // Angles anywhere, turns up to twice the series bound (so both paths are taken).
    let (mut worst, mut worst_near) = (0.0f64, 0.0f64);
    for a in grid(-40.0, 40.0, 2001).chain(grid(-1.0, 1.0, 2001)) {
        for d in grid(-2.0 * TURN_SERIES_MAX_RAD, 2.0 * TURN_SERIES_MAX_RAD, 401) {
            let t = SinCos::of(a).turned(d, a + d);
            let (s, c) = ((a + d).sin(), (a + d).cos());
            let err = (t.sin - s).abs().max((t.cos - c).abs());
            worst = worst.max(err);
            if a.abs() <= 1.0 {
                worst_near = worst_near.max(err);
            }
        }
    }
    // The series turns the exact sum a + δ; std evaluates the rounded one (off by up to
    // half an ulp of 40 rad, 3.6e-15). Near zero, the rounding is below an ulp of 1.
    assert!(worst < 4e-15, "turned sin/cos worst {worst:e}");
    assert!(worst_near < 4.5e-16, "turned sin/cos worst near 0 {worst_near:e}");
    assert!(SinCos::of(1.0).turned(f64::NAN, f64::NAN).sin.is_nan());
}

#[test]
fn turned_lanes_give_the_scalar_bits_whatever_their_neighbours() {
    // Groups that mix series lanes and fresh lanes: each lane must not depend on the others.
    let deltas = [0.001, -0.05, 0.3, 0.099, -2.0, 1e-9, 0.0, -0.1];
    for (g, a0) in grid(-7.0, 7.0, 99).enumerate() {
        let a: [f64; LANES] = std::array::from_fn(|i| a0 + 0.37 * i as f64);
        let d: [f64; LANES] = std::array::from_fn(|i| deltas[(i + g) % LANES]);
        let after: [f64; LANES] = std::array::from_fn(|i| a[i] + d[i]);
        let v = SinCos::of(F64x8(a)).turned(F64x8(d), F64x8(after));
        for i in 0..LANES {
            let s = SinCos::of(a[i]).turned(d[i], after[i]);
            assert_eq!(v.sin.lane(i).to_bits(), s.sin.to_bits(), "lane {i} of group {g}");
            assert_eq!(v.cos.lane(i).to_bits(), s.cos.to_bits(), "lane {i} of group {g}");
        }
    }
}
