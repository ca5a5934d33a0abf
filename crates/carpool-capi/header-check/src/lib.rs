//! Nothing but a home for `tests/header.rs`: the check that the committed
//! `include/carpool.h` is what cbindgen generates from `crates/carpool-capi` (see
//! `Cargo.toml` for why it is a workspace of its own).
