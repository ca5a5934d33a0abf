//! Fixed-step integrators: forward Euler and classic fourth-order Runge–Kutta.

use crate::{DynamicsError, Real};

/// Most sub-steps of one period (a task's `substeps`, `simulate`'s): the work of a step
/// grows with them, and 10,000 is far beyond any use (1 µs sub-steps at 0.01 s).
pub const MAX_SUBSTEPS: u32 = 10_000;

/// A model state that an integrator can advance: a vector space over `T`.
pub trait OdeState<T: Real>: Copy {
    /// `self + h·d`, field by field.
    fn add_scaled(self, d: Self, h: T) -> Self;
}

/// A system ẋ = f(x). Implementations used in SIMD kernels mark `derivative`
/// `#[inline(always)]` so it is compiled into the kernel's dispatch target.
pub trait OdeSystem<T: Real, S: OdeState<T>> {
    /// f(x).
    fn derivative(&self, x: &S) -> S;
}

/// A closure as an [`OdeSystem`] (for scalar code).
#[derive(Debug, Clone, Copy)]
pub struct FnSystem<F>(pub F);

impl<T: Real, S: OdeState<T>, F: Fn(S) -> S> OdeSystem<T, S> for FnSystem<F> {
    #[inline]
    fn derivative(&self, x: &S) -> S {
        (self.0)(*x)
    }
}

/// The integration scheme used over each sub-step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "lowercase"))]
pub enum Integrator {
    /// Forward Euler, first order.
    Euler,
    /// Classic Runge–Kutta, fourth order.
    #[default]
    Rk4,
}

impl Integrator {
    /// Parses `"euler"` or `"rk4"`.
    pub fn from_name(name: &str) -> Result<Self, DynamicsError> {
        match name {
            "euler" => Ok(Self::Euler),
            "rk4" => Ok(Self::Rk4),
            _ => Err(DynamicsError::UnknownName {
                kind: "integrator",
                name: name.to_owned(),
                expected: "euler, rk4".to_owned(),
            }),
        }
    }

    /// One step of length `h` of `ẋ = f(x)`.
    #[inline(always)]
    pub fn step<T: Real, S: OdeState<T>>(self, x: S, h: T, f: impl Fn(S) -> S) -> S {
        self.step_system(&FnSystem(f), x, h)
    }

    /// One step of length `h` of `system`.
    #[inline(always)]
    pub fn step_system<T: Real, S: OdeState<T>>(self, system: &impl OdeSystem<T, S>, x: S, h: T) -> S {
        match self {
            Self::Euler => x.add_scaled(system.derivative(&x), h),
            Self::Rk4 => {
                let half = h * T::splat(0.5);
                let k1 = system.derivative(&x);
                let k2 = system.derivative(&x.add_scaled(k1, half));
                let k3 = system.derivative(&x.add_scaled(k2, half));
                let k4 = system.derivative(&x.add_scaled(k3, h));
                let sixth = h * T::splat(1.0 / 6.0);
                let third = h * T::splat(1.0 / 3.0);
                x.add_scaled(k1, sixth).add_scaled(k2, third).add_scaled(k3, third).add_scaled(k4, sixth)
            }
        }
    }

    /// `substeps` steps of length `dt / substeps` (one control period of `dt`).
    #[inline(always)]
    pub fn advance<T: Real, S: OdeState<T>>(self, mut x: S, dt: T, substeps: u32, f: impl Fn(S) -> S) -> S {
        let h = dt / T::splat(f64::from(substeps.max(1)));
        for _ in 0..substeps.max(1) {
            x = self.step(x, h, &f);
        }
        x
    }
}
