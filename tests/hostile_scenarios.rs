//! Scenario files a careless user or a generator could write: every value `run` or
//! `dataset` could choke on is refused by the validator with its file:line and what was
//! expected, the input is bounded, and validation stays linear in the file's size.

use scenarios::schema::{self, ScenarioError};

const HOVER: &str = include_str!("../scenarios/hover.toml");

/// Hover with `find` replaced by `put` (`find` must occur).
fn edit(find: &str, put: &str) -> String {
    assert!(HOVER.contains(find), "'{find}' is not in hover.toml");
    HOVER.replacen(find, put, 1)
}

/// Hover with `toml` added just before its `[expect]` table.
fn with(toml: &str) -> String {
    edit("[expect]", &format!("{toml}\n\n[expect]"))
}

/// The one problem `src` is refused with: its line must hold `on_line`, its message `says`.
#[track_caller]
fn refused(src: &str, on_line: &str, says: &str) -> ScenarioError {
    let err = schema::parse("x.toml", src).expect_err("the validator must refuse this");
    let p = &err.problems[0];
    let line = p.line.unwrap_or_else(|| panic!("no line: {err}"));
    let text = src.lines().nth(line - 1).expect("the line exists");
    assert!(text.contains(on_line), "{err}\nline {line} is '{text}', expected it to hold '{on_line}'");
    assert!(p.message.contains(says), "{err}\nexpected the message to say '{says}'");
    err
}

#[test]
fn a_world_larger_than_20_km_is_refused_before_any_grid_is_sized() {
    for size in ["1e6", "1e19", "1e30"] {
        let src = with(&format!("[[world.boxes]]\ncenter_neu_m = [50.0, 0.0, 1.0]\nsize_m = [{size}, 1.0, 1.0]"));
        refused(&src, "size_m", "up to 20000 m");
    }
    let far = with(
        "[[world.boxes]]\ncenter_neu_m = [0.0, 0.0, 1.0]\nsize_m = [1.0, 1.0, 1.0]\n\
         [[world.boxes]]\ncenter_neu_m = [1e6, 0.0, 1.0]\nsize_m = [1.0, 1.0, 1.0]",
    );
    let err = refused(&far, "1e6", "within 10000 m of the origin");
    assert_eq!(err.problems[0].path, "world.boxes[1].center_neu_m");
    let tall = with("[[world.boxes]]\ncenter_neu_m = [5.0, 0.0, 1.0]\nsize_m = [1.0, 1.0, 5000.0]");
    refused(&tall, "center_neu_m", "within 2000 m of the ground");
    let building = with("[[world.buildings]]\ncenter_ne_m = [50.0, 0.0]\nsize_m = [1e6, 10.0]\nheight_m = 5.0");
    refused(&building, "size_m", "up to 20000 m");
    let extrusion =
        with("[[world.extrusions]]\nfootprint_ne_m = [[0.0, 0.0], [20000.0, 0.0], [0.0, 5.0]]\nheight_m = 3.0");
    refused(&extrusion, "footprint_ne_m", "every vertex must lie within");
    let crown = |base: &str| {
        with(&format!(
            "[[world.extrusions]]\nfootprint_ne_m = [[0.0, 0.0], [2.0, 0.0], [0.0, 2.0]]\nbase_m = {base}\nheight_m = 3.0"
        ))
    };
    refused(&crown("3.0"), "base_m", "expected 0 <= base < height (3 m), got 3");
    refused(&crown("-1.0"), "base_m", "expected 0 <= base < height");
    assert!(schema::parse("x.toml", &crown("2.0")).is_ok(), "a raised prism is a tree's crown");
    refused(&edit("[world]", "[world]\nground_half_size_m = 1e9"), "ground_half_size_m", "expected 0..10000");
}

#[test]
fn a_building_sim_cannot_build_is_refused_with_its_line() {
    let b = |extra: &str| {
        with(&format!("[[world.buildings]]\ncenter_ne_m = [50.0, 0.0]\nsize_m = [10.0, 10.0]\nheight_m = 5.0\n{extra}"))
    };
    refused(&b("rooms = 100000"), "rooms", "expected 1..100 rooms");
    refused(&b("rooms = 8"), "rooms", "at least 1 m each");
    refused(&b("wall_thickness_m = 0.0"), "wall_thickness_m", "0 < thickness");
    refused(&b("wall_thickness_m = 6.0"), "wall_thickness_m", "< 5 m (half the building's width)");
    refused(&b("doors = [{ wall = \"north\", width_m = 30.0, height_m = 2.0 }]"), "doors", "must fit in its 10 m wall");
    refused(&b("doors = [{ wall = \"east\", width_m = 1.0, height_m = 9.0 }]"), "doors", "0 < height");
    assert!(
        schema::parse("x.toml", &b("rooms = 3\ndoors = [{ wall = \"east\", width_m = 1.0, height_m = 2.0 }]")).is_ok()
    );
}

#[test]
fn every_nan_or_infinity_is_refused_where_it_is_written() {
    let cases = [
        edit("takeoff_alt_m = 10.0", "takeoff_alt_m = nan"),
        with("[vehicle]\nstart_ne_m = [nan, 0.0]"),
        with("[wind]\nfrom_deg = nan"),
        edit("[ekf]", "[ekf]\ngyro_noise_rad_s_sqrt_hz = nan"),
        with("[link]\nbandwidth_bytes_s = nan"),
        with("[[world.extrusions]]\nfootprint_ne_m = [[0.0, 0.0], [nan, 0.0], [5.0, 5.0]]\nheight_m = 3.0"),
        edit(
            "waypoints = [",
            "lawnmower = { polygon_ne_m = [[0.0, 0.0], [inf, 0.0], [8.0, 6.0]], alt_m = 20.0, spacing_m = 2.0 }\nwaypoints = [",
        ),
        edit("hold_s = 40.0", "hold_s = -inf"),
    ];
    for src in &cases {
        let err = schema::parse("x.toml", src).expect_err("refused");
        let p = &err.problems[0];
        assert!(p.message.starts_with("expected a finite number"), "{err}");
        let text = src.lines().nth(p.line.expect("a line") - 1).expect("line");
        assert!(text.contains("nan") || text.contains("inf"), "{err}: line is '{text}'");
    }
}

#[test]
fn a_mission_that_cannot_be_flown_is_refused() {
    let lat = edit("waypoints = [{ ne_m = [0.0, 0.0],", "waypoints = [{ lat_deg = 91.0, lon_deg = 2.0,");
    refused(&lat, "lat_deg = 91.0", "latitude -90..90");
    let away = edit("waypoints = [{ ne_m = [0.0, 0.0],", "waypoints = [{ lat_deg = 48.0, lon_deg = 2.0,");
    refused(&away, "lat_deg = 48.0", "within 10000 m");
    let lm = |poly: &str, spacing: &str| {
        edit(
            "waypoints = [",
            &format!("lawnmower = {{ polygon_ne_m = {poly}, alt_m = 20.0, spacing_m = {spacing} }}\nwaypoints = ["),
        )
    };
    refused(&lm("[[0.0, 0.0], [1e20, 0.0], [80.0, 60.0]]", "20.0"), "lawnmower", "every vertex must lie within");
    refused(&lm("[[0.0, 0.0], [9000.0, 0.0], [9000.0, 9000.0]]", "2.0"), "lawnmower", "lines over this polygon");
    let many: String = (0..701).map(|i| format!("{{ ne_m = [{i}.0, 0.0], alt_m = 10.0 }}, ")).collect();
    refused(&edit("waypoints = [", &format!("waypoints = [{many}")), "waypoints", "at most 700 waypoints");
    // The autopilot's BATT_CAPACITY is set from the pack and takes at most 200 Ah.
    refused(&with("[vehicle]\nbattery_capacity_mah = 300000.0"), "battery_capacity_mah", "<= 200000 mAh");
    let event = with("[[events]]\nat_s = 5.0\nkind = \"link_loss\"\nlink = \"gcs\"\nduration_s = -1.0");
    refused(&event, "duration_s = -1.0", "expected 0..86400 s");
}

#[test]
fn dataset_counts_that_would_wrap_are_refused() {
    let src = with("[dataset]\nextra_victims = [0, 4294967295]\nextra_distractors = [0, 4294967295]");
    let err = schema::parse("x.toml", &src).expect_err("refused");
    assert!(err.to_string().contains("at most"), "{err}");
    for (table, key) in
        [("group_size = [0, 3]", "dataset.group_size"), ("group_radius_m = -1.0", "dataset.group_radius_m")]
    {
        let err = schema::parse("x.toml", &with(&format!("[dataset]\n{table}"))).expect_err("refused");
        assert!(err.to_string().contains(key), "{err}");
    }
}

#[test]
fn a_file_that_is_not_utf8_is_refused_with_the_line_of_the_first_bad_byte() {
    let mut bytes = HOVER.as_bytes().to_vec();
    let at = HOVER.find("[mission]").expect("mission");
    bytes.splice(at..at, [0x5B, 0xFF, 0xFE, 0x5D, b'\n']);
    let err = schema::parse_bytes("x.toml", &bytes).expect_err("refused");
    let line = HOVER[..at].lines().count() + 1;
    assert_eq!(err.problems[0].line, Some(line), "{err}");
    assert!(err.to_string().contains("byte 0xFF at column 2 is not UTF-8"), "{err}");
}

#[test]
fn input_is_bounded_and_validation_is_linear() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/hover.toml");
    let (name, _) = scenarios::load(path).expect("a shipped file loads by path");
    assert_eq!(name, path);
    // /dev/zero never ends: the loader stops reading one byte past the limit.
    let err = scenarios::load("/dev/zero").expect_err("refused");
    assert!(err.to_string().contains("more than 1048576 bytes"), "{err}");
    // 90,000 unknown parameters: every one is found (a quadratic line lookup took 21 s for
    // 100,000), the first 100 are listed with their lines and the rest counted.
    let params: String = (0..90_000).map(|i| format!("X{i} = 1\n")).collect();
    let src = with(&format!("[params]\n{params}"));
    let err = schema::parse("x.toml", &src).expect_err("refused");
    assert_eq!(err.problems.len(), 101);
    assert!(err.problems[..100].iter().all(|p| p.line.is_some() && p.message.starts_with("unknown parameter")));
    assert_eq!(err.problems[100].message, "and 89900 more problems");
}
