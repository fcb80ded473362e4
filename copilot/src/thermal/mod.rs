//! Victim search in the thermal stream (thesis 5.1): normalization and false colouring
//! ([`normalize`], the `thermal_proc` node), the hot-spot detector ([`detect`] with
//! [`label`]), the image-space tracker ([`track`]), direct georeferencing ([`georef`]) and
//! the position-space tracker ([`world`]).
//!
//! [`VictimSearch`] chains them for one camera, frame after frame: normalize, detect (only
//! above the minimum altitude), track in the image, georeference the confirmed image
//! tracks seen in this frame with the pose at the frame's time, and fuse the points into the
//! victims' tracks. Frames taken while the shutter is closed for a flat-field correction
//! are frozen copies and are skipped (counting them would confirm a blob twice).
//!
//! The parameters keep the thesis's names ([`SearchParams`]); every one can be changed
//! between frames.

pub mod detect;
pub mod georef;
pub mod label;
pub mod normalize;
pub mod track;
pub mod world;

pub use detect::{Blob, Detector, DetectorParams, StageTimes};
pub use georef::{CameraModel, GeorefParams, GroundFix, Pose, georeference};
pub use normalize::{ColorMap, Normalization, NormalizationMode, Scaling, normalize};
pub use track::{ImageTrack, ImageTracker, ImageTrackerParams};
pub use world::{Victim, WorldTracker, WorldTrackerParams};

use msgs::SimTime;
use msgs::sensors::ThermalFrame;
use serde::{Deserialize, Serialize};

/// Every parameter of the victim search.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SearchParams {
    /// Eq. 5.1-5.5.
    pub normalization: Normalization,
    /// 5.1.3.
    pub detector: DetectorParams,
    /// 5.1.4, image space.
    pub image_tracker: ImageTrackerParams,
    /// 5.1.4, georeferencing.
    pub georef: GeorefParams,
    /// 5.1.4, position space.
    pub world_tracker: WorldTrackerParams,
}

impl SearchParams {
    /// What is wrong with the parameters, naming the section, if anything.
    pub fn problem(&self) -> Option<String> {
        let sections = [
            ("normalization", self.normalization.problem()),
            ("detector", self.detector.problem()),
            ("image_tracker", self.image_tracker.problem()),
            ("georef", self.georef.problem()),
            ("world_tracker", self.world_tracker.problem()),
        ];
        sections.into_iter().find_map(|(name, p)| p.map(|p| format!("{name}: {p}")))
    }
}

/// What one frame gave.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameResult {
    /// The frame's time.
    pub time: SimTime,
    /// The normalized image (mono8).
    pub mono8: Vec<u8>,
    /// Eq. 5.1's scale for it.
    pub scaling: Scaling,
    /// Blobs detected (empty when gated off).
    pub blobs: Vec<Blob>,
    /// The live image tracks after this frame.
    pub tracks: Vec<ImageTrack>,
    /// Confirmed image tracks seen in this frame, georeferenced: (image track, point, victim).
    pub fixes: Vec<(u64, GroundFix, u64)>,
    /// The detector was off: below the minimum altitude, or no pose.
    pub gated: bool,
}

/// The highest count inside `bbox` (x, y, width, height) of a `w`-wide image.
fn box_peak(counts: &[u16], w: usize, bbox: [u32; 4]) -> u16 {
    let [x, y, bw, bh] = bbox.map(|v| v as usize);
    (y..y + bh)
        .filter_map(|row| counts.get(row * w + x..(row * w + x + bw).min((row + 1) * w)))
        .flat_map(|r| r.iter().copied())
        .max()
        .unwrap_or(0)
}

/// The victim search for one thermal camera.
pub struct VictimSearch {
    /// Its parameters (change them between frames).
    pub params: SearchParams,
    camera: CameraModel,
    detector: Detector,
    image_tracker: ImageTracker,
    world_tracker: WorldTracker,
}

impl VictimSearch {
    /// A search on `camera` with `params`.
    pub fn new(camera: CameraModel, params: SearchParams) -> VictimSearch {
        VictimSearch {
            params,
            camera,
            detector: Detector::default(),
            image_tracker: ImageTracker::default(),
            world_tracker: WorldTracker::default(),
        }
    }

    /// One frame, with the pose at its time (`None`: none yet) and the height of the plane
    /// victims lie on (the take-off point's for flat ground, the sea's): `None` when the frame
    /// was frozen by a flat-field correction or is not the camera's size.
    pub fn process(&mut self, frame: &ThermalFrame, pose: Option<&Pose>, plane_alt_m: f64) -> Option<FrameResult> {
        let (w, h) = (frame.width as usize, frame.height as usize);
        if frame.ffc_in_progress || w * h != frame.counts.len() || w == 0 {
            return None;
        }
        let mut mono8 = Vec::new();
        let scaling = normalize(&frame.counts, &self.params.normalization, &mut mono8);
        let p = self.params;
        let gated = pose.is_none_or(|q| q.position.alt_m - plane_alt_m < p.detector.minimum_altitude_m);
        let blobs = if gated { Vec::new() } else { self.detector.detect(&mono8, w, &p.detector) };
        let tracks = self.image_tracker.update(frame.time, &blobs, &p.image_tracker).to_vec();
        let mut fixes = Vec::new();
        if let Some(pose) = pose.filter(|_| !gated) {
            let mut points = Vec::new();
            for t in tracks.iter().filter(|t| t.confirmed && t.missed == 0) {
                if let Some(f) = georeference(t.blob.centroid_px, pose, &self.camera, plane_alt_m, &p.georef) {
                    let peak_counts = box_peak(&frame.counts, w, t.blob.bbox);
                    points.push((t.id, GroundFix { time: frame.time, peak_counts, ..f }));
                }
            }
            let ground: Vec<GroundFix> = points.iter().map(|(_, f)| *f).collect();
            let owners = self.world_tracker.update(frame.time, &ground, &p.world_tracker);
            fixes = points.into_iter().zip(owners).map(|((id, f), v)| (id, f, v)).collect();
        }
        Some(FrameResult { time: frame.time, mono8, scaling, blobs, tracks, fixes, gated })
    }

    /// The victims' tracks as reports.
    pub fn victims(&self) -> Vec<Victim> {
        self.world_tracker.victims(&self.params.world_tracker)
    }

    /// The camera it georeferences with.
    pub fn camera(&self) -> &CameraModel {
        &self.camera
    }

    /// The detector (for its intermediate images).
    pub fn detector(&self) -> &Detector {
        &self.detector
    }
}

#[cfg(test)]
mod tests {
    use super::box_peak;

    #[test]
    fn a_blobs_peak_is_the_hottest_count_in_its_box_clipped_to_the_image() {
        let (w, h) = (8usize, 4usize);
        let mut counts = vec![4000u16; w * h];
        counts[2 * w + 5] = 4800;
        counts[3 * w + 7] = 5000;
        assert_eq!(box_peak(&counts, w, [4, 1, 3, 2]), 4800);
        assert_eq!(box_peak(&counts, w, [0, 0, 4, 4]), 4000);
        assert_eq!(box_peak(&counts, w, [6, 2, 10, 10]), 5000, "clipped at the image's edges");
        assert_eq!(box_peak(&counts, w, [20, 20, 2, 2]), 0, "outside: nothing");
    }
}
