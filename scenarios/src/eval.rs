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
    if let Some(x) = &e.search {
        search_checks(x, d, &mut out);
    }
    if let Some(x) = &e.map {
        map_checks(x, d, &mut out);
    }
    out
}

/// The `[expect.map]` checks.
fn map_checks(x: &crate::schema::MapExpect, d: &RunData, out: &mut Vec<Check>) {
    let Some(r) = d.map.as_ref().and_then(|m| m.report.as_ref()) else {
        let why = d.map.as_ref().and_then(|m| m.error.clone());
        out.push(Check {
            name: "map".into(),
            passed: false,
            measured: why.unwrap_or_else(|| "the copilot's mapping did not run (no [copilot.mapping])".into()),
            required: "a map".into(),
        });
        return;
    };
    let c = d.map.as_ref().and_then(|m| m.checkpoints.as_ref());
    let mut check = |name: &str, passed: bool, measured: String, required: String| {
        out.push(Check { name: format!("map.{name}"), passed, measured, required });
    };
    let none = || "no checkpoint in the map".to_string();
    if let Some(m) = x.checkpoint_median_max_m {
        let measured = c.map_or_else(none, |c| format!("{:.3} m over {} checkpoints", c.median_m, c.count));
        check("checkpoint_median_max_m", c.is_some_and(|c| c.median_m <= m), measured, format!("at most {m} m"));
    }
    if let Some(m) = x.checkpoint_p95_max_m {
        let measured = c.map_or_else(none, |c| format!("{:.3} m over {} checkpoints", c.p95_m, c.count));
        check("checkpoint_p95_max_m", c.is_some_and(|c| c.p95_m <= m), measured, format!("at most {m} m"));
    }
    if let Some(m) = x.checkpoints_min {
        let n = c.map_or(0, |c| c.count);
        check("checkpoints_min", n >= m as usize, format!("{n} checkpoints in the map"), format!("at least {m}"));
    }
    if let Some(m) = x.mapped_fraction_min {
        let f = r.mapped as f64 / r.images.max(1) as f64;
        check(
            "mapped_fraction_min",
            f >= m,
            format!("{} of {} images ({f:.3})", r.mapped, r.images),
            format!("at least {m}"),
        );
    }
    if let Some(m) = x.class_accuracy_min {
        let a = d.map.as_ref().and_then(|m| m.classes.as_ref());
        let why = d.map.as_ref().and_then(|m| m.classes_error.clone()).unwrap_or_else(|| "no classified map".into());
        let measured = a.map_or(why, |c| format!("{:.3} over {} pixels", c.accuracy, c.compared));
        check("class_accuracy_min", a.is_some_and(|c| c.accuracy >= m), measured, format!("at least {m}"));
    }
    if let Some(m) = x.reprojection_rmse_max_px {
        let a = r.adjust.as_ref().map(|a| a.rmse_after_px);
        let measured = a.map_or("no adjustment".into(), |v| format!("{v:.3} px"));
        check("reprojection_rmse_max_px", a.is_some_and(|v| v <= m), measured, format!("at most {m} px"));
    }
}

/// The `[expect.search]` checks.
fn search_checks(x: &crate::schema::SearchExpect, d: &RunData, out: &mut Vec<Check>) {
    let Some(s) = &d.search else {
        out.push(Check {
            name: "search".into(),
            passed: false,
            measured: "the copilot's victim search did not run (no [copilot.thermal])".into(),
            required: "victim tracks".into(),
        });
        return;
    };
    let confirmed = s.victims.iter().filter(|v| v.track.is_some()).count() as u32;
    let mut check = |name: &str, passed: bool, measured: String, required: String| {
        out.push(Check { name: format!("search.{name}"), passed, measured, required });
    };
    if let Some(m) = x.victims_confirmed_min {
        let missed: Vec<String> = s.victims.iter().filter(|v| v.track.is_none()).map(|v| v.index.to_string()).collect();
        let measured = format!("{confirmed} of {} confirmed (missed: [{}])", s.victims.len(), missed.join(", "));
        check("victims_confirmed_min", confirmed >= m, measured, format!("at least {m}"));
    }
    if let Some(m) = x.median_error_max_m {
        let measured =
            s.median_error_m.map_or("no victim confirmed".into(), |e| format!("{e:.2} m over {confirmed} victims"));
        check("median_error_max_m", s.median_error_m.is_some_and(|e| e <= m), measured, format!("at most {m} m"));
    }
    if let Some(m) = x.false_tracks_max {
        let measured = format!("{} false of {} confirmed tracks", s.false_tracks, s.confirmed_tracks);
        check("false_tracks_max", s.false_tracks <= m, measured, format!("at most {m}"));
    }
    if let Some(m) = x.unseen_reported_max {
        let unseen: Vec<&crate::victims::VictimOutcome> = s.victims.iter().filter(|v| v.frames_visible == 0).collect();
        let reported: Vec<String> = unseen.iter().filter(|v| v.track.is_some()).map(|v| v.index.to_string()).collect();
        let measured =
            format!("{} of {} unseen victims reported: [{}]", reported.len(), unseen.len(), reported.join(", "));
        check("unseen_reported_max", reported.len() as u32 <= m, measured, format!("at most {m}"));
    }
    if let Some(m) = x.drift_error_max_mps {
        let worst = s
            .victims
            .iter()
            .filter_map(|v| v.drift_error_mps)
            .fold(None, |a: Option<f64>, b| Some(a.map_or(b, |a| a.max(b))));
        let measured = worst.map_or("no victim confirmed".into(), |w| format!("worst {w:.3} m/s"));
        check("drift_error_max_mps", worst.is_some_and(|w| w <= m), measured, format!("at most {m} m/s"));
    }
    if let Some(m) = x.first_confirmed_before_s {
        let measured = s.first_confirmed_s.map_or("none confirmed".into(), |t| format!("{t:.1} s"));
        check("first_confirmed_before_s", s.first_confirmed_s.is_some_and(|t| t <= m), measured, format!("by {m} s"));
    }
    if let Some(m) = x.lifejacket_within_m {
        let d = s.lifejacket.as_ref().and_then(|l| l.distance_m.filter(|_| l.in_water).map(|d| (d, l.victim)));
        let measured = match (&s.lifejacket, d) {
            (None, _) => "no lifejacket dropped".into(),
            (Some(_), None) => "the lifejacket did not land in the water".into(),
            (Some(l), Some((d, v))) => {
                let nearer = l.distractor.zip(l.distractor_distance_m);
                let false_track = nearer.map_or(String::new(), |(i, dd)| format!(", {dd:.2} m from distractor {i}"));
                format!("{d:.2} m from victim {}{false_track}", v.unwrap_or(0))
            }
        };
        check("lifejacket_within_m", d.is_some_and(|(d, _)| d <= m), measured, format!("in the water within {m} m"));
    }
    if let Some(m) = x.lifejacket_on_target_m {
        let l = s.lifejacket.as_ref().filter(|l| l.in_water);
        let d = l.and_then(|l| match (l.distance_m, l.distractor_distance_m) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        });
        let measured = d.map_or("no lifejacket in the water".into(), |d| format!("{d:.2} m from the nearest object"));
        check(
            "lifejacket_on_target_m",
            d.is_some_and(|d| d <= m),
            measured,
            format!("within {m} m of a victim or distractor"),
        );
    }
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
    if let Some(l) = n.height_above_surface_rmse_m {
        let rmse = s.height_above_surface_rmse_m;
        out.push(Check {
            name: "nav.height_above_surface_rmse_m".into(),
            passed: aligned && rmse.is_some_and(|r| r <= l),
            measured: rmse.map_or("no height above the surface (is the down laser wired?)".into(), |r| {
                format!("{r:.3} m over {} estimates", s.height_above_surface_estimates)
            }),
            required: format!("at most {l} m"),
        });
    }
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
