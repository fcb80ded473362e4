//! The copilot's navigation outputs: its estimate ([`NavEstimate`], the filter's state with
//! its uncertainty) and its sensor status table ([`SensorStatusTable`], thesis 3.1).
//!
//! Frames: position geodetic (WGS84), velocity NED at the vehicle, attitude `ned_from_body`
//! (body FRD into the NED frame at the vehicle), as a navigation system reports them; the
//! recorder turns them into the world's frame for comparison with the truth.

use crate::SimTime;
use crate::sensors::SensorId;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// The estimate at one time (the copilot's `/copilot/nav` topic).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct NavEstimate {
    /// The time the estimate holds (the last IMU sample's).
    pub time: SimTime,
    /// Latitude, degrees.
    pub lat_deg: f64,
    /// Longitude, degrees.
    pub lon_deg: f64,
    /// Height above the WGS84 ellipsoid, m.
    pub alt_m: f64,
    /// Velocity, NED m/s.
    pub v_ned_mps: [f64; 3],
    /// Attitude quaternion `ned_from_body`, `[w, x, y, z]`.
    pub q_wxyz: [f64; 4],
    /// Standard deviations of the position error, NED m.
    pub sigma_pos_ned_m: [f64; 3],
    /// Standard deviations of the velocity error, NED m/s.
    pub sigma_vel_ned_mps: [f64; 3],
    /// Standard deviations of the attitude error (a small NED rotation), rad.
    pub sigma_att_rad: [f64; 3],
    /// The position block of the error covariance, NED m^2, row-major.
    pub cov_pos_ned_m2: [f64; 9],
    /// The velocity block of the error covariance, NED (m/s)^2, row-major.
    pub cov_vel_ned_m2s2: [f64; 9],
    /// Estimated gyro bias, body rad/s.
    pub gyro_bias_rad_s: [f64; 3],
    /// Estimated accelerometer bias, body m/s^2.
    pub accel_bias_mps2: [f64; 3],
    /// Estimated gyro scale-factor errors, per body axis (fractions: 0.01 reads 1 % high).
    pub gyro_scale_factor: [f64; 3],
    /// Estimated accelerometer scale-factor errors, per body axis (fractions).
    pub accel_scale_factor: [f64; 3],
    /// Estimated barometer offset (barometric minus ellipsoidal height), m.
    pub baro_bias_m: f64,
    /// Estimated receiver clock bias, m (0 until pseudoranges are used).
    pub clock_bias_m: f64,
    /// Estimated receiver clock drift, m/s.
    pub clock_drift_mps: f64,
    /// The height above the surface below (the down laser's: the ground, a roof, a
    /// table), m; absent until the laser has seen one, and without a down laser wired.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub height_above_surface_m: Option<f64>,
    /// Its standard deviation, m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma_height_above_surface_m: Option<f64>,
    /// The filter's mode: `aligning`, `inertial` (no aiding for a while), `aided`.
    pub mode: String,
}

/// A sensor's state in the table (thesis 3.1: "connected, calibrating, healthy, excluded").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum SensorHealth {
    /// Wired but nothing has arrived yet, or nothing for longer than its timeout.
    Disconnected,
    /// Delivering; the filter is not using it yet (alignment, clock initialisation).
    Initialising,
    /// Delivering and used.
    Healthy,
    /// Delivering, but its measurements are refused (innovations out of bounds).
    Excluded,
}

/// One row of the status table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SensorStatus {
    /// The sensor.
    pub sensor: SensorId,
    /// Its state.
    pub health: SensorHealth,
    /// Why (a timeout, an innovation test, alignment), for a person.
    pub reason: String,
    /// Since when it has been in this state, s.
    pub since_s: f64,
    /// Messages received.
    pub messages: u64,
    /// Measurements fused (for GNSS: epochs with at least one satellite fused).
    pub accepted: u64,
    /// Measurements refused by their innovation gate (for GNSS: pseudoranges and range
    /// rates refused, one by one, and whole epochs refused).
    pub rejected: u64,
    /// The mean normalised innovation squared of the last accepted measurements, per
    /// degree of freedom (1 for a consistent filter).
    pub mean_nis: f64,
    /// Every accepted measurement's NIS since the start (for GNSS: the pseudoranges').
    pub run_nis: NisTally,
    /// GNSS tightly coupled: the range rates' (Doppler) NIS since the start; none for the
    /// other sensors.
    pub rate_nis: Option<NisTally>,
    /// GNSS tightly coupled with carrier-phase differences: their clock-free combinations'
    /// NIS since the start; none otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub carrier_nis: Option<NisTally>,
}

/// Normalised innovations squared summed since the start. Only accepted measurements
/// count: those refused by their gate are not in it, which biases the mean low when many
/// are refused.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct NisTally {
    /// Degrees of freedom summed (scalar measurements: how many).
    pub dof: u64,
    /// The NIS summed.
    pub sum: f64,
}

impl NisTally {
    /// Adds one measurement's NIS with its degrees of freedom.
    pub fn add(&mut self, nis: f64, dof: u32) {
        self.dof += u64::from(dof);
        self.sum += nis;
    }

    /// The mean per degree of freedom (1 for a consistent filter; 0 with none).
    pub fn mean(&self) -> f64 {
        if self.dof == 0 { 0.0 } else { self.sum / self.dof as f64 }
    }
}

/// The copilot's sensor status table (`/copilot/sensors`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SensorStatusTable {
    /// When.
    pub time: SimTime,
    /// One row per wired sensor.
    pub sensors: Vec<SensorStatus>,
    /// Which error states the sensors in use correct (the observability summary), e.g.
    /// `position`, `velocity`, `roll_pitch`, `yaw`, `gyro_bias`, `accel_bias`, `clock`.
    pub observable: Vec<String>,
}
