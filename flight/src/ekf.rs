//! A small error-state EKF of the kind a flight controller runs (the thesis' 15-state
//! complementary filter structure, section 3.5), on the shared navigation math of
//! `navcore`: its strapdown mechanization on the IMU's samples and its error-state filter
//! over position, velocity, attitude, gyro-bias and accel-bias errors. What is the
//! autopilot's own is the measurement policy here: which measurements, their noise, the
//! gates and the start-up logic. It is corrected by the GNSS fix (horizontal position), the barometer (height), the magnetometer
//! (heading) and external position estimates (VISION_POSITION_ESTIMATE, for indoors).
//!
//! Frames: NED world at the origin, body FRD, attitude errors as small NED rotations
//! (`R_true = (I + [dtheta]x) R`).
//!
//! Status: a scenario switches it on with an `[ekf]` table (it then needs the IMU, baro,
//! mag and GNSS sensors). Its accuracy is its sensors': with a standalone receiver the fix
//! is 0.5-2 m off (mean, by seed) and the barometer drifts ~0.5 m over minutes (MS5611-like),
//! so hovering over a surveyed point measures 0.57-2.1 m horizontally and 0.17-0.34 m in
//! altitude over seeds 1-5. With a differential receiver (`[sensors.gnss] rtk`, as survey
//! MAVs carry) the fix is centimetres once RTK fixed: the filter then also takes its height
//! from the fix (the barometer's offset is learned meanwhile, so that it takes over without
//! a step when the fix degrades), which is how the shipped hover and waypoint scenarios fly.
//! Fix weights follow the fix's mode (standalone, DGPS, RTK fixed) and the fix is taken at
//! the antenna, `gnss_antenna_m` in the body frame (ArduPilot's GPS_POS1), not at the
//! body origin. Indoors there is no fix: the filter holds a constant position until vision
//! (VISION_POSITION_ESTIMATE / ODOMETRY) aids it.

use crate::estimator::{NavSolution, StateEstimator};
use msgs::SimTime;
use msgs::geo::{Lla, LocalFrame};
use msgs::sensors::{BaroSample, FixMode, GnssFix, ImuSample, MagSample, isa_altitude_m};
use nalgebra::{Matrix3, SMatrix, SVector, UnitQuaternion, Vector2, Vector3};
use navcore::eskf::{ErrorMatrix as M15, ErrorStateFilter, ProcessNoise, UpdateError};
use navcore::skew;
use navcore::strapdown::Nominal;
use serde::{Deserialize, Serialize};

/// Inputs the EKF takes besides the clock.
#[derive(Debug, Clone, Copy)]
pub enum EstimatorInput<'a> {
    /// An IMU sample (propagation).
    Imu(&'a ImuSample),
    /// A barometer sample.
    Baro(&'a BaroSample),
    /// A magnetometer sample.
    Mag(&'a MagSample),
    /// A GNSS receiver fix.
    GnssFix(&'a GnssFix),
    /// A whole navigation solution from an external source (see
    /// [`crate::estimator::ExternalNav`]; the EKF ignores it).
    Solution(&'a NavSolution),
    /// An external position estimate in the local NED frame, with its standard deviation.
    Vision {
        /// Position, NED m.
        p_in_ned: Vector3<f64>,
        /// Standard deviation, m.
        sigma_m: f64,
    },
}

/// EKF tuning (`[estimator]` with `kind = "ekf"`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EkfParams {
    /// Gyro noise density, rad/s/sqrt(Hz).
    pub gyro_noise_rad_s_sqrt_hz: f64,
    /// Accelerometer noise density, m/s^2/sqrt(Hz).
    pub accel_noise_mps2_sqrt_hz: f64,
    /// Gyro bias random walk, rad/s^2/sqrt(Hz).
    pub gyro_bias_walk: f64,
    /// Accelerometer bias random walk, m/s^3/sqrt(Hz).
    pub accel_bias_walk: f64,
    /// GNSS horizontal sigma per unit HDOP of a standalone fix, m (at least 1 m is used).
    pub gnss_sigma_per_hdop_m: f64,
    /// The same for a DGPS fix, m (at least 0.2 m is used).
    pub dgps_sigma_per_hdop_m: f64,
    /// Horizontal sigma of an RTK fixed fix, m.
    pub rtk_sigma_m: f64,
    /// Vertical sigma of an RTK fixed fix, m (its height replaces the barometer's).
    pub rtk_vertical_sigma_m: f64,
    /// The GNSS antenna in the body frame (FRD), m: where the fix is (a scenario's runner
    /// sets it from `[sensors.gnss] antenna_position_m`, as a flight controller is set up
    /// with its receiver's GPS_POS1).
    pub gnss_antenna_m: [f64; 3],
    /// Barometric height sigma, m.
    pub baro_sigma_m: f64,
    /// Magnetic heading sigma, degrees.
    pub mag_heading_sigma_deg: f64,
    /// Magnetic declination used to turn magnetic heading into true heading, degrees.
    pub declination_deg: f64,
    /// GNSS is used only after its fixes have passed the quality checks (HDOP, satellites)
    /// without a break for this long, s (ArduPilot's EKF waits ~10 s the same way, so that a
    /// receiver's start-up transient does not become the home position).
    pub gnss_settle_s: f64,
    /// Largest HDOP of a fix that passes.
    pub gnss_max_hdop: f64,
    /// Fewest satellites of a fix that passes.
    pub gnss_min_satellites: u8,
}

impl Default for EkfParams {
    fn default() -> EkfParams {
        EkfParams {
            gyro_noise_rad_s_sqrt_hz: 3.4e-4 * 3.0,
            accel_noise_mps2_sqrt_hz: 4.0e-3 * 3.0,
            gyro_bias_walk: 3.9e-5 * 3.0,
            accel_bias_walk: 6.0e-3 * 3.0,
            gnss_sigma_per_hdop_m: 1.0,
            dgps_sigma_per_hdop_m: 0.3,
            rtk_sigma_m: 0.03,
            rtk_vertical_sigma_m: 0.05,
            gnss_antenna_m: [0.0, 0.0, -0.2],
            baro_sigma_m: 0.5,
            mag_heading_sigma_deg: 3.0,
            declination_deg: 1.5,
            gnss_settle_s: 10.0,
            gnss_max_hdop: 2.5,
            gnss_min_satellites: 6,
        }
    }
}

/// The EKF.
pub struct Ekf {
    p: EkfParams,
    frame: LocalFrame,
    g: Vector3<f64>,
    /// The nominal state (position, velocity, attitude, biases).
    nav: Nominal,
    /// The error state's covariance.
    kf: ErrorStateFilter,
    initialised: bool,
    last_imu: Option<ImuSample>,
    mag_yaw: Option<f64>,
    baro_ref: Option<(f64, f64)>,
    time: SimTime,
    gnss_ok_until: Option<SimTime>,
    rejected_in_a_row: u32,
    /// Since when the GNSS fixes have passed the checks without a break.
    gnss_good_since: Option<SimTime>,
    /// GNSS fixes are being fused (the settling time has passed once).
    gnss_in_use: bool,
    /// The horizontal position held while unaided (see [`Ekf::constant_position`]).
    hold_xy: Option<Vector2<f64>>,
    /// Until when the fix's height is fused instead of the barometer's.
    gnss_height_until: Option<SimTime>,
    /// The last fused fix's mode, satellites and time.
    last_fix: Option<(FixMode, u8, SimTime)>,
}

impl Ekf {
    /// A filter for the local frame `frame` with gravity `g_mps2`.
    pub fn new(p: EkfParams, frame: LocalFrame, g_mps2: f64) -> Ekf {
        Ekf {
            p,
            frame,
            g: Vector3::new(0.0, 0.0, g_mps2),
            nav: Nominal::default(),
            kf: ErrorStateFilter::new(M15::identity()),
            initialised: false,
            last_imu: None,
            mag_yaw: None,
            baro_ref: None,
            time: SimTime::ZERO,
            gnss_ok_until: None,
            rejected_in_a_row: 0,
            gnss_good_since: None,
            gnss_in_use: false,
            hold_xy: None,
            gnss_height_until: None,
            last_fix: None,
        }
    }

    /// Current attitude estimate.
    pub fn attitude(&self) -> UnitQuaternion<f64> {
        self.nav.ned_from_body
    }

    fn init(&mut self, imu: &ImuSample) {
        let f = imu.accel_mps2;
        let roll = (-f.y).atan2(-f.z);
        let pitch = f.x.atan2((f.y * f.y + f.z * f.z).sqrt());
        let yaw = self.mag_yaw.unwrap_or(0.0);
        self.nav.ned_from_body = UnitQuaternion::from_euler_angles(roll, pitch, yaw);
        let mut c = M15::zeros();
        for i in 0..3 {
            c[(i, i)] = 25.0;
            c[(3 + i, 3 + i)] = 1.0;
            c[(9 + i, 9 + i)] = 0.02f64.powi(2);
            c[(12 + i, 12 + i)] = 0.3f64.powi(2);
        }
        c[(6, 6)] = 0.05f64.powi(2);
        c[(7, 7)] = 0.05f64.powi(2);
        c[(8, 8)] = 0.2f64.powi(2);
        self.kf.p = c;
        self.initialised = true;
    }

    /// Strapdown mechanization and covariance prediction (`navcore`).
    fn propagate(&mut self, s: &ImuSample) {
        let step = self.nav.mechanize(&s.gyro_rad_s, &s.accel_mps2, &self.g, s.dt_s);
        let noise = ProcessNoise {
            gyro_noise_rad_s_sqrt_hz: self.p.gyro_noise_rad_s_sqrt_hz,
            accel_noise_mps2_sqrt_hz: self.p.accel_noise_mps2_sqrt_hz,
            gyro_bias_walk_rad_s2_sqrt_hz: self.p.gyro_bias_walk,
            accel_bias_walk_mps3_sqrt_hz: self.p.accel_bias_walk,
        };
        self.kf.predict(&step, &noise);
    }

    /// A scalar or vector update (`navcore`'s Joseph-form update) of residual `y`, rows of
    /// H and variances of R (diagonal), fed back into the nominal state. Outliers are
    /// rejected (a chi-square gate, about 5 sigma per axis), but not for ever: after 20
    /// rejections in a row the filter has drifted, and the measurement is taken.
    fn update<const M: usize>(&mut self, y: SVector<f64, M>, h: SMatrix<f64, M, 15>, r_diag: SVector<f64, M>) {
        let gate = (self.rejected_in_a_row < 20).then_some(25.0 * M as f64);
        match self.kf.update(y, h, r_diag, gate) {
            Ok(dx) => {
                self.rejected_in_a_row = 0;
                self.nav.inject(&dx);
            }
            Err(UpdateError::Gated { .. }) => self.rejected_in_a_row += 1,
            Err(UpdateError::Singular) => {}
        }
    }

    fn heading_from_mag(&self, m: &MagSample) -> f64 {
        // Tilt-compensate with the current roll and pitch.
        let (roll, pitch, _) = self.nav.ned_from_body.euler_angles();
        let level = UnitQuaternion::from_euler_angles(roll, pitch, 0.0);
        let b = level * m.field_ut;
        (-b.y).atan2(b.x) + self.p.declination_deg.to_radians()
    }

    /// Without position aiding (GNSS not yet settled, or lost, and no vision), fuses the last
    /// aided horizontal position as a synthetic measurement (0.5 m), as ArduPilot's EKF does
    /// in its constant-position mode: the filter then holds still instead of integrating
    /// unobserved accelerometer biases into metres of drift. Called at the baro rate.
    fn constant_position(&mut self) {
        let aided = self.gnss_ok_until.is_some_and(|t| self.time <= t);
        if aided {
            self.hold_xy = None;
            return;
        }
        let hold = *self.hold_xy.get_or_insert(Vector2::new(self.nav.p_in_ned.x, self.nav.p_in_ned.y));
        let mut h = SMatrix::<f64, 2, 15>::zeros();
        h[(0, 0)] = 1.0;
        h[(1, 1)] = 1.0;
        let y = SVector::<f64, 2>::new(hold.x - self.nav.p_in_ned.x, hold.y - self.nav.p_in_ned.y);
        self.update(y, h, SVector::<f64, 2>::new(0.25, 0.25));
    }

    /// Feeds one input.
    pub fn feed(&mut self, input: EstimatorInput<'_>) {
        match input {
            EstimatorInput::Imu(s) => {
                if !self.initialised {
                    self.init(s);
                } else {
                    self.propagate(s);
                }
                self.time = s.time;
                self.last_imu = Some(*s);
            }
            EstimatorInput::Mag(m) => self.fuse_mag(m),
            EstimatorInput::Baro(b) => self.fuse_baro(b),
            EstimatorInput::GnssFix(f) => self.fuse_gnss(f),
            EstimatorInput::Solution(_) => {}
            EstimatorInput::Vision { p_in_ned, sigma_m } => self.fuse_vision(p_in_ned, sigma_m),
        }
    }

    /// The magnetic heading (before alignment: the initial heading).
    fn fuse_mag(&mut self, m: &MagSample) {
        if !self.initialised {
            let b = m.field_ut;
            self.mag_yaw = Some((-b.y).atan2(b.x) + self.p.declination_deg.to_radians());
            return;
        }
        let psi = self.heading_from_mag(m);
        let (_, _, yaw) = self.nav.ned_from_body.euler_angles();
        let y = SVector::<f64, 1>::new(wrap(psi - yaw));
        let mut h = SMatrix::<f64, 1, 15>::zeros();
        h[(0, 8)] = 1.0;
        self.update(y, h, SVector::<f64, 1>::new(self.p.mag_heading_sigma_deg.to_radians().powi(2)));
    }

    /// The barometric height (or, while an RTK fix gives the height, the baro's offset).
    fn fuse_baro(&mut self, b: &BaroSample) {
        if !self.initialised {
            return;
        }
        self.constant_position();
        let h_baro = isa_altitude_m(b.pressure_pa);
        let (ref_baro, ref_up) = *self.baro_ref.get_or_insert((h_baro, -self.nav.p_in_ned.z));
        let up = h_baro - ref_baro + ref_up;
        if self.gnss_height_until.is_some_and(|t| self.time <= t) {
            // The fix gives the height: learn the barometer's offset from it (time
            // constant 10 s at 50 Hz) instead of fusing it.
            let offset = -self.nav.p_in_ned.z - up;
            self.baro_ref = Some((ref_baro, ref_up + offset * 0.002));
            return;
        }
        let y = SVector::<f64, 1>::new(up - (-self.nav.p_in_ned.z));
        let mut h = SMatrix::<f64, 1, 15>::zeros();
        h[(0, 2)] = -1.0;
        self.update(y, h, SVector::<f64, 1>::new(self.p.baro_sigma_m.powi(2)));
    }

    /// A receiver fix at the antenna, weighted by its mode, after GNSS_SETTLE_S of good
    /// fixes.
    fn fuse_gnss(&mut self, f: &GnssFix) {
        if !self.initialised {
            return;
        }
        let good = f.hdop <= self.p.gnss_max_hdop && f.satellites_used >= self.p.gnss_min_satellites;
        if !good {
            self.gnss_good_since = None;
            return;
        }
        let since = *self.gnss_good_since.get_or_insert(self.time);
        let z = self.frame.ned_from_lla(&Lla::from_deg(f.lat_deg, f.lon_deg, f.alt_m));
        let (sh, sv) = match f.mode {
            FixMode::Standalone => ((self.p.gnss_sigma_per_hdop_m * f.hdop).max(1.0), None),
            FixMode::Dgps => ((self.p.dgps_sigma_per_hdop_m * f.hdop).max(0.2), None),
            FixMode::RtkFixed => (self.p.rtk_sigma_m, Some(self.p.rtk_vertical_sigma_m)),
        };
        // The fix is at the antenna: body position plus the rotated lever arm.
        let arm = self.nav.ned_from_body * Vector3::from(self.p.gnss_antenna_m);
        if !self.gnss_in_use {
            if self.time.since(since).as_secs_f64() < self.p.gnss_settle_s {
                return;
            }
            // First use: take the horizontal position from the fix (as ArduPilot
            // does when it starts using GPS), keep the baro-held height.
            self.gnss_in_use = true;
            self.nav.p_in_ned.x = z.x - arm.x;
            self.nav.p_in_ned.y = z.y - arm.y;
            for i in 0..2 {
                for j in 0..15 {
                    self.kf.p[(i, j)] = 0.0;
                    self.kf.p[(j, i)] = 0.0;
                }
                self.kf.p[(i, i)] = sh * sh;
            }
        }
        self.last_fix = Some((f.mode, f.satellites_used, self.time));
        let predicted = self.nav.p_in_ned + arm;
        // H: d(antenna)/d(position) = I; d/d(attitude error) = -[arm]x.
        let d_att = -skew(&arm);
        match sv {
            // Horizontal only: height comes from the barometer, as in ArduPilot's
            // default (EK3_SRC1_POSZ = baro); a single-frequency fix's vertical
            // error is metres and wanders with the satellites, which would drag a
            // hover's altitude with it.
            None => {
                let mut h = SMatrix::<f64, 2, 15>::zeros();
                h[(0, 0)] = 1.0;
                h[(1, 1)] = 1.0;
                h.fixed_view_mut::<2, 3>(0, 6).copy_from(&d_att.fixed_view::<2, 3>(0, 0));
                let y = SVector::<f64, 2>::new(z.x - predicted.x, z.y - predicted.y);
                self.update(y, h, SVector::<f64, 2>::new(sh * sh, sh * sh));
            }
            // RTK fixed: centimetres in height too (EK3_SRC1_POSZ = GPS).
            Some(sv) => {
                let mut h = SMatrix::<f64, 3, 15>::zeros();
                h.fixed_view_mut::<3, 3>(0, 0).copy_from(&Matrix3::identity());
                h.fixed_view_mut::<3, 3>(0, 6).copy_from(&d_att);
                self.update(z - predicted, h, SVector::<f64, 3>::new(sh * sh, sh * sh, sv * sv));
                self.gnss_height_until = Some(self.time + msgs::SimDuration::from_millis(1000));
            }
        }
        self.gnss_ok_until = Some(self.time + msgs::SimDuration::from_millis(1500));
    }

    /// An external (vision) position.
    fn fuse_vision(&mut self, p_in_ned: Vector3<f64>, sigma_m: f64) {
        if !self.initialised {
            return;
        }
        let mut h = SMatrix::<f64, 3, 15>::zeros();
        for i in 0..3 {
            h[(i, i)] = 1.0;
        }
        let v = sigma_m.max(0.01).powi(2);
        self.update(p_in_ned - self.nav.p_in_ned, h, SVector::<f64, 3>::new(v, v, v));
        self.gnss_ok_until = Some(self.time + msgs::SimDuration::from_millis(1500));
    }
}

fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI
}

impl StateEstimator for Ekf {
    fn solution(&mut self, _now: SimTime) -> NavSolution {
        let omega = self.last_imu.map_or(Vector3::zeros(), |s| s.gyro_rad_s - self.nav.gyro_bias_rad_s);
        let sigma_h = (self.kf.p[(0, 0)] + self.kf.p[(1, 1)]).max(0.0).sqrt();
        let position_ok = self.initialised && self.gnss_ok_until.is_some_and(|t| self.time <= t) && sigma_h < 10.0;
        // The receiver's last fused fix, if recent.
        let fix = self.last_fix.filter(|f| self.time.since(f.2).as_secs_f64() < 1.5);
        NavSolution {
            time: self.time,
            p_in_ned: self.nav.p_in_ned,
            v_in_ned: self.nav.v_in_ned,
            ned_from_body: self.nav.ned_from_body,
            omega_in_body_rad_s: omega,
            position_ok,
            gps_fix_type: match (position_ok, fix) {
                (false, _) => 1,
                (true, Some((mode, _, _))) => mode.mavlink_fix_type(),
                (true, None) => 3, // aided by vision alone
            },
            satellites: fix.map_or(0, |f| f.1),
            horizontal_accuracy_m: sigma_h,
        }
    }
    fn feed(&mut self, input: EstimatorInput<'_>) {
        Ekf::feed(self, input)
    }
    fn name(&self) -> &'static str {
        "ekf"
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use msgs::sensors::{BaroSample, MagSample};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, StandardNormal};

    /// At rest with a tilt, a gyro bias and noise: the filter levels itself from the
    /// accelerometer, takes the heading from the magnetometer, holds the position that
    /// external (vision) fixes give and learns the gyro bias.
    #[test]
    fn static_alignment_vision_hold_and_gyro_bias() {
        let frame = LocalFrame::new(Lla::from_deg(41.5, 2.1, 100.0));
        let g = 9.80;
        let mut ekf = Ekf::new(EkfParams { declination_deg: 0.0, ..Default::default() }, frame, g);
        let truth_q = UnitQuaternion::from_euler_angles(5f64.to_radians(), -3f64.to_radians(), 40f64.to_radians());
        let bias = Vector3::new(0.01, -0.005, 0.004);
        let field_ned = Vector3::new(20.0, 0.0, 40.0);
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut n = |s: f64| -> Vector3<f64> {
            Vector3::new(
                StandardNormal.sample(&mut rng),
                StandardNormal.sample(&mut rng),
                StandardNormal.sample(&mut rng),
            ) * s
        };
        let dt: f64 = 0.005;
        let p_true = Vector3::new(3.0, -2.0, -1.5);
        for k in 1..=(120.0 / dt) as u64 {
            let t = SimTime(k * 5_000_000);
            let f = truth_q.inverse() * Vector3::new(0.0, 0.0, -g) + n(4e-3 / dt.sqrt());
            let w = bias + n(3.4e-4 / dt.sqrt());
            let s = ImuSample {
                time: t,
                dt_s: dt,
                delta_theta_rad: w * dt,
                delta_v_mps: f * dt,
                gyro_rad_s: w,
                accel_mps2: f,
            };
            ekf.feed(EstimatorInput::Imu(&s));
            if k % 4 == 0 {
                ekf.feed(EstimatorInput::Mag(&MagSample { time: t, field_ut: truth_q.inverse() * field_ned + n(0.3) }));
            }
            if k % 20 == 0 {
                ekf.feed(EstimatorInput::Vision { p_in_ned: p_true + n(0.05), sigma_m: 0.05 });
            }
        }
        let nav = StateEstimator::solution(&mut ekf, SimTime::ZERO);
        assert!((nav.p_in_ned - p_true).norm() < 0.1, "position {:?}", nav.p_in_ned);
        assert!(nav.v_in_ned.norm() < 0.05, "velocity {:?}", nav.v_in_ned);
        let err = (nav.ned_from_body * truth_q.inverse()).angle().to_degrees();
        assert!(err < 1.5, "attitude error {err:.2} deg");
        assert!(nav.position_ok);
        // The horizontal gyro biases are observable at rest through the levelling.
        assert!(
            (ekf.nav.gyro_bias_rad_s.x - bias.x).abs() < 0.003 && (ekf.nav.gyro_bias_rad_s.y - bias.y).abs() < 0.003,
            "gyro bias {:?}",
            ekf.nav.gyro_bias_rad_s
        );
    }

    /// RTK fixes are taken at the antenna (half a metre above the body origin here, the
    /// vehicle tilted 10 degrees) and their height replaces the drifting barometer's: the
    /// body position comes out to centimetres in all three axes, and the fix type reported
    /// is RTK fixed.
    #[test]
    fn rtk_fixes_at_the_antenna_give_the_body_position_and_height() {
        let origin = Lla::from_deg(41.5, 2.1, 100.0);
        let frame = LocalFrame::new(origin);
        let g = 9.80;
        let arm = Vector3::new(0.0, 0.0, -0.5);
        let p = EkfParams { declination_deg: 0.0, gnss_antenna_m: [arm.x, arm.y, arm.z], ..Default::default() };
        let mut ekf = Ekf::new(p, frame, g);
        let truth_q = UnitQuaternion::from_euler_angles(10f64.to_radians(), 0.0, 30f64.to_radians());
        let p_true = Vector3::new(4.0, 7.0, -12.0);
        let antenna = p_true + truth_q * arm;
        let field_ned = Vector3::new(20.0, 0.0, 40.0);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut n = |s: f64| -> Vector3<f64> {
            Vector3::new(
                StandardNormal.sample(&mut rng),
                StandardNormal.sample(&mut rng),
                StandardNormal.sample(&mut rng),
            ) * s
        };
        let dt: f64 = 0.005;
        for k in 1..=(90.0 / dt) as u64 {
            let t = SimTime(k * 5_000_000);
            let f = truth_q.inverse() * Vector3::new(0.0, 0.0, -g) + n(4e-3 / dt.sqrt());
            let w = n(3.4e-4 / dt.sqrt());
            let s = ImuSample {
                time: t,
                dt_s: dt,
                delta_theta_rad: w * dt,
                delta_v_mps: f * dt,
                gyro_rad_s: w,
                accel_mps2: f,
            };
            ekf.feed(EstimatorInput::Imu(&s));
            if k % 4 == 0 {
                ekf.feed(EstimatorInput::Mag(&MagSample { time: t, field_ut: truth_q.inverse() * field_ned + n(0.3) }));
                // A barometer drifting 3 m over the run: the fix's height wins.
                let up = -p_true.z + 3.0 * t.as_secs_f64() / 90.0 + n(0.1).x;
                let pressure_pa = 101_325.0 * (1.0 - 2.255_77e-5 * (origin.alt_m + up)).powf(5.255_88);
                ekf.feed(EstimatorInput::Baro(&BaroSample { time: t, pressure_pa, temperature_c: 20.0 }));
            }
            if k % 40 == 0 {
                let z = antenna + n(0.005);
                let lla = frame.lla_from_ned(&z);
                let fix = GnssFix {
                    lat_deg: lla.lat_deg(),
                    lon_deg: lla.lon_deg(),
                    alt_m: lla.alt_m,
                    clock_bias_m: 0.0,
                    satellites_used: 9,
                    hdop: 0.9,
                    vdop: 1.4,
                    mode: FixMode::RtkFixed,
                    wrong_fix: false,
                };
                ekf.feed(EstimatorInput::GnssFix(&fix));
            }
        }
        let nav = StateEstimator::solution(&mut ekf, SimTime::ZERO);
        let err = nav.p_in_ned - p_true;
        assert!(err.xy().norm() < 0.03 && err.z.abs() < 0.03, "body position off by {err:?}");
        assert_eq!((nav.gps_fix_type, nav.satellites), (6, 9));
    }
}
