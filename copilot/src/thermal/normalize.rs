//! Thesis 5.1.2, the `thermal_proc` node: the camera's 14-bit counts scaled to the 8-bit grey
//! scale by `dst = alpha * src + beta` (Eq. 5.1), saturating outside 0..=255, and false
//! colouring for the operator.
//!
//! - **Fixed** (Eq. 5.2-5.3): the operator picks the lowest and highest counts;
//!   `alpha = 255 / (highest - lowest)`, `beta = -lowest * alpha`.
//! - **Adaptive** (Eq. 5.4-5.5): from the frame's lowest, highest and mean counts,
//!   `delta = min(|highest - mean|, |lowest - mean|) * contrast_booster`,
//!   `alpha = 255 / (2 delta)`, `beta = -(mean - delta) * alpha`: the background (the mean)
//!   lands mid-grey and the window reaches the nearer extreme. One addition to the thesis:
//!   `delta` is at least `min_delta` counts (0 is the thesis exactly; the default is 100). A frame with
//!   nothing warm in it (open sea) has its nearer extreme a few noise sigmas from the mean,
//!   and Eq. 5.4 then stretches the noise and the waves over the whole grey scale, where
//!   any threshold finds hundreds of "hot spots"; a floor of a few kelvin's worth of counts
//!   keeps such a frame grey while a victim still saturates. As the equation is written, a
//!   `contrast_booster` below 1 narrows the window (more contrast, more saturation), above 1
//!   widens it; 1 is the thesis's plain adaptive mode. A flat frame (delta 0) becomes
//!   mid-grey (128).
//!
//! Rounding is OpenCV's `convertTo` to `CV_8U`: `alpha * src + beta` in single precision,
//! rounded half to even, then saturated, so the Python reference reproduces every pixel.
//! The input is any count image (`u16`): the Tau2's 14-bit frames, 16-bit TIFFs, or 8-bit
//! images widened.

use serde::{Deserialize, Serialize};

/// Which window Eq. 5.1 uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NormalizationMode {
    /// Eq. 5.2-5.3: `lowest..=highest`, set by the operator.
    Fixed,
    /// Eq. 5.4-5.5: centred on the frame's mean.
    #[default]
    Adaptive,
}

/// How counts become grey levels (each key a parameter, whichever mode is on).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Normalization {
    /// Fixed or adaptive.
    pub mode: NormalizationMode,
    /// Fixed mode: counts mapped to 0 (and everything below).
    pub lowest: u16,
    /// Fixed mode: counts mapped to 255 (and everything above); more than `lowest`.
    pub highest: u16,
    /// Adaptive mode: multiplies delta (Eq. 5.4); 1 is the plain adaptive mode, positive.
    pub contrast_booster: f64,
    /// Adaptive mode: the smallest delta, counts (0: Eq. 5.4 as the thesis has it; the
    /// default 100 is about 2.5 K of the Tau2's radiometric counts near 15 C).
    pub min_delta: f64,
}

impl Default for Normalization {
    fn default() -> Normalization {
        Normalization {
            mode: NormalizationMode::Adaptive,
            lowest: 0,
            highest: 16383,
            contrast_booster: 1.0,
            min_delta: 100.0,
        }
    }
}

impl Normalization {
    /// The fixed window `lowest..=highest`.
    pub fn fixed(lowest: u16, highest: u16) -> Normalization {
        Normalization { mode: NormalizationMode::Fixed, lowest, highest, ..Normalization::default() }
    }

    /// The thesis's adaptive window with `contrast_booster` (no `min_delta`).
    pub fn adaptive(contrast_booster: f64) -> Normalization {
        Normalization { contrast_booster, min_delta: 0.0, ..Normalization::default() }
    }

    /// A description of what is wrong with the parameters, if anything.
    pub fn problem(&self) -> Option<String> {
        let (lowest, highest, booster) = (self.lowest, self.highest, self.contrast_booster);
        match self.mode {
            NormalizationMode::Fixed if highest <= lowest => {
                Some(format!("fixed normalization needs highest > lowest (got lowest {lowest}, highest {highest})"))
            }
            NormalizationMode::Adaptive if !(booster > 0.0 && booster.is_finite()) => {
                Some(format!("contrast_booster must be a positive number (got {booster})"))
            }
            NormalizationMode::Adaptive if !(self.min_delta >= 0.0 && self.min_delta <= 65535.0) => {
                Some(format!("min_delta must be 0..=65535 counts (got {})", self.min_delta))
            }
            _ => None,
        }
    }
}

/// The frame statistics and the scale Eq. 5.1 applied.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Scaling {
    /// Lowest count in the frame.
    pub lowest: u16,
    /// Highest count in the frame.
    pub highest: u16,
    /// Mean count.
    pub mean: f64,
    /// Eq. 5.1's scale factor.
    pub alpha: f64,
    /// Eq. 5.1's offset.
    pub beta: f64,
}

/// Lowest, highest and mean of `counts` (all zero for an empty image).
pub fn statistics(counts: &[u16]) -> (u16, u16, f64) {
    if counts.is_empty() {
        return (0, 0, 0.0);
    }
    let (mut lo, mut hi, mut sum) = (u16::MAX, 0u16, 0u64);
    for chunk in counts.chunks(4096) {
        let mut s = 0u32;
        for &c in chunk {
            lo = lo.min(c);
            hi = hi.max(c);
            s += c as u32;
        }
        sum += s as u64;
    }
    (lo, hi, sum as f64 / counts.len() as f64)
}

/// `v` (in 0..=255) rounded half to even: `v + 1.5 * 2^23` has a unit last place, so its
/// low eight mantissa bits are the rounded value.
#[inline]
pub(crate) fn to_u8(v: f32) -> u8 {
    const MAGIC: f32 = 12_582_912.0;
    (v + MAGIC).to_bits() as u8
}

/// Eq. 5.1 with the scale of `mode`, into `out` (resized to the input); returns the scale.
pub fn normalize(counts: &[u16], mode: &Normalization, out: &mut Vec<u8>) -> Scaling {
    let (lowest, highest, mean) = statistics(counts);
    let (alpha, beta) = match mode.mode {
        NormalizationMode::Fixed => {
            let (l, h) = (mode.lowest as f64, mode.highest as f64);
            let alpha = 255.0 / (h - l);
            (alpha, -l * alpha)
        }
        NormalizationMode::Adaptive => {
            let delta = ((highest as f64 - mean).abs().min((lowest as f64 - mean).abs()) * mode.contrast_booster)
                .max(mode.min_delta);
            if delta > 0.0 {
                let alpha = 255.0 / (2.0 * delta);
                (alpha, -(mean - delta) * alpha)
            } else {
                (0.0, 128.0)
            }
        }
    };
    // In single precision as OpenCV's convertTo: the product and the sum each rounded, then
    // clamped (a NaN stays NaN, whose bits give 0) and rounded half to even by adding 1.5 * 2^23, whose sum's low
    // mantissa bits are then the integer itself (exact for 0..=255, and it vectorizes where
    // a float-to-integer cast would not).
    let (a, b) = (alpha as f32, beta as f32);
    out.clear();
    out.extend(counts.iter().map(|&c| to_u8((c as f32 * a + b).clamp(0.0, 255.0))));
    Scaling { lowest, highest, mean, alpha, beta }
}

/// A false-colour map for the operator's view (thesis Fig. 38).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ColorMap {
    /// Grey (the mono8 image itself as RGB).
    Grey,
    /// FLIR's "ironbow": black, blue-violet, red, orange, yellow, white.
    #[default]
    Iron,
    /// Jet (MATLAB's and OpenCV's `COLORMAP_JET`): blue, cyan, yellow, red.
    Jet,
}

impl ColorMap {
    /// Every map, with its name.
    pub const ALL: [(ColorMap, &'static str); 3] =
        [(ColorMap::Grey, "grey"), (ColorMap::Iron, "iron"), (ColorMap::Jet, "jet")];

    /// Control points (grey level, RGB), interpolated linearly between.
    fn stops(self) -> &'static [(u8, [u8; 3])] {
        match self {
            ColorMap::Grey => &[(0, [0, 0, 0]), (255, [255, 255, 255])],
            ColorMap::Iron => &[
                (0, [0, 0, 10]),
                (40, [40, 0, 110]),
                (90, [140, 10, 150]),
                (140, [215, 55, 60]),
                (190, [250, 135, 0]),
                (230, [255, 210, 40]),
                (255, [255, 255, 230]),
            ],
            ColorMap::Jet => &[
                (0, [0, 0, 128]),
                (32, [0, 0, 255]),
                (96, [0, 255, 255]),
                (160, [255, 255, 0]),
                (224, [255, 0, 0]),
                (255, [128, 0, 0]),
            ],
        }
    }

    /// The 256-entry table.
    pub fn table(self) -> [[u8; 3]; 256] {
        let stops = self.stops();
        let mut t = [[0u8; 3]; 256];
        for w in stops.windows(2) {
            let ((g0, c0), (g1, c1)) = (w[0], w[1]);
            for g in g0..=g1 {
                let f = (g - g0) as f64 / (g1 - g0) as f64;
                for k in 0..3 {
                    t[g as usize][k] = (c0[k] as f64 + f * (c1[k] as f64 - c0[k] as f64)).round() as u8;
                }
            }
        }
        t
    }

    /// `mono8` to row-major RGB bytes.
    pub fn colour(self, mono8: &[u8]) -> Vec<u8> {
        let t = self.table();
        mono8.iter().flat_map(|&g| t[g as usize]).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixed_normalization_maps_its_window_and_saturates_outside() {
        let counts = [1000u16, 2000, 3000, 4000, 5000];
        let mut out = Vec::new();
        let s = normalize(&counts, &Normalization::fixed(2000, 4000), &mut out);
        assert_eq!(out, [0, 0, 128, 255, 255]);
        assert!((s.alpha - 255.0 / 2000.0).abs() < 1e-12 && (s.beta + 255.0).abs() < 1e-9);
    }

    #[test]
    fn adaptive_normalization_centres_the_mean_and_reaches_the_nearer_extreme() {
        // Background at 8000 with noise, one hot spot at 9000 and a cold one at 7900: the
        // nearer extreme is the cold one, 100 counts below the mean.
        let mut counts = vec![8000u16; 1000];
        counts[10] = 9000;
        counts[20] = 7900;
        let mean = (998.0 * 8000.0 + 9000.0 + 7900.0) / 1000.0;
        let mut out = Vec::new();
        let s = normalize(&counts, &Normalization::adaptive(1.0), &mut out);
        let delta = mean - 7900.0;
        assert!((s.alpha - 255.0 / (2.0 * delta)).abs() < 1e-12);
        assert_eq!(out[20], 0, "the nearer extreme is the window's edge");
        assert_eq!(out[10], 255, "the hot spot beyond the window saturates");
        // 8000 is 0.9 counts below the mean: 127.5 - 0.9 alpha.
        assert_eq!(out[0], 126, "the background sits mid-grey");
        // A booster of 0.5 halves the window: the same background, steeper.
        let b = normalize(&counts, &Normalization::adaptive(0.5), &mut out);
        assert!((b.alpha - 2.0 * s.alpha).abs() < 1e-12);
        // A floor wider than the frame's own delta widens the window.
        let floor = Normalization { min_delta: 400.0, ..Normalization::adaptive(1.0) };
        let w = normalize(&counts, &floor, &mut out);
        assert!((w.alpha - 255.0 / 800.0).abs() < 1e-12);
        assert_eq!(out[20], 95, "the cold spot, 100.9 counts below the mean, is no longer black");
    }

    #[test]
    fn a_flat_frame_is_mid_grey_and_bad_parameters_are_named() {
        let mut out = Vec::new();
        normalize(&[5u16; 16], &Normalization::adaptive(1.0), &mut out);
        assert!(out.iter().all(|&g| g == 128));
        assert!(Normalization::fixed(10, 10).problem().is_some());
        assert!(Normalization::adaptive(f64::NAN).problem().is_some());
        assert!(Normalization::default().problem().is_none());
    }

    #[test]
    fn colour_maps_run_from_dark_to_bright() {
        let luma = |c: [u8; 3]| 0.299 * c[0] as f64 + 0.587 * c[1] as f64 + 0.114 * c[2] as f64;
        for m in [ColorMap::Grey, ColorMap::Iron] {
            let t = m.table();
            assert!(t.windows(2).all(|w| luma(w[1]) >= luma(w[0]) - 1.0), "{m:?} brightens monotonically");
        }
        let jet = ColorMap::Jet.table();
        assert!(jet[0][2] > 100 && jet[0][0] == 0 && jet[255][0] > 100 && jet[255][2] == 0, "jet: blue to red");
        assert_eq!(ColorMap::Grey.colour(&[7]), vec![7, 7, 7]);
    }
}
