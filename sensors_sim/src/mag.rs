//! The magnetometer: a constant local field given by declination, inclination and intensity
//! (from the scenario), rotated into the body frame, plus a hard-iron offset and white noise.

use crate::{ConfigError, check, check_rate, gauss3};
use msgs::sensors::MagSample;
use msgs::{SimDuration, SimTime};
use nalgebra::{UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Magnetometer parameters (`[sensors.mag]`). The field defaults are those near Barcelona.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MagParams {
    /// Output rate, Hz.
    pub rate_hz: f64,
    /// Declination (east of true north), degrees.
    pub declination_deg: f64,
    /// Inclination (dip, positive down), degrees.
    pub inclination_deg: f64,
    /// Total intensity, microtesla.
    pub intensity_ut: f64,
    /// White noise standard deviation per axis, microtesla.
    pub noise_sigma_ut: f64,
    /// Hard-iron offset in the body frame, microtesla.
    pub hard_iron_ut: [f64; 3],
}

impl Default for MagParams {
    fn default() -> MagParams {
        MagParams {
            rate_hz: 50.0,
            declination_deg: 1.5,
            inclination_deg: 54.5,
            intensity_ut: 45.0,
            noise_sigma_ut: 0.3,
            hard_iron_ut: [0.0; 3],
        }
    }
}

impl MagParams {
    /// Every out-of-range value.
    pub fn validate(&self) -> Vec<ConfigError> {
        let mut e = Vec::new();
        check_rate(self.rate_hz, 1.0, 1000.0, &mut e);
        check(
            "declination_deg",
            self.declination_deg.abs() <= 180.0,
            format!("expected -180..180, got {}", self.declination_deg),
            &mut e,
        );
        check(
            "inclination_deg",
            self.inclination_deg.abs() <= 90.0,
            format!("expected -90..90, got {}", self.inclination_deg),
            &mut e,
        );
        check(
            "intensity_ut",
            (10.0..=100.0).contains(&self.intensity_ut),
            format!("expected 10..100 uT, got {}", self.intensity_ut),
            &mut e,
        );
        check(
            "noise_sigma_ut",
            self.noise_sigma_ut >= 0.0,
            format!("expected >= 0, got {}", self.noise_sigma_ut),
            &mut e,
        );
        check(
            "hard_iron_ut",
            self.hard_iron_ut.iter().all(|x| x.is_finite() && x.abs() < 1000.0),
            "expected finite values within 1000 uT",
            &mut e,
        );
        e
    }
    /// The field in NED, microtesla.
    pub fn field_in_ned_ut(&self) -> Vector3<f64> {
        let (d, i) = (self.declination_deg.to_radians(), self.inclination_deg.to_radians());
        self.intensity_ut * Vector3::new(i.cos() * d.cos(), i.cos() * d.sin(), i.sin())
    }
}

/// Magnetometer state.
pub struct Mag {
    p: MagParams,
    rng: ChaCha8Rng,
    period: SimDuration,
    next: SimTime,
    field_in_ned: Vector3<f64>,
}

impl Mag {
    /// A magnetometer with its own RNG stream.
    pub fn new(p: MagParams, seed: u64) -> Mag {
        let period = SimDuration::from_rate_hz(p.rate_hz);
        Mag { field_in_ned: p.field_in_ned_ut(), p, rng: ChaCha8Rng::seed_from_u64(seed), period, next: SimTime::ZERO }
    }
    /// True when a sample is due.
    pub fn due(&self, t: SimTime) -> bool {
        t >= self.next
    }
    /// The sample at `t` for an attitude.
    pub fn sample(&mut self, t: SimTime, ned_from_body: &UnitQuaternion<f64>) -> MagSample {
        self.next += self.period;
        let b = ned_from_body.inverse() * self.field_in_ned
            + Vector3::from(self.p.hard_iron_ut)
            + gauss3(&mut self.rng, self.p.noise_sigma_ut);
        MagSample { time: t, field_ut: b }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn heading_from_the_field_recovers_yaw_plus_declination() {
        let p = MagParams { noise_sigma_ut: 0.0, ..Default::default() };
        let mut m = Mag::new(p.clone(), 1);
        let yaw = 0.7;
        let s = m.sample(SimTime::ZERO, &UnitQuaternion::from_euler_angles(0.0, 0.0, yaw));
        // Level: magnetic heading = -atan2(By, Bx); true heading = magnetic + declination.
        let heading = (-s.field_ut.y).atan2(s.field_ut.x) + p.declination_deg.to_radians();
        assert!((heading - yaw).abs() < 1e-9);
        assert!((s.field_ut.norm() - 45.0).abs() < 1e-9);
    }
}
