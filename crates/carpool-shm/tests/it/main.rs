//! The integration tests of carpool-shm, in one test binary (one link of the crate and
//! its dependencies instead of one per file): a module per topic, `common` holds the
//! shared helpers. Servers run as child processes of `carpool-shm-tool`
//! (`CARGO_BIN_EXE_carpool-shm-tool`).

mod check;
mod common;
mod reply;
mod session;
mod shm;
mod step_envs;
