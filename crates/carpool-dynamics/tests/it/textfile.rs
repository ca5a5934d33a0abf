//! Capped reads of config files (`carpool_dynamics::textfile`): devices, directories and
//! files over the cap are refused with the reason.

use std::path::Path;

use carpool_dynamics::textfile::{read_bytes_capped, read_text_capped};

#[test]
fn devices_directories_and_big_files_are_refused() {
    let dev = read_bytes_capped(Path::new("/dev/zero"), 1024).unwrap_err();
    assert!(dev.contains("not a regular file"), "{dev}");
    let dir = read_bytes_capped(&std::env::temp_dir(), 1024).unwrap_err();
    assert!(dir.contains("not a regular file") || dir.contains("directory"), "{dir}");
    let p = std::env::temp_dir().join(format!("carpool-textfile-{}.txt", std::process::id()));
    std::fs::write(&p, "x".repeat(100)).unwrap();
    assert_eq!(read_text_capped(&p, 100).unwrap().len(), 100);
    let big = read_text_capped(&p, 99).unwrap_err();
    assert!(big.contains("100 bytes") && big.contains("99"), "{big}");
    std::fs::remove_file(&p).ok();
}
