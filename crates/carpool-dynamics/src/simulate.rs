//! Open-loop trajectories of any model: each input row is held for one period `dt_s`.

use crate::dynamic::{
    Chassis, DynamicState, FialaTire, HeldDynamics, HeldInput, LinearTire, LowSpeedBlend, Steer, TireLaw,
};
use crate::integrate::Integrator;
use crate::kinematic::{self, KinematicInput, KinematicState};
use crate::linear::LinearModel;
use crate::tire::{TireModel, validate_friction};
use crate::{DynamicsError, SimulateError, VehicleParams};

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
    let (ns, ni) = (model.state_names().len(), model.input_names().len());
    if x0.len() != ns {
        return Err(SimulateError::Shape { what: "x0", expected: ns, got: x0.len() });
    }
    if !inputs.len().is_multiple_of(ni) {
        return Err(SimulateError::Shape { what: "inputs", expected: ni, got: inputs.len() });
    }
    check_finite("x0", x0, ns)?;
    check_finite("inputs", inputs, ni)?;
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
            return Err(SimulateError::BadElement { what: "inputs", row, col: 0, value: u[0], reason });
        }
    }

    let mut out = Vec::with_capacity(x0.len() + inputs.len() / ni * ns);
    out.extend_from_slice(x0);
    let (dt, n) = (opts.dt_s, opts.substeps);
    let clip = |d: f64| vehicle.clip_steer(d);
    // The linear tire reads `friction` as a stiffness factor (exact for the default 1).
    let mut vehicle_used = *vehicle;
    if opts.tire == TireModel::Linear {
        vehicle_used.c_alpha_front_n_per_rad *= opts.friction;
        vehicle_used.c_alpha_rear_n_per_rad *= opts.friction;
    }
    let vehicle = &vehicle_used;
    match model {
        Model::Kinematic => {
            let mut s = KinematicState { x_m: x0[0], y_m: x0[1], yaw_rad: x0[2] };
            for u in inputs.chunks_exact(ni) {
                let held = KinematicInput::new(vehicle.lf_m, vehicle.lr_m, u[0], clip(u[1]), clip(u[2]));
                s = opts.integrator.advance(s, dt, n, |x| kinematic::derivative(&held, &x));
                out.extend_from_slice(&[s.x_m, s.y_m, s.yaw_rad]);
            }
        }
        Model::Dynamic | Model::Linear => {
            let mut s = DynamicState { x_m: x0[0], y_m: x0[1], yaw_rad: x0[2], vy_mps: x0[3], yaw_rate_radps: x0[4] };
            let chassis = Chassis::with_friction(vehicle, opts.friction);
            let (inv_blend, inv_relax) = (opts.blend.inv_blend_speed(), 1.0 / opts.blend.relaxation_s);
            for u in inputs.chunks_exact(ni) {
                let steer = clip(u[1]);
                s = if model == Model::Dynamic {
                    let held = HeldInput::new(&chassis, u[0], Steer::new(steer), inv_blend, inv_relax);
                    match opts.tire {
                        TireModel::Linear => advance(LinearTire, &chassis, &held, opts.integrator, s, dt, n),
                        TireModel::Fiala => advance(FialaTire, &chassis, &held, opts.integrator, s, dt, n),
                    }
                } else {
                    let lin = LinearModel::new(vehicle, u[0])?;
                    opts.integrator.advance(s, dt, n, |x| lin.derivative(steer, &x))
                };
                out.extend_from_slice(&[s.x_m, s.y_m, s.yaw_rad, s.vy_mps, s.yaw_rate_radps]);
            }
        }
    }
    Ok(out)
}

/// One period of the dynamic model with tire law `tire`.
fn advance<L: TireLaw>(
    tire: L,
    chassis: &Chassis<f64>,
    held: &HeldInput<f64>,
    integrator: Integrator,
    s: DynamicState<f64>,
    dt: f64,
    substeps: u32,
) -> DynamicState<f64> {
    HeldDynamics { chassis, input: held, tire }.advance(integrator, s, dt, substeps)
}
