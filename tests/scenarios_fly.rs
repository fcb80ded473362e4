//! The shipped scenarios fly and meet their expectations (issue 2's acceptance tests).

use sartwin_tests::fly;

fn assert_all_pass(checks: &[scenarios::eval::Check]) {
    assert!(!checks.is_empty(), "scenario has expectations");
    for c in checks {
        assert!(
            c.passed,
            "{}: measured {}, required {}",
            c.name, c.measured, c.required
        );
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
    assert!(
        d.events
            .iter()
            .any(|e| e.1.contains("Failsafe: companion link lost")),
        "{:?}",
        d.events
    );
    let fs_at = d
        .events
        .iter()
        .find(|e| e.1.contains("Failsafe"))
        .map(|e| e.0)
        .unwrap_or(0.0);
    assert!(
        (29.0..33.0).contains(&fs_at),
        "failsafe 5 s after the 25 s loss, got {fs_at}"
    );
}
