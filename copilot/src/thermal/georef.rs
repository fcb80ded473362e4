//! Thesis 5.1.4, direct georeferencing (Fig. 41): a pixel becomes a ray through `K_tau` (and
//! the lens, where it has distortion), the ray is turned by the camera's mount into body FRD
//! and by the estimated attitude into NED, starts at the camera (the estimated position plus
//! the mount's lever arm), and meets a horizontal plane: the ground or the water at a known
//! height (the thesis's flat-ground assumption with the relative altitude). The point goes
//! to WGS84 through a local NED frame at the vehicle.
//!
//! **Uncertainty.** The horizontal point's 2x2 covariance is `J S J^T`, with `J` the
//! Jacobian (central differences) of the north-east point with respect to the position
//! error (3, the estimate's covariance), the attitude error (3 small NED rotations, the
//! estimate's sigmas, taken as independent), the pixel (2, `pixel_sigma_px` each: the blob
//! centroid's scatter) and the plane's height (`plane_sigma_m`: waves, uneven ground).
//!
//! A ray that meets the plane less than `min_depression_deg` below the horizon, or farther
//! than `max_range_m`, gives no point: near the horizon a small attitude error moves the point
//! by tens of metres.
//!
//! The pose comes behind one interface ([`Pose`]): the copilot's own navigation estimate
//! ([`msgs::nav::NavEstimate`]) converts into it, and so could the autopilot's over MAVLink.

use msgs::SimTime;
use msgs::camera::{Distortion, Pinhole};
use msgs::geo::{Lla, LocalFrame};
use msgs::nav::NavEstimate;
use nalgebra::{Matrix2, Matrix3, Rotation3, SMatrix, SVector, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// The vehicle's pose and its uncertainty, as the georeferencer needs it.
#[derive(Debug, Clone, PartialEq)]
pub struct Pose {
    /// When it is valid.
    pub time: SimTime,
    /// Body origin (the IMU).
    pub position: Lla,
    /// `ned_from_body`.
    pub attitude: UnitQuaternion<f64>,
    /// Position error covariance, NED, m^2.
    pub cov_pos_ned_m2: Matrix3<f64>,
    /// Attitude error standard deviations (small NED rotations), rad.
    pub sigma_att_rad: Vector3<f64>,
}

impl From<&NavEstimate> for Pose {
    fn from(e: &NavEstimate) -> Pose {
        let [w, x, y, z] = e.q_wxyz;
        Pose {
            time: e.time,
            position: Lla::from_deg(e.lat_deg, e.lon_deg, e.alt_m),
            attitude: UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z)),
            cov_pos_ned_m2: Matrix3::from_row_slice(&e.cov_pos_ned_m2),
            sigma_att_rad: Vector3::from(e.sigma_att_rad),
        }
    }
}

/// A camera as the copilot knows it (its calibration file): the thermal camera for the
/// victim search, the mapping camera for the aerial map (`copilot::mapping::Camera`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraModel {
    /// `K` (the Tau2's `K_tau`) and the image size.
    pub pinhole: Pinhole,
    /// The lens (zero: none).
    pub distortion: Distortion,
    /// The camera's position in body FRD, m.
    pub lever_arm_m: Vector3<f64>,
    /// Columns: the camera's x, y, z in body FRD.
    pub body_from_camera: Matrix3<f64>,
}

/// The georeferencer's parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GeorefParams {
    /// Scatter of a blob's centroid, px (one sigma per axis).
    pub pixel_sigma_px: f64,
    /// Uncertainty of the plane's height, m (one sigma).
    pub plane_sigma_m: f64,
    /// Rays flatter than this below the horizon give no point, deg.
    pub min_depression_deg: f64,
    /// Points farther than this from the camera are dropped, m.
    pub max_range_m: f64,
    /// The plane victims lie on, WGS84 ellipsoidal height, m, when it is known absolutely.
    /// Unset (the default): `plane_below_takeoff_m` below the take-off point as the
    /// navigation estimated it before take-off (the thesis's relative altitude: a vertical
    /// error the estimate carries through the flight, a GNSS receiver's metres, cancels).
    pub plane_alt_m: Option<f64>,
    /// How far the plane lies below the take-off point, m (a deck above the sea: its
    /// height; 0: taking off from the ground victims lie on).
    pub plane_below_takeoff_m: f64,
}

impl Default for GeorefParams {
    fn default() -> GeorefParams {
        GeorefParams {
            pixel_sigma_px: 1.5,
            plane_sigma_m: 0.3,
            min_depression_deg: 10.0,
            max_range_m: 300.0,
            plane_alt_m: None,
            plane_below_takeoff_m: 0.0,
        }
    }
}

impl GeorefParams {
    /// What is wrong with the parameters, if anything.
    pub fn problem(&self) -> Option<String> {
        let pos = |v: f64| v >= 0.0 && v.is_finite();
        if !(pos(self.pixel_sigma_px) && pos(self.plane_sigma_m) && self.max_range_m > 0.0 && pos(self.max_range_m)) {
            return Some(
                "pixel_sigma_px, plane_sigma_m and max_range_m must be non-negative numbers (max_range_m positive)"
                    .into(),
            );
        }
        if !(-100.0..=100.0).contains(&self.plane_below_takeoff_m) {
            return Some(format!("plane_below_takeoff_m must be -100..=100 m (got {})", self.plane_below_takeoff_m));
        }
        if self.plane_alt_m.is_some_and(|h| !(-500.0..9000.0).contains(&h)) {
            return Some(format!("plane_alt_m must be a height in -500..9000 m (got {:?})", self.plane_alt_m));
        }
        if !(0.0..90.0).contains(&self.min_depression_deg) {
            return Some(format!("min_depression_deg must be 0..90 (got {})", self.min_depression_deg));
        }
        None
    }
}

/// A georeferenced detection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroundFix {
    /// The frame's time.
    pub time: SimTime,
    /// The point on the plane.
    pub position: Lla,
    /// Its horizontal covariance, north-east, m^2.
    pub cov_ne_m2: Matrix2<f64>,
    /// Distance from the camera, m.
    pub range_m: f64,
    /// The highest raw count of the frame inside the blob's box (the hottest apparent
    /// temperature the point was seen at; [`crate::thermal::VictimSearch`] sets it, 0 from
    /// [`georeference`] alone).
    pub peak_counts: u16,
    /// How the point moves per metre of error in the camera's height above the plane,
    /// north and east (m/m): about the horizontal offset from the camera over that height,
    /// so that a plane 1 m too low puts a point seen 40 m away from 20 m up 2 m farther
    /// along the line of sight, and one seen from the other side 2 m the other way.
    pub height_jacobian_ne: [f64; 2],
    /// The variance of that height error `cov_ne_m2` counts (the estimate's vertical
    /// variance and `plane_sigma_m` squared), m^2.
    pub height_var_m2: f64,
    /// `cov_ne_m2` less the height error's part (and its correlation with the horizontal
    /// position), m^2: what is left for a tracker that estimates the height error itself
    /// ([`crate::thermal::WorldTrackerParams::height_offset`]).
    pub level_cov_ne_m2: Matrix2<f64>,
}

/// Perturbations: position NED (3), attitude (3), pixel (2), plane height (1).
type Delta = SVector<f64, 9>;

/// Where pixel `px` meets the plane `plane_alt_m`, in the NED frame at the pose's position:
/// north, east and the range; `None` above the depression limit or beyond the range.
fn intersect(
    px: [f64; 2],
    pose: &Pose,
    cam: &CameraModel,
    plane_alt_m: f64,
    p: &GeorefParams,
    d: &Delta,
) -> Option<[f64; 3]> {
    let tilt = Rotation3::new(Vector3::new(d[3], d[4], d[5]));
    let r_nb = tilt * pose.attitude.to_rotation_matrix();
    let ray_c = cam.distortion.ray(&cam.pinhole, [px[0] + d[6], px[1] + d[7]]);
    let dir = r_nb * (cam.body_from_camera * ray_c).normalize();
    let camera = Vector3::new(d[0], d[1], d[2]) + r_nb * cam.lever_arm_m;
    let plane_down = pose.position.alt_m - plane_alt_m + d[8];
    if !(dir.z > p.min_depression_deg.to_radians().sin()) {
        return None;
    }
    let t = (plane_down - camera.z) / dir.z;
    if !(t > 0.0 && t <= p.max_range_m) {
        return None;
    }
    let g = camera + t * dir;
    Some([g.x, g.y, t])
}

/// Georeferences pixel `px` of a frame taken at `pose` onto the plane at `plane_alt_m`
/// (WGS84 ellipsoidal height, m).
pub fn georeference(
    px: [f64; 2],
    pose: &Pose,
    cam: &CameraModel,
    plane_alt_m: f64,
    p: &GeorefParams,
) -> Option<GroundFix> {
    let [n, e, range_m] = intersect(px, pose, cam, plane_alt_m, p, &Delta::zeros())?;
    let steps = [0.01, 0.01, 0.01, 1e-5, 1e-5, 1e-5, 0.01, 0.01, 0.01];
    let mut jac = SMatrix::<f64, 2, 9>::zeros();
    for (k, h) in steps.iter().enumerate() {
        let mut d = Delta::zeros();
        d[k] = *h;
        let plus = intersect(px, pose, cam, plane_alt_m, p, &d)?;
        d[k] = -*h;
        let minus = intersect(px, pose, cam, plane_alt_m, p, &d)?;
        jac[(0, k)] = (plus[0] - minus[0]) / (2.0 * h);
        jac[(1, k)] = (plus[1] - minus[1]) / (2.0 * h);
    }
    let mut s = SMatrix::<f64, 9, 9>::zeros();
    s.fixed_view_mut::<3, 3>(0, 0).copy_from(&pose.cov_pos_ned_m2);
    for i in 0..3 {
        s[(3 + i, 3 + i)] = pose.sigma_att_rad[i].powi(2);
    }
    s[(6, 6)] = p.pixel_sigma_px.powi(2);
    s[(7, 7)] = p.pixel_sigma_px.powi(2);
    s[(8, 8)] = p.plane_sigma_m.powi(2);
    let cov_ne_m2 = jac * s * jac.transpose();
    // The height terms: the estimate's vertical (perturbation 2) and the plane (8).
    let height_var_m2 = s[(2, 2)] + s[(8, 8)];
    for k in [2, 8] {
        s.row_mut(k).fill(0.0);
        s.column_mut(k).fill(0.0);
    }
    let level_cov_ne_m2 = jac * s * jac.transpose();
    let down = pose.position.alt_m - plane_alt_m;
    let position = LocalFrame::new(pose.position).lla_from_ned(&Vector3::new(n, e, down));
    Some(GroundFix {
        time: pose.time,
        position,
        cov_ne_m2,
        range_m,
        peak_counts: 0,
        height_jacobian_ne: [jac[(0, 8)], jac[(1, 8)]],
        height_var_m2,
        level_cov_ne_m2,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use msgs::geo::haversine_m;

    fn camera(pitch_down_deg: f64) -> CameraModel {
        CameraModel {
            pinhole: Pinhole {
                fx_px: 523.91,
                fy_px: 522.38,
                cx_px: 343.36,
                cy_px: 262.27,
                width_px: 640,
                height_px: 512,
            },
            distortion: Distortion::default(),
            lever_arm_m: Vector3::new(0.15, 0.0, 0.08),
            body_from_camera: msgs::camera::body_from_camera(pitch_down_deg),
        }
    }

    fn pose(yaw_deg: f64, alt_m: f64) -> Pose {
        Pose {
            time: SimTime::ZERO,
            position: Lla::from_deg(38.67, -9.16, alt_m),
            attitude: UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_deg.to_radians()),
            cov_pos_ned_m2: Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, 4.0)),
            sigma_att_rad: Vector3::new(0.01, 0.01, 0.02),
        }
    }

    #[test]
    fn a_victim_projected_into_the_image_georeferences_back_to_where_it_lies() {
        // The victim 30 m east of the vehicle's ground point; the vehicle 25 m up, heading east,
        // camera 30 deg below the nose.
        let (cam, p) = (camera(30.0), pose(90.0, 25.0));
        let frame = LocalFrame::new(p.position);
        let victim_ned = Vector3::new(0.0, 30.0, 25.0);
        let camera_ned = p.attitude * cam.lever_arm_m;
        let in_camera = cam.body_from_camera.transpose() * (p.attitude.inverse() * (victim_ned - camera_ned));
        let px = cam.pinhole.project(&in_camera, 0.1).expect("in front");
        assert!(cam.pinhole.contains(px), "{px:?}");
        let fix = georeference(px, &p, &cam, 0.0, &GeorefParams::default()).expect("below the horizon");
        let truth = frame.lla_from_ned(&victim_ned);
        assert!(haversine_m(&fix.position, &truth) < 1e-6, "{} m", haversine_m(&fix.position, &truth));
        assert!((fix.range_m - (victim_ned - camera_ned).norm()).abs() < 1e-6);
        // Its uncertainty: along the line of sight the height (2 m) and the pitch (0.01 rad)
        // both stretch it by range / height; across it, yaw (0.02 rad at 30 m) and 1 m position.
        let (s_n, s_e) = (fix.cov_ne_m2[(0, 0)].sqrt(), fix.cov_ne_m2[(1, 1)].sqrt());
        assert!(s_e > s_n && s_e > 2.0 && s_n > 1.0 && s_n < 2.0, "north {s_n} m, east {s_e} m");
    }

    #[test]
    fn rays_near_the_horizon_give_no_point() {
        let (cam, p) = (camera(0.0), pose(0.0, 25.0));
        // The image centre looks at the horizon; its top half above it.
        assert!(georeference([320.0, 262.0], &p, &cam, 0.0, &GeorefParams::default()).is_none());
        assert!(georeference([320.0, 10.0], &p, &cam, 0.0, &GeorefParams::default()).is_none());
        // The bottom row, 26 deg down, hits the ground about 50 m ahead.
        let fix = georeference([320.0, 511.0], &p, &cam, 0.0, &GeorefParams::default()).expect("below");
        assert!((45.0..60.0).contains(&fix.range_m), "{}", fix.range_m);
    }
}
