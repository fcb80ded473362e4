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
//!   IMU, barometer, magnetometer, GNSS receiver and down laser: strapdown mechanization, the
//!   error-state Kalman filter with loosely or tightly coupled GNSS, the sensor status
//!   table and its monitors.
//!
//! Data flow: the runner (or a replay, or a vehicle's drivers) calls `feed` with the
//! deliveries of the sensors wired to the onboard computer (`[copilot] sensors` in a
//! scenario), `receive` with the bytes off the companion link, and `update` at the
//! copilot's rate; it takes `take_outgoing`, `take_events`, and `take_estimates` (the
//! navigation estimate after each update, with the sensor status table once a second).
//! - [`thermal`] (when configured): the victim search of thesis 5.1 on the wired thermal
//!   camera's frames, georeferenced with the navigation estimate nearest the frame's time
//!   (a frame waits for the next update, so that the estimate at its time exists) onto the
//!   plane its parameters set (by default the take-off point's: its barometric height in
//!   the last estimate before the autopilot armed, less the barometer offset the filter
//!   estimates now, so that heights above it are the barometric climb since take-off, the
//!   thesis's relative altitude, and do not move with the metres GNSS drags the estimate's
//!   heights by; without a barometer, the take-off estimate's height); its
//!   frames' results and the victims' tracks come out as [`Output::Thermal`], and a text
//!   event when a victim is confirmed, also sent to the autopilot as a STATUSTEXT
//!   (`VICTIM id lat lon +-Nm`, severity NOTICE) that it forwards to the ground stations.
//!
//! - [`params`]: the victim search's (and the rescue's) parameters as MAVLink parameters
//!   of the copilot's component (191), listed, read and set by a ground station through the
//!   autopilot, like the thesis's dynamic_reconfigure.
//! - [`mission`]: the search pattern the scenario (or a ground station) flies, planned from
//!   the thermal camera's footprint, and (when configured) the rescue after it: GUIDED to the
//!   isolated victim, a lifejacket dropped over its predicted position, tracking, home
//!   ([`Copilot::with_rescue`]).
//!
//! - [`mapping`] (when configured): the aerial mapping of thesis chapter 4 on the wired
//!   mapping camera's images, each geotagged with the navigation estimate at its exposure
//!   (interpolated between the estimates around it; an image waits for the update after
//!   its time) and matched with the earlier ones as it comes. At the end of each leg (a
//!   turn after a straight run of images) it makes a map of the images so far, coarser than
//!   the final one ([`Output::Map`]): the thesis maps after landing, a rescue team wants the
//!   first part while the drone still flies. [`Copilot::mapper`] gives the mapper, whose
//!   `build` makes the final map (the runner does at the end of a run). With a thermal map
//!   ([`Copilot::with_thermal_map`], [`mapping::thermal`]) a second mapper takes the
//!   wired thermal camera's frames (kept for the forward overlap, greyed through one fixed
//!   window); [`Copilot::thermal_mapper`] gives it. An image or frame whose size is not
//!   its camera calibration's is dropped (a mapping image with an event).
//!
//! SLAM plugs in here with a later issue.
//!
//! It depends only on `msgs` (never on `sim`, `sensors_sim`, `flight` or `scenarios`): its
//! components are fed bytes, messages and timestamps and cannot tell a simulator from a
//! real vehicle.

pub mod inputs;
pub mod link;
pub mod mapping;
pub mod mission;
pub mod nav;
pub mod params;
pub mod thermal;

pub use inputs::{InputStatus, SensorInputs};
pub use link::{CompanionLink, CompanionMode, LinkState};
pub use nav::{NavConfig, Navigator};

use msgs::nav::{NavEstimate, SensorStatusTable};
use msgs::sensors::{Delivery, SensorMessage, ThermalFrame};
use msgs::{SimDuration, SimTime};
use std::collections::VecDeque;
use thermal::{FrameResult, Pose, Victim, VictimSearch};

/// How much pose history the victim search keeps for late frames.
const POSE_HISTORY: SimDuration = SimDuration(2_000_000_000);
/// A frame whose nearest estimate is farther than this in time is not georeferenced.
const POSE_GAP: SimDuration = SimDuration(100_000_000);

/// How often the status table is published.
const STATUS_PERIOD: SimDuration = SimDuration(1_000_000_000);

/// What the copilot publishes besides MAVLink and text.
#[derive(Debug, Clone, PartialEq)]
pub enum Output {
    /// The navigation estimate after an update.
    Estimate(Box<NavEstimate>),
    /// The sensor status table.
    Status(SensorStatusTable),
    /// One thermal frame's victim search, and the victims' tracks after it.
    Thermal(Box<ThermalOutput>),
    /// An in-flight map of the images so far, made at the end of a leg.
    Map(Box<MapOutput>),
}

/// An in-flight map ([`mapping::MapParams::in_flight`]).
#[derive(Debug, Clone, PartialEq)]
pub struct MapOutput {
    /// When it was made (the update after the leg's end: the time it takes to make is not
    /// simulated; `sartwin bench --map` measures it).
    pub time: SimTime,
    /// The map.
    pub map: mapping::Map,
}

/// What the victim search gave for one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct ThermalOutput {
    /// The frame's result (normalized image, blobs, image tracks, georeferenced points).
    pub result: FrameResult,
    /// Every victim track after it.
    pub victims: Vec<Victim>,
    /// The plane it georeferenced onto, WGS84 height, m.
    pub plane_alt_m: f64,
    /// The frame's width, px.
    pub width: u32,
    /// The frame's height, px.
    pub height: u32,
}

/// The victim search and what it needs between frames.
struct Search {
    search: VictimSearch,
    frames: Vec<ThermalFrame>,
    plane_alt_m: Option<f64>,
    confirmed: std::collections::BTreeSet<u64>,
}

/// The aerial mapping and the images waiting for their geotags.
struct Mapping {
    params: mapping::MapParams,
    camera: mapping::Camera,
    /// Made at the first geotagged image (its plane is the take-off point's).
    mapper: Option<mapping::Mapper>,
    pending: VecDeque<msgs::sensors::CameraImage>,
}

/// The thermal map ([`mapping::thermal`]) and the frames waiting for their geotags.
struct ThermalMapping {
    params: mapping::ThermalMapParams,
    camera: mapping::Camera,
    mapper: Option<mapping::Mapper>,
    pending: VecDeque<ThermalFrame>,
    /// The map's and the features' grey windows, from the first kept frame.
    windows: Option<((u16, u16), (u16, u16))>,
    /// The last kept frame's position.
    last: Option<msgs::geo::Lla>,
}

/// The bytes an RGB image of its size has.
fn image_len(i: &msgs::sensors::CameraImage) -> usize {
    i.width as usize * i.height as usize * 3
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
    search: Option<Search>,
    mapping: Option<Mapping>,
    thermal_map: Option<ThermalMapping>,
    /// The navigation estimates of the last [`POSE_HISTORY`] (with the search or mapping).
    poses: VecDeque<Pose>,
    /// The take-off point's estimated height: the last estimate before the autopilot armed.
    takeoff_alt_m: Option<f64>,
    /// The take-off point's barometric height (the estimate's height plus its barometer
    /// offset), from the same estimate.
    takeoff_baro_m: Option<f64>,
    rescue: Option<mission::Rescue>,
    /// The navigation filter's latest position and velocity (for the rescue).
    last_fix: Option<(msgs::geo::Lla, [f64; 3])>,
    /// Where the vehicle armed, in the same estimate (the autopilot's home: the rescue's
    /// way home keeps clear of the keep-out zones).
    home: Option<msgs::geo::Lla>,
    events: Vec<(SimTime, String)>,
}

impl Copilot {
    /// A copilot around its link to the autopilot.
    pub fn new(link: CompanionLink) -> Copilot {
        Copilot {
            link,
            nav: None,
            inputs: SensorInputs::default(),
            outputs: Vec::new(),
            next_status: SimTime::ZERO,
            search: None,
            mapping: None,
            thermal_map: None,
            poses: VecDeque::new(),
            takeoff_alt_m: None,
            takeoff_baro_m: None,
            rescue: None,
            last_fix: None,
            home: None,
            events: Vec::new(),
        }
    }

    /// With the rescue after the search mission's scan (it needs the victim search and the
    /// navigation filter: without them it never leaves [`mission::Phase::Scanning`]).
    pub fn with_rescue(mut self, rescue: mission::Rescue) -> Copilot {
        self.rescue = Some(rescue);
        self
    }

    /// The rescue, when configured.
    pub fn rescue(&self) -> Option<&mission::Rescue> {
        self.rescue.as_ref()
    }

    /// With the victim search (it needs the navigation filter for its poses).
    pub fn with_search(mut self, search: VictimSearch) -> Copilot {
        let plane_alt_m = search.params.georef.plane_alt_m;
        self.search = Some(Search { search, frames: Vec::new(), plane_alt_m, confirmed: Default::default() });
        self
    }

    /// With the aerial mapping of the wired mapping camera's images (it needs the navigation
    /// filter for their geotags).
    pub fn with_mapping(mut self, camera: mapping::Camera, params: mapping::MapParams) -> Copilot {
        self.mapping = Some(Mapping { params, camera, mapper: None, pending: VecDeque::new() });
        self
    }

    /// The mapper, once it has an image.
    pub fn mapper(&self) -> Option<&mapping::Mapper> {
        self.mapping.as_ref().and_then(|m| m.mapper.as_ref())
    }

    /// With a thermal map of the wired thermal camera's frames (it needs the navigation
    /// filter for their geotags).
    pub fn with_thermal_map(mut self, camera: mapping::Camera, params: mapping::ThermalMapParams) -> Copilot {
        let mut params = params;
        params.mapping.in_flight = false;
        self.thermal_map =
            Some(ThermalMapping { params, camera, mapper: None, pending: VecDeque::new(), windows: None, last: None });
        self
    }

    /// The thermal map's mapper, once it has a frame.
    pub fn thermal_mapper(&self) -> Option<&mapping::Mapper> {
        self.thermal_map.as_ref().and_then(|m| m.mapper.as_ref())
    }

    /// The victim search, when configured.
    pub fn search(&self) -> Option<&VictimSearch> {
        self.search.as_ref().map(|s| &s.search)
    }

    /// The victim search, when configured (its parameters can be changed in flight).
    pub fn search_mut(&mut self) -> Option<&mut VictimSearch> {
        self.search.as_mut().map(|s| &mut s.search)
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
        match (&d.message, self.search.as_mut(), self.mapping.as_mut()) {
            (SensorMessage::Thermal(f), s, _) => {
                if let Some(s) = s {
                    s.frames.push((**f).clone());
                }
                if let Some(t) = self.thermal_map.as_mut() {
                    t.pending.push_back((**f).clone());
                }
            }
            (SensorMessage::Image(i), _, Some(m)) => m.pending.push_back((**i).clone()),
            _ => {}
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
                if !self.link.progress.autopilot_armed || self.takeoff_alt_m.is_none() {
                    self.takeoff_alt_m = Some(e.alt_m);
                    self.takeoff_baro_m = Some(e.alt_m + e.baro_bias_m);
                    self.home = Some(msgs::geo::Lla::from_deg(e.lat_deg, e.lon_deg, e.alt_m));
                }
                if let Some(s) = self.search.as_mut() {
                    let g = s.search.params.georef;
                    // The take-off point in the estimate's heights now: its barometric height
                    // less the barometer's offset as estimated now, so that the height above
                    // the plane is the barometric climb since take-off (ArduPilot's relative
                    // altitude) even when GNSS drags the estimate's heights by metres.
                    let takeoff = self.takeoff_baro_m.map(|b| b - e.baro_bias_m);
                    s.plane_alt_m = g.plane_alt_m.or(takeoff.map(|t| t - g.plane_below_takeoff_m));
                }
                if self.search.is_some() || self.mapping.is_some() || self.thermal_map.is_some() {
                    self.poses.push_back(Pose::from(&e));
                    while self.poses.front().is_some_and(|p| now.since(p.time) > POSE_HISTORY) {
                        self.poses.pop_front();
                    }
                }
                self.last_fix = Some((msgs::geo::Lla::from_deg(e.lat_deg, e.lon_deg, e.alt_m), e.v_ned_mps));
                self.outputs.push(Output::Estimate(Box::new(e)));
            }
            if now >= self.next_status {
                self.outputs.push(Output::Status(n.status_table(now)));
                self.next_status = now + STATUS_PERIOD;
            }
        }
        self.search_frames();
        self.map_images(now);
        self.thermal_map_frames();
        self.rescue_step(now);
        self.answer_params(now);
    }

    /// Answers the ground stations' parameter requests to this component (the victim
    /// search's parameters, [`params`]): a list, a read, a set (applied when valid, refused
    /// with a STATUSTEXT otherwise; the value in force comes back either way). Without the
    /// victim search the component has no parameters and stays silent.
    fn answer_params(&mut self, now: SimTime) {
        let requests = self.link.take_param_requests();
        let Some(s) = self.search.as_mut() else { return };
        let table = params::table(self.rescue.is_some());
        let count = table.len() as u16;
        let mut tuning = params::Tuning {
            search: s.search.params,
            rescue: self.rescue.as_ref().map(|r| r.params).unwrap_or_default(),
        };
        let by_name = |name: &str| table.iter().position(|d| d.name == name);
        for r in requests {
            let index = match r {
                link::ParamRequest::List => {
                    for (i, d) in table.iter().enumerate() {
                        self.link.send_param_value(d.name, (d.get)(&tuning), i as u16, count);
                    }
                    continue;
                }
                link::ParamRequest::ReadIndex(i) => Some(usize::from(i)).filter(|&i| i < table.len()),
                link::ParamRequest::ReadName(name) => by_name(&name),
                link::ParamRequest::Set { name, value } => {
                    let i = by_name(&name);
                    if let Some(i) = i {
                        match params::set(&mut tuning, table[i], f64::from(value)) {
                            Ok(()) => self.events.push((now, format!("copilot: param {name} = {value}"))),
                            Err(why) => {
                                let warn = mavlink::dialects::ardupilotmega::MavSeverity::MAV_SEVERITY_WARNING;
                                self.link.report(warn, &format!("Param set failed: {why}"));
                                self.events.push((now, format!("copilot: param set refused: {why}")));
                            }
                        }
                    }
                    i
                }
            };
            if let Some(i) = index {
                self.link.send_param_value(table[i].name, (table[i].get)(&tuning), i as u16, count);
            }
        }
        s.search.params = tuning.search;
        if let Some(r) = self.rescue.as_mut() {
            r.params = tuning.rescue;
        }
    }

    /// The rescue's step: its actions become MAVLink to the autopilot and texts for the
    /// operator.
    fn rescue_step(&mut self, now: SimTime) {
        let (Some(r), Some(s), Some((position, velocity_ned_mps))) =
            (self.rescue.as_mut(), &self.search, self.last_fix)
        else {
            return;
        };
        let p = &self.link.progress;
        let Some(plane_alt_m) = s.plane_alt_m.filter(|_| !r.idle(&p.reached)) else { return };
        let victims = s.search.victims();
        let situation = mission::Situation {
            now,
            position,
            velocity_ned_mps,
            victims: &victims,
            plane_alt_m,
            mode: p.autopilot_mode,
            reached: &p.reached,
            gripper_accepted: p.gripper_accepted,
            home: self.home,
        };
        for a in r.update(&situation) {
            match a {
                mission::Action::Guided => self.link.request_guided(),
                mission::Action::Target { offset_ned_m, yaw_rad } => self.link.target_offset(offset_ned_m, yaw_rad),
                mission::Action::Release => self.link.release_gripper(),
                mission::Action::ReturnToLaunch => self.link.return_to_launch(),
                mission::Action::Say(text) => {
                    self.link.report(mavlink::dialects::ardupilotmega::MavSeverity::MAV_SEVERITY_NOTICE, &text);
                    self.events.push((now, format!("copilot: {text}")));
                }
            }
        }
    }

    /// Runs the victim search on the frames that arrived, each with the estimate nearest its
    /// time (none within 0.1 s, or the rescue on its way home: the detector stays off for
    /// it, the frames are still normalized and shown).
    fn search_frames(&mut self) {
        let Some(s) = self.search.as_mut() else { return };
        let searching = self.rescue.as_ref().is_none_or(|r| !r.homeward());
        for frame in std::mem::take(&mut s.frames) {
            let pose = self
                .poses
                .iter()
                .min_by_key(|p| p.time.0.abs_diff(frame.time.0))
                .filter(|p| searching && p.time.0.abs_diff(frame.time.0) <= POSE_GAP.0);
            let Some(plane_alt_m) = s.plane_alt_m else { continue };
            let Some(result) = s.search.process(&frame, pose, plane_alt_m) else { continue };
            let victims = s.search.victims();
            for v in victims.iter().filter(|v| v.confirmed) {
                if s.confirmed.insert(v.id) {
                    let text = format!(
                        "victim {} confirmed at {:.7}, {:.7} (+/- {:.1} m)",
                        v.id,
                        v.position.lat_deg(),
                        v.position.lon_deg(),
                        v.sigma_ne_m[0].hypot(v.sigma_ne_m[1])
                    );
                    self.events.push((frame.time, text));
                    // To the operator: a stock GCS shows STATUSTEXT (the autopilot forwards it).
                    let short = format!(
                        "VICTIM {} {:.6} {:.6} +-{:.0}m",
                        v.id,
                        v.position.lat_deg(),
                        v.position.lon_deg(),
                        v.sigma_ne_m[0].hypot(v.sigma_ne_m[1]).ceil()
                    );
                    self.link.report(mavlink::dialects::ardupilotmega::MavSeverity::MAV_SEVERITY_NOTICE, &short);
                }
            }
            let (width, height) = (frame.width, frame.height);
            self.outputs.push(Output::Thermal(Box::new(ThermalOutput { result, victims, plane_alt_m, width, height })));
        }
    }

    /// Geotags the images whose exposure the pose history now brackets (interpolated, as
    /// [`mapping::geotag`]) and adds them to the mapper; an image with no estimate within
    /// 0.1 s is dropped (it cannot be geotagged). An image that ends a leg makes an in-flight
    /// map of the images so far ([`Output::Map`]; one that cannot be made is an event).
    fn map_images(&mut self, now: SimTime) {
        let Some(m) = self.mapping.as_mut() else { return };
        let Some(latest) = self.poses.back().map(|p| p.time) else { return };
        while m.pending.front().is_some_and(|i| i.time <= latest) {
            let Some(image) = m.pending.pop_front() else { break };
            let Some(pose) = mapping::geotag(self.poses.make_contiguous(), image.time) else { continue };
            let Some(takeoff) = self.takeoff_alt_m else { continue };
            let k = &m.camera.pinhole;
            if (image.width, image.height) != (k.width_px, k.height_px) || image.data.len() != image_len(&image) {
                self.events.push((
                    now,
                    format!(
                        "copilot: a {} x {} mapping image is not the calibration's {} x {}: dropped",
                        image.width, image.height, k.width_px, k.height_px
                    ),
                ));
                continue;
            }
            let plane = m.params.plane_alt_m.unwrap_or(takeoff - m.params.plane_below_takeoff_m);
            let mapper = m.mapper.get_or_insert_with(|| mapping::Mapper::new(m.camera, m.params, plane));
            if mapper.add(&image, pose).leg_ended && m.params.in_flight {
                match mapper.build_preview(m.params.in_flight_side_px) {
                    Ok(map) => self.outputs.push(Output::Map(Box::new(MapOutput { time: now, map }))),
                    Err(e) => self.events.push((now, format!("copilot: no in-flight map at a leg's end: {e}"))),
                }
            }
        }
    }

    /// Geotags the thermal frames the pose history now brackets and adds to the thermal
    /// map those that have moved on far enough ([`mapping::thermal`]).
    fn thermal_map_frames(&mut self) {
        let Some(m) = self.thermal_map.as_mut() else { return };
        let Some(latest) = self.poses.back().map(|p| p.time) else { return };
        while m.pending.front().is_some_and(|f| f.time <= latest) {
            let Some(frame) = m.pending.pop_front() else { break };
            let (Some(pose), Some(takeoff)) =
                (mapping::geotag(self.poses.make_contiguous(), frame.time), self.takeoff_alt_m)
            else {
                continue;
            };
            let k = &m.camera.pinhole;
            let pixels = frame.width as usize * frame.height as usize;
            if frame.ffc_in_progress
                || (frame.width, frame.height) != (k.width_px, k.height_px)
                || frame.counts.len() != pixels
            {
                continue;
            }
            let plane = m.params.mapping.plane_alt_m.unwrap_or(takeoff - m.params.mapping.plane_below_takeoff_m);
            let axis_z = (m.camera.body_from_camera * nalgebra::Vector3::z()).z.max(0.1);
            let height = pose.position.alt_m - plane;
            let footprint = height.max(0.0) / axis_z * f64::from(k.height_px) / k.fy_px;
            if height < mapping::thermal::MIN_HEIGHT_M {
                continue;
            }
            if m.last.is_some_and(|l| {
                msgs::geo::haversine_m(&l, &pose.position) < (1.0 - m.params.forward_overlap) * footprint
            }) {
                continue;
            }
            let (window, features) =
                *m.windows.get_or_insert_with(|| (m.params.window(&frame), mapping::thermal::feature_window(&frame)));
            m.last = Some(pose.position);
            let image = mapping::thermal::grey_image(&frame, window);
            let gray = mapping::thermal::feature_gray(&frame, features);
            let mapper = m.mapper.get_or_insert_with(|| mapping::Mapper::new(m.camera, m.params.mapping, plane));
            mapper.add_with_gray(&image, &gray, pose);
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
        e.append(&mut self.events);
        e
    }

    /// What each wired sensor has delivered.
    pub fn inputs(&self) -> &SensorInputs {
        &self.inputs
    }
}
