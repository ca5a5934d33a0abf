//! The C API of carpool's shared-memory client: [`carpool_shm::Client`] behind a C ABI,
//! for C and C++ programs that talk to `carpool serve` (header: `include/carpool.h`,
//! generated from this crate by cbindgen; guide: `docs/c-api.md`).
//!
//! Nothing here has logic of its own beyond conversion and the checks of the caller's
//! pointers and lengths (NULL, a buffer's length): C arguments become the Rust client's
//! arguments, its replies become pointers into the
//! received sample, and every [`carpool_shm::ShmError`] becomes a [`CarpoolStatus`]
//! (one exhaustive `match`, in `status`). Every exported function:
//!
//! * returns a status (or, for the few that return a value, a harmless default on
//!   failure) and never unwinds a panic into C (`boundary`: each body runs under
//!   `catch_unwind`; a panicked client refuses later calls);
//! * checks its pointers: NULL gives `CARPOOL_STATUS_NULL_ARGUMENT`, a buffer of another
//!   length `CARPOOL_STATUS_WRONG_LENGTH`, a closed client `CARPOOL_STATUS_CLOSED`;
//! * leaves each failure's message on the client (`carpool_client_last_error`) and for
//!   the thread (`carpool_last_error`, which is how a failed connect explains itself).
//!
//! Modules: `status` (the codes and the error mapping), `boundary` (panics, null checks,
//! messages), `client` (connect, spec, close, free), `spec` (the server's spec as C
//! data), `commands` (reset, step, step-envs, get-params).

mod boundary;
mod client;
mod commands;
mod spec;
mod status;

pub use client::{
    CarpoolClient, CarpoolConnectOptions, carpool_client_close, carpool_client_free, carpool_client_last_error,
    carpool_client_spec, carpool_connect, carpool_connect_options_default, carpool_last_error,
};
pub use commands::{
    CarpoolStepResult, carpool_client_get_params, carpool_client_recv_step_envs, carpool_client_reset,
    carpool_client_reset_continue, carpool_client_reset_per_env, carpool_client_send_step_envs, carpool_client_step,
    carpool_client_step_envs, carpool_client_step_envs_in_flight,
};
pub use spec::{CarpoolAutoreset, CarpoolSpec};
pub use status::{CarpoolStatus, carpool_status_name};
