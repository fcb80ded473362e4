//! `copilot`: the onboard stack that would fly on the real vehicle.
//!
//! Today it holds [`link`], the companion-computer side of the MAVLink link to the
//! autopilot: it uploads the mission through the mission protocol, switches to GUIDED, arms,
//! starts the mission, follows its progress and reports failures (no heartbeat, a command
//! refused, an upload rejected) as explicit states. Navigation (`nav`), SLAM, thermal search
//! and mapping arrive with later issues.
//!
//! It depends only on `msgs` (never on `sim`, `sensors_sim`, `flight` or `scenarios`): its
//! components are fed bytes and timestamps and cannot tell a simulator from a real vehicle.

pub mod link;

pub use link::{CompanionLink, CompanionMode, LinkState};
