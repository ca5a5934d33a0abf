//! The integration tests of carpool-env, in one test binary (one link of the crate and
//! its dependencies instead of one per file): a module per topic.

mod config_limits;
mod controllers;
mod mpc;
mod road;
mod tasks;
