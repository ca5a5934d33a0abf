//! Lateral vehicle dynamics: the models of `docs/equations.md`.
//!
//! * [`kinematic`]: the kinematic bicycle model with front and rear steering (§1).
//! * [`ackermann`]: outer/inner wheel angles (§2).
//! * [`dynamic`]: the nonlinear dynamic bicycle model (§3) and the low-speed blend to
//!   the kinematic model.
//! * [`tire`]: the lateral tire models, linear and Fiala with a friction limit (§6).
//! * [`linear`]: the linearized lateral model, its A/B matrices and the understeer
//!   gradient (§4).
//! * [`integrate`]: forward Euler and classic RK4 with sub-steps.
//! * [`jacobian`]: one period of a batch with its exact derivatives, by the forward-mode
//!   [`dual`] numbers (§8).
//! * [`textfile`]: reading config files with a size cap.
//!
//! Every model is written once, generic over [`Real`], so the same code runs one
//! vehicle at a time (`f64`) and eight vehicles per SIMD lane group ([`F64x8`]),
//! with identical bits: no fused multiply-add, no libm inside the models.

pub mod ackermann;
pub mod dual;
pub mod dynamic;
pub mod error;
pub mod integrate;
pub mod jacobian;
pub mod kinematic;
pub mod lanes;
pub mod linear;
pub mod math;
pub mod params;
#[cfg(feature = "serde")]
pub mod preset;
pub mod real;
pub mod simd;
pub mod simulate;
pub mod textfile;
pub mod tire;

pub use error::{DynamicsError, Num, SimulateError};
pub use integrate::{Integrator, MAX_SUBSTEPS};
pub use lanes::{F64x8, LANES, Mask8};
pub use params::VehicleParams;
pub use real::Real;
pub use tire::TireModel;
