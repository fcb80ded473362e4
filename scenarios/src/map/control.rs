//! Ground control points for the copilot's map (`[copilot.control_points]`, thesis 4.5):
//! the survey a rescue team makes on the ground and the marks an operator places in the
//! images, simulated from the world's truth.
//!
//! **Which points.** The scenario's ground marks' corners (the same points that serve as
//! checkpoints, [`super::checkpoints_of`]) that some image saw: `count` of them, spread
//! over the map (the first the farthest from their centre, each next the farthest from
//! those chosen). The rest stay checkpoints, so the check is independent of the control.
//!
//! **The survey**: each point's true position with a Gaussian error of `survey_sigma_m` a
//! horizontal coordinate (an RTK rover's 2 cm by default; its height is the ground's, which
//! the 2D map does not use).
//!
//! **The marks**: the operator marks each point in the `marks_per_point` images whose true
//! view has it nearest the image centre (at least 10 px inside the border), at the pixel
//! the true pose and the lens put it, with a Gaussian error of `mark_sigma_px` a
//! coordinate (a careful click on a sharp corner: 1 px).
//!
//! One seed gives the same survey and marks (`stream_seed(seed, "control_points")`).

use super::{CameraPose, Mapper};
use copilot::mapping::ControlPoint;
use msgs::geo::LocalFrame;
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use serde::Deserialize;
use std::collections::BTreeMap;

/// `[copilot.control_points]`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControlSpec {
    /// How many of the ground marks' corners are control points.
    pub count: usize,
    /// The survey's error, m (one sigma, each horizontal coordinate).
    pub survey_sigma_m: f64,
    /// The operator's marking error, px (one sigma, each coordinate).
    pub mark_sigma_px: f64,
    /// Images each point is marked in.
    pub marks_per_point: usize,
}

impl Default for ControlSpec {
    fn default() -> ControlSpec {
        ControlSpec { count: 4, survey_sigma_m: 0.02, mark_sigma_px: 1.0, marks_per_point: 5 }
    }
}

impl ControlSpec {
    /// What is wrong with it, if anything.
    pub fn problem(&self) -> Option<String> {
        if !(1..=100).contains(&self.count) {
            return Some(format!("count must be 1..=100 (got {})", self.count));
        }
        if !(1..=50).contains(&self.marks_per_point) {
            return Some(format!("marks_per_point must be 1..=50 (got {})", self.marks_per_point));
        }
        if !(0.0..=10.0).contains(&self.survey_sigma_m) || !(0.0..=20.0).contains(&self.mark_sigma_px) {
            return Some("survey_sigma_m must be 0..=10 m and mark_sigma_px 0..=20 px".into());
        }
        None
    }
}

/// A candidate mark: its distance from the image centre (px), the exposure, the pixel.
type Mark = (f64, msgs::SimTime, [f64; 2]);

/// Pixels from the border a mark must be.
const MARK_MARGIN_PX: f64 = 10.0;

/// The control points of a run: the chosen corners' indices in
/// [`super::checkpoints_of`]'s order, and the points with their survey and marks.
pub fn control_points(
    s: &crate::schema::Scenario,
    spec: &ControlSpec,
    world: &LocalFrame,
    truth: &BTreeMap<u64, CameraPose>,
    mapper: &Mapper,
    seed: u64,
) -> (Vec<usize>, Vec<ControlPoint>) {
    let cam = mapper.camera();
    let k = &cam.pinhole;
    let corners = super::checkpoints_of(s);
    let mut seen: Vec<(usize, Vec<Mark>)> = Vec::new();
    for (i, x) in corners.iter().enumerate() {
        let mut marks = Vec::new();
        for shot in mapper.shots() {
            let Some(t) = truth.get(&shot.time.0) else { continue };
            let Some(px) = cam.distortion.project(k, &(t.camera_from_ned * (x - t.position_ned_m)), 0.1) else {
                continue;
            };
            let (w, h) = (f64::from(k.width_px) - 1.0, f64::from(k.height_px) - 1.0);
            if px[0].min(px[1]).min(w - px[0]).min(h - px[1]) < MARK_MARGIN_PX {
                continue;
            }
            marks.push(((px[0] - k.cx_px).hypot(px[1] - k.cy_px), shot.time, px));
        }
        if !marks.is_empty() {
            marks.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            marks.truncate(spec.marks_per_point);
            seen.push((i, marks));
        }
    }
    let chosen = spread(&seen.iter().map(|(i, _)| corners[*i]).collect::<Vec<_>>(), spec.count);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(msgs::seed::stream_seed(seed, "control_points"));
    let survey = Normal::new(0.0, spec.survey_sigma_m.max(1e-12)).ok();
    let click = Normal::new(0.0, spec.mark_sigma_px.max(1e-12)).ok();
    let mut draw = |d: Option<Normal<f64>>| d.map_or(0.0, |d| d.sample(&mut rng));
    let mut indices = Vec::new();
    let mut points = Vec::new();
    for c in chosen {
        let (i, marks) = &seen[c];
        let x = corners[*i];
        let surveyed = Vector3::new(x.x + draw(survey), x.y + draw(survey), x.z);
        let marks = marks.iter().map(|(_, t, px)| (*t, [px[0] + draw(click), px[1] + draw(click)])).collect();
        let name = format!("corner {i} ({:.1} N, {:.1} E)", x.x, x.y);
        points.push(ControlPoint { name, position: world.lla_from_ned(&surveyed), marks });
        indices.push(*i);
    }
    (indices, points)
}

/// `count` of `points` spread out: the one farthest from their centre, then each the
/// farthest from those chosen (ties: the first); their indices.
fn spread(points: &[Vector3<f64>], count: usize) -> Vec<usize> {
    if points.is_empty() {
        return Vec::new();
    }
    let centre = points.iter().sum::<Vector3<f64>>() / points.len() as f64;
    let horizontal = |a: &Vector3<f64>, b: &Vector3<f64>| (a.x - b.x).hypot(a.y - b.y);
    let farthest = |score: &dyn Fn(&Vector3<f64>) -> f64, taken: &[usize]| {
        (0..points.len())
            .filter(|i| !taken.contains(i))
            .fold(None, |best: Option<(usize, f64)>, i| {
                let d = score(&points[i]);
                if best.is_none_or(|b| d > b.1) { Some((i, d)) } else { best }
            })
            .map(|b| b.0)
    };
    let mut chosen: Vec<usize> = farthest(&|p| horizontal(p, &centre), &[]).into_iter().collect();
    while chosen.len() < count.min(points.len()) {
        let taken = chosen.clone();
        let score = |p: &Vector3<f64>| taken.iter().map(|&c| horizontal(p, &points[c])).fold(f64::INFINITY, f64::min);
        match farthest(&score, &taken) {
            Some(i) => chosen.push(i),
            None => break,
        }
    }
    chosen
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spread_takes_the_outer_corners_first() {
        // A 10 x 10 grid of points: the first is a corner of it, the next the opposite one,
        // then the other two corners.
        let pts: Vec<Vector3<f64>> =
            (0..100).map(|i| Vector3::new(f64::from(i / 10), f64::from(i % 10), 0.0)).collect();
        let c = spread(&pts, 4);
        let mut corners: Vec<(f64, f64)> = c.iter().map(|&i| (pts[i].x, pts[i].y)).collect();
        corners.sort_by(|a, b| a.partial_cmp(b).expect("finite"));
        assert_eq!(corners, vec![(0.0, 0.0), (0.0, 9.0), (9.0, 0.0), (9.0, 9.0)]);
        assert_eq!(spread(&pts[..2], 5).len(), 2);
        assert!(spread(&[], 3).is_empty());
    }
}
