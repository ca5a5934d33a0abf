//! `carpool._core.BatchEngine`: the batch engine of `carpool-batch` over the
//! lane-keeping task, stepping into numpy arrays the caller owns.
//!
//! Conversion only. Every array is checked here (dtype, shape, C order, writeable,
//! no overlap with another argument) with the GIL held; the engine then runs with
//! the GIL released and writes straight into the arrays' memory (no copy).
//!
//! The engine lives behind a `Mutex` in a frozen pyclass: a second Python thread
//! calling into the same engine while one call is running gets a clear
//! `StateError` at once (never a deadlock), and the spec getters never block.

use std::sync::{Arc, Mutex, TryLockError};

use carpool_batch::{
    AutoresetMode, Engine, EngineConfig, JobOutputs, SharedEngine, SpinBudget, Stepper, check_step_actions,
};
use carpool_env::config::NonFiniteAction;
use carpool_env::{BlockTask, EnvSpec, LaneKeeping};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyInt};

use crate::actions::actions_f32;
use crate::args::*;
use crate::errors::{CoreError, ErrorKind, call_detached};
use crate::step_outputs::{CallerArrays, KeptOutputs, OutputArrays, OutputSlices, Wanted};
use crate::task_config::{build_config, describe, resolve_config};

// ---------------------------------------------------------------------------
// The engine.

/// N lane-keeping envs stepped in parallel into caller-provided numpy arrays.
#[pyclass(name = "BatchEngine", module = "carpool._core", frozen)]
pub struct BatchEngine {
    engine: SharedEngine<LaneKeeping>,
    /// The stepping thread of asynchronous steps, started by the first `submit_step`.
    stepper: Mutex<Option<Arc<Stepper>>>,
    /// The arrays `step_outputs(copy=False)` hands out at every step (made at its first).
    kept: Mutex<Option<KeptOutputs>>,
    spec: EnvSpec,
    param_names: Vec<&'static str>,
    diagnostic_names: Vec<&'static str>,
    model_state_names: Vec<&'static str>,
    next_input_names: Vec<&'static str>,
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
    spin: SpinBudget,
    /// What a non-finite action does (the engine's policy, read here without its lock).
    non_finite: NonFiniteAction,
    /// Set when a panic was caught here at the boundary, outside the engine's own
    /// parallel work: what it interrupted is unknown, so the engine is refused for good.
    /// (A panic inside the engine's parallel work poisons the engine itself, which a
    /// reset of every env clears; see `carpool_batch::engine`.)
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
                return Err(ErrorKind::State.err(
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

    /// Marks the engine broken when `r` is an `InternalError` that the engine did not
    /// report itself: a panic caught at the boundary. (An engine that caught a panic in
    /// its parallel work has poisoned itself, and says how to recover.)
    /// One of the per-env queries (`N × width` float64 rows into `out`), with the GIL
    /// released: the one way the query methods reach the engine.
    fn env_rows<F>(&self, py: Python<'_>, out: &Bound<'_, PyAny>, width: usize, query: F) -> PyResult<()>
    where
        F: FnOnce(&Engine<LaneKeeping>, &mut [f64]) -> Result<(), carpool_batch::BatchError> + Send,
    {
        let mut guard = self.lock()?;
        let mut a = readwrite::<f64>(out, "out", &[self.num_envs, width])?;
        let engine = guard.as_mut().expect("checked open");
        let s = slice_mut(&mut a, "out")?;
        let r = call_detached(py, move || query(engine, s));
        self.watch(py, guard.as_ref(), r)
    }

    fn watch<T>(&self, py: Python<'_>, engine: Option<&Engine<LaneKeeping>>, r: PyResult<T>) -> PyResult<T> {
        if let Err(e) = &r
            && ErrorKind::Internal.type_object(py).is_ok_and(|t| e.is_instance(py, t))
            && !engine.is_some_and(Engine::is_poisoned)
        {
            self.broken.store(true, std::sync::atomic::Ordering::Relaxed);
        }
        r
    }

    /// The envs `[first_env, first_env + env_count)` (default: to the last env), checked
    /// to lie in the engine (the engine checks their alignment).
    fn env_range(&self, first_env: usize, env_count: Option<usize>) -> PyResult<std::ops::Range<usize>> {
        let n = self.num_envs;
        let count = env_count.unwrap_or(n.saturating_sub(first_env));
        match first_env.checked_add(count) {
            Some(end) if count > 0 && end <= n => Ok(first_env..end),
            _ => Err(CoreError::Input(format!(
                "envs [{first_env}, {first_env} + {count}) are not a non-empty range of this engine's {n} envs"
            ))
            .into()),
        }
    }

    /// The stepping thread, if started (cloned out of its lock).
    fn stepper(&self) -> Option<Arc<Stepper>> {
        self.stepper.lock().unwrap_or_else(|p| p.into_inner()).clone()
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
    /// autoreset="next_step", env_index_offset=0, toml=None, split=None, spin_us=None)`.
    ///
    /// `config`: None (the default lane-keeping task), a built-in task id
    /// (`"carpool/LaneKeepingHard-v0"`), a path to a task TOML file, or a dict of config
    /// keys; `toml`: TOML text instead. `split`: one of the task's evaluation splits
    /// (`"train"`, `"nominal"`, `"extreme"`); None: the task as written. `overrides`: a
    /// dict of config keys (dotted paths such as `"reward.lateral"`, or nested dicts)
    /// set on top (of the split). Unknown keys are `ConfigError`s naming the key.
    /// `spin_us`: the pool's spin budgets, µs (None: the defaults; a number: both sides;
    /// `(helper_us, caller_us)`).
    #[new]
    #[pyo3(signature = (num_envs, config=None, overrides=None, num_threads=None, autoreset="next_step", env_index_offset=0, toml=None, split=None, spin_us=None))]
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
        spin_us: Option<&Bound<'_, PyAny>>,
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
        let spin = spin_budget(spin_us)?;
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
            ec.spin = spin;
            Ok((Engine::new(task, &ec)?, config_toml, splits))
        })?;
        Ok(Self {
            spec: engine.spec().clone(),
            param_names: engine.task().param_names().to_vec(),
            diagnostic_names: engine.task().diagnostic_names().to_vec(),
            model_state_names: engine.task().model_state_names().to_vec(),
            next_input_names: engine.task().next_input_names().to_vec(),
            num_threads: engine.num_threads(),
            simd: format!("{:?}", engine.simd_level()),
            non_finite: engine.non_finite_policy(),
            engine: Arc::new(Mutex::new(Some(engine))),
            stepper: Mutex::new(None),
            kept: Mutex::new(None),
            config_toml,
            split,
            splits,
            num_envs: n,
            autoreset: mode,
            env_index_offset,
            spin,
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
        let args = ResetArgs::parse(n, seed, seeds, mask)?;
        let mut obs = readwrite::<f32>(obs_out, "obs_out", &self.obs_shape())?;
        let engine = guard.as_mut().expect("checked open");
        let obs = slice_mut(&mut obs, "obs_out")?;
        let mask = args.mask()?;
        let seeds = args.seeds();
        let r = call_detached(py, move || engine.reset(seeds, mask, obs));
        self.watch(py, guard.as_ref(), r)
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
        // Lock first: a second thread learns that the engine is busy before its
        // arrays are checked (their borrows could collide with the running call's).
        let mut guard = self.lock()?;
        let actions = readonly::<f32>(actions, "actions", &[n, self.spec.action_dim()])?;
        let mut arrays = CallerArrays::new(
            n,
            self.spec.obs_dim(),
            self.spec.n_terms(),
            obs_out,
            reward_out,
            terminated_out,
            truncated_out,
            terms_out,
            status_out,
            final_obs_out,
        )?;
        let actions =
            actions.as_slice().map_err(|_| PyErr::from(CoreError::Input("`actions` must be C-contiguous".into())))?;
        let out = arrays.buffers()?;
        let engine = guard.as_mut().expect("checked open");
        let r = call_detached(py, move || engine.step(actions, out));
        self.watch(py, guard.as_ref(), r)
    }

    /// Steps every env with `actions` (float32 (N, action_dim); float64 and sequences
    /// are converted; finite unless the task's `action.non_finite` is "zero") and returns
    /// `(obs, reward, terminated, truncated, terms | None, status | None, final_obs |
    /// None)`: `terms` (float32 (N, n_terms)) and `status` (uint8 (N,)) when asked for,
    /// `final_obs` (float32 (N, obs_dim), rows of envs that ended) in same_step mode.
    /// `copy=True`: new arrays. `copy=False`: the same arrays at every call, overwritten
    /// by the next step. `VectorEnv.step`'s one call into Rust.
    #[pyo3(signature = (actions, copy=true, terms=false, status=false))]
    fn step_outputs<'py>(
        &self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
        copy: bool,
        terms: bool,
        status: bool,
    ) -> PyResult<Bound<'py, pyo3::types::PyTuple>> {
        let n = self.num_envs;
        let (od, nt) = (self.spec.obs_dim(), self.spec.n_terms());
        let mut guard = self.lock()?;
        let a = actions_f32(actions, "actions", &[n, self.spec.action_dim()])?;
        let a = a.as_slice().map_err(|_| CoreError::Input("`actions` must be C-contiguous".into()))?;
        let want = Wanted { terms, status, final_obs: self.autoreset == AutoresetMode::SameStep };
        // The kept arrays are this call's alone: the engine's lock is held.
        let mut kept = self.kept.lock().unwrap_or_else(|p| p.into_inner());
        let arrays = if copy {
            OutputArrays::new(py, n, od, nt, want)
        } else {
            match kept.as_ref().filter(|k| k.fits(n, want)) {
                Some(k) => k.bind(py),
                None => {
                    let made = OutputArrays::new(py, n, od, nt, want);
                    *kept = Some(made.keep());
                    made
                }
            }
        };
        // SAFETY: new arrays, or the kept ones under the engine's lock.
        let out = unsafe { arrays.buffers() };
        let engine = guard.as_mut().expect("checked open");
        let r = call_detached(py, move || engine.step(a, out));
        self.watch(py, guard.as_ref(), r)?;
        arrays.into_tuple()
    }

    /// Makes `step_outputs(copy=False)` write into these arrays (and hand them out) at
    /// every step: obs float32 (N, obs_dim), reward float32 (N,), terminated and
    /// truncated bool (N,), and the optional terms (N, n_terms), status uint8 (N,) and
    /// final_obs (N, obs_dim; same_step mode). Checked here once. What lets
    /// `VectorEnv(copy=False)` keep one observation buffer for its resets and steps.
    #[pyo3(signature = (obs, reward, terminated, truncated, terms=None, status=None, final_obs=None))]
    fn keep_outputs(
        &self,
        obs: &Bound<'_, PyAny>,
        reward: &Bound<'_, PyAny>,
        terminated: &Bound<'_, PyAny>,
        truncated: &Bound<'_, PyAny>,
        terms: Option<&Bound<'_, PyAny>>,
        status: Option<&Bound<'_, PyAny>>,
        final_obs: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<()> {
        let _guard = self.lock()?;
        let kept = KeptOutputs::from_caller(
            self.num_envs,
            self.spec.obs_dim(),
            self.spec.n_terms(),
            obs,
            reward,
            terminated,
            truncated,
            terms,
            status,
            final_obs,
        )?;
        *self.kept.lock().unwrap_or_else(|p| p.into_inner()) = Some(kept);
        Ok(())
    }

    /// The single env's step (an engine of one env): `action` float32 (action_dim,)
    /// (float64 and sequences converted) → `(obs float32 (obs_dim,), reward float,
    /// terminated bool, truncated bool, terms float32 (n_terms,) | None, status int |
    /// None)`, `terms`/`status` when asked for. `LaneKeepingEnv.step`'s one call into Rust.
    #[pyo3(signature = (action, terms=false, status=false))]
    fn step_single<'py>(
        &self,
        py: Python<'py>,
        action: &Bound<'py, PyAny>,
        terms: bool,
        status: bool,
    ) -> PyResult<Bound<'py, pyo3::types::PyTuple>> {
        if self.num_envs != 1 {
            return Err(CoreError::Input(format!(
                "step_single steps an engine of one env; this one has {}",
                self.num_envs
            ))
            .into());
        }
        let (od, nt) = (self.spec.obs_dim(), self.spec.n_terms());
        let mut guard = self.lock()?;
        let a = actions_f32(action, "action", &[self.spec.action_dim()])?;
        let a = a.as_slice().map_err(|_| CoreError::Input("`action` must be C-contiguous".into()))?;
        let obs = unsafe { numpy::PyArray1::<f32>::new(py, [od], false) };
        let (mut reward, mut terminated, mut truncated) = ([0.0f32], [false], [false]);
        let mut terms_row = vec![0.0f32; if terms { nt } else { 0 }];
        let mut status_bits = [0u8];
        // A same_step engine wants the final observation's buffer (the single env's is
        // disabled: never ends an episode by itself).
        let mut fin = vec![0.0f32; if self.autoreset == AutoresetMode::SameStep { od } else { 0 }];
        {
            // SAFETY: a new array, not yet handed out.
            let obs_slice = unsafe { numpy::PyArrayMethods::as_slice_mut(&obs) }.expect("contiguous");
            let out = carpool_batch::StepBuffers {
                obs: obs_slice,
                reward: &mut reward,
                terminated: &mut terminated,
                truncated: &mut truncated,
                terms: terms.then_some(&mut terms_row[..]),
                status: status.then_some(&mut status_bits[..]),
                final_obs: (!fin.is_empty()).then_some(&mut fin[..]),
            };
            let engine = guard.as_mut().expect("checked open");
            let r = call_detached(py, move || engine.step(a, out));
            self.watch(py, guard.as_ref(), r)?;
        }
        let terms_out =
            if terms { numpy::PyArray1::from_slice(py, &terms_row).into_any() } else { py.None().into_bound(py) };
        let status_out = if status { status_bits[0].into_pyobject(py)?.into_any() } else { py.None().into_bound(py) };
        pyo3::types::PyTuple::new(
            py,
            [
                obs.into_any(),
                reward[0].into_pyobject(py)?.into_any(),
                pyo3::types::PyBool::new(py, terminated[0]).to_owned().into_any(),
                pyo3::types::PyBool::new(py, truncated[0]).to_owned().into_any(),
                terms_out,
                status_out,
            ],
        )
    }

    /// Per env, whether the next step resets it instead of stepping it (its episode
    /// ended in the last step; next_step autoreset) into `out` (bool (N,)).
    fn will_reset(&self, out: &Bound<'_, PyAny>) -> PyResult<()> {
        let guard = self.lock()?;
        let mut a = readwrite::<bool>(out, "out", &[self.num_envs])?;
        slice_mut(&mut a, "out")?.copy_from_slice(guard.as_ref().expect("checked open").pending_resets());
        Ok(())
    }

    /// Starts a step of the envs `[first_env, first_env + env_count)` (a range that
    /// starts at a multiple of 8 and ends at one or at N) with `actions` (float32
    /// (env_count, action_dim), copied) on the engine's stepping thread, and returns at
    /// once with the step's ticket (for :meth:`collect_step`). The actions are checked
    /// here (shape, range, non-finite under the `error` policy): bad ones raise and
    /// nothing is queued. Steps run in submission order, each on the engine's threads.
    fn submit_step(&self, actions: &Bound<'_, PyAny>, first_env: usize, env_count: usize) -> PyResult<u64> {
        let envs = self.env_range(first_env, Some(env_count))?;
        if self.closed() {
            return Err(CoreError::Closed("the engine is closed".into()).into());
        }
        let ad = self.spec.action_dim();
        let a = readonly::<f32>(actions, "actions", &[envs.len(), ad])?;
        let a = a.as_slice().map_err(|_| PyErr::from(CoreError::Input("`actions` must be C-contiguous".into())))?;
        check_step_actions(self.num_envs, ad, self.non_finite, envs.clone(), a).map_err(CoreError::Batch)?;
        let mut stepper = self.stepper.lock().unwrap_or_else(|p| p.into_inner());
        if stepper.is_none() {
            let same_step = self.autoreset == AutoresetMode::SameStep;
            let started = Stepper::start(self.engine.clone(), self.spec.obs_dim(), self.spec.n_terms(), same_step)
                .map_err(CoreError::Batch)?;
            *stepper = Some(Arc::new(started));
        }
        Ok(stepper.as_ref().expect("started above").submit(envs, a))
    }

    /// Waits (GIL released) for the step of `ticket` and writes its outputs, as
    /// :meth:`step` writes them but with one row per env of the step: obs (float32
    /// (env_count, obs_dim)), rewards, terminated, truncated; when given, reward terms,
    /// status bits and (same_step mode) final observations. A step the engine refused or
    /// that panicked raises its error here. Each ticket is collected once.
    #[pyo3(signature = (ticket, obs_out, reward_out, terminated_out, truncated_out, terms_out=None, status_out=None, final_obs_out=None))]
    fn collect_step(
        &self,
        py: Python<'_>,
        ticket: u64,
        obs_out: &Bound<'_, PyAny>,
        reward_out: &Bound<'_, PyAny>,
        terminated_out: &Bound<'_, PyAny>,
        truncated_out: &Bound<'_, PyAny>,
        terms_out: Option<&Bound<'_, PyAny>>,
        status_out: Option<&Bound<'_, PyAny>>,
        final_obs_out: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<()> {
        // The stepper is cloned out of its lock before the wait: another thread's
        // submit must not block on the lock (holding the GIL) while this one waits.
        let Some(stepper) = self.stepper() else {
            return Err(ErrorKind::State.err("collect_step: no step was submitted on this engine"));
        };
        let out: JobOutputs = call_detached(py, {
            let stepper = stepper.clone();
            move || stepper.collect(ticket)
        })?;
        let copied = (|| -> PyResult<()> {
            let n = out.reward.len();
            let mut arrays = CallerArrays::new(
                n,
                self.spec.obs_dim(),
                self.spec.n_terms(),
                obs_out,
                reward_out,
                terminated_out,
                truncated_out,
                terms_out,
                status_out,
                final_obs_out,
            )?;
            arrays.copy_from(&OutputSlices {
                obs: &out.obs,
                reward: &out.reward,
                terminated: &out.terminated,
                truncated: &out.truncated,
                terms: &out.terms,
                status: &out.status,
                final_obs: out.final_obs.as_deref(),
            })
        })();
        // The job's buffers serve the next job (no allocation per step once warm).
        stepper.recycle(out);
        copied
    }

    /// Waits (GIL released) until no submitted step is queued or running; their outputs
    /// wait for :meth:`collect_step`. With `discard`, drops those outputs too.
    #[pyo3(signature = (discard=false))]
    fn wait_steps(&self, py: Python<'_>, discard: bool) {
        if let Some(stepper) = self.stepper() {
            py.detach(|| stepper.wait_idle());
            if discard {
                stepper.discard_done();
            }
        }
    }

    /// Every env's current physical parameters into `out` (float64 (N, len(param_names))).
    fn params(&self, py: Python<'_>, out: &Bound<'_, PyAny>) -> PyResult<()> {
        self.env_rows(py, out, self.param_names.len(), |engine, s| engine.params(s))
    }

    /// Every env's diagnostics of its current state into `out` (float64 (N,
    /// len(diagnostic_names))): lateral acceleration, axle grip use, sideslip.
    fn diagnostics(&self, py: Python<'_>, out: &Bound<'_, PyAny>) -> PyResult<()> {
        self.env_rows(py, out, self.diagnostic_names.len(), |engine, s| engine.diagnostics(s))
    }

    /// Every env's physics state and held inputs into `out` (float64 (N,
    /// len(model_state_names))): X, Y, ψ, Vy, r, Vx, δ and the actuator lag factor.
    fn model_states(&self, py: Python<'_>, out: &Bound<'_, PyAny>) -> PyResult<()> {
        self.env_rows(py, out, self.model_state_names.len(), |engine, s| engine.model_states(s))
    }

    /// The model inputs every env's next step would hold for `actions` (float32 (N,
    /// action_dim), finite) into `out` (float64 (N, len(next_input_names))): Vx [m/s], the
    /// road-wheel angle δ [rad] after the actuator (scale, rate limit, lag) and
    /// ∂δ/∂action[0]. Changes nothing.
    fn next_inputs(&self, py: Python<'_>, actions: &Bound<'_, PyAny>, out: &Bound<'_, PyAny>) -> PyResult<()> {
        let actions = readonly::<f32>(actions, "actions", &[self.num_envs, self.spec.action_dim()])?;
        let actions =
            actions.as_slice().map_err(|_| PyErr::from(CoreError::Input("`actions` must be C-contiguous".into())))?;
        self.env_rows(py, out, self.next_input_names.len(), move |engine, s| engine.next_inputs(actions, s))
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
    fn obs_gain(&self) -> Vec<f64> {
        self.spec.obs_gain.clone()
    }

    /// Drops the engine and its thread pool; later calls raise `ClosedError`.
    fn close(&self, py: Python<'_>) -> PyResult<()> {
        // The stepping thread first: it finishes the steps in flight, then ends.
        let stepper = self.stepper.lock().unwrap_or_else(|p| p.into_inner()).take();
        if let Some(s) = stepper {
            py.detach(move || s.shutdown());
        }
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
                Err(ErrorKind::State.err("cannot close the engine while another thread is inside a call on it"))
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
        let guard = self.lock()?;
        let r = call_detached(py, || -> Result<(), CoreError> { panic!("deliberate panic for tests") });
        self.watch(py, guard.as_ref(), r)
    }

    /// Panics inside the engine's parallel work, in the shard of env `env` (tests: the
    /// engine poisons itself, later steps raise `InternalError` until every env has been
    /// reset).
    fn _panic_in_shard_for_tests(&self, py: Python<'_>, env: usize) -> PyResult<()> {
        let mut guard = self.lock()?;
        let engine = guard.as_mut().expect("checked open");
        let r = call_detached(py, move || engine.panic_in_shard_for_tests(env));
        self.watch(py, guard.as_ref(), r)
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.num_envs
    }
    #[getter]
    fn num_threads(&self) -> usize {
        self.num_threads
    }
    /// The spin budgets, `(helper_us, caller_us)`.
    #[getter]
    fn spin_us(&self) -> (u32, u32) {
        (self.spin.helper_us, self.spin.caller_us)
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

    /// Columns of `next_inputs`.
    #[getter]
    fn next_input_names(&self) -> Vec<&'static str> {
        self.next_input_names.clone()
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
    m.add("MAX_EPISODE_STEPS", carpool_env::limits::MAX_EPISODE_STEPS)?;
    m.add_function(wrap_pyfunction!(crate::task_config::resolve_task_config, m)?)?;
    m.add("REQUIRED_SPLITS", carpool_env::splits::REQUIRED_SPLITS.to_vec())?;
    Ok(())
}
