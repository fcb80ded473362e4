//! Long-wave infrared radiometry for the thermal camera (thesis 2.3.1, 5.1.1): in-band
//! (8-14 um) blackbody radiance from Planck's law, the atmospheric path, water's angular
//! emissivity, and the camera's radiance-to-counts response.
//!
//! At-sensor signal for a surface at distance `d` (the radiometric equation):
//! `L = tau * eps * W(T_obj) + tau * (1 - eps) * W(T_refl) + (1 - tau) * W(T_atm)`, with
//! `tau = exp(-k d)`. All radiances are in-band, W / (m^2 sr).

/// Planck's constant, J s.
const H: f64 = 6.626_070_15e-34;
/// Speed of light, m/s.
const C: f64 = 299_792_458.0;
/// Boltzmann's constant, J/K.
const KB: f64 = 1.380_649e-23;
/// Band edges, m.
const BAND_M: (f64, f64) = (8.0e-6, 14.0e-6);
/// Kelvin at 0 C.
pub const ZERO_C_K: f64 = 273.15;

/// In-band (8-14 um) radiance of a blackbody at `temp_k`, W / (m^2 sr): Planck's spectral
/// radiance `2 h c^2 / lambda^5 / (exp(h c / (lambda k T)) - 1)` integrated over the band
/// by Simpson's rule (200 intervals; exact to better than 1e-9 relative).
pub fn band_radiance(temp_k: f64) -> f64 {
    if !(temp_k > 0.0) {
        return 0.0;
    }
    let n = 200;
    let (a, b) = BAND_M;
    let step = (b - a) / n as f64;
    let f = |lambda: f64| 2.0 * H * C * C / lambda.powi(5) / ((H * C / (lambda * KB * temp_k)).exp() - 1.0);
    let mut sum = f(a) + f(b);
    for i in 1..n {
        let w = if i % 2 == 1 { 4.0 } else { 2.0 };
        sum += w * f(a + i as f64 * step);
    }
    sum * step / 3.0
}

/// d(band radiance)/dT at `temp_k`, W / (m^2 sr K), by central difference.
pub fn band_radiance_slope(temp_k: f64) -> f64 {
    (band_radiance(temp_k + 0.01) - band_radiance(temp_k - 0.01)) / 0.02
}

/// The temperature (K) whose in-band radiance is `radiance`, by bisection on 1..2000 K
/// (the inverse of [`band_radiance`]; 1e-6 K).
pub fn band_temperature_k(radiance: f64) -> f64 {
    let (mut lo, mut hi) = (1.0f64, 2000.0f64);
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if band_radiance(mid) < radiance {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// Saturation vapour pressure over water, hPa (Magnus formula), at `temp_c`.
pub fn saturation_vapour_pressure_hpa(temp_c: f64) -> f64 {
    6.1094 * (17.625 * temp_c / (temp_c + 243.04)).exp()
}

/// Absolute humidity, g/m^3, of air at `temp_c` and relative humidity `rh` (0..1).
pub fn absolute_humidity_g_m3(temp_c: f64, rh: f64) -> f64 {
    216.7 * rh * saturation_vapour_pressure_hpa(temp_c) / (temp_c + ZERO_C_K)
}

/// Extinction coefficient of the 8-14 um window, 1/m: a Beer-Lambert fit dominated by the
/// water-vapour continuum, `k = 2.5e-5 * rho_w + 1e-5` with `rho_w` in g/m^3 (so that a
/// temperate 50 % RH day gives tau ~ 0.98 over 100 m and ~ 0.8 over 1 km).
pub fn extinction_per_m(temp_c: f64, rh: f64) -> f64 {
    2.5e-5 * absolute_humidity_g_m3(temp_c, rh) + 1.0e-5
}

/// Atmospheric transmittance over `distance_m` for extinction `k_per_m`.
pub fn transmittance(distance_m: f64, k_per_m: f64) -> f64 {
    (-k_per_m * distance_m.max(0.0)).exp()
}

/// Emissivity of a smooth dielectric surface seen at `cos_incidence` (cosine of the angle
/// between the surface normal and the line of sight), from its normal emissivity, through
/// Schlick's approximation of the Fresnel reflectance: `R = R0 + (1 - R0) (1 - cos)^5`,
/// `eps = 1 - R`. For water (`eps_n` 0.98) it falls from 0.98 at nadir to ~0.6 at 80 deg, so
/// that grazing water mirrors the cold sky.
pub fn angular_emissivity(normal_emissivity: f64, cos_incidence: f64) -> f64 {
    let r0 = 1.0 - normal_emissivity;
    let c = cos_incidence.clamp(0.0, 1.0);
    1.0 - (r0 + (1.0 - r0) * (1.0 - c).powi(5))
}

/// At-sensor in-band radiance (the equation), W / (m^2 sr).
pub fn at_sensor_radiance(tau: f64, emissivity: f64, w_obj: f64, w_refl: f64, w_atm: f64) -> f64 {
    tau * emissivity * w_obj + tau * (1.0 - emissivity) * w_refl + (1.0 - tau) * w_atm
}

/// How counts follow radiance.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CountsMode {
    /// Raw 14-bit output: counts = offset + gain * radiance (the Tau2's native, radiance-
    /// linear output).
    Radiometric,
    /// "T-linear": counts = apparent blackbody temperature / 0.04 K (FLIR's high-resolution
    /// T-linear scale), so a count difference is a temperature difference.
    TLinear,
}

/// Kelvin per count in [`CountsMode::TLinear`].
pub const T_LINEAR_K_PER_COUNT: f64 = 0.04;
/// Largest 14-bit count.
pub const MAX_COUNTS: u16 = 16383;

/// The documented response of the radiometric mode: `counts = offset + gain * L`, with
/// `offset` 1000 counts and `gain` chosen so that a 150 C blackbody reads 16000 counts
/// (about -40 C to +150 C fit in 14 bits, the Tau2's high-gain range).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Response {
    /// Counts at zero radiance.
    pub offset_counts: f64,
    /// Counts per W / (m^2 sr).
    pub gain_counts_per_radiance: f64,
}

impl Default for Response {
    fn default() -> Self {
        let offset_counts = 1000.0;
        let gain_counts_per_radiance = (16000.0 - offset_counts) / band_radiance(150.0 + ZERO_C_K);
        Response { offset_counts, gain_counts_per_radiance }
    }
}

impl Response {
    /// Radiometric counts (unquantised) for a radiance.
    pub fn counts(&self, radiance: f64) -> f64 {
        self.offset_counts + self.gain_counts_per_radiance * radiance
    }

    /// Radiometric counts a blackbody at `temp_k` gives through a perfect atmosphere.
    pub fn blackbody_counts(&self, temp_k: f64) -> f64 {
        self.counts(band_radiance(temp_k))
    }

    /// Counts per kelvin near `temp_k` in the radiometric mode.
    pub fn counts_per_k(&self, temp_k: f64) -> f64 {
        self.gain_counts_per_radiance * band_radiance_slope(temp_k)
    }

    /// A table from radiometric counts (0..=16383) to T-linear counts.
    pub fn t_linear_table(&self) -> Vec<u16> {
        (0..=MAX_COUNTS)
            .map(|c| {
                let radiance = ((c as f64 - self.offset_counts) / self.gain_counts_per_radiance).max(0.0);
                let t = band_temperature_k(radiance);
                (t / T_LINEAR_K_PER_COUNT).round().clamp(0.0, MAX_COUNTS as f64) as u16
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn band_radiance_matches_the_fractional_emission_series() {
        // An independent check: the blackbody fraction below lambda T from its series,
        // F(x) = 15 / pi^4 sum_n e^(-n x) / n (x^3 + 3 x^2 / n + 6 x / n^2 + 6 / n^3),
        // x = h c / (lambda k T).
        let frac_below = |lambda: f64, t: f64| {
            let x = H * C / (lambda * KB * t);
            let mut sum = 0.0;
            for n in 1..200 {
                let n = n as f64;
                sum += (-n * x).exp() / n * (x.powi(3) + 3.0 * x * x / n + 6.0 * x / (n * n) + 6.0 / n.powi(3));
            }
            15.0 / std::f64::consts::PI.powi(4) * sum
        };
        let sigma = 5.670_374_419e-8;
        for t in [250.0, 300.0, 420.0] {
            let expected = (frac_below(14e-6, t) - frac_below(8e-6, t)) * sigma * t.powi(4) / std::f64::consts::PI;
            let got = band_radiance(t);
            assert!((got / expected - 1.0).abs() < 1e-6, "{t} K: {got} vs {expected}");
        }
        assert!(band_radiance(310.0) > band_radiance(300.0));
    }

    #[test]
    fn inverse_recovers_temperature() {
        for t in [250.0, 300.0, 306.65, 400.0] {
            assert!((band_temperature_k(band_radiance(t)) - t).abs() < 1e-4);
        }
    }

    #[test]
    fn water_reflects_more_at_grazing_angles() {
        let nadir = angular_emissivity(0.98, 1.0);
        let grazing = angular_emissivity(0.98, (80.0f64).to_radians().cos());
        assert!((nadir - 0.98).abs() < 1e-12);
        assert!(grazing < 0.7 && grazing > 0.5, "{grazing}");
    }

    #[test]
    fn humid_air_absorbs_more() {
        let dry = transmittance(500.0, extinction_per_m(20.0, 0.2));
        let wet = transmittance(500.0, extinction_per_m(30.0, 0.9));
        assert!(wet < dry && dry < 1.0);
        let t100 = transmittance(100.0, extinction_per_m(20.0, 0.5));
        assert!(t100 > 0.97 && t100 < 0.99, "{t100}");
    }

    #[test]
    fn response_spans_fourteen_bits() {
        let r = Response::default();
        assert!((r.blackbody_counts(423.15) - 16000.0).abs() < 1e-6);
        let cold = r.blackbody_counts(233.15);
        assert!(cold > r.offset_counts && cold < 4000.0, "{cold}");
        // 50 mK must be about a count or more so the noise is not quantised away.
        assert!(r.counts_per_k(300.0) * 0.05 > 1.0, "{}", r.counts_per_k(300.0));
        let table = r.t_linear_table();
        let c300 = r.blackbody_counts(300.0).round() as usize;
        assert!((table[c300] as f64 * T_LINEAR_K_PER_COUNT - 300.0).abs() < 0.1);
    }
}
