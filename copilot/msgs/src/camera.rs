//! The one pinhole camera model of the project (thesis Eq. 2.1), for every camera: the
//! stereo pair (Eq. 2.3-2.4), the thermal camera (K_tau, Eq. 2.5) and the mapping camera
//! (K_mapping, Eq. 2.6), and the depth maps that cull occluded landmarks.
//!
//! Camera frame: x right, y down, z along the optical axis. Pixels in OpenCV's convention:
//! `(0, 0)` is the centre of the top-left pixel, `u` grows right and `v` down.

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// `body_from_camera` for a camera on the body's x-z plane: columns are the camera's x
/// (right), y (down) and z (optical axis) in body FRD, for an optical axis `pitch_down_deg`
/// below body forward (90: nadir, the image's top towards the nose).
pub fn body_from_camera(pitch_down_deg: f64) -> Matrix3<f64> {
    let p = pitch_down_deg.to_radians();
    let z = Vector3::new(p.cos(), 0.0, p.sin());
    let x = Vector3::new(0.0, 1.0, 0.0);
    let y = z.cross(&x);
    Matrix3::from_columns(&[x, y, z])
}

/// Intrinsics and image size of an undistorted pinhole camera.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pinhole {
    /// Focal length along x, px.
    pub fx_px: f64,
    /// Focal length along y, px.
    pub fy_px: f64,
    /// Principal point x, px.
    pub cx_px: f64,
    /// Principal point y, px.
    pub cy_px: f64,
    /// Image width, px.
    pub width_px: u32,
    /// Image height, px.
    pub height_px: u32,
}

impl Pinhole {
    /// From an intrinsic matrix `K` given by rows (the calibration files' form; skew
    /// ignored) and the image size.
    pub fn from_k(k: &[[f64; 3]; 3], width_px: u32, height_px: u32) -> Pinhole {
        Pinhole { fx_px: k[0][0], fy_px: k[1][1], cx_px: k[0][2], cy_px: k[1][2], width_px, height_px }
    }

    /// `K`.
    pub fn k(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx_px, 0.0, self.cx_px, 0.0, self.fy_px, self.cy_px, 0.0, 0.0, 1.0)
    }

    /// Eq. 2.1: `[u, v, 1]^T ~ K [x, y, z]^T` for a point in the camera frame at least
    /// `min_depth_m` in front of the camera (else `None`).
    pub fn project(&self, p_in_camera: &Vector3<f64>, min_depth_m: f64) -> Option<[f64; 2]> {
        if !(p_in_camera.z >= min_depth_m) {
            return None;
        }
        Some([
            self.fx_px * p_in_camera.x / p_in_camera.z + self.cx_px,
            self.fy_px * p_in_camera.y / p_in_camera.z + self.cy_px,
        ])
    }

    /// The inverse of Eq. 2.1: the direction (camera frame, `z = 1`) of pixel `[u, v]`.
    pub fn ray(&self, px: [f64; 2]) -> Vector3<f64> {
        Vector3::new((px[0] - self.cx_px) / self.fx_px, (px[1] - self.cy_px) / self.fy_px, 1.0)
    }

    /// True when `[u, v]` lies on the image (within its outer pixel edges).
    pub fn contains(&self, px: [f64; 2]) -> bool {
        (-0.5..self.width_px as f64 - 0.5).contains(&px[0]) && (-0.5..self.height_px as f64 - 0.5).contains(&px[1])
    }
}

/// Lens distortion in OpenCV's Brown-Conrady form ("plumb_bob" in ROS and Foxglove):
/// coefficients `[k1, k2, p1, p2, k3]`. For an undistorted normalised point `(x, y)`
/// (`z = 1`), `r^2 = x^2 + y^2` and
/// `x_d = x (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2)`,
/// `y_d = y (1 + k1 r^2 + k2 r^4 + k3 r^6) + p1 (r^2 + 2 y^2) + 2 p2 x y`;
/// a distorted pixel is `K [x_d, y_d, 1]^T`. All zeros is the pinhole itself.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Distortion(pub [f64; 5]);

impl Distortion {
    /// True when every coefficient is zero.
    pub fn is_none(&self) -> bool {
        self.0.iter().all(|c| *c == 0.0)
    }

    /// Undistorted normalised coordinates to distorted ones (the forward model above).
    pub fn distort(&self, x: f64, y: f64) -> [f64; 2] {
        let [k1, k2, p1, p2, k3] = self.0;
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        [
            x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        ]
    }

    /// Distorted normalised coordinates back to undistorted ones, by the fixed-point
    /// iteration OpenCV's `undistortPoints` uses (converges for the mild distortion of
    /// mapping lenses; 20 iterations leave well under 1e-6 of the normalised radius there).
    pub fn undistort(&self, xd: f64, yd: f64) -> [f64; 2] {
        let [k1, k2, p1, p2, k3] = self.0;
        let (mut x, mut y) = (xd, yd);
        for _ in 0..20 {
            let r2 = x * x + y * y;
            let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
            let dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
            let dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
            x = (xd - dx) / radial;
            y = (yd - dy) / radial;
        }
        [x, y]
    }

    /// A camera-frame point to distorted pixels through `k`, `None` closer than
    /// `min_depth_m` in front.
    pub fn project(&self, k: &Pinhole, p_in_camera: &Vector3<f64>, min_depth_m: f64) -> Option<[f64; 2]> {
        if !(p_in_camera.z >= min_depth_m) {
            return None;
        }
        let [x, y] = self.distort(p_in_camera.x / p_in_camera.z, p_in_camera.y / p_in_camera.z);
        Some([k.fx_px * x + k.cx_px, k.fy_px * y + k.cy_px])
    }

    /// The direction (camera frame, `z = 1`) of distorted pixel `[u, v]` through `k`.
    pub fn ray(&self, k: &Pinhole, px: [f64; 2]) -> Vector3<f64> {
        let [x, y] = self.undistort((px[0] - k.cx_px) / k.fx_px, (px[1] - k.cy_px) / k.fy_px);
        Vector3::new(x, y, 1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distortion_inverts_and_matches_the_plumb_bob_formula() {
        let d = Distortion([-0.12, 0.09, 5e-4, -3e-4, 0.0]);
        // A hand-evaluated point: x = 0.5, y = -0.3, r^2 = 0.34.
        let [xd, yd] = d.distort(0.5, -0.3);
        let radial = 1.0 - 0.12 * 0.34 + 0.09 * 0.34 * 0.34;
        assert!((xd - (0.5 * radial + 2.0 * 5e-4 * 0.5 * -0.3 - 3e-4 * (0.34 + 0.5))).abs() < 1e-15);
        assert!((yd - (-0.3 * radial + 5e-4 * (0.34 + 0.18) - 2.0 * 3e-4 * 0.5 * -0.3)).abs() < 1e-15);
        for (x, y) in [(0.0, 0.0), (0.55, 0.38), (-0.46, 0.37), (0.1, -0.4)] {
            let [xd, yd] = d.distort(x, y);
            let [xu, yu] = d.undistort(xd, yd);
            assert!((xu - x).abs() < 1e-9 && (yu - y).abs() < 1e-9, "{x} {y} -> {xu} {yu}");
        }
        let k = Pinhole::from_k(&[[631.06, 0.0, 289.03], [0.0, 629.19, 236.63], [0.0, 0.0, 1.0]], 640, 480);
        let p = Vector3::new(3.0, -2.0, 7.0);
        let px = d.project(&k, &p, 0.1).expect("in front");
        assert!((d.ray(&k, px) * 7.0 - p).norm() < 1e-8);
        assert!(Distortion::default().is_none() && !d.is_none());
        assert_eq!(Distortion::default().project(&k, &p, 0.1), k.project(&p, 0.1));
    }

    #[test]
    fn projection_and_ray_invert_each_other_and_match_k() {
        let cam = Pinhole::from_k(&[[700.0, 0.0, 319.5], [0.0, 690.0, 255.5], [0.0, 0.0, 1.0]], 640, 512);
        let p = Vector3::new(1.2, -0.4, 7.0);
        let px = cam.project(&p, 0.0).expect("in front");
        let hom = cam.k() * p;
        assert!((px[0] - hom.x / hom.z).abs() < 1e-12 && (px[1] - hom.y / hom.z).abs() < 1e-12);
        let back = cam.ray(px) * p.z;
        assert!((back - p).norm() < 1e-12);
        assert!(cam.project(&Vector3::new(0.0, 0.0, -1.0), 0.0).is_none());
        assert!(
            cam.project(&Vector3::new(0.0, 0.0, 0.2), 0.2).is_some()
                && cam.project(&Vector3::new(0.0, 0.0, 0.19), 0.2).is_none()
        );
        assert!(cam.contains([0.0, 0.0]) && cam.contains([639.4, 511.4]) && !cam.contains([639.6, 10.0]));
        assert_eq!(cam.project(&Vector3::z(), 0.0), Some([319.5, 255.5]));
    }
}
