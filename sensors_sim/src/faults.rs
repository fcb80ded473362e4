//! Sensor faults, injected by the scenario's timed events: unplug and re-plug (the stream
//! stops and resumes, thesis 3.1's plug-and-play), random dropouts, bias steps, stuck
//! values, added latency with jitter, IMU saturation bursts, GNSS jamming (C/N0 falls,
//! optionally only inside a zone) and GNSS spoofing (the fix is dragged by an offset that
//! ramps up). Faults act on a sensor's output, never on its internal noise stream, so a
//! fault does not change the noise a sensor produces outside it.
//!
//! [`Outlet`] is where they act: it stands between a sensor and whoever consumes its
//! messages, applies the faults active when a message is produced, and holds it until it is
//! due (late deliveries never overtake earlier ones).

use msgs::sensors::{Delivery, SensorId, SensorMessage};
use msgs::{SimDuration, SimTime};
use nalgebra::Vector3;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Which IMU output a bias step acts on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ImuChannel {
    /// The gyroscopes, rad/s.
    Gyro,
    /// The accelerometers, m/s^2.
    Accel,
}

/// One fault (the `fault = { type = "...", ... }` of a `sensor_fault` event).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum FaultSpec {
    /// The sensor is unplugged: no output until the fault ends.
    Unplug,
    /// Each sample is lost with this probability.
    Dropout {
        /// Probability of losing a sample, 0..1.
        probability: f64,
    },
    /// A constant is added to the output: IMU `channel` "gyro" (rad/s) or "accel" (m/s^2),
    /// baro (`value[0]` Pa), mag (uT).
    BiasStep {
        /// The step, per axis.
        value: [f64; 3],
        /// For the IMU: `gyro` or `accel`.
        #[serde(default)]
        channel: Option<ImuChannel>,
    },
    /// The output freezes at its last value (timestamps go on).
    Stuck,
    /// Output is delivered late: `latency_ms` plus up to `jitter_ms` either way, in order.
    Latency {
        /// Mean added delay, ms.
        latency_ms: f64,
        /// Uniform jitter half-width, ms.
        #[serde(default)]
        jitter_ms: f64,
    },
    /// The IMU reads full scale on every axis (an impact or a vibration burst).
    Saturation,
    /// GNSS: C/N0 falls by `cn0_drop_db`, everywhere or only within `radius_m` of
    /// `center_ne_m` (falling off linearly to the edge).
    Jamming {
        /// C/N0 reduction at the centre, dB.
        cn0_drop_db: f64,
        /// Zone centre north, east, m.
        #[serde(default)]
        center_ne_m: Option<[f64; 2]>,
        /// Zone radius, m.
        #[serde(default)]
        radius_m: Option<f64>,
    },
    /// GNSS: the fix is pulled by `offset_ne_m` (plus `offset_up_m`), reached after
    /// `ramp_s` and held.
    Spoofing {
        /// Horizontal offset north, east, m.
        offset_ne_m: [f64; 2],
        /// Vertical offset, m.
        #[serde(default)]
        offset_up_m: f64,
        /// Time to reach the full offset, s.
        #[serde(default)]
        ramp_s: f64,
    },
    /// GNSS: the sky is blocked but for the `satellites` highest satellites (a receiver
    /// beside a cliff, in a courtyard or a deep street): the receiver reports only those and,
    /// with fewer than four, no fix; `satellites` is therefore 0..=3. It acts on the
    /// receiver's output: the hidden satellites' lock times run on behind it (the copilot
    /// does not use lock times), and the almanac's `satellites_above_mask` is unchanged.
    Obstruction {
        /// Satellites still tracked, the highest in elevation, 0..=3.
        satellites: u8,
    },
}

/// Sensors a fault can name (the cameras have faults of their own: FFC freezes).
pub const SENSORS: [SensorId; 7] = [
    SensorId::Imu,
    SensorId::Baro,
    SensorId::Mag,
    SensorId::Gnss,
    SensorId::LaserForward,
    SensorId::LaserDown,
    SensorId::Stereo,
];

impl FaultSpec {
    /// Checks the fault's values and that it applies to `sensor`; returns what is wrong.
    pub fn validate(&self, sensor: SensorId) -> Result<(), String> {
        use SensorId::{Baro, Gnss, Imu, Mag};
        if !SENSORS.contains(&sensor) {
            let names: Vec<&str> = SENSORS.iter().map(|s| s.name()).collect();
            return Err(format!("faults apply to {}, not to {sensor}", names.join(", ")));
        }
        match self {
            FaultSpec::Dropout { probability } if !(0.0..=1.0).contains(probability) => {
                Err(format!("probability must be 0..1, got {probability}"))
            }
            FaultSpec::BiasStep { value, channel } => {
                if value.iter().any(|v| !v.is_finite()) {
                    return Err("bias value must be finite".into());
                }
                match (sensor, channel) {
                    (Imu, Some(_)) => Ok(()),
                    (Imu, None) => Err("an IMU bias step needs channel = \"gyro\" or \"accel\"".into()),
                    (Baro | Mag, None) => Ok(()),
                    (Baro | Mag, Some(_)) => Err("channel applies to the IMU only".into()),
                    _ => Err(format!("a bias step does not apply to {sensor}")),
                }
            }
            FaultSpec::Latency { latency_ms, jitter_ms }
                if !(*latency_ms >= 0.0 && *jitter_ms >= 0.0 && jitter_ms <= latency_ms) =>
            {
                Err(format!("expected 0 <= jitter_ms <= latency_ms, got {latency_ms} and {jitter_ms}"))
            }
            FaultSpec::Saturation if sensor != Imu => Err("saturation applies to the IMU".into()),
            FaultSpec::Jamming { cn0_drop_db, radius_m, center_ne_m } => {
                if sensor != Gnss {
                    return Err("jamming applies to gnss".into());
                }
                if !(0.0..=60.0).contains(cn0_drop_db) {
                    return Err(format!("cn0_drop_db must be 0..60, got {cn0_drop_db}"));
                }
                if radius_m.is_some() != center_ne_m.is_some() || radius_m.is_some_and(|r| !(r > 0.0)) {
                    return Err("a jamming zone needs both center_ne_m and a positive radius_m".into());
                }
                Ok(())
            }
            FaultSpec::Spoofing { ramp_s, offset_ne_m, offset_up_m } => {
                if sensor != Gnss {
                    return Err("spoofing applies to gnss".into());
                }
                if !(*ramp_s >= 0.0) || offset_ne_m.iter().chain([offset_up_m]).any(|v| !v.is_finite()) {
                    return Err("spoofing needs finite offsets and ramp_s >= 0".into());
                }
                Ok(())
            }
            FaultSpec::Obstruction { satellites } => {
                if sensor != Gnss {
                    return Err("an obstruction applies to gnss".into());
                }
                if *satellites > 3 {
                    return Err(format!(
                        "an obstruction leaves 0 to 3 satellites (no fix; with 4 or more a fault of the fix \
                         itself is needed), got {satellites}"
                    ));
                }
                Ok(())
            }
            _ => Ok(()),
        }
    }

    /// The jamming C/N0 drop at a north/east position, dB.
    pub fn jamming_db_at(&self, north_m: f64, east_m: f64) -> f64 {
        match self {
            FaultSpec::Jamming { cn0_drop_db, center_ne_m: Some(c), radius_m: Some(r) } => {
                let d = ((north_m - c[0]).powi(2) + (east_m - c[1]).powi(2)).sqrt();
                cn0_drop_db * (1.0 - d / r).max(0.0)
            }
            FaultSpec::Jamming { cn0_drop_db, .. } => *cn0_drop_db,
            _ => 0.0,
        }
    }

    /// The spoofing offset (north, east, down) `since_s` after the fault began, m.
    pub fn spoof_offset_ned_m(&self, since_s: f64) -> [f64; 3] {
        match self {
            FaultSpec::Spoofing { offset_ne_m, offset_up_m, ramp_s } => {
                let k = if *ramp_s > 0.0 { (since_s / ramp_s).clamp(0.0, 1.0) } else { 1.0 };
                [offset_ne_m[0] * k, offset_ne_m[1] * k, -offset_up_m * k]
            }
            _ => [0.0; 3],
        }
    }
}

/// A fault over a time window of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct ScheduledFault {
    /// The fault.
    pub spec: FaultSpec,
    /// When it begins.
    pub start: SimTime,
    /// When it ends (exclusive; `SimTime(u64::MAX)`: never).
    pub end: SimTime,
}

impl ScheduledFault {
    fn active_at(&self, t: SimTime) -> bool {
        self.start <= t && t < self.end
    }
}

/// One sensor's outlet: its faults, its delivery queue and what they cost it.
#[derive(Debug, Clone)]
pub struct Outlet {
    sensor: SensorId,
    faults: Vec<ScheduledFault>,
    /// Full scale of a saturated IMU: gyro rad/s, accel m/s^2.
    full_scale: Option<(f64, f64)>,
    last: Option<SensorMessage>,
    queue: VecDeque<(SimTime, SensorMessage)>,
    last_delivery: SimTime,
    rng: ChaCha8Rng,
    dropped: u64,
}

impl Outlet {
    /// An outlet for `sensor` with its faults (in the scenario's order) and its own random
    /// stream (dropouts and jitter draw from it, never from the sensor's noise).
    pub fn new(sensor: SensorId, faults: Vec<ScheduledFault>, seed: u64) -> Outlet {
        Outlet {
            sensor,
            faults,
            full_scale: None,
            last: None,
            queue: VecDeque::new(),
            last_delivery: SimTime::ZERO,
            rng: ChaCha8Rng::seed_from_u64(seed),
            dropped: 0,
        }
    }

    /// The full scale an IMU saturates to (gyro rad/s, accel m/s^2).
    pub fn with_full_scale(mut self, gyro_rad_s: f64, accel_mps2: f64) -> Outlet {
        self.full_scale = Some((gyro_rad_s, accel_mps2));
        self
    }

    /// The sensor.
    pub fn sensor(&self) -> SensorId {
        self.sensor
    }

    /// Messages lost to faults so far (unplugged, dropped).
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// The faults active at `t`, in the scenario's order.
    pub fn active(&self, t: SimTime) -> impl Iterator<Item = &ScheduledFault> + '_ {
        self.faults.iter().filter(move |f| f.active_at(t))
    }

    /// GNSS interference at `t` at a north/east position: the jamming C/N0 drop (dB) and
    /// the spoofing offset (NED m) of every active fault, summed.
    pub fn gnss_interference(&self, t: SimTime, north_m: f64, east_m: f64) -> (f64, Vector3<f64>) {
        let (mut jam, mut spoof) = (0.0, Vector3::zeros());
        for f in self.active(t) {
            jam += f.spec.jamming_db_at(north_m, east_m);
            spoof += Vector3::from(f.spec.spoof_offset_ned_m(t.since(f.start).as_secs_f64()));
        }
        (jam, spoof)
    }

    /// Passes a message produced at `t` through the active faults into the queue (or drops
    /// it).
    pub fn offer(&mut self, t: SimTime, msg: SensorMessage) {
        let active: Vec<FaultSpec> = self.active(t).map(|f| f.spec.clone()).collect();
        for f in &active {
            match f {
                FaultSpec::Unplug => {
                    self.dropped += 1;
                    return;
                }
                FaultSpec::Dropout { probability } if self.rng.random::<f64>() < *probability => {
                    self.dropped += 1;
                    return;
                }
                _ => {}
            }
        }
        let mut msg = msg;
        let mut delivery = t;
        for f in &active {
            match f {
                FaultSpec::Stuck => {
                    if let Some(last) = &self.last {
                        msg = last.clone();
                        msg.set_time(t);
                    }
                }
                FaultSpec::BiasStep { value, channel } => bias(&mut msg, Vector3::from(*value), *channel),
                FaultSpec::Obstruction { satellites } => obstruct(&mut msg, usize::from(*satellites)),
                FaultSpec::Saturation => {
                    if let (Some((gr, ar)), SensorMessage::Imu(s)) = (self.full_scale, &mut msg) {
                        s.gyro_rad_s = s.gyro_rad_s.map(|x| if x < 0.0 { -gr } else { gr });
                        s.accel_mps2 = s.accel_mps2.map(|x| if x < 0.0 { -ar } else { ar });
                        s.delta_theta_rad = s.gyro_rad_s * s.dt_s;
                        s.delta_v_mps = s.accel_mps2 * s.dt_s;
                    }
                }
                FaultSpec::Latency { latency_ms, jitter_ms } => {
                    let j = (self.rng.random::<f64>() * 2.0 - 1.0) * jitter_ms;
                    delivery = t + SimDuration::from_secs_f64((latency_ms + j).max(0.0) / 1000.0);
                }
                _ => {}
            }
        }
        // Delivered in order: a late message never overtakes an earlier one.
        delivery = delivery.max(self.last_delivery);
        self.last_delivery = delivery;
        self.last = Some(msg.clone());
        self.queue.push_back((delivery, msg));
    }

    /// The next message due by `t`, if any.
    pub fn pop_due(&mut self, t: SimTime) -> Option<Delivery> {
        if self.queue.front().is_some_and(|(d, _)| *d <= t) {
            let (_, message) = self.queue.pop_front()?;
            return Some(Delivery { sensor: self.sensor, delivered_at: t, message });
        }
        None
    }
}

/// Keeps the `n` highest satellites of a GNSS epoch (in their order) and drops the fix.
fn obstruct(msg: &mut SensorMessage, n: usize) {
    let SensorMessage::Gnss(ep) = msg else { return };
    let mut by_elevation: Vec<(f64, usize)> =
        ep.observations.iter().enumerate().map(|(i, o)| (o.elevation_deg, i)).collect();
    by_elevation.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
    let keep: Vec<usize> = by_elevation.iter().take(n).map(|&(_, i)| i).collect();
    let mut i = 0;
    ep.observations.retain(|_| {
        i += 1;
        keep.contains(&(i - 1))
    });
    ep.fix = None;
}

/// Adds a bias step to an IMU channel, a barometer (`value[0]` Pa) or a magnetometer.
fn bias(msg: &mut SensorMessage, v: Vector3<f64>, channel: Option<ImuChannel>) {
    match msg {
        SensorMessage::Imu(s) if channel == Some(ImuChannel::Gyro) => {
            s.gyro_rad_s += v;
            s.delta_theta_rad = s.gyro_rad_s * s.dt_s;
        }
        SensorMessage::Imu(s) => {
            s.accel_mps2 += v;
            s.delta_v_mps = s.accel_mps2 * s.dt_s;
        }
        SensorMessage::Baro(s) => s.pressure_pa += v.x,
        SensorMessage::Mag(s) => s.field_ut += v,
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validation_names_what_is_wrong() {
        assert!(FaultSpec::Saturation.validate(SensorId::Gnss).is_err());
        assert!(FaultSpec::Unplug.validate(SensorId::Thermal).is_err());
        let gyro = Some(ImuChannel::Gyro);
        assert!(FaultSpec::BiasStep { value: [0.1, 0.0, 0.0], channel: None }.validate(SensorId::Imu).is_err());
        assert!(FaultSpec::BiasStep { value: [0.1, 0.0, 0.0], channel: gyro }.validate(SensorId::Imu).is_ok());
        assert!(FaultSpec::BiasStep { value: [0.1, 0.0, 0.0], channel: gyro }.validate(SensorId::Baro).is_err());
        assert!(
            FaultSpec::Jamming { cn0_drop_db: 20.0, center_ne_m: Some([0.0, 0.0]), radius_m: None }
                .validate(SensorId::Gnss)
                .is_err()
        );
    }

    #[test]
    fn jamming_zones_fall_off_and_spoofing_ramps() {
        let j = FaultSpec::Jamming { cn0_drop_db: 30.0, center_ne_m: Some([0.0, 0.0]), radius_m: Some(100.0) };
        assert_eq!(j.jamming_db_at(0.0, 0.0), 30.0);
        assert!((j.jamming_db_at(50.0, 0.0) - 15.0).abs() < 1e-9);
        assert_eq!(j.jamming_db_at(0.0, 200.0), 0.0);
        let s = FaultSpec::Spoofing { offset_ne_m: [40.0, 0.0], offset_up_m: 10.0, ramp_s: 20.0 };
        assert_eq!(s.spoof_offset_ned_m(10.0), [20.0, 0.0, -5.0]);
        assert_eq!(s.spoof_offset_ned_m(99.0), [40.0, 0.0, -10.0]);
    }

    fn baro(t_ms: u64, pressure_pa: f64) -> SensorMessage {
        SensorMessage::Baro(msgs::sensors::BaroSample {
            time: SimTime(t_ms * 1_000_000),
            pressure_pa,
            temperature_c: 20.0,
        })
    }

    fn window(spec: FaultSpec, from_ms: u64, to_ms: u64) -> ScheduledFault {
        ScheduledFault { spec, start: SimTime(from_ms * 1_000_000), end: SimTime(to_ms * 1_000_000) }
    }

    /// Offers a message every 10 ms over `0..until_ms` and returns what came out: (delivery
    /// ms, validity ms, pressure).
    fn run(out: &mut Outlet, until_ms: u64) -> Vec<(u64, u64, f64)> {
        let mut got = Vec::new();
        for k in 0..=until_ms {
            let t = SimTime(k * 1_000_000);
            if k % 10 == 0 {
                out.offer(t, baro(k, 1000.0 + k as f64));
            }
            while let Some(d) = out.pop_due(t) {
                let SensorMessage::Baro(b) = d.message else { panic!("not a baro sample") };
                got.push((d.delivered_at.as_nanos() / 1_000_000, b.time.as_nanos() / 1_000_000, b.pressure_pa));
            }
        }
        got
    }

    #[test]
    fn unplug_drops_and_replug_resumes() {
        let mut out = Outlet::new(SensorId::Baro, vec![window(FaultSpec::Unplug, 30, 60)], 1);
        let got = run(&mut out, 100);
        let times: Vec<u64> = got.iter().map(|g| g.1).collect();
        assert_eq!(times, [0, 10, 20, 60, 70, 80, 90, 100]);
        assert_eq!(out.dropped(), 3);
    }

    #[test]
    fn stuck_repeats_the_last_value_with_new_times_and_bias_adds() {
        let faults = vec![
            window(FaultSpec::Stuck, 20, 40),
            window(FaultSpec::BiasStep { value: [5.0, 0.0, 0.0], channel: None }, 60, 80),
        ];
        let got = run(&mut Outlet::new(SensorId::Baro, faults, 1), 90);
        let p: Vec<(u64, f64)> = got.iter().map(|g| (g.1, g.2)).collect();
        assert_eq!(
            p,
            [
                (0, 1000.0),
                (10, 1010.0),
                (20, 1010.0),
                (30, 1010.0),
                (40, 1040.0),
                (50, 1050.0),
                (60, 1065.0),
                (70, 1075.0),
                (80, 1080.0),
                (90, 1090.0)
            ]
        );
    }

    #[test]
    fn latency_delays_in_order_and_dropout_loses_about_its_share() {
        let lat = FaultSpec::Latency { latency_ms: 25.0, jitter_ms: 20.0 };
        let got = run(&mut Outlet::new(SensorId::Baro, vec![window(lat, 0, 10_000)], 7), 10_100);
        let got: Vec<_> = got.into_iter().filter(|g| g.1 < 10_000).collect();
        assert_eq!(got.len(), 1000, "every message arrives");
        for w in got.windows(2) {
            assert!(w[0].0 <= w[1].0 && w[0].1 < w[1].1, "out of order: {w:?}");
        }
        assert!(got.iter().all(|g| g.0 >= g.1 + 5 && g.0 <= g.1 + 45 + 10), "delays within 5..45 ms (+ order)");
        let drop = FaultSpec::Dropout { probability: 0.3 };
        let mut out = Outlet::new(SensorId::Baro, vec![window(drop, 0, 100_000)], 7);
        let got = run(&mut out, 99_990);
        assert_eq!(got.len() as u64 + out.dropped(), 10_000);
        assert!((2800..3200).contains(&out.dropped()), "dropped {}", out.dropped());
    }

    #[test]
    fn saturation_pins_the_imu_at_full_scale() {
        let imu = msgs::sensors::ImuSample {
            time: SimTime(0),
            dt_s: 0.005,
            delta_theta_rad: Vector3::zeros(),
            delta_v_mps: Vector3::zeros(),
            gyro_rad_s: Vector3::new(0.1, -0.2, 0.0),
            accel_mps2: Vector3::new(0.0, 0.0, -9.8),
        };
        let mut out =
            Outlet::new(SensorId::Imu, vec![window(FaultSpec::Saturation, 0, 10)], 1).with_full_scale(5.0, 180.0);
        out.offer(SimTime(0), SensorMessage::Imu(imu));
        let Some(Delivery { message: SensorMessage::Imu(s), .. }) = out.pop_due(SimTime(0)) else {
            panic!("no sample")
        };
        assert_eq!(s.gyro_rad_s, Vector3::new(5.0, -5.0, 5.0));
        assert_eq!(s.accel_mps2, Vector3::new(180.0, 180.0, -180.0));
        assert_eq!(s.delta_theta_rad, s.gyro_rad_s * 0.005);
    }

    fn observation(prn: u8, elevation_deg: f64) -> msgs::sensors::GnssObservation {
        msgs::sensors::GnssObservation {
            constellation: msgs::sensors::Constellation::Gps,
            prn,
            pseudorange_m: 2.2e7,
            smoothed_pseudorange_m: 2.2e7,
            carrier_phase_cycles: 0.0,
            doppler_hz: 0.0,
            cn0_dbhz: 45.0,
            lock_time_s: 10.0,
            sat_pos_ecef_m: [2.2e7, 0.0, 0.0],
            sat_clock_bias_m: 0.0,
            sat_vel_ecef_mps: [0.0; 3],
            elevation_deg,
            azimuth_deg: 0.0,
            iono_model_m: 0.0,
            tropo_model_m: 0.0,
            path: msgs::sensors::SignalPath::Direct,
        }
    }

    #[test]
    fn an_obstruction_leaves_the_highest_satellites_and_no_fix() {
        assert!(FaultSpec::Obstruction { satellites: 2 }.validate(SensorId::Gnss).is_ok());
        assert!(FaultSpec::Obstruction { satellites: 4 }.validate(SensorId::Gnss).is_err());
        assert!(FaultSpec::Obstruction { satellites: 2 }.validate(SensorId::Baro).is_err());
        let fix = msgs::sensors::GnssFix {
            lat_deg: 41.0,
            lon_deg: 2.0,
            alt_m: 100.0,
            clock_bias_m: 0.0,
            satellites_used: 5,
            hdop: 1.0,
            vdop: 1.5,
            mode: msgs::sensors::FixMode::Standalone,
            wrong_fix: false,
        };
        let epoch = |t_ms: u64| {
            SensorMessage::Gnss(Box::new(msgs::sensors::GnssEpoch {
                time: SimTime(t_ms * 1_000_000),
                gps_time_s: 0.0,
                satellites_above_mask: 5,
                observations: [(3, 20.0), (7, 75.0), (9, 40.0), (12, 60.0), (21, 15.0)]
                    .map(|(p, e)| observation(p, e))
                    .to_vec(),
                fix: Some(fix),
                base: None,
            }))
        };
        let mut out = Outlet::new(SensorId::Gnss, vec![window(FaultSpec::Obstruction { satellites: 2 }, 100, 200)], 1);
        for t in [0, 100, 200] {
            out.offer(SimTime(t * 1_000_000), epoch(t));
        }
        let got: Vec<(Vec<u8>, bool)> = std::iter::from_fn(|| out.pop_due(SimTime(1_000_000_000)))
            .map(|d| match d.message {
                SensorMessage::Gnss(e) => (e.observations.iter().map(|o| o.prn).collect(), e.fix.is_some()),
                _ => panic!("not gnss"),
            })
            .collect();
        assert_eq!(got, [(vec![3, 7, 9, 12, 21], true), (vec![7, 12], false), (vec![3, 7, 9, 12, 21], true)]);
    }
}
