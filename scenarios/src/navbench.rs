//! `sartwin bench --nav`: the copilot's navigation filter. Its rates alone (IMU
//! propagations, barometer, magnetometer and tightly coupled GNSS epochs a second, on
//! synthetic messages: a vehicle at rest under ten satellites), then the cost in a whole
//! run: `open_sky` flown with its filter and without it (the same scenario, `[copilot.nav]`
//! dropped), alternating, so that a noisy machine slows both alike. Target: the filter
//! costs at most 10 % of the run. Its synthetic vehicle also serves a test of the filter's
//! history: a down-laser surface taken at an edge kept through late GNSS's rewinds.

use crate::bench::Report;
use copilot::nav::{NavConfig, Navigator};
use msgs::geo::{Lla, ecef_from_lla, ned_from_ecef_rotation, normal_gravity_mps2};
use msgs::sensors::{
    BaroSample, Constellation, Delivery, FixMode, GnssEpoch, GnssFix, GnssObservation, ImuSample, MagSample, SensorId,
    SensorMessage, SignalPath, isa_pressure_pa,
};
use msgs::{SimDuration, SimTime};
use nalgebra::Vector3;
use std::time::Instant;

/// The vehicle's place.
fn site() -> Lla {
    Lla::from_deg(41.4977, 2.1106, 150.0)
}

/// A sensor and how to make its message at a time.
type Source = (SensorId, fn(SimTime) -> SensorMessage);

fn deliver(sensor: SensorId, message: SensorMessage) -> Delivery {
    Delivery { sensor, delivered_at: message.time(), message }
}

fn imu(t: SimTime) -> SensorMessage {
    let lat = site().lat_rad;
    let w = navcore::ins::earth_rate_in_ned(lat);
    let f = Vector3::new(0.0, 0.0, -normal_gravity_mps2(&site()));
    let dt = 0.005;
    SensorMessage::Imu(ImuSample {
        time: t,
        dt_s: dt,
        delta_theta_rad: w * dt,
        delta_v_mps: f * dt,
        gyro_rad_s: w,
        accel_mps2: f,
    })
}

/// Ten satellites spread over the sky at GPS range, exact pseudoranges.
fn epoch(t: SimTime) -> SensorMessage {
    let rx = ecef_from_lla(&site());
    let r = ned_from_ecef_rotation(site().lat_rad, site().lon_rad).transpose();
    let observations = (0..10)
        .map(|k| {
            let (az, el) = ((k as f64 * 37.0).to_radians(), (15.0 + 7.0 * k as f64).to_radians());
            let los = r * Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), -el.sin());
            let sat = rx + los * 2.2e7;
            GnssObservation {
                constellation: Constellation::Gps,
                prn: k + 1,
                pseudorange_m: navcore::gnss::geometric_range_m(&sat, &rx),
                smoothed_pseudorange_m: 0.0,
                carrier_phase_cycles: 0.0,
                doppler_hz: 0.0,
                cn0_dbhz: 45.0,
                lock_time_s: 10.0,
                sat_pos_ecef_m: sat.into(),
                sat_clock_bias_m: 0.0,
                sat_vel_ecef_mps: [0.0; 3],
                elevation_deg: el.to_degrees(),
                azimuth_deg: az.to_degrees(),
                iono_model_m: 0.0,
                tropo_model_m: 0.0,
                path: SignalPath::Direct,
            }
        })
        .collect();
    let s = site();
    let fix = GnssFix {
        lat_deg: s.lat_deg(),
        lon_deg: s.lon_deg(),
        alt_m: s.alt_m,
        clock_bias_m: 0.0,
        satellites_used: 10,
        hdop: 0.9,
        vdop: 1.4,
        mode: FixMode::Standalone,
        wrong_fix: false,
    };
    SensorMessage::Gnss(Box::new(GnssEpoch {
        time: t,
        gps_time_s: 0.0,
        satellites_above_mask: 10,
        observations,
        fix: Some(fix),
        base: None,
    }))
}

fn baro(t: SimTime) -> SensorMessage {
    SensorMessage::Baro(BaroSample { time: t, pressure_pa: isa_pressure_pa(site().alt_m), temperature_c: 15.0 })
}

fn mag(t: SimTime) -> SensorMessage {
    let d = 1.5f64.to_radians();
    let i = 54.5f64.to_radians();
    SensorMessage::Mag(MagSample {
        time: t,
        field_ut: 45.0 * Vector3::new(i.cos() * d.cos(), i.cos() * d.sin(), i.sin()),
    })
}

/// A navigator with `cfg`, aligned: 2.5 s at rest with a fix and a magnetometer.
fn aligned(cfg: NavConfig) -> (Navigator, SimTime) {
    aligned_with(cfg, &[SensorId::Imu, SensorId::Baro, SensorId::Mag, SensorId::Gnss])
}

/// The bench's IMU sample `k` at `t` (200 Hz), with the magnetometer and the barometer at
/// every fourth (50 Hz).
fn feed_at_rest(nav: &mut Navigator, t: SimTime, k: u32) {
    nav.feed(&deliver(SensorId::Imu, imu(t)));
    if k.is_multiple_of(4) {
        nav.feed(&deliver(SensorId::Mag, mag(t)));
        nav.feed(&deliver(SensorId::Baro, baro(t)));
    }
}

/// [`aligned`] with these sensors wired.
fn aligned_with(cfg: NavConfig, wired: &[SensorId]) -> (Navigator, SimTime) {
    let mut nav = Navigator::new(cfg, wired);
    let mut t = SimTime::ZERO;
    for k in 0..500 {
        t += SimDuration::from_millis(5);
        feed_at_rest(&mut nav, t, k);
        if k % 40 == 0 {
            nav.feed(&deliver(SensorId::Gnss, epoch(t)));
        }
        nav.update(t);
    }
    (nav, t)
}

/// Seconds of wall time per IMU sample when `n` are fed, with one message `with` every
/// `every` of them.
fn time(nav: &mut Navigator, t: &mut SimTime, n: u32, with: Option<Source>, every: u32) -> f64 {
    let start = Instant::now();
    for k in 0..n {
        *t += SimDuration::from_millis(5);
        nav.feed(&deliver(SensorId::Imu, imu(*t)));
        let message = k % every.max(1) == 0;
        if let (Some((id, make)), true) = (with, message) {
            nav.feed(&deliver(id, make(*t)));
        }
        // The copilot's rate: every fourth IMU sample, and after each measurement.
        if (with.is_some() && message) || k % 4 == 3 {
            nav.update(*t);
        }
    }
    start.elapsed().as_secs_f64() / f64::from(n)
}

/// Seconds of wall time per message when messages of one kind are fed with the IMU
/// samples (whose own time, measured alone with an update every fourth sample as the
/// copilot runs at 50 Hz, is taken out): the barometer's and the magnetometer's samples at
/// their 50 Hz (every fourth IMU sample), so that a sample's share of its slot's update
/// ([`NavConfig::baro_mag_average_s`]) is counted as in flight; GNSS epochs one with each
/// IMU sample, also with the spoofing monitor off, in alternating rounds.
fn rates(out: &mut Report) {
    let (mut nav, mut t) = aligned(NavConfig::default());
    // Alternating rounds, the best of each: a sample's own cost is about that of an IMU
    // sample, so one slow round would hide it.
    let (mut imu_only, mut baro_s, mut mag_s) = (f64::INFINITY, f64::INFINITY, f64::INFINITY);
    for _ in 0..5 {
        imu_only = imu_only.min(time(&mut nav, &mut t, 8_000, None, 1));
        baro_s = baro_s.min(time(&mut nav, &mut t, 8_000, Some((SensorId::Baro, baro)), 4));
        mag_s = mag_s.min(time(&mut nav, &mut t, 8_000, Some((SensorId::Mag, mag)), 4));
    }
    let per_sample = |per_imu: f64| (per_imu - imu_only) * 4.0 + imu_only;
    let mut rows = vec![
        ("barometer sample (50 Hz)".to_string(), per_sample(baro_s)),
        ("magnetometer sample (50 Hz)".to_string(), per_sample(mag_s)),
    ];
    let off = NavConfig { spoofing_monitor: false, ..NavConfig::default() };
    let (mut nav_off, mut t_off) = aligned(off);
    let (mut on_s, mut off_s) = (f64::INFINITY, f64::INFINITY);
    for _ in 0..3 {
        on_s = on_s.min(time(&mut nav, &mut t, 1_000, Some((SensorId::Gnss, epoch)), 1));
        off_s = off_s.min(time(&mut nav_off, &mut t_off, 1_000, Some((SensorId::Gnss, epoch)), 1));
    }
    rows.push(("GNSS epoch (10 satellites, tight)".to_string(), on_s));
    rows.push(("  the same, spoofing monitor off".to_string(), off_s));
    out.line(format!("filter alone ({} error states, synthetic messages at rest):", copilot::nav::filter::S));
    out.line(format!("  {:<34} {:>9.0} per second ({:.2} us)", "IMU propagation", 1.0 / imu_only, imu_only * 1e6));
    for (what, per) in rows {
        let own = (per - imu_only).max(1e-9);
        out.line(format!("  {what:<34} {:>9.0} per second ({:.2} us)", 1.0 / own, own * 1e6));
    }
}

/// The bench.
pub fn nav(out: &mut Report, runs: u32) -> anyhow::Result<()> {
    rates(out);
    let (_, with) = scenarios::load("open_sky")?;
    let mut without = with.clone();
    without.copilot.nav = None;
    let dir = std::env::temp_dir().join(format!("sartwin-bench-nav-{}", std::process::id()));
    let mut ms = [Vec::new(), Vec::new()];
    // The copilot's own calls, ms per simulated second.
    let mut inside = [Vec::new(), Vec::new()];
    let mut sim_s = 0.0;
    for _ in 0..runs.max(1) {
        for (k, s) in [&with, &without].into_iter().enumerate() {
            let mut opts = scenarios::runner::RunOptions::headless(dir.clone());
            opts.plots = false;
            let d = scenarios::runner::run(s, &opts)?;
            ms[k].push(d.wall_time_s / d.sim_time_s * 1000.0);
            inside[k].push(d.copilot_wall_s / d.sim_time_s * 1000.0);
            sim_s = d.sim_time_s;
            if k == 0 {
                std::fs::rename(dir.join("run.mcap"), dir.join("with_nav.mcap"))?;
            }
        }
    }
    // The replay of the last recording (with the filter), timed.
    let bytes = std::fs::read(dir.join("with_nav.mcap"))?;
    let mut replay_s = Vec::new();
    for _ in 0..runs.max(1) {
        let start = Instant::now();
        scenarios::replay::replay(&bytes, "run.mcap", None)?;
        replay_s.push(start.elapsed().as_secs_f64());
    }
    let _ = std::fs::remove_dir_all(&dir);
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (on, off) = (median(&mut ms[0]), median(&mut ms[1]));
    out.line(format!("open_sky ({sim_s:.0} simulated s, recorded), {} rounds alternating, median:", runs.max(1)));
    out.line(format!(
        "  with the copilot's filter    {:>5.0}x real time ({on:.2} ms per simulated second)",
        1000.0 / on
    ));
    out.line(format!(
        "  without it                   {:>5.0}x real time ({off:.2} ms per simulated second)",
        1000.0 / off
    ));
    let r = median(&mut replay_s);
    let fifteen = r * 900.0 / sim_s;
    let verdict = if fifteen < 2.0 { "met" } else { "NOT met" };
    out.line(format!(
        "  replay of its recording: {r:.2} s for {sim_s:.0} simulated s ({:.0}x), {fifteen:.1} s for a 15-minute flight (target under 2 s): {verdict}",
        sim_s / r
    ));
    let cost = on / off - 1.0;
    let verdict = if cost <= 0.10 { "met" } else { "NOT met" };
    out.line(format!("  the filter costs {:.0} % of the run (target at most 10 %): {verdict}", cost * 100.0));
    // The same cost split: the filter's own calls, timed inside each run (less noisy than
    // two runs' difference), and the rest (its estimates recorded and written out).
    let own = (median(&mut inside[0]) - median(&mut inside[1])) / off;
    out.line(format!(
        "    of which the filter's own calls (timed inside the runs) {:.0} %, its outputs and the rest {:.0} %",
        own * 100.0,
        (cost - own) * 100.0
    ));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use msgs::sensors::LaserScan;

    /// A down-laser scan (the default mount: the scan plane vertical, beam 0 straight
    /// down) of a flat surface `depth_m` below the laser, the vehicle level.
    fn scan(t: SimTime, depth_m: f64) -> SensorMessage {
        let (first, step) = (-135f64.to_radians(), 0.25f64.to_radians());
        let ranges_m = (0..1081)
            .map(|k| {
                let down = (first + f64::from(k) * step).cos();
                if down > 0.5 { (depth_m / down) as f32 } else { 0.0 }
            })
            .collect();
        SensorMessage::Laser(LaserScan::instant(t, "down", first, step, ranges_m))
    }

    /// A surface the down laser takes at an edge is kept through the rewinds of late GNSS:
    /// at rest, scans at 10 Hz of a floor 1.0 m below the laser, then of a box 0.5 m below
    /// it (an edge, a new surface taken from the scan), with GNSS epochs at 5 Hz, each
    /// valid 50 ms before a scan and delivered 80 ms late, so that each epoch rewinds the
    /// filter past a scan, the edge's among them. The edge is found once (one event, one reset) and the
    /// height above the surface is the box's. Were the take dropped from the history, the
    /// rewind would undo it, and the next scan would find the same edge again.
    #[test]
    fn a_surface_taken_at_an_edge_survives_the_rewinds_of_late_gnss() {
        let wired = [SensorId::Imu, SensorId::Baro, SensorId::Mag, SensorId::Gnss, SensorId::LaserDown];
        let (mut nav, mut t) = aligned_with(NavConfig::default(), &wired);
        let start = t;
        let mut late: Vec<Delivery> = Vec::new();
        let mut events = Vec::new();
        let mut rewound_past_the_edge = false;
        let edge_at = start + SimDuration::from_secs_f64(1.05);
        for k in 1..=600u32 {
            t += SimDuration::from_millis(5);
            feed_at_rest(&mut nav, t, k);
            if k % 20 == 10 {
                let depth = if t >= edge_at { 0.5 } else { 1.0 };
                nav.feed(&deliver(SensorId::LaserDown, scan(t, depth)));
            }
            if k % 40 == 0 {
                let mut d = deliver(SensorId::Gnss, epoch(t));
                d.delivered_at = t + SimDuration::from_millis(80);
                late.push(d);
            }
            for d in late.iter().filter(|d| d.delivered_at <= t) {
                rewound_past_the_edge |= d.message.time() < edge_at && edge_at < t;
                nav.feed(d);
            }
            late.retain(|d| d.delivered_at > t);
            nav.update(t);
            events.extend(nav.take_events());
        }
        assert!(rewound_past_the_edge, "an epoch valid before the edge's scan came after it");
        let edges: Vec<_> = events.iter().filter(|e| e.1.contains("surface changed")).collect();
        let st = nav.state().expect("aligned");
        assert_eq!((edges.len(), st.ground_resets), (1, 1), "{edges:?}");
        let e = nav.estimate().expect("an estimate");
        let above = e.height_above_surface_m.expect("a height above the surface");
        // The box is 0.5 m below the laser, which is 0.12 m below the IMU.
        assert!((above - 0.62).abs() < 0.02, "{above} m above the box");
    }
}
