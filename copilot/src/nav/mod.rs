//! The copilot's navigation (thesis chapter 3): strapdown inertial navigation on the
//! onboard IMU, corrected by an error-state Kalman filter with the barometer, the
//! magnetometer, GNSS (loosely or tightly coupled) and the down laser's height above the
//! surface below, a sensor status table and its monitors.
//!
//! Data flow: [`Navigator::feed`] takes every delivery of a wired sensor. IMU samples
//! propagate the filter at once; the other measurements wait in a queue until
//! [`Navigator::update`], which fuses them in time order at their times of validity
//! (rewinding the filter's short history for late ones: [`filter`]). The barometer's and
//! the magnetometer's samples are first averaged over slots of
//! [`NavConfig::baro_mag_average_s`] (five 50 Hz samples a slot: one scalar update, with the
//! noise variance over five, instead of five, each costing the same 43-state covariance
//! work), and a slot's mean, valid at its samples' mean time about 60 ms before it closes,
//! is referred to the present state (the height the INS's vertical velocity climbed since
//! added, the field turned by the gyros' rotation since) rather than rewinding the filter
//! to it: to first order in the motion, within a few millimetres and a few hundredths of a
//! degree. Open sky, 20 seeds: every figure as with each sample fused alone at its own
//! time (NEES 3.01 and 2.96 against 3.01 and 2.91, the barometer's NIS 0.95 against 1.00,
//! the magnetometer's 0.89 and 0.89); with the covariance interval and the snapshots
//! spaced to match, the copilot's instructions in `open_sky` went from 1320 M to 704 M
//! (callgrind; `BENCHMARKS.md`). Out come the estimate
//! ([`Navigator::estimate`], a [`NavEstimate`]) and the status table
//! ([`Navigator::status_table`]).
//!
//! Start-up (initial alignment, section 3.3's "initialisation"): the vehicle must be at rest
//! for [`NavConfig::align_s`]. The accelerometers' mean levels it (roll and pitch), the
//! gyros' mean less the Earth's rate gives the gyro bias, the magnetometer gives the
//! heading and the first GNSS fix the position. The initial covariance says what that
//! leaves unknown: the accelerometer bias's horizontal part is indistinguishable from a
//! tilt at rest, so the tilt's variance is the bias's over g^2 and the two are correlated
//! (motion later separates them). Without a GNSS receiver wired the filter waits for one:
//! indoor starts (a position from SLAM or the operator) are the indoor navigation issue's.
//!
//! Monitors: the status table's (connection, gates, exclusion and re-admission), the GNSS
//! integrity check that reopens the position when most satellites disagree
//! (`reopen_if_disagreeing`), the IMU-fault monitor that reopens the IMU's biases when
//! two independent aiding sensors disagree with the INS at once (`watch_the_imu`) and the
//! spoofing monitor that excludes GNSS when all its satellites jump away from the INS
//! together, with its other half, the INS-drift check that reopens the attitude when they
//! agree on a velocity offset that grew without a jump ([`spoofing`]).
//!
//! Modules: [`config`] (the `[copilot.nav]` table), [`filter`] (the 43-state filter and
//! its history), [`measure`] (the measurement models), [`spoofing`] (the spoofing
//! monitor), [`status`] (the status table).

pub mod carrier;
pub mod config;
pub mod filter;
pub mod measure;
pub mod spoofing;
pub mod status;

pub use config::{GnssCoupling, NavConfig};

use filter::{BARO_BIAS, Cov, Filter, State};
use measure::Outcome;
use msgs::SimTime;
use msgs::geo::Lla;
use msgs::nav::{NavEstimate, SensorStatusTable};
use msgs::sensors::{BaroSample, Delivery, GnssEpoch, ImuSample, LaserScan, MagSample, SensorId, SensorMessage};
use nalgebra::{Matrix2x3, UnitQuaternion, Vector3};
use navcore::eskf::ErrorStateFilter;
use navcore::eskf::{ACCEL_BIAS, ATTITUDE, GYRO_BIAS, POSITION, VELOCITY};
use navcore::ins::{Inertial, earth_rate_in_ned};
use spoofing::{SpoofWatch, Verdict};
use status::StatusTable;

/// Without an accepted aiding measurement for this long the filter reports `inertial`, s.
const AIDED_WITHIN_S: f64 = 2.0;

/// The initial position sigma when tightly coupled, m.
const INITIAL_TIGHT_SIGMA_M: f64 = 50.0;

/// A measurement waiting to be fused. The barometer's and the magnetometer's are the means
/// of their samples over a slot ([`Slot`]), with the count.
#[derive(Debug, Clone)]
enum Pending {
    Baro(BaroSample, u32),
    Mag(MagSample, u32),
    Gnss(Box<GnssEpoch>),
    LaserDown(Box<LaserScan>),
}

impl Pending {
    fn time(&self) -> SimTime {
        match self {
            Pending::Baro(b, _) => b.time,
            Pending::Mag(m, _) => m.time,
            Pending::Gnss(g) => g.time,
            Pending::LaserDown(l) => l.time,
        }
    }

    /// How many samples it stands for.
    fn samples(&self) -> u32 {
        match self {
            Pending::Baro(_, n) | Pending::Mag(_, n) => *n,
            Pending::Gnss(_) | Pending::LaserDown(_) => 1,
        }
    }
}

/// The samples of one sensor within one slot of [`NavConfig::baro_mag_average_s`] of the
/// clock (slot `k` is `[k T, (k + 1) T)`): their sums, for the mean.
#[derive(Debug, Clone, Copy, Default)]
struct Slot {
    index: u64,
    n: u32,
    sum_t_ns: u128,
    /// Pressure (Pa) and temperature (C) for the barometer, the field (uT) for the
    /// magnetometer.
    sum: [f64; 3],
}

impl Slot {
    /// Adds a sample of `values` at `t`; the slot it closes (when `t` is in a later one).
    fn add(open: &mut Option<Slot>, t: SimTime, values: [f64; 3], slot_s: f64) -> Option<Slot> {
        let index = slot_index(t, slot_s);
        let closed = open.take_if(|s| s.index != index);
        let s = open.get_or_insert(Slot { index, ..Slot::default() });
        s.n += 1;
        s.sum_t_ns += u128::from(t.0);
        for (a, v) in s.sum.iter_mut().zip(values) {
            *a += v;
        }
        closed
    }

    /// The mean time and values.
    fn mean(&self) -> (SimTime, [f64; 3]) {
        let n = f64::from(self.n.max(1));
        let t = SimTime((self.sum_t_ns / u128::from(self.n.max(1))) as u64);
        (t, self.sum.map(|v| v / n))
    }
}

/// Which slot of `slot_s` seconds of the clock `t` is in.
fn slot_index(t: SimTime, slot_s: f64) -> u64 {
    let ns = (slot_s * 1e9).round().max(1.0) as u64;
    t.0 / ns
}

/// The static window the alignment averages.
#[derive(Debug, Clone, Default)]
struct Aligner {
    start: Option<SimTime>,
    end: SimTime,
    n: u32,
    sum_f: Vector3<f64>,
    sum_w: Vector3<f64>,
}

impl Aligner {
    /// Adds a sample; motion (a specific force or rate away from the window's mean)
    /// restarts the window.
    fn add(&mut self, s: &ImuSample) {
        if self.n > 0 {
            let n = f64::from(self.n);
            let moved = (s.accel_mps2 - self.sum_f / n).norm() > 1.0 || (s.gyro_rad_s - self.sum_w / n).norm() > 0.1;
            if moved {
                *self = Aligner::default();
            }
        }
        if self.start.is_none() {
            self.start = Some(s.time);
        }
        self.end = s.time;
        self.n += 1;
        self.sum_f += s.accel_mps2;
        self.sum_w += s.gyro_rad_s;
    }

    fn span_s(&self) -> f64 {
        self.start.map_or(0.0, |s| self.end.since(s).as_secs_f64())
    }
}

/// The copilot's navigation.
#[derive(Debug, Clone)]
pub struct Navigator {
    cfg: NavConfig,
    wired: Vec<SensorId>,
    align: Aligner,
    filter: Option<Filter>,
    status: StatusTable,
    spoof: SpoofWatch,
    pending: Vec<Pending>,
    /// The measurements fused within the filter's history, in time order: fused again
    /// when an earlier one rewinds the filter.
    fused: Vec<Pending>,
    /// The barometer's and the magnetometer's open slots.
    baro_slot: Option<Slot>,
    mag_slot: Option<Slot>,
    last_epoch: Option<Box<GnssEpoch>>,
    last_mag: Option<MagSample>,
    last_baro: Option<BaroSample>,
    last_imu: Option<SimTime>,
    last_aided: Option<SimTime>,
    /// When the filter started.
    started: SimTime,
    /// Measurements that came later than the history reaches.
    pub too_late: u64,
    events: Vec<(SimTime, String)>,
}

impl Navigator {
    /// A navigator for the sensors `wired` to the onboard computer (its status table lists
    /// them all but the cameras, which the victim search and the mapper use, not the filter).
    pub fn new(cfg: NavConfig, wired: &[SensorId]) -> Navigator {
        let wired: Vec<SensorId> =
            wired.iter().copied().filter(|s| !matches!(s, SensorId::Thermal | SensorId::Mapping)).collect();
        Navigator {
            status: StatusTable::new(&wired),
            spoof: SpoofWatch::default(),
            wired,
            cfg,
            align: Aligner::default(),
            filter: None,
            pending: Vec::new(),
            fused: Vec::new(),
            baro_slot: None,
            mag_slot: None,
            last_epoch: None,
            last_mag: None,
            last_baro: None,
            last_imu: None,
            last_aided: None,
            started: SimTime::ZERO,
            too_late: 0,
            events: Vec::new(),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &NavConfig {
        &self.cfg
    }

    /// One delivery of a wired sensor.
    pub fn feed(&mut self, d: &Delivery) {
        self.status.heard(d.sensor, d.message.time());
        match &d.message {
            SensorMessage::Imu(s) => self.imu(s),
            SensorMessage::Baro(b) => {
                self.last_baro = Some(*b);
                if self.cfg.baro_mag_average_s > 0.0 {
                    let v = [b.pressure_pa, b.temperature_c, 0.0];
                    if let Some(s) = Slot::add(&mut self.baro_slot, b.time, v, self.cfg.baro_mag_average_s) {
                        self.close_baro(&s);
                    }
                } else {
                    self.queue(Pending::Baro(*b, 1));
                }
            }
            SensorMessage::Mag(m) => {
                self.last_mag = Some(*m);
                if self.cfg.baro_mag_average_s > 0.0 {
                    let v = m.field_ut.into();
                    if let Some(s) = Slot::add(&mut self.mag_slot, m.time, v, self.cfg.baro_mag_average_s) {
                        self.close_mag(&s);
                    }
                } else {
                    self.queue(Pending::Mag(*m, 1));
                }
            }
            SensorMessage::Gnss(g) => {
                // The first fix places the alignment even when GNSS does not aid.
                self.last_epoch = Some(g.clone());
                if self.cfg.gnss != GnssCoupling::Off {
                    self.queue(Pending::Gnss(g.clone()));
                }
            }
            SensorMessage::Laser(l) if d.sensor == SensorId::LaserDown => {
                self.queue(Pending::LaserDown(Box::new(l.clone())));
            }
            _ => {}
        }
    }

    fn queue(&mut self, p: Pending) {
        if self.filter.is_some() {
            self.pending.push(p);
        }
    }

    /// The time a closed slot's mean (valid at `mean_t`) is referred to, and how long after
    /// its mean that is, s: the present state's, so that it is fused without a rewind
    /// (the samples' own time when the state has not reached it yet).
    fn referred_time(&self, mean_t: SimTime) -> Option<(SimTime, f64)> {
        let now = self.filter.as_ref()?.now.time;
        Some(if now > mean_t { (now, now.since(mean_t).as_secs_f64()) } else { (mean_t, 0.0) })
    }

    /// The slots that have ended by `now`, queued now rather than when their sensor's next
    /// sample comes (which may be never: an unplugged sensor).
    fn close_ended_slots(&mut self, now: SimTime) {
        if self.cfg.baro_mag_average_s > 0.0 {
            let current = slot_index(now, self.cfg.baro_mag_average_s);
            if let Some(s) = self.baro_slot.take_if(|s| s.index < current) {
                self.close_baro(&s);
            }
            if let Some(s) = self.mag_slot.take_if(|s| s.index < current) {
                self.close_mag(&s);
            }
        }
    }

    /// Queues a barometer slot's mean, referred to the present state: the height the INS's
    /// vertical velocity climbed since the mean time added (the velocity's error times the
    /// 0.06 s or so is a few millimetres, against the mean's 4.5 cm of noise).
    fn close_baro(&mut self, s: &Slot) {
        let (mean_t, [pressure_pa, temperature_c, _]) = s.mean();
        let Some((time, dt)) = self.referred_time(mean_t) else { return };
        let v_down = self.filter.as_ref().map_or(0.0, |f| f.now.ins.v_in_ned.z);
        let alt = msgs::sensors::isa_altitude_m(pressure_pa) - v_down * dt;
        let b = BaroSample { time, pressure_pa: msgs::sensors::isa_pressure_pa(alt), temperature_c };
        self.queue(Pending::Baro(b, s.n));
    }

    /// Queues a magnetometer slot's mean, referred to the present state: the field turned
    /// by the body's rotation since the mean time, from the gyros ([`Filter::body_rotation`]).
    fn close_mag(&mut self, s: &Slot) {
        let (mean_t, field) = s.mean();
        let Some((time, _)) = self.referred_time(mean_t) else { return };
        let Some(f) = self.filter.as_ref() else { return };
        // The body turned by theta (body axes) since: the fixed field, seen from it, turned
        // by -theta.
        let turn = nalgebra::Rotation3::new(f.body_rotation(mean_t));
        let m = MagSample { time, field_ut: turn.inverse() * Vector3::from(field) };
        self.queue(Pending::Mag(m, s.n));
    }

    fn imu(&mut self, s: &ImuSample) {
        let gap = self.last_imu.is_some_and(|l| s.time.since(l).as_secs_f64() > 3.0 * s.dt_s);
        self.last_imu = Some(s.time);
        match self.filter.as_mut() {
            Some(f) => {
                if gap {
                    f.now.ins.restart();
                }
                f.imu(s, &self.cfg);
                self.status.in_use(SensorId::Imu, s.time);
            }
            None => {
                self.align.add(s);
                if self.align.span_s() >= self.cfg.align_s {
                    self.try_start(s.time);
                }
            }
        }
    }

    /// Initial alignment, once the window is long enough and a position and a heading are
    /// known.
    fn try_start(&mut self, t: SimTime) {
        let n = f64::from(self.align.n.max(1));
        let f = self.align.sum_f / n;
        let w = self.align.sum_w / n;
        let roll = (-f.y).atan2(-f.z);
        let pitch = f.x.atan2((f.y * f.y + f.z * f.z).sqrt());
        let tilt = UnitQuaternion::from_euler_angles(roll, pitch, 0.0);
        let (yaw, mag_tilt) = match (&self.last_mag, self.wired.contains(&SensorId::Mag)) {
            (Some(m), _) => {
                let (yaw, sensitivity) =
                    measure::mag_heading(&(tilt * m.field_ut), self.cfg.declination_deg.to_radians());
                (yaw, Some(sensitivity))
            }
            (None, true) => return,
            (None, false) => (0.0, None),
        };
        let Some(fix) = self.last_epoch.as_ref().and_then(|e| e.fix) else { return };
        let att = UnitQuaternion::from_euler_angles(roll, pitch, yaw);
        let antenna = Lla::from_deg(fix.lat_deg, fix.lon_deg, fix.alt_m);
        let mut ins = Inertial::new(antenna, att);
        // The IMU is the antenna less the lever arm.
        let lever = att * Vector3::from(self.cfg.gnss_antenna_m);
        let mut dx = [0.0; 15];
        dx[POSITION..POSITION + 3].copy_from_slice(&[-lever.x, -lever.y, -lever.z]);
        ins.inject(&dx);
        ins.gyro_bias_rad_s = w - att.inverse() * earth_rate_in_ned(ins.lla.lat_rad);
        let baro_bias_m = self.last_baro.map_or(0.0, |b| msgs::sensors::isa_altitude_m(b.pressure_pa) - ins.lla.alt_m);
        let mag_tilt = mag_tilt.filter(|_| yaw_known(&self.wired));
        let p = self.initial_covariance(&att, fix.hdop, fix.vdop, self.align.span_s(), mag_tilt);
        let state = State {
            time: t,
            ins,
            baro_bias_m,
            clock_m: 0.0,
            clock_drift_mps: 0.0,
            clock_set: false,
            extra: [0.0; filter::EXTRA],
            ground_set: false,
            ground_resets: 0,
            slots: [None; filter::SAT_SLOTS],
            noise: filter::ProcessModel::new(&self.cfg),
            pending: None,
            gnss_disagree_since: None,
            reopened: 0,
            imu_watch: Default::default(),
            carrier: Default::default(),
            kf: ErrorStateFilter::new(p),
        };
        self.filter = Some(Filter::new(state));
        self.started = t;
        // The alignment took the receiver's fix and the magnetometer's heading: aided from
        // the start when a sensor goes on aiding (the first averaged barometer and
        // magnetometer slots close within [`NavConfig::baro_mag_average_s`]); with none (GNSS
        // off, nothing else wired) the estimate is inertial from the start.
        let aiding = |s: &SensorId| matches!(s, SensorId::Baro | SensorId::Mag | SensorId::LaserDown);
        if self.cfg.gnss != GnssCoupling::Off || self.wired.iter().any(aiding) {
            self.last_aided = Some(t);
        }
        self.events.push((
            t,
            format!(
                "nav: aligned (roll {:.2} deg, pitch {:.2} deg, heading {:.1} deg)",
                roll.to_degrees(),
                pitch.to_degrees(),
                yaw.to_degrees().rem_euclid(360.0)
            ),
        ));
    }

    /// The covariance that alignment leaves (see the module's notes). `mag_tilt`: the
    /// heading came from the magnetometer, which a tilt error `psi` turns by
    /// `mag_tilt . psi`; the heading's error is then `-mag_tilt . psi` plus the
    /// magnetometer's own, correlated with the tilt and the accelerometer bias (an
    /// ADIS16448's 16 mg bias tilts it about 0.9 deg, which turns the heading 1.3 deg near
    /// Barcelona); `None`: the heading is unknown.
    fn initial_covariance(
        &self,
        att: &UnitQuaternion<f64>,
        hdop: f64,
        vdop: f64,
        span_s: f64,
        mag_tilt: Option<[f64; 2]>,
    ) -> Cov {
        let c = &self.cfg;
        let g = 9.8;
        let mut p = Cov::zeros();
        // Tightly coupled, the position is left to the pseudoranges (whose correlated
        // errors the filter models): the fix's own error, those same errors, is not known
        // better than that, so starting from it with its DOP-scaled sigma would start
        // overconfident.
        let floor = if c.gnss == GnssCoupling::Tight { INITIAL_TIGHT_SIGMA_M } else { 0.0 };
        let sh = (c.fix_sigma_per_dop_m * hdop.max(0.5)).max(floor);
        let sv = (c.fix_sigma_per_dop_m * vdop.max(0.5)).max(floor);
        for i in 0..3 {
            p[(POSITION + i, POSITION + i)] = if i < 2 { sh * sh } else { sv * sv };
            p[(VELOCITY + i, VELOCITY + i)] = 0.05f64.powi(2);
            p[(GYRO_BIAS + i, GYRO_BIAS + i)] = (3.0 * c.gyro_noise_rad_s_sqrt_hz / span_s.sqrt()).powi(2);
            p[(ACCEL_BIAS + i, ACCEL_BIAS + i)] = c.accel_bias_sigma_mps2.powi(2);
        }
        // Tilt = A b_a: psi_x = b_n,y / g, psi_y = -b_n,x / g with b_n = C b_a.
        let cbn = att.to_rotation_matrix().into_inner();
        let a: Matrix2x3<f64> = Matrix2x3::new(0.0, 1.0, 0.0, -1.0, 0.0, 0.0) * cbn / g;
        let sb = c.accel_bias_sigma_mps2.powi(2);
        let noise = (c.accel_noise_mps2_sqrt_hz / span_s.sqrt() / g).powi(2);
        let tilt = a * a.transpose() * sb;
        let cross = a * sb;
        for i in 0..2 {
            for j in 0..2 {
                p[(ATTITUDE + i, ATTITUDE + j)] = tilt[(i, j)] + if i == j { noise } else { 0.0 };
            }
            for j in 0..3 {
                p[(ATTITUDE + i, ACCEL_BIAS + j)] = cross[(i, j)];
                p[(ACCEL_BIAS + j, ATTITUDE + i)] = cross[(i, j)];
            }
        }
        let yaw = ATTITUDE + 2;
        match mag_tilt {
            Some(h) => {
                // Row `yaw` = -h . (the tilt rows), then its own variance.
                for j in 0..filter::S {
                    p[(yaw, j)] = -(h[0] * p[(ATTITUDE, j)] + h[1] * p[(ATTITUDE + 1, j)]);
                    p[(j, yaw)] = p[(yaw, j)];
                }
                let own = -(h[0] * p[(ATTITUDE, yaw)] + h[1] * p[(ATTITUDE + 1, yaw)]);
                p[(yaw, yaw)] = own + (2.0 * c.mag_heading_sigma_deg.to_radians()).powi(2);
            }
            None => p[(yaw, yaw)] = std::f64::consts::PI.powi(2),
        }
        // The barometer's offset is taken against the same fix: its error is the fix's
        // height error (dx_baro = dx_down), fully correlated with the position's.
        p[(BARO_BIAS, BARO_BIAS)] = sv * sv + c.baro_sigma_m.powi(2);
        p[(BARO_BIAS, POSITION + 2)] = sv * sv;
        p[(POSITION + 2, BARO_BIAS)] = sv * sv;
        for i in 0..3 {
            p[(filter::GYRO_SCALE + i, filter::GYRO_SCALE + i)] = c.gyro_scale_factor_sigma.powi(2);
            p[(filter::ACCEL_SCALE + i, filter::ACCEL_SCALE + i)] = c.accel_scale_factor_sigma.powi(2);
        }
        p[(filter::IONO, filter::IONO)] = c.iono_zenith_sigma_m.powi(2);
        p[(filter::TROPO, filter::TROPO)] = c.tropo_zenith_sigma_m.powi(2);
        p
    }

    /// Fuses what has arrived, in time order, and runs the monitors.
    pub fn update(&mut self, now: SimTime) {
        self.close_ended_slots(now);
        self.status.check_timeouts(now, &self.cfg);
        self.events.extend(self.status.take_changes());
        let Some(filter) = self.filter.as_mut() else { return };
        let state_time = filter.now.time;
        let max_wait = msgs::SimDuration::from_secs_f64(self.cfg.max_delay_s);
        let mut ready: Vec<Pending> = Vec::new();
        let mut waiting = Vec::new();
        let started = self.started;
        for p in self.pending.drain(..) {
            if p.time() < started {
                // Measured before the filter existed (delivered late just after alignment).
                continue;
            }
            if p.time() <= state_time {
                ready.push(p);
            } else if now.since(p.time()) <= max_wait {
                waiting.push(p);
            } else {
                self.too_late += 1;
            }
        }
        self.pending = waiting;
        let oldest = filter.oldest();
        let before = ready.len();
        ready.retain(|p| p.time() >= oldest);
        self.too_late += (before - ready.len()) as u64;
        ready.sort_by_key(Pending::time);
        // What the rewind undoes is fused again (flagged false: not new, not counted).
        self.fused.retain(|p| p.time() >= oldest);
        let from = ready.first().and_then(|p| filter.rewinds_to(p.time()));
        let again = from.map_or(0, |at| self.fused.iter().filter(|p| p.time() >= at).count());
        let mut all: Vec<(&Pending, bool)> =
            self.fused[self.fused.len() - again..].iter().map(|p| (p, false)).collect();
        all.extend(ready.iter().map(|p| (p, true)));
        all.sort_by_key(|(p, _)| p.time());
        let times: Vec<SimTime> = all.iter().map(|(p, _)| p.time()).collect();
        let (cfg, status, spoof) = (&self.cfg, &mut self.status, &mut self.spoof);
        let mut aided = None;
        let mut accepted = vec![false; all.len()];
        let (reopened, imu_reopened, ground_resets) =
            (filter.now.reopened, filter.now.imu_watch.reopened, filter.now.ground_resets);
        filter.rewind_and_replay(&times, cfg, |i, st| {
            let (p, new) = all[i];
            if new && screen(p, st, cfg, spoof, status) && fuse(p, st, cfg, Some(&mut *status)) {
                aided = Some(p.time());
                accepted[i] = true;
            } else if !new {
                fuse(p, st, cfg, None);
            }
        });
        let newly: Vec<Pending> =
            all.iter().zip(&accepted).filter(|(_, a)| **a).map(|((p, _), _)| (*p).clone()).collect();
        self.fused.extend(newly);
        self.fused.sort_by_key(Pending::time);
        if let Some(t) = aided {
            self.last_aided = Some(self.last_aided.map_or(t, |l| l.max(t)));
        }
        if filter.now.imu_watch.reopened > imu_reopened {
            let why = format!(
                "two aiding sensors far from the INS at once (mean NIS over {} for {} s): IMU biases reopened",
                self.cfg.imu_fault_nis, self.cfg.imu_fault_window_s
            );
            self.events.push((filter.now.time, format!("nav: {why}")));
        }
        if filter.now.ground_resets > ground_resets {
            let why = "the down laser's surface changed (an edge): its height taken again from the scan";
            self.events.push((filter.now.time, format!("nav: {why}")));
        }
        if filter.now.reopened > reopened {
            let why =
                format!("most satellites refused for {} s: position uncertainty reopened", self.cfg.reopen_after_s);
            self.events.push((filter.now.time, format!("nav: {why}")));
        }
        self.events.extend(self.status.take_changes());
    }

    /// The present estimate (none before alignment). Its covariance is the one of the last
    /// propagation ([`NavConfig::covariance_interval_s`], and at every measurement), at most
    /// 0.1 s older than the state by default: from one estimate to the next (0.02 s) the
    /// position's sigma changes by under 8 parts in 100 000 in 95 % of them in `open_sky`
    /// (seed 1's `nav.csv`, measurements included), and propagating it to the present at
    /// every estimate (the copilot's 50 Hz) took a fifth of the filter's instructions once
    /// the measurements were averaged.
    pub fn estimate(&self) -> Option<NavEstimate> {
        let st = &self.filter.as_ref()?.now;
        let p = &st.kf.p;
        let ins = &st.ins;
        let q = ins.ned_from_body.quaternion();
        let diag3 = |i: usize| {
            [p[(i, i)].max(0.0).sqrt(), p[(i + 1, i + 1)].max(0.0).sqrt(), p[(i + 2, i + 2)].max(0.0).sqrt()]
        };
        let block = |i: usize| {
            let mut b = [0.0; 9];
            for r in 0..3 {
                for c in 0..3 {
                    b[r * 3 + c] = p[(i + r, i + c)];
                }
            }
            b
        };
        let aided = self.last_aided.is_some_and(|t| st.time.since(t).as_secs_f64() < AIDED_WITHIN_S);
        Some(NavEstimate {
            time: st.time,
            lat_deg: ins.lla.lat_deg(),
            lon_deg: ins.lla.lon_deg(),
            alt_m: ins.lla.alt_m,
            v_ned_mps: ins.v_in_ned.into(),
            q_wxyz: [q.w, q.i, q.j, q.k],
            sigma_pos_ned_m: diag3(POSITION),
            sigma_vel_ned_mps: diag3(VELOCITY),
            sigma_att_rad: diag3(ATTITUDE),
            cov_pos_ned_m2: block(POSITION),
            cov_vel_ned_m2s2: block(VELOCITY),
            gyro_bias_rad_s: ins.gyro_bias_rad_s.into(),
            accel_bias_mps2: ins.accel_bias_mps2.into(),
            gyro_scale_factor: std::array::from_fn(|i| st.extra[filter::GYRO_SCALE - filter::NAV + i]),
            accel_scale_factor: std::array::from_fn(|i| st.extra[filter::ACCEL_SCALE - filter::NAV + i]),
            baro_bias_m: st.baro_bias_m,
            clock_bias_m: st.clock_m,
            clock_drift_mps: st.clock_drift_mps,
            height_above_surface_m: st.ground_set.then(|| ins.lla.alt_m - st.extra[filter::GROUND - filter::NAV]),
            sigma_height_above_surface_m: st.ground_set.then(|| {
                let (d, g) = (POSITION + 2, filter::GROUND);
                // Var(dh - dg), with dh = -dr_down.
                (p[(d, d)] + p[(g, g)] + 2.0 * p[(d, g)]).max(0.0).sqrt()
            }),
            mode: if aided { "aided" } else { "inertial" }.into(),
        })
    }

    /// The status table and the observability summary at `now`: which error states the
    /// sensors in use correct, by the textbook's rules for this set (GNSS: position,
    /// velocity and, through them, tilt, the horizontal gyro biases and the accelerometer
    /// biases, yaw only while the vehicle accelerates; magnetometer: yaw and the vertical
    /// gyro bias; barometer: height; down laser: the height above the surface below), not
    /// a rank test of the filter's matrices.
    pub fn status_table(&self, now: SimTime) -> SensorStatusTable {
        use msgs::nav::SensorHealth::Healthy;
        let ok = |s: SensorId| self.status.health(s) == Some(Healthy);
        let mut observable = Vec::new();
        if self.filter.is_some() {
            if ok(SensorId::Gnss) {
                observable.extend(["position", "velocity", "roll_pitch", "gyro_bias_xy", "accel_bias"]);
                if self.cfg.gnss == GnssCoupling::Tight {
                    observable.push("clock");
                }
                observable.push("yaw_when_accelerating");
            } else if ok(SensorId::Baro) {
                observable.push("height");
            }
            if ok(SensorId::Mag) {
                observable.extend(["yaw", "gyro_bias_z"]);
            }
            if ok(SensorId::LaserDown) {
                observable.push("height_above_surface");
            }
        }
        SensorStatusTable {
            time: now,
            sensors: self.status.rows(),
            observable: observable.into_iter().map(String::from).collect(),
        }
    }

    /// Text events (alignment, status changes) since the last call.
    pub fn take_events(&mut self) -> Vec<(SimTime, String)> {
        std::mem::take(&mut self.events)
    }

    /// The present filter state (tests, diagnostics).
    pub fn state(&self) -> Option<&State> {
        self.filter.as_ref().map(|f| &f.now)
    }
}

fn yaw_known(wired: &[SensorId]) -> bool {
    wired.contains(&SensorId::Mag)
}

/// The GNSS integrity check against a wrong state: when most of the satellites have been
/// refused for [`NavConfig::reopen_after_s`] (the estimate has gone somewhere the
/// line-of-sight signals disagree with, typically after a start on a reflected fix, or
/// where a roll or pitch gyro or a horizontal accelerometer has stepped, which GNSS alone
/// sees), the position, velocity and clock uncertainty is reopened, with the tilt and the
/// horizontal IMU biases by the step [`NavConfig`] allows for, so that the pseudoranges can
/// pull the estimate back. Counted in `State::reopened`.
fn reopen_if_disagreeing(st: &mut State, r: &measure::TightResult, t: SimTime, cfg: &NavConfig) {
    let offered = r.fused.len() as u32 + r.refused;
    if offered < 4 || r.refused * 2 <= offered {
        st.gnss_disagree_since = None;
        return;
    }
    let since = *st.gnss_disagree_since.get_or_insert(t);
    if t.since(since).as_secs_f64() >= cfg.reopen_after_s {
        reopen_position(st, cfg);
        // The INS is the suspect: its tilt and biases too (a roll or pitch gyro step or an
        // accelerometer step shows in GNSS first).
        reopen_ins(st, cfg, cfg.reopen_after_s);
        st.gnss_disagree_since = None;
        st.reopened += 1;
    }
}

/// Reopens the position (by [`NavConfig::reopen_position_sigma_m`]), the velocity (1 m/s)
/// and the receiver clock's uncertainty, so that the pseudoranges can pull the estimate.
fn reopen_position(st: &mut State, cfg: &NavConfig) {
    st.flush_covariance();
    for i in 0..3 {
        st.kf.p[(POSITION + i, POSITION + i)] += cfg.reopen_position_sigma_m.powi(2);
        st.kf.p[(VELOCITY + i, VELOCITY + i)] += 1.0;
    }
    st.kf.p[(filter::CLOCK, filter::CLOCK)] += cfg.reopen_position_sigma_m.powi(2);
}

/// Reopens the INS's tilt, its roll and pitch gyro biases and its accelerometer biases by
/// the steps [`NavConfig`] allows for (the tilt by the gyro step over `over_s`): what a roll
/// or pitch gyro or an accelerometer step leaves, which GNSS alone sees first. The down
/// accelerometer's too: on a body pitched to fly its step shows horizontally, and with the
/// tilt alone reopened the filter took it into a tilt (5.8 deg RMS, a 0.3 m/s^2 step).
fn reopen_ins(st: &mut State, cfg: &NavConfig, over_s: f64) {
    st.flush_covariance();
    let (gyro, accel) = (cfg.imu_step_gyro_sigma_deg_s.to_radians(), cfg.imu_step_accel_sigma_mps2);
    for i in 0..2 {
        st.kf.p[(ATTITUDE + i, ATTITUDE + i)] += (gyro * over_s).powi(2);
        st.kf.p[(GYRO_BIAS + i, GYRO_BIAS + i)] += gyro * gyro;
    }
    for i in 0..3 {
        st.kf.p[(ACCEL_BIAS + i, ACCEL_BIAS + i)] += accel * accel;
    }
}

/// An epoch's NIS per part, tightly coupled: the larger of its pseudoranges' mean and
/// its range rates' mean, each refused part counted at the gate (a lower bound of what it
/// was). The larger, because an INS error shows in one kind first (a velocity error in
/// the range rates) and the other kind's many consistent parts would dilute it.
fn gnss_nis(r: &measure::TightResult, gate: f64) -> Option<f64> {
    let mean = |fused: &[f64], refused: u32| {
        let n = fused.len() + refused as usize;
        (n > 0).then(|| (fused.iter().sum::<f64>() + f64::from(refused) * gate) / n as f64)
    };
    match (mean(&r.fused, r.refused), mean(&r.rates_fused, r.rates_refused)) {
        (Some(a), Some(b)) => Some(a.max(b)),
        (a, b) => a.or(b),
    }
}

/// The IMU-fault monitor (thesis 3.2's integrity check, turned on the INS). Each aiding
/// sensor's NIS per degree of freedom is averaged over [`NavConfig::imu_fault_window_s`]
/// (a refused measurement counts at its gate). One sensor far from the INS may be that
/// sensor's fault (a barometer step, a reflection, a spoofer: its gate and the status
/// table deal with it), but two independent sensors far from it at once, averaging over
/// [`NavConfig::imu_fault_nis`], mean the INS is what is wrong: an IMU bias step (a shock,
/// a temperature jump) that the slow bias walks cannot follow. A vertical accelerometer
/// step shows in the barometer and GNSS, a heading gyro step in the magnetometer and
/// GNSS; a horizontal accelerometer or a roll or pitch gyro step shows in GNSS alone and
/// is not told from a GNSS fault here. The channel the far sensors see is reopened: for
/// the barometer, the down accelerometer's bias (by the step the configuration allows
/// for) with the vertical velocity and position errors such a step makes in two windows;
/// for the magnetometer, the down gyro's bias and the heading. The aiding sensors are then
/// accepted again and estimate the new bias. Counted in `ImuWatch::reopened`.
fn watch_the_imu(st: &mut State, sensor: SensorId, nis: Option<f64>, t: SimTime, cfg: &NavConfig) {
    let slot = match sensor {
        SensorId::Baro => 0,
        SensorId::Gnss => 1,
        SensorId::Mag => 2,
        _ => return,
    };
    let (Some(x), true) = (nis, cfg.imu_fault_window_s > 0.0) else { return };
    let w = &mut st.imu_watch;
    let mean = match w.mean_nis[slot] {
        Some((m, last)) => {
            let a = (-t.since(last).as_secs_f64() / cfg.imu_fault_window_s).exp();
            a * m + (1.0 - a) * x
        }
        None => x,
    };
    w.mean_nis[slot] = Some((mean, t));
    // A sensor silent for two windows (excluded, unplugged) no longer counts: its last
    // average says nothing about now.
    let recent = |last: SimTime| t.since(last).as_secs_f64() < 2.0 * cfg.imu_fault_window_s;
    let far: Vec<bool> =
        w.mean_nis.iter().map(|m| m.is_some_and(|(m, last)| m > cfg.imu_fault_nis && recent(last))).collect();
    if far.iter().filter(|f| **f).count() < 2 {
        return;
    }
    // The barometer sees the vertical channel (the accelerometers' down axis when level),
    // the magnetometer the heading (the gyros' down axis); GNSS both.
    let (vertical, heading) = (far[0], far[2]);
    let seen_after_s = 2.0 * cfg.imu_fault_window_s;
    let gyro = cfg.imu_step_gyro_sigma_deg_s.to_radians();
    let accel = cfg.imu_step_accel_sigma_mps2;
    st.flush_covariance();
    let p = &mut st.kf.p;
    if vertical {
        let dv = accel * seen_after_s;
        p[(ACCEL_BIAS + 2, ACCEL_BIAS + 2)] += accel * accel;
        p[(VELOCITY + 2, VELOCITY + 2)] += dv * dv;
        p[(POSITION + 2, POSITION + 2)] += (dv * seen_after_s / 2.0).powi(2);
    }
    if heading {
        p[(GYRO_BIAS + 2, GYRO_BIAS + 2)] += gyro * gyro;
        p[(ATTITUDE + 2, ATTITUDE + 2)] += (gyro * seen_after_s).powi(2);
    }
    // The averages start again from consistent, so that one more far sample is not taken
    // for a second step.
    st.imu_watch = filter::ImuWatch { mean_nis: [Some((1.0, t)); 3], reopened: st.imu_watch.reopened + 1 };
}

/// The spoofing monitor's look at a new GNSS epoch before it is fused (tightly coupled):
/// false when the epoch must not be fused, the receiver being excluded for a suspected
/// spoofer. Exclusion and re-admission go to the status table (and so to the events).
fn screen(p: &Pending, st: &mut State, cfg: &NavConfig, spoof: &mut SpoofWatch, table: &mut StatusTable) -> bool {
    let (Pending::Gnss(ep), GnssCoupling::Tight, true) = (p, cfg.gnss, cfg.spoofing_monitor) else { return true };
    let t = p.time();
    let lag_s = t.since(st.time).as_secs_f64();
    let c = measure::consistency(st, ep, lag_s, cfg);
    // The barometer and the magnetometer agree with the INS (their averaged NIS, as the
    // IMU-fault monitor keeps it).
    let calm = |slot: usize, bound: f64| st.imu_watch.mean_nis[slot].is_none_or(|(m, _)| m <= bound);
    let others_agree = calm(0, cfg.imu_fault_nis) && calm(2, cfg.ins_drift_mag_nis);
    match spoof.judge(c.as_ref(), others_agree, t, cfg) {
        Verdict::Fuse => true,
        Verdict::Refuse => false,
        Verdict::Detected(why) => {
            table.exclude(SensorId::Gnss, &why, t);
            false
        }
        Verdict::InsDrift(why) => {
            reopen_ins(st, cfg, cfg.ins_drift_s);
            // The heading too: its error turns the velocity as a tilt's does.
            let gyro = cfg.imu_step_gyro_sigma_deg_s.to_radians();
            st.kf.p[(ATTITUDE + 2, ATTITUDE + 2)] += (gyro * cfg.ins_drift_s).powi(2);
            st.kf.p[(GYRO_BIAS + 2, GYRO_BIAS + 2)] += gyro * gyro;
            for i in 0..3 {
                st.kf.p[(VELOCITY + i, VELOCITY + i)] += 1.0;
            }
            table.event(t, format!("nav: {why}"));
            true
        }
        Verdict::Cleared { why, reopen } => {
            table.readmit(SensorId::Gnss, &why, t);
            // The integrity check's clock starts again with the receiver.
            st.gnss_disagree_since = None;
            if reopen {
                reopen_position(st, cfg);
            }
            true
        }
    }
}

/// Fuses one measurement into `st` when its sensor is usable; true when it was accepted.
/// With `status`, the table is told the outcome; without, the measurement is one fused
/// before and fused again after a rewind (its sensor was usable then; nothing is counted).
fn fuse(p: &Pending, st: &mut State, cfg: &NavConfig, mut status: Option<&mut StatusTable>) -> bool {
    let t = p.time();
    let lag_s = t.since(st.time).as_secs_f64();
    let sensor = match p {
        Pending::Baro(..) => SensorId::Baro,
        Pending::Mag(..) => SensorId::Mag,
        Pending::Gnss(_) => SensorId::Gnss,
        Pending::LaserDown(_) => SensorId::LaserDown,
    };
    if let Some(table) = status.as_deref_mut()
        && !table.usable(sensor, t)
    {
        return false;
    }
    let mut gnss_nis_per_part = None;
    let o = match p {
        Pending::Baro(b, n) => measure::baro(st, b, *n, cfg),
        Pending::Mag(m, n) => measure::mag(st, m, *n, cfg),
        Pending::LaserDown(l) => measure::laser_height(st, l, cfg),
        Pending::Gnss(ep) => match cfg.gnss {
            GnssCoupling::Loose => match &ep.fix {
                Some(f) => measure::fix(st, f, lag_s, cfg),
                None => Outcome::Skipped,
            },
            GnssCoupling::Tight => {
                let r = measure::tight(st, ep, lag_s, cfg);
                reopen_if_disagreeing(st, &r, t, cfg);
                gnss_nis_per_part = gnss_nis(&r, cfg.gate_chi2_1dof);
                if !r.fused.is_empty() {
                    if let Some(table) = status.as_deref_mut() {
                        table.parts_refused(SensorId::Gnss, r.refused + r.rates_refused + r.carrier.refused);
                        table.rates_fused(SensorId::Gnss, &r.rates_fused);
                        if !r.carrier.fused.is_empty() {
                            table.carrier_fused(SensorId::Gnss, &r.carrier.fused);
                        }
                    }
                    Outcome::Fused { nis: r.fused.iter().sum(), dof: r.fused.len() as u32 }
                } else if r.refused > 0 {
                    Outcome::Refused
                } else {
                    Outcome::Skipped
                }
            }
            GnssCoupling::Off => Outcome::Skipped,
        },
    };
    // Kept in the history (fused again after a rewind) when it changed the state.
    let fused = matches!(o, Outcome::Fused { .. } | Outcome::Taken);
    let nis = match (sensor, o) {
        (SensorId::Gnss, _) if gnss_nis_per_part.is_some() => gnss_nis_per_part,
        (_, Outcome::Fused { nis, dof }) => Some(nis / f64::from(dof.max(1))),
        (_, Outcome::Refused) => Some(cfg.gate_chi2_1dof),
        (_, Outcome::Skipped | Outcome::Taken) => None,
    };
    watch_the_imu(st, sensor, nis, t, cfg);
    if let Some(table) = status {
        table.outcome(sensor, o, p.samples(), t, cfg);
        if fused {
            table.in_use(sensor, t);
        }
    }
    fused
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Ten satellites at rest over the sky seen by an antenna at rest, the pseudoranges
    /// from where the antenna is pretended to be (`moved`, NED) and the range rates of a
    /// velocity `drifting` (NED), with `bias` on the first satellite's pseudorange.
    pub(super) fn epoch(
        st: &State,
        moved: Vector3<f64>,
        drifting: Vector3<f64>,
        bias: f64,
    ) -> msgs::sensors::GnssEpoch {
        let rx = msgs::geo::ecef_from_lla(&st.ins.lla);
        let r = msgs::geo::ned_from_ecef_rotation(st.ins.lla.lat_rad, st.ins.lla.lon_rad).transpose();
        let observations = (0..10u8)
            .map(|k| {
                let (az, el) = ((f64::from(k) * 37.0).to_radians(), (15.0 + 7.0 * f64::from(k)).to_radians());
                let los = Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), -el.sin());
                let sat = rx + r * los * 2.2e7;
                let range = navcore::gnss::geometric_range_m(&sat, &(rx + r * moved));
                msgs::sensors::GnssObservation {
                    constellation: msgs::sensors::Constellation::Gps,
                    prn: k + 1,
                    pseudorange_m: range + if k == 0 { bias } else { 0.0 },
                    smoothed_pseudorange_m: 0.0,
                    carrier_phase_cycles: 0.0,
                    // The range rate of an antenna moving at `drifting`: -e . v.
                    doppler_hz: los.dot(&drifting) / measure::LAMBDA_L1_M,
                    cn0_dbhz: 50.0,
                    lock_time_s: 10.0,
                    sat_pos_ecef_m: sat.into(),
                    sat_clock_bias_m: 0.0,
                    sat_vel_ecef_mps: [0.0; 3],
                    elevation_deg: el.to_degrees(),
                    azimuth_deg: az.to_degrees(),
                    iono_model_m: 0.0,
                    tropo_model_m: 0.0,
                    path: msgs::sensors::SignalPath::Direct,
                }
            })
            .collect();
        msgs::sensors::GnssEpoch {
            time: st.time,
            gps_time_s: 0.0,
            satellites_above_mask: 10,
            observations,
            fix: None,
            base: None,
        }
    }

    /// A filter state at rest at 41 N 2 E, 100 m, level, with an identity covariance.
    pub(super) fn state() -> State {
        let cfg = NavConfig::default();
        State {
            time: SimTime::ZERO,
            ins: Inertial::new(Lla::from_deg(41.0, 2.0, 100.0), UnitQuaternion::identity()),
            baro_bias_m: 0.0,
            clock_m: 0.0,
            clock_drift_mps: 0.0,
            clock_set: true,
            extra: [0.0; filter::EXTRA],
            ground_set: false,
            ground_resets: 0,
            slots: [None; filter::SAT_SLOTS],
            noise: filter::ProcessModel::new(&cfg),
            pending: None,
            gnss_disagree_since: None,
            reopened: 0,
            imu_watch: Default::default(),
            carrier: Default::default(),
            kf: ErrorStateFilter::new(Cov::identity()),
        }
    }

    /// Most satellites refused for 2 s reopens the position uncertainty once; a majority
    /// accepted in between starts the clock again; too few satellites never count.
    #[test]
    fn a_state_the_satellites_keep_refusing_is_reopened() {
        let cfg = NavConfig::default();
        let mut st = state();
        let disagree = measure::TightResult { fused: vec![1.0], refused: 5, ..Default::default() };
        let agree = measure::TightResult { fused: vec![1.0; 5], refused: 1, ..Default::default() };
        let at = SimTime::from_secs_f64;
        reopen_if_disagreeing(&mut st, &disagree, at(0.0), &cfg);
        reopen_if_disagreeing(&mut st, &agree, at(1.0), &cfg);
        reopen_if_disagreeing(&mut st, &disagree, at(1.5), &cfg);
        reopen_if_disagreeing(&mut st, &disagree, at(3.0), &cfg);
        assert_eq!(st.reopened, 0, "the agreeing epoch restarted the 2 s");
        reopen_if_disagreeing(&mut st, &disagree, at(3.6), &cfg);
        assert_eq!(st.reopened, 1);
        assert!((st.kf.p[(POSITION, POSITION)] - (1.0 + 400.0)).abs() < 1e-9);
        let few = measure::TightResult { fused: vec![], refused: 3, ..Default::default() };
        for k in 0..10 {
            reopen_if_disagreeing(&mut st, &few, at(4.0 + k as f64), &cfg);
        }
        assert_eq!(st.reopened, 1, "three satellites say too little to reopen");
    }

    /// A slot holds the samples of its tenth of a second of the clock and closes when one
    /// falls in a later slot, with their mean time and values.
    #[test]
    fn a_slot_means_its_samples_and_closes_on_the_next() {
        let at = SimTime::from_secs_f64;
        let mut open = None;
        for k in 0..5 {
            let t = 1.0 + 0.02 * f64::from(k);
            assert!(Slot::add(&mut open, at(t), [t, 2.0 * t, 0.0], 0.1).is_none(), "sample {k} in the first slot");
        }
        let closed = Slot::add(&mut open, at(1.1), [0.0; 3], 0.1).expect("1.1 s is in the next slot");
        let (t, v) = closed.mean();
        assert_eq!(closed.n, 5);
        assert!((t.as_secs_f64() - 1.04).abs() < 1e-9 && (v[0] - 1.04).abs() < 1e-12 && (v[1] - 2.08).abs() < 1e-12);
        assert_eq!(open.map(|s| s.n), Some(1), "the new sample opened the next slot");
        assert_eq!(slot_index(at(1.0999), 0.1) + 1, slot_index(at(1.1), 0.1));
    }

    /// A climbing, turning vehicle (2 m/s, 0.5 rad/s): each closed slot's barometer mean is
    /// the height at the present state (1 mm) and its magnetometer mean the field seen at the present
    /// attitude (0.01 uT), not at their samples' mean time 50-60 ms before (without the
    /// referral the first slot is 0.1 m and 0.5 uT off): it adds the climb and undoes the
    /// turn.
    #[test]
    fn a_slot_mean_is_referred_to_the_present_state() {
        let cfg = NavConfig::default();
        let (climb, yaw_rate) = (2.0, 0.5);
        let mut st = state();
        st.ins.v_in_ned = Vector3::new(0.0, 0.0, -climb);
        let h0 = st.ins.lla.alt_m;
        let g = msgs::geo::normal_gravity_mps2(&st.ins.lla);
        let mut nav = Navigator::new(cfg, &[SensorId::Imu, SensorId::Baro, SensorId::Mag]);
        nav.filter = Some(Filter::new(st));
        let field_ned = Vector3::new(20.0, 1.0, 40.0);
        let field_at =
            |t: f64| nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), yaw_rate * t).inverse() * field_ned;
        let mut closed = Vec::new();
        for k in 1..=60u32 {
            let t = 0.005 * f64::from(k);
            let time = SimTime::from_secs_f64(t);
            nav.imu(&ImuSample {
                time,
                dt_s: 0.005,
                delta_theta_rad: Vector3::new(0.0, 0.0, yaw_rate * 0.005),
                delta_v_mps: Vector3::new(0.0, 0.0, -g * 0.005),
                gyro_rad_s: Vector3::new(0.0, 0.0, yaw_rate),
                accel_mps2: Vector3::new(0.0, 0.0, -g),
            });
            if k % 4 == 0 {
                let b = BaroSample {
                    time,
                    pressure_pa: msgs::sensors::isa_pressure_pa(h0 + climb * t),
                    temperature_c: 20.0,
                };
                let m = MagSample { time, field_ut: field_at(t) };
                nav.feed(&Delivery { sensor: SensorId::Baro, delivered_at: time, message: SensorMessage::Baro(b) });
                nav.feed(&Delivery { sensor: SensorId::Mag, delivered_at: time, message: SensorMessage::Mag(m) });
            }
            closed.append(&mut nav.pending);
        }
        // Slots [0, 0.1) (its samples from 0.02 s: four), [0.1, 0.2) and [0.2, 0.3), closed by
        // the next sample.
        assert_eq!(closed.len(), 6, "three slots of each sensor closed: {closed:?}");
        for p in &closed {
            let t = p.time().as_secs_f64();
            match p {
                Pending::Baro(b, n) => {
                    let h = msgs::sensors::isa_altitude_m(b.pressure_pa);
                    assert!(*n == 4 || *n == 5, "{n} samples");
                    assert!((h - (h0 + climb * t)).abs() < 1e-3, "height {h} at {t} s, {} m", h - (h0 + climb * t));
                }
                Pending::Mag(m, _) => {
                    let off = (m.field_ut - field_at(t)).norm();
                    assert!(off < 0.01, "field {off} uT off at {t} s");
                }
                _ => panic!("only barometer and magnetometer slots"),
            }
        }
    }

    /// A late measurement rewinds the filter; the ones fused since its step are fused again
    /// with it, so fusing one on time and a late earlier one after it ends exactly where
    /// fusing both at once in time order does (and dropping the re-fusion does not).
    #[test]
    fn a_late_measurement_keeps_the_ones_fused_after_it() {
        let cfg = NavConfig::default();
        let mut st = state();
        st.kf.p = Cov::identity() * 4.0;
        let sample = |k: u32| ImuSample {
            time: SimTime::from_secs_f64(0.005 * f64::from(k)),
            dt_s: 0.005,
            delta_theta_rad: Vector3::new(0.0, 0.0, 0.001),
            delta_v_mps: Vector3::new(0.01, 0.0, -9.8 * 0.005),
            gyro_rad_s: Vector3::new(0.0, 0.0, 0.2),
            accel_mps2: Vector3::new(2.0, 0.0, -9.8),
        };
        let height = |y: f64| {
            move |s: &mut State| {
                let mut h = nalgebra::SMatrix::<f64, 1, { filter::S }>::zeros();
                h[(0, POSITION + 2)] = 1.0;
                let _ = s.update(nalgebra::Vector1::new(y), h, nalgebra::Vector1::new(0.01), 100.0);
            }
        };
        let (mut a, mut b, mut dropped) = (Filter::new(st), Filter::new(st), Filter::new(st));
        for k in 1..=30 {
            for f in [&mut a, &mut b, &mut dropped] {
                f.imu(&sample(k), &cfg);
            }
        }
        let (early, late) = (SimTime::from_secs_f64(0.0625), SimTime::from_secs_f64(0.1375));
        // a: the later one on time, then the earlier one late, with the later again.
        a.rewind_and_replay(&[late], &cfg, |_, s| height(0.5)(s));
        a.rewind_and_replay(&[early, late], &cfg, |i, s| height(if i == 0 { -0.3 } else { 0.5 })(s));
        // b: both at once.
        b.rewind_and_replay(&[early, late], &cfg, |i, s| height(if i == 0 { -0.3 } else { 0.5 })(s));
        assert_eq!(a.now, b.now);
        dropped.rewind_and_replay(&[late], &cfg, |_, s| height(0.5)(s));
        dropped.rewind_and_replay(&[early], &cfg, |_, s| height(-0.3)(s));
        assert_ne!(dropped.now.ins.lla.alt_m, b.now.ins.lla.alt_m, "without the re-fusion the later one is lost");
        assert!(a.oldest() <= early && a.rewinds_to(early).is_some_and(|t| t <= early));
    }
}
