//! The shipped rubble field as a mapping test (issue 17, thesis chapter 4): its 456 images
//! become a map whose checkpoints, reprojection error and classification meet the
//! scenario's `[expect.map]`, and whose files are written; the copilot made a map at the
//! end of each line while it flew. The same flight's victim search (issue 16, thesis 6.2)
//! meets its `[expect.search]`; the night variant is `tests/rubble_search.rs`.

/// Flies `s` headless (no plots) into the test folder `name`.
fn fly(s: &scenarios::schema::Scenario, name: &str) -> (std::path::PathBuf, scenarios::stats::RunData) {
    let dir = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    let mut opts = scenarios::runner::RunOptions::headless(dir.clone());
    opts.plots = false;
    let d = scenarios::runner::run(s, &opts).expect("flies");
    (dir, d)
}

/// A map's images, pairs, reprojection error and checkpoints, for the log.
fn describe(r: &copilot::mapping::MapReport, c: &scenarios::map::Checkpoints) -> String {
    format!(
        "{} of {} images, {} of {} pairs, {:?} px; checkpoints {} median {:.3} m, 95% {:.3} m (geotags {:.3}, {:.3})",
        r.mapped,
        r.images,
        r.pairs_verified,
        r.pairs_tried,
        r.adjust.as_ref().map(|a| (a.rmse_before_px, a.rmse_after_px)),
        c.count,
        c.median_m,
        c.p95_m,
        c.geotags_median_m,
        c.geotags_p95_m
    )
}

#[test]
fn the_rubble_field_is_mapped_and_classified_within_its_expectations() {
    let (_, s) = scenarios::load("rubble_field").expect("shipped");
    let (dir, d) = fly(&s, "mapping_rubble_field");
    let checks = scenarios::eval::evaluate(&s, &d);
    let map: Vec<_> = checks.iter().filter(|c| c.name.starts_with("map.")).collect();
    assert_eq!(map.len(), 6, "{checks:?}");
    let search: Vec<_> = checks.iter().filter(|c| c.name.starts_with("search.")).collect();
    assert_eq!(search.len(), 4, "{checks:?}");
    for c in &checks {
        println!("{}: {} (required {})", c.name, c.measured, c.required);
    }
    for c in &checks {
        assert!(c.passed, "{}: {} (required {})", c.name, c.measured, c.required);
    }
    for f in ["map.png", "map.tif", "map.kml", "map.json", "classes.png", "classes.tif"] {
        assert!(dir.join(f).is_file(), "{f} missing");
    }
    let m = d.map.expect("a map summary");
    // The map grew in flight: one at the end of each of the lawnmower's lines but the last
    // (measured: 11, the first at 63 s from 28 images), each on its checkpoints as the final
    // one is (measured: medians 0.02-0.19 m).
    let report = m.report.as_ref().expect("a map");
    assert!(m.in_flight.len() >= 8, "{:?}", m.in_flight);
    let first = &m.in_flight[0];
    assert!(first.images < report.images / 4 && first.mapped >= first.images * 9 / 10, "{first:?}");
    for w in m.in_flight.windows(2) {
        assert!(w[1].t_s > w[0].t_s && w[1].mapped > w[0].mapped, "{w:?}");
    }
    for f in &m.in_flight {
        assert!(f.width.max(f.height) <= 1024, "{f:?}");
        assert!(f.checkpoints >= 4 && f.checkpoint_median_m.is_some_and(|e| e < 1.0), "{f:?}");
    }
    let c = m.classes.expect("classified");
    // Every class the world has on the map is found somewhere (no column of zeros where
    // its row has pixels).
    for k in 0..5 {
        let truth: u64 = c.confusion[k].iter().sum();
        let mapped: u64 = c.confusion.iter().map(|r| r[k]).sum();
        assert!(truth == 0 || mapped > 0, "class {k}: {:?}", c.confusion);
    }
}

#[test]
fn an_oblique_camera_maps_its_strips_onto_the_checkpoints() {
    // Two 120 m lines at 40 m astride the north-south road, flown both ways, with the
    // mapping camera tilted 35 degrees forward of nadir (55 below the horizon): each line
    // looks 28 m ahead of the vehicle. (Measured: 39 of 42 images mapped, 2.84 -> 0.42 px;
    // 9 checkpoints, median 0.25 m and 95 % 1.23 m, the geotags alone 1.15 m and 4.49 m:
    // farther from the nadir, each pixel's ground is larger and the flat-ground assumption
    // moves more.)
    // The mapping pass alone.
    let mut s = scenarios::load("rubble_field").expect("shipped").1.without_victim_search();
    let line = |n: f64, e: f64| scenarios::schema::WaypointSpec {
        ne_m: Some([n, e]),
        lat_deg: None,
        lon_deg: None,
        alt_m: 40.0,
        hold_s: 0.0,
        acceptance_m: 2.0,
        speed_mps: 0.0,
    };
    s.mission.takeoff_alt_m = 40.0;
    s.mission.speed_mps = 6.0;
    s.mission.waypoints = vec![line(-60.0, -96.0), line(60.0, -96.0), line(60.0, -80.0), line(-60.0, -80.0)];
    s.run.duration_s = 150.0;
    s.sensors.mapping.as_mut().expect("a mapping camera").pitch_down_deg = Some(55.0);
    // Its checks are the whole survey's.
    s.expect.map = None;
    s.copilot.classify = None;
    let (dir, d) = fly(&s, "mapping_oblique");
    let m = d.map.expect("a map summary");
    let r = m.report.as_ref().unwrap_or_else(|| panic!("no map: {:?}", m.error));
    let c = m.checkpoints.as_ref().expect("checkpoints in view");
    println!("oblique: {}", describe(r, c));
    assert!(r.images >= 30 && r.mapped * 10 >= r.images * 9, "{r:?}");
    assert!(r.adjust.as_ref().is_some_and(|a| a.rmse_after_px < 1.0), "{r:?}");
    assert!(c.count >= 2 && c.median_m < 1.0 && c.p95_m < 3.0, "{c:?}");
    assert!(dir.join("map.tif").is_file());
}

#[test]
fn control_points_tie_a_standalone_receivers_map_to_the_ground() {
    // The rubble field on a standalone receiver (no RTK): its geotags, and the map with
    // them, sit metres off; four of the ground marks' corners, surveyed and marked in the
    // images, tie it back, and the other corners check it. (Measured, seed 1: checkpoints
    // 16, median 0.06 m and 95 % 0.20 m; the geotags alone 2.23 m and 2.35 m; without
    // the control points the adjusted map is 2.2 m off too.)
    // The mapping pass alone.
    let mut s = scenarios::load("rubble_field").expect("shipped").1.without_victim_search();
    s.sensors.gnss.as_mut().expect("a receiver").rtk = None;
    s.copilot.control_points = Some(Default::default());
    s.copilot.classify = None;
    s.expect.map.as_mut().expect("map checks").class_accuracy_min = None;
    let (_, d) = fly(&s, "mapping_control");
    for c in scenarios::eval::evaluate(&s, &d) {
        assert!(c.passed, "{}: {} (required {})", c.name, c.measured, c.required);
    }
    let m = d.map.expect("a map summary");
    let c = m.checkpoints.as_ref().expect("checkpoints");
    assert!(c.geotags_median_m > 1.0, "the receiver's bias is what the control removes: {c:?}");
    assert!(c.median_m < 0.3 && c.p95_m < 1.0, "{c:?}");
    let control = m.report.as_ref().and_then(|r| r.control.as_ref()).expect("controlled");
    assert_eq!((control.given, control.located, control.model), (4, 4, "affine"), "{control:?}");
    // Every point moves from metres off to within decimetres.
    for (name, before, after) in &control.points {
        assert!(*before > 1.0 && *after < 0.3, "{name}: {before:.2} m -> {after:.2} m");
    }
    // The independent checkpoints are the other corners.
    assert!(
        c.points
            .iter()
            .all(|p| !control.points.iter().any(|(n, _, _)| n.contains(&format!("({:.1} N, {:.1} E)", p[0], p[1]))))
    );
}

#[test]
fn the_thermal_camera_maps_the_rubble_field_at_night() {
    // Thesis Fig. 63's thermal map: the nadir thermal camera at 3 Hz over the west of the
    // field at 23 h (warm roads and roofs over cooling grass), four lines 21 m apart at 50 m.
    // (Measured: 66 of 70 frames mapped, 234 of 312 pairs, 1.54 -> 0.49 px; 9 checkpoints,
    // median 0.10 m and 95 % 0.90 m, the geotags alone 0.13 m and 0.30 m: the worst is a
    // corner at the map's edge that only a banked frame saw.)
    // The mapping pass alone.
    let mut s = scenarios::load("rubble_field").expect("shipped").1.without_victim_search();
    let line = |n: f64, e: f64| scenarios::schema::WaypointSpec {
        ne_m: Some([n, e]),
        lat_deg: None,
        lon_deg: None,
        alt_m: 50.0,
        hold_s: 0.0,
        acceptance_m: 2.0,
        speed_mps: 0.0,
    };
    s.mission.waypoints = vec![
        line(-70.0, -105.0),
        line(120.0, -105.0),
        line(120.0, -84.0),
        line(-70.0, -84.0),
        line(-70.0, -63.0),
        line(120.0, -63.0),
        line(120.0, -42.0),
        line(-70.0, -42.0),
    ];
    s.run.duration_s = 170.0;
    // (The measured figures are at the 21 C the field had then; it now flies at 14 C.)
    (s.thermal.environment.time_of_day_h, s.thermal.environment.ambient_c) = (23.0, 21.0);
    s.sensors.thermal = Some(sensors_sim::thermal::ThermalParams {
        rate_hz: 3.0,
        pitch_down_from_horizontal_deg: 90.0,
        ..Default::default()
    });
    s.sensors.mapping = None;
    s.copilot.sensors.retain(|x| *x != msgs::sensors::SensorId::Mapping);
    s.copilot.sensors.push(msgs::sensors::SensorId::Thermal);
    (s.copilot.mapping, s.copilot.classify, s.expect.map) = (None, None, None);
    s.copilot.thermal_map = Some(Default::default());
    let (dir, d) = fly(&s, "mapping_thermal");
    let m = d.thermal_map.expect("a thermal map summary");
    let r = m.report.as_ref().unwrap_or_else(|| panic!("no thermal map: {:?}", m.error));
    let c = m.checkpoints.as_ref().expect("checkpoints in view");
    println!("thermal map: {}", describe(r, c));
    assert!(r.images >= 40 && r.mapped * 10 >= r.images * 8, "{r:?}");
    assert!(r.adjust.as_ref().is_some_and(|a| a.rmse_after_px < 1.0), "{r:?}");
    assert!(c.count >= 4 && c.median_m < 1.0 && c.p95_m < 3.0, "{c:?}");
    for f in ["thermal_map.png", "thermal_map.tif", "thermal_map.kml", "thermal_map.json"] {
        assert!(dir.join(f).is_file(), "{f} missing");
    }
    assert!(d.map.is_none());
}
