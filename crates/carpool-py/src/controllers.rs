//! `carpool._core.Controller`: the baseline lateral controllers of
//! `carpool_env::controllers` (Stanley, pure pursuit, LQR) on observation batches.
//!
//! Built for the task of a `BatchEngine` (its observation layout, control period and
//! nominal vehicle, or another preset as the design vehicle); `act` maps an
//! (N, obs_dim) float32 batch to an (N, action_dim) float32 batch with the GIL released.

use carpool_dynamics::preset;
use carpool_env::controllers::{CONTROLLER_NAMES, Controller, ControllerError, ControllerKind, TaskInfo};
use numpy::{PyArray2, PyArrayMethods, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyString};

use crate::engine::BatchEngine;
use crate::errors::{CoreError, call_detached};

fn controller_error(e: ControllerError) -> CoreError {
    match e {
        ControllerError::Shape { .. } => CoreError::Input(e.to_string()),
        _ => CoreError::Config(e.to_string()),
    }
}

/// Rows per thread below which a batch runs on the calling thread alone.
const ROWS_PER_THREAD: usize = 8192;

/// `inner.act` over scoped threads (one per core, chunks of whole rows) for large
/// batches; each chunk is independent, so the result does not depend on the split.
fn act_parallel(inner: &Controller, obs: &[f32], out: &mut [f32], n: usize) -> Result<(), CoreError> {
    let threads = std::thread::available_parallelism().map_or(1, |p| p.get()).min(n / ROWS_PER_THREAD).max(1);
    if threads == 1 {
        return inner.act(obs, out).map_err(controller_error);
    }
    let (od, ad) = (inner.obs_dim(), inner.action_dim());
    let rows = n.div_ceil(threads);
    std::thread::scope(|s| {
        let handles: Vec<_> = obs
            .chunks(rows * od)
            .zip(out.chunks_mut(rows * ad))
            .map(|(o, w)| s.spawn(move || inner.act(o, w)))
            .collect();
        for h in handles {
            match h.join() {
                Ok(r) => r.map_err(controller_error)?,
                Err(p) => std::panic::resume_unwind(p),
            }
        }
        Ok(())
    })
}

/// A baseline controller for one engine's task.
#[pyclass(name = "Controller", module = "carpool._core", frozen)]
pub struct PyController {
    inner: Controller,
    design_vehicle: String,
}

impl std::fmt::Debug for PyController {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Controller").field("kind", &self.inner.kind()).finish_non_exhaustive()
    }
}

#[pymethods]
impl PyController {
    /// `Controller(name, engine, gains=None, vehicle=None)`: `name` one of
    /// `CONTROLLER_NAMES`; `gains` a dict of gain names to floats over the defaults;
    /// `vehicle` a preset name or file for the design vehicle (default the task's).
    #[new]
    #[pyo3(signature = (name, engine, gains=None, vehicle=None))]
    fn new(
        py: Python<'_>,
        name: &str,
        engine: &BatchEngine,
        gains: Option<&Bound<'_, PyDict>>,
        vehicle: Option<&str>,
    ) -> PyResult<Self> {
        let kind = ControllerKind::from_name(name).map_err(controller_error)?;
        let mut pairs: Vec<(String, f64)> = Vec::new();
        if let Some(g) = gains {
            for (k, v) in g.iter() {
                let k = k
                    .cast::<PyString>()
                    .map_err(|_| CoreError::Config(format!("controller gain names must be str, got {k}")))?
                    .to_string();
                let x: f64 = if v.is_instance_of::<pyo3::types::PyBool>() {
                    if v.extract::<bool>()? { 1.0 } else { 0.0 }
                } else {
                    v.extract().map_err(|_| {
                        CoreError::Config(format!("controller {}: gain `{k}` must be a number, got {v}", kind.name()))
                    })?
                };
                pairs.push((k, x));
            }
        }
        let task = engine.task_handle()?;
        let vehicle = vehicle.map(str::to_owned);
        let (inner, design) = call_detached(py, move || -> Result<_, CoreError> {
            let mut info = TaskInfo::from_task(&task)?;
            let design = match &vehicle {
                Some(v) => {
                    info = info.with_vehicle(preset::load(v).map_err(CoreError::Preset)?);
                    v.clone()
                }
                None => task.config().vehicle.clone(),
            };
            let refs: Vec<(&str, f64)> = pairs.iter().map(|(k, v)| (k.as_str(), *v)).collect();
            Ok((Controller::new(kind, &info, &refs).map_err(controller_error)?, design))
        })?;
        Ok(Self { inner, design_vehicle: design })
    }

    /// Actions for `obs` (float32 (N, obs_dim), C order) into `out` (float32
    /// (N, action_dim); None: a new array), which is returned.
    #[pyo3(signature = (obs, out=None))]
    fn act<'py>(
        &self,
        py: Python<'py>,
        obs: &Bound<'py, PyAny>,
        out: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (od, ad) = (self.inner.obs_dim(), self.inner.action_dim());
        let untyped = obs
            .cast::<PyUntypedArray>()
            .map_err(|_| CoreError::InputType("`obs` must be a numpy float32 array".into()))?;
        let shape = untyped.shape().to_vec();
        if shape.len() != 2 || shape[1] != od {
            return Err(CoreError::Input(format!("`obs` must have shape (N, {od}), got {shape:?}")).into());
        }
        let n = shape[0];
        let obs = obs
            .cast::<PyArray2<f32>>()
            .map_err(|_| CoreError::InputType(format!("`obs` must have dtype float32, got {}", untyped.dtype())))?;
        let out: Bound<'py, PyArray2<f32>> = match out.filter(|o| !o.is_none()) {
            None => PyArray2::zeros(py, [n, ad], false),
            Some(o) => {
                let a = o.cast::<PyArray2<f32>>().map_err(|_| {
                    CoreError::InputType("`out` must be a float32 numpy array of shape (N, action_dim)".into())
                })?;
                if a.shape() != [n, ad] {
                    return Err(
                        CoreError::Input(format!("`out` must have shape ({n}, {ad}), got {:?}", a.shape())).into()
                    );
                }
                a.clone()
            }
        };
        {
            let o = obs.try_readonly().map_err(|e| CoreError::Input(format!("`obs` cannot be read: {e}")))?;
            let mut w = out.try_readwrite().map_err(|e| CoreError::Input(format!("`out` cannot be written: {e}")))?;
            let o = o.as_slice().map_err(|_| CoreError::Input("`obs` must be C-contiguous".into()))?;
            let w = w.as_slice_mut().map_err(|_| CoreError::Input("`out` must be C-contiguous".into()))?;
            let inner = &self.inner;
            call_detached(py, move || act_parallel(inner, o, w, n))?;
        }
        Ok(out.into_any())
    }

    /// The road-wheel angles it commands, rad (float64 (N,)), before clipping.
    fn steer_rad<'py>(&self, py: Python<'py>, obs: &Bound<'py, PyAny>) -> PyResult<Vec<f64>> {
        let od = self.inner.obs_dim();
        let a = obs
            .cast::<PyArray2<f32>>()
            .map_err(|_| CoreError::InputType("`obs` must be float32 (N, obs_dim)".into()))?;
        if a.shape()[1] != od {
            return Err(CoreError::Input(format!("`obs` must have {od} columns, got {}", a.shape()[1])).into());
        }
        let r = a.try_readonly().map_err(|e| CoreError::Input(e.to_string()))?;
        let s = r.as_slice().map_err(|_| CoreError::Input("`obs` must be C-contiguous".into()))?;
        let inner = &self.inner;
        call_detached(py, move || Ok::<_, CoreError>(s.chunks_exact(od).map(|row| inner.steer_rad(row)).collect()))
    }

    /// The canonical name (`stanley`, `pure_pursuit`, `lqr`).
    #[getter]
    fn name(&self) -> &'static str {
        self.inner.kind().name()
    }
    /// The vehicle preset the controller is designed for.
    #[getter]
    fn vehicle(&self) -> String {
        self.design_vehicle.clone()
    }
    #[getter]
    fn obs_dim(&self) -> usize {
        self.inner.obs_dim()
    }
    #[getter]
    fn action_dim(&self) -> usize {
        self.inner.action_dim()
    }
    /// The gains in use, as a dict.
    fn gains<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for (name, value) in self.inner.gains() {
            d.set_item(name, value)?;
        }
        Ok(d)
    }
    /// The LQR feedback gain K at `speed_mps` (δ = −K·(e_y, ė_y, e_ψ, ė_ψ)); None for others.
    fn lqr_gain(&self, speed_mps: f64) -> Option<[f64; 4]> {
        match &self.inner {
            Controller::Lqr(c) => Some(c.gain_at(speed_mps)),
            _ => None,
        }
    }
    fn __repr__(&self) -> String {
        format!("Controller({:?}, vehicle={:?})", self.inner.kind().name(), self.design_vehicle)
    }
}

/// Adds `Controller` and `CONTROLLER_NAMES`.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyController>()?;
    m.add("CONTROLLER_NAMES", CONTROLLER_NAMES.to_vec())?;
    Ok(())
}
