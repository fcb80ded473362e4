//! Sensor messages: what a real driver would publish, whatever produced it (the simulator,
//! a recording, a real sensor).

use crate::SimTime;
use nalgebra::Vector3;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// One IMU sample: integrated increments over the sample interval (thesis Eq. 3.1-3.2 work
/// on these) and the mean rates over it, in the IMU's sensor frame (FRD-aligned mount).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ImuSample {
    /// End of the interval.
    pub time: SimTime,
    /// Length of the interval, s.
    pub dt_s: f64,
    /// Delta-theta: integrated angular rate, rad.
    #[schemars(with = "[f64; 3]")]
    pub delta_theta_rad: Vector3<f64>,
    /// Delta-v: integrated specific force, m/s.
    #[schemars(with = "[f64; 3]")]
    pub delta_v_mps: Vector3<f64>,
    /// Mean angular rate over the interval, rad/s.
    #[schemars(with = "[f64; 3]")]
    pub gyro_rad_s: Vector3<f64>,
    /// Mean specific force over the interval, m/s^2.
    #[schemars(with = "[f64; 3]")]
    pub accel_mps2: Vector3<f64>,
}

/// One barometer sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct BaroSample {
    /// When.
    pub time: SimTime,
    /// Static pressure, Pa.
    pub pressure_pa: f64,
    /// Sensor temperature, degrees C.
    pub temperature_c: f64,
}

/// One magnetometer sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct MagSample {
    /// When.
    pub time: SimTime,
    /// Magnetic field in the sensor (body FRD) frame, microtesla.
    #[schemars(with = "[f64; 3]")]
    pub field_ut: Vector3<f64>,
}

/// Pressure of the ICAO standard atmosphere at a geopotential altitude (troposphere), Pa.
pub fn isa_pressure_pa(alt_m: f64) -> f64 {
    101_325.0 * (1.0 - 2.255_77e-5 * alt_m).max(0.0).powf(5.255_88)
}

/// Altitude of the ICAO standard atmosphere at a pressure (inverse of [`isa_pressure_pa`]), m.
pub fn isa_altitude_m(pressure_pa: f64) -> f64 {
    (1.0 - (pressure_pa.max(1.0) / 101_325.0).powf(1.0 / 5.255_88)) / 2.255_77e-5
}

/// Temperature of the standard atmosphere at an altitude, degrees C.
pub fn isa_temperature_c(alt_m: f64) -> f64 {
    15.0 - 0.0065 * alt_m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn isa_round_trips_and_matches_tables() {
        assert!((isa_pressure_pa(0.0) - 101_325.0).abs() < 1e-6);
        // ICAO table: 1000 m -> 89 874.6 Pa.
        assert!((isa_pressure_pa(1000.0) - 89_874.6).abs() < 5.0);
        for h in [-100.0, 0.0, 150.0, 3000.0] {
            assert!((isa_altitude_m(isa_pressure_pa(h)) - h).abs() < 1e-6);
        }
    }
}

/// One sweep of a 2D laser scanner (Hokuyo UTM-30LX-like), in the scanner's frame: beam `i`
/// points at `angle_min_rad + i * angle_increment_rad` about the scanner's z axis, from x.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LaserScan {
    /// When the sweep ended: beam k was measured `(N - 1 - k) * time_increment_s` earlier.
    pub time: SimTime,
    /// Scanner name ("forward", "down").
    pub frame_id: String,
    /// Angle of the first beam, rad.
    pub angle_min_rad: f64,
    /// Angle between beams, rad.
    pub angle_increment_rad: f64,
    /// Time between beams, s (0 in recordings made before the sweep's timing was modelled).
    #[serde(default)]
    pub time_increment_s: f64,
    /// Shortest valid range, m.
    pub range_min_m: f64,
    /// Longest valid range, m.
    pub range_max_m: f64,
    /// Ranges, m; 0 means no return (nothing within range, too close, or too weak an echo).
    pub ranges_m: Vec<f32>,
    /// Return intensities per beam, arbitrary units (0 with no return; see
    /// `sensors_sim::laser`); empty in recordings made before they were modelled.
    #[serde(default)]
    pub intensities: Vec<f32>,
}

impl LaserScan {
    /// A sweep measured at one instant (no time between beams), with the UTM-30LX's limits
    /// (0.1-30 m) and no intensities: what tests and synthetic inputs need.
    pub fn instant(
        time: SimTime,
        frame_id: &str,
        angle_min_rad: f64,
        angle_increment_rad: f64,
        ranges_m: Vec<f32>,
    ) -> LaserScan {
        LaserScan {
            time,
            frame_id: frame_id.into(),
            angle_min_rad,
            angle_increment_rad,
            time_increment_s: 0.0,
            range_min_m: 0.1,
            range_max_m: 30.0,
            ranges_m,
            intensities: Vec::new(),
        }
    }
}

/// How a satellite's signal reached the antenna (simulation truth, recorded for analysis;
/// a real receiver cannot tell).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub enum SignalPath {
    /// Line of sight.
    Direct,
    /// Non-line-of-sight: the strongest path arriving is a reflection off a wall (or two).
    Reflected,
    /// Non-line-of-sight: the direct path is blocked and the signal bends over a roof edge
    /// (knife-edge diffraction: weakened, centimetres late).
    Diffracted,
}

/// A satellite navigation system.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "lowercase")]
pub enum Constellation {
    /// GPS (L1 C/A).
    #[default]
    Gps,
    /// Galileo (E1, the same carrier frequency as GPS L1).
    Galileo,
}

/// One satellite's raw observables in an epoch (what thesis 3.6's tight coupling uses).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct GnssObservation {
    /// The satellite's system (`prn` numbers are per system).
    #[serde(default)]
    pub constellation: Constellation,
    /// Satellite number within its system: the GPS PRN (from the almanac), and for Galileo
    /// the reference slot 1-24 (plane A, B, C, 8 each).
    pub prn: u8,
    /// Pseudorange, m: the signal's transit time (reception time by the receiver's clock
    /// minus transmission time by the satellite's) times c. It contains the geometric range
    /// with the Earth's rotation during the transit (Sagnac), the receiver clock bias, minus
    /// the satellite clock offset (`sat_clock_bias_m`), the ionospheric and tropospheric
    /// delays, multipath or the reflected path's extra length, and noise.
    pub pseudorange_m: f64,
    /// Carrier-smoothed (Hatch filter) pseudorange the receiver's fix uses, m.
    pub smoothed_pseudorange_m: f64,
    /// Carrier phase, cycles (L1), with an integer ambiguity fixed at lock.
    pub carrier_phase_cycles: f64,
    /// Doppler, Hz (positive when approaching).
    pub doppler_hz: f64,
    /// Carrier-to-noise density, dB-Hz.
    pub cn0_dbhz: f64,
    /// Time since the carrier was last acquired (a cycle slip resets it), s.
    pub lock_time_s: f64,
    /// Broadcast satellite position at the transmit time, in the ECEF frame of the transmit
    /// time (with the ephemeris error): a solver turns it by the Earth's rotation during the
    /// transit, as gnss-lib-py's WLS does by default.
    pub sat_pos_ecef_m: [f64; 3],
    /// The satellite clock's offset from GPS time by the broadcast clock model (with the
    /// relativistic term), m: add it to the pseudorange (and carrier) to correct them.
    #[serde(default)]
    pub sat_clock_bias_m: f64,
    /// Broadcast satellite velocity, ECEF m/s.
    pub sat_vel_ecef_mps: [f64; 3],
    /// Elevation, degrees.
    pub elevation_deg: f64,
    /// Azimuth, degrees from north.
    pub azimuth_deg: f64,
    /// Broadcast-model ionospheric delay a receiver would subtract, m.
    pub iono_model_m: f64,
    /// Model tropospheric delay a receiver would subtract, m.
    pub tropo_model_m: f64,
    /// How the signal arrived (simulation truth).
    pub path: SignalPath,
}

/// How a receiver fix was computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum FixMode {
    /// Single point: the rover's own code observations with the broadcast models.
    #[default]
    Standalone,
    /// Code differential: the rover's carrier-smoothed code differenced with a base
    /// station's (atmosphere, ephemeris and satellite errors cancel).
    Dgps,
    /// Carrier-phase differential with the integer ambiguities resolved (RTK fixed).
    RtkFixed,
}

impl FixMode {
    /// The MAVLink `GPS_FIX_TYPE` number of a 3D fix of this kind.
    pub fn mavlink_fix_type(self) -> u8 {
        match self {
            FixMode::Standalone => 3,
            FixMode::Dgps => 4,
            FixMode::RtkFixed => 6,
        }
    }
    fn is_standalone(&self) -> bool {
        *self == FixMode::Standalone
    }
}

/// The receiver's position fix.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct GnssFix {
    /// Latitude, degrees.
    pub lat_deg: f64,
    /// Longitude, degrees.
    pub lon_deg: f64,
    /// Height above the ellipsoid, m.
    pub alt_m: f64,
    /// Receiver clock bias, m.
    pub clock_bias_m: f64,
    /// Satellites used.
    pub satellites_used: u8,
    /// Horizontal dilution of precision.
    pub hdop: f64,
    /// Vertical dilution of precision.
    pub vdop: f64,
    /// How it was computed (absent in recordings made before RTK: standalone).
    #[serde(default, skip_serializing_if = "FixMode::is_standalone")]
    pub mode: FixMode,
    /// Simulation truth, not a receiver output: an RTK fixed fix on a wrong set of integers
    /// (decimetres off while the receiver believes it), until the receiver flags it.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub wrong_fix: bool,
}

/// One GNSS epoch: every tracked satellite's observables and the fix (none under 4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct GnssEpoch {
    /// When.
    pub time: SimTime,
    /// GPS seconds of the epoch (the constellation's clock).
    pub gps_time_s: f64,
    /// Satellites above the elevation mask, whether tracked or not.
    pub satellites_above_mask: u8,
    /// Observations of the tracked satellites, by PRN.
    pub observations: Vec<GnssObservation>,
    /// The fix, when 4 or more satellites are tracked.
    pub fix: Option<GnssFix>,
    /// A differential receiver's base station: its antenna (ECEF m) and its observations
    /// of the same epoch, as the correction stream (RTCM) brings them; empty for a
    /// standalone receiver.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub base: Option<BaseObservations>,
}

/// A base station's observations in one epoch (see [`GnssEpoch::base`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct BaseObservations {
    /// The base antenna's surveyed position, ECEF m.
    pub antenna_ecef_m: [f64; 3],
    /// Its observations, by system and PRN (the same fields as the rover's; its sky is
    /// open, so every path is direct).
    pub observations: Vec<GnssObservation>,
}

/// One stereo feature: a landmark tracked in both images.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct StereoFeature {
    /// Track id: the same while the feature is tracked without a break.
    pub track_id: u64,
    /// Left (cam0) pixel, [u, v].
    pub left_px: [f64; 2],
    /// Right (cam1) pixel, [u, v].
    pub right_px: [f64; 2],
}

/// The features of one stereo frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct StereoFeatures {
    /// When.
    pub time: SimTime,
    /// Tracked features (at most the budget).
    pub features: Vec<StereoFeature>,
}

/// One thermal camera frame (a FLIR Tau2's 14-bit output in a `mono16` image, thesis 5.1.1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ThermalFrame {
    /// When the frame was exposed.
    pub time: SimTime,
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
    /// Always "mono16".
    pub encoding: String,
    /// Counts are T-linear (0.04 K per count) rather than radiometric.
    pub t_linear: bool,
    /// Counts, row-major, 0..=16383.
    pub counts: Vec<u16>,
    /// Frame counter since power-on.
    pub frame_index: u64,
    /// The shutter is closed for a flat-field correction: the image is frozen.
    pub ffc_in_progress: bool,
}

/// One visible-light camera image (the nadir mapping camera, thesis Eq. 2.6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CameraImage {
    /// When it was exposed.
    pub time: SimTime,
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
    /// Always "rgb8".
    pub encoding: String,
    /// Row-major RGB bytes, `3 * width * height`.
    pub data: Vec<u8>,
}

/// Every sensor a vehicle carries, as scenario files, fault events, recordings and
/// summaries name it (`"imu"`, `"laser_forward"`, ...). A closed set: a misspelt name fails
/// to parse instead of becoming some other sensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum SensorId {
    /// The inertial measurement unit.
    Imu,
    /// The barometer.
    Baro,
    /// The magnetometer.
    Mag,
    /// The GNSS receiver.
    Gnss,
    /// The forward-horizontal 2D laser.
    LaserForward,
    /// The downward-vertical 2D laser.
    LaserDown,
    /// The stereo camera's feature tracker.
    Stereo,
    /// The thermal camera.
    Thermal,
    /// The nadir RGB mapping camera.
    Mapping,
}

impl SensorId {
    /// Every sensor, in the order the runner steps them.
    pub const ALL: [SensorId; 9] = [
        SensorId::Imu,
        SensorId::Baro,
        SensorId::Mag,
        SensorId::Gnss,
        SensorId::LaserForward,
        SensorId::LaserDown,
        SensorId::Stereo,
        SensorId::Thermal,
        SensorId::Mapping,
    ];

    /// The name scenario files and summaries use.
    pub const fn name(self) -> &'static str {
        match self {
            SensorId::Imu => "imu",
            SensorId::Baro => "baro",
            SensorId::Mag => "mag",
            SensorId::Gnss => "gnss",
            SensorId::LaserForward => "laser_forward",
            SensorId::LaserDown => "laser_down",
            SensorId::Stereo => "stereo",
            SensorId::Thermal => "thermal",
            SensorId::Mapping => "mapping",
        }
    }

    /// Every name, for messages ("imu, baro, ...").
    pub fn names() -> String {
        SensorId::ALL.iter().map(|s| s.name()).collect::<Vec<_>>().join(", ")
    }
}

impl std::fmt::Display for SensorId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// One message of any sensor: what a driver publishes. Each carries its time of validity
/// (when it was measured), which [`SensorMessage::time`] gives.
#[derive(Debug, Clone, PartialEq)]
pub enum SensorMessage {
    /// An IMU sample.
    Imu(ImuSample),
    /// A barometer sample.
    Baro(BaroSample),
    /// A magnetometer sample.
    Mag(MagSample),
    /// A GNSS epoch: raw observables and the receiver's fix.
    Gnss(Box<GnssEpoch>),
    /// A laser sweep.
    Laser(LaserScan),
    /// A stereo frame's features.
    Stereo(StereoFeatures),
    /// A thermal frame.
    Thermal(Box<ThermalFrame>),
    /// A visible-light image.
    Image(Box<CameraImage>),
}

impl SensorMessage {
    /// The time of validity.
    pub fn time(&self) -> SimTime {
        match self {
            SensorMessage::Imu(m) => m.time,
            SensorMessage::Baro(m) => m.time,
            SensorMessage::Mag(m) => m.time,
            SensorMessage::Gnss(m) => m.time,
            SensorMessage::Laser(m) => m.time,
            SensorMessage::Stereo(m) => m.time,
            SensorMessage::Thermal(m) => m.time,
            SensorMessage::Image(m) => m.time,
        }
    }

    /// Sets the time of validity (a frozen sensor repeats its last value with new times).
    pub fn set_time(&mut self, t: SimTime) {
        match self {
            SensorMessage::Imu(m) => m.time = t,
            SensorMessage::Baro(m) => m.time = t,
            SensorMessage::Mag(m) => m.time = t,
            SensorMessage::Gnss(m) => m.time = t,
            SensorMessage::Laser(m) => m.time = t,
            SensorMessage::Stereo(m) => m.time = t,
            SensorMessage::Thermal(m) => m.time = t,
            SensorMessage::Image(m) => m.time = t,
        }
    }
}

/// A message as a driver hands it over: which sensor, when it arrived (its time of
/// validity plus the delivery's latency) and the message.
#[derive(Debug, Clone, PartialEq)]
pub struct Delivery {
    /// The sensor.
    pub sensor: SensorId,
    /// When it arrived.
    pub delivered_at: SimTime,
    /// The message.
    pub message: SensorMessage,
}
