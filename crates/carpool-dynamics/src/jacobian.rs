//! One period of a model for a batch of vehicles, and its exact derivatives with
//! respect to the state, the input and five vehicle parameters (`docs/equations.md` §8).
//!
//! The derivatives are forward-mode: [`crate::simulate::period`], the code that
//! [`crate::simulate::simulate`] integrates with, runs on [`Dual`] numbers whose
//! tangents are seeded with the state, the input and the parameters. So the next state and every derivative come out of one pass through the
//! same model, tire and integrator code, sub-steps and RK4 stages included; there is no
//! second, hand-written derivative to drift from the model. The value part does the
//! plain operations in the plain order, so [`step_jacobians`]'s next state has the bits
//! of [`step`] and of `simulate`'s one-period output.

use crate::dual::Dual;
use crate::dynamic::ChassisParts;
use crate::simd::{SimdKernel, SimdLevel};
use crate::simulate::{MAX_STATES, Model, PeriodVehicle, SimulateOptions, check_inputs, check_options, period};
use crate::tire::validate_friction;
use crate::{F64x8, LANES, Real, SimulateError, VehicleParams};

/// The parameters [`step_jacobians`] differentiates with respect to, in the order of
/// [`StepJacobians::dparams`].
pub const PARAM_NAMES: [&str; 5] =
    ["mass_kg", "yaw_inertia_kgm2", "c_alpha_front_n_per_rad", "c_alpha_rear_n_per_rad", "friction"];

/// A batch of `n` vehicles, one period each.
#[derive(Debug, Clone, Copy)]
pub struct Batch<'a> {
    /// States, `n × n_states`, row-major.
    pub x: &'a [f64],
    /// Inputs held over the period, `n × n_inputs`, row-major (steering clipped to
    /// ±`max_steer_rad` as in `simulate`).
    pub u: &'a [f64],
    /// One vehicle for every row, or one per row.
    pub vehicles: &'a [VehicleParams],
    /// One friction (μ of the saturating tire, the stiffness factor of the linear one)
    /// for every row, or one per row; replaces `SimulateOptions::friction`.
    pub friction: &'a [f64],
}

/// The next states of a batch and their derivatives. Row `i` of every array belongs to
/// vehicle `i`.
#[derive(Debug, Clone, PartialEq)]
pub struct StepJacobians {
    /// Vehicles n.
    pub n: usize,
    /// States per vehicle.
    pub n_states: usize,
    /// Inputs per vehicle.
    pub n_inputs: usize,
    /// x_next, `n × n_states`.
    pub x_next: Vec<f64>,
    /// ∂x_next/∂x, `n × n_states × n_states`: `[i][r][c]` = ∂x_next[r]/∂x[c].
    pub dx: Vec<f64>,
    /// ∂x_next/∂u, `n × n_states × n_inputs`: `[i][r][j]` = ∂x_next[r]/∂u[j].
    pub du: Vec<f64>,
    /// ∂x_next/∂p for each parameter of [`PARAM_NAMES`], each `n × n_states`.
    pub dparams: [Vec<f64>; 5],
}

/// Checks a batch for `model`; returns its number of rows.
fn check_batch(model: Model, batch: &Batch<'_>, opts: &SimulateOptions) -> Result<usize, SimulateError> {
    check_options(model, &SimulateOptions { friction: 1.0, ..*opts })?;
    let (ns, ni) = (model.state_names().len(), model.input_names().len());
    if !batch.x.len().is_multiple_of(ns) {
        return Err(SimulateError::Shape { what: "x", expected: ns, got: batch.x.len() });
    }
    let n = batch.x.len() / ns;
    if batch.u.len() != n * ni {
        return Err(SimulateError::Shape { what: "u", expected: n * ni, got: batch.u.len() });
    }
    for (what, len) in [("vehicles", batch.vehicles.len()), ("friction", batch.friction.len())] {
        if len != 1 && len != n {
            return Err(SimulateError::Shape { what, expected: n, got: len });
        }
    }
    for (row, v) in batch.vehicles.iter().enumerate() {
        v.validate().map_err(|source| SimulateError::InRow { what: "vehicle", row, source })?;
    }
    for (row, &f) in batch.friction.iter().enumerate() {
        validate_friction(f).map_err(|source| SimulateError::InRow { what: "friction", row, source })?;
    }
    if let Some(i) = batch.x.iter().position(|v| !v.is_finite()) {
        return Err(SimulateError::BadElement {
            what: "x",
            row: i / ns,
            col: i % ns,
            value: batch.x[i],
            reason: "not finite",
        });
    }
    check_inputs(model, opts, "u", batch.u, ni)?;
    Ok(n)
}

/// Row `i`'s vehicle and friction.
fn row_vehicle(batch: &Batch<'_>, i: usize) -> (VehicleParams, f64) {
    let pick = |len: usize| if len == 1 { 0 } else { i };
    (batch.vehicles[pick(batch.vehicles.len())], batch.friction[pick(batch.friction.len())])
}

/// The rows of lane group `g` (the last group repeats its last row in the lanes past `n`).
fn group_rows(g: usize, n: usize) -> [usize; LANES] {
    core::array::from_fn(|l| (g * LANES + l).min(n - 1))
}

/// One period of every vehicle of `batch`: `n × n_states` next states, the values that
/// [`crate::simulate::simulate`] gives for each row alone, bit for bit.
pub fn step(model: Model, batch: &Batch<'_>, opts: &SimulateOptions) -> Result<Vec<f64>, SimulateError> {
    let n = check_batch(model, batch, opts)?;
    let mut out = vec![0.0; n * model.state_names().len()];
    if n > 0 {
        SimdLevel::detect().run(StepKernel { model, batch, opts, out: &mut out, n });
    }
    Ok(out)
}

/// One period of every vehicle of `batch` with its derivatives: see [`StepJacobians`].
///
/// Derivatives are those of the computed step: exact up to rounding wherever the step is
/// differentiable. Where it is not (a steering input at exactly ±`max_steer_rad`, a Fiala
/// axle exactly at the full-sliding slip, Vx exactly at the 1e-3 m/s floor) they are
/// one-sided, from the branch the value takes: the clipped steer's derivative is 0 at
/// the limit; the Fiala force's slope is 0 at and beyond full sliding (its true value,
/// the force being C¹ there) and Cα·(1 − z)² on the side of positive slip at α = 0 (also
/// its true value; only the second derivative jumps there).
pub fn step_jacobians(model: Model, batch: &Batch<'_>, opts: &SimulateOptions) -> Result<StepJacobians, SimulateError> {
    let n = check_batch(model, batch, opts)?;
    let (ns, ni) = (model.state_names().len(), model.input_names().len());
    let mut out = StepJacobians {
        n,
        n_states: ns,
        n_inputs: ni,
        x_next: vec![0.0; n * ns],
        dx: vec![0.0; n * ns * ns],
        du: vec![0.0; n * ns * ni],
        dparams: core::array::from_fn(|_| vec![0.0; n * ns]),
    };
    // Tangents: the states, the inputs, the five parameters.
    for i in 0..n {
        match model {
            Model::Kinematic => row_jacobians::<11>(model, opts, batch, i, &mut out),
            Model::Dynamic | Model::Linear => row_jacobians::<12>(model, opts, batch, i, &mut out),
        }
    }
    Ok(out)
}

/// The plain periods of a batch, eight rows per lane group.
struct StepKernel<'a> {
    model: Model,
    batch: &'a Batch<'a>,
    opts: &'a SimulateOptions,
    out: &'a mut [f64],
    n: usize,
}

impl SimdKernel for StepKernel<'_> {
    type Output = ();
    #[inline(always)]
    fn run(self) {
        let (ns, ni) = (self.model.state_names().len(), self.model.input_names().len());
        for g in 0..self.n.div_ceil(LANES) {
            let rows = group_rows(g, self.n);
            let lanes = |f: &dyn Fn(usize) -> f64| F64x8(core::array::from_fn(|l| f(rows[l])));
            let vehicles: [(VehicleParams, f64); LANES] = core::array::from_fn(|l| row_vehicle(self.batch, rows[l]));
            let vehicle = PeriodVehicle { parts: lane_parts(&vehicles), max_steer_rad: lane_max_steer(&vehicles) };
            let x: [F64x8; MAX_STATES] =
                core::array::from_fn(|c| if c < ns { lanes(&|i| self.batch.x[i * ns + c]) } else { F64x8::splat(0.0) });
            let u: [F64x8; 3] =
                core::array::from_fn(|j| if j < ni { lanes(&|i| self.batch.u[i * ni + j]) } else { F64x8::splat(0.0) });
            let next = period(self.model, self.opts, &vehicle, &x, &u[..ni]);
            for (l, &i) in rows.iter().enumerate().take(self.n - g * LANES) {
                for r in 0..ns {
                    self.out[i * ns + r] = next[r].lane(l);
                }
            }
        }
    }
}

/// The chassis parts of a lane group: lane `l` from `vehicles[l]` and its friction.
#[inline(always)]
fn lane_parts(vehicles: &[(VehicleParams, f64); LANES]) -> ChassisParts<F64x8> {
    let v = |f: fn(&VehicleParams) -> f64| F64x8(core::array::from_fn(|l| f(&vehicles[l].0)));
    ChassisParts {
        mass_kg: v(|p| p.mass_kg),
        yaw_inertia_kgm2: v(|p| p.yaw_inertia_kgm2),
        lf_m: v(|p| p.lf_m),
        lr_m: v(|p| p.lr_m),
        c_alpha_front_n_per_rad: v(|p| p.c_alpha_front_n_per_rad),
        c_alpha_rear_n_per_rad: v(|p| p.c_alpha_rear_n_per_rad),
        friction: F64x8(core::array::from_fn(|l| vehicles[l].1)),
    }
}

/// The largest steering angles of a lane group.
#[inline(always)]
fn lane_max_steer(vehicles: &[(VehicleParams, f64); LANES]) -> F64x8 {
    F64x8(core::array::from_fn(|l| vehicles[l].0.max_steer_rad))
}

/// One row's period on duals with `N` = states + inputs + 5 tangents, written into
/// row `i` of `out`. Scalar duals, compiled once per `N` (not per SIMD level): the
/// tangent arrays vectorize on their own.
#[inline(never)]
fn row_jacobians<const N: usize>(
    model: Model,
    opts: &SimulateOptions,
    batch: &Batch<'_>,
    i: usize,
    out: &mut StepJacobians,
) {
    type D<const N: usize> = Dual<f64, N>;
    let (ns, ni) = (out.n_states, out.n_inputs);
    debug_assert_eq!(N, ns + ni + PARAM_NAMES.len());
    let p0 = ns + ni;
    let (p, friction) = row_vehicle(batch, i);
    let parts = ChassisParts {
        mass_kg: D::<N>::seed(p.mass_kg, p0),
        yaw_inertia_kgm2: D::seed(p.yaw_inertia_kgm2, p0 + 1),
        lf_m: D::constant(p.lf_m),
        lr_m: D::constant(p.lr_m),
        c_alpha_front_n_per_rad: D::seed(p.c_alpha_front_n_per_rad, p0 + 2),
        c_alpha_rear_n_per_rad: D::seed(p.c_alpha_rear_n_per_rad, p0 + 3),
        friction: D::seed(friction, p0 + 4),
    };
    let vehicle = PeriodVehicle { parts, max_steer_rad: D::constant(p.max_steer_rad) };
    let x: [D<N>; MAX_STATES] =
        core::array::from_fn(|c| if c < ns { D::seed(batch.x[i * ns + c], c) } else { D::splat(0.0) });
    let u: [D<N>; 3] =
        core::array::from_fn(|j| if j < ni { D::seed(batch.u[i * ni + j], ns + j) } else { D::splat(0.0) });
    let next = period(model, opts, &vehicle, &x, &u[..ni]);
    for (r, d) in next.iter().enumerate().take(ns) {
        out.x_next[i * ns + r] = d.re;
        out.dx[(i * ns + r) * ns..(i * ns + r + 1) * ns].copy_from_slice(&d.eps[..ns]);
        out.du[(i * ns + r) * ni..(i * ns + r + 1) * ni].copy_from_slice(&d.eps[ns..p0]);
        for (k, dp) in out.dparams.iter_mut().enumerate() {
            dp[i * ns + r] = d.eps[p0 + k];
        }
    }
}
