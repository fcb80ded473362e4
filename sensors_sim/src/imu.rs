//! The IMU: the VI-sensor's ADIS16448 (thesis 2.3.1), at 200 Hz.
//!
//! **Defaults: the ADIS16448 datasheet** (Analog Devices, Table 1, 1 sigma):
//! - gyro angular random walk 0.66 deg/sqrt(h) (1.920e-4 rad/s/sqrt(Hz)), in-run bias
//!   stability 14.5 deg/h, initial bias error 0.7 deg/s, sensitivity repeatability 1%,
//!   axis-to-axis misalignment 0.05 deg, range 1000 deg/s;
//! - accelerometer velocity random walk 0.11 m/s/sqrt(h) (1.833e-3 m/s^2/sqrt(Hz)), in-run
//!   bias stability 0.25 mg, initial bias error 16 mg, sensitivity repeatability 1%,
//!   axis-to-axis misalignment 0.2 deg, range 18 g.
//!
//! The in-run stability and the random walks are the figures the issue quotes; the initial
//! bias, repeatability and misalignment figures are the datasheet's as we read them (the
//! tree holds no copy of it: check them against the PDF before relying on them). The
//! datasheet gives no rate random walk: the default is set so that the Allan curve climbs
//! back to the stability floor at one hour, as MEMS curves of this grade do. The values the
//! MAV simulators use (RotorS, PX4 SITL: twice the datasheet's noise, a pure random-walk
//! bias, no instability floor) are the preset `"rotors"` (`[sensors.imu] preset = "rotors"`).
//!
//! The model integrates the truth at the physics rate ([`Imu::accumulate`], every step) and
//! emits one sample per IMU period ([`Imu::sample`]): true delta-theta and delta-v over the
//! interval (thesis Eq. 3.1-3.2: the body's turn over each physics step, from the attitude
//! change, and the physics' velocity change less gravity's), then per axis
//! `measured = M (true_mean + bias) + white`, saturated to the sensor's range, where M holds
//! the scale factors and misalignment drawn at turn-on, and the white noise has standard
//! deviation `N / sqrt(dt)`. The bias is the turn-on bias, plus a random walk (rate random
//! walk K), plus the **bias instability**: a sum of [`FLICKER_TAUS_S`].len() first-order
//! Gauss-Markov processes with correlation times spread over 1-1000 s, which together
//! approximate flicker noise, the flat bottom of an Allan curve. Their common standard
//! deviation is solved at turn-on ([`ImuParams::flicker_sigma`]) so that the model's Allan
//! deviation (white + random walk + the processes, exactly) has its minimum at the stated
//! in-run stability, as the datasheet defines it (the Allan minimum). Specific force comes
//! from `sim` (the physics step's velocity change less gravity's); the lever arm adds
//! `dw/dt x r + w x (w x r)`.
//!
//! **The rotating Earth** ([`Imu::on_earth`], which the runner always calls): the world is
//! the tangent plane at the scenario's origin, fixed to the Earth, and its physics has a
//! constant gravity and no rotation; a real IMU there senses the Earth's rotation (15 deg/h,
//! about the ADIS16448's in-run stability) and the Coriolis force of its velocity over the
//! Earth, and gravity weakens by 3 ug a metre of height. The model adds all three to the
//! truth (`omega_ib = omega_eb + C_n^b omega_ie^n`, `f = f_sim + 2 omega_ie^n x v +
//! (g_0 - g(h)) down`), so a navigation filter that models the Earth (the copilot's) sees
//! what it would on a vehicle. Not modelled: the tilt of the true vertical away from the
//! origin's (0.01 deg a kilometre).

use crate::{ConfigError, check, check_non_negative, check_rate, gauss3};
use msgs::sensors::ImuSample;
use msgs::state::TruthState;
use msgs::{SimDuration, SimTime};
use nalgebra::{Matrix3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Correlation times of the Gauss-Markov processes whose sum is the bias instability, s.
pub const FLICKER_TAUS_S: [f64; 5] = [1.0, 5.623, 31.62, 177.8, 1000.0];

/// A named set of IMU parameters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ImuPreset {
    /// The ADIS16448 datasheet (the default).
    #[default]
    Adis16448,
    /// What RotorS and PX4 SITL use for the ADIS16448: twice the datasheet's noise, a pure
    /// random-walk bias.
    Rotors,
    /// Every error off (noise, biases, scale factors, misalignment): the true increments,
    /// for checking a mechanization (`tests/py/free_inertial.toml`).
    Ideal,
}

/// IMU parameters (scenario table `[sensors.imu]`: a `preset`, then any key of it changed).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ImuParams {
    /// Output rate, Hz (up to the physics rate).
    pub rate_hz: f64,
    /// Gyro white noise density (angular random walk), rad/s/sqrt(Hz).
    pub gyro_noise_density_rad_s_sqrt_hz: f64,
    /// Gyro bias random walk (rate random walk), rad/s^2/sqrt(Hz).
    pub gyro_bias_random_walk_rad_s2_sqrt_hz: f64,
    /// Gyro in-run bias stability (the Allan deviation's minimum), rad/s; 0: none.
    pub gyro_bias_instability_rad_s: f64,
    /// Gyro turn-on bias standard deviation, rad/s.
    pub gyro_turn_on_bias_sigma_rad_s: f64,
    /// Accelerometer white noise density (velocity random walk), m/s^2/sqrt(Hz).
    pub accel_noise_density_mps2_sqrt_hz: f64,
    /// Accelerometer bias random walk, m/s^3/sqrt(Hz).
    pub accel_bias_random_walk_mps3_sqrt_hz: f64,
    /// Accelerometer in-run bias stability (the Allan deviation's minimum), m/s^2; 0: none.
    pub accel_bias_instability_mps2: f64,
    /// Accelerometer turn-on bias standard deviation, m/s^2.
    pub accel_turn_on_bias_sigma_mps2: f64,
    /// Gyro scale-factor error standard deviation (fraction), drawn at turn-on.
    pub gyro_scale_factor_sigma: f64,
    /// Accelerometer scale-factor error standard deviation (fraction), drawn at turn-on.
    pub accel_scale_factor_sigma: f64,
    /// Gyro axis misalignment standard deviation, rad, drawn at turn-on.
    pub gyro_misalignment_sigma_rad: f64,
    /// Accelerometer axis misalignment standard deviation, rad, drawn at turn-on.
    pub accel_misalignment_sigma_rad: f64,
    /// Gyro range, rad/s (ADIS16448: 1000 deg/s).
    pub gyro_range_rad_s: f64,
    /// Accelerometer range, m/s^2 (ADIS16448: 18 g).
    pub accel_range_mps2: f64,
    /// IMU position relative to the centre of mass, body FRD, m.
    pub lever_arm_m: [f64; 3],
}

impl Default for ImuParams {
    fn default() -> ImuParams {
        ImuParams::preset(ImuPreset::Adis16448)
    }
}

const G: f64 = 9.80665;

impl ImuParams {
    /// The parameters of a preset.
    pub fn preset(p: ImuPreset) -> ImuParams {
        let deg = std::f64::consts::PI / 180.0;
        match p {
            ImuPreset::Adis16448 => {
                let gyro_floor = 14.5 * deg / 3600.0;
                let accel_floor = 0.25e-3 * G;
                ImuParams {
                    rate_hz: 200.0,
                    gyro_noise_density_rad_s_sqrt_hz: 0.66 * deg / 60.0,
                    gyro_bias_random_walk_rad_s2_sqrt_hz: gyro_floor * (3.0f64 / 3600.0).sqrt(),
                    gyro_bias_instability_rad_s: gyro_floor,
                    gyro_turn_on_bias_sigma_rad_s: 0.7 * deg,
                    accel_noise_density_mps2_sqrt_hz: 0.11 / 60.0,
                    accel_bias_random_walk_mps3_sqrt_hz: accel_floor * (3.0f64 / 3600.0).sqrt(),
                    accel_bias_instability_mps2: accel_floor,
                    accel_turn_on_bias_sigma_mps2: 16e-3 * G,
                    gyro_scale_factor_sigma: 0.01,
                    accel_scale_factor_sigma: 0.01,
                    gyro_misalignment_sigma_rad: 0.05 * deg,
                    accel_misalignment_sigma_rad: 0.2 * deg,
                    gyro_range_rad_s: 1000.0 * deg,
                    accel_range_mps2: 18.0 * G,
                    lever_arm_m: [0.0; 3],
                }
            }
            ImuPreset::Rotors => ImuParams {
                rate_hz: 200.0,
                gyro_noise_density_rad_s_sqrt_hz: 3.394e-4,
                gyro_bias_random_walk_rad_s2_sqrt_hz: 3.8785e-5,
                gyro_bias_instability_rad_s: 0.0,
                gyro_turn_on_bias_sigma_rad_s: 8.727e-3,
                accel_noise_density_mps2_sqrt_hz: 4.0e-3,
                accel_bias_random_walk_mps3_sqrt_hz: 6.0e-3,
                accel_bias_instability_mps2: 0.0,
                accel_turn_on_bias_sigma_mps2: 0.196,
                gyro_scale_factor_sigma: 0.0,
                accel_scale_factor_sigma: 0.0,
                gyro_misalignment_sigma_rad: 0.0,
                accel_misalignment_sigma_rad: 0.0,
                gyro_range_rad_s: 1000.0 * deg,
                accel_range_mps2: 18.0 * G,
                lever_arm_m: [0.0; 3],
            },
            ImuPreset::Ideal => ImuParams {
                gyro_noise_density_rad_s_sqrt_hz: 0.0,
                gyro_bias_random_walk_rad_s2_sqrt_hz: 0.0,
                gyro_bias_instability_rad_s: 0.0,
                gyro_turn_on_bias_sigma_rad_s: 0.0,
                accel_noise_density_mps2_sqrt_hz: 0.0,
                accel_bias_random_walk_mps3_sqrt_hz: 0.0,
                accel_bias_instability_mps2: 0.0,
                accel_turn_on_bias_sigma_mps2: 0.0,
                gyro_scale_factor_sigma: 0.0,
                accel_scale_factor_sigma: 0.0,
                gyro_misalignment_sigma_rad: 0.0,
                accel_misalignment_sigma_rad: 0.0,
                ..ImuParams::preset(ImuPreset::Adis16448)
            },
        }
    }

    /// Every out-of-range value.
    pub fn validate(&self) -> Vec<ConfigError> {
        let mut e = Vec::new();
        check_rate(self.rate_hz, 1.0, 1000.0, &mut e);
        check_non_negative(
            &[
                ("gyro_noise_density_rad_s_sqrt_hz", self.gyro_noise_density_rad_s_sqrt_hz),
                ("gyro_bias_random_walk_rad_s2_sqrt_hz", self.gyro_bias_random_walk_rad_s2_sqrt_hz),
                ("gyro_bias_instability_rad_s", self.gyro_bias_instability_rad_s),
                ("gyro_turn_on_bias_sigma_rad_s", self.gyro_turn_on_bias_sigma_rad_s),
                ("accel_noise_density_mps2_sqrt_hz", self.accel_noise_density_mps2_sqrt_hz),
                ("accel_bias_random_walk_mps3_sqrt_hz", self.accel_bias_random_walk_mps3_sqrt_hz),
                ("accel_bias_instability_mps2", self.accel_bias_instability_mps2),
                ("accel_turn_on_bias_sigma_mps2", self.accel_turn_on_bias_sigma_mps2),
                ("gyro_scale_factor_sigma", self.gyro_scale_factor_sigma),
                ("accel_scale_factor_sigma", self.accel_scale_factor_sigma),
                ("gyro_misalignment_sigma_rad", self.gyro_misalignment_sigma_rad),
                ("accel_misalignment_sigma_rad", self.accel_misalignment_sigma_rad),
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

    /// The standard deviation of each of the bias-instability processes that puts the
    /// model's Allan deviation minimum at `floor` (gyro: `true`), given its white noise and
    /// random walk; 0 when those alone already lie at or above it.
    pub fn flicker_sigma(&self, gyro: bool) -> f64 {
        let (n, k, floor) = self.noise_terms(gyro);
        if floor <= 0.0 || min_adev(n, k, 0.0).1 >= floor {
            return 0.0;
        }
        let (mut lo, mut hi) = (0.0, 4.0 * floor);
        // 36 halvings: within 1e-10 of the floor.
        for _ in 0..36 {
            let mid = 0.5 * (lo + hi);
            if min_adev(n, k, mid).1 < floor { lo = mid } else { hi = mid }
        }
        0.5 * (lo + hi)
    }

    /// The model's Allan deviation at `tau_s` (gyro rad/s or accel m/s^2), and where its
    /// minimum is and what it is: what a static record should show.
    pub fn modelled_adev(&self, gyro: bool, tau_s: f64) -> f64 {
        let (n, k, _) = self.noise_terms(gyro);
        model_avar(n, k, self.flicker_sigma(gyro), tau_s).sqrt()
    }

    /// `(tau_s, adev)` of the model's Allan minimum.
    pub fn modelled_floor(&self, gyro: bool) -> (f64, f64) {
        let (n, k, _) = self.noise_terms(gyro);
        min_adev(n, k, self.flicker_sigma(gyro))
    }

    fn noise_terms(&self, gyro: bool) -> (f64, f64, f64) {
        if gyro {
            (
                self.gyro_noise_density_rad_s_sqrt_hz,
                self.gyro_bias_random_walk_rad_s2_sqrt_hz,
                self.gyro_bias_instability_rad_s,
            )
        } else {
            (
                self.accel_noise_density_mps2_sqrt_hz,
                self.accel_bias_random_walk_mps3_sqrt_hz,
                self.accel_bias_instability_mps2,
            )
        }
    }
}

/// Allan variance at `tau` of a first-order Gauss-Markov process of variance `var` and
/// correlation time `t` (IEEE Std 952 annex C: `q T^2 / tau (1 - T / (2 tau) (3 - 4 e^-x + e^-2x))`,
/// `x = tau / T`, `q = 2 var / T`).
fn gm_avar(var: f64, t: f64, tau: f64) -> f64 {
    let x = tau / t;
    2.0 * var * t / tau * (1.0 - (3.0 - 4.0 * (-x).exp() + (-2.0 * x).exp()) / (2.0 * x))
}

/// The model's Allan variance: white `n`, random walk `k`, flicker processes of std `s`.
fn model_avar(n: f64, k: f64, s: f64, tau: f64) -> f64 {
    n * n / tau + k * k * tau / 3.0 + FLICKER_TAUS_S.iter().map(|&t| gm_avar(s * s, t, tau)).sum::<f64>()
}

/// `(tau, adev)` at the model's minimum, over 0.01 s to 30 h (20 points a decade: the
/// curve is flat near its minimum, so the value is found to well under 1%).
fn min_adev(n: f64, k: f64, s: f64) -> (f64, f64) {
    (0..=140)
        .map(|i| {
            let tau = 10f64.powf(-2.0 + 7.0 * i as f64 / 140.0);
            (tau, model_avar(n, k, s, tau).sqrt())
        })
        .fold((f64::NAN, f64::INFINITY), |best, x| if x.1 < best.1 { x } else { best })
}

/// What `[sensors.imu]` may hold: a preset and any of its keys.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ImuTable {
    preset: Option<ImuPreset>,
    rate_hz: Option<f64>,
    gyro_noise_density_rad_s_sqrt_hz: Option<f64>,
    gyro_bias_random_walk_rad_s2_sqrt_hz: Option<f64>,
    gyro_bias_instability_rad_s: Option<f64>,
    gyro_turn_on_bias_sigma_rad_s: Option<f64>,
    accel_noise_density_mps2_sqrt_hz: Option<f64>,
    accel_bias_random_walk_mps3_sqrt_hz: Option<f64>,
    accel_bias_instability_mps2: Option<f64>,
    accel_turn_on_bias_sigma_mps2: Option<f64>,
    gyro_scale_factor_sigma: Option<f64>,
    accel_scale_factor_sigma: Option<f64>,
    gyro_misalignment_sigma_rad: Option<f64>,
    accel_misalignment_sigma_rad: Option<f64>,
    gyro_range_rad_s: Option<f64>,
    accel_range_mps2: Option<f64>,
    lever_arm_m: Option<[f64; 3]>,
}

impl<'de> Deserialize<'de> for ImuParams {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<ImuParams, D::Error> {
        let t = ImuTable::deserialize(d)?;
        let mut p = ImuParams::preset(t.preset.unwrap_or_default());
        macro_rules! set {
            ($($f:ident),*) => { $(if let Some(v) = t.$f { p.$f = v; })* };
        }
        set!(
            rate_hz,
            gyro_noise_density_rad_s_sqrt_hz,
            gyro_bias_random_walk_rad_s2_sqrt_hz,
            gyro_bias_instability_rad_s,
            gyro_turn_on_bias_sigma_rad_s,
            accel_noise_density_mps2_sqrt_hz,
            accel_bias_random_walk_mps3_sqrt_hz,
            accel_bias_instability_mps2,
            accel_turn_on_bias_sigma_mps2,
            gyro_scale_factor_sigma,
            accel_scale_factor_sigma,
            gyro_misalignment_sigma_rad,
            accel_misalignment_sigma_rad,
            gyro_range_rad_s,
            accel_range_mps2,
            lever_arm_m
        );
        Ok(p)
    }
}

/// The IMU's state.
pub struct Imu {
    p: ImuParams,
    rng: ChaCha8Rng,
    period: SimDuration,
    next: SimTime,
    /// Turn-on bias plus random walk.
    gyro_bias: Vector3<f64>,
    accel_bias: Vector3<f64>,
    /// The bias-instability processes (one per [`FLICKER_TAUS_S`]) and their std.
    gyro_flicker: [Vector3<f64>; 5],
    accel_flicker: [Vector3<f64>; 5],
    flicker_sigma: (f64, f64),
    /// `(dt, [(phi, kick)])` of the last interval (intervals are almost always equal).
    flicker_step: (f64, [(f64, f64); 5]),
    gyro_m: Matrix3<f64>,
    accel_m: Matrix3<f64>,
    d_theta: Vector3<f64>,
    d_v: Vector3<f64>,
    acc_s: f64,
    last_w: Option<Vector3<f64>>,
    /// The attitude at the previous physics step.
    last_q: Option<nalgebra::UnitQuaternion<f64>>,
    /// The Earth's rotation at the origin (NED rad/s), the origin, and the world's gravity.
    earth: Option<(Vector3<f64>, msgs::geo::Lla, f64)>,
    /// Samples whose rate or force was clipped at the range.
    pub saturated: u64,
}

impl Imu {
    /// A powered-up IMU with its turn-on errors drawn from its own RNG stream.
    pub fn new(p: ImuParams, seed: u64) -> Imu {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let gyro_bias = gauss3(&mut rng, p.gyro_turn_on_bias_sigma_rad_s);
        let accel_bias = gauss3(&mut rng, p.accel_turn_on_bias_sigma_mps2);
        let errors = |rng: &mut ChaCha8Rng, scale: f64, misalignment: f64| {
            let s = gauss3(rng, scale);
            let m = gauss3(rng, misalignment);
            // Small-angle misalignment (skew part) plus scale factors on the diagonal.
            Matrix3::new(1.0 + s.x, -m.z, m.y, m.z, 1.0 + s.y, -m.x, -m.y, m.x, 1.0 + s.z)
        };
        let gyro_m = errors(&mut rng, p.gyro_scale_factor_sigma, p.gyro_misalignment_sigma_rad);
        let accel_m = errors(&mut rng, p.accel_scale_factor_sigma, p.accel_misalignment_sigma_rad);
        // A powered-up sensor's instability processes are in their stationary state.
        let flicker_sigma = (p.flicker_sigma(true), p.flicker_sigma(false));
        let gyro_flicker = std::array::from_fn(|_| gauss3(&mut rng, flicker_sigma.0));
        let accel_flicker = std::array::from_fn(|_| gauss3(&mut rng, flicker_sigma.1));
        let period = SimDuration::from_rate_hz(p.rate_hz);
        Imu {
            p,
            rng,
            period,
            next: SimTime::ZERO + period,
            gyro_bias,
            accel_bias,
            gyro_flicker,
            accel_flicker,
            flicker_sigma,
            flicker_step: (f64::NAN, [(0.0, 0.0); 5]),
            gyro_m,
            accel_m,
            d_theta: Vector3::zeros(),
            d_v: Vector3::zeros(),
            acc_s: 0.0,
            last_w: None,
            last_q: None,
            earth: None,
            saturated: 0,
        }
    }

    /// The current biases (gyro rad/s, accel m/s^2: turn-on, random walk and
    /// instability): truth for filter evaluation.
    pub fn biases(&self) -> (Vector3<f64>, Vector3<f64>) {
        let sum = |f: &[Vector3<f64>; 5]| f.iter().sum::<Vector3<f64>>();
        (self.gyro_bias + sum(&self.gyro_flicker), self.accel_bias + sum(&self.accel_flicker))
    }

    /// Integrates the truth over one physics step of `dt_s` ending at `truth.time`.
    pub fn accumulate(&mut self, truth: &TruthState, dt_s: f64) {
        let w = truth.omega_in_body_rad_s;
        let r = Vector3::from(self.p.lever_arm_m);
        let w_dot = self.last_w.map_or(Vector3::zeros(), |l| (w - l) / dt_s);
        self.last_w = Some(w);
        let mut f = truth.specific_force_in_body_mps2 + w_dot.cross(&r) + w.cross(&w.cross(&r));
        // The gyro integrates the body's actual turn over the step (the attitude change),
        // so that its increments follow the attitude through contacts too, where the
        // solver's angular velocity and the rotation it applies differ (a vehicle settling on
        // its legs read 1.8e-4 rad/s of rate for a turn ten times smaller).
        let turned = self.last_q.map(|q0| (q0.inverse() * truth.ned_from_body).scaled_axis() / dt_s);
        self.last_q = Some(truth.ned_from_body);
        let mut w_ib = turned.unwrap_or(w);
        if let Some((w_ie, origin, g0)) = &self.earth {
            let body_from_ned = truth.ned_from_body.inverse();
            w_ib += body_from_ned * w_ie;
            let here = msgs::geo::Lla { alt_m: origin.alt_m - truth.p_in_ned.z, ..*origin };
            let extra =
                2.0 * w_ie.cross(&truth.v_in_ned) + Vector3::new(0.0, 0.0, g0 - msgs::geo::normal_gravity_mps2(&here));
            f += body_from_ned * extra;
        }
        self.d_theta += w_ib * dt_s;
        self.d_v += f * dt_s;
        self.acc_s += dt_s;
    }

    /// The IMU on the rotating Earth at `origin`, in a world whose physics uses gravity
    /// `gravity_mps2` (see the module's notes).
    pub fn on_earth(mut self, origin: msgs::geo::Lla, gravity_mps2: f64) -> Imu {
        let (s, c) = origin.lat_rad.sin_cos();
        let omega = 7.292_115_146_7e-5;
        self.earth = Some((Vector3::new(omega * c, 0.0, -omega * s), origin, gravity_mps2));
        self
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
        // The instability processes, each an exact first-order Gauss-Markov step.
        let (sg, sa) = self.flicker_sigma;
        if sg > 0.0 || sa > 0.0 {
            if self.flicker_step.0 != dt {
                let step = FLICKER_TAUS_S.map(|tau| {
                    let phi = (-dt / tau).exp();
                    (phi, (1.0 - phi * phi).sqrt())
                });
                self.flicker_step = (dt, step);
            }
            for (k, &(phi, kick)) in self.flicker_step.1.iter().enumerate() {
                self.gyro_flicker[k] = self.gyro_flicker[k] * phi + gauss3(&mut self.rng, sg * kick);
                self.accel_flicker[k] = self.accel_flicker[k] * phi + gauss3(&mut self.rng, sa * kick);
            }
        }
        let (gyro_bias, accel_bias) = self.biases();
        let n_g = gauss3(&mut self.rng, self.p.gyro_noise_density_rad_s_sqrt_hz / sqrt_dt);
        let n_a = gauss3(&mut self.rng, self.p.accel_noise_density_mps2_sqrt_hz / sqrt_dt);
        let mut gyro = self.gyro_m * (w_true + gyro_bias) + n_g;
        let mut accel = self.accel_m * (f_true + accel_bias) + n_a;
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

/// `seconds` of an IMU with `p` and `seed` lying still, level, at rest (specific force
/// -g along body z): what an Allan-variance characterisation records.
pub fn static_record(p: &ImuParams, seconds: f64, seed: u64) -> Vec<ImuSample> {
    let mut imu = Imu::new(p.clone(), seed);
    let mut truth = TruthState::at_rest(SimTime::ZERO, Vector3::zeros());
    truth.specific_force_in_body_mps2 = Vector3::new(0.0, 0.0, -G);
    let dt = 1.0 / p.rate_hz; // one "physics" step per sample suffices at rest
    let n = (seconds * p.rate_hz).max(0.0) as u64;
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

/// What a static record reads as, the datasheet's way, per sensor (gyro rad/s, accel
/// m/s^2): the white-noise density N (the -1/2 slope, read at tau = 0.1 s where white noise
/// dominates both sensors: N = sigma sqrt(tau)) and the in-run bias stability (the Allan
/// deviation over the flat band around the model's minimum, tau_min / 2 to 2 tau_min, where
/// the model stays within 4% of its floor). Each is the root of the mean over the axes of
/// its square.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ReadFigures {
    /// Noise density, per unit / sqrt(Hz).
    pub noise_density: f64,
    /// In-run bias stability, per unit.
    pub stability: f64,
    /// The cluster time the stability band is centred on, s.
    pub floor_tau_s: f64,
}

/// Reads [`ReadFigures`] of the gyro (`true`) or the accelerometer from `rec`, made with `p`.
pub fn read_figures(rec: &[ImuSample], p: &ImuParams, gyro: bool) -> ReadFigures {
    use crate::allan::overlapping_adev;
    let (tau_min, _) = p.modelled_floor(gyro);
    let band: Vec<f64> = [0.5, 0.71, 1.0, 1.41, 2.0].iter().map(|f| f * tau_min).collect();
    let (mut n2, mut floor2) = (0.0, 0.0);
    for a in 0..3 {
        let y: Vec<f64> = rec.iter().map(|s| if gyro { s.gyro_rad_s[a] } else { s.accel_mps2[a] }).collect();
        n2 += overlapping_adev(&y, p.rate_hz, &[0.1]).first().map_or(0.0, |x| x.1 * x.1 * x.0) / 3.0;
        let b = overlapping_adev(&y, p.rate_hz, &band);
        floor2 += b.iter().map(|x| x.1 * x.1).sum::<f64>() / b.len().max(1) as f64 / 3.0;
    }
    ReadFigures { noise_density: n2.sqrt(), stability: floor2.sqrt(), floor_tau_s: tau_min }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::allan::overlapping_adev;
    use nalgebra::Vector3;

    /// Noise density N read at tau = 0.1 s (white noise dominates there for both sensors:
    /// N = sigma sqrt(tau)), per axis squared, averaged over the axes.
    fn density2(y: &[f64], rate_hz: f64) -> f64 {
        let a = overlapping_adev(y, rate_hz, &[0.1]);
        a[0].1 * a[0].1 * a[0].0
    }

    fn axis(rec: &[ImuSample], gyro: bool, axis: usize) -> Vec<f64> {
        rec.iter().map(|s| if gyro { s.gyro_rad_s[axis] } else { s.accel_mps2[axis] }).collect()
    }

    /// The RotorS preset (a pure random-walk bias): the Allan deviation of a 2-hour static
    /// record gives back its noise density and bias random walk (on the +1/2 slope, with the
    /// measured white part removed) within 10%, averaged over the three axes.
    #[test]
    fn the_rotors_preset_reads_back_its_noise_and_random_walk_within_10_percent() {
        let p = ImuParams::preset(ImuPreset::Rotors);
        let rec = static_record(&p, 7200.0, 11);
        for (gyro, n_want, k_want, k_taus) in [
            (
                true,
                p.gyro_noise_density_rad_s_sqrt_hz,
                p.gyro_bias_random_walk_rad_s2_sqrt_hz,
                [150.0, 200.0, 300.0, 400.0],
            ),
            (
                false,
                p.accel_noise_density_mps2_sqrt_hz,
                p.accel_bias_random_walk_mps3_sqrt_hz,
                [20.0, 50.0, 100.0, 200.0],
            ),
        ] {
            let (mut n2, mut k2) = (0.0, 0.0);
            for a in 0..3 {
                let y = axis(&rec, gyro, a);
                let n_axis2 = density2(&y, p.rate_hz);
                n2 += n_axis2 / 3.0;
                let b = overlapping_adev(&y, p.rate_hz, &k_taus);
                // sigma^2 = N^2 / tau + K^2 tau / 3  =>  K^2 = 3 (sigma^2 - N^2 / tau) / tau
                let kk: f64 =
                    b.iter().map(|(tau, s)| 3.0 * (s * s - n_axis2 / tau) / tau).sum::<f64>() / b.len() as f64;
                k2 += kk / 3.0;
            }
            let (n_got, k_got) = (n2.sqrt(), k2.sqrt());
            assert!((n_got / n_want - 1.0).abs() < 0.10, "gyro {gyro}: noise density {n_got:.4e} vs {n_want:.4e}");
            assert!((k_got / k_want - 1.0).abs() < 0.10, "gyro {gyro}: bias random walk {k_got:.4e} vs {k_want:.4e}");
        }
    }

    /// The model's own curve: its minimum is the stated in-run stability, and it is a
    /// floor, not a notch (within 35% of the minimum over a factor of 16 in tau).
    #[test]
    fn the_modelled_allan_curve_bottoms_out_at_the_stated_stability() {
        let p = ImuParams::default();
        for (gyro, floor) in [(true, p.gyro_bias_instability_rad_s), (false, p.accel_bias_instability_mps2)] {
            let (tau, min) = p.modelled_floor(gyro);
            assert!((min / floor - 1.0).abs() < 1e-3, "gyro {gyro}: floor {min:e} vs {floor:e}");
            for t in [tau / 4.0, tau * 4.0] {
                let a = p.modelled_adev(gyro, t);
                assert!(a < 1.35 * floor, "gyro {gyro}: adev {a:e} at {t} s, floor {floor:e} at {tau} s");
            }
        }
        // Without an instability term there is no process to add.
        assert_eq!(ImuParams::preset(ImuPreset::Rotors).flicker_sigma(true), 0.0);
    }

    /// Issue 14's check: a simulated static hour of the default IMU reads the datasheet's
    /// angular and velocity random walk (0.66 deg/sqrt(h), 0.11 m/s/sqrt(h)) and in-run bias
    /// stability (14.5 deg/h, 0.25 mg: the Allan deviation at the model's minimum) within
    /// 15%, averaged over the three axes (the stability over the floor's flat band); and the
    /// bias drifts over the hour as this grade of sensor does (the range of its one-minute
    /// means about 100-140 deg/h, against 420-906 deg/h with the pure random walk before).
    /// An hour is short for a 224 s cluster time: over seeds 1-10 the gyro stability reads
    /// 13.7-15.5 deg/h, but seed 5 reads 17.0 (+17%); accel 0.241-0.262 mg; ARW 0.659-0.663,
    /// VRW 0.1103-0.1112; the drift 100-138 deg/h.
    #[test]
    fn a_static_hour_reads_the_datasheet_random_walks_and_stability_within_15_percent() {
        let p = ImuParams::default();
        let mut imu = Imu::new(p.clone(), 1);
        let mut truth = TruthState::at_rest(SimTime::ZERO, Vector3::zeros());
        truth.specific_force_in_body_mps2 = Vector3::new(0.0, 0.0, -G);
        let period = SimDuration::from_rate_hz(p.rate_hz);
        let mut rec = Vec::new();
        // The bias's one-minute means (the drift a filter has to follow).
        let (mut minute, mut means) = (Vector3::zeros(), Vec::new());
        for k in 1..=(3600.0 * p.rate_hz) as u64 {
            let t = SimTime(k * period.as_nanos());
            truth.time = t;
            imu.accumulate(&truth, 1.0 / p.rate_hz);
            rec.push(imu.sample(t));
            minute += imu.biases().0 / (60.0 * p.rate_hz);
            if k % (60 * p.rate_hz as u64) == 0 {
                means.push(std::mem::replace(&mut minute, Vector3::zeros()));
            }
        }
        let per_h = 3600.0f64.sqrt();
        let deg = 180.0 / std::f64::consts::PI;
        for (gyro, n_want, floor_want) in [
            (true, p.gyro_noise_density_rad_s_sqrt_hz, p.gyro_bias_instability_rad_s),
            (false, p.accel_noise_density_mps2_sqrt_hz, p.accel_bias_instability_mps2),
        ] {
            let f = read_figures(&rec, &p, gyro);
            let (n_got, floor_got, tau_min) = (f.noise_density, f.stability, f.floor_tau_s);
            let (show_n, show_floor) = if gyro {
                (
                    format!("ARW {:.3} deg/sqrt(h)", n_got * deg * per_h),
                    format!("{:.2} deg/h", floor_got * deg * 3600.0),
                )
            } else {
                (format!("VRW {:.4} m/s/sqrt(h)", n_got * per_h), format!("{:.3} mg", floor_got / G * 1e3))
            };
            eprintln!("gyro {gyro}: {show_n}, stability {show_floor} at tau {tau_min:.0} s");
            assert!((n_got / n_want - 1.0).abs() < 0.15, "{show_n} vs {:.4e}", n_want);
            assert!((floor_got / floor_want - 1.0).abs() < 0.15, "stability {show_floor} vs {floor_want:.4e}");
        }
        let range = |i: usize| {
            let v = means.iter().map(|m| m[i]);
            v.clone().fold(f64::NEG_INFINITY, f64::max) - v.fold(f64::INFINITY, f64::min)
        };
        let wander_deg_h = (0..3).map(range).fold(0.0, f64::max) * deg * 3600.0;
        eprintln!("gyro bias wander over the hour (one-minute means): {wander_deg_h:.1} deg/h");
        assert!(wander_deg_h > 5.0 && wander_deg_h < 200.0, "{wander_deg_h} deg/h");
    }

    #[test]
    fn a_preset_is_named_and_its_keys_changed_in_a_scenario_table() {
        let p: ImuParams = toml::from_str("preset = \"rotors\"\nrate_hz = 100.0").expect("parses");
        assert_eq!(p, ImuParams { rate_hz: 100.0, ..ImuParams::preset(ImuPreset::Rotors) });
        let d: ImuParams = toml::from_str("").expect("parses");
        assert_eq!(d, ImuParams::default());
        let round: ImuParams = toml::from_str(&toml::to_string(&d).expect("writes")).expect("reads");
        assert_eq!(round, d);
        assert!(toml::from_str::<ImuParams>("preset = \"adis\"").is_err());
        assert!(toml::from_str::<ImuParams>("scale_factor_sigma = 0.1").is_err());
    }

    #[test]
    fn turn_on_bias_and_saturation_and_lever_arm_behave() {
        let p = ImuParams {
            gyro_turn_on_bias_sigma_rad_s: ImuParams::default().gyro_turn_on_bias_sigma_rad_s,
            accel_turn_on_bias_sigma_mps2: ImuParams::default().accel_turn_on_bias_sigma_mps2,
            lever_arm_m: [0.1, 0.0, 0.0],
            ..ImuParams::preset(ImuPreset::Ideal)
        };
        let mut imu = Imu::new(p.clone(), 3);
        let (bg, ba) = imu.biases();
        assert!(bg.norm() > 0.0 && ba.norm() > 0.0);
        // Spinning at 5 rad/s about z: the lever arm sees -w^2 r centripetal along x.
        let mut truth = TruthState::at_rest(SimTime::ZERO, Vector3::zeros());
        truth.omega_in_body_rad_s = Vector3::new(0.0, 0.0, 5.0);
        truth.specific_force_in_body_mps2 = Vector3::zeros();
        imu.accumulate(&truth, 0.001);
        imu.sample(SimTime(1_000_000));
        for k in 2..=6 {
            truth.time = SimTime(k * 1_000_000);
            truth.ned_from_body *= nalgebra::UnitQuaternion::from_scaled_axis(truth.omega_in_body_rad_s * 0.001);
            imu.accumulate(&truth, 0.001);
        }
        let s = imu.sample(SimTime(6_000_000));
        assert!((s.gyro_rad_s.z - (5.0 + bg.z)).abs() < 1e-9, "{}", s.gyro_rad_s);
        assert!((s.accel_mps2.x - (-2.5 + ba.x)).abs() < 1e-9, "{}", s.accel_mps2.x);
        assert!((s.delta_theta_rad.z - s.gyro_rad_s.z * 0.005).abs() < 1e-12);
        // Beyond 1000 deg/s the gyro clips.
        truth.omega_in_body_rad_s = Vector3::new(30.0, 0.0, 0.0);
        truth.ned_from_body *= nalgebra::UnitQuaternion::from_scaled_axis(truth.omega_in_body_rad_s * 0.005);
        imu.accumulate(&truth, 0.005);
        let s = imu.sample(SimTime(11_000_000));
        assert!((s.gyro_rad_s.x - p.gyro_range_rad_s).abs() < 1e-12 && imu.saturated == 1);
    }

    /// On the rotating Earth an error-free IMU at rest reads the Earth's rotation, 15 deg/h
    /// about the polar axis (north and up components by the latitude), and a vehicle flying
    /// east at 10 m/s feels the Coriolis force `2 omega x v`; 100 m up, gravity is 0.3 mm/s^2
    /// weaker.
    #[test]
    fn on_the_earth_the_gyro_reads_its_rotation_and_the_accelerometer_coriolis() {
        let p = ImuParams::preset(ImuPreset::Ideal);
        let origin = msgs::geo::Lla::from_deg(60.0, 10.0, 0.0);
        let g0 = msgs::geo::normal_gravity_mps2(&origin);
        let mut imu = Imu::new(p, 1).on_earth(origin, g0);
        let mut truth = TruthState::at_rest(SimTime::ZERO, Vector3::zeros());
        truth.specific_force_in_body_mps2 = Vector3::new(0.0, 0.0, -g0);
        imu.accumulate(&truth, 0.005);
        let s = imu.sample(SimTime(5_000_000));
        let omega = 15.041_f64.to_radians() / 3600.0;
        assert!((s.gyro_rad_s.x - omega * 0.5).abs() < 1e-8, "{}", s.gyro_rad_s);
        assert!((s.gyro_rad_s.z + omega * 0.75f64.sqrt()).abs() < 1e-8 && s.gyro_rad_s.y == 0.0);
        assert!((s.accel_mps2.z + g0).abs() < 1e-12);
        truth.v_in_ned = Vector3::new(0.0, 10.0, 0.0);
        truth.p_in_ned.z = -100.0;
        imu.accumulate(&truth, 0.005);
        let s = imu.sample(SimTime(10_000_000));
        // 2 omega x v with omega = W (cos L, 0, -sin L), v = (0, 10, 0): (2 W sin L 10, 0, 2 W cos L 10).
        assert!((s.accel_mps2.x - 20.0 * omega * 0.75f64.sqrt()).abs() < 1e-7, "{}", s.accel_mps2);
        let dz = s.accel_mps2.z + g0 - 20.0 * omega * 0.5;
        assert!((dz - 3.08e-4).abs() < 0.1e-4, "{dz}");
    }
}
