//! Scale- and rotation-invariant binary features: ORB (Rublee, Rabaud, Konolige and
//! Bradski 2011, "ORB: an efficient alternative to SIFT or SURF"), the matcher's first step
//! (thesis 4.2 uses SIFT on a GPU).
//!
//! Why ORB and not SIFT: the copilot runs on the onboard computer's CPU, and the thesis's
//! reason for SiftGPU was speed. ORB's FAST corners and 256-bit descriptors cost a few
//! milliseconds per 640x480 image on one core and match by Hamming distance (popcount)
//! instead of 128-float distances; the rotation invariance the lawnmower needs (adjacent
//! lines are flown in opposite directions: a 180-degree turn between their images) comes
//! from the intensity-centroid orientation; the scale range of a mapping flight (30-60 m)
//! is covered by the pyramid. The mapping camera's texture was checked with OpenCV's ORB
//! (`tests/py/test_mapping_camera.py`), and this one is checked against the same images.
//!
//! The steps, per pyramid level (each `scale_factor` smaller, bilinear):
//! 1. FAST-9 corners (a contiguous arc of 9 of the 16 pixels on a radius-3 circle all
//!    brighter or all darker than the centre by `fast_threshold`), non-maximum suppressed
//!    over 3x3 by the FAST score (the sum of the arc's excess over the threshold);
//! 2. ranked by the Harris response (7x7 window, k = 0.04) and kept spread over a grid of
//!    cells, the level's share of `max_features` by area;
//! 3. oriented by the intensity centroid of a radius-15 disc;
//! 4. described by 256 intensity comparisons on the level image smoothed by a Gaussian of
//!    sigma 2, the point pairs rotated by the orientation. The pairs are drawn once from an
//!    isotropic Gaussian of sigma 31/5 px clipped to radius 13 (BRIEF's "G II" sampling) by
//!    a fixed-seed generator; OpenCV's learned pattern is not used, so descriptors are not
//!    interchangeable with OpenCV's.

use serde::{Deserialize, Serialize};

/// An 8-bit grayscale image.
#[derive(Debug, Clone, PartialEq)]
pub struct Gray {
    /// Width, px.
    pub width: usize,
    /// Height, px.
    pub height: usize,
    /// Row-major.
    pub data: Vec<u8>,
}

impl Gray {
    /// From row-major RGB bytes, by ITU-R BT.601 luma (as OpenCV's `COLOR_RGB2GRAY`).
    pub fn from_rgb8(width: usize, height: usize, rgb: &[u8]) -> Gray {
        let data = rgb
            .chunks_exact(3)
            .take(width * height)
            .map(|p| ((u32::from(p[0]) * 4899 + u32::from(p[1]) * 9617 + u32::from(p[2]) * 1868 + 8192) >> 14) as u8)
            .collect();
        Gray { width, height, data }
    }

    fn at(&self, x: usize, y: usize) -> u8 {
        self.data[y * self.width + x]
    }

    /// The image resized by `1 / scale` (bilinear at pixel centres).
    fn downscaled(&self, scale: f64) -> Gray {
        let width = ((self.width as f64 / scale).round() as usize).max(1);
        let height = ((self.height as f64 / scale).round() as usize).max(1);
        let mut data = Vec::with_capacity(width * height);
        for y in 0..height {
            let sy = ((y as f64 + 0.5) * scale - 0.5).clamp(0.0, (self.height - 1) as f64);
            let (y0, fy) = (sy.floor() as usize, sy.fract());
            let y1 = (y0 + 1).min(self.height - 1);
            for x in 0..width {
                let sx = ((x as f64 + 0.5) * scale - 0.5).clamp(0.0, (self.width - 1) as f64);
                let (x0, fx) = (sx.floor() as usize, sx.fract());
                let x1 = (x0 + 1).min(self.width - 1);
                let top = f64::from(self.at(x0, y0)) * (1.0 - fx) + f64::from(self.at(x1, y0)) * fx;
                let bottom = f64::from(self.at(x0, y1)) * (1.0 - fx) + f64::from(self.at(x1, y1)) * fx;
                data.push((top * (1.0 - fy) + bottom * fy).round() as u8);
            }
        }
        Gray { width, height, data }
    }

    /// Smoothed by a separable Gaussian of sigma 2 px (7 taps, edges clamped).
    fn smoothed(&self) -> Vec<u8> {
        const K: [u32; 7] = [70, 131, 191, 216, 191, 131, 70];
        let (w, h) = (self.width, self.height);
        let mut rows = vec![0u32; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut s = 0;
                for (k, c) in K.iter().enumerate() {
                    let xx = (x + k).saturating_sub(3).min(w - 1);
                    s += c * u32::from(self.data[y * w + xx]);
                }
                rows[y * w + x] = s;
            }
        }
        let norm = K.iter().sum::<u32>().pow(2);
        let mut out = vec![0u8; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut s = 0u64;
                for (k, c) in K.iter().enumerate() {
                    let yy = (y + k).saturating_sub(3).min(h - 1);
                    s += u64::from(*c) * u64::from(rows[yy * w + x]);
                }
                out[y * w + x] = ((s + u64::from(norm / 2)) / u64::from(norm)) as u8;
            }
        }
        out
    }
}

/// ORB's parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OrbParams {
    /// Keypoints per image at most.
    pub max_features: usize,
    /// FAST's intensity threshold, grey levels.
    pub fast_threshold: u8,
    /// Pyramid levels (1: the full image only).
    pub levels: usize,
    /// Scale between pyramid levels (> 1).
    pub scale_factor: f64,
    /// Cells across and down that the keypoints are spread over.
    pub grid: [usize; 2],
}

impl Default for OrbParams {
    fn default() -> OrbParams {
        OrbParams { max_features: 2000, fast_threshold: 20, levels: 4, scale_factor: 1.2, grid: [8, 6] }
    }
}

impl OrbParams {
    /// What is wrong with the parameters, if anything.
    pub fn problem(&self) -> Option<String> {
        if !(1..=100_000).contains(&self.max_features) {
            return Some(format!("max_features must be 1..=100000 (got {})", self.max_features));
        }
        if !(1..=8).contains(&self.levels) || !(1.05..=2.0).contains(&self.scale_factor) {
            return Some(format!(
                "levels must be 1..=8 and scale_factor 1.05..=2 (got {} and {})",
                self.levels, self.scale_factor
            ));
        }
        if self.fast_threshold == 0 || self.grid.iter().any(|g| !(1..=64).contains(g)) {
            return Some("fast_threshold must be positive and grid cells 1..=64 each way".into());
        }
        None
    }
}

/// A keypoint, in the full image's pixels (OpenCV's convention: the top-left pixel's centre
/// is `(0, 0)`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Keypoint {
    /// Column, px.
    pub x: f32,
    /// Row, px.
    pub y: f32,
    /// Pyramid level it was found on.
    pub level: u8,
    /// Orientation, rad (image x towards y).
    pub angle_rad: f32,
    /// Harris response (for ranking).
    pub response: f32,
}

/// A 256-bit binary descriptor.
pub type Descriptor = [u64; 4];

/// Hamming distance between two descriptors.
pub fn hamming(a: &Descriptor, b: &Descriptor) -> u32 {
    (a[0] ^ b[0]).count_ones() + (a[1] ^ b[1]).count_ones() + (a[2] ^ b[2]).count_ones() + (a[3] ^ b[3]).count_ones()
}

/// An image's keypoints and their descriptors (same order).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Features {
    /// Keypoints.
    pub keypoints: Vec<Keypoint>,
    /// Descriptors.
    pub descriptors: Vec<Descriptor>,
}

/// The 16 pixels of FAST's radius-3 Bresenham circle, clockwise from the top.
const CIRCLE: [(i32, i32); 16] = [
    (0, -3),
    (1, -3),
    (2, -2),
    (3, -1),
    (3, 0),
    (3, 1),
    (2, 2),
    (1, 3),
    (0, 3),
    (-1, 3),
    (-2, 2),
    (-3, 1),
    (-3, 0),
    (-3, -1),
    (-2, -2),
    (-1, -3),
];
/// Radius of the orientation disc, px.
const PATCH_RADIUS: i32 = 15;
/// Largest radius of a descriptor's test point, px.
const PAIR_RADIUS: f64 = 13.0;
/// Keypoints closer to a level's edge than this are not used (orientation disc, rotated
/// pairs plus the smoothing's reach).
const BORDER: usize = 18;

/// The descriptor's 256 point pairs, `[x1, y1, x2, y2]` (BRIEF's G II sampling, fixed seed).
fn pattern() -> &'static [[f64; 4]; 256] {
    static PATTERN: std::sync::OnceLock<[[f64; 4]; 256]> = std::sync::OnceLock::new();
    PATTERN.get_or_init(|| {
        let mut state = 0x5EED_0F0B_u64;
        let mut next = move || {
            // splitmix64
            state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut point = || loop {
            // Box-Muller, sigma = 31 / 5, inside the pair radius.
            let (u, v) = (next().max(1e-12), next());
            let r = (-2.0 * u.ln()).sqrt() * 31.0 / 5.0;
            let (x, y) = (r * (std::f64::consts::TAU * v).cos(), r * (std::f64::consts::TAU * v).sin());
            if x.hypot(y) <= PAIR_RADIUS {
                return (x, y);
            }
        };
        let mut p = [[0.0; 4]; 256];
        for pair in p.iter_mut() {
            let (a, b) = (point(), point());
            *pair = [a.0, a.1, b.0, b.1];
        }
        p
    })
}

/// The FAST-9 test at `(x, y)`: the score (sum over the circle of the excess over the
/// threshold) when it is a corner.
fn fast_score(img: &Gray, x: usize, y: usize, t: i32) -> Option<i32> {
    let w = img.width as i32;
    let c = i32::from(img.at(x, y));
    let at = |k: usize| {
        let (dx, dy) = CIRCLE[k];
        i32::from(img.data[((y as i32 + dy) * w + x as i32 + dx) as usize])
    };
    // An arc of 9 contains at least two of the four compass pixels.
    let compass = [at(0), at(4), at(8), at(12)];
    let bright = compass.iter().filter(|&&p| p > c + t).count();
    let dark = compass.iter().filter(|&&p| p < c - t).count();
    if bright < 2 && dark < 2 {
        return None;
    }
    let (mut bright_mask, mut dark_mask, mut score_b, mut score_d) = (0u32, 0u32, 0, 0);
    for k in 0..16 {
        let p = at(k);
        if p > c + t {
            bright_mask |= 1 << k;
            score_b += p - c - t;
        } else if p < c - t {
            dark_mask |= 1 << k;
            score_d += c - t - p;
        }
    }
    let has_arc = |m: u32| {
        let m = m | (m << 16);
        (1..9).fold(m, |r, k| r & (m >> k)) != 0
    };
    match (has_arc(bright_mask), has_arc(dark_mask)) {
        (true, _) => Some(score_b),
        (_, true) => Some(score_d),
        _ => None,
    }
}

/// Harris corner response over a 7x7 window (central-difference gradients, k = 0.04).
fn harris(img: &Gray, x: usize, y: usize) -> f32 {
    let (mut sxx, mut syy, mut sxy) = (0.0f32, 0.0f32, 0.0f32);
    for yy in y - 3..=y + 3 {
        for xx in x - 3..=x + 3 {
            let ix = f32::from(img.at(xx + 1, yy)) - f32::from(img.at(xx - 1, yy));
            let iy = f32::from(img.at(xx, yy + 1)) - f32::from(img.at(xx, yy - 1));
            sxx += ix * ix;
            syy += iy * iy;
            sxy += ix * iy;
        }
    }
    sxx * syy - sxy * sxy - 0.04 * (sxx + syy).powi(2)
}

/// The intensity centroid's direction over the radius-15 disc, rad.
fn orientation(img: &Gray, x: usize, y: usize) -> f32 {
    let (mut m10, mut m01) = (0i64, 0i64);
    for dy in -PATCH_RADIUS..=PATCH_RADIUS {
        let half = ((PATCH_RADIUS * PATCH_RADIUS - dy * dy) as f64).sqrt() as i32;
        for dx in -half..=half {
            let p = i64::from(img.at((x as i32 + dx) as usize, (y as i32 + dy) as usize));
            m10 += i64::from(dx) * p;
            m01 += i64::from(dy) * p;
        }
    }
    (m01 as f32).atan2(m10 as f32)
}

/// The descriptor at `(x, y)` of the smoothed level `s` (width `w`), pairs rotated by `angle`.
fn describe(s: &[u8], w: usize, x: usize, y: usize, angle: f32) -> Descriptor {
    let (sin, cos) = f64::from(angle).sin_cos();
    let at = |px: f64, py: f64| {
        let u = (x as f64 + (cos * px - sin * py)).round() as usize;
        let v = (y as f64 + (sin * px + cos * py)).round() as usize;
        s[v * w + u]
    };
    let mut d = [0u64; 4];
    for (i, p) in pattern().iter().enumerate() {
        if at(p[0], p[1]) < at(p[2], p[3]) {
            d[i / 64] |= 1 << (i % 64);
        }
    }
    d
}

/// A level's candidate corner.
struct Candidate {
    x: usize,
    y: usize,
    response: f32,
}

/// FAST corners of one level, non-maximum suppressed, with their Harris responses.
fn corners(img: &Gray, threshold: u8) -> Vec<Candidate> {
    let (w, h) = (img.width, img.height);
    if w <= 2 * BORDER || h <= 2 * BORDER {
        return Vec::new();
    }
    let mut score = vec![0i32; w * h];
    let t = i32::from(threshold);
    for y in BORDER - 1..h - BORDER + 1 {
        for x in BORDER - 1..w - BORDER + 1 {
            if let Some(s) = fast_score(img, x, y, t) {
                score[y * w + x] = s;
            }
        }
    }
    let mut out = Vec::new();
    for y in BORDER..h - BORDER {
        for x in BORDER..w - BORDER {
            let s = score[y * w + x];
            if s == 0 {
                continue;
            }
            // Strictly greater than the earlier neighbours, at least the later ones: one
            // winner on a plateau.
            let local_max = (-1i32..=1).all(|dy| {
                (-1i32..=1).all(|dx| {
                    let n = score[(y as i32 + dy) as usize * w + (x as i32 + dx) as usize];
                    let earlier = dy < 0 || (dy == 0 && dx < 0);
                    (dx == 0 && dy == 0) || if earlier { s > n } else { s >= n }
                })
            });
            if local_max {
                out.push(Candidate { x, y, response: harris(img, x, y) });
            }
        }
    }
    out
}

/// The best `n` candidates by response, first up to an equal share per grid cell, then the
/// best of the rest.
fn spread(mut c: Vec<Candidate>, n: usize, grid: [usize; 2], w: usize, h: usize) -> Vec<Candidate> {
    c.sort_by(|a, b| b.response.total_cmp(&a.response).then((a.y, a.x).cmp(&(b.y, b.x))));
    let cells = grid[0] * grid[1];
    let quota = n.div_ceil(cells);
    let mut taken = vec![0usize; cells];
    let (mut kept, mut rest) = (Vec::with_capacity(n), Vec::new());
    for k in c {
        let cell = (k.y * grid[1] / h) * grid[0] + k.x * grid[0] / w;
        if taken[cell] < quota && kept.len() < n {
            taken[cell] += 1;
            kept.push(k);
        } else {
            rest.push(k);
        }
    }
    let room = n - kept.len();
    kept.extend(rest.into_iter().take(room));
    kept
}

/// ORB features of an image.
pub fn orb(img: &Gray, p: &OrbParams) -> Features {
    let levels = p.levels.max(1);
    // Each level's share of the keypoints, by its area.
    let areas: Vec<f64> = (0..levels).map(|l| p.scale_factor.powi(-2 * l as i32)).collect();
    let total: f64 = areas.iter().sum();
    let mut out = Features::default();
    let mut level_img = img.clone();
    for (l, area) in areas.iter().enumerate() {
        let scale = p.scale_factor.powi(l as i32);
        if l > 0 {
            level_img = img.downscaled(scale);
        }
        let n = ((p.max_features as f64 * area / total).round() as usize).max(1);
        let kept = spread(corners(&level_img, p.fast_threshold), n, p.grid, level_img.width, level_img.height);
        if kept.is_empty() {
            continue;
        }
        let smooth = level_img.smoothed();
        for k in kept {
            let angle_rad = orientation(&level_img, k.x, k.y);
            out.descriptors.push(describe(&smooth, level_img.width, k.x, k.y, angle_rad));
            out.keypoints.push(Keypoint {
                x: ((k.x as f64 + 0.5) * scale - 0.5) as f32,
                y: ((k.y as f64 + 0.5) * scale - 0.5) as f32,
                level: l as u8,
                angle_rad,
                response: k.response,
            });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A seeded texture of random blobs (smooth, corner-rich), `w` x `h`.
    pub(crate) fn texture(w: usize, h: usize, seed: u64) -> Gray {
        let mut s = seed;
        let mut next = || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (s >> 33) as f64 / (1u64 << 31) as f64
        };
        let blobs: Vec<[f64; 4]> =
            (0..w * h / 150).map(|_| [next() * w as f64, next() * h as f64, 2.0 + 6.0 * next(), next()]).collect();
        let mut data = vec![0u8; w * h];
        let mut acc = vec![0.0f64; w * h];
        for b in &blobs {
            let r = b[2];
            let (x0, x1) = ((b[0] - r).max(0.0) as usize, ((b[0] + r) as usize).min(w - 1));
            let (y0, y1) = ((b[1] - r).max(0.0) as usize, ((b[1] + r) as usize).min(h - 1));
            for y in y0..=y1 {
                for x in x0..=x1 {
                    if (x as f64 - b[0]).hypot(y as f64 - b[1]) <= r {
                        acc[y * w + x] = b[3];
                    }
                }
            }
        }
        for (d, a) in data.iter_mut().zip(&acc) {
            *d = (40.0 + 170.0 * a) as u8;
        }
        Gray { width: w, height: h, data }
    }

    /// The image turned by 180 degrees.
    fn turned(img: &Gray) -> Gray {
        let mut data = img.data.clone();
        data.reverse();
        Gray { data, ..img.clone() }
    }

    #[test]
    fn fast_finds_the_corner_of_a_square_and_not_its_edges() {
        let (w, h) = (64, 64);
        let mut data = vec![50u8; w * h];
        for y in 32..64 {
            for x in 32..64 {
                data[y * w + x] = 200;
            }
        }
        let img = Gray { width: w, height: h, data };
        let c = corners(&img, 20);
        assert!(!c.is_empty(), "no corner found");
        for k in &c {
            assert!((k.x as i32 - 32).abs() <= 2 && (k.y as i32 - 32).abs() <= 2, "corner at {},{}", k.x, k.y);
        }
    }

    #[test]
    fn keypoints_are_spread_and_capped() {
        let img = texture(640, 480, 7);
        let p = OrbParams { max_features: 800, ..OrbParams::default() };
        let f = orb(&img, &p);
        assert!(f.keypoints.len() > 600 && f.keypoints.len() <= 820, "{} keypoints", f.keypoints.len());
        assert_eq!(f.keypoints.len(), f.descriptors.len());
        // Every quarter of the image holds keypoints.
        for (qx, qy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
            let n = f.keypoints.iter().filter(|k| (k.x >= 320.0) as i32 == qx && (k.y >= 240.0) as i32 == qy).count();
            assert!(n > 100, "quarter {qx},{qy}: {n}");
        }
    }

    #[test]
    fn descriptors_survive_a_half_turn() {
        // Adjacent lawnmower lines see the ground turned by 180 degrees: a keypoint and its
        // turned twin must describe alike (rotation invariance), unlike unrelated ones.
        let img = texture(320, 240, 11);
        let (a, b) = (orb(&img, &OrbParams::default()), orb(&turned(&img), &OrbParams::default()));
        let (mut twins, mut close) = (0, 0);
        for (ka, da) in a.keypoints.iter().zip(&a.descriptors).filter(|(k, _)| k.level == 0) {
            let want = (319.0 - ka.x, 239.0 - ka.y);
            let Some((_, db)) = b
                .keypoints
                .iter()
                .zip(&b.descriptors)
                .find(|(kb, _)| kb.level == 0 && (kb.x - want.0).abs() < 0.5 && (kb.y - want.1).abs() < 0.5)
            else {
                continue;
            };
            twins += 1;
            if hamming(da, db) < 64 {
                close += 1;
            }
        }
        assert!(twins > 50, "{twins} twins");
        assert!(close as f64 > 0.8 * twins as f64, "{close} of {twins} twins within 64 bits");
        // Unrelated descriptors differ in about half their bits.
        let mean: f64 = a.descriptors.windows(2).map(|w| f64::from(hamming(&w[0], &w[1]))).sum::<f64>()
            / (a.descriptors.len() - 1) as f64;
        assert!((100.0..156.0).contains(&mean), "mean distance of neighbours in the list {mean}");
    }

    #[test]
    fn gray_is_bt601_luma() {
        let g = Gray::from_rgb8(3, 1, &[255, 0, 0, 0, 255, 0, 0, 0, 255]);
        assert_eq!(g.data, vec![76, 150, 29]);
    }
}
