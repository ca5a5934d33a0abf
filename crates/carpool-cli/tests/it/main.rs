//! The integration tests of carpool-cli, in one test binary (one link of the crate and
//! its dependencies instead of one per file): a module per topic. They run the `carpool`
//! binary (`CARGO_BIN_EXE_carpool`).

mod configs;
mod serve_args;
