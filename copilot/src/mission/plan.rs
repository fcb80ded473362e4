//! Search planning (thesis 6.1: "Given an initial approximate location and time of the
//! disaster, the estimated area to cover is guessed. The first intervention was a scanning
//! mission"): boustrophedon lines over a polygon, or over a circle around a last known
//! position, spaced by the thermal camera's footprint at the search height less an overlap.
//!
//! The footprint is measured, not assumed nadir: every pixel's ray in level flight (the
//! camera's mount as calibrated; the thesis's Tau2 looks 30 deg below the nose) meets the
//! plane victims lie on, and the swath is the width across the track of the points no
//! farther than `reliable_range_m` from the camera (and steeper than the georeferencer's
//! minimum depression). Decision: the reliable range defaults to 45 m, the thesis's "the
//! detection is not reliable above 45 m" read as a distance: at the search heights (20-25 m)
//! a forward-looking camera sees far beyond it, and a person farther away is a few pixels.
//! The vehicle flies each line facing along it (the autopilot's default in AUTO), so the
//! camera's footprint is centred on the line.
//!
//! Positions are north/east metres in the caller's local frame (a scenario's world frame, a
//! GCS's home frame); the caller turns them into latitude and longitude.

use super::super::thermal::CameraModel;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// The most lawnmower lines [`lawnmower`] generates (the validator allows far fewer).
pub const MAX_LAWNMOWER_LINES: usize = 10_000;

/// Lawnmower lines over a polygon: lines at `angle_deg`, `spacing_m` apart, alternating
/// direction, each clipped to the polygon. An error, before anything is generated, for a
/// spacing or polygon that is not finite or would give more than [`MAX_LAWNMOWER_LINES`].
pub fn lawnmower(polygon: &[[f64; 2]], spacing_m: f64, angle_deg: f64) -> Result<Vec<[f64; 2]>, String> {
    let a = angle_deg.to_radians();
    let (u, v) = ((a.cos(), a.sin()), (-a.sin(), a.cos()));
    let proj = |p: &[f64; 2], d: (f64, f64)| p[0] * d.0 + p[1] * d.1;
    let vmin = polygon.iter().map(|p| proj(p, v)).fold(f64::MAX, f64::min);
    let vmax = polygon.iter().map(|p| proj(p, v)).fold(f64::MIN, f64::max);
    let lines = (vmax - vmin) / spacing_m;
    if !(spacing_m > 0.0 && lines.is_finite() && lines < MAX_LAWNMOWER_LINES as f64) {
        return Err(format!(
            "a lawnmower {} m wide at {spacing_m} m spacing: at most {MAX_LAWNMOWER_LINES} lines",
            vmax - vmin
        ));
    }
    let mut out = Vec::new();
    let mut k = 0;
    // Line `i` at `vmin + (i + 1/2) spacing`: counted, not accumulated, so it ends.
    for c in (0..=lines as usize).map(|i| vmin + (i as f64 + 0.5) * spacing_m).take_while(|&c| c <= vmax) {
        // Intersections of the line {x: proj(x, v) = c} with the polygon's edges.
        let mut ts = Vec::new();
        for i in 0..polygon.len() {
            let (p, q) = (polygon[i], polygon[(i + 1) % polygon.len()]);
            let (pv, qv) = (proj(&p, v), proj(&q, v));
            if (pv - c) * (qv - c) <= 0.0 && (pv - qv).abs() > 1e-12 {
                let t = (c - pv) / (qv - pv);
                let x = [p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])];
                ts.push(proj(&x, u));
            }
        }
        if ts.len() >= 2 {
            ts.sort_by(|a, b| a.total_cmp(b));
            let (s0, s1) = (ts[0], ts[ts.len() - 1]);
            let pt = |s: f64| [s * u.0 + c * v.0, s * u.1 + c * v.1];
            if k % 2 == 0 {
                out.push(pt(s0));
                out.push(pt(s1));
            } else {
                out.push(pt(s1));
                out.push(pt(s0));
            }
            k += 1;
        }
    }
    Ok(out)
}

/// The area to search.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged, deny_unknown_fields)]
pub enum SearchArea {
    /// A circle around a last known position.
    Circle {
        /// Its centre, north/east m.
        center_ne_m: [f64; 2],
        /// Its radius, m.
        radius_m: f64,
    },
    /// A polygon.
    Polygon {
        /// Its vertices, north/east m, in order.
        polygon_ne_m: Vec<[f64; 2]>,
    },
}

impl SearchArea {
    /// The polygon the lines cover: a circle becomes the 36-gon around it (its edges
    /// touching the circle, so that it covers all of it).
    pub fn polygon(&self) -> Vec<[f64; 2]> {
        match self {
            SearchArea::Polygon { polygon_ne_m } => polygon_ne_m.clone(),
            SearchArea::Circle { center_ne_m: [n, e], radius_m } => {
                let k = 36;
                let r = radius_m / (std::f64::consts::PI / k as f64).cos();
                (0..k)
                    .map(|i| {
                        let a = 2.0 * std::f64::consts::PI * i as f64 / k as f64;
                        [n + r * a.cos(), e + r * a.sin()]
                    })
                    .collect()
            }
        }
    }
}

/// The search pattern's parameters (`[copilot.search_plan]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SearchPlanParams {
    /// Where to search.
    pub area: SearchArea,
    /// Flight altitude above the take-off point, m (the thesis flew its searches at
    /// 20-25 m).
    #[serde(default = "default_alt")]
    pub alt_m: f64,
    /// Fraction of the swath that neighbouring lines share, 0..0.9.
    #[serde(default = "default_overlap")]
    pub overlap: f64,
    /// The farthest a victim counts as seen, m (see the module's docs).
    #[serde(default = "default_range")]
    pub reliable_range_m: f64,
    /// Direction of the lines, degrees clockwise from north.
    #[serde(default)]
    pub angle_deg: f64,
    /// Ground speed over the lines, m/s (0: the mission's). Decision: a search over clutter
    /// flies slower than a mapping pass, so a victim stays in view for more frames (the
    /// image tracker confirms after `minimum_object_lifetime` of them) and the camera's
    /// motion blur stays under a pixel.
    #[serde(default)]
    pub speed_mps: f64,
}

fn default_alt() -> f64 {
    22.0
}
fn default_overlap() -> f64 {
    0.2
}
fn default_range() -> f64 {
    45.0
}

impl SearchPlanParams {
    /// What is wrong with the parameters, if anything.
    pub fn problem(&self) -> Option<String> {
        let finite = |p: &[f64; 2]| p.iter().all(|x| x.is_finite() && x.abs() <= 100_000.0);
        match &self.area {
            SearchArea::Circle { center_ne_m, radius_m } => {
                if !finite(center_ne_m) {
                    return Some("area.center_ne_m must be finite, within 100 km".into());
                }
                if !(1.0..=10_000.0).contains(radius_m) {
                    return Some(format!("area.radius_m must be 1..10000 m (got {radius_m})"));
                }
            }
            SearchArea::Polygon { polygon_ne_m } => {
                if !(3..=1000).contains(&polygon_ne_m.len()) || !polygon_ne_m.iter().all(finite) {
                    return Some("area.polygon_ne_m must have 3..1000 finite vertices, within 100 km".into());
                }
            }
        }
        if !(2.0..=500.0).contains(&self.alt_m) {
            return Some(format!("alt_m must be 2..500 m (got {})", self.alt_m));
        }
        if !(0.0..=0.9).contains(&self.overlap) {
            return Some(format!("overlap must be 0..0.9 (got {})", self.overlap));
        }
        if !(1.0..=1000.0).contains(&self.reliable_range_m) {
            return Some(format!("reliable_range_m must be 1..1000 m (got {})", self.reliable_range_m));
        }
        if !self.angle_deg.is_finite() {
            return Some("angle_deg must be a number".into());
        }
        if !(0.0..=20.0).contains(&self.speed_mps) {
            return Some(format!("speed_mps must be 0..20 m/s (got {})", self.speed_mps));
        }
        None
    }
}

/// A planned search.
#[derive(Debug, Clone, PartialEq)]
pub struct SearchPlan {
    /// The camera's swath across the track, m.
    pub swath_m: f64,
    /// The lines' spacing, m: the area's width over the fewest lines at most the swath less
    /// the overlap apart.
    pub spacing_m: f64,
    /// The waypoints, north/east m, in flying order.
    pub points_ne_m: Vec<[f64; 2]>,
    /// The pattern's length, m (from its first point).
    pub length_m: f64,
    /// The height above the victims' plane it was planned for, m.
    pub height_m: f64,
}

/// The width across the track (m) of the plane `height_m` below the camera that `cam` sees
/// in level flight within `range_m` of the camera and steeper than `min_depression_deg`
/// below the horizon; `None` when it sees none of it (too high for the range).
pub fn swath_m(cam: &CameraModel, height_m: f64, range_m: f64, min_depression_deg: f64) -> Option<f64> {
    let (w, h) = (cam.pinhole.width_px as usize, cam.pinhole.height_px as usize);
    let min_sin = min_depression_deg.to_radians().sin();
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    let step = 4;
    for v in (0..h).step_by(step).chain([h - 1]) {
        for u in (0..w).step_by(step).chain([w - 1]) {
            let ray = cam.distortion.ray(&cam.pinhole, [u as f64, v as f64]);
            // Level, facing north: NED is body FRD.
            let dir: Vector3<f64> = (cam.body_from_camera * ray).normalize();
            if dir.z <= min_sin {
                continue;
            }
            let t = (height_m - cam.lever_arm_m.z) / dir.z;
            if t > 0.0 && t <= range_m {
                let east = cam.lever_arm_m.y + t * dir.y;
                (lo, hi) = (lo.min(east), hi.max(east));
            }
        }
    }
    (hi > lo).then_some(hi - lo)
}

/// Plans the search in `p` for `cam` flying `height_m` above the plane victims lie on
/// (`p.alt_m` plus how far the plane lies below the take-off point), with the
/// georeferencer's `min_depression_deg`. An error names what stops it.
pub fn plan_search(
    p: &SearchPlanParams,
    cam: &CameraModel,
    height_m: f64,
    min_depression_deg: f64,
) -> Result<SearchPlan, String> {
    if let Some(why) = p.problem() {
        return Err(why);
    }
    let swath_m = swath_m(cam, height_m, p.reliable_range_m, min_depression_deg).ok_or_else(|| {
        format!(
            "the camera sees nothing within reliable_range_m ({} m) from {height_m:.1} m above the plane: fly lower",
            p.reliable_range_m
        )
    })?;
    // As many lines as cover the area's width at most the swath less the overlap apart,
    // spread evenly over it (the outermost half a spacing inside the edges).
    let polygon = p.area.polygon();
    let (sin, cos) = p.angle_deg.to_radians().sin_cos();
    let across = polygon.iter().map(|v| -v[0] * sin + v[1] * cos);
    let (lo, hi) = across.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| (lo.min(x), hi.max(x)));
    let lines = ((hi - lo) / (swath_m * (1.0 - p.overlap))).ceil().max(1.0);
    let spacing_m = (hi - lo) / lines;
    let points_ne_m = lawnmower(&polygon, spacing_m, p.angle_deg)?;
    if points_ne_m.is_empty() {
        return Err("the area gives no line to fly".into());
    }
    let length_m = points_ne_m.windows(2).map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1])).sum();
    Ok(SearchPlan { swath_m, spacing_m, points_ne_m, length_m, height_m })
}

#[cfg(test)]
mod tests {
    use super::*;
    use msgs::camera::{Distortion, Pinhole};
    use std::f64::consts::PI;

    #[test]
    fn lawnmower_covers_a_square_with_alternating_lines() {
        let sq = [[0.0, 0.0], [40.0, 0.0], [40.0, 40.0], [0.0, 40.0]];
        let pts = lawnmower(&sq, 10.0, 0.0).expect("lines");
        assert_eq!(pts.len(), 8);
        // Lines run north-south (angle 0), at east = 5, 15, 25, 35, alternating.
        assert!((pts[0][1] - 5.0).abs() < 1e-9 && pts[0][0] < pts[1][0]);
        assert!((pts[2][1] - 15.0).abs() < 1e-9 && pts[2][0] > pts[3][0]);
    }

    /// The second wall behind the validator: no spacing or vertex makes an endless loop
    /// or an unbounded list (a vertex at 1e20 or inf once ran until memory ran out).
    #[test]
    fn a_lawnmower_that_would_not_end_is_an_error() {
        let sq = |x: f64| [[0.0, 0.0], [x, 0.0], [x, x], [0.0, x]];
        for (poly, spacing) in [(sq(1e20), 10.0), (sq(f64::INFINITY), 10.0), (sq(40.0), 1e-300), (sq(40.0), 0.0)] {
            let err = lawnmower(&poly, spacing, 0.0).expect_err("refused");
            assert!(err.contains("at most 10000 lines"), "{err}");
        }
        assert_eq!(lawnmower(&sq(40.0), f64::NAN, 0.0).map(|p| p.len()).ok(), None);
        assert_eq!(lawnmower(&sq(99_990.0), 10.0, 0.0).expect("9999 lines").len(), 2 * 9999);
    }

    /// The thesis's Tau2 (9 mm lens, 69 x 56 deg) 30 deg below the nose.
    fn tau2(pitch_down_deg: f64) -> CameraModel {
        let k = [[523.91, 0.0, 343.36], [0.0, 522.38, 262.27], [0.0, 0.0, 1.0]];
        CameraModel {
            pinhole: Pinhole::from_k(&k, 640, 512),
            distortion: Distortion::default(),
            lever_arm_m: Vector3::zeros(),
            body_from_camera: msgs::camera::body_from_camera(pitch_down_deg),
        }
    }

    /// Looking straight down from 20 m, the swath is the horizontal field of view's chord,
    /// h (w - 1) / f_x = 24.4 m (the range does not cut it); a camera looking 30 deg
    /// below the nose sees wider, as far as the range allows; too high for the range: none.
    #[test]
    fn the_swath_is_the_footprint_within_the_range() {
        let nadir = swath_m(&tau2(90.0), 20.0, 100.0, 10.0).expect("swath");
        let chord = 20.0 * 639.0 / 523.91;
        assert!((nadir - chord).abs() < 0.1, "{nadir} against {chord}");
        let forward = swath_m(&tau2(30.0), 22.0, 45.0, 10.0).expect("swath");
        assert!(forward > 1.5 * nadir && forward < 70.0, "{forward}");
        assert!(swath_m(&tau2(30.0), 22.0, 90.0, 10.0).expect("swath") > forward);
        assert_eq!(swath_m(&tau2(30.0), 50.0, 45.0, 10.0), None);
    }

    /// A circle of 60 m radius: the fewest lines no farther apart than the swath less the
    /// overlap that cover its width, evenly spaced, inside the circle's covering polygon.
    #[test]
    fn a_circle_is_covered_by_lines_at_the_swath_less_the_overlap() {
        let p = SearchPlanParams {
            area: SearchArea::Circle { center_ne_m: [10.0, -5.0], radius_m: 60.0 },
            alt_m: 22.0,
            overlap: 0.2,
            reliable_range_m: 45.0,
            angle_deg: 0.0,
            speed_mps: 0.0,
        };
        let plan = plan_search(&p, &tau2(30.0), 22.0, 10.0).expect("plan");
        assert!(plan.spacing_m <= 0.8 * plan.swath_m);
        let east: Vec<f64> = plan.points_ne_m.iter().step_by(2).map(|q| q[1]).collect();
        assert!(east.windows(2).all(|w| (w[1] - w[0] - plan.spacing_m).abs() < 1e-9));
        let (lines, width) = (east.len() as f64, 120.0 / (PI / 36.0).cos());
        assert!((lines * plan.spacing_m - width).abs() < 1e-6, "{lines} lines at {}", plan.spacing_m);
        assert!((lines - 1.0) * 0.8 * plan.swath_m < width, "one line fewer would do");
        assert!(plan.points_ne_m.iter().all(|q| (q[0] - 10.0).hypot(q[1] + 5.0) < 61.0));
        let too_high = SearchPlanParams { alt_m: 60.0, ..p.clone() };
        let err = plan_search(&too_high, &tau2(30.0), 60.0, 10.0).expect_err("refused");
        assert!(err.contains("fly lower"), "{err}");
        let bad = SearchPlanParams { overlap: 1.5, ..p.clone() };
        assert!(plan_search(&bad, &tau2(30.0), 22.0, 10.0).expect_err("refused").contains("overlap"));
        let too_fast = SearchPlanParams { speed_mps: 25.0, ..p };
        assert!(plan_search(&too_fast, &tau2(30.0), 22.0, 10.0).expect_err("refused").contains("speed_mps"));
    }
}
