//! The Python exception tree of carpool, and the one way into Rust from Python.
//!
//! ```text
//! CarpoolError(Exception)
//! ├── ConfigError(CarpoolError, ValueError)      invalid config / parameter / option
//! ├── InputError(CarpoolError, ValueError)       bad array or value (NaN, shape, range)
//! ├── InputTypeError(CarpoolError, TypeError)    wrong dtype or Python type
//! ├── ClosedError(CarpoolError, RuntimeError)    use of a closed object
//! ├── StateError(CarpoolError, RuntimeError)     a call the object's state does not allow
//! └── InternalError(CarpoolError, RuntimeError)  a Rust panic, caught
//! ```
//!
//! `CarpoolError` is made by pyo3's `create_exception!`. The macro takes a single
//! base, so the subclasses, which also derive from a built-in (so that
//! `except ValueError` keeps working), are built at first use by calling Python's
//! `type(name, (CarpoolError, ValueError), {...})`, and cached per interpreter.
//!
//! Every Rust call goes through [`call_detached`]: it releases the GIL, catches
//! panics (→ `InternalError`) and maps typed errors ([`CoreError`]) to the classes
//! above with their `Display` message, which names the offending value.

use std::panic::{AssertUnwindSafe, catch_unwind};

use carpool_batch::BatchError;
use carpool_dynamics::params::VEHICLE_FIELDS;
use carpool_dynamics::preset::PresetError;
use carpool_dynamics::{DynamicsError, SimulateError};
use carpool_env::EnvError;
use pyo3::exceptions::{PyException, PyRuntimeError, PyTypeError, PyValueError};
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
}

/// A subclass of `CarpoolError` and of one built-in exception.
struct Subclass {
    name: &'static str,
    doc: &'static str,
    builtin: fn(Python<'_>) -> Bound<'_, PyType>,
    cell: PyOnceLock<Py<PyType>>,
}

static CONFIG_ERROR: Subclass = Subclass {
    name: "ConfigError",
    doc: "An invalid configuration, vehicle parameter or option (also a ValueError).",
    builtin: |py| py.get_type::<PyValueError>(),
    cell: PyOnceLock::new(),
};
static INPUT_ERROR: Subclass = Subclass {
    name: "InputError",
    doc: "A bad input array or value: NaN, wrong shape, out of range (also a ValueError).",
    builtin: |py| py.get_type::<PyValueError>(),
    cell: PyOnceLock::new(),
};
static INPUT_TYPE_ERROR: Subclass = Subclass {
    name: "InputTypeError",
    doc: "An input of the wrong type or dtype (also a TypeError).",
    builtin: |py| py.get_type::<PyTypeError>(),
    cell: PyOnceLock::new(),
};
static CLOSED_ERROR: Subclass = Subclass {
    name: "ClosedError",
    doc: "An operation on an object that was closed (also a RuntimeError).",
    builtin: |py| py.get_type::<PyRuntimeError>(),
    cell: PyOnceLock::new(),
};
static STATE_ERROR: Subclass = Subclass {
    name: "StateError",
    doc: "A call the object's state does not allow: step() before reset(), a masked first \
          reset(), step_wait() without step_async(), an engine in use by another thread \
          (also a RuntimeError).",
    builtin: |py| py.get_type::<PyRuntimeError>(),
    cell: PyOnceLock::new(),
};
static INTERNAL_ERROR: Subclass = Subclass {
    name: "InternalError",
    doc: "A bug inside carpool: a Rust panic, caught at the boundary (also a RuntimeError).",
    builtin: |py| py.get_type::<PyRuntimeError>(),
    cell: PyOnceLock::new(),
};

impl Subclass {
    fn get<'py>(&'static self, py: Python<'py>) -> PyResult<&'py Bound<'py, PyType>> {
        self.cell
            .get_or_try_init(py, || {
                let bases = PyTuple::new(py, [py.get_type::<CarpoolError>(), (self.builtin)(py)])?;
                let namespace = PyDict::new(py);
                namespace.set_item("__module__", "carpool._core")?;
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
        }
    }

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

/// Adds `CarpoolError` and its subclasses to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("CarpoolError", py.get_type::<CarpoolError>())?;
    for kind in [
        ErrorKind::Config,
        ErrorKind::Input,
        ErrorKind::InputType,
        ErrorKind::Closed,
        ErrorKind::State,
        ErrorKind::Internal,
    ] {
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
        BatchError::NotReset { .. } | BatchError::FirstResetMasked { .. } => ErrorKind::State,
        BatchError::ThreadPool(_) | BatchError::Panicked { .. } | BatchError::Poisoned { .. } => ErrorKind::Internal,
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
            Self::Input(_) => ErrorKind::Input,
            Self::InputType(_) => ErrorKind::InputType,
            Self::Closed(_) => ErrorKind::Closed,
        }
    }
}

impl From<CoreError> for PyErr {
    fn from(e: CoreError) -> Self {
        e.kind().err(e.to_string())
    }
}

/// The text of a panic payload.
fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_owned()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "(panic payload is not a string)".to_owned()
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
