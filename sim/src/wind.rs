//! Wind: a mean vector plus seeded turbulence. Each horizontal and vertical component of
//! the gust follows a first-order Gauss-Markov process (the Dryden spectrum's low-order
//! approximation) with correlation time `length_scale_m / airspeed`, so gusts are smooth
//! and their standard deviation is the configured intensity.

use msgs::SimTime;
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// Wind parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct WindParams {
    /// Mean wind velocity (the air's motion), NED m/s.
    pub mean_in_ned_mps: Vector3<f64>,
    /// Standard deviation of horizontal gusts, m/s.
    pub gust_sigma_horizontal_mps: f64,
    /// Standard deviation of vertical gusts, m/s.
    pub gust_sigma_vertical_mps: f64,
    /// Turbulence length scale, m.
    pub length_scale_m: f64,
}

/// The wind field's state.
#[derive(Debug, Clone)]
pub struct Wind {
    params: WindParams,
    gust: Vector3<f64>,
    rng: ChaCha8Rng,
    current: Vector3<f64>,
}

impl Wind {
    /// A wind field with its own RNG stream.
    pub fn new(params: WindParams, seed: u64) -> Wind {
        Wind { current: params.mean_in_ned_mps, params, gust: Vector3::zeros(), rng: ChaCha8Rng::seed_from_u64(seed) }
    }
    /// Calm air.
    pub fn calm() -> Wind {
        Wind::new(WindParams::default(), 0)
    }
    /// Advances by `dt_s` and returns the wind at height `height_m` above the origin.
    pub fn step(&mut self, _t: SimTime, dt_s: f64, height_m: f64) -> Vector3<f64> {
        let p = &self.params;
        if p.gust_sigma_horizontal_mps > 0.0 || p.gust_sigma_vertical_mps > 0.0 {
            let speed = p.mean_in_ned_mps.norm().max(1.0);
            let tau = (p.length_scale_m.max(1.0)) / speed;
            let a = (-dt_s / tau).exp();
            let b = (1.0 - a * a).sqrt();
            let sig = [p.gust_sigma_horizontal_mps, p.gust_sigma_horizontal_mps, p.gust_sigma_vertical_mps];
            for (i, s) in sig.iter().enumerate() {
                let n: f64 = StandardNormal.sample(&mut self.rng);
                self.gust[i] = a * self.gust[i] + b * s * n;
            }
        }
        self.current = self.at(height_m);
        self.current
    }

    /// The wind at height `height_m` above the origin with the gusts as they are now (no
    /// step): the mean plus the present gust, falling off near the ground (log profile,
    /// 0.1 m roughness, 10 m reference).
    pub fn at(&self, height_m: f64) -> Vector3<f64> {
        let h = height_m.max(0.2);
        let shear = ((h / 0.1).ln() / (10.0_f64 / 0.1).ln()).clamp(0.0, 1.3);
        (self.params.mean_in_ned_mps + self.gust) * shear
    }
}
