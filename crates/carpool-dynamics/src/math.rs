//! Branch-free `atan`, `sin`/`cos` and `tan` over [`Real`].
//!
//! A libm call inside the vehicle loop would stop it from vectorizing, so the models
//! use these instead: `atan` as its Taylor series for small arguments and Cephes' rational
//! form otherwise, Cephes' `sin`/`cos` polynomials with a three-part π/4 argument
//! reduction, and [`SinCos::turned`] for small changes of an angle whose sine and cosine
//! are known; written with selects instead of branches, chosen lane by lane. All stay
//! within a few ulp of glibc over the ranges vehicles see (tested).

use crate::Real;

const FRAC_PI_2: f64 = core::f64::consts::FRAC_PI_2;
const FRAC_PI_4: f64 = core::f64::consts::FRAC_PI_4;
/// tan(3π/8).
const TAN_3PI_8: f64 = 2.414_213_562_373_095;
/// Low bits of π/2 that `FRAC_PI_2` leaves out.
const MOREBITS: f64 = 6.123_233_995_736_766e-17;

const ATAN_P: [f64; 5] = [
    -8.750_608_600_031_904e-1,
    -1.615_753_718_733_365e1,
    -7.500_855_792_314_705e1,
    -1.228_866_684_490_136e2,
    -6.485_021_904_942_025e1,
];
const ATAN_Q: [f64; 5] = [
    2.485_846_490_142_306e1,
    1.650_270_098_316_988_5e2,
    4.328_810_604_912_903e2,
    4.853_903_996_359_137e2,
    1.945_506_571_482_614e2,
];

#[inline(always)]
fn polevl<T: Real>(x: T, coef: &[f64]) -> T {
    let mut acc = T::splat(coef[0]);
    for &c in &coef[1..] {
        acc = acc * x + T::splat(c);
    }
    acc
}

/// `p1evl`: like [`polevl`] with an implied leading coefficient 1.
#[inline(always)]
fn p1evl<T: Real>(x: T, coef: &[f64]) -> T {
    let mut acc = x + T::splat(coef[0]);
    for &c in &coef[1..] {
        acc = acc * x + T::splat(c);
    }
    acc
}

/// Below this |x|, [`atan`] is its Taylor series (no division).
pub const ATAN_SERIES_MAX: f64 = 0.1;

/// −1/3, 1/5, …, −1/15: the series of atan x after its first term, over x³, in x²,
/// highest power first. The first term dropped, x¹⁷/17, is below 6e-18·|x| for
/// |x| < [`ATAN_SERIES_MAX`].
const ATAN_SERIES: [f64; 7] = [-1.0 / 15.0, 1.0 / 13.0, -1.0 / 11.0, 1.0 / 9.0, -1.0 / 7.0, 1.0 / 5.0, -1.0 / 3.0];

/// Arc tangent, in (−π/2, π/2). NaN in, NaN out.
///
/// Lanes with |x| < [`ATAN_SERIES_MAX`] (vehicle slip angles, nearly always) take the
/// Taylor series, the others Cephes' rational form with its argument reduction; each
/// lane's result depends on that lane alone, so a lane group gives the scalar bits.
#[inline(always)]
pub fn atan<T: Real>(x: T) -> T {
    let series = x.abs().lt(T::splat(ATAN_SERIES_MAX));
    let z = x * x;
    let by_series = x + x * z * polevl(z, &ATAN_SERIES);
    if T::all(series) {
        return by_series;
    }
    T::select(series, by_series, atan_rational(x))
}

/// Cephes' `atan`: a rational approximation after reducing |x| to at most tan(π/8).
#[inline(always)]
fn atan_rational<T: Real>(x: T) -> T {
    let zero = T::splat(0.0);
    let one = T::splat(1.0);
    let ax = x.abs();
    let small = ax.lt(T::splat(0.66));
    if T::all(small) {
        // Every lane needs no reduction: the general path below with num = |x|, den = 1,
        // base = more = 0, written out without the division by one and the selects.
        // Same operations on the same values, so the same bits (a lane group takes this
        // branch exactly when each of its lanes would alone). The general path's two
        // additions of +0 are left out too: they change nothing, as |x|·r + |x| is never −0.
        let z = ax * ax;
        let r = z * polevl(z, &ATAN_P) / p1evl(z, &ATAN_Q);
        let y = ax * r + ax;
        return T::select(x.lt(zero), -y, y);
    }
    let big = ax.gt(T::splat(TAN_3PI_8));
    let mid = ax.gt(T::splat(0.66));
    // Reduce: big → −1/x, mid → (x−1)/(x+1), else x; one division for all three.
    let num = T::select(big, -one, T::select(mid, ax - one, ax));
    let den = T::select(big, ax, T::select(mid, ax + one, one));
    let xr = num / den;
    let base = T::select(big, T::splat(FRAC_PI_2), T::select(mid, T::splat(FRAC_PI_4), zero));
    let more = T::select(big, T::splat(MOREBITS), T::select(mid, T::splat(0.5 * MOREBITS), zero));
    let z = xr * xr;
    let r = z * polevl(z, &ATAN_P) / p1evl(z, &ATAN_Q);
    let y = base + ((xr * r + xr) + more);
    T::select(x.lt(zero), -y, y)
}

/// Arc tangent of `y / x` in (−π, π], the quadrant taken from the signs.
#[inline(always)]
pub fn atan2<T: Real>(y: T, x: T) -> T {
    let zero = T::splat(0.0);
    let pi = T::splat(core::f64::consts::PI);
    // atan of the smaller ratio keeps the argument in [−1, 1].
    let swap = x.abs().lt(y.abs());
    let num = T::select(swap, x, y);
    let den = T::select(swap, y, x);
    let den_safe = T::select(den.abs().gt(zero), den, T::splat(1.0));
    let a = atan(num / den_safe);
    // swap: atan(y/x) = ±π/2 − atan(x/y)
    let half = T::select(y.lt(zero), T::splat(-FRAC_PI_2), T::splat(FRAC_PI_2));
    let base = T::select(swap, half - a, a);
    // Left half-plane (x < 0, not swapped): add ±π.
    let shift = T::select(y.lt(zero), -pi, pi);
    T::select(swap, base, T::select(x.lt(zero), base + shift, base))
}

const SIN_COEF: [f64; 6] = [
    1.589_623_015_765_465_7e-10,
    -2.505_074_776_285_780_7e-8,
    2.755_731_362_138_572_5e-6,
    -1.984_126_982_958_954e-4,
    8.333_333_333_322_118e-3,
    -1.666_666_666_666_663e-1,
];
const COS_COEF: [f64; 6] = [
    -1.135_853_652_138_768_2e-11,
    2.087_570_084_197_473e-9,
    -2.755_731_417_929_674e-7,
    2.480_158_728_885_170_5e-5,
    -1.388_888_888_887_305_6e-3,
    4.166_666_666_666_659e-2,
];
/// 4/π.
const FOUR_OVER_PI: f64 = 1.273_239_544_735_162_7;
/// π/4 split in three parts whose products with a quadrant count are exact.
const DP1: f64 = 7.853_981_256_484_985e-1;
const DP2: f64 = 3.774_894_707_930_798e-8;
const DP3: f64 = 2.695_151_429_079_06e-15;

/// `(sin x, cos x)`. Accurate for |x| up to about 1e8 rad; NaN in, NaN out.
#[inline(always)]
pub fn sin_cos<T: Real>(x: T) -> (T, T) {
    let zero = T::splat(0.0);
    let one = T::splat(1.0);
    let ax = x.abs();
    // Octant count, rounded up to even: y ∈ {0, 2, 4, 6} (mod 8).
    let mut y = (ax * T::splat(FOUR_OVER_PI)).floor();
    let odd = y - T::splat(2.0) * (y * T::splat(0.5)).floor();
    y = y + odd;
    let z = ((ax - y * T::splat(DP1)) - y * T::splat(DP2)) - y * T::splat(DP3);
    let zz = z * z;
    let s = z + z * zz * polevl(zz, &SIN_COEF);
    let c = one - T::splat(0.5) * zz + zz * zz * polevl(zz, &COS_COEF);
    // Quadrant q = (y/2) mod 4.
    let half = y * T::splat(0.5);
    let q = half - T::splat(4.0) * (half * T::splat(0.25)).floor();
    let q1 = q.gt(T::splat(0.5));
    let q2 = q.gt(T::splat(1.5));
    let q3 = q.gt(T::splat(2.5));
    // sin: [s, c, −s, −c]; cos: [c, −s, −c, s]
    let sin_abs = T::select(q3, -c, T::select(q2, -s, T::select(q1, c, s)));
    let cos_v = T::select(q3, s, T::select(q2, -c, T::select(q1, -s, c)));
    let sin_v = T::select(x.lt(zero), -sin_abs, sin_abs);
    (sin_v, cos_v)
}

/// Tangent, for |x| < π/2.
#[inline(always)]
pub fn tan<T: Real>(x: T) -> T {
    let (s, c) = sin_cos(x);
    s / c
}

/// Largest |δ| that [`SinCos::turned`] serves from its series, rad. Larger turns take
/// a fresh `sin_cos`.
pub const TURN_SERIES_MAX_RAD: f64 = 0.1;

/// The sine and cosine of one angle, kept together so that a small change of the angle
/// can update them without a new argument reduction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SinCos<T> {
    /// sin of the angle.
    pub sin: T,
    /// cos of the angle.
    pub cos: T,
}

impl<T: Real> SinCos<T> {
    /// sin and cos of `x` (see [`sin_cos`]).
    #[inline(always)]
    pub fn of(x: T) -> Self {
        let (sin, cos) = sin_cos(x);
        Self { sin, cos }
    }

    /// sin and cos of the angle turned by `delta`; `x_after` is the turned angle as the
    /// caller rounded it.
    ///
    /// For |δ| ≤ [`TURN_SERIES_MAX_RAD`] this is the angle-addition formula with Taylor
    /// series for sin δ and cos δ − 1 (truncation below 3e-17) — a third of the work of
    /// [`sin_cos`] and none of its argument reduction. Lanes with a larger |δ| get
    /// `sin_cos(x_after)` instead, so each lane's result depends on that lane alone.
    #[inline(always)]
    pub fn turned(self, delta: T, x_after: T) -> Self {
        let small = delta.abs().lt(T::splat(TURN_SERIES_MAX_RAD));
        let z = delta * delta;
        // sin δ = δ − δ³/3! + δ⁵/5! − δ⁷/7! + δ⁹/9!
        let sin_d = delta + delta * z * polevl(z, &TURN_SIN_COEF);
        // cos δ − 1 = −δ²/2! + δ⁴/4! − δ⁶/6! + δ⁸/8!
        let cos_d_m1 = z * polevl(z, &TURN_COS_COEF);
        // Added as corrections to sin and cos, which they barely change.
        let sin = self.sin + (self.cos * sin_d + self.sin * cos_d_m1);
        let cos = self.cos + (self.cos * cos_d_m1 - self.sin * sin_d);
        let turned = Self { sin, cos };
        if T::all(small) {
            return turned;
        }
        let fresh = Self::of(x_after);
        Self { sin: T::select(small, turned.sin, fresh.sin), cos: T::select(small, turned.cos, fresh.cos) }
    }
}

/// 1/9!, −1/7!, 1/5!, −1/3!: the sine series after its first term, over δ³, in δ².
const TURN_SIN_COEF: [f64; 4] = [1.0 / 362_880.0, -1.0 / 5040.0, 1.0 / 120.0, -1.0 / 6.0];
/// 1/8!, −1/6!, 1/4!, −1/2!: the series of cos δ − 1, over δ², in δ².
const TURN_COS_COEF: [f64; 4] = [1.0 / 40_320.0, -1.0 / 720.0, 1.0 / 24.0, -0.5];
