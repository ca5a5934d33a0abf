//! `carpool._core.BatchEngine`: the batch engine of `carpool-batch` over the
//! lane-keeping task, stepping into numpy arrays the caller owns.
//!
//! Conversion only. Every array is checked here (dtype, shape, C order, writeable,
//! no overlap with another argument) with the GIL held; the engine then runs with
//! the GIL released and writes straight into the arrays' memory (no copy).
//!
//! The engine lives behind a `Mutex` in a frozen pyclass: a second Python thread
//! calling into the same engine while one call is running gets a clear
//! `RuntimeError` at once (never a deadlock), and the spec getters never block.

use std::path::PathBuf;
use std::sync::{Arc, Mutex, TryLockError};

use carpool_batch::{AutoresetMode, Engine, EngineConfig, Seeds, StepBuffers};
use carpool_env::config::{read_config_file, set_path};
use carpool_env::{BlockTask, EnvError, EnvSpec, LaneKeeping, TaskConfig};
use numpy::{
    Element, PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyReadwriteArrayDyn, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};

use crate::errors::{CoreError, ErrorKind, call_detached};

// ---------------------------------------------------------------------------
// Python values → TOML.

fn describe(obj: &Bound<'_, PyAny>) -> String {
    let repr = obj.repr().map(|r| r.to_string()).unwrap_or_else(|_| "<unrepresentable>".to_owned());
    let ty = obj.get_type().name().map(|n| n.to_string()).unwrap_or_else(|_| "?".to_owned());
    format!("{repr} (type {ty})")
}

/// A Python value as a TOML value; `key` names it in errors.
fn to_toml(obj: &Bound<'_, PyAny>, key: &str) -> PyResult<toml::Value> {
    let py = obj.py();
    if obj.is_none() {
        return Err(CoreError::Config(format!("config key `{key}`: None is not a config value")).into());
    }
    if obj.is_instance_of::<PyBool>() {
        return Ok(toml::Value::Boolean(obj.extract::<bool>()?));
    }
    if obj.is_instance_of::<PyInt>() {
        let v = obj.extract::<i64>().map_err(|_| {
            CoreError::Config(format!("config key `{key}`: integer {} does not fit in 64 bits", describe(obj)))
        })?;
        return Ok(toml::Value::Integer(v));
    }
    if obj.is_instance_of::<PyFloat>() {
        return Ok(toml::Value::Float(obj.extract::<f64>()?));
    }
    if let Ok(s) = obj.cast::<PyString>() {
        return Ok(toml::Value::String(s.to_string()));
    }
    if let Ok(d) = obj.cast::<PyDict>() {
        let mut table = toml::Table::new();
        for (k, v) in d.iter() {
            let k = k.cast::<PyString>().map_err(|_| {
                CoreError::Config(format!("config key `{key}`: table keys must be str, got {}", describe(&k)))
            })?;
            let k = k.to_string();
            let v = to_toml(&v, &format!("{key}.{k}"))?;
            table.insert(k, v);
        }
        return Ok(toml::Value::Table(table));
    }
    if obj.is_instance_of::<PyList>() || obj.is_instance_of::<PyTuple>() {
        let mut items = Vec::new();
        for (i, v) in obj.try_iter()?.enumerate() {
            items.push(to_toml(&v?, &format!("{key}[{i}]"))?);
        }
        return Ok(toml::Value::Array(items));
    }
    // numpy scalars and arrays, os.PathLike.
    let np = py.import("numpy")?;
    if obj.is_instance(&np.getattr("generic")?)? || obj.is_instance(&np.getattr("ndarray")?)? {
        return to_toml(&obj.call_method0("tolist")?, key);
    }
    if let Ok(p) = obj.extract::<PathBuf>() {
        return Ok(toml::Value::String(p.to_string_lossy().into_owned()));
    }
    Err(CoreError::Config(format!(
        "config key `{key}`: {} is not a config value (use bool, int, float, str, list or dict)",
        describe(obj)
    ))
    .into())
}

/// Applies one override; a dict value merges key by key (dotted paths below `key`),
/// except a dict with a `kind` key (a tagged table such as a road spec), which
/// replaces the table at `key` whole.
fn apply_override(table: &mut toml::Table, key: &str, value: &Bound<'_, PyAny>) -> PyResult<()> {
    if let Ok(d) = value.cast::<PyDict>()
        && !d.contains("kind")?
        && !d.is_empty()
    {
        for (k, v) in d.iter() {
            let k = k.cast::<PyString>().map_err(|_| {
                CoreError::Config(format!("config key `{key}`: table keys must be str, got {}", describe(&k)))
            })?;
            apply_override(table, &format!("{key}.{k}"), &v)?;
        }
        return Ok(());
    }
    let v = to_toml(value, key)?;
    set_path(table, key, v).map_err(CoreError::from)?;
    Ok(())
}

/// The task config and the overrides to set on top of it: `(origin, config table,
/// overrides table)`. The config is a built-in task id, a path, a dict, TOML text or the
/// default; the overrides, a dict of dotted keys or nested dicts, become one table
/// merged later by [`carpool_env::splits::merge_table`].
fn resolve_config(
    config: Option<&Bound<'_, PyAny>>,
    toml_text: Option<&str>,
    overrides: Option<&Bound<'_, PyAny>>,
) -> PyResult<(String, toml::Table, toml::Table)> {
    let (origin, table) = match (config, toml_text) {
        (Some(_), Some(_)) => {
            return Err(CoreError::Config("give `config` or `toml`, not both".into()).into());
        }
        (None, Some(text)) => {
            let t: toml::Table = toml::from_str(text)
                .map_err(|e| CoreError::from(EnvError::Config { origin: "toml".into(), message: e.to_string() }))?;
            ("toml".to_owned(), t)
        }
        (None, None) => ("config".to_owned(), toml::Table::new()),
        (Some(c), None) if c.is_none() => ("config".to_owned(), toml::Table::new()),
        (Some(c), None) => {
            let builtin = c.cast::<PyString>().ok().and_then(|s| carpool_env::tasks::builtin(&s.to_string()));
            if let Some(task) = builtin {
                let origin = format!("{} ({})", task.id, task.file);
                let t: toml::Table = toml::from_str(task.toml).map_err(|e| {
                    CoreError::from(EnvError::Config { origin: origin.clone(), message: e.to_string() })
                })?;
                (origin, t)
            } else if let Ok(d) = c.cast::<PyDict>() {
                match to_toml(d.as_any(), "config")? {
                    toml::Value::Table(t) => ("config".to_owned(), t),
                    _ => unreachable!("a dict converts to a table"),
                }
            } else if let Ok(p) = c.extract::<PathBuf>() {
                let origin = p.display().to_string();
                // Capped: `/dev/zero` or a huge file is an error, not an abort.
                let text = read_config_file(&p).map_err(CoreError::from)?;
                let t: toml::Table = toml::from_str(&text).map_err(|e| {
                    CoreError::from(EnvError::Config { origin: origin.clone(), message: e.to_string() })
                })?;
                (origin, t)
            } else {
                return Err(CoreError::InputType(format!(
                    "`config` must be None, a path to a TOML file or a dict, got {}",
                    describe(c)
                ))
                .into());
            }
        }
    };
    let mut over = toml::Table::new();
    let mut origin = origin;
    if let Some(o) = overrides.filter(|o| !o.is_none()) {
        let d = o.cast::<PyDict>().map_err(|_| {
            CoreError::InputType(format!("`overrides` must be a dict of config keys, got {}", describe(o)))
        })?;
        if !d.is_empty() {
            // A bad key may come from either: the errors say both.
            origin = format!("{origin} (with overrides)");
        }
        for (k, v) in d.iter() {
            let k = k
                .cast::<PyString>()
                .map_err(|_| CoreError::Config(format!("override keys must be str, got {}", describe(&k))))?
                .to_string();
            apply_override(&mut over, &k, &v)?;
        }
    }
    Ok((origin, table, over))
}

/// The task of `table` (from `origin`), resolved to `split` when one is named, with the
/// overrides set on top; and the splits of the task as written.
fn build_config(
    origin: &str,
    mut table: toml::Table,
    over: &toml::Table,
    split: Option<&str>,
) -> Result<(TaskConfig, std::collections::BTreeMap<String, carpool_env::splits::Split>), CoreError> {
    use carpool_env::splits::merge_table;
    match split {
        None => {
            merge_table(&mut table, over);
            let cfg = TaskConfig::from_table(origin, table)?;
            let splits = cfg.splits.clone();
            Ok((cfg, splits))
        }
        Some(name) => {
            let task = TaskConfig::from_table(origin, table)?;
            let mut resolved = task.with_split(origin, name)?.to_table();
            merge_table(&mut resolved, over);
            Ok((TaskConfig::from_table(&format!("{origin}, split {name}"), resolved)?, task.splits))
        }
    }
}

// ---------------------------------------------------------------------------
// Array checks (GIL held).

fn shape_str(shape: &[usize]) -> String {
    match shape {
        [n] => format!("({n},)"),
        _ => format!("({})", shape.iter().map(usize::to_string).collect::<Vec<_>>().join(", ")),
    }
}

/// `obj` as an array of exactly `T`, `shape`, C-contiguous.
fn checked_array<'py, T: Element>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    shape: &[usize],
) -> PyResult<Bound<'py, PyArrayDyn<T>>> {
    let py = obj.py();
    let untyped = obj
        .cast::<PyUntypedArray>()
        .map_err(|_| CoreError::InputType(format!("`{name}` must be a numpy array, got {}", describe(obj))))?;
    let want = numpy::dtype::<T>(py);
    let got = untyped.dtype();
    if !got.is_equiv_to(&want) {
        return Err(CoreError::InputType(format!(
            "`{name}` must have dtype {}, got dtype {}",
            want.str().map(|s| s.to_string()).unwrap_or_default(),
            got.str().map(|s| s.to_string()).unwrap_or_default()
        ))
        .into());
    }
    if untyped.shape() != shape {
        return Err(CoreError::Input(format!(
            "`{name}` must have shape {}, got {}",
            shape_str(shape),
            shape_str(untyped.shape())
        ))
        .into());
    }
    if !untyped.is_c_contiguous() {
        return Err(CoreError::Input(format!(
            "`{name}` must be C-contiguous (row-major, no strides); got a non-contiguous array, \
             pass numpy.ascontiguousarray({name})"
        ))
        .into());
    }
    Ok(untyped.cast::<PyArrayDyn<T>>()?.clone())
}

fn readonly<'py, T: Element>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    shape: &[usize],
) -> PyResult<PyReadonlyArrayDyn<'py, T>> {
    checked_array::<T>(obj, name, shape)?.try_readonly().map_err(|e| {
        CoreError::Input(format!("`{name}` cannot be read: {e} (does it overlap an output array?)")).into()
    })
}

fn readwrite<'py, T: Element>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    shape: &[usize],
) -> PyResult<PyReadwriteArrayDyn<'py, T>> {
    checked_array::<T>(obj, name, shape)?.try_readwrite().map_err(|e| {
        CoreError::Input(format!("`{name}` cannot be written: {e} (read-only, or overlapping another argument)")).into()
    })
}

fn slice_mut<'a, T: Element>(a: &'a mut PyReadwriteArrayDyn<'_, T>, name: &str) -> PyResult<&'a mut [T]> {
    a.as_slice_mut().map_err(|_| CoreError::Input(format!("`{name}` must be C-contiguous")).into())
}

fn opt_readwrite<'py, T: Element>(
    obj: Option<&Bound<'py, PyAny>>,
    name: &str,
    shape: &[usize],
) -> PyResult<Option<PyReadwriteArrayDyn<'py, T>>> {
    obj.filter(|o| !o.is_none()).map(|o| readwrite::<T>(o, name, shape)).transpose()
}

fn opt_slice_mut<'a, T: Element>(
    a: &'a mut Option<PyReadwriteArrayDyn<'_, T>>,
    name: &str,
) -> PyResult<Option<&'a mut [T]>> {
    a.as_mut().map(|a| slice_mut(a, name)).transpose()
}

fn seed_u64(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<u64> {
    if obj.is_instance_of::<PyBool>() {
        return Err(CoreError::InputType(format!("`{what}` must be an int, got {}", describe(obj))).into());
    }
    obj.extract::<u64>().map_err(|_| {
        if obj.extract::<i128>().is_ok() {
            CoreError::Input(format!("`{what}` must be an int in [0, 2**64), got {}", describe(obj))).into()
        } else {
            CoreError::InputType(format!("`{what}` must be an int, got {}", describe(obj))).into()
        }
    })
}

// ---------------------------------------------------------------------------
// The engine.

/// N lane-keeping envs stepped in parallel into caller-provided numpy arrays.
#[pyclass(name = "BatchEngine", module = "carpool._core", frozen)]
pub struct BatchEngine {
    engine: Mutex<Option<Engine<LaneKeeping>>>,
    /// Set when a call panicked: the engine's state is then unknown and it is refused.
    spec: EnvSpec,
    param_names: Vec<&'static str>,
    diagnostic_names: Vec<&'static str>,
    model_state_names: Vec<&'static str>,
    config_toml: String,
    /// The split the config was resolved to, if any.
    split: Option<String>,
    /// `(name, description, eval_seed)` of each split of the task as written.
    splits: Vec<(String, String, u64)>,
    num_envs: usize,
    num_threads: usize,
    autoreset: AutoresetMode,
    env_index_offset: u64,
    simd: String,
    broken: std::sync::atomic::AtomicBool,
}

impl std::fmt::Debug for BatchEngine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BatchEngine").field("num_envs", &self.num_envs).finish_non_exhaustive()
    }
}

/// The engine, locked for one call.
type Locked<'a> = std::sync::MutexGuard<'a, Option<Engine<LaneKeeping>>>;

impl BatchEngine {
    fn lock(&self) -> PyResult<Locked<'_>> {
        if self.broken.load(std::sync::atomic::Ordering::Relaxed) {
            return Err(ErrorKind::Internal
                .err("this engine was disabled after an internal error (a caught Rust panic); create a new one"));
        }
        let guard = match self.engine.try_lock() {
            Ok(g) => g,
            Err(TryLockError::WouldBlock) => {
                return Err(PyRuntimeError::new_err(
                    "the engine is busy: another thread is inside a call on it; an engine must not be \
                     used from two threads at once",
                ));
            }
            Err(TryLockError::Poisoned(p)) => p.into_inner(),
        };
        if guard.is_none() {
            return Err(CoreError::Closed("the engine is closed".into()).into());
        }
        Ok(guard)
    }

    /// Marks the engine broken when `r` is an `InternalError` (a caught panic).
    fn watch<T>(&self, py: Python<'_>, r: PyResult<T>) -> PyResult<T> {
        if let Err(e) = &r
            && ErrorKind::Internal.type_object(py).is_ok_and(|t| e.is_instance(py, t))
        {
            self.broken.store(true, std::sync::atomic::Ordering::Relaxed);
        }
        r
    }

    fn obs_shape(&self) -> [usize; 2] {
        [self.num_envs, self.spec.obs_dim()]
    }

    /// The engine's task (for controllers built on it).
    pub(crate) fn task_handle(&self) -> PyResult<Arc<LaneKeeping>> {
        let guard = self.lock()?;
        Ok(guard.as_ref().expect("checked open").task().clone())
    }
}

#[pymethods]
impl BatchEngine {
    /// `BatchEngine(num_envs, config=None, overrides=None, num_threads=None,
    /// autoreset="next_step", env_index_offset=0, toml=None, split=None)`.
    ///
    /// `config`: None (the default lane-keeping task), a built-in task id
    /// (`"carpool/LaneKeepingHard-v0"`), a path to a task TOML file, or a dict of config
    /// keys; `toml`: TOML text instead. `split`: one of the task's evaluation splits
    /// (`"train"`, `"nominal"`, `"extreme"`); None: the task as written. `overrides`: a
    /// dict of config keys (dotted paths such as `"reward.lateral"`, or nested dicts)
    /// set on top (of the split). Unknown keys are `ConfigError`s naming the key.
    #[new]
    #[pyo3(signature = (num_envs, config=None, overrides=None, num_threads=None, autoreset="next_step", env_index_offset=0, toml=None, split=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        num_envs: &Bound<'_, PyAny>,
        config: Option<&Bound<'_, PyAny>>,
        overrides: Option<&Bound<'_, PyAny>>,
        num_threads: Option<&Bound<'_, PyAny>>,
        autoreset: &str,
        env_index_offset: u64,
        toml: Option<&str>,
        split: Option<String>,
    ) -> PyResult<Self> {
        if num_envs.is_instance_of::<PyBool>() || !num_envs.is_instance_of::<PyInt>() {
            let np_int = py.import("numpy")?.getattr("integer")?;
            if !num_envs.is_instance(&np_int)? {
                return Err(
                    CoreError::InputType(format!("`num_envs` must be an int, got {}", describe(num_envs))).into()
                );
            }
        }
        let n: i64 = num_envs.extract()?;
        if n < 1 {
            return Err(CoreError::Config(format!("`num_envs` must be >= 1, got {n}")).into());
        }
        let num_threads = match num_threads.filter(|t| !t.is_none()) {
            None => None,
            Some(t) => {
                let v: i64 =
                    if t.is_instance_of::<PyBool>() { None } else { t.extract::<i64>().ok() }.ok_or_else(|| {
                        CoreError::InputType(format!("`num_threads` must be an int or None, got {}", describe(t)))
                    })?;
                if v < 1 {
                    return Err(CoreError::Config(format!("`num_threads` must be >= 1 (or None), got {v}")).into());
                }
                Some(v as usize)
            }
        };
        let mode = AutoresetMode::from_name(autoreset).ok_or_else(|| {
            CoreError::Config(format!(
                "unknown autoreset mode {autoreset:?}; expected next_step, same_step or disabled"
            ))
        })?;
        let (origin, table, over) = resolve_config(config, toml, overrides)?;
        let n = n as usize;
        let split_name = split.clone();
        let (engine, config_toml, splits) = call_detached(py, move || -> Result<_, CoreError> {
            let (cfg, splits) = build_config(&origin, table, &over, split_name.as_deref())?;
            let splits: Vec<(String, String, u64)> =
                splits.into_iter().map(|(name, s)| (name, s.description, s.eval_seed)).collect();
            let config_toml = cfg.to_toml_string();
            let task = Arc::new(LaneKeeping::with_origin(&origin, cfg)?);
            let mut ec = EngineConfig::new(n);
            ec.num_threads = num_threads;
            ec.autoreset = mode;
            ec.env_index_offset = env_index_offset;
            Ok((Engine::new(task, &ec)?, config_toml, splits))
        })?;
        Ok(Self {
            spec: engine.spec().clone(),
            param_names: engine.task().param_names().to_vec(),
            diagnostic_names: engine.task().diagnostic_names().to_vec(),
            model_state_names: engine.task().model_state_names().to_vec(),
            num_threads: engine.num_threads(),
            simd: format!("{:?}", engine.simd_level()),
            engine: Mutex::new(Some(engine)),
            config_toml,
            split,
            splits,
            num_envs: n,
            autoreset: mode,
            env_index_offset,
            broken: false.into(),
        })
    }

    /// Resets the envs selected by `mask` (bool (N,); None: all), writing their first
    /// observations into their rows of `obs_out` (float32 (N, obs_dim), C order; other
    /// rows untouched). Seeding: `seed` (int) gives env i the stream of
    /// (seed, env_index_offset + i); `seeds` (uint64 (N,) or list of N ints) gives env i
    /// the stream of (seeds[i], 0); neither: each env's stream continues.
    #[pyo3(signature = (obs_out, seed=None, seeds=None, mask=None))]
    fn reset(
        &self,
        py: Python<'_>,
        obs_out: &Bound<'_, PyAny>,
        seed: Option<&Bound<'_, PyAny>>,
        seeds: Option<&Bound<'_, PyAny>>,
        mask: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<()> {
        let n = self.num_envs;
        let mut guard = self.lock()?;
        let seed = seed.filter(|s| !s.is_none()).map(|s| seed_u64(s, "seed")).transpose()?;
        let seeds: Option<Vec<u64>> = match seeds.filter(|s| !s.is_none()) {
            None => None,
            Some(s) => {
                let list = if s.cast::<PyUntypedArray>().is_ok() { s.call_method0("tolist")? } else { s.clone() };
                let mut v = Vec::with_capacity(n);
                for (i, item) in list
                    .try_iter()
                    .map_err(|_| CoreError::InputType(format!("`seeds` must be a list of ints, got {}", describe(s))))?
                    .enumerate()
                {
                    v.push(seed_u64(&item?, &format!("seeds[{i}]"))?);
                }
                if v.len() != n {
                    return Err(CoreError::Input(format!(
                        "`seeds` must have {n} entries (one per env), got {}",
                        v.len()
                    ))
                    .into());
                }
                Some(v)
            }
        };
        if seed.is_some() && seeds.is_some() {
            return Err(CoreError::Input("give `seed` or `seeds`, not both".into()).into());
        }
        let mask = mask.filter(|m| !m.is_none()).map(|m| readonly::<bool>(m, "mask", &[n])).transpose()?;
        let mut obs = readwrite::<f32>(obs_out, "obs_out", &self.obs_shape())?;
        let engine = guard.as_mut().expect("checked open");
        let obs = slice_mut(&mut obs, "obs_out")?;
        let mask_slice = mask
            .as_ref()
            .map(|m| m.as_slice())
            .transpose()
            .map_err(|_| PyErr::from(CoreError::Input("`mask` must be C-contiguous".into())))?;
        let seeds_ref = seeds.as_deref();
        let r = call_detached(py, move || {
            let s = match (seed, seeds_ref) {
                (Some(b), _) => Seeds::Base(b),
                (None, Some(v)) => Seeds::PerEnv(v),
                (None, None) => Seeds::Continue,
            };
            engine.reset(s, mask_slice, obs)
        });
        self.watch(py, r)
    }

    /// Steps every env with `actions` (float32 (N, action_dim), C order, finite unless
    /// the config's `action.non_finite` is "zero"), writing observations (float32
    /// (N, obs_dim)), rewards (float32 (N,)), terminated and truncated (bool (N,)); on
    /// request reward terms (float32 (N, n_terms)), status bits (uint8 (N,)), and in
    /// same_step mode (required there) final observations (float32 (N, obs_dim), only
    /// the rows of envs that ended are written). A rejected call changes nothing.
    #[pyo3(signature = (actions, obs_out, reward_out, terminated_out, truncated_out, terms_out=None, status_out=None, final_obs_out=None))]
    fn step(
        &self,
        py: Python<'_>,
        actions: &Bound<'_, PyAny>,
        obs_out: &Bound<'_, PyAny>,
        reward_out: &Bound<'_, PyAny>,
        terminated_out: &Bound<'_, PyAny>,
        truncated_out: &Bound<'_, PyAny>,
        terms_out: Option<&Bound<'_, PyAny>>,
        status_out: Option<&Bound<'_, PyAny>>,
        final_obs_out: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<()> {
        let n = self.num_envs;
        let spec = &self.spec;
        // Lock first: a second thread learns that the engine is busy before its
        // arrays are checked (their borrows could collide with the running call's).
        let mut guard = self.lock()?;
        let actions = readonly::<f32>(actions, "actions", &[n, spec.action_dim()])?;
        let mut obs = readwrite::<f32>(obs_out, "obs_out", &self.obs_shape())?;
        let mut reward = readwrite::<f32>(reward_out, "reward_out", &[n])?;
        let mut term = readwrite::<bool>(terminated_out, "terminated_out", &[n])?;
        let mut trunc = readwrite::<bool>(truncated_out, "truncated_out", &[n])?;
        let mut terms = opt_readwrite::<f32>(terms_out, "terms_out", &[n, spec.n_terms()])?;
        let mut status = opt_readwrite::<u8>(status_out, "status_out", &[n])?;
        let mut fin = opt_readwrite::<f32>(final_obs_out, "final_obs_out", &self.obs_shape())?;
        let actions =
            actions.as_slice().map_err(|_| PyErr::from(CoreError::Input("`actions` must be C-contiguous".into())))?;
        let out = StepBuffers {
            obs: slice_mut(&mut obs, "obs_out")?,
            reward: slice_mut(&mut reward, "reward_out")?,
            terminated: slice_mut(&mut term, "terminated_out")?,
            truncated: slice_mut(&mut trunc, "truncated_out")?,
            terms: opt_slice_mut(&mut terms, "terms_out")?,
            status: opt_slice_mut(&mut status, "status_out")?,
            final_obs: opt_slice_mut(&mut fin, "final_obs_out")?,
        };
        let engine = guard.as_mut().expect("checked open");
        let r = call_detached(py, move || engine.step(actions, out));
        self.watch(py, r)
    }

    /// Every env's current physical parameters into `out` (float64 (N, len(param_names))).
    fn params(&self, py: Python<'_>, out: &Bound<'_, PyAny>) -> PyResult<()> {
        let mut guard = self.lock()?;
        let mut a = readwrite::<f64>(out, "out", &[self.num_envs, self.param_names.len()])?;
        let engine = guard.as_mut().expect("checked open");
        let s = slice_mut(&mut a, "out")?;
        let r = call_detached(py, move || engine.params(s));
        self.watch(py, r)
    }

    /// Every env's diagnostics of its current state into `out` (float64 (N,
    /// len(diagnostic_names))): lateral acceleration, axle grip use, sideslip.
    fn diagnostics(&self, py: Python<'_>, out: &Bound<'_, PyAny>) -> PyResult<()> {
        let mut guard = self.lock()?;
        let mut a = readwrite::<f64>(out, "out", &[self.num_envs, self.diagnostic_names.len()])?;
        let engine = guard.as_mut().expect("checked open");
        let s = slice_mut(&mut a, "out")?;
        let r = call_detached(py, move || engine.diagnostics(s));
        self.watch(py, r)
    }

    /// Every env's physics state and held inputs into `out` (float64 (N,
    /// len(model_state_names))): X, Y, ψ, Vy, r, Vx, δ and the actuator lag factor.
    fn model_states(&self, py: Python<'_>, out: &Bound<'_, PyAny>) -> PyResult<()> {
        let mut guard = self.lock()?;
        let mut a = readwrite::<f64>(out, "out", &[self.num_envs, self.model_state_names.len()])?;
        let engine = guard.as_mut().expect("checked open");
        let s = slice_mut(&mut a, "out")?;
        let r = call_detached(py, move || engine.model_states(s));
        self.watch(py, r)
    }

    /// Steps taken in each env's current episode into `out` (uint32 (N,)).
    fn episode_steps(&self, out: &Bound<'_, PyAny>) -> PyResult<()> {
        let guard = self.lock()?;
        let mut a = readwrite::<u32>(out, "out", &[self.num_envs])?;
        slice_mut(&mut a, "out")?.copy_from_slice(guard.as_ref().expect("checked open").episode_steps());
        Ok(())
    }

    /// A top-down picture of env `index` (uint8 (height, width, 3)): road, lane edges,
    /// dashed centreline, the vehicle at its heading with its front wheels steered, and
    /// `path` (float64 (K, 2) recent CG positions, m, oldest first; None: no path). The
    /// view is `view_m` wide and follows the vehicle.
    #[pyo3(signature = (index, path=None, width=400, height=400, view_m=60.0))]
    fn render<'py>(
        &self,
        py: Python<'py>,
        index: i64,
        path: Option<&Bound<'py, PyAny>>,
        width: u32,
        height: u32,
        view_m: f64,
    ) -> PyResult<Bound<'py, numpy::PyArray3<u8>>> {
        let guard = self.lock()?;
        let engine = guard.as_ref().expect("checked open");
        let opts = carpool_env::render::RenderOptions { width_px: width, height_px: height, view_m };
        crate::render::render_env(py, engine, index, path, opts)
    }

    /// Env `index`'s pose: `(x_m, y_m, yaw_rad, steer_rad, vx_mps, road_index, s_m,
    /// episode_step)` (for recording its path).
    fn vehicle_pose(&self, index: i64) -> PyResult<(f64, f64, f64, f64, f64, u32, f64, u32)> {
        let guard = self.lock()?;
        crate::render::pose(guard.as_ref().expect("checked open"), index)
    }

    /// Output gain of each observation component (1/scale when the task normalizes
    /// observations, else 1): SI value = observation / gain.
    #[getter]
    fn obs_gain(&self) -> PyResult<Vec<f64>> {
        let task = self.task_handle()?;
        let layout = task.layout();
        let norm = task.config().observation.normalize;
        Ok(layout.scale.iter().map(|s| if norm { 1.0 / s } else { 1.0 }).collect())
    }

    /// Drops the engine and its thread pool; later calls raise `ClosedError`.
    fn close(&self) -> PyResult<()> {
        match self.engine.try_lock() {
            Ok(mut g) => {
                *g = None;
                Ok(())
            }
            Err(TryLockError::Poisoned(p)) => {
                *p.into_inner() = None;
                Ok(())
            }
            Err(TryLockError::WouldBlock) => {
                Err(PyRuntimeError::new_err("cannot close the engine while another thread is inside a call on it"))
            }
        }
    }

    /// Whether `close()` was called.
    #[getter]
    fn closed(&self) -> bool {
        match self.engine.try_lock() {
            Ok(g) => g.is_none(),
            Err(_) => false,
        }
    }

    /// The resolved task configuration as TOML text.
    fn config_toml(&self) -> String {
        self.config_toml.clone()
    }

    /// Panics inside the boundary while holding the engine (tests: the panic becomes
    /// `InternalError`, and the engine is refused afterwards).
    fn _panic_for_tests(&self, py: Python<'_>) -> PyResult<()> {
        let _guard = self.lock()?;
        let r = call_detached(py, || -> Result<(), CoreError> { panic!("deliberate panic for tests") });
        self.watch(py, r)
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.num_envs
    }
    #[getter]
    fn num_threads(&self) -> usize {
        self.num_threads
    }
    /// "next_step", "same_step" or "disabled".
    #[getter]
    fn autoreset(&self) -> &'static str {
        self.autoreset.name()
    }
    #[getter]
    fn env_index_offset(&self) -> u64 {
        self.env_index_offset
    }
    /// The SIMD level of the kernels.
    #[getter]
    fn simd_level(&self) -> String {
        self.simd.clone()
    }
    /// Environment id from the config.
    #[getter]
    fn id(&self) -> String {
        self.spec.id.clone()
    }
    #[getter]
    fn obs_names(&self) -> Vec<String> {
        self.spec.obs_names.clone()
    }
    #[getter]
    fn obs_low(&self) -> Vec<f32> {
        self.spec.obs_low.clone()
    }
    #[getter]
    fn obs_high(&self) -> Vec<f32> {
        self.spec.obs_high.clone()
    }
    #[getter]
    fn action_names(&self) -> Vec<String> {
        self.spec.action_names.clone()
    }
    #[getter]
    fn action_low(&self) -> Vec<f32> {
        self.spec.action_low.clone()
    }
    #[getter]
    fn action_high(&self) -> Vec<f32> {
        self.spec.action_high.clone()
    }
    #[getter]
    fn reward_terms(&self) -> Vec<String> {
        self.spec.reward_terms.clone()
    }
    #[getter]
    fn param_names(&self) -> Vec<&'static str> {
        self.param_names.clone()
    }
    #[getter]
    fn diagnostic_names(&self) -> Vec<&'static str> {
        self.diagnostic_names.clone()
    }
    #[getter]
    fn model_state_names(&self) -> Vec<&'static str> {
        self.model_state_names.clone()
    }
    /// The evaluation split the config was resolved to (None: the task as written).
    #[getter]
    fn split(&self) -> Option<String> {
        self.split.clone()
    }
    /// The task's evaluation splits: `[(name, description, eval_seed), ...]`.
    #[getter]
    fn splits(&self) -> Vec<(String, String, u64)> {
        self.splits.clone()
    }
    #[getter]
    fn max_episode_steps(&self) -> u32 {
        self.spec.max_episode_steps
    }
    /// Control period, s.
    #[getter]
    fn dt_s(&self) -> f64 {
        self.spec.dt_s
    }
    fn __repr__(&self) -> String {
        format!(
            "BatchEngine(num_envs={}, num_threads={}, autoreset={:?}, id={:?})",
            self.num_envs,
            self.num_threads,
            self.autoreset.name(),
            self.spec.id
        )
    }
}

/// Status bits of the lane-keeping task.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<BatchEngine>()?;
    use carpool_env::lane_keeping::observation as o;
    m.add("STATUS_OFF_LANE", o::STATUS_OFF_LANE)?;
    m.add("STATUS_NUMERICAL_FAILURE", o::STATUS_NUMERICAL_FAILURE)?;
    m.add("STATUS_ROAD_END", o::STATUS_ROAD_END)?;
    m.add("PARAM_NAMES", carpool_env::lane_keeping::PARAM_NAMES.to_vec())?;
    m.add("DIAGNOSTIC_NAMES", carpool_env::lane_keeping::DIAGNOSTIC_NAMES.to_vec())?;
    let tasks: Vec<(&str, &str)> = carpool_env::tasks::BUILTIN_TASKS.iter().map(|t| (t.id, t.file)).collect();
    m.add("BUILTIN_TASKS", tasks)?;
    m.add("REQUIRED_SPLITS", carpool_env::splits::REQUIRED_SPLITS.to_vec())?;
    Ok(())
}
