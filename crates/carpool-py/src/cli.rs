//! The `carpool` command line inside the extension: the console script `carpool` and
//! `python -m carpool` (`carpool/__main__.py`) run it, so that a pip-installed carpool
//! has `carpool serve | bench | rollout | check-config` without a cargo build.

use pyo3::prelude::*;

use crate::errors::{CoreError, call_detached};

/// Runs the command line on `argv` (the program name first) with the GIL released, as
/// the `carpool` binary would: it prints to the process's stdout and stderr and returns
/// the exit status. `serve` runs until SIGINT or SIGTERM.
#[pyfunction]
fn cli_main(py: Python<'_>, argv: Vec<String>) -> PyResult<u8> {
    call_detached(py, move || Ok::<_, CoreError>(carpool_cli::run(argv)))
}

/// Adds the command line to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(cli_main, m)?)
}
