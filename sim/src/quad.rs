//! The quadrotor airframe, modelled on the thesis' LIFT IV (section 2.1: 4.3 kg, 855 mm
//! motor-to-motor diameter, 3.8 kg payload, about 35 min endurance, wind resistance to
//! 35 km/h), and its rotors.
//!
//! Rotor `i` turns at speed w_i (rad/s) following its command with a first-order lag
//! (`motor_time_constant_s`); thrust is `k_thrust * w^2` along body -z and the reaction torque
//! `k_torque * w^2` about body z, against the rotor's spin. The command maps linearly to the
//! speed the motor would reach at the present supply voltage, so a sagging battery costs
//! thrust. Layout: ArduCopter quad-X, motor 1 front-right (CCW), 2 back-left (CCW),
//! 3 front-left (CW), 4 back-right (CW).

use crate::SimError;
use msgs::state::MotorCommands;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Physical parameters of the airframe and propulsion.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct QuadParams {
    /// Take-off mass, kg.
    pub mass_kg: f64,
    /// Principal moments of inertia (body x, y, z), kg m^2.
    pub inertia_kg_m2: Vector3<f64>,
    /// Distance from the centre to each motor, m (half the 855 mm diameter).
    pub arm_length_m: f64,
    /// Thrust coefficient, N / (rad/s)^2.
    pub k_thrust_n_s2: f64,
    /// Reaction-torque coefficient, N m / (rad/s)^2.
    pub k_torque_nm_s2: f64,
    /// Rotor speed at full command and full battery voltage, rad/s.
    pub max_rotor_speed_rad_s: f64,
    /// Battery voltage at which `max_rotor_speed_rad_s` is reached, V.
    pub rated_voltage_v: f64,
    /// Motor speed time constant, s.
    pub motor_time_constant_s: f64,
    /// Motor and ESC efficiency from electrical to shaft power.
    pub propulsion_efficiency: f64,
    /// Constant electrical load of avionics and payload, W.
    pub avionics_power_w: f64,
    /// Drag area Cd*A along body x, y, z, m^2.
    pub drag_area_m2: Vector3<f64>,
    /// Air density, kg/m^3.
    pub air_density_kg_m3: f64,
    /// Aerodynamic rotational damping, N m s.
    pub rotational_damping_nm_s: f64,
    /// Half extents of the collision box, m.
    pub collision_half_extents_m: Vector3<f64>,
    /// Distance from the centre of mass down to the bottom of the landing gear, m.
    pub gear_height_m: f64,
}

impl Default for QuadParams {
    /// LIFT IV-like defaults: 4.3 kg, 0.4275 m arms, 25 N per rotor at full speed (thrust to
    /// weight 2.4, so 3.8 kg of payload can still be lifted), 18-inch propellers.
    fn default() -> QuadParams {
        let max_w = 650.0;
        let k_t = 25.0 / (max_w * max_w);
        QuadParams {
            mass_kg: 4.3,
            inertia_kg_m2: Vector3::new(0.14, 0.14, 0.25),
            arm_length_m: 0.4275,
            k_thrust_n_s2: k_t,
            k_torque_nm_s2: k_t * 0.019,
            max_rotor_speed_rad_s: max_w,
            rated_voltage_v: 25.2,
            motor_time_constant_s: 0.04,
            propulsion_efficiency: 0.8,
            avionics_power_w: 15.0,
            drag_area_m2: Vector3::new(0.10, 0.10, 0.25),
            air_density_kg_m3: 1.225,
            rotational_damping_nm_s: 0.02,
            collision_half_extents_m: Vector3::new(0.45, 0.45, 0.15),
            gear_height_m: 0.25,
        }
    }
}

impl QuadParams {
    /// Checks that every parameter is physical.
    pub fn validate(&self) -> Result<(), SimError> {
        let positive = [
            ("vehicle.mass_kg", self.mass_kg),
            ("vehicle.inertia_kg_m2.x", self.inertia_kg_m2.x),
            ("vehicle.inertia_kg_m2.y", self.inertia_kg_m2.y),
            ("vehicle.inertia_kg_m2.z", self.inertia_kg_m2.z),
            ("vehicle.arm_length_m", self.arm_length_m),
            ("vehicle.k_thrust_n_s2", self.k_thrust_n_s2),
            ("vehicle.max_rotor_speed_rad_s", self.max_rotor_speed_rad_s),
            ("vehicle.motor_time_constant_s", self.motor_time_constant_s),
            ("vehicle.propulsion_efficiency", self.propulsion_efficiency),
        ];
        for (what, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(SimError::BadParameter {
                    what: what.into(),
                    why: format!("must be a positive number, got {v}"),
                });
            }
        }
        if self.max_thrust_n() < self.mass_kg * 9.81 * 1.2 {
            return Err(SimError::BadParameter {
                what: "vehicle".into(),
                why: format!(
                    "total thrust {:.1} N cannot lift {:.1} kg with a 20% margin",
                    self.max_thrust_n(),
                    self.mass_kg
                ),
            });
        }
        Ok(())
    }
    /// Total thrust of all four rotors at full speed and rated voltage, N.
    pub fn max_thrust_n(&self) -> f64 {
        4.0 * self.k_thrust_n_s2 * self.max_rotor_speed_rad_s.powi(2)
    }
    /// Motor positions in body FRD (x forward, y right), ArduCopter quad-X order.
    pub fn motor_positions_m(&self) -> [Vector3<f64>; 4] {
        let d = self.arm_length_m * std::f64::consts::FRAC_1_SQRT_2;
        [Vector3::new(d, d, 0.0), Vector3::new(-d, -d, 0.0), Vector3::new(d, -d, 0.0), Vector3::new(-d, d, 0.0)]
    }
    /// Spin direction per motor: +1 when the rotor's reaction torque is +z body (CCW seen
    /// from above turns the body CW, i.e. positive yaw in FRD).
    pub fn yaw_reaction_sign(&self) -> [f64; 4] {
        [1.0, 1.0, -1.0, -1.0]
    }
}

/// Forces and power from the rotors over one step.
#[derive(Debug, Clone, Copy)]
pub struct RotorOutput {
    /// Total thrust along body -z, N.
    pub thrust_n: f64,
    /// Torque on the body from thrust differences and rotor reaction, body axes, N m.
    pub torque_in_body_nm: Vector3<f64>,
    /// Electrical power drawn, W.
    pub electrical_power_w: f64,
}

/// State of the four rotors.
#[derive(Debug, Clone)]
pub struct Rotors {
    /// Rotor speeds, rad/s.
    pub speed_rad_s: [f64; 4],
}

impl Rotors {
    /// Stopped rotors.
    pub fn new(_params: &QuadParams) -> Rotors {
        Rotors { speed_rad_s: [0.0; 4] }
    }

    /// Advances rotor speeds by `dt_s` towards the commands and returns the forces.
    pub fn step(&mut self, p: &QuadParams, cmd: &MotorCommands, supply_v: f64, dt_s: f64) -> RotorOutput {
        let volt_scale = (supply_v / p.rated_voltage_v).clamp(0.0, 1.1);
        let alpha = 1.0 - (-dt_s / p.motor_time_constant_s).exp();
        let pos = p.motor_positions_m();
        let spin = p.yaw_reaction_sign();
        let mut thrust = 0.0;
        let mut torque = Vector3::zeros();
        let mut shaft_power = 0.0;
        for i in 0..4 {
            let u = if cmd.throttle[i].is_finite() { cmd.throttle[i].clamp(0.0, 1.0) } else { 0.0 };
            let target = u * p.max_rotor_speed_rad_s * volt_scale;
            self.speed_rad_s[i] += alpha * (target - self.speed_rad_s[i]);
            let w = self.speed_rad_s[i];
            let t = p.k_thrust_n_s2 * w * w;
            let q = p.k_torque_nm_s2 * w * w;
            thrust += t;
            // Thrust along -z at r: torque = r x (0,0,-t).
            torque += pos[i].cross(&Vector3::new(0.0, 0.0, -t));
            torque.z += spin[i] * q;
            shaft_power += q * w;
        }
        RotorOutput {
            thrust_n: thrust,
            torque_in_body_nm: torque,
            electrical_power_w: shaft_power / p.propulsion_efficiency + p.avionics_power_w,
        }
    }
}
