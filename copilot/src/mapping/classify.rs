//! Map classification (thesis 4.7): a pixel-level minimum-Mahalanobis-distance classifier
//! in HSV (Eq. 4.6) over the thesis's five classes, learned from labelled samples, then the
//! per-class morphology (4.7.3) and the stitching of the classes into one map (4.7.4).
//!
//! **HSV.** Hue in degrees (0-360), saturation and value in 0-1 (OpenCV's definitions,
//! unscaled). Hue is an angle: a class's mean hue is the circular mean of its samples and a
//! pixel's hue enters the distance as its wrapped difference from that mean, so reds near
//! 0 and 360 degrees are one class, not two.
//!
//! **The singular pixels** (the thesis's two artificial classes): black (value below
//! `black_value`) and white (value above `white_value` with saturation below
//! `white_saturation`) have no usable hue; they take the most popular class around them.
//!
//! **Morphology and stitching.** Each class's binary layer is closed (dilated, then eroded)
//! by its own radius: houses the most (4.7.3: "a more aggressive close brings them up"),
//! the textured classes a little. The closed layers are stitched in a fixed order, later
//! ones over earlier ones (vegetation, soil, concrete, water, houses), so every pixel has
//! exactly one class. Regions smaller than `min_area_m2` are then removed and, like the
//! singular pixels, take the most popular class around them (this also fills the small
//! holes the thesis's fill operator fills in water).

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// The thesis's five classes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Class {
    /// Vegetation, wood, grassland, fields.
    Vegetation,
    /// Concrete: streets, grey-roof buildings, man-made structures.
    Concrete,
    /// Houses, coloured roofs.
    Houses,
    /// Land, soil, bare earth (and debris).
    Soil,
    /// Water.
    Water,
}

impl Class {
    /// Every class, in the stitching order (later over earlier).
    pub const STITCH_ORDER: [Class; 5] = [Class::Vegetation, Class::Soil, Class::Concrete, Class::Water, Class::Houses];

    /// Every class, in index order.
    pub const ALL: [Class; 5] = [Class::Vegetation, Class::Concrete, Class::Houses, Class::Soil, Class::Water];

    /// Its index in [`Class::ALL`].
    pub fn index(self) -> usize {
        self as usize
    }

    /// Its name.
    pub fn name(self) -> &'static str {
        match self {
            Class::Vegetation => "vegetation",
            Class::Concrete => "concrete",
            Class::Houses => "houses",
            Class::Soil => "soil",
            Class::Water => "water",
        }
    }

    /// The colour of its layer in the classified map (4.7.4).
    pub fn colour(self) -> [u8; 3] {
        match self {
            Class::Vegetation => [40, 160, 40],
            Class::Concrete => [150, 150, 150],
            Class::Houses => [200, 40, 40],
            Class::Soil => [200, 170, 90],
            Class::Water => [40, 90, 220],
        }
    }
}

/// The classifier's parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClassifyParams {
    /// Value below which a pixel is black (singular), 0-1.
    pub black_value: f64,
    /// Value above which a pixel of low saturation is white (singular), 0-1.
    pub white_value: f64,
    /// Saturation below which a bright pixel is white, 0-1.
    pub white_saturation: f64,
    /// Closing radius per class, in [`Class::ALL`]'s order, m.
    pub close_m: [f64; 5],
    /// Regions smaller than this are removed (and refilled from around them), m^2.
    pub min_area_m2: f64,
}

impl Default for ClassifyParams {
    fn default() -> ClassifyParams {
        ClassifyParams {
            black_value: 0.08,
            white_value: 0.95,
            white_saturation: 0.06,
            close_m: [0.3, 0.3, 0.8, 0.3, 0.3],
            min_area_m2: 2.0,
        }
    }
}

impl ClassifyParams {
    /// What is wrong with the parameters, if anything.
    pub fn problem(&self) -> Option<String> {
        let unit = |v: f64| (0.0..=1.0).contains(&v);
        if !(unit(self.black_value) && unit(self.white_value) && unit(self.white_saturation)) {
            return Some("black_value, white_value and white_saturation must be in 0..=1".into());
        }
        if self.close_m.iter().any(|r| !(0.0..=20.0).contains(r)) || !(0.0..=10_000.0).contains(&self.min_area_m2) {
            return Some("close_m must be 0..=20 m each and min_area_m2 0..=10000".into());
        }
        None
    }
}

/// RGB to HSV: hue in degrees, saturation and value in 0-1.
pub fn hsv(rgb: [u8; 3]) -> [f64; 3] {
    let [r, g, b] = rgb.map(|c| f64::from(c) / 255.0);
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let d = max - min;
    let h = if d <= 0.0 {
        0.0
    } else if max == r {
        60.0 * ((g - b) / d).rem_euclid(6.0)
    } else if max == g {
        60.0 * ((b - r) / d + 2.0)
    } else {
        60.0 * ((r - g) / d + 4.0)
    };
    [h, if max > 0.0 { d / max } else { 0.0 }, max]
}

/// Wrapped hue difference, degrees in (-180, 180].
fn hue_diff(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(360.0);
    if d > 180.0 { d - 360.0 } else { d }
}

/// One class's statistics in HSV.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ClassStats {
    /// The class.
    pub class: Class,
    /// Mean hue (circular, deg), saturation and value.
    pub mean: [f64; 3],
    /// Standard deviations (hue as wrapped differences).
    pub sigma: [f64; 3],
    /// Samples it was learned from.
    pub samples: usize,
    #[serde(skip)]
    inv_cov: Matrix3<f64>,
}

impl ClassStats {
    /// The offset of a pixel's HSV from the mean (hue wrapped).
    fn offset(&self, p: &[f64; 3]) -> Vector3<f64> {
        Vector3::new(hue_diff(p[0], self.mean[0]), p[1] - self.mean[1], p[2] - self.mean[2])
    }

    /// Eq. 4.6 squared.
    pub fn distance2(&self, p: &[f64; 3]) -> f64 {
        let x = self.offset(p);
        (x.transpose() * self.inv_cov * x)[0]
    }
}

/// The minimum-distance classifier.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Classifier {
    /// Its parameters.
    pub params: ClassifyParams,
    /// Each class that had samples.
    pub stats: Vec<ClassStats>,
}

/// Fewest samples a class needs.
const MIN_SAMPLES: usize = 20;

impl Classifier {
    /// Learns each class's mean and covariance from labelled RGB samples (singular ones are
    /// skipped); a class with fewer than 20 samples is not used.
    pub fn learn(samples: &[(Class, [u8; 3])], params: ClassifyParams) -> Result<Classifier, String> {
        let mut stats = Vec::new();
        for class in Class::ALL {
            let px: Vec<[f64; 3]> = samples
                .iter()
                .filter(|(c, _)| *c == class)
                .map(|(_, rgb)| hsv(*rgb))
                .filter(|p| !singular(&params, p))
                .collect();
            if px.len() < MIN_SAMPLES {
                continue;
            }
            let n = px.len() as f64;
            let (s, c) =
                px.iter().fold((0.0, 0.0), |(s, c), p| (s + p[0].to_radians().sin(), c + p[0].to_radians().cos()));
            let hue = s.atan2(c).to_degrees().rem_euclid(360.0);
            let mean = [hue, px.iter().map(|p| p[1]).sum::<f64>() / n, px.iter().map(|p| p[2]).sum::<f64>() / n];
            let mut probe =
                ClassStats { class, mean, sigma: [0.0; 3], samples: px.len(), inv_cov: Matrix3::identity() };
            let mut cov = Matrix3::zeros();
            for p in &px {
                let x = probe.offset(p);
                cov += x * x.transpose() / n;
            }
            // A floor per axis (2 deg, 0.01, 0.01): a perfectly uniform sample must not make
            // the covariance singular.
            cov += Matrix3::from_diagonal(&Vector3::new(4.0, 1e-4, 1e-4));
            probe.sigma = [cov[(0, 0)].sqrt(), cov[(1, 1)].sqrt(), cov[(2, 2)].sqrt()];
            probe.inv_cov =
                cov.try_inverse().ok_or_else(|| format!("{}: its samples' covariance is singular", class.name()))?;
            stats.push(probe);
        }
        if stats.len() < 2 {
            return Err(format!("at least two classes need {MIN_SAMPLES} samples each (got {})", stats.len()));
        }
        Ok(Classifier { params, stats })
    }

    /// The nearest class of one pixel, `None` when it is singular (black or white).
    pub fn pixel(&self, rgb: [u8; 3]) -> Option<Class> {
        let p = hsv(rgb);
        if singular(&self.params, &p) {
            return None;
        }
        self.stats.iter().min_by(|a, b| a.distance2(&p).total_cmp(&b.distance2(&p))).map(|s| s.class)
    }

    /// Classifies an RGBA map (alpha 0: not classified) of `gsd_m` pixels: per pixel, then
    /// the morphology and the stitching; `None` where the map has no pixel.
    pub fn classify(&self, rgba: &[u8], width: usize, height: usize, gsd_m: f64) -> Vec<Option<Class>> {
        let covered: Vec<bool> = rgba.chunks_exact(4).map(|p| p[3] > 0).collect();
        let raw: Vec<Option<Class>> =
            rgba.chunks_exact(4).map(|p| if p[3] > 0 { self.pixel([p[0], p[1], p[2]]) } else { None }).collect();
        let mut out: Vec<Option<Class>> = raw.clone();
        for class in Class::STITCH_ORDER {
            let r = (self.params.close_m[class.index()] / gsd_m).round() as usize;
            let mask: Vec<bool> = raw.iter().map(|c| *c == Some(class)).collect();
            let closed = erode(&dilate(&mask, width, height, r), width, height, r);
            for (i, c) in closed.iter().enumerate() {
                if *c && covered[i] {
                    out[i] = Some(class);
                }
            }
        }
        let min_px = (self.params.min_area_m2 / (gsd_m * gsd_m)).ceil() as usize;
        remove_small(&mut out, width, height, min_px);
        fill(&mut out, &covered, width, height);
        out
    }
}

fn singular(p: &ClassifyParams, hsv: &[f64; 3]) -> bool {
    hsv[2] < p.black_value || (hsv[2] > p.white_value && hsv[1] < p.white_saturation)
}

/// A square max filter of radius `r` (separable).
fn dilate(m: &[bool], w: usize, h: usize, r: usize) -> Vec<bool> {
    filter(m, w, h, r, true)
}

/// A square min filter of radius `r` (separable).
fn erode(m: &[bool], w: usize, h: usize, r: usize) -> Vec<bool> {
    filter(m, w, h, r, false)
}

/// A square max (`any`) or min filter of radius `r`, by running counts along rows then
/// columns.
fn filter(m: &[bool], w: usize, h: usize, r: usize, any: bool) -> Vec<bool> {
    if r == 0 {
        return m.to_vec();
    }
    let pass = |src: &[bool], len: usize, lines: usize, at: &dyn Fn(usize, usize) -> usize| {
        let mut out = vec![false; src.len()];
        for line in 0..lines {
            let mut count = 0usize;
            // The window [k - r, k + r] clipped to the line; edges count as set for the
            // min filter (no erosion from outside the map).
            let value = |k: isize| if k < 0 || k >= len as isize { !any } else { src[at(line, k as usize)] };
            for k in -(r as isize)..=(r as isize) {
                count += usize::from(value(k));
            }
            for k in 0..len {
                out[at(line, k)] = if any { count > 0 } else { count == 2 * r + 1 };
                count -= usize::from(value(k as isize - r as isize));
                count += usize::from(value(k as isize + r as isize + 1));
            }
        }
        out
    };
    let rows = pass(m, w, h, &|line, k| line * w + k);
    pass(&rows, h, w, &|line, k| k * w + line)
}

/// Removes (sets to `None`) the 4-connected regions of one class smaller than `min_px`.
fn remove_small(c: &mut [Option<Class>], w: usize, h: usize, min_px: usize) {
    let mut seen = vec![false; c.len()];
    let mut stack = Vec::new();
    let mut region = Vec::new();
    for start in 0..c.len() {
        let Some(class) = c[start] else { continue };
        if seen[start] {
            continue;
        }
        seen[start] = true;
        stack.push(start);
        region.clear();
        while let Some(i) = stack.pop() {
            region.push(i);
            let (x, y) = (i % w, i / w);
            let next = [
                (x > 0).then(|| i - 1),
                (x + 1 < w).then(|| i + 1),
                (y > 0).then(|| i - w),
                (y + 1 < h).then(|| i + w),
            ];
            for j in next.into_iter().flatten() {
                if !seen[j] && c[j] == Some(class) {
                    seen[j] = true;
                    stack.push(j);
                }
            }
        }
        if region.len() < min_px {
            for &i in &region {
                c[i] = None;
            }
        }
    }
}

/// Gives every covered pixel without a class the most popular class of its 8 neighbours,
/// pass after pass until none is left (or none can be filled).
fn fill(c: &mut [Option<Class>], covered: &[bool], w: usize, h: usize) {
    let mut todo: Vec<usize> = (0..c.len()).filter(|&i| covered[i] && c[i].is_none()).collect();
    while !todo.is_empty() {
        let mut set = Vec::new();
        let mut left = Vec::new();
        for &i in &todo {
            let (x, y) = ((i % w) as isize, (i / w) as isize);
            let mut votes = [0u32; 5];
            for (dx, dy) in [(-1, -1), (0, -1), (1, -1), (-1, 0), (1, 0), (-1, 1), (0, 1), (1, 1)] {
                let (xx, yy) = (x + dx, y + dy);
                if xx >= 0
                    && yy >= 0
                    && (xx as usize) < w
                    && (yy as usize) < h
                    && let Some(k) = c[yy as usize * w + xx as usize]
                {
                    votes[k.index()] += 1;
                }
            }
            let best = (0..5).max_by_key(|&k| (votes[k], std::cmp::Reverse(k))).filter(|&k| votes[k] > 0);
            match best {
                Some(k) => set.push((i, Class::ALL[k])),
                None => left.push(i),
            }
        }
        if set.is_empty() {
            break;
        }
        for (i, k) in set {
            c[i] = Some(k);
        }
        todo = left;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hsv_matches_opencvs_definition() {
        // OpenCV (8-bit: H/2, S*255, V*255) gives these for pure and mixed colours.
        let cases =
            [([255, 0, 0], [0.0, 1.0, 1.0]), ([0, 255, 0], [120.0, 1.0, 1.0]), ([0, 0, 255], [240.0, 1.0, 1.0])];
        for (rgb, want) in cases {
            let got = hsv(rgb);
            assert!(got.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-9), "{rgb:?}: {got:?}");
        }
        let [h, s, v] = hsv([78, 118, 52]);
        assert!((h - 96.36).abs() < 0.01 && (s - 0.5593).abs() < 1e-3 && (v - 0.4627).abs() < 1e-3, "{h} {s} {v}");
        assert!((hue_diff(350.0, 10.0) + 20.0).abs() < 1e-12 && (hue_diff(10.0, 350.0) - 20.0).abs() < 1e-12);
    }

    #[test]
    fn a_two_class_field_is_classified_and_cleaned() {
        // Grass with a grey road across it and a 3 x 3 grey speck in the grass that the
        // small-region removal takes out.
        let (w, h) = (60, 40);
        let mut rgba = Vec::new();
        let mut truth = Vec::new();
        for y in 0..h {
            for x in 0..w {
                let road = (15..25).contains(&y);
                let speck = (40..43).contains(&x) && (5..8).contains(&y);
                let jitter = ((x * 7 + y * 13) % 11) as u8;
                let rgb =
                    if road || speck { [120 + jitter, 120 + jitter, 118] } else { [70 + jitter, 115 + jitter, 50] };
                rgba.extend([rgb[0], rgb[1], rgb[2], 255]);
                truth.push(if road { Class::Concrete } else { Class::Vegetation });
            }
        }
        let samples: Vec<(Class, [u8; 3])> = (0..w * h)
            .filter(|i| (i / w) < 4 || (16..18).contains(&(i / w)))
            .map(|i| (truth[i], [rgba[i * 4], rgba[i * 4 + 1], rgba[i * 4 + 2]]))
            .collect();
        let c = Classifier::learn(&samples, ClassifyParams::default()).expect("learned");
        assert_eq!(c.stats.len(), 2);
        let out = c.classify(&rgba, w, h, 0.25);
        let right = out.iter().zip(&truth).filter(|(a, b)| **a == Some(**b)).count();
        assert_eq!(right, w * h, "every pixel right after the speck's removal");
        // Black pixels take their surroundings' class.
        let mut dark = rgba.clone();
        for i in 0..5 {
            dark[(30 * w + 10 + i) * 4..][..3].copy_from_slice(&[5, 5, 5]);
        }
        assert_eq!(c.pixel([5, 5, 5]), None);
        assert_eq!(c.classify(&dark, w, h, 0.25)[30 * w + 12], Some(Class::Vegetation));
        assert!(Classifier::learn(&samples[..10], ClassifyParams::default()).is_err());
    }
}
