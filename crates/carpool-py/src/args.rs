//! Argument checks with the GIL held: numpy arrays (dtype, shape, C order, writeable),
//! seeds, spin budgets. Each error names the argument and the bad value.

use carpool_batch::SpinBudget;
use numpy::{
    Element, PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyReadwriteArrayDyn, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyList, PyTuple};

use crate::errors::CoreError;
use crate::task_config::describe;

pub(crate) fn shape_str(shape: &[usize]) -> String {
    match shape {
        [n] => format!("({n},)"),
        _ => format!("({})", shape.iter().map(usize::to_string).collect::<Vec<_>>().join(", ")),
    }
}

/// `obj` as an array of exactly `T`, `shape`, C-contiguous.
pub(crate) fn checked_array<'py, T: Element>(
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

pub(crate) fn readonly<'py, T: Element>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    shape: &[usize],
) -> PyResult<PyReadonlyArrayDyn<'py, T>> {
    checked_array::<T>(obj, name, shape)?.try_readonly().map_err(|e| {
        CoreError::Input(format!("`{name}` cannot be read: {e} (does it overlap an output array?)")).into()
    })
}

pub(crate) fn readwrite<'py, T: Element>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    shape: &[usize],
) -> PyResult<PyReadwriteArrayDyn<'py, T>> {
    checked_array::<T>(obj, name, shape)?.try_readwrite().map_err(|e| {
        CoreError::Input(format!("`{name}` cannot be written: {e} (read-only, or overlapping another argument)")).into()
    })
}

pub(crate) fn slice_mut<'a, T: Element>(a: &'a mut PyReadwriteArrayDyn<'_, T>, name: &str) -> PyResult<&'a mut [T]> {
    a.as_slice_mut().map_err(|_| CoreError::Input(format!("`{name}` must be C-contiguous")).into())
}

pub(crate) fn opt_readwrite<'py, T: Element>(
    obj: Option<&Bound<'py, PyAny>>,
    name: &str,
    shape: &[usize],
) -> PyResult<Option<PyReadwriteArrayDyn<'py, T>>> {
    obj.filter(|o| !o.is_none()).map(|o| readwrite::<T>(o, name, shape)).transpose()
}

pub(crate) fn opt_slice_mut<'a, T: Element>(
    a: &'a mut Option<PyReadwriteArrayDyn<'_, T>>,
    name: &str,
) -> PyResult<Option<&'a mut [T]>> {
    a.as_mut().map(|a| slice_mut(a, name)).transpose()
}

pub(crate) fn seed_u64(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<u64> {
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

/// One spin budget, µs: a finite number in [0, SpinBudget::MAX_US], rounded to whole µs.
pub(crate) fn spin_value(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<u32> {
    let v: f64 = if obj.is_instance_of::<PyBool>() { None } else { obj.extract::<f64>().ok() }.ok_or_else(|| {
        CoreError::InputType(format!(
            "`{what}` must be a number of microseconds, a pair (helper_us, caller_us) or None, got {}",
            describe(obj)
        ))
    })?;
    let max = f64::from(SpinBudget::MAX_US);
    if !(v.is_finite() && (0.0..=max).contains(&v)) {
        return Err(CoreError::Config(format!(
            "`{what}` must be between 0 and {max} µs (0: sleep at once; a wake-up costs tens of µs, so longer \
             spinning only burns a core), got {}",
            describe(obj)
        ))
        .into());
    }
    Ok(v.round() as u32)
}

/// `spin_us`: None (the defaults), one number (both sides) or `(helper_us, caller_us)`.
pub(crate) fn spin_budget(spin_us: Option<&Bound<'_, PyAny>>) -> PyResult<SpinBudget> {
    let Some(s) = spin_us.filter(|s| !s.is_none()) else {
        return Ok(SpinBudget::default());
    };
    if s.is_instance_of::<PyList>() || s.is_instance_of::<PyTuple>() {
        let items: Vec<Bound<'_, PyAny>> = s.try_iter()?.collect::<PyResult<_>>()?;
        let [helper, caller] = items.as_slice() else {
            return Err(CoreError::Config(format!(
                "`spin_us` as a sequence must be (helper_us, caller_us), got {} items: {}",
                items.len(),
                describe(s)
            ))
            .into());
        };
        return Ok(SpinBudget {
            helper_us: spin_value(helper, "spin_us[0]")?,
            caller_us: spin_value(caller, "spin_us[1]")?,
        });
    }
    Ok(SpinBudget::uniform(spin_value(s, "spin_us")?))
}

/// The seeding and mask of a reset, checked: what `BatchEngine.reset` and
/// `ShmClient.reset` take (`seed` int, `seeds` N ints or uint64 array, `mask` bool (N,)).
pub(crate) struct ResetArgs<'py> {
    /// Base seed: env i gets the stream of (seed, env_index_offset + i).
    pub seed: Option<u64>,
    /// Per-env seeds: env i gets the stream of (seeds[i], 0).
    pub seeds: Option<Vec<u64>>,
    /// The envs to reset (all when None).
    pub mask: Option<PyReadonlyArrayDyn<'py, bool>>,
}

impl<'py> ResetArgs<'py> {
    /// Checks the arguments of a reset of `n` envs; each error names the argument.
    pub fn parse(
        n: usize,
        seed: Option<&Bound<'py, PyAny>>,
        seeds: Option<&Bound<'py, PyAny>>,
        mask: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Self> {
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
        Ok(Self { seed, seeds, mask })
    }

    /// The seeding as the engine takes it.
    pub fn seeds(&self) -> carpool_batch::Seeds<'_> {
        match (self.seed, self.seeds.as_deref()) {
            (Some(b), _) => carpool_batch::Seeds::Base(b),
            (None, Some(v)) => carpool_batch::Seeds::PerEnv(v),
            (None, None) => carpool_batch::Seeds::Continue,
        }
    }

    /// The mask's values (C order).
    pub fn mask(&self) -> PyResult<Option<&[bool]>> {
        self.mask
            .as_ref()
            .map(|m| m.as_slice())
            .transpose()
            .map_err(|_| CoreError::Input("`mask` must be C-contiguous".into()).into())
    }
}
