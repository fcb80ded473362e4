//! Strapdown inertial navigation (thesis section 3.3): the nominal position, velocity,
//! attitude and sensor biases, advanced by each IMU sample, and corrected by the error
//! filter's estimates.
//!
//! This is the flight controller's mechanization: in the local NED tangent frame with a
//! constant gravity vector, rectangular integration of the bias-corrected mean rates over
//! the sample (the increments of Eq. 3.1-3.2 divided by the interval), no coning or
//! sculling terms and no Earth or transport rate (both under 0.02 deg/s at the speeds and
//! ranges of a MAV in a local frame; the copilot's mechanization, [`crate::ins`], has them).

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

/// The nominal navigation state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Nominal {
    /// Position, NED m.
    pub p_in_ned: Vector3<f64>,
    /// Velocity, NED m/s.
    pub v_in_ned: Vector3<f64>,
    /// Attitude.
    pub ned_from_body: UnitQuaternion<f64>,
    /// Gyro bias, rad/s.
    pub gyro_bias_rad_s: Vector3<f64>,
    /// Accelerometer bias, m/s^2.
    pub accel_bias_mps2: Vector3<f64>,
}

impl Default for Nominal {
    fn default() -> Nominal {
        Nominal {
            p_in_ned: Vector3::zeros(),
            v_in_ned: Vector3::zeros(),
            ned_from_body: UnitQuaternion::identity(),
            gyro_bias_rad_s: Vector3::zeros(),
            accel_bias_mps2: Vector3::zeros(),
        }
    }
}

/// What a mechanization step used, for the error state's transition ([`crate::eskf`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// `C_b^n` at the start of the step.
    pub ned_from_body: Matrix3<f64>,
    /// The bias-corrected specific force, body m/s^2.
    pub specific_force_in_body_mps2: Vector3<f64>,
    /// The interval, s.
    pub dt_s: f64,
}

impl Nominal {
    /// Advances the state over one IMU sample of mean angular rate `gyro_rad_s` and mean
    /// specific force `accel_mps2` (the increments of Eq. 3.1-3.2 over `dt_s`), under
    /// gravity `g_in_ned`: `a = C_b^n (f - b_a) + g`, position and velocity integrated with
    /// it, attitude turned by `(omega - b_g) dt` in the body frame.
    pub fn mechanize(
        &mut self,
        gyro_rad_s: &Vector3<f64>,
        accel_mps2: &Vector3<f64>,
        g_in_ned: &Vector3<f64>,
        dt_s: f64,
    ) -> Step {
        let w = gyro_rad_s - self.gyro_bias_rad_s;
        let f = accel_mps2 - self.accel_bias_mps2;
        let r = self.ned_from_body.to_rotation_matrix().into_inner();
        let a = r * f + g_in_ned;
        self.p_in_ned += self.v_in_ned * dt_s + a * (0.5 * dt_s * dt_s);
        self.v_in_ned += a * dt_s;
        self.ned_from_body *= UnitQuaternion::from_scaled_axis(w * dt_s);
        Step { ned_from_body: r, specific_force_in_body_mps2: f, dt_s }
    }

    /// Closed-loop feedback (section 3.5: "the error states are fed back"): adds the
    /// estimated errors `dx` (the order of Eq. 3.16) to the nominal state, the attitude
    /// error as a small NED rotation.
    pub fn inject(&mut self, dx: &crate::eskf::ErrorVector) {
        use crate::eskf::{ACCEL_BIAS, ATTITUDE, GYRO_BIAS, POSITION, VELOCITY};
        self.p_in_ned += dx.fixed_rows::<3>(POSITION);
        self.v_in_ned += dx.fixed_rows::<3>(VELOCITY);
        let dtheta: Vector3<f64> = dx.fixed_rows::<3>(ATTITUDE).into();
        self.ned_from_body = UnitQuaternion::from_scaled_axis(dtheta) * self.ned_from_body;
        self.gyro_bias_rad_s += dx.fixed_rows::<3>(GYRO_BIAS);
        self.accel_bias_mps2 += dx.fixed_rows::<3>(ACCEL_BIAS);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Noise-free: a constant specific force and a constant rate give the closed-form
    /// trajectory (uniform acceleration; a rotation by rate x time), step by step.
    #[test]
    fn constant_acceleration_and_rate_follow_the_closed_form() {
        let g = Vector3::new(0.0, 0.0, 9.81);
        let mut n = Nominal::default();
        // Level, accelerating 1 m/s^2 north: the accelerometer reads (1, 0, -9.81).
        let f = Vector3::new(1.0, 0.0, -9.81);
        for _ in 0..1000 {
            n.mechanize(&Vector3::zeros(), &f, &g, 0.01);
        }
        assert!((n.p_in_ned - Vector3::new(50.0, 0.0, 0.0)).norm() < 1e-9, "{}", n.p_in_ned);
        assert!((n.v_in_ned - Vector3::new(10.0, 0.0, 0.0)).norm() < 1e-9);
        // A yaw rate of 0.1 rad/s for 10 s turns the body 1 rad about down.
        let mut n = Nominal::default();
        for _ in 0..1000 {
            n.mechanize(&Vector3::new(0.0, 0.0, 0.1), &Vector3::new(0.0, 0.0, -9.81), &g, 0.01);
        }
        let (_, _, yaw) = n.ned_from_body.euler_angles();
        assert!((yaw - 1.0).abs() < 1e-9 && n.v_in_ned.norm() < 1e-9);
    }

    #[test]
    fn biases_are_removed_and_injected_errors_added() {
        let g = Vector3::new(0.0, 0.0, 9.81);
        let mut n = Nominal { gyro_bias_rad_s: Vector3::new(0.01, 0.0, 0.0), ..Default::default() };
        n.accel_bias_mps2 = Vector3::new(0.2, 0.0, 0.0);
        for _ in 0..100 {
            n.mechanize(&Vector3::new(0.01, 0.0, 0.0), &Vector3::new(0.2, 0.0, -9.81), &g, 0.01);
        }
        assert!(n.p_in_ned.norm() < 1e-12 && n.ned_from_body.angle() < 1e-12);
        let mut dx = crate::eskf::ErrorVector::zeros();
        dx[0] = 1.0;
        dx[8] = 0.1;
        dx[14] = -0.05;
        n.inject(&dx);
        assert_eq!(n.p_in_ned.x, 1.0);
        assert!((n.ned_from_body.euler_angles().2 - 0.1).abs() < 1e-12);
        assert!((n.accel_bias_mps2.z + 0.05).abs() < 1e-12);
    }
}
