//! A drifting body does not pass through a solid. Victims and distractors with a drift move
//! in a straight line (`position + drift * t`, [`sensors_sim::thermal::VictimSpec`]), and
//! nothing in the world stops them: a person carried by the current through a hull, or a
//! cyclist through a wall, would be rendered inside it (hidden, then reappearing on the far
//! side), which no real search meets. A scenario whose drifter's path, within the run,
//! comes within [`BODY_RADIUS_M`] of a box, a building or an extrusion that stands in its
//! way (its top more than a step above the body's position, its bottom below the body's
//! top) is refused, naming the drifter, the solid and when.
//!
//! The path is checked as the segment it is (exactly, edge by edge), so the check costs one
//! segment test per solid footprint edge, whatever the run's length.

use crate::schema::WorldSpec;
use msgs::planar::{in_polygon, to_polygon, to_segment};

/// A body's horizontal reach from its position, m: half a person's (or a bicycle's) width.
/// A floating person is 1.8 m long, but which way a body lies is not counted: the check
/// refuses only what certainly meets a solid.
pub const BODY_RADIUS_M: f64 = 0.5;
/// How far above its position a body reaches, m (a solid whose bottom is higher passes
/// over it: the bridge house on a deck, over a swimmer).
const BODY_ABOVE_M: f64 = 0.5;
/// The highest step a body goes over, m (a solid whose top is at most this far above the
/// body's position is what it rests or rides on: a road's surface, a kerb, a deck it walks).
const STEP_M: f64 = 0.3;

/// A solid's footprint (north, east corners, in order) and its vertical span, m up.
struct Solid {
    path: String,
    corners: Vec<[f64; 2]>,
    bottom_m: f64,
    top_m: f64,
}

/// The corners of a rectangle centred at `c`, `size` long along its own north and east
/// axes, turned `yaw_deg` clockwise from north.
fn rectangle(c: [f64; 2], size: [f64; 2], yaw_deg: f64) -> Vec<[f64; 2]> {
    let (s, k) = yaw_deg.to_radians().sin_cos();
    let (hn, he) = (size[0] / 2.0, size[1] / 2.0);
    [[hn, he], [-hn, he], [-hn, -he], [hn, -he]]
        .iter()
        .map(|[n, e]| [c[0] + n * k - e * s, c[1] + n * s + e * k])
        .collect()
}

fn solids(w: &WorldSpec) -> Vec<Solid> {
    let boxes = w.boxes.iter().enumerate().map(|(i, b)| Solid {
        path: format!("world.boxes[{i}]"),
        corners: rectangle([b.center_neu_m[0], b.center_neu_m[1]], [b.size_m[0], b.size_m[1]], b.yaw_deg),
        bottom_m: b.center_neu_m[2] - b.size_m[2] / 2.0,
        top_m: b.center_neu_m[2] + b.size_m[2] / 2.0,
    });
    let buildings = w.buildings.iter().enumerate().map(|(i, b)| Solid {
        path: format!("world.buildings[{i}]"),
        corners: rectangle(b.center_ne_m, b.size_m, b.yaw_deg),
        bottom_m: 0.0,
        top_m: b.height_m,
    });
    let extrusions = w.extrusions.iter().enumerate().map(|(i, x)| Solid {
        path: format!("world.extrusions[{i}]"),
        corners: x.footprint_ne_m.clone(),
        bottom_m: x.base_m,
        top_m: x.height_m,
    });
    boxes.chain(buildings).chain(extrusions).collect()
}

fn cross(o: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
}

/// Where along `p`-`q` (0..1) it crosses the segment `a`-`b`, if it does.
fn crossing(p: [f64; 2], q: [f64; 2], a: [f64; 2], b: [f64; 2]) -> Option<f64> {
    let (d1, d2) = (cross(a, b, p), cross(a, b, q));
    let (d3, d4) = (cross(p, q, a), cross(p, q, b));
    ((d1 > 0.0) != (d2 > 0.0) && (d3 > 0.0) != (d4 > 0.0)).then(|| d1 / (d1 - d2))
}

/// The earliest fraction (0..1) of the path `p`-`q` at which a body on it is within `r`
/// of the polygon or inside it, if any: the path's first crossing of an edge, or the
/// nearest approach of an edge's end or of the path's ends to the other segment.
fn first_contact(p: [f64; 2], q: [f64; 2], poly: &[[f64; 2]], r: f64) -> Option<f64> {
    if in_polygon(p, poly) {
        return Some(0.0);
    }
    let mut first: Option<f64> = None;
    let mut note = |u: f64| first = Some(first.map_or(u, |f: f64| f.min(u)));
    for (i, a) in poly.iter().enumerate() {
        let (a, b) = (*a, poly[(i + 1) % poly.len()]);
        if let Some(u) = crossing(p, q, a, b) {
            note(u);
        }
        for corner in [a, b] {
            let (d, u) = to_segment(corner, p, q);
            if d < r {
                note(u);
            }
        }
        for (end, u) in [(p, 0.0), (q, 1.0)] {
            if to_segment(end, a, b).0 < r {
                note(u);
            }
        }
    }
    first
}

/// One drifter: its path in the scenario (`thermal.victims[3]`), where it starts (north,
/// east, up, m) and its drift (north, east, m/s).
pub struct Drifter {
    /// Its table's path.
    pub path: String,
    /// Its position at time 0, north, east, up, m.
    pub start_neu_m: [f64; 3],
    /// Its drift, north, east, m/s.
    pub drift_ne_mps: [f64; 2],
}

/// For each drifter that meets a solid within `duration_s`: its path and what is wrong.
pub fn problems(world: &WorldSpec, drifters: &[Drifter], duration_s: f64) -> Vec<(String, String)> {
    if !(duration_s.is_finite() && duration_s > 0.0) {
        return Vec::new();
    }
    let solids = solids(world);
    let mut out = Vec::new();
    for d in drifters.iter().filter(|d| d.drift_ne_mps != [0.0; 2] && d.start_neu_m.iter().all(|x| x.is_finite())) {
        let [n, e, u] = d.start_neu_m;
        let (p, q) = ([n, e], [n + d.drift_ne_mps[0] * duration_s, e + d.drift_ne_mps[1] * duration_s]);
        let reaches = |s: &&Solid| s.bottom_m < u + BODY_ABOVE_M && s.top_m > u + STEP_M;
        let hit = solids
            .iter()
            .filter(reaches)
            .filter_map(|s| first_contact(p, q, &s.corners, BODY_RADIUS_M).map(|f| (f, s)))
            .min_by(|a, b| a.0.total_cmp(&b.0));
        if let Some((f, s)) = hit {
            // When it first comes within reach, to a tenth of a second or a ten-thousandth
            // of the time to the contact found (a crossing or a nearest approach, at or
            // after that), whichever is coarser: a bounded search, whatever the file says.
            let along = |t: f64| [n + d.drift_ne_mps[0] * t, e + d.drift_ne_mps[1] * t];
            let contact_s = f * duration_s;
            let step_s = (contact_s / 10_000.0).max(0.1);
            let steps = (contact_s / step_s).ceil() as u64;
            let t = (0..=steps)
                .map(|k| k as f64 * step_s)
                .find(|t| to_polygon(along(*t), &s.corners) < BODY_RADIUS_M)
                .unwrap_or(contact_s);
            let at = along(t);
            out.push((
                format!("{}.drift_ne_mps", d.path),
                format!(
                    "drifts into {} at {:.0} s (near {:.1} N, {:.1} E m): a body cannot pass through a solid; \
                     change its position_neu_m or drift_ne_mps (or shorten run.duration_s)",
                    s.path, t, at[0], at[1]
                ),
            ));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hull() -> WorldSpec {
        let mut w: WorldSpec =
            toml::from_str("origin = { lat_deg = 42.0, lon_deg = 3.0, alt_m = 0.0 }").expect("a world");
        w.extrusions.push(sim::Extrusion {
            footprint_ne_m: vec![[-20.0, -4.0], [12.0, -4.0], [20.0, 0.0], [12.0, 4.0], [-20.0, 4.0]],
            base_m: 0.0,
            height_m: 3.0,
            material: "steel".into(),
        });
        w.boxes.push(sim::Block {
            center_neu_m: [-14.0, 0.0, 5.5],
            size_m: [6.0, 7.0, 5.0],
            yaw_deg: 0.0,
            material: "steel".into(),
        });
        w
    }

    fn drifter(start: [f64; 3], drift: [f64; 2]) -> Drifter {
        Drifter { path: "thermal.victims[0]".into(), start_neu_m: start, drift_ne_mps: drift }
    }

    /// A swimmer carried east onto the hull is refused, with when; one carried past the bow,
    /// one that stops short of it within the run, and one at rest beside it are not.
    #[test]
    fn a_drifter_meets_the_hull_only_where_its_path_does() {
        let w = hull();
        let found = problems(&w, &[drifter([2.0, -18.0, 0.0], [0.15, 0.35])], 360.0);
        assert_eq!(found.len(), 1, "{found:?}");
        assert_eq!(found[0].0, "thermal.victims[0].drift_ne_mps");
        // It comes within reach of the side (east -4.5) after 13.5 / 0.35 = 38.6 s.
        assert!(found[0].1.contains("world.extrusions[0] at 39 s"), "{}", found[0].1);
        let clear = [
            drifter([24.0, -22.0, 0.0], [0.15, 0.35]),
            drifter([2.0, -18.0, 0.0], [0.0, 0.035]),
            drifter([2.0, -6.0, 0.0], [0.0, 0.0]),
        ];
        assert!(problems(&w, &clear, 360.0).is_empty(), "{:?}", problems(&w, &clear, 360.0));
    }

    /// The bridge house on the deck is above a swimmer (only the hull stops one), but a
    /// body at deck height walking into it is stopped, and walks over the deck; a road's
    /// surface does not stop a cyclist on it; the rectangle turns with its yaw.
    #[test]
    fn only_solids_at_the_bodys_height_stop_it() {
        let mut w = hull();
        w.extrusions.clear();
        assert!(problems(&w, &[drifter([-14.0, -20.0, 0.0], [0.0, 0.5])], 100.0).is_empty());
        let walker = problems(&w, &[drifter([-14.0, -20.0, 3.0], [0.0, 0.5])], 100.0);
        assert!(walker[0].1.contains("world.boxes[0] at 32 s"), "{walker:?}");
        let deck = hull();
        assert!(problems(&deck, &[drifter([5.0, -3.0, 3.0], [0.0, 0.5])], 10.0).is_empty(), "over the deck");
        let mut road = hull();
        road.extrusions.clear();
        road.boxes[0].center_neu_m = [0.0, 0.0, 0.02];
        road.boxes[0].size_m = [240.0, 12.0, 0.04];
        assert!(problems(&road, &[drifter([-60.0, 2.5, 0.04], [3.0, 0.0])], 60.0).is_empty(), "along the road");
        // The 6 m x 7 m house, at the water: a swimmer going east 3.8 m north of its centre
        // passes 0.8 m from it (3 m half-length along north), but meets it turned 90 deg
        // (3.5 m half-length along north: 0.3 m, within reach).
        w.boxes[0].center_neu_m[2] = 0.0;
        let mut past = |yaw: f64| {
            w.boxes[0].yaw_deg = yaw;
            problems(&w, &[drifter([-14.0 + 3.8, -20.0, 0.0], [0.0, 0.5])], 100.0).len()
        };
        assert_eq!(past(0.0), 0, "0.8 m past the 3 m half-length: clear");
        assert_eq!(past(90.0), 1, "turned, the half-length along north is 3.5 m");
    }
}
