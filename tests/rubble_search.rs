//! The rubble field's victim search at night (issue 16, thesis 6.2's night variant): the
//! shipped scenario's world, victims and search, flown at 23 h without the mapping pass
//! (an RGB camera maps nothing at night). The shipped scenario itself (the morning's mapping
//! pass and search) is flown by `tests/mapping.rs`.

use msgs::sensors::SensorId;

#[test]
fn the_night_search_finds_the_visible_victim_and_reports_neither_buried_one() {
    let (_, mut s) = scenarios::load("rubble_field").expect("shipped");
    // 23 h: the grass has cooled 4 K under the clear sky, the rubble and the roads hold
    // their heat (measured in these frames: the background's 99.9th percentile at
    // 4130-4260 counts, a person 4450-4920 from the search lines).
    s.thermal.environment.time_of_day_h = 23.0;
    let th = s.copilot.thermal.as_mut().expect("the shipped search");
    (th.normalization.lowest, th.normalization.highest) = (4000, 4400);
    s.sensors.mapping = None;
    s.copilot.sensors.retain(|x| *x != SensorId::Mapping);
    (s.copilot.mapping, s.copilot.classify, s.expect.map) = (None, None, None);
    // Straight into the search after the take-off.
    s.mission.waypoints.clear();
    s.run.duration_s = 360.0;
    let dir = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("rubble_search_night");
    let _ = std::fs::remove_dir_all(&dir);
    let mut opts = scenarios::runner::RunOptions::headless(dir);
    opts.plots = false;
    let d = scenarios::runner::run(&s, &opts).expect("flies");
    let checks = scenarios::eval::evaluate(&s, &d);
    for c in &checks {
        println!("{}: {} (required {})", c.name, c.measured, c.required);
    }
    let search: Vec<_> = checks.iter().filter(|c| c.name.starts_with("search.")).collect();
    assert_eq!(search.len(), 4, "{checks:?}");
    for c in &checks {
        assert!(c.passed, "{}: {} (required {})", c.name, c.measured, c.required);
    }
    let r = d.search.as_ref().expect("a search summary");
    // The thermal truth agrees with the scene: the one in the open is seen, the buried ones
    // never are.
    let seen: Vec<u64> = r.victims.iter().map(|v| v.frames_visible).collect();
    assert!(seen[0] >= 30 && seen[1] == 0 && seen[2] == 0, "{seen:?}");
    assert!(r.victims[0].track.is_some() && r.victims[0].error_m.is_some_and(|e| e <= 2.0), "{:?}", r.victims[0]);
    // The check can fail: a confirmed track given to a buried victim is a false report.
    let mut d = d;
    d.search.as_mut().expect("a search summary").victims[1].track = Some(9999);
    let failed = scenarios::eval::evaluate(&s, &d);
    let unseen = failed.iter().find(|c| c.name == "search.unseen_reported_max").expect("the check");
    assert!(!unseen.passed && unseen.measured.contains("[1]"), "{unseen:?}");
}
