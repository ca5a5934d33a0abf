//! The one check of an action batch handed to a step (`VectorEnv.step`/`send`, the single
//! env's `step`, both engines): a C-contiguous float32 array of the expected shape. A
//! float32 numpy array passes through untouched (the fast path: no copy, a few pointer
//! checks); other floating dtypes and sequences are converted; everything else is refused
//! naming what is wrong. Finiteness is the engine's check (its `non_finite` policy).

use numpy::{
    PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArray, PyUntypedArrayMethods,
};
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;

use crate::args::shape_str;
use crate::errors::CoreError;

/// `numpy.asarray` and `numpy.float32`, looked up once per interpreter.
fn numpy_fns(py: Python<'_>) -> PyResult<&(Py<PyAny>, Py<PyAny>)> {
    static FNS: PyOnceLock<(Py<PyAny>, Py<PyAny>)> = PyOnceLock::new();
    FNS.get_or_try_init(py, || {
        let np = py.import("numpy")?;
        Ok((np.getattr("asarray")?.unbind(), np.getattr("float32")?.unbind()))
    })
}

/// `obj` as float32 `shape`, C-contiguous, borrowed for reading: the array itself when it
/// is one already, else a converted copy. `name` names the argument in errors
/// (`actions`, `action`).
pub(crate) fn actions_f32<'py>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    shape: &[usize],
) -> PyResult<PyReadonlyArrayDyn<'py, f32>> {
    let py = obj.py();
    if let Ok(a) = obj.cast::<PyArrayDyn<f32>>()
        && a.shape() == shape
        && a.is_c_contiguous()
        && let Ok(r) = a.try_readonly()
    {
        return Ok(r);
    }
    let (asarray, float32) = numpy_fns(py)?;
    let arr = match obj.cast::<PyUntypedArray>() {
        Ok(a) => {
            if !a.is_c_contiguous() {
                return Err(CoreError::Input(format!(
                    "{name} must be a C-contiguous array; got a non-contiguous view, pass \
                     numpy.ascontiguousarray({name})"
                ))
                .into());
            }
            a.clone()
        }
        Err(_) => asarray
            .call1(py, (obj,))
            .map_err(|e| CoreError::Input(format!("{name} could not be converted to an array: {e}")))?
            .into_bound(py)
            .cast_into::<PyUntypedArray>()?,
    };
    let dtype = arr.dtype();
    if dtype.kind() != b'f' {
        let d = dtype.str().map(|s| s.to_string()).unwrap_or_default();
        return Err(CoreError::InputType(format!(
            "{name} must be a float array (float32; float64 is converted), got dtype {d}"
        ))
        .into());
    }
    if arr.shape() != shape {
        return Err(CoreError::Input(format!(
            "{name} must have shape {}, got {}",
            shape_str(shape),
            shape_str(arr.shape())
        ))
        .into());
    }
    let converted = arr.call_method1("astype", (float32.bind(py),))?;
    let a = converted.cast_into::<PyArrayDyn<f32>>()?;
    Ok(a.try_readonly().map_err(|e| CoreError::Input(format!("{name} cannot be read: {e}")))?)
}

/// `check_actions(actions, shape, name="actions")`: `actions` as a C-contiguous float32
/// array of `shape` (float64 and sequences converted; the array itself when it is one
/// already), or `InputError`/`InputTypeError` naming what is wrong. The check every
/// step applies, for callers that need the array itself (async `send`, PufferLib).
#[pyfunction]
#[pyo3(signature = (actions, shape, name="actions"))]
pub(crate) fn check_actions<'py>(
    actions: &Bound<'py, PyAny>,
    shape: Vec<usize>,
    name: &str,
) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    let a = actions_f32(actions, name, &shape)?;
    Ok((*a).clone())
}

/// Adds `check_actions`.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(check_actions, m)?)
}
