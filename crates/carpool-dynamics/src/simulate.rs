//! Open-loop trajectories of any model: each input row is held for one period `dt_s`.

use crate::dynamic::{
    Chassis, ChassisParts, DynamicState, FialaTire, HeldDynamics, HeldInput, LinearTire, LowSpeedBlend, Steer, TireLaw,
};
use crate::integrate::Integrator;
use crate::kinematic::{self, KinematicInput, KinematicState};
use crate::linear;
use crate::tire::{TireModel, validate_friction};
use crate::{DynamicsError, Real, SimulateError, VehicleParams};

/// Which vehicle model to integrate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Model {
    /// §1. States X, Y, ψ; inputs V, δf, δr.
    Kinematic,
    /// §3 (with the low-speed blend unless disabled). States X, Y, ψ, Vy, r; inputs Vx, δ.
    Dynamic,
    /// §4 for (Vy, r), pose as in §3. States X, Y, ψ, Vy, r; inputs Vx, δ.
    Linear,
}

impl Model {
    /// Parses `"kinematic"`, `"dynamic"` or `"linear"`.
    pub fn from_name(name: &str) -> Result<Self, DynamicsError> {
        match name {
            "kinematic" => Ok(Self::Kinematic),
            "dynamic" => Ok(Self::Dynamic),
            "linear" => Ok(Self::Linear),
            _ => Err(DynamicsError::UnknownName {
                kind: "model",
                name: name.to_owned(),
                expected: "kinematic, dynamic, linear".to_owned(),
            }),
        }
    }

    /// State names, in column order.
    pub fn state_names(self) -> &'static [&'static str] {
        match self {
            Self::Kinematic => &["x_m", "y_m", "yaw_rad"],
            Self::Dynamic | Self::Linear => &["x_m", "y_m", "yaw_rad", "vy_mps", "yaw_rate_radps"],
        }
    }

    /// Input names, in column order.
    pub fn input_names(self) -> &'static [&'static str] {
        match self {
            Self::Kinematic => &["speed_mps", "delta_front_rad", "delta_rear_rad"],
            Self::Dynamic | Self::Linear => &["vx_mps", "delta_rad"],
        }
    }
}

/// How to integrate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimulateOptions {
    /// Period each input row is held for, s (> 0).
    pub dt_s: f64,
    /// Scheme used over each sub-step.
    pub integrator: Integrator,
    /// Sub-steps per period, in [1, [`crate::MAX_SUBSTEPS`]].
    pub substeps: u32,
    /// Low-speed blend of the dynamic model.
    pub blend: LowSpeedBlend,
    /// Tire model of the dynamic model (the other models have none of their own:
    /// only `Linear` is accepted for them).
    pub tire: TireModel,
    /// Tire–road friction coefficient μ of the saturating tire; a factor on both
    /// cornering stiffnesses for the linear tire (its meaning in the tasks). In
    /// [[`crate::tire::MIN_FRICTION`], [`crate::tire::MAX_FRICTION`]], default 1.
    pub friction: f64,
}

impl SimulateOptions {
    /// `dt_s` with RK4, one sub-step, the default blend, linear tires and friction 1.
    pub fn new(dt_s: f64) -> Self {
        Self {
            dt_s,
            integrator: Integrator::Rk4,
            substeps: 1,
            blend: LowSpeedBlend::default(),
            tire: TireModel::Linear,
            friction: 1.0,
        }
    }
}

fn check_finite(what: &'static str, values: &[f64], cols: usize) -> Result<(), SimulateError> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(SimulateError::BadElement {
            what,
            row: i / cols,
            col: i % cols,
            value: values[i],
            reason: "not finite",
        }),
    }
}

/// Checks the vehicle-independent options of a request for `model`.
pub(crate) fn check_options(model: Model, opts: &SimulateOptions) -> Result<(), SimulateError> {
    opts.blend.validate()?;
    if !(opts.dt_s.is_finite() && opts.dt_s > 0.0) {
        return Err(DynamicsError::NotPositive { field: "dt_s", value: opts.dt_s }.into());
    }
    if opts.substeps == 0 {
        return Err(DynamicsError::NotPositive { field: "substeps", value: 0.0 }.into());
    }
    if opts.substeps > crate::MAX_SUBSTEPS {
        return Err(DynamicsError::Range {
            field: "substeps",
            value: f64::from(opts.substeps),
            min: 1.0,
            max: f64::from(crate::MAX_SUBSTEPS),
            unit: "",
        }
        .into());
    }
    validate_friction(opts.friction)?;
    if opts.tire != TireModel::Linear && model != Model::Dynamic {
        return Err(DynamicsError::Incompatible {
            field: "tire",
            value: opts.tire.name().to_owned(),
            reason: "only the dynamic model takes a saturating tire (the kinematic model has none; the linear model is the small-slip one)",
        }
        .into());
    }
    Ok(())
}

/// Checks that the rows of `inputs` (`ni` columns) are finite and drive forwards.
pub(crate) fn check_inputs(
    model: Model,
    opts: &SimulateOptions,
    what: &'static str,
    inputs: &[f64],
    ni: usize,
) -> Result<(), SimulateError> {
    check_finite(what, inputs, ni)?;
    let speed_must_be_positive = match model {
        Model::Kinematic => false,
        Model::Dynamic => !opts.blend.enabled(),
        Model::Linear => true,
    };
    // Every model drives forwards: the kinematic one too (its speed is a magnitude
    // along the heading, as documented; reversing is outside the models).
    for (row, u) in inputs.chunks_exact(ni).enumerate() {
        let bad = if speed_must_be_positive { u[0] <= 0.0 } else { u[0] < 0.0 };
        if bad {
            let reason = if speed_must_be_positive {
                "must be > 0 for this model (the dynamic model without the low-speed blend, or the linear model)"
            } else {
                "must be >= 0"
            };
            return Err(SimulateError::BadElement { what, row, col: 0, value: u[0], reason });
        }
    }
    Ok(())
}

/// Integrates `model` from `x0` through the rows of `inputs` (row-major, one row per
/// period). Returns `(T+1) × n_states` values, row-major, the first row `x0`.
/// Steering inputs beyond ±`max_steer_rad` are clipped.
pub fn simulate(
    model: Model,
    vehicle: &VehicleParams,
    x0: &[f64],
    inputs: &[f64],
    opts: &SimulateOptions,
) -> Result<Vec<f64>, SimulateError> {
    vehicle.validate()?;
    check_options(model, opts)?;
    let (ns, ni) = (model.state_names().len(), model.input_names().len());
    if x0.len() != ns {
        return Err(SimulateError::Shape { what: "x0", expected: ns, got: x0.len() });
    }
    if !inputs.len().is_multiple_of(ni) {
        return Err(SimulateError::Shape { what: "inputs", expected: ni, got: inputs.len() });
    }
    check_finite("x0", x0, ns)?;
    check_inputs(model, opts, "inputs", inputs, ni)?;

    let mut out = Vec::with_capacity(x0.len() + inputs.len() / ni * ns);
    out.extend_from_slice(x0);
    let held = PeriodVehicle::of(vehicle, opts.friction);
    let mut s = [0.0; MAX_STATES];
    s[..ns].copy_from_slice(x0);
    for u in inputs.chunks_exact(ni) {
        s = period(model, opts, &held, &s, u);
        out.extend_from_slice(&s[..ns]);
    }
    Ok(out)
}

/// Most states of any model (the dynamic and linear models' five).
pub const MAX_STATES: usize = 5;

/// What one period of a model reads of the vehicle, as numbers of type `T` (plain, or
/// duals seeded for the derivatives of a step, `crate::jacobian`).
#[derive(Debug, Clone, Copy)]
pub struct PeriodVehicle<T> {
    /// Mass, inertia, geometry, stiffnesses and friction (as the task gives them: for
    /// the linear tire [`period`] applies `friction` to the stiffnesses itself).
    pub parts: ChassisParts<T>,
    /// Largest road-wheel angle; steering beyond it is clipped, rad.
    pub max_steer_rad: T,
}

impl PeriodVehicle<f64> {
    /// From validated parameters and friction.
    pub fn of(vehicle: &VehicleParams, friction: f64) -> Self {
        Self { parts: ChassisParts::of(vehicle, friction), max_steer_rad: vehicle.max_steer_rad }
    }
}

/// One period of `model` from state `x` (its first `n_states` entries) with input row
/// `u` held, as [`simulate`] integrates it: the steering clipped to ±`max_steer_rad`,
/// for the linear tire the stiffnesses times `friction`, then `substeps` steps of the
/// integrator. Inputs must have been checked ([`check_options`], [`check_inputs`]).
/// Written once over [`Real`], so that plain numbers and duals run the same code.
#[inline(always)]
pub fn period<T: Real>(
    model: Model,
    opts: &SimulateOptions,
    vehicle: &PeriodVehicle<T>,
    x: &[T; MAX_STATES],
    u: &[T],
) -> [T; MAX_STATES] {
    let (dt, n) = (T::splat(opts.dt_s), opts.substeps);
    let max = vehicle.max_steer_rad;
    let clip = |d: T| d.clamp(-max, max);
    let mut parts = vehicle.parts;
    // The linear tire reads `friction` as a stiffness factor (exact for the default 1).
    if opts.tire == TireModel::Linear {
        parts.c_alpha_front_n_per_rad = parts.c_alpha_front_n_per_rad * parts.friction;
        parts.c_alpha_rear_n_per_rad = parts.c_alpha_rear_n_per_rad * parts.friction;
    }
    let mut out = *x;
    match model {
        Model::Kinematic => {
            let s = KinematicState { x_m: x[0], y_m: x[1], yaw_rad: x[2] };
            let held = KinematicInput::new(parts.lf_m, parts.lr_m, u[0], clip(u[1]), clip(u[2]));
            let s = opts.integrator.advance(s, dt, n, |x| kinematic::derivative(&held, &x));
            out[..3].copy_from_slice(&[s.x_m, s.y_m, s.yaw_rad]);
        }
        Model::Dynamic | Model::Linear => {
            let s = DynamicState { x_m: x[0], y_m: x[1], yaw_rad: x[2], vy_mps: x[3], yaw_rate_radps: x[4] };
            let steer = clip(u[1]);
            let s = if model == Model::Dynamic {
                let chassis = Chassis::from_parts(&parts);
                let (inv_blend, inv_relax) =
                    (T::splat(opts.blend.inv_blend_speed()), T::splat(1.0 / opts.blend.relaxation_s));
                let held = HeldInput::new(&chassis, u[0], Steer::new(steer), inv_blend, inv_relax);
                match opts.tire {
                    TireModel::Linear => advance(LinearTire, &chassis, &held, opts.integrator, s, dt, n),
                    TireModel::Fiala => advance(FialaTire, &chassis, &held, opts.integrator, s, dt, n),
                }
            } else {
                let (a, b) = linear::matrices(&parts, u[0]);
                opts.integrator.advance(s, dt, n, |x| linear::derivative(&a, &b, u[0], steer, &x))
            };
            out = [s.x_m, s.y_m, s.yaw_rad, s.vy_mps, s.yaw_rate_radps];
        }
    }
    out
}

/// One period of the dynamic model with tire law `tire`.
#[inline(always)]
fn advance<T: Real, L: TireLaw>(
    tire: L,
    chassis: &Chassis<T>,
    held: &HeldInput<T>,
    integrator: Integrator,
    s: DynamicState<T>,
    dt: T,
    substeps: u32,
) -> DynamicState<T> {
    HeldDynamics { chassis, input: held, tire }.advance(integrator, s, dt, substeps)
}
