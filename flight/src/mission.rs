//! Mission storage and the upload side of the mission protocol. Item 0 is home, as in
//! ArduPilot: uploads carry a placeholder at seq 0 and downloads return the current home.

use msgs::SimTime;
use msgs::mission::{self, MissionItem};

/// Commands this autopilot can fly.
pub fn supported(cmd: u16) -> bool {
    matches!(
        cmd,
        mission::CMD_NAV_WAYPOINT
            | mission::CMD_NAV_LOITER_TIME
            | mission::CMD_NAV_RETURN_TO_LAUNCH
            | mission::CMD_NAV_LAND
            | mission::CMD_NAV_TAKEOFF
            | mission::CMD_DO_CHANGE_SPEED
    )
}

/// Frames accepted for positions.
pub fn supported_frame(frame: u8) -> bool {
    matches!(
        frame,
        mission::FRAME_GLOBAL
            | mission::FRAME_MISSION
            | mission::FRAME_GLOBAL_RELATIVE_ALT
            | mission::FRAME_GLOBAL_INT
            | mission::FRAME_GLOBAL_RELATIVE_ALT_INT
    )
}

/// An upload in progress.
#[derive(Debug, Clone)]
pub struct Upload {
    /// Link it arrives on.
    pub link: usize,
    /// Partner system and component.
    pub partner: (u8, u8),
    /// Items announced.
    pub count: u16,
    /// Items received so far.
    pub items: Vec<MissionItem>,
    /// When the last request was sent.
    pub last_request: SimTime,
    /// Requests re-sent for the current item.
    pub retries: u32,
}

/// The stored mission (items 1.. ; home is item 0 and lives in the autopilot).
#[derive(Debug, Clone, Default)]
pub struct Mission {
    /// Items after home.
    pub items: Vec<MissionItem>,
}

impl Mission {
    /// Count including the home item.
    pub fn count_with_home(&self) -> u16 {
        (self.items.len() + 1) as u16
    }
    /// Item by wire seq (1-based); seq 0 is home.
    pub fn get(&self, seq: u16) -> Option<&MissionItem> {
        if seq == 0 { None } else { self.items.get(seq as usize - 1) }
    }
}
