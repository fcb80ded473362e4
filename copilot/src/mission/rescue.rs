//! The rescue after the scan (thesis 6.1): "Since there was an isolated victim, the operator
//! requested a waypoint (semi-autonomous) and the platform flew towards the victim. The
//! deployment of the lifejacket is a delicate operation since you want to descent to avoid
//! displacement caused by wind". Here the copilot does what the operator did, in GUIDED:
//!
//! 1. **Scanning**: the search mission flies in AUTO until its last line's end is reached.
//!    With `tracking` (the "a scanning mission around the boat, then tracking"; off
//!    by default), **Tracking** follows: the confirmed victims are grouped into clusters
//!    (members within `cluster_m` of another, on their predictions), and the vehicle flies
//!    once at each cluster in GUIDED, nearest first, at the search height, facing it, to
//!    `tracking_short_m` short of where the cluster will be on arrival: the camera (30 deg
//!    below the nose) has it in view from far out until it leaves the image's bottom edge.
//!    A victim seen on one straight line has its drift along the line poorly known: there
//!    an error `b` of the camera's height above the sea throws its points by `b` times
//!    their offset from the camera over the height, which changes at the vehicle's speed
//!    over the height, so it moves them as a drift of `-b v / h` along the line would (one
//!    victim's points on one line cannot tell the two apart; the world tracker's shared
//!    `height_offset` can where other victims were seen from two sides; on the shipwreck,
//!    before the passes and with an offset per track, 0.1-0.13 m/s off in 5 of 8 seeds).
//!    Seen again from elsewhere a minute or two later, the drift is the distance over that
//!    time. A leg that would pass a keep-out zone is skipped (said to the ground station),
//!    and one not done in `tracking_timeout_s` ends.
//! 2. **Choosing**: among the confirmed victims seen in the last `recent_s`, the most
//!    isolated one (farthest from its nearest confirmed neighbour: the one no boat picking
//!    up a cluster reaches soon), or the one seen most ([`TargetChoice`]). None: it says so
//!    and returns. The hot-spot detector cannot tell a person from a warm floating plank
//!    (the thesis: it "does obviously not differentiate whether the blob is a person");
//!    the tracker's `minimum_peak_counts` keeps most such tracks unreported, but a false
//!    track can still be chosen, and so can a true one whose drift was measured over a few
//!    seconds and is wrong: the choice does not weigh how well a prediction is known, and
//!    the most isolated prediction is the likeliest to be a wrong one.
//! 3. **Approach**: to a stand-off point short of the victim's predicted position, along the
//!    line from where the vehicle was (turned 5 deg at a time until the approach, the descent
//!    and the drop keep `clearance_m` from the operator's keep-out zones, for the victim's
//!    next 90 s of drift; a victim that cannot be reached so gives way to the next, and none
//!    sends the vehicle home: [`Rescue::with_keep_out`]), at the search height, facing the
//!    victim: the stand-off
//!    keeps the victim on the camera's optical axis (30 deg below the nose on the Tau2
//!    mount), so the search keeps updating its track as the vehicle closes in. A track the
//!    tracker lost and began again (a new id near the old one's prediction) takes over.
//! 4. **Descend**: down to the drop height along the same line, the stand-off shrinking with
//!    the height (the victim stays on the axis).
//! 5. **Over**: the last few metres blind (a forward camera cannot see below it) onto the
//!    victim's predicted position at the moment the lifejacket will meet the water (its fall
//!    time taken as a vacuum fall from the drop height, `sqrt(2 h / g)`; the vehicle moves
//!    with the victim's drift, and the lifejacket keeps that velocity). When the vehicle has
//!    been within `accept_m` of it, at the drop height, at the victim's speed, for
//!    `settle_s`, or after `over_timeout_s` whatever the error (the drop is then said to be
//!    late), it releases.
//! 6. **Release**: MAV_CMD_DO_GRIPPER (release), until the autopilot acknowledges it.
//! 7. **Watch**: back up to the search height at the stand-off, tracking the victim for
//!    `watch_s` ("the quadrotor remains airborne to provide a real-time tracking"), then
//!    **Returning**: MAV_CMD_NAV_RETURN_TO_LAUNCH. The autopilot's RTL climbs to RTL_ALT
//!    only when lower and flies straight home at that height or the present one, whichever
//!    is higher; where that straight line at the present height passes within
//!    `clearance_m` of a keep-out zone, the rescue first climbs in place, in GUIDED, to
//!    1 m over the highest such zone's top plus `clearance_m` (**Climbing**), then sends
//!    the RTL. Home is where the autopilot armed (the copilot's estimate then); unknown, the
//!    RTL goes at once.
//!
//! Targets go to the autopilot as SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_OFFSET_NED:
//! the offset from where the vehicle is to where it should be, computed in the copilot's own
//! estimate (victims are georeferenced in it). The autopilot adds the offset to its own
//! position, so the two estimates' disagreement (a metre or two between two GNSS-based
//! filters) cancels, as it does in precision landing; the targets are sent twice a second.
//!
//! The operator stays in charge: a mode other than GUIDED after the rescue has had GUIDED (a
//! GCS switching to LOITER or RTL) ends the rescue, and the copilot sends nothing more. Every
//! step is said to the ground station (STATUSTEXT `RESCUE ...`).

use super::keepout::{KeepOut, leg_blocked};
use crate::thermal::{CameraModel, Victim};
use mavwire::CopterMode;
use msgs::geo::{Lla, LocalFrame, haversine_m};
use msgs::{SimDuration, SimTime};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Which confirmed victim to help first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TargetChoice {
    /// The one farthest from its nearest confirmed neighbour (the thesis's isolated victim).
    #[default]
    Isolated,
    /// The one with the most georeferenced points.
    MostSeen,
}

/// The rescue's parameters (`[copilot.rescue]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RescueParams {
    /// Which victim.
    pub target: TargetChoice,
    /// Height above the victims' plane to drop from, m.
    pub drop_height_m: f64,
    /// Horizontal distance from the aim point that counts as over it, m.
    pub accept_m: f64,
    /// How long to be over it before releasing, s.
    pub settle_s: f64,
    /// The longest wait over it before releasing anyway, s.
    pub over_timeout_s: f64,
    /// How long to watch the victim after the drop before returning, s.
    pub watch_s: f64,
    /// Only victims seen within this long before the scan's end are candidates, s (an old
    /// track's prediction is metres off).
    pub recent_s: f64,
    /// On the way, a newer confirmed track this close to the victim's prediction takes over
    /// from its track when that one has not been seen for 5 s (the tracker lost it and began
    /// again), m.
    pub reacquire_m: f64,
    /// How far every leg keeps from the keep-out zones ([`Rescue::with_keep_out`]), m.
    pub clearance_m: f64,
    /// After the scan, a pass at each cluster of confirmed victims before the rescue (see the
    /// module's docs).
    pub tracking: bool,
    /// Victims this close to another (on their predictions) are one cluster, m.
    pub cluster_m: f64,
    /// A tracking pass ends this far short of the cluster's predicted centre, m.
    pub tracking_short_m: f64,
    /// The longest a tracking pass may take, s.
    pub tracking_timeout_s: f64,
}

impl Default for RescueParams {
    fn default() -> RescueParams {
        RescueParams {
            target: TargetChoice::Isolated,
            drop_height_m: 6.0,
            accept_m: 0.7,
            settle_s: 1.0,
            over_timeout_s: 30.0,
            watch_s: 20.0,
            recent_s: 60.0,
            reacquire_m: 10.0,
            clearance_m: 3.0,
            tracking: false,
            cluster_m: 15.0,
            tracking_short_m: 15.0,
            tracking_timeout_s: 60.0,
        }
    }
}

impl RescueParams {
    /// What is wrong with the parameters, if anything.
    pub fn problem(&self) -> Option<String> {
        let checks = [
            ("drop_height_m", self.drop_height_m, 1.0, 100.0),
            ("accept_m", self.accept_m, 0.1, 50.0),
            ("settle_s", self.settle_s, 0.0, 60.0),
            ("over_timeout_s", self.over_timeout_s, 1.0, 600.0),
            ("watch_s", self.watch_s, 0.0, 3600.0),
            ("recent_s", self.recent_s, 1.0, 3600.0),
            ("reacquire_m", self.reacquire_m, 0.0, 100.0),
            ("clearance_m", self.clearance_m, 0.5, 50.0),
            ("cluster_m", self.cluster_m, 0.0, 500.0),
            ("tracking_short_m", self.tracking_short_m, 0.0, 500.0),
            ("tracking_timeout_s", self.tracking_timeout_s, 1.0, 3600.0),
        ];
        checks
            .into_iter()
            .find(|(_, v, lo, hi)| !(lo..=hi).contains(&v))
            .map(|(name, v, lo, hi)| format!("{name} must be {lo}..={hi} (got {v})"))
    }
}

/// Where the rescue stands.
#[derive(Debug, Clone, PartialEq)]
pub enum Phase {
    /// Flying the search mission.
    Scanning,
    /// A pass at the `n`th cluster of confirmed victims (from 0).
    Tracking(usize),
    /// To the stand-off point at the search height.
    Approach,
    /// Down to the drop height.
    Descend,
    /// Onto the aim point.
    Over,
    /// Releasing the lifejacket.
    Release,
    /// Watching the victim after the drop.
    Watch,
    /// Up in place to this height (WGS84 m) before the way home, over the keep-out zones it
    /// passes.
    Climbing(f64),
    /// Returning to launch.
    Returning,
    /// Over (returned, or the operator took over): the reason.
    Ended(String),
}

/// What the rescue wants done.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// Ask for GUIDED.
    Guided,
    /// Fly to the offset from here (north, east, down, m), facing `yaw_rad`.
    Target {
        /// Offset, NED m.
        offset_ned_m: [f64; 3],
        /// Heading, rad.
        yaw_rad: f64,
    },
    /// Release the gripper.
    Release,
    /// Return to launch.
    ReturnToLaunch,
    /// Tell the operator.
    Say(String),
}

/// What the rescue sees at an update.
#[derive(Debug, Clone, Copy)]
pub struct Situation<'a> {
    /// Now.
    pub now: SimTime,
    /// The copilot's latest estimate of the vehicle's position.
    pub position: Lla,
    /// ... and of its velocity, NED m/s.
    pub velocity_ned_mps: [f64; 3],
    /// Every victim track.
    pub victims: &'a [Victim],
    /// The victims' plane, WGS84 height, m.
    pub plane_alt_m: f64,
    /// The autopilot's mode.
    pub mode: Option<CopterMode>,
    /// Mission items the autopilot reported reached.
    pub reached: &'a [u16],
    /// When the autopilot last accepted a gripper command.
    pub gripper_accepted: Option<SimTime>,
    /// Where the vehicle armed (the autopilot's home), when known.
    pub home: Option<Lla>,
}

const TARGET_PERIOD: SimDuration = SimDuration::from_millis(500);
const RETRY: SimDuration = SimDuration::from_millis(1000);
/// GUIDED not given within this long: the rescue gives up.
const GUIDED_WAIT: SimDuration = SimDuration::from_millis(10_000);
const GRAVITY_MPS2: f64 = 9.81;

/// The rescue's state machine.
#[derive(Debug, Clone)]
pub struct Rescue {
    /// Its parameters.
    pub params: RescueParams,
    scan_end_seq: u16,
    search_height_m: f64,
    axis_tan: f64,
    phase: Phase,
    since: SimTime,
    target: Option<u64>,
    /// Unit approach direction, north, east.
    dir: [f64; 2],
    ok_since: Option<SimTime>,
    last_sent: Option<SimTime>,
    last_asked: Option<SimTime>,
    had_guided: bool,
    tries: u32,
    homeward: bool,
    keep_out: Vec<KeepOut>,
    /// The clusters the tracking passes go to (their victims' ids).
    clusters: Vec<Vec<u64>>,
    /// Where the present tracking pass ends.
    pass_goal: Option<Lla>,
}

/// The victim's drift is followed this long ahead when the legs are checked against the
/// keep-out zones (the approach, the descent, the drop and the watch take about a minute).
const CLEAR_AHEAD_S: [f64; 4] = [0.0, 30.0, 60.0, 90.0];

impl Rescue {
    /// A rescue after mission item `scan_end_seq` (the search's last waypoint), flying the
    /// approach `search_height_m` above the victims' plane, for the camera `cam`.
    pub fn new(params: RescueParams, cam: &CameraModel, scan_end_seq: u16, search_height_m: f64) -> Rescue {
        // The optical axis's depression below the nose: the camera z column's down part.
        let axis = cam.body_from_camera.column(2);
        let depression = axis.z.clamp(-1.0, 1.0).asin().max(5f64.to_radians());
        Rescue {
            params,
            scan_end_seq,
            search_height_m,
            axis_tan: depression.tan(),
            phase: Phase::Scanning,
            since: SimTime::ZERO,
            target: None,
            dir: [1.0, 0.0],
            ok_since: None,
            last_sent: None,
            last_asked: None,
            had_guided: false,
            tries: 0,
            homeward: false,
            keep_out: Vec::new(),
            clusters: Vec::new(),
            pass_goal: None,
        }
    }

    /// With keep-out zones: the rescue goes to a victim only along legs that keep
    /// `clearance_m` from them (see [`Rescue::choose`]'s approach).
    pub fn with_keep_out(mut self, zones: Vec<KeepOut>) -> Rescue {
        self.keep_out = zones;
        self
    }

    /// The approach direction (north, east, unit) nearest the straight line from the vehicle
    /// to `v` whose legs keep clear of the keep-out zones: to the stand-off at the search
    /// height, down the camera's axis to the drop height, the last metres onto the victim
    /// (and back, to watch), for where the victim will be over the next minute and a half;
    /// tried every 5 deg either side. `None`: no clear way.
    fn clear_direction(&self, s: &Situation<'_>, v: &Victim) -> Option<[f64; 2]> {
        let here = LocalFrame::new(s.position);
        let p0 = here.ned_from_lla(&predict(v, s.now));
        let d = p0.x.hypot(p0.y);
        let straight = if d > 1.0 { [p0.x / d, p0.y / d] } else { [1.0, 0.0] };
        if self.keep_out.is_empty() {
            return Some(straight);
        }
        let down = |h: f64| s.position.alt_m - (s.plane_alt_m + h);
        let (hs, hd) = (self.search_height_m, self.params.drop_height_m);
        let clear = |dir: [f64; 2]| {
            let dir = Vector3::new(dir[0], dir[1], 0.0);
            CLEAR_AHEAD_S.iter().all(|ahead| {
                let mut p = here.ned_from_lla(&predict(v, s.now + SimDuration::from_secs_f64(*ahead)));
                p.z = 0.0;
                let a = p - dir * self.standoff_m(hs) + Vector3::new(0.0, 0.0, down(hs));
                let b = p - dir * self.standoff_m(hd) + Vector3::new(0.0, 0.0, down(hd));
                let c = p + Vector3::new(0.0, 0.0, down(hd));
                let legs = [(a, b), (b, c)];
                let approach = (*ahead == 0.0).then_some((Vector3::zeros(), a));
                legs.iter()
                    .chain(&approach)
                    .all(|(from, to)| !leg_blocked(&self.keep_out, &here, *from, *to, self.params.clearance_m))
            })
        };
        let base = straight[1].atan2(straight[0]);
        let turned = (1..=36).flat_map(|k| [k, -k]).map(|k| base + f64::from(k) * 5f64.to_radians());
        std::iter::once(straight).chain(turned.map(|t| [t.cos(), t.sin()])).find(|dir| clear(*dir))
    }

    /// Where it stands.
    pub fn phase(&self) -> &Phase {
        &self.phase
    }

    /// Nothing to do at this update: still scanning (the scan's last item not in `reached`)
    /// or ended. The copilot then spares itself the victims' list.
    pub fn idle(&self, reached: &[u16]) -> bool {
        match self.phase {
            Phase::Scanning => !reached.contains(&self.scan_end_seq),
            Phase::Ended(_) => true,
            _ => false,
        }
    }

    /// It has sent the vehicle home (from [`Phase::Returning`] on, whatever comes after):
    /// the search is over. The copilot then stops detecting: the way home crosses the
    /// wreck and ends on its deck, where warm patches of a structure above the victims'
    /// plane georeference metres off and would only add false tracks or drag old ones.
    pub fn homeward(&self) -> bool {
        self.homeward
    }

    /// The victim it is helping.
    pub fn target(&self) -> Option<u64> {
        self.target
    }

    fn set(&mut self, phase: Phase, now: SimTime) {
        self.homeward |= matches!(phase, Phase::Returning | Phase::Climbing(_));
        self.phase = phase;
        self.since = now;
        self.ok_since = None;
        self.tries = 0;
        self.last_asked = None;
    }

    /// How far short of the victim the camera's axis meets the plane from height `h`, m.
    fn standoff_m(&self, h: f64) -> f64 {
        h / self.axis_tan
    }

    /// One step: what to do now.
    pub fn update(&mut self, s: &Situation<'_>) -> Vec<Action> {
        let mut out = Vec::new();
        match self.phase.clone() {
            Phase::Scanning => {
                if s.reached.contains(&self.scan_end_seq) {
                    if self.params.tracking {
                        self.plan_tracking(s, &mut out);
                    } else {
                        self.choose(s, &mut out);
                    }
                }
            }
            Phase::Tracking(n) => self.track(s, n, &mut out),
            Phase::Returning => {
                if s.mode == Some(CopterMode::Rtl) {
                    self.set(Phase::Ended("returned to launch".into()), s.now);
                } else if self.due(s.now) {
                    out.push(Action::ReturnToLaunch);
                }
            }
            Phase::Climbing(alt_m) => self.climb(s, alt_m, &mut out),
            Phase::Ended(_) => {}
            _ => self.fly(s, &mut out),
        }
        out
    }

    /// Sends the vehicle home: the RTL, or first the climb over the keep-out zones the
    /// straight way home passes ([`Rescue::home_climb`]).
    fn head_home(&mut self, s: &Situation<'_>, out: &mut Vec<Action>) {
        match self.home_climb(s) {
            Some(alt_m) => {
                out.push(Action::Say(format!(
                    "RESCUE climbing to {:.0} m first: the way home passes the keep-out zones",
                    alt_m - s.plane_alt_m
                )));
                self.set(Phase::Climbing(alt_m), s.now);
            }
            None => {
                out.push(Action::ReturnToLaunch);
                self.set(Phase::Returning, s.now);
                self.last_asked = Some(s.now);
            }
        }
    }

    /// The height (WGS84 m) to climb to before the RTL: 1 m over `clearance_m` above the
    /// highest top of the zones the straight line home at the present height passes within
    /// `clearance_m` of; `None` when it passes none (or home is unknown).
    fn home_climb(&self, s: &Situation<'_>) -> Option<f64> {
        let home = s.home.filter(|_| !self.keep_out.is_empty())?;
        let here = LocalFrame::new(s.position);
        let mut to = here.ned_from_lla(&home);
        to.z = 0.0;
        let c = self.params.clearance_m;
        self.keep_out
            .iter()
            .filter(|z| leg_blocked(std::slice::from_ref(*z), &here, Vector3::zeros(), to, c))
            .map(|z| z.top_alt_m() + c + 1.0)
            .reduce(f64::max)
            .filter(|alt| *alt > s.position.alt_m)
    }

    /// Climbing in place before the RTL (in GUIDED, asked for when the rescue comes from
    /// the scan's AUTO; [`Rescue::keep_guided`]).
    fn climb(&mut self, s: &Situation<'_>, alt_m: f64, out: &mut Vec<Action>) {
        if !self.keep_guided(s, out) || !self.had_guided {
            return;
        }
        if s.position.alt_m >= alt_m - 0.5 {
            out.push(Action::Say("RESCUE clear of the keep-out zones: returning".into()));
            out.push(Action::ReturnToLaunch);
            self.set(Phase::Returning, s.now);
            self.last_asked = Some(s.now);
        } else {
            self.send_target(s.now, [0.0, 0.0, s.position.alt_m - alt_m], out);
        }
    }

    /// The target `offset_ned_m` from here, facing along the approach, when the last one
    /// sent is [`TARGET_PERIOD`] old.
    fn send_target(&mut self, now: SimTime, offset_ned_m: [f64; 3], out: &mut Vec<Action>) {
        if self.last_sent.is_none_or(|t| now.since(t) >= TARGET_PERIOD) {
            self.last_sent = Some(now);
            out.push(Action::Target { offset_ned_m, yaw_rad: self.dir[1].atan2(self.dir[0]) });
        }
    }

    /// Retries once a second.
    fn due(&mut self, now: SimTime) -> bool {
        let due = self.last_asked.is_none_or(|t| now.since(t) >= RETRY);
        if due {
            self.last_asked = Some(now);
            self.tries += 1;
        }
        due
    }

    /// The tracking passes at the scan's end: the confirmed victims' clusters (single
    /// linkage within `cluster_m` on their predictions now), ordered nearest first from
    /// where the vehicle is, each from where the last one left it.
    fn plan_tracking(&mut self, s: &Situation<'_>, out: &mut Vec<Action>) {
        let here = LocalFrame::new(s.position);
        let confirmed: Vec<(u64, Vector3<f64>)> =
            s.victims.iter().filter(|v| v.confirmed).map(|v| (v.id, here.ned_from_lla(&predict(v, s.now)))).collect();
        let mut cluster_of: Vec<usize> = (0..confirmed.len()).collect();
        for i in 0..confirmed.len() {
            for j in 0..i {
                let d = (confirmed[i].1 - confirmed[j].1).xy().norm();
                let (a, b) = (cluster_of[i], cluster_of[j]);
                if d <= self.params.cluster_m && a != b {
                    cluster_of.iter_mut().filter(|c| **c == a).for_each(|c| *c = b);
                }
            }
        }
        let mut groups: Vec<(Vec<u64>, Vector3<f64>)> = Vec::new();
        for c in 0..confirmed.len() {
            let members: Vec<usize> = (0..confirmed.len()).filter(|&i| cluster_of[i] == c).collect();
            if !members.is_empty() {
                let centre = members.iter().map(|&i| confirmed[i].1).sum::<Vector3<f64>>() / members.len() as f64;
                groups.push((members.iter().map(|&i| confirmed[i].0).collect(), centre));
            }
        }
        let mut at = Vector3::zeros();
        self.clusters.clear();
        while !groups.is_empty() {
            let (k, _) = groups
                .iter()
                .enumerate()
                .map(|(k, g)| (k, (g.1 - at).xy().norm()))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .expect("not empty");
            let (ids, centre) = groups.remove(k);
            at = centre;
            self.clusters.push(ids);
        }
        if !self.clusters.is_empty() {
            let n = self.clusters.len();
            out.push(Action::Say(format!("RESCUE tracking {n} clusters before the rescue")));
        }
        self.start_pass(s, 0, out);
    }

    /// The `n`th tracking pass begins (or, past the last, the choice of whom to help): to
    /// `tracking_short_m` short of where its victims' centre will be when the vehicle gets
    /// there, along the straight line, unless that line passes a keep-out zone.
    fn start_pass(&mut self, s: &Situation<'_>, n: usize, out: &mut Vec<Action>) {
        let Some(ids) = self.clusters.get(n) else {
            self.pass_goal = None;
            self.choose(s, out);
            return;
        };
        let here = LocalFrame::new(s.position);
        let members: Vec<&Victim> = s.victims.iter().filter(|v| ids.contains(&v.id)).collect();
        let centre_at = |t: SimTime| {
            let sum: Vector3<f64> = members.iter().map(|v| here.ned_from_lla(&predict(v, t))).sum();
            let mut c = sum / members.len().max(1) as f64;
            c.z = 0.0;
            c
        };
        // The vehicle's speed: as fast as it flies now, at least 3 m/s.
        let speed = Vector3::from(s.velocity_ned_mps).xy().norm().max(3.0);
        let now = centre_at(s.now);
        let arrival = s.now + SimDuration::from_secs_f64((now.norm() - self.params.tracking_short_m).max(0.0) / speed);
        let centre = centre_at(arrival);
        let d = centre.norm();
        if members.is_empty() || d < 1.0 {
            self.start_pass(s, n + 1, out);
            return;
        }
        let dir = [centre.x / d, centre.y / d];
        let goal = centre - Vector3::new(dir[0], dir[1], 0.0) * self.params.tracking_short_m.min(d);
        if leg_blocked(&self.keep_out, &here, Vector3::zeros(), goal, self.params.clearance_m) {
            let of = self.clusters.len();
            out.push(Action::Say(format!("RESCUE tracking {}/{of} skipped: a keep-out zone", n + 1)));
            self.start_pass(s, n + 1, out);
            return;
        }
        self.dir = dir;
        self.pass_goal = Some(here.lla_from_ned(&goal));
        let list: Vec<String> = ids.iter().map(u64::to_string).collect();
        out.push(Action::Say(format!(
            "RESCUE tracking {}/{} ({d:.0} m): victims {}",
            n + 1,
            self.clusters.len(),
            list.join(", ")
        )));
        self.set(Phase::Tracking(n), s.now);
    }

    /// A tracking pass: GUIDED at the search height to its goal, facing the cluster; the
    /// next pass within 3 m of the goal, or after `tracking_timeout_s`.
    fn track(&mut self, s: &Situation<'_>, n: usize, out: &mut Vec<Action>) {
        if !self.keep_guided(s, out) {
            return;
        }
        let Some(goal) = self.pass_goal else { return self.start_pass(s, n + 1, out) };
        let here = LocalFrame::new(s.position);
        let g = here.ned_from_lla(&goal);
        let height = s.position.alt_m - s.plane_alt_m;
        let done = g.xy().norm() < 3.0 && (height - self.search_height_m).abs() < 2.0;
        if done || s.now.since(self.since).as_secs_f64() >= self.params.tracking_timeout_s {
            if !done {
                out.push(Action::Say(format!("RESCUE tracking {}/{} timed out", n + 1, self.clusters.len())));
            }
            return self.start_pass(s, n + 1, out);
        }
        if self.had_guided {
            self.send_target(s.now, [g.x, g.y, height - self.search_height_m], out);
        }
    }

    /// Picks the victim to help at the scan's end.
    fn choose(&mut self, s: &Situation<'_>, out: &mut Vec<Action>) {
        let recent = SimDuration::from_secs_f64(self.params.recent_s);
        let confirmed: Vec<&Victim> =
            s.victims.iter().filter(|v| v.confirmed && s.now.since(v.time) <= recent).collect();
        let score = |v: &Victim| match self.params.target {
            TargetChoice::MostSeen => f64::from(v.updates),
            TargetChoice::Isolated => confirmed
                .iter()
                .filter(|o| o.id != v.id)
                .map(|o| haversine_m(&predict(o, s.now), &predict(v, s.now)))
                .fold(f64::INFINITY, f64::min),
        };
        let mut ranked = confirmed.clone();
        ranked.sort_by(|a, b| score(b).total_cmp(&score(a)).then(a.id.cmp(&b.id)));
        // The best-placed victim that can be reached clear of the keep-out zones.
        let best = ranked.iter().find_map(|v| self.clear_direction(s, v).map(|dir| (*v, dir)));
        let Some((v, dir)) = best else {
            let why = if confirmed.is_empty() {
                format!("no victim confirmed and seen in the last {:.0} s", self.params.recent_s)
            } else {
                format!("none of {} victims can be reached clear of the keep-out zones", confirmed.len())
            };
            out.push(Action::Say(format!("RESCUE {why}: returning")));
            self.head_home(s, out);
            return;
        };
        self.target = Some(v.id);
        let here = LocalFrame::new(s.position);
        let p = here.ned_from_lla(&predict(v, s.now));
        let d = p.x.hypot(p.y);
        self.dir = dir;
        out.push(Action::Say(format!("RESCUE approaching victim {} ({d:.0} m)", v.id)));
        self.set(Phase::Approach, s.now);
    }

    /// On the way to the victim, a lost track (not seen for 5 s) gives way to a newer
    /// confirmed one near its prediction.
    fn reacquire(&mut self, s: &Situation<'_>, out: &mut Vec<Action>) {
        if !matches!(self.phase, Phase::Approach | Phase::Descend) {
            return;
        }
        let Some(v) = self.target.and_then(|id| s.victims.iter().find(|v| v.id == id)) else { return };
        if s.now.since(v.time) < SimDuration::from_millis(5000) {
            return;
        }
        let at = predict(v, s.now);
        let near = s
            .victims
            .iter()
            .filter(|o| o.confirmed && o.id != v.id && o.time > v.time)
            .map(|o| (o, haversine_m(&predict(o, s.now), &at)))
            .filter(|(_, d)| *d <= self.params.reacquire_m)
            .min_by(|a, b| a.1.total_cmp(&b.1));
        if let Some((o, d)) = near {
            out.push(Action::Say(format!(
                "RESCUE victim {} re-acquired as {} ({d:.1} m from its prediction)",
                v.id, o.id
            )));
            self.target = Some(o.id);
        }
    }

    /// GUIDED's bookkeeping: notes that the autopilot is in it, asks for it (once a second,
    /// for [`GUIDED_WAIT`]), or ends the rescue when the operator switched away from it or
    /// it was refused. False when the rescue ended.
    fn keep_guided(&mut self, s: &Situation<'_>, out: &mut Vec<Action>) -> bool {
        if s.mode == Some(CopterMode::Guided) {
            self.had_guided = true;
        } else if self.had_guided {
            let why = format!("the operator took over ({})", s.mode.map_or("unknown mode", |m| m.name()));
            out.push(Action::Say(format!("RESCUE ended: {why}")));
            self.set(Phase::Ended(why), s.now);
            return false;
        } else if s.now.since(self.since) >= GUIDED_WAIT {
            out.push(Action::Say("RESCUE ended: GUIDED refused".into()));
            self.set(Phase::Ended("GUIDED refused".into()), s.now);
            return false;
        } else if self.last_asked.is_none_or(|t| s.now.since(t) >= RETRY) {
            self.last_asked = Some(s.now);
            out.push(Action::Guided);
        }
        true
    }

    /// The GUIDED phases: the mode, the target, the phase's end.
    fn fly(&mut self, s: &Situation<'_>, out: &mut Vec<Action>) {
        if !self.keep_guided(s, out) {
            return;
        }
        self.reacquire(s, out);
        let Some(v) = self.target.and_then(|id| s.victims.iter().find(|v| v.id == id)) else {
            out.push(Action::Say("RESCUE ended: the victim's track is gone: returning".into()));
            self.head_home(s, out);
            return;
        };
        let here = LocalFrame::new(s.position);
        let height = s.position.alt_m - s.plane_alt_m;
        let vel = Vector3::from(s.velocity_ned_mps);
        let p = &self.params;
        let fall_s = (2.0 * p.drop_height_m / GRAVITY_MPS2).sqrt();
        let (aim_at, standoff, goal_h) = match self.phase {
            Phase::Approach | Phase::Watch => (s.now, self.standoff_m(self.search_height_m), self.search_height_m),
            Phase::Descend => (s.now, self.standoff_m(p.drop_height_m), p.drop_height_m),
            _ => (s.now + SimDuration::from_secs_f64(fall_s), 0.0, p.drop_height_m),
        };
        let victim = here.ned_from_lla(&predict(v, aim_at));
        let goal = [victim.x - self.dir[0] * standoff, victim.y - self.dir[1] * standoff];
        let off = goal[0].hypot(goal[1]);
        let dh = (height - goal_h).abs();
        let rel_speed = (vel.x - v.velocity_ne_mps[0]).hypot(vel.y - v.velocity_ne_mps[1]);
        match self.phase {
            Phase::Approach if off < 3.0 && dh < 2.0 => self.set(Phase::Descend, s.now),
            Phase::Descend if off < 1.5 && dh < 0.7 => self.set(Phase::Over, s.now),
            Phase::Over => {
                let ok = off < p.accept_m && dh < 0.7 && rel_speed < 0.5;
                self.ok_since = if ok { self.ok_since.or(Some(s.now)) } else { None };
                let settled = self.ok_since.is_some_and(|t| s.now.since(t).as_secs_f64() >= p.settle_s);
                let late = s.now.since(self.since).as_secs_f64() >= p.over_timeout_s;
                if settled || late {
                    let how = if settled { String::new() } else { format!(", late: {off:.1} m off") };
                    out.push(Action::Say(format!("RESCUE releasing over victim {} at {height:.1} m{how}", v.id)));
                    self.set(Phase::Release, s.now);
                }
            }
            Phase::Release => {
                if s.gripper_accepted.is_some_and(|t| t >= self.since) {
                    out.push(Action::Say(format!("LIFEJACKET dropped for victim {}", v.id)));
                    self.set(Phase::Watch, s.now);
                } else if self.tries >= 5 && self.last_asked.is_some_and(|t| s.now.since(t) >= RETRY) {
                    out.push(Action::Say("RESCUE the gripper does not answer: returning".into()));
                    self.head_home(s, out);
                    return;
                } else if self.due(s.now) {
                    out.push(Action::Release);
                }
            }
            Phase::Watch if s.now.since(self.since).as_secs_f64() >= p.watch_s => {
                out.push(Action::Say("RESCUE done: returning".into()));
                self.head_home(s, out);
                return;
            }
            _ => {}
        }
        if self.had_guided {
            self.send_target(s.now, [goal[0], goal[1], height - goal_h], out);
        }
    }
}

/// A victim's position predicted to `t` with its drift (never before its last point).
pub fn predict(v: &Victim, t: SimTime) -> Lla {
    let dt = t.since(v.time).as_secs_f64();
    let f = LocalFrame::new(v.position);
    f.lla_from_ned(&Vector3::new(v.velocity_ne_mps[0] * dt, v.velocity_ne_mps[1] * dt, 0.0))
}

#[cfg(test)]
mod tests {
    use super::*;
    use msgs::camera::{Distortion, Pinhole};
    use nalgebra::Vector2;

    fn tau2() -> CameraModel {
        let k = [[523.91, 0.0, 343.36], [0.0, 522.38, 262.27], [0.0, 0.0, 1.0]];
        CameraModel {
            pinhole: Pinhole::from_k(&k, 640, 512),
            distortion: Distortion::default(),
            lever_arm_m: Vector3::zeros(),
            body_from_camera: msgs::camera::body_from_camera(30.0),
        }
    }

    /// A vehicle that goes where it is told (each target reached by the next update) over a
    /// sea at height 0, and one victim 60 m north drifting east at 0.3 m/s.
    struct World {
        frame: LocalFrame,
        p: Vector3<f64>,
        v: Vector3<f64>,
        now: SimTime,
        mode: Option<CopterMode>,
        gripper: Option<SimTime>,
        home: Option<Lla>,
        /// More victims: id, north and east at time 0, drift north and east.
        others: Vec<(u64, [f64; 4])>,
    }

    impl World {
        fn position(&self) -> Lla {
            self.frame.lla_from_ned(&self.p)
        }
        fn victim(&self) -> Victim {
            let t = self.now.as_secs_f64();
            Victim {
                id: 7,
                position: self.frame.lla_from_ned(&Vector3::new(60.0, 0.3 * t, 0.0)),
                velocity_ne_mps: [0.0, 0.3],
                sigma_ne_m: [0.5; 2],
                updates: 10,
                first_seen: SimTime::ZERO,
                time: self.now,
                peak_counts: 5000,
                confirmed: true,
            }
        }
        fn victims(&self) -> Vec<Victim> {
            let t = self.now.as_secs_f64();
            let other = |&(id, [n, e, vn, ve]): &(u64, [f64; 4])| Victim {
                id,
                position: self.frame.lla_from_ned(&Vector3::new(n + vn * t, e + ve * t, 0.0)),
                velocity_ne_mps: [vn, ve],
                ..self.victim()
            };
            std::iter::once(self.victim()).chain(self.others.iter().map(other)).collect()
        }
        /// One update 0.5 s on; the actions.
        fn step(&mut self, r: &mut Rescue) -> Vec<Action> {
            self.now += SimDuration::from_millis(500);
            let victims = self.victims();
            let s = Situation {
                now: self.now,
                position: self.position(),
                velocity_ned_mps: self.v.into(),
                victims: &victims,
                plane_alt_m: self.frame.origin().alt_m,
                mode: self.mode,
                reached: &[1, 2, 3],
                gripper_accepted: self.gripper,
                home: self.home,
            };
            let out = r.update(&s);
            for a in &out {
                match a {
                    Action::Guided => self.mode = Some(CopterMode::Guided),
                    Action::Target { offset_ned_m, .. } => {
                        let d = Vector3::from(*offset_ned_m);
                        self.v = d / 0.5;
                        self.p += d;
                    }
                    Action::Release => self.gripper = Some(self.now),
                    Action::ReturnToLaunch => self.mode = Some(CopterMode::Rtl),
                    Action::Say(_) => {}
                }
            }
            out
        }
    }

    fn world() -> World {
        World {
            frame: LocalFrame::new(Lla::from_deg(42.0, 3.0, 0.0)),
            p: Vector3::new(0.0, 0.0, -22.0),
            v: Vector3::zeros(),
            now: SimTime::ZERO,
            mode: Some(CopterMode::Auto),
            gripper: None,
            home: None,
            others: Vec::new(),
        }
    }

    /// With `tracking`, the scan's end is followed by a pass at each cluster (two victims
    /// 4 m apart 50 m south-east; victim 7 alone 60 m north; victim 3 alone 100 m west),
    /// nearest first from where the last pass ended, each facing its cluster and ending 15 m
    /// short of where its centre is then; the rescue follows, to the most isolated, 3. A pass
    /// through a keep-out zone is skipped, and said so.
    #[test]
    fn tracking_passes_fly_at_each_cluster_nearest_first_before_the_rescue() {
        let mut w = world();
        w.others = vec![(1, [-35.0, 35.0, 0.1, 0.3]), (2, [-38.0, 38.0, 0.1, 0.3]), (3, [0.0, -100.0, 0.0, 0.3])];
        let params = RescueParams { tracking: true, ..RescueParams::default() };
        let mut r = Rescue::new(params, &tau2(), 3, 22.0);
        let mut said = Vec::new();
        let mut closest = [f64::INFINITY; 3];
        for _ in 0..400 {
            let out = w.step(&mut r);
            said.extend(out.iter().filter_map(|a| if let Action::Say(t) = a { Some(t.clone()) } else { None }));
            if let Phase::Tracking(n) = *r.phase() {
                let ids = &r.clusters[n];
                let vs: Vec<Victim> = w.victims().into_iter().filter(|v| ids.contains(&v.id)).collect();
                let centre =
                    vs.iter().map(|v| w.frame.ned_from_lla(&v.position)).sum::<Vector3<f64>>() / vs.len() as f64;
                closest[n] = closest[n].min((centre.xy() - w.p.xy()).norm());
                let facing = (centre.xy() - w.p.xy()).normalize();
                assert!((facing - Vector2::new(r.dir[0], r.dir[1])).norm() < 0.1 || closest[n] < 17.0, "facing it");
                assert!((w.p.z + 22.0).abs() < 1e-3, "at the search height: {:?}", w.p);
            }
            if r.phase() == &Phase::Approach {
                break;
            }
        }
        assert_eq!(r.clusters, vec![vec![1, 2], vec![7], vec![3]], "{said:?}");
        assert!(said[1].starts_with("RESCUE tracking 1/3 (") && said[1].ends_with("m): victims 1, 2"), "{said:?}");
        assert!(said.iter().all(|t| t.len() <= 50), "a STATUSTEXT's 50 bytes: {said:?}");
        for c in closest {
            assert!((c - 15.0).abs() < 3.5, "each pass ends 15 m short of its cluster: {closest:?}");
        }
        assert!(said.last().is_some_and(|t| t.starts_with("RESCUE approaching victim 3")), "{said:?}");

        let mut w = world();
        w.others = vec![(1, [-35.0, 35.0, 0.0, 0.0])];
        let at = |n: f64, e: f64| w.frame.lla_from_ned(&Vector3::new(n, e, 0.0));
        let wall = KeepOut::new(&[at(-20.0, 10.0), at(-10.0, 10.0), at(-10.0, 30.0), at(-20.0, 30.0)], 40.0);
        let mut r = Rescue::new(params, &tau2(), 3, 22.0).with_keep_out(vec![wall]);
        let out = w.step(&mut r);
        let skipped = Action::Say("RESCUE tracking 1/2 skipped: a keep-out zone".into());
        assert!(out.contains(&skipped), "{out:?}");
        assert_eq!(r.phase(), &Phase::Tracking(1), "to victim 7's pass: {out:?}");
    }

    /// After the scan's last item it asks for GUIDED, stands off on the camera's axis, goes
    /// down, releases over the aim point (where the victim will be when the lifejacket
    /// meets the water), watches, and returns.
    #[test]
    fn the_rescue_flies_to_the_victim_drops_over_it_and_returns() {
        let mut w = world();
        let mut r = Rescue::new(RescueParams::default(), &tau2(), 3, 22.0);
        let first = w.step(&mut r);
        assert!(matches!(&first[0], Action::Say(t) if t.starts_with("RESCUE approaching victim 7")), "{first:?}");
        assert_eq!(r.phase(), &Phase::Approach);
        assert_eq!(w.step(&mut r), [Action::Guided], "GUIDED first, no target before it");
        let Action::Target { offset_ned_m, yaw_rad } = w.step(&mut r)[0] else { panic!("a target") };
        let standoff = 22.0 / 30f64.to_radians().tan();
        assert!((offset_ned_m[0] - (60.0 - standoff)).abs() < 0.5 && offset_ned_m[2].abs() < 1e-6, "{offset_ned_m:?}");
        assert!(yaw_rad.abs() < 0.01, "facing north, along the approach");
        let mut released = None;
        for _ in 0..200 {
            assert!(!r.homeward(), "searching until it sends the vehicle home");
            let out = w.step(&mut r);
            if out.contains(&Action::Release) {
                released = Some((w.p, w.now, w.victim()));
            }
            if out.contains(&Action::ReturnToLaunch) {
                break;
            }
        }
        assert!(r.homeward(), "the search ends with the return");
        let (p, at, v) = released.expect("released");
        let fall = SimDuration::from_secs_f64((2.0 * 6.0 / 9.81_f64).sqrt());
        let aim = w.frame.ned_from_lla(&predict(&v, at + fall));
        assert!((p.xy() - aim.xy()).norm() < 0.7 && (p.z + 6.0).abs() < 0.7, "{p:?} against {aim:?}");
        assert!(at.as_secs_f64() < 40.0, "released at {at:?}");
        w.step(&mut r);
        assert_eq!(r.phase(), &Phase::Ended("returned to launch".into()));
        assert!(r.homeward(), "and stays ended once home");
        assert!(w.step(&mut r).is_empty(), "nothing more once ended");
    }

    /// A structure 15 m tall stands where the straight approach would descend (40-55 m
    /// north, across the approach line): the rescue turns its approach until every leg keeps
    /// its clearance, flies it without coming near the structure, and still drops over the
    /// victim. A victim inside a zone cannot be reached: it says so and goes home.
    #[test]
    fn the_rescue_keeps_clear_of_the_keep_out_zones() {
        let mut w = world();
        let at = |n: f64, e: f64| w.frame.lla_from_ned(&Vector3::new(n, e, 0.0));
        let tower = KeepOut::new(&[at(40.0, -4.0), at(55.0, -4.0), at(55.0, 4.0), at(40.0, 4.0)], 15.0);
        let mut r = Rescue::new(RescueParams::default(), &tau2(), 3, 22.0).with_keep_out(vec![tower.clone()]);
        w.step(&mut r);
        assert!((r.dir[0] - 1.0).abs() > 0.05, "not straight north: {:?}", r.dir);
        let mut released = None;
        for _ in 0..200 {
            let out = w.step(&mut r);
            assert!(!tower.near(&w.position(), 2.5), "at {:?}, in phase {:?}", w.p, r.phase());
            if out.contains(&Action::Release) {
                released = Some((w.p, w.now, w.victim()));
            }
            if out.contains(&Action::ReturnToLaunch) {
                break;
            }
        }
        let (p, at_t, v) = released.expect("released");
        let fall = SimDuration::from_secs_f64((2.0 * 6.0 / 9.81_f64).sqrt());
        let aim = w.frame.ned_from_lla(&predict(&v, at_t + fall));
        assert!((p.xy() - aim.xy()).norm() < 0.7, "{p:?} against {aim:?}");

        let mut w = world();
        let around = |n: f64, e: f64| w.frame.lla_from_ned(&Vector3::new(n, e, 0.0));
        let wall =
            KeepOut::new(&[around(55.0, -80.0), around(70.0, -80.0), around(70.0, 80.0), around(55.0, 80.0)], 30.0);
        let mut r = Rescue::new(RescueParams::default(), &tau2(), 3, 22.0).with_keep_out(vec![wall]);
        let out = w.step(&mut r);
        assert!(matches!(&out[0], Action::Say(t) if t.contains("none of 1 victims can be reached")), "{out:?}");
        assert_eq!(r.phase(), &Phase::Returning);
    }

    /// Home lies 60 m south past a 30 m structure that the way back from the victim at the
    /// search height would cross: after the watch the rescue climbs in place (GUIDED) to
    /// over the structure's top plus its clearance, and only then sends the RTL; the
    /// detector is off from the climb on. With no zone on the way it returns at once.
    #[test]
    fn the_way_home_climbs_over_the_keep_out_zones_it_passes() {
        let mut w = world();
        w.home = Some(w.frame.lla_from_ned(&Vector3::new(-60.0, 0.0, 0.0)));
        let at = |n: f64, e: f64| w.frame.lla_from_ned(&Vector3::new(n, e, 0.0));
        let tower = KeepOut::new(&[at(-30.0, -10.0), at(-20.0, -10.0), at(-20.0, 10.0), at(-30.0, 10.0)], 30.0);
        let mut r = Rescue::new(RescueParams::default(), &tau2(), 3, 22.0).with_keep_out(vec![tower]);
        let mut climbed = None;
        let mut rtl_at = None;
        for _ in 0..300 {
            let out = w.step(&mut r);
            if out.iter().any(|a| matches!(a, Action::Say(t) if t.starts_with("RESCUE climbing to 34 m first"))) {
                climbed = Some(w.now);
                assert!(r.homeward() && matches!(r.phase(), Phase::Climbing(_)), "{:?}", r.phase());
            }
            if out.contains(&Action::ReturnToLaunch) {
                rtl_at = Some(-w.p.z);
                break;
            }
        }
        assert!(climbed.is_some(), "it climbed first");
        let h = rtl_at.expect("returned");
        assert!(h >= 33.5, "the RTL sent at {h:.1} m, not over the structure's 30 m and 3 m clearance");
        // The same flight with home north of the victim: nothing on the way, no climb.
        let mut w = world();
        w.home = Some(w.frame.lla_from_ned(&Vector3::new(100.0, 0.0, 0.0)));
        let at = |n: f64, e: f64| w.frame.lla_from_ned(&Vector3::new(n, e, 0.0));
        let tower = KeepOut::new(&[at(-30.0, -10.0), at(-20.0, -10.0), at(-20.0, 10.0), at(-30.0, 10.0)], 30.0);
        let mut r = Rescue::new(RescueParams::default(), &tau2(), 3, 22.0).with_keep_out(vec![tower]);
        for _ in 0..300 {
            let out = w.step(&mut r);
            assert!(!matches!(r.phase(), Phase::Climbing(_)), "no climb with nothing on the way");
            if out.contains(&Action::ReturnToLaunch) {
                assert!(-w.p.z < 25.0, "returned from the search height");
                return;
            }
        }
        panic!("never returned");
    }

    /// The operator switching away from GUIDED ends the rescue; with no victim confirmed it
    /// goes home at once.
    #[test]
    fn the_operator_takes_over_and_no_victim_means_home() {
        let mut w = world();
        let mut r = Rescue::new(RescueParams::default(), &tau2(), 3, 22.0);
        for _ in 0..4 {
            w.step(&mut r);
        }
        w.mode = Some(CopterMode::Loiter);
        let out = w.step(&mut r);
        assert!(matches!(&out[..], [Action::Say(t)] if t.contains("operator took over (LOITER)")), "{out:?}");
        assert!(w.step(&mut r).is_empty());
        assert!(r.idle(&[3]), "ended: idle");
        let mut none = Rescue::new(RescueParams::default(), &tau2(), 3, 22.0);
        assert!(none.idle(&[1, 2]) && !none.idle(&[1, 2, 3]), "idle until the scan's last item");
        let s = Situation {
            now: w.now,
            position: w.position(),
            velocity_ned_mps: [0.0; 3],
            victims: &[],
            plane_alt_m: 0.0,
            mode: Some(CopterMode::Auto),
            reached: &[3],
            gripper_accepted: None,
            home: None,
        };
        let out = none.update(&s);
        assert_eq!(out.last(), Some(&Action::ReturnToLaunch));
        assert_eq!(none.phase(), &Phase::Returning);
    }
}
