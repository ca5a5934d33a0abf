//! `carpool._core.Controller` and `carpool._core.Mpc`: the baseline lateral controllers
//! of `carpool_env::controllers` (Stanley, pure pursuit, LQR; the MPC) on observation
//! batches.
//!
//! Built for the task of a `BatchEngine` (its observation layout, control period and
//! nominal vehicle, or another preset as the design vehicle); `act` maps an
//! (N, obs_dim) float32 batch to an (N, action_dim) float32 batch with the GIL released.
//! The MPC keeps a plan per env between calls and runs its independent chunks of envs on
//! scoped threads.

use carpool_dynamics::preset;
use carpool_env::LaneKeeping;
use carpool_env::controllers::mpc::{DEFAULT_HORIZON, DEFAULT_ITERATIONS, MAX_HORIZON, MAX_ITERATIONS};
use carpool_env::controllers::{
    BASELINE_NAMES, CONTROLLER_NAMES, Controller, ControllerError, ControllerKind, Mpc, MpcChunk, MpcGains, MpcPass,
    NamedGains, TaskInfo,
};
use numpy::{PyArray1, PyArray2, PyArrayMethods, PyUntypedArray, PyUntypedArrayMethods};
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
            let (info, design) = design_info(&task, vehicle.as_deref())?;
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
        let obs = obs_array(obs, od, "")?;
        let n = obs.shape()[0];
        let out = actions_out(py, out, n, ad)?;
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

/// Adds `Controller`, `Mpc`, `CONTROLLER_NAMES`, `BASELINE_NAMES` and the MPC's
/// defaults and limits (`MPC_DEFAULT_GAINS`, `MPC_DEFAULT_HORIZON`,
/// `MPC_DEFAULT_ITERATIONS`, `MPC_MAX_HORIZON`, `MPC_MAX_ITERATIONS`).
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyController>()?;
    m.add_class::<PyMpc>()?;
    m.add("CONTROLLER_NAMES", CONTROLLER_NAMES.to_vec())?;
    m.add("BASELINE_NAMES", BASELINE_NAMES.to_vec())?;
    let defaults = PyDict::new(m.py());
    for (name, value) in MpcGains::default().to_pairs() {
        defaults.set_item(name, value)?;
    }
    m.add("MPC_DEFAULT_GAINS", defaults)?;
    m.add("MPC_DEFAULT_HORIZON", DEFAULT_HORIZON)?;
    m.add("MPC_DEFAULT_ITERATIONS", DEFAULT_ITERATIONS)?;
    m.add("MPC_MAX_HORIZON", MAX_HORIZON)?;
    m.add("MPC_MAX_ITERATIONS", MAX_ITERATIONS)?;
    Ok(())
}

/// Envs per thread below which an MPC step runs on fewer threads (a thread costs tens of
/// microseconds to start; an env's solve, a few).
const MPC_ROWS_PER_THREAD: usize = 32;

/// Runs every chunk of `mpc`'s step (or `pass`) over `threads` scoped threads: the
/// chunks are independent, so the actions do not depend on the thread count.
fn mpc_run(
    mpc: &mut Mpc,
    obs: &[f32],
    out: &mut [f32],
    steps: Option<&[u32]>,
    threads: usize,
    pass: MpcPass,
) -> Result<(), CoreError> {
    let n = obs.len() / mpc.obs_dim().max(1);
    let threads = threads.min(n.div_ceil(MPC_ROWS_PER_THREAD)).max(1);
    let chunks = mpc.chunks(obs, out, steps, n.div_ceil(threads), pass).map_err(controller_error)?;
    if chunks.len() <= 1 {
        chunks.into_iter().for_each(MpcChunk::run);
        return Ok(());
    }
    std::thread::scope(|s| {
        let handles: Vec<_> = chunks.into_iter().map(|c| s.spawn(move || c.run())).collect();
        for h in handles {
            if let Err(p) = h.join() {
                std::panic::resume_unwind(p);
            }
        }
    });
    Ok(())
}

/// `obs` checked as a float32 (N, `obs_dim`) numpy array; the errors start with `who`.
fn obs_array<'py>(obs: &Bound<'py, PyAny>, obs_dim: usize, who: &str) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let untyped =
        obs.cast::<PyUntypedArray>().map_err(|_| CoreError::InputType("`obs` must be a numpy float32 array".into()))?;
    let shape = untyped.shape().to_vec();
    if shape.len() != 2 || shape[1] != obs_dim {
        return Err(CoreError::Input(format!("{who}`obs` must have shape (N, {obs_dim}), got {shape:?}")).into());
    }
    Ok(obs
        .cast::<PyArray2<f32>>()
        .map_err(|_| CoreError::InputType(format!("{who}`obs` must have dtype float32, got {}", untyped.dtype())))?
        .clone())
}

/// The array a controller writes its actions into: `out` checked as float32 (n, ad), or a
/// new one when it is None.
fn actions_out<'py>(
    py: Python<'py>,
    out: Option<&Bound<'py, PyAny>>,
    n: usize,
    ad: usize,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let Some(o) = out.filter(|o| !o.is_none()) else { return Ok(PyArray2::zeros(py, [n, ad], false)) };
    let a = o
        .cast::<PyArray2<f32>>()
        .map_err(|_| CoreError::InputType("`out` must be a float32 numpy array of shape (N, action_dim)".into()))?;
    if a.shape() != [n, ad] {
        return Err(CoreError::Input(format!("`out` must have shape ({n}, {ad}), got {:?}", a.shape())).into());
    }
    Ok(a.clone())
}

/// What a controller is designed on: the task's description with its own vehicle, or with
/// the preset `vehicle` (a name or a file) in its place, and that vehicle's name.
fn design_info(task: &LaneKeeping, vehicle: Option<&str>) -> Result<(TaskInfo, String), CoreError> {
    let info = TaskInfo::from_task(task)?;
    match vehicle {
        Some(v) => Ok((info.with_vehicle(preset::load(v).map_err(CoreError::Preset)?), v.to_owned())),
        None => Ok((info, task.config().vehicle.clone())),
    }
}

/// `(name, value)` pairs from a dict of MPC options: `horizon` and `iterations` must be
/// Python ints (not bools), the others numbers.
fn mpc_pairs(gains: Option<&Bound<'_, PyDict>>) -> PyResult<Vec<(String, f64)>> {
    let mut pairs = Vec::new();
    let Some(g) = gains else { return Ok(pairs) };
    for (k, v) in g.iter() {
        let k = k
            .cast::<PyString>()
            .map_err(|_| CoreError::InputType(format!("controller mpc: gain names must be str, got {k}")))?
            .to_string();
        let whole = k == "horizon" || k == "iterations";
        let bad = |what: &str| {
            CoreError::InputType(format!(
                "controller mpc: `{k}` must be {what}, got {} {}",
                v.get_type().name().map_or_else(|_| "?".to_owned(), |n| n.to_string()),
                v.repr().map_or_else(|_| "?".to_owned(), |r| r.to_string())
            ))
        };
        let x = if v.is_instance_of::<pyo3::types::PyBool>() {
            return Err(bad(if whole { "an int" } else { "a number" }).into());
        } else if whole {
            let i: i64 = v.extract().map_err(|_| bad("an int"))?;
            i as f64
        } else {
            v.extract().map_err(|_| bad("a number"))?
        };
        pairs.push((k, x));
    }
    Ok(pairs)
}

/// The MPC baseline (`carpool_env::controllers::Mpc`) for one engine's task, with its
/// plan per env.
#[pyclass(name = "Mpc", module = "carpool._core")]
pub struct PyMpc {
    /// Boxed: its lane groups are 64-byte aligned, which a Python object's storage
    /// (16-byte aligned) is not.
    inner: Box<Mpc>,
    design_vehicle: String,
    threads: usize,
}

impl std::fmt::Debug for PyMpc {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Mpc").field("horizon", &self.inner.horizon()).finish_non_exhaustive()
    }
}

impl PyMpc {
    /// `obs` checked as a float32 (N, obs_dim) array.
    fn obs<'py>(&self, obs: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        obs_array(obs, self.inner.obs_dim(), "mpc: ")
    }
}

#[pymethods]
impl PyMpc {
    /// `Mpc(engine, gains=None, vehicle=None, threads=None)`: `gains` a dict of the
    /// options (`horizon`, `iterations`, the cost weights and filter gains) over the
    /// task's `[controllers.mpc]` and the defaults; `vehicle` a preset name or file for
    /// the design vehicle; `threads` how many threads a step uses (default: one per
    /// core; the actions do not depend on it).
    #[new]
    #[pyo3(signature = (engine, gains=None, vehicle=None, threads=None))]
    fn new(
        py: Python<'_>,
        engine: &BatchEngine,
        gains: Option<&Bound<'_, PyDict>>,
        vehicle: Option<&str>,
        threads: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let threads = match threads.filter(|t| !t.is_none()) {
            None => std::thread::available_parallelism().map_or(1, |p| p.get()),
            Some(t) => {
                let bad = || CoreError::InputType(format!("controller mpc: `threads` must be an int >= 1, got {t}"));
                if t.is_instance_of::<pyo3::types::PyBool>() {
                    return Err(bad().into());
                }
                let v: i64 = t.extract().map_err(|_| bad())?;
                if !(1..=1024).contains(&v) {
                    return Err(
                        CoreError::Config(format!("controller mpc: `threads` must be in [1, 1024], got {v}")).into()
                    );
                }
                v as usize
            }
        };
        let pairs = mpc_pairs(gains)?;
        let task = engine.task_handle()?;
        let vehicle = vehicle.map(str::to_owned);
        let (inner, design) = call_detached(py, move || -> Result<_, CoreError> {
            let (info, design) = design_info(&task, vehicle.as_deref())?;
            let refs: Vec<(&str, f64)> = pairs.iter().map(|(k, v)| (k.as_str(), *v)).collect();
            Ok((Box::new(Mpc::new(&info, &refs).map_err(controller_error)?), design))
        })?;
        Ok(Self { inner, design_vehicle: design, threads })
    }

    /// One control step: actions for `obs` (float32 (N, obs_dim), C order) into `out`
    /// (float32 (N, action_dim); None: a new array), which is returned. `episode_steps`
    /// (uint32 (N,), optional): the engine's episode step counts (an env whose count
    /// goes back starts cold).
    #[pyo3(signature = (obs, out=None, episode_steps=None))]
    fn act<'py>(
        &mut self,
        py: Python<'py>,
        obs: &Bound<'py, PyAny>,
        out: Option<&Bound<'py, PyAny>>,
        episode_steps: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let obs = self.obs(obs)?;
        let n = obs.shape()[0];
        let ad = self.inner.action_dim();
        let out = actions_out(py, out, n, ad)?;
        let steps: Option<Vec<u32>> = match episode_steps.filter(|s| !s.is_none()) {
            None => None,
            Some(s) => {
                let a = s.cast::<PyArray1<u32>>().map_err(|_| {
                    CoreError::InputType("`episode_steps` must be a uint32 numpy array of shape (N,)".into())
                })?;
                Some(a.to_vec().map_err(|e| CoreError::Input(format!("`episode_steps` cannot be read: {e}")))?)
            }
        };
        {
            let o = obs.try_readonly().map_err(|e| CoreError::Input(format!("`obs` cannot be read: {e}")))?;
            let mut w = out.try_readwrite().map_err(|e| CoreError::Input(format!("`out` cannot be written: {e}")))?;
            let o = o.as_slice().map_err(|_| CoreError::Input("`obs` must be C-contiguous".into()))?;
            let w = w.as_slice_mut().map_err(|_| CoreError::Input("`out` must be C-contiguous".into()))?;
            let (inner, threads) = (&mut *self.inner, self.threads);
            call_detached(py, move || mpc_run(inner, o, w, steps.as_deref(), threads, MpcPass::Solve))?;
        }
        Ok(out.into_any())
    }

    /// Runs a part of a step's work alone on `obs`, for timing: `"forward"` (the rollout
    /// of the warm start) or `"jacobians"` (the same rollout on dual numbers, with every
    /// stage's derivatives); changes nothing. `obs` is the batch of the last solve (another
    /// size is refused: it would forget every plan).
    fn time_pass<'py>(&mut self, py: Python<'py>, obs: &Bound<'py, PyAny>, name: &str) -> PyResult<()> {
        let pass = match name {
            "forward" => MpcPass::Forward,
            "jacobians" => MpcPass::Jacobians,
            _ => return Err(CoreError::Config(format!("unknown pass {name:?}; expected forward, jacobians")).into()),
        };
        let obs = self.obs(obs)?;
        let n = obs.shape()[0];
        let mut scratch = vec![0.0f32; n * self.inner.action_dim()];
        let o = obs.try_readonly().map_err(|e| CoreError::Input(format!("`obs` cannot be read: {e}")))?;
        let o = o.as_slice().map_err(|_| CoreError::Input("`obs` must be C-contiguous".into()))?;
        let (inner, threads) = (&mut *self.inner, self.threads);
        call_detached(py, move || mpc_run(inner, o, &mut scratch, None, threads, pass))
    }

    /// Forgets the plan of every env (`mask` None) or of the envs where the bool (N,)
    /// `mask` is True: their next solve starts cold.
    #[pyo3(signature = (mask=None))]
    fn reset(&mut self, mask: Option<Vec<bool>>) -> PyResult<()> {
        self.inner.reset(mask.as_deref()).map_err(|e| CoreError::Input(e.to_string()).into())
    }

    /// The last solve's plan: `x` float64 (N, H+1, 5) predicted states (e_y, e_ψ, Vy, r,
    /// δ), `u` (N, H) controls, `s_m` (N, H+1) distances along the road, `cost` (N,),
    /// `cost_start` (N,) (the initial guess's); an empty dict before the first call.
    fn plan<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        let p = self.inner.plan();
        if p.n == 0 {
            return Ok(d);
        }
        let h = p.horizon;
        let arr = |v: &[f64], shape: &[usize]| -> PyResult<Bound<'py, PyAny>> {
            Ok(PyArray1::from_slice(py, v).reshape(shape.to_vec())?.into_any())
        };
        d.set_item("x", arr(p.x, &[p.n, h + 1, 5])?)?;
        d.set_item("u", arr(p.u, &[p.n, h])?)?;
        d.set_item("s_m", arr(p.s_m, &[p.n, h + 1])?)?;
        d.set_item("cost", PyArray1::from_vec(py, p.cost()))?;
        d.set_item("cost_start", PyArray1::from_vec(py, p.cost_start()))?;
        Ok(d)
    }

    /// The options in use (`horizon` and `iterations` as floats), as a dict.
    fn gains<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for (name, value) in self.inner.gains().to_pairs() {
            d.set_item(name, value)?;
        }
        Ok(d)
    }

    /// `"mpc"`.
    #[getter]
    fn name(&self) -> &'static str {
        "mpc"
    }
    /// The vehicle preset the model uses.
    #[getter]
    fn vehicle(&self) -> String {
        self.design_vehicle.clone()
    }
    /// The horizon H, control steps.
    #[getter]
    fn horizon(&self) -> usize {
        self.inner.horizon()
    }
    /// iLQR iterations per control step.
    #[getter]
    fn iterations(&self) -> usize {
        self.inner.iterations()
    }
    /// Threads a step uses.
    #[getter]
    fn threads(&self) -> usize {
        self.threads
    }
    /// Envs of the last batch (0 before the first call).
    #[getter]
    fn num_envs(&self) -> usize {
        self.inner.num_envs()
    }
    #[getter]
    fn obs_dim(&self) -> usize {
        self.inner.obs_dim()
    }
    #[getter]
    fn action_dim(&self) -> usize {
        self.inner.action_dim()
    }
    fn __repr__(&self) -> String {
        format!(
            "Mpc(vehicle={:?}, horizon={}, iterations={})",
            self.design_vehicle,
            self.inner.horizon(),
            self.inner.iterations()
        )
    }
}
