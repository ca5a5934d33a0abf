//! `carpool._core.ShmClient`: the Rust shared-memory client (`carpool_shm::Client`) as a
//! carpool engine, so that `carpool.shm.connect` gives a `carpool.VectorEnv` whose envs
//! live in a `carpool serve` process.
//!
//! It has the members of the in-process `BatchEngine` that `VectorEnv` uses (the
//! `carpool.engine.Engine` interface: reset, step, step_outputs, the asynchronous
//! submit/collect of ranges, params, the spec), each a thin conversion around one client
//! call made with the GIL released. With `copy=False`, `step_outputs` returns read-only
//! numpy views on the reply sample in the shared-memory segment (no copy), valid until the
//! client's next request; they keep this object alive, not the sample.
//!
//! The client is behind a `Mutex`: a second Python thread calling while one call waits
//! gets a clear `StateError` at once.

use std::sync::{Mutex, MutexGuard, TryLockError};
use std::time::Duration;

use carpool_shm::protocol::{Command, RequestHeader};
use carpool_shm::{Client, ConnectOptions, ServerInfo, ShmError, StepView};
use numpy::PyArray;
use numpy::ndarray::{ArrayView1, ArrayView2};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyTuple};

use crate::actions::actions_f32;
use crate::args::{ResetArgs, readwrite, slice_mut};
use crate::errors::{CoreError, ErrorKind, call_detached};
use crate::step_outputs::{CallerArrays, OutputArrays, OutputSlices, Wanted};

/// Read-only views on one reply sample's step outputs, made once per sample address.
struct Views {
    /// Payload address and rows they view.
    key: (usize, usize),
    arrays: Py<PyTuple>,
}

struct State {
    client: Option<Client>,
    views: Vec<Views>,
}

/// A connection to a `carpool serve` server (see the module docs).
#[pyclass(name = "ShmClient", module = "carpool._core", frozen)]
pub struct ShmClient {
    state: Mutex<State>,
    info: ServerInfo,
    info_json: String,
    service: String,
    session: u64,
}

impl std::fmt::Debug for ShmClient {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ShmClient").field("service", &self.service).finish_non_exhaustive()
    }
}

/// A duration from seconds given by Python, checked.
fn seconds(v: f64, what: &str) -> PyResult<Duration> {
    if (0.0..1e9).contains(&v) {
        Ok(Duration::from_secs_f64(v))
    } else {
        Err(CoreError::Config(format!("`{what}` must be a finite number of seconds >= 0, got {v}")).into())
    }
}

impl ShmClient {
    fn lock(&self) -> PyResult<MutexGuard<'_, State>> {
        let guard = match self.state.try_lock() {
            Ok(g) => g,
            Err(TryLockError::WouldBlock) => {
                return Err(ErrorKind::State.err(
                    "the shared-memory client is busy: another thread is inside a call on it; a client must \
                     not be used from two threads at once",
                ));
            }
            Err(TryLockError::Poisoned(p)) => p.into_inner(),
        };
        if guard.client.is_none() {
            return Err(CoreError::Shm(ShmError::Closed { service: self.service.clone() }).into());
        }
        Ok(guard)
    }

    fn od(&self) -> usize {
        self.info.obs_dim()
    }

    fn final_obs(&self) -> bool {
        self.info.has_final_obs()
    }
}

/// The step outputs of `v` as read-only numpy views on the sample (base: `owner`).
fn view_tuple<'py>(owner: &Bound<'py, ShmClient>, v: &StepView<'_>, od: usize, nt: usize) -> PyResult<Py<PyTuple>> {
    let py = owner.py();
    let n = v.reward.len();
    let base = || owner.clone().into_any();
    // SAFETY: the slices point into the mapped reply sample, alive while the client is
    // connected (the views keep the client object alive; the protocol's contract is that
    // they are valid until its next request); they are marked read-only below.
    let arrays: Vec<Bound<'py, PyAny>> = unsafe {
        let mut a: Vec<Bound<'py, PyAny>> = vec![
            PyArray::borrow_from_array(&ArrayView2::from_shape_ptr((n, od), v.obs.as_ptr()), base()).into_any(),
            PyArray::borrow_from_array(&ArrayView1::from_shape_ptr(n, v.reward.as_ptr()), base()).into_any(),
            PyArray::borrow_from_array(&ArrayView1::from_shape_ptr(n, v.terminated.as_ptr()), base()).into_any(),
            PyArray::borrow_from_array(&ArrayView1::from_shape_ptr(n, v.truncated.as_ptr()), base()).into_any(),
            PyArray::borrow_from_array(&ArrayView2::from_shape_ptr((n, nt), v.terms.as_ptr()), base()).into_any(),
            PyArray::borrow_from_array(&ArrayView1::from_shape_ptr(n, v.status.as_ptr()), base()).into_any(),
        ];
        a.push(match v.final_obs {
            Some(f) => PyArray::borrow_from_array(&ArrayView2::from_shape_ptr((n, od), f.as_ptr()), base()).into_any(),
            None => py.None().into_bound(py),
        });
        a
    };
    for a in &arrays {
        if !a.is_none() {
            a.getattr("flags")?.setattr("writeable", false)?;
        }
    }
    Ok(PyTuple::new(py, arrays)?.unbind())
}

#[pymethods]
impl ShmClient {
    /// `ShmClient(service, timeout_s=10.0, reply_timeout_s=None, poll_s=0.05, spin_us=0.0)`:
    /// connects to the `carpool serve` server on `service` (waits up to `timeout_s` for
    /// it to appear; `NoServerError` after). `reply_timeout_s`: how long one request
    /// waits for its reply (default max(timeout_s, 30)); a server that dies is reported
    /// within `poll_s`. `spin_us`: poll for a reply this long before blocking.
    #[new]
    #[pyo3(signature = (service, timeout_s=10.0, reply_timeout_s=None, poll_s=0.05, spin_us=0.0))]
    fn new(
        py: Python<'_>,
        service: String,
        timeout_s: f64,
        reply_timeout_s: Option<f64>,
        poll_s: f64,
        spin_us: f64,
    ) -> PyResult<Self> {
        let opts = ConnectOptions {
            connect_timeout: seconds(timeout_s, "timeout_s")?,
            reply_timeout: seconds(reply_timeout_s.unwrap_or(timeout_s.max(30.0)), "reply_timeout_s")?,
            poll_slice: seconds(poll_s, "poll_s")?.max(Duration::from_millis(1)),
            spin: seconds(spin_us * 1e-6, "spin_us")?,
        };
        let name = service.clone();
        let client = call_detached(py, move || Client::connect(&name, opts))?;
        let info = client.info().clone();
        let info_json = serde_json::to_string(&info).map_err(|e| CoreError::Input(format!("spec to JSON: {e}")))?;
        Ok(Self {
            session: client.session(),
            state: Mutex::new(State { client: Some(client), views: Vec::new() }),
            info,
            info_json,
            service,
        })
    }

    /// Resets the envs of `mask` (bool (N,); None: all) and writes their first
    /// observations into their rows of `obs_out` (float32 (N, obs_dim)); seeding as
    /// `BatchEngine.reset` (`seed` int, or `seeds` N ints, or neither: continue).
    #[pyo3(signature = (obs_out, seed=None, seeds=None, mask=None))]
    fn reset(
        &self,
        py: Python<'_>,
        obs_out: &Bound<'_, PyAny>,
        seed: Option<&Bound<'_, PyAny>>,
        seeds: Option<&Bound<'_, PyAny>>,
        mask: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<()> {
        let n = self.info.num_envs;
        let od = self.od();
        let mut guard = self.lock()?;
        let args = ResetArgs::parse(n, seed, seeds, mask)?;
        let mut obs = readwrite::<f32>(obs_out, "obs_out", &[n, od])?;
        let out = slice_mut(&mut obs, "obs_out")?;
        let mask = args.mask()?;
        let seeds = args.seeds();
        let client = guard.client.as_mut().expect("checked open");
        call_detached(py, move || -> Result<(), CoreError> {
            let new = client.reset(seeds, mask)?;
            match mask {
                None => out.copy_from_slice(new),
                Some(m) => {
                    for (i, _) in m.iter().enumerate().filter(|(_, b)| **b) {
                        out[i * od..(i + 1) * od].copy_from_slice(&new[i * od..(i + 1) * od]);
                    }
                }
            }
            Ok(())
        })
    }

    /// Steps every env with `actions` (float32 (N, action_dim)) and copies the outputs
    /// into the arrays given, as `BatchEngine.step`.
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
        let n = self.info.num_envs;
        let mut guard = self.lock()?;
        let a = actions_f32(actions, "actions", &[n, self.info.action_dim()])?;
        let a = a.as_slice().map_err(|_| CoreError::Input("`actions` must be C-contiguous".into()))?;
        let mut arrays = CallerArrays::new(
            n,
            self.od(),
            self.info.n_terms(),
            obs_out,
            reward_out,
            terminated_out,
            truncated_out,
            terms_out,
            status_out,
            final_obs_out,
        )?;
        let client = guard.client.as_mut().expect("checked open");
        let view = call_detached(py, move || client.step(a))?;
        arrays.copy_from(&OutputSlices::from(&view))
    }

    /// Steps every env with `actions` (float32 (N, action_dim); float64 and sequences
    /// are converted): `(obs, reward, terminated, truncated, terms | None, status | None,
    /// final_obs | None)`; `terms`/`status` when asked for, `final_obs` in same_step mode.
    /// `copy=True`: new arrays. `copy=False`: read-only views on the reply in shared
    /// memory, valid until the next call on this client.
    #[pyo3(signature = (actions, copy=true, terms=false, status=false))]
    fn step_outputs<'py>(
        slf: &Bound<'py, Self>,
        actions: &Bound<'py, PyAny>,
        copy: bool,
        terms: bool,
        status: bool,
    ) -> PyResult<Bound<'py, PyTuple>> {
        let py = slf.py();
        let this = slf.get();
        let n = this.info.num_envs;
        let (od, nt) = (this.od(), this.info.n_terms());
        let mut guard = this.lock()?;
        let a = actions_f32(actions, "actions", &[n, this.info.action_dim()])?;
        let a = a.as_slice().map_err(|_| CoreError::Input("`actions` must be C-contiguous".into()))?;
        let state = &mut *guard;
        let client = state.client.as_mut().expect("checked open");
        let view = call_detached(py, move || client.step(a))?;
        if copy {
            let want = Wanted { terms, status, final_obs: this.final_obs() };
            let out = OutputArrays::new(py, n, od, nt, want);
            let mut src = OutputSlices::from(&view);
            if !want.final_obs {
                src.final_obs = None;
            }
            out.fill_from(&src);
            return out.into_tuple();
        }
        let key = (view.obs.as_ptr() as usize, n);
        let cached = match state.views.iter().find(|v| v.key == key) {
            Some(v) => v.arrays.bind(py).clone(),
            None => {
                if state.views.len() >= 8 {
                    state.views.clear();
                }
                let arrays = view_tuple(slf, &view, od, nt)?;
                let t = arrays.bind(py).clone();
                state.views.push(Views { key, arrays });
                t
            }
        };
        let none = || py.None().into_bound(py);
        let item = |i: usize, wanted: bool| -> PyResult<Bound<'py, PyAny>> {
            if wanted { cached.get_item(i) } else { Ok(none()) }
        };
        PyTuple::new(
            py,
            [
                cached.get_item(0)?,
                cached.get_item(1)?,
                cached.get_item(2)?,
                cached.get_item(3)?,
                item(4, terms)?,
                item(5, status)?,
                cached.get_item(6)?,
            ],
        )
    }

    /// Sends the step of envs `[first_env, first_env + env_count)` (a range of whole
    /// blocks of 8 envs, or ending at N) with `actions` (float32 (env_count, action_dim),
    /// checked here by the engine's rule) and returns at once with its ticket, for
    /// :meth:`collect_step`, which takes the tickets in the order they were given.
    fn submit_step(
        &self,
        py: Python<'_>,
        actions: &Bound<'_, PyAny>,
        first_env: usize,
        env_count: usize,
    ) -> PyResult<u64> {
        let mut guard = self.lock()?;
        let a = actions_f32(actions, "actions", &[env_count, self.info.action_dim()])?;
        let a = a.as_slice().map_err(|_| CoreError::Input("`actions` must be C-contiguous".into()))?;
        let client = guard.client.as_mut().expect("checked open");
        call_detached(py, move || client.send_step_envs(first_env, a))
    }

    /// Waits (GIL released) for the step of `ticket` (the oldest not collected) and writes
    /// its outputs (env_count rows) into the arrays given, as `BatchEngine.collect_step`.
    /// A step the server refused raises its error here.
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
        let mut guard = self.lock()?;
        let client = guard.client.as_mut().expect("checked open");
        match client.next_step_envs_seq() {
            Some(t) if t == ticket => {}
            next => {
                return Err(ErrorKind::State.err(format!(
                    "collect_step({ticket}): the steps are collected in the order they were submitted; the next \
                     is {}",
                    next.map_or_else(|| "none (nothing submitted)".to_owned(), |t| t.to_string())
                )));
            }
        }
        let (range, view) = call_detached(py, move || client.recv_step_envs())?;
        let mut arrays = CallerArrays::new(
            range.len(),
            self.od(),
            self.info.n_terms(),
            obs_out,
            reward_out,
            terminated_out,
            truncated_out,
            terms_out,
            status_out,
            final_obs_out,
        )?;
        arrays.copy_from(&OutputSlices::from(&view))
    }

    /// Waits until no submitted step is with the server (their outputs wait for
    /// :meth:`collect_step`); with `discard`, drops every submitted step not collected.
    #[pyo3(signature = (discard=false))]
    fn wait_steps(&self, py: Python<'_>, discard: bool) -> PyResult<()> {
        let mut guard = match self.lock() {
            Ok(g) => g,
            Err(_) if self.closed() => return Ok(()),
            Err(e) => return Err(e),
        };
        let client = guard.client.as_mut().expect("checked open");
        call_detached(py, move || if discard { client.discard_step_envs() } else { client.wait_step_envs() })
    }

    /// Every env's current parameters into `out` (float64 (N, len(param_names))).
    fn params(&self, py: Python<'_>, out: &Bound<'_, PyAny>) -> PyResult<()> {
        let mut guard = self.lock()?;
        let mut a = readwrite::<f64>(out, "out", &[self.info.num_envs, self.info.param_names.len()])?;
        let dst = slice_mut(&mut a, "out")?;
        let client = guard.client.as_mut().expect("checked open");
        let values = call_detached(py, move || client.params())?;
        dst.copy_from_slice(&values);
        Ok(())
    }

    /// Sends any request (`command`, `payload` bytes padded to whole blocks, header
    /// `flags` and any header `fields` by name: session, seq, version, num_envs, seed,
    /// n_values, first_env, env_count) and returns its reply `(header dict, payload
    /// bytes)`; an error reply raises its exception. For tests of the server's checks.
    #[pyo3(signature = (command, payload=None, flags=0, **fields))]
    fn raw_request<'py>(
        &self,
        py: Python<'py>,
        command: u32,
        payload: Option<&[u8]>,
        flags: u32,
        fields: Option<&Bound<'py, PyDict>>,
    ) -> PyResult<(Bound<'py, PyDict>, Bound<'py, PyBytes>)> {
        let mut guard = self.lock()?;
        let client = guard.client.as_mut().expect("checked open");
        let mut h: RequestHeader = client.header(Command::GetSpec, flags);
        h.command = command;
        if let Some(f) = fields {
            for (k, v) in f.iter() {
                let k: String = k.extract()?;
                match k.as_str() {
                    "session" => h.session = v.extract()?,
                    "seq" => h.seq = v.extract()?,
                    "version" => h.version = v.extract()?,
                    "magic" => h.magic = v.extract()?,
                    "num_envs" => h.num_envs = v.extract()?,
                    "seed" => h.seed = v.extract()?,
                    "n_values" => h.n_values = v.extract()?,
                    "first_env" => h.first_env = v.extract()?,
                    "env_count" => h.env_count = v.extract()?,
                    other => {
                        return Err(CoreError::Input(format!("raw_request: unknown header field `{other}`")).into());
                    }
                }
            }
        }
        let payload = payload.unwrap_or(&[]).to_vec();
        let (rh, bytes) = call_detached(py, move || client.raw_request(h, &payload))?;
        let d = PyDict::new(py);
        d.set_item("command", rh.command)?;
        d.set_item("status", rh.status)?;
        d.set_item("seq", rh.seq)?;
        d.set_item("session", rh.session)?;
        d.set_item("num_envs", rh.num_envs)?;
        d.set_item("payload_bytes", rh.payload_bytes)?;
        d.set_item("flags", rh.flags)?;
        d.set_item("first_env", rh.first_env)?;
        d.set_item("env_count", rh.env_count)?;
        Ok((d, PyBytes::new(py, &bytes)))
    }

    /// The resolved task configuration as TOML text (the server's).
    fn config_toml(&self) -> String {
        self.info.config_toml.clone()
    }

    /// Ends the session (the server goes on serving the next client) and drops the
    /// connection; idempotent. Steps submitted and not collected are dropped. Views
    /// returned with `copy=False` must not be read afterwards.
    fn close(&self, py: Python<'_>) -> PyResult<()> {
        let mut guard = match self.state.lock() {
            Ok(g) => g,
            Err(p) => p.into_inner(),
        };
        guard.views.clear();
        let Some(mut client) = guard.client.take() else { return Ok(()) };
        // A server that is gone cannot answer: the close is not waited for then.
        let _ = call_detached(py, move || {
            let r = client.close();
            drop(client);
            r
        });
        Ok(())
    }

    /// Whether :meth:`close` was called.
    #[getter]
    fn closed(&self) -> bool {
        match self.state.try_lock() {
            Ok(g) => g.client.is_none(),
            Err(TryLockError::Poisoned(p)) => p.into_inner().client.is_none(),
            Err(TryLockError::WouldBlock) => false,
        }
    }

    /// Whether the server process is alive (its iceoryx2 node is).
    fn server_alive(&self) -> bool {
        self.info.node_id().is_some_and(carpool_shm::client::node_alive)
    }

    /// Replies received and dropped (of another session, or another request).
    #[getter]
    fn dropped_replies(&self) -> PyResult<u64> {
        Ok(self.lock()?.client.as_ref().expect("checked open").dropped_replies())
    }

    /// The server's spec (its get-spec reply) as a dict.
    #[getter]
    fn info<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        py.import("json")?.call_method1("loads", (&self.info_json,))
    }

    /// The step reply's layout (byte offsets) as a dict (`info["layout"]`).
    #[getter]
    fn layout<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.info(py)?.get_item("layout")
    }

    #[getter]
    fn service(&self) -> String {
        self.service.clone()
    }
    /// This connection's session id (nonzero, random); every request carries it.
    #[getter]
    fn session(&self) -> u64 {
        self.session
    }
    #[getter]
    fn server_pid(&self) -> u32 {
        self.info.server_pid
    }
    #[getter]
    fn num_envs(&self) -> usize {
        self.info.num_envs
    }
    /// The server's engine threads.
    #[getter]
    fn num_threads(&self) -> usize {
        self.info.num_threads
    }
    #[getter]
    fn env_index_offset(&self) -> u64 {
        0
    }
    /// "next_step", "same_step" or "disabled" (the server's).
    #[getter]
    fn autoreset(&self) -> String {
        self.info.autoreset.clone()
    }
    #[getter]
    fn id(&self) -> String {
        self.info.id.clone()
    }
    #[getter]
    fn obs_names(&self) -> Vec<String> {
        self.info.obs_names.clone()
    }
    #[getter]
    fn obs_low(&self) -> Vec<f32> {
        self.info.obs_low.clone()
    }
    #[getter]
    fn obs_high(&self) -> Vec<f32> {
        self.info.obs_high.clone()
    }
    /// Output gain of each observation component (SI value = observation / gain).
    #[getter]
    fn obs_gain(&self) -> Vec<f64> {
        self.info.obs_gain.clone()
    }
    #[getter]
    fn action_names(&self) -> Vec<String> {
        self.info.action_names.clone()
    }
    #[getter]
    fn action_low(&self) -> Vec<f32> {
        self.info.action_low.clone()
    }
    #[getter]
    fn action_high(&self) -> Vec<f32> {
        self.info.action_high.clone()
    }
    #[getter]
    fn reward_terms(&self) -> Vec<String> {
        self.info.reward_terms.clone()
    }
    #[getter]
    fn param_names(&self) -> Vec<String> {
        self.info.param_names.clone()
    }
    #[getter]
    fn max_episode_steps(&self) -> u32 {
        self.info.max_episode_steps
    }
    /// Control period, s.
    #[getter]
    fn dt_s(&self) -> f64 {
        self.info.dt_s
    }
    fn __repr__(&self) -> String {
        format!(
            "ShmClient(service={:?}, num_envs={}, autoreset={:?}, id={:?})",
            self.service, self.info.num_envs, self.info.autoreset, self.info.id
        )
    }
}

/// Adds the class.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    // iceoryx2 logs errors only (IOX2_LOG_LEVEL overrides), as `carpool serve` does.
    carpool_shm::init_logging();
    m.add_class::<ShmClient>()?;
    m.add("SHM_PROTOCOL_VERSION", carpool_shm::PROTOCOL_VERSION)?;
    Ok(())
}
