//! A thermal map (beyond the thesis's mapping, after its Fig. 63: the school at night): the
//! same pipeline on the thermal camera's frames.
//!
//! **Which frames.** The thermal camera runs at the victim search's rate (10 Hz); the map
//! keeps a frame each time the viewpoint has moved `1 - forward_overlap` of the along-track
//! footprint (at the camera's height over the take-off plane, along its mount's axis), as a
//! survey camera's distance trigger would, from [`MIN_HEIGHT_M`] over the plane (not on the
//! ground before take-off), and skips the frames frozen by a flat-field correction.
//!
//! **Grey scale.** Every kept frame goes through one fixed window (Eq. 5.2-5.3), so that the
//! same ground has the same grey in every frame (the search's adaptive window moves with
//! each frame's content and would give seams and unmatched features): `lowest` and `highest`
//! when given, else from the first kept frame: its lowest count less half its span to its
//! highest plus twice the span (at least 100 counts of span; warm things, roofs and roads at
//! night, are above the ground the first frame mostly sees). Warmer surfaces saturate
//! white; the ground stays in range. The features are found through a narrower fixed
//! window, the first kept frame's own lowest to highest count (at least 100 counts): the
//! map's window leaves grass a few grey levels of texture, under the feature detector's
//! threshold, and a window that moved with each frame (the search's adaptive one) stretches
//! each frame's own noise into features that match nothing.
//!
//! At night a thermal map shows what the visible one cannot (warm roads, roofs, people);
//! by day over uniform grass a thermal frame may have too little texture to match, and the
//! mapper then says which frames it could not place, as over water.

use super::MapParams;
use crate::thermal::normalize::{Normalization, normalize};
use msgs::sensors::{CameraImage, ThermalFrame};
use serde::{Deserialize, Serialize};

/// Frames are kept for the map from this height over the plane, m.
pub const MIN_HEIGHT_M: f64 = 5.0;

/// `[copilot.thermal_map]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ThermalMapParams {
    /// The mapper's parameters (its in-flight maps are the mapping camera's only: the thermal
    /// map is made at the end).
    pub mapping: MapParams,
    /// A frame is kept each time the camera has moved `1 - forward_overlap` of its
    /// along-track footprint.
    pub forward_overlap: f64,
    /// Counts mapped to black. Unset: from the first kept frame.
    pub lowest: Option<u16>,
    /// Counts mapped to white. Unset: from the first kept frame.
    pub highest: Option<u16>,
}

impl Default for ThermalMapParams {
    fn default() -> ThermalMapParams {
        ThermalMapParams { mapping: MapParams::default(), forward_overlap: 0.75, lowest: None, highest: None }
    }
}

impl ThermalMapParams {
    /// What is wrong with the parameters, if anything.
    pub fn problem(&self) -> Option<String> {
        if let Some(p) = self.mapping.problem() {
            return Some(format!("mapping: {p}"));
        }
        if !(0.0..=0.95).contains(&self.forward_overlap) {
            return Some(format!("forward_overlap must be 0..=0.95 (got {})", self.forward_overlap));
        }
        match (self.lowest, self.highest) {
            (Some(l), Some(h)) if h <= l => Some(format!("highest ({h}) must be above lowest ({l})")),
            (Some(_), None) | (None, Some(_)) => Some("give both lowest and highest, or neither".into()),
            _ => None,
        }
    }

    /// The window for a first frame: the parameters', else the frame's range widened.
    pub fn window(&self, first: &ThermalFrame) -> (u16, u16) {
        if let (Some(l), Some(h)) = (self.lowest, self.highest) {
            return (l, h);
        }
        let (lo, hi, _) = crate::thermal::normalize::statistics(&first.counts);
        let span = (f64::from(hi) - f64::from(lo)).max(100.0);
        let l = (f64::from(lo) - span / 2.0).max(0.0) as u16;
        let h = (f64::from(hi) + 2.0 * span).min(65535.0) as u16;
        (l, h.max(l + 1))
    }
}

/// The features' window for a first frame: its lowest to highest count, at least 100.
pub fn feature_window(first: &ThermalFrame) -> (u16, u16) {
    let (lo, hi, _) = crate::thermal::normalize::statistics(&first.counts);
    (lo, hi.max(lo.saturating_add(100)))
}

/// A thermal frame's grey for the features, through `window`.
pub fn feature_gray(frame: &ThermalFrame, window: (u16, u16)) -> super::Gray {
    let mut data = Vec::new();
    normalize(&frame.counts, &Normalization::fixed(window.0, window.1), &mut data);
    super::Gray { width: frame.width as usize, height: frame.height as usize, data }
}

/// A thermal frame as the mapper takes it: grey through the fixed `window`, in RGB.
pub fn grey_image(frame: &ThermalFrame, window: (u16, u16)) -> CameraImage {
    let mut grey = Vec::new();
    normalize(&frame.counts, &Normalization::fixed(window.0, window.1), &mut grey);
    CameraImage {
        time: frame.time,
        width: frame.width,
        height: frame.height,
        encoding: "rgb8".into(),
        data: grey.iter().flat_map(|&g| [g; 3]).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use msgs::SimTime;

    fn frame(counts: Vec<u16>) -> ThermalFrame {
        ThermalFrame {
            time: SimTime::ZERO,
            width: 2,
            height: 2,
            encoding: "mono16".into(),
            t_linear: false,
            counts,
            frame_index: 0,
            ffc_in_progress: false,
        }
    }

    #[test]
    fn one_window_greys_every_frame_alike() {
        let p = ThermalMapParams::default();
        let first = frame(vec![4100, 4200, 4300, 4500]);
        // 400 counts of span: 200 below, 800 above.
        assert_eq!(p.window(&first), (3900, 5300));
        let img = grey_image(&frame(vec![3900, 4340, 5300, 5400]), (3900, 5300));
        assert_eq!(img.data, vec![0, 0, 0, 80, 80, 80, 255, 255, 255, 255, 255, 255]);
        let set = ThermalMapParams { lowest: Some(10), highest: Some(20), ..p };
        assert_eq!(set.window(&first), (10, 20));
        assert!(ThermalMapParams { lowest: Some(10), ..p }.problem().is_some());
        assert!(ThermalMapParams { lowest: Some(30), highest: Some(20), ..p }.problem().is_some());
        assert!(ThermalMapParams { forward_overlap: 1.0, ..p }.problem().is_some());
    }
}
