//! Commands (COMMAND_LONG and COMMAND_INT) as a typed [`Command`] (pure parsing, testable
//! without bytes), and what each does.

#![allow(deprecated)] // Stock ground stations still send and ask for the deprecated commands, frames and flags.

use super::{Autopilot, LinkId};
use mavlink::dialects::ardupilotmega::*;
use mavwire::CopterMode;

/// Where a DO_REPOSITION goes: latitude and longitude (degrees) and an altitude in a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Location {
    /// Latitude, degrees (0 with longitude 0: stay where it is).
    pub lat_deg: f64,
    /// Longitude, degrees.
    pub lon_deg: f64,
    /// Altitude, m (NaN: keep the present altitude).
    pub alt_m: f64,
    /// Its frame: relative to home, or above the ellipsoid (MAV_FRAME_GLOBAL*).
    pub relative_to_home: bool,
}

/// A command the autopilot understands.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Command {
    /// MAV_CMD_COMPONENT_ARM_DISARM (`force`: param2 = 21196).
    Arm {
        /// Arm (else disarm).
        arm: bool,
        /// Skip the checks.
        force: bool,
    },
    /// MAV_CMD_DO_SET_MODE with ArduCopter's custom mode in param2.
    SetMode(Option<CopterMode>),
    /// MAV_CMD_NAV_TAKEOFF to `alt_m` above home (GUIDED).
    Takeoff {
        /// Altitude, m.
        alt_m: f64,
    },
    /// MAV_CMD_NAV_LAND.
    Land,
    /// MAV_CMD_NAV_RETURN_TO_LAUNCH.
    ReturnToLaunch,
    /// MAV_CMD_MISSION_START from item `first`.
    MissionStart {
        /// First item.
        first: u16,
    },
    /// MAV_CMD_DO_CHANGE_SPEED to `mps` (param2).
    ChangeSpeed {
        /// Speed, m/s.
        mps: f64,
    },
    /// MAV_CMD_SET_MESSAGE_INTERVAL.
    MessageInterval {
        /// Message id.
        msgid: u32,
        /// Interval, us (< 0: off, 0: default).
        interval_us: f32,
    },
    /// MAV_CMD_REQUEST_MESSAGE.
    RequestMessage {
        /// Message id.
        msgid: u32,
    },
    /// MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES.
    Capabilities,
    /// MAV_CMD_GET_HOME_POSITION.
    HomePosition,
    /// MAV_CMD_DO_REPOSITION: QGroundControl's "go to location" (GUIDED).
    Reposition {
        /// Where.
        to: Location,
        /// Ground speed, m/s (<= 0: unchanged).
        speed_mps: f64,
        /// Switch to GUIDED first (MAV_DO_REPOSITION_FLAGS_CHANGE_MODE).
        change_mode: bool,
        /// Heading to hold, degrees (NaN: face the destination).
        yaw_deg: f64,
    },
    /// MAV_CMD_CONDITION_YAW: turn to a heading (GUIDED, AUTO).
    ConditionYaw {
        /// Target heading or turn, degrees.
        angle_deg: f64,
        /// Direction of a relative turn: 1 clockwise, -1 counter-clockwise (absolute
        /// headings take the shortest way).
        direction: f64,
        /// `angle_deg` is relative to the present heading.
        relative: bool,
    },
    /// MAV_CMD_DO_GRIPPER: param2 0 releases the load (GRIPPER_ACTION_RELEASE), 1 grabs it.
    Gripper {
        /// Release (else grab).
        release: bool,
    },
    /// Anything else (answered UNSUPPORTED).
    Unsupported(MavCmd),
}

impl Command {
    /// From the seven float parameters of COMMAND_LONG (COMMAND_INT passes its own
    /// location, see [`Command::from_int`]).
    fn from_params(cmd: MavCmd, p: [f32; 7], location: Option<Location>) -> Command {
        let long_location =
            || Location { lat_deg: p[4] as f64, lon_deg: p[5] as f64, alt_m: p[6] as f64, relative_to_home: true };
        match cmd {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                Command::Arm { arm: p[0] > 0.5, force: (p[1] - 21196.0).abs() < 0.5 }
            }
            MavCmd::MAV_CMD_DO_SET_MODE => Command::SetMode(CopterMode::from_custom_mode(p[1] as u32)),
            MavCmd::MAV_CMD_NAV_TAKEOFF => Command::Takeoff { alt_m: p[6] as f64 },
            MavCmd::MAV_CMD_NAV_LAND => Command::Land,
            MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH => Command::ReturnToLaunch,
            MavCmd::MAV_CMD_MISSION_START => Command::MissionStart { first: p[0] as u16 },
            MavCmd::MAV_CMD_DO_CHANGE_SPEED => Command::ChangeSpeed { mps: p[1] as f64 },
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => Command::MessageInterval { msgid: p[0] as u32, interval_us: p[1] },
            MavCmd::MAV_CMD_REQUEST_MESSAGE => Command::RequestMessage { msgid: p[0] as u32 },
            MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => Command::Capabilities,
            MavCmd::MAV_CMD_GET_HOME_POSITION => Command::HomePosition,
            MavCmd::MAV_CMD_DO_REPOSITION => Command::Reposition {
                to: location.unwrap_or_else(long_location),
                speed_mps: p[0] as f64,
                change_mode: (p[1] as u32)
                    & u32::from(MavDoRepositionFlags::MAV_DO_REPOSITION_FLAGS_CHANGE_MODE.bits())
                    != 0,
                yaw_deg: p[3] as f64,
            },
            MavCmd::MAV_CMD_CONDITION_YAW => {
                Command::ConditionYaw { angle_deg: p[0] as f64, direction: p[2] as f64, relative: p[3] > 0.5 }
            }
            MavCmd::MAV_CMD_DO_GRIPPER => Command::Gripper { release: p[1] < 0.5 },
            other => Command::Unsupported(other),
        }
    }

    /// COMMAND_LONG.
    pub fn from_long(c: &COMMAND_LONG_DATA) -> Command {
        let p = [c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7];
        Command::from_params(c.command, p, None)
    }

    /// COMMAND_INT: x and y are latitude and longitude in 1e-7 degrees (kept exact), z the
    /// altitude in its frame.
    pub fn from_int(c: &COMMAND_INT_DATA) -> Command {
        let p = [c.param1, c.param2, c.param3, c.param4, c.x as f32, c.y as f32, c.z];
        let relative =
            matches!(c.frame, MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT);
        let location = Location {
            lat_deg: c.x as f64 * 1e-7,
            lon_deg: c.y as f64 * 1e-7,
            alt_m: c.z as f64,
            relative_to_home: relative,
        };
        Command::from_params(c.command, p, Some(location))
    }

    /// The MAV_CMD it answers to in COMMAND_ACK.
    pub fn id(&self) -> MavCmd {
        match self {
            Command::Arm { .. } => MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            Command::SetMode(_) => MavCmd::MAV_CMD_DO_SET_MODE,
            Command::Takeoff { .. } => MavCmd::MAV_CMD_NAV_TAKEOFF,
            Command::Land => MavCmd::MAV_CMD_NAV_LAND,
            Command::ReturnToLaunch => MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH,
            Command::MissionStart { .. } => MavCmd::MAV_CMD_MISSION_START,
            Command::ChangeSpeed { .. } => MavCmd::MAV_CMD_DO_CHANGE_SPEED,
            Command::MessageInterval { .. } => MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            Command::RequestMessage { .. } => MavCmd::MAV_CMD_REQUEST_MESSAGE,
            Command::Capabilities => MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
            Command::HomePosition => MavCmd::MAV_CMD_GET_HOME_POSITION,
            Command::Reposition { .. } => MavCmd::MAV_CMD_DO_REPOSITION,
            Command::ConditionYaw { .. } => MavCmd::MAV_CMD_CONDITION_YAW,
            Command::Gripper { .. } => MavCmd::MAV_CMD_DO_GRIPPER,
            Command::Unsupported(c) => *c,
        }
    }
}

impl Autopilot {
    /// Carries out a command from `(sysid, compid)` on `link`; the result goes into its
    /// COMMAND_ACK.
    pub(super) fn command(&mut self, link: LinkId, _sysid: u8, _compid: u8, cmd: &Command) -> MavResult {
        use MavResult::*;
        match *cmd {
            Command::Arm { arm: true, force } => self.arm(force),
            Command::Arm { arm: false, force } => self.disarm(force),
            Command::SetMode(Some(m)) => self.set_mode(m, "GCS"),
            Command::SetMode(None) => MAV_RESULT_UNSUPPORTED,
            Command::Takeoff { alt_m } => self.guided_takeoff(alt_m),
            Command::Land => self.set_mode(CopterMode::Land, "GCS"),
            Command::ReturnToLaunch => self.set_mode(CopterMode::Rtl, "GCS"),
            Command::MissionStart { first } => self.mission_start(first),
            Command::ChangeSpeed { mps } if mps > 0.0 => {
                self.speed_override_mps = Some(mps);
                MAV_RESULT_ACCEPTED
            }
            Command::ChangeSpeed { .. } => MAV_RESULT_DENIED,
            Command::MessageInterval { msgid, interval_us } => {
                if self.links[link].set_interval(msgid, interval_us) {
                    MAV_RESULT_ACCEPTED
                } else {
                    MAV_RESULT_DENIED
                }
            }
            Command::RequestMessage { msgid } => match self.message_by_id(msgid) {
                Some(m) => {
                    self.send(link, &m);
                    MAV_RESULT_ACCEPTED
                }
                None => MAV_RESULT_DENIED,
            },
            Command::Capabilities => {
                let m = self.autopilot_version();
                self.send(link, &m);
                MAV_RESULT_ACCEPTED
            }
            Command::HomePosition => match self.home_msg() {
                Some(m) => {
                    self.send(link, &m);
                    MAV_RESULT_ACCEPTED
                }
                None => MAV_RESULT_FAILED,
            },
            Command::Reposition { to, speed_mps, change_mode, yaw_deg } => {
                self.reposition(&to, speed_mps, change_mode, yaw_deg)
            }
            Command::ConditionYaw { angle_deg, direction, relative } => {
                self.condition_yaw(angle_deg, direction, relative)
            }
            Command::Gripper { release } => self.gripper(release),
            Command::Unsupported(_) => MAV_RESULT_UNSUPPORTED,
        }
    }

    /// MAV_CMD_DO_GRIPPER: a release opens the gripper (ArduPilot's servo gripper, in any
    /// mode, armed or not, as ArduPilot does) and is noted for the vehicle's payload
    /// ([`Autopilot::take_gripper_releases`]); a grab closes it.
    fn gripper(&mut self, release: bool) -> MavResult {
        if release {
            self.gripper_releases.push(self.now);
            self.say(MavSeverity::MAV_SEVERITY_INFO, "Gripper load released");
        } else {
            self.say(MavSeverity::MAV_SEVERITY_INFO, "Gripper load grabbing");
        }
        MavResult::MAV_RESULT_ACCEPTED
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn long(command: MavCmd, p: [f32; 7]) -> Command {
        Command::from_long(&COMMAND_LONG_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
            command,
            target_system: 1,
            target_component: 1,
            confirmation: 0,
        })
    }

    #[test]
    fn parameters_become_typed_commands() {
        assert_eq!(
            long(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [1.0, 21196.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
            Command::Arm { arm: true, force: true }
        );
        assert_eq!(
            long(MavCmd::MAV_CMD_DO_SET_MODE, [1.0, 4.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
            Command::SetMode(Some(CopterMode::Guided))
        );
        assert_eq!(long(MavCmd::MAV_CMD_DO_SET_MODE, [1.0, 99.0, 0.0, 0.0, 0.0, 0.0, 0.0]), Command::SetMode(None));
        assert_eq!(
            long(MavCmd::MAV_CMD_CONDITION_YAW, [90.0, 30.0, -1.0, 1.0, 0.0, 0.0, 0.0]),
            Command::ConditionYaw { angle_deg: 90.0, direction: -1.0, relative: true }
        );
        assert_eq!(long(MavCmd::MAV_CMD_DO_GRIPPER, [1.0; 7]), Command::Gripper { release: false });
        assert_eq!(
            long(MavCmd::MAV_CMD_DO_GRIPPER, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
            Command::Gripper { release: true }
        );
        assert_eq!(
            long(MavCmd::MAV_CMD_DO_FLIGHTTERMINATION, [1.0; 7]),
            Command::Unsupported(MavCmd::MAV_CMD_DO_FLIGHTTERMINATION)
        );
    }

    /// COMMAND_INT keeps its 1e-7 degree coordinates exact (a float would round them by
    /// ~0.3 m) and its frame.
    #[test]
    fn a_reposition_by_command_int_keeps_its_coordinates_and_frame() {
        let c = Command::from_int(&COMMAND_INT_DATA {
            param1: -1.0,
            param2: 1.0,
            param4: f32::NAN,
            x: 414_977_123,
            y: 21_106_789,
            z: 12.5,
            command: MavCmd::MAV_CMD_DO_REPOSITION,
            frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            target_system: 1,
            target_component: 1,
            ..COMMAND_INT_DATA::DEFAULT
        });
        let Command::Reposition { to, change_mode, yaw_deg, .. } = c else { panic!("{c:?}") };
        assert!(change_mode && yaw_deg.is_nan() && to.relative_to_home);
        assert!((to.lat_deg - 41.497_712_3).abs() < 1e-12 && (to.alt_m - 12.5).abs() < 1e-9);
    }
}
