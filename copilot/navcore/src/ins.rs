//! Strapdown inertial navigation in the local navigation frame (thesis section 3.3, Eq.
//! 3.1-3.2): geodetic position, NED velocity and the body's attitude in the NED frame at
//! the vehicle, advanced by each IMU sample's increments (delta-theta, delta-v).
//!
//! This is the copilot's mechanization, the precision form of the textbook's (Groves,
//! *Principles of GNSS, Inertial, and Multisensor Integrated Navigation Systems*, 2nd ed.,
//! section 5.4 with the coning and sculling terms of 5.5.4):
//!
//! - **coning and sculling**: the two-sample corrections `alpha = dtheta + dtheta_prev x
//!   dtheta / 12` and `dv_b = dv + dtheta x dv / 2 + (dtheta_prev x dv + dv_prev x dtheta) /
//!   12` (the rotation of the specific force during the interval and the two classical
//!   error terms), skipped after a gap or a change of interval;
//! - **Earth rate** `omega_ie^n = Omega (cos L, 0, -sin L)` and **transport rate**
//!   `omega_en^n = (v_E / (R_E + h), -v_N / (R_N + h), -v_E tan L / (R_E + h))`: the
//!   navigation frame turns by both during the interval, and the velocity carries the
//!   Coriolis term `-(omega_en + 2 omega_ie) x v`;
//! - **normal gravity** at the current latitude and height (`msgs::geo`, which includes
//!   the centrifugal part, as the Coriolis-only velocity equation needs);
//! - position integrated in latitude, longitude and height with the trapezoid rule on the
//!   old and new velocities (Groves Eq. 5.56).
//!
//! The simpler flat-frame mechanization the autopilot's EKF runs is
//! [`crate::strapdown::Nominal`]; both give [`Step`]s to the same error-state filter
//! ([`crate::eskf`]), whose `F` omits the Earth-rate and transport-rate error terms (under
//! 1e-4 per second for a MAV in a local frame, far below the sensors' own errors over the
//! intervals between fixes).

use crate::gnss::OMEGA_E_RAD_S;
use crate::strapdown::Step;
use msgs::geo::{Lla, LocalFrame, WGS84_A_M, WGS84_E2, ned_from_ecef_rotation, normal_gravity_mps2};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

/// The meridian (north-south) and transverse (east-west) radii of curvature at a
/// geodetic latitude, m.
pub fn radii_m(lat_rad: f64) -> (f64, f64) {
    let s2 = lat_rad.sin().powi(2);
    let d = 1.0 - WGS84_E2 * s2;
    (WGS84_A_M * (1.0 - WGS84_E2) / d.powf(1.5), WGS84_A_M / d.sqrt())
}

/// The Earth's rotation in the NED frame at a latitude, rad/s.
pub fn earth_rate_in_ned(lat_rad: f64) -> Vector3<f64> {
    let (s, c) = lat_rad.sin_cos();
    Vector3::new(OMEGA_E_RAD_S * c, 0.0, -OMEGA_E_RAD_S * s)
}

/// The turn rate of the NED frame carried along by a velocity `v_in_ned` at `p`, rad/s.
pub fn transport_rate_in_ned(p: &Lla, v_in_ned: &Vector3<f64>) -> Vector3<f64> {
    let (r_n, r_e) = radii_m(p.lat_rad);
    let (re_h, rn_h) = (r_e + p.alt_m, r_n + p.alt_m);
    Vector3::new(v_in_ned.y / re_h, -v_in_ned.x / rn_h, -v_in_ned.y * p.lat_rad.tan() / re_h)
}

/// The attitude relative to the NED frame at `at` turned into the NED frame at `frame`'s
/// origin (the two verticals differ by the distance over the Earth's radius: 0.01 deg a km).
pub fn attitude_in_frame(at: &Lla, ned_from_body: &UnitQuaternion<f64>, frame: &LocalFrame) -> UnitQuaternion<f64> {
    let o = frame.origin();
    let origin_from_ecef = ned_from_ecef_rotation(o.lat_rad, o.lon_rad);
    let here_from_ecef = ned_from_ecef_rotation(at.lat_rad, at.lon_rad);
    let m = origin_from_ecef * here_from_ecef.transpose();
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m)) * ned_from_body
}

/// The inertial navigation state: position, velocity, attitude and the sensor biases the
/// filter has estimated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Inertial {
    /// Geodetic position of the IMU.
    pub lla: Lla,
    /// Velocity over the Earth, NED m/s.
    pub v_in_ned: Vector3<f64>,
    /// Attitude: body (FRD) vectors into the NED frame at the vehicle.
    pub ned_from_body: UnitQuaternion<f64>,
    /// Gyro bias, rad/s.
    pub gyro_bias_rad_s: Vector3<f64>,
    /// Accelerometer bias, m/s^2.
    pub accel_bias_mps2: Vector3<f64>,
    /// The last interval's corrected increments (delta-theta, delta-v) and its length, for
    /// the coning and sculling terms.
    prev: Option<(Vector3<f64>, Vector3<f64>, f64)>,
}

impl Inertial {
    /// At rest at `lla` with attitude `ned_from_body` and no bias estimates.
    pub fn new(lla: Lla, ned_from_body: UnitQuaternion<f64>) -> Inertial {
        Inertial {
            lla,
            v_in_ned: Vector3::zeros(),
            ned_from_body,
            gyro_bias_rad_s: Vector3::zeros(),
            accel_bias_mps2: Vector3::zeros(),
            prev: None,
        }
    }

    /// Forgets the previous interval (after a gap in the IMU's samples).
    pub fn restart(&mut self) {
        self.prev = None;
    }

    /// Advances the state over one IMU interval of `dt_s` with increments `dtheta_rad`
    /// (integrated angular rate) and `dv_mps` (integrated specific force), both in the body
    /// frame, and returns what the error filter's transition needs.
    pub fn mechanize(&mut self, dtheta_rad: &Vector3<f64>, dv_mps: &Vector3<f64>, dt_s: f64) -> Step {
        let dth = dtheta_rad - self.gyro_bias_rad_s * dt_s;
        let dv = dv_mps - self.accel_bias_mps2 * dt_s;
        let (alpha, dv_b) = match self.prev {
            Some((pth, pv, pdt)) if (pdt - dt_s).abs() < 0.01 * dt_s => {
                (dth + pth.cross(&dth) / 12.0, dv + dth.cross(&dv) * 0.5 + (pth.cross(&dv) + pv.cross(&dth)) / 12.0)
            }
            _ => (dth, dv + dth.cross(&dv) * 0.5),
        };
        self.prev = Some((dth, dv, dt_s));
        let c_old = self.ned_from_body.to_rotation_matrix().into_inner();
        let p0 = self.lla;
        let v0 = self.v_in_ned;
        let w_ie = earth_rate_in_ned(p0.lat_rad);
        let w_en = transport_rate_in_ned(&p0, &v0);
        let w_in = w_ie + w_en;
        // The specific force's increment in the NED frame, with the frame's own turn over
        // half the interval.
        let dv_n0 = c_old * dv_b;
        let dv_n = dv_n0 - w_in.cross(&dv_n0) * (0.5 * dt_s);
        let g = Vector3::new(0.0, 0.0, normal_gravity_mps2(&p0));
        let v1 = v0 + dv_n + (g - (w_en + 2.0 * w_ie).cross(&v0)) * dt_s;
        // Position: height, then latitude, then longitude, each with the trapezoid rule.
        let (r_n0, r_e0) = radii_m(p0.lat_rad);
        let h1 = p0.alt_m - 0.5 * dt_s * (v0.z + v1.z);
        let lat1 = p0.lat_rad + 0.5 * dt_s * (v0.x / (r_n0 + p0.alt_m) + v1.x / (r_n0 + h1));
        let (_, r_e1) = radii_m(lat1);
        let lon1 = p0.lon_rad
            + 0.5 * dt_s * (v0.y / ((r_e0 + p0.alt_m) * p0.lat_rad.cos()) + v1.y / ((r_e1 + h1) * lat1.cos()));
        self.lla = Lla { lat_rad: lat1, lon_rad: lon1, alt_m: h1 };
        self.v_in_ned = v1;
        // C(+) = exp(-[w_in dt]x) C(-) exp([alpha]x).
        self.ned_from_body = UnitQuaternion::from_scaled_axis(-w_in * dt_s)
            * self.ned_from_body
            * UnitQuaternion::from_scaled_axis(alpha);
        Step { ned_from_body: c_old, specific_force_in_body_mps2: dv_b / dt_s.max(1e-9), dt_s }
    }

    /// Closed-loop feedback of the error filter's estimate: position errors in NED metres
    /// (converted to latitude, longitude and height), velocity, the attitude error as a
    /// small NED rotation, and the biases (the first 15 states, Eq. 3.16's order).
    pub fn inject(&mut self, dx: &[f64]) {
        use crate::eskf::{ACCEL_BIAS, ATTITUDE, GYRO_BIAS, POSITION, VELOCITY};
        let v3 = |i: usize| Vector3::new(dx[i], dx[i + 1], dx[i + 2]);
        let dp = v3(POSITION);
        let (r_n, r_e) = radii_m(self.lla.lat_rad);
        self.lla.lat_rad += dp.x / (r_n + self.lla.alt_m);
        self.lla.lon_rad += dp.y / ((r_e + self.lla.alt_m) * self.lla.lat_rad.cos());
        self.lla.alt_m -= dp.z;
        self.v_in_ned += v3(VELOCITY);
        self.ned_from_body = UnitQuaternion::from_scaled_axis(v3(ATTITUDE)) * self.ned_from_body;
        self.gyro_bias_rad_s += v3(GYRO_BIAS);
        self.accel_bias_mps2 += v3(ACCEL_BIAS);
    }

    /// The NED offset (m) from this state's position to `p` (small offsets: the local
    /// radii of curvature).
    pub fn ned_offset_to(&self, p: &Lla) -> Vector3<f64> {
        let (r_n, r_e) = radii_m(self.lla.lat_rad);
        Vector3::new(
            (p.lat_rad - self.lla.lat_rad) * (r_n + self.lla.alt_m),
            (p.lon_rad - self.lla.lon_rad) * (r_e + self.lla.alt_m) * self.lla.lat_rad.cos(),
            self.lla.alt_m - p.alt_m,
        )
    }

    /// The bias-corrected angular rate over the last interval, body rad/s (zero before the
    /// first).
    pub fn rate_rad_s(&self) -> Vector3<f64> {
        self.prev.map_or(Vector3::zeros(), |(dth, _, dt)| dth / dt.max(1e-9))
    }

    /// The bias-corrected specific force over the last interval, body m/s^2 (zero before
    /// the first).
    pub fn specific_force_mps2(&self) -> Vector3<f64> {
        self.prev.map_or(Vector3::zeros(), |(_, dv, dt)| dv / dt.max(1e-9))
    }

    /// The rotation matrix `C_b^n`.
    pub fn c_bn(&self) -> Matrix3<f64> {
        self.ned_from_body.to_rotation_matrix().into_inner()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// At rest on the Earth, an ideal IMU senses the Earth's rotation and the reaction to
    /// gravity; the mechanization must then keep the vehicle still for an hour-long
    /// integration's worth of samples (a mechanization that forgets the Earth rate tilts at
    /// 15 deg/h and runs away within minutes).
    #[test]
    fn an_ideal_imu_at_rest_stays_at_rest() {
        let lla = Lla::from_deg(47.4, 8.5, 450.0);
        let att = UnitQuaternion::from_euler_angles(0.02, -0.01, 1.2);
        let mut ins = Inertial::new(lla, att);
        let c = att.to_rotation_matrix().into_inner();
        let w_b = c.transpose() * earth_rate_in_ned(lla.lat_rad);
        let f_b = c.transpose() * Vector3::new(0.0, 0.0, -normal_gravity_mps2(&lla));
        let dt = 0.005;
        for _ in 0..(600.0 / dt) as usize {
            ins.mechanize(&(w_b * dt), &(f_b * dt), dt);
        }
        let moved = ins.ned_offset_to(&lla).norm();
        assert!(moved < 0.05 && ins.v_in_ned.norm() < 1e-3, "{moved} m, {} m/s", ins.v_in_ned.norm());
        assert!(ins.ned_from_body.angle_to(&att) < 1e-6, "{}", ins.ned_from_body.angle_to(&att));
        // Without the Earth rate in the gyro it tilts and drifts.
        let mut ins = Inertial::new(lla, att);
        for _ in 0..(600.0 / dt) as usize {
            ins.mechanize(&Vector3::zeros(), &(f_b * dt), dt);
        }
        assert!(ins.ned_offset_to(&lla).norm() > 10.0);
    }

    /// Coning: a body spinning about one axis while that axis precesses. With the exact
    /// increments of a constant-rate rotation (no coning) the corrections vanish; with a
    /// coning motion the two-sample form is closer to the truth than the uncorrected one.
    #[test]
    fn the_coning_correction_reduces_the_attitude_error_of_a_coning_motion() {
        // Classical coning: omega(t) = (0, a w cos(wt), a w sin(wt)) for small a (the exact
        // motion's attitude is known in closed form only approximately; integrate it finely
        // instead, at 100x the rate, as the reference).
        let (a, w) = (0.05f64, 2.0 * std::f64::consts::PI * 5.0);
        let rate = |t: f64| Vector3::new(0.0, a * w * (w * t).cos(), a * w * (w * t).sin());
        let fine = |t0: f64, t1: f64, n: usize| {
            let mut q = UnitQuaternion::identity();
            for k in 0..n {
                let t = t0 + (k as f64 + 0.5) * (t1 - t0) / n as f64;
                q *= UnitQuaternion::from_scaled_axis(rate(t) * (t1 - t0) / n as f64);
            }
            q
        };
        let dt = 0.005;
        let (mut truth, mut plain, mut ins) = (
            UnitQuaternion::identity(),
            UnitQuaternion::identity(),
            Inertial::new(Lla::from_deg(0.0, 0.0, 0.0), UnitQuaternion::identity()),
        );
        for k in 0..2000 {
            let (t0, t1) = (k as f64 * dt, (k + 1) as f64 * dt);
            truth *= fine(t0, t1, 200);
            // The increment of the interval: the integral of the rate.
            let dth = Vector3::new(0.0, a * ((w * t1).sin() - (w * t0).sin()), -a * ((w * t1).cos() - (w * t0).cos()));
            plain *= UnitQuaternion::from_scaled_axis(dth);
            // The Earth rate is turned off by using the pole-free equator and removing it.
            let w_ie_b = ins.ned_from_body.inverse() * earth_rate_in_ned(0.0);
            ins.mechanize(&(dth + w_ie_b * dt), &Vector3::new(0.0, 0.0, -9.78 * dt), dt);
        }
        let (e_plain, e_ins) = (plain.angle_to(&truth), ins.ned_from_body.angle_to(&truth));
        assert!(e_ins < 0.2 * e_plain, "with coning {e_ins} rad, without {e_plain} rad");
    }
}
