//! The shipped scenarios fly and meet their expectations (issue 2's acceptance tests).

use sartwin_tests::fly;

fn assert_all_pass(checks: &[scenarios::eval::Check]) {
    assert!(!checks.is_empty(), "scenario has expectations");
    for c in checks {
        assert!(c.passed, "{}: measured {}, required {}", c.name, c.measured, c.required);
    }
}

#[test]
fn hover_holds_altitude_within_20cm_and_position_within_50cm() {
    let (d, checks) = fly("hover", None, "hover");
    assert_all_pass(&checks);
    let names: Vec<_> = checks.iter().map(|c| c.name.as_str()).collect();
    assert!(names.contains(&"hover_altitude") && names.contains(&"hover_position"));
    assert!(d.finished_at_s.is_some());
}

#[test]
fn waypoint_mission_reaches_every_waypoint_and_lands_at_home() {
    let (d, checks) = fly("waypoints", None, "waypoints");
    assert_all_pass(&checks);
    assert_eq!(d.waypoints.len(), 4);
    assert!(d.waypoints.iter().all(|w| w.1 < 1.0), "{:?}", d.waypoints);
    // The copilot saw every NAV item reached over MAVLink (takeoff and four waypoints).
    assert!(d.items_reached.len() >= 5, "{:?}", d.items_reached);
    assert_eq!(d.copilot_state, "Complete");
}

#[test]
fn companion_link_loss_triggers_the_failsafe_and_the_vehicle_lands_home() {
    let (d, checks) = fly("link_loss", None, "link_loss");
    assert_all_pass(&checks);
    assert!(d.events.iter().any(|e| e.1.contains("Failsafe: companion link lost")), "{:?}", d.events);
    let fs_at = d.events.iter().find(|e| e.1.contains("Failsafe")).map(|e| e.0).unwrap_or(0.0);
    assert!((29.0..33.0).contains(&fs_at), "failsafe 5 s after the 25 s loss, got {fs_at}");
}

fn fly_inline(src: &str, dir: &str, record: bool) -> (scenarios::stats::RunData, Vec<scenarios::eval::Check>) {
    let s = scenarios::schema::parse("inline.toml", src).expect("inline scenario is valid");
    let mut opts = scenarios::runner::RunOptions::headless(sartwin_tests::test_dir(dir));
    opts.plots = false;
    opts.record = record;
    let d = scenarios::runner::run(&s, &opts).expect("run");
    let checks = scenarios::eval::evaluate(&s, &d);
    (d, checks)
}

#[test]
fn hover_holds_in_35_kmh_wind_with_gusts_by_leaning_into_it() {
    let src = include_str!("../scenarios/hover.toml")
        .replace("name = \"hover\"", "name = \"windy\"")
        .replace("alt_within_m = 0.2, pos_within_m = 0.5", "alt_within_m = 0.5, pos_within_m = 1.0")
        .replace("[expect]", "[wind]\nspeed_mps = 9.7\nfrom_deg = 300\ngust_sigma_mps = 1.5\n\n[expect]");
    let (d, checks) = fly_inline(&src, "windy", false);
    assert_all_pass(&checks);
    // The wind is really there: holding station takes a steady lean of several degrees.
    let window: Vec<_> = d.samples.iter().filter(|s| s.t_s > 20.0 && s.t_s < 45.0).collect();
    let mean_tilt_deg = window
        .iter()
        .map(|s| {
            let q =
                nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(s.q[3], s.q[0], s.q[1], s.q[2]));
            (q * nalgebra::Vector3::z()).z.clamp(-1.0, 1.0).acos().to_degrees()
        })
        .sum::<f64>()
        / window.len() as f64;
    assert!(mean_tilt_deg > 2.0, "mean tilt {mean_tilt_deg:.2} deg in a 9.7 m/s wind");
}

#[test]
fn endurance_is_about_35_minutes_of_hover_until_the_low_battery_failsafe() {
    // Hover at 10 m until BATT_LOW_MAH (20% left) sends the vehicle home.
    let src = include_str!("../scenarios/hover.toml")
        .replace("name = \"hover\"", "name = \"endurance\"")
        .replace("duration_s = 120", "duration_s = 3600")
        .replace("hold_s = 40.0", "hold_s = 3500.0")
        .replace(
            "hover = { from_s = 20.0, to_s = 45.0, alt_m = 10.0, alt_within_m = 0.2, pos_within_m = 0.5 }",
            "failsafe = \"battery_low\"",
        );
    let (d, checks) = fly_inline(&src, "endurance", false);
    assert_all_pass(&checks);
    let t_low = d.events.iter().find(|e| e.1.contains("Battery 1 is low")).map(|e| e.0).expect("low battery event");
    let minutes_to_low = t_low / 60.0;
    // Thesis 2.1: "endurance (35 minutes approx.)", read as usable flight time down to the
    // 20% reserve: 80% of the 6S 14 Ah pack at about 440 W of hover.
    assert!((31.0..39.0).contains(&minutes_to_low), "low battery after {minutes_to_low:.1} min");
    let mean_power_w = d.battery_used_mah / 1000.0 * 22.8 / (d.sim_time_s / 3600.0);
    assert!((380.0..500.0).contains(&mean_power_w), "mean electrical power {mean_power_w:.0} W");
}

#[test]
fn a_slow_lossy_companion_link_still_flies_the_mission() {
    // 80 ms latency, 10% frame loss, 5.7 kB/s (a 57600-baud telemetry radio).
    let src = include_str!("../scenarios/waypoints.toml")
        .replace("name = \"waypoints\"", "name = \"lossy\"")
        .replace("[params]", "[link]\nlatency_ms = 80\nloss = 0.1\nbandwidth_bytes_s = 5760\n\n[params]");
    let (d, checks) = fly_inline(&src, "lossy", false);
    assert_all_pass(&checks);
    assert_eq!(d.copilot_state, "Complete");
}

#[test]
fn a_refused_arm_leaves_the_copilot_failed_with_the_autopilots_reason() {
    let src = include_str!("../scenarios/waypoints.toml")
        .replace("name = \"waypoints\"", "name = \"flat\"")
        .replace("duration_s = 240", "duration_s = 30")
        .replace("[params]", "[vehicle]\nbattery_charge_frac = 0.15\n\n[params]");
    let (d, _) = fly_inline(&src, "flat_battery", false);
    assert!(!d.flew);
    assert!(
        d.copilot_state.starts_with("Failed:") && d.copilot_state.contains("PreArm: Battery"),
        "{}",
        d.copilot_state
    );
}

#[test]
fn terrain_and_mesh_buildings_take_off_from_a_slope_and_land_back_on_it() {
    let (d, checks) = fly_inline(include_str!("hills.toml"), "hills", false);
    assert_all_pass(&checks);
    // Home is on the hillside, 1.7 m above the origin; the vehicle lands back on the same spot.
    assert!(d.home[2] < -1.0, "home {:?}", d.home);
    assert!((d.final_p[2] - d.home[2]).abs() < 0.1, "final {:?} home {:?}", d.final_p, d.home);
}

#[test]
fn flying_into_a_building_counts_a_collision() {
    let src = include_str!("hills.toml")
        .replace("name = \"hills\"", "name = \"crash\"")
        .replace("ne_m = [60.0, -20.0], alt_m = 25.0", "ne_m = [40.0, 20.0], alt_m = 6.0")
        .replace("duration_s = 200", "duration_s = 40");
    let (d, checks) = fly_inline(&src, "crash", false);
    assert!(d.collisions >= 1, "collisions {}", d.collisions);
    let c = checks.iter().find(|c| c.name == "no_collision").expect("check");
    assert!(!c.passed);
}

/// Horizontal distances between the recorded true and estimated positions over the hover
/// window (both are written on the same 50 Hz ticks: samples 1000..2250 are 20-45 s).
fn hover_estimate_errors(dir: &str) -> (Vec<f64>, Vec<[f64; 3]>) {
    let msgs = sartwin_tests::mcap_messages(&sartwin_tests::run_dir(dir).join("run.mcap"));
    let pos = |topic: &str| -> Vec<[f64; 3]> {
        msgs.iter()
            .filter(|m| m.0 == topic)
            .map(|m| {
                let v: foxglove::messages::PoseInFrame = sartwin_tests::decode(&m.2);
                let p = v.pose.and_then(|p| p.position).expect("a position");
                [p.x, p.y, p.z]
            })
            .collect()
    };
    let (truth, est) = (pos("/truth/pose"), pos("/autopilot/pose"));
    assert!(truth.len() == est.len() && truth.len() > 2250);
    let errors =
        (1000..2250).map(|i| ((truth[i][0] - est[i][0]).powi(2) + (truth[i][1] - est[i][1]).powi(2)).sqrt()).collect();
    (errors, truth[1000..2250].to_vec())
}

#[test]
fn the_shipped_hover_flies_on_the_ekf_with_an_rtk_receiver() {
    // hover.toml flies on the EKF (IMU, baro, mag, RTK fix); the first test checks its
    // 0.2 m / 0.5 m expectations. Here: the controllers really flew on the estimate (it is
    // not truth), the estimate is centimetres from truth, and the receiver was RTK fixed
    // for most of the flight (DGPS while the ambiguities resolve).
    let (d, checks) = fly("hover", None, "hover_rtk");
    assert_all_pass(&checks);
    let (errors, _) = hover_estimate_errors("hover_rtk");
    let worst = errors.iter().copied().fold(0.0, f64::max);
    assert!(worst > 0.002 && worst < 0.1, "largest horizontal estimate error in the hover {worst:.3} m");
    let g = d.gnss_stats().expect("a receiver");
    let rtk = g.by_mode.iter().find(|m| m.mode == msgs::sensors::FixMode::RtkFixed).expect("RTK fixed epochs");
    assert!(rtk.fraction > 0.8 && rtk.horizontal_mean_m < 0.02, "{rtk:?}");
    assert!(g.by_mode.iter().any(|m| m.mode == msgs::sensors::FixMode::Dgps), "DGPS before the fix: {g:?}");
    // With corrections arriving the copilot waits for RTK fixed before GUIDED and arming,
    // so home is set on it: the epoch before it leaves the wait is RTK fixed, and the
    // epochs before that were DGPS.
    let left = d
        .events
        .iter()
        .find(|e| e.1.contains("WaitingForPosition -> SettingGuided"))
        .map(|e| e.0)
        .expect("the copilot left the wait");
    let before: Vec<_> = d.gnss.iter().filter(|r| r.t_s <= left).collect();
    assert_eq!(before.last().and_then(|r| r.mode), Some(msgs::sensors::FixMode::RtkFixed), "at {left} s");
    assert!(before.iter().any(|r| r.mode == Some(msgs::sensors::FixMode::Dgps)));
}

/// A shipped scenario with a standalone receiver instead of its RTK one.
fn standalone(src: &str) -> String {
    let out = src.replace("rtk = { base_ned_m = [0.0, 0.0, 0.0] }\n", "");
    assert!(!out.contains("rtk"), "the scenario's receiver line changed");
    out
}

#[test]
fn the_hover_on_a_standalone_receiver_holds_to_gnss_accuracy() {
    // Without the base station the EKF flies on single-frequency fixes (carrier-smoothed):
    // the vehicle hovers where its receiver says the waypoint is, a metre or two off
    // (measured 2.08 m: the ionosphere's residual and the ground multipath), not the
    // centimetres of RTK; but it holds that point steadily.
    let src = standalone(include_str!("../scenarios/hover.toml"))
        .replace("name = \"hover\"", "name = \"hover_ekf\"")
        .replace("alt_within_m = 0.2, pos_within_m = 0.5", "alt_within_m = 0.3, pos_within_m = 3.0");
    let (d, checks) = fly_inline(&src, "hover_ekf", true);
    assert_all_pass(&checks);
    // The controllers flew on the estimate: it differs from truth by the GNSS error.
    let (errors, truth) = hover_estimate_errors("hover_ekf");
    let worst = errors.iter().copied().fold(0.0, f64::max);
    assert!(worst > 0.2 && worst < 3.0, "largest horizontal estimate error in the hover {worst:.2} m");
    // Steadiness: the true position stays within 0.5 m of its own mean over the window.
    let n = truth.len() as f64;
    let mean = truth.iter().fold([0.0, 0.0], |m, p| [m[0] + p[0] / n, m[1] + p[1] / n]);
    let wander = truth.iter().map(|p| ((p[0] - mean[0]).powi(2) + (p[1] - mean[1]).powi(2)).sqrt()).fold(0.0, f64::max);
    assert!(wander < 0.5, "the hover wanders {wander:.2} m about its mean");
    assert!(d.finished_at_s.is_some());
    assert!(d.gnss_stats().expect("gnss").by_mode.iter().all(|m| m.mode == msgs::sensors::FixMode::Standalone));
}

#[test]
fn the_waypoint_square_on_a_standalone_receiver_flies_to_gnss_accuracy() {
    // The waypoint square on standalone fixes. Measured over seeds 1-6: worst closest
    // approach 0.38-1.69 m against the fix's mean horizontal error of 0.5-2.0 m, so the
    // shipped 1 m check (met on RTK) holds only for the seeds whose receiver error is small;
    // to GNSS accuracy (2.5 m) it holds for all. Return to launch lands within a metre of
    // the take-off point: home is the EKF's own position at arming, so the receiver's
    // slowly changing error mostly cancels (what is left is the change of its multipath,
    // the ground's reflection at 20 m against that on the ground: 0.85 m for seed 1).
    for seed in [1, 4] {
        let src = standalone(include_str!("../scenarios/waypoints.toml"))
            .replace("name = \"waypoints\"", "name = \"waypoints_ekf\"")
            .replace("seed = 1", &format!("seed = {seed}"))
            .replace("waypoints_within_m = 1.0", "waypoints_within_m = 2.5")
            .replace("landed_within_m_of_home = 2.0", "landed_within_m_of_home = 1.0");
        let (d, checks) = fly_inline(&src, "waypoints_ekf", false);
        assert_all_pass(&checks);
        let fixes: Vec<f64> = d.gnss.iter().filter_map(|g| g.fix_error_m.map(|e| e.0)).collect();
        assert!(fixes.len() > 300, "seed {seed}: {} fixes", fixes.len());
        let mean = fixes.iter().sum::<f64>() / fixes.len() as f64;
        assert!(mean > 0.3, "seed {seed}: the receiver has a real error ({mean:.2} m)");
    }
}

/// Seed 36 of `open_sky` stood on its legs after the RTL's touchdown for 2 s before the land
/// detector confirmed, while the rate integrators wound up against the ground and tipped it
/// upside down (it then "landed" at rest, and the landing check passed). With the
/// integrators held at a suspected touchdown it lands upright, and a tipped vehicle fails
/// the landing check.
#[test]
fn a_landing_leaves_the_vehicle_upright() {
    let (d, checks) = fly("open_sky", Some(36), "landing_upright");
    assert!(d.final_tilt_deg < 5.0, "tilt {} deg", d.final_tilt_deg);
    let landed = checks.iter().find(|c| c.name == "landed_within_m_of_home").expect("the check");
    assert!(landed.passed && landed.required.contains("upright"), "{landed:?}");
    let mut tipped = d.clone();
    tipped.final_tilt_deg = 180.0;
    let s = scenarios::load("open_sky").expect("shipped").1;
    let again = scenarios::eval::evaluate(&s, &tipped);
    let landed = again.iter().find(|c| c.name == "landed_within_m_of_home").expect("the check");
    assert!(!landed.passed && landed.measured.contains("tipped over"), "{landed:?}");
}
