//! The client handle: connect, spec, close, free, and its error message.

use std::ffi::{CStr, CString, c_char};
use std::time::Duration;

use carpool_shm::{Client, ConnectOptions, ShmError};

use crate::boundary::{CallResult, Failure, guard, guard_value, non_null, thread_error_ptr, with_client};
use crate::spec::{CarpoolSpec, SpecStore};
use crate::status::CarpoolStatus;

/// A connection to a `carpool serve` process (opaque). Made by `carpool_connect`, freed
/// by `carpool_client_free`. A client may move between threads (its iceoryx2 ports are
/// thread-safe), but takes one call at a time: calls on one client from two threads at
/// once must be serialized by the caller. Several clients may talk to several servers.
#[derive(Debug)]
pub struct CarpoolClient {
    /// `None` once closed.
    pub(crate) client: Option<Client>,
    pub(crate) service: String,
    pub(crate) spec: SpecStore,
    /// The message of the last failed call on this client.
    pub(crate) last_error: CString,
    /// Set when a call panicked: the message later calls fail with.
    pub(crate) poisoned: Option<String>,
}

impl CarpoolClient {
    /// The open client, or `Closed`.
    pub(crate) fn open(&mut self) -> Result<&mut Client, Failure> {
        let service = &self.service;
        self.client.as_mut().ok_or_else(|| ShmError::Closed { service: service.clone() }.into())
    }
}

/// How `carpool_connect` connects and waits. Start from
/// `carpool_connect_options_default()` and change what you need.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CarpoolConnectOptions {
    /// How long connect waits for a server to appear on the name, s (default 10).
    pub connect_timeout_s: f64,
    /// How long one request waits for its reply, s (default 30).
    pub reply_timeout_s: f64,
    /// Longest single block while waiting for a reply, s (default 0.05); between blocks
    /// the client checks that the server still lives.
    pub poll_slice_s: f64,
    /// Spin this many microseconds polling for a reply before blocking (default 0: block
    /// at once). Lowers the round trip when the client has a core to itself.
    pub spin_us: u32,
}

impl From<&ConnectOptions> for CarpoolConnectOptions {
    fn from(o: &ConnectOptions) -> Self {
        Self {
            connect_timeout_s: o.connect_timeout.as_secs_f64(),
            reply_timeout_s: o.reply_timeout.as_secs_f64(),
            poll_slice_s: o.poll_slice.as_secs_f64(),
            spin_us: u32::try_from(o.spin.as_micros()).unwrap_or(u32::MAX),
        }
    }
}

impl CarpoolConnectOptions {
    fn to_rust(self) -> Result<ConnectOptions, Failure> {
        let secs = |v: f64, name: &str| {
            Duration::try_from_secs_f64(v).map_err(|_| {
                Failure::new(
                    CarpoolStatus::InvalidArgument,
                    format!("options.{name} = {v}: it must be a finite number of seconds >= 0"),
                )
            })
        };
        Ok(ConnectOptions {
            connect_timeout: secs(self.connect_timeout_s, "connect_timeout_s")?,
            reply_timeout: secs(self.reply_timeout_s, "reply_timeout_s")?,
            poll_slice: secs(self.poll_slice_s, "poll_slice_s")?,
            spin: Duration::from_micros(u64::from(self.spin_us)),
        })
    }
}

/// The default connect options (those of the Rust client): connect timeout 10 s, reply
/// timeout 30 s, poll slice 0.05 s, no spinning.
#[unsafe(no_mangle)]
pub extern "C" fn carpool_connect_options_default() -> CarpoolConnectOptions {
    // (Cannot panic; if it ever did, NaN timeouts make connect refuse the options.)
    let unusable = CarpoolConnectOptions {
        connect_timeout_s: f64::NAN,
        reply_timeout_s: f64::NAN,
        poll_slice_s: f64::NAN,
        spin_us: 0,
    };
    guard_value(unusable, || CarpoolConnectOptions::from(&ConnectOptions::default()))
}

/// Connects to the `carpool serve` process on `service` (waiting up to the connect
/// timeout for it to appear), opens a session and fetches its spec.
///
/// `options`: NULL for the defaults. On success writes a new client to `*out` (free it
/// with `carpool_client_free`); on failure writes NULL there and the message is
/// `carpool_last_error()`.
///
/// Returns `OK`, `NULL_ARGUMENT` (`service` or `out`), `INVALID_ARGUMENT` (`service` not
/// UTF-8, a negative or NaN option), `NO_SERVER`, `SERVER_BUSY`, `SERVER_DIED`,
/// `TIMEOUT`, `NOT_DELIVERED`, `VERSION_MISMATCH`, `PROTOCOL`, `IPC` or `PANIC`.
///
/// # Safety
/// `service` is NULL or a NUL-terminated string; `options` is NULL or points to a
/// `carpool_connect_options`; `out` is NULL or points to writable storage for a pointer.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn carpool_connect(
    service: *const c_char,
    options: *const CarpoolConnectOptions,
    out: *mut *mut CarpoolClient,
) -> CarpoolStatus {
    guard("carpool_connect", || {
        // iceoryx2's log at Error unless IOX2_LOG_LEVEL says otherwise (as the CLI's).
        static LOGGING: std::sync::Once = std::sync::Once::new();
        LOGGING.call_once(carpool_shm::init_logging);
        non_null(out, "out")?;
        // SAFETY: checked non-null; the caller's contract.
        unsafe { out.write(std::ptr::null_mut()) };
        non_null(service, "service")?;
        // SAFETY: the caller's contract: NUL-terminated.
        let service = unsafe { CStr::from_ptr(service) }
            .to_str()
            .map_err(|e| Failure::new(CarpoolStatus::InvalidArgument, format!("the service name is not UTF-8: {e}")))?;
        // SAFETY: the caller's contract.
        let opts = match unsafe { options.as_ref() } {
            Some(o) => o.to_rust()?,
            None => ConnectOptions::default(),
        };
        let client = Client::connect(service, opts)?;
        // (An unknown autoreset mode drops the client, which closes its session.)
        let spec = SpecStore::new(client.info())?;
        let handle = Box::new(CarpoolClient {
            client: Some(client),
            service: service.to_owned(),
            spec,
            last_error: CString::default(),
            poisoned: None,
        });
        // SAFETY: checked non-null.
        unsafe { out.write(Box::into_raw(handle)) };
        Ok(())
    })
}

/// Copies the server's spec into `*out`. Its pointers are owned by the client and stay
/// valid until `carpool_client_free` (also after `carpool_client_close`).
///
/// Returns `OK`, `NULL_ARGUMENT` (`client` or `out`) or `PANIC`.
///
/// # Safety
/// `client` is NULL or a live client; `out` is NULL or points to a writable
/// `carpool_spec`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn carpool_client_spec(client: *mut CarpoolClient, out: *mut CarpoolSpec) -> CarpoolStatus {
    let copy = |h: &mut CarpoolClient| {
        non_null(out, "out")?;
        // SAFETY: checked non-null; the caller's contract.
        unsafe { out.write(h.spec.spec) };
        Ok(())
    };
    // SAFETY: the caller's contract.
    unsafe { with_client("carpool_client_spec", client, copy) }
}

/// Ends the session: receives (and drops) the replies of step-envs still in flight, tells
/// the server (which then serves the next client) and releases the shared-memory ports.
/// The handle stays allocated: later calls fail with `CLOSED`, `carpool_client_spec` and
/// `carpool_client_last_error` still work; free it with `carpool_client_free`. Closing a
/// closed client does nothing and returns `OK`.
///
/// Returns `OK`, `NULL_ARGUMENT`, `SERVER_DIED`, `TIMEOUT`, `NOT_DELIVERED`, `PROTOCOL`,
/// `SESSION_MISMATCH`, `IPC` or `PANIC`; whatever it returns, the client is closed
/// afterwards.
///
/// # Safety
/// `client` is NULL or a live client.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn carpool_client_close(client: *mut CarpoolClient) -> CarpoolStatus {
    // SAFETY: the caller's contract.
    unsafe { with_client("carpool_client_close", client, close) }
}

fn close(h: &mut CarpoolClient) -> CallResult {
    match h.client.take() {
        Some(mut c) => Ok(c.close()?),
        None => Ok(()),
    }
}

/// Closes the client if it is open (as the Rust client's drop does: a close request whose
/// reply it waits for at most 1 s, whatever the reply timeout; its outcome dropped) and
/// frees it with everything it owns (spec, messages, the last reply). NULL is ignored.
/// The pointer is invalid afterwards.
///
/// # Safety
/// `client` is NULL or a live client from `carpool_connect`, freed only once.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn carpool_client_free(client: *mut CarpoolClient) {
    if client.is_null() {
        return;
    }
    guard_value((), || {
        // SAFETY: the caller's contract: a live client, made by Box::into_raw in
        // carpool_connect, freed only here. Dropping the Rust client closes it.
        drop(unsafe { Box::from_raw(client) })
    });
}

/// The message of the last failed call on `client` (`""` if none failed), NUL-terminated
/// UTF-8. Owned by the client: valid until its next failed call or its free. NULL
/// `client`: a static message saying so.
///
/// # Safety
/// `client` is NULL or a live client.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn carpool_client_last_error(client: *const CarpoolClient) -> *const c_char {
    let null = c"carpool_client_last_error: the client is NULL".as_ptr();
    guard_value(null, || {
        // SAFETY: the caller's contract.
        unsafe { client.as_ref() }.map_or(null, |h| h.last_error.as_ptr())
    })
}

/// The message of the last failed carpool call on this thread, whatever its client
/// (`""` if none failed): how to read why `carpool_connect` failed, or a call given a NULL
/// client. NUL-terminated UTF-8, owned by the library: valid until the next failed call
/// on this thread.
#[unsafe(no_mangle)]
pub extern "C" fn carpool_last_error() -> *const c_char {
    guard_value(c"".as_ptr(), thread_error_ptr)
}
