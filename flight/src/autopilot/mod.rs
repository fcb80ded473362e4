//! The autopilot proper, in rooms:
//!
//! - [`protocol`]: MAVLink messages into typed [`protocol::Request`]s (a pure function),
//!   and their handling: heartbeats, parameters, streams, RC overrides, vision, time sync.
//! - [`commands`]: COMMAND_LONG / COMMAND_INT into typed [`commands::Command`]s (pure) and
//!   what each does.
//! - [`modes`]: arming checks, arming, disarming, mode changes with ArduCopter's
//!   preconditions.
//! - [`missions`]: the mission protocol (upload, download, clear, set current) and mission
//!   execution (items started, reached, completed).
//! - [`guided`]: GUIDED targets (SET_POSITION_TARGET_*, DO_REPOSITION, CONDITION_YAW).
//! - [`flying`]: per-mode velocity targets, the cascade to attitude and thrust, hover
//!   learning; [`land`]: the land detector (pure).
//! - [`failsafes`]: the GCS, companion, battery and fence monitors (pure), and their
//!   actions.
//! - [`telemetry`]: streamed and requested messages.
//! - Routing between its links (`Autopilot::route`, a subset of ArduPilot's): messages for
//!   the companion computer's component (a ground station's parameter requests to the
//!   copilot) go to the link it was heard on, and its broadcasts (heartbeat, texts,
//!   parameter values) to every other link; MAV_CMD_DO_GRIPPER releases are noted for the
//!   vehicle's payload.
//!
//! Its inputs: bytes per link, the estimator's inputs, and at each loop the battery
//! monitor's reading ([`BatteryReading`]); its outputs: motor commands, bytes per link and
//! events. It knows nothing of the simulator.

#![allow(deprecated)] // Stock ground stations still send and ask for the deprecated commands, frames and flags.

pub mod checks;
pub mod commands;
pub mod failsafes;
pub mod flying;
pub mod guided;
pub mod land;
pub mod missions;
pub mod modes;
pub mod protocol;
pub mod telemetry;

use crate::control::{AttitudeController, RateController, VelocityController};
use crate::estimator::{NavSolution, StateEstimator};
use crate::link::{Link, LinkConfig};
use crate::mission::{Mission, Upload};
use crate::params::{Params, id};
use failsafes::FailsafeMonitor;
use guided::GuidedTarget;
use land::LandDetector;
use mavlink::dialects::ardupilotmega::{MavMessage, MavSeverity, STATUSTEXT_DATA};
use mavwire::{CopterMode, Frame};
use missions::NavCmd;
use msgs::geo::{Lla, LocalFrame};
use msgs::state::MotorCommands;
use msgs::{SimDuration, SimTime};
use nalgebra::Vector3;

/// Index of a link added with [`Autopilot::add_link`].
pub type LinkId = usize;

/// Fixed configuration.
#[derive(Debug, Clone)]
pub struct AutopilotConfig {
    /// The world (and EKF) origin: LOCAL_NED coordinates are relative to it.
    pub origin: Lla,
    /// Local gravity, m/s^2.
    pub gravity_mps2: f64,
    /// Parameter values that differ from the defaults.
    pub param_overrides: Vec<(String, f32)>,
    /// Signing timestamp (10 us units since 2015-01-01) of sim time zero.
    pub signing_epoch_ts: u64,
}

/// What the battery monitor (a power module) reads at a loop.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct BatteryReading {
    /// Pack voltage, V.
    pub voltage_v: f64,
    /// Current drawn, A.
    pub current_a: f64,
    /// Charge used since power-on, mAh.
    pub consumed_mah: f64,
    /// Energy used since power-on, Wh.
    pub consumed_wh: f64,
}

/// Something the autopilot did that a test or a log wants to see.
#[derive(Debug, Clone, PartialEq)]
pub struct AutopilotEvent {
    /// When.
    pub time: SimTime,
    /// STATUSTEXT severity (MAV_SEVERITY number).
    pub severity: u8,
    /// The text (also sent as STATUSTEXT).
    pub text: String,
}

pub use failsafes::Failsafe;

/// A snapshot of the autopilot's state.
#[derive(Debug, Clone, PartialEq)]
pub struct AutopilotStatus {
    /// Mode.
    pub mode: CopterMode,
    /// Armed.
    pub armed: bool,
    /// Land detector says landed.
    pub landed: bool,
    /// Current mission seq.
    pub mission_current: u16,
    /// Mission item count including home.
    pub mission_count: u16,
    /// Home in the local frame, once set.
    pub home_in_ned: Option<Vector3<f64>>,
    /// Active failsafes.
    pub failsafes: Vec<Failsafe>,
    /// Last collective thrust fraction.
    pub thrust: f64,
}

/// RC channels 1-4 from RC_CHANNELS_OVERRIDE and when they last came.
#[derive(Debug, Clone, Copy, Default)]
struct Rc {
    ch: [u16; 4],
    at: Option<SimTime>,
}

/// The autopilot.
pub struct Autopilot {
    cfg: AutopilotConfig,
    frame: LocalFrame,
    /// Parameters.
    pub params: Params,
    estimator: Box<dyn StateEstimator>,
    links: Vec<Link>,
    mode: CopterMode,
    armed: bool,
    landed: bool,
    land_detector: LandDetector,
    idle_landed_s: f64,
    home: Option<Vector3<f64>>,
    nav: Option<NavSolution>,
    now: SimTime,
    last_update: Option<SimTime>,
    mission: Mission,
    mission_current: u16,
    nav_cmd: NavCmd,
    upload: Option<Upload>,
    guided: GuidedTarget,
    hold_p: Vector3<f64>,
    yaw_target: f64,
    speed_override_mps: Option<f64>,
    vel: VelocityController,
    att: AttitudeController,
    rate: RateController,
    thrust: f64,
    v_shaped: Vector3<f64>,
    rc: Rc,
    failsafes: FailsafeMonitor,
    events: Vec<AutopilotEvent>,
    battery: BatteryReading,
    statustext_id: u16,
    /// When a refusal was last said, per message (each is said at most once a second).
    refusal_said: std::collections::BTreeMap<String, SimTime>,
    /// Gripper releases not yet taken.
    gripper_releases: Vec<SimTime>,
    /// Where each (system, component) was last heard (routing).
    routes: std::collections::BTreeMap<(u8, u8), LinkId>,
}

impl Autopilot {
    /// A disarmed autopilot in STABILIZE, with parameter overrides applied.
    pub fn new(
        cfg: AutopilotConfig,
        estimator: Box<dyn StateEstimator>,
    ) -> Result<Autopilot, crate::params::ParamError> {
        let mut params = Params::default();
        for (name, v) in &cfg.param_overrides {
            params.set(name, *v)?;
        }
        Ok(Autopilot {
            frame: LocalFrame::new(cfg.origin),
            cfg,
            params,
            estimator,
            links: Vec::new(),
            mode: CopterMode::Stabilize,
            armed: false,
            landed: true,
            land_detector: LandDetector::default(),
            idle_landed_s: 0.0,
            home: None,
            nav: None,
            now: SimTime::ZERO,
            last_update: None,
            mission: Mission::default(),
            mission_current: 0,
            nav_cmd: NavCmd::None,
            upload: None,
            guided: GuidedTarget::Hold,
            hold_p: Vector3::zeros(),
            yaw_target: 0.0,
            speed_override_mps: None,
            vel: VelocityController::default(),
            att: AttitudeController,
            rate: RateController::default(),
            thrust: 0.0,
            v_shaped: Vector3::zeros(),
            rc: Rc { ch: [1500, 1500, 1000, 1500], at: None },
            failsafes: FailsafeMonitor::default(),
            events: Vec::new(),
            battery: BatteryReading::default(),
            statustext_id: 0,
            refusal_said: Default::default(),
            gripper_releases: Vec::new(),
            routes: Default::default(),
        })
    }

    /// Adds a link and returns its id.
    pub fn add_link(&mut self, cfg: LinkConfig) -> LinkId {
        self.links.push(Link::new(cfg, self.cfg.signing_epoch_ts));
        self.links.len() - 1
    }

    /// This vehicle's system id.
    pub fn sysid(&self) -> u8 {
        self.params.at(id::SYSID_THISMAV) as u8
    }

    /// Takes the frames queued for a link's transport.
    pub fn take_outgoing(&mut self, link: LinkId) -> Vec<Vec<u8>> {
        self.links.get_mut(link).map(|l| l.take_out()).unwrap_or_default()
    }

    /// Feeds a sensor input to the estimator (the autopilot's own IMU, baro, mag, GNSS, or
    /// an external navigation solution).
    pub fn feed_estimator(&mut self, input: crate::ekf::EstimatorInput<'_>) {
        self.estimator.feed(input);
    }

    /// The latest state estimate the controllers used.
    pub fn nav(&self) -> Option<NavSolution> {
        self.nav
    }

    /// Link counters.
    pub fn link_stats(&self, link: LinkId) -> Option<crate::link::LinkStats> {
        self.links.get(link).map(|l| l.stats)
    }

    /// What a link's frame parser dropped (bad CRC, unknown ids, skipped bytes).
    pub fn parse_stats(&self, link: LinkId) -> Option<mavwire::ParseStats> {
        self.links.get(link).map(|l| l.parser.stats)
    }

    /// Takes the events since the last call.
    pub fn take_events(&mut self) -> Vec<AutopilotEvent> {
        std::mem::take(&mut self.events)
    }

    /// Takes the times the gripper was told to release its load since the last call (the
    /// vehicle's payload, a lifejacket, falls then).
    pub fn take_gripper_releases(&mut self) -> Vec<SimTime> {
        std::mem::take(&mut self.gripper_releases)
    }

    /// Current state.
    pub fn status(&self) -> AutopilotStatus {
        AutopilotStatus {
            mode: self.mode,
            armed: self.armed,
            landed: self.landed,
            mission_current: self.mission_current,
            mission_count: self.mission.count_with_home(),
            home_in_ned: self.home,
            failsafes: self.failsafes.active(),
            thrust: self.thrust,
        }
    }

    /// An event with a STATUSTEXT to every link.
    fn say(&mut self, severity: MavSeverity, text: impl Into<String>) {
        let text: String = text.into();
        self.events.push(AutopilotEvent { time: self.now, severity: severity as u8, text: text.clone() });
        self.statustext_id = self.statustext_id.wrapping_add(1);
        for msg in statustext_chunks(severity, &text, self.statustext_id) {
            self.broadcast(&msg);
        }
    }

    /// An event that is not sent (mode changes, landing, items reached).
    fn note(&mut self, text: String) {
        self.events.push(AutopilotEvent { time: self.now, severity: MavSeverity::MAV_SEVERITY_INFO as u8, text });
    }

    fn broadcast(&mut self, msg: &MavMessage) {
        let (sys, now) = (self.sysid(), self.now);
        for l in &mut self.links {
            l.send(now, sys, 1, msg);
        }
    }

    fn send(&mut self, link: LinkId, msg: &MavMessage) {
        let (sys, now) = (self.sysid(), self.now);
        if let Some(l) = self.links.get_mut(link) {
            l.send(now, sys, 1, msg);
        }
    }

    /// Feeds bytes that arrived on a link at `now`. Never panics on any input. Returns the
    /// whole frames that were accepted, as they arrived: CRC-valid, correctly signed where
    /// the link is signed, and decodable (what a transport may trust to say who its peer
    /// is, and what a recording may keep). Everything is verified before anything else is
    /// done with it; refused frames are only counted ([`Autopilot::link_stats`]).
    pub fn receive(&mut self, link: LinkId, bytes: &[u8], now: SimTime) -> Vec<Vec<u8>> {
        let mut accepted = Vec::new();
        if link >= self.links.len() {
            return accepted;
        }
        self.now = self.now.max(now);
        self.links[link].parser.push(bytes);
        while let Some(frame) = self.links[link].parser.next_frame() {
            if self.handle_frame(link, &frame) {
                accepted.push(frame.raw);
            }
        }
        accepted
    }

    /// Feeds one datagram (UDP): frames never span datagrams, so whatever is left of a
    /// datagram after its last whole frame is dropped rather than glued to the next one.
    /// Returns the frames it held that were accepted (see [`Autopilot::receive`]).
    pub fn receive_datagram(&mut self, link: LinkId, bytes: &[u8], now: SimTime) -> Vec<Vec<u8>> {
        let accepted = self.receive(link, bytes, now);
        if let Some(l) = self.links.get_mut(link) {
            l.parser.clear();
        }
        accepted
    }

    /// Handles one CRC-valid frame; false when it was refused (signature, payload).
    fn handle_frame(&mut self, link: LinkId, f: &Frame) -> bool {
        if let Some(v) = self.links[link].verifier.as_mut()
            && v.verify(f, self.now).is_err()
        {
            self.links[link].stats.refused_signature += 1;
            return false;
        }
        let msg = match f.decode() {
            Ok(m) => m,
            Err(_) => {
                self.links[link].stats.decode_errors += 1;
                return false;
            }
        };
        self.links[link].stats.frames_in += 1;
        if f.sysid == self.sysid() && f.compid == 1 {
            return true; // our own echo
        }
        let target = self.route(link, f, &msg);
        if target.is_some_and(|(s, c)| s == self.sysid() && c != 0 && c != 1) {
            return true; // for another component of this vehicle: routed, not ours
        }
        match protocol::request_of(msg, self.sysid()) {
            Some(Ok(request)) => self.handle(link, f.sysid, f.compid, request),
            Some(Err(refused)) => self.refuse(link, f.sysid, f.compid, refused),
            None => {}
        }
        true
    }

    /// Routing, a subset of ArduPilot's: every (system, component) heard is remembered with
    /// its link. A message targeted at another system, or at another component of this one,
    /// goes on to the links where that target was heard (component 0: any of the system's
    /// components); a broadcast from this vehicle's other components (the companion
    /// computer's heartbeat, texts and parameter values) goes on to every other link, so a
    /// ground station sees the copilot as a component and shows its victim reports.
    /// Broadcasts from elsewhere (a ground station's heartbeat) are not forwarded. Frames go
    /// on as they came (their sender, sequence and signature). Returns the message's target.
    fn route(&mut self, link: LinkId, f: &Frame, msg: &MavMessage) -> Option<(u8, u8)> {
        use mavlink::Message as _;
        let own = self.sysid();
        self.routes.insert((f.sysid, f.compid), link);
        let target = msg.target_system_id().filter(|&s| s != 0).map(|s| (s, msg.target_component_id().unwrap_or(0)));
        let to: Vec<LinkId> = match target {
            None if f.sysid == own && f.compid != 1 => (0..self.links.len()).filter(|&i| i != link).collect(),
            None => Vec::new(),
            Some((s, c)) => {
                let mut to: Vec<LinkId> = self
                    .routes
                    .iter()
                    .filter(|((rs, rc), l)| {
                        *rs == s && (c == 0 || *rc == c) && **l != link && !(*rs == own && *rc == 1)
                    })
                    .map(|(_, l)| *l)
                    .collect();
                to.sort_unstable();
                to.dedup();
                to
            }
        };
        for i in to {
            let l = &mut self.links[i];
            l.out.push(f.raw.clone());
            l.stats.frames_out += 1;
        }
        target
    }

    /// A typed request from `(sysid, compid)` over `link`, as if its message had arrived
    /// (the way tests and other transports drive the autopilot without MAVLink bytes); any
    /// reply goes out on `link`.
    pub fn request(&mut self, link: LinkId, sysid: u8, compid: u8, request: protocol::Request, now: SimTime) {
        if link < self.links.len() {
            self.now = self.now.max(now);
            match request.check() {
                Ok(()) => self.handle(link, sysid, compid, request),
                Err(refused) => self.refuse(link, sysid, compid, refused),
            }
        }
    }

    /// The message `id` as the autopilot would send it now (telemetry, or an answer to
    /// MAV_CMD_REQUEST_MESSAGE), if it sends that message.
    pub fn message(&self, id: u32) -> Option<MavMessage> {
        self.message_by_id(id)
    }

    /// One autopilot loop at `now` with the battery monitor's reading; returns the motor
    /// commands to apply until the next call.
    pub fn update(&mut self, now: SimTime, battery: &BatteryReading) -> MotorCommands {
        let dt_s = self.last_update.map_or(0.0025, |l| now.since(l).as_secs_f64()).clamp(1e-4, 0.05);
        self.last_update = Some(now);
        self.now = now;
        self.battery = *battery;
        let nav = self.estimator.solution(now);
        let first = self.nav.is_none();
        self.nav = Some(nav);
        if first {
            self.hold_p = nav.p_in_ned;
            self.yaw_target = nav.ned_from_body.euler_angles().2;
        }
        self.set_home_once_positioned(&nav);
        self.check_failsafes(&nav);
        self.check_upload_timeout();
        let cmd = if self.armed {
            self.fly(&nav, dt_s)
        } else {
            self.vel.reset();
            self.rate.reset();
            self.thrust = 0.0;
            MotorCommands::default()
        };
        self.streams();
        cmd
    }

    /// As ArduPilot: home is where the vehicle is when its position is first good (so a
    /// ground station has HOME_POSITION before arming), and again where it stands at
    /// arming.
    fn set_home_once_positioned(&mut self, nav: &NavSolution) {
        if self.home.is_none() && !self.armed && nav.position_ok {
            self.home = Some(nav.p_in_ned);
            if let Some(m) = self.home_msg() {
                self.broadcast(&m);
            }
        }
    }

    /// Home's NED z, or the vehicle's when home is not set.
    fn home_z(&self, nav: &NavSolution) -> f64 {
        self.home.map_or(nav.p_in_ned.z, |h| h.z)
    }

    /// A time since `at`, in seconds.
    fn since_s(&self, at: SimTime) -> f64 {
        self.now.since(at).as_secs_f64()
    }

    /// True when `d` has passed since `at`.
    fn elapsed(&self, at: SimTime, d: SimDuration) -> bool {
        self.now.since(at) > d
    }
}

#[cfg(test)]
mod tests;

/// STATUSTEXT for `text`: one message (id 0) when it fits 50 bytes, else chunks of 50
/// bytes sharing `id` (never 0) with increasing `chunk_seq`, cut at character boundaries,
/// as MAVLink 2 allows and ArduPilot does; the last is shorter than 50 bytes, or followed
/// by an empty one, so a receiver knows the text ended.
fn statustext_chunks(severity: MavSeverity, text: &str, id: u16) -> Vec<MavMessage> {
    const N: usize = 50;
    let msg = |text: &str, id: u16, chunk_seq: u8| {
        MavMessage::STATUSTEXT(STATUSTEXT_DATA { severity, text: text.into(), id, chunk_seq })
    };
    if text.len() <= N {
        return vec![msg(text, 0, 0)];
    }
    let id = id.max(1);
    let mut chunks = Vec::new();
    let mut rest = text;
    while !rest.is_empty() && chunks.len() < 256 {
        let mut cut = rest.len().min(N);
        while !rest.is_char_boundary(cut) {
            cut -= 1;
        }
        chunks.push(msg(&rest[..cut], id, chunks.len() as u8));
        rest = &rest[cut..];
    }
    if text.len().is_multiple_of(N) && chunks.len() < 256 {
        chunks.push(msg("", id, chunks.len() as u8));
    }
    chunks
}

/// An angle wrapped to -pi..pi.
fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI
}

/// Degrees wrapped to 0..360.
fn wrap_360(d: f64) -> f64 {
    d.rem_euclid(360.0)
}
