//! Building a run from its scenario: the world and vehicle, the autopilot and its links,
//! the copilot, the sensors and cameras, the sinks, and the first entry of every task.

use super::{Links, Periods, Progress, Run, RunOptions, Vehicle};
use crate::build;
use crate::cameras::Cameras;
use crate::estimator::TruthWithErrors;
use crate::gcs::{GcsEdge, GcsUdp};
use crate::link::Pipe;
use crate::recording::Recording;
use crate::runner::schedule::{Scheduler, Task};
use crate::schema::{CopilotMode, MissionSpec, Scenario, WaypointSpec};
use crate::sensing::Sensing;
use crate::stats::Stats;
use anyhow::Context;
use copilot::{CompanionLink, CompanionMode, Copilot};
use flight::{Autopilot, AutopilotConfig, ExternalNav, LinkConfig};
use mavwire::SigningKey;
use msgs::geo::{LocalFrame, normal_gravity_mps2};
use msgs::mission::MissionItem;
use msgs::seed::stream_seed;
use msgs::{SimDuration, SimTime};
use nalgebra::Vector3;

/// The world and the vehicle on it, at rest where the scenario starts it.
fn vehicle_in_world(s: &Scenario, seed: u64, g: f64) -> anyhow::Result<sim::Sim> {
    let world = build::world(s, seed, g).map_err(|e| anyhow::anyhow!("{e}"))?;
    let wind = sim::Wind::new(build::wind_params(s), stream_seed(seed, "wind"));
    let battery = sim::Battery::new(build::battery_params(s));
    let [sn, se] = s.vehicle.start_ne_m;
    // On the highest surface under the start point (terrain, a roof), unless the scenario
    // names the height (e.g. 0 to start on the floor inside a building).
    let ground_up = s.vehicle.start_up_m.unwrap_or_else(|| world.surface_height_m(sn, se, 10_000.0).unwrap_or(0.0));
    let start = Vector3::new(sn, se, -ground_up);
    let yaw = s.vehicle.start_yaw_deg.to_radians();
    sim::Sim::new(world, build::quad_params(s), wind, battery, start, yaw, s.run.physics_rate_hz)
        .map_err(|e| anyhow::anyhow!("{e}"))
}

/// The autopilot on its estimator (the EKF on the scenario's sensors, or truth plus
/// errors), with its companion link and, for a ground station, its GCS link.
fn autopilot(
    s: &Scenario,
    opts: &RunOptions,
    seed: u64,
    frame: LocalFrame,
    g: f64,
    signing_epoch_ts: u64,
    companion_key: Option<SigningKey>,
) -> anyhow::Result<Vehicle> {
    let cfg = AutopilotConfig {
        origin: frame.origin(),
        gravity_mps2: g,
        // The autopilot is told the battery the vehicle carries (as a user sets
        // BATT_CAPACITY for their pack); `[params]` may still say otherwise.
        param_overrides: s
            .vehicle
            .battery_capacity_mah
            .filter(|_| !s.params.contains_key("BATT_CAPACITY"))
            .map(|c| ("BATT_CAPACITY".to_string(), c as f32))
            .into_iter()
            .chain(s.params.iter().map(|(k, v)| (k.clone(), *v)))
            .collect(),
        signing_epoch_ts,
    };
    let (estimator, truth_nav): (Box<dyn flight::StateEstimator>, _) = match &s.ekf {
        Some(p) => {
            let mut p = p.clone();
            if let Some(m) = &s.sensors.mag {
                p.declination_deg = m.declination_deg;
            }
            // The flight controller is configured with the receiver's antenna position.
            if let Some(gnss) = &s.sensors.gnss {
                p.gnss_antenna_m = gnss.antenna_position_m;
            }
            (Box::new(flight::Ekf::new(p, frame, g)), None)
        }
        None => {
            let stand_in = TruthWithErrors::new(s.estimator.clone(), stream_seed(seed, "estimator"));
            (Box::new(ExternalNav::default()), Some(stand_in))
        }
    };
    let mut ap = Autopilot::new(cfg, estimator).map_err(|e| anyhow::anyhow!("params: {e}"))?;
    let cpn = ap.add_link(LinkConfig { name: "companion".into(), signing: companion_key, link_id: 0 });
    let gcs = (opts.gcs.is_some() || opts.station.is_some())
        .then(|| ap.add_link(LinkConfig { name: "gcs".into(), signing: opts.gcs_sign_key.clone(), link_id: 1 }));
    Ok(Vehicle { ap, cpn, gcs, truth_nav, motors: Default::default() })
}

/// The UTC second of simulated time zero: the scenario's in lockstep runs (a seed gives one
/// file); the wall clock in real time, where a ground station compares signature
/// timestamps with its own clock.
fn utc_start_s(s: &Scenario, opts: &RunOptions) -> u64 {
    if !opts.realtime {
        return s.run.utc_start_unix_s;
    }
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(s.run.utc_start_unix_s)
}

fn links(s: &Scenario, opts: &RunOptions, seed: u64) -> anyhow::Result<Links> {
    let lat = SimDuration::from_secs_f64(s.link.latency_ms / 1000.0);
    let pipe = |name: &str| Pipe::new(lat, s.link.loss, s.link.bandwidth_bytes_s, stream_seed(seed, name));
    Ok(Links {
        to_ap: pipe("link/to_autopilot"),
        to_cp: pipe("link/to_copilot"),
        gcs: match (&opts.station, opts.gcs) {
            (Some(station), _) => Some(GcsEdge::InProcess(station.clone())),
            (None, Some(peer)) => Some(GcsEdge::Udp(GcsUdp::open(peer, opts.gcs_bind)?)),
            (None, None) => None,
        },
        gcs_dropped: 0,
        companion_down_until: None,
        gcs_down_until: None,
    })
}

/// The search the copilot plans (`[copilot.search_plan]`), when it has one: the lines, and
/// the mission that flies them (the scenario's take-off, speed and waypoints before them,
/// its end after them).
pub fn search_plan(s: &Scenario) -> anyhow::Result<Option<(copilot::mission::SearchPlan, MissionSpec)>> {
    let (Some(p), Some(cam), Some(th)) = (&s.copilot.search_plan, &s.sensors.thermal, &s.copilot.thermal) else {
        return Ok(None);
    };
    let height = p.alt_m + th.georef.plane_below_takeoff_m;
    let plan = copilot::mission::plan_search(p, &thermal_camera_model(cam), height, th.georef.min_depression_deg)
        .map_err(|e| anyhow::anyhow!("copilot.search_plan: {e}"))?;
    let lines = plan.points_ne_m.iter().enumerate().map(|(i, q)| WaypointSpec {
        ne_m: Some(*q),
        lat_deg: None,
        lon_deg: None,
        alt_m: p.alt_m,
        hold_s: 0.0,
        acceptance_m: 0.0,
        // The search's speed from its first point on (0: the mission's).
        speed_mps: if i == 0 { p.speed_mps } else { 0.0 },
    });
    let waypoints = s.mission.waypoints.iter().cloned().chain(lines).collect();
    Ok(Some((plan, MissionSpec { waypoints, lawnmower: None, ..s.mission.clone() })))
}

fn copilot(
    s: &Scenario,
    sysid: u8,
    items: Vec<MissionItem>,
    signing: Option<(SigningKey, u64)>,
    scan: Option<(u16, f64)>,
) -> Copilot {
    let mode = match s.copilot.mode {
        CopilotMode::Mission => CompanionMode::Mission,
        CopilotMode::Monitor => CompanionMode::Monitor,
    };
    let mut c = Copilot::new(CompanionLink::new(mode, sysid, items, signing));
    if let Some(cfg) = &s.copilot.nav {
        c = c.with_nav(copilot::Navigator::new(cfg.clone(), &s.copilot.sensors));
    }
    if let (Some(params), Some(cam)) = (&s.copilot.thermal, &s.sensors.thermal) {
        let model = thermal_camera_model(cam);
        c = c.with_search(copilot::thermal::VictimSearch::new(model, *params));
        // The rescue starts at the scan's last item, flying at the scan's height.
        if let (Some(r), Some((end, height))) = (&s.copilot.rescue, scan) {
            let origin = LocalFrame::new(build::origin(s));
            let zones = s.copilot.keep_out.iter().map(|z| {
                let footprint: Vec<_> =
                    z.polygon_ne_m.iter().map(|[n, e]| origin.lla_from_ned(&Vector3::new(*n, *e, 0.0))).collect();
                copilot::mission::KeepOut::new(&footprint, origin.origin().alt_m + z.top_m)
            });
            let rescue = copilot::mission::Rescue::new(*r, &model, end, height).with_keep_out(zones.collect());
            c = c.with_rescue(rescue);
        }
    }
    if let Some(m) = &s.copilot.mapping {
        let pitch = s.sensors.mapping.as_ref().and_then(|m| m.pitch_down_deg);
        c = c.with_mapping(crate::map::mapping_camera(pitch), *m);
    }
    if let (Some(p), Some(cam)) = (&s.copilot.thermal_map, &s.sensors.thermal) {
        c = c.with_thermal_map(thermal_camera_model(cam), *p);
    }
    c
}

/// The thermal camera as the copilot's calibration file has it: `K_tau`, the lens and the
/// mount of the camera a scenario flies.
pub fn thermal_camera_model(p: &sensors_sim::thermal::ThermalParams) -> copilot::thermal::CameraModel {
    let cal = p.camera.calibration();
    copilot::thermal::CameraModel {
        pinhole: cal.pinhole(),
        distortion: cal.lens(),
        lever_arm_m: Vector3::from(cal.position_m),
        body_from_camera: msgs::camera::body_from_camera(p.pitch_down_from_horizontal_deg),
    }
}

impl<'a> Run<'a> {
    /// Everything a run of `s` needs, before its first tick.
    pub(super) fn new(s: &'a Scenario, opts: &'a RunOptions) -> anyhow::Result<Run<'a>> {
        let seed = opts.seed.unwrap_or(s.run.seed);
        let frame = LocalFrame::new(build::origin(s));
        let g = normal_gravity_mps2(&frame.origin());
        let simu = vehicle_in_world(s, seed, g)?;
        let truth = simu.truth();
        let home = truth.p_in_ned;
        let utc_start_s = utc_start_s(s, opts);
        let signing_epoch = mavwire::signing_timestamp_from_unix_us(utc_start_s * 1_000_000);
        let companion_key = s
            .link
            .sign_key_hex
            .as_deref()
            .map(SigningKey::from_hex)
            .transpose()
            .map_err(|e| anyhow::anyhow!("link.sign_key_hex: {e}"))?;
        let vehicle = autopilot(s, opts, seed, frame, g, signing_epoch, companion_key.clone())?;
        let plan = search_plan(s)?;
        let spec = plan.as_ref().map_or(&s.mission, |(_, m)| m);
        let (items, planned) = build::mission(spec, &frame, &home).map_err(|e| anyhow::anyhow!("{e}"))?;
        let scan = plan.as_ref().zip(planned.last()).map(|((p, _), w)| (w.seq, p.height_m));
        let copilot = copilot(s, vehicle.ap.sysid(), items, companion_key.map(|k| (k, signing_epoch)), scan);
        let links = links(s, opts, seed)?;
        std::fs::create_dir_all(&opts.out_dir).with_context(|| format!("creating {}", opts.out_dir.display()))?;
        let sensing = Sensing::new(s, seed, utc_start_s, simu.dt(), &simu.world)?;
        let mut rec = if opts.record {
            let path = opts.out_dir.join("run.mcap");
            Some(Recording::create(
                &path,
                s,
                opts.gcs.is_some() || opts.station.is_some(),
                opts.compression,
                utc_start_s,
                sensing.lasers(),
            )?)
        } else {
            None
        };
        if let Some(r) = rec.as_mut() {
            r.world(&simu.world)?;
        }
        let cameras = Cameras::new(s, seed, &simu.world)?;
        let tum = if opts.tum { Some(crate::outputs::TumWriter::create(&opts.out_dir)?) } else { None };
        let with_nav = s.copilot.nav.is_some();
        let estimate_tum = match opts.tum && with_nav {
            true => Some(crate::outputs::TumWriter::create_named(&opts.out_dir, "estimate.tum")?),
            false => None,
        };
        let nav = with_nav.then(|| crate::navstats::NavStats::new(frame));
        let search =
            s.copilot.thermal.is_some().then(|| {
                crate::victims::SearchStats::new(s.thermal.victims.clone(), s.thermal.distractors.clone(), frame)
            });
        let waypoints: Vec<Vector3<f64>> = planned.iter().map(|w| w.p_in_ned).collect();
        let antenna = s.sensors.gnss.as_ref().map_or([0.0; 3], |g| g.antenna_position_m);
        let mut stats = Stats::new(&s.name, seed, home, &waypoints, antenna, cameras.as_ref().map(Cameras::describe));
        if let Some((p, _)) = &plan {
            let lines = p.points_ne_m.len() / 2;
            let text = format!(
                "copilot: search plan: {lines} lines {:.1} m apart (swath {:.1} m), {:.0} m long",
                p.spacing_m, p.swath_m, p.length_m
            );
            stats.event(SimTime::ZERO, &text);
        }
        let periods = Periods {
            physics: simu.dt(),
            autopilot: SimDuration::from_rate_hz(s.run.autopilot_rate_hz),
            copilot: SimDuration::from_rate_hz(s.run.copilot_rate_hz),
            record: SimDuration::from_rate_hz(s.run.record_rate_hz),
            flush: SimDuration::from_millis(1000),
        };
        let sched = first_entries(s, &periods, cameras.is_some());
        Ok(Run {
            s,
            opts,
            frame,
            end: SimTime::from_secs_f64(s.run.duration_s),
            t: SimTime::ZERO,
            truth,
            simu,
            home,
            waypoints,
            periods,
            sched,
            vehicle,
            copilot,
            links,
            sensing,
            cameras,
            rec,
            tum,
            estimate_tum,
            nav,
            search,
            mapping_truth: s.copilot.mapping.is_some().then(Default::default),
            in_flight_maps: Vec::new(),
            thermal_truth: s.copilot.thermal_map.is_some().then(Default::default),
            stats,
            ap_inbox: Vec::new(),
            cp_inbox: Vec::new(),
            copilot_wall: std::time::Duration::ZERO,
            sensed: Vec::new(),
            progress: Progress::new(opts, s.run.duration_s),
        })
    }
}

/// The first run of every task, and every scenario event (in time order, ties in the
/// file's order).
fn first_entries(s: &Scenario, p: &Periods, cameras: bool) -> Scheduler {
    let mut sched = Scheduler::new(p.physics);
    let first_tick = SimTime::ZERO + p.physics;
    sched.schedule(first_tick, Task::Physics);
    let mut events: Vec<(f64, usize)> = s.events.iter().enumerate().map(|(i, e)| (e.at_s(), i)).collect();
    events.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    for (at_s, i) in events {
        sched.schedule(SimTime::from_secs_f64(at_s), Task::Event(i));
    }
    sched.schedule(first_tick, Task::Sensors);
    if cameras {
        sched.schedule(first_tick, Task::Cameras);
    }
    sched.schedule(SimTime::ZERO, Task::Autopilot);
    sched.schedule(SimTime::ZERO, Task::Copilot);
    sched.schedule(SimTime::ZERO, Task::Record);
    sched.schedule(SimTime::ZERO + p.flush, Task::Flush);
    sched.schedule(first_tick, Task::EndOfTick);
    sched
}
