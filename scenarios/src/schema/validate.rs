//! Semantic checks of a parsed scenario: ranges, names, consistency between tables. Every
//! problem is reported (with its dotted path; [`super::parse`] adds the line).

use super::*;

/// Semantic checks (ranges, names, consistency); returns every problem.
pub fn validate(s: &Scenario) -> Vec<Problem> {
    let mut out = validate_thermal(s);
    let mut bad = |path: String, message: String| out.push(Problem { path, line: None, message });
    if s.name.trim().is_empty() || !s.name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-') {
        bad("name".into(), format!("expected letters, digits, '_' or '-', got '{}'", s.name));
    }
    validate_run(&s.run, &mut bad);
    validate_world(&s.world, &mut bad);
    validate_vehicle(s, &mut bad);
    validate_sensors(s, &mut bad);
    validate_link(&s.link, &mut bad);
    validate_mission(&s.mission, &s.world.origin, &mut bad);
    validate_events(s, &mut bad);
    if let Some(h) = &s.expect.hover
        && !(h.from_s < h.to_s && h.to_s <= s.run.duration_s)
    {
        bad("expect.hover".into(), format!("expected from_s < to_s <= run.duration_s, got {}..{}", h.from_s, h.to_s));
    }
    if let Some(n) = &s.expect.nav {
        if s.copilot.nav.is_none() {
            bad("expect.nav".into(), "checks the copilot's navigation: add [copilot.nav]".into());
        }
        let limits = [
            ("horizontal_rmse_m", n.horizontal_rmse_m),
            ("vertical_rmse_m", n.vertical_rmse_m),
            ("max_horizontal_error_m", n.max_horizontal_error_m),
            ("roll_pitch_rmse_deg", n.roll_pitch_rmse_deg),
            ("yaw_rmse_deg", n.yaw_rmse_deg),
            ("mean_nees_pos_max", n.mean_nees_pos_max),
            ("horizontal_rmse_vs_receiver_max", n.horizontal_rmse_vs_receiver_max),
            ("longest_gap_s", n.longest_gap_s),
            ("inside_3_sigma_min", n.inside_3_sigma_min),
            ("height_above_surface_rmse_m", n.height_above_surface_rmse_m),
        ];
        for (k, v) in limits {
            if let Some(v) = v
                && !(v > 0.0 && v < 1e9)
            {
                bad(format!("expect.nav.{k}"), format!("expected a positive number, got {v}"));
            }
        }
    }
    if let Some(x) = &s.expect.map {
        if s.copilot.mapping.is_none() {
            bad("expect.map".into(), "checks the copilot's aerial map: add [copilot.mapping]".into());
        }
        let limits = [
            ("checkpoint_median_max_m", x.checkpoint_median_max_m),
            ("checkpoint_p95_max_m", x.checkpoint_p95_max_m),
            ("reprojection_rmse_max_px", x.reprojection_rmse_max_px),
        ];
        for (k, v) in limits {
            if let Some(v) = v
                && !(v > 0.0 && v < 1e9)
            {
                bad(format!("expect.map.{k}"), format!("expected a positive number, got {v}"));
            }
        }
        if x.mapped_fraction_min.is_some_and(|f| !(0.0..=1.0).contains(&f)) {
            bad("expect.map.mapped_fraction_min".into(), "expected a fraction in 0..=1".into());
        }
        if x.class_accuracy_min.is_some_and(|f| !(0.0..=1.0).contains(&f)) {
            bad("expect.map.class_accuracy_min".into(), "expected a fraction in 0..=1".into());
        }
        if x.class_accuracy_min.is_some() && s.copilot.classify.is_none() {
            bad(
                "expect.map.class_accuracy_min".into(),
                "checks the map's classification: add [copilot.classify]".into(),
            );
        }
    }
    if let Some(x) = &s.expect.search {
        if s.copilot.thermal.is_none() {
            bad("expect.search".into(), "checks the copilot's victim search: add [copilot.thermal]".into());
        }
        let limits = [
            ("median_error_max_m", x.median_error_max_m),
            ("drift_error_max_mps", x.drift_error_max_mps),
            ("first_confirmed_before_s", x.first_confirmed_before_s),
            ("lifejacket_within_m", x.lifejacket_within_m),
            ("lifejacket_on_target_m", x.lifejacket_on_target_m),
        ];
        for (k, v) in limits {
            if let Some(v) = v
                && !(v > 0.0 && v < 1e9)
            {
                bad(format!("expect.search.{k}"), format!("expected a positive number, got {v}"));
            }
        }
        if x.victims_confirmed_min.is_some_and(|m| m as usize > s.thermal.victims.len()) {
            bad(
                "expect.search.victims_confirmed_min".into(),
                format!("more than the {} victims", s.thermal.victims.len()),
            );
        }
    }
    out
}

type Bad<'a> = dyn FnMut(String, String) + 'a;

/// How far the world may reach from its origin, each way north and east, m: a 20 km square
/// (colliders, laser and stereo grids and camera scenes are sized from the world's extent;
/// a box 1000 km away would ask for gigabytes).
pub const WORLD_HALF_EXTENT_M: f64 = 10_000.0;
/// The highest top and the lowest bottom of any solid, m from the ground.
pub const WORLD_HEIGHT_M: f64 = 2_000.0;
/// The most solids (boxes, buildings, extrusions) in a world.
pub const MAX_SOLIDS: usize = 10_000;
/// The most vertices of one extrusion's footprint, or of the lawnmower polygon.
pub const MAX_POLYGON_VERTICES: usize = 1_000;
/// The most keep-out zones.
pub const MAX_KEEP_OUT: usize = 100;
/// The most rooms of one building.
pub const MAX_ROOMS: u32 = 100;
/// The most waypoints, explicit or generated by the lawnmower.
pub const MAX_WAYPOINTS: usize = 700;

/// `n`, `e` (m from the origin) inside the world.
fn inside(n: f64, e: f64, reach_m: f64) -> bool {
    n.abs() + reach_m <= WORLD_HALF_EXTENT_M && e.abs() + reach_m <= WORLD_HALF_EXTENT_M
}

fn outside_msg(what: &str) -> String {
    format!("{what} must lie within {WORLD_HALF_EXTENT_M} m of the origin, north and east")
}

fn pos(x: f64) -> bool {
    x.is_finite() && x > 0.0
}

fn validate_run(r: &RunSpec, bad: &mut Bad<'_>) {
    if !(pos(r.duration_s) && r.duration_s <= 86_400.0) {
        bad("run.duration_s".into(), format!("expected 0 < duration <= 86400 s, got {}", r.duration_s));
    }
    if !(100.0..=10_000.0).contains(&r.physics_rate_hz) {
        bad("run.physics_rate_hz".into(), format!("expected 100..10000 Hz, got {}", r.physics_rate_hz));
    }
    if !(50.0..=2_000.0).contains(&r.autopilot_rate_hz) || r.autopilot_rate_hz > r.physics_rate_hz {
        bad(
            "run.autopilot_rate_hz".into(),
            format!("expected 50..2000 Hz and at most the physics rate, got {}", r.autopilot_rate_hz),
        );
    }
    if !(1.0..=400.0).contains(&r.copilot_rate_hz) {
        bad("run.copilot_rate_hz".into(), format!("expected 1..400 Hz, got {}", r.copilot_rate_hz));
    }
    if !(1.0..=1000.0).contains(&r.record_rate_hz) {
        bad("run.record_rate_hz".into(), format!("expected 1..1000 Hz, got {}", r.record_rate_hz));
    }
}

/// A material name must be in the shipped table (`assets/thermal/materials.toml`): a typo
/// would otherwise fly as the `default` material.
fn check_material(path: String, name: &str, bad: &mut Bad<'_>) {
    let table = sensors_sim::thermal::Materials::shipped();
    if !table.0.contains_key(name) {
        let names: Vec<&str> = table.0.keys().map(String::as_str).filter(|n| *n != "default").collect();
        bad(path, format!("unknown material '{name}': expected one of {}", names.join(", ")));
    }
}

fn validate_world(w: &WorldSpec, bad: &mut Bad<'_>) {
    let o = &w.origin;
    if o.lat_deg.is_nan() || o.lat_deg.abs() > 89.0 {
        bad("world.origin.lat_deg".into(), format!("expected -89..89 degrees, got {}", o.lat_deg));
    }
    if o.lon_deg.is_nan() || o.lon_deg.abs() > 180.0 {
        bad("world.origin.lon_deg".into(), format!("expected -180..180 degrees, got {}", o.lon_deg));
    }
    if !(-500.0..=9000.0).contains(&o.alt_m) {
        bad("world.origin.alt_m".into(), format!("expected -500..9000 m, got {}", o.alt_m));
    }
    if !(0.0..=WORLD_HALF_EXTENT_M).contains(&w.ground_half_size_m) {
        bad(
            "world.ground_half_size_m".into(),
            format!("expected 0..{WORLD_HALF_EXTENT_M} m, got {}", w.ground_half_size_m),
        );
    }
    if let Some(h) = w.water_level_m
        && !(-100.0..=100.0).contains(&h)
    {
        bad("world.water_level_m".into(), format!("expected -100..100 m, got {h}"));
    }
    check_material("world.ground_material".into(), &w.ground_material, bad);
    let solids = w.buildings.len() + w.boxes.len() + w.extrusions.len();
    if solids > MAX_SOLIDS {
        bad("world".into(), format!("{solids} boxes, buildings and extrusions: at most {MAX_SOLIDS}"));
    }
    for (i, b) in w.buildings.iter().enumerate() {
        validate_building(&format!("world.buildings[{i}]"), b, bad);
    }
    for (i, x) in w.extrusions.iter().enumerate() {
        let path = format!("world.extrusions[{i}]");
        if x.footprint_ne_m.len() > MAX_POLYGON_VERTICES {
            bad(format!("{path}.footprint_ne_m"), format!("at most {MAX_POLYGON_VERTICES} vertices"));
        } else if x.footprint_ne_m.len() < 3 || sim::world::triangulate(&x.footprint_ne_m).is_none() {
            bad(
                format!("{path}.footprint_ne_m"),
                "expected at least 3 vertices of a simple (not self-crossing) polygon".into(),
            );
        }
        if !x.footprint_ne_m.iter().all(|v| inside(v[0], v[1], 0.0)) {
            bad(format!("{path}.footprint_ne_m"), outside_msg("every vertex"));
        }
        if !(pos(x.height_m) && x.height_m <= WORLD_HEIGHT_M) {
            bad(format!("{path}.height_m"), format!("expected 0 < height <= {WORLD_HEIGHT_M} m, got {}", x.height_m));
        } else if !(0.0..x.height_m).contains(&x.base_m) {
            bad(format!("{path}.base_m"), format!("expected 0 <= base < height ({} m), got {}", x.height_m, x.base_m));
        }
        check_material(format!("{path}.material"), &x.material, bad);
    }
    if let Some(t) = &w.terrain {
        validate_terrain(t, bad);
    }
    for (i, b) in w.boxes.iter().enumerate() {
        let path = format!("world.boxes[{i}]");
        if !b.size_m.iter().all(|&x| pos(x) && x <= 2.0 * WORLD_HALF_EXTENT_M) {
            bad(
                format!("{path}.size_m"),
                format!("expected three positive sizes up to {} m, got {:?}", 2.0 * WORLD_HALF_EXTENT_M, b.size_m),
            );
        } else if !inside(b.center_neu_m[0], b.center_neu_m[1], b.size_m[0].hypot(b.size_m[1]) / 2.0) {
            bad(format!("{path}.center_neu_m"), outside_msg("the whole box"));
        } else if (b.center_neu_m[2].abs() + b.size_m[2] / 2.0) > WORLD_HEIGHT_M {
            bad(format!("{path}.center_neu_m"), format!("the box must lie within {WORLD_HEIGHT_M} m of the ground"));
        }
        check_material(format!("{path}.material"), &b.material, bad);
    }
}

/// A building's size, position, walls, rooms and doors make a building `sim` can build.
fn validate_building(path: &str, b: &sim::Building, bad: &mut Bad<'_>) {
    let [len, wid] = b.size_m;
    if !(pos(len) && pos(wid) && pos(b.height_m) && len.max(wid) <= 2.0 * WORLD_HALF_EXTENT_M) {
        bad(
            format!("{path}.size_m"),
            format!("expected positive length, width (up to {} m) and height_m", 2.0 * WORLD_HALF_EXTENT_M),
        );
        return;
    }
    if b.height_m > WORLD_HEIGHT_M {
        bad(format!("{path}.height_m"), format!("expected at most {WORLD_HEIGHT_M} m, got {}", b.height_m));
    }
    if !inside(b.center_ne_m[0], b.center_ne_m[1], len.hypot(wid) / 2.0) {
        bad(format!("{path}.center_ne_m"), outside_msg("the whole building"));
    }
    let t = b.wall_thickness_m;
    if !(pos(t) && 2.0 * t < len.min(wid) && t < b.height_m) {
        bad(
            format!("{path}.wall_thickness_m"),
            format!(
                "expected 0 < thickness < {} m (half the building's width) and below its height, got {t}",
                len.min(wid) / 2.0
            ),
        );
        return;
    }
    // Each room at least a metre long between its walls.
    if !(1..=MAX_ROOMS).contains(&b.rooms) || (len - t) / f64::from(b.rooms) < 1.0 + t {
        bad(
            format!("{path}.rooms"),
            format!("expected 1..{MAX_ROOMS} rooms of at least 1 m each along the length, got {}", b.rooms),
        );
    }
    for (i, d) in b.doors.iter().enumerate() {
        let wall_len = match d.wall {
            sim::Wall::North | sim::Wall::South => wid,
            sim::Wall::East | sim::Wall::West => len,
        };
        if !(pos(d.width_m) && d.offset_m.abs() + d.width_m / 2.0 <= wall_len / 2.0 - t) {
            bad(
                format!("{path}.doors[{i}]"),
                format!("the door ({} m wide at {} m) must fit in its {wall_len} m wall", d.width_m, d.offset_m),
            );
        }
        if !(pos(d.height_m) && d.height_m < b.height_m - t) {
            bad(
                format!("{path}.doors[{i}].height_m"),
                format!("expected 0 < height < the building's height minus its roof, got {}", d.height_m),
            );
        }
    }
    check_material(format!("{path}.material"), &b.material, bad);
}

fn validate_terrain(t: &TerrainSpec, bad: &mut Bad<'_>) {
    if !(pos(t.half_size_m) && t.half_size_m <= 5000.0) {
        bad("world.terrain.half_size_m".into(), format!("expected 0 < half_size_m <= 5000 m, got {}", t.half_size_m));
    }
    if !(t.cell_m >= 0.5 && t.cell_m <= t.half_size_m) || t.half_size_m / t.cell_m > 1000.0 {
        bad(
            "world.terrain.cell_m".into(),
            format!("expected 0.5 m <= cell_m <= half_size_m and at most 2000 cells a side, got {}", t.cell_m),
        );
    }
    if !(0.0..=200.0).contains(&t.amplitude_m) {
        bad("world.terrain.amplitude_m".into(), format!("expected 0..200 m, got {}", t.amplitude_m));
    }
    if !(t.wavelength_m >= 2.0 * t.cell_m) {
        bad("world.terrain.wavelength_m".into(), format!("expected at least twice cell_m, got {}", t.wavelength_m));
    }
    check_material("world.terrain.material".into(), &t.material, bad);
}

fn validate_vehicle(s: &Scenario, bad: &mut Bad<'_>) {
    let v = &s.vehicle;
    if let Some(m) = v.mass_kg
        && !(1.0..=8.1).contains(&m)
    {
        bad("vehicle.mass_kg".into(), format!("expected 1..8.1 kg (4.3 kg airframe + 3.8 kg payload), got {m}"));
    }
    if let Some(c) = v.battery_charge_frac
        && !(0.0..=1.0).contains(&c)
    {
        bad("vehicle.battery_charge_frac".into(), format!("expected 0..1, got {c}"));
    }
    if let Some(c) = v.battery_capacity_mah
        && !(pos(c) && c <= 200_000.0)
    {
        // The autopilot's BATT_CAPACITY is set from it, and takes at most 200 Ah.
        bad("vehicle.battery_capacity_mah".into(), format!("expected 0 < capacity <= 200000 mAh, got {c}"));
    }
    if !inside(v.start_ne_m[0], v.start_ne_m[1], 0.0) {
        bad("vehicle.start_ne_m".into(), outside_msg("the start"));
    }
    if let Some(h) = v.start_up_m
        && !(-100.0..=WORLD_HEIGHT_M).contains(&h)
    {
        bad("vehicle.start_up_m".into(), format!("expected -100..{WORLD_HEIGHT_M} m, got {h}"));
    }
    let w = &s.wind;
    if !(0.0..=10_000.0).contains(&w.length_scale_m) {
        bad("wind.length_scale_m".into(), format!("expected 0..10000 m (below 1 m: 1 m), got {}", w.length_scale_m));
    }
    if !(0.0..=30.0).contains(&w.speed_mps) {
        bad("wind.speed_mps".into(), format!("expected 0..30 m/s, got {}", w.speed_mps));
    }
    if !(0.0..=10.0).contains(&w.gust_sigma_mps) {
        bad("wind.gust_sigma_mps".into(), format!("expected 0..10 m/s, got {}", w.gust_sigma_mps));
    }
    let mut params = flight::Params::default();
    for (k, val) in &s.params {
        if let Err(e) = params.set(k, *val) {
            bad(format!("params.{k}"), e.to_string());
        }
    }
}

fn validate_sensors(s: &Scenario, bad: &mut Bad<'_>) {
    let sensor_problems = [
        ("sensors.imu", s.sensors.imu.as_ref().map(|p| p.validate())),
        ("sensors.baro", s.sensors.baro.as_ref().map(|p| p.validate())),
        ("sensors.mag", s.sensors.mag.as_ref().map(|p| p.validate())),
        ("sensors.laser_forward", s.sensors.laser_forward.as_ref().map(|p| p.validate())),
        ("sensors.gnss", s.sensors.gnss.as_ref().map(|p| p.validate())),
        ("sensors.stereo", s.sensors.stereo.as_ref().map(|p| p.validate())),
        ("sensors.thermal", s.sensors.thermal.as_ref().map(|p| p.validate())),
        ("thermal.environment", Some(s.thermal.environment.validate())),
    ];
    for (table, problems) in sensor_problems {
        for e in problems.unwrap_or_default() {
            bad(format!("{table}.{}", e.key), e.why);
        }
    }
    if let Some(st) = &s.sensors.stereo {
        for material in st.texture_density_per_m2.keys().filter(|m| *m != "default") {
            check_material(format!("sensors.stereo.texture_density_per_m2.{material}"), material, bad);
        }
    }
    if let Some(imu) = &s.sensors.imu
        && imu.rate_hz > s.run.physics_rate_hz
    {
        bad(
            "sensors.imu.rate_hz".into(),
            format!("expected at most run.physics_rate_hz ({}), got {}", s.run.physics_rate_hz, imu.rate_hz),
        );
    }
    match s.sensors.laser_down_params() {
        Some(Ok(p)) => {
            for e in p.validate() {
                bad(format!("sensors.laser_down.{}", e.key), e.why);
            }
        }
        Some(Err(why)) => bad("sensors.laser_down".into(), why),
        None => {}
    }
    if s.ekf.is_some() {
        for sensor in [SensorId::Imu, SensorId::Baro, SensorId::Mag, SensorId::Gnss] {
            if !s.sensors.has(sensor) {
                bad("ekf".into(), format!("the EKF needs [sensors.{sensor}]"));
            }
        }
    }
    validate_copilot(s, bad);
}

/// `[copilot]`: which sensors are wired and how late, and each of its parts' tables with
/// what that part needs wired.
fn validate_copilot(s: &Scenario, bad: &mut Bad<'_>) {
    for (i, sensor) in s.copilot.sensors.iter().enumerate() {
        if !s.sensors.has(*sensor) {
            bad(
                format!("copilot.sensors[{i}]"),
                format!("sensor '{sensor}' is not switched on: add [sensors.{sensor}]"),
            );
        }
        if s.copilot.sensors[..i].contains(sensor) {
            bad(format!("copilot.sensors[{i}]"), format!("'{sensor}' is listed twice"));
        }
    }
    for (sensor, ms) in &s.copilot.latency_ms {
        if !s.copilot.sensors.contains(sensor) {
            bad(format!("copilot.latency_ms.{sensor}"), format!("'{sensor}' is not in copilot.sensors"));
        }
        if !(0.0..=1000.0).contains(ms) {
            bad(format!("copilot.latency_ms.{sensor}"), format!("expected 0..1000 ms, got {ms}"));
        }
    }
    if let Some(nav) = &s.copilot.nav {
        for (key, why) in nav.problems() {
            bad(format!("copilot.nav.{key}"), why);
        }
        if !s.copilot.sensors.contains(&SensorId::Imu) {
            bad(
                "copilot.nav".into(),
                "the navigation filter needs the IMU wired: add \"imu\" to copilot.sensors".into(),
            );
        }
        if !s.copilot.sensors.contains(&SensorId::Gnss) {
            bad(
                "copilot.nav".into(),
                "the navigation filter starts from a GNSS fix: add \"gnss\" to copilot.sensors".into(),
            );
        }
    }
    if let Some(t) = &s.copilot.thermal {
        if let Some(p) = t.problem() {
            let (table, why) = p.split_once(": ").unwrap_or(("", p.as_str()));
            bad(format!("copilot.thermal.{table}"), why.to_string());
        }
        if !s.copilot.sensors.contains(&SensorId::Thermal) {
            bad(
                "copilot.thermal".into(),
                "the victim search needs the thermal camera wired: add \"thermal\" to copilot.sensors".into(),
            );
        }
        if s.copilot.nav.is_none() {
            bad(
                "copilot.thermal".into(),
                "the victim search georeferences with the copilot's navigation: add [copilot.nav]".into(),
            );
        }
    }
    if let Some(m) = &s.copilot.mapping {
        validate_mapping(s, m, bad);
    }
    if let Some(c) = &s.copilot.classify {
        validate_classify(s, c, bad);
    }
    if let Some(t) = &s.copilot.thermal_map {
        if let Some(p) = t.problem() {
            bad("copilot.thermal_map".into(), p);
        }
        if !s.copilot.sensors.contains(&SensorId::Thermal) || s.sensors.thermal.is_none() {
            bad(
                "copilot.thermal_map".into(),
                "the thermal map needs the thermal camera on and wired: add [sensors.thermal] and \"thermal\" to copilot.sensors".into(),
            );
        }
        if s.copilot.nav.is_none() {
            bad(
                "copilot.thermal_map".into(),
                "the frames are geotagged with the copilot's navigation: add [copilot.nav]".into(),
            );
        }
    }
    if let Some(c) = &s.copilot.control_points {
        if s.copilot.mapping.is_none() {
            bad("copilot.control_points".into(), "ties the copilot's map to the ground: add [copilot.mapping]".into());
        }
        if let Some(p) = c.problem() {
            bad("copilot.control_points".into(), p);
        }
    }
    validate_copilot_mission(s, bad);
}

/// `[copilot.mapping]`.
fn validate_mapping(s: &Scenario, m: &copilot::mapping::MapParams, bad: &mut Bad<'_>) {
    if let Some(p) = m.problem() {
        bad("copilot.mapping".into(), p);
    }
    if !s.copilot.sensors.contains(&SensorId::Mapping) || s.sensors.mapping.is_none() {
        bad(
            "copilot.mapping".into(),
            "the mapping needs the mapping camera on and wired: add [sensors.mapping] and \"mapping\" to copilot.sensors".into(),
        );
    }
    if s.copilot.nav.is_none() {
        bad(
            "copilot.mapping".into(),
            "the images are geotagged with the copilot's navigation: add [copilot.nav]".into(),
        );
    }
}

/// `[copilot.classify]`.
fn validate_classify(s: &Scenario, c: &crate::map::classes::ClassifySpec, bad: &mut Bad<'_>) {
    if s.copilot.mapping.is_none() {
        bad("copilot.classify".into(), "classifies the copilot's map: add [copilot.mapping]".into());
    }
    if let Some(p) = c.params.problem() {
        bad("copilot.classify.params".into(), p);
    }
    for (i, r) in c.samples.iter().enumerate() {
        if r.polygon_ne_m.len() < 3 || r.polygon_ne_m.iter().flatten().any(|v| !v.is_finite()) {
            bad(
                format!("copilot.classify.samples[{i}].polygon_ne_m"),
                "expected at least three finite vertices".into(),
            );
        }
    }
    let classes: std::collections::BTreeSet<_> = c.samples.iter().map(|r| r.class).collect();
    if classes.len() < 2 {
        bad("copilot.classify.samples".into(), "expected regions of at least two classes".into());
    }
}

/// `[copilot.search_plan]` and `[copilot.rescue]`.
fn validate_copilot_mission(s: &Scenario, bad: &mut Bad<'_>) {
    if let Some(p) = &s.copilot.search_plan {
        if let Some(why) = p.problem() {
            bad("copilot.search_plan".into(), why);
        } else if let Err(e) = crate::runner::search_plan(s) {
            let e = e.to_string();
            bad("copilot.search_plan".into(), e.trim_start_matches("copilot.search_plan: ").to_string());
        }
        if s.copilot.thermal.is_none() || s.sensors.thermal.is_none() {
            bad(
                "copilot.search_plan".into(),
                "the lines are spaced by the thermal camera's footprint: add [sensors.thermal] and [copilot.thermal]"
                    .into(),
            );
        }
        if s.mission.lawnmower.is_some() {
            bad(
                "mission.lawnmower".into(),
                "the copilot plans the search ([copilot.search_plan]): leave out mission.lawnmower (waypoints fly first)"
                    .into(),
            );
        }
        if s.copilot.mode != CopilotMode::Mission {
            bad("copilot.search_plan".into(), "the copilot flies its plan: copilot.mode must be \"mission\"".into());
        }
    }
    if let Some(r) = &s.copilot.rescue {
        if let Some(why) = r.problem() {
            bad("copilot.rescue".into(), why);
        }
        if s.copilot.search_plan.is_none() {
            bad("copilot.rescue".into(), "the rescue follows the scan: add [copilot.search_plan]".into());
        }
        if s.mission.end != MissionEnd::Hold {
            bad(
                "mission.end".into(),
                "the rescue flies on after the scan and returns itself: expected \"hold\"".into(),
            );
        }
    }
    if !s.copilot.keep_out.is_empty() && s.copilot.rescue.is_none() {
        bad("copilot.keep_out".into(), "the zones keep the rescue's legs clear: add [copilot.rescue]".into());
    }
    if s.copilot.keep_out.len() > MAX_KEEP_OUT {
        bad("copilot.keep_out".into(), format!("at most {MAX_KEEP_OUT} zones"));
    }
    for (i, z) in s.copilot.keep_out.iter().enumerate().take(MAX_KEEP_OUT) {
        let path = format!("copilot.keep_out[{i}]");
        let n = z.polygon_ne_m.len();
        if !(3..=MAX_POLYGON_VERTICES).contains(&n) || !z.polygon_ne_m.iter().all(|v| inside(v[0], v[1], 0.0)) {
            bad(
                format!("{path}.polygon_ne_m"),
                format!("expected 3 to {MAX_POLYGON_VERTICES} vertices within the world, got {n}"),
            );
        }
        if !(0.0..=WORLD_HEIGHT_M).contains(&z.top_m) {
            bad(format!("{path}.top_m"), format!("expected 0..{WORLD_HEIGHT_M} m above the origin, got {}", z.top_m));
        }
    }
    let t = s.vehicle.payload.terminal_speed_mps;
    if !(0.5..=100.0).contains(&t) {
        bad("vehicle.payload.terminal_speed_mps".into(), format!("expected 0.5..100 m/s, got {t}"));
    }
}

fn validate_link(l: &LinkSpec, bad: &mut Bad<'_>) {
    if !(0.0..=5000.0).contains(&l.latency_ms) {
        bad("link.latency_ms".into(), format!("expected 0..5000 ms, got {}", l.latency_ms));
    }
    if !(0.0..=1.0).contains(&l.loss) {
        bad("link.loss".into(), format!("expected a probability 0..1, got {}", l.loss));
    }
    if l.bandwidth_bytes_s < 0.0 {
        bad("link.bandwidth_bytes_s".into(), format!("expected >= 0, got {}", l.bandwidth_bytes_s));
    }
    if let Some(k) = &l.sign_key_hex
        && let Err(e) = mavwire::SigningKey::from_hex(k)
    {
        bad("link.sign_key_hex".into(), e.to_string());
    }
}

/// `lat`, `lon` within the world around `origin`.
fn near(origin: &OriginSpec, lat: f64, lon: f64) -> bool {
    let frame = msgs::geo::LocalFrame::new(msgs::geo::Lla::from_deg(origin.lat_deg, origin.lon_deg, origin.alt_m));
    let p = frame.ned_from_lla(&msgs::geo::Lla::from_deg(lat, lon, origin.alt_m));
    inside(p.x, p.y, 0.0)
}

fn validate_mission(m: &MissionSpec, origin: &OriginSpec, bad: &mut Bad<'_>) {
    if !(0.0..=500.0).contains(&m.takeoff_alt_m) {
        bad("mission.takeoff_alt_m".into(), format!("expected 0..500 m, got {}", m.takeoff_alt_m));
    }
    if !(0.0..=20.0).contains(&m.speed_mps) {
        bad("mission.speed_mps".into(), format!("expected 0..20 m/s, got {}", m.speed_mps));
    }
    if m.waypoints.len() > MAX_WAYPOINTS {
        bad("mission.waypoints".into(), format!("at most {MAX_WAYPOINTS} waypoints, got {}", m.waypoints.len()));
    }
    for (i, wp) in m.waypoints.iter().enumerate() {
        if let Some([n, e]) = wp.ne_m
            && !inside(n, e, 0.0)
        {
            bad(format!("mission.waypoints[{i}].ne_m"), outside_msg("a waypoint"));
        }
        if let (Some(lat), Some(lon)) = (wp.lat_deg, wp.lon_deg) {
            if !(lat.abs() <= 90.0 && lon.abs() <= 180.0) {
                bad(
                    format!("mission.waypoints[{i}]"),
                    format!("expected latitude -90..90 and longitude -180..180, got {lat}, {lon}"),
                );
            } else if !near(origin, lat, lon) {
                bad(format!("mission.waypoints[{i}]"), outside_msg("a waypoint"));
            }
        }
        let has_ne = wp.ne_m.is_some();
        let has_ll = wp.lat_deg.is_some() && wp.lon_deg.is_some();
        if has_ne == has_ll {
            bad(
                format!("mission.waypoints[{i}]"),
                "expected either ne_m = [north, east] or both lat_deg and lon_deg".into(),
            );
        }
        if !(0.5..=500.0).contains(&wp.alt_m) {
            bad(format!("mission.waypoints[{i}].alt_m"), format!("expected 0.5..500 m above home, got {}", wp.alt_m));
        }
        if wp.hold_s < 0.0 || wp.acceptance_m < 0.0 {
            bad(format!("mission.waypoints[{i}]"), "hold_s and acceptance_m must not be negative".into());
        }
        if !(0.0..=20.0).contains(&wp.speed_mps) {
            bad(format!("mission.waypoints[{i}].speed_mps"), format!("expected 0..20 m/s, got {}", wp.speed_mps));
        }
    }
    if let Some(lm) = &m.lawnmower {
        if lm.polygon_ne_m.len() > MAX_POLYGON_VERTICES {
            bad("mission.lawnmower.polygon_ne_m".into(), format!("at most {MAX_POLYGON_VERTICES} vertices"));
        }
        if !lm.polygon_ne_m.iter().all(|v| inside(v[0], v[1], 0.0)) {
            bad("mission.lawnmower.polygon_ne_m".into(), outside_msg("every vertex"));
        } else if let Some(lines) = lawnmower_lines(lm)
            && m.waypoints.len() + 2 * lines > MAX_WAYPOINTS
        {
            bad(
                "mission.lawnmower.spacing_m".into(),
                format!(
                    "{lines} lines over this polygon and {} waypoints: at most {MAX_WAYPOINTS} points (a wider spacing)",
                    m.waypoints.len()
                ),
            );
        }
        if lm.polygon_ne_m.len() < 3 {
            bad(
                "mission.lawnmower.polygon_ne_m".into(),
                format!("expected at least 3 vertices, got {}", lm.polygon_ne_m.len()),
            );
        }
        if !(pos(lm.spacing_m) && lm.spacing_m >= 1.0) {
            bad("mission.lawnmower.spacing_m".into(), format!("expected at least 1 m, got {}", lm.spacing_m));
        }
        if !(0.5..=500.0).contains(&lm.alt_m) {
            bad("mission.lawnmower.alt_m".into(), format!("expected 0.5..500 m, got {}", lm.alt_m));
        }
    }
}

/// How many lines the lawnmower would fly: the polygon's width across the line direction
/// over the spacing (None without a usable spacing).
fn lawnmower_lines(lm: &LawnmowerSpec) -> Option<usize> {
    if !(lm.spacing_m >= 1.0) {
        return None;
    }
    let (sin, cos) = lm.angle_deg.to_radians().sin_cos();
    let across = lm.polygon_ne_m.iter().map(|v| -v[0] * sin + v[1] * cos);
    let (lo, hi) = across.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| (lo.min(x), hi.max(x)));
    Some(((hi - lo) / lm.spacing_m).ceil().max(0.0) as usize + 1)
}

fn validate_events(s: &Scenario, bad: &mut Bad<'_>) {
    let r = &s.run;
    for (i, e) in s.events.iter().enumerate() {
        if !(e.at_s() >= 0.0 && e.at_s() <= r.duration_s) {
            bad(
                format!("events[{i}].at_s"),
                format!("expected 0..run.duration_s ({}), got {}", r.duration_s, e.at_s()),
            );
        }
        if !(0.0..=86_400.0).contains(&e.duration_s()) {
            bad(
                format!("events[{i}].duration_s"),
                format!("expected 0..86400 s (0: to the end), got {}", e.duration_s()),
            );
        }
        match e {
            EventSpec::LinkLoss { .. } => {}
            EventSpec::Param { name, value, .. } => {
                if let Err(err) = flight::Params::default().set(name, *value) {
                    bad(format!("events[{i}].name"), err.to_string());
                }
            }
            EventSpec::SensorFault { sensor, fault, .. } => {
                if let Err(why) = fault.validate(*sensor) {
                    bad(format!("events[{i}].fault"), why);
                } else if !s.sensors.has(*sensor) {
                    bad(
                        format!("events[{i}].sensor"),
                        format!("sensor '{sensor}' is not switched on: add [sensors.{sensor}]"),
                    );
                }
            }
        }
    }
}

/// Checks of `[thermal]` and `[dataset]`.
fn validate_thermal(s: &Scenario) -> Vec<Problem> {
    let mut out = Vec::new();
    let mut bad = |path: String, message: String| out.push(Problem { path, line: None, message });
    let t = &s.thermal;
    let max_actors = sensors_sim::render::MAX_ACTORS - 1;
    let extra = (s.dataset.extra_victims[1] as usize).saturating_add(s.dataset.extra_distractors[1] as usize);
    if t.victims.len() + t.distractors.len() + extra > max_actors {
        bad(
            "thermal".into(),
            format!(
                "{} victims + {} distractors (+ up to {extra} added by [dataset]): at most {max_actors} in all",
                t.victims.len(),
                t.distractors.len()
            ),
        );
    }
    for (i, v) in t.victims.iter().enumerate() {
        for e in v.validate() {
            bad(format!("thermal.victims[{i}].{}", e.key), e.why);
        }
    }
    for (i, d) in t.distractors.iter().enumerate() {
        if let Some(c) = d.temperature_c
            && !(-40.0..=600.0).contains(&c)
        {
            bad(format!("thermal.distractors[{i}].temperature_c"), format!("expected -40..600 C, got {c}"));
        }
        let limit = d.kind.max_speed_mps();
        if !(d.drift_ne_mps[0].hypot(d.drift_ne_mps[1]) <= limit) {
            bad(
                format!("thermal.distractors[{i}].drift_ne_mps"),
                format!("expected a drift of at most {limit} m/s for a {} (finite numbers)", d.kind.class()),
            );
        }
    }
    let drifters = t.victims.iter().enumerate().map(|(i, v)| super::drift::Drifter {
        path: format!("thermal.victims[{i}]"),
        start_neu_m: v.position_neu_m,
        drift_ne_mps: v.drift_ne_mps,
    });
    let drifters = drifters.chain(t.distractors.iter().enumerate().map(|(i, d)| super::drift::Drifter {
        path: format!("thermal.distractors[{i}]"),
        start_neu_m: d.position_neu_m,
        drift_ne_mps: d.drift_ne_mps,
    }));
    // (Only for a file within the actors' limit: one over it is refused already, and its
    // thousands of drifters need not be tested against thousands of solids.)
    let drifters: Vec<_> = drifters.collect();
    if drifters.len() <= max_actors {
        for (path, why) in super::drift::problems(&s.world, &drifters, s.run.duration_s) {
            bad(path, why);
        }
    }
    if let Some(m) = &s.sensors.mapping
        && !(m.rate_hz > 0.0 && m.rate_hz <= 30.0)
    {
        bad("sensors.mapping.rate_hz".into(), format!("expected 0..30 Hz, got {}", m.rate_hz));
    }
    if let Some(o) = s.sensors.mapping.as_ref().and_then(|m| m.forward_overlap)
        && !(0.0..=0.95).contains(&o)
    {
        bad("sensors.mapping.forward_overlap".into(), format!("expected 0..0.95, got {o}"));
    }
    if let Some(p) = s.sensors.mapping.as_ref().and_then(|m| m.pitch_down_deg)
        && !(30.0..=90.0).contains(&p)
    {
        bad(
            "sensors.mapping.pitch_down_deg".into(),
            format!("expected 30..=90 deg below the horizontal (90: nadir; a map needs the ground in view), got {p}"),
        );
    }
    let d = &s.dataset;
    let ranges = [
        ("altitude_m", d.altitude_m, 2.0, 500.0),
        ("pitch_down_deg", d.pitch_down_deg, 0.0, 90.0),
        ("ambient_c", d.ambient_c, -40.0, 55.0),
        ("water_below_ambient_k", d.water_below_ambient_k, -10.0, 40.0),
        ("time_of_day_h", d.time_of_day_h, 0.0, 24.0),
        ("sea_state", d.sea_state, 0.0, 9.0),
        ("relative_humidity", d.relative_humidity, 0.0, 1.0),
    ];
    for (key, [lo, hi], min, max) in ranges {
        if !(lo >= min && hi <= max && lo <= hi) {
            bad(
                format!("dataset.{key}"),
                format!("expected [lo, hi] with {min} <= lo <= hi <= {max}, got [{lo}, {hi}]"),
            );
        }
    }
    if !(1..=1000).contains(&d.frames_per_seed) {
        bad("dataset.frames_per_seed".into(), format!("expected 1..1000, got {}", d.frames_per_seed));
    }
    if !(0.0..=1.0).contains(&d.label_padding) {
        bad("dataset.label_padding".into(), format!("expected 0..1 of the box side, got {}", d.label_padding));
    }
    for e in d.agc.validate() {
        bad(format!("dataset.agc.{}", e.key), e.why);
    }
    for (key, [lo, hi]) in [("extra_victims", d.extra_victims), ("extra_distractors", d.extra_distractors)] {
        if lo > hi {
            bad(format!("dataset.{key}"), format!("expected lo <= hi, got [{lo}, {hi}]"));
        }
    }
    if !(1 <= d.group_size[0] && d.group_size[0] <= d.group_size[1]) {
        bad("dataset.group_size".into(), format!("expected 1 <= lo <= hi, got {:?}", d.group_size));
    }
    if !(0.0..=200.0).contains(&d.group_radius_m) {
        bad("dataset.group_radius_m".into(), format!("expected 0..200 m, got {}", d.group_radius_m));
    }
    if !(d.area_half_size_m > 0.0 && d.area_half_size_m <= 2000.0) {
        bad("dataset.area_half_size_m".into(), format!("expected 0..2000 m, got {}", d.area_half_size_m));
    }
    if !(0.0..=100.0).contains(&d.position_jitter_m) {
        bad("dataset.position_jitter_m".into(), format!("expected 0..100 m, got {}", d.position_jitter_m));
    }
    if !(0.0..=1.0).contains(&d.background_fraction) {
        bad("dataset.background_fraction".into(), format!("expected 0..1, got {}", d.background_fraction));
    }
    out
}
