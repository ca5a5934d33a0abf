//! The Python exception tree of carpool, and the one way into Rust from Python.
//!
//! ```text
//! CarpoolError(Exception)
//! ├── ConfigError(CarpoolError, ValueError)      invalid config / parameter / option
//! ├── InputError(CarpoolError, ValueError)       bad array or value (NaN, shape, range)
//! ├── InputTypeError(CarpoolError, TypeError)    wrong dtype or Python type
//! ├── ClosedError(CarpoolError, RuntimeError)    use of a closed object
//! ├── StateError(CarpoolError, RuntimeError)     a call the object's state does not allow
//! ├── InternalError(CarpoolError, RuntimeError)  a Rust panic, caught
//! └── ShmError(CarpoolError, RuntimeError)       the shared-memory connection (carpool.shm)
//!     ├── NoServerError(ShmError, TimeoutError)     no server on the name within the timeout
//!     ├── ServerBusyError                           the server has a client, or its node limit is reached
//!     ├── ServerDiedError                           the server died while the client waited
//!     ├── ReplyTimeoutError(ShmError, TimeoutError) the server (alive) did not reply in time
//!     ├── RequestNotDeliveredError                  iceoryx2 did not deliver a request
//!     ├── SessionError                              status session-mismatch
//!     └── ShmProtocolError(ShmError, ValueError)    status bad-request, or a reply off the protocol
//!         └── ShmVersionError                       status version-mismatch
//! ```
//!
//! Over shared memory, a server's invalid-input reply is an `InputError`, internal an
//! `InternalError`, not-reset a `StateError`, exactly as in process.
//!
//! `CarpoolError` is made by pyo3's `create_exception!`. The macro takes a single
//! base, so the subclasses, which also derive from a built-in (so that
//! `except ValueError` keeps working), are built at first use by calling Python's
//! `type(name, bases, {...})`, and cached per interpreter.
//!
//! Every Rust call goes through [`call_detached`]: it releases the GIL, catches
//! panics (→ `InternalError`) and maps typed errors ([`CoreError`]) to the classes
//! above with their `Display` message, which names the offending value.

use std::panic::{AssertUnwindSafe, catch_unwind};

use carpool_batch::{BatchError, StepperError, panic_message};
use carpool_dynamics::params::VEHICLE_FIELDS;
use carpool_dynamics::preset::PresetError;
use carpool_dynamics::{DynamicsError, SimulateError};
use carpool_env::EnvError;
use carpool_shm::ShmError;
use carpool_shm::protocol::Status;
use pyo3::exceptions::{PyException, PyRuntimeError, PyTimeoutError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyDict, PyTuple, PyType};

pyo3::create_exception!(carpool._core, CarpoolError, PyException, "Base class of every error raised by carpool.");

/// Which Python exception class an error maps to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ErrorKind {
    /// `ConfigError(CarpoolError, ValueError)`.
    Config,
    /// `InputError(CarpoolError, ValueError)`.
    Input,
    /// `InputTypeError(CarpoolError, TypeError)`.
    InputType,
    /// `ClosedError(CarpoolError, RuntimeError)`.
    Closed,
    /// `StateError(CarpoolError, RuntimeError)`.
    State,
    /// `InternalError(CarpoolError, RuntimeError)`.
    Internal,
    /// `carpool.shm.ShmError(CarpoolError, RuntimeError)`.
    Shm,
    /// `carpool.shm.NoServerError(ShmError, TimeoutError)`.
    NoServer,
    /// `carpool.shm.ServerBusyError(ShmError)`.
    ServerBusy,
    /// `carpool.shm.ServerDiedError(ShmError)`.
    ServerDied,
    /// `carpool.shm.ReplyTimeoutError(ShmError, TimeoutError)`.
    ReplyTimeout,
    /// `carpool.shm.RequestNotDeliveredError(ShmError)`.
    NotDelivered,
    /// `carpool.shm.SessionError(ShmError)`.
    Session,
    /// `carpool.shm.ShmProtocolError(ShmError, ValueError)`.
    ShmProtocol,
    /// `carpool.shm.ShmVersionError(ShmProtocolError)`.
    ShmVersion,
}

/// A subclass of `CarpoolError` (and of built-in exceptions, or of another subclass).
struct Subclass {
    name: &'static str,
    /// Where the class says it lives (its public home).
    module: &'static str,
    doc: &'static str,
    bases: fn(Python<'_>) -> PyResult<Vec<Bound<'_, PyType>>>,
    cell: PyOnceLock<Py<PyType>>,
}

/// `(CarpoolError, builtin)`.
fn carpool_and<'py>(py: Python<'py>, builtin: Bound<'py, PyType>) -> PyResult<Vec<Bound<'py, PyType>>> {
    Ok(vec![py.get_type::<CarpoolError>(), builtin])
}

/// `(ShmError, more...)`.
fn shm_and<'py>(py: Python<'py>, more: Option<Bound<'py, PyType>>) -> PyResult<Vec<Bound<'py, PyType>>> {
    let mut v = vec![SHM_ERROR.get(py)?.clone()];
    v.extend(more);
    Ok(v)
}

static CONFIG_ERROR: Subclass = Subclass {
    name: "ConfigError",
    module: "carpool._core",
    doc: "An invalid configuration, vehicle parameter or option (also a ValueError).",
    bases: |py| carpool_and(py, py.get_type::<PyValueError>()),
    cell: PyOnceLock::new(),
};
static INPUT_ERROR: Subclass = Subclass {
    name: "InputError",
    module: "carpool._core",
    doc: "A bad input array or value: NaN, wrong shape, out of range (also a ValueError).",
    bases: |py| carpool_and(py, py.get_type::<PyValueError>()),
    cell: PyOnceLock::new(),
};
static INPUT_TYPE_ERROR: Subclass = Subclass {
    name: "InputTypeError",
    module: "carpool._core",
    doc: "An input of the wrong type or dtype (also a TypeError).",
    bases: |py| carpool_and(py, py.get_type::<PyTypeError>()),
    cell: PyOnceLock::new(),
};
static CLOSED_ERROR: Subclass = Subclass {
    name: "ClosedError",
    module: "carpool._core",
    doc: "An operation on an object that was closed (also a RuntimeError).",
    bases: |py| carpool_and(py, py.get_type::<PyRuntimeError>()),
    cell: PyOnceLock::new(),
};
static STATE_ERROR: Subclass = Subclass {
    name: "StateError",
    module: "carpool._core",
    doc: "A call the object's state does not allow: step() before reset(), a masked first \
          reset(), step_wait() without step_async(), an engine in use by another thread \
          (also a RuntimeError).",
    bases: |py| carpool_and(py, py.get_type::<PyRuntimeError>()),
    cell: PyOnceLock::new(),
};
static INTERNAL_ERROR: Subclass = Subclass {
    name: "InternalError",
    module: "carpool._core",
    doc: "A bug inside carpool: a Rust panic, caught at the boundary (also a RuntimeError).",
    bases: |py| carpool_and(py, py.get_type::<PyRuntimeError>()),
    cell: PyOnceLock::new(),
};
static SHM_ERROR: Subclass = Subclass {
    name: "ShmError",
    module: "carpool.shm",
    doc: "A shared-memory connection failed (also a RuntimeError).",
    bases: |py| carpool_and(py, py.get_type::<PyRuntimeError>()),
    cell: PyOnceLock::new(),
};
static NO_SERVER_ERROR: Subclass = Subclass {
    name: "NoServerError",
    module: "carpool.shm",
    doc: "No server appeared on the service name within the timeout (also a TimeoutError).",
    bases: |py| shm_and(py, Some(py.get_type::<PyTimeoutError>())),
    cell: PyOnceLock::new(),
};
static SERVER_BUSY_ERROR: Subclass = Subclass {
    name: "ServerBusyError",
    module: "carpool.shm",
    doc: "The server already has a client (it serves one at a time), or its services hold as \
          many attached processes as they allow (its node limit): close the other clients.",
    bases: |py| shm_and(py, None),
    cell: PyOnceLock::new(),
};
static SERVER_DIED_ERROR: Subclass = Subclass {
    name: "ServerDiedError",
    module: "carpool.shm",
    doc: "The server died or went away while the client waited.",
    bases: |py| shm_and(py, None),
    cell: PyOnceLock::new(),
};
static REPLY_TIMEOUT_ERROR: Subclass = Subclass {
    name: "ReplyTimeoutError",
    module: "carpool.shm",
    doc: "The server (still alive) did not reply within the timeout (also a TimeoutError).",
    bases: |py| shm_and(py, Some(py.get_type::<PyTimeoutError>())),
    cell: PyOnceLock::new(),
};
static NOT_DELIVERED_ERROR: Subclass = Subclass {
    name: "RequestNotDeliveredError",
    module: "carpool.shm",
    doc: "iceoryx2 did not deliver a request: the server's queue was full or it went away. \
          The server never saw it.",
    bases: |py| shm_and(py, None),
    cell: PyOnceLock::new(),
};
static SESSION_ERROR: Subclass = Subclass {
    name: "SessionError",
    module: "carpool.shm",
    doc: "The request's session is not the server's open one (status session-mismatch): \
          another client connected since, or this one was closed.",
    bases: |py| shm_and(py, None),
    cell: PyOnceLock::new(),
};
static SHM_PROTOCOL_ERROR: Subclass = Subclass {
    name: "ShmProtocolError",
    module: "carpool.shm",
    doc: "The server rejected a malformed message (status bad-request: N, size, flags, \
          fields), or a reply broke the protocol (also a ValueError).",
    bases: |py| shm_and(py, Some(py.get_type::<PyValueError>())),
    cell: PyOnceLock::new(),
};
static SHM_VERSION_ERROR: Subclass = Subclass {
    name: "ShmVersionError",
    module: "carpool.shm",
    doc: "Client and server speak different protocol versions (status version-mismatch).",
    bases: |py| Ok(vec![SHM_PROTOCOL_ERROR.get(py)?.clone()]),
    cell: PyOnceLock::new(),
};

impl Subclass {
    fn get<'py>(&'static self, py: Python<'py>) -> PyResult<&'py Bound<'py, PyType>> {
        self.cell
            .get_or_try_init(py, || {
                let bases = PyTuple::new(py, (self.bases)(py)?)?;
                let namespace = PyDict::new(py);
                namespace.set_item("__module__", self.module)?;
                namespace.set_item("__doc__", self.doc)?;
                let ty = py.get_type::<PyType>().call1((self.name, bases, namespace))?;
                Ok::<_, PyErr>(ty.cast_into::<PyType>()?.unbind())
            })
            .map(|ty| ty.bind(py))
    }
}

impl ErrorKind {
    fn class(self) -> &'static Subclass {
        match self {
            Self::Config => &CONFIG_ERROR,
            Self::Input => &INPUT_ERROR,
            Self::InputType => &INPUT_TYPE_ERROR,
            Self::Closed => &CLOSED_ERROR,
            Self::State => &STATE_ERROR,
            Self::Internal => &INTERNAL_ERROR,
            Self::Shm => &SHM_ERROR,
            Self::NoServer => &NO_SERVER_ERROR,
            Self::ServerBusy => &SERVER_BUSY_ERROR,
            Self::ServerDied => &SERVER_DIED_ERROR,
            Self::ReplyTimeout => &REPLY_TIMEOUT_ERROR,
            Self::NotDelivered => &NOT_DELIVERED_ERROR,
            Self::Session => &SESSION_ERROR,
            Self::ShmProtocol => &SHM_PROTOCOL_ERROR,
            Self::ShmVersion => &SHM_VERSION_ERROR,
        }
    }

    /// Every kind, in the order the classes are registered (bases first).
    pub const ALL: [ErrorKind; 15] = [
        Self::Config,
        Self::Input,
        Self::InputType,
        Self::Closed,
        Self::State,
        Self::Internal,
        Self::Shm,
        Self::NoServer,
        Self::ServerBusy,
        Self::ServerDied,
        Self::ReplyTimeout,
        Self::NotDelivered,
        Self::Session,
        Self::ShmProtocol,
        Self::ShmVersion,
    ];

    /// The Python class of this kind.
    pub fn type_object<'py>(self, py: Python<'py>) -> PyResult<&'py Bound<'py, PyType>> {
        self.class().get(py)
    }

    /// A Python exception of this kind with `message`.
    pub fn err(self, message: impl Into<String>) -> PyErr {
        let message = message.into();
        Python::attach(|py| match self.type_object(py) {
            Ok(ty) => PyErr::from_type(ty.clone(), message),
            Err(e) => e,
        })
    }
}

/// `_shm_status_error(status, message)`: the exception a shared-memory reply with
/// `status` and `message` raises (to a step), as the client maps it: for tests of the map,
/// including statuses a server of this version never sends.
#[pyfunction]
fn _shm_status_error(py: Python<'_>, status: u32, message: String) -> Py<PyAny> {
    let e = match Status::from_u32(status) {
        Some(status) => ShmError::Remote { command: "step", status, message },
        None => ShmError::Protocol(format!(
            "the reply to step has status {status}, unknown to protocol {}: {message}",
            carpool_shm::PROTOCOL_VERSION
        )),
    };
    PyErr::from(CoreError::Shm(e)).into_value(py).into_any()
}

/// Adds `CarpoolError` and its subclasses to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add_function(wrap_pyfunction!(_shm_status_error, m)?)?;
    m.add("CarpoolError", py.get_type::<CarpoolError>())?;
    for kind in ErrorKind::ALL {
        m.add(kind.class().name, kind.type_object(py)?)?;
    }
    Ok(())
}

/// Every typed error that can come back from the Rust crates, or from the
/// conversion layer itself. Later crates add their errors as variants.
#[derive(Debug, thiserror::Error)]
pub enum CoreError {
    /// From `carpool-dynamics`: a vehicle, option or model input.
    #[error(transparent)]
    Dynamics(#[from] DynamicsError),
    /// From `carpool_dynamics::simulate`.
    #[error(transparent)]
    Simulate(#[from] SimulateError),
    /// From `carpool_dynamics::preset`.
    #[error(transparent)]
    Preset(#[from] PresetError),
    /// From `carpool-batch`: a shape, a non-finite action, an engine setting.
    #[error(transparent)]
    Batch(#[from] BatchError),
    /// From `carpool-env`: a task configuration, preset or road.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// From `carpool-shm`: the shared-memory client.
    #[error(transparent)]
    Shm(#[from] ShmError),
    /// An invalid configuration, found by the conversion layer.
    #[error("{0}")]
    Config(String),
    /// A bad input value or array, found by the conversion layer.
    #[error("{0}")]
    Input(String),
    /// An input of the wrong type or dtype, found by the conversion layer.
    #[error("{0}")]
    InputType(String),
    /// Use of a closed object.
    #[error("{0}")]
    Closed(String),
}

/// An asynchronous step's error: the engine's as it is, the stepper's own as the
/// conversion layer's input and closed errors.
impl From<StepperError> for CoreError {
    fn from(e: StepperError) -> Self {
        match e {
            StepperError::Batch(b) => Self::Batch(b),
            StepperError::UnknownTicket { .. } => Self::Input(e.to_string()),
            StepperError::Closed | StepperError::ShutDown => Self::Closed(e.to_string()),
        }
    }
}

impl From<std::convert::Infallible> for CoreError {
    fn from(e: std::convert::Infallible) -> Self {
        match e {}
    }
}

/// Fields that name a configuration or option (→ `ConfigError`); any other field
/// of a `DynamicsError` is a call argument or model input (→ `InputError`).
fn is_config_field(field: &str) -> bool {
    VEHICLE_FIELDS.contains(&field)
        || matches!(field, "dt_s" | "substeps" | "blend_speed_mps" | "relaxation_s" | "friction" | "tire")
}

fn dynamics_kind(e: &DynamicsError) -> ErrorKind {
    match e {
        DynamicsError::NotPositive { field, .. }
        | DynamicsError::OutOfRange { field, .. }
        | DynamicsError::Range { field, .. } => {
            if is_config_field(field) {
                ErrorKind::Config
            } else {
                ErrorKind::Input
            }
        }
        DynamicsError::NotFinite { .. } => ErrorKind::Input,
        DynamicsError::UnknownName { .. } | DynamicsError::Incompatible { .. } => ErrorKind::Config,
    }
}

fn batch_kind(e: &BatchError) -> ErrorKind {
    match e {
        BatchError::ActionShape { .. }
        | BatchError::NonFiniteAction { .. }
        | BatchError::BufferShape { .. }
        | BatchError::MissingBuffer { .. }
        | BatchError::PerEnvLength { .. }
        | BatchError::EnvRange { .. } => ErrorKind::Input,
        BatchError::InvalidSetting { .. } => ErrorKind::Config,
        BatchError::NotReset { .. } => ErrorKind::State,
        BatchError::ThreadPool(_) | BatchError::Panicked { .. } | BatchError::Poisoned { .. } => ErrorKind::Internal,
    }
}

/// The class of a shared-memory error: the connection's own classes, and for a server's
/// verdict on the values (or the client's, by the same rule) the in-process classes.
fn shm_kind(e: &ShmError) -> ErrorKind {
    match e {
        ShmError::Ipc(_) | ShmError::ServiceInUse { .. } => ErrorKind::Shm,
        ShmError::NoServer { .. } => ErrorKind::NoServer,
        ShmError::ServerBusy { .. } | ShmError::NodeLimit { .. } => ErrorKind::ServerBusy,
        ShmError::ServerDied { .. } => ErrorKind::ServerDied,
        ShmError::Timeout { .. } => ErrorKind::ReplyTimeout,
        ShmError::NotDelivered { .. } => ErrorKind::NotDelivered,
        ShmError::VersionMismatch { .. } => ErrorKind::ShmVersion,
        ShmError::Protocol(_) => ErrorKind::ShmProtocol,
        ShmError::Closed { .. } => ErrorKind::Closed,
        ShmError::Rejected(b) => batch_kind(b),
        ShmError::Remote { status, .. } => match status {
            Status::VersionMismatch => ErrorKind::ShmVersion,
            Status::BadRequest | Status::Ok => ErrorKind::ShmProtocol,
            Status::InvalidInput => ErrorKind::Input,
            Status::Internal => ErrorKind::Internal,
            Status::SessionMismatch => ErrorKind::Session,
            Status::NotReset => ErrorKind::State,
        },
    }
}

impl CoreError {
    /// The Python class this error maps to.
    pub fn kind(&self) -> ErrorKind {
        match self {
            Self::Dynamics(e) => dynamics_kind(e),
            Self::Simulate(SimulateError::Invalid(e)) => dynamics_kind(e),
            Self::Simulate(SimulateError::InRow { source, .. }) => dynamics_kind(source),
            Self::Simulate(SimulateError::Shape { .. } | SimulateError::BadElement { .. }) => ErrorKind::Input,
            Self::Preset(_) | Self::Config(_) => ErrorKind::Config,
            Self::Batch(e) => batch_kind(e),
            // Everything the env crate rejects is part of a configuration.
            Self::Env(_) => ErrorKind::Config,
            Self::Shm(e) => shm_kind(e),
            Self::Input(_) => ErrorKind::Input,
            Self::InputType(_) => ErrorKind::InputType,
            Self::Closed(_) => ErrorKind::Closed,
        }
    }
}

impl From<CoreError> for PyErr {
    fn from(e: CoreError) -> Self {
        let message = match &e {
            // The engine's own message, as the same refusal reads in process.
            CoreError::Shm(ShmError::Remote { status: Status::InvalidInput | Status::NotReset, message, .. }) => {
                message.clone()
            }
            e => e.to_string(),
        };
        e.kind().err(message)
    }
}

/// Runs `f` with the GIL released, turning a panic into `InternalError` and a typed
/// error into its exception class. The one way into Rust from Python.
pub fn call_detached<T: Send, E: Into<CoreError>>(
    py: Python<'_>,
    f: impl FnOnce() -> Result<T, E> + Send,
) -> PyResult<T> {
    let outcome = py.detach(|| catch_unwind(AssertUnwindSafe(|| f().map_err(Into::into))));
    match outcome {
        Ok(Ok(value)) => Ok(value),
        Ok(Err(e)) => Err(e.into()),
        Err(payload) => Err(ErrorKind::Internal
            .err(format!("internal error (a Rust panic, please report it): {}", panic_message(payload.as_ref())))),
    }
}
