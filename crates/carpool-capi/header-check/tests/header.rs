//! The committed `include/carpool.h` is what cbindgen makes of `crates/carpool-capi` now.
//!
//! After changing the C API, regenerate it with
//! `CARPOOL_BLESS=1 cargo test --release --manifest-path crates/carpool-capi/header-check/Cargo.toml --target-dir target/header-check`
//! and commit it.

use std::path::PathBuf;

#[test]
fn committed_header_is_current() {
    let krate = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let committed = krate.join("../../include/carpool.h");
    let config = cbindgen::Config::from_file(krate.join("cbindgen.toml")).expect("cbindgen.toml");
    let mut fresh = Vec::new();
    cbindgen::Builder::new()
        .with_crate(&krate)
        .with_config(config)
        .generate()
        .expect("cbindgen generates the header")
        .write(&mut fresh);
    let fresh = String::from_utf8(fresh).expect("UTF-8 header");
    if std::env::var_os("CARPOOL_BLESS").is_some() {
        std::fs::write(&committed, &fresh).expect("write include/carpool.h");
        return;
    }
    let old = std::fs::read_to_string(&committed).unwrap_or_default();
    assert!(
        old == fresh,
        "include/carpool.h differs from what cbindgen generates from crates/carpool-capi; regenerate it with \
         `CARPOOL_BLESS=1 cargo test --release --manifest-path crates/carpool-capi/header-check/Cargo.toml \
         --target-dir target/header-check` (from the repository root) and commit it"
    );
}
