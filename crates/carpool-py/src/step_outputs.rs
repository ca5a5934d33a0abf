//! The output arrays of a step as Python receives them, for both engines (in process and
//! over shared memory):
//!
//! * [`CallerArrays`]: arrays the caller owns and passes in (`step(actions, obs_out, ...)`,
//!   `collect_step`), checked (dtype, shape, C order, writeable) and borrowed;
//! * [`OutputArrays`]: arrays made here, new for each step (`copy=True`), or made once and
//!   handed out again at every step ([`KeptOutputs`], `copy=False`): what
//!   `step_outputs` returns, so that `VectorEnv.step` is one call into Rust.
//!
//! Shapes: N rows (or a group's rows), D = obs_dim, T = n_terms.

use carpool_batch::StepBuffers;
use numpy::{PyArray1, PyArray2, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyTuple;

use crate::args::{opt_readwrite, opt_slice_mut, readwrite, slice_mut};

/// One step's outputs, read-only (a shared-memory reply, or a finished asynchronous job).
pub(crate) struct OutputSlices<'a> {
    pub obs: &'a [f32],
    pub reward: &'a [f32],
    pub terminated: &'a [bool],
    pub truncated: &'a [bool],
    pub terms: &'a [f32],
    pub status: &'a [u8],
    /// Same_step mode: the final observations (only rows of envs that ended are meaningful).
    pub final_obs: Option<&'a [f32]>,
}

impl<'a> From<&carpool_shm::StepView<'a>> for OutputSlices<'a> {
    fn from(v: &carpool_shm::StepView<'a>) -> Self {
        Self {
            obs: v.obs,
            reward: v.reward,
            terminated: v.terminated,
            truncated: v.truncated,
            terms: v.terms,
            status: v.status,
            final_obs: v.final_obs,
        }
    }
}

/// The output arrays of a step (`n` rows each) that the caller passed in, checked and
/// borrowed for writing.
pub(crate) struct CallerArrays<'py> {
    obs: numpy::PyReadwriteArrayDyn<'py, f32>,
    reward: numpy::PyReadwriteArrayDyn<'py, f32>,
    terminated: numpy::PyReadwriteArrayDyn<'py, bool>,
    truncated: numpy::PyReadwriteArrayDyn<'py, bool>,
    terms: Option<numpy::PyReadwriteArrayDyn<'py, f32>>,
    status: Option<numpy::PyReadwriteArrayDyn<'py, u8>>,
    final_obs: Option<numpy::PyReadwriteArrayDyn<'py, f32>>,
}

impl<'py> CallerArrays<'py> {
    /// Checks the arrays for `n` rows of `od` observation values and `nt` reward terms.
    #[allow(clippy::too_many_arguments)] // the step's seven output arrays
    pub fn new(
        n: usize,
        od: usize,
        nt: usize,
        obs: &Bound<'py, PyAny>,
        reward: &Bound<'py, PyAny>,
        terminated: &Bound<'py, PyAny>,
        truncated: &Bound<'py, PyAny>,
        terms: Option<&Bound<'py, PyAny>>,
        status: Option<&Bound<'py, PyAny>>,
        final_obs: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Self> {
        Ok(Self {
            obs: readwrite::<f32>(obs, "obs_out", &[n, od])?,
            reward: readwrite::<f32>(reward, "reward_out", &[n])?,
            terminated: readwrite::<bool>(terminated, "terminated_out", &[n])?,
            truncated: readwrite::<bool>(truncated, "truncated_out", &[n])?,
            terms: opt_readwrite::<f32>(terms, "terms_out", &[n, nt])?,
            status: opt_readwrite::<u8>(status, "status_out", &[n])?,
            final_obs: opt_readwrite::<f32>(final_obs, "final_obs_out", &[n, od])?,
        })
    }

    /// The arrays' memory as the engine's step buffers.
    pub fn buffers(&mut self) -> PyResult<StepBuffers<'_>> {
        Ok(StepBuffers {
            obs: slice_mut(&mut self.obs, "obs_out")?,
            reward: slice_mut(&mut self.reward, "reward_out")?,
            terminated: slice_mut(&mut self.terminated, "terminated_out")?,
            truncated: slice_mut(&mut self.truncated, "truncated_out")?,
            terms: opt_slice_mut(&mut self.terms, "terms_out")?,
            status: opt_slice_mut(&mut self.status, "status_out")?,
            final_obs: opt_slice_mut(&mut self.final_obs, "final_obs_out")?,
        })
    }

    /// Copies `src` into the arrays given (the optional ones only when given).
    pub fn copy_from(&mut self, src: &OutputSlices<'_>) -> PyResult<()> {
        copy_into(self.buffers()?, src);
        Ok(())
    }
}

/// Copies `src` into `dst` (optional buffers only where both have them).
fn copy_into(dst: StepBuffers<'_>, src: &OutputSlices<'_>) {
    dst.obs.copy_from_slice(src.obs);
    dst.reward.copy_from_slice(src.reward);
    dst.terminated.copy_from_slice(src.terminated);
    dst.truncated.copy_from_slice(src.truncated);
    if let Some(t) = dst.terms {
        t.copy_from_slice(src.terms);
    }
    if let Some(s) = dst.status {
        s.copy_from_slice(src.status);
    }
    if let (Some(f), Some(fin)) = (dst.final_obs, src.final_obs) {
        f.copy_from_slice(fin);
    }
}

/// Which outputs a step hands out besides obs, reward and the flags.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Wanted {
    /// The reward terms (N × T).
    pub terms: bool,
    /// The status bits (N).
    pub status: bool,
    /// The final observations (N × D): same_step mode.
    pub final_obs: bool,
}

/// Output arrays made here (every element is written by the step before Python sees it,
/// but the rows of `final_obs` of envs that did not end, which start at 0).
pub(crate) struct OutputArrays<'py> {
    obs: Bound<'py, PyArray2<f32>>,
    reward: Bound<'py, PyArray1<f32>>,
    terminated: Bound<'py, PyArray1<bool>>,
    truncated: Bound<'py, PyArray1<bool>>,
    terms: Option<Bound<'py, PyArray2<f32>>>,
    status: Option<Bound<'py, PyArray1<u8>>>,
    final_obs: Option<Bound<'py, PyArray2<f32>>>,
}

impl<'py> OutputArrays<'py> {
    /// New arrays for `n` rows.
    pub fn new(py: Python<'py>, n: usize, od: usize, nt: usize, want: Wanted) -> Self {
        // SAFETY (uninitialized arrays): the step writes every element of them before
        // they reach Python (obs, reward, flags, terms and status of every env); the flag
        // arrays are zeroed since a bool must never hold another bit pattern.
        unsafe {
            Self {
                obs: PyArray2::new(py, [n, od], false),
                reward: PyArray1::new(py, [n], false),
                terminated: PyArray1::zeros(py, [n], false),
                truncated: PyArray1::zeros(py, [n], false),
                terms: want.terms.then(|| PyArray2::new(py, [n, nt], false)),
                status: want.status.then(|| PyArray1::new(py, [n], false)),
                final_obs: want.final_obs.then(|| PyArray2::zeros(py, [n, od], false)),
            }
        }
    }

    /// The arrays' memory as the engine's step buffers.
    ///
    /// # Safety
    /// No other reference to the arrays' data may be in use while the buffers are
    /// (the arrays were made here, or are [`KeptOutputs`] the caller holds the lock of).
    pub unsafe fn buffers(&self) -> StepBuffers<'_> {
        // SAFETY: C-contiguous arrays made here; exclusive use by the caller's contract.
        unsafe {
            StepBuffers {
                obs: self.obs.as_slice_mut().expect("contiguous"),
                reward: self.reward.as_slice_mut().expect("contiguous"),
                terminated: self.terminated.as_slice_mut().expect("contiguous"),
                truncated: self.truncated.as_slice_mut().expect("contiguous"),
                terms: self.terms.as_ref().map(|a| a.as_slice_mut().expect("contiguous")),
                status: self.status.as_ref().map(|a| a.as_slice_mut().expect("contiguous")),
                final_obs: self.final_obs.as_ref().map(|a| a.as_slice_mut().expect("contiguous")),
            }
        }
    }

    /// Copies `src` (of as many rows) into the arrays.
    pub fn fill_from(&self, src: &OutputSlices<'_>) {
        // SAFETY: arrays made here, not yet handed out.
        copy_into(unsafe { self.buffers() }, src);
    }

    /// `(obs, reward, terminated, truncated, terms | None, status | None, final_obs | None)`.
    pub fn into_tuple(self) -> PyResult<Bound<'py, PyTuple>> {
        let py = self.obs.py();
        let opt = |a: Option<Bound<'py, PyAny>>| a.unwrap_or_else(|| py.None().into_bound(py));
        PyTuple::new(
            py,
            [
                self.obs.into_any(),
                self.reward.into_any(),
                self.terminated.into_any(),
                self.truncated.into_any(),
                opt(self.terms.map(Bound::into_any)),
                opt(self.status.map(Bound::into_any)),
                opt(self.final_obs.map(Bound::into_any)),
            ],
        )
    }

    /// Kept for the next steps (`copy=False`).
    pub fn keep(&self) -> KeptOutputs {
        KeptOutputs {
            obs: self.obs.clone().unbind(),
            reward: self.reward.clone().unbind(),
            terminated: self.terminated.clone().unbind(),
            truncated: self.truncated.clone().unbind(),
            terms: self.terms.as_ref().map(|a| a.clone().unbind()),
            status: self.status.as_ref().map(|a| a.clone().unbind()),
            final_obs: self.final_obs.as_ref().map(|a| a.clone().unbind()),
            n: PyUntypedArrayMethods::len(&self.reward),
        }
    }
}

/// The arrays a `copy=False` env gets back at every step (overwritten by each).
pub(crate) struct KeptOutputs {
    obs: Py<PyArray2<f32>>,
    reward: Py<PyArray1<f32>>,
    terminated: Py<PyArray1<bool>>,
    truncated: Py<PyArray1<bool>>,
    terms: Option<Py<PyArray2<f32>>>,
    status: Option<Py<PyArray1<u8>>>,
    final_obs: Option<Py<PyArray2<f32>>>,
    n: usize,
}

impl KeptOutputs {
    /// The caller's arrays, checked once (dtype, shape, C order), kept for the steps.
    #[allow(clippy::too_many_arguments)] // the step's seven output arrays
    pub fn from_caller(
        n: usize,
        od: usize,
        nt: usize,
        obs: &Bound<'_, PyAny>,
        reward: &Bound<'_, PyAny>,
        terminated: &Bound<'_, PyAny>,
        truncated: &Bound<'_, PyAny>,
        terms: Option<&Bound<'_, PyAny>>,
        status: Option<&Bound<'_, PyAny>>,
        final_obs: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        // The same checks as for arrays passed to a step (writeable, not overlapping).
        drop(CallerArrays::new(n, od, nt, obs, reward, terminated, truncated, terms, status, final_obs)?);
        let cast2 =
            |a: &Bound<'_, PyAny>| -> PyResult<Py<PyArray2<f32>>> { Ok(a.cast::<PyArray2<f32>>()?.clone().unbind()) };
        fn opt<'a, 'py>(a: Option<&'a Bound<'py, PyAny>>) -> Option<&'a Bound<'py, PyAny>> {
            a.filter(|a| !a.is_none())
        }
        Ok(Self {
            obs: cast2(obs)?,
            reward: reward.cast::<PyArray1<f32>>()?.clone().unbind(),
            terminated: terminated.cast::<PyArray1<bool>>()?.clone().unbind(),
            truncated: truncated.cast::<PyArray1<bool>>()?.clone().unbind(),
            terms: opt(terms).map(cast2).transpose()?,
            status: opt(status).map(|a| Ok::<_, PyErr>(a.cast::<PyArray1<u8>>()?.clone().unbind())).transpose()?,
            final_obs: opt(final_obs).map(cast2).transpose()?,
            n,
        })
    }

    /// Whether these arrays are the ones for `n` rows and `want`.
    pub fn fits(&self, n: usize, want: Wanted) -> bool {
        self.n == n
            && self.terms.is_some() == want.terms
            && self.status.is_some() == want.status
            && self.final_obs.is_some() == want.final_obs
    }

    /// The arrays, bound to `py`.
    pub fn bind<'py>(&self, py: Python<'py>) -> OutputArrays<'py> {
        OutputArrays {
            obs: self.obs.bind(py).clone(),
            reward: self.reward.bind(py).clone(),
            terminated: self.terminated.bind(py).clone(),
            truncated: self.truncated.bind(py).clone(),
            terms: self.terms.as_ref().map(|a| a.bind(py).clone()),
            status: self.status.as_ref().map(|a| a.bind(py).clone()),
            final_obs: self.final_obs.as_ref().map(|a| a.bind(py).clone()),
        }
    }
}

impl std::fmt::Debug for KeptOutputs {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("KeptOutputs").field("n", &self.n).finish_non_exhaustive()
    }
}
