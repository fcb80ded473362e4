//! `sartwin bench --search`: the shipwreck trial's real-time factor with the thermal camera
//! at 30 Hz (the Tau2's rate) and the victim search on every frame, beside its scan alone
//! (the search's mission flown as plain waypoints, home at its end) with and without the
//! search (the copilot's navigation on in all three), each round flying the three,
//! recording as a user would. The two scans fly the same path, so the difference of their
//! costs over the frames is the search's cost per frame in the loop. Target: 20x real time
//! for the whole trial.

use crate::bench::{Report, say};
use msgs::sensors::SensorId;
use scenarios::runner;
use scenarios::schema::{MissionEnd, Scenario};

/// The trial with the camera at 30 Hz; its scan alone (the plan flown as waypoints, home at
/// its end) with the search; the same scan without the search.
fn variants() -> anyhow::Result<[(&'static str, Scenario); 3]> {
    let (_, mut trial) = scenarios::load("shipwreck")?;
    if let Some(t) = trial.sensors.thermal.as_mut() {
        t.rate_hz = 30.0;
    }
    let (_, mission) = runner::search_plan(&trial)?.ok_or_else(|| anyhow::anyhow!("shipwreck plans no search"))?;
    let mut scan = trial.clone();
    scan.mission = mission;
    scan.mission.end = MissionEnd::Rtl;
    scan.copilot.search_plan = None;
    scan.copilot.rescue = None;
    scan.copilot.keep_out.clear();
    scan.expect = Default::default();
    let mut bare = scan.clone();
    bare.copilot.thermal = None;
    bare.copilot.sensors.retain(|s| *s != SensorId::Thermal);
    Ok([
        ("the whole trial (scan, rescue, home)", trial),
        ("its scan with the search", scan),
        ("the scan without it", bare),
    ])
}

/// Times `runs` rounds of the three.
pub fn search(out: &mut Report, runs: u32) -> anyhow::Result<()> {
    let variants = variants()?;
    let dir = std::env::temp_dir().join(format!("sartwin-bench-search-{}", std::process::id()));
    let mut per: [Vec<f64>; 3] = Default::default();
    let mut frames_per_s = 0.0;
    for i in 0..runs.max(1) {
        for (k, (what, s)) in variants.iter().enumerate() {
            let mut opts = runner::RunOptions::headless(dir.clone());
            opts.plots = false;
            let d = runner::run(s, &opts)?;
            let ms = d.wall_time_s / d.sim_time_s * 1000.0;
            say!(
                out,
                "round {}, {what}: simulated {:.1} s in {:.1} s: {:.2}x real time",
                i + 1,
                d.sim_time_s,
                d.wall_time_s,
                1000.0 / ms
            );
            if k == 1 {
                frames_per_s = d.search.as_ref().map_or(0.0, |s| s.frames as f64 / d.sim_time_s);
            }
            per[k].push(ms);
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        let n = v.len();
        if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) }
    };
    let m: Vec<f64> = per.iter_mut().map(median).collect();
    say!(out, "median of {} rounds, thermal camera at 30 Hz, recording on:", runs.max(1));
    for (k, (what, _)) in variants.iter().enumerate() {
        say!(out, "  {what:<38} {:>5.2}x real time ({:.0} ms per simulated second)", 1000.0 / m[k], m[k]);
    }
    if frames_per_s > 0.0 {
        say!(
            out,
            "  the search's share of the scan: {:.1} ms per frame ({frames_per_s:.1} frames per simulated second), {:.0}% of its wall time",
            (m[1] - m[2]) / frames_per_s,
            100.0 * (m[1] - m[2]) / m[1]
        );
    }
    let verdict = if 1000.0 / m[0] >= 20.0 { "met" } else { "NOT met" };
    say!(out, "target 20x real time for the whole trial: {verdict}");
    Ok(())
}
