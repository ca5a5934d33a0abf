//! [`F64x8`]: eight vehicles' worth of one quantity, operated on lane-wise.
//!
//! Plain arrays with element-wise loops: inside a function compiled for AVX2 or
//! AVX-512 (see `carpool-batch`'s kernel dispatch) LLVM turns each operation into one
//! or two vector instructions; in a portable build they stay correct SSE2 code.

use core::ops::{Add, BitAnd, BitOr, Div, Mul, Neg, Not, Sub};

use crate::Real;

/// Number of vehicles in one lane group.
pub const LANES: usize = 8;

/// Eight `f64` lanes, 64-byte aligned (one AVX-512 register, two AVX2 registers).
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C, align(64))]
pub struct F64x8(pub [f64; LANES]);

impl F64x8 {
    /// Lane `i`.
    #[inline(always)]
    pub fn lane(&self, i: usize) -> f64 {
        self.0[i]
    }
    /// Sets lane `i`.
    #[inline(always)]
    pub fn set_lane(&mut self, i: usize, v: f64) {
        self.0[i] = v;
    }
}

impl Default for F64x8 {
    fn default() -> Self {
        F64x8([0.0; LANES])
    }
}

// Explicit loops, no closures: a closure is a separate function that might not be
// inlined into (and so not compiled for) the dispatch target.
macro_rules! binop {
    ($tr:ident, $f:ident, $op:tt) => {
        impl $tr for F64x8 {
            type Output = F64x8;
            #[inline(always)]
            fn $f(self, o: F64x8) -> F64x8 {
                let mut out = [0.0; LANES];
                for i in 0..LANES {
                    out[i] = self.0[i] $op o.0[i];
                }
                F64x8(out)
            }
        }
    };
}

macro_rules! unop {
    ($self:ident, $f:expr) => {{
        let mut out = [0.0; LANES];
        for i in 0..LANES {
            out[i] = $f($self.0[i]);
        }
        F64x8(out)
    }};
}
binop!(Add, add, +);
binop!(Sub, sub, -);
binop!(Mul, mul, *);
binop!(Div, div, /);

impl Neg for F64x8 {
    type Output = F64x8;
    #[inline(always)]
    fn neg(self) -> F64x8 {
        unop!(self, |a: f64| -a)
    }
}

/// Lane-wise mask: all bits set where true, so a select is a bitwise blend.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Mask8([u64; LANES]);

impl Mask8 {
    /// Every lane `v`.
    #[inline(always)]
    pub fn splat(v: bool) -> Self {
        Mask8([u64::from(v).wrapping_neg(); LANES])
    }
    /// Lane i set where bit i of `bits` is.
    #[inline(always)]
    pub fn from_bits(bits: u8) -> Self {
        let mut m = [0u64; LANES];
        for i in 0..LANES {
            m[i] = u64::from((bits >> i) & 1).wrapping_neg();
        }
        Mask8(m)
    }
    /// Lane `i`.
    #[inline(always)]
    pub fn lane(&self, i: usize) -> bool {
        self.0[i] != 0
    }
    /// Sets lane `i`.
    #[inline(always)]
    pub fn set_lane(&mut self, i: usize, v: bool) {
        self.0[i] = u64::from(v).wrapping_neg();
    }
}

macro_rules! mask_op {
    ($tr:ident, $f:ident, $op:tt) => {
        impl $tr for Mask8 {
            type Output = Mask8;
            #[inline(always)]
            fn $f(self, o: Mask8) -> Mask8 {
                let mut out = [0u64; LANES];
                for i in 0..LANES {
                    out[i] = self.0[i] $op o.0[i];
                }
                Mask8(out)
            }
        }
    };
}
mask_op!(BitAnd, bitand, &);
mask_op!(BitOr, bitor, |);

impl Not for Mask8 {
    type Output = Mask8;
    #[inline(always)]
    fn not(self) -> Mask8 {
        let mut out = [0u64; LANES];
        for i in 0..LANES {
            out[i] = !self.0[i];
        }
        Mask8(out)
    }
}

impl Real for F64x8 {
    type Mask = Mask8;

    #[inline(always)]
    fn splat(v: f64) -> Self {
        F64x8([v; LANES])
    }
    #[inline(always)]
    fn lt(self, other: Self) -> Mask8 {
        let mut m = [0u64; LANES];
        for i in 0..LANES {
            m[i] = ((self.0[i] < other.0[i]) as u64).wrapping_neg();
        }
        Mask8(m)
    }
    #[inline(always)]
    fn all(mask: Mask8) -> bool {
        let mut acc = u64::MAX;
        for m in mask.0 {
            acc &= m;
        }
        acc != 0
    }
    #[inline(always)]
    fn select(mask: Mask8, a: Self, b: Self) -> Self {
        let mut out = [0.0; LANES];
        for i in 0..LANES {
            let bits = (a.0[i].to_bits() & mask.0[i]) | (b.0[i].to_bits() & !mask.0[i]);
            out[i] = f64::from_bits(bits);
        }
        F64x8(out)
    }
    #[inline(always)]
    fn abs(self) -> Self {
        unop!(self, f64::abs)
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        unop!(self, f64::sqrt)
    }
    #[inline(always)]
    fn floor(self) -> Self {
        unop!(self, f64::floor)
    }
}
