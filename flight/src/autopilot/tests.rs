//! The autopilot's rooms driven with typed requests and read through typed messages: no
//! MAVLink bytes, no physics (an external solution holds the vehicle at rest).

use super::commands::Command;
use super::protocol::Request;
use super::*;
use crate::ekf::EstimatorInput;
use crate::estimator::ExternalNav;
use mavlink::MessageData;
use mavlink::dialects::ardupilotmega::*;
use mavwire::CopterMode;
use msgs::mission::MissionItem;

const GCS: (u8, u8) = (255, 190);

fn at_rest(t: SimTime) -> NavSolution {
    NavSolution {
        position_ok: true,
        gps_fix_type: 3,
        satellites: 12,
        horizontal_accuracy_m: 0.5,
        ..NavSolution::none(t)
    }
}

/// An autopilot with one link, a charged battery and a position, after a few loops.
fn autopilot() -> (Autopilot, LinkId) {
    let cfg = AutopilotConfig {
        origin: Lla::from_deg(41.5, 2.1, 100.0),
        gravity_mps2: 9.8,
        param_overrides: vec![],
        signing_epoch_ts: 0,
    };
    let mut ap = Autopilot::new(cfg, Box::new(ExternalNav::default())).expect("autopilot");
    let link = ap.add_link(crate::LinkConfig { name: "gcs".into(), signing: None, link_id: 0 });
    for k in 1..=10 {
        loop_at(&mut ap, SimTime(k * 2_500_000));
    }
    (ap, link)
}

fn loop_at(ap: &mut Autopilot, t: SimTime) {
    let nav = at_rest(t);
    ap.feed_estimator(EstimatorInput::Solution(&nav));
    ap.update(t, &BatteryReading { voltage_v: 25.0, ..Default::default() });
}

fn cmd(ap: &mut Autopilot, link: LinkId, c: Command) {
    ap.request(link, GCS.0, GCS.1, Request::Command(c), SimTime(30_000_000));
}

fn item(command: u16, alt_m: f32) -> MissionItem {
    MissionItem {
        command,
        frame: msgs::mission::FRAME_GLOBAL_RELATIVE_ALT_INT,
        params: [0.0; 4],
        lat_e7: 0,
        lon_e7: 0,
        alt_m,
        autocontinue: true,
    }
}

#[test]
fn a_mission_uploaded_by_requests_is_stored_and_auto_needs_it() {
    let (mut ap, link) = autopilot();
    ap.request(link, GCS.0, GCS.1, Request::SetMode(Some(CopterMode::Auto)), SimTime(30_000_000));
    assert_eq!(ap.status().mode, CopterMode::Stabilize, "AUTO without a mission is refused");
    let count = MISSION_COUNT_DATA { count: 3, target_system: 1, target_component: 1, ..MISSION_COUNT_DATA::DEFAULT };
    ap.request(link, GCS.0, GCS.1, Request::MissionCount(count), SimTime(30_000_000));
    let items = [
        item(msgs::mission::CMD_NAV_WAYPOINT, 0.0),
        item(msgs::mission::CMD_NAV_TAKEOFF, 5.0),
        item(msgs::mission::CMD_NAV_LAND, 0.0),
    ];
    for (seq, it) in items.into_iter().enumerate() {
        ap.request(link, GCS.0, GCS.1, Request::MissionItem { seq: seq as u16, item: it }, SimTime(30_000_000));
    }
    let st = ap.status();
    assert_eq!((st.mission_count, st.mission_current), (3, 1));
    let Some(MavMessage::MISSION_CURRENT(m)) = ap.message(MISSION_CURRENT_DATA::ID) else { panic!("MISSION_CURRENT") };
    assert_eq!((m.seq, m.total, m.mission_state), (1, 3, MissionState::MISSION_STATE_NOT_STARTED));
}

#[test]
fn arming_sets_home_and_the_heartbeat_says_armed() {
    let (mut ap, link) = autopilot();
    assert!(ap.status().home_in_ned.is_some(), "home once the position is good");
    cmd(&mut ap, link, Command::SetMode(Some(CopterMode::Guided)));
    cmd(&mut ap, link, Command::Arm { arm: true, force: false });
    assert!(ap.status().armed);
    let Some(MavMessage::HEARTBEAT(hb)) = ap.message(HEARTBEAT_DATA::ID) else { panic!("HEARTBEAT") };
    assert_eq!(hb.custom_mode, CopterMode::Guided as u32);
    assert!(hb.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED | MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED));
    cmd(&mut ap, link, Command::Arm { arm: false, force: false });
    assert!(!ap.status().armed, "disarmed on the ground");
    assert_eq!(ap.message(99_999), None, "a message it does not send");
}

#[test]
fn a_gripper_release_is_acknowledged_said_and_noted_once() {
    let (mut ap, link) = autopilot();
    cmd(&mut ap, link, Command::Gripper { release: false });
    assert!(ap.take_gripper_releases().is_empty(), "a grab releases nothing");
    cmd(&mut ap, link, Command::Gripper { release: true });
    assert_eq!(ap.take_gripper_releases().len(), 1);
    assert!(ap.take_gripper_releases().is_empty(), "taken");
    assert!(ap.take_events().iter().any(|e| e.text == "Gripper load released"));
}

#[test]
fn a_parameter_set_by_request_is_range_checked_and_read_back() {
    let (mut ap, link) = autopilot();
    ap.request(link, GCS.0, GCS.1, Request::ParamSet { name: "RTL_ALT".into(), value: 2500.4 }, SimTime(30_000_000));
    assert_eq!(ap.params.get("RTL_ALT"), 2500.0);
    ap.request(link, GCS.0, GCS.1, Request::ParamSet { name: "RTL_ALT".into(), value: 1.0 }, SimTime(30_000_000));
    assert_eq!(ap.params.get("RTL_ALT"), 2500.0, "out of range: refused");
    assert!(ap.take_events().iter().any(|e| e.text.starts_with("Param set failed: RTL_ALT")));
}

#[test]
fn a_mission_item_with_a_nan_altitude_is_refused_and_cancels_the_upload() {
    let (mut ap, link) = autopilot();
    let count = MISSION_COUNT_DATA { count: 3, target_system: 1, target_component: 1, ..MISSION_COUNT_DATA::DEFAULT };
    ap.request(link, GCS.0, GCS.1, Request::MissionCount(count), SimTime(30_000_000));
    ap.request(link, GCS.0, GCS.1, Request::MissionItem { seq: 0, item: item(16, 0.0) }, SimTime(30_000_000));
    let _ = ap.take_outgoing(link);
    let nan = item(msgs::mission::CMD_NAV_TAKEOFF, f32::NAN);
    ap.request(link, GCS.0, GCS.1, Request::MissionItem { seq: 1, item: nan }, SimTime(30_000_000));
    let sent = decoded(ap.take_outgoing(link));
    let ack = sent.iter().find_map(|m| match m {
        MavMessage::MISSION_ACK(a) => Some(a.mavtype),
        _ => None,
    });
    assert_eq!(ack, Some(MavMissionResult::MAV_MISSION_INVALID_PARAM7));
    let texts = statustexts(&sent);
    assert_eq!(texts, ["Refused MISSION_ITEM 1: z (altitude) NaN not in -100000..100000 m"]);
    // The upload is over: the next item is not taken, nothing was stored.
    ap.request(link, GCS.0, GCS.1, Request::MissionItem { seq: 1, item: item(22, 5.0) }, SimTime(30_000_000));
    assert_eq!(ap.status().mission_count, 1, "home only");
    assert_eq!(ap.link_stats(link).expect("stats").refused_values, 1);
}

#[test]
fn refusals_are_said_at_most_once_a_second_but_always_acknowledged() {
    let (mut ap, link) = autopilot();
    let _ = ap.take_outgoing(link);
    for k in 0..10 {
        let t = SimTime(30_000_000 + k * 200_000_000);
        ap.request(link, GCS.0, GCS.1, Request::Command(Command::Takeoff { alt_m: f64::INFINITY }), t);
    }
    let sent = decoded(ap.take_outgoing(link));
    let denied = sent
        .iter()
        .filter(|m| matches!(m, MavMessage::COMMAND_ACK(a) if a.result == MavResult::MAV_RESULT_DENIED))
        .count();
    assert_eq!(denied, 10);
    assert_eq!(statustexts(&sent).len(), 2, "at 0 s and 1 s of the 2 s");
}

#[test]
fn a_long_statustext_goes_out_in_chunks_that_join_back() {
    let text = "Refused MAV_CMD_DO_REPOSITION: altitude inf not in -100000..100000 m";
    let chunks = super::statustext_chunks(MavSeverity::MAV_SEVERITY_WARNING, text, 7);
    let parts: Vec<(u16, u8, String)> = chunks
        .iter()
        .map(|m| match m {
            MavMessage::STATUSTEXT(s) => (s.id, s.chunk_seq, s.text.to_str().expect("utf-8").to_string()),
            _ => panic!("STATUSTEXT"),
        })
        .collect();
    assert_eq!(parts.len(), 2);
    assert!(parts.iter().all(|p| p.0 == 7) && parts[0].1 == 0 && parts[1].1 == 1);
    assert_eq!(parts[0].2.len(), 50);
    assert_eq!(parts.iter().map(|p| p.2.as_str()).collect::<String>(), text);
    let short = super::statustext_chunks(MavSeverity::MAV_SEVERITY_INFO, "Armed", 9);
    assert!(matches!(&short[..], [MavMessage::STATUSTEXT(s)] if s.id == 0));
    // Exactly 100 bytes: two full chunks and an empty one to end it; a multi-byte
    // character is never cut.
    assert_eq!(super::statustext_chunks(MavSeverity::MAV_SEVERITY_INFO, &"x".repeat(100), 1).len(), 3);
    let wide = super::statustext_chunks(MavSeverity::MAV_SEVERITY_INFO, &"é".repeat(30), 1);
    assert!(wide.iter().all(|m| matches!(m, MavMessage::STATUSTEXT(s) if s.text.to_str().is_ok())));
}

/// The frames an autopilot sent, decoded.
fn decoded(frames: Vec<Vec<u8>>) -> Vec<MavMessage> {
    let mut p = mavwire::FrameParser::new();
    frames.iter().for_each(|f| p.push(f));
    std::iter::from_fn(|| p.next_frame()).filter_map(|f| f.decode().ok()).collect()
}

/// The STATUSTEXT texts among `msgs`, chunks joined.
fn statustexts(msgs: &[MavMessage]) -> Vec<String> {
    let mut texts: Vec<(u16, String)> = Vec::new();
    for m in msgs {
        let MavMessage::STATUSTEXT(s) = m else { continue };
        let part = s.text.to_str().expect("utf-8");
        match texts.last_mut() {
            Some((id, text)) if s.id != 0 && *id == s.id && s.chunk_seq > 0 => text.push_str(part),
            _ => texts.push((s.id, part.to_string())),
        }
    }
    texts.into_iter().map(|(_, t)| t).collect()
}

/// Behind the request checks, the controllers hold still on a target that is not a number
/// (a GUIDED position, an AUTO leg) rather than panic or command NaN thrust.
#[test]
fn a_nan_target_that_got_past_the_checks_holds_still() {
    use super::guided::GuidedTarget;
    use super::missions::NavCmd;
    let (mut ap, link) = autopilot();
    cmd(&mut ap, link, Command::SetMode(Some(CopterMode::Guided)));
    cmd(&mut ap, link, Command::Arm { arm: true, force: false });
    cmd(&mut ap, link, Command::Takeoff { alt_m: 5.0 });
    let nan = nalgebra::Vector3::new(f64::NAN, 0.0, -5.0);
    ap.guided = GuidedTarget::Position { p: nan, yaw: None };
    let bat = BatteryReading { voltage_v: 25.0, ..Default::default() };
    for k in 0..400 {
        let t = SimTime(31_000_000_000 + k * 2_500_000);
        ap.feed_estimator(EstimatorInput::Solution(&at_rest(t)));
        let m = ap.update(t, &bat);
        assert!(m.throttle.iter().all(|x| x.is_finite()), "{m:?}");
    }
    ap.mode = CopterMode::Auto;
    ap.nav_cmd = NavCmd::Waypoint { origin: nan, p: nan, hold_s: 0.0, accept_m: 1.0, arrived: None };
    for k in 0..400 {
        let t = SimTime(32_000_000_000 + k * 2_500_000);
        ap.feed_estimator(EstimatorInput::Solution(&at_rest(t)));
        let m = ap.update(t, &bat);
        assert!(m.throttle.iter().all(|x| x.is_finite()), "{m:?}");
    }
}

#[test]
fn a_companion_text_goes_on_to_the_ground_station_and_a_gcs_text_does_not_come_back() {
    let (mut ap, gcs) = autopilot();
    let cpn = ap.add_link(crate::LinkConfig { name: "companion".into(), signing: None, link_id: 1 });
    let text = |s: &str| {
        MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity: MavSeverity::MAV_SEVERITY_NOTICE,
            text: s.into(),
            id: 0,
            chunk_seq: 0,
        })
    };
    let _ = ap.take_outgoing(gcs);
    let _ = ap.take_outgoing(cpn);
    // The copilot (this vehicle's system id, the onboard computer's component) reports.
    let report = mavwire::encode(&text("VICTIM 1 42.047100 3.233100 +-2m"), 0, ap.sysid(), 191, None);
    let accepted = ap.receive(cpn, &report, SimTime(40_000_000));
    assert_eq!(accepted.len(), 1);
    assert_eq!(ap.take_outgoing(gcs), vec![report.clone()], "forwarded unchanged to the GCS");
    assert!(ap.take_outgoing(cpn).iter().all(|f| *f != report), "not echoed back");
    // A ground station's text (another system) is not routed to the companion.
    let chatter = mavwire::encode(&text("hello"), 0, GCS.0, GCS.1, None);
    ap.receive(gcs, &chatter, SimTime(41_000_000));
    assert!(ap.take_outgoing(cpn).iter().all(|f| *f != chatter));
}

/// Parameters of the copilot's component travel through the autopilot: its heartbeat goes
/// on to the GCS (which then knows component 191), a GCS's PARAM_SET to it goes to the
/// companion link and is not applied here, a PARAM_REQUEST_LIST to every component is
/// answered here and passed on, and a GCS heartbeat stays where it came.
#[test]
fn requests_for_the_copilot_component_are_routed_to_it_and_not_handled_here() {
    let (mut ap, gcs) = autopilot();
    let cpn = ap.add_link(crate::LinkConfig { name: "companion".into(), signing: None, link_id: 1 });
    let hb = |t: MavType| {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: t,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    };
    let copilot_hb = mavwire::encode(&hb(MavType::MAV_TYPE_ONBOARD_CONTROLLER), 0, ap.sysid(), 191, None);
    ap.receive(cpn, &copilot_hb, SimTime(40_000_000));
    assert!(ap.take_outgoing(gcs).contains(&copilot_hb), "the copilot's heartbeat reaches the GCS");
    let gcs_hb = mavwire::encode(&hb(MavType::MAV_TYPE_GCS), 0, GCS.0, GCS.1, None);
    ap.receive(gcs, &gcs_hb, SimTime(40_100_000));
    assert!(!ap.take_outgoing(cpn).contains(&gcs_hb), "a GCS broadcast is not forwarded");
    let set = |name: &str, value: f32, comp: u8| {
        MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: value,
            target_system: 1,
            target_component: comp,
            param_id: name.into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        })
    };
    let rtl = ap.params.get("RTL_ALT");
    let to_copilot = mavwire::encode(&set("RTL_ALT", 2500.0, 191), 1, GCS.0, GCS.1, None);
    ap.receive(gcs, &to_copilot, SimTime(40_200_000));
    assert_eq!(ap.take_outgoing(cpn), vec![to_copilot], "forwarded as it came");
    assert_eq!(ap.params.get("RTL_ALT"), rtl, "for component 191: not applied to the autopilot");
    assert!(decoded(ap.take_outgoing(gcs)).iter().all(|m| !matches!(m, MavMessage::PARAM_VALUE(_))));
    let list = MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA { target_system: 1, target_component: 0 });
    let all = mavwire::encode(&list, 2, GCS.0, GCS.1, None);
    ap.receive(gcs, &all, SimTime(40_300_000));
    assert_eq!(ap.take_outgoing(cpn), vec![all], "to every component: the copilot too");
    for k in 0..200 {
        loop_at(&mut ap, SimTime(40_400_000 + k * 2_500_000));
    }
    let values = decoded(ap.take_outgoing(gcs)).iter().filter(|m| matches!(m, MavMessage::PARAM_VALUE(_))).count();
    assert!(values > 10, "and answered here: {values} values");
}
