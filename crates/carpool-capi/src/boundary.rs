//! The boundary every exported function passes: panics caught (never unwound into C),
//! null pointers checked, and each failure's message kept for the caller (per client and
//! per thread).

use std::cell::RefCell;
use std::ffi::{CString, c_char};
use std::panic::{AssertUnwindSafe, catch_unwind};

use carpool_shm::ShmError;

use crate::client::CarpoolClient;
use crate::status::CarpoolStatus;

/// A failed call: its status and its message.
#[derive(Debug)]
pub(crate) struct Failure {
    pub status: CarpoolStatus,
    pub message: String,
}

impl Failure {
    pub fn new(status: CarpoolStatus, message: impl Into<String>) -> Self {
        Self { status, message: message.into() }
    }
}

impl From<ShmError> for Failure {
    fn from(e: ShmError) -> Self {
        Self { status: CarpoolStatus::from(&e), message: e.to_string() }
    }
}

/// A call's result inside the boundary.
pub(crate) type CallResult = Result<(), Failure>;

thread_local! {
    /// The message of the last failed call on this thread (`carpool_last_error`).
    static LAST_ERROR: RefCell<CString> = RefCell::new(CString::default());
}

/// `message` as a C string (a NUL inside, say from a server's text, is written `\0`).
pub(crate) fn c_string(message: &str) -> CString {
    CString::new(message.replace('\0', "\\0")).unwrap_or_default()
}

fn set_thread_error(message: &CString) {
    LAST_ERROR.with(|e| *e.borrow_mut() = message.clone());
}

/// The message of the last failed call on this thread (valid until the next failed call
/// on this thread).
pub(crate) fn thread_error_ptr() -> *const c_char {
    LAST_ERROR.with(|e| e.borrow().as_ptr())
}

/// `call: message`, for the messages of this library's own checks.
fn prefixed(call: &str, message: &str) -> String {
    format!("{call}: {message}")
}

/// Runs `f` behind the boundary: a panic becomes [`CarpoolStatus::Panic`], a failure
/// records its message for this thread. For calls without a client (connect).
pub(crate) fn guard(call: &'static str, f: impl FnOnce() -> CallResult) -> CarpoolStatus {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(Ok(())) => CarpoolStatus::Ok,
        Ok(Err(fail)) => {
            set_thread_error(&c_string(&prefixed(call, &fail.message)));
            fail.status
        }
        Err(payload) => {
            set_thread_error(&c_string(&panic_message(call, payload.as_ref())));
            CarpoolStatus::Panic
        }
    }
}

/// Runs `f` on the client behind `client` (NULL: [`CarpoolStatus::NullArgument`]); a
/// failure's message is kept on the client and for this thread; a panic poisons the
/// client (its state may be half-changed), so later calls on it fail with
/// [`CarpoolStatus::Panic`].
///
/// # Safety
/// `client` is NULL or a live pointer from `carpool_connect`, in no other call at the same
/// time.
pub(crate) unsafe fn with_client(
    call: &'static str,
    client: *mut CarpoolClient,
    f: impl FnOnce(&mut CarpoolClient) -> CallResult,
) -> CarpoolStatus {
    if client.is_null() {
        set_thread_error(&c_string(&prefixed(call, "the client is NULL")));
        return CarpoolStatus::NullArgument;
    }
    let outcome = catch_unwind(AssertUnwindSafe(|| {
        // SAFETY: the caller's contract; the borrow ends with this closure.
        let h = unsafe { &mut *client };
        if let Some(poison) = &h.poisoned {
            return Err(Failure::new(CarpoolStatus::Panic, poison.clone()));
        }
        f(h)
    }));
    let (status, message) = match outcome {
        Ok(Ok(())) => return CarpoolStatus::Ok,
        Ok(Err(fail)) => (fail.status, c_string(&prefixed(call, &fail.message))),
        Err(payload) => {
            let message = panic_message(call, payload.as_ref());
            // SAFETY: as above; the closure's borrow ended when it unwound.
            unsafe { &mut *client }.poisoned = Some(format!("a previous call panicked ({message})"));
            (CarpoolStatus::Panic, c_string(&message))
        }
    };
    set_thread_error(&message);
    // SAFETY: as above.
    unsafe { &mut *client }.last_error = message;
    status
}

/// Runs `f` behind the boundary for a call that returns a value, not a status: `fallback`
/// on a panic.
pub(crate) fn guard_value<T>(fallback: T, f: impl FnOnce() -> T) -> T {
    catch_unwind(AssertUnwindSafe(f)).unwrap_or(fallback)
}

/// The message of a panic caught in `call` ([`carpool_batch::panic_message`] with the
/// call's name).
fn panic_message(call: &str, payload: &(dyn std::any::Any + Send)) -> String {
    let what = carpool_batch::panic_message(payload);
    format!("{call}: internal error in the carpool C API (a bug, please report it): {what}")
}

/// `Err(NullArgument)` naming `what` when `p` is NULL.
pub(crate) fn non_null<T>(p: *const T, what: &str) -> CallResult {
    if p.is_null() { Err(Failure::new(CarpoolStatus::NullArgument, format!("{what} is NULL"))) } else { Ok(()) }
}

/// `Err(NullArgument)` when `p` is NULL (whatever `len`), or `Err(WrongLength)` when
/// `len` is not `want` (`want` describes it): the checks of a caller's buffer, made
/// without reading it (an output buffer may be uninitialized).
pub(crate) fn check_buffer<T>(
    p: *const T,
    len: usize,
    what: &str,
    want: Option<(usize, &dyn Fn() -> String)>,
) -> CallResult {
    non_null(p, what)?;
    if let Some((n, describe)) = want
        && len != n
    {
        return Err(Failure::new(
            CarpoolStatus::WrongLength,
            format!("{what} has {len} values; it needs {}", describe()),
        ));
    }
    Ok(())
}

/// The slice `p[..len]`, after [`check_buffer`].
///
/// # Safety
/// `p` is NULL or points to `len` readable, initialized values that stay put during the
/// call.
pub(crate) unsafe fn slice_of<'a, T>(
    p: *const T,
    len: usize,
    what: &str,
    want: Option<(usize, &dyn Fn() -> String)>,
) -> Result<&'a [T], Failure> {
    check_buffer(p, len, what, want)?;
    // SAFETY: the caller's contract; non-null checked.
    Ok(unsafe { std::slice::from_raw_parts(p, len) })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_panic_is_caught_and_named() {
        let status = guard("carpool_test", || panic!("boom"));
        assert_eq!(status, CarpoolStatus::Panic);
        // SAFETY: this thread's message.
        let msg = unsafe { std::ffi::CStr::from_ptr(thread_error_ptr()) }.to_str().unwrap().to_owned();
        assert!(msg.contains("carpool_test") && msg.contains("boom"), "{msg}");
    }

    #[test]
    fn a_failure_keeps_its_message() {
        let status = guard("carpool_test", || Err(Failure::new(CarpoolStatus::WrongLength, "x has 3\0 values")));
        assert_eq!(status, CarpoolStatus::WrongLength);
        // SAFETY: this thread's message.
        let msg = unsafe { std::ffi::CStr::from_ptr(thread_error_ptr()) }.to_str().unwrap().to_owned();
        assert_eq!(msg, "carpool_test: x has 3\\0 values");
        assert_eq!(guard("carpool_test", || Ok(())), CarpoolStatus::Ok);
        assert_eq!(guard_value(7, || panic!("no")), 7);
    }

    #[test]
    fn slices_are_checked() {
        let v = [1.0f32, 2.0];
        let d = || "2".to_owned();
        // SAFETY: v is 2 values.
        unsafe {
            assert_eq!(slice_of(v.as_ptr(), 2, "v", Some((2, &d))).unwrap(), &v);
            assert_eq!(slice_of(v.as_ptr(), 1, "v", Some((2, &d))).unwrap_err().status, CarpoolStatus::WrongLength);
            assert_eq!(
                slice_of(std::ptr::null::<f32>(), 0, "v", None).unwrap_err().status,
                CarpoolStatus::NullArgument
            );
        }
    }
}
