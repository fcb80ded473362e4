//! `copilot`: the onboard stack that would fly on the real vehicle.
//!
//! [`Copilot`] owns its parts and has one way in for every sensor message
//! ([`Copilot::feed`], each with its time of validity and arrival), one way in for MAVLink
//! bytes from the autopilot ([`Copilot::receive`]) and one periodic [`Copilot::update`];
//! out come MAVLink frames to the autopilot and text events. Its parts today:
//!
//! - [`link`]: the companion-computer side of the MAVLink link. It uploads the mission
//!   through the mission protocol, switches to GUIDED, arms, starts the mission, follows
//!   its progress and reports failures (no heartbeat, a command refused, an upload
//!   rejected) as explicit states.
//! - [`inputs`]: what each wired sensor has delivered (counts, latency, age).
//! - [`nav`] (when configured): the navigation filter of thesis chapter 3 on the wired
//!   IMU, barometer, magnetometer and GNSS receiver: strapdown mechanization, the
//!   error-state Kalman filter with loosely or tightly coupled GNSS, the sensor status
//!   table and its monitors.
//!
//! Data flow: the runner (or a replay, or a vehicle's drivers) calls `feed` with the
//! deliveries of the sensors wired to the onboard computer (`[copilot] sensors` in a
//! scenario), `receive` with the bytes off the companion link, and `update` at the
//! copilot's rate; it takes `take_outgoing`, `take_events`, and `take_estimates` (the
//! navigation estimate after each update, with the sensor status table once a second).
//! SLAM, thermal search and mapping plug in here with later issues.
//!
//! It depends only on `msgs` (never on `sim`, `sensors_sim`, `flight` or `scenarios`): its
//! components are fed bytes, messages and timestamps and cannot tell a simulator from a
//! real vehicle.

pub mod inputs;
pub mod link;
pub mod nav;
pub mod thermal;

pub use inputs::{InputStatus, SensorInputs};
pub use link::{CompanionLink, CompanionMode, LinkState};
pub use nav::{NavConfig, Navigator};

use msgs::nav::{NavEstimate, SensorStatusTable};
use msgs::sensors::Delivery;
use msgs::{SimDuration, SimTime};

/// How often the status table is published.
const STATUS_PERIOD: SimDuration = SimDuration(1_000_000_000);

/// What the copilot publishes besides MAVLink and text.
#[derive(Debug, Clone, PartialEq)]
pub enum Output {
    /// The navigation estimate after an update.
    Estimate(Box<NavEstimate>),
    /// The sensor status table.
    Status(SensorStatusTable),
}

/// The onboard copilot: its parts behind one way in for messages and one periodic update.
pub struct Copilot {
    /// The MAVLink link to the autopilot.
    pub link: CompanionLink,
    /// The navigation filter, when configured.
    pub nav: Option<Navigator>,
    inputs: SensorInputs,
    outputs: Vec<Output>,
    next_status: SimTime,
}

impl Copilot {
    /// A copilot around its link to the autopilot.
    pub fn new(link: CompanionLink) -> Copilot {
        Copilot { link, nav: None, inputs: SensorInputs::default(), outputs: Vec::new(), next_status: SimTime::ZERO }
    }

    /// With a navigation filter.
    pub fn with_nav(mut self, nav: Navigator) -> Copilot {
        self.nav = Some(nav);
        self
    }

    /// One sensor message, as its driver delivered it.
    pub fn feed(&mut self, d: &Delivery) {
        self.inputs.note(d);
        if let Some(n) = self.nav.as_mut() {
            n.feed(d);
        }
    }

    /// Bytes that arrived from the autopilot at `now`.
    pub fn receive(&mut self, bytes: &[u8], now: SimTime) {
        self.link.receive(bytes, now);
    }

    /// The periodic step.
    pub fn update(&mut self, now: SimTime) {
        if let Some(n) = &self.nav {
            self.link.set_nav_ready(n.state().is_some());
        }
        self.link.update(now);
        if let Some(n) = self.nav.as_mut() {
            n.update(now);
            if let Some(e) = n.estimate() {
                self.outputs.push(Output::Estimate(Box::new(e)));
            }
            if now >= self.next_status {
                self.outputs.push(Output::Status(n.status_table(now)));
                self.next_status = now + STATUS_PERIOD;
            }
        }
    }

    /// The estimates and tables published since the last call.
    pub fn take_outputs(&mut self) -> Vec<Output> {
        std::mem::take(&mut self.outputs)
    }

    /// MAVLink frames for the autopilot.
    pub fn take_outgoing(&mut self) -> Vec<Vec<u8>> {
        self.link.take_outgoing()
    }

    /// Text events since the last call, with their times.
    pub fn take_events(&mut self) -> Vec<(SimTime, String)> {
        let mut e = self.link.take_events();
        if let Some(n) = self.nav.as_mut() {
            e.extend(n.take_events());
        }
        e
    }

    /// What each wired sensor has delivered.
    pub fn inputs(&self) -> &SensorInputs {
        &self.inputs
    }
}
