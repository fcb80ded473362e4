//! Georeferencing by a 2D affine transformation (thesis 4.5, Eq. 4.5) estimated with the
//! thesis's simplified RANSAC: sample three point pairs, solve the transform through them,
//! count the pairs it maps within a threshold, keep the best, refit on its inliers.
//!
//! In the thesis the reconstruction (Bundler's) lives in an arbitrary frame and this
//! transform ties it to the world from the camera centres' GPS positions. Here the bundle
//! adjustment is solved in the world's frame already (the geotags are its priors,
//! [`super::adjust`]), so the map does not need it for that; the mapper still estimates it
//! between the adjusted and the geotagged camera centres and reports it
//! ([`super::MapReport::georef`]) as the thesis's check that the two agree: a rotation
//! near 0, scales near 1, a shift near 0 and the geotags' scatter as its residual; a
//! reconstruction that drifted from its geotags shows there. That one is not applied.
//!
//! With ground control points ([`super::ControlPoint`], [`super::Mapper::build_with_control`])
//! the same estimation runs between where the map shows each point and where it was
//! surveyed (the thesis's world <-> map transform from control points), and that one is
//! applied: the mosaic is drawn through it. It removes what the geotags cannot: a receiver's
//! bias, the same metres on every image.

use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};
use serde::Serialize;

/// `dst = a src + t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Affine {
    /// The linear part.
    pub a: Matrix2<f64>,
    /// The shift.
    pub t: Vector2<f64>,
}

impl Affine {
    /// Applies it.
    pub fn apply(&self, p: [f64; 2]) -> [f64; 2] {
        let q = self.a * Vector2::from(p) + self.t;
        [q.x, q.y]
    }

    /// Through three pairs exactly, `None` when they are collinear.
    fn through(src: &[[f64; 2]; 3], dst: &[[f64; 2]; 3]) -> Option<Affine> {
        let m = Matrix3::from_fn(|r, c| if c < 2 { src[r][c] } else { 1.0 });
        let inv = m.try_inverse()?;
        let (x, y) = (inv * Vector3::from_fn(|r, _| dst[r][0]), inv * Vector3::from_fn(|r, _| dst[r][1]));
        Some(Affine { a: Matrix2::new(x[0], x[1], y[0], y[1]), t: Vector2::new(x[2], y[2]) })
    }

    /// A pure shift.
    pub fn shift(t: [f64; 2]) -> Affine {
        Affine { a: Matrix2::identity(), t: Vector2::from(t) }
    }

    /// The inverse, `None` when singular.
    pub fn inverse(&self) -> Option<Affine> {
        let a = self.a.try_inverse()?;
        Some(Affine { a, t: -(a * self.t) })
    }

    /// Least squares through many pairs.
    fn fit(src: &[[f64; 2]], dst: &[[f64; 2]]) -> Option<Affine> {
        let mut ata = Matrix3::zeros();
        let (mut bx, mut by) = (Vector3::zeros(), Vector3::zeros());
        for (s, d) in src.iter().zip(dst) {
            let row = Vector3::new(s[0], s[1], 1.0);
            ata += row * row.transpose();
            bx += row * d[0];
            by += row * d[1];
        }
        let inv = ata.try_inverse()?;
        let (x, y) = (inv * bx, inv * by);
        Some(Affine { a: Matrix2::new(x[0], x[1], y[0], y[1]), t: Vector2::new(x[2], y[2]) })
    }
}

/// Eq. 4.5's parameters of an affine, and how well it fits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Eq45 {
    /// Rotation alpha, deg.
    pub alpha_deg: f64,
    /// Scale along x.
    pub sx: f64,
    /// Scale along y.
    pub sy: f64,
    /// Shift x0 (north), m.
    pub x0_m: f64,
    /// Shift y0 (east), m.
    pub y0_m: f64,
    /// What Eq. 4.5 has no parameter for: the shear left after the rotation and scales.
    pub shear: f64,
    /// Pairs within the threshold.
    pub inliers: usize,
    /// Pairs in all.
    pub pairs: usize,
    /// RMS residual of the inliers, m.
    pub rms_m: f64,
}

/// Eq. 4.5's parameters: `a = R(alpha) [[sx, k], [0, sy]]`, `k` the shear.
pub fn eq45(f: &Affine) -> (f64, f64, f64, f64) {
    let c0 = f.a.column(0);
    let alpha = c0.y.atan2(c0.x);
    let (s, c) = alpha.sin_cos();
    let r_inv = Matrix2::new(c, s, -s, c);
    let u = r_inv * f.a;
    (alpha.to_degrees(), u[(0, 0)], u[(1, 1)], u[(0, 1)])
}

/// The thesis's simplified RANSAC for `dst ~ affine(src)`, deterministic for a seed:
/// `iterations` samples of three pairs, inliers within `threshold`, the best refitted on
/// its inliers; `None` with fewer than three pairs or all of them collinear.
pub fn ransac(
    src: &[[f64; 2]],
    dst: &[[f64; 2]],
    threshold: f64,
    iterations: usize,
    seed: u64,
) -> Option<(Affine, Eq45)> {
    let n = src.len();
    if n < 3 || dst.len() != n {
        return None;
    }
    let mut state = seed ^ 0x1357_9BDF_2468_ACE0;
    let mut next = move |m: usize| {
        state = state.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
        ((state >> 33) as usize) % m
    };
    let inliers_of = |f: &Affine| -> Vec<usize> {
        (0..n).filter(|&k| (Vector2::from(f.apply(src[k])) - Vector2::from(dst[k])).norm() <= threshold).collect()
    };
    let mut best: Vec<usize> = Vec::new();
    for _ in 0..iterations {
        let (i, j, k) = (next(n), next(n), next(n));
        if i == j || j == k || i == k {
            continue;
        }
        let Some(f) = Affine::through(&[src[i], src[j], src[k]], &[dst[i], dst[j], dst[k]]) else { continue };
        let inl = inliers_of(&f);
        if inl.len() > best.len() {
            best = inl;
        }
    }
    if best.len() < 3 {
        return None;
    }
    let (s, d): (Vec<_>, Vec<_>) = best.iter().map(|&k| (src[k], dst[k])).unzip();
    let f = Affine::fit(&s, &d)?;
    let inl = inliers_of(&f);
    let ss: f64 = inl.iter().map(|&k| (Vector2::from(f.apply(src[k])) - Vector2::from(dst[k])).norm_squared()).sum();
    let (alpha_deg, sx, sy, shear) = eq45(&f);
    let eq = Eq45 {
        alpha_deg,
        sx,
        sy,
        x0_m: f.t.x,
        y0_m: f.t.y,
        shear,
        inliers: inl.len(),
        pairs: n,
        rms_m: (ss / inl.len().max(1) as f64).sqrt(),
    };
    Some((f, eq))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ransac_recovers_eq_4_5_through_outliers() {
        // 12 deg, scales 1.02 and 0.98, a shift; every fifth pair an outlier.
        let (a, sx, sy) = (12f64.to_radians(), 1.02, 0.98);
        let truth = |p: [f64; 2]| {
            [sx * p[0] * a.cos() - sy * p[1] * a.sin() + 5.0, sx * p[0] * a.sin() + sy * p[1] * a.cos() - 3.0]
        };
        let src: Vec<[f64; 2]> = (0..50).map(|k| [f64::from(k % 10) * 7.0, f64::from(k / 10) * 9.0]).collect();
        let dst: Vec<[f64; 2]> = src
            .iter()
            .enumerate()
            .map(|(k, p)| if k % 5 == 0 { [p[0] + 30.0, p[1] - 20.0] } else { truth(*p) })
            .collect();
        let (_, e) = ransac(&src, &dst, 0.5, 200, 1).expect("estimated");
        assert_eq!((e.inliers, e.pairs), (40, 50));
        assert!((e.alpha_deg - 12.0).abs() < 1e-9 && (e.sx - sx).abs() < 1e-9 && (e.sy - sy).abs() < 1e-9, "{e:?}");
        assert!((e.x0_m - 5.0).abs() < 1e-9 && (e.y0_m + 3.0).abs() < 1e-9 && e.shear.abs() < 1e-9 && e.rms_m < 1e-9);
        assert!(ransac(&src[..2], &dst[..2], 0.5, 10, 1).is_none());
    }
}
