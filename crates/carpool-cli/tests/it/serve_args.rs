//! `carpool serve` rejects bad engine spin budgets before it builds or binds anything,
//! naming the flag and the value.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Runs `carpool serve` with `args`; its exit code and stderr. A server that accepted
/// the arguments would serve until stopped: it is killed after 60 s and the test fails,
/// so a regression cannot hang the suite.
fn serve(args: &[&str]) -> (Option<i32>, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_carpool"))
        .arg("serve")
        .args(["--service", "carpool-test-serve-args-never-bound", "--num-envs", "8", "--quiet"])
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > Duration::from_secs(60) {
            child.kill().unwrap();
            child.wait().unwrap();
            panic!("`carpool serve {}` accepted its arguments and served", args.join(" "));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let out = child.wait_with_output().unwrap();
    (out.status.code(), String::from_utf8_lossy(&out.stderr).into_owned())
}

#[test]
fn bad_pool_spin_budgets_are_rejected_naming_flag_and_value() {
    let (code, err) = serve(&["--pool-spin-us", "20000"]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("--pool-spin-us") && err.contains("20000") && err.contains("10000"), "{err}");
    let (code, err) = serve(&["--pool-spin-us", "200,50000"]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("200,50000"), "{err}");
    // Three values in one occurrence: ours to reject (clap's `num_args` counts occurrences).
    let (code, err) = serve(&["--pool-spin-us", "1,2,3"]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("--pool-spin-us") && err.contains("1,2,3") && err.contains("HELPER,CALLER"), "{err}");
    // Negative and non-numeric values are clap's to reject (exit 2), naming the value.
    let (code, err) = serve(&["--pool-spin-us=-5"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("-5") && err.contains("--pool-spin-us"), "{err}");
    let (code, err) = serve(&["--pool-spin-us", "fast"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("fast"), "{err}");
}
