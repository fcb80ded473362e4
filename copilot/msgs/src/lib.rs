//! `msgs`: the shared vocabulary of sartwin.
//!
//! Everything that crosses a crate boundary is defined here: simulation time ([`SimTime`],
//! integer nanoseconds), WGS84 geodesy ([`geo`]), the pinhole camera model ([`camera`]), vehicle truth and actuator messages
//! ([`state`]), sensor samples and the typed sensor vocabulary ([`sensors`]: `SensorId`,
//! `SensorMessage`, `Delivery`), mission items ([`mission`]), the copilot's navigation estimate and sensor table ([`nav`]) and the one seed derivation
//! ([`seed`]). The MAVLink wire layer that the autopilot and the copilot both speak is the
//! `mavwire` crate beside this one.
//!
//! This crate depends on none of ours; every other crate depends on it.

pub mod camera;
pub mod geo;
pub mod mission;
pub mod nav;
pub mod planar;
pub mod seed;
pub mod sensors;
pub mod state;
pub mod time;

pub use time::{SimDuration, SimTime};

/// Re-exported linear-algebra types used in every message (f64, nalgebra).
pub use nalgebra::{UnitQuaternion, Vector3};
