//! The IMU: the VI-sensor's ADIS16448 (thesis 2.3.1). Defaults are those the established MAV
//! simulators use for it (gyro noise density 3.394e-4 rad/s/sqrt(Hz), gyro bias random walk
//! 3.8785e-5 rad/s^2/sqrt(Hz), gyro turn-on bias 8.727e-3 rad/s; accel noise density
//! 4.0e-3 m/s^2/sqrt(Hz), accel bias random walk 6.0e-3 m/s^3/sqrt(Hz), accel turn-on bias
//! 0.196 m/s^2), at 200 Hz.
//!
//! The model integrates the truth at the physics rate ([`Imu::accumulate`], every step) and
//! emits one sample per IMU period ([`Imu::sample`]): true delta-theta and delta-v over the
//! interval (thesis Eq. 3.1-3.2), then per axis
//! `measured = M (true_mean + bias) + white`, saturated to the sensor's range, where M holds
//! the scale factors and misalignment drawn at turn-on, the bias is the turn-on bias plus a
//! random walk, and the white noise has standard deviation `N / sqrt(dt)`. Specific force
//! comes from the applied forces in `sim` (not from differencing positions); the lever arm
//! adds `dw/dt x r + w x (w x r)`.

use crate::{ConfigError, check, check_non_negative, check_rate, gauss3};
use msgs::sensors::ImuSample;
use msgs::state::TruthState;
use msgs::{SimDuration, SimTime};
use nalgebra::{Matrix3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// IMU parameters (scenario table `[sensors.imu]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ImuParams {
    /// Output rate, Hz (up to the physics rate).
    pub rate_hz: f64,
    /// Gyro white noise density, rad/s/sqrt(Hz).
    pub gyro_noise_density_rad_s_sqrt_hz: f64,
    /// Gyro bias random walk, rad/s^2/sqrt(Hz).
    pub gyro_bias_random_walk_rad_s2_sqrt_hz: f64,
    /// Gyro turn-on bias standard deviation, rad/s.
    pub gyro_turn_on_bias_sigma_rad_s: f64,
    /// Accelerometer white noise density, m/s^2/sqrt(Hz).
    pub accel_noise_density_mps2_sqrt_hz: f64,
    /// Accelerometer bias random walk, m/s^3/sqrt(Hz).
    pub accel_bias_random_walk_mps3_sqrt_hz: f64,
    /// Accelerometer turn-on bias standard deviation, m/s^2.
    pub accel_turn_on_bias_sigma_mps2: f64,
    /// Scale-factor error standard deviation (fraction) of both sensors, drawn at turn-on.
    pub scale_factor_sigma: f64,
    /// Axis misalignment standard deviation, rad, drawn at turn-on.
    pub misalignment_sigma_rad: f64,
    /// Gyro range, rad/s (ADIS16448: 1000 deg/s).
    pub gyro_range_rad_s: f64,
    /// Accelerometer range, m/s^2 (ADIS16448: 18 g).
    pub accel_range_mps2: f64,
    /// IMU position relative to the centre of mass, body FRD, m.
    pub lever_arm_m: [f64; 3],
}

impl Default for ImuParams {
    fn default() -> ImuParams {
        ImuParams {
            rate_hz: 200.0,
            gyro_noise_density_rad_s_sqrt_hz: 3.394e-4,
            gyro_bias_random_walk_rad_s2_sqrt_hz: 3.8785e-5,
            gyro_turn_on_bias_sigma_rad_s: 8.727e-3,
            accel_noise_density_mps2_sqrt_hz: 4.0e-3,
            accel_bias_random_walk_mps3_sqrt_hz: 6.0e-3,
            accel_turn_on_bias_sigma_mps2: 0.196,
            scale_factor_sigma: 0.0,
            misalignment_sigma_rad: 0.0,
            gyro_range_rad_s: 1000f64.to_radians(),
            accel_range_mps2: 18.0 * 9.80665,
            lever_arm_m: [0.0; 3],
        }
    }
}

impl ImuParams {
    /// Every out-of-range value.
    pub fn validate(&self) -> Vec<ConfigError> {
        let mut e = Vec::new();
        check_rate(self.rate_hz, 1.0, 1000.0, &mut e);
        check_non_negative(
            &[
                ("gyro_noise_density_rad_s_sqrt_hz", self.gyro_noise_density_rad_s_sqrt_hz),
                ("gyro_bias_random_walk_rad_s2_sqrt_hz", self.gyro_bias_random_walk_rad_s2_sqrt_hz),
                ("gyro_turn_on_bias_sigma_rad_s", self.gyro_turn_on_bias_sigma_rad_s),
                ("accel_noise_density_mps2_sqrt_hz", self.accel_noise_density_mps2_sqrt_hz),
                ("accel_bias_random_walk_mps3_sqrt_hz", self.accel_bias_random_walk_mps3_sqrt_hz),
                ("accel_turn_on_bias_sigma_mps2", self.accel_turn_on_bias_sigma_mps2),
                ("scale_factor_sigma", self.scale_factor_sigma),
                ("misalignment_sigma_rad", self.misalignment_sigma_rad),
            ],
            &mut e,
        );
        check("gyro_range_rad_s", self.gyro_range_rad_s > 0.0, "expected a positive range", &mut e);
        check("accel_range_mps2", self.accel_range_mps2 > 0.0, "expected a positive range", &mut e);
        check(
            "lever_arm_m",
            self.lever_arm_m.iter().all(|x| x.is_finite() && x.abs() < 5.0),
            "expected finite values within 5 m",
            &mut e,
        );
        e
    }
}

/// The IMU's state.
pub struct Imu {
    p: ImuParams,
    rng: ChaCha8Rng,
    period: SimDuration,
    next: SimTime,
    gyro_bias: Vector3<f64>,
    accel_bias: Vector3<f64>,
    gyro_m: Matrix3<f64>,
    accel_m: Matrix3<f64>,
    d_theta: Vector3<f64>,
    d_v: Vector3<f64>,
    acc_s: f64,
    last_w: Option<Vector3<f64>>,
    /// Samples whose rate or force was clipped at the range.
    pub saturated: u64,
}

impl Imu {
    /// A powered-up IMU with its turn-on errors drawn from its own RNG stream.
    pub fn new(p: ImuParams, seed: u64) -> Imu {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let gyro_bias = gauss3(&mut rng, p.gyro_turn_on_bias_sigma_rad_s);
        let accel_bias = gauss3(&mut rng, p.accel_turn_on_bias_sigma_mps2);
        let errors = |rng: &mut ChaCha8Rng| {
            let s = gauss3(rng, p.scale_factor_sigma);
            let m = gauss3(rng, p.misalignment_sigma_rad);
            // Small-angle misalignment (skew part) plus scale factors on the diagonal.
            Matrix3::new(1.0 + s.x, -m.z, m.y, m.z, 1.0 + s.y, -m.x, -m.y, m.x, 1.0 + s.z)
        };
        let gyro_m = errors(&mut rng);
        let accel_m = errors(&mut rng);
        let period = SimDuration::from_rate_hz(p.rate_hz);
        Imu {
            p,
            rng,
            period,
            next: SimTime::ZERO + period,
            gyro_bias,
            accel_bias,
            gyro_m,
            accel_m,
            d_theta: Vector3::zeros(),
            d_v: Vector3::zeros(),
            acc_s: 0.0,
            last_w: None,
            saturated: 0,
        }
    }

    /// The current biases (gyro rad/s, accel m/s^2): truth for filter evaluation.
    pub fn biases(&self) -> (Vector3<f64>, Vector3<f64>) {
        (self.gyro_bias, self.accel_bias)
    }

    /// Integrates the truth over one physics step of `dt_s` ending at `truth.time`.
    pub fn accumulate(&mut self, truth: &TruthState, dt_s: f64) {
        let w = truth.omega_in_body_rad_s;
        let r = Vector3::from(self.p.lever_arm_m);
        let w_dot = self.last_w.map_or(Vector3::zeros(), |l| (w - l) / dt_s);
        self.last_w = Some(w);
        let f = truth.specific_force_in_body_mps2 + w_dot.cross(&r) + w.cross(&w.cross(&r));
        self.d_theta += w * dt_s;
        self.d_v += f * dt_s;
        self.acc_s += dt_s;
    }

    /// True when a sample is due at `t`.
    pub fn due(&self, t: SimTime) -> bool {
        t >= self.next
    }

    /// Emits the sample for the interval that ends at `t` and starts the next.
    pub fn sample(&mut self, t: SimTime) -> ImuSample {
        self.next += self.period;
        let dt = self.acc_s.max(1e-9);
        let w_true = self.d_theta / dt;
        let f_true = self.d_v / dt;
        self.d_theta = Vector3::zeros();
        self.d_v = Vector3::zeros();
        self.acc_s = 0.0;
        let sqrt_dt = dt.sqrt();
        // Bias random walk over the interval.
        self.gyro_bias += gauss3(&mut self.rng, self.p.gyro_bias_random_walk_rad_s2_sqrt_hz * sqrt_dt);
        self.accel_bias += gauss3(&mut self.rng, self.p.accel_bias_random_walk_mps3_sqrt_hz * sqrt_dt);
        let n_g = gauss3(&mut self.rng, self.p.gyro_noise_density_rad_s_sqrt_hz / sqrt_dt);
        let n_a = gauss3(&mut self.rng, self.p.accel_noise_density_mps2_sqrt_hz / sqrt_dt);
        let mut gyro = self.gyro_m * (w_true + self.gyro_bias) + n_g;
        let mut accel = self.accel_m * (f_true + self.accel_bias) + n_a;
        let (gr, ar) = (self.p.gyro_range_rad_s, self.p.accel_range_mps2);
        if gyro.iter().any(|x| x.abs() > gr) || accel.iter().any(|x| x.abs() > ar) {
            self.saturated += 1;
        }
        gyro = gyro.map(|x| x.clamp(-gr, gr));
        accel = accel.map(|x| x.clamp(-ar, ar));
        ImuSample {
            time: t,
            dt_s: dt,
            delta_theta_rad: gyro * dt,
            delta_v_mps: accel * dt,
            gyro_rad_s: gyro,
            accel_mps2: accel,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::allan::overlapping_adev;
    use nalgebra::Vector3;

    fn static_record(p: &ImuParams, seconds: f64, seed: u64) -> Vec<ImuSample> {
        let mut imu = Imu::new(p.clone(), seed);
        let mut truth = TruthState::at_rest(SimTime::ZERO, Vector3::zeros());
        truth.specific_force_in_body_mps2 = Vector3::new(0.0, 0.0, -9.80665);
        let dt = 1.0 / p.rate_hz; // one "physics" step per sample suffices at rest
        let n = (seconds * p.rate_hz) as u64;
        let period = SimDuration::from_rate_hz(p.rate_hz);
        let mut out = Vec::with_capacity(n as usize);
        for k in 1..=n {
            let t = SimTime(k * period.as_nanos());
            truth.time = t;
            imu.accumulate(&truth, dt);
            out.push(imu.sample(t));
        }
        out
    }

    /// Issue 3's check: the Allan deviation of a 2-hour static record gives back the
    /// configured noise density (read at tau = 0.1 s, where white noise dominates both
    /// sensors, as N = sigma sqrt(tau)) and bias random walk (on the +1/2 slope, with the
    /// measured white part removed) within 10%, averaged over the three axes.
    #[test]
    fn allan_deviation_of_a_two_hour_static_record_matches_the_datasheet_within_10_percent() {
        let p = ImuParams::default();
        let rec = static_record(&p, 7200.0, 11);
        let taus_n = [0.1];
        for (name, n_want, k_want, k_taus) in [
            (
                "gyro",
                p.gyro_noise_density_rad_s_sqrt_hz,
                p.gyro_bias_random_walk_rad_s2_sqrt_hz,
                [150.0, 200.0, 300.0, 400.0],
            ),
            (
                "accel",
                p.accel_noise_density_mps2_sqrt_hz,
                p.accel_bias_random_walk_mps3_sqrt_hz,
                [20.0, 50.0, 100.0, 200.0],
            ),
        ] {
            let (mut n2, mut k2) = (0.0, 0.0);
            for axis in 0..3 {
                let y: Vec<f64> =
                    rec.iter().map(|s| if name == "gyro" { s.gyro_rad_s[axis] } else { s.accel_mps2[axis] }).collect();
                let a = overlapping_adev(&y, p.rate_hz, &taus_n);
                let n_axis2 = a[0].1 * a[0].1 * a[0].0; // N^2 = sigma^2 tau
                n2 += n_axis2 / 3.0;
                let b = overlapping_adev(&y, p.rate_hz, &k_taus);
                // sigma^2 = N^2 / tau + K^2 tau / 3  =>  K^2 = 3 (sigma^2 - N^2 / tau) / tau
                let kk: f64 =
                    b.iter().map(|(tau, s)| 3.0 * (s * s - n_axis2 / tau) / tau).sum::<f64>() / b.len() as f64;
                k2 += kk / 3.0;
            }
            let (n_got, k_got) = (n2.sqrt(), k2.sqrt());
            eprintln!(
                "{name}: noise density {n_got:.4e} (set {n_want:.4e}), bias random walk {k_got:.4e} (set {k_want:.4e})"
            );
            assert!((n_got / n_want - 1.0).abs() < 0.10, "{name} noise density {n_got:.4e} vs {n_want:.4e}");
            assert!((k_got / k_want - 1.0).abs() < 0.10, "{name} bias random walk {k_got:.4e} vs {k_want:.4e}");
        }
    }

    #[test]
    fn turn_on_bias_and_saturation_and_lever_arm_behave() {
        let p = ImuParams {
            gyro_noise_density_rad_s_sqrt_hz: 0.0,
            accel_noise_density_mps2_sqrt_hz: 0.0,
            gyro_bias_random_walk_rad_s2_sqrt_hz: 0.0,
            accel_bias_random_walk_mps3_sqrt_hz: 0.0,
            lever_arm_m: [0.1, 0.0, 0.0],
            ..Default::default()
        };
        let mut imu = Imu::new(p.clone(), 3);
        let (bg, ba) = imu.biases();
        assert!(bg.norm() > 0.0 && ba.norm() > 0.0);
        // Spinning at 5 rad/s about z: the lever arm sees -w^2 r centripetal along x.
        let mut truth = TruthState::at_rest(SimTime::ZERO, Vector3::zeros());
        truth.omega_in_body_rad_s = Vector3::new(0.0, 0.0, 5.0);
        truth.specific_force_in_body_mps2 = Vector3::zeros();
        for k in 1..=5 {
            truth.time = SimTime(k * 1_000_000);
            imu.accumulate(&truth, 0.001);
        }
        let s = imu.sample(SimTime(5_000_000));
        assert!((s.gyro_rad_s.z - (5.0 + bg.z)).abs() < 1e-9);
        assert!((s.accel_mps2.x - (-2.5 + ba.x)).abs() < 1e-9, "{}", s.accel_mps2.x);
        assert!((s.delta_theta_rad.z - s.gyro_rad_s.z * 0.005).abs() < 1e-12);
        // Beyond 1000 deg/s the gyro clips.
        truth.omega_in_body_rad_s = Vector3::new(30.0, 0.0, 0.0);
        imu.accumulate(&truth, 0.005);
        let s = imu.sample(SimTime(10_000_000));
        assert!((s.gyro_rad_s.x - p.gyro_range_rad_s).abs() < 1e-12 && imu.saturated == 1);
    }
}
