//! `carpool._core` functions over `carpool-dynamics`: simulate, linearize,
//! Ackermann angles, presets. Conversion only; the physics lives in the crate.

use std::path::PathBuf;

use carpool_dynamics::ackermann::wheel_angles;
use carpool_dynamics::dynamic::{self, Chassis, DynamicState, FialaTire, HeldInput, LinearTire, LowSpeedBlend, Steer};
use carpool_dynamics::kinematic::{self, KinematicInput, KinematicState};
use carpool_dynamics::linear::LinearModel;
use carpool_dynamics::params::VEHICLE_FIELDS;
use carpool_dynamics::simulate::{self as sim, Model, SimulateOptions};
use carpool_dynamics::tire::{self, TireModel};
use carpool_dynamics::{DynamicsError, Integrator, SimulateError, VehicleParams, preset};
use numpy::{
    PyArray1, PyArray2, PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyUntypedArray, PyUntypedArrayMethods,
};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyString};

use crate::errors::{CoreError, call_detached};

// ---------------------------------------------------------------------------
// Conversion helpers (GIL held).

/// `repr(obj)` and its type name, for messages.
pub(crate) fn describe(obj: &Bound<'_, PyAny>) -> String {
    let repr = obj.repr().map(|r| r.to_string()).unwrap_or_else(|_| "<unrepresentable>".to_owned());
    let ty = obj.get_type().name().map(|n| n.to_string()).unwrap_or_else(|_| "?".to_owned());
    format!("{repr} (type {ty})")
}

/// A Python number (int, float, numpy scalar; not bool) as f64.
pub(crate) fn number(obj: &Bound<'_, PyAny>, what: &str) -> Result<f64, CoreError> {
    if obj.is_instance_of::<PyBool>() || obj.is_instance_of::<PyString>() {
        return Err(CoreError::InputType(format!("`{what}` must be a number, got {}", describe(obj))));
    }
    obj.extract::<f64>().map_err(|_| CoreError::InputType(format!("`{what}` must be a number, got {}", describe(obj))))
}

/// A Python int (not bool) as i64.
pub(crate) fn integer(obj: &Bound<'_, PyAny>, what: &str) -> Result<i64, CoreError> {
    if obj.is_instance_of::<PyBool>() {
        return Err(CoreError::InputType(format!("`{what}` must be an integer, got {}", describe(obj))));
    }
    obj.extract::<i64>()
        .map_err(|_| CoreError::InputType(format!("`{what}` must be an integer, got {}", describe(obj))))
}

/// A Python str.
pub(crate) fn string(obj: &Bound<'_, PyAny>, what: &str) -> Result<String, CoreError> {
    obj.cast::<PyString>()
        .map(|s| s.to_string())
        .map_err(|_| CoreError::InputType(format!("`{what}` must be a str, got {}", describe(obj))))
}

/// An f64 array (any numeric numpy dtype or nested sequence, converted by numpy) as
/// row-major values and its shape. Non-numeric dtypes are `InputTypeError`.
pub(crate) fn f64_array(py: Python<'_>, obj: &Bound<'_, PyAny>, what: &str) -> PyResult<(Vec<f64>, Vec<usize>)> {
    let array = match obj.cast::<PyArrayDyn<f64>>() {
        Ok(a) => a.clone(),
        Err(_) => {
            let np = py.import("numpy")?;
            let any = np.call_method1("asarray", (obj,)).map_err(|e| {
                CoreError::Input(format!("`{what}` could not be converted to an array: {}", e.value(py)))
            })?;
            let untyped = any.cast::<PyUntypedArray>()?;
            let dtype = untyped.dtype();
            if !matches!(dtype.kind(), b'f' | b'i' | b'u') {
                return Err(CoreError::InputType(format!(
                    "`{what}` must be a float or integer array, got dtype {}",
                    dtype.str().map(|s| s.to_string()).unwrap_or_else(|_| "?".to_owned())
                ))
                .into());
            }
            let kwargs = PyDict::new(py);
            kwargs.set_item("dtype", np.getattr("float64")?)?;
            np.call_method("asarray", (any,), Some(&kwargs))?.cast_into::<PyArrayDyn<f64>>()?
        }
    };
    let ro = array.readonly();
    let view = ro.as_array();
    // `iter` walks in logical (row-major) order whatever the memory layout; the copy
    // also keeps the GIL-released Rust code off memory that Python could mutate.
    Ok((view.iter().copied().collect(), view.shape().to_vec()))
}

pub(crate) fn shape_str(shape: &[usize]) -> String {
    match shape {
        [n] => format!("({n},)"),
        _ => format!("({})", shape.iter().map(usize::to_string).collect::<Vec<_>>().join(", ")),
    }
}

pub(crate) fn model_name(model: Model) -> &'static str {
    match model {
        Model::Kinematic => "kinematic",
        Model::Dynamic => "dynamic",
        Model::Linear => "linear",
    }
}

/// A 1-D state vector of the model.
fn state_vector(py: Python<'_>, model: Model, obj: &Bound<'_, PyAny>, what: &str) -> PyResult<Vec<f64>> {
    let (values, shape) = f64_array(py, obj, what)?;
    let names = model.state_names();
    if shape != [names.len()] {
        return Err(CoreError::Input(format!(
            "`{what}` must have shape ({},) for the {} model (states {}), got {}",
            names.len(),
            model_name(model),
            names.join(", "),
            shape_str(&shape)
        ))
        .into());
    }
    Ok(values)
}

/// The vehicle argument: a preset name or path, resolved off the GIL, or a dict.
pub(crate) enum VehicleArg {
    Preset(String),
    Params(VehicleParams),
}

impl VehicleArg {
    pub(crate) fn from_py(obj: &Bound<'_, PyAny>) -> Result<Self, CoreError> {
        if let Ok(d) = obj.cast::<PyDict>() {
            return vehicle_from_dict(d).map(Self::Params);
        }
        if let Ok(p) = obj.extract::<PathBuf>() {
            return Ok(Self::Preset(p.to_string_lossy().into_owned()));
        }
        Err(CoreError::InputType(format!(
            "`vehicle` must be a preset name, a path to a preset TOML file or a dict of {}; got {}",
            VEHICLE_FIELDS.join(", "),
            describe(obj)
        )))
    }

    /// The validated parameters.
    pub(crate) fn resolve(self) -> Result<VehicleParams, CoreError> {
        match self {
            Self::Preset(name) => Ok(preset::load(&name)?),
            Self::Params(p) => {
                p.validate()?;
                Ok(p)
            }
        }
    }
}

/// A dict with exactly the keys of `VEHICLE_FIELDS` (not yet validated).
pub(crate) fn vehicle_from_dict(d: &Bound<'_, PyDict>) -> Result<VehicleParams, CoreError> {
    let valid = || VEHICLE_FIELDS.join(", ");
    for (key, _) in d.iter() {
        let name = key.cast::<PyString>().map(|s| s.to_string()).ok();
        if !name.as_deref().is_some_and(|n| VEHICLE_FIELDS.contains(&n)) {
            return Err(CoreError::Config(format!(
                "unknown vehicle key {}; valid keys: {}",
                key.repr().map(|r| r.to_string()).unwrap_or_default(),
                valid()
            )));
        }
    }
    let mut values = [0.0; VEHICLE_FIELDS.len()];
    for (slot, field) in values.iter_mut().zip(VEHICLE_FIELDS) {
        let value = d
            .get_item(field)
            .map_err(|e| CoreError::Config(format!("vehicle key `{field}`: {e}")))?
            .ok_or_else(|| CoreError::Config(format!("missing vehicle key `{field}`; required keys: {}", valid())))?;
        *slot = number(&value, &format!("vehicle[{field:?}]"))?;
    }
    let [m, iz, lf, lr, cf, cr, lw, max_steer] = values;
    Ok(VehicleParams {
        mass_kg: m,
        yaw_inertia_kgm2: iz,
        lf_m: lf,
        lr_m: lr,
        c_alpha_front_n_per_rad: cf,
        c_alpha_rear_n_per_rad: cr,
        track_width_m: lw,
        max_steer_rad: max_steer,
    })
}

fn vehicle_dict<'py>(py: Python<'py>, p: &VehicleParams) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (field, value) in p.fields() {
        d.set_item(field, value)?;
    }
    Ok(d)
}

pub(crate) fn blend(blend_speed_mps: f64) -> LowSpeedBlend {
    LowSpeedBlend { blend_speed_mps, ..LowSpeedBlend::default() }
}

/// `integrator=`: "rk4" (default, None) or "euler".
pub(crate) fn integrator_arg(integrator: Option<&Bound<'_, PyAny>>) -> PyResult<Integrator> {
    Ok(match integrator {
        None => Integrator::Rk4,
        Some(i) => Integrator::from_name(&string(i, "integrator")?).map_err(CoreError::from)?,
    })
}

/// `substeps=`: an integer in [1, MAX_SUBSTEPS] (default 1, None).
pub(crate) fn substeps_arg(substeps: Option<&Bound<'_, PyAny>>) -> PyResult<u32> {
    let Some(s) = substeps else { return Ok(1) };
    let n = integer(s, "substeps")?;
    Ok(u32::try_from(n).ok().filter(|&n| (1..=carpool_dynamics::MAX_SUBSTEPS).contains(&n)).ok_or_else(|| {
        CoreError::Config(format!(
            "invalid value `substeps` = {n}: must be an integer in [1, {}]",
            carpool_dynamics::MAX_SUBSTEPS
        ))
    })?)
}

/// The `tire` argument (default linear).
pub(crate) fn tire_arg(obj: Option<&Bound<'_, PyAny>>) -> Result<TireModel, CoreError> {
    match obj {
        None => Ok(TireModel::Linear),
        Some(t) => Ok(TireModel::from_name(&string(t, "tire")?)?),
    }
}

/// The `friction` argument (default 1), checked.
pub(crate) fn friction_arg(obj: Option<&Bound<'_, PyAny>>) -> Result<f64, CoreError> {
    let friction = match obj {
        None => 1.0,
        Some(f) => number(f, "friction")?,
    };
    tire::validate_friction(friction)?;
    Ok(friction)
}

// ---------------------------------------------------------------------------
// Python functions.

/// Integrates a model from `x0` through the rows of `inputs`; see `carpool.dynamics.simulate`.
#[pyfunction]
#[pyo3(signature = (model, vehicle, x0, inputs, dt_s, integrator = None, substeps = None, blend_speed_mps = None, tire = None, friction = None))]
#[allow(clippy::too_many_arguments)]
pub fn simulate<'py>(
    py: Python<'py>,
    model: &Bound<'py, PyAny>,
    vehicle: &Bound<'py, PyAny>,
    x0: &Bound<'py, PyAny>,
    inputs: &Bound<'py, PyAny>,
    dt_s: &Bound<'py, PyAny>,
    integrator: Option<&Bound<'py, PyAny>>,
    substeps: Option<&Bound<'py, PyAny>>,
    blend_speed_mps: Option<&Bound<'py, PyAny>>,
    tire: Option<&Bound<'py, PyAny>>,
    friction: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let model = Model::from_name(&string(model, "model")?).map_err(CoreError::from)?;
    let (tire, friction) = (tire_arg(tire)?, friction_arg(friction)?);
    let integrator = integrator_arg(integrator)?;
    let substeps = substeps_arg(substeps)?;
    let dt_s = number(dt_s, "dt_s")?;
    let blend_speed_mps = match blend_speed_mps {
        None => LowSpeedBlend::default().blend_speed_mps,
        Some(b) => number(b, "blend_speed_mps")?,
    };
    let vehicle = VehicleArg::from_py(vehicle)?;
    let x0 = state_vector(py, model, x0, "x0")?;
    let (inputs, shape) = f64_array(py, inputs, "inputs")?;
    let ni = model.input_names().len();
    if shape.len() != 2 || shape[1] != ni {
        return Err(CoreError::Input(format!(
            "`inputs` must have shape (T, {ni}) for the {} model (columns {}), got {}",
            model_name(model),
            model.input_names().join(", "),
            shape_str(&shape)
        ))
        .into());
    }
    let rows = shape[0] + 1;
    let ns = model.state_names().len();
    let out = call_detached(py, move || {
        let vehicle = vehicle.resolve()?;
        let opts = SimulateOptions { dt_s, integrator, substeps, blend: blend(blend_speed_mps), tire, friction };
        Ok::<_, CoreError>(sim::simulate(model, &vehicle, &x0, &inputs, &opts)?)
    })?;
    PyArray1::from_vec(py, out).reshape([rows, ns])
}

/// ẋ of a model at one state and input row (steering clipped as in `simulate`).
#[pyfunction]
#[pyo3(signature = (model, vehicle, state, input, blend_speed_mps = None, tire = None, friction = None))]
#[allow(clippy::too_many_arguments)]
pub fn derivative<'py>(
    py: Python<'py>,
    model: &Bound<'py, PyAny>,
    vehicle: &Bound<'py, PyAny>,
    state: &Bound<'py, PyAny>,
    input: &Bound<'py, PyAny>,
    blend_speed_mps: Option<&Bound<'py, PyAny>>,
    tire: Option<&Bound<'py, PyAny>>,
    friction: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let model = Model::from_name(&string(model, "model")?).map_err(CoreError::from)?;
    let (tire, friction) = (tire_arg(tire)?, friction_arg(friction)?);
    if tire != TireModel::Linear && model != Model::Dynamic {
        return Err(CoreError::from(DynamicsError::Incompatible {
            field: "tire",
            value: tire.name().to_owned(),
            reason: "only the dynamic model takes a saturating tire",
        })
        .into());
    }
    let blend_speed_mps = match blend_speed_mps {
        None => LowSpeedBlend::default().blend_speed_mps,
        Some(b) => number(b, "blend_speed_mps")?,
    };
    let vehicle = VehicleArg::from_py(vehicle)?;
    let x = state_vector(py, model, state, "state")?;
    let (u, shape) = f64_array(py, input, "input")?;
    let ni = model.input_names().len();
    if shape != [ni] {
        return Err(CoreError::Input(format!(
            "`input` must have shape ({ni},) for the {} model (columns {}), got {}",
            model_name(model),
            model.input_names().join(", "),
            shape_str(&shape)
        ))
        .into());
    }
    let out = call_detached(py, move || {
        let mut p = vehicle.resolve()?;
        if tire == TireModel::Linear {
            p.c_alpha_front_n_per_rad *= friction;
            p.c_alpha_rear_n_per_rad *= friction;
        }
        let blend = blend(blend_speed_mps);
        blend.validate()?;
        let check = |what: &'static str, values: &[f64]| match values.iter().position(|v| !v.is_finite()) {
            Some(col) => Err(SimulateError::BadElement { what, row: 0, col, value: values[col], reason: "not finite" }),
            None => Ok(()),
        };
        check("state", &x)?;
        check("input", &u)?;
        // Every model drives forwards (the kinematic one too, as `simulate` checks).
        let strict = match model {
            Model::Kinematic => false,
            Model::Dynamic => !blend.enabled(),
            Model::Linear => true,
        };
        if (strict && u[0] <= 0.0) || u[0] < 0.0 {
            let reason = if strict { "must be > 0 for this model" } else { "must be >= 0" };
            return Err(SimulateError::BadElement { what: "input", row: 0, col: 0, value: u[0], reason }.into());
        }
        let clip = |d: f64| p.clip_steer(d);
        Ok::<_, CoreError>(match model {
            Model::Kinematic => {
                let held = KinematicInput::new(p.lf_m, p.lr_m, u[0], clip(u[1]), clip(u[2]));
                let s = KinematicState { x_m: x[0], y_m: x[1], yaw_rad: x[2] };
                let d = kinematic::derivative(&held, &s);
                vec![d.x_m, d.y_m, d.yaw_rad]
            }
            Model::Dynamic | Model::Linear => {
                let s = DynamicState { x_m: x[0], y_m: x[1], yaw_rad: x[2], vy_mps: x[3], yaw_rate_radps: x[4] };
                let d = if model == Model::Dynamic {
                    let chassis = Chassis::with_friction(&p, friction);
                    let held = HeldInput::new(
                        &chassis,
                        u[0],
                        Steer::new(clip(u[1])),
                        blend.inv_blend_speed(),
                        1.0 / blend.relaxation_s,
                    );
                    match tire {
                        TireModel::Linear => dynamic::derivative(LinearTire, &chassis, &held, &s),
                        TireModel::Fiala => dynamic::derivative(FialaTire, &chassis, &held, &s),
                    }
                } else {
                    LinearModel::new(&p, u[0])?.derivative(clip(u[1]), &s)
                };
                vec![d.x_m, d.y_m, d.yaw_rad, d.vy_mps, d.yaw_rate_radps]
            }
        })
    })?;
    Ok(PyArray1::from_vec(py, out))
}

/// The lateral force of an axle (N) at slip angles `alpha` (rad), element-wise over
/// numpy arrays that broadcast together; see `carpool.dynamics.tire_force`.
#[pyfunction]
#[pyo3(signature = (tire, alpha, c_alpha, normal_load, friction = None))]
pub fn tire_force<'py>(
    py: Python<'py>,
    tire: &Bound<'py, PyAny>,
    alpha: &Bound<'py, PyAny>,
    c_alpha: &Bound<'py, PyAny>,
    normal_load: &Bound<'py, PyAny>,
    friction: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    let tire = tire_arg(Some(tire))?;
    let np = py.import("numpy")?;
    let one = 1.0f64.into_pyobject(py)?.into_any();
    let friction = friction.cloned().unwrap_or(one);
    let broadcast = np.call_method1("broadcast_arrays", (alpha, c_alpha, normal_load, &friction)).map_err(|e| {
        CoreError::Input(format!(
            "`alpha`, `c_alpha`, `normal_load` and `friction` must broadcast together: {}",
            e.value(py)
        ))
    })?;
    let names = ["alpha", "c_alpha", "normal_load", "friction"];
    let mut columns = Vec::with_capacity(4);
    let mut shape = Vec::new();
    for (k, name) in names.iter().enumerate() {
        let (values, s) = f64_array(py, &broadcast.get_item(k)?, name)?;
        shape = s;
        columns.push(values);
    }
    let out = call_detached(py, move || {
        let [alpha, c_alpha, load, friction] = [&columns[0], &columns[1], &columns[2], &columns[3]];
        let positive = [("c_alpha", c_alpha), ("normal_load", load), ("friction", friction)];
        for (what, values) in positive {
            if let Some(i) = values.iter().position(|v| !(v.is_finite() && *v > 0.0)) {
                return Err(CoreError::Input(format!(
                    "invalid value `{what}`[{i}] = {}: must be a finite number > 0",
                    values[i]
                )));
            }
        }
        if let Some(i) = alpha.iter().position(|v| !v.is_finite()) {
            return Err(CoreError::Input(format!("invalid value `alpha`[{i}] = {}: not finite", alpha[i])));
        }
        Ok((0..alpha.len())
            .map(|i| tire::lateral_force_n(tire, alpha[i], c_alpha[i], load[i], friction[i]))
            .collect::<Vec<f64>>())
    })?;
    Ok(PyArray1::from_vec(py, out).reshape(shape)?.to_dyn().clone())
}

/// `(A, B)` as numpy arrays.
type MatrixPair<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<f64>>);

/// `(A, B)` of the linear lateral model at `vx_mps`.
#[pyfunction]
pub fn linearize<'py>(
    py: Python<'py>,
    vehicle: &Bound<'py, PyAny>,
    vx_mps: &Bound<'py, PyAny>,
) -> PyResult<MatrixPair<'py>> {
    let vehicle = VehicleArg::from_py(vehicle)?;
    let vx_mps = number(vx_mps, "vx_mps")?;
    let lin = call_detached(py, move || Ok::<_, CoreError>(LinearModel::new(&vehicle.resolve()?, vx_mps)?))?;
    let a = PyArray1::from_vec(py, lin.a.concat()).reshape([2, 2])?;
    Ok((a, PyArray1::from_vec(py, lin.b.to_vec())))
}

/// `(delta_outer_rad, delta_inner_rad)` for a path of radius `radius_m`.
#[pyfunction]
pub fn ackermann(py: Python<'_>, vehicle: &Bound<'_, PyAny>, radius_m: &Bound<'_, PyAny>) -> PyResult<(f64, f64)> {
    let vehicle = VehicleArg::from_py(vehicle)?;
    let radius_m = number(radius_m, "radius_m")?;
    call_detached(py, move || Ok::<_, CoreError>(wheel_angles(&vehicle.resolve()?, radius_m)?))
}

/// Understeer gradient K, rad per m/s².
#[pyfunction]
pub fn understeer_gradient(py: Python<'_>, vehicle: &Bound<'_, PyAny>) -> PyResult<f64> {
    let vehicle = VehicleArg::from_py(vehicle)?;
    call_detached(py, move || Ok::<_, CoreError>(vehicle.resolve()?.understeer_gradient()))
}

/// Names of the built-in vehicle presets.
#[pyfunction]
pub fn vehicles() -> Vec<&'static str> {
    preset::names()
}

/// A preset (built-in name or TOML path) as a dict.
#[pyfunction]
pub fn load_vehicle<'py>(py: Python<'py>, name_or_path: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyDict>> {
    let name: PathBuf = name_or_path.extract().map_err(|_| {
        CoreError::InputType(format!("`name_or_path` must be a str or path, got {}", describe(name_or_path)))
    })?;
    let p = call_detached(py, move || Ok::<_, CoreError>(preset::load(&name.to_string_lossy())?))?;
    vehicle_dict(py, &p)
}

/// Panics inside `call_detached` (tests that a panic becomes `InternalError`).
#[pyfunction]
pub fn _panic_for_tests(py: Python<'_>) -> PyResult<()> {
    call_detached(py, || -> Result<(), DynamicsError> { panic!("deliberate panic from _panic_for_tests") })
}

/// Adds the functions to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("VEHICLE_FIELDS", VEHICLE_FIELDS.to_vec())?;
    m.add_function(wrap_pyfunction!(simulate, m)?)?;
    m.add_function(wrap_pyfunction!(derivative, m)?)?;
    m.add_function(wrap_pyfunction!(tire_force, m)?)?;
    m.add("TIRE_MODELS", TireModel::NAMES.to_vec())?;
    m.add_function(wrap_pyfunction!(linearize, m)?)?;
    m.add_function(wrap_pyfunction!(ackermann, m)?)?;
    m.add_function(wrap_pyfunction!(understeer_gradient, m)?)?;
    m.add_function(wrap_pyfunction!(vehicles, m)?)?;
    m.add_function(wrap_pyfunction!(load_vehicle, m)?)?;
    m.add_function(wrap_pyfunction!(_panic_for_tests, m)?)?;
    Ok(())
}
