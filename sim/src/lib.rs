//! `sim`: the physical world of sartwin.
//!
//! Static geometry ([`world`]: ground, buildings with interior rooms and door openings,
//! boxes, a water plane) lives in a Rapier 0.36 collider set; the vehicle ([`quad`]) is a
//! Rapier rigid body driven by four rotors with first-order motor lag, thrust and yaw torque
//! proportional to rotor speed squared, body drag against the air ([`wind`]: mean wind plus
//! a seeded turbulence process) and a battery ([`battery`]) that drains with the power the
//! rotors draw. [`Sim`] ties them together and steps at a fixed rate (1 kHz by default).
//!
//! Depends only on `msgs`. Rapier speaks glam in f32; everything leaving this crate is
//! nalgebra f64 in the NED world frame (Rapier's coordinates *are* NED here: gravity is +z).

pub mod battery;
pub mod depth;
pub mod fan;
pub mod payload;
pub mod quad;
pub mod wind;
pub mod world;

use msgs::state::{MotorCommands, TruthState};
use msgs::{SimDuration, SimTime};
use nalgebra::{UnitQuaternion, Vector3};
use rapier3d::prelude::*;

pub use battery::{Battery, BatteryParams};
pub use quad::{QuadParams, Rotors};
pub use wind::{Wind, WindParams};
pub use world::{Block, Building, Door, Extrusion, RayCaster, Shape, SurfaceMesh, Wall, World, WorldSpec};

/// Errors building a simulation.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A parameter is out of its physical range.
    #[error("{what}: {why}")]
    BadParameter {
        /// Which parameter.
        what: String,
        /// What is wrong with it.
        why: String,
    },
}

pub(crate) fn v3(v: Vector3<f64>) -> Vector {
    Vector::new(v.x as f32, v.y as f32, v.z as f32)
}
pub(crate) fn na(v: Vector) -> Vector3<f64> {
    Vector3::new(v.x as f64, v.y as f64, v.z as f64)
}

/// The whole simulated world: static geometry, the vehicle, wind and battery.
pub struct Sim {
    /// Static geometry and the Rapier sets.
    pub world: World,
    quad_body: RigidBodyHandle,
    quad_collider: ColliderHandle,
    params: QuadParams,
    rotors: Rotors,
    /// The wind field.
    pub wind: Wind,
    /// The battery.
    pub battery: Battery,
    gravity_mps2: f64,
    dt: SimDuration,
    time: SimTime,
    specific_force_in_body: Vector3<f64>,
    touching: Vec<ColliderHandle>,
    collisions: u32,
    in_water: bool,
}

impl Sim {
    /// Builds a simulation with the vehicle at rest at `start_in_ned` (the bottom of its
    /// landing gear on the point), facing `start_yaw_rad`.
    pub fn new(
        world: World,
        params: QuadParams,
        wind: Wind,
        battery: Battery,
        start_in_ned: Vector3<f64>,
        start_yaw_rad: f64,
        physics_rate_hz: f64,
    ) -> Result<Sim, SimError> {
        params.validate()?;
        if !(100.0..=10_000.0).contains(&physics_rate_hz) {
            return Err(SimError::BadParameter {
                what: "physics_rate_hz".into(),
                why: format!("must be within 100..10000 Hz, got {physics_rate_hz}"),
            });
        }
        let mut world = world;
        let gravity_mps2 = world.gravity_mps2;
        let dt = SimDuration::from_rate_hz(physics_rate_hz);
        world.physics.integration_parameters.dt = dt.as_secs_f64() as f32;
        // Rapier's default of 4 solver iterations (substeps) is tuned for 60 Hz steps; at the
        // 1 kHz we step, one is as accurate for a vehicle resting on or bumping into static
        // geometry, and four times cheaper.
        world.physics.integration_parameters.num_solver_iterations = 1;
        world.physics.gravity = Vector::new(0.0, 0.0, gravity_mps2 as f32);
        let centre = start_in_ned - Vector3::new(0.0, 0.0, params.gear_height_m);
        let body = RigidBodyBuilder::dynamic()
            .translation(v3(centre))
            .rotation(Vector::new(0.0, 0.0, start_yaw_rad as f32))
            .additional_mass_properties(MassProperties::new(
                Vector::ZERO,
                params.mass_kg as f32,
                v3(params.inertia_kg_m2),
            ))
            .can_sleep(false)
            .build();
        let quad_body = world.physics.bodies.insert(body);
        let half = params.collision_half_extents_m;
        let collider = ColliderBuilder::cuboid(half.x as f32, half.y as f32, half.z as f32)
            .translation(Vector::new(0.0, 0.0, (params.gear_height_m - half.z) as f32))
            .density(0.0)
            .friction(0.8)
            .restitution(0.05)
            .active_events(ActiveEvents::COLLISION_EVENTS)
            .build();
        let World { physics, .. } = &mut world;
        let quad_collider = physics.colliders.insert_with_parent(collider, quad_body, &mut physics.bodies);
        let rotors = Rotors::new(&params);
        Ok(Sim {
            world,
            quad_body,
            quad_collider,
            params,
            rotors,
            wind,
            battery,
            gravity_mps2,
            dt,
            time: SimTime::ZERO,
            specific_force_in_body: Vector3::new(0.0, 0.0, -gravity_mps2),
            touching: Vec::new(),
            collisions: 0,
            in_water: false,
        })
    }

    /// The fixed physics step.
    pub fn dt(&self) -> SimDuration {
        self.dt
    }
    /// Current simulation time.
    pub fn time(&self) -> SimTime {
        self.time
    }
    /// The vehicle's parameters.
    pub fn params(&self) -> &QuadParams {
        &self.params
    }
    /// True once the vehicle has touched the water plane.
    pub fn ditched(&self) -> bool {
        self.in_water
    }

    /// Advances one physics step with the given motor commands.
    pub fn step(&mut self, cmd: &MotorCommands) {
        let dt_s = self.dt.as_secs_f64();
        let (p, v, q, w) = self.body_state();
        let wind_in_ned = self.wind.step(self.time, dt_s, -p.z);
        let supply_v = self.battery.voltage_v();
        let out = self.rotors.step(&self.params, cmd, supply_v, dt_s);
        self.battery.step(out.electrical_power_w, dt_s);

        // Aerodynamic drag on the body against the air, in body axes.
        let air_in_body = q.inverse() * (v - wind_in_ned);
        let cda = self.params.drag_area_m2;
        let rho = self.params.air_density_kg_m3;
        let drag_in_body = Vector3::new(
            -0.5 * rho * cda.x * air_in_body.x * air_in_body.x.abs(),
            -0.5 * rho * cda.y * air_in_body.y * air_in_body.y.abs(),
            -0.5 * rho * cda.z * air_in_body.z * air_in_body.z.abs(),
        );
        let force_in_body = Vector3::new(0.0, 0.0, -out.thrust_n) + drag_in_body;
        let torque_in_body = out.torque_in_body_nm - self.params.rotational_damping_nm_s * w;

        let body = &mut self.world.physics.bodies[self.quad_body];
        body.reset_forces(true);
        body.reset_torques(true);
        body.add_force(v3(q * force_in_body), true);
        body.add_torque(v3(q * torque_in_body), true);
        self.world.physics.step();
        self.time += self.dt;

        // Contacts: count new touches of anything but the ground as collisions, except a
        // touchdown on top of something (a roof, a ship's deck): a near-vertical contact
        // normal (within 30 deg) at under 1.5 m/s down and 1 m/s across.
        let (_, v_after, _, _) = self.body_state();
        let gentle = v_after.z.abs() < 1.5 && v_after.xy().norm() < 1.0;
        let mut now_touching = Vec::new();
        let mut touchdowns = Vec::new();
        for pair in self.world.physics.narrow_phase.contact_pairs_with(self.quad_collider) {
            if !pair.has_any_active_contact() {
                continue;
            }
            let other = if pair.collider1 == self.quad_collider { pair.collider2 } else { pair.collider1 };
            now_touching.push(other);
            let vertical = pair.manifolds().iter().any(|m| (m.data.normal.z as f64).abs() > 30f64.to_radians().cos());
            if gentle && vertical {
                touchdowns.push(other);
            }
        }
        for other in &now_touching {
            let is_ground = self.world.is_ground(*other) || touchdowns.contains(other);
            if !is_ground && !self.touching.contains(other) {
                self.collisions += 1;
            }
        }
        self.touching = now_touching;
        let (p_after, _, q_after, _) = self.body_state();
        if let Some(level) = self.world.water_level_z_m
            && p_after.z + self.params.gear_height_m > level
        {
            self.in_water = true;
        }
        // The specific force is the body's velocity change over the step less gravity's:
        // exactly what the solver applied (thrust, drag, contact normal and friction
        // impulses), so that an IMU integrating it follows the body's motion through a
        // touchdown too. (Summing the contact pairs' impulses missed the friction: on the
        // ground, a tilted thrust held by friction read as an acceleration, and the
        // integrated velocity jumped by 1.5 m/s at a landing.)
        // In the body frame of the middle of the step: the force is constant in the world
        // over the step while the body turns, so that is where it is the body's mean (at the
        // end attitude an IMU would read it turned by half the step's rotation, a bias of
        // g w dt / 2 while turning).
        let gravity = Vector3::new(0.0, 0.0, self.gravity_mps2);
        let total_in_ned = (v_after - v) / dt_s - gravity;
        let q_mid = q.slerp(&q_after, 0.5);
        self.specific_force_in_body = q_mid.inverse() * total_in_ned;
    }

    fn body_state(&self) -> (Vector3<f64>, Vector3<f64>, UnitQuaternion<f64>, Vector3<f64>) {
        let body = &self.world.physics.bodies[self.quad_body];
        let p = na(body.translation());
        let v = na(body.linvel());
        let r = body.rotation();
        let q =
            UnitQuaternion::new_normalize(nalgebra::Quaternion::new(r.w as f64, r.x as f64, r.y as f64, r.z as f64));
        let w_in_ned = na(body.angvel());
        (p, v, q, q.inverse() * w_in_ned)
    }

    /// Ground truth now. The reported position is the centre of mass.
    pub fn truth(&self) -> TruthState {
        let (p, v, q, w) = self.body_state();
        let b = &self.battery;
        TruthState {
            time: self.time,
            p_in_ned: p,
            v_in_ned: v,
            ned_from_body: q,
            omega_in_body_rad_s: w,
            specific_force_in_body_mps2: self.specific_force_in_body,
            battery: b.state(),
            on_ground: !self.touching.is_empty() && v.norm() < 0.3,
            collisions: self.collisions,
        }
    }

    /// Height of the landing gear's bottom above the centre of mass (m), so a resting
    /// vehicle's centre sits this far above the surface.
    pub fn gear_height_m(&self) -> f64 {
        self.params.gear_height_m
    }
    /// Gravity used by the physics, m/s^2.
    pub fn gravity_mps2(&self) -> f64 {
        self.gravity_mps2
    }
}
