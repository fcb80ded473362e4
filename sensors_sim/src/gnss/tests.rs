use super::*;
use msgs::geo::Lla;
use msgs::sensors::{Constellation, FixMode, GnssFix, SignalPath};
use sim::{Shape, World, WorldSpec};

const UTC: f64 = 1_781_000_000.0;

/// A receiver without noise, multipath or model errors, its antenna at the body origin.
fn noise_free() -> GnssParams {
    GnssParams {
        cn0_zenith_dbhz: 60.0,
        dll_bandwidth_hz: 1e-12,
        pll_bandwidth_hz: 1e-12,
        iono_model_error_frac: 0.0,
        iono_gradient_per_1000km: 0.0,
        tropo_model_error_frac: 0.0,
        ephemeris_error_sigma_m: 0.0,
        ground_reflection_loss_db: 400.0,
        rician_k_db: 60.0,
        antenna_position_m: [0.0; 3],
        ..Default::default()
    }
}

fn open_world() -> World {
    World::build(&WorldSpec { shapes: vec![Shape::Ground { half_size_m: 500.0, material: "grass".into() }] }, 9.8)
        .expect("world")
}

/// A closed 20 m x 20 m, 10 m high one-room building (no door) centred at `center_ne_m`.
fn hut(center_ne_m: [f64; 2]) -> Shape {
    Shape::Building(sim::Building {
        center_ne_m,
        size_m: [20.0, 20.0],
        height_m: 10.0,
        yaw_deg: 0.0,
        wall_thickness_m: 0.3,
        rooms: 1,
        doors: vec![],
        material: "concrete".into(),
    })
}

/// The tests' local frame.
fn frame() -> LocalFrame {
    LocalFrame::new(Lla::from_deg(41.4977, 2.1106, 150.0))
}

fn block(center_neu_m: [f64; 3], size_m: [f64; 3]) -> Shape {
    Shape::Box(sim::Block { center_neu_m, size_m, yaw_deg: 0.0, material: "concrete".into() })
}

fn fix_error(frame: &LocalFrame, f: &GnssFix, truth: &Vector3<f64>) -> (f64, f64) {
    let p = frame.ned_from_lla(&Lla::from_deg(f.lat_deg, f.lon_deg, f.alt_m));
    ((p - truth).xy().norm(), (p.z - truth.z).abs())
}

/// A receiver that tracks both systems: about twice the satellites, a smaller HDOP, and a
/// noise-free fix still exact with one receiver clock for both.
#[test]
fn galileo_joins_gps_with_one_clock() {
    let frame = frame();
    let truth = TruthState::at_rest(SimTime::ZERO, Vector3::new(10.0, -5.0, -30.0));
    let w = open_world();
    let (mut gps_n, mut both_n, mut gps_hdop, mut both_hdop) = (0, 0, 0.0, 0.0);
    for h in 0..24 {
        let utc = UTC + f64::from(h) * 3600.0;
        let p = GnssParams { antenna_position_m: [0.0; 3], ..Default::default() };
        let gps = Gnss::new(p.clone(), 7).epoch(SimTime::ZERO, utc, &truth, &w, &frame);
        let both = Gnss::new(GnssParams { galileo: true, ..p }, 7).epoch(SimTime::ZERO, utc, &truth, &w, &frame);
        assert!(both.observations.iter().any(|o| o.constellation == Constellation::Galileo), "hour {h}");
        gps_n += gps.observations.len();
        both_n += both.observations.len();
        gps_hdop += gps.fix.expect("gps fix").hdop;
        both_hdop += both.fix.expect("combined fix").hdop;
    }
    assert!(both_n as f64 > 1.6 * gps_n as f64, "{both_n} tracked with Galileo vs {gps_n} without");
    assert!(both_hdop < 0.85 * gps_hdop, "HDOP {both_hdop:.1} vs {gps_hdop:.1} (sums over a day)");
    let exact = GnssParams { galileo: true, ..noise_free() };
    let ep = Gnss::new(exact, 1).epoch(SimTime::ZERO, UTC, &truth, &w, &frame);
    let f = ep.fix.expect("fix");
    let p = frame.ned_from_lla(&Lla::from_deg(f.lat_deg, f.lon_deg, f.alt_m));
    assert!((p - truth.p_in_ned).norm() < 0.01, "exact combined fix off by {:.4} m", (p - truth.p_in_ned).norm());
}

#[test]
fn code_noise_follows_the_issue_figures() {
    let p = GnssParams::default();
    for (cn0, want) in [(45.0, 1.2), (35.0, 3.7), (30.0, 6.9)] {
        let s = p.code_sigma_m(cn0);
        assert!((s / want - 1.0).abs() < 0.05, "{cn0} dB-Hz: {s:.2} m");
    }
    assert!(p.phase_sigma_m(45.0) < 0.002);
    // A narrow correlator is quieter (about sqrt(d)).
    let narrow = GnssParams { correlator_spacing_chips: 0.1, ..p.clone() };
    assert!((narrow.code_sigma_m(45.0) / p.code_sigma_m(45.0) - 0.1f64.sqrt()).abs() < 0.02);
}

/// The observables hold the transit: a pseudorange is the geometric range from the
/// satellite's transmit position turned by the Earth's rotation, plus the clocks; the
/// transmit time precedes the epoch by range / c, and the satellite clock offsets are the
/// almanac's (tens of microseconds: kilometres).
#[test]
fn pseudoranges_hold_the_transit_time_the_earth_rotation_and_the_satellite_clocks() {
    let frame = frame();
    let truth = TruthState::at_rest(SimTime::ZERO, Vector3::new(10.0, -5.0, -30.0));
    let w = open_world();
    let p = GnssParams { iono_zenith_m: 0.0, tropo_zenith_m: 0.0, ..noise_free() };
    let mut rx = Gnss::new(p, 1);
    let clock0 = rx.rover.clock_bias_m;
    let ep = rx.epoch(SimTime::ZERO, UTC, &truth, &w, &frame);
    let antenna = ecef_from_lla(&frame.lla_from_ned(&truth.p_in_ned));
    let clock = rx.rover.clock_bias_m;
    assert!((clock - clock0).abs() < 1.0);
    let mut sagnac_max: f64 = 0.0;
    let mut sat_clock_max: f64 = 0.0;
    for o in &ep.observations {
        let sat = Vector3::from(o.sat_pos_ecef_m);
        let rho = navcore::gnss::geometric_range_m(&sat, &antenna);
        let want = rho + clock - o.sat_clock_bias_m;
        assert!((o.pseudorange_m - want).abs() < 1e-3, "PRN {}: {} vs {want}", o.prn, o.pseudorange_m);
        sagnac_max = sagnac_max.max((rho - (sat - antenna).norm()).abs());
        sat_clock_max = sat_clock_max.max(o.sat_clock_bias_m.abs());
        // The transmit position is the orbit's at the epoch minus the transit.
        let orbit = &rx.sky.iter().find(|(s, _)| s.prn == o.prn).expect("orbit").0;
        let at_tx = orbit.state(ep.gps_time_s - rho / C_MPS, gps_from_unix_s(UTC)).pos;
        assert!((at_tx - sat).norm() < 1e-3);
        let at_rx = orbit.state(ep.gps_time_s, gps_from_unix_s(UTC)).pos;
        assert!((at_rx - sat).norm() > 100.0, "the satellite moves hundreds of metres in the transit");
    }
    assert!(sagnac_max > 5.0 && sagnac_max < 40.0, "Sagnac up to {sagnac_max:.1} m");
    assert!(sat_clock_max > 1_000.0, "satellite clocks up to {sat_clock_max:.0} m");
}

#[test]
fn noise_free_observations_give_an_exact_fix_and_open_sky_a_few_metres() {
    let frame = frame();
    let truth = TruthState::at_rest(SimTime::ZERO, Vector3::new(10.0, -5.0, -30.0));
    let w = open_world();
    let mut rx = Gnss::new(noise_free(), 1);
    let ep = rx.epoch(SimTime::ZERO, UTC, &truth, &w, &frame);
    assert!(ep.observations.len() >= 6 && ep.observations.iter().all(|o| o.path == SignalPath::Direct));
    let f = ep.fix.expect("fix");
    let p = frame.ned_from_lla(&Lla::from_deg(f.lat_deg, f.lon_deg, f.alt_m));
    assert!((p - truth.p_in_ned).norm() < 0.01, "exact fix off by {:.4} m", (p - truth.p_in_ned).norm());
    assert!(f.hdop > 0.4 && f.hdop < 3.0);
    // With every error on, an open-sky fix is within a few metres over a minute.
    let mut rx = Gnss::new(GnssParams { antenna_position_m: [0.0; 3], ..Default::default() }, 2);
    let mut worst: f64 = 0.0;
    for k in 0..300 {
        let t = SimTime(k * 200_000_000);
        let ep = rx.epoch(t, UTC, &truth, &w, &frame);
        let f = ep.fix.expect("fix");
        worst = worst.max(fix_error(&frame, &f, &truth.p_in_ned).0);
        // Lock time grows; no slips in open sky.
        assert!(ep.observations.iter().all(|o| (o.lock_time_s - t.as_secs_f64()).abs() < 1e-9));
    }
    assert!(worst < 6.0, "open-sky horizontal error up to {worst:.2} m");
}

#[test]
fn inside_a_building_no_satellite_and_beside_one_satellites_drop_or_reflect() {
    let frame = frame();
    let spec = WorldSpec {
        shapes: vec![
            Shape::Ground { half_size_m: 500.0, material: "grass".into() },
            hut([0.0, 0.0]),
            // A 60 m tower just east of a street at east = 30 m.
            block([0.0, 40.0, 30.0], [200.0, 16.0, 60.0]),
            // A 30 m block across the street, whose east face mirrors the east sky.
            block([0.0, -10.0, 15.0], [200.0, 16.0, 30.0]),
        ],
    };
    let w = World::build(&spec, 9.8).expect("world");
    let p = GnssParams { antenna_position_m: [0.0; 3], ..Default::default() };
    let mut rx = Gnss::new(p.clone(), 3);
    let inside = TruthState::at_rest(SimTime::ZERO, Vector3::new(0.0, 0.0, -2.0));
    let ep = rx.epoch(SimTime::ZERO, UTC, &inside, &w, &frame);
    assert!(ep.observations.is_empty() && ep.fix.is_none(), "{} satellites indoors", ep.observations.len());
    let mut open = Gnss::new(p.clone(), 4);
    let far = TruthState::at_rest(SimTime::ZERO, Vector3::new(0.0, -200.0, -2.0));
    let n_open = open.epoch(SimTime::ZERO, UTC, &far, &w, &frame).observations.len();
    let mut street = Gnss::new(p, 5);
    let beside = TruthState::at_rest(SimTime::ZERO, Vector3::new(0.0, 29.0, -2.0));
    let ep = street.epoch(SimTime::ZERO, UTC, &beside, &w, &frame);
    let direct = ep.observations.iter().filter(|o| o.path == SignalPath::Direct).count();
    assert!(direct < n_open, "the tower hides satellites: {direct} direct vs {n_open} in the open");
    for o in ep.observations.iter().filter(|o| o.path != SignalPath::Direct) {
        assert!(o.cn0_dbhz < 47.0, "a reflection or a diffraction is weaker: {o:?}");
    }
}

/// A differential receiver: with noise-free observations its RTK fix is exact (the
/// atmosphere, ephemerides and clocks cancel); with every error on it is DGPS until the
/// ambiguities resolve, then centimetres while the standalone fix of the same receiver is
/// metres off. Leaving the sky (inside a building) loses every lock: back outside it is
/// DGPS again until a new time to fix has passed.
#[test]
fn an_rtk_receiver_is_dgps_then_centimetres_and_restarts_after_losing_lock() {
    let frame = frame();
    let w = World::build(
        &WorldSpec { shapes: vec![Shape::Ground { half_size_m: 500.0, material: "grass".into() }, hut([0.0, 60.0])] },
        9.8,
    )
    .expect("world");
    let rtk = RtkParams { base_ned_m: [-20.0, 15.0, -2.0], wrong_fix_probability: 0.0, ..Default::default() };
    let outside = Vector3::new(10.0, -5.0, -30.0);
    // (Noise-free sigmas are ~1e-8 m: the residual check is for real noise.)
    let exact = GnssParams {
        rtk: Some(RtkParams { ambiguity_resolution_s: 0.0, residual_gate_sigma: 1e12, ..rtk.clone() }),
        ..noise_free()
    };
    let mut rx = Gnss::new(exact, 1);
    let mut last = None;
    for k in 0..15u64 {
        let t = SimTime(k * 200_000_000);
        last = Some(rx.epoch(t, UTC, &TruthState::at_rest(t, outside), &w, &frame));
    }
    let ep = last.expect("epochs");
    let f = ep.fix.expect("fix");
    assert_eq!(f.mode, FixMode::RtkFixed);
    let (h, v) = fix_error(&frame, &f, &outside);
    assert!(h < 1e-3 && v < 1e-3, "exact RTK fix off by {h:.5} m, {v:.5} m");
    let base = ep.base.expect("base observations");
    assert!(base.observations.len() >= ep.observations.len());

    let p = GnssParams { antenna_position_m: [0.0; 3], rtk: Some(rtk), ..Default::default() };
    let mut rx = Gnss::new(p.clone(), 2);
    let mut alone = Gnss::new(GnssParams { rtk: None, ..p }, 2);
    let (mut sq_rtk, mut n_rtk, mut worst_dgps, mut mean_alone) = (0.0f64, 0usize, 0.0f64, 0.0);
    let (mut sq_dgps, mut n_dgps) = (0.0f64, 0usize);
    let (mut first_fix, mut refix, mut dgps_after) = (None, None, false);
    for k in 0..600u64 {
        let t = SimTime(k * 200_000_000);
        let ts = t.as_secs_f64();
        // 40-45 s inside the building, else in the open.
        let at = if (40.0..45.0).contains(&ts) { Vector3::new(0.0, 60.0, -2.0) } else { outside };
        let truth = TruthState::at_rest(t, at);
        let ep = rx.epoch(t, UTC, &truth, &w, &frame);
        let standalone = alone.epoch(t, UTC, &truth, &w, &frame);
        if (40.0..45.0).contains(&ts) {
            assert!(ep.fix.is_none() && ep.observations.is_empty(), "{ts} s: indoors");
            continue;
        }
        let f = ep.fix.expect("fix outdoors");
        let (h, _) = fix_error(&frame, &f, &at);
        if f.mode == FixMode::RtkFixed {
            if ts < 40.0 {
                first_fix.get_or_insert(ts);
            } else {
                refix.get_or_insert(ts);
            }
            sq_rtk += h * h;
            n_rtk += 1;
        } else {
            assert_eq!(f.mode, FixMode::Dgps, "at {ts} s");
            worst_dgps = worst_dgps.max(h);
            sq_dgps += h * h;
            n_dgps += 1;
            dgps_after |= ts >= 45.0;
        }
        mean_alone += fix_error(&frame, &standalone.fix.expect("standalone fix"), &at).0 / 575.0;
    }
    let rms_rtk = (sq_rtk / n_rtk as f64).sqrt();
    let (first, again) = (first_fix.expect("a first fix"), refix.expect("fixed again"));
    assert!(first > 2.0 && first < 40.0 && again > 45.0 + 2.0 && dgps_after, "fixed at {first} s, again at {again} s");
    assert!((0.003..0.025).contains(&rms_rtk), "RTK fixed horizontal RMS {rms_rtk:.4} m");
    // DGPS is as good as the rover's code multipath (a still antenna 30 m over the ground
    // keeps its ground reflection's error for minutes: metres).
    let rms_dgps = (sq_dgps / n_dgps as f64).sqrt();
    assert!(rms_dgps < 3.0 && worst_dgps < 8.0, "DGPS RMS {rms_dgps:.2} m, worst {worst_dgps:.2} m");
    assert!(mean_alone > 0.3, "the standalone fix is off by {mean_alone:.2} m on average");
}

/// The time to fix varies from start to start around its median, and a wrong fix is
/// decimetres off until the receiver flags it and fixes again.
#[test]
fn the_time_to_fix_varies_and_a_wrong_fix_is_flagged() {
    let frame = frame();
    let w = open_world();
    let at = Vector3::new(10.0, -5.0, -30.0);
    let rtk = RtkParams { base_ned_m: [-20.0, 15.0, -2.0], ..Default::default() };
    let mut ttf = Vec::new();
    for seed in 0..20u64 {
        let p = GnssParams { antenna_position_m: [0.0; 3], rtk: Some(rtk.clone()), ..Default::default() };
        let mut rx = Gnss::new(p, seed);
        for k in 0..400u64 {
            let t = SimTime(k * 200_000_000);
            let f = rx.epoch(t, UTC, &TruthState::at_rest(t, at), &w, &frame).fix.expect("fix");
            if f.mode == FixMode::RtkFixed {
                ttf.push(t.as_secs_f64());
                break;
            }
        }
    }
    ttf.sort_by(f64::total_cmp);
    assert_eq!(ttf.len(), 20, "every start fixes within 80 s: {ttf:?}");
    let median = ttf[10];
    assert!((6.0..16.0).contains(&median) && ttf[17] > 1.5 * ttf[2], "times to fix {ttf:?}");

    let always_wrong = RtkParams { wrong_fix_probability: 1.0, wrong_fix_detection_s: 10.0, ..rtk };
    let p = GnssParams { antenna_position_m: [0.0; 3], rtk: Some(always_wrong), ..Default::default() };
    let mut rx = Gnss::new(p, 3);
    let (mut wrong, mut worst, mut flagged) = (0, 0.0f64, 0);
    let mut was_fixed = false;
    for k in 0..1500u64 {
        let t = SimTime(k * 200_000_000);
        let f = rx.epoch(t, UTC, &TruthState::at_rest(t, at), &w, &frame).fix.expect("fix");
        let fixed = f.mode == FixMode::RtkFixed;
        if fixed {
            assert!(f.wrong_fix);
            wrong += 1;
            let (h, v) = fix_error(&frame, &f, &at);
            worst = worst.max((h * h + v * v).sqrt());
        }
        flagged += usize::from(was_fixed && !fixed);
        was_fixed = fixed;
    }
    assert!(wrong > 50 && flagged >= 3 && worst > 0.1, "{wrong} wrong fixes, {flagged} flagged, worst {worst:.2} m");
}

/// Beside a 60 m tower, reflected signals carry metres of extra path: they are never
/// resolved, the residual check drops diffraction's centimetres, so no RTK fixed fix is
/// more than centimetres off.
#[test]
fn reflected_signals_never_corrupt_an_rtk_fixed_fix() {
    let frame = frame();
    let spec = WorldSpec {
        shapes: vec![
            Shape::Ground { half_size_m: 500.0, material: "grass".into() },
            block([0.0, 40.0, 30.0], [200.0, 16.0, 60.0]),
            block([0.0, -10.0, 15.0], [200.0, 16.0, 30.0]),
        ],
    };
    let w = World::build(&spec, 9.8).expect("world");
    let rtk = RtkParams { ambiguity_resolution_s: 2.0, wrong_fix_probability: 0.0, ..Default::default() };
    let p = GnssParams { antenna_position_m: [0.0; 3], galileo: true, rtk: Some(rtk), ..Default::default() };
    let (mut fixed, mut reflected, mut worst) = (0, 0, 0.0f64);
    for h in 0..12u32 {
        let utc = UTC + f64::from(h) * 7200.0;
        let mut rx = Gnss::new(p.clone(), 6 + u64::from(h));
        let at = Vector3::new(0.0, 25.0, -2.0); // 7 m west of the tower
        for k in 0..75u64 {
            let t = SimTime(k * 200_000_000);
            let ep = rx.epoch(t, utc, &TruthState::at_rest(t, at), &w, &frame);
            reflected += ep.observations.iter().filter(|o| o.path == SignalPath::Reflected).count();
            if let Some(f) = ep.fix.filter(|f| f.mode == FixMode::RtkFixed) {
                fixed += 1;
                worst = worst.max(fix_error(&frame, &f, &at).0);
            }
        }
    }
    assert!(reflected > 100 && fixed > 50, "{reflected} reflected signals, {fixed} RTK fixed fixes");
    assert!(worst < 0.08, "an RTK fixed fix in the street is off by {worst:.3} m");
}

#[test]
fn gnss_settings_out_of_range_are_named() {
    let p = GnssParams {
        rician_k_db: -1.0,
        correlator_spacing_chips: 2.0,
        wall_reflection_loss_db: -3.0,
        rtk: Some(RtkParams {
            base_ned_m: [30_000.0, 0.0, 0.0],
            ambiguity_resolution_s: -1.0,
            wrong_fix_probability: 1.5,
            wrong_fix_detection_s: -2.0,
            min_satellites: 4,
            residual_gate_sigma: 0.0,
        }),
        ..Default::default()
    };
    let keys: Vec<String> = p.validate().into_iter().map(|e| e.key).collect();
    for k in [
        "rician_k_db",
        "correlator_spacing_chips",
        "wall_reflection_loss_db",
        "rtk.base_ned_m",
        "rtk.ambiguity_resolution_s",
        "rtk.wrong_fix_probability",
        "rtk.wrong_fix_detection_s",
        "rtk.min_satellites",
        "rtk.residual_gate_sigma",
    ] {
        assert!(keys.iter().any(|x| x == k), "{k} not reported: {keys:?}");
    }
    assert!(GnssParams { rtk: Some(RtkParams::default()), ..Default::default() }.validate().is_empty());
}

fn paths_of(w: &World, antenna: &Vector3<f64>, u: &Vector3<f64>) -> Vec<paths::Path> {
    let losses =
        paths::PathLosses { reflections: true, wall_reflection_loss_db: 10.0, ground_reflection_loss_db: 25.0 };
    paths::Tracer::new(w).paths(&w.ray_caster(), antenna, u, None, &losses)
}

/// The image rule: one bounce off a wall 4 m away adds `2 d cos(el)`; in a street between
/// two walls the double bounce of a satellite the near wall hides adds `2 W cos(el)` (W the
/// street's width) whatever the antenna's place across it.
#[test]
fn wall_reflections_have_the_mirror_geometry() {
    let east_wall = block([0.0, 11.0, 20.0], [400.0, 2.0, 40.0]); // its west face at east = 10
    let w = World::build(&WorldSpec { shapes: vec![east_wall.clone()] }, 9.8).expect("world");
    let antenna = Vector3::new(0.0, 6.0, -2.0);
    let dir = |el_deg: f64| {
        let el = el_deg.to_radians();
        Vector3::new(0.0, -el.cos(), -el.sin()) // towards the west sky
    };
    let ps = paths_of(&w, &antenna, &dir(20.0));
    assert!(ps.iter().any(|p| p.kind == SignalPath::Direct));
    let want = 2.0 * 4.0 * 20f64.to_radians().cos();
    assert!(ps.iter().any(|p| p.kind == SignalPath::Reflected && (p.delay_m - want).abs() < 0.01), "{ps:?}");
    // A 12 m wall on the west side (its east face at east = -10): a 20 m street. The low
    // west satellite is hidden; its single bounce off the east wall is hidden too; the
    // double bounce (west wall, east wall, over the west wall) arrives.
    let west_wall = block([0.0, -11.0, 6.0], [400.0, 2.0, 12.0]);
    let w = World::build(&WorldSpec { shapes: vec![east_wall, west_wall] }, 9.8).expect("world");
    let ps = paths_of(&w, &antenna, &dir(20.0));
    assert!(ps.iter().all(|p| p.kind != SignalPath::Direct), "{ps:?}");
    let want = 2.0 * 20.0 * 20f64.to_radians().cos();
    assert!(ps.iter().any(|p| (p.amplitude - 0.1).abs() < 0.01 && (p.delay_m - want).abs() < 0.01), "{ps:?}");
    // High in the west: direct, with the east wall's bounce as multipath.
    let ps = paths_of(&w, &antenna, &dir(70.0));
    assert!(ps.iter().any(|p| p.kind == SignalPath::Direct));
    let want = 2.0 * 4.0 * 70f64.to_radians().cos();
    assert!(ps.iter().any(|p| p.amplitude > 0.3 && (p.delay_m - want).abs() < 0.01), "{ps:?}");
}

/// The knife edge: ITU-R P.526's J(0) = 6 dB and J(1) = 13.9 dB; a satellite just behind a
/// roof line arrives diffracted and weakened by that loss, one far behind it does not.
#[test]
fn a_satellite_just_behind_a_roof_edge_arrives_diffracted() {
    assert!((knife_edge_loss_db(0.0) - 6.0).abs() < 0.1);
    assert!((knife_edge_loss_db(1.0) - 13.9).abs() < 0.1);
    assert_eq!(knife_edge_loss_db(-1.0), 0.0);
    // A 20 m high wall 30 m east of the antenna (2 m up): its roof edge is 18 m above at
    // 30 m, 30.96 deg up.
    let spec = WorldSpec { shapes: vec![block([0.0, 35.0, 10.0], [400.0, 10.0, 20.0])] };
    let w = World::build(&spec, 9.8).expect("world");
    let antenna = Vector3::new(0.0, 0.0, -2.0);
    let edge_el = (18.0f64 / 30.0).atan();
    let dir = |el: f64| Vector3::new(0.0, el.cos(), -el.sin());
    let just = paths_of(&w, &antenna, &dir(edge_el - 0.3f64.to_radians()));
    let d = just.iter().find(|p| p.kind == SignalPath::Diffracted).expect("diffracted");
    // The edge's clearance over the ray, and the loss it gives.
    let dist = (30.0f64.powi(2) + 18.0f64.powi(2)).sqrt();
    let h = dist * 0.3f64.to_radians().sin();
    let v = h * (2.0 / (LAMBDA_L1_M * dist)).sqrt();
    assert!((20.0 * d.amplitude.log10() + knife_edge_loss_db(v)).abs() < 0.5, "{d:?}, v = {v:.2}");
    assert!(d.delay_m > 0.0 && d.delay_m < 0.1, "{d:?}");
    // Ten degrees behind it: more than 20 dB lost, under any tracking threshold.
    let deep = paths_of(&w, &antenna, &dir(edge_el - 10f64.to_radians()));
    assert!(deep.iter().all(|p| p.kind != SignalPath::Diffracted || p.amplitude < 0.1), "{deep:?}");
}

/// Near a wall a direct signal fades and its code is metres off as the antenna moves along
/// the street; in the open the same receiver's C/N0 barely moves.
#[test]
fn direct_signals_near_a_wall_fade_and_carry_multipath() {
    let frame = frame();
    let spec = WorldSpec {
        shapes: vec![
            Shape::Ground { half_size_m: 500.0, material: "grass".into() },
            block([0.0, 16.0, 15.0], [400.0, 20.0, 30.0]),
        ],
    };
    let by_wall = World::build(&spec, 9.8).expect("world");
    let open = open_world();
    let spread = |w: &World| {
        let p = GnssParams { antenna_position_m: [0.0; 3], ..noise_free() };
        let mut rx = Gnss::new(p, 9);
        let mut cn0: BTreeMap<u8, Vec<f64>> = BTreeMap::new();
        let mut code_err: f64 = 0.0;
        for k in 0..100u64 {
            let t = SimTime(k * 200_000_000);
            // Along the wall and towards it: from 5 m to 2 m off its face.
            let at = Vector3::new(-50.0 + 0.3 * k as f64, 1.0 + 0.03 * k as f64, -3.0);
            let mut truth = TruthState::at_rest(t, at);
            truth.v_in_ned = Vector3::new(1.5, 0.0, 0.0);
            let ep = rx.epoch(t, UTC, &truth, w, &frame);
            let antenna = ecef_from_lla(&frame.lla_from_ned(&at));
            for o in ep.observations.iter().filter(|o| o.path == SignalPath::Direct) {
                cn0.entry(o.prn).or_default().push(o.cn0_dbhz);
                let rho = navcore::gnss::geometric_range_m(&Vector3::from(o.sat_pos_ecef_m), &antenna);
                let err = o.pseudorange_m - rho - rx.rover.clock_bias_m + o.sat_clock_bias_m
                    - o.iono_model_m
                    - o.tropo_model_m;
                code_err = code_err.max(err.abs());
            }
        }
        let sd = cn0
            .values()
            .filter(|v| v.len() > 50)
            .map(|v| {
                let m = v.iter().sum::<f64>() / v.len() as f64;
                (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
            })
            .fold(0.0, f64::max);
        (sd, code_err)
    };
    let (near_sd, near_err) = spread(&by_wall);
    let (far_sd, far_err) = spread(&open);
    assert!(near_sd > 1.0 && near_err > 0.5, "by the wall: C/N0 sd {near_sd:.2} dB, code error {near_err:.2} m");
    assert!(far_sd < 0.8 && far_err < 0.3, "in the open: C/N0 sd {far_sd:.2} dB, code error {far_err:.2} m");
}

use std::collections::BTreeMap;

/// The single-layer pierce point: overhead at the zenith, about 1,200 km out towards a
/// satellite 10 degrees up (the textbook figure for a 350 km shell).
#[test]
fn the_ionosphere_pierce_point_is_overhead_at_the_zenith_and_far_out_at_low_elevation() {
    let (n, e) = iono_pierce_offset_m(std::f64::consts::FRAC_PI_2, 0.0);
    assert!(n.abs() < 1e-6 && e.abs() < 1e-6);
    let (n, e) = iono_pierce_offset_m(10f64.to_radians(), 90f64.to_radians());
    assert!(n.abs() < 1e-6 && (1_150e3..1_300e3).contains(&e), "{n} {e}");
}

/// A spoofer drags every observable consistently: under a ramping offset each
/// pseudorange grows by the offset's projection on its line of sight, and its Doppler says
/// the same rate (a spoofer transmits signals, so the carrier moves with the fake position).
#[test]
fn a_spoofer_drags_the_pseudoranges_and_the_doppler_together() {
    let frame = frame();
    let truth = TruthState::at_rest(SimTime::ZERO, Vector3::new(0.0, 0.0, -20.0));
    let w = open_world();
    let mut rx = Gnss::new(noise_free(), 3);
    let rate_mps = 2.0;
    let mut last: Option<GnssEpoch> = None;
    let mut checked = 0;
    for k in 0..20u64 {
        let t = SimTime(k * 200_000_000);
        let offset = Vector3::new(rate_mps * t.as_secs_f64(), 0.0, 0.0);
        rx.set_interference(0.0, offset);
        let ep = rx.epoch(t, UTC, &truth, &w, &frame);
        if let Some(prev) = &last
            && k > 2
        {
            for o in &ep.observations {
                let Some(p) = prev.observations.iter().find(|p| p.prn == o.prn && p.constellation == o.constellation)
                else {
                    continue;
                };
                // Range rate from the Doppler against the pseudorange's change (satellite
                // motion and clocks are in both; only the spoofer's part is compared).
                let from_doppler = -o.doppler_hz * constellation::LAMBDA_L1_M;
                let from_code = (o.pseudorange_m - p.pseudorange_m) / 0.2;
                assert!((from_doppler - from_code).abs() < 0.05, "{}: {from_doppler} against {from_code}", o.prn);
                checked += 1;
            }
        }
        last = Some(ep);
    }
    assert!(checked > 50, "{checked}");
}

/// The Doppler measures the antenna's velocity: 0.2 m above the centre of mass, a body
/// rolling at 0.5 rad/s moves it 0.1 m/s east (at rest otherwise), and every satellite's
/// range rate changes by that velocity's projection on its line of sight (before, the
/// receiver took the body's velocity, and a filter that adds the lever arm's turn, as a
/// receiver's user must, was 0.1 m/s off in every turn).
#[test]
fn the_doppler_sees_the_lever_arms_turn() {
    let frame = frame();
    let w = open_world();
    let params = GnssParams { antenna_position_m: [0.0, 0.0, -0.2], ..noise_free() };
    let at_rest = TruthState::at_rest(SimTime::ZERO, Vector3::new(0.0, 0.0, -20.0));
    let rolling = TruthState { omega_in_body_rad_s: Vector3::new(0.5, 0.0, 0.0), ..at_rest };
    let epoch = |truth: &TruthState| Gnss::new(params.clone(), 3).epoch(SimTime::ZERO, UTC, truth, &w, &frame);
    let (still, turning) = (epoch(&at_rest), epoch(&rolling));
    assert!(still.observations.len() >= 6);
    for (a, b) in still.observations.iter().zip(&turning.observations) {
        assert_eq!(a.prn, b.prn);
        let (el, az) = (a.elevation_deg.to_radians(), a.azimuth_deg.to_radians());
        let to_sat = Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), -el.sin());
        // The range rate (-lambda f_D) falls by the antenna's velocity along the line of sight.
        let change = -(b.doppler_hz - a.doppler_hz) * constellation::LAMBDA_L1_M;
        let expected = -to_sat.dot(&Vector3::new(0.0, 0.1, 0.0));
        assert!((change - expected).abs() < 1e-3, "{}: {change} against {expected}", a.prn);
    }
}
