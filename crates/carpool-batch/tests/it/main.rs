//! The integration tests of carpool-batch, in one test binary (one link of the crate and
//! its dependencies instead of one per file): a module per topic, `common` holds the
//! shared helpers. Tests that read process-wide state (the process's threads, a counting
//! allocator) run alone in a child process of this binary ([`common::run_alone`]).

mod allocation;
mod autoreset;
mod bad_input;
mod common;
mod determinism;
mod history;
mod panic_message;
mod panic_safety;
mod pool_threads;
mod step_envs;
mod stepper;
mod task;
