//! The simulated sensor suite of a run (the cameras are in [`crate::cameras`]): builds the
//! sensors a scenario switches on, steps them with the truth, passes each output through
//! the sensor's fault outlet ([`sensors_sim::faults::Outlet`]) and returns what is
//! delivered, for the scheduler to fan out to its sinks.
//!
//! Each sensor always produces its sample (so its noise stream never depends on faults);
//! the outlet then drops, alters, freezes or delays what is delivered. Deliveries keep
//! their time of validity and carry their arrival time.

use crate::schema::{EventSpec, Scenario};
use msgs::geo::LocalFrame;
use msgs::seed::stream_seed;
use msgs::sensors::{Delivery, SensorId, SensorMessage};
use msgs::state::TruthState;
use msgs::{SimDuration, SimTime};
use sensors_sim::faults::{Outlet, ScheduledFault};
use sensors_sim::laser::{Laser, LaserParams};
use sensors_sim::stereo::{LandmarkTruth, Stereo};

/// What one step of the suite produced, in the order it happened.
#[derive(Debug, Clone, PartialEq)]
pub enum SensingOutput {
    /// The landmarks behind a stereo frame, at its exposure: truth, so recorded whatever
    /// the faults do to the frame's delivery.
    Landmarks(SimTime, Vec<LandmarkTruth>),
    /// A message delivered by its outlet.
    Delivered(Delivery),
}

/// The sensor suite.
pub struct Sensing {
    imu: Option<sensors_sim::imu::Imu>,
    baro: Option<sensors_sim::baro::Baro>,
    mag: Option<sensors_sim::mag::Mag>,
    gnss: Option<sensors_sim::gnss::Gnss>,
    lasers: Vec<(Laser, SensorId)>,
    stereo: Option<Stereo>,
    /// One per sensor switched on, in [`SensorId`] order (the order deliveries go out).
    outlets: Vec<Outlet>,
    utc_start_s: u64,
    origin_alt_m: f64,
    dt_phys_s: f64,
}

/// The faults the scenario's events schedule on `sensor`, in the file's order.
fn faults_of(s: &Scenario, sensor: SensorId) -> Vec<ScheduledFault> {
    s.events
        .iter()
        .filter_map(|e| match e {
            EventSpec::SensorFault { sensor: on, fault, .. } if *on == sensor => {
                let (start, end) = e.window();
                Some(ScheduledFault { spec: fault.clone(), start, end })
            }
            _ => None,
        })
        .collect()
}

impl Sensing {
    /// The sensors `s` switches on, with their faults.
    pub fn new(
        s: &Scenario,
        seed: u64,
        utc_start_s: u64,
        dt_phys: SimDuration,
        world: &sim::World,
    ) -> anyhow::Result<Sensing> {
        let outlet = |sensor: SensorId| {
            Outlet::new(sensor, faults_of(s, sensor), stream_seed(seed, &format!("faults/{sensor}")))
        };
        let mut outlets = Vec::new();
        let imu = s.sensors.imu.clone().map(|p| {
            outlets.push(outlet(SensorId::Imu).with_full_scale(p.gyro_range_rad_s, p.accel_range_mps2));
            let origin = crate::build::origin(s);
            let g = msgs::geo::normal_gravity_mps2(&origin);
            sensors_sim::imu::Imu::new(p, stream_seed(seed, "imu")).on_earth(origin, g)
        });
        let baro = s.sensors.baro.clone().map(|p| {
            outlets.push(outlet(SensorId::Baro));
            sensors_sim::baro::Baro::new(p, stream_seed(seed, "baro"))
        });
        let mag = s.sensors.mag.clone().map(|p| {
            outlets.push(outlet(SensorId::Mag));
            sensors_sim::mag::Mag::new(p, stream_seed(seed, "mag"))
        });
        let gnss = s.sensors.gnss.clone().map(|p| {
            outlets.push(outlet(SensorId::Gnss));
            sensors_sim::gnss::Gnss::new(p, stream_seed(seed, "gnss"))
        });
        let mut lasers = Vec::new();
        if let Some(p) = s.sensors.laser_forward.clone() {
            outlets.push(outlet(SensorId::LaserForward));
            lasers.push((Laser::new("forward", p, stream_seed(seed, "laser/forward")), SensorId::LaserForward));
        }
        if let Some(p) = s.sensors.laser_down_params() {
            let p = p.map_err(|e| anyhow::anyhow!("sensors.laser_down: {e}"))?;
            outlets.push(outlet(SensorId::LaserDown));
            lasers.push((Laser::new("down", p, stream_seed(seed, "laser/down")), SensorId::LaserDown));
        }
        let stereo = s.sensors.stereo.clone().map(|p| {
            outlets.push(outlet(SensorId::Stereo));
            let cal = sensors_sim::stereo::vi_sensor_calibration();
            Stereo::new(p, &cal, world, stream_seed(seed, "stereo"))
        });
        Ok(Sensing {
            imu,
            baro,
            mag,
            gnss,
            lasers,
            stereo,
            outlets,
            utc_start_s,
            origin_alt_m: s.world.origin.alt_m,
            dt_phys_s: dt_phys.as_secs_f64(),
        })
    }

    fn outlet(&mut self, sensor: SensorId) -> Option<&mut Outlet> {
        self.outlets.iter_mut().find(|o| o.sensor() == sensor)
    }

    fn offer(&mut self, sensor: SensorId, t: SimTime, msg: SensorMessage) {
        if let Some(o) = self.outlet(sensor) {
            o.offer(t, msg);
        }
    }

    /// The mount of each laser: its sensor and parameters.
    pub fn lasers(&self) -> impl Iterator<Item = (SensorId, &LaserParams)> + '_ {
        self.lasers.iter().map(|(l, id)| (*id, l.params()))
    }

    /// Messages each sensor has lost to faults so far.
    pub fn dropouts(&self) -> impl Iterator<Item = (SensorId, u64)> + '_ {
        self.outlets.iter().map(|o| (o.sensor(), o.dropped()))
    }

    /// Steps every sensor after the physics step that ended at `t`, appending to `out` what
    /// was produced and delivered.
    pub fn step(
        &mut self,
        t: SimTime,
        truth: &TruthState,
        world: &sim::World,
        frame: &LocalFrame,
        out: &mut Vec<SensingOutput>,
    ) {
        self.sample_inertial(t, truth);
        if self.gnss.as_ref().is_some_and(|g| g.due(t)) {
            let (north, east) = (truth.p_in_ned.x, truth.p_in_ned.y);
            let (jam, spoof) =
                self.outlet(SensorId::Gnss).map_or((0.0, Default::default()), |o| o.gnss_interference(t, north, east));
            if let Some(gnss) = self.gnss.as_mut() {
                gnss.set_interference(jam, spoof);
                let ep = gnss.epoch(t, self.utc_start_s as f64, truth, world, frame);
                self.offer(SensorId::Gnss, t, SensorMessage::Gnss(Box::new(ep)));
            }
        }
        let mut scans = Vec::new();
        for (laser, id) in self.lasers.iter_mut() {
            if laser.due(t) {
                scans.push((*id, laser.scan(t, truth, world)));
            }
        }
        for (id, scan) in scans {
            self.offer(id, t, SensorMessage::Laser(scan));
        }
        if let Some(st) = self.stereo.as_mut()
            && st.due(t)
        {
            let f = st.frame(t, truth, world);
            out.push(SensingOutput::Landmarks(t, st.truth().to_vec()));
            self.offer(SensorId::Stereo, t, SensorMessage::Stereo(f));
        }
        for o in &mut self.outlets {
            while let Some(d) = o.pop_due(t) {
                out.push(SensingOutput::Delivered(d));
            }
        }
    }

    /// The IMU (which integrates every physics step), the barometer and the magnetometer.
    fn sample_inertial(&mut self, t: SimTime, truth: &TruthState) {
        if let Some(imu) = self.imu.as_mut() {
            imu.accumulate(truth, self.dt_phys_s);
            if imu.due(t) {
                let s = imu.sample(t);
                self.offer(SensorId::Imu, t, SensorMessage::Imu(s));
            }
        }
        if let Some(baro) = self.baro.as_mut()
            && baro.due(t)
        {
            let s = baro.sample(t, self.origin_alt_m - truth.p_in_ned.z);
            self.offer(SensorId::Baro, t, SensorMessage::Baro(s));
        }
        if let Some(mag) = self.mag.as_mut()
            && mag.due(t)
        {
            let s = mag.sample(t, &truth.ned_from_body);
            self.offer(SensorId::Mag, t, SensorMessage::Mag(s));
        }
    }
}
