//! `carpool._core.recycle_info_dicts`: stable-baselines3's per-env info dicts without
//! building N new dicts every step (at N = 4096 that alone cost about a third of
//! `CarpoolVecEnv.step`).

use pyo3::ffi;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

/// A new list of `len(pool)` empty dicts for SB3's per-env `infos`, reusing each dict of
/// `pool` that nothing but `pool` references and putting a new dict in `pool` for each
/// one something else still holds (a callback that kept last step's infos, a wrapper's
/// list). A dict only the pool references cannot be seen by anyone else, so emptying it
/// and handing it out again is unobservable; a kept dict is never touched. Anything in
/// `pool` that is not a dict is replaced too. Needs the GIL (reference counts are read
/// under it).
#[pyfunction]
pub fn recycle_info_dicts<'py>(pool: &Bound<'py, PyList>) -> PyResult<Bound<'py, PyList>> {
    let py = pool.py();
    // Raw list access: pyo3's iterator costs ~14 ns an item here, the borrowed
    // `PyList_GetItem` ~2 ns, and at N = 4096 this runs every step.
    let mut i = 0;
    // `len()` re-read each time: clearing a dict may run a finalizer of one of its values.
    while i < pool.len() {
        // SAFETY: the GIL is held (`pool` is bound to it) and i < len, so the item is a
        // live object; the reference is borrowed (no count taken), so a count of 1 is
        // the pool's alone.
        let reusable = unsafe {
            let item = ffi::PyList_GetItem(pool.as_ptr(), i as ffi::Py_ssize_t);
            let reusable = !item.is_null() && ffi::PyDict_CheckExact(item) != 0 && ffi::Py_REFCNT(item) == 1;
            if reusable && ffi::PyDict_Size(item) != 0 {
                ffi::PyDict_Clear(item);
            }
            reusable
        };
        if !reusable {
            pool.set_item(i, PyDict::new(py))?;
        }
        i += 1;
    }
    Ok(pool.get_slice(0, pool.len()))
}

/// Adds `recycle_info_dicts`.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(recycle_info_dicts, m)?)
}
