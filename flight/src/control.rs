//! The cascaded controllers of a multicopter, ArduCopter's structure: position ->
//! velocity -> acceleration -> attitude -> body rate -> mixer. Each stage is a plain struct
//! with a pure `update`; gains come from the parameter store each call, so a PARAM_SET
//! takes effect at once.

use crate::params::{Params, id};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

/// ArduPilot's square-root controller: proportional near the target, constant-deceleration
/// far from it, so the response to a large error never asks for more than `accel`.
pub fn sqrt_controller(error: f64, p: f64, accel: f64) -> f64 {
    if accel <= 0.0 || p <= 0.0 {
        return error * p;
    }
    let linear = accel / (p * p);
    if error > linear {
        (2.0 * accel * (error - linear / 2.0)).sqrt()
    } else if error < -linear {
        -(2.0 * accel * (-error - linear / 2.0)).sqrt()
    } else {
        error * p
    }
}

/// Horizontal and vertical velocity control producing an acceleration demand.
#[derive(Debug, Clone, Default)]
pub struct VelocityController {
    integ_xy: Vector3<f64>,
    integ_z: f64,
}

impl VelocityController {
    /// Clears the integrators (on the ground, or on a mode change that needs it).
    pub fn reset(&mut self) {
        self.integ_xy = Vector3::zeros();
        self.integ_z = 0.0;
    }
    /// Acceleration demand (NED, m/s^2) to follow `v_target` from `v`.
    pub fn update(
        &mut self,
        p: &Params,
        v_target: &Vector3<f64>,
        v: &Vector3<f64>,
        dt_s: f64,
        freeze_integrators: bool,
    ) -> Vector3<f64> {
        let e = v_target - v;
        let exy = Vector3::new(e.x, e.y, 0.0);
        // Integrate only small errors (steady disturbances such as drag and wind), not the
        // transients of a speed change: a simple anti-windup.
        if !freeze_integrators && exy.norm() < 1.0 {
            self.integ_xy += exy * p.at(id::PSC_VELXY_I) as f64 * dt_s;
            let n = self.integ_xy.norm();
            if n > 3.0 {
                self.integ_xy *= 3.0 / n;
            }
        }
        if !freeze_integrators && e.z.abs() < 1.0 {
            self.integ_z = (self.integ_z + e.z * p.at(id::PSC_VELZ_I) as f64 * dt_s).clamp(-4.0, 4.0);
        }
        let axy = exy * p.at(id::PSC_VELXY_P) as f64 + self.integ_xy;
        let az = e.z * p.at(id::PSC_VELZ_P) as f64 + self.integ_z;
        Vector3::new(axy.x, axy.y, az)
    }
}

/// Converts an acceleration demand and a yaw into an attitude target and a collective thrust
/// fraction, respecting ANGLE_MAX. `hover` is the thrust fraction that holds 1 g.
pub fn accel_to_attitude(
    p: &Params,
    accel_in_ned: &Vector3<f64>,
    yaw_rad: f64,
    hover: f64,
    g: f64,
) -> (UnitQuaternion<f64>, f64) {
    let angle_max = (p.at(id::ANGLE_MAX) as f64 / 100.0).to_radians();
    // Specific force the thrust must produce: a - g (NED, gravity +z).
    let mut fz = accel_in_ned.z - g;
    fz = fz.min(-0.2 * g); // never ask for less than 0.2 g up
    let mut fxy = Vector3::new(accel_in_ned.x, accel_in_ned.y, 0.0);
    let max_xy = -fz * angle_max.tan();
    if fxy.norm() > max_xy {
        fxy *= max_xy / fxy.norm();
    }
    let f = Vector3::new(fxy.x, fxy.y, fz);
    let z_b = -f.normalize();
    let x_c = Vector3::new(yaw_rad.cos(), yaw_rad.sin(), 0.0);
    let y_b = z_b.cross(&x_c).normalize();
    let x_b = y_b.cross(&z_b);
    let m = Matrix3::from_columns(&[x_b, y_b, z_b]);
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m));
    (q, (f.norm() / g * hover).clamp(0.0, 1.0))
}

/// Attitude (angle) controller: quaternion error to body-rate targets.
#[derive(Debug, Clone, Default)]
pub struct AttitudeController;

impl AttitudeController {
    /// Body-rate target (rad/s) to rotate from `q` to `q_target`, with a feed-forward yaw rate.
    pub fn update(
        &self,
        p: &Params,
        q: &UnitQuaternion<f64>,
        q_target: &UnitQuaternion<f64>,
        yaw_rate_ff: f64,
    ) -> Vector3<f64> {
        // Thrust-vector first, then heading (as ArduCopter's attitude controller does): the
        // tilt error is the rotation taking the body z axis onto the target's, and only what
        // remains is yaw. A slow yaw then never tilts the thrust the wrong way.
        let z_body = q * Vector3::z();
        let z_target = q_target * Vector3::z();
        let axis = z_body.cross(&z_target);
        let angle = z_body.dot(&z_target).clamp(-1.0, 1.0).acos();
        let tilt = if axis.norm() > 1e-9 {
            UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(axis), angle)
        } else {
            UnitQuaternion::identity()
        };
        let tilt_in_body = q.inverse() * (tilt.scaled_axis());
        let rest = (tilt * q).inverse() * q_target;
        let yaw_err = 2.0 * rest.k.atan2(rest.w);
        let yaw_err = (yaw_err + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI;
        let e = Vector3::new(tilt_in_body.x, tilt_in_body.y, yaw_err);
        let mut w = Vector3::new(
            e.x * p.at(id::ATC_ANG_RLL_P) as f64,
            e.y * p.at(id::ATC_ANG_PIT_P) as f64,
            e.z * p.at(id::ATC_ANG_YAW_P) as f64,
        );
        // Yaw feed-forward expressed in body axes.
        w += q.inverse() * Vector3::new(0.0, 0.0, yaw_rate_ff);
        let lim_rp = 3.0;
        let lim_y = 1.6;
        Vector3::new(w.x.clamp(-lim_rp, lim_rp), w.y.clamp(-lim_rp, lim_rp), w.z.clamp(-lim_y, lim_y))
    }
}

/// Body-rate PID producing normalised roll, pitch and yaw outputs (-1..1).
#[derive(Debug, Clone, Default)]
pub struct RateController {
    integ: Vector3<f64>,
    last_w: Option<Vector3<f64>>,
    d_filt: Vector3<f64>,
}

impl RateController {
    /// Clears the integrators.
    pub fn reset(&mut self) {
        self.integ = Vector3::zeros();
    }
    /// Outputs for a rate target.
    pub fn update(
        &mut self,
        p: &Params,
        w_target: &Vector3<f64>,
        w: &Vector3<f64>,
        dt_s: f64,
        freeze: bool,
    ) -> Vector3<f64> {
        let e = w_target - w;
        let kp = Vector3::new(
            p.at(id::ATC_RAT_RLL_P) as f64,
            p.at(id::ATC_RAT_PIT_P) as f64,
            p.at(id::ATC_RAT_YAW_P) as f64,
        );
        let ki = Vector3::new(
            p.at(id::ATC_RAT_RLL_I) as f64,
            p.at(id::ATC_RAT_PIT_I) as f64,
            p.at(id::ATC_RAT_YAW_I) as f64,
        );
        let kd = Vector3::new(p.at(id::ATC_RAT_RLL_D) as f64, p.at(id::ATC_RAT_PIT_D) as f64, 0.0);
        if !freeze {
            self.integ += e.component_mul(&ki) * dt_s;
            self.integ = self.integ.map(|x| x.clamp(-0.3, 0.3));
        }
        // Derivative on measurement, low-passed at about 20 Hz.
        let dw = match self.last_w {
            Some(l) if dt_s > 0.0 => (w - l) / dt_s,
            _ => Vector3::zeros(),
        };
        self.last_w = Some(*w);
        let alpha = (dt_s / (dt_s + 1.0 / (2.0 * std::f64::consts::PI * 20.0))).clamp(0.0, 1.0);
        self.d_filt += (dw - self.d_filt) * alpha;
        e.component_mul(&kp) + self.integ - self.d_filt.component_mul(&kd)
    }
}

/// Quad-X mixer (ArduCopter motor order). Roll and pitch have priority over yaw, and both
/// over collective thrust when the motors saturate. Output: motor commands 0..1 with thrust
/// linearised (command = sqrt(thrust fraction), as MOT_THST_EXPO = 1 would do).
pub fn mix_quad_x(thrust: f64, rpy: &Vector3<f64>, spin_min: f64) -> [f64; 4] {
    // Factors per motor: roll (+ on the left side), pitch (+ at the front), yaw (+ for CCW).
    const ROLL: [f64; 4] = [-0.5, 0.5, 0.5, -0.5];
    const PITCH: [f64; 4] = [0.5, -0.5, 0.5, -0.5];
    const YAW: [f64; 4] = [0.5, 0.5, -0.5, -0.5];
    let floor = spin_min * spin_min; // thrust fraction at the lowest command
    let r = rpy.x.clamp(-1.0, 1.0);
    let pch = rpy.y.clamp(-1.0, 1.0);
    let mut y = rpy.z.clamp(-1.0, 1.0);
    let rp: Vec<f64> = (0..4).map(|i| ROLL[i] * r + PITCH[i] * pch).collect();
    let rp_span = rp.iter().cloned().fold(f64::MIN, f64::max) - rp.iter().cloned().fold(f64::MAX, f64::min);
    let room = (1.0 - floor).max(0.0);
    // Shrink roll/pitch if it alone cannot fit.
    let rp_scale = if rp_span > room && rp_span > 0.0 { room / rp_span } else { 1.0 };
    // Limit yaw to what is left.
    let yaw_room = ((room - rp_span * rp_scale) / 2.0).clamp(0.0, 0.5);
    y = y.clamp(-yaw_room * 2.0, yaw_room * 2.0);
    let att: Vec<f64> = (0..4).map(|i| rp[i] * rp_scale + YAW[i] * y).collect();
    let hi = att.iter().cloned().fold(f64::MIN, f64::max);
    let lo = att.iter().cloned().fold(f64::MAX, f64::min);
    // Move collective so that every motor stays within [floor, 1].
    let t = thrust.clamp(floor - lo, 1.0 - hi).max(floor - lo);
    let mut out = [0.0; 4];
    for i in 0..4 {
        out[i] = (t + att[i]).clamp(floor, 1.0).sqrt();
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sqrt_controller_is_continuous_and_limited() {
        let (p, a) = (1.0, 2.0);
        let lin = a / (p * p);
        assert!((sqrt_controller(lin + 1e-9, p, a) - sqrt_controller(lin - 1e-9, p, a)).abs() < 1e-6);
        assert!(sqrt_controller(100.0, p, a) < (2.0 * a * 100.0_f64).sqrt());
        assert_eq!(sqrt_controller(-0.5, p, a), -0.5);
    }

    #[test]
    fn mixer_rolls_right_with_more_left_thrust_and_keeps_limits() {
        let m = mix_quad_x(0.4, &Vector3::new(0.2, 0.0, 0.0), 0.15);
        // Motors 2 and 3 are on the left (y < 0).
        assert!(m[1] > m[0] && m[2] > m[3]);
        let sat = mix_quad_x(1.5, &Vector3::new(1.0, 1.0, 1.0), 0.15);
        assert!(sat.iter().all(|&u| (0.15..=1.0).contains(&u)));
    }

    #[test]
    fn level_hover_attitude_for_zero_accel() {
        let p = Params::default();
        let (q, t) = accel_to_attitude(&p, &Vector3::zeros(), 0.3, 0.42, 9.81);
        let (r, pi, y) = q.euler_angles();
        assert!(r.abs() < 1e-9 && pi.abs() < 1e-9 && (y - 0.3).abs() < 1e-9);
        assert!((t - 0.42).abs() < 1e-9);
    }
}
