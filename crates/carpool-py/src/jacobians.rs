//! `carpool._core.step` / `step_jacobians`: one period of a batch of vehicles, plain or
//! with its exact derivatives (`carpool_dynamics::jacobian`). Conversion only.

use carpool_dynamics::VehicleParams;
use carpool_dynamics::dynamic::LowSpeedBlend;
use carpool_dynamics::jacobian::{self, Batch, PARAM_NAMES};
use carpool_dynamics::params::VEHICLE_FIELDS;
use carpool_dynamics::simulate::{Model, SimulateOptions};
use numpy::{PyArray1, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyString};

use crate::dynamics::{
    VehicleArg, f64_array, integrator_arg, model_name, number, shape_str, string, substeps_arg, tire_arg,
};
use crate::errors::{CoreError, call_detached};

/// The per-row or shared value of a vehicle key or of `friction`.
enum Column {
    Shared(f64),
    PerRow(Vec<f64>),
}

/// A number, or a (n,) array of them.
fn column(py: Python<'_>, obj: &Bound<'_, PyAny>, what: &str, n: usize) -> PyResult<Column> {
    if let Ok(v) = number(obj, what) {
        return Ok(Column::Shared(v));
    }
    let (values, shape) = f64_array(py, obj, what)?;
    if shape == [n] {
        Ok(Column::PerRow(values))
    } else if shape.is_empty() {
        Ok(Column::Shared(values[0]))
    } else {
        Err(CoreError::Input(format!("`{what}` must be a number or have shape ({n},), got {}", shape_str(&shape)))
            .into())
    }
}

/// The vehicles of a batch: a preset, a dict of numbers, or a dict whose values are
/// numbers or (n,) arrays (one vehicle per row).
enum Vehicles {
    One(VehicleArg),
    Rows(Vec<VehicleParams>),
}

fn vehicles(py: Python<'_>, obj: &Bound<'_, PyAny>, n: usize) -> PyResult<Vehicles> {
    let Ok(d) = obj.cast::<PyDict>() else {
        return Ok(Vehicles::One(VehicleArg::from_py(obj)?));
    };
    let per_row = d.values().iter().any(|v| number(&v, "").is_err());
    if !per_row {
        return Ok(Vehicles::One(VehicleArg::from_py(obj)?));
    }
    for (key, _) in d.iter() {
        let name = key.cast::<PyString>().map(|s| s.to_string()).ok();
        if !name.as_deref().is_some_and(|n| VEHICLE_FIELDS.contains(&n)) {
            return Err(CoreError::Config(format!(
                "unknown vehicle key {}; valid keys: {}",
                key.repr().map(|r| r.to_string()).unwrap_or_default(),
                VEHICLE_FIELDS.join(", ")
            ))
            .into());
        }
    }
    let mut columns = Vec::with_capacity(VEHICLE_FIELDS.len());
    for field in VEHICLE_FIELDS {
        let value = d.get_item(field)?.ok_or_else(|| {
            CoreError::Config(format!("missing vehicle key `{field}`; required keys: {}", VEHICLE_FIELDS.join(", ")))
        })?;
        columns.push(column(py, &value, &format!("vehicle[{field:?}]"), n)?);
    }
    let at = |c: &Column, i: usize| match c {
        Column::Shared(v) => *v,
        Column::PerRow(v) => v[i],
    };
    Ok(Vehicles::Rows(
        (0..n)
            .map(|i| {
                let v: Vec<f64> = columns.iter().map(|c| at(c, i)).collect();
                VehicleParams {
                    mass_kg: v[0],
                    yaw_inertia_kgm2: v[1],
                    lf_m: v[2],
                    lr_m: v[3],
                    c_alpha_front_n_per_rad: v[4],
                    c_alpha_rear_n_per_rad: v[5],
                    track_width_m: v[6],
                    max_steer_rad: v[7],
                }
            })
            .collect(),
    ))
}

/// A (n, cols) array of the model.
fn rows(
    py: Python<'_>,
    obj: &Bound<'_, PyAny>,
    what: &str,
    model: Model,
    names: &[&str],
) -> PyResult<(Vec<f64>, usize)> {
    let (values, shape) = f64_array(py, obj, what)?;
    if shape.len() != 2 || shape[1] != names.len() {
        return Err(CoreError::Input(format!(
            "`{what}` must have shape (N, {}) for the {} model (columns {}), got {}",
            names.len(),
            model_name(model),
            names.join(", "),
            shape_str(&shape)
        ))
        .into());
    }
    Ok((values, shape[0]))
}

/// Everything a batch call needs, converted with the GIL held.
struct Request {
    model: Model,
    opts: SimulateOptions,
    vehicles: Vehicles,
    friction: Vec<f64>,
    x: Vec<f64>,
    u: Vec<f64>,
    n: usize,
}

#[allow(clippy::too_many_arguments)]
fn request(
    py: Python<'_>,
    model: &Bound<'_, PyAny>,
    vehicle: &Bound<'_, PyAny>,
    x: &Bound<'_, PyAny>,
    u: &Bound<'_, PyAny>,
    dt_s: &Bound<'_, PyAny>,
    integrator: Option<&Bound<'_, PyAny>>,
    substeps: Option<&Bound<'_, PyAny>>,
    tire: Option<&Bound<'_, PyAny>>,
    friction: Option<&Bound<'_, PyAny>>,
    blend_speed_mps: Option<&Bound<'_, PyAny>>,
    relaxation_s: Option<&Bound<'_, PyAny>>,
) -> PyResult<Request> {
    let model = Model::from_name(&string(model, "model")?).map_err(CoreError::from)?;
    let tire = tire_arg(tire)?;
    let integrator = integrator_arg(integrator)?;
    let substeps = substeps_arg(substeps)?;
    let dt_s = number(dt_s, "dt_s")?;
    let default = LowSpeedBlend::default();
    let blend = LowSpeedBlend {
        blend_speed_mps: blend_speed_mps
            .map(|b| number(b, "blend_speed_mps"))
            .transpose()?
            .unwrap_or(default.blend_speed_mps),
        relaxation_s: relaxation_s.map(|r| number(r, "relaxation_s")).transpose()?.unwrap_or(default.relaxation_s),
    };
    let (x, n) = rows(py, x, "x", model, model.state_names())?;
    let (u, nu) = rows(py, u, "u", model, model.input_names())?;
    if nu != n {
        return Err(CoreError::Input(format!("`u` must have as many rows as `x` ({n}), got {nu}")).into());
    }
    let friction = match friction {
        None => vec![1.0],
        Some(f) => match column(py, f, "friction", n)? {
            Column::Shared(v) => vec![v],
            Column::PerRow(v) => v,
        },
    };
    let vehicles = vehicles(py, vehicle, n)?;
    let opts = SimulateOptions { dt_s, integrator, substeps, blend, tire, friction: 1.0 };
    Ok(Request { model, opts, vehicles, friction, x, u, n })
}

impl Request {
    /// Runs `f` on the batch (GIL released by the caller).
    fn run<T>(
        self,
        f: impl FnOnce(Model, &Batch<'_>, &SimulateOptions) -> Result<T, carpool_dynamics::SimulateError>,
    ) -> Result<T, CoreError> {
        let vehicles = match self.vehicles {
            Vehicles::One(v) => vec![v.resolve()?],
            Vehicles::Rows(v) => v,
        };
        let batch = Batch { x: &self.x, u: &self.u, vehicles: &vehicles, friction: &self.friction };
        Ok(f(self.model, &batch, &self.opts)?)
    }
}

/// One period of every row; see `carpool.dynamics.step`.
#[pyfunction]
#[pyo3(signature = (model, vehicle, x, u, dt_s, integrator = None, substeps = None, tire = None, friction = None, blend_speed_mps = None, relaxation_s = None))]
#[allow(clippy::too_many_arguments)]
pub fn step<'py>(
    py: Python<'py>,
    model: &Bound<'py, PyAny>,
    vehicle: &Bound<'py, PyAny>,
    x: &Bound<'py, PyAny>,
    u: &Bound<'py, PyAny>,
    dt_s: &Bound<'py, PyAny>,
    integrator: Option<&Bound<'py, PyAny>>,
    substeps: Option<&Bound<'py, PyAny>>,
    tire: Option<&Bound<'py, PyAny>>,
    friction: Option<&Bound<'py, PyAny>>,
    blend_speed_mps: Option<&Bound<'py, PyAny>>,
    relaxation_s: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyAny>> {
    let req =
        request(py, model, vehicle, x, u, dt_s, integrator, substeps, tire, friction, blend_speed_mps, relaxation_s)?;
    let (n, ns) = (req.n, req.model.state_names().len());
    let out = call_detached(py, move || req.run(jacobian::step))?;
    Ok(PyArray1::from_vec(py, out).reshape([n, ns])?.into_any())
}

/// One period of every row with ∂x_next/∂x, ∂x_next/∂u and ∂x_next/∂p; see
/// `carpool.dynamics.step_jacobians`.
#[pyfunction]
#[pyo3(signature = (model, vehicle, x, u, dt_s, integrator = None, substeps = None, tire = None, friction = None, blend_speed_mps = None, relaxation_s = None))]
#[allow(clippy::too_many_arguments)]
pub fn step_jacobians<'py>(
    py: Python<'py>,
    model: &Bound<'py, PyAny>,
    vehicle: &Bound<'py, PyAny>,
    x: &Bound<'py, PyAny>,
    u: &Bound<'py, PyAny>,
    dt_s: &Bound<'py, PyAny>,
    integrator: Option<&Bound<'py, PyAny>>,
    substeps: Option<&Bound<'py, PyAny>>,
    tire: Option<&Bound<'py, PyAny>>,
    friction: Option<&Bound<'py, PyAny>>,
    blend_speed_mps: Option<&Bound<'py, PyAny>>,
    relaxation_s: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let req =
        request(py, model, vehicle, x, u, dt_s, integrator, substeps, tire, friction, blend_speed_mps, relaxation_s)?;
    let j = call_detached(py, move || req.run(jacobian::step_jacobians))?;
    let (n, ns, ni) = (j.n, j.n_states, j.n_inputs);
    let out = PyDict::new(py);
    out.set_item("x_next", PyArray1::from_vec(py, j.x_next).reshape([n, ns])?)?;
    out.set_item("dx", PyArray1::from_vec(py, j.dx).reshape([n, ns, ns])?)?;
    out.set_item("du", PyArray1::from_vec(py, j.du).reshape([n, ns, ni])?)?;
    let dparams = PyDict::new(py);
    for (name, d) in PARAM_NAMES.iter().zip(j.dparams) {
        dparams.set_item(*name, PyArray1::from_vec(py, d).reshape([n, ns])?)?;
    }
    out.set_item("dparams", dparams)?;
    Ok(out)
}

/// Adds the functions to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("JACOBIAN_PARAMS", PARAM_NAMES.to_vec())?;
    m.add_function(wrap_pyfunction!(step, m)?)?;
    m.add_function(wrap_pyfunction!(step_jacobians, m)?)?;
    Ok(())
}
