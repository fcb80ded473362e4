//! Vehicle truth, actuator commands and battery state: what the loop passes between the
//! simulator, the autopilot and the recorder.

use crate::SimTime;
use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// The simulator's ground truth for the vehicle at one instant (world frame NED at the
/// scenario origin, body frame FRD).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TruthState {
    /// When this state holds.
    pub time: SimTime,
    /// Position of the body origin (centre of mass), NED metres.
    pub p_in_ned: Vector3<f64>,
    /// Velocity, NED m/s.
    pub v_in_ned: Vector3<f64>,
    /// Attitude: rotates body (FRD) vectors into NED.
    pub ned_from_body: UnitQuaternion<f64>,
    /// Angular velocity in the body frame, rad/s.
    pub omega_in_body_rad_s: Vector3<f64>,
    /// Specific force (non-gravitational acceleration) in the body frame, m/s^2: the
    /// physics step's velocity change less gravity's (thrust, drag, contact and friction
    /// impulses, exactly as the solver applied them), not by differencing positions.
    pub specific_force_in_body_mps2: Vector3<f64>,
    /// Battery state.
    pub battery: BatteryState,
    /// True while the vehicle touches the ground (or a roof) and is nearly at rest.
    pub on_ground: bool,
    /// Count of distinct collisions with anything but the ground so far.
    pub collisions: u32,
}

/// Battery state as a power monitor would measure it.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct BatteryState {
    /// Terminal voltage, volts.
    pub voltage_v: f64,
    /// Current drawn, amperes.
    pub current_a: f64,
    /// Charge drawn since the start, mAh.
    pub consumed_mah: f64,
    /// Energy drawn since the start, watt-hours.
    pub consumed_wh: f64,
    /// Remaining capacity, 0..1.
    pub remaining_frac: f64,
}

/// Normalised motor commands from the autopilot's mixer, in motor order 1-4 of the
/// ArduCopter quad-X layout (front-right CCW, back-left CCW, front-left CW, back-right CW).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct MotorCommands {
    /// Throttle per motor, 0..1 (0 stops the motor).
    pub throttle: [f64; 4],
}

impl TruthState {
    /// A vehicle at rest at a position, level, facing north.
    pub fn at_rest(time: SimTime, p_in_ned: Vector3<f64>) -> TruthState {
        TruthState {
            time,
            p_in_ned,
            v_in_ned: Vector3::zeros(),
            ned_from_body: UnitQuaternion::identity(),
            omega_in_body_rad_s: Vector3::zeros(),
            specific_force_in_body_mps2: Vector3::new(0.0, 0.0, -9.81),
            battery: BatteryState::default(),
            on_ground: true,
            collisions: 0,
        }
    }
    /// Roll, pitch, yaw (ZYX Tait-Bryan), radians.
    pub fn euler_rad(&self) -> (f64, f64, f64) {
        self.ned_from_body.euler_angles()
    }
}
