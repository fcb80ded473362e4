//! The copilot's navigation (the navigation issue): the shipped scenarios' `[expect.nav]`
//! checks, delayed GNSS fused at its time of validity, a 30 s GNSS outage and its return,
//! 30 s with two satellites, a spoofer, the down laser's height above the surface below,
//! the pitch at rest with a perfect IMU, each in what the run measured against the truth.

use sartwin_tests::{fly, test_dir};

fn assert_all_pass(checks: &[scenarios::eval::Check]) {
    assert!(checks.iter().any(|c| c.name.starts_with("nav.")), "the scenario checks its navigation");
    for c in checks {
        assert!(c.passed, "{}: measured {}, required {}", c.name, c.measured, c.required);
    }
}

fn fly_text(src: &str, dir: &str) -> scenarios::stats::RunData {
    let s = scenarios::schema::parse("inline.toml", src).expect("the scenario is valid");
    let mut opts = scenarios::runner::RunOptions::headless(test_dir(dir));
    opts.plots = false;
    opts.record = false;
    scenarios::runner::run(&s, &opts).expect("run")
}

/// `open_sky` with the autopilot on the truth with errors (no `[ekf]`, so that the flight is
/// the same whatever the copilot's filter does), one sensor fault from `at_s` for
/// `duration_s`, and `nav` lines added to `[copilot.nav]`.
fn open_sky_with_fault(
    sensor: &str,
    at_s: f64,
    duration_s: f64,
    fault: &str,
    nav: &str,
    dir: &str,
) -> scenarios::stats::RunData {
    let src = include_str!("../scenarios/open_sky.toml").replace("\n[ekf]\n", "\n").replace(
        "[params]",
        &format!(
            "[[events]]\nat_s = {at_s}\nkind = \"sensor_fault\"\nsensor = \"{sensor}\"\nduration_s = {duration_s}\n\
             fault = {fault}\n\n[params]"
        ),
    );
    assert!(src.contains("[copilot.nav]\n") && !src.contains("[ekf]"), "open_sky.toml changed");
    fly_text(&src.replace("[copilot.nav]\n", &format!("[copilot.nav]\n{nav}")), dir)
}

fn nav(d: &scenarios::stats::RunData) -> &scenarios::navstats::NavSummary {
    d.nav.as_ref().expect("the copilot's navigation ran")
}

/// The carrier-phase differences (`carrier_phase = true`, off by default): in `open_sky`,
/// seed 1, the velocity's error is smaller than with the Doppler alone, their clock-free
/// combinations' NIS is that of a consistent filter, and the position is as good.
/// (Measured over seeds 1-20: velocity RMSE 1.01 / 0.69 / 1.12 cm/s north / east / down
/// against 0.84 / 0.60 / 0.95, NEES 3.39 against 2.96, the carrier's NIS 0.89; seeds 21-40
/// alike.)
#[test]
fn carrier_phase_differences_sharpen_the_velocity_and_stay_consistent() {
    let src = include_str!("../scenarios/open_sky.toml");
    assert!(src.contains("[copilot.nav]\n"), "open_sky.toml changed");
    let with = fly_text(&src.replace("[copilot.nav]\n", "[copilot.nav]\ncarrier_phase = true\n"), "nav_carrier");
    let without = fly_text(src, "nav_carrier_off");
    let vel_rms = |d: &scenarios::stats::RunData| {
        let rows = &d.nav_rows;
        (rows.iter().map(|r| r.vel_err_mps.iter().map(|v| v * v).sum::<f64>()).sum::<f64>() / rows.len() as f64).sqrt()
    };
    let (a, b) = (vel_rms(&with), vel_rms(&without));
    let gnss = |d| {
        let t = nav(d).sensor_table.as_ref().expect("a status table");
        t.sensors.iter().find(|s| s.sensor == msgs::sensors::SensorId::Gnss).expect("GNSS").clone()
    };
    let carrier = gnss(&with).carrier_nis.expect("the carrier's NIS is tallied");
    let mean = carrier.sum / carrier.dof as f64;
    eprintln!(
        "velocity RMSE {a:.4} m/s with the carrier, {b:.4} without; carrier NIS {mean:.2} over {} combinations; \
         horizontal RMSE {:.2} m against {:.2}",
        carrier.dof,
        nav(&with).horizontal_rmse_m,
        nav(&without).horizontal_rmse_m
    );
    assert!(a < 0.92 * b, "velocity RMSE {a} with the carrier against {b} without");
    assert!(carrier.dof > 3000 && (0.6..1.4).contains(&mean), "{carrier:?}");
    assert_eq!(gnss(&without).carrier_nis, None, "without it nothing is tallied");
    assert!((nav(&with).horizontal_rmse_m - nav(&without).horizontal_rmse_m).abs() < 0.1);
}

#[test]
fn under_an_open_sky_the_tightly_coupled_filter_meets_its_checks_and_is_consistent() {
    let (d, checks) = fly("open_sky", None, "nav_open_sky");
    assert_all_pass(&checks);
    let n = nav(&d);
    assert!(n.aligned_at_s.is_some_and(|t| t < 3.0), "aligned at rest before take-off: {:?}", n.aligned_at_s);
    assert_eq!(n.inertial_estimates, 0, "GNSS aided it throughout");
    // The alignment wait held the take-off until the filter was ready.
    let aligned = d.events.iter().find(|e| e.1.starts_with("nav: aligned")).map(|e| e.0).expect("aligned");
    let armed = d.events.iter().find(|e| e.1.contains("Arming -> Starting")).map(|e| e.0).expect("armed");
    assert!(armed > aligned, "armed at {armed} s, aligned at {aligned} s");
}

#[test]
fn in_the_urban_canyon_the_copilot_beats_its_own_receiver() {
    let (d, checks) = fly("urban_canyon", None, "nav_urban_canyon");
    assert_all_pass(&checks);
    let n = nav(&d);
    let rx = n.receiver_horizontal_rmse_m.expect("the receiver fixed");
    assert!(n.horizontal_rmse_m < 0.7 * rx, "copilot {:.2} m, receiver {rx:.2} m", n.horizontal_rmse_m);
}

/// GNSS delivered 300 ms after its epochs: fused at their times of validity, the estimate
/// is as good as with no delay. Fused at their arrival instead (tried by relabelling the
/// epochs), each would pull the estimate back along the 8 m/s track: the horizontal RMSE
/// grew by 0.13 m and the velocity NEES from 4.3 to 38, both far outside these bounds.
#[test]
fn gnss_delivered_late_is_fused_at_its_time_of_validity() {
    let base = include_str!("../scenarios/open_sky.toml");
    let on_time = fly_text(&base.replace("latency_ms = { gnss = 80 }", "latency_ms = { gnss = 0 }"), "nav_on_time");
    let late = fly_text(&base.replace("latency_ms = { gnss = 80 }", "latency_ms = { gnss = 300 }"), "nav_late");
    let (a, b) = (nav(&on_time), nav(&late));
    assert_eq!(b.late_measurements, 0, "every epoch within the filter's history");
    assert!(
        (b.horizontal_rmse_m - a.horizontal_rmse_m).abs() < 0.05 && b.mean_nees_vel < 1.5 * a.mean_nees_vel + 1.0,
        "late {:.3} m (velocity NEES {:.1}), on time {:.3} m ({:.1})",
        b.horizontal_rmse_m,
        b.mean_nees_vel,
        a.horizontal_rmse_m,
        a.mean_nees_vel
    );
    // A delay beyond the history is counted, not fused as if it were now.
    let too_late = fly_text(
        &base
            .replace("latency_ms = { gnss = 80 }", "latency_ms = { gnss = 300 }")
            .replace("gnss = \"tight\"", "gnss = \"tight\"\nmax_delay_s = 0.2"),
        "nav_too_late",
    );
    assert!(nav(&too_late).late_measurements > 100, "{}", nav(&too_late).late_measurements);
}

/// GNSS unplugged for 30 s in flight: the table marks it disconnected and re-admits it,
/// the estimate goes on without a gap, its truth stays inside the 3-sigma envelope the
/// whole time, and the error when GNSS returns is what a MEMS IMU gives over 30 s. (The
/// autopilot flies on the truth here: the simulated receiver feeds both sides, and the
/// autopilot's own EKF has no GNSS-loss failsafe yet: on its own estimate the vehicle
/// wanders off during such an outage.)
#[test]
fn a_30_s_gnss_outage_stays_inside_the_envelope_and_recovers() {
    let src = include_str!("../scenarios/open_sky.toml").replace("\n[ekf]\n", "\n").replace(
        "[params]",
        "[[events]]\nat_s = 40.0\nkind = \"sensor_fault\"\nsensor = \"gnss\"\nduration_s = 30.0\nfault = { type = \"unplug\" }\n\n[params]",
    );
    let d = fly_text(&src, "nav_outage");
    let n = nav(&d);
    let text: Vec<&str> = d.events.iter().map(|e| e.1.as_str()).collect();
    let lost = d.events.iter().find(|e| e.1.starts_with("nav: gnss disconnected")).map(|e| e.0);
    let back = d.events.iter().find(|e| e.1.starts_with("nav: gnss initialising") && e.0 > 60.0).map(|e| e.0);
    assert!(lost.is_some_and(|t| (40.0..43.0).contains(&t)), "{text:?}");
    assert!(back.is_some_and(|t| (69.9..71.0).contains(&t)), "{text:?}");
    assert!(!text.iter().any(|t| t.contains("aligned") && !t.starts_with("nav: aligned (")), "no reset");
    assert!(n.longest_gap_s < 0.1, "{}", n.longest_gap_s);
    let outage: Vec<_> = d.nav_rows.iter().filter(|r| r.t_s > 40.0 && r.t_s < 70.0).collect();
    assert!(outage.len() > 1000, "{}", outage.len());
    for r in &outage {
        for axis in 0..3 {
            assert!(
                r.err_m[axis].abs() <= 3.0 * r.sigma_m[axis],
                "t {:.2} s axis {axis}: error {:.2} m, sigma {:.2} m",
                r.t_s,
                r.err_m[axis],
                r.sigma_m[axis]
            );
        }
    }
    let at_return = outage.last().map(|r| r.err_m[0].hypot(r.err_m[1])).unwrap_or(f64::NAN);
    assert!(at_return < 30.0, "{at_return} m when GNSS returned");
    let after: Vec<_> = d.nav_rows.iter().filter(|r| r.t_s > 80.0 && r.t_s < 100.0).collect();
    let worst_after = after.iter().map(|r| r.err_m[0].hypot(r.err_m[1])).fold(0.0, f64::max);
    assert!(worst_after < 5.0, "{worst_after} m ten seconds after GNSS returned");
    eprintln!("horizontal error when GNSS returned after 30 s: {at_return:.2} m");
}

/// The sky blocked for 30 s in flight but for its two highest satellites (the `obstruction`
/// fault): the receiver has no fix, and the tightly coupled filter goes on with two
/// pseudoranges and two Dopplers a second. The target: at most 5 m of horizontal
/// error after the 30 s, inside the 3-sigma envelope throughout, GNSS never marked
/// disconnected and the estimate without a gap. The same flight with GNSS unplugged for
/// the 30 s (free inertial but for the barometer and the magnetometer) is the reference
/// the two satellites must beat: they must leave a smaller horizontal uncertainty. (The
/// autopilot flies on the truth, as in the outage above: its EKF uses the fix, which is
/// gone.)
#[test]
fn two_satellites_for_30_s_keep_the_tightly_coupled_estimate_within_5_m() {
    let with = |fault: &str, dir: &str| {
        let src = include_str!("../scenarios/open_sky.toml").replace("\n[ekf]\n", "\n").replace(
            "[params]",
            &format!(
                "[[events]]\nat_s = 40.0\nkind = \"sensor_fault\"\nsensor = \"gnss\"\nduration_s = 30.0\n\
                 fault = {fault}\n\n[params]"
            ),
        );
        fly_text(&src, dir)
    };
    let d = with("{ type = \"obstruction\", satellites = 2 }", "nav_two_satellites");
    let unplugged = with("{ type = \"unplug\" }", "nav_two_satellites_reference");
    let n = nav(&d);
    let text: Vec<&str> = d.events.iter().map(|e| e.1.as_str()).collect();
    assert!(!text.iter().any(|t| t.starts_with("nav: gnss disconnected")), "{text:?}");
    assert!(!text.iter().any(|t| t.contains("aligned") && !t.starts_with("nav: aligned (")), "no reset");
    assert!(n.longest_gap_s < 0.1, "{}", n.longest_gap_s);
    let blocked = |d: &scenarios::stats::RunData| -> Vec<scenarios::navstats::NavRow> {
        d.nav_rows.iter().filter(|r| r.t_s > 40.0 && r.t_s < 70.0).cloned().collect()
    };
    let (rows, reference) = (blocked(&d), blocked(&unplugged));
    assert!(rows.len() > 1000, "{}", rows.len());
    let outside: usize =
        rows.iter().map(|r| (0..3).filter(|&axis| r.err_m[axis].abs() > 3.0 * r.sigma_m[axis]).count()).sum();
    let horizontal = |r: &scenarios::navstats::NavRow| (r.err_m[0].hypot(r.err_m[1]), r.sigma_m[0].hypot(r.sigma_m[1]));
    let (first, last) = (horizontal(&rows[0]), horizontal(&rows[rows.len() - 1]));
    let reference_last = horizontal(&reference[reference.len() - 1]);
    eprintln!(
        "two satellites for 30 s: horizontal error {:.2} -> {:.2} m, sigma {:.2} -> {:.2} m, {outside} of {} axis \
         samples outside 3 sigma; unplugged: error {:.2} m, sigma {:.2} m",
        first.0,
        last.0,
        first.1,
        last.1,
        3 * rows.len(),
        reference_last.0,
        reference_last.1
    );
    assert_eq!(outside, 0, "truth left the 3-sigma envelope");
    assert!(last.0 <= 5.0, "{} m after 30 s with two satellites", last.0);
    // The satellites are used: without them the horizontal uncertainty grows half again as
    // much (measured, seed 1: 4.1 m against 6.5 m). The error itself does not tell them
    // apart here: unplugged, the estimate also ends within 5 m (2.2 m against 2.5 m), most
    // of either being the receiver's own 2 m bias carried into the outage.
    assert!(last.1 < 0.8 * reference_last.1, "sigma {:.2} m, unplugged {:.2} m", last.1, reference_last.1);
}

/// A spoofer (the navigation issue's section 5): the `spoofing` fault drags every
/// pseudorange and Doppler together, as a spoofer's signals would. A 30 s ramp of 40 m
/// north from 40 s (1.3 m/s), then the spoofer stops; a slow one, 15 m over 30 s (0.5
/// m/s); and a spoofer that moves the fix 50 m at once. The target: the spoofer detected
/// and GNSS excluded before the copilot's estimate has moved 3 m from the truth. Without
/// the monitor the estimate is dragged to the spoofer's 40 m, which is what shows the check
/// can fail. (The autopilot flies on the truth with errors, as in the outage above, so the
/// flight is the same in every run. Measured, seed 1: detected at 40.6, 40.6 and 40.4 s,
/// three epochs after the spoofer began; the largest horizontal error after 40 s 5.2 m for
/// all three, the INS's drift over the 30 s exclusion (2.6 m with no spoofer), 39.6 m
/// without the monitor. A ramp slower than about 0.3 m/s is not detected: see
/// `copilot::nav::spoofing` for what it does then.)
#[test]
fn a_spoofer_is_detected_and_gnss_excluded_before_the_estimate_moves_3_m() {
    let with = |fault: &str, nav: &str, dir: &str| open_sky_with_fault("gnss", 40.0, 30.0, fault, nav, dir);
    let ramp = "{ type = \"spoofing\", offset_ne_m = [40.0, 0.0], ramp_s = 30.0 }";
    let jump = "{ type = \"spoofing\", offset_ne_m = [50.0, 0.0], ramp_s = 0.0 }";
    let slow = "{ type = \"spoofing\", offset_ne_m = [15.0, 0.0], ramp_s = 30.0 }";
    let runs = [
        ("ramp", with(ramp, "", "nav_spoof_ramp")),
        ("jump", with(jump, "", "nav_spoof_jump")),
        ("slow ramp", with(slow, "", "nav_spoof_slow")),
        ("ramp, no monitor", with(ramp, "spoofing_monitor = false\n", "nav_spoof_off")),
    ];
    let horizontal = |r: &scenarios::navstats::NavRow| r.err_m[0].hypot(r.err_m[1]);
    let error_at = |d: &scenarios::stats::RunData, t: f64| {
        d.nav_rows.iter().find(|r| r.t_s >= t).map(horizontal).unwrap_or(f64::NAN)
    };
    for (name, d) in &runs[..3] {
        let text: Vec<&str> = d.events.iter().map(|e| e.1.as_str()).collect();
        let excluded = d.events.iter().find(|e| e.1.starts_with("nav: gnss excluded (spoofing suspected"));
        let readmitted = d.events.iter().find(|e| e.1.starts_with("nav: gnss healthy") && e.0 > 40.0);
        let Some(&(at, _)) = excluded else { panic!("{name}: not detected: {text:?}") };
        // Moved: the estimate's error against its error when the spoofer began (the
        // receiver's own 2-3 m bias is in both).
        let start = error_at(d, 40.0);
        let moved = d
            .nav_rows
            .iter()
            .filter(|r| r.t_s >= 40.0 && r.t_s <= at)
            .map(|r| (horizontal(r) - start).abs())
            .fold(0.0, f64::max);
        let worst = d.nav_rows.iter().filter(|r| r.t_s > 40.0).map(horizontal).fold(0.0, f64::max);
        eprintln!(
            "spoofer ({name}): excluded at {at:.1} s, moved {moved:.2} m by then; readmitted {:?}; largest error \
             after 40 s {worst:.2} m",
            readmitted.map(|e| e.0)
        );
        assert!((40.0..41.5).contains(&at), "{name}: excluded at {at} s");
        assert!(moved < 3.0, "{name}: the estimate moved {moved:.2} m before GNSS was excluded");
        assert!(worst < 8.0, "{name}: {worst:.2} m off after the spoofer began");
        // Back after the spoofer stopped (at 70 s), with no reset and no gap.
        assert!(readmitted.is_some_and(|e| (70.0..76.0).contains(&e.0)), "{name}: {text:?}");
        assert!(error_at(d, 90.0) < 4.0, "{name}: {:.2} m at 90 s", error_at(d, 90.0));
        assert!(!text.iter().any(|t| t.contains("aligned") && !t.starts_with("nav: aligned (")), "no reset");
        assert!(nav(d).longest_gap_s < 0.1, "{}", nav(d).longest_gap_s);
    }
    let off = &runs[3].1;
    assert!(!off.events.iter().any(|e| e.1.contains("spoofing")), "the monitor is off");
    let dragged = error_at(off, 69.0);
    assert!(dragged > 30.0, "without the monitor the estimate follows the spoofer: {dragged:.2} m at 69 s");
}

/// `sartwin replay`: the recorded configuration reproduces the recorded estimates byte for
/// byte (GNSS 80 ms late included); a changed one gives other estimates; a file without the
/// copilot's metadata, or not an MCAP file, is refused with a reason.
#[test]
fn a_replay_reproduces_the_recorded_estimates_byte_for_byte() {
    let (_, s) = scenarios::load("open_sky").expect("shipped");
    let dir = test_dir("nav_replay");
    let mut opts = scenarios::runner::RunOptions::headless(dir.clone());
    opts.plots = false;
    scenarios::runner::run(&s, &opts).expect("run");
    let bytes = std::fs::read(dir.join("run.mcap")).expect("recorded");
    let same = scenarios::replay::replay(&bytes, "run.mcap", None).expect("replays");
    assert!(same.recorded_estimates > 5000, "{}", same.recorded_estimates);
    assert_eq!((same.identical, same.estimates), (same.recorded_estimates, same.recorded_estimates));
    assert!(same.recorded_configuration && same.first_difference_s.is_none());
    let loose = copilot::NavConfig { gnss: copilot::nav::GnssCoupling::Loose, ..s.copilot.nav.clone().expect("nav") };
    let other = scenarios::replay::replay(&bytes, "run.mcap", Some(loose)).expect("replays");
    assert!(!other.recorded_configuration && other.identical < 10, "{}", other.identical);
    assert!(other.horizontal_rmse_m > 0.1 && other.horizontal_rmse_m < 10.0, "{}", other.horizontal_rmse_m);
    let err = scenarios::replay::replay(b"not an mcap", "junk.bin", None).expect_err("refused");
    assert!(format!("{err:#}").contains("not an MCAP file"), "{err:#}");
    let none = test_dir("nav_replay_none");
    let mut hover = scenarios::runner::RunOptions::headless(none.clone());
    hover.plots = false;
    let (_, h) = scenarios::load("hover").expect("shipped");
    scenarios::runner::run(&h, &hover).expect("run");
    let bytes = std::fs::read(none.join("run.mcap")).expect("recorded");
    let err = scenarios::replay::replay(&bytes, "hover.mcap", None).expect_err("refused");
    assert!(format!("{err:#}").contains("no sartwin.copilot metadata"), "{err:#}");
}

/// The barometer and the magnetometer each unplugged for 10 s and plugged back: each is
/// marked disconnected after its timeout and healthy again when it delivers, the filter
/// goes on (no reset, no gap), and the flight's figures stay within the scenario's checks.
#[test]
fn barometer_and_magnetometer_unplugged_and_replugged_are_survived() {
    let faults = "[[events]]\nat_s = 30.0\nkind = \"sensor_fault\"\nsensor = \"baro\"\nduration_s = 10.0\nfault = { type = \"unplug\" }\n\n[[events]]\nat_s = 50.0\nkind = \"sensor_fault\"\nsensor = \"mag\"\nduration_s = 10.0\nfault = { type = \"unplug\" }\n\n[params]";
    let src = include_str!("../scenarios/open_sky.toml").replace("[params]", faults);
    let s = scenarios::schema::parse("inline.toml", &src).expect("valid");
    let mut opts = scenarios::runner::RunOptions::headless(test_dir("nav_unplug"));
    opts.plots = false;
    opts.record = false;
    let d = scenarios::runner::run(&s, &opts).expect("run");
    let at = |text: &str, from: f64| d.events.iter().find(|e| e.1.starts_with(text) && e.0 >= from).map(|e| e.0);
    let texts: Vec<&str> = d.events.iter().map(|e| e.1.as_str()).collect();
    assert!(at("nav: baro disconnected", 30.0).is_some_and(|t| t < 31.0), "{texts:?}");
    assert!(at("nav: baro healthy", 40.0).is_some_and(|t| t < 41.0), "{texts:?}");
    assert!(at("nav: mag disconnected", 50.0).is_some_and(|t| t < 51.0), "{texts:?}");
    assert!(at("nav: mag healthy", 60.0).is_some_and(|t| t < 61.0), "{texts:?}");
    assert_eq!(texts.iter().filter(|t| t.starts_with("nav: aligned")).count(), 1, "no reset");
    let checks = scenarios::eval::evaluate(&s, &d);
    for c in checks.iter().filter(|c| c.name.starts_with("nav.")) {
        assert!(c.passed, "{}: measured {}, required {}", c.name, c.measured, c.required);
    }
}

/// IMU bias steps in flight (a shock, a temperature jump: 30 mg on the down accelerometer,
/// 0.5 deg/s on the down gyro, for the rest of the flight) are detected and absorbed: the
/// flight's errors stay those of a flight without the step. A barometer step is that
/// sensor's fault and must not be blamed on the IMU. The heading gyro's is found by the
/// IMU-fault monitor (two independent aiding sensors far from the INS at once: the
/// magnetometer and GNSS); the down accelerometer's, on a body pitched to fly, shows
/// horizontally first and the INS-drift check finds it. (Measured with seed 1, the Doppler
/// at 2.5 cm/s: found 2.8 s after the accelerometer step and 17.9 s after the gyro step;
/// vertical RMSE 2.97 m, yaw RMSE 1.46 deg, inside 3 sigma throughout. Without the
/// monitors the accelerometer step diverged to 98 m of vertical error, and the gyro step
/// left a yaw RMSE of 2.8 deg. Before the spoofing monitor's velocity jump had to be a
/// physical one, both were taken for a spoofer, GNSS excluded for 30 s.)
#[test]
fn imu_bias_steps_are_detected_and_absorbed() {
    let with = |sensor: &str, fault: &str, dir: &str| {
        let src = include_str!("../scenarios/open_sky.toml").replace("\n[ekf]\n", "\n").replace(
            "[params]",
            &format!(
                "[[events]]\nat_s = 60.0\nkind = \"sensor_fault\"\nsensor = \"{sensor}\"\nduration_s = 200.0\n\
                 fault = {fault}\n\n[params]"
            ),
        );
        fly_text(&src, dir)
    };
    // Either monitor: the IMU-fault monitor's, or the INS-drift check's where the step shows
    // horizontally first (the down accelerometer's on a body pitched to fly).
    let blamed = |d: &scenarios::stats::RunData| {
        let found = |text: &str| text.contains("IMU biases reopened") || text.contains("the INS has drifted");
        d.events.iter().filter(|e| found(&e.1)).map(|e| e.0).collect::<Vec<f64>>()
    };
    let accel = with("imu", "{ type = \"bias_step\", channel = \"accel\", value = [0.0, 0.0, 0.3] }", "nav_accel_step");
    let gyro = with("imu", "{ type = \"bias_step\", channel = \"gyro\", value = [0.0, 0.0, 0.0087] }", "nav_gyro_step");
    let baro = with("baro", "{ type = \"bias_step\", value = [100.0, 0.0, 0.0] }", "nav_baro_step");
    for (name, d) in [("accelerometer", &accel), ("gyro", &gyro), ("barometer", &baro)] {
        let n = nav(d);
        eprintln!(
            "{name} step: blamed on the IMU at {:?} s; RMSE horizontal {:.2} m, vertical {:.2} m, roll/pitch {:.2} deg, \
             yaw {:.2} deg; inside 3 sigma {:.3}; largest horizontal error {:.2} m",
            blamed(d),
            n.horizontal_rmse_m,
            n.vertical_rmse_m,
            n.roll_pitch_rmse_deg,
            n.yaw_rmse_deg,
            n.inside_3_sigma,
            n.max_horizontal_error_m
        );
    }
    let (a, g) = (nav(&accel), nav(&gyro));
    let first = |d| blamed(d).first().copied().unwrap_or(f64::NAN);
    assert!((60.0..66.0).contains(&first(&accel)), "{:?}", blamed(&accel));
    assert!((60.0..90.0).contains(&first(&gyro)), "{:?}", blamed(&gyro));
    assert!(blamed(&baro).is_empty(), "a barometer step blamed on the IMU: {:?}", baro.events);
    assert_eq!((blamed(&accel).len(), blamed(&gyro).len()), (1, 1), "each step is found once");
    // The open_sky checks still hold with either step.
    assert!(a.vertical_rmse_m < 4.0 && a.roll_pitch_rmse_deg < 0.5 && a.inside_3_sigma > 0.99, "{a:?}");
    assert!(g.yaw_rmse_deg < 2.0 && g.roll_pitch_rmse_deg < 0.7 && g.inside_3_sigma > 0.99, "{g:?}");
}

/// Steps seen by GNSS alone (a roll or a pitch gyro, 0.5 deg/s; a horizontal
/// accelerometer, 0.3 m/s^2): the satellites agree, epoch after epoch, on a horizontal
/// velocity offset from the INS that did not jump there, while the barometer and the
/// magnetometer agree with it, and the INS-drift check reopens its attitude and biases
/// (`copilot::nav::spoofing`). Measured, seed 1, the Doppler at 2.5 cm/s: found 2.6, 2.6
/// and 1.4 s after the step; horizontal RMSE 2.48, 2.43 and 2.50 m; inside 3 sigma all the
/// flight; the roll 0.33 deg off after 100 s. Without the check (the reference here) the
/// roll step is found by no monitor: horizontal RMSE 3.17 m, the largest error 18 m, 92 %
/// inside 3 sigma, the roll 1.25 deg off after 100 s. (With the Doppler at 10 cm/s the
/// check found them after 5.4, 11.0 and 4.0 s, the roll up to 2.6 deg off after 100 s.)
#[test]
fn steps_seen_by_gnss_alone_are_found_as_the_ins_drifting() {
    let with = |fault: &str, nav: &str, dir: &str| open_sky_with_fault("imu", 60.0, 200.0, fault, nav, dir);
    let roll = "{ type = \"bias_step\", channel = \"gyro\", value = [0.0087, 0.0, 0.0] }";
    let pitch = "{ type = \"bias_step\", channel = \"gyro\", value = [0.0, 0.0087, 0.0] }";
    let accel = "{ type = \"bias_step\", channel = \"accel\", value = [0.3, 0.0, 0.0] }";
    let runs = [
        ("roll gyro", with(roll, "", "nav_roll_gyro_step")),
        ("pitch gyro", with(pitch, "", "nav_pitch_gyro_step")),
        ("horizontal accelerometer", with(accel, "", "nav_horizontal_accel_step")),
        ("roll gyro, no drift check", with(roll, "ins_drift_s = 0.0\n", "nav_roll_gyro_step_unchecked")),
    ];
    let mut bounded = Vec::new();
    for (name, d) in &runs {
        let n = nav(d);
        let found: Vec<f64> = d.events.iter().filter(|e| e.1.contains("the INS has drifted")).map(|e| e.0).collect();
        let late = d.nav_rows.iter().filter(|r| r.t_s > 100.0).map(|r| r.att_err_deg[0].abs()).fold(0.0, f64::max);
        eprintln!(
            "{name} step: found at {found:?} s; RMSE horizontal {:.2} m, roll/pitch {:.2} deg; inside 3 sigma {:.3}; \
             largest horizontal error {:.2} m; roll after 100 s {late:.2} deg",
            n.horizontal_rmse_m, n.roll_pitch_rmse_deg, n.inside_3_sigma, n.max_horizontal_error_m
        );
        bounded.push(
            found.first().is_some_and(|t| (60.0..75.0).contains(t))
                && n.horizontal_rmse_m < 3.0
                && n.max_horizontal_error_m < 6.0
                && n.inside_3_sigma > 0.95
                && n.roll_pitch_rmse_deg < 1.2
                && late < 4.0,
        );
    }
    assert_eq!(bounded, [true, true, true, false], "see the figures above");
}

/// At rest before take-off with a perfect IMU (`preset = "ideal"`), facing north, the
/// copilot's pitch stays where the accelerometers levelled it: GNSS cannot tell a tilt
/// from an accelerometer bias there, so any mean in an update's push along that pair walks
/// it. The magnetometer's had one (its tilt sensitivity was taken at the noisy measured
/// field): 1.6 deg of pitch by 10 s, 5.6 deg with its noise at the sensor's 0.7 deg.
/// Measured now, seeds 1-3: at most 0.09 deg. The roll, about the north axis, moves with
/// the heading (the magnetometer senses their sum, the field dipping 54.5 deg): up to 0.36
/// deg with the heading 0.55 deg, inside the 0.9 deg the accelerometer's bias leaves it.
#[test]
fn at_rest_the_pitch_holds_with_a_perfect_imu() {
    let src = include_str!("../scenarios/open_sky.toml")
        .replace("[sensors.imu]\n", "[sensors.imu]\npreset = \"ideal\"\n")
        .replace("duration_s = 200", "duration_s = 10");
    assert!(src.contains("preset = \"ideal\"") && src.contains("duration_s = 10\n"), "open_sky.toml changed");
    for seed in 1..=3 {
        let src = src.replace("seed = 1\n", &format!("seed = {seed}\n"));
        let d = fly_text(&src, &format!("nav_tilt_at_rest_{seed}"));
        let worst = |i: usize| d.nav_rows.iter().map(|r| r.att_err_deg[i].abs()).fold(0.0, f64::max);
        let (roll, pitch) = (worst(0), worst(1));
        eprintln!("seed {seed}: {} estimates, worst roll {roll:.3} deg, pitch {pitch:.3} deg", d.nav_rows.len());
        assert!(d.nav_rows.len() > 300, "{}", d.nav_rows.len());
        assert!(pitch < 0.2, "seed {seed}: the pitch walked {pitch:.3} deg at rest");
        assert!(roll < 0.6, "seed {seed}: the roll moved {roll:.3} deg at rest");
    }
}

/// The block the down-laser flight passes over: its centre north, half its side, its
/// height (m).
const BLOCK: (f64, f64, f64) = (60.0, 10.0, 3.0);

/// `open_sky` at 10 m over [`BLOCK`] on the first leg, with and without the down laser
/// wired to the copilot (30 ms late).
fn laser_flights() -> (String, String) {
    let (n, half, h) = BLOCK;
    let base = include_str!("../scenarios/open_sky.toml")
        .replace("takeoff_alt_m = 20.0", "takeoff_alt_m = 10.0")
        .replace("alt_m = 20.0, acceptance", "alt_m = 10.0, acceptance")
        .replace("alt_m = 30.0, acceptance", "alt_m = 10.0, acceptance")
        .replace(
            "[mission]",
            &format!(
                "[[world.boxes]]\ncenter_neu_m = [{n}, 0.0, {}]\nsize_m = [{}, {}, {h}]\nmaterial = \"concrete\"\n\n[mission]",
                h / 2.0,
                2.0 * half,
                2.0 * half
            ),
        );
    assert!(base.contains("sensors = [\"imu\", \"baro\", \"mag\", \"gnss\"]"), "open_sky.toml changed");
    let with = base
        .replace(
            "sensors = [\"imu\", \"baro\", \"mag\", \"gnss\"]",
            "sensors = [\"imu\", \"baro\", \"mag\", \"gnss\", \"laser_down\"]",
        )
        .replace("[sensors.gnss]", "[sensors.gnss]\n[sensors.laser_down]")
        .replace("latency_ms = { gnss = 80 }", "latency_ms = { gnss = 80, laser_down = 30 }");
    (with, base)
}

/// The copilot's height above the surface below less the truth's (from `truth.tum`, NED,
/// the block's top while over it), for each estimate that has one, 2 m or more up and not
/// within 2 m of the block's edges (there the laser's returns straddle both); and how many
/// of those were over the block.
fn height_above_surface_errors(dir: &str) -> (Vec<f64>, usize) {
    let truth: Vec<[f64; 4]> = std::fs::read_to_string(sartwin_tests::run_dir(dir).join("truth.tum"))
        .expect("truth.tum")
        .lines()
        .map(|l| {
            let v: Vec<f64> = l.split(' ').map(|x| x.parse().expect("number")).collect();
            [v[0], v[1], v[2], v[3]]
        })
        .collect();
    let (block_n, half, block_h) = BLOCK;
    let over = |n: f64, e: f64, margin: f64| (n - block_n).abs() < half + margin && e.abs() < half + margin;
    let mut errors = Vec::new();
    let mut on_block = 0;
    let recorded = sartwin_tests::mcap_messages(&sartwin_tests::run_dir(dir).join("run.mcap"));
    for (_, _, payload) in recorded.into_iter().filter(|m| m.0 == "/copilot/nav") {
        let est: msgs::nav::NavEstimate = serde_json::from_slice(&payload).expect("a NavEstimate");
        let t = est.time.as_secs_f64();
        let nearest = truth.iter().min_by(|a, b| (a[0] - t).abs().total_cmp(&(b[0] - t).abs()));
        let (Some(h), Some(&[_, n, e, down])) = (est.height_above_surface_m, nearest) else { continue };
        if (over(n, e, 2.0) && !over(n, e, -2.0)) || -down < 2.0 {
            continue;
        }
        let surface = if over(n, e, 0.0) { block_h } else { 0.0 };
        on_block += usize::from(surface > 0.0);
        errors.push(h - (-down - surface));
    }
    (errors, on_block)
}

/// `open_sky` at 10 m with the down laser wired to the copilot, over a 3 m block on the
/// first leg (flat grass elsewhere): the copilot's height above the surface below follows
/// the truth's (the block's top while over it) within centimetres, it takes a new surface
/// at the block's edges (the event), the laser does not cost the vertical channel anything
/// against the same flight without it, and a replay reproduces the estimates.
#[test]
fn the_down_laser_holds_the_height_above_the_surface_below_and_its_edges() {
    let (with, without) = laser_flights();
    let run = |src: &str, dir: &str| {
        let s = scenarios::schema::parse("inline.toml", src).expect("the scenario is valid");
        let mut opts = scenarios::runner::RunOptions::headless(test_dir(dir));
        opts.plots = false;
        opts.tum = true;
        scenarios::runner::run(&s, &opts).expect("run")
    };
    let d = run(&with, "nav_laser_down");
    let without = run(&without, "nav_laser_down_without");
    let (errors, on_block) = height_above_surface_errors("nav_laser_down");
    assert!(
        errors.len() > 2000 && on_block > 50,
        "{} estimates with a surface, {on_block} over the block",
        errors.len()
    );
    let rms = (errors.iter().map(|x| x * x).sum::<f64>() / errors.len() as f64).sqrt();
    let worst = errors.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    assert!(rms < 0.1 && worst < 0.4, "height above the surface: RMS {rms:.3} m, worst {worst:.3} m");
    let edges = d.events.iter().filter(|e| e.1.contains("down laser's surface changed")).count();
    assert!((2..=20).contains(&edges), "{edges} new surfaces taken");
    let (a, b) = (nav(&d), nav(&without));
    // The run's own figure, against the world straight below, edges included: for the
    // 1-2 m where the returns straddle the edge (no height: not one flat surface) the
    // height stays above the surface left behind, 3 m off the truth (0.15 m RMS here).
    let summary = a.height_above_surface_rmse_m.expect("the summary has the laser's figure");
    assert!(summary < 0.25 && a.height_above_surface_estimates > 4000, "{summary:.3} m");
    assert!(b.height_above_surface_rmse_m.is_none() && b.height_above_surface_estimates == 0);
    eprintln!(
        "summary: height above the surface RMSE {summary:.3} m over {} estimates",
        a.height_above_surface_estimates
    );
    eprintln!(
        "height above the surface: RMS {rms:.3} m, worst {worst:.3} m over {} estimates ({on_block} over the block); \
         {edges} new surfaces; vertical RMSE {:.2} m with the laser, {:.2} m without",
        errors.len(),
        a.vertical_rmse_m,
        b.vertical_rmse_m
    );
    assert!(
        a.vertical_rmse_m < b.vertical_rmse_m + 0.1 && a.mean_nees_pos < 9.0,
        "vertical RMSE {:.2} m with the laser, {:.2} m without; position NEES {:.1}",
        a.vertical_rmse_m,
        b.vertical_rmse_m,
        a.mean_nees_pos
    );
    let row =
        a.sensor_table.as_ref().and_then(|t| t.sensors.iter().find(|r| r.sensor == msgs::sensors::SensorId::LaserDown));
    assert!(row.is_some_and(|r| r.health == msgs::nav::SensorHealth::Healthy), "{row:?}");
    // A replay feeds the recorded scans (30 ms late, as the wiring says) and reproduces
    // the estimates to the byte.
    let bytes = std::fs::read(sartwin_tests::run_dir("nav_laser_down").join("run.mcap")).expect("recorded");
    let same = scenarios::replay::replay(&bytes, "run.mcap", None).expect("replays");
    assert_eq!((same.identical, same.estimates), (same.recorded_estimates, same.recorded_estimates));
}
