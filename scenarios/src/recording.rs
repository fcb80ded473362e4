//! The recording sink: what a run writes into `run.mcap`, message by message, through the
//! [`Recorder`]. The scheduler hands it typed things (sensor deliveries, camera shots,
//! MAVLink frames as they crossed a link, events, the truth at the recording rate) and it
//! chooses the topic and the encoding; nothing else in the runner knows a topic name.
//!
//! Log times are the scenario's UTC start plus simulated time ([`log_ns`]); a delivered
//! sensor message is logged when it arrived and carries its time of validity inside.
//! Thermal frames are decimated to `record_rate_hz` (a full-rate 640x512 16-bit stream is
//! ~20 MB per simulated second); mapping images are all kept, each with the autopilot's
//! estimate at exposure as its geotag (what a payload would stamp; none is claimed when
//! the autopilot has no estimate).

use crate::cameras::CameraShot;
use crate::dataset::{PngData, encode_png};
use crate::recorder::{ChannelDef, ChunkCompression, Recorder};
use crate::schema::Scenario;
use flight::{AutopilotStatus, NavSolution};
use foxglove::bytes::Bytes;
use foxglove::messages as fg;
use mavlink::Message;
use mavlink::dialects::ardupilotmega::MavSeverity;
use mavwire::FrameParser;
use msgs::geo::LocalFrame;
use msgs::sensors::{Delivery, SensorId, SensorMessage};
use msgs::state::{MotorCommands, TruthState};
use msgs::{SimDuration, SimTime};
use nalgebra::{UnitQuaternion, Vector3};
use schemars::JsonSchema;
use sensors_sim::laser::LaserParams;
use sensors_sim::stereo::LandmarkTruth;
use sensors_sim::thermal::ObjectTruth;
use serde::Serialize;
use std::path::Path;

/// MCAP log time: the scenario's UTC start plus simulated time, ns since the Unix epoch.
pub fn log_ns(utc_start_s: u64, t: SimTime) -> u64 {
    utc_start_s * 1_000_000_000 + t.as_nanos()
}

/// Which way a MAVLink frame went.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Direction {
    /// Into the autopilot.
    ToAutopilot,
    /// Into the copilot.
    ToCopilot,
    /// Out to the ground station.
    ToGcs,
}

/// Which link a frame crossed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Link {
    /// Copilot <-> autopilot.
    Companion,
    /// Ground station <-> autopilot.
    Gcs,
}

impl Link {
    fn name(self) -> &'static str {
        match self {
            Link::Companion => "companion",
            Link::Gcs => "gcs",
        }
    }
}

/// Who said an event.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Source {
    /// The autopilot (its STATUSTEXT).
    Autopilot,
    /// The copilot.
    Copilot,
    /// The recording itself (frames left out by its budget).
    Recorder,
    /// The simulated world (where a dropped payload landed: the truth, not the vehicle's).
    World,
}

/// A timestamp from a log time in ns.
pub(crate) fn stamp(ns: u64) -> Option<fg::Timestamp> {
    Some(fg::Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32))
}

fn v3(p: &Vector3<f64>) -> fg::Vector3 {
    fg::Vector3 { x: p.x, y: p.y, z: p.z }
}

fn quat(q: &UnitQuaternion<f64>) -> fg::Quaternion {
    fg::Quaternion { x: q.i, y: q.j, z: q.k, w: q.w }
}

fn pose(p: &Vector3<f64>, q: &UnitQuaternion<f64>) -> fg::Pose {
    fg::Pose { position: Some(v3(p)), orientation: Some(quat(q)) }
}

fn identity() -> fg::Pose {
    pose(&Vector3::zeros(), &UnitQuaternion::identity())
}

pub(crate) fn color(r: f64, g: f64, b: f64, a: f64) -> Option<fg::Color> {
    Some(fg::Color { r, g, b, a })
}

/// Every channel a run of `s` writes (its sensors', and the GCS link's when `gcs`).
fn channels(s: &Scenario, gcs: bool) -> Vec<ChannelDef> {
    let mut v = vec![
        ChannelDef::foxglove::<fg::PoseInFrame>("/truth/pose"),
        ChannelDef::foxglove::<fg::PoseInFrame>("/autopilot/pose"),
        ChannelDef::foxglove::<fg::FrameTransforms>("/tf"),
        ChannelDef::foxglove::<fg::LocationFix>("/truth/fix"),
        ChannelDef::foxglove::<fg::SceneUpdate>("/world"),
        ChannelDef::json::<StatusMsg>("/autopilot/status", "sartwin.AutopilotStatus"),
        ChannelDef::foxglove::<fg::Log>("/events"),
    ];
    for sensor in SensorId::ALL.into_iter().filter(|id| s.sensors.has(*id)) {
        match sensor {
            SensorId::Imu => v.push(ChannelDef::json::<msgs::sensors::ImuSample>("/imu", "sartwin.ImuSample")),
            SensorId::Baro => v.push(ChannelDef::json::<msgs::sensors::BaroSample>("/baro", "sartwin.BaroSample")),
            SensorId::Mag => v.push(ChannelDef::json::<msgs::sensors::MagSample>("/mag", "sartwin.MagSample")),
            SensorId::Gnss => {
                v.push(ChannelDef::json::<msgs::sensors::GnssEpoch>("/gnss/raw", "sartwin.GnssEpoch"));
                v.push(ChannelDef::foxglove::<fg::LocationFix>("/gnss/fix"));
            }
            SensorId::LaserForward => v.push(ChannelDef::foxglove::<fg::LaserScan>("/laser/forward")),
            SensorId::LaserDown => v.push(ChannelDef::foxglove::<fg::LaserScan>("/laser/down")),
            SensorId::Stereo => {
                v.push(ChannelDef::json::<msgs::sensors::StereoFeatures>("/stereo", "sartwin.StereoFeatures"));
                v.push(ChannelDef::foxglove::<fg::PointCloud>("/stereo/landmarks"));
            }
            SensorId::Thermal => {
                v.push(ChannelDef::foxglove::<fg::CompressedImage>("/thermal/image"));
                v.push(ChannelDef::foxglove::<fg::ImageAnnotations>("/thermal/annotations"));
                v.push(ChannelDef::json::<ThermalTruthMsg>("/thermal/truth", "sartwin.ThermalTruth"));
            }
            SensorId::Mapping => {
                v.push(ChannelDef::foxglove::<fg::CompressedImage>("/mapping/image"));
                v.push(ChannelDef::foxglove::<fg::LocationFix>("/mapping/geotag"));
                v.push(ChannelDef::foxglove::<fg::CameraCalibration>("/mapping/calibration"));
                v.push(ChannelDef::json::<MappingTruthMsg>("/mapping/truth", "sartwin.MappingTruth"));
            }
        }
    }
    if s.copilot.nav.is_some() {
        v.push(ChannelDef::json::<msgs::nav::NavEstimate>("/copilot/nav", "sartwin.NavEstimate"));
        v.push(ChannelDef::json::<msgs::nav::SensorStatusTable>("/copilot/sensors", "sartwin.SensorStatusTable"));
        v.push(ChannelDef::foxglove::<fg::PoseInFrame>("/copilot/pose"));
        v.push(ChannelDef::foxglove::<fg::LocationFix>("/copilot/fix"));
    }
    if s.copilot.thermal.is_some() {
        v.push(ChannelDef::foxglove::<fg::CompressedImage>("/copilot/thermal/image"));
        v.push(ChannelDef::foxglove::<fg::ImageAnnotations>("/copilot/thermal/detections"));
        v.push(ChannelDef::json::<crate::victims::VictimsMsg>("/copilot/victims", "sartwin.Victims"));
        v.push(ChannelDef::foxglove::<fg::LocationFix>("/copilot/victims/fix"));
        v.push(ChannelDef::foxglove::<fg::SceneUpdate>("/copilot/victims/scene"));
    }
    if s.copilot.mapping.is_some() {
        v.push(ChannelDef::foxglove::<fg::Grid>("/copilot/map"));
    }
    if s.copilot.thermal_map.is_some() {
        v.push(ChannelDef::foxglove::<fg::Grid>("/copilot/thermal_map"));
    }
    let links: &[Link] = if gcs { &[Link::Companion, Link::Gcs] } else { &[Link::Companion] };
    for l in links {
        v.push(ChannelDef::mavlink(&format!("/mavlink/{}/raw", l.name())));
        v.push(ChannelDef::json::<DecodedFrame>(&format!("/mavlink/{}/decoded", l.name()), "sartwin.MavlinkMessage"));
    }
    v
}

/// The recording sink.
pub struct Recording {
    rec: Recorder,
    utc_start_s: u64,
    /// Each laser's mount in `base_link`.
    lasers: Vec<(SensorId, fg::Pose)>,
    thermal_period: SimDuration,
    next_thermal: SimTime,
    next_search_image: SimTime,
    next_victims: SimTime,
    /// Thermal frames recorded.
    pub thermal_recorded: u64,
    /// The MAVLink budget of each link (companion, GCS) and way (into the autopilot, out
    /// of it): a flood one way never crowds the other out of the recording.
    budgets: [[LinkBudget; 2]; 2],
}

/// The most MAVLink bytes a link may add to the recording per second each way, averaged: a ground
/// station's telemetry and commands are a few kB/s; a flood of frames (even validly signed
/// ones) is left out rather than filling the disk.
pub const MAVLINK_RECORD_BYTES_PER_S: f64 = 256_000.0;
/// How many bytes a link may record at once above that rate (a parameter download).
pub const MAVLINK_RECORD_BURST_BYTES: f64 = 2_000_000.0;

/// A token bucket of recorded MAVLink bytes for one link.
#[derive(Debug, Clone, Copy)]
struct LinkBudget {
    tokens: f64,
    at: SimTime,
    /// Frames left out so far.
    unrecorded: u64,
    /// Frames were being left out at the last frame (to say so once per episode).
    throttled: bool,
}

impl Default for LinkBudget {
    fn default() -> LinkBudget {
        LinkBudget { tokens: MAVLINK_RECORD_BURST_BYTES, at: SimTime::ZERO, unrecorded: 0, throttled: false }
    }
}

impl LinkBudget {
    /// Whether a frame may be recorded at `t` (the budget is not spent); a frame that may
    /// not is counted.
    fn allows(&mut self, t: SimTime) -> bool {
        let dt = t.since(self.at).as_secs_f64();
        self.at = self.at.max(t);
        self.tokens = (self.tokens + dt * MAVLINK_RECORD_BYTES_PER_S).min(MAVLINK_RECORD_BURST_BYTES);
        let ok = self.tokens > 0.0;
        self.unrecorded += u64::from(!ok);
        ok
    }

    /// Spends what a recorded frame took in the file: its records (raw and decoded) with
    /// their MCAP headers and index entries.
    fn spend(&mut self, bytes: usize) {
        const PER_RECORD: usize = 31 + 16;
        self.tokens -= (bytes + 2 * PER_RECORD) as f64;
    }
}

impl Recording {
    /// Creates `path` for a run of `s` (its sensors, and the GCS link when `gcs`), with the
    /// lasers' mounts.
    pub fn create<'a>(
        path: &Path,
        s: &Scenario,
        gcs: bool,
        compression: ChunkCompression,
        utc_start_s: u64,
        lasers: impl Iterator<Item = (SensorId, &'a LaserParams)>,
    ) -> anyhow::Result<Recording> {
        let mut rec = Recorder::create(path, &channels(s, gcs), compression)?;
        if let Some(nav) = &s.copilot.nav {
            rec.metadata(crate::replay::METADATA, crate::replay::metadata(s, nav, utc_start_s)?)?;
        }
        let lasers =
            lasers.map(|(sensor, p)| (sensor, pose(&Vector3::from(p.position_m), &p.body_from_mount()))).collect();
        let thermal_period = s
            .sensors
            .thermal
            .as_ref()
            .map_or(SimDuration::ZERO, |p| SimDuration::from_rate_hz(p.record_rate_hz.min(p.rate_hz)));
        Ok(Recording {
            rec,
            utc_start_s,
            lasers,
            thermal_period,
            next_thermal: SimTime::ZERO,
            next_search_image: SimTime::ZERO,
            next_victims: SimTime::ZERO,
            thermal_recorded: 0,
            budgets: Default::default(),
        })
    }

    fn ns(&self, t: SimTime) -> u64 {
        log_ns(self.utc_start_s, t)
    }

    /// Messages written so far.
    pub fn messages(&self) -> u64 {
        self.rec.messages
    }

    /// Closes the current chunk and flushes it to disk.
    pub fn flush(&mut self) -> anyhow::Result<()> {
        self.rec.flush()
    }

    /// Writes the summary and closes the file.
    pub fn finish(self) -> anyhow::Result<()> {
        self.rec.finish()
    }

    /// The copilot's map at `t`, as a `foxglove.Grid` in the `ned` frame (see
    /// [`crate::map::grid`]).
    pub fn map(
        &mut self,
        t: SimTime,
        map: &copilot::mapping::Map,
        world: &msgs::geo::LocalFrame,
    ) -> anyhow::Result<()> {
        self.map_on("/copilot/map", t, map, world)
    }

    /// A map as a `foxglove.Grid` on `topic` (`/copilot/map`, `/copilot/thermal_map`).
    pub fn map_on(
        &mut self,
        topic: &str,
        t: SimTime,
        map: &copilot::mapping::Map,
        world: &msgs::geo::LocalFrame,
    ) -> anyhow::Result<()> {
        let ns = self.ns(t);
        let mut grid = crate::map::grid(map, world, crate::map::RECORDED_MAP_SIDE_PX);
        grid.timestamp = stamp(ns);
        self.rec.write_proto(topic, ns, &grid)
    }

    /// A sensor delivery, logged at its arrival.
    pub fn delivery(&mut self, d: &Delivery) -> anyhow::Result<()> {
        let ns = self.ns(d.delivered_at);
        let r = &mut self.rec;
        match &d.message {
            SensorMessage::Imu(m) => r.write_json("/imu", ns, m),
            SensorMessage::Baro(m) => r.write_json("/baro", ns, m),
            SensorMessage::Mag(m) => r.write_json("/mag", ns, m),
            SensorMessage::Stereo(m) => r.write_json("/stereo", ns, m),
            SensorMessage::Gnss(ep) => {
                r.write_json("/gnss/raw", ns, ep)?;
                match ep.fix {
                    Some(f) => r.write_proto("/gnss/fix", ns, &fix_message(&f, ns)),
                    None => Ok(()),
                }
            }
            SensorMessage::Laser(scan) => {
                let mount = self.lasers.iter().find(|l| l.0 == d.sensor).map_or_else(identity, |l| l.1);
                let n = scan.ranges_m.len().max(1) - 1;
                let msg = fg::LaserScan {
                    timestamp: stamp(ns),
                    frame_id: "base_link".into(),
                    pose: Some(mount),
                    start_angle: scan.angle_min_rad,
                    end_angle: scan.angle_min_rad + scan.angle_increment_rad * n as f64,
                    ranges: scan.ranges_m.iter().map(|&r| f64::from(r)).collect(),
                    intensities: scan.intensities.iter().map(|&i| f64::from(i)).collect(),
                };
                let topic = if d.sensor == SensorId::LaserDown { "/laser/down" } else { "/laser/forward" };
                r.write_proto(topic, ns, &msg)
            }
            // Camera frames come as shots (with their truth), not as deliveries.
            SensorMessage::Thermal(_) | SensorMessage::Image(_) => Ok(()),
        }
    }

    /// `/stereo/landmarks`: a frame's landmarks as a foxglove.PointCloud in `ned`, one point
    /// per feature in the frame's order: x, y, z as float32 (rounded by at most 0.25 mm
    /// within 4 km of the origin) and the feature's track id as uint32 (its low 32 bits; ids
    /// count up from 1 and a flight makes far fewer than 2^32).
    pub fn landmarks(&mut self, t: SimTime, truth: &[LandmarkTruth]) -> anyhow::Result<()> {
        use fg::packed_element_field::NumericType;
        let field = |name: &str, offset: u32, ty: NumericType| fg::PackedElementField {
            name: name.into(),
            offset,
            r#type: ty as i32,
        };
        let mut bytes = Vec::with_capacity(truth.len() * 16);
        for lm in truth {
            for c in lm.position_ned_m.iter() {
                bytes.extend_from_slice(&(*c as f32).to_le_bytes());
            }
            bytes.extend_from_slice(&(lm.track_id as u32).to_le_bytes());
        }
        let ns = self.ns(t);
        let msg = fg::PointCloud {
            timestamp: stamp(ns),
            frame_id: "ned".into(),
            pose: Some(identity()),
            point_stride: 16,
            fields: vec![
                field("x", 0, NumericType::Float32),
                field("y", 4, NumericType::Float32),
                field("z", 8, NumericType::Float32),
                field("track_id", 12, NumericType::Uint32),
            ],
            data: Bytes::from(bytes),
        };
        self.rec.write_proto("/stereo/landmarks", ns, &msg)
    }

    /// A camera shot at `t`; `estimate` is the autopilot's at exposure (the mapping
    /// images' geotag).
    pub fn camera(
        &mut self,
        t: SimTime,
        shot: &CameraShot,
        estimate: Option<&NavSolution>,
        frame: &LocalFrame,
    ) -> anyhow::Result<()> {
        let ns = self.ns(t);
        match shot {
            CameraShot::Thermal { shot, pose, .. } => {
                if t < self.next_thermal {
                    return Ok(());
                }
                self.next_thermal += self.thermal_period;
                self.thermal_recorded += 1;
                let f = &shot.frame;
                let png = encode_png(f.width, f.height, PngData::Gray16(&f.counts))?;
                self.rec.write_proto("/thermal/image", ns, &image("thermal", ns, png))?;
                self.rec.write_proto("/thermal/annotations", ns, &annotations(&shot.truth, ns))?;
                let truth = ThermalTruthMsg {
                    frame_index: f.frame_index,
                    ffc_in_progress: f.ffc_in_progress,
                    camera_position_ned_m: [pose.position_ned.x, pose.position_ned.y, pose.position_ned.z],
                    objects: shot.truth.clone(),
                };
                self.rec.write_json("/thermal/truth", ns, &truth)
            }
            CameraShot::Mapping { image: img, pose, calibration } => {
                let png = encode_png(img.width, img.height, PngData::Rgb8(&img.data))?;
                self.rec.write_proto("/mapping/image", ns, &image("mapping", ns, png))?;
                self.rec.write_proto("/mapping/calibration", ns, &camera_calibration("mapping", ns, calibration))?;
                let q = UnitQuaternion::from_rotation_matrix(&pose.ned_from_camera);
                let truth = MappingTruthMsg {
                    camera_position_ned_m: [pose.position_ned.x, pose.position_ned.y, pose.position_ned.z],
                    ned_from_camera_wxyz: [q.w, q.i, q.j, q.k],
                };
                self.rec.write_json("/mapping/truth", ns, &truth)?;
                let Some(nav) = estimate else { return Ok(()) };
                let lla = frame.lla_from_ned(&nav.p_in_ned);
                let fix = location("mapping", ns, lla.lat_deg(), lla.lon_deg(), lla.alt_m, [0.0; 9], 0);
                self.rec.write_proto("/mapping/geotag", ns, &fix)
            }
        }
    }

    /// MAVLink frames as they crossed `link` at `t`: raw, and decoded where they decode,
    /// within the link's budget ([`MAVLINK_RECORD_BYTES_PER_S`]); frames over it are counted
    /// ([`Recording::unrecorded`]) and an event says when that starts.
    pub fn mavlink(&mut self, link: Link, dir: Direction, t: SimTime, frames: &[Vec<u8>]) -> anyhow::Result<()> {
        let ns = self.ns(t);
        let raw = format!("/mavlink/{}/raw", link.name());
        let dec = format!("/mavlink/{}/decoded", link.name());
        for f in frames {
            let way = usize::from(dir != Direction::ToAutopilot);
            let budget = &mut self.budgets[link as usize][way];
            let was_throttled = budget.throttled;
            budget.throttled = !budget.allows(t);
            if budget.throttled {
                if !was_throttled {
                    let text = format!(
                        "{} link {}: MAVLink over {} kB/s, frames left out of the recording (counted in summary.json)",
                        link.name(),
                        if way == 0 { "in" } else { "out" },
                        MAVLINK_RECORD_BYTES_PER_S / 1000.0
                    );
                    self.event(t, Source::Recorder, MavSeverity::MAV_SEVERITY_WARNING as u8, &text)?;
                }
                continue;
            }
            self.rec.write_bytes(&raw, ns, f)?;
            let mut p = FrameParser::new();
            p.push(f);
            if let Some(fr) = p.next_frame()
                && let Ok(m) = fr.decode()
            {
                let d = DecodedFrame {
                    direction: dir,
                    sysid: fr.sysid,
                    compid: fr.compid,
                    seq: fr.seq,
                    msgid: fr.msgid,
                    signed: fr.signature.is_some(),
                    message: Decoded::Message(m),
                };
                // A text field that is not UTF-8 cannot be JSON: the message is kept as its
                // name and the reason (the raw topic has every byte).
                let json = match serde_json::to_vec(&d) {
                    Ok(json) => json,
                    Err(e) => {
                        let Decoded::Message(m) = &d.message else { continue };
                        let kind = m.message_name();
                        let d = DecodedFrame { message: Decoded::Unreadable { kind, error: e.to_string() }, ..d };
                        serde_json::to_vec(&d)?
                    }
                };
                self.rec.write_bytes(&dec, ns, &json)?;
                self.budgets[link as usize][way].spend(f.len() + json.len());
            } else {
                self.budgets[link as usize][way].spend(f.len());
            }
        }
        Ok(())
    }

    /// MAVLink frames of `link` left out of the recording by its budget.
    pub fn unrecorded(&self, link: Link) -> u64 {
        self.budgets[link as usize].iter().map(|b| b.unrecorded).sum()
    }

    /// An event said at `t` with a MAV_SEVERITY, as a foxglove.Log (Foxglove's log panel):
    /// EMERGENCY and ALERT are FATAL, CRITICAL and ERROR are ERROR, WARNING is WARNING,
    /// NOTICE and INFO are INFO, DEBUG is DEBUG; `name` says who.
    pub fn event(&mut self, t: SimTime, source: Source, severity: u8, text: &str) -> anyhow::Result<()> {
        use fg::log::Level;
        let level = match severity {
            0 | 1 => Level::Fatal,
            2 | 3 => Level::Error,
            4 => Level::Warning,
            5 | 6 => Level::Info,
            _ => Level::Debug,
        };
        let ns = self.ns(t);
        let name = match source {
            Source::Autopilot => "autopilot",
            Source::Copilot => "copilot",
            Source::Recorder => "recorder",
            Source::World => "world",
        };
        let log = fg::Log {
            timestamp: stamp(ns),
            level: level as i32,
            message: text.into(),
            name: name.into(),
            file: String::new(),
            line: 0,
        };
        self.rec.write_proto("/events", ns, &log)
    }

    /// The truth, the autopilot's status and its estimate at the recording rate.
    pub fn tick(
        &mut self,
        t: SimTime,
        truth: &TruthState,
        frame: &LocalFrame,
        st: &AutopilotStatus,
        motors: &MotorCommands,
        nav: Option<&NavSolution>,
    ) -> anyhow::Result<()> {
        let ns = self.ns(t);
        let p = pose(&truth.p_in_ned, &truth.ned_from_body);
        let in_ned =
            |pose: fg::Pose| fg::PoseInFrame { timestamp: stamp(ns), frame_id: "ned".into(), pose: Some(pose) };
        self.rec.write_proto("/truth/pose", ns, &in_ned(p))?;
        let tf = fg::FrameTransform {
            timestamp: stamp(ns),
            parent_frame_id: "ned".into(),
            child_frame_id: "base_link".into(),
            translation: p.position,
            rotation: p.orientation,
        };
        self.rec.write_proto("/tf", ns, &fg::FrameTransforms { transforms: vec![tf] })?;
        let lla = frame.lla_from_ned(&truth.p_in_ned);
        let fix = location("ned", ns, lla.lat_deg(), lla.lon_deg(), lla.alt_m, [0.0; 9], 0);
        self.rec.write_proto("/truth/fix", ns, &fix)?;
        let status = StatusMsg {
            mode: st.mode.name(),
            armed: st.armed,
            landed: st.landed,
            mission_current: st.mission_current,
            failsafes: st.failsafes.clone(),
            thrust: st.thrust,
            motors: motors.throttle,
            battery_v: truth.battery.voltage_v,
            battery_used_mah: truth.battery.consumed_mah,
        };
        self.rec.write_json("/autopilot/status", ns, &status)?;
        if let Some(nav) = nav {
            self.rec.write_proto("/autopilot/pose", ns, &in_ned(pose(&nav.p_in_ned, &nav.ned_from_body)))?;
        }
        Ok(())
    }

    /// What the copilot published: its estimate (`/copilot/nav` as is, `/copilot/pose` in
    /// the world's NED frame, `/copilot/fix` with its covariance in ENU) and its sensor
    /// status table (`/copilot/sensors`).
    pub fn copilot_output(&mut self, o: &copilot::Output, frame: &LocalFrame) -> anyhow::Result<()> {
        match o {
            copilot::Output::Estimate(e) => {
                let ns = self.ns(e.time);
                self.rec.write_json("/copilot/nav", ns, e)?;
                let lla = msgs::geo::Lla::from_deg(e.lat_deg, e.lon_deg, e.alt_m);
                let [w, x, y, z] = e.q_wxyz;
                let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
                let q = navcore::ins::attitude_in_frame(&lla, &q, frame);
                let p = frame.ned_from_lla(&lla);
                let msg = fg::PoseInFrame { timestamp: stamp(ns), frame_id: "ned".into(), pose: Some(pose(&p, &q)) };
                self.rec.write_proto("/copilot/pose", ns, &msg)?;
                // NED -> ENU: swap north and east, negate down.
                let c = &e.cov_pos_ned_m2;
                let idx = [1usize, 0, 2];
                let sign = [1.0, 1.0, -1.0];
                let mut enu = [0.0; 9];
                for r in 0..3 {
                    for k in 0..3 {
                        enu[r * 3 + k] = c[idx[r] * 3 + idx[k]] * sign[r] * sign[k];
                    }
                }
                let kind = fg::location_fix::PositionCovarianceType::Known as i32;
                let fix = location("ned", ns, e.lat_deg, e.lon_deg, e.alt_m, enu, kind);
                self.rec.write_proto("/copilot/fix", ns, &fix)
            }
            copilot::Output::Status(t) => {
                let ns = self.ns(t.time);
                self.rec.write_json("/copilot/sensors", ns, t)
            }
            copilot::Output::Thermal(th) => self.search_output(th, frame),
            copilot::Output::Map(m) => self.map(m.time, &m.map, frame),
        }
    }

    /// The victim search's frame (false-coloured, with its detections) at the thermal record
    /// rate, and the victims once a second (see [`crate::victims`]).
    fn search_output(&mut self, th: &copilot::ThermalOutput, frame: &LocalFrame) -> anyhow::Result<()> {
        let r = &th.result;
        let ns = self.ns(r.time);
        if r.time >= self.next_search_image {
            self.next_search_image = r.time + self.thermal_period;
            let (w, h) = (th.width, th.height);
            let rgb = copilot::thermal::ColorMap::Iron.colour(&r.mono8);
            let png = encode_png(w, h, PngData::Rgb8(&rgb))?;
            self.rec.write_proto("/copilot/thermal/image", ns, &image("copilot_thermal", ns, png))?;
            self.rec.write_proto("/copilot/thermal/detections", ns, &crate::victims::detections(r, ns))?;
        }
        if r.time >= self.next_victims {
            self.next_victims = r.time + SimDuration::from_secs_f64(1.0);
            let msg = crate::victims::VictimsMsg { victims: th.victims.iter().map(Into::into).collect() };
            self.rec.write_json("/copilot/victims", ns, &msg)?;
            for v in th.victims.iter().filter(|v| v.confirmed) {
                self.rec.write_proto("/copilot/victims/fix", ns, &crate::victims::fix(v, ns))?;
            }
            self.rec.write_proto("/copilot/victims/scene", ns, &crate::victims::scene(&th.victims, frame, ns))?;
        }
        Ok(())
    }

    /// `/world`: the static geometry as a foxglove.SceneUpdate, at time zero.
    pub fn world(&mut self, world: &sim::World) -> anyhow::Result<()> {
        let ns = self.ns(SimTime::ZERO);
        self.rec.write_proto("/world", ns, &scene_update(world, ns))
    }
}

/// A foxglove.LocationFix; `covariance` is row-major ENU, m^2.
fn location(frame_id: &str, ns: u64, lat: f64, lon: f64, alt: f64, covariance: [f64; 9], kind: i32) -> fg::LocationFix {
    fg::LocationFix {
        timestamp: stamp(ns),
        frame_id: frame_id.into(),
        latitude: lat,
        longitude: lon,
        altitude: alt,
        position_covariance: covariance.to_vec(),
        position_covariance_type: kind,
        ..Default::default()
    }
}

/// A receiver fix as foxglove.LocationFix: variances from the DOPs and a user range error by
/// fix mode (3 m of a standalone fix, 0.5 m of differenced smoothed code, 1 cm of
/// differenced carrier phase), marked APPROXIMATED.
fn fix_message(f: &msgs::sensors::GnssFix, ns: u64) -> fg::LocationFix {
    let uere_m = match f.mode {
        msgs::sensors::FixMode::Standalone => 3.0,
        msgs::sensors::FixMode::Dgps => 0.5,
        msgs::sensors::FixMode::RtkFixed => 0.01,
    };
    let var_h = (f.hdop * uere_m).powi(2) / 2.0;
    let var_v = (f.vdop * uere_m).powi(2);
    let cov = [var_h, 0.0, 0.0, 0.0, var_h, 0.0, 0.0, 0.0, var_v];
    let kind = fg::location_fix::PositionCovarianceType::Approximated as i32;
    location("gnss", ns, f.lat_deg, f.lon_deg, f.alt_m, cov, kind)
}

/// A PNG as a foxglove.CompressedImage.
fn image(frame_id: &str, ns: u64, png: Vec<u8>) -> fg::CompressedImage {
    fg::CompressedImage {
        timestamp: stamp(ns),
        frame_id: frame_id.into(),
        data: Bytes::from(png),
        format: "png".into(),
    }
}

/// A MAVLink message as the `mavlink` crate's serde writes it: an object whose `type` names
/// the message, with its fields beside it (enums as `{"type": NAME}`, bit flags as
/// `"A | B"` strings).
#[allow(clippy::large_enum_variant)] // built and written at once, never stored
enum Decoded {
    /// The message, as the `mavlink` crate serialises it.
    Message(mavlink::dialects::ardupilotmega::MavMessage),
    /// A message whose fields cannot be written as JSON (a text field that is not UTF-8):
    /// its name and why.
    Unreadable {
        /// The message's name.
        kind: &'static str,
        /// Why its fields were left out.
        error: String,
    },
}

impl Serialize for Decoded {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeStruct;
        match self {
            Decoded::Message(m) => m.serialize(s),
            Decoded::Unreadable { kind, error } => {
                let mut st = s.serialize_struct("Unreadable", 2)?;
                st.serialize_field("type", kind)?;
                st.serialize_field("error", error)?;
                st.end()
            }
        }
    }
}

impl JsonSchema for Decoded {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "MavlinkPayload".into()
    }
    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        schemars::json_schema!({
            "description": "The message as the mavlink crate (ardupilotmega dialect) serialises it: `type` is the message name (HEARTBEAT, COMMAND_LONG, ...), its fields beside it; when a text field is not UTF-8, only `type` and `error` (the raw topic has the bytes)",
            "type": "object",
            "properties": { "type": { "type": "string" } },
            "required": ["type"]
        })
    }
}

/// `sartwin.MavlinkMessage`: one frame as it crossed a link, decoded.
#[derive(Serialize, JsonSchema)]
struct DecodedFrame {
    /// Which way it went.
    direction: Direction,
    /// Sender system id.
    sysid: u8,
    /// Sender component id.
    compid: u8,
    /// Sequence number.
    seq: u8,
    /// Message id.
    msgid: u32,
    /// The frame carried a signature.
    signed: bool,
    /// The message.
    message: Decoded,
}

/// `sartwin.AutopilotStatus`: the autopilot's state at the recording rate.
#[derive(Serialize, JsonSchema)]
struct StatusMsg {
    /// Flight mode (ArduCopter's name).
    mode: &'static str,
    /// Armed.
    armed: bool,
    /// The land detector says landed.
    landed: bool,
    /// Current mission item (wire seq).
    mission_current: u16,
    /// Active failsafes.
    failsafes: Vec<flight::Failsafe>,
    /// Collective thrust, 0..1.
    thrust: f64,
    /// Motor throttles, 0..1, in ArduCopter's quad-X order.
    motors: [f64; 4],
    /// Battery voltage, V.
    battery_v: f64,
    /// Charge used, mAh.
    battery_used_mah: f64,
}

/// `sartwin.ThermalTruth`: per-actor truth behind a recorded thermal frame.
#[derive(Serialize, JsonSchema)]
struct ThermalTruthMsg {
    /// Frame counter since power-on.
    frame_index: u64,
    /// The shutter is closed for a flat-field correction.
    ffc_in_progress: bool,
    /// The camera's centre, NED m.
    camera_position_ned_m: [f64; 3],
    /// Every actor, in instance order.
    objects: Vec<ObjectTruth>,
}

/// `sartwin.MappingTruth`: where the mapping camera truly was for an image (the geotag on
/// `/mapping/geotag` is the autopilot's estimate).
/// `sartwin map` reads it back.
#[derive(Serialize, serde::Deserialize, JsonSchema)]
pub(crate) struct MappingTruthMsg {
    /// The camera's centre, NED m.
    pub(crate) camera_position_ned_m: [f64; 3],
    /// `ned_from_camera` (camera x right, y down, z along the optical axis), w x y z.
    pub(crate) ned_from_camera_wxyz: [f64; 4],
}

/// A camera's calibration as `foxglove.CameraCalibration`: K, the plumb_bob distortion
/// (OpenCV's k1 k2 p1 p2 k3) and the undistorted projection P = [K | 0].
fn camera_calibration(frame_id: &str, ns: u64, c: &sensors_sim::thermal::CameraCalibration) -> fg::CameraCalibration {
    let k: Vec<f64> = c.k.iter().flatten().copied().collect();
    let p = vec![k[0], k[1], k[2], 0.0, k[3], k[4], k[5], 0.0, k[6], k[7], k[8], 0.0];
    fg::CameraCalibration {
        timestamp: stamp(ns),
        frame_id: frame_id.into(),
        width: c.width_px,
        height: c.height_px,
        distortion_model: "plumb_bob".into(),
        d: c.distortion.to_vec(),
        k,
        r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p,
    }
}

/// One box and label per visible actor: red for people, amber for the rest.
fn annotations(truth: &[ObjectTruth], ns: u64) -> fg::ImageAnnotations {
    use fg::points_annotation::Type;
    let mut ann = fg::ImageAnnotations { timestamp: stamp(ns), ..Default::default() };
    for o in truth.iter().filter(|o| o.visible) {
        let Some([x, y, w, h]) = o.bbox_px else { continue };
        let (x0, y0, x1, y1) = (x as f64, y as f64, (x + w) as f64, (y + h) as f64);
        let outline = if o.class == sensors_sim::thermal::ObjectClass::Person {
            color(1.0, 0.2, 0.2, 1.0)
        } else {
            color(1.0, 0.7, 0.0, 1.0)
        };
        let corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)];
        ann.points.push(fg::PointsAnnotation {
            timestamp: stamp(ns),
            r#type: Type::LineLoop as i32,
            points: corners.iter().map(|&(x, y)| fg::Point2 { x, y }).collect(),
            outline_color: outline,
            thickness: 1.0,
            ..Default::default()
        });
        ann.texts.push(fg::TextAnnotation {
            timestamp: stamp(ns),
            position: Some(fg::Point2 { x: x0, y: (y0 - 2.0).max(0.0) }),
            text: format!("{} {}", o.class, o.instance),
            font_size: 10.0,
            text_color: color(1.0, 1.0, 1.0, 1.0),
            ..Default::default()
        });
    }
    ann
}

/// The world as one foxglove.SceneUpdate entity: boxes as cubes, extruded footprints (walls
/// and roof) and the terrain (decimated to at most 128 x 128 samples) as triangle lists.
fn scene_update(world: &sim::World, ns: u64) -> fg::SceneUpdate {
    let grey = color(0.6, 0.6, 0.65, 0.9);
    let green = color(0.3, 0.6, 0.3, 1.0);
    let cubes = world
        .boxes
        .iter()
        .map(|b| fg::CubePrimitive {
            pose: Some(pose(&b.center_in_ned, &UnitQuaternion::from_euler_angles(0.0, 0.0, b.yaw_rad))),
            size: Some(v3(&(b.half_extents_m * 2.0))),
            color: if b.material == "grass" { green } else { grey },
        })
        .collect();
    let point = |p: &[f64; 3]| fg::Point3 { x: p[0], y: p[1], z: p[2] };
    let mut triangles: Vec<fg::TriangleListPrimitive> = world
        .extrusions
        .iter()
        .map(|x| fg::TriangleListPrimitive {
            pose: Some(identity()),
            points: extrusion_triangles(&x.footprint_ne_m, x.base_m, x.height_m).iter().map(point).collect(),
            color: grey,
            ..Default::default()
        })
        .collect();
    if let Some(t) = &world.terrain {
        let (pts, indices) = terrain_mesh(t);
        triangles.push(fg::TriangleListPrimitive {
            pose: Some(identity()),
            points: pts.iter().map(point).collect(),
            color: green,
            indices,
            ..Default::default()
        });
    }
    let entity = fg::SceneEntity {
        timestamp: stamp(ns),
        frame_id: "ned".into(),
        id: "world".into(),
        frame_locked: true,
        cubes,
        triangles,
        ..Default::default()
    };
    fg::SceneUpdate { deletions: Vec::new(), entities: vec![entity] }
}

/// An extruded footprint's walls and roof as a triangle list, NED.
fn extrusion_triangles(footprint: &[[f64; 2]], base: f64, height: f64) -> Vec<[f64; 3]> {
    let n = footprint.len();
    let mut pts = Vec::new();
    for i in 0..n {
        let (a, b) = (footprint[i], footprint[(i + 1) % n]);
        for (p, up) in [(a, base), (b, base), (b, height), (a, base), (b, height), (a, height)] {
            pts.push([p[0], p[1], -up]);
        }
    }
    // The top, and the bottom of a raised prism (seen from below).
    let caps: &[f64] = if base > 0.0 { &[height, base] } else { &[height] };
    for &up in caps {
        for t in sim::world::triangulate(footprint).unwrap_or_default() {
            for k in t {
                pts.push([footprint[k][0], footprint[k][1], -up]);
            }
        }
    }
    pts
}

/// The terrain decimated to at most 128 x 128 samples: points (NED) and triangle indices.
fn terrain_mesh(t: &sim::world::TerrainGrid) -> (Vec<[f64; 3]>, Vec<u32>) {
    let step = (t.rows.max(t.cols) / 128).max(1);
    let (rs, cs): (Vec<usize>, Vec<usize>) = ((0..t.rows).step_by(step).collect(), (0..t.cols).step_by(step).collect());
    let half_n = (t.cols - 1) as f64 * t.cell_m / 2.0;
    let half_e = (t.rows - 1) as f64 * t.cell_m / 2.0;
    let mut pts = Vec::new();
    for &i in &rs {
        for &j in &cs {
            pts.push([j as f64 * t.cell_m - half_n, i as f64 * t.cell_m - half_e, -t.heights_m[i * t.cols + j]]);
        }
    }
    let w = cs.len() as u32;
    let mut indices = Vec::new();
    for a in 0..(rs.len() as u32).saturating_sub(1) {
        for b in 0..w.saturating_sub(1) {
            let (p, q, r2, s2) = (a * w + b, a * w + b + 1, (a + 1) * w + b, (a + 1) * w + b + 1);
            indices.extend_from_slice(&[p, q, s2, p, s2, r2]);
        }
    }
    (pts, indices)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A prism standing on the ground has walls and a top; a raised one (a tree's crown)
    /// has its bottom too, and its walls start at its base.
    #[test]
    fn a_raised_extrusion_is_drawn_closed_from_its_base() {
        let triangle = [[0.0, 0.0], [2.0, 0.0], [0.0, 2.0]];
        let standing = extrusion_triangles(&triangle, 0.0, 3.0);
        assert_eq!(standing.len(), 3 * 6 + 3);
        let raised = extrusion_triangles(&triangle, 1.0, 3.0);
        assert_eq!(raised.len(), 3 * 6 + 3 + 3);
        let downs: Vec<f64> = raised.iter().map(|p| p[2]).collect();
        assert!(downs.iter().all(|z| *z == -1.0 || *z == -3.0), "{downs:?}");
        assert_eq!(downs[downs.len() - 3..], [-1.0; 3], "the bottom, at the base");
    }
}
