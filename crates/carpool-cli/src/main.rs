//! The `carpool` binary: the command line of [`carpool_cli`].

use std::process::ExitCode;

fn main() -> ExitCode {
    ExitCode::from(carpool_cli::run(std::env::args_os()))
}
