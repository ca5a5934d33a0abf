//! carpool over shared memory (iceoryx2 0.10): the protocol, the server loop that owns a
//! batch engine, and a Rust client.
//!
//! * [`protocol`]: the `#[repr(C)]` payload types (stable type names), commands, status
//!   codes, service names, and THE layout of every message ([`StepLayout::new`]).
//! * [`server`]: [`Server`]: binds a name (refusing one that is in use), answers reset,
//!   step, step-envs (a range of envs), get-params, get-spec and close; the engine writes
//!   into the loaned sample.
//! * [`client`]: [`Client`]: connects under a fresh session id, sends one request at a
//!   time (or up to two step-envs requests) and reads its reply in place, dropping
//!   replies of other sessions or requests; a dead server is reported as
//!   [`ShmError::ServerDied`] within the poll slice.
//! * [`info`]: [`ServerInfo`], the get-spec reply (spaces and names as data).
//! * [`check`]: the checks every request passes before it runs (for servers, and for
//!   anyone validating requests); [`reply`]: which reply a client takes (its session,
//!   its seq) and session ids.
//!
//! The protocol for client writers in any language: `docs/shm-protocol.md`.
//!
//! Shared-memory segments are created mode 0600: server and clients must run as the same
//! user. Several servers run side by side under different service names.
//!
//! [`StepLayout::new`]: protocol::StepLayout::new

pub mod check;
pub mod client;
pub mod error;
pub mod info;
pub mod protocol;
pub mod reply;
pub mod server;

pub use client::{Client, ConnectOptions, StepView};
pub use error::ShmError;
pub use info::ServerInfo;
pub use protocol::{PROTOCOL_VERSION, ResetLayout, StepLayout};
pub use server::{ServeStats, Server, ServerConfig};

/// Sets iceoryx2's log level (default `Warn`, overridden by `IOX2_LOG_LEVEL`).
pub fn init_logging() {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
}
