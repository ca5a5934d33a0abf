//! Config bounds (issue 16, issue 15's bad input): sizes that scale memory or time are
//! rejected before anything is allocated, absurd finite values are rejected by physical
//! ranges, randomized draws stay within their fixed value's range, and every error names
//! the file, the key and the value.

use std::path::{Path, PathBuf};

use carpool_env::limits::{MAX_HISTORY_STEPS, MAX_POOL_SIZE, MAX_TABLE_SAMPLES};
use carpool_env::road::{RoadPool, RoadPoolSpec, RoadSpec};
use carpool_env::{LaneKeeping, TaskConfig};

const FILE: &str = "configs/tasks/mine.toml";

/// The error of parsing, validating and building `text` as a task read from [`FILE`].
fn error(text: &str) -> String {
    match TaskConfig::from_toml_str(FILE, text) {
        Err(e) => e.to_string(),
        Ok(cfg) => match LaneKeeping::with_origin(FILE, cfg) {
            Err(e) => e.to_string(),
            Ok(_) => panic!("accepted:\n{text}"),
        },
    }
}

/// Asserts the error of `text` names the file and every one of `parts`.
#[track_caller]
fn rejects(text: &str, parts: &[&str]) -> String {
    let msg = error(text);
    assert!(msg.contains(FILE), "file not named: {msg}");
    for p in parts {
        assert!(msg.contains(p), "`{p}` not named: {msg}");
    }
    msg
}

/// The same through a table (the Python path: a dict or a file with overrides).
#[track_caller]
fn rejects_table(text: &str, parts: &[&str]) -> String {
    let table: toml::Table = toml::from_str(text).unwrap();
    let msg = match TaskConfig::from_table(FILE, table) {
        Err(e) => e.to_string(),
        Ok(cfg) => LaneKeeping::with_origin(FILE, cfg).map(|_| ()).unwrap_err().to_string(),
    };
    assert!(msg.contains(FILE), "file not named: {msg}");
    for p in parts {
        assert!(msg.contains(p), "`{p}` not named: {msg}");
    }
    msg
}

fn scratch(name: &str, text: &[u8]) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("carpool-env-limits-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

// ----- sizes that scale memory or time -----

#[test]
fn a_huge_pool_is_rejected_before_it_is_built() {
    rejects("[road]\npool_size = 9223372036854775807\n", &["`road.pool_size` = 9223372036854775807", "100000"]);
    // Within the count bound, but too many samples in all: 100000 × 3001.
    let msg = rejects(&format!("[road]\npool_size = {MAX_POOL_SIZE}\n"), &["`road.pool_size` = 100000"]);
    assert!(msg.contains(&MAX_TABLE_SAMPLES.to_string()), "{msg}");
    // The pool itself checks too (for callers without a task config).
    let spec = RoadPoolSpec::new(RoadSpec::default(), usize::MAX);
    let msg = RoadPool::build(&spec, 0).unwrap_err().to_string();
    assert!(msg.contains("`count`"), "{msg}");
}

#[test]
fn long_roads_and_fine_spacings_are_rejected_before_allocation() {
    for (len, want) in [("1e9", "must be a finite number in [0, 10000000]"), ("1e300", "[0, 10000000]")] {
        rejects(
            &format!(
                "[road.spec]\nkind = \"generated\"\nlength_m = {len}\nmax_curvature_1pm = 0.01\nmax_curvature_rate_1pm2 = 0.001\n"
            ),
            &["`road.spec.length_m`", want],
        );
    }
    // 1e7 m is a legal length, but 2e7 samples at 0.5 m are not.
    rejects(
        "[road.spec]\nkind = \"generated\"\nlength_m = 1e7\nmax_curvature_1pm = 0.01\nmax_curvature_rate_1pm2 = 0.001\n",
        &["`road.spec.length_m` = 10000000", "20000001 table samples", "10000000"],
    );
    rejects(
        "[road.spec]\nkind = \"generated\"\nlength_m = 1500.0\nmax_curvature_1pm = 0.01\nmax_curvature_rate_1pm2 = 0.001\nds_m = 1e-6\n",
        &["`road.spec.ds_m` = 1e-6", "[0.001, 1000]"],
    );
    // Tiny segments would make a billion pieces.
    rejects(
        "[road.spec]\nkind = \"generated\"\nlength_m = 1500.0\nmax_curvature_1pm = 0.01\nmax_curvature_rate_1pm2 = 0.001\nmin_segment_length_m = 1e-9\n",
        &["`road.spec.min_segment_length_m`", "1000000 pieces"],
    );
    // A segment road: an arc of 1e300 rad, and a fine spacing of a long fixed road.
    let arc = "[road.spec]\nkind = \"segments\"\n[[road.spec.segments]]\nkind = \"arc\"\nradius_m = 100.0\nangle_rad = 1e300\ndirection = \"left\"\n";
    rejects(arc, &["`road.spec.segments[0].angle_rad` = 1e300", "makes an arc 1e302 m long"]);
    // Segments each within the bound, too long together.
    let two = "[[road.spec.segments]]\nkind = \"straight\"\nlength_m = 6e6\n".repeat(2);
    rejects(
        &format!("[road.spec]\nkind = \"segments\"\nds_m = 1000.0\n{two}"),
        &["road.spec.segments total length_m", "= 12000000"],
    );
    let long = "[road]\npool_size = 1\n[road.spec]\nkind = \"segments\"\nds_m = 0.001\n[[road.spec.segments]]\nkind = \"straight\"\nlength_m = 100000.0\n";
    rejects(long, &["`road.spec.ds_m` = 0.001", "table samples"]);
}

#[test]
fn point_files_are_read_with_a_size_cap() {
    let csv = |path: &str| format!("[road]\npool_size = 1\n[road.spec]\nkind = \"csv\"\npath = \"{path}\"\n");
    rejects(&csv("/dev/zero"), &["`road.spec.path`", "/dev/zero", "not a regular file"]);
    let big = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("carpool-env-limits-big-{}.csv", std::process::id()));
    std::fs::File::create(&big).unwrap().set_len((64 << 20) + 1).unwrap(); // sparse
    rejects(&csv(big.to_str().unwrap()), &["`road.spec.path`", big.to_str().unwrap(), "67108865 bytes", "67108864"]);
    std::fs::remove_file(&big).ok();
    let many: String = (0..1_000_001).map(|i| format!("{i}.0,0.0\n")).collect();
    let p = scratch("many.csv", many.as_bytes());
    rejects(&csv(p.to_str().unwrap()), &["`road.spec.path`", "many.csv", "line 1000001", "more than 1000000 points"]);
    let p = scratch("far.csv", b"0,0\n1,0\n2,1e300\n");
    rejects(&csv(p.to_str().unwrap()), &["far.csv", "line 3", "`y_m` = 1e300", "10000000"]);
    // A task file of /dev/zero is an error too, not an abort.
    let msg = TaskConfig::from_file(std::path::Path::new("/dev/zero")).unwrap_err().to_string();
    assert!(msg.contains("/dev/zero") && msg.contains("not a regular file"), "{msg}");
}

#[test]
fn steps_substeps_and_previews_are_bounded() {
    rejects("substeps = 4000000000\n", &["`substeps` = 4000000000", "[1, 10000]"]);
    rejects("max_episode_steps = 4000000000\n", &["`max_episode_steps` = 4000000000", "1000000"]);
    rejects(
        "[observation]\npreview_distances_m = [0.0, 1e300]\n",
        &["`observation.preview_distances_m[1]` = 1e300", "10000"],
    );
    let many = vec!["1.0"; 17].join(", ");
    rejects(
        &format!("[observation]\npreview_distances_m = [{many}]\n"),
        &["observation.preview_distances_m", "17 distances"],
    );
    // History: an integer in [0, MAX_HISTORY_STEPS], by file and by table.
    let bound = format!("[0, {MAX_HISTORY_STEPS}]");
    for (text, why) in [
        ("65", bound.as_str()),
        ("4000000000", bound.as_str()),
        ("-1", "expected u32"),
        ("2.5", "expected u32"),
        ("\"4\"", "expected u32"),
    ] {
        let toml = format!("[observation]\nhistory_steps = {text}\n");
        rejects(&toml, &[&format!("`observation.history_steps` = {text}"), why]);
        rejects_table(&toml, &["observation.history_steps", text, why]);
    }
    let presets = vec!["{ name = \"suv\" }"; 1025].join(", ");
    rejects(&format!("[randomization]\npresets = [{presets}]\n"), &["randomization.presets", "1025 presets"]);
    rejects("vehicle = \"/dev/zero\"\n", &["`vehicle` = \"/dev/zero\"", "not a regular file"]);
}

// ----- physical ranges: nothing accepted gives inf or NaN -----

#[test]
fn absurd_finite_values_are_rejected() {
    rejects("dt_s = 1e300\n", &["`dt_s` = 1e300", "[0.0001, 1]"]);
    rejects("speed_mps = 1e39\n", &["`speed_mps` = 1e39", "150"]);
    rejects("[init]\nlateral_offset_m = 1e20\n", &["`init.lateral_offset_m` = 1e20", "lane width"]);
    rejects("[init]\nheading_offset_rad = 1e300\n", &["`init.heading_offset_rad` = 1e300", "π"]);
    rejects("[action]\nmax_accel_mps2 = 1e300\n", &["`action.max_accel_mps2`"]);
    rejects("[action]\nmax_speed_mps = 1e300\n", &["`action.max_speed_mps`"]);
    rejects("[action]\nactuator_lag_s = 1e300\n", &["`action.actuator_lag_s`"]);
    rejects("[action]\nsteer_rate_limit_radps = 1e300\n", &["`action.steer_rate_limit_radps`"]);
    rejects("[reward]\nlateral = 1e300\n", &["`reward.lateral` = 1e300", "1000000"]);
    rejects("[reward]\noff_lane_penalty = 1e300\n", &["`reward.off_lane_penalty`"]);
    rejects("[low_speed_blend]\nrelaxation_s = 1e-300\n", &["`low_speed_blend.relaxation_s`"]);
    rejects("[low_speed_blend]\nblend_speed_mps = 1e300\n", &["`low_speed_blend.blend_speed_mps`"]);
    rejects(
        "[road.spec]\nkind = \"generated\"\nlength_m = 1500.0\nmax_curvature_1pm = 0.01\nmax_curvature_rate_1pm2 = 0.001\nlane_width_m = 1e-300\n",
        &["`road.spec.lane_width_m`", "[0.1, 100]"],
    );
    rejects(
        "[road.spec]\nkind = \"generated\"\nlength_m = 1500.0\nmax_curvature_1pm = 0.01\nmax_curvature_rate_1pm2 = 1e300\n",
        &["`road.spec.max_curvature_rate_1pm2`"],
    );
    let start = "[road.spec]\nkind = \"segments\"\nstart = { x_m = 1e300 }\n[[road.spec.segments]]\nkind = \"straight\"\nlength_m = 100.0\n";
    rejects(start, &["`road.spec.start.x_m` = 1e300"]);
    let curve = "[road.spec]\nkind = \"segments\"\nds_m = 0.01\n[[road.spec.segments]]\nkind = \"arc\"\nradius_m = 0.05\nangle_deg = 90.0\ndirection = \"left\"\n";
    rejects(curve, &["road.spec.segments[0] curvature", "= 20 1/m", "<= 10"]);
    let id = format!("id = \"{}\"\n", "x".repeat(300));
    rejects(&id, &["`id` = 300 bytes", "256"]);
}

#[test]
fn the_lateral_offset_is_bounded_by_the_lane_width_key() {
    let msg =
        rejects("[init]\nlateral_offset_m = 4.0\n", &["`init.lateral_offset_m` = 4", "road.spec.lane_width_m = 3.5"]);
    assert!(msg.contains("[0, 3.5]"), "{msg}");
    let cfg = TaskConfig::from_toml_str(FILE, "[init]\nlateral_offset_m = 3.5\n").unwrap();
    LaneKeeping::with_origin(FILE, cfg).unwrap();
}

// ----- randomized parameters obey their fixed value's range -----

#[test]
fn randomized_draws_stay_within_the_fixed_range() {
    // The case: an absolute negative speed.
    let msg = rejects(
        "[randomization.speed]\ndist = \"uniform\"\nlow = -5.0\nhigh = -1.0\nrelative = false\n",
        &["`randomization.speed` = [-5, -1]", "[0, 150] m/s"],
    );
    assert!(msg.contains("relative = false"), "{msg}");
    // Relative: factors of the nominal 20 m/s up to 10 give 200 m/s.
    rejects(
        "[randomization.speed]\ndist = \"uniform\"\nlow = 0.5\nhigh = 10.0\n",
        &["randomization.speed", "[10, 200] m/s"],
    );
    // Without the blend the speed must stay above 0.
    rejects(
        "[low_speed_blend]\nblend_speed_mps = 0.0\n[randomization.speed]\ndist = \"uniform\"\nlow = 0.0\nhigh = 1.0\n",
        &["randomization.speed", "low-speed blend off"],
    );
    rejects(
        "[randomization.friction]\ndist = \"uniform\"\nlow = 0.001\nhigh = 1.0\nrelative = false\n",
        &["`randomization.friction` = [0.001, 1]", "[0.01, 10]"],
    );
    rejects(
        "friction = 5.0\n[randomization.friction]\ndist = \"uniform\"\nlow = 1.0\nhigh = 3.0\n",
        &["randomization.friction", "[5, 15]"],
    );
    rejects(
        "[randomization.actuator_lag_s]\ndist = \"uniform\"\nlow = 0.0\nhigh = 100.0\nrelative = false\n",
        &["randomization.actuator_lag_s", "[0, 10] s"],
    );
    rejects(
        "[randomization.obs_noise]\ndist = \"uniform\"\nlow = 0.0\nhigh = 0.1\n",
        &["randomization.obs_noise.relative", "relative = false"],
    );
    rejects(
        "[randomization.obs_noise]\ndist = \"uniform\"\nlow = 0.0\nhigh = 1e6\nrelative = false\n",
        &["randomization.obs_noise", "[0, 10]"],
    );
    // Vehicle draws, checked against each base vehicle once the presets are loaded.
    rejects(
        "[randomization.mass]\ndist = \"uniform\"\nlow = 0.5\nhigh = 1e300\n",
        &["randomization.mass", "mass_kg of the task's vehicle", "1000000"],
    );
    rejects(
        "[randomization.c_alpha_front]\ndist = \"uniform\"\nlow = 1e-9\nhigh = 1.0\n",
        &["randomization.c_alpha_front", "c_alpha_front_n_per_rad"],
    );
    rejects(
        "[randomization.mass]\ndist = \"uniform\"\nlow = 1.0\nhigh = 100.0\n[randomization.yaw_inertia]\ndist = \"uniform\"\nlow = 1.0\nhigh = 1e6\n",
        &["randomization.yaw_inertia", "yaw_inertia_kgm2"],
    );
    rejects(
        "[randomization]\npresets = [{ name = \"suv\", weight = 1e300 }]\n",
        &["randomization.presets[0].weight", "1e300"],
    );
    // Off, nothing is drawn and nothing is checked.
    let cfg = TaskConfig::from_toml_str(
        FILE,
        "[randomization]\nenabled = false\n[randomization.mass]\ndist = \"uniform\"\nlow = 0.5\nhigh = 1e300\n",
    )
    .unwrap();
    LaneKeeping::with_origin(FILE, cfg).unwrap();
}

// ----- issue 15: tire and friction -----

#[test]
fn bad_tire_and_friction_name_file_key_and_value() {
    for (v, shown) in [
        ("0.0", "= 0"),
        ("-1.0", "= -1"),
        ("nan", "= NaN"),
        ("inf", "= inf"),
        ("-inf", "= -inf"),
        ("1e-300", "= 1e-300"),
    ] {
        for text in [format!("friction = {v}\n"), format!("tire = \"fiala\"\nfriction = {v}\n")] {
            rejects(&text, &[&format!("`friction` {shown}"), "[0.01, 10]"]);
            rejects_table(&text, &["`friction`", "[0.01, 10]"]);
        }
    }
    rejects("tire = \"bogus\"\n", &["line 1", "`tire` = \"bogus\"", "unknown variant `bogus`", "`linear`", "`fiala`"]);
    rejects_table("tire = \"bogus\"\n", &["`tire` = \"bogus\"", "unknown variant `bogus`"]);
    rejects_table("tire = 3\n", &["`tire` = 3"]);
}

// ----- every error names file, key and value -----

#[test]
fn type_errors_inside_the_road_spec_name_the_key() {
    let text = "[road.spec]\nkind = \"generated\"\nlength_m = [1.0]\nmax_curvature_1pm = 0.01\nmax_curvature_rate_1pm2 = 0.001\n";
    rejects(text, &["line 3", "`road.spec.length_m` = [1.0]", "invalid type: sequence, expected f64"]);
    rejects_table(text, &["`road.spec.length_m` = [1.0]", "invalid type: sequence, expected f64"]);
    // Inside a segment of the list, with the kind after the field.
    let seg = "[road.spec]\nkind = \"segments\"\n[[road.spec.segments]]\nlength_m = \"long\"\nkind = \"straight\"\n";
    rejects(seg, &["line 4", "`road.spec.segments[0].length_m` = \"long\"", "expected f64"]);
    rejects_table(seg, &["`road.spec.segments[0].length_m` = \"long\""]);
    // Unknown keys, and keys of another kind.
    rejects(
        "[road.spec]\nkind = \"generated\"\nlenght_m = 3.0\n",
        &["`road.spec.lenght_m` = 3.0", "unknown field `lenght_m`"],
    );
    let msg = rejects(
        "[road.spec]\nkind = \"generated\"\npath = \"x.csv\"\n",
        &["`road.spec.path` = \"x.csv\"", "unknown field `path`"],
    );
    assert!(msg.contains("`length_m`"), "the expected keys are listed: {msg}");
    // A key read before `kind` (keys come sorted) is checked once the kind is known.
    rejects(
        "[road.spec]\nkind = \"generated\"\nclosed = true\n",
        &["road.spec", "unknown field `closed` for kind = \"generated\""],
    );
    rejects("[road.spec]\nkind = \"oval\"\n", &["`road.spec.kind` = \"oval\"", "unknown variant `oval`"]);
    rejects("[road.spec]\nkind = \"generated\"\n", &["road.spec", "missing field `length_m`"]);
    rejects(
        "[road.spec]\nkind = \"segments\"\n[[road.spec.segments]]\nkind = \"arc\"\nradius_m = 5.0\n",
        &["road.spec.segments[0]", "missing field `direction`"],
    );
    // The road files of configs/roads/ still read.
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/roads");
    for name in ["generated.toml", "oval.toml", "points.toml", "s_curves.toml"] {
        RoadSpec::from_toml_file(root.join(name)).unwrap();
    }
    let msg = RoadSpec::from_toml_str("kind = \"segments\"\nsegments = 3\n").unwrap_err().to_string();
    assert!(msg.contains("`segments` = 3") && msg.contains("line 2"), "{msg}");
}

#[test]
fn road_errors_at_build_name_file_and_key() {
    let seg = "[road.spec]\nkind = \"segments\"\n[[road.spec.segments]]\nkind = \"straight\"\nlength_m = 10.0\n[[road.spec.segments]]\nkind = \"straight\"\nlength_m = -1.0\n";
    rejects(seg, &["`road.spec.segments[1].length_m` = -1"]);
    rejects_table(seg, &["`road.spec.segments[1].length_m` = -1"]);
    let p = scratch("bad.csv", b"x_m,y_m\n0,0\n1,oops\n");
    let csv = format!("[road.spec]\nkind = \"csv\"\npath = \"{}\"\n", p.display());
    rejects(&csv, &["`road.spec.path`", "bad.csv", "line 3", "`y_m` = `oops`"]);
    rejects_table(&csv, &["`road.spec.path`", "bad.csv", "line 3"]);
    rejects(
        "[road.spec]\nkind = \"csv\"\npath = \"/nonexistent/p.csv\"\n",
        &["`road.spec.path`", "/nonexistent/p.csv"],
    );
    let open_oval = "[road.spec]\nkind = \"segments\"\nclosed = true\n[[road.spec.segments]]\nkind = \"straight\"\nlength_m = 10.0\n";
    rejects(open_oval, &["`road.spec.closed` = true", "does not close"]);
}

#[test]
fn vehicle_preset_errors_name_the_task_file_key_and_preset_file() {
    rejects("vehicle = \"hovercraft\"\n", &["`vehicle` = \"hovercraft\"", "unknown vehicle preset"]);
    let sedan = carpool_dynamics::preset::BUILTIN.iter().find(|(n, _)| *n == "sedan").unwrap().1;
    let p = scratch("heavy.toml", sedan.replace("mass_kg = 1573.0", "mass_kg = 1e300").as_bytes());
    let text = format!("vehicle = \"{}\"\n", p.display());
    rejects(&text, &["`vehicle`", "heavy.toml", "`mass_kg` = 1e300", "[0.1, 1000000] kg"]);
    let p = scratch("typo.toml", sedan.replace("mass_kg", "mass_kgg").as_bytes());
    let text = format!("[randomization]\npresets = [{{ name = \"suv\" }}, {{ name = \"{}\" }}]\n", p.display());
    rejects(&text, &["`randomization.presets[1].name`", "typo.toml", "mass_kgg"]);
}

#[test]
fn the_shipped_configs_are_within_every_bound() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/tasks");
    for entry in std::fs::read_dir(root).unwrap() {
        let path = entry.unwrap().path();
        let cfg = TaskConfig::from_file(&path).unwrap();
        LaneKeeping::with_origin(&path.display().to_string(), cfg).unwrap();
    }
}
