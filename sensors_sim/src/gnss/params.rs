//! The receiver's parameters (`[sensors.gnss]`, `rtk`), their checks, and the signal model's noise and atmospheric mapping functions.

use super::*;
use crate::{ConfigError, check, check_non_negative, check_rate};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// GNSS parameters (`[sensors.gnss]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GnssParams {
    /// Epoch rate, Hz.
    pub rate_hz: f64,
    /// Elevation mask, degrees.
    pub elevation_mask_deg: f64,
    /// C/N0 at zenith in open sky, dB-Hz.
    pub cn0_zenith_dbhz: f64,
    /// C/N0 at the horizon in open sky, dB-Hz.
    pub cn0_horizon_dbhz: f64,
    /// Amplitude lost at each wall bounce of a reflected path (the facade's reflection
    /// coefficient and the antenna's rejection of the left-hand polarisation a bounce
    /// turns the signal into), dB.
    pub wall_reflection_loss_db: f64,
    /// The ground reflection's amplitude below the direct signal's (the antenna's gain
    /// below its horizon and the ground's reflection), dB.
    pub ground_reflection_loss_db: f64,
    /// Rician K-factor of the diffuse multipath: the power of an unobstructed direct signal
    /// over the diffuse component's, dB.
    pub rician_k_db: f64,
    /// Early-late correlator spacing of the code loop, chips (1: a standard receiver; 0.1:
    /// a narrow correlator, less multipath error).
    pub correlator_spacing_chips: f64,
    /// Tracking threshold: below it the satellite is lost, dB-Hz.
    pub tracking_threshold_dbhz: f64,
    /// DLL noise bandwidth, Hz (with a 1-chip correlator and 20 ms integration).
    pub dll_bandwidth_hz: f64,
    /// PLL noise bandwidth, Hz.
    pub pll_bandwidth_hz: f64,
    /// Doppler noise, Hz.
    pub doppler_noise_hz: f64,
    /// Zenith ionospheric delay, m.
    pub iono_zenith_m: f64,
    /// Zenith tropospheric delay, m.
    pub tropo_zenith_m: f64,
    /// Relative error of the broadcast ionosphere model (per run, 1 sigma).
    pub iono_model_error_frac: f64,
    /// The ionosphere's horizontal gradient, which the broadcast model does not have: the
    /// zenith delay at a signal's pierce point (350 km up) differs from the receiver's by
    /// this fraction per 1,000 km of the pierce point's offset, per axis (north, east; per
    /// run, 1 sigma). Low satellites pierce 1,000-1,500 km away, so their residuals differ
    /// and the horizontal fix moves by metres, as a single-frequency fix does.
    pub iono_gradient_per_1000km: f64,
    /// Relative error of the troposphere model (per run, 1 sigma).
    pub tropo_model_error_frac: f64,
    /// Receiver clock initial bias sigma, m.
    pub clock_bias_sigma_m: f64,
    /// Receiver clock drift random walk, m/s/sqrt(s).
    pub clock_drift_random_walk_mps_sqrt_s: f64,
    /// Broadcast ephemeris error per satellite, m (1 sigma per axis).
    pub ephemeris_error_sigma_m: f64,
    /// Antenna position in the body frame (FRD), m.
    pub antenna_position_m: [f64; 3],
    /// Trace wall reflections (the NLOS signals of blocked satellites and the multipath
    /// of direct ones).
    pub reflections: bool,
    /// Carrier smoothing (Hatch filter) window of the pseudoranges the fix uses, s (0: off).
    pub carrier_smoothing_s: f64,
    /// Also track the Galileo constellation (E1), as a multi-constellation receiver does.
    pub galileo: bool,
    /// A differential (RTK) receiver with a base station (see the module docs); `None`: a
    /// standalone receiver.
    pub rtk: Option<RtkParams>,
}

/// A differential receiver's base station and solution settings (`[sensors.gnss.rtk]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RtkParams {
    /// The base antenna's surveyed position in the local NED frame, m.
    pub base_ned_m: [f64; 3],
    /// Median time to fix the integer ambiguities after a start or a loss of the fixed
    /// solution, s (each time drawn log-normally, a factor of 1.65 either side at one sigma).
    pub ambiguity_resolution_s: f64,
    /// Chance that a fix is on a wrong integer set (decimetres off, believed fixed).
    pub wrong_fix_probability: f64,
    /// Mean time until the receiver's validation flags a wrong fix and starts again, s.
    pub wrong_fix_detection_s: f64,
    /// Fewest satellites with resolved ambiguities for an RTK fixed solution (at least 5:
    /// four unknowns and one to check them with).
    pub min_satellites: u8,
    /// A carrier-phase residual above this many sigma drops its satellite from the fixed
    /// solution.
    pub residual_gate_sigma: f64,
}

impl Default for RtkParams {
    fn default() -> RtkParams {
        RtkParams {
            base_ned_m: [0.0; 3],
            ambiguity_resolution_s: 10.0,
            wrong_fix_probability: 0.02,
            wrong_fix_detection_s: 30.0,
            min_satellites: 5,
            residual_gate_sigma: 5.0,
        }
    }
}

/// Largest base-to-origin distance the differential model is valid for, m.
pub const RTK_MAX_BASELINE_M: f64 = 20_000.0;

impl Default for GnssParams {
    fn default() -> GnssParams {
        GnssParams {
            rate_hz: 5.0,
            elevation_mask_deg: 5.0,
            cn0_zenith_dbhz: 50.0,
            cn0_horizon_dbhz: 34.0,
            wall_reflection_loss_db: 10.0,
            ground_reflection_loss_db: 30.0,
            rician_k_db: 15.0,
            correlator_spacing_chips: 1.0,
            tracking_threshold_dbhz: 25.0,
            dll_bandwidth_hz: 1.0,
            pll_bandwidth_hz: 15.0,
            doppler_noise_hz: 0.05,
            iono_zenith_m: 5.0,
            tropo_zenith_m: 2.4,
            iono_model_error_frac: 0.3,
            iono_gradient_per_1000km: 0.1,
            tropo_model_error_frac: 0.05,
            clock_bias_sigma_m: 3.0e4,
            clock_drift_random_walk_mps_sqrt_s: 0.02,
            ephemeris_error_sigma_m: 0.8,
            antenna_position_m: [0.0, 0.0, -0.2],
            reflections: true,
            carrier_smoothing_s: 100.0,
            galileo: false,
            rtk: None,
        }
    }
}

impl GnssParams {
    /// Every out-of-range value.
    pub fn validate(&self) -> Vec<ConfigError> {
        let mut e = Vec::new();
        check_rate(self.rate_hz, 0.1, 50.0, &mut e);
        check(
            "elevation_mask_deg",
            (0.0..=60.0).contains(&self.elevation_mask_deg),
            format!("expected 0..60 degrees, got {}", self.elevation_mask_deg),
            &mut e,
        );
        check(
            "cn0_zenith_dbhz",
            self.cn0_zenith_dbhz > self.cn0_horizon_dbhz && self.cn0_zenith_dbhz <= 60.0,
            "expected horizon < zenith <= 60 dB-Hz",
            &mut e,
        );
        check(
            "tracking_threshold_dbhz",
            (10.0..=45.0).contains(&self.tracking_threshold_dbhz),
            "expected 10..45 dB-Hz",
            &mut e,
        );
        check_non_negative(
            &[
                ("wall_reflection_loss_db", self.wall_reflection_loss_db),
                ("ground_reflection_loss_db", self.ground_reflection_loss_db),
                ("dll_bandwidth_hz", self.dll_bandwidth_hz),
                ("pll_bandwidth_hz", self.pll_bandwidth_hz),
                ("doppler_noise_hz", self.doppler_noise_hz),
                ("iono_zenith_m", self.iono_zenith_m),
                ("tropo_zenith_m", self.tropo_zenith_m),
                ("iono_model_error_frac", self.iono_model_error_frac),
                ("iono_gradient_per_1000km", self.iono_gradient_per_1000km),
                ("tropo_model_error_frac", self.tropo_model_error_frac),
                ("clock_bias_sigma_m", self.clock_bias_sigma_m),
                ("clock_drift_random_walk_mps_sqrt_s", self.clock_drift_random_walk_mps_sqrt_s),
                ("ephemeris_error_sigma_m", self.ephemeris_error_sigma_m),
                ("carrier_smoothing_s", self.carrier_smoothing_s),
            ],
            &mut e,
        );
        check(
            "rician_k_db",
            (0.0..=60.0).contains(&self.rician_k_db),
            format!("expected 0..60 dB, got {}", self.rician_k_db),
            &mut e,
        );
        check(
            "correlator_spacing_chips",
            (0.05..=1.0).contains(&self.correlator_spacing_chips),
            format!("expected 0.05..1 chip, got {}", self.correlator_spacing_chips),
            &mut e,
        );
        if let Some(r) = &self.rtk {
            let b = Vector3::from(r.base_ned_m);
            check(
                "rtk.base_ned_m",
                b.iter().all(|v| v.is_finite()) && b.norm() <= RTK_MAX_BASELINE_M,
                format!(
                    "expected a point within {} km of the origin, got {:?}",
                    RTK_MAX_BASELINE_M / 1e3,
                    r.base_ned_m
                ),
                &mut e,
            );
            check_non_negative(
                &[
                    ("rtk.ambiguity_resolution_s", r.ambiguity_resolution_s),
                    ("rtk.wrong_fix_detection_s", r.wrong_fix_detection_s),
                ],
                &mut e,
            );
            check(
                "rtk.wrong_fix_probability",
                (0.0..=1.0).contains(&r.wrong_fix_probability),
                format!("expected 0..1, got {}", r.wrong_fix_probability),
                &mut e,
            );
            check(
                "rtk.min_satellites",
                (5..=20).contains(&r.min_satellites),
                format!("expected 5..20, got {}", r.min_satellites),
                &mut e,
            );
            check(
                "rtk.residual_gate_sigma",
                r.residual_gate_sigma.is_finite() && r.residual_gate_sigma > 0.0,
                format!("expected a value > 0, got {}", r.residual_gate_sigma),
                &mut e,
            );
        }
        e
    }
    /// Code (pseudorange) noise sigma at a C/N0: the thermal noise of a non-coherent
    /// early-minus-late DLL with the correlator spacing `d` (Kaplan & Hegarty):
    /// `chip sqrt(B d / (2 C/N0) (1 + 2 / ((2 - d) T C/N0)))`, T = 20 ms.
    pub fn code_sigma_m(&self, cn0_dbhz: f64) -> f64 {
        let cn0 = 10f64.powf(cn0_dbhz / 10.0);
        let (t, d) = (0.02, self.correlator_spacing_chips);
        CHIP_M * (self.dll_bandwidth_hz * d / (2.0 * cn0) * (1.0 + 2.0 / ((2.0 - d) * t * cn0))).sqrt()
    }
    /// Carrier phase noise sigma at a C/N0, m.
    pub fn phase_sigma_m(&self, cn0_dbhz: f64) -> f64 {
        let cn0 = 10f64.powf(cn0_dbhz / 10.0);
        LAMBDA_L1_M / (2.0 * std::f64::consts::PI)
            * (self.pll_bandwidth_hz / cn0 * (1.0 + 1.0 / (2.0 * 0.02 * cn0))).sqrt()
    }
}

/// Horizontal offset (north, east; m) of a signal's pierce point through the single-layer
/// ionosphere (350 km) from the receiver, at an elevation and azimuth.
pub fn iono_pierce_offset_m(elev_rad: f64, az_rad: f64) -> (f64, f64) {
    let (r, h) = (6_371e3, 350e3);
    let psi = std::f64::consts::FRAC_PI_2 - elev_rad - (r / (r + h) * elev_rad.cos()).asin();
    (r * psi * az_rad.cos(), r * psi * az_rad.sin())
}

/// Ionospheric obliquity factor (single layer at 350 km).
pub fn iono_obliquity(elev_rad: f64) -> f64 {
    let k = 6_371.0 / (6_371.0 + 350.0) * elev_rad.cos();
    1.0 / (1.0 - k * k).sqrt()
}

/// Tropospheric mapping (1/sin with a low-elevation guard).
pub fn tropo_mapping(elev_rad: f64) -> f64 {
    1.001 / (0.002_001 + elev_rad.sin().powi(2)).sqrt()
}
