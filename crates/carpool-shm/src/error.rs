//! Errors of the server and the client.

use crate::protocol::Status;

/// Why a shared-memory operation failed. Messages name the service and the value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ShmError {
    /// An iceoryx2 call failed (the text is iceoryx2's error and what was being done).
    #[error("iceoryx2: {0}")]
    Ipc(String),
    /// A server already serves this name.
    #[error(
        "service `{service}` is already served by a running carpool server; choose another --service name or stop that server"
    )]
    ServiceInUse {
        /// The name.
        service: String,
    },
    /// No server answered on this name within the timeout.
    #[error(
        "no carpool server on service `{service}` (waited {waited_s:.1} s); start one with `carpool serve --service {service} ...`"
    )]
    NoServer {
        /// The name.
        service: String,
        /// Seconds waited.
        waited_s: f64,
    },
    /// The server already has a client.
    #[error(
        "the carpool server on `{service}` already has a client (it serves one at a time); close that client or start another server"
    )]
    ServerBusy {
        /// The name.
        service: String,
    },
    /// The server's services are full of attached processes (its node limit): other
    /// clients, connected or still trying, hold every place.
    #[error(
        "the carpool server on `{service}` has reached its limit of {max_nodes} attached processes (the server \
         and clients that opened its services, connected or still trying; a crashed one counts until it is \
         cleaned up): close the other clients of `{service}` or start another server"
    )]
    NodeLimit {
        /// The name.
        service: String,
        /// The limit (the server's, `limits::NODES`).
        max_nodes: usize,
    },
    /// The client refused a request's values before sending them, by the engine's own
    /// rule (a non-finite action, a bad range or length): the server never saw it.
    #[error(transparent)]
    Rejected(#[from] carpool_batch::BatchError),
    /// The server process died (or left) while this client waited.
    #[error("the carpool server on `{service}` died or went away while this client waited for its reply to {command}")]
    ServerDied {
        /// The name.
        service: String,
        /// The command waited on.
        command: &'static str,
    },
    /// No reply within the timeout although the server still runs.
    #[error("no reply from the carpool server on `{service}` to {command} within {timeout_s:.1} s")]
    Timeout {
        /// The name.
        service: String,
        /// The command waited on.
        command: &'static str,
        /// The timeout.
        timeout_s: f64,
    },
    /// The server answered with an error.
    #[error("server rejected {command} ({}): {message}", status.name())]
    Remote {
        /// The command.
        command: &'static str,
        /// Its status.
        status: Status,
        /// The server's message.
        message: String,
    },
    /// The server speaks another protocol version (from its reply, or its get-spec).
    #[error(
        "the carpool server on `{service}` speaks protocol version {server_version}, this client version {client_version}; use a client and a server of the same carpool release{}",
        if message.is_empty() { String::new() } else { format!(" (server: {message})") }
    )]
    VersionMismatch {
        /// The name.
        service: String,
        /// The server's version.
        server_version: u32,
        /// This client's version.
        client_version: u32,
        /// The server's message, if it sent one.
        message: String,
    },
    /// iceoryx2 did not deliver a request: the server's queue was full (more than
    /// [`MAX_IN_FLIGHT`](crate::protocol::limits::MAX_IN_FLIGHT) requests in flight) or
    /// the server is gone. The server never saw it.
    #[error(
        "the {command} request was not delivered to the carpool server on `{service}`: its request queue is full (at most {} requests may be in flight) or it went away",
        crate::protocol::limits::MAX_IN_FLIGHT
    )]
    NotDelivered {
        /// The name.
        service: String,
        /// The command.
        command: &'static str,
    },
    /// A reply that does not follow the protocol, or a caller's wrong argument.
    #[error("protocol: {0}")]
    Protocol(String),
    /// The client was closed.
    #[error("the shared-memory client of `{service}` is closed")]
    Closed {
        /// The name.
        service: String,
    },
}

/// `Err(ShmError::Ipc(...))` from an iceoryx2 error and what was being done.
pub(crate) fn ipc<E: std::fmt::Debug>(what: impl std::fmt::Display) -> impl FnOnce(E) -> ShmError {
    move |e| ShmError::Ipc(format!("{what}: {e:?}"))
}
