//! The companion computer's MAVLink client (thesis 2.2.2: the secondary telemetry link
//! between the onboard computer and the autopilot). A pure state machine: feed it received
//! bytes and call [`CompanionLink::update`] periodically; take the frames it wants sent.

#![allow(deprecated)]

use mavlink::dialects::ardupilotmega::*;
use mavwire::{
    COMP_ID_AUTOPILOT, COMP_ID_ONBOARD_COMPUTER, CopterMode, FrameParser, Sender, SignatureVerifier, SigningKey,
};
use msgs::mission::MissionItem;
use msgs::{SimDuration, SimTime};

/// What the copilot does with the vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CompanionMode {
    /// Upload the mission, arm, fly it, watch it land.
    Mission,
    /// Only heartbeat and watch (a ground station flies the vehicle).
    Monitor,
}

/// Where the copilot stands.
#[derive(Debug, Clone, PartialEq)]
pub enum LinkState {
    /// No autopilot heartbeat yet.
    WaitingForAutopilot,
    /// Uploading the mission.
    Uploading,
    /// Waiting for the autopilot's position estimate (GPS_RAW_INT fix type 3D or better),
    /// as companion software does before GUIDED and arming (its EKF needs GNSS to settle),
    /// and for the copilot's own navigation to align when it has one.
    /// With corrections arriving (DGPS or RTK float) it waits for RTK fixed, as a survey
    /// operator does before a precise flight (home is set at arming, on that fix), for up
    /// to [`RTK_WAIT_S`], then goes on with the fix it has.
    WaitingForPosition,
    /// Asking for GUIDED.
    SettingGuided,
    /// Asking to arm.
    Arming,
    /// Asking to start the mission.
    Starting,
    /// The mission is running.
    Flying,
    /// Landed and disarmed after flying.
    Complete,
    /// Watching only.
    Monitoring,
    /// Gave up: the reason says why.
    Failed(String),
}

/// A parameter request from a ground station to the copilot's component.
#[derive(Debug, Clone, PartialEq)]
pub enum ParamRequest {
    /// PARAM_REQUEST_LIST.
    List,
    /// PARAM_REQUEST_READ by index.
    ReadIndex(u16),
    /// PARAM_REQUEST_READ by name.
    ReadName(String),
    /// PARAM_SET.
    Set {
        /// The name.
        name: String,
        /// The value.
        value: f32,
    },
}

/// Progress the copilot has observed.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Progress {
    /// Mission items reported reached, in order.
    pub reached: Vec<u16>,
    /// Last MISSION_CURRENT seq.
    pub current: u16,
    /// Autopilot mode from its last heartbeat.
    pub autopilot_mode: Option<CopterMode>,
    /// Autopilot armed flag from its last heartbeat.
    pub autopilot_armed: bool,
    /// Text messages from the autopilot.
    pub statustexts: Vec<(SimTime, String)>,
    /// The fix type of the autopilot's last GPS_RAW_INT (MAVLink GPS_FIX_TYPE), if any.
    pub gps_fix_type: Option<u8>,
    /// When the autopilot last accepted a MAV_CMD_DO_GRIPPER.
    pub gripper_accepted: Option<SimTime>,
}

/// The companion computer's MAVLink client.
pub struct CompanionLink {
    mode: CompanionMode,
    sysid: u8,
    mission: Vec<MissionItem>,
    state: LinkState,
    parser: FrameParser,
    out: Vec<Vec<u8>>,
    sender: Sender,
    verifier: Option<SignatureVerifier>,
    now: SimTime,
    last_hb_sent: Option<SimTime>,
    last_ap_hb: Option<SimTime>,
    step_started: SimTime,
    /// When a differential (DGPS or RTK float) fix was first reported while waiting.
    differential_since: Option<SimTime>,
    last_try: Option<SimTime>,
    tries: u32,
    flown: bool,
    heartbeat_lost: bool,
    /// Whether the copilot's own navigation has aligned (None: it has none): the vehicle
    /// must stay at rest on the ground until it has, so arming waits for it.
    nav_ready: Option<bool>,
    /// Observed progress.
    pub progress: Progress,
    events: Vec<(SimTime, String)>,
    params: Vec<ParamRequest>,
}

/// Seconds without an autopilot heartbeat before the link counts as lost.
pub const HEARTBEAT_TIMEOUT_S: f64 = 3.0;
const RETRY: SimDuration = SimDuration::from_millis(1000);
const MAX_TRIES: u32 = 5;
/// Longest wait for the autopilot's position estimate before arming.
const POSITION_WAIT: SimDuration = SimDuration::from_millis(90_000);
/// Longest wait, after the first differential fix, for RTK fixed before arming, s.
pub const RTK_WAIT_S: f64 = 60.0;
/// An upload with no request from the autopilot for this long is restarted.
const UPLOAD_STALL: SimDuration = SimDuration::from_millis(3000);

impl CompanionLink {
    /// A client for autopilot `sysid` that will fly `mission` (in [`CompanionMode::Mission`]).
    /// With `signing`, frames are signed with the key (timestamps counted from the given
    /// epoch, 10 us units since 2015) and incoming frames must be signed.
    pub fn new(
        mode: CompanionMode,
        sysid: u8,
        mission: Vec<MissionItem>,
        signing: Option<(SigningKey, u64)>,
    ) -> CompanionLink {
        let verifier = signing.as_ref().map(|(k, epoch)| SignatureVerifier::new(k.clone(), *epoch));
        let epoch = signing.as_ref().map_or(0, |s| s.1);
        let sender = Sender::new(sysid, COMP_ID_ONBOARD_COMPUTER, signing.map(|(k, _)| (k, 0)), epoch);
        CompanionLink {
            mode,
            sysid,
            mission,
            state: LinkState::WaitingForAutopilot,
            parser: FrameParser::new(),
            out: Vec::new(),
            sender,
            verifier,
            now: SimTime::ZERO,
            last_hb_sent: None,
            last_ap_hb: None,
            step_started: SimTime::ZERO,
            differential_since: None,
            last_try: None,
            tries: 0,
            flown: false,
            heartbeat_lost: false,
            nav_ready: None,
            progress: Progress::default(),
            events: Vec::new(),
            params: Vec::new(),
        }
    }

    /// Takes the parameter requests addressed to the copilot's component since the last
    /// call (from any system: a ground station's reach the copilot through the autopilot).
    pub fn take_param_requests(&mut self) -> Vec<ParamRequest> {
        std::mem::take(&mut self.params)
    }

    /// A PARAM_VALUE for a parameter of the copilot's component (REAL32).
    pub fn send_param_value(&mut self, name: &str, value: f64, index: u16, count: u16) {
        self.send(&MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value: value as f32,
            param_count: count,
            param_index: index,
            param_id: name.into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }));
    }

    /// A parameter request addressed to this component (target system ours, component ours
    /// or all), if `m` is one.
    fn param_request(&self, m: &MavMessage) -> Option<ParamRequest> {
        let ours = |s: u8, c: u8| s == self.sysid && (c == 0 || c == COMP_ID_ONBOARD_COMPUTER);
        match m {
            MavMessage::PARAM_REQUEST_LIST(r) if ours(r.target_system, r.target_component) => Some(ParamRequest::List),
            MavMessage::PARAM_REQUEST_READ(r) if ours(r.target_system, r.target_component) => {
                Some(match u16::try_from(r.param_index) {
                    Ok(i) => ParamRequest::ReadIndex(i),
                    Err(_) => ParamRequest::ReadName(r.param_id.to_str().unwrap_or("").to_string()),
                })
            }
            MavMessage::PARAM_SET(p) if ours(p.target_system, p.target_component) => {
                Some(ParamRequest::Set { name: p.param_id.to_str().unwrap_or("").to_string(), value: p.param_value })
            }
            _ => None,
        }
    }

    /// Tells the link whether the copilot's own navigation has aligned: until it has, the
    /// link waits in [`LinkState::WaitingForPosition`] (a strapdown system levels and takes
    /// its gyro biases at rest, before take-off), up to the same position wait.
    pub fn set_nav_ready(&mut self, ready: bool) {
        self.nav_ready = Some(ready);
    }

    /// The current state.
    pub fn state(&self) -> &LinkState {
        &self.state
    }
    /// True while the autopilot's heartbeat is missing after having been seen.
    pub fn heartbeat_lost(&self) -> bool {
        self.heartbeat_lost
    }
    /// Takes frames to send.
    pub fn take_outgoing(&mut self) -> Vec<Vec<u8>> {
        std::mem::take(&mut self.out)
    }
    /// Takes state-change events since the last call.
    pub fn take_events(&mut self) -> Vec<(SimTime, String)> {
        std::mem::take(&mut self.events)
    }

    fn set_state(&mut self, s: LinkState) {
        if s != self.state {
            self.events.push((self.now, format!("copilot: {:?} -> {:?}", self.state, s)));
            self.state = s;
            self.step_started = self.now;
            self.last_try = None;
            self.tries = 0;
        }
    }

    fn send(&mut self, msg: &MavMessage) {
        let frame = self.sender.encode(self.now, msg);
        self.out.push(frame);
    }

    /// A text for the operator: a STATUSTEXT (at most 50 bytes, cut at a character
    /// boundary) that the autopilot forwards to its ground stations, where every stock GCS
    /// shows it (QGroundControl's messages, MAVProxy's console).
    pub fn report(&mut self, severity: MavSeverity, text: &str) {
        let mut cut = text.len().min(50);
        while !text.is_char_boundary(cut) {
            cut -= 1;
        }
        let text = &text[..cut];
        self.send(&MavMessage::STATUSTEXT(STATUSTEXT_DATA { severity, text: text.into(), id: 0, chunk_seq: 0 }));
    }

    /// Asks for GUIDED (the rescue's: the link's own start-up asks for it by itself).
    pub fn request_guided(&mut self) {
        self.command(MavCmd::MAV_CMD_DO_SET_MODE, [1.0, CopterMode::Guided as u32 as f32, 0.0, 0.0, 0.0, 0.0, 0.0]);
    }

    /// A GUIDED position target `offset_ned_m` (north, east, down, m) from where the
    /// autopilot estimates the vehicle is, facing `yaw_rad`: SET_POSITION_TARGET_LOCAL_NED in
    /// MAV_FRAME_LOCAL_OFFSET_NED, position and yaw used.
    pub fn target_offset(&mut self, offset_ned_m: [f64; 3], yaw_rad: f64) {
        // Velocity, acceleration and yaw rate ignored (POSITION_TARGET_TYPEMASK bits 3-8, 11).
        let mask = PositionTargetTypemask::from_bits_truncate(0b1001_1111_1000);
        self.send(&MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms: (self.now.0 / 1_000_000) as u32,
            x: offset_ned_m[0] as f32,
            y: offset_ned_m[1] as f32,
            z: offset_ned_m[2] as f32,
            vx: 0.0,
            vy: 0.0,
            vz: 0.0,
            afx: 0.0,
            afy: 0.0,
            afz: 0.0,
            yaw: yaw_rad as f32,
            yaw_rate: 0.0,
            type_mask: mask,
            target_system: self.sysid,
            target_component: COMP_ID_AUTOPILOT,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_OFFSET_NED,
        }));
    }

    /// Opens the gripper (MAV_CMD_DO_GRIPPER, gripper 1, GRIPPER_ACTION_RELEASE).
    pub fn release_gripper(&mut self) {
        self.command(MavCmd::MAV_CMD_DO_GRIPPER, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    }

    /// MAV_CMD_NAV_RETURN_TO_LAUNCH.
    pub fn return_to_launch(&mut self) {
        self.command(MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH, [0.0; 7]);
    }

    fn command(&mut self, command: MavCmd, p: [f32; 7]) {
        self.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
            command,
            target_system: self.sysid,
            target_component: COMP_ID_AUTOPILOT,
            confirmation: 0,
        }));
    }

    /// Feeds received bytes.
    pub fn receive(&mut self, bytes: &[u8], now: SimTime) {
        self.now = self.now.max(now);
        self.parser.push(bytes);
        while let Some(f) = self.parser.next_frame() {
            if let Some(v) = self.verifier.as_mut()
                && v.verify(&f, self.now).is_err()
            {
                continue;
            }
            let Ok(m) = f.decode() else { continue };
            if f.sysid == self.sysid && f.compid == COMP_ID_AUTOPILOT {
                self.handle(m);
            } else if let Some(r) = self.param_request(&m) {
                self.params.push(r);
            }
        }
    }

    fn handle(&mut self, m: MavMessage) {
        match m {
            MavMessage::HEARTBEAT(hb) => {
                self.last_ap_hb = Some(self.now);
                if self.heartbeat_lost {
                    self.heartbeat_lost = false;
                    self.events.push((self.now, "copilot: autopilot heartbeat back".into()));
                }
                self.progress.autopilot_mode = CopterMode::from_custom_mode(hb.custom_mode);
                self.progress.autopilot_armed = hb.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                if self.progress.autopilot_armed {
                    self.flown = true;
                }
            }
            MavMessage::MISSION_REQUEST_INT(r) if self.state == LinkState::Uploading => {
                self.last_try = Some(self.now); // progress: the stall timer restarts
                self.send_item(r.seq)
            }
            MavMessage::MISSION_REQUEST(r) if self.state == LinkState::Uploading => {
                self.last_try = Some(self.now);
                self.send_item(r.seq)
            }
            MavMessage::MISSION_ACK(a) if self.state == LinkState::Uploading => {
                if a.mavtype == MavMissionResult::MAV_MISSION_ACCEPTED {
                    self.set_state(LinkState::WaitingForPosition);
                } else {
                    self.set_state(LinkState::Failed(format!("mission upload refused: {:?}", a.mavtype)));
                }
            }
            MavMessage::COMMAND_ACK(a) => {
                if a.command == MavCmd::MAV_CMD_DO_GRIPPER && a.result == MavResult::MAV_RESULT_ACCEPTED {
                    self.progress.gripper_accepted = Some(self.now);
                }
                let refused = !matches!(a.result, MavResult::MAV_RESULT_ACCEPTED | MavResult::MAV_RESULT_IN_PROGRESS);
                if refused {
                    let what = format!("{:?} refused: {:?}", a.command, a.result);
                    self.events.push((self.now, format!("copilot: {what}")));
                    if self.tries >= MAX_TRIES {
                        let last = self.last_text();
                        self.set_state(LinkState::Failed(format!("{what} ({last})")));
                    }
                }
            }
            MavMessage::MISSION_CURRENT(c) => self.progress.current = c.seq,
            MavMessage::GPS_RAW_INT(g) => self.progress.gps_fix_type = Some(g.fix_type as u8),
            MavMessage::MISSION_ITEM_REACHED(r) if self.progress.reached.last() != Some(&r.seq) => {
                self.progress.reached.push(r.seq);
            }
            MavMessage::STATUSTEXT(t) => {
                let text = t.text.to_str().unwrap_or("").to_string();
                self.progress.statustexts.push((self.now, text));
            }
            _ => {}
        }
    }

    /// The autopilot's last STATUSTEXT (its reason for a refusal, usually).
    fn last_text(&self) -> String {
        self.progress.statustexts.last().map(|(_, t)| t.clone()).unwrap_or_default()
    }

    fn send_item(&mut self, seq: u16) {
        let item = if seq == 0 {
            Some(MissionItem::waypoint(0, 0, 0.0, 0.0, 0.0))
        } else {
            self.mission.get(seq as usize - 1).copied()
        };
        let Some(it) = item else { return };
        self.send(&MavMessage::MISSION_ITEM_INT(MISSION_ITEM_INT_DATA {
            param1: it.params[0],
            param2: it.params[1],
            param3: it.params[2],
            param4: it.params[3],
            x: it.lat_e7,
            y: it.lon_e7,
            z: it.alt_m,
            seq,
            command: num_traits_cmd(it.command),
            target_system: self.sysid,
            target_component: COMP_ID_AUTOPILOT,
            frame: num_traits_frame(it.frame),
            current: 0,
            autocontinue: it.autocontinue as u8,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        }));
    }

    fn due(&mut self) -> bool {
        let due = self.last_try.is_none_or(|t| self.now.since(t) >= RETRY);
        if due {
            self.last_try = Some(self.now);
            self.tries += 1;
        }
        due
    }

    /// Runs the state machine at `now` (call at 10 Hz or faster).
    pub fn update(&mut self, now: SimTime) {
        self.now = self.now.max(now);
        if self.last_hb_sent.is_none_or(|t| now.since(t) >= SimDuration::from_millis(1000)) {
            self.last_hb_sent = Some(now);
            self.send(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 0,
                mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                base_mode: MavModeFlag::empty(),
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            }));
        }
        if let Some(t) = self.last_ap_hb
            && !self.heartbeat_lost
            && now.since(t).as_secs_f64() > HEARTBEAT_TIMEOUT_S
        {
            self.heartbeat_lost = true;
            self.events.push((now, "copilot: autopilot heartbeat lost".into()));
        }
        if self.heartbeat_lost {
            return;
        }
        let mode = self.progress.autopilot_mode;
        let armed = self.progress.autopilot_armed;
        match self.state.clone() {
            LinkState::WaitingForAutopilot => {
                if self.last_ap_hb.is_some() {
                    self.set_state(if self.mode == CompanionMode::Monitor {
                        LinkState::Monitoring
                    } else {
                        LinkState::Uploading
                    });
                }
            }
            LinkState::Uploading => {
                // Restart the upload only when it has stalled: the autopilot re-requests a
                // lost item itself, and a fresh MISSION_COUNT would throw away its progress.
                let stalled = self.last_try.is_none_or(|t| now.since(t) >= UPLOAD_STALL);
                if stalled && self.tries >= MAX_TRIES {
                    self.set_state(LinkState::Failed("mission upload: no answer from the autopilot".into()));
                } else if stalled {
                    self.last_try = Some(now);
                    self.tries += 1;
                    let count = self.mission.len() as u16 + 1;
                    self.send(&MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                        count,
                        target_system: self.sysid,
                        target_component: COMP_ID_AUTOPILOT,
                        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
                        opaque_id: 0,
                    }));
                }
            }
            LinkState::SettingGuided => {
                if mode == Some(CopterMode::Guided) {
                    self.set_state(LinkState::Arming);
                } else if self.tries >= MAX_TRIES && self.last_try.is_some_and(|t| now.since(t) >= RETRY) {
                    self.set_state(LinkState::Failed("GUIDED refused".into()));
                } else if self.due() {
                    self.request_guided();
                }
            }
            LinkState::WaitingForPosition => {
                // GPS_FIX_TYPE: 3 3D, 4 DGPS, 5 RTK float, 6 RTK fixed.
                let fix = self.progress.gps_fix_type;
                if matches!(fix, Some(4 | 5)) {
                    self.differential_since.get_or_insert(now);
                }
                let rtk_expected = self.differential_since.is_some_and(|t| now.since(t).as_secs_f64() < RTK_WAIT_S);
                let timed_out = now.since(self.step_started) >= POSITION_WAIT;
                // A usable fix goes on at the end of the wait too, whatever RTK is doing.
                let nav_waits = self.nav_ready == Some(false) && !timed_out;
                if !nav_waits && fix.is_some_and(|f| f >= 6 || (f >= 3 && (!rtk_expected || timed_out))) {
                    self.set_state(LinkState::SettingGuided);
                } else if timed_out {
                    let last = self.last_text();
                    self.set_state(LinkState::Failed(format!(
                        "no position estimate after {} s (GPS fix type {:?}; {last})",
                        POSITION_WAIT.as_secs_f64(),
                        self.progress.gps_fix_type
                    )));
                }
            }
            LinkState::Arming => {
                if armed {
                    self.set_state(LinkState::Starting);
                } else if self.tries >= MAX_TRIES && self.last_try.is_some_and(|t| now.since(t) >= RETRY) {
                    let last = self.last_text();
                    self.set_state(LinkState::Failed(format!("arming refused: {last}")));
                } else if self.due() {
                    self.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
                }
            }
            LinkState::Starting => {
                if mode == Some(CopterMode::Auto) {
                    self.set_state(LinkState::Flying);
                } else if !armed {
                    self.set_state(LinkState::Failed("disarmed before the mission started".into()));
                } else if self.tries >= MAX_TRIES && self.last_try.is_some_and(|t| now.since(t) >= RETRY) {
                    self.set_state(LinkState::Failed("mission start refused".into()));
                } else if self.due() {
                    self.command(MavCmd::MAV_CMD_MISSION_START, [0.0; 7]);
                }
            }
            LinkState::Flying => {
                if !armed && self.flown {
                    self.set_state(LinkState::Complete);
                }
            }
            LinkState::Complete | LinkState::Monitoring | LinkState::Failed(_) => {}
        }
    }
}

fn num_traits_cmd(c: u16) -> MavCmd {
    <MavCmd as num_traits::FromPrimitive>::from_u16(c).unwrap_or(MavCmd::MAV_CMD_NAV_WAYPOINT)
}

fn num_traits_frame(f: u8) -> MavFrame {
    <MavFrame as num_traits::FromPrimitive>::from_u8(f).unwrap_or(MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
}
