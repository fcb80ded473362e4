//! Pass/fail evaluation of a run against the scenario's `[expect]` table.

use crate::schema::Scenario;
use crate::stats::RunData;
use serde::Serialize;

/// The most a landed vehicle may lean and count as upright, degrees.
pub const MAX_LANDED_TILT_DEG: f64 = 30.0;

/// One check's result.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Check {
    /// Which expectation.
    pub name: String,
    /// Passed.
    pub passed: bool,
    /// What was measured, in words with units.
    pub measured: String,
    /// What was required.
    pub required: String,
}

fn horiz(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// Evaluates every expectation present in the scenario.
pub fn evaluate(s: &Scenario, d: &RunData) -> Vec<Check> {
    let mut out = Vec::new();
    let e = &s.expect;
    if let Some(r) = e.landed_within_m_of_home {
        let dist = horiz(&d.final_p, &d.home);
        let landed = d.finished_at_s.is_some();
        // A vehicle that tipped over at touchdown has "landed" for its land detector.
        let upright = d.final_tilt_deg <= MAX_LANDED_TILT_DEG;
        out.push(Check {
            name: "landed_within_m_of_home".into(),
            passed: landed && upright && dist <= r,
            measured: match (landed, upright) {
                (true, true) => format!("landed {dist:.2} m from home"),
                (true, false) => format!("landed {dist:.2} m from home, tipped over ({:.0} deg)", d.final_tilt_deg),
                _ => format!("not landed and disarmed ({dist:.2} m from home)"),
            },
            required: format!("landed and disarmed within {r} m, upright (tilt under {MAX_LANDED_TILT_DEG} deg)"),
        });
    }
    if let Some(r) = e.waypoints_within_m {
        let worst = d.waypoints.iter().map(|w| w.1).fold(0.0, f64::max);
        let missed = d.waypoints.iter().filter(|w| w.1 > r).count();
        out.push(Check {
            name: "waypoints_within_m".into(),
            passed: !d.waypoints.is_empty() && missed == 0,
            measured: format!("{} waypoints, worst closest approach {worst:.2} m, {missed} missed", d.waypoints.len()),
            required: format!("every waypoint within {r} m"),
        });
    }
    if e.no_collision == Some(true) {
        out.push(Check {
            name: "no_collision".into(),
            passed: d.collisions == 0 && !d.ditched,
            measured: format!("{} collisions{}", d.collisions, if d.ditched { ", ditched in water" } else { "" }),
            required: "none".into(),
        });
    }
    if let Some(tmax) = e.finished_before_s {
        out.push(Check {
            name: "finished_before_s".into(),
            passed: d.finished_at_s.is_some_and(|f| f <= tmax),
            measured: d.finished_at_s.map_or("did not finish".into(), |f| format!("finished at {f:.1} s")),
            required: format!("landed and disarmed by {tmax} s"),
        });
    }
    if let Some(f) = &e.failsafe {
        out.push(Check {
            name: "failsafe".into(),
            passed: d.failsafes.contains(f),
            measured: if d.failsafes.is_empty() {
                "no failsafe".into()
            } else {
                d.failsafes.iter().map(|f| f.name()).collect::<Vec<_>>().join(", ")
            },
            required: format!("{f} failsafe triggered"),
        });
    }
    if let Some(h) = &e.hover {
        let window: Vec<_> = d.samples.iter().filter(|s| s.t_s >= h.from_s && s.t_s <= h.to_s).collect();
        let alt_err = window.iter().map(|s| (s.alt_m - h.alt_m).abs()).fold(0.0, f64::max);
        let pos_err = window.iter().map(|s| horiz(&s.p, &d.home)).fold(0.0, f64::max);
        out.push(Check {
            name: "hover_altitude".into(),
            passed: !window.is_empty() && alt_err <= h.alt_within_m,
            measured: format!("largest altitude error {alt_err:.3} m over {} samples", window.len()),
            required: format!("within {} m of {} m from {} to {} s", h.alt_within_m, h.alt_m, h.from_s, h.to_s),
        });
        out.push(Check {
            name: "hover_position".into(),
            passed: !window.is_empty() && pos_err <= h.pos_within_m,
            measured: format!("largest horizontal offset from home {pos_err:.3} m"),
            required: format!("within {} m", h.pos_within_m),
        });
    }
    if let Some(n) = &e.nav {
        nav_checks(n, d, &mut out);
    }
    out
}

/// The `[expect.nav]` checks.
fn nav_checks(n: &crate::schema::NavExpect, d: &RunData, out: &mut Vec<Check>) {
    let Some(s) = &d.nav else {
        out.push(Check {
            name: "nav".into(),
            passed: false,
            measured: "the copilot's navigation did not run (no [copilot.nav])".into(),
            required: "navigation estimates".into(),
        });
        return;
    };
    let aligned = s.estimates > 0;
    let mut at_most = |name: &str, value: f64, limit: Option<f64>, unit: &str| {
        if let Some(l) = limit {
            out.push(Check {
                name: format!("nav.{name}"),
                passed: aligned && value <= l,
                measured: format!("{value:.3} {unit} over {} estimates", s.estimates),
                required: format!("at most {l} {unit}"),
            });
        }
    };
    at_most("horizontal_rmse_m", s.horizontal_rmse_m, n.horizontal_rmse_m, "m");
    at_most("vertical_rmse_m", s.vertical_rmse_m, n.vertical_rmse_m, "m");
    at_most("max_horizontal_error_m", s.max_horizontal_error_m, n.max_horizontal_error_m, "m");
    at_most("roll_pitch_rmse_deg", s.roll_pitch_rmse_deg, n.roll_pitch_rmse_deg, "deg");
    at_most("yaw_rmse_deg", s.yaw_rmse_deg, n.yaw_rmse_deg, "deg");
    at_most("mean_nees_pos_max", s.mean_nees_pos, n.mean_nees_pos_max, "");
    at_most("longest_gap_s", s.longest_gap_s, n.longest_gap_s, "s");
    if let Some(r) = n.horizontal_rmse_vs_receiver_max {
        let ratio = s.receiver_horizontal_rmse_m.map(|rx| s.horizontal_rmse_m / rx.max(1e-9));
        out.push(Check {
            name: "nav.horizontal_rmse_vs_receiver_max".into(),
            passed: aligned && ratio.is_some_and(|q| q <= r),
            measured: ratio.map_or("no receiver fixes".into(), |q| format!("{q:.2} of the receiver's")),
            required: format!("at most {r} of the receiver's horizontal RMSE"),
        });
    }
    if let Some(m) = n.inside_3_sigma_min {
        out.push(Check {
            name: "nav.inside_3_sigma_min".into(),
            passed: aligned && s.inside_3_sigma >= m,
            measured: format!("{:.3} of the estimates", s.inside_3_sigma),
            required: format!("at least {m}"),
        });
    }
}
