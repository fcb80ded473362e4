//! The copilot's error-state filter: the strapdown state ([`navcore::ins::Inertial`]) and
//! the states beyond Eq. 3.16's fifteen (43 in all), with the covariance of all, and a short
//! history of past states so that a measurement is fused at its time of validity.
//!
//! Error state: `[dr (NED m), dv (NED m/s), dpsi (rad), dw (rad/s), df (m/s^2)]` (Eq.
//! 3.16), then the barometer's offset (m), the receiver clock bias (m) and drift (m/s),
//! then the pseudoranges' correlated errors: the residual zenith ionospheric delay the
//! broadcast model leaves (m, mapped by the single-layer obliquity), the residual zenith
//! tropospheric delay (m), and one range bias per tracked satellite in
//! [`SAT_SLOTS`] slots (the broadcast orbit and clock error, metres, constant over
//! minutes), and last the gyros' and accelerometers' scale-factor errors (a MEMS IMU's are
//! about 1 %, drawn at turn-on: a 90 deg turn leaves 0.9 deg of heading error and a 4 m/s^2
//! acceleration 0.04 m/s^2 of velocity error, which a filter without them took for noise it
//! did not have: velocity NEES 4-8 at every corner of a flight), and last the height of the
//! surface below (ellipsoidal, m), which the down laser measures the vehicle against
//! ([`super::measure::laser_height`]; a random walk in the distance flown, uncorrelated
//! with the rest until the first scan). Those errors last a whole flight; a filter that
//! took them for white noise would average them away and believe itself to decimetres
//! while metres off (the first version did: position NEES 200). The pseudoranges' are
//! first-order Gauss-Markov processes, the scale factors constants, the surface's height a
//! random walk.
//! After each update the estimate is fed back into the nominal state and the error reset
//! (closed loop, section 3.5). `P` is propagated with `Phi = exp(F dt)` to second order
//! (Eq. 3.7), exploiting `F`'s sparsity ([`propagate_covariance`]), and updated in Joseph
//! form (kept symmetric).
//!
//! **Delayed measurements**: the filter keeps its recent IMU samples and every few steps a
//! snapshot (the prior state with its `P`); a measurement valid at `t` is fused at the step
//! of `t`, reached from the snapshot before it, and the IMU samples after it are propagated
//! again ([`Filter::rewind_and_replay`]), so a GNSS epoch
//! delivered 100 ms late corrects the state it describes, not the present one. The
//! measurements fused since that step are fused again in the same pass (their effect on
//! the present state would otherwise be lost: the barometer and magnetometer samples of
//! the 80 ms a GNSS epoch takes to arrive were, before this). The barometer's and the
//! magnetometer's averaged slots are referred to the present state instead (no rewind:
//! `nav::Navigator`'s `close_baro` and `close_mag`).

use super::config::NavConfig;
use msgs::SimTime;
use msgs::sensors::ImuSample;
use nalgebra::{SMatrix, SVector, Vector3};
#[cfg(test)]
use navcore::eskf::transition2;
use navcore::eskf::{self, ErrorStateFilter, UpdateError};
use navcore::ins::Inertial;
use std::collections::VecDeque;

/// Index of the barometer offset (m).
pub const BARO_BIAS: usize = 15;
/// Index of the receiver clock bias (m).
pub const CLOCK: usize = 16;
/// Index of the receiver clock drift (m/s).
pub const CLOCK_DRIFT: usize = 17;
/// The navigation states (the first block).
pub const NAV: usize = 18;
/// Index of the residual zenith ionospheric delay (m).
pub const IONO: usize = 18;
/// Index of the residual zenith tropospheric delay (m).
pub const TROPO: usize = 19;
/// Index of the first satellite's range bias (m).
pub const SAT0: usize = 20;
/// Satellites whose range biases the filter carries at once.
pub const SAT_SLOTS: usize = 16;
/// Index of the gyros' scale-factor errors (x, y, z; fractions).
pub const GYRO_SCALE: usize = SAT0 + SAT_SLOTS;
/// Index of the accelerometers' scale-factor errors (x, y, z; fractions).
pub const ACCEL_SCALE: usize = GYRO_SCALE + 3;
/// Index of the height of the surface below (ellipsoidal, m).
pub const GROUND: usize = ACCEL_SCALE + 3;
/// The error states.
pub const S: usize = GROUND + 1;
/// The correlated-error states after the navigation block.
pub const EXTRA: usize = S - NAV;

/// A covariance over the error states.
pub type Cov = SMatrix<f64, S, S>;
/// An error-state vector.
pub type ErrVec = SVector<f64, S>;

/// The state the filter carries.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct State {
    /// When it holds (the last IMU sample's time).
    pub time: SimTime,
    /// The strapdown state.
    pub ins: Inertial,
    /// Barometric height minus ellipsoidal height, m.
    pub baro_bias_m: f64,
    /// Receiver clock bias, m.
    pub clock_m: f64,
    /// Receiver clock drift, m/s.
    pub clock_drift_mps: f64,
    /// Whether the clock states hold a value (set by the first pseudorange epoch).
    pub clock_set: bool,
    /// The states after the navigation block: zenith ionosphere, zenith troposphere, one
    /// per satellite slot (m), the scale factors, the height of the surface below (m).
    pub extra: [f64; EXTRA],
    /// Whether the surface's height holds a value (set by the first down-laser scan, and
    /// taken again where the surface below changes).
    pub ground_set: bool,
    /// How often the surface's height was taken again from a scan.
    pub ground_resets: u32,
    /// Which satellite each slot holds, and when it was last used.
    pub slots: [Option<SatSlot>; SAT_SLOTS],
    /// The process noise.
    pub noise: ProcessModel,
    /// IMU steps not yet in the covariance.
    pub pending: Option<PendingStep>,
    /// Since when most satellites have been refused (the GNSS integrity check).
    pub gnss_disagree_since: Option<SimTime>,
    /// How often the position uncertainty was reopened by that check.
    pub reopened: u32,
    /// The IMU-fault monitor's memory ([`ImuWatch`]).
    pub imu_watch: ImuWatch,
    /// The last GNSS epoch's carrier phases, for the next one's differences.
    pub carrier: super::carrier::CarrierMemory,
    /// The covariance.
    pub kf: ErrorStateFilter<S>,
}

/// How far each independent aiding sensor's innovations have lately been from what the
/// filter expects, and how often the INS was found at fault (see `nav::watch_the_imu`).
/// Kept in the state so that a rewind and replay reaches the same decisions.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ImuWatch {
    /// Per sensor (barometer, GNSS, magnetometer): the mean NIS per degree of freedom over
    /// about the last [`super::NavConfig::imu_fault_window_s`] (1 when consistent), and when
    /// it was last updated.
    pub mean_nis: [Option<(f64, SimTime)>; 3],
    /// How often the IMU's biases were reopened.
    pub reopened: u32,
}

/// A satellite's slot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SatSlot {
    /// The satellite.
    pub key: (msgs::sensors::Constellation, u8),
    /// When its pseudorange was last used.
    pub last_used: SimTime,
}

impl State {
    /// Feeds an error estimate back (closed loop).
    pub fn inject(&mut self, dx: &ErrVec) {
        self.ins.inject(dx.as_slice());
        // What the carrier-phase differences must take back (only once an epoch is
        // remembered: with `carrier_phase`).
        let v3 = |i: usize| Vector3::new(dx[i], dx[i + 1], dx[i + 2]);
        let c = &mut self.carrier;
        if let Some((t0, _)) = c.at {
            let a = self.time.as_secs_f64() - t0.as_secs_f64();
            c.injected_ned += v3(eskf::POSITION);
            c.injected_v += v3(eskf::VELOCITY) * a;
            c.injected_psi += v3(eskf::ATTITUDE) * (0.5 * a * a);
        }
        self.baro_bias_m += dx[BARO_BIAS];
        self.clock_m += dx[CLOCK];
        self.clock_drift_mps += dx[CLOCK_DRIFT];
        for (i, e) in self.extra.iter_mut().enumerate() {
            *e += dx[NAV + i];
        }
    }

    /// Resets state `i` to `value` with variance `var`, uncorrelated with the rest.
    pub fn reset_state(&mut self, i: usize, value: f64, var: f64) {
        let p = &mut self.kf.p;
        p.row_mut(i).fill(0.0);
        p.column_mut(i).fill(0.0);
        p[(i, i)] = var;
        match i {
            CLOCK => self.clock_m = value,
            CLOCK_DRIFT => self.clock_drift_mps = value,
            BARO_BIAS => self.baro_bias_m = value,
            _ if i >= NAV => self.extra[i - NAV] = value,
            _ => {}
        }
    }

    /// One measurement: innovation `y`, sensitivity `h`, noise variances `r`, gated at
    /// `gate`. Applied and fed back unless refused; returns the NIS.
    pub fn update<const M: usize>(
        &mut self,
        y: SVector<f64, M>,
        h: SMatrix<f64, M, S>,
        r: SVector<f64, M>,
        gate: f64,
    ) -> Result<f64, UpdateError> {
        self.flush_covariance();
        let (dx, nis) = if M == 1 {
            self.kf.update_scalar(y[0], &h.row(0).transpose(), r[0], Some(gate))?
        } else {
            self.kf.update_nis(y, h, r, Some(gate))?
        };
        self.inject(&dx);
        Ok(nis)
    }

    /// Advances over one IMU sample: the nominal state at once, the covariance every
    /// [`NavConfig::covariance_interval_s`] (and before every measurement), over the
    /// accumulated interval.
    pub fn propagate(&mut self, imu: &ImuSample, cfg: &NavConfig) {
        let dt = imu.dt_s;
        if !(dt > 0.0 && dt < 1.0) {
            return;
        }
        let c0 = self.ins.c_bn();
        // The scale factors' estimates corrected first (then the biases, inside).
        let sg = Vector3::from_fn(|i, _| 1.0 - self.extra[GYRO_SCALE - NAV + i]);
        let sa = Vector3::from_fn(|i, _| 1.0 - self.extra[ACCEL_SCALE - NAV + i]);
        let dtheta = imu.delta_theta_rad.component_mul(&sg);
        let step = self.ins.mechanize(&dtheta, &imu.delta_v_mps.component_mul(&sa), dt);
        let decay = self.noise.decays(dt);
        for (e, d) in self.extra.iter_mut().zip(decay) {
            *e *= d;
        }
        self.clock_m += self.clock_drift_mps * dt;
        self.time = imu.time;
        let acc = self.pending.get_or_insert(PendingStep {
            c_start: c0,
            f_n_dt: Vector3::zeros(),
            theta_b: Vector3::zeros(),
            dt_s: 0.0,
            horizontal_m: 0.0,
        });
        acc.f_n_dt += step.ned_from_body * step.specific_force_in_body_mps2 * dt;
        acc.theta_b += dtheta;
        acc.dt_s += dt;
        acc.horizontal_m += self.ins.v_in_ned.xy().norm() * dt;
        if acc.dt_s >= cfg.covariance_interval_s {
            self.flush_covariance();
        }
    }

    /// Propagates the covariance over the steps not yet applied to it.
    pub fn flush_covariance(&mut self) {
        let Some(acc) = self.pending.take() else { return };
        let dt = acc.dt_s;
        let n = &self.noise;
        let mut q = [0.0; S];
        for i in 0..3 {
            q[eskf::VELOCITY + i] = n.accel_noise.powi(2) * dt;
            q[eskf::ATTITUDE + i] = n.gyro_noise.powi(2) * dt;
            q[eskf::GYRO_BIAS + i] = n.gyro_walk.powi(2) * dt;
            q[eskf::ACCEL_BIAS + i] = n.accel_walk.powi(2) * dt;
        }
        q[BARO_BIAS] = n.baro_walk.powi(2) * dt;
        q[CLOCK] = n.clock_walk.powi(2) * dt;
        q[CLOCK_DRIFT] = n.drift_walk.powi(2) * dt;
        q[GROUND] = n.ground_walk.powi(2) * acc.horizontal_m;
        // Gauss-Markov decay and the noise that keeps each process stationary.
        let decay = n.decays(dt);
        for (i, d) in decay.iter().enumerate() {
            let (sigma, tau) = n.correlation(i);
            if tau.is_finite() {
                q[NAV + i] = sigma * sigma * (1.0 - d * d);
            }
        }
        let step = navcore::strapdown::Step {
            ned_from_body: acc.c_start,
            specific_force_in_body_mps2: acc.c_start.transpose() * acc.f_n_dt / dt,
            dt_s: dt,
        };
        propagate_covariance(&mut self.kf.p, &step, &(acc.theta_b / dt), &decay, &q);
    }
}

/// The IMU steps whose covariance propagation is pending: the attitude at their start,
/// the specific force's integral in NED, the body's rotation and their length.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PendingStep {
    c_start: nalgebra::Matrix3<f64>,
    f_n_dt: Vector3<f64>,
    /// The rotation over the steps, body rad.
    theta_b: Vector3<f64>,
    dt_s: f64,
    /// The horizontal distance flown over them, m (the surface's height wanders with it).
    horizontal_m: f64,
}

/// The process noise the filter models (from [`NavConfig`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProcessModel {
    accel_noise: f64,
    gyro_noise: f64,
    gyro_walk: f64,
    accel_walk: f64,
    baro_walk: f64,
    clock_walk: f64,
    drift_walk: f64,
    iono: (f64, f64),
    tropo: (f64, f64),
    satellite: (f64, f64),
    gyro_scale: f64,
    accel_scale: f64,
    ground_walk: f64,
}

impl ProcessModel {
    /// From the configuration.
    pub fn new(cfg: &NavConfig) -> ProcessModel {
        ProcessModel {
            accel_noise: cfg.accel_noise_mps2_sqrt_hz,
            gyro_noise: cfg.gyro_noise_rad_s_sqrt_hz,
            gyro_walk: cfg.gyro_bias_walk_rad_s2_sqrt_hz,
            accel_walk: cfg.accel_bias_walk_mps3_sqrt_hz,
            baro_walk: cfg.baro_bias_walk_m_sqrt_s,
            clock_walk: cfg.clock_bias_walk_m_sqrt_s,
            drift_walk: cfg.clock_drift_walk_mps_sqrt_s,
            iono: (cfg.iono_zenith_sigma_m, cfg.atmosphere_correlation_s),
            tropo: (cfg.tropo_zenith_sigma_m, cfg.atmosphere_correlation_s),
            satellite: (cfg.satellite_range_sigma_m, cfg.satellite_correlation_s),
            gyro_scale: cfg.gyro_scale_factor_sigma,
            accel_scale: cfg.accel_scale_factor_sigma,
            ground_walk: cfg.ground_walk_m_sqrt_m,
        }
    }

    /// Each correlated state's decay over `dt` s, `exp(-dt / tau)` (1 for the constants).
    /// Three exponentials (the ionosphere's, the troposphere's and the satellites'
    /// correlation times), not one a state at every IMU step.
    pub fn decays(&self, dt: f64) -> [f64; EXTRA] {
        let of = |tau: f64| if tau.is_finite() { (-dt / tau).exp() } else { 1.0 };
        let (iono, tropo, satellite) = (of(self.iono.1), of(self.tropo.1), of(self.satellite.1));
        std::array::from_fn(|i| match i + NAV {
            IONO => iono,
            TROPO => tropo,
            j if j >= GYRO_SCALE => 1.0,
            _ => satellite,
        })
    }

    /// The sigma and correlation time of correlated state `i` (after the navigation
    /// block); the scale factors are constants (an infinite time: no decay, no noise), the
    /// surface's height a random walk (no decay; its noise is the distance's).
    pub fn correlation(&self, i: usize) -> (f64, f64) {
        match i + NAV {
            IONO => self.iono,
            TROPO => self.tropo,
            GROUND => (0.0, f64::INFINITY),
            j if j >= ACCEL_SCALE => (self.accel_scale, f64::INFINITY),
            j if j >= GYRO_SCALE => (self.gyro_scale, f64::INFINITY),
            _ => self.satellite,
        }
    }
}

/// `P = Phi P Phi^T + Q` for `Phi = I + F dt + (F dt)^2 / 2` (Eq. 3.7 to second order,
/// `F` of Eq. 3.17 with the clock's drift into its bias and the scale factors' columns
/// `-C diag(f)` into the velocity and `-C diag(w)` into the attitude, for the body rate
/// `w_b`), the correlated-error states decaying by `decay` (the scale factors' decay must
/// be 1: the decay is applied before `Phi - I`, which has their columns), and a diagonal `Q`. `Phi - I`
/// has eleven non-zero 3x3 blocks and a scalar, so the product costs a fifth of a dense
/// one; a test checks it against the dense. A symmetric `P` stays exactly symmetric.
pub fn propagate_covariance(
    p: &mut Cov,
    step: &navcore::strapdown::Step,
    w_b: &Vector3<f64>,
    decay: &[f64; EXTRA],
    q: &[f64; S],
) {
    let dt = step.dt_s;
    let blocks = transition_blocks(step, w_b);
    scale_by_decays(p, decay);
    // With M = Phi - I, Phi P Phi^T = P + A + A^T + M A^T for A = M P. M's rows are zero
    // but for the position, velocity and attitude (the first `MOVED`) and the clock's, so
    // A^T = P M^T (built from P's columns, contiguous) has those columns only, `at` for the
    // nine and `at_clock` for the clock's, and M A^T = M P M^T is non-zero only on those
    // rows and columns.
    const MOVED: usize = 9;
    let mut at = SMatrix::<f64, S, MOVED>::zeros();
    for (r, k, b) in &blocks {
        let cols = p.fixed_columns::<3>(*k) * b.transpose();
        let mut dst = at.fixed_columns_mut::<3>(*r);
        dst += cols;
    }
    let at_clock = p.column(CLOCK_DRIFT) * dt;
    // M A^T on the moved rows and columns (the clock's last).
    let mut mam = SMatrix::<f64, { MOVED + 1 }, { MOVED + 1 }>::zeros();
    for (r, k, b) in &blocks {
        for c in 0..MOVED {
            let col = b * at.fixed_view::<3, 1>(*k, c);
            let mut dst = mam.fixed_view_mut::<3, 1>(*r, c);
            dst += col;
        }
        let col = b * at_clock.fixed_rows::<3>(*k);
        let mut dst = mam.fixed_view_mut::<3, 1>(*r, MOVED);
        dst += col;
    }
    for c in 0..MOVED {
        mam[(MOVED, c)] += at[(CLOCK_DRIFT, c)] * dt;
    }
    mam[(MOVED, MOVED)] += at_clock[CLOCK_DRIFT] * dt;
    // The index of a moved row or column in `mam`.
    let moved = |i: usize| {
        if i < MOVED {
            Some(i)
        } else if i == CLOCK {
            Some(MOVED)
        } else {
            None
        }
    };
    let at_full = |i: usize, j: usize| {
        if j < MOVED {
            at[(i, j)]
        } else if j == CLOCK {
            at_clock[i]
        } else {
            0.0
        }
    };
    // The sum on the lower triangle of the moved columns and of the clock's row, mirrored
    // (exactly symmetric).
    let put = |p: &mut Cov, i: usize, j: usize| {
        let mut v = p[(i, j)] + at_full(i, j);
        if let Some(mi) = moved(i) {
            v += at_full(j, i);
            if let Some(mj) = moved(j) {
                v += mam[(mi, mj)];
            }
        }
        p[(i, j)] = v;
        p[(j, i)] = v;
    };
    for j in (0..MOVED).chain([CLOCK]) {
        for i in j..S {
            put(p, i, j);
        }
    }
    for j in MOVED..CLOCK {
        put(p, CLOCK, j);
    }
    for (i, qi) in q.iter().enumerate() {
        p[(i, i)] += qi;
    }
}

/// `Phi - I`'s eleven 3x3 blocks off the diagonal (row, column, block), the clock's
/// scalar aside.
fn transition_blocks(
    step: &navcore::strapdown::Step,
    w_b: &Vector3<f64>,
) -> [(usize, usize, nalgebra::Matrix3<f64>); 11] {
    use eskf::{ACCEL_BIAS as BA, ATTITUDE as AT, GYRO_BIAS as BG, POSITION as PO, VELOCITY as VE};
    use nalgebra::Matrix3;
    let dt = step.dt_s;
    let c = step.ned_from_body;
    let fx = navcore::skew(&(c * step.specific_force_in_body_mps2));
    let cf = c * Matrix3::from_diagonal(&step.specific_force_in_body_mps2);
    let cw = c * Matrix3::from_diagonal(w_b);
    let h = 0.5 * dt * dt;
    [
        (PO, VE, Matrix3::identity() * dt),
        (PO, AT, -fx * h),
        (PO, BA, -c * h),
        (PO, ACCEL_SCALE, -cf * h),
        (VE, AT, -fx * dt),
        (VE, BA, -c * dt),
        (VE, BG, fx * c * h),
        (VE, ACCEL_SCALE, -cf * dt),
        (VE, GYRO_SCALE, fx * cw * h),
        (AT, BG, -c * dt),
        (AT, GYRO_SCALE, -cw * dt),
    ]
}

/// `D P D` for the decays `D` (Phi's diagonal on the correlated states): entry (i, j)
/// times `d_i d_j`, which keeps `P` exactly symmetric. Where `d_j` is 1 only the
/// correlated rows change.
fn scale_by_decays(p: &mut Cov, decay: &[f64; EXTRA]) {
    if decay.iter().all(|&x| x == 1.0) {
        return;
    }
    let d: [f64; S] = std::array::from_fn(|i| if i >= NAV { decay[i - NAV] } else { 1.0 });
    for (j, col) in p.as_mut_slice().chunks_exact_mut(S).enumerate() {
        let dj = d[j];
        if dj == 1.0 {
            for (x, di) in col[NAV..].iter_mut().zip(&d[NAV..]) {
                *x *= di;
            }
        } else {
            for (x, di) in col.iter_mut().zip(&d) {
                *x *= di * dj;
            }
        }
    }
}

/// A snapshot is kept every this many IMU steps (a rewind re-propagates from the one
/// before a measurement: at 200 Hz, 50 ms at most; a snapshot at every step copied the
/// 15 kB state 200 times a second). Ten, the default covariance interval's steps: once the
/// barometer and the magnetometer no longer rewind the filter (their slot means are
/// referred to the present state, `nav::Navigator`), only late GNSS epochs do, five times
/// a second, and the copies saved outweigh the longer re-propagation (the copilot's
/// instructions in `open_sky` 5470 M against 5599 M with four, counted by callgrind).
pub const SNAPSHOT_EVERY: u64 = 10;

/// The filter with its history: the IMU samples of the last [`NavConfig::max_delay_s`], and
/// every [`SNAPSHOT_EVERY`]-th step's prior state (after propagating over its sample,
/// before any measurement at that step was fused).
#[derive(Debug, Clone)]
pub struct Filter {
    /// The present state.
    pub now: State,
    /// The IMU samples; `steps[k]` is step `first + k`.
    steps: VecDeque<ImuSample>,
    first: u64,
    /// Snapshots: the step's number and its prior state.
    snaps: VecDeque<(u64, State)>,
}

impl Filter {
    /// A filter starting at `state`.
    pub fn new(state: State) -> Filter {
        Filter { now: state, steps: VecDeque::new(), first: 0, snaps: VecDeque::new() }
    }

    /// Propagates over an IMU sample and keeps the step.
    pub fn imu(&mut self, imu: &ImuSample, cfg: &NavConfig) {
        self.now.propagate(imu, cfg);
        let n = self.first + self.steps.len() as u64;
        self.steps.push_back(*imu);
        if n.is_multiple_of(SNAPSHOT_EVERY) {
            self.snaps.push_back((n, self.now));
        }
        let keep = msgs::SimDuration::from_secs_f64(cfg.max_delay_s);
        // The oldest snapshot is needed while the next one is younger than the history.
        while self.snaps.len() > 1 && self.snaps.get(1).is_some_and(|s| self.now.time.since(s.1.time) > keep) {
            self.snaps.pop_front();
        }
        let from = self.snaps.front().map_or(n, |s| s.0);
        while self.first < from && self.steps.len() > 1 {
            self.steps.pop_front();
            self.first += 1;
        }
    }

    /// The body's rotation from `t` to the present state, body axes, rad: the gyros'
    /// increments since (the step that holds `t` in proportion), less the estimated biases
    /// and scale factors (only the steps the history still holds, where it does not reach
    /// back to `t`).
    pub fn body_rotation(&self, t: SimTime) -> Vector3<f64> {
        let st = &self.now;
        let scale = Vector3::from_fn(|i, _| 1.0 - st.extra[GYRO_SCALE - NAV + i]);
        let mut theta = Vector3::zeros();
        for s in self.steps.iter().rev() {
            if s.time <= t || !(s.dt_s > 0.0) {
                break;
            }
            let part = (s.time.since(t).as_secs_f64() / s.dt_s).min(1.0);
            theta += (s.delta_theta_rad.component_mul(&scale) - st.ins.gyro_bias_rad_s * s.dt_s) * part;
        }
        theta
    }

    /// The oldest time a measurement can still be fused at (the oldest snapshot's).
    pub fn oldest(&self) -> SimTime {
        self.snaps.front().map_or(self.now.time, |s| s.1.time)
    }

    /// Where fusing a measurement valid at `t` (not older than [`Filter::oldest`]) goes
    /// back to: the time of the last snapshot at or before it, when `t` is before the
    /// present state. Every measurement already fused at or after that time must be fused
    /// again with it ([`Filter::rewind_and_replay`] starts from that snapshot's prior);
    /// `None` when `t` is at or after the present state (fused into it, nothing goes back).
    pub fn rewinds_to(&self, t: SimTime) -> Option<SimTime> {
        if t >= self.now.time {
            return None;
        }
        self.snaps.iter().rev().find(|s| s.1.time <= t).map(|s| s.1.time)
    }

    /// The time of step `n` (the state's after propagating over it).
    fn step_time(&self, n: u64) -> Option<SimTime> {
        let k = usize::try_from(n.checked_sub(self.first)?).ok()?;
        self.steps.get(k).map(|s| s.time)
    }

    /// Fuses measurements at their times of validity: `times` ascending, none older than
    /// [`Filter::oldest`]; `fuse(i, state)` applies the `i`-th to the state that holds at
    /// its time (the last IMU step at or before it). From the snapshot before the earliest
    /// one (its prior), the IMU samples are propagated again, so the caller must include
    /// every measurement already fused since [`Filter::rewinds_to`] of the earliest (or
    /// they are lost from the estimate).
    pub fn rewind_and_replay(&mut self, times: &[SimTime], cfg: &NavConfig, mut fuse: impl FnMut(usize, &mut State)) {
        let Some(&first) = times.first() else { return };
        let start = self.rewinds_to(first).and_then(|at| self.snaps.iter().rposition(|s| s.1.time == at));
        let Some(start) = start else {
            for i in 0..times.len() {
                fuse(i, &mut self.now);
            }
            return;
        };
        let (n0, mut state) = self.snaps[start];
        let last = self.first + self.steps.len() as u64;
        let mut k = 0;
        for n in n0..last {
            if n > n0 {
                let imu = self.steps[(n - self.first) as usize];
                state.propagate(&imu, cfg);
                if n.is_multiple_of(SNAPSHOT_EVERY)
                    && let Some(s) = self.snaps.iter_mut().find(|s| s.0 == n)
                {
                    s.1 = state;
                }
            }
            let until = self.step_time(n + 1);
            while k < times.len() && until.is_none_or(|u| times[k] < u) {
                fuse(k, &mut state);
                k += 1;
            }
        }
        self.now = state;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The sparse product equals the dense `Phi P Phi^T + Q`, with `Phi` navcore's
    /// second-order transition on the 15 states and, for the rest, `I + F dt + (F dt)^2 / 2`
    /// of the dense `F` written out here (the clock's drift, the scale factors' columns),
    /// then the decays.
    #[test]
    fn the_sparse_propagation_is_the_dense_one() {
        use navcore::eskf::{ACCEL_BIAS, ATTITUDE, GYRO_BIAS, POSITION, VELOCITY};
        let step = navcore::strapdown::Step {
            ned_from_body: *nalgebra::Rotation3::from_euler_angles(0.1, -0.2, 2.0).matrix(),
            specific_force_in_body_mps2: Vector3::new(0.7, -0.3, -9.6),
            dt_s: 0.005,
        };
        let w_b = Vector3::new(0.3, -0.5, 1.2);
        // A dense, symmetric, positive P.
        let a = Cov::from_fn(|i, j| ((i * 7 + j * 3) % 11) as f64 * 0.1 + if i == j { 1.0 } else { 0.0 });
        let p0 = a * a.transpose();
        // The scale factors do not decay (their columns of F would not commute with it).
        let decay: [f64; EXTRA] =
            std::array::from_fn(|i| if NAV + i >= GYRO_SCALE { 1.0 } else { 1.0 - 0.001 * i as f64 });
        let q: [f64; S] = std::array::from_fn(|i| 1e-4 * i as f64);
        let c = step.ned_from_body;
        let f_n = c * step.specific_force_in_body_mps2;
        let mut f = Cov::zeros();
        let mut put = |r: usize, k: usize, m: nalgebra::Matrix3<f64>| f.fixed_view_mut::<3, 3>(r, k).copy_from(&m);
        put(POSITION, VELOCITY, nalgebra::Matrix3::identity());
        put(VELOCITY, ATTITUDE, -navcore::skew(&f_n));
        put(VELOCITY, ACCEL_BIAS, -c);
        put(ATTITUDE, GYRO_BIAS, -c);
        put(VELOCITY, ACCEL_SCALE, -c * nalgebra::Matrix3::from_diagonal(&step.specific_force_in_body_mps2));
        put(ATTITUDE, GYRO_SCALE, -c * nalgebra::Matrix3::from_diagonal(&w_b));
        f[(CLOCK, CLOCK_DRIFT)] = 1.0;
        let fdt = f * step.dt_s;
        let mut phi = Cov::identity() + fdt + fdt * fdt * 0.5;
        let t15 = transition2(&step);
        assert!((phi.fixed_view::<15, 15>(0, 0) - t15).abs().max() < 1e-15, "navcore's Phi is this F's");
        for i in 0..EXTRA {
            phi[(NAV + i, NAV + i)] = decay[i];
        }
        let dense = phi * p0 * phi.transpose() + Cov::from_diagonal(&SVector::<f64, S>::from(q));
        let mut sparse = p0;
        propagate_covariance(&mut sparse, &step, &w_b, &decay, &q);
        let worst = (dense - sparse).abs().max();
        assert!(worst < 1e-12 * dense.abs().max(), "{worst}");
        assert_eq!(sparse, sparse.transpose(), "exactly symmetric");
    }
}
