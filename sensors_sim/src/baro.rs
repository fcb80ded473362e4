//! The barometer (MS5611-like): static pressure of the standard atmosphere at the true
//! altitude, plus a turn-on offset, a slowly drifting bias (first-order Gauss-Markov) and
//! white noise. MS5611 at OSR 4096 resolves about 0.012 mbar (10 cm); the defaults give
//! 1.2 Pa of noise, a 20 Pa turn-on offset and 6 Pa of drift over minutes.

use crate::{ConfigError, check, check_non_negative, check_rate};
use msgs::sensors::{BaroSample, isa_pressure_pa, isa_temperature_c};
use msgs::{SimDuration, SimTime};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// Barometer parameters (`[sensors.baro]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BaroParams {
    /// Output rate, Hz.
    pub rate_hz: f64,
    /// White noise standard deviation, Pa.
    pub noise_sigma_pa: f64,
    /// Turn-on offset standard deviation, Pa.
    pub turn_on_offset_sigma_pa: f64,
    /// Drifting bias standard deviation, Pa.
    pub drift_sigma_pa: f64,
    /// Drift correlation time, s.
    pub drift_tau_s: f64,
}

impl Default for BaroParams {
    fn default() -> BaroParams {
        BaroParams {
            rate_hz: 50.0,
            noise_sigma_pa: 1.2,
            turn_on_offset_sigma_pa: 20.0,
            drift_sigma_pa: 6.0,
            drift_tau_s: 300.0,
        }
    }
}

impl BaroParams {
    /// Every out-of-range value.
    pub fn validate(&self) -> Vec<ConfigError> {
        let mut e = Vec::new();
        check_rate(self.rate_hz, 1.0, 1000.0, &mut e);
        check_non_negative(
            &[
                ("noise_sigma_pa", self.noise_sigma_pa),
                ("turn_on_offset_sigma_pa", self.turn_on_offset_sigma_pa),
                ("drift_sigma_pa", self.drift_sigma_pa),
            ],
            &mut e,
        );
        check(
            "drift_tau_s",
            self.drift_tau_s > 0.0,
            format!("expected a positive time, got {}", self.drift_tau_s),
            &mut e,
        );
        e
    }
}

/// Barometer state.
pub struct Baro {
    p: BaroParams,
    rng: ChaCha8Rng,
    period: SimDuration,
    next: SimTime,
    offset_pa: f64,
    drift_pa: f64,
}

impl Baro {
    /// A barometer with its own RNG stream.
    pub fn new(p: BaroParams, seed: u64) -> Baro {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n: f64 = StandardNormal.sample(&mut rng);
        let period = SimDuration::from_rate_hz(p.rate_hz);
        Baro { offset_pa: n * p.turn_on_offset_sigma_pa, p, rng, period, next: SimTime::ZERO, drift_pa: 0.0 }
    }
    /// True when a sample is due.
    pub fn due(&self, t: SimTime) -> bool {
        t >= self.next
    }
    /// The sample at `t` for a true altitude above mean sea level (m).
    pub fn sample(&mut self, t: SimTime, alt_amsl_m: f64) -> BaroSample {
        self.next += self.period;
        let dt = self.period.as_secs_f64();
        let a = (-dt / self.p.drift_tau_s).exp();
        let w: f64 = StandardNormal.sample(&mut self.rng);
        self.drift_pa = a * self.drift_pa + (1.0 - a * a).sqrt() * self.p.drift_sigma_pa * w;
        let n: f64 = StandardNormal.sample(&mut self.rng);
        BaroSample {
            time: t,
            pressure_pa: isa_pressure_pa(alt_amsl_m) + self.offset_pa + self.drift_pa + n * self.p.noise_sigma_pa,
            temperature_c: isa_temperature_c(alt_amsl_m),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use msgs::sensors::isa_altitude_m;

    #[test]
    fn altitude_changes_show_up_at_centimetre_level_noise() {
        let p = BaroParams { turn_on_offset_sigma_pa: 0.0, drift_sigma_pa: 0.0, ..Default::default() };
        let mut b = Baro::new(p, 1);
        let lo: f64 = (0..50).map(|k| isa_altitude_m(b.sample(SimTime(k), 150.0).pressure_pa)).sum::<f64>() / 50.0;
        let hi: f64 = (0..50).map(|k| isa_altitude_m(b.sample(SimTime(k), 160.0).pressure_pa)).sum::<f64>() / 50.0;
        assert!((hi - lo - 10.0).abs() < 0.1, "{}", hi - lo);
    }
}
