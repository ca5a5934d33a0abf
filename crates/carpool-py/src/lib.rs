//! `carpool._core`: the pyo3 extension module behind the `carpool` Python package.
//!
//! Thin by design: convert arguments, release the GIL, call the carpool crates,
//! map their typed errors to Python exceptions ([`errors`]). No physics here.

pub mod actions;
pub mod args;
pub mod cli;
pub mod controllers;
pub mod dynamics;
pub mod engine;
pub mod errors;
pub mod infos;
pub mod jacobians;
pub mod render;
pub mod shm_client;
pub mod step_outputs;
pub mod task_config;

use pyo3::prelude::*;

/// The extension module.
#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    errors::register(m)?;
    actions::register(m)?;
    dynamics::register(m)?;
    jacobians::register(m)?;
    engine::register(m)?;
    shm_client::register(m)?;
    controllers::register(m)?;
    infos::register(m)?;
    cli::register(m)?;
    Ok(())
}
