//! The status every call returns, and the one place a [`ShmError`] becomes a status.

use std::ffi::c_char;

use carpool_shm::ShmError;
use carpool_shm::protocol::Status;

/// What a call did: `CARPOOL_STATUS_OK` (0), or why it failed. Every failure also
/// leaves a readable message: `carpool_client_last_error(client)` for a call on a
/// client, `carpool_last_error()` for any call on this thread (connect included).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum CarpoolStatus {
    /// Done.
    Ok = 0,
    /// A required pointer argument (the client, a buffer, an out-pointer) was NULL.
    NullArgument = 1,
    /// A buffer's length is not what the call needs (e.g. actions not
    /// `num_envs × action_dim`, per-env seeds or a mask not `num_envs`).
    WrongLength = 2,
    /// A value the call cannot take: a service name that is not UTF-8, a negative or
    /// NaN timeout.
    InvalidArgument = 3,
    /// The client was closed (`carpool_client_close`); only `carpool_client_free`,
    /// `carpool_client_spec` and `carpool_client_last_error` still work.
    Closed = 4,
    /// No server appeared on the service name within the connect timeout.
    NoServer = 5,
    /// The server already has a client (it serves one at a time), or its services hold
    /// as many attached processes as they allow (its node limit: the message names it);
    /// retry later, or close the other clients.
    ServerBusy = 6,
    /// The server died or went away while the client waited.
    ServerDied = 7,
    /// No reply within the reply timeout although the server still runs.
    Timeout = 8,
    /// The request was not delivered (the server's queue is full, or it is gone); the
    /// server never saw it.
    NotDelivered = 9,
    /// The server speaks another protocol version.
    VersionMismatch = 10,
    /// The client refused the call as off the protocol (a step-envs range that is not
    /// whole blocks of 8 envs within N, or that does not end at N; a receive with none in
    /// flight), or a reply broke the protocol.
    Protocol = 11,
    /// The server rejected the request as malformed (its bad-request status).
    BadRequest = 12,
    /// The values were rejected, by the client before sending (a non-finite action, by
    /// the engine's rule and the server's `non_finite_actions` policy) or by the server
    /// (its invalid-input status: e.g. an all-zero reset mask). Nothing changed.
    InvalidInput = 13,
    /// The server hit a bug (its internal status); it refuses further steps until
    /// restarted.
    Internal = 14,
    /// The request's session is not the server's open one (another client took over).
    SessionMismatch = 15,
    /// The server refused a step before this session's first reset of every env (its
    /// not-reset status), as the in-process engine does.
    NotReset = 16,
    /// An iceoryx2 call failed in this process (creating the node or a port, a loan).
    Ipc = 17,
    /// A bug in this library: the call panicked (caught; the client refuses further
    /// calls with this status).
    Panic = 18,
}

impl CarpoolStatus {
    /// Every status, in code order (for tests and names).
    pub(crate) const ALL: [Self; 19] = [
        Self::Ok,
        Self::NullArgument,
        Self::WrongLength,
        Self::InvalidArgument,
        Self::Closed,
        Self::NoServer,
        Self::ServerBusy,
        Self::ServerDied,
        Self::Timeout,
        Self::NotDelivered,
        Self::VersionMismatch,
        Self::Protocol,
        Self::BadRequest,
        Self::InvalidInput,
        Self::Internal,
        Self::SessionMismatch,
        Self::NotReset,
        Self::Ipc,
        Self::Panic,
    ];

    /// The enumerator's name in `carpool.h`, NUL-terminated.
    pub fn c_name(self) -> &'static std::ffi::CStr {
        match self {
            Self::Ok => c"CARPOOL_STATUS_OK",
            Self::NullArgument => c"CARPOOL_STATUS_NULL_ARGUMENT",
            Self::WrongLength => c"CARPOOL_STATUS_WRONG_LENGTH",
            Self::InvalidArgument => c"CARPOOL_STATUS_INVALID_ARGUMENT",
            Self::Closed => c"CARPOOL_STATUS_CLOSED",
            Self::NoServer => c"CARPOOL_STATUS_NO_SERVER",
            Self::ServerBusy => c"CARPOOL_STATUS_SERVER_BUSY",
            Self::ServerDied => c"CARPOOL_STATUS_SERVER_DIED",
            Self::Timeout => c"CARPOOL_STATUS_TIMEOUT",
            Self::NotDelivered => c"CARPOOL_STATUS_NOT_DELIVERED",
            Self::VersionMismatch => c"CARPOOL_STATUS_VERSION_MISMATCH",
            Self::Protocol => c"CARPOOL_STATUS_PROTOCOL",
            Self::BadRequest => c"CARPOOL_STATUS_BAD_REQUEST",
            Self::InvalidInput => c"CARPOOL_STATUS_INVALID_INPUT",
            Self::Internal => c"CARPOOL_STATUS_INTERNAL",
            Self::SessionMismatch => c"CARPOOL_STATUS_SESSION_MISMATCH",
            Self::NotReset => c"CARPOOL_STATUS_NOT_RESET",
            Self::Ipc => c"CARPOOL_STATUS_IPC",
            Self::Panic => c"CARPOOL_STATUS_PANIC",
        }
    }
}

impl From<&ShmError> for CarpoolStatus {
    /// The status of a client error. Exhaustive on purpose: a new [`ShmError`] variant or
    /// server [`Status`] does not compile until it is given its code here.
    fn from(e: &ShmError) -> Self {
        match e {
            ShmError::Ipc(_) => Self::Ipc,
            // Only a server binds a name; a client never sees it.
            ShmError::ServiceInUse { .. } => Self::Ipc,
            ShmError::NoServer { .. } => Self::NoServer,
            ShmError::ServerBusy { .. } | ShmError::NodeLimit { .. } => Self::ServerBusy,
            ShmError::ServerDied { .. } => Self::ServerDied,
            ShmError::Timeout { .. } => Self::Timeout,
            ShmError::Remote { status, .. } => match status {
                // An error reply never carries ok; if one did, it broke the protocol.
                Status::Ok => Self::Protocol,
                Status::VersionMismatch => Self::VersionMismatch,
                Status::BadRequest => Self::BadRequest,
                Status::InvalidInput => Self::InvalidInput,
                Status::Internal => Self::Internal,
                Status::SessionMismatch => Self::SessionMismatch,
                Status::NotReset => Self::NotReset,
            },
            ShmError::Rejected(b) => match b {
                carpool_batch::BatchError::NonFiniteAction { .. } => Self::InvalidInput,
                carpool_batch::BatchError::ActionShape { .. } | carpool_batch::BatchError::PerEnvLength { .. } => {
                    Self::WrongLength
                }
                carpool_batch::BatchError::EnvRange { .. } => Self::Protocol,
                carpool_batch::BatchError::NotReset { .. } => Self::NotReset,
                _ => Self::InvalidInput,
            },
            ShmError::VersionMismatch { .. } => Self::VersionMismatch,
            ShmError::NotDelivered { .. } => Self::NotDelivered,
            ShmError::Protocol(_) => Self::Protocol,
            ShmError::Closed { .. } => Self::Closed,
        }
    }
}

/// The name of a status code as written in `carpool.h` (`"CARPOOL_STATUS_TIMEOUT"`), or
/// `"CARPOOL_STATUS_UNKNOWN"` for a value that is none of them. The string is static
/// (never freed).
#[unsafe(no_mangle)]
pub extern "C" fn carpool_status_name(status: i32) -> *const c_char {
    // An `int`, not the enum: C may pass any value, and a Rust enum must never hold one
    // outside its variants.
    let unknown = c"CARPOOL_STATUS_UNKNOWN";
    crate::boundary::guard_value(unknown.as_ptr(), || {
        usize::try_from(status).ok().and_then(|i| CarpoolStatus::ALL.get(i)).map_or(unknown, |s| s.c_name()).as_ptr()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_are_dense_and_named() {
        for (i, s) in CarpoolStatus::ALL.iter().enumerate() {
            assert_eq!(*s as usize, i);
            // SAFETY: a static NUL-terminated string.
            let name = unsafe { std::ffi::CStr::from_ptr(carpool_status_name(i as i32)) };
            assert_eq!(name, s.c_name());
        }
        // SAFETY: as above.
        let unknown = unsafe { std::ffi::CStr::from_ptr(carpool_status_name(-1)) };
        assert_eq!(unknown, c"CARPOOL_STATUS_UNKNOWN");
        // SAFETY: as above.
        let unknown = unsafe { std::ffi::CStr::from_ptr(carpool_status_name(CarpoolStatus::ALL.len() as i32)) };
        assert_eq!(unknown, c"CARPOOL_STATUS_UNKNOWN");
    }

    #[test]
    fn every_error_has_its_code() {
        let s = || "svc".to_owned();
        let remote = |status| ShmError::Remote { command: "step", status, message: "m".into() };
        let cases = [
            (ShmError::Ipc("x".into()), CarpoolStatus::Ipc),
            (ShmError::ServiceInUse { service: s() }, CarpoolStatus::Ipc),
            (ShmError::NoServer { service: s(), waited_s: 0.1 }, CarpoolStatus::NoServer),
            (ShmError::ServerBusy { service: s() }, CarpoolStatus::ServerBusy),
            (ShmError::ServerDied { service: s(), command: "step" }, CarpoolStatus::ServerDied),
            (ShmError::Timeout { service: s(), command: "step", timeout_s: 1.0 }, CarpoolStatus::Timeout),
            (remote(Status::Ok), CarpoolStatus::Protocol),
            (remote(Status::VersionMismatch), CarpoolStatus::VersionMismatch),
            (remote(Status::BadRequest), CarpoolStatus::BadRequest),
            (remote(Status::InvalidInput), CarpoolStatus::InvalidInput),
            (remote(Status::Internal), CarpoolStatus::Internal),
            (remote(Status::SessionMismatch), CarpoolStatus::SessionMismatch),
            (remote(Status::NotReset), CarpoolStatus::NotReset),
            (ShmError::NodeLimit { service: s(), max_nodes: 8 }, CarpoolStatus::ServerBusy),
            (
                ShmError::Rejected(carpool_batch::BatchError::NonFiniteAction {
                    env: 1,
                    component: 0,
                    value: f32::NAN,
                }),
                CarpoolStatus::InvalidInput,
            ),
            (
                ShmError::Rejected(carpool_batch::BatchError::EnvRange {
                    start: 4,
                    end: 8,
                    num_envs: 8,
                    reason: "must start at a multiple of 8",
                }),
                CarpoolStatus::Protocol,
            ),
            (
                ShmError::VersionMismatch {
                    service: s(),
                    server_version: 2,
                    client_version: 3,
                    message: String::new(),
                },
                CarpoolStatus::VersionMismatch,
            ),
            (ShmError::NotDelivered { service: s(), command: "step" }, CarpoolStatus::NotDelivered),
            (ShmError::Protocol("x".into()), CarpoolStatus::Protocol),
            (ShmError::Closed { service: s() }, CarpoolStatus::Closed),
        ];
        for (e, want) in &cases {
            assert_eq!(CarpoolStatus::from(e), *want, "{e:?}");
        }
    }
}
