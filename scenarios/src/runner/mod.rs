//! The lockstep runner: one thread, one clock, a scheduler ([`schedule`]) over the tasks of
//! a run (physics, scenario events, sensors, cameras, autopilot, copilot, recording) and
//! sinks for what they produce.
//!
//! Data flow: the sensors and cameras return what they deliver ([`crate::sensing`],
//! [`crate::cameras`]); each delivery is fanned out to the sinks: the run statistics
//! ([`crate::stats`]), the recording ([`crate::recording`]), the autopilot's estimator
//! inputs (when it flies on its EKF: IMU, baro, mag and the GNSS fix) and the copilot's
//! inputs (the sensors `[copilot] sensors` wires to the onboard computer). The copilot and
//! autopilot talk through real MAVLink 2 bytes over an in-memory [`Pipe`] pair; a ground
//! station can join over UDP in real-time runs ([`crate::gcs`]). Only the real-time pacing
//! and the UDP edge read wall time.

pub mod schedule;
mod setup;
pub use setup::search_plan;

use crate::cameras::{CameraShot, Cameras};
use crate::gcs::GcsEdge;
use crate::link::Pipe;
use crate::recording::{Direction, Link, Recording, Source};
use crate::schema::{EventSpec, LinkName, Scenario};
use crate::sensing::{Sensing, SensingOutput};
use crate::stats::{GcsCounts, RunData, Stats};
use anyhow::Context;
use copilot::{Copilot, LinkState};
use flight::{Autopilot, EstimatorInput, LinkId};
use mavwire::SigningKey;
use msgs::geo::LocalFrame;
use msgs::sensors::{Delivery, SensorId, SensorMessage};
use msgs::state::{MotorCommands, TruthState};
use msgs::{SimDuration, SimTime};
use nalgebra::Vector3;
use schedule::{Due, Scheduler, Task};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

/// How to run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Seed (None: the scenario's).
    pub seed: Option<u64>,
    /// Output folder (created).
    pub out_dir: PathBuf,
    /// Pace simulated time to the wall clock.
    pub realtime: bool,
    /// Real-time speed factor (1 = real time).
    pub speed: f64,
    /// Ground-station UDP address to send telemetry to.
    pub gcs: Option<SocketAddr>,
    /// Where the GCS socket listens (default: loopback; see [`crate::gcs`]).
    pub gcs_bind: Option<SocketAddr>,
    /// Signing key for the GCS link.
    pub gcs_sign_key: Option<SigningKey>,
    /// A ground station in this process instead of the UDP socket (tests, fuzzing; works
    /// without `realtime`).
    pub station: Option<crate::gcs::SharedStation>,
    /// Write run.mcap.
    pub record: bool,
    /// Write truth.tum as the run goes (the CLI does; off in [`RunOptions::headless`]).
    pub tum: bool,
    /// How run.mcap's chunks are compressed.
    pub compression: crate::recorder::ChunkCompression,
    /// Write plots.
    pub plots: bool,
    /// Show a progress bar (only on a terminal).
    pub progress: bool,
    /// Set to stop the run early (Ctrl-C); outputs are still written.
    pub stop: Arc<AtomicBool>,
}

impl RunOptions {
    /// Defaults for a fast headless run into `out_dir`.
    pub fn headless(out_dir: PathBuf) -> RunOptions {
        RunOptions {
            seed: None,
            out_dir,
            realtime: false,
            speed: 1.0,
            gcs: None,
            gcs_bind: None,
            gcs_sign_key: None,
            station: None,
            record: true,
            tum: false,
            compression: Default::default(),
            plots: true,
            progress: false,
            stop: Arc::new(AtomicBool::new(false)),
        }
    }
}

/// Runs a scenario to the end (or until stopped) and returns what it measured. Writes
/// `run.mcap` (when recording) and `truth.tum` (with [`RunOptions::tum`]) into
/// `opts.out_dir`; other outputs are written by [`crate::outputs`].
///
/// When the run fails after its recording began (a full disk, an unwritable folder), the
/// unfinished recording is renamed `run.incomplete.mcap` (`sartwin recover` reads it), so no
/// `run.mcap` is left that looks like a finished run.
pub fn run(s: &Scenario, opts: &RunOptions) -> anyhow::Result<RunData> {
    let path = opts.out_dir.join("run.mcap");
    let aside = opts.out_dir.join("run.incomplete.mcap");
    let tum = opts.out_dir.join("truth.tum");
    let estimate_tum = opts.out_dir.join("estimate.tum");
    let mut replaced = Vec::new();
    if opts.record {
        replaced.extend([&path, &aside]);
    }
    if opts.tum {
        replaced.extend([&tum, &estimate_tum]);
    }
    // This run replaces them; a run.mcap seen after a failure is then this run's. (A link
    // is the user's way to put the recording elsewhere: it is written through.)
    for p in replaced {
        if std::fs::symlink_metadata(p).is_ok_and(|m| m.is_file()) {
            std::fs::remove_file(p).with_context(|| format!("removing the previous {}", p.display()))?;
        }
    }
    let result = Run::new(s, opts).and_then(|mut r| match r.drive() {
        Ok(()) => r.finish(),
        Err(e) => {
            drop(r);
            Err(e)
        }
    });
    result.map_err(|e| {
        if opts.record && std::fs::rename(&path, &aside).is_ok() {
            e.context(format!("the recording so far is {} (sartwin recover reads it)", aside.display()))
        } else {
            e
        }
    })
}

/// The periods of the periodic tasks.
struct Periods {
    physics: SimDuration,
    autopilot: SimDuration,
    copilot: SimDuration,
    record: SimDuration,
    flush: SimDuration,
}

/// The autopilot and the links around it.
struct Vehicle {
    ap: Autopilot,
    /// Its link to the copilot.
    cpn: LinkId,
    /// Its link to a ground station, in runs with one.
    gcs: Option<LinkId>,
    /// Without an EKF it flies on truth plus errors, fed to it as an external solution.
    truth_nav: Option<crate::estimator::TruthWithErrors>,
    motors: MotorCommands,
}

/// The in-memory companion link and the GCS edge, with their outages.
struct Links {
    to_ap: Pipe,
    to_cp: Pipe,
    gcs: Option<GcsEdge>,
    /// Datagrams the GCS edge dropped over its per-loop limit.
    gcs_dropped: u64,
    companion_down_until: Option<SimTime>,
    gcs_down_until: Option<SimTime>,
}

impl Links {
    fn down(until: Option<SimTime>, t: SimTime) -> bool {
        until.is_some_and(|u| t < u)
    }
}

/// One run in progress.
struct Run<'a> {
    s: &'a Scenario,
    opts: &'a RunOptions,
    frame: LocalFrame,
    simu: sim::Sim,
    truth: TruthState,
    t: SimTime,
    end: SimTime,
    home: Vector3<f64>,
    waypoints: Vec<Vector3<f64>>,
    periods: Periods,
    sched: Scheduler,
    vehicle: Vehicle,
    copilot: Copilot,
    links: Links,
    sensing: Sensing,
    cameras: Option<Cameras>,
    rec: Option<Recording>,
    /// truth.tum, written as the run goes (with [`RunOptions::tum`]).
    tum: Option<crate::outputs::TumWriter>,
    /// estimate.tum, the copilot's estimate beside it (with a navigation filter).
    estimate_tum: Option<crate::outputs::TumWriter>,
    /// The copilot's navigation against the truth (with a navigation filter).
    nav: Option<crate::navstats::NavStats>,
    /// The copilot's victim search against the truth (with `[copilot.thermal]`).
    search: Option<crate::victims::SearchStats>,
    /// The mapping camera's true poses by image time, ns (with `[copilot.mapping]`).
    mapping_truth: Option<std::collections::BTreeMap<u64, copilot::mapping::CameraPose>>,
    /// The thermal camera's true poses by frame time, ns (with `[copilot.thermal_map]`).
    thermal_truth: Option<std::collections::BTreeMap<u64, copilot::mapping::CameraPose>>,
    /// The copilot's in-flight maps, scored as they come.
    in_flight_maps: Vec<crate::map::InFlightMap>,
    stats: Stats,
    /// Deliveries for the autopilot's estimator since its last loop.
    ap_inbox: Vec<Delivery>,
    /// Deliveries for the copilot since its last loop.
    cp_inbox: Vec<Delivery>,
    /// The wall time spent inside the copilot's `feed` and `update` so far
    /// ([`RunData::copilot_wall_s`]).
    copilot_wall: std::time::Duration,
    /// What the sensors produced this tick (kept to reuse its room).
    sensed: Vec<SensingOutput>,
    progress: Progress,
}

impl Run<'_> {
    /// Pops tasks until the run ends.
    fn drive(&mut self) -> anyhow::Result<()> {
        while let Some(Due { at, due, task }) = self.sched.pop() {
            match task {
                Task::Physics => self.physics(at),
                Task::Event(i) => self.event(at, i),
                Task::Sensors => self.sensors(at)?,
                Task::Cameras => self.cameras(at)?,
                Task::Autopilot => self.autopilot(at)?,
                Task::Copilot => self.copilot(at)?,
                Task::Record => self.record(at)?,
                Task::Flush => {
                    if let Some(r) = self.rec.as_mut() {
                        r.flush()?;
                    }
                }
                Task::EndOfTick => {
                    if self.end_of_tick(at) {
                        return Ok(());
                    }
                }
            }
            let period = match task {
                Task::Physics if at < self.end => Some(self.periods.physics),
                Task::Sensors | Task::Cameras | Task::EndOfTick => Some(self.periods.physics),
                Task::Autopilot => Some(self.periods.autopilot),
                Task::Copilot => Some(self.periods.copilot),
                Task::Record => Some(self.periods.record),
                Task::Flush => Some(self.periods.flush),
                Task::Physics | Task::Event(_) => None,
            };
            if let Some(p) = period {
                self.sched.reschedule(at, due + p, task);
            }
        }
        Ok(())
    }

    fn physics(&mut self, at: SimTime) {
        self.simu.step(&self.vehicle.motors);
        self.t = self.simu.time();
        debug_assert_eq!(self.t, at, "the physics clock and the scheduler agree");
        self.truth = self.simu.truth();
    }

    /// A scenario event, noted in the run's events.
    fn event(&mut self, t: SimTime, i: usize) {
        let e = &self.s.events[i];
        let (_, until) = e.window();
        let text = match e {
            EventSpec::LinkLoss { link: LinkName::Gcs, .. } => {
                self.links.gcs_down_until = Some(until);
                "event: gcs link lost".to_string()
            }
            EventSpec::LinkLoss { link: LinkName::Companion, .. } => {
                self.links.companion_down_until = Some(until);
                "event: companion link lost".to_string()
            }
            EventSpec::SensorFault { sensor, fault, duration_s, .. } => format!(
                "event: {fault:?} fault on {sensor} for {}",
                if *duration_s > 0.0 { format!("{duration_s} s") } else { "the rest of the run".into() }
            ),
            EventSpec::Param { name, value, .. } => match self.vehicle.ap.params.set(name, *value) {
                Ok(v) => format!("event: param {name} = {v}"),
                Err(err) => format!("event: param {name} refused: {err}"),
            },
        };
        self.stats.event(t, &text);
    }

    /// Steps the sensors and fans their deliveries out to the sinks.
    fn sensors(&mut self, t: SimTime) -> anyhow::Result<()> {
        let mut outputs = std::mem::take(&mut self.sensed);
        self.sensing.step(t, &self.truth, &self.simu.world, &self.frame, &mut outputs);
        for out in outputs.drain(..) {
            match out {
                SensingOutput::Landmarks(at, truth) => {
                    if let Some(r) = self.rec.as_mut() {
                        r.landmarks(at, &truth)?;
                    }
                }
                SensingOutput::Delivered(d) => self.fan_out(d)?,
            }
        }
        self.sensed = outputs;
        Ok(())
    }

    /// One delivery to every sink that takes it.
    fn fan_out(&mut self, d: Delivery) -> anyhow::Result<()> {
        self.stats.delivery(&d, &self.truth, &self.frame);
        if let Some(r) = self.rec.as_mut() {
            r.delivery(&d)?;
        }
        self.deliver_to_copilot(d.sensor, d.delivered_at, || d.message.clone());
        let for_estimator = matches!(d.sensor, SensorId::Imu | SensorId::Baro | SensorId::Mag | SensorId::Gnss);
        if self.vehicle.truth_nav.is_none() && for_estimator {
            self.ap_inbox.push(d);
        }
        Ok(())
    }

    /// A sensor's message to the copilot, when the sensor is wired to it: delivered at
    /// `time` plus the wiring's latency.
    fn deliver_to_copilot(&mut self, sensor: SensorId, time: SimTime, message: impl FnOnce() -> SensorMessage) {
        if !self.s.copilot.sensors.contains(&sensor) {
            return;
        }
        let mut delivered_at = time;
        if let Some(ms) = self.s.copilot.latency_ms.get(&sensor) {
            delivered_at += SimDuration::from_secs_f64(ms / 1000.0);
        }
        self.cp_inbox.push(Delivery { sensor, delivered_at, message: message() });
    }

    fn cameras(&mut self, t: SimTime) -> anyhow::Result<()> {
        let Some(c) = self.cameras.as_mut() else { return Ok(()) };
        let mut shots: Vec<CameraShot> = Vec::new();
        c.step(t, &self.truth, &self.simu.world, &mut shots)?;
        let estimate = self.vehicle.ap.nav();
        for shot in &shots {
            self.stats.camera(shot);
            if let Some(r) = self.rec.as_mut() {
                r.camera(t, shot, estimate.as_ref(), &self.frame)?;
            }
            if let CameraShot::Mapping { image, pose, .. } = shot {
                if let Some(m) = self.mapping_truth.as_mut() {
                    m.insert(image.time.0, crate::map::camera_pose(pose));
                }
                self.deliver_to_copilot(SensorId::Mapping, image.time, || SensorMessage::Image(image.clone()));
            }
            if let CameraShot::Thermal { shot, pose, .. } = shot {
                if let Some(m) = self.thermal_truth.as_mut() {
                    m.insert(shot.frame.time.0, crate::map::camera_pose(pose));
                }
                if let Some(s) = self.search.as_mut() {
                    s.seen(&shot.truth);
                }
                self.deliver_to_copilot(SensorId::Thermal, shot.frame.time, || {
                    SensorMessage::Thermal(Box::new(shot.frame.clone()))
                });
            }
        }
        Ok(())
    }

    /// The autopilot's loop: bytes in (companion link, GCS), estimator inputs, update,
    /// bytes and events out.
    fn autopilot(&mut self, t: SimTime) -> anyhow::Result<()> {
        let v = &mut self.vehicle;
        for f in self.links.to_ap.receive(t) {
            v.ap.receive(v.cpn, &f, t);
        }
        self.receive_gcs(t)?;
        let v = &mut self.vehicle;
        for d in self.ap_inbox.drain(..) {
            match &d.message {
                SensorMessage::Imu(s) => v.ap.feed_estimator(EstimatorInput::Imu(s)),
                SensorMessage::Baro(s) => v.ap.feed_estimator(EstimatorInput::Baro(s)),
                SensorMessage::Mag(s) => v.ap.feed_estimator(EstimatorInput::Mag(s)),
                SensorMessage::Gnss(ep) => {
                    if let Some(f) = &ep.fix {
                        v.ap.feed_estimator(EstimatorInput::GnssFix(f));
                    }
                }
                _ => {}
            }
        }
        v.motors = match v.truth_nav.as_mut() {
            Some(stand_in) => stand_in.drive(&mut v.ap, t, &self.truth),
            None => v.ap.update(t, &crate::estimator::power_module(&self.truth.battery)),
        };
        let releases = v.ap.take_gripper_releases();
        let out = v.ap.take_outgoing(v.cpn);
        if let Some(r) = self.rec.as_mut() {
            r.mavlink(Link::Companion, Direction::ToCopilot, t, &out)?;
        }
        for at in releases {
            self.drop_payload(at)?;
        }
        let cpn_down = Links::down(self.links.companion_down_until, t);
        for f in out {
            self.links.to_cp.send(t, f, cpn_down);
        }
        self.send_gcs(t)?;
        for e in self.vehicle.ap.take_events() {
            self.stats.event(e.time, &e.text);
            if let Some(r) = self.rec.as_mut() {
                r.event(e.time, Source::Autopilot, e.severity, &e.text)?;
            }
        }
        let st = self.vehicle.ap.status();
        self.stats.autopilot(t, &st, &self.truth, &self.waypoints);
        Ok(())
    }

    /// The gripper opened: the payload falls from where the vehicle truly is, with its
    /// velocity, in the wind; where it lands is scored against the victims.
    fn drop_payload(&mut self, at: SimTime) -> anyhow::Result<()> {
        let (p, v) = (self.truth.p_in_ned, self.truth.v_in_ned);
        let g = self.simu.gravity_mps2();
        let landing = sim::payload::fall(p, v, &self.simu.world, &self.simu.wind, g, &self.s.vehicle.payload);
        let text = match self.search.as_mut() {
            Some(s) => s.lifejacket(at.as_secs_f64(), &p, landing),
            None => match landing {
                Some(l) => {
                    format!("payload: landed at {:.1}, {:.1} m after {:.1} s", l.p_in_ned.x, l.p_in_ned.y, l.fall_s)
                }
                None => "payload: fell onto nothing".into(),
            },
        };
        self.stats.event(at, &text);
        if let Some(r) = self.rec.as_mut() {
            r.event(at, Source::World, 6, &text)?;
        }
        Ok(())
    }

    /// The datagrams the GCS edge has (none while the GCS link is down); only the frames
    /// the autopilot accepted are recorded.
    fn receive_gcs(&mut self, t: SimTime) -> anyhow::Result<()> {
        let (Some(edge), Some(l)) = (self.links.gcs.as_mut(), self.vehicle.gcs) else { return Ok(()) };
        let down = Links::down(self.links.gcs_down_until, t);
        let (ap, rec) = (&mut self.vehicle.ap, &mut self.rec);
        let over = edge.receive(t, |bytes| {
            if down {
                return Ok(0);
            }
            let accepted = ap.receive_datagram(l, bytes, t);
            if let Some(r) = rec.as_mut() {
                r.mavlink(Link::Gcs, Direction::ToAutopilot, t, &accepted)?;
            }
            Ok(accepted.len())
        })?;
        self.links.gcs_dropped += over;
        Ok(())
    }

    fn send_gcs(&mut self, t: SimTime) -> anyhow::Result<()> {
        let (Some(edge), Some(l)) = (self.links.gcs.as_mut(), self.vehicle.gcs) else { return Ok(()) };
        let out = self.vehicle.ap.take_outgoing(l);
        if let Some(r) = self.rec.as_mut() {
            r.mavlink(Link::Gcs, Direction::ToGcs, t, &out)?;
        }
        if !Links::down(self.links.gcs_down_until, t) {
            edge.send(t, &out);
        }
        Ok(())
    }

    /// The copilot's loop: bytes and sensor messages in, update, bytes and events out.
    fn copilot(&mut self, t: SimTime) -> anyhow::Result<()> {
        for f in self.links.to_cp.receive(t) {
            self.copilot.receive(&f, t);
        }
        // What has arrived by now, in order; later deliveries (a wired sensor's latency)
        // wait.
        let mut later = Vec::new();
        let inside = std::time::Instant::now();
        for d in self.cp_inbox.drain(..) {
            if d.delivered_at <= t {
                self.copilot.feed(&d);
            } else {
                later.push(d);
            }
        }
        self.cp_inbox = later;
        self.copilot.update(t);
        self.copilot_wall += inside.elapsed();
        for o in self.copilot.take_outputs() {
            if let (copilot::Output::Thermal(th), Some(s)) = (&o, self.search.as_mut()) {
                s.output(th);
            }
            if let (copilot::Output::Map(m), Some(truth)) = (&o, &self.mapping_truth)
                && let Some(mapper) = self.copilot.mapper()
            {
                let checkpoints = crate::map::checkpoints(self.s, &self.frame, truth, mapper, &m.map, &[]);
                self.in_flight_maps.push(crate::map::InFlightMap::new(m, checkpoints.as_ref()));
            }
            if let copilot::Output::Estimate(e) = &o {
                if e.time == t
                    && let Some(n) = self.nav.as_mut()
                {
                    // The truth's height above the surface below, when the estimate has one.
                    let depth = e.height_above_surface_m.and_then(|_| {
                        let down = nalgebra::Vector3::new(0.0, 0.0, 1.0);
                        self.simu.world.cast_ray_m(&self.truth.p_in_ned, &down, 200.0)
                    });
                    n.estimate(e, &self.truth, depth);
                }
                if let Some(w) = self.estimate_tum.as_mut() {
                    w.push(&estimate_sample(e, &self.frame));
                }
            }
            if let Some(r) = self.rec.as_mut() {
                r.copilot_output(&o, &self.frame)?;
            }
        }
        let out = self.copilot.take_outgoing();
        if let Some(r) = self.rec.as_mut() {
            r.mavlink(Link::Companion, Direction::ToAutopilot, t, &out)?;
        }
        let cpn_down = Links::down(self.links.companion_down_until, t);
        for f in out {
            self.links.to_ap.send(t, f, cpn_down);
        }
        for (et, text) in self.copilot.take_events() {
            self.stats.event(et, &text);
            if let Some(r) = self.rec.as_mut() {
                r.event(et, Source::Copilot, 6, &text)?;
            }
        }
        Ok(())
    }

    /// The truth trajectory, and with a recording the truth, the autopilot's status and
    /// its estimate.
    fn record(&mut self, t: SimTime) -> anyhow::Result<()> {
        let sample = self.stats.sample(t, &self.truth, self.home.z);
        if let Some(w) = self.tum.as_mut() {
            w.push(&sample);
        }
        if let Some(r) = self.rec.as_mut() {
            let ap = &self.vehicle.ap;
            r.tick(t, &self.truth, &self.frame, &ap.status(), &self.vehicle.motors, ap.nav().as_ref())?;
        }
        Ok(())
    }

    /// After every tick: whether to stop, real-time pacing, progress. True: stop.
    fn end_of_tick(&mut self, t: SimTime) -> bool {
        if self.opts.stop.load(Ordering::Relaxed) {
            self.stats.data.interrupted = true;
            return true;
        }
        let landed_for_a_second = self.stats.data.finished_at_s.is_some_and(|f| t.as_secs_f64() > f + 1.0);
        if self.s.run.stop_when_landed && landed_for_a_second && !self.opts.realtime {
            return true;
        }
        if self.opts.realtime {
            let target =
                self.progress.wall0 + std::time::Duration::from_secs_f64(t.as_secs_f64() / self.opts.speed.max(0.01));
            let now = Instant::now();
            if target > now + std::time::Duration::from_millis(2) {
                std::thread::sleep(target - now);
            }
        }
        if self.progress.due() {
            let st = self.vehicle.ap.status();
            let alt_m = self.home.z - self.truth.p_in_ned.z;
            self.progress.show(t, &st, alt_m, &copilot_state(&self.copilot));
        }
        t >= self.end
    }

    /// What the run measured, once it has ended; closes the recording.
    fn finish(self) -> anyhow::Result<RunData> {
        self.progress.finish(self.t);
        let mut stats = self.stats;
        stats.dropouts(self.sensing.dropouts());
        let mut data = stats.data;
        let truth = self.simu.truth();
        data.sim_time_s = self.t.as_secs_f64();
        data.wall_time_s = self.progress.wall0.elapsed().as_secs_f64();
        data.copilot_wall_s = self.copilot_wall.as_secs_f64();
        data.collisions = truth.collisions;
        data.ditched = self.simu.ditched();
        data.final_p = [truth.p_in_ned.x, truth.p_in_ned.y, truth.p_in_ned.z];
        let down = truth.ned_from_body * nalgebra::Vector3::z();
        data.final_tilt_deg = down.z.clamp(-1.0, 1.0).acos().to_degrees();
        let ap = &self.vehicle.ap;
        data.final_mode = ap.status().mode.name().to_string();
        data.copilot_state = copilot_state(&self.copilot);
        data.copilot_inputs = self.copilot.inputs().clone();
        data.items_reached = self.copilot.link.progress.reached.clone();
        data.battery_used_mah = truth.battery.consumed_mah;
        data.companion_frames = (self.links.to_ap.delivered, self.links.to_cp.delivered);
        data.gcs =
            self.vehicle.gcs.and_then(|l| Some((ap.link_stats(l)?, ap.parse_stats(l)?))).map(|(s, p)| GcsCounts {
                frames_accepted: s.frames_in,
                frames_sent: s.frames_out,
                refused_crc: p.crc_errors,
                refused_unknown_id: p.unknown_ids,
                refused_signature: s.refused_signature,
                refused_undecodable: s.decode_errors,
                refused_values: s.refused_values,
                datagrams_dropped: self.links.gcs_dropped,
                unrecorded_frames: self.rec.as_ref().map_or(0, |r| r.unrecorded(Link::Gcs)),
            });
        // The map is made before the recording closes: it is recorded too.
        let mut rec = self.rec;
        if let Some(truth) = &self.mapping_truth {
            let mapper = self.copilot.mapper();
            let (mut summary, map) = crate::map::at_end_of_run(
                self.s,
                &self.frame,
                truth,
                mapper,
                &self.opts.out_dir,
                self.opts.seed.unwrap_or(self.s.run.seed),
            )?;
            summary.in_flight = self.in_flight_maps;
            if let (Some(r), Some(map)) = (rec.as_mut(), &map) {
                r.map(self.t, map, &self.frame)?;
            }
            data.map = Some(summary);
        }
        if let Some(truth) = &self.thermal_truth {
            let mapper = self.copilot.thermal_mapper();
            let (summary, map) =
                crate::map::thermal_at_end_of_run(self.s, &self.frame, truth, mapper, &self.opts.out_dir)?;
            if let (Some(r), Some(map)) = (rec.as_mut(), &map) {
                r.map_on("/copilot/thermal_map", self.t, map, &self.frame)?;
            }
            data.thermal_map = Some(summary);
        }
        if let Some(r) = rec {
            if let Some(c) = data.cameras.as_mut() {
                c.recorded = r.thermal_recorded;
            }
            data.mcap_messages = r.messages();
            r.finish()?;
        }
        if let Some(w) = self.tum {
            w.finish()?;
        }
        if let Some(w) = self.estimate_tum {
            w.finish()?;
        }
        if let Some(n) = &self.nav {
            let fixes: Vec<f64> = data.gnss.iter().filter_map(|g| g.fix_error_m.map(|e| e.0)).collect();
            let receiver =
                (!fixes.is_empty()).then(|| (fixes.iter().map(|e| e * e).sum::<f64>() / fixes.len() as f64).sqrt());
            let late = self.copilot.nav.as_ref().map_or(0, |c| c.too_late);
            let mut summary = n.summary(receiver, late);
            summary.sensor_table = self.copilot.nav.as_ref().map(|c| c.status_table(self.t));
            data.nav = Some(summary);
            data.nav_rows = n.rows.to_vec();
        }
        let end_s = self.t.as_secs_f64();
        data.search = self.search.map(|s| s.finish(end_s));
        data.events.sort_by(|a, b| a.0.total_cmp(&b.0));
        Ok(data)
    }
}

/// An estimate as a TUM trajectory sample in the world's frame.
pub fn estimate_sample(e: &msgs::nav::NavEstimate, frame: &LocalFrame) -> crate::stats::Sample {
    let lla = msgs::geo::Lla::from_deg(e.lat_deg, e.lon_deg, e.alt_m);
    let p = frame.ned_from_lla(&lla);
    let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        e.q_wxyz[0],
        e.q_wxyz[1],
        e.q_wxyz[2],
        e.q_wxyz[3],
    ));
    let q = navcore::ins::attitude_in_frame(&lla, &q, frame);
    let v = Vector3::from(e.v_ned_mps);
    crate::stats::Sample {
        t_s: e.time.as_secs_f64(),
        p: p.into(),
        q: [q.i, q.j, q.k, q.w],
        speed_mps: v.xy().norm(),
        alt_m: -p.z,
    }
}

/// The copilot's state, with a note when the autopilot's heartbeat is missing.
fn copilot_state(c: &Copilot) -> String {
    let s = state_name(c.link.state());
    if c.link.heartbeat_lost() { format!("{s} (no autopilot heartbeat)") } else { s }
}

/// A readable name of a copilot state.
pub fn state_name(s: &LinkState) -> String {
    match s {
        LinkState::Failed(why) => format!("Failed: {why}"),
        other => format!("{other:?}"),
    }
}

/// The terminal's progress bar (only on a terminal, never in CI).
struct Progress {
    bar: Option<indicatif::ProgressBar>,
    wall0: Instant,
    last: Instant,
    duration_s: f64,
}

impl Progress {
    fn new(opts: &RunOptions, duration_s: f64) -> Progress {
        use std::io::IsTerminal;
        let shown = opts.progress && std::io::stderr().is_terminal() && std::env::var_os("CI").is_none();
        let bar = shown.then(|| {
            let b = indicatif::ProgressBar::new((duration_s * 10.0) as u64);
            if let Ok(style) = indicatif::ProgressStyle::with_template("{bar:30} {msg}") {
                b.set_style(style);
            }
            b
        });
        Progress { bar, wall0: Instant::now(), last: Instant::now(), duration_s }
    }

    /// True when a bar is shown and its last update is 200 ms old (at most five updates a
    /// second).
    fn due(&self) -> bool {
        self.bar.is_some() && self.last.elapsed().as_millis() > 200
    }

    fn show(&mut self, t: SimTime, st: &flight::AutopilotStatus, alt_m: f64, copilot: &str) {
        let Some(b) = &self.bar else { return };
        self.last = Instant::now();
        b.set_position((t.as_secs_f64() * 10.0) as u64);
        let rtf = t.as_secs_f64() / self.wall0.elapsed().as_secs_f64().max(1e-9);
        b.set_message(format!(
            "t {:.1} / {:.0} s  {:.0}x real time  {}{}  alt {:.1} m  copilot {}",
            t.as_secs_f64(),
            self.duration_s,
            rtf,
            st.mode.name(),
            if st.armed { " armed" } else { "" },
            alt_m,
            copilot
        ));
    }

    /// Fills the bar to where the run ended (it ends early once landed): 100%.
    fn finish(&self, t: SimTime) {
        if let Some(b) = &self.bar {
            let end = (t.as_secs_f64() * 10.0) as u64;
            b.set_length(end.max(1));
            b.set_position(end.max(1));
            b.finish();
        }
    }
}
