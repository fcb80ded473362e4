//! Camera calibration files (K, mount, rate) and camera poses.

use nalgebra::{Matrix3, Matrix4, Rotation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// A camera's calibration file (`assets/calibration/flir_tau2.toml`, `mapping_camera.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraCalibration {
    /// Image width, px.
    pub width_px: u32,
    /// Image height, px.
    pub height_px: u32,
    /// Intrinsics (Eq. 2.5 / 2.6), rows.
    pub k: [[f64; 3]; 3],
    /// Frame rate, Hz.
    pub rate_hz: f64,
    /// Bits per pixel of the output.
    pub bits: u32,
    /// Camera position in the body frame (FRD), m.
    pub position_m: [f64; 3],
    /// Optical axis below the body's forward axis, deg (thesis mount: 30, i.e. 60 deg up
    /// from the vertical).
    pub pitch_down_from_horizontal_deg: f64,
    /// NETD at 300 K, mK.
    pub netd_mk: f64,
    /// Lens distortion, OpenCV's `[k1, k2, p1, p2, k3]` ([`msgs::camera::Distortion`]);
    /// none when the file leaves it out.
    #[serde(default)]
    pub distortion: [f64; 5],
    /// The lens's f-number (thermal cameras: their diffraction blur).
    #[serde(default)]
    pub f_number: Option<f64>,
    /// The detector's pixel pitch, um.
    #[serde(default)]
    pub pixel_pitch_um: Option<f64>,
}

pub(crate) fn parse_calibration(text: &str, name: &str) -> CameraCalibration {
    match toml::from_str(text) {
        Ok(c) => c,
        Err(e) => panic!("{name} is part of the build and must parse: {e}"),
    }
}

/// The Tau2 calibration shipped in `assets/calibration/flir_tau2.toml` (K_tau, Eq. 2.5).
pub fn flir_tau2_calibration() -> CameraCalibration {
    parse_calibration(include_str!("../../../assets/calibration/flir_tau2.toml"), "assets/calibration/flir_tau2.toml")
}

/// A DJI Zenmuse XT2-like camera with the 25 mm lens (`assets/calibration/zenmuse_xt2_25mm.toml`):
/// the camera of the HIT-UAV dataset.
pub fn zenmuse_xt2_25mm_calibration() -> CameraCalibration {
    parse_calibration(
        include_str!("../../../assets/calibration/zenmuse_xt2_25mm.toml"),
        "assets/calibration/zenmuse_xt2_25mm.toml",
    )
}

/// The mapping camera calibration in `assets/calibration/mapping_camera.toml` (Eq. 2.6).
pub fn mapping_camera_calibration() -> CameraCalibration {
    parse_calibration(
        include_str!("../../../assets/calibration/mapping_camera.toml"),
        "assets/calibration/mapping_camera.toml",
    )
}

impl CameraCalibration {
    /// `body_from_camera`: columns are the camera's x (right), y (down), z (optical axis) in
    /// body FRD, for an optical axis `pitch_down_deg` below body forward.
    pub fn body_from_camera(pitch_down_deg: f64) -> Matrix3<f64> {
        msgs::camera::body_from_camera(pitch_down_deg)
    }

    /// Its pinhole model (Eq. 2.1 with this `k`).
    pub fn pinhole(&self) -> msgs::camera::Pinhole {
        msgs::camera::Pinhole::from_k(&self.k, self.width_px, self.height_px)
    }

    /// Its lens distortion.
    pub fn lens(&self) -> msgs::camera::Distortion {
        msgs::camera::Distortion(self.distortion)
    }

    /// Projects a camera-frame point to pixels (OpenCV convention), `None` behind.
    pub fn project(&self, p_in_camera: &Vector3<f64>) -> Option<[f64; 2]> {
        self.pinhole().project(p_in_camera, 1e-6)
    }

    /// Clip from camera: the pinhole of `k` for a `width x height` target (pixel centres at
    /// integer OpenCV coordinates), depth 0..1 over `near_m..far_m`.
    pub fn clip_from_camera(&self, near_m: f64, far_m: f64) -> Matrix4<f64> {
        let (w, h) = (self.width_px as f64, self.height_px as f64);
        let k = self.pinhole();
        let (fx, fy, cx, cy) = (k.fx_px, k.fy_px, k.cx_px, k.cy_px);
        let a = far_m / (far_m - near_m);
        let b = -far_m * near_m / (far_m - near_m);
        Matrix4::new(
            2.0 * fx / w,
            0.0,
            2.0 * (cx + 0.5) / w - 1.0,
            0.0,
            0.0,
            -2.0 * fy / h,
            1.0 - 2.0 * (cy + 0.5) / h,
            0.0,
            0.0,
            0.0,
            a,
            b,
            0.0,
            0.0,
            1.0,
            0.0,
        )
    }
}

/// A camera's pose in the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraPose {
    /// Camera centre, NED m.
    pub position_ned: Vector3<f64>,
    /// `ned_from_camera`.
    pub ned_from_camera: Rotation3<f64>,
    /// How the camera moves at the frame's time (the thermal camera's motion blur); still
    /// unless [`CameraPose::moving`] says otherwise.
    pub motion: CameraMotion,
}

/// A camera's velocity and angular velocity.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CameraMotion {
    /// Velocity, NED m/s.
    pub v_in_ned_mps: Vector3<f64>,
    /// Angular velocity in the camera's axes (x right, y down, z optical), rad/s.
    pub omega_in_camera_rad_s: Vector3<f64>,
}

impl CameraPose {
    /// The pose of a camera mounted on a body at `p_body_in_ned` with attitude
    /// `ned_from_body`.
    pub fn mounted(
        p_body_in_ned: &Vector3<f64>,
        ned_from_body: &UnitQuaternion<f64>,
        position_in_body_m: &Vector3<f64>,
        body_from_camera: &Matrix3<f64>,
    ) -> CameraPose {
        let r_nb = ned_from_body.to_rotation_matrix();
        CameraPose {
            position_ned: p_body_in_ned + r_nb * position_in_body_m,
            ned_from_camera: Rotation3::from_matrix_unchecked(r_nb.matrix() * body_from_camera),
            motion: CameraMotion::default(),
        }
    }

    /// This pose on a body moving at `v_in_ned_mps` and turning at `omega_in_body_rad_s`,
    /// the camera fixed to it by `body_from_camera` (the lever arm's own velocity, under
    /// 0.1 m/s at these rates, is left out).
    pub fn moving(
        self,
        v_in_ned_mps: &Vector3<f64>,
        omega_in_body_rad_s: &Vector3<f64>,
        body_from_camera: &Matrix3<f64>,
    ) -> CameraPose {
        let motion = CameraMotion {
            v_in_ned_mps: *v_in_ned_mps,
            omega_in_camera_rad_s: body_from_camera.transpose() * omega_in_body_rad_s,
        };
        CameraPose { motion, ..self }
    }

    /// A camera at `position_ned` looking along heading `yaw_deg` (clockwise from north),
    /// optical axis `pitch_down_deg` below the horizontal, level (no roll).
    pub fn looking(position_ned: Vector3<f64>, yaw_deg: f64, pitch_down_deg: f64) -> CameraPose {
        let r_nb = Rotation3::from_euler_angles(0.0, 0.0, yaw_deg.to_radians());
        CameraPose {
            position_ned,
            ned_from_camera: Rotation3::from_matrix_unchecked(
                r_nb.matrix() * CameraCalibration::body_from_camera(pitch_down_deg),
            ),
            motion: CameraMotion::default(),
        }
    }

    /// A world point in the camera frame.
    pub fn to_camera(&self, p_in_ned: &Vector3<f64>) -> Vector3<f64> {
        self.ned_from_camera.inverse() * (p_in_ned - self.position_ned)
    }

    /// `camera_from_ned` as a homogeneous matrix.
    pub fn camera_from_ned(&self) -> Matrix4<f64> {
        let r = self.ned_from_camera.inverse();
        let t = -(r * self.position_ned);
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(r.matrix());
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&t);
        m
    }
}
