//! Matching two images' features (thesis 4.2): nearest neighbours by Hamming distance with
//! Lowe's ratio test and a mutual check, then geometric verification by a homography found
//! by RANSAC on the undistorted pixels (the ground is taken as flat, thesis 4.4, so two
//! views of it are related by a homography; relief shows as residuals within the
//! threshold at mapping heights, and beyond it on tall buildings, whose matches are then
//! dropped).

use super::features::{Descriptor, hamming};
use nalgebra::{DMatrix, Matrix3, SMatrix, SVector, Vector3};
use serde::{Deserialize, Serialize};

/// The matcher's parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MatchParams {
    /// Lowe's ratio: the best match's distance under this fraction of the second best's.
    pub ratio: f64,
    /// Hamming distance at most, bits (of 256).
    pub max_distance_bits: u32,
    /// RANSAC's inlier threshold on the transfer error, px.
    pub ransac_threshold_px: f64,
    /// RANSAC's iterations at most.
    pub ransac_iterations: usize,
    /// Inliers a pair needs to be kept.
    pub min_inliers: usize,
}

impl Default for MatchParams {
    fn default() -> MatchParams {
        MatchParams {
            ratio: 0.8,
            max_distance_bits: 64,
            ransac_threshold_px: 2.5,
            ransac_iterations: 2000,
            min_inliers: 30,
        }
    }
}

impl MatchParams {
    /// What is wrong with the parameters, if anything.
    pub fn problem(&self) -> Option<String> {
        if !(self.ratio > 0.0 && self.ratio <= 1.0 && (1..=256).contains(&self.max_distance_bits)) {
            return Some("ratio must be in (0, 1] and max_distance_bits in 1..=256".into());
        }
        if !(self.ransac_threshold_px > 0.0 && self.ransac_threshold_px < 100.0) {
            return Some(format!("ransac_threshold_px must be in (0, 100) px (got {})", self.ransac_threshold_px));
        }
        if !(10..=100_000).contains(&self.ransac_iterations) || self.min_inliers < 8 {
            return Some("ransac_iterations must be 10..=100000 and min_inliers at least 8".into());
        }
        None
    }
}

/// Putative matches `(index in a, index in b)`: mutual nearest neighbours passing the ratio
/// test and the distance cap.
pub fn match_descriptors(a: &[Descriptor], b: &[Descriptor], p: &MatchParams) -> Vec<(usize, usize)> {
    if a.is_empty() || b.is_empty() {
        return Vec::new();
    }
    // Best and second-best distance (and the best's index) from each side.
    let mut best_a = vec![(u32::MAX, u32::MAX, 0usize); a.len()];
    let mut best_b = vec![(u32::MAX, 0usize); b.len()];
    for (i, da) in a.iter().enumerate() {
        let row = &mut best_a[i];
        for (j, db) in b.iter().enumerate() {
            let d = hamming(da, db);
            if d < row.0 {
                *row = (d, row.0, j);
            } else if d < row.1 {
                row.1 = d;
            }
            if d < best_b[j].0 {
                best_b[j] = (d, i);
            }
        }
    }
    best_a
        .iter()
        .enumerate()
        .filter(|&(i, &(d, second, j))| {
            d <= p.max_distance_bits && f64::from(d) < p.ratio * f64::from(second) && best_b[j].1 == i
        })
        .map(|(i, &(_, _, j))| (i, j))
        .collect()
}

/// Applies `h` to a point.
pub fn apply(h: &Matrix3<f64>, p: [f64; 2]) -> Option<[f64; 2]> {
    let q = h * Vector3::new(p[0], p[1], 1.0);
    (q.z.abs() > 1e-12).then(|| [q.x / q.z, q.y / q.z])
}

/// The homography through four correspondences (h33 = 1), `None` when degenerate.
fn four_point(src: &[[f64; 2]; 4], dst: &[[f64; 2]; 4]) -> Option<Matrix3<f64>> {
    let mut a = SMatrix::<f64, 8, 8>::zeros();
    let mut b = SVector::<f64, 8>::zeros();
    for k in 0..4 {
        let ([x, y], [u, v]) = (src[k], dst[k]);
        a.set_row(2 * k, &nalgebra::RowSVector::<f64, 8>::from_row_slice(&[x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y]));
        a.set_row(
            2 * k + 1,
            &nalgebra::RowSVector::<f64, 8>::from_row_slice(&[0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y]),
        );
        b[2 * k] = u;
        b[2 * k + 1] = v;
    }
    let h = a.lu().solve(&b)?;
    let m = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], 1.0);
    (m.determinant().abs() > 1e-9 && m.iter().all(|v| v.is_finite())).then_some(m)
}

/// The least-squares homography through many correspondences (normalised DLT).
fn fit(src: &[[f64; 2]], dst: &[[f64; 2]]) -> Option<Matrix3<f64>> {
    let normaliser = |pts: &[[f64; 2]]| {
        let n = pts.len() as f64;
        let (mx, my) = (pts.iter().map(|p| p[0]).sum::<f64>() / n, pts.iter().map(|p| p[1]).sum::<f64>() / n);
        let spread = pts.iter().map(|p| (p[0] - mx).hypot(p[1] - my)).sum::<f64>() / n;
        let s = if spread > 1e-12 { std::f64::consts::SQRT_2 / spread } else { 1.0 };
        Matrix3::new(s, 0.0, -s * mx, 0.0, s, -s * my, 0.0, 0.0, 1.0)
    };
    let (ts, td) = (normaliser(src), normaliser(dst));
    let mut a = DMatrix::<f64>::zeros(2 * src.len(), 9);
    for (k, (s, d)) in src.iter().zip(dst).enumerate() {
        let [x, y] = apply(&ts, *s)?;
        let [u, v] = apply(&td, *d)?;
        let rows = [[x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y, -u], [0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y, -v]];
        for (r, row) in rows.iter().enumerate() {
            for (c, value) in row.iter().enumerate() {
                a[(2 * k + r, c)] = *value;
            }
        }
    }
    let ata = a.transpose() * &a;
    let eig = ata.symmetric_eigen();
    let (i, _) = eig.eigenvalues.iter().enumerate().min_by(|x, y| x.1.total_cmp(y.1))?;
    let h = eig.eigenvectors.column(i);
    let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    let m = td.try_inverse()? * hn * ts;
    (m[(2, 2)].abs() > 1e-12).then(|| m / m[(2, 2)])
}

/// A verified pair's homography (`b ~ H a`) and the indices of its inliers among the
/// correspondences.
#[derive(Debug, Clone, PartialEq)]
pub struct Verified {
    /// `b ~ H a`.
    pub h: Matrix3<f64>,
    /// Inlier indices into the correspondences.
    pub inliers: Vec<usize>,
}

/// RANSAC for `b ~ H a` over correspondences `(a, b)`, deterministic for a `seed`; `None`
/// with fewer than `min_inliers` inliers.
pub fn ransac_homography(pairs: &[([f64; 2], [f64; 2])], p: &MatchParams, seed: u64) -> Option<Verified> {
    let n = pairs.len();
    if n < p.min_inliers.max(4) {
        return None;
    }
    let mut state = seed ^ 0x243F_6A88_85A3_08D3;
    let mut next = move |m: usize| {
        state = state.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
        ((state >> 33) as usize) % m
    };
    let t2 = p.ransac_threshold_px * p.ransac_threshold_px;
    let count = |h: &Matrix3<f64>| -> Vec<usize> {
        (0..n)
            .filter(|&k| {
                apply(h, pairs[k].0)
                    .is_some_and(|q| (q[0] - pairs[k].1[0]).powi(2) + (q[1] - pairs[k].1[1]).powi(2) <= t2)
            })
            .collect()
    };
    let (mut best, mut iterations, mut k) = (Vec::new(), p.ransac_iterations, 0);
    while k < iterations {
        k += 1;
        let mut idx = [0usize; 4];
        for s in 0..4 {
            idx[s] = loop {
                let c = next(n);
                if !idx[..s].contains(&c) {
                    break c;
                }
            };
        }
        let (src, dst) = (idx.map(|i| pairs[i].0), idx.map(|i| pairs[i].1));
        let Some(h) = four_point(&src, &dst) else { continue };
        let inliers = count(&h);
        if inliers.len() > best.len() {
            best = inliers;
            // Adaptive stop at 99.9 % confidence of an all-inlier sample.
            let w = best.len() as f64 / n as f64;
            let needed = ((1.0 - 0.999f64).ln() / (1.0 - w.powi(4)).max(1e-12).ln()).ceil();
            if needed.is_finite() && needed >= 0.0 {
                iterations = iterations.min(needed as usize + 1);
            }
        }
    }
    // Refit on the inliers, twice (the refit's inliers may grow).
    let mut h = None;
    for _ in 0..2 {
        if best.len() < p.min_inliers.max(4) {
            return None;
        }
        let (src, dst): (Vec<_>, Vec<_>) = best.iter().map(|&i| pairs[i]).unzip();
        let refit = fit(&src, &dst)?;
        best = count(&refit);
        h = Some(refit);
    }
    let h = h?;
    (best.len() >= p.min_inliers).then_some(Verified { h, inliers: best })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ransac_recovers_a_homography_through_outliers() {
        let h = Matrix3::new(0.98, -0.17, 40.0, 0.17, 0.98, -12.0, 1e-5, -2e-5, 1.0);
        let mut s = 3u64;
        let mut r = || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut pairs = Vec::new();
        for k in 0..300 {
            let a = [r() * 640.0, r() * 480.0];
            let b = if k % 3 == 0 {
                [r() * 640.0, r() * 480.0]
            } else {
                let q = apply(&h, a).expect("finite");
                [q[0] + 0.5 * (r() - 0.5), q[1] + 0.5 * (r() - 0.5)]
            };
            pairs.push((a, b));
        }
        let v = ransac_homography(&pairs, &MatchParams::default(), 1).expect("verified");
        assert_eq!(v.inliers.len(), 200, "every true match and no outlier (a random point lands within 2.5 px rarely)");
        assert!(v.inliers.iter().all(|i| i % 3 != 0));
        for a in [[0.0, 0.0], [640.0, 480.0], [320.0, 100.0]] {
            let (p, q) = (apply(&v.h, a).expect("finite"), apply(&h, a).expect("finite"));
            assert!((p[0] - q[0]).hypot(p[1] - q[1]) < 0.2, "{p:?} vs {q:?}");
        }
        // Too few true matches: refused.
        let few: Vec<_> =
            pairs.iter().copied().enumerate().filter(|(k, _)| k % 3 == 0 || *k < 20).map(|(_, p)| p).collect();
        assert!(ransac_homography(&few, &MatchParams::default(), 1).is_none());
    }

    #[test]
    fn mutual_ratio_matching_keeps_distinct_pairs_only() {
        let d = |bits: &[usize]| {
            let mut x = [0u64; 4];
            for &b in bits {
                x[b / 64] |= 1 << (b % 64);
            }
            x
        };
        let a = vec![d(&[1, 2, 3]), d(&(0..128).collect::<Vec<_>>()), d(&[200, 201])];
        // b0 is a's 0 with one bit off; b1 and b2 are equally near a's 2 (ambiguous).
        let b = vec![d(&[1, 2]), d(&[200, 201, 202]), d(&[200, 201, 203])];
        let m = match_descriptors(&a, &b, &MatchParams::default());
        assert_eq!(m, vec![(0, 0)]);
    }
}
