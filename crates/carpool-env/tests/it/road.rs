//! Roads: exactness of the table and the projection, closure, O(1) walking and its
//! fallback, the generator's bounds and reproducibility, point files, and every validation
//! error.

use std::f64::consts::{FRAC_PI_2, PI, TAU};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use carpool_dynamics::{F64x8, LANES};
use carpool_env::road::{
    MAX_WALK_STEPS, Road, RoadCursor, RoadError, RoadExtent, RoadPool, RoadPoolSpec, RoadSpec, Segment, StartPose,
    TurnDirection, project_lanes, road_stream, wrap_angle,
};
use rand_pcg::Pcg64Mcg;

fn configs() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/roads")
}

fn rng() -> Pcg64Mcg {
    road_stream(7, 0)
}

fn segments(segs: Vec<Segment>, closed: bool, start: Option<StartPose>) -> RoadSpec {
    RoadSpec::Segments { segments: segs, closed, start, lane_width_m: 3.5, ds_m: 0.5 }
}

fn build(spec: &RoadSpec) -> Road {
    spec.build(&mut rng()).expect("road builds")
}

fn arc(radius_m: f64, angle_rad: f64, direction: TurnDirection) -> Segment {
    Segment::Arc { radius_m, angle_rad: Some(angle_rad), angle_deg: None, length_m: None, direction }
}

fn build_err(spec: &RoadSpec) -> String {
    spec.build(&mut rng()).expect_err("road must be rejected").to_string()
}

/// A scratch file under the target directory (tests run in parallel: unique names).
fn scratch(name: &str, text: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("road_tests");
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn csv_spec(path: PathBuf, closed: bool) -> RoadSpec {
    RoadSpec::Csv { path, closed, lane_width_m: 3.5, ds_m: 0.5 }
}

#[test]
fn wrap_angle_is_half_open() {
    assert_eq!(wrap_angle(0.0), 0.0);
    assert_eq!(wrap_angle(PI), PI);
    assert_eq!(wrap_angle(-PI), PI);
    assert!((wrap_angle(3.0 * PI + 0.1) - (-PI + 0.1)).abs() < 1e-12);
    assert!((wrap_angle(-TAU - 0.2) + 0.2).abs() < 1e-12);
    assert!(wrap_angle(f64::NAN).is_nan());
}

#[test]
fn straight_projection_is_exact() {
    let road = build(&segments(vec![Segment::Straight { length_m: 100.0 }], false, None));
    assert_eq!(road.length_m(), 100.0);
    assert_eq!(road.ds_m(), 0.5);
    let mut cursor = RoadCursor::NONE;
    for &(x, y) in &[(0.0, 0.0), (0.3, 1.7), (17.25, -2.5), (50.0, 0.1), (99.9, 3.0), (63.1, -0.7)] {
        let p = road.project(x, y, &mut cursor);
        assert!((p.s_m - x).abs() <= 1e-12, "s {} vs {x}", p.s_m);
        assert!((p.e_y_m - y).abs() <= 1e-12, "e_y {} vs {y}", p.e_y_m);
        assert_eq!(wrap_angle(0.0 - p.heading_rad), 0.0);
        assert_eq!(p.curvature_1pm, 0.0);
        assert!(!p.beyond_end);
    }
    // A rotated, shifted straight: exact up to the rounding of its heading's sin/cos.
    let th = 0.7_f64;
    let start = StartPose { x_m: 10.0, y_m: -5.0, heading_rad: th };
    let road = build(&segments(vec![Segment::Straight { length_m: 80.0 }], false, Some(start)));
    let (s, c) = th.sin_cos();
    for &(along, lat) in &[(3.0, 1.0), (40.0, -2.0), (79.5, 0.25)] {
        let (x, y) = (10.0 + along * c - lat * s, -5.0 + along * s + lat * c);
        let (p, _) = road.project_fresh(x, y);
        assert!((p.s_m - along).abs() < 1e-12 * 100.0, "s {} vs {along}", p.s_m);
        assert!((p.e_y_m - lat).abs() < 1e-12 * 100.0, "e_y {} vs {lat}", p.e_y_m);
        assert!(wrap_angle(th - p.heading_rad).abs() < 1e-15);
    }
}

#[test]
fn straight_past_its_ends_is_flagged() {
    let road = build(&segments(vec![Segment::Straight { length_m: 100.0 }], false, None));
    let mut cursor = road.cursor_at(99.0);
    let p = road.project(101.5, 0.5, &mut cursor);
    assert!(p.beyond_end);
    assert!((p.s_m - 101.5).abs() < 1e-12 && (p.e_y_m - 0.5).abs() < 1e-12);
    let p = road.project(-2.0, 0.0, &mut cursor);
    assert!(p.beyond_end && p.s_m < 0.0);
    // Pose and curvature queries clamp on open roads.
    assert_eq!(road.pose_at(250.0).x_m, 100.0);
    assert_eq!(road.pose_at(-3.0).x_m, 0.0);
}

#[test]
fn arc_projection_is_exact_both_ways() {
    // R = 50 m keeps |κ·s| inside an interval below the local projection's series bound;
    // R = 8 m (κ·ds = 0.0625) puts part of each interval beyond it, on atan2.
    for (r, (dir, sign)) in
        [50.0, 8.0].into_iter().flat_map(|r| [(TurnDirection::Left, 1.0), (TurnDirection::Right, -1.0)].map(|d| (r, d)))
    {
        let road = build(&segments(vec![arc(r, 1.5 * PI, dir)], false, None));
        assert!((road.length_m() - 1.5 * PI * r).abs() < 1e-12);
        // Centre of the circle: to the left of the start (0, R) for a left turn, (0, −R) right.
        let (cx, cy) = (0.0, sign * r);
        let mut cursor = RoadCursor::NONE;
        for k in 0..200 {
            let phi = 1.5 * PI * (k as f64 + 0.37) / 200.0;
            for &d in &[-3.0, -0.5, 0.0, 1.25, 4.0] {
                // A point at radius R − d from the centre, angle φ along the arc.
                let rad = r - d;
                let (x, y) = (cx + rad * phi.sin(), cy - sign * rad * phi.cos());
                let p = road.project(x, y, &mut cursor);
                assert!((p.s_m - r * phi).abs() < 1e-9, "{dir:?} s {} vs {}", p.s_m, r * phi);
                // Inside the circle is the left side of a left turn and the right of a right.
                assert!((p.e_y_m - sign * d).abs() < 1e-9, "{dir:?} e_y {} vs {d}", p.e_y_m);
                assert!((p.curvature_1pm - sign / r).abs() < 1e-12);
                assert!(wrap_angle(sign * phi - p.heading_rad).abs() < 1e-12);
                assert_eq!(road.curvature_at(p.s_m), p.curvature_1pm);
            }
        }
        // pose_at is on the circle, with the arc's heading.
        for s in [0.0, 0.0055, 0.33, 0.85].map(|f| f * road.length_m()) {
            let q = road.pose_at(s);
            assert!(((q.x_m - cx).hypot(q.y_m - cy) - r).abs() < 1e-9);
            assert!(wrap_angle(q.heading_rad - sign * s / r).abs() < 1e-12);
        }
    }
}

/// High-accuracy position of the clothoid from the origin (Simpson, 20 000 panels).
fn clothoid_point(k0: f64, rate: f64, s: f64) -> (f64, f64) {
    let n = 20_000;
    let h = s / n as f64;
    let (mut x, mut y) = (0.0, 0.0);
    for i in 0..=n {
        let u = i as f64 * h;
        let w = if i == 0 || i == n {
            1.0
        } else if i % 2 == 1 {
            4.0
        } else {
            2.0
        };
        let th = k0 * u + 0.5 * rate * u * u;
        x += w * th.cos();
        y += w * th.sin();
    }
    (x * h / 3.0, y * h / 3.0)
}

#[test]
fn clothoid_follows_the_linear_law() {
    let (len, k0, k1) = (200.0, -0.01, 0.02);
    let spec = segments(
        vec![Segment::Clothoid { length_m: len, curvature_start_1pm: k0, curvature_end_1pm: k1 }],
        false,
        None,
    );
    let road = build(&spec);
    let rate = (k1 - k0) / len;
    let ds = road.ds_m();
    for i in 0..4000 {
        let s = len * i as f64 / 4000.0;
        // Each interval carries the mean curvature over it: within rate·ds of κ(s).
        let k_true = k0 + rate * s;
        assert!((road.curvature_at(s) - k_true).abs() <= rate.abs() * ds + 1e-15);
        // Heading is exact at samples; inside an interval the arc's linear heading departs
        // from the parabola by rate·u(ds − u)/2 ≤ rate·ds²/8.
        let th_true = k0 * s + 0.5 * rate * s * s;
        let th = road.pose_at(s).heading_rad;
        assert!((th - th_true).abs() <= rate.abs() * ds * ds / 8.0 + 1e-12, "s {s}");
    }
    // Position: the heading error integrates to at most len·rate·ds²/8.
    for &s in &[50.0, 123.4, 200.0] {
        let (x, y) = clothoid_point(k0, rate, s);
        let q = road.pose_at(s);
        let tol = len * rate.abs() * ds * ds / 8.0;
        assert!((q.x_m - x).hypot(q.y_m - y) <= tol, "s {s}: off by {}", (q.x_m - x).hypot(q.y_m - y));
    }
}

#[test]
fn oval_closes_and_wraps() {
    let spec = RoadSpec::from_toml_file(configs().join("oval.toml")).unwrap();
    let road = build(&spec);
    assert!(road.is_closed());
    let length = 400.0 + 2.0 * PI * 80.0;
    assert!((road.length_m() - length).abs() < 1e-9);
    let length = road.length_m();
    let t = road.table();
    let (first, last) = (t[0], t[t.len() - 1]);
    assert_eq!((first.x_m, first.y_m), (last.x_m, last.y_m));
    assert!((last.heading_rad - first.heading_rad - TAU).abs() < 1e-12);
    assert_eq!(road.samples().len(), road.interval_count() + 1);
    // Geometry: the top straight runs back along y = 160; the table matches the exact oval
    // to well under a millimetre (its only approximations are the four boundary intervals).
    let (p, _) = road.project_fresh(100.0, 161.0);
    assert!((p.s_m - (200.0 + 80.0 * PI + 100.0)).abs() < 1e-3, "s {}", p.s_m);
    assert!((p.e_y_m + 1.0).abs() < 1e-3, "e_y {}", p.e_y_m);
    assert!(wrap_angle(p.heading_rad - PI).abs() < 1e-6);
    // Driving across s = length wraps s to the start and keeps the walk local.
    let mut cursor = road.cursor_at(length - 3.0);
    let mut last_s = f64::NAN;
    for k in 0..8 {
        let s = length - 3.0 + k as f64;
        let q = road.pose_at(s);
        let (x, y) = q.offset(0.4);
        let (p, trace) = road.project_traced(x, y, &mut cursor);
        let want = s.rem_euclid(length);
        // Compare on the circle: s just below `length` and s = 0 are the same place.
        let diff = (p.s_m - want + 0.5 * length).rem_euclid(length) - 0.5 * length;
        assert!(diff.abs() < 1e-6 && p.s_m < length, "s {} vs {want}", p.s_m);
        assert!((p.e_y_m - 0.4).abs() < 1e-6);
        assert!(!p.beyond_end && !trace.fell_back && trace.interval_steps <= 3);
        last_s = p.s_m;
    }
    assert!(last_s < 5.0);
    // Pose and curvature queries wrap too.
    assert_eq!(road.pose_at(length + 10.0), road.pose_at(10.0));
    assert_eq!(road.curvature_at(-10.0), road.curvature_at(length - 10.0));
    assert!((road.curvature_at(250.0) - 1.0 / 80.0).abs() < 1e-12);
}

#[test]
fn unclosed_segment_list_is_an_error_naming_the_miss() {
    let oval = |first: f64, angle: f64| {
        segments(
            vec![
                Segment::Straight { length_m: first },
                arc(80.0, angle, TurnDirection::Left),
                Segment::Straight { length_m: 200.0 },
                arc(80.0, PI, TurnDirection::Left),
            ],
            true,
            None,
        )
    };
    assert!(oval(200.0, PI).build(&mut rng()).is_ok());
    match oval(199.0, PI).build(&mut rng()) {
        Err(RoadError::NotClosed { position_miss_m, heading_miss_rad, .. }) => {
            assert!((position_miss_m - 1.0).abs() < 1e-9, "{position_miss_m}");
            assert!(heading_miss_rad.abs() < 1e-12);
        }
        other => panic!("expected NotClosed, got {other:?}"),
    }
    let msg = build_err(&oval(199.0, PI));
    assert!(msg.contains("does not close") && msg.contains("misses the start by 1"), "{msg}");
    let msg = build_err(&oval(200.0, PI - 1e-3));
    assert!(msg.contains("rad of heading"), "{msg}");
}

#[test]
fn walking_is_o1_and_jumps_fall_back() {
    let road = build(&RoadSpec::from_toml_file(configs().join("s_curves.toml")).unwrap());
    assert!(!road.is_closed());
    let mut cursor = road.cursor_at(0.0);
    let mut max_steps = 0;
    let mut s = 0.0;
    while s < road.length_m() {
        let d = 1.2 * (s * 0.05).sin();
        let (x, y) = road.pose_at(s).offset(d);
        let (p, trace) = road.project_traced(x, y, &mut cursor);
        assert!(!trace.fell_back, "fell back at s {s}");
        assert!((p.s_m - s).abs() < 1e-9 && (p.e_y_m - d).abs() < 1e-9, "s {s}: {p:?}");
        max_steps = max_steps.max(trace.interval_steps);
        s += 1.0;
    }
    // 1 m steps are 2 intervals at 0.5 m.
    assert!(max_steps <= 3, "max interval steps {max_steps}");

    // A 500 m jump exceeds the walk's reach: the fallback finds the right place.
    let mut cursor = road.cursor_at(100.0);
    let (x, y) = road.pose_at(600.0).offset(-0.8);
    let (p, trace) = road.project_traced(x, y, &mut cursor);
    assert!(trace.fell_back);
    assert!((p.s_m - 600.0).abs() < 1e-9 && (p.e_y_m + 0.8).abs() < 1e-9, "{p:?}");
    assert_eq!(cursor, road.cursor_at(600.0));
    // And the next step is local again.
    let (x, y) = road.pose_at(601.0).offset(-0.8);
    let (p, trace) = road.project_traced(x, y, &mut cursor);
    assert!(!trace.fell_back && trace.interval_steps <= 3 && (p.s_m - 601.0).abs() < 1e-9);

    // No hint: fresh projection is correct and returns a usable cursor.
    let (x, y) = road.pose_at(321.0).offset(1.0);
    let (p, c) = road.project_fresh(x, y);
    assert!((p.s_m - 321.0).abs() < 1e-9 && c.index().is_some());
    let mut reset = c;
    reset.reset();
    assert_eq!(reset, RoadCursor::NONE);
    assert!(std::mem::size_of::<RoadCursor>() <= 8);
    const { assert!(MAX_WALK_STEPS >= 8) };
}

#[test]
fn teleport_across_an_oval_is_caught() {
    // From the bottom straight to the top one at the same x: the point lies in the normal
    // slab of the old interval, 160 m off; the lateral check sends it to the global search.
    let road = build(&RoadSpec::from_toml_file(configs().join("oval.toml")).unwrap());
    let mut cursor = road.cursor_at(100.0);
    let p = road.project(100.0, 0.5, &mut cursor);
    assert!((p.s_m - 100.0).abs() < 1e-9);
    let (p, trace) = road.project_traced(100.0, 159.5, &mut cursor);
    assert!(trace.fell_back);
    assert!((p.s_m - (300.0 + 80.0 * PI)).abs() < 1e-3, "s {}", p.s_m);
    assert!((p.e_y_m - 0.5).abs() < 1e-3);
}

#[test]
fn non_finite_point_gives_nan_and_keeps_the_cursor() {
    let road = build(&segments(vec![Segment::Straight { length_m: 10.0 }], false, None));
    let mut cursor = road.cursor_at(5.0);
    let p = road.project(f64::NAN, 1.0, &mut cursor);
    assert!(p.s_m.is_nan() && p.e_y_m.is_nan());
    assert_eq!(cursor, road.cursor_at(5.0));
}

fn generated(length_m: f64) -> RoadSpec {
    RoadSpec::Generated {
        length_m,
        max_curvature_1pm: 1.0 / 60.0,
        max_curvature_rate_1pm2: 1.0 / 2400.0,
        min_segment_length_m: 20.0,
        max_segment_length_m: 150.0,
        straight_probability: 0.25,
        lane_width_m: 3.5,
        ds_m: 0.5,
    }
}

fn table_bits(road: &Road) -> Vec<u64> {
    road.table().iter().flat_map(|s| [s.x_m, s.y_m, s.heading_rad, s.curvature_1pm]).map(f64::to_bits).collect()
}

#[test]
fn generated_roads_respect_bounds_and_reproduce() {
    let spec = RoadSpec::from_toml_file(configs().join("generated.toml")).unwrap();
    assert_eq!(spec, RoadSpec::default());
    let pool_spec = RoadPoolSpec::new(spec, 12);
    let pool = RoadPool::build(&pool_spec, 42).unwrap();
    assert_eq!(pool.len(), 12);
    let (kmax, rate) = (1.0 / 60.0, 1.0 / 2400.0);
    let mut curved = 0;
    for road in pool.roads() {
        assert!(!road.is_closed());
        assert!((road.length_m() - 1500.0).abs() < 1e-6);
        assert!(road.length_m() >= 1200.0);
        let t = road.table();
        let ds = road.ds_m();
        for w in t.windows(2) {
            assert!(w[0].curvature_1pm.abs() <= kmax * (1.0 + 1e-12));
            let dk = (w[1].curvature_1pm - w[0].curvature_1pm).abs() / ds;
            assert!(dk <= rate * (1.0 + 1e-6) + 1e-12, "curvature rate {dk} > {rate}");
        }
        curved += t.iter().filter(|s| s.curvature_1pm.abs() > 0.5 * kmax).count();
    }
    assert!(curved > 0, "the generator never curves");
    // Same seed: same bits. Different seed or slot: different roads.
    let again = RoadPool::build(&pool_spec, 42).unwrap();
    for k in 0..12 {
        assert_eq!(table_bits(pool.get(k).unwrap()), table_bits(again.get(k).unwrap()));
    }
    let other = RoadPool::build(&pool_spec, 43).unwrap();
    assert_ne!(table_bits(pool.get(0).unwrap()), table_bits(other.get(0).unwrap()));
    assert_ne!(table_bits(pool.get(0).unwrap()), table_bits(pool.get(1).unwrap()));
    assert!(pool.get(12).is_none());
}

#[test]
fn fixed_roads_share_one_table() {
    let spec = RoadSpec::from_toml_file(configs().join("oval.toml")).unwrap();
    let pool = RoadPool::build(&RoadPoolSpec::new(spec, 5), 1).unwrap();
    assert_eq!(pool.len(), 5);
    assert!(pool.roads().iter().all(|r| Arc::ptr_eq(r, pool.get(0).unwrap())));
    let mut r = road_stream(3, 3);
    let (k, road) = pool.draw(&mut r);
    assert!(k < 5);
    let s0 = road.random_start_s(&mut r, 100.0);
    assert!((0.0..road.length_m()).contains(&s0));
    // Pool files: `count` and a `[road]` table.
    let text = "count = 3\n[road]\nkind = \"segments\"\n[[road.segments]]\nkind = \"straight\"\nlength_m = 5.0\n";
    let spec: RoadPoolSpec = toml::from_str(text).unwrap();
    assert_eq!(RoadPool::build(&spec, 0).unwrap().len(), 3);
}

#[test]
fn csv_circle_gives_its_curvature() {
    let r = 50.0;
    let mut text = String::from("x_m,y_m\n");
    for k in 0..120 {
        let a = TAU * k as f64 / 120.0;
        text += &format!("{},{}\n", r * a.cos(), r * a.sin());
    }
    let road = build(&csv_spec(scratch("circle.csv", &text), true));
    assert!(road.is_closed());
    assert!((road.length_m() - TAU * r).abs() < 1e-6 * TAU * r, "{}", road.length_m());
    for s in [0.0, 33.3, 150.0, 300.0] {
        assert!((road.curvature_at(s) * r - 1.0).abs() < 0.01);
    }
    // A point 1 m inside the circle is 1 m left of a counter-clockwise road.
    let (p, _) = road.project_fresh(0.0, r - 1.0);
    assert!((p.e_y_m - 1.0).abs() < 1e-6 && (p.s_m - FRAC_PI_2 * r).abs() < 1e-6, "{p:?}");

    // An open quarter arc, no header, clockwise: curvature −1/R.
    let mut text = String::new();
    for k in 0..=30 {
        let a = FRAC_PI_2 * k as f64 / 30.0;
        text += &format!("{}, {}\n", r * a.sin(), r * a.cos());
    }
    let road = build(&csv_spec(scratch("quarter.csv", &text), false));
    assert!(!road.is_closed());
    assert!((road.curvature_at(40.0) * r + 1.0).abs() < 0.01);
    assert!((road.length_m() - FRAC_PI_2 * r).abs() < 1e-6);

    // The example file in configs parses and builds (relative path from its TOML).
    let spec = RoadSpec::from_toml_file(configs().join("points.toml")).unwrap();
    let road = build(&spec);
    assert!(road.length_m() > 600.0);
}

// ----- validation errors -----

#[test]
fn segment_values_are_validated() {
    let one = |s: Segment| build_err(&segments(vec![s], false, None));
    let msg = one(Segment::Straight { length_m: 0.0 });
    assert!(msg.contains("`segments[0].length_m` = 0") && msg.contains("> 0"), "{msg}");
    let msg = one(arc(-5.0, 1.0, TurnDirection::Left));
    assert!(msg.contains("`segments[0].radius_m` = -5"), "{msg}");
    let msg = one(arc(50.0, -1.0, TurnDirection::Left));
    assert!(msg.contains("`segments[0].angle_rad` = -1"), "{msg}");
    let msg = one(Segment::Arc {
        radius_m: 50.0,
        angle_rad: Some(1.0),
        angle_deg: None,
        length_m: Some(3.0),
        direction: TurnDirection::Right,
    });
    assert!(msg.contains("segments[0]") && msg.contains("exactly one of"), "{msg}");
    let msg = one(Segment::Clothoid { length_m: 10.0, curvature_start_1pm: 0.0, curvature_end_1pm: f64::INFINITY });
    assert!(msg.contains("`segments[0].curvature_end_1pm` = inf"), "{msg}");
    // Curvature beyond what the table can carry at its spacing.
    let msg = one(arc(0.5, 1.0, TurnDirection::Left));
    assert!(msg.contains("segments[0] curvature") && msg.contains("= 2 1/m"), "{msg}");
    let msg = build_err(&segments(vec![], false, None));
    assert!(msg.contains("empty"), "{msg}");
    let mut spec = segments(vec![Segment::Straight { length_m: 10.0 }], false, None);
    if let RoadSpec::Segments { ds_m, .. } = &mut spec {
        *ds_m = 0.0;
    }
    assert!(build_err(&spec).contains("`ds_m` = 0"));
    if let RoadSpec::Segments { ds_m, lane_width_m, .. } = &mut spec {
        *ds_m = 0.5;
        *lane_width_m = -1.0;
    }
    assert!(build_err(&spec).contains("`lane_width_m` = -1"));
    let start = StartPose { x_m: f64::NAN, y_m: 0.0, heading_rad: 0.0 };
    let msg = build_err(&segments(vec![Segment::Straight { length_m: 1.0 }], false, Some(start)));
    assert!(msg.contains("`start.x_m` = NaN"), "{msg}");
}

#[test]
fn generator_values_are_validated() {
    let with = |f: &dyn Fn(&mut RoadSpec)| {
        let mut s = generated(1500.0);
        f(&mut s);
        build_err(&s)
    };
    macro_rules! set {
        ($field:ident = $v:expr) => {
            |s: &mut RoadSpec| {
                if let RoadSpec::Generated { $field, .. } = s {
                    *$field = $v;
                }
            }
        };
    }
    assert!(with(&set!(length_m = -1.0)).contains("`length_m` = -1"));
    assert!(with(&set!(max_curvature_1pm = 0.0)).contains("`max_curvature_1pm` = 0"));
    let msg = with(&set!(max_curvature_1pm = 3.0));
    assert!(msg.contains("`max_curvature_1pm` = 3 1/m") && msg.contains("<= 0.5/ds_m"), "{msg}");
    assert!(with(&set!(max_curvature_rate_1pm2 = 0.0)).contains("`max_curvature_rate_1pm2` = 0"));
    let msg = with(&set!(max_segment_length_m = 10.0));
    assert!(msg.contains("`max_segment_length_m` = 10") && msg.contains("min_segment"), "{msg}");
    let msg = with(&set!(straight_probability = 1.5));
    assert!(msg.contains("`straight_probability` = 1.5") && msg.contains("[0, 1]"), "{msg}");
    let msg = RoadPool::build(&RoadPoolSpec::new(generated(100.0), 0), 0).unwrap_err().to_string();
    assert!(msg.contains("`count` = 0"), "{msg}");
}

#[test]
fn csv_errors_name_file_line_and_value() {
    let missing = Path::new(env!("CARGO_TARGET_TMPDIR")).join("no_such_points.csv");
    let msg = build_err(&csv_spec(missing, false));
    assert!(msg.contains("cannot read road file") && msg.contains("no_such_points.csv"), "{msg}");

    let p = scratch("bad_value.csv", "x_m,y_m\n0,0\n1,zero\n2,0\n");
    let msg = build_err(&csv_spec(p, false));
    assert!(msg.contains("bad_value.csv") && msg.contains("line 3"), "{msg}");
    assert!(msg.contains("`y_m` = `zero` is not a number"), "{msg}");

    let p = scratch("bad_fields.csv", "0,0\n1,0,5\n2,0\n");
    let msg = build_err(&csv_spec(p, false));
    assert!(msg.contains("line 2") && msg.contains("expected 2 fields"), "{msg}");

    let p = scratch("bad_header.csv", "x,y\n0,0\n1,0\n2,0\n");
    let msg = build_err(&csv_spec(p, false));
    assert!(msg.contains("line 1") && msg.contains("`x_m` = `x`"), "{msg}");

    let p = scratch("two.csv", "x_m,y_m\n0,0\n1,0\n");
    let msg = build_err(&csv_spec(p, false));
    assert!(msg.contains("two.csv") && msg.contains("has 2 points") && msg.contains("at least 3"));

    let p = scratch("repeat.csv", "0,0\n1,0\n1,0\n2,0\n");
    let msg = build_err(&csv_spec(p, false));
    assert!(msg.contains("line 3") && msg.contains("repeats"), "{msg}");

    let p = scratch("inf.csv", "0,0\n1,inf\n2,0\n");
    let msg = build_err(&csv_spec(p, false));
    assert!(msg.contains("line 2") && msg.contains("not finite"), "{msg}");
}

#[test]
fn toml_errors_name_file_and_key() {
    let p = scratch("unknown_key.toml", "kind = \"segments\"\nclosd = true\nsegments = []\n");
    let msg = RoadSpec::from_toml_file(&p).unwrap_err().to_string();
    assert!(msg.contains("unknown_key.toml") && msg.contains("closd"), "{msg}");

    let p = scratch("wrong_type.toml", "kind = \"segments\"\n[[segments]]\nkind = \"straight\"\nlength_m = \"long\"\n");
    let msg = RoadSpec::from_toml_file(&p).unwrap_err().to_string();
    assert!(msg.contains("wrong_type.toml") && msg.contains("long"), "{msg}");

    let p = scratch("bad_kind.toml", "kind = \"spiral\"\n");
    let msg = RoadSpec::from_toml_file(&p).unwrap_err().to_string();
    assert!(msg.contains("spiral"), "{msg}");

    let p = scratch("bad_segment_key.toml", "kind = \"segments\"\n[[segments]]\nkind = \"straight\"\nlenght_m = 3.0\n");
    let msg = RoadSpec::from_toml_file(&p).unwrap_err().to_string();
    assert!(msg.contains("lenght_m"), "{msg}");

    let missing = Path::new(env!("CARGO_TARGET_TMPDIR")).join("nope.toml");
    let msg = RoadSpec::from_toml_file(&missing).unwrap_err().to_string();
    assert!(msg.contains("cannot read road file") && msg.contains("nope.toml"), "{msg}");

    // The shipped files all parse and build.
    for name in ["oval.toml", "s_curves.toml", "generated.toml", "points.toml"] {
        let spec = RoadSpec::from_toml_file(configs().join(name)).unwrap();
        spec.build(&mut rng()).unwrap_or_else(|e| panic!("{name}: {e}"));
    }
}

#[test]
fn lane_groups_project_each_lane_as_it_would_alone() {
    // Lanes on different roads (open S-curves with straights, a closed oval), each driving
    // its own way; some jump (fallback), one goes non-finite, one is inactive.
    let s_curves = build(&RoadSpec::from_toml_file(configs().join("s_curves.toml")).unwrap());
    let oval = build(&RoadSpec::from_toml_file(configs().join("oval.toml")).unwrap());
    let roads: [&Road; LANES] = std::array::from_fn(|i| if i % 3 == 0 { &oval } else { &s_curves });
    let mut cursors: [RoadCursor; LANES] = std::array::from_fn(|i| roads[i].cursor_at(3.0 + 40.0 * i as f64));
    let mut alone = cursors;
    let (mut compared, mut straight, mut fell_back) = (0, 0, 0);
    for step in 0..600 {
        let (mut x, mut y) = ([0.0; LANES], [0.0; LANES]);
        for i in 0..LANES {
            let s = 3.0 + 40.0 * i as f64 + 0.9 * step as f64 * (1.0 + 0.1 * i as f64);
            // Lane 2 jumps 300 m every 100 steps; lane 5 wanders far off the centreline.
            let s = if i == 2 { s + 300.0 * f64::from(step / 100) } else { s };
            let offset = if i == 5 { 8.0 * (0.05 * step as f64).sin() } else { 1.5 * (0.1 * step as f64).sin() };
            (x[i], y[i]) = roads[i].pose_at(s).offset(offset);
        }
        if step == 300 {
            x[4] = f64::NAN;
        }
        let active = if step % 7 == 0 { 0b1111_0111 } else { 0xff };
        let before = cursors;
        let extent = RoadExtent::of_lanes(&roads, active);
        let group = project_lanes(&roads, &extent, F64x8(x), F64x8(y), &mut cursors, active);
        for i in 0..LANES {
            if active & (1 << i) == 0 {
                assert_eq!(cursors[i], before[i], "inactive lane {i} moved");
                continue;
            }
            let (p, trace) = roads[i].project_traced(x[i], y[i], &mut alone[i]);
            fell_back += usize::from(trace.fell_back);
            straight += usize::from(p.curvature_1pm == 0.0);
            let g = group.lane(i);
            let bits = |p: &carpool_env::road::Projection| {
                [p.s_m.to_bits(), p.e_y_m.to_bits(), p.heading_rad.to_bits(), p.curvature_1pm.to_bits()]
            };
            if p.s_m.is_nan() {
                assert!(g.s_m.is_nan() && g.e_y_m.is_nan(), "step {step} lane {i}");
            } else {
                assert_eq!(bits(&g), bits(&p), "step {step} lane {i}");
                assert_eq!(g.beyond_end, p.beyond_end);
            }
            assert_eq!(cursors[i], alone[i], "step {step} lane {i}");
            compared += 1;
        }
    }
    // Every path was taken: the group's geometry on straights and curves, the fallback.
    assert!(compared > 4000 && straight > 100 && fell_back >= 5, "{compared} {straight} {fell_back}");
}

/// `curvature_ahead` against `curvature_at(s + d)` from projected points: equal, but at an
/// interval boundary (where rounding may pick either side) one of the two neighbours.
fn check_previews(road: &Road, distances: &[f64], points: usize) -> usize {
    use rand::RngExt;
    let mut r = rng();
    let ds = road.ds_m();
    let mut boundary = 0;
    for _ in 0..points {
        // Open roads: some points past either end, where the fallback is taken.
        let s = if road.is_closed() {
            r.random::<f64>() * road.length_m()
        } else {
            (r.random::<f64>() * 1.02 - 0.01) * road.length_m()
        };
        // A quarter of the points on a sample's normal line, where s + d may be a boundary.
        let on_sample = r.random::<f64>() < 0.25;
        let s = if on_sample { (s / ds).floor() * ds } else { s };
        let pose = road.pose_at(s);
        let (mut x, mut y) = pose.offset(if on_sample { 0.0 } else { 3.0 * r.random::<f64>() - 1.5 });
        if !road.is_closed() && !(0.0..=road.length_m()).contains(&s) {
            // Along the end tangent, beyond the end.
            let past = if s < 0.0 { s } else { s - road.length_m() };
            x += past * pose.heading_rad.cos();
            y += past * pose.heading_rad.sin();
        }
        let mut cursor = road.cursor_at(s);
        let p = road.project(x, y, &mut cursor);
        let interval = cursor.index().expect("projected");
        for &d in distances {
            let got = road.curvature_ahead(interval, p.s_local_m, &road.lookahead(d));
            let want = road.curvature_at(p.s_m + d);
            if got.to_bits() == want.to_bits() {
                continue;
            }
            let u = road.normalize_s(p.s_m + d) / ds;
            let near = (u - u.round()).abs() < 1e-9 * u.max(1.0);
            let neighbours = [road.curvature_at(p.s_m + d - 1e-6), road.curvature_at(p.s_m + d + 1e-6)];
            assert!(near && neighbours.contains(&got), "s {} + d {d}: {got} vs {want} (u = {u})", p.s_m);
            boundary += 1;
        }
    }
    boundary
}

#[test]
fn previews_ahead_agree_with_curvature_at() {
    // An open generated road (ds = 0.5 divides the distances) and the closed oval (its ds
    // does not: the lookahead keeps a remainder), with distances past the end and round it.
    let open = build(&generated(1500.0));
    let b = check_previews(&open, &[0.0, 0.25, 10.0, 20.0, 40.0, 123.456, 1600.0, 1e300], 20_000);
    assert!(b < 100, "{b} boundary cases of 160000");
    let oval = build(&RoadSpec::from_toml_file(configs().join("oval.toml")).unwrap());
    assert!((oval.length_m() / oval.ds_m()).fract() == 0.0 && (10.0 / oval.ds_m()).fract() != 0.0);
    let d = [0.0, 0.25, 10.0, 20.0, 40.0, 123.456, oval.length_m() + 7.0, 5.0 * oval.length_m() + 0.1];
    let b = check_previews(&oval, &d, 20_000);
    assert!(b < 100, "{b} boundary cases of 160000");
}
