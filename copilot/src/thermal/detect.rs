//! Thesis 5.1.3, the victim detector, on the normalized 8-bit image (Fig. 40):
//!
//! 1. **Smoothing**: a normalized square box filter of side `smoothing_factor` px (1: none),
//!    borders reflected without repeating the edge (OpenCV's `blur` with its default
//!    `BORDER_REFLECT_101`), rounded half up (OpenCV rounds half to even: the two differ only
//!    for even sides, where a sum can be exactly half-way).
//! 2. **Binarization**: a pixel is foreground when its smoothed level is greater than
//!    `intensity_threshold` (OpenCV's `THRESH_BINARY`).
//! 3. **Dilation** by a square structuring element of side `2 * dilating_factor + 1` (the
//!    same as `dilating_factor` iterations of a 3x3 dilation; 0: none); pixels beyond the
//!    border count as background.
//! 4. **Labeling**: 8-connected components ([`super::label`]).
//! 5. **Filter by size**: components of `min_object_size..=max_object_size` pixels (counted
//!    on the dilated image) are kept; larger ones are warm structures (roofs, the horizon),
//!    smaller ones noise.
//!
//!
//! One addition to the thesis: with `reject_border_blobs` (the default) a component that
//! touches the image's edge is dropped. It is part of something the frame cuts off (a warm
//! hull or roof whose visible corner passes the size filter, a person half out of view),
//! whose centroid is not the object's; the object is judged in the frames that show it
//! whole. `false` restores the thesis's pipeline.
//!
//! The minimum-altitude gate (the detector is off below `minimum_altitude_m` above the
//! take-off point) is applied by the caller that knows the altitude
//! ([`super::VictimSearch`]); `sartwin detect` on stored images has no altitude and skips it.

use super::label::{Component, Labeller};
use serde::{Deserialize, Serialize};

/// The detector's parameters, named as in the thesis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DetectorParams {
    /// SmoothingFactor: side of the box kernel, px (odd; 1 is no smoothing).
    pub smoothing_factor: u32,
    /// IntensityThreshold: grey level (0-255) of the normalized image above which a pixel is
    /// warm.
    pub intensity_threshold: u8,
    /// DilatingFactor: radius of the square dilation, px (0 is none).
    pub dilating_factor: u32,
    /// MinObjectSize: smallest component kept, px (after dilation).
    pub min_object_size: u32,
    /// MaxObjectSize: largest component kept, px (after dilation).
    pub max_object_size: u32,
    /// Minimum altitude above the take-off point for the detector to run, m.
    pub minimum_altitude_m: f64,
    /// Drop components that touch the image's edge.
    pub reject_border_blobs: bool,
}

impl Default for DetectorParams {
    fn default() -> DetectorParams {
        DetectorParams {
            smoothing_factor: 3,
            intensity_threshold: 200,
            dilating_factor: 2,
            min_object_size: 6,
            max_object_size: 1500,
            minimum_altitude_m: 5.0,
            reject_border_blobs: true,
        }
    }
}

impl DetectorParams {
    /// What is wrong with the parameters, if anything.
    pub fn problem(&self) -> Option<String> {
        if self.smoothing_factor == 0 || self.smoothing_factor > 31 {
            return Some(format!("smoothing_factor must be 1..=31 px (got {})", self.smoothing_factor));
        }
        if self.dilating_factor > 15 {
            return Some(format!("dilating_factor must be 0..=15 px (got {})", self.dilating_factor));
        }
        if self.min_object_size > self.max_object_size {
            return Some(format!(
                "min_object_size ({}) must not exceed max_object_size ({})",
                self.min_object_size, self.max_object_size
            ));
        }
        if !(self.minimum_altitude_m.is_finite()) {
            return Some(format!("minimum_altitude_m must be a number (got {})", self.minimum_altitude_m));
        }
        None
    }
}

/// One warm blob.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Blob {
    /// Pixels (after dilation).
    pub area: u32,
    /// Bounding box: x, y, width, height, px (COCO's form).
    pub bbox: [u32; 4],
    /// Mean pixel coordinate (pixel centres at integers).
    pub centroid_px: [f64; 2],
    /// Highest smoothed grey level inside it (a score for ranking, 0-255).
    pub peak: u8,
}

/// The intermediate images of the last frame (thesis Fig. 40 b-d), for display.
#[derive(Debug, Clone, Default)]
pub struct Stages {
    /// Smoothed grey levels.
    pub smoothed: Vec<u8>,
    /// Thresholded (0 or 255).
    pub binary: Vec<u8>,
    /// Dilated (0 or 255).
    pub dilated: Vec<u8>,
}

/// Wall time of each step of one frame, s.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageTimes {
    /// Box filter.
    pub smooth_s: f64,
    /// Binarization.
    pub threshold_s: f64,
    /// Dilation.
    pub dilate_s: f64,
    /// Labelling and the size filter.
    pub label_s: f64,
}

/// The detector with its buffers (one per camera: frame after frame without allocating).
#[derive(Default)]
pub struct Detector {
    sums: Vec<u32>,
    row: Vec<u16>,
    smoothed: Vec<u8>,
    binary: Vec<u8>,
    dilated: Vec<u8>,
    spare: Vec<u8>,
    labeller: Labeller,
    components: Vec<Component>,
}

/// `i` reflected into `0..n` without repeating the edge (`BORDER_REFLECT_101`).
fn reflect(i: isize, n: usize) -> usize {
    let n = n as isize;
    if n == 1 {
        return 0;
    }
    let period = 2 * (n - 1);
    let m = i.rem_euclid(period);
    (if m < n { m } else { period - m }) as usize
}

impl Detector {
    /// The box filter of side `k` over a `w x h` image into `self.smoothed`.
    fn smooth(&mut self, img: &[u8], w: usize, h: usize, k: usize) {
        self.smoothed.resize(w * h, 0);
        if k <= 1 {
            self.smoothed.copy_from_slice(img);
            return;
        }
        let r = (k / 2) as isize;
        // Horizontal sums of every row (over the row padded by reflection, one pass per
        // kernel column so the adds vectorize), then a running vertical sum down each column.
        self.row.resize(w * h, 0);
        let ru = r as usize;
        let mut padded = vec![0u16; w + k - 1];
        for (y, line) in img.chunks_exact(w).enumerate() {
            for (p, &v) in padded[ru..ru + w].iter_mut().zip(line) {
                *p = v as u16;
            }
            for i in (0..ru).chain(ru + w..w + k - 1) {
                padded[i] = line[reflect(i as isize - r, w)] as u16;
            }
            let out = &mut self.row[y * w..(y + 1) * w];
            out.copy_from_slice(&padded[..w]);
            for j in 1..k {
                for (o, &p) in out.iter_mut().zip(&padded[j..j + w]) {
                    *o += p;
                }
            }
        }
        // Rounded half up in single precision: a sum is at most 255 k^2 < 2^24 (exact), the
        // product's error is under 3e-5, and a 1e-4 nudge lifts exact halves (even k) before
        // rounding to nearest; any other quotient is at least 1 / k^2 >= 1e-3 from a half.
        let inv = 1.0 / (k * k) as f32;
        self.sums.clear();
        self.sums.resize(w, 0);
        for i in -r..k as isize - r {
            let src = &self.row[reflect(i, h) * w..][..w];
            for (s, &v) in self.sums.iter_mut().zip(src) {
                *s += v as u32;
            }
        }
        for y in 0..h {
            let out = &mut self.smoothed[y * w..(y + 1) * w];
            for (o, &s) in out.iter_mut().zip(&self.sums) {
                *o = super::normalize::to_u8(s as i32 as f32 * inv + 1e-4);
            }
            if y + 1 < h {
                let add = &self.row[reflect(y as isize + k as isize - r, h) * w..][..w];
                let sub = &self.row[reflect(y as isize - r, h) * w..][..w];
                for ((s, &a), &b) in self.sums.iter_mut().zip(add).zip(sub) {
                    *s = *s + a as u32 - b as u32;
                }
            }
        }
    }

    /// Square dilation of radius `r` of `self.binary` (0/1) into `self.dilated` (0/1): the
    /// maximum over `2r + 1` shifted copies along the rows, then down the columns (byte
    /// maxima, which vectorize); beyond the border counts as background.
    fn dilate(&mut self, w: usize, h: usize, r: usize) {
        self.dilated.resize(w * h, 0);
        if r == 0 {
            self.dilated.copy_from_slice(&self.binary);
            return;
        }
        let mut rows = std::mem::take(&mut self.spare);
        rows.resize(w * h, 0);
        let mut padded = vec![0u8; w + 2 * r];
        for (src, dst) in self.binary.chunks_exact(w).zip(rows.chunks_exact_mut(w)) {
            padded[r..r + w].copy_from_slice(src);
            dst.copy_from_slice(&padded[..w]);
            for j in 1..=2 * r {
                for (d, &p) in dst.iter_mut().zip(&padded[j..j + w]) {
                    *d = (*d).max(p);
                }
            }
        }
        for y in 0..h {
            let (lo, hi) = (y.saturating_sub(r), (y + r).min(h - 1));
            let out = &mut self.dilated[y * w..(y + 1) * w];
            out.copy_from_slice(&rows[lo * w..(lo + 1) * w]);
            for yy in lo + 1..=hi {
                for (d, &p) in out.iter_mut().zip(&rows[yy * w..(yy + 1) * w]) {
                    *d = (*d).max(p);
                }
            }
        }
        self.spare = rows;
    }

    /// Runs steps 1-5 on a `width`-wide row-major normalized image.
    pub fn detect(&mut self, mono8: &[u8], width: usize, p: &DetectorParams) -> Vec<Blob> {
        self.detect_timed(mono8, width, p).0
    }

    /// [`Detector::detect`], with the wall time of each step (for `sartwin bench --detect`).
    pub fn detect_timed(&mut self, mono8: &[u8], width: usize, p: &DetectorParams) -> (Vec<Blob>, StageTimes) {
        let mut times = StageTimes::default();
        if width == 0 || !mono8.len().is_multiple_of(width) {
            return (Vec::new(), times);
        }
        let h = mono8.len() / width;
        let mut clock = std::time::Instant::now();
        let mut lap = |slot: &mut f64| {
            let now = std::time::Instant::now();
            *slot = (now - clock).as_secs_f64();
            clock = now;
        };
        self.smooth(mono8, width, h, p.smoothing_factor as usize);
        lap(&mut times.smooth_s);
        let t = p.intensity_threshold;
        self.binary.clear();
        self.binary.extend(self.smoothed.iter().map(|&g| u8::from(g > t)));
        lap(&mut times.threshold_s);
        self.dilate(width, h, p.dilating_factor as usize);
        lap(&mut times.dilate_s);
        self.components = self.labeller.label(&self.dilated, width);
        let mut out = Vec::new();
        let (right, bottom) = (width as u32 - 1, h as u32 - 1);
        for c in &self.components {
            if c.area < p.min_object_size || c.area > p.max_object_size {
                continue;
            }
            let [x0, y0, x1, y1] = c.bounds;
            if p.reject_border_blobs && (x0 == 0 || y0 == 0 || x1 == right || y1 == bottom) {
                continue;
            }
            let peak = (y0..=y1)
                .flat_map(|y| {
                    let row = &self.smoothed[y as usize * width..][..width];
                    let dil = &self.dilated[y as usize * width..][..width];
                    (x0..=x1).filter(move |&x| dil[x as usize] != 0).map(move |x| row[x as usize])
                })
                .max()
                .unwrap_or(0);
            out.push(Blob { area: c.area, bbox: [x0, y0, x1 - x0 + 1, y1 - y0 + 1], centroid_px: c.centroid_px, peak });
        }
        lap(&mut times.label_s);
        (out, times)
    }

    /// The last frame's intermediate images (0/255 binaries).
    pub fn stages(&self) -> Stages {
        let to255 = |v: &Vec<u8>| v.iter().map(|&b| b * 255).collect();
        Stages { smoothed: self.smoothed.clone(), binary: to255(&self.binary), dilated: to255(&self.dilated) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The box filter written out: every window summed, reflected at the borders.
    fn box_reference(img: &[u8], w: usize, k: usize) -> Vec<u8> {
        let h = img.len() / w;
        let r = (k / 2) as isize;
        let mut out = vec![0; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut s = 0u32;
                for dy in -r..k as isize - r {
                    for dx in -r..k as isize - r {
                        s += img[reflect(y as isize + dy, h) * w + reflect(x as isize + dx, w)] as u32;
                    }
                }
                out[y * w + x] = ((2 * s + (k * k) as u32) / (2 * (k * k) as u32)) as u8;
            }
        }
        out
    }

    fn noise(n: usize, mut s: u64) -> Vec<u8> {
        (0..n)
            .map(|_| {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                (s >> 56) as u8
            })
            .collect()
    }

    #[test]
    fn the_running_box_filter_is_the_box_filter() {
        for (w, h, k) in [(9, 7, 3), (16, 5, 5), (5, 9, 7), (33, 17, 4), (3, 3, 3), (1, 6, 3)] {
            let img = noise(w * h, (w * 31 + k) as u64);
            let mut d = Detector::default();
            d.smooth(&img, w, h, k);
            assert_eq!(d.smoothed, box_reference(&img, w, k), "{w}x{h} k={k}");
        }
    }

    #[test]
    fn dilation_grows_a_pixel_into_its_square() {
        let (w, h) = (9, 8);
        let mut d = Detector { binary: vec![0; w * h], ..Detector::default() };
        d.binary[3 * w + 4] = 1;
        d.binary[7 * w + 8] = 1;
        d.dilate(w, h, 2);
        for y in 0..h {
            for x in 0..w {
                let near_a = x.abs_diff(4) <= 2 && y.abs_diff(3) <= 2;
                let near_b = x.abs_diff(8) <= 2 && y.abs_diff(7) <= 2;
                assert_eq!(d.dilated[y * w + x] == 1, near_a || near_b, "({x}, {y})");
            }
        }
    }

    #[test]
    fn a_warm_spot_is_found_and_too_big_or_too_small_ones_are_not() {
        let (w, h) = (64, 48);
        let mut img = vec![120u8; w * h];
        let mut paint = |x0: usize, y0: usize, side: usize| {
            for y in y0..y0 + side {
                for x in x0..x0 + side {
                    img[y * w + x] = 250;
                }
            }
        };
        paint(10, 10, 4); // a person at altitude: kept
        paint(30, 5, 30); // a roof: too big
        paint(5, 40, 1); // one hot pixel: smoothed away
        paint(56, 40, 8); // cut by the right and bottom edges: dropped
        let p = DetectorParams { max_object_size: 200, dilating_factor: 1, ..DetectorParams::default() };
        let blobs = Detector::default().detect(&img, w, &p);
        assert_eq!(blobs.len(), 1, "{blobs:?}");
        let b = blobs[0];
        assert!((b.centroid_px[0] - 11.5).abs() < 1e-9 && (b.centroid_px[1] - 11.5).abs() < 1e-9);
        assert_eq!(
            b.bbox,
            [9, 9, 6, 6],
            "the 4x4 square less its corners is above threshold after smoothing, then dilated by 1"
        );
        assert_eq!(b.peak, 250);
        let kept = Detector::default().detect(&img, w, &DetectorParams { reject_border_blobs: false, ..p });
        assert_eq!(kept.len(), 2, "the thesis's pipeline keeps the cut one");
        assert!(DetectorParams { smoothing_factor: 0, ..p }.problem().is_some());
        assert!(DetectorParams { min_object_size: 900, ..p }.problem().is_some());
    }
}
