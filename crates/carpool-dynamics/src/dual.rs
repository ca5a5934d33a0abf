//! Forward-mode dual numbers over [`Real`]: a value and its derivatives with respect
//! to `N` seeded inputs, carried through the same model code as plain numbers.
//!
//! `Dual<T, N>` is itself a [`Real`], so every model, tire law and integrator of this
//! crate runs on it unchanged, and one pass gives a step's result together with its
//! exact derivatives (`docs/equations.md` §8). The value part performs exactly the
//! operations the plain `T` code performs, in the same order, so it has the same bits;
//! comparisons and selects look at the value alone and pass the derivatives of the
//! branch taken. `T` may be `f64` or a lane group ([`crate::F64x8`]), so the tangents
//! ride on the same SIMD lanes as the values.

use core::ops::{Add, Div, Mul, Neg, Sub};

use crate::Real;

/// A value `re` with its partial derivatives `eps[k]` = ∂re/∂(seed k).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dual<T, const N: usize> {
    /// The value, bit-identical to the plain computation's.
    pub re: T,
    /// Its derivatives with respect to the seeded inputs.
    pub eps: [T; N],
}

impl<T: Real, const N: usize> Dual<T, N> {
    /// A constant: derivative 0 with respect to every seed.
    #[inline]
    pub fn constant(re: T) -> Self {
        Self { re, eps: [T::splat(0.0); N] }
    }

    /// The seed `k`: derivative 1 with respect to itself, 0 to the others.
    #[inline]
    pub fn seed(re: T, k: usize) -> Self {
        let mut d = Self::constant(re);
        d.eps[k] = T::splat(1.0);
        d
    }

    /// `eps[k] = f(a.eps[k], b.eps[k])` for every `k` (a loop, not a closure call per
    /// element after inlining, so that it vectorizes in the dispatch target).
    #[inline]
    fn zip(a: &[T; N], b: &[T; N], f: impl Fn(T, T) -> T) -> [T; N] {
        let mut out = *a;
        for k in 0..N {
            out[k] = f(a[k], b[k]);
        }
        out
    }

    #[inline]
    fn map(a: &[T; N], f: impl Fn(T) -> T) -> [T; N] {
        let mut out = *a;
        for o in out.iter_mut() {
            *o = f(*o);
        }
        out
    }
}

impl<T: Real, const N: usize> Add for Dual<T, N> {
    type Output = Self;
    #[inline]
    fn add(self, o: Self) -> Self {
        Self { re: self.re + o.re, eps: Self::zip(&self.eps, &o.eps, |a, b| a + b) }
    }
}

impl<T: Real, const N: usize> Sub for Dual<T, N> {
    type Output = Self;
    #[inline]
    fn sub(self, o: Self) -> Self {
        Self { re: self.re - o.re, eps: Self::zip(&self.eps, &o.eps, |a, b| a - b) }
    }
}

impl<T: Real, const N: usize> Neg for Dual<T, N> {
    type Output = Self;
    #[inline]
    fn neg(self) -> Self {
        Self { re: -self.re, eps: Self::map(&self.eps, |a| -a) }
    }
}

impl<T: Real, const N: usize> Mul for Dual<T, N> {
    type Output = Self;
    /// (a·b)' = a'·b + a·b'.
    #[inline]
    #[allow(clippy::suspicious_arithmetic_impl)] // the product rule adds
    fn mul(self, o: Self) -> Self {
        let (a, b) = (self.re, o.re);
        Self { re: a * b, eps: Self::zip(&self.eps, &o.eps, |da, db| da * b + a * db) }
    }
}

impl<T: Real, const N: usize> Div for Dual<T, N> {
    type Output = Self;
    /// (a/b)' = (a' − (a/b)·b')/b.
    #[inline]
    #[allow(clippy::suspicious_arithmetic_impl)] // the quotient rule subtracts and multiplies
    fn div(self, o: Self) -> Self {
        let q = self.re / o.re;
        let b = o.re;
        Self { re: q, eps: Self::zip(&self.eps, &o.eps, |da, db| (da - q * db) / b) }
    }
}

impl<T: Real, const N: usize> Real for Dual<T, N> {
    type Mask = T::Mask;

    #[inline]
    fn splat(v: f64) -> Self {
        Self::constant(T::splat(v))
    }
    #[inline]
    fn lt(self, other: Self) -> T::Mask {
        self.re.lt(other.re)
    }
    #[inline]
    fn all(mask: T::Mask) -> bool {
        T::all(mask)
    }
    #[inline]
    fn select(mask: T::Mask, a: Self, b: Self) -> Self {
        Self { re: T::select(mask, a.re, b.re), eps: Self::zip(&a.eps, &b.eps, |x, y| T::select(mask, x, y)) }
    }
    /// |x|, with derivative +x' at x = 0 (and at −0): the side `x.lt(0)` selects
    /// elsewhere too, so that `sign(x)·f(|x|)` written with that select gets the
    /// derivative f'(0)·x' of its right-hand branch.
    #[inline]
    fn abs(self) -> Self {
        Self::select(self.re.lt(T::splat(0.0)), -self, self)
    }
    /// √x, with derivative x'/(2√x) (infinite at x = 0; the models take roots of
    /// quantities ≥ 1 only).
    #[inline]
    fn sqrt(self) -> Self {
        let r = self.re.sqrt();
        let two_r = T::splat(2.0) * r;
        Self { re: r, eps: Self::map(&self.eps, |d| d / two_r) }
    }
    /// ⌊x⌋, a step function: derivative 0 (the argument reductions of `math` use it).
    #[inline]
    fn floor(self) -> Self {
        Self::constant(self.re.floor())
    }
}
