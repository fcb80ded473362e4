//! The hover scenario records its IMU, barometer and magnetometer, and what they recorded
//! agrees with the flight: rates, specific force on the ground and in hover (from the
//! applied and contact forces), the barometric climb and the field strength.

use sartwin_tests::{fly, mcap_messages, run_dir};

fn field(v: &serde_json::Value, key: &str) -> Vec<f64> {
    v[key].as_array().map(|a| a.iter().filter_map(|x| x.as_f64()).collect()).unwrap_or_default()
}

#[test]
fn hover_recording_has_imu_baro_and_mag_that_agree_with_the_flight() {
    let (d, _) = fly("hover", None, "hover_sensors");
    let msgs = mcap_messages(&run_dir("hover_sensors").join("run.mcap"));
    let parse = |topic: &str| -> Vec<(f64, serde_json::Value)> {
        msgs.iter()
            .filter(|m| m.0 == topic)
            .map(|m| (m.1 as f64 * 1e-9, serde_json::from_slice(&m.2).expect("json")))
            .collect()
    };
    let imu = parse("/imu");
    let baro = parse("/baro");
    let mag = parse("/mag");
    let t0 = imu.first().expect("imu samples").0 - 0.005;
    // 200 Hz IMU, 50 Hz baro and mag, over the whole run.
    let expect = |rate: f64| (d.sim_time_s * rate) as i64;
    assert!((imu.len() as i64 - expect(200.0)).abs() <= 2, "{} imu samples in {} s", imu.len(), d.sim_time_s);
    assert!((baro.len() as i64 - expect(50.0)).abs() <= 2 && (mag.len() as i64 - expect(50.0)).abs() <= 2);
    assert_eq!(d.sensor_samples.get("imu").copied(), Some(imu.len() as u64));

    let mean = |v: &[(f64, serde_json::Value)], key: &str, i: usize, from: f64, to: f64| -> f64 {
        let xs: Vec<f64> =
            v.iter().filter(|(t, _)| *t - t0 >= from && *t - t0 <= to).map(|(_, m)| field(m, key)[i]).collect();
        xs.iter().sum::<f64>() / xs.len() as f64
    };
    // On the ground before arming the accelerometer reads the ground's push: about -g on z.
    let g = 9.80;
    let fz_ground = mean(&imu, "accel_mps2", 2, 0.05, 0.5);
    assert!((fz_ground + g).abs() < 0.7, "on the ground: {fz_ground}");
    // In hover, thrust replaces the ground: still about -g, and the gyro reads only its bias.
    let fz_hover = mean(&imu, "accel_mps2", 2, 20.0, 45.0);
    assert!((fz_hover + g).abs() < 0.7, "in hover: {fz_hover}");
    assert!((fz_hover - fz_ground).abs() < 0.1, "the same bias on the ground and in hover");
    for axis in 0..3 {
        assert!(mean(&imu, "gyro_rad_s", axis, 20.0, 45.0).abs() < 0.04);
    }
    // delta-theta is the mean rate times the interval.
    let s = &imu[100].1;
    let dt = s["dt_s"].as_f64().expect("dt");
    assert!((field(s, "delta_theta_rad")[0] - field(s, "gyro_rad_s")[0] * dt).abs() < 1e-12);
    // The barometer sees the 10 m climb.
    let p_ground =
        baro.iter().filter(|(t, _)| *t - t0 < 0.5).map(|(_, m)| m["pressure_pa"].as_f64().unwrap_or(0.0)).sum::<f64>()
            / baro.iter().filter(|(t, _)| *t - t0 < 0.5).count() as f64;
    let hover: Vec<f64> = baro
        .iter()
        .filter(|(t, _)| *t - t0 > 20.0 && *t - t0 < 45.0)
        .map(|(_, m)| m["pressure_pa"].as_f64().unwrap_or(0.0))
        .collect();
    let p_hover = hover.iter().sum::<f64>() / hover.len() as f64;
    let climb = msgs::sensors::isa_altitude_m(p_hover) - msgs::sensors::isa_altitude_m(p_ground);
    assert!((climb - 10.0).abs() < 0.5, "baro climb {climb:.2} m");
    // The magnetometer measures the configured 45 uT field.
    let b = field(&mag[10].1, "field_ut");
    let norm = (b[0] * b[0] + b[1] * b[1] + b[2] * b[2]).sqrt();
    assert!((norm - 45.0).abs() < 1.5, "|B| = {norm}");
}

#[test]
fn hall_lasers_see_the_far_wall_ahead_and_the_floor_below() {
    let (d, checks) = fly("hall", None, "hall_lasers");
    assert!(checks.iter().all(|c| c.passed), "{checks:?}");
    let msgs = mcap_messages(&run_dir("hall_lasers").join("run.mcap"));
    let scans = |topic: &str| -> Vec<(f64, Vec<f64>)> {
        msgs.iter()
            .filter(|m| m.0 == topic)
            .map(|m| {
                let v: foxglove::messages::LaserScan = sartwin_tests::decode(&m.2);
                (m.1 as f64 * 1e-9, v.ranges)
            })
            .collect()
    };
    let fwd = scans("/laser/forward");
    let down = scans("/laser/down");
    // Under the hall's roof the receiver sees satellites above its mask but tracks none,
    // and has no fix in any epoch (recorded all the same, at 5 Hz).
    let stats = d.gnss_stats().expect("the hall has a receiver");
    assert!((stats.epochs as f64 - d.sim_time_s * 5.0).abs() <= 2.0, "{} gnss epochs", stats.epochs);
    assert_eq!(stats.fix_fraction, 0.0);
    assert_eq!(stats.tracked_min_max, (0, 0));
    assert!(d.gnss.iter().all(|g| g.above_mask >= 4), "satellites are above the mask all along");
    assert_eq!(msgs.iter().filter(|m| m.0 == "/gnss/raw").count() as u64, d.sensor_samples["gnss"]);
    assert_eq!(fwd.len() as u64, d.sensor_samples["laser_forward"]);
    assert!(fwd.iter().all(|s| s.1.len() == 1081));
    // While holding at the first waypoint (2 m north, 3 m up, facing north; the hold ends
    // with "Reached command #3"), the centre beam meets the partition between the rooms:
    // it stands at 5 m north, 0.3 m thick, so its south face is at 4.85 m, and at 3 m up
    // the beam passes above its 2.1 m door. The laser sits 0.15 m ahead of the centre.
    let t_rel = |t: f64| t - (fwd[0].0 - 1.0 / 40.0);
    let hold_end = d.events.iter().find(|e| e.1 == "Reached command #3").map(|e| e.0).expect("first waypoint reached");
    let window = |s: &&(f64, Vec<f64>)| t_rel(s.0) > hold_end - 4.0 && t_rel(s.0) < hold_end - 0.5;
    let ahead: Vec<&(f64, Vec<f64>)> = fwd.iter().filter(window).collect();
    assert!(ahead.len() > 100, "{} scans in the hold", ahead.len());
    let mean_at =
        |scans: &[&(f64, Vec<f64>)], beam: usize| scans.iter().map(|s| s.1[beam]).sum::<f64>() / scans.len() as f64;
    // Where the vehicle truly was over the window (truth at 50 Hz).
    let truth: Vec<_> = d.samples.iter().filter(|s| s.t_s > hold_end - 4.0 && s.t_s < hold_end - 0.5).collect();
    let north = truth.iter().map(|s| s.p[0]).sum::<f64>() / truth.len() as f64;
    let east_pos = truth.iter().map(|s| s.p[1]).sum::<f64>() / truth.len() as f64;
    assert!((north - 2.0).abs() < 0.3, "holding at {north:.2} m north");
    let ahead_m = 4.85 - north - 0.15;
    let centre = mean_at(&ahead, 540);
    assert!((centre - ahead_m).abs() < 0.03, "forward centre beam {centre:.3} m, geometry {ahead_m:.3} m");
    // 20 degrees to the right the same wall is ahead / cos 20 away.
    let right = mean_at(&ahead, 540 + 80);
    assert!((right - ahead_m / 20f64.to_radians().cos()).abs() < 0.05, "beam at +20 deg {right:.3} m");
    // 90 degrees to the right: the east wall's inside face at 8 - 0.3 = 7.7 m east.
    let east = mean_at(&ahead, 540 + 360);
    assert!((east - (7.7 - east_pos)).abs() < 0.05, "beam at +90 deg {east:.3} m");
    // The downward centre beam sees the floor about 3 m below (minus the mount offset).
    let below_scans: Vec<&(f64, Vec<f64>)> = down.iter().filter(window).collect();
    let below = mean_at(&below_scans, 540);
    assert!((below - (3.0 + 0.25 - 0.12)).abs() < 0.15, "down centre beam {below:.2} m");
}

#[test]
fn urban_canyon_hides_and_reflects_satellites_then_open_sky_fixes_well() {
    let (d, checks) = fly("urban_canyon", None, "urban_canyon");
    assert!(checks.iter().all(|c| c.passed), "{checks:?}");
    let stats = d.gnss_stats().expect("a receiver");
    assert_eq!(stats.epochs as u64, d.sensor_samples["gnss"]);
    // Down in the street (first ~50 s, below 15 m between 40-60 m blocks) the sky is mostly
    // hidden; over the roofs (75 m) every satellite above the mask is in line of sight.
    let canyon: Vec<_> = d.gnss.iter().filter(|g| g.t_s > 15.0 && g.t_s < 45.0).collect();
    let roofs: Vec<_> = d.gnss.iter().filter(|g| g.t_s > 70.0 && g.t_s < 120.0).collect();
    let mean = |v: &[&scenarios::stats::GnssRow], f: fn(&scenarios::stats::GnssRow) -> f64| {
        v.iter().map(|g| f(g)).sum::<f64>() / v.len() as f64
    };
    let canyon_direct = mean(&canyon, |g| g.direct as f64);
    let roof_direct = mean(&roofs, |g| g.direct as f64);
    assert!(canyon_direct < roof_direct - 2.0, "direct satellites: canyon {canyon_direct:.1}, roofs {roof_direct:.1}");
    assert!(roofs.iter().all(|g| g.direct == g.above_mask && g.fix_error_m.is_some()));
    assert!(canyon.iter().any(|g| g.tracked > g.direct), "some satellites arrive only by reflection");
    // The targets for a GPS + Galileo receiver (measured in real canyons): 4-8
    // satellites tracked in the street, standalone errors of 5-50 m with outliers.
    let tracked = mean(&canyon, |g| g.tracked as f64);
    let in_band = canyon.iter().filter(|g| (4..=9).contains(&g.tracked)).count() as f64 / canyon.len() as f64;
    assert!(
        (4.0..=8.5).contains(&tracked) && in_band > 0.8,
        "street: {tracked:.1} tracked, {:.0}% in 4-9",
        in_band * 100.0
    );
    let mut street: Vec<f64> = canyon.iter().filter_map(|g| g.fix_error_m.map(|e| e.0)).collect();
    street.sort_by(f64::total_cmp);
    assert!(
        street.len() as f64 > 0.8 * canyon.len() as f64,
        "{} fixes in {} street epochs",
        street.len(),
        canyon.len()
    );
    let pct = |q: f64| street[((street.len() - 1) as f64 * q) as usize];
    assert!(
        pct(0.5) > 3.0 && pct(0.9) > 10.0 && pct(1.0) < 150.0,
        "street errors: median {:.1} m, 90% {:.1} m, max {:.1} m",
        pct(0.5),
        pct(0.9),
        pct(1.0)
    );
    // Open-sky fixes: a few metres horizontally, as a single-frequency receiver gives.
    let h: Vec<f64> = roofs.iter().filter_map(|g| g.fix_error_m.map(|e| e.0)).collect();
    let h_mean = h.iter().sum::<f64>() / h.len() as f64;
    assert!((0.3..3.0).contains(&h_mean), "open-sky horizontal error mean {h_mean:.2} m");
    eprintln!(
        "street: {tracked:.1} tracked; errors median {:.1} m, 90% {:.1} m, max {:.1} m; open sky mean {h_mean:.2} m",
        pct(0.5),
        pct(0.9),
        pct(1.0)
    );
}

#[test]
fn hall_stereo_tracks_wall_features_across_frames() {
    let (d, _) = fly("hall", None, "hall_stereo");
    let msgs = mcap_messages(&run_dir("hall_stereo").join("run.mcap"));
    let frames: Vec<serde_json::Value> =
        msgs.iter().filter(|m| m.0 == "/stereo").map(|m| serde_json::from_slice(&m.2).expect("json")).collect();
    assert_eq!(frames.len() as u64, d.sensor_samples["stereo"]);
    let hold_end = d.events.iter().find(|e| e.1 == "Reached command #3").map(|e| e.0).expect("hold");
    let in_hold: Vec<&serde_json::Value> = frames
        .iter()
        .filter(|f| {
            let t = f["time"].as_u64().unwrap_or(0) as f64 * 1e-9;
            t > hold_end - 4.0 && t < hold_end - 0.5
        })
        .collect();
    assert!(in_hold.len() > 60);
    let ids = |f: &serde_json::Value| -> Vec<u64> {
        f["features"].as_array().expect("features").iter().filter_map(|x| x["track_id"].as_u64()).collect()
    };
    let mut kept = 0.0;
    for w in in_hold.windows(2) {
        let (a, b) = (ids(w[0]), ids(w[1]));
        assert!(b.len() <= 150 && b.len() > 10, "{} features", b.len());
        kept += b.iter().filter(|id| a.contains(id)).count() as f64 / b.len() as f64;
    }
    // Hovering, nearly every feature continues its track; the 2% random loss and the
    // budget's turnover account for the rest.
    let kept = kept / (in_hold.len() - 1) as f64;
    assert!(kept > 0.9, "tracks kept frame to frame {:.1}%", kept * 100.0);
    // Pixels are inside the 752 x 480 images.
    for f in &in_hold {
        for x in f["features"].as_array().expect("features") {
            let l = field(x, "left_px");
            assert!((0.0..752.0).contains(&l[0]) && (-2.0..482.0).contains(&l[1]));
        }
    }
    // /stereo/landmarks: each frame's truth as a foxglove.PointCloud at the frame's log
    // time, one 16-byte point (x, y, z float32, track id uint32) per feature in order, on
    // the hall's surfaces (inside its 30 x 16 x 8 m shell) or on the ground outside seen
    // through the door, and within the camera's range.
    let clouds: Vec<(u64, foxglove::messages::PointCloud)> =
        msgs.iter().filter(|m| m.0 == "/stereo/landmarks").map(|m| (m.1, sartwin_tests::decode(&m.2))).collect();
    let stereo_times: Vec<u64> = msgs.iter().filter(|m| m.0 == "/stereo").map(|m| m.1).collect();
    assert_eq!(clouds.iter().map(|c| c.0).collect::<Vec<_>>(), stereo_times, "one cloud per frame, at its time");
    for ((_, cloud), frame) in clouds.iter().zip(&frames) {
        assert_eq!(cloud.frame_id, "ned");
        assert_eq!(cloud.point_stride, 16);
        let names: Vec<(&str, u32, i32)> = cloud.fields.iter().map(|f| (f.name.as_str(), f.offset, f.r#type)).collect();
        assert_eq!(names, [("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("track_id", 12, 5)]);
        let data = &cloud.data;
        let points: Vec<([f32; 3], u32)> = data
            .chunks_exact(16)
            .map(|p| {
                let f = |i: usize| f32::from_le_bytes([p[i], p[i + 1], p[i + 2], p[i + 3]]);
                ([f(0), f(4), f(8)], u32::from_le_bytes([p[12], p[13], p[14], p[15]]))
            })
            .collect();
        assert_eq!(data.len(), points.len() * 16);
        assert_eq!(points.iter().map(|p| u64::from(p.1)).collect::<Vec<_>>(), ids(frame));
        let t = frame["time"].as_u64().unwrap_or(0) as f64 * 1e-9;
        let at = d.samples.iter().min_by(|a, b| (a.t_s - t).abs().total_cmp(&(b.t_s - t).abs())).expect("truth");
        for (p, _) in &points {
            let (n, e, up) = (f64::from(p[0]), f64::from(p[1]), -f64::from(p[2]));
            let inside = (-10.05..20.05).contains(&n) && (-8.05..8.05).contains(&e) && (-0.05..8.05).contains(&up);
            // Or on the ground outside, through the south door.
            let outside = n < -10.0 && up.abs() < 0.05;
            assert!(inside || outside, "{p:?}");
            let range = ((n - at.p[0]).powi(2) + (e - at.p[1]).powi(2) + (-up - at.p[2]).powi(2)).sqrt();
            assert!(range < 40.0 + 0.5, "landmark {range:.1} m away (range 40 m)");
        }
    }
}
