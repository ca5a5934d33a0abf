//! The tests of carpool-dynamics, in one test binary (one link of the crate instead of
//! one per file): a module per topic, `common` holds the shared helpers. The crate has no
//! unit tests of its own (its `[lib]` has `test = false`): everything here goes through
//! its public API.

mod common;
mod dual;
mod handling_limit;
mod jacobian;
mod math;
mod models;
mod textfile;
mod tire;
mod validation;
