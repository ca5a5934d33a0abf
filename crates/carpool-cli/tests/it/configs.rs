//! The shipped task configs agree with the code, and `carpool check-config` rejects bad
//! files with exit status 2 and a message naming the file, the key and the value.

use std::path::{Path, PathBuf};
use std::process::Command;

use carpool_env::{LaneKeeping, TaskConfig};

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn tasks_dir() -> PathBuf {
    repo_root().join("configs/tasks")
}

/// A scratch file in a directory of this test process's own, under the target directory
/// (cargo's scratch space for integration tests), so runs leave nothing in /tmp.
fn scratch(name: &str, text: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("carpool-cli-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn check_config(path: &Path) -> (Option<i32>, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_carpool")).arg("check-config").arg(path).output().unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn default_task_file_equals_the_code_default() {
    let cfg = TaskConfig::from_file(&tasks_dir().join("lane_keeping.toml")).unwrap();
    assert_eq!(cfg, TaskConfig::default());
}

#[test]
fn shipped_task_files_build() {
    let nominal = TaskConfig::from_file(&tasks_dir().join("lane_keeping_nominal.toml")).unwrap();
    assert!(!nominal.randomization.enabled);
    let mut expected = TaskConfig::default();
    expected.id = "carpool/LaneKeepingNominal-v0".to_owned();
    expected.randomization.enabled = false;
    assert_eq!(nominal, expected);

    let oval = TaskConfig::from_file(&tasks_dir().join("oval.toml")).unwrap();
    let task = LaneKeeping::new(oval).unwrap();
    let road = &task.roads()[0];
    assert!(road.is_closed());
    let expected_len = 400.0 + 2.0 * std::f64::consts::PI * 80.0;
    assert!((road.length_m() - expected_len).abs() < 1e-9, "{}", road.length_m());
    // The inlined road is the same as configs/roads/oval.toml.
    let file = carpool_env::road::RoadSpec::from_toml_file(repo_root().join("configs/roads/oval.toml")).unwrap();
    assert_eq!(task.config().road.spec, file);
}

#[test]
fn check_config_prints_the_resolved_config() {
    let (code, stdout, stderr) = check_config(&tasks_dir().join("lane_keeping_nominal.toml"));
    assert_eq!(code, Some(0), "{stderr}");
    let mut expected = TaskConfig::default();
    expected.id = "carpool/LaneKeepingNominal-v0".to_owned();
    expected.randomization.enabled = false;
    assert_eq!(TaskConfig::from_toml_str("stdout", &stdout).unwrap(), expected);
}

#[test]
fn check_config_unknown_key_exits_2_naming_file_key_value() {
    let p = scratch("unknown_key.toml", "dt_s = 0.05\n[reward]\nlaterall = 2.5\n");
    let (code, stdout, stderr) = check_config(&p);
    assert_eq!(code, Some(2), "stdout: {stdout}\nstderr: {stderr}");
    assert!(stderr.contains("unknown_key.toml"), "file not named: {stderr}");
    assert!(stderr.contains("laterall"), "key not named: {stderr}");
    assert!(stderr.contains("2.5"), "value not named: {stderr}");
    assert!(stdout.is_empty());
}

#[test]
fn check_config_negative_dt_exits_2_naming_file_key_value() {
    let p = scratch("negative_dt.toml", "dt_s = -0.05\n");
    let (code, stdout, stderr) = check_config(&p);
    assert_eq!(code, Some(2), "stdout: {stdout}\nstderr: {stderr}");
    assert!(stderr.contains("negative_dt.toml"), "file not named: {stderr}");
    assert!(stderr.contains("dt_s"), "key not named: {stderr}");
    assert!(stderr.contains("-0.05"), "value not named: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}

#[test]
fn check_config_missing_file_exits_2() {
    let (code, _, stderr) = check_config(&tasks_dir().join("no_such_task.toml"));
    assert_eq!(code, Some(2), "{stderr}");
    assert!(stderr.contains("no_such_task.toml"), "{stderr}");
}

#[test]
fn bench_json_and_rollout_csv() {
    let exe = env!("CARGO_BIN_EXE_carpool");
    let out = Command::new(exe)
        .args(["bench", "--num-envs", "3,17", "--threads", "1", "--steps", "5", "--warmup", "2", "--json"])
        .args(["--report-memory"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), 2, "{stdout}");
    for (line, n) in lines.iter().zip([3, 17]) {
        assert!(line.starts_with('{') && line.contains(&format!("\"num_envs\":{n}")), "{line}");
        assert!(line.contains("\"env_steps_per_s\"") && line.contains("\"hwm_kib\""), "{line}");
    }
    let out = Command::new(exe)
        .args(["bench", "--num-envs", "9", "--threads", "1", "--steps", "3", "--mode", "integrate", "--json"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("\"mode\":\"integrate\""));

    let csv = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("carpool-cli-rollout-{}.csv", std::process::id()));
    let out = Command::new(exe)
        .arg("rollout")
        .arg("--config")
        .arg(tasks_dir().join("oval.toml"))
        .args(["--num-envs", "16", "--steps", "40", "--threads", "1", "--quiet", "--out"])
        .arg(&csv)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = std::fs::read_to_string(&csv).unwrap();
    let rows: Vec<&str> = text.lines().collect();
    assert_eq!(rows[0], "step,mean_reward,frac_terminated,frac_truncated,frac_done");
    assert_eq!(rows.len(), 41);
    for r in &rows[1..] {
        let v: Vec<f64> = r.split(',').map(|x| x.parse().unwrap()).collect();
        assert_eq!(v.len(), 5);
        assert!(v.iter().all(|x| x.is_finite()));
        assert!((0.0..=1.0).contains(&v[4]));
    }
    std::fs::remove_file(&csv).ok();
}

#[test]
fn bad_arguments_do_not_panic() {
    let exe = env!("CARGO_BIN_EXE_carpool");
    let out = Command::new(exe).args(["bench", "--num-envs", "0"]).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(!String::from_utf8_lossy(&out.stderr).contains("panicked"));
    let p = scratch("bad_bench.toml", "substeps = 0\n");
    let out = Command::new(exe).args(["bench", "--num-envs", "4", "--config"]).arg(&p).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("substeps"));
}

/// Runs check-config on `text` (written to `name`) and asserts exit 2 with a message naming
/// the file and every one of `parts`, and no panic or abort.
#[track_caller]
fn rejected(name: &str, text: &str, parts: &[&str]) -> String {
    let p = scratch(name, text);
    let (code, stdout, stderr) = check_config(&p);
    assert_eq!(code, Some(2), "stdout: {stdout}\nstderr: {stderr}");
    assert!(stderr.contains(name), "file not named: {stderr}");
    for part in parts {
        assert!(stderr.contains(part), "`{part}` not named: {stderr}");
    }
    assert!(!stderr.contains("panicked") && stdout.is_empty(), "{stderr}");
    stderr
}

#[test]
fn check_config_type_error_inside_the_road_spec_names_the_key() {
    let text = "[road.spec]\nkind = \"generated\"\nlength_m = [1.0, 2.0]\nmax_curvature_1pm = 0.01\nmax_curvature_rate_1pm2 = 0.001\n";
    rejected(
        "road_type.toml",
        text,
        &["line 3", "`road.spec.length_m` = [1.0, 2.0]", "invalid type: sequence, expected f64"],
    );
}

#[test]
fn check_config_bad_tire_or_friction_names_file_key_and_value() {
    rejected("tire.toml", "tire = \"slick\"\n", &["`tire` = \"slick\"", "unknown variant `slick`"]);
    for (i, (v, shown)) in [("0.0", "0"), ("-0.5", "-0.5"), ("nan", "NaN"), ("inf", "inf")].iter().enumerate() {
        rejected(
            &format!("friction_{i}.toml"),
            &format!("tire = \"fiala\"\nfriction = {v}\n"),
            &[&format!("`friction` = {shown}")],
        );
    }
}

#[test]
fn check_config_huge_sizes_are_errors_not_aborts() {
    rejected("pool.toml", "[road]\npool_size = 9223372036854775807\n", &["`road.pool_size` = 9223372036854775807"]);
    rejected("substeps.toml", "substeps = 4000000000\n", &["`substeps` = 4000000000"]);
    rejected(
        "ds.toml",
        "[road.spec]\nkind = \"generated\"\nlength_m = 1500.0\nmax_curvature_1pm = 0.01\nmax_curvature_rate_1pm2 = 0.001\nds_m = 1e-6\n",
        &["`road.spec.ds_m` = 1e-6"],
    );
    rejected(
        "zero.toml",
        "[road.spec]\nkind = \"csv\"\npath = \"/dev/zero\"\n",
        &["`road.spec.path`", "/dev/zero", "not a regular file"],
    );
    rejected("speed.toml", "speed_mps = 1e39\n", &["`speed_mps` = 1e39"]);
}

fn carpool(args: &[&str]) -> (Option<i32>, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_carpool")).args(args).output().unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn check_config_takes_a_builtin_id_and_a_split() {
    let (code, out, err) = carpool(&["check-config", "carpool/LaneKeepingHard-v0", "--split", "extreme"]);
    assert_eq!(code, Some(0), "{err}");
    let resolved = TaskConfig::from_toml_str("stdout", &out).unwrap();
    assert_eq!(resolved.randomization.presets.len(), 1);
    assert_eq!(resolved.randomization.presets[0].name, "light_truck");
    assert!(resolved.splits.is_empty());

    let file = tasks_dir().join("lane_keeping.toml");
    let (code, _, err) = carpool(&["check-config", file.to_str().unwrap(), "--split", "holdout"]);
    assert_eq!(code, Some(2));
    assert!(err.contains("lane_keeping.toml") && err.contains("holdout") && err.contains("extreme"), "{err}");
}
