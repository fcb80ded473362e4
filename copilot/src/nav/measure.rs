//! Measurement models (thesis 3.5-3.6): each builds the innovation (measured minus
//! predicted from the nominal state), its sensitivity to the error states and its noise,
//! and applies it through the gate.
//!
//! - barometer: `h_baro = h + b_baro`;
//! - down laser ([`laser_height`]): the depth of the surface below the laser, `h - (C_b^n
//!   l)_down - h_ground`, from the returns near the vertical;
//! - magnetometer heading: the field turned into NED by the attitude must point at the
//!   declination (the exact sensitivity, tilt terms included);
//! - GNSS fix (loose): the antenna `r + C_b^n l` against the fix;
//! - pseudoranges (tight, Eq. 3.22-3.24): `rho + dt_sat - I - T = |R3(w tau) r_sat -
//!   r_ant| + c dt_rcv + F(el) dI + m(el) dT + b_sat`, with the residual zenith delays
//!   and the satellite's range bias the filter carries ([`super::filter`]), one scalar
//!   update a satellite, highest first, each gated;
//! - Doppler range rates (the dynamics, Eq. 3.18-3.20's role with the Doppler instead of
//!   carrier-phase differences): `-lambda f_D = e . (v_sat - v_ant) + c dt_rcv'`; and,
//!   with [`NavConfig::carrier_phase`], the carrier-phase differences themselves
//!   ([`super::carrier`]), before the pseudoranges.
//!
//! Every model uses only what a receiver or sensor reports (never the recorded `path`).

use super::config::NavConfig;
use super::filter::{BARO_BIAS, CLOCK, CLOCK_DRIFT, GROUND, IONO, NAV, S, SAT_SLOTS, SAT0, SatSlot, State, TROPO};
use msgs::SimTime;
use msgs::geo::{Lla, ecef_from_lla, ned_from_ecef_rotation};
use msgs::sensors::{BaroSample, FixMode, GnssEpoch, GnssFix, GnssObservation, LaserScan, MagSample, isa_altitude_m};
use nalgebra::{Matrix3, SMatrix, UnitQuaternion, Vector1, Vector3};
use navcore::eskf::{ATTITUDE, POSITION, UpdateError, VELOCITY};
use navcore::gnss::sat_in_reception_frame;
use navcore::skew;

/// L1 wavelength, m.
pub const LAMBDA_L1_M: f64 = 299_792_458.0 / 1_575.42e6;

/// What became of one measurement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Outcome {
    /// Fused; its NIS and degrees of freedom.
    Fused {
        /// Normalised innovation squared.
        nis: f64,
        /// Degrees of freedom.
        dof: u32,
    },
    /// Refused by the gate.
    Refused,
    /// Used to take a state afresh (the down laser's surface), with no innovation to test:
    /// kept in the history (fused again after a rewind), no NIS.
    Taken,
    /// Not usable (a singular innovation covariance, too few satellites, no clock yet).
    Skipped,
}

fn outcome(r: Result<f64, UpdateError>, dof: u32) -> Outcome {
    match r {
        Ok(nis) => Outcome::Fused { nis, dof },
        Err(UpdateError::Gated { .. }) => Outcome::Refused,
        Err(UpdateError::Singular) => Outcome::Skipped,
    }
}

type Row = SMatrix<f64, 1, S>;

/// The barometer: the mean of `samples` samples (its noise variance over their count).
pub fn baro(st: &mut State, b: &BaroSample, samples: u32, cfg: &NavConfig) -> Outcome {
    let h_baro = isa_altitude_m(b.pressure_pa);
    let y = h_baro - (st.ins.lla.alt_m + st.baro_bias_m);
    let mut h = Row::zeros();
    h[(0, POSITION + 2)] = -1.0;
    h[(0, BARO_BIAS)] = 1.0;
    let r = cfg.baro_sigma_m.powi(2) / f64::from(samples.max(1));
    outcome(st.update(Vector1::new(y), h, Vector1::new(r), cfg.gate_chi2_1dof), 1)
}

/// The depth of the surface below the down laser: the median of `range * (C_b^n d)_down`
/// over the returns whose direction `d` is within [`NavConfig::laser_nadir_window_deg`] of
/// the vertical, when there are [`NavConfig::laser_min_beams`] of them and their spread is
/// under [`NavConfig::laser_flat_m`] (else none: no return over water or beyond the range,
/// or not one flat surface). Returns the depth and the spread (the interquartile range
/// over 1.349, a Gaussian's sigma), m.
pub fn surface_depth(st: &State, scan: &LaserScan, cfg: &NavConfig) -> Option<(f64, f64)> {
    let [r, p, y] = cfg.laser_down_rpy_deg.map(f64::to_radians);
    let ned_from_mount = st.ins.ned_from_body * UnitQuaternion::from_euler_angles(r, p, y);
    let cos_window = cfg.laser_nadir_window_deg.to_radians().cos();
    let mut depths: Vec<f64> = nadir_beams(scan, &ned_from_mount, cos_window)
        .filter(|k| scan.ranges_m[*k] > 0.0 && scan.ranges_m[*k].is_finite())
        .filter_map(|k| {
            let a = scan.angle_min_rad + k as f64 * scan.angle_increment_rad;
            let down = (ned_from_mount * Vector3::new(a.cos(), a.sin(), 0.0)).z;
            (down >= cos_window).then(|| f64::from(scan.ranges_m[k]) * down)
        })
        .collect();
    if depths.len() < cfg.laser_min_beams as usize {
        return None;
    }
    depths.sort_by(f64::total_cmp);
    // The median, and the interquartile range as a sigma (a quarter of the returns may
    // be off the surface: mixed pixels at an edge, a person below).
    let quantile = |q: f64| {
        let x = q * (depths.len() - 1) as f64;
        let (i, f) = (x.floor() as usize, x.fract());
        depths[i] + f * (depths[(i + 1).min(depths.len() - 1)] - depths[i])
    };
    let spread = (quantile(0.75) - quantile(0.25)) / 1.349;
    (spread <= cfg.laser_flat_m).then_some((quantile(0.5), spread))
}

/// The beams that can be within the window of the vertical: a beam at angle `a` in the
/// scan plane points down by `R cos(a - phi)`, with `(R, phi)` the vertical's projection on
/// the plane, so only those within `acos(cos_window / R)` of `phi` (one beam of margin each
/// side, every turn of `phi` the scan covers) are tested, not all 1081 at every scan. An
/// angle step that is not a positive finite number gives every beam.
fn nadir_beams(scan: &LaserScan, ned_from_mount: &UnitQuaternion<f64>, cos_window: f64) -> impl Iterator<Item = usize> {
    let n = scan.ranges_m.len();
    let (a0, step) = (scan.angle_min_rad, scan.angle_increment_rad);
    let vertical = ned_from_mount.inverse() * Vector3::new(0.0, 0.0, 1.0);
    let r = vertical.xy().norm();
    let mut ranges = Vec::new();
    if !(step > 0.0 && step.is_finite() && a0.is_finite()) {
        ranges.push(0..n);
    } else if r >= cos_window && n > 0 {
        let phi = vertical.y.atan2(vertical.x);
        let half = (cos_window / r).min(1.0).acos();
        let last = (n - 1) as f64;
        for turn in [-1.0, 0.0, 1.0] {
            let centre = phi + turn * std::f64::consts::TAU;
            let lo = ((centre - half - a0) / step).floor() - 1.0;
            let hi = ((centre + half - a0) / step).ceil() + 1.0;
            if hi >= 0.0 && lo <= last {
                ranges.push(lo.max(0.0) as usize..hi.min(last) as usize + 1);
            }
        }
    }
    ranges.sort_by_key(|r| r.start);
    let mut merged: Vec<std::ops::Range<usize>> = Vec::new();
    for r in ranges {
        match merged.last_mut() {
            Some(m) if r.start <= m.end => m.end = m.end.max(r.end),
            _ => merged.push(r),
        }
    }
    merged.into_iter().flatten()
}

/// The down laser (thesis 3.10's altitude estimator, in the filter): the depth of the
/// surface below ([`surface_depth`]) against the laser's height less the surface's
/// ([`super::filter::GROUND`]): `z = h - (C_b^n l)_down - h_ground`, so `H` is -1 on the
/// down position error and -1 on the surface's; the attitude's part (through the mount's
/// lever `l`, centimetres, and the returns' directions, second order near the vertical) is
/// left out, its share in the noise. The first scan, and a scan the gate refuses (the
/// vehicle has flown over an edge onto another surface: a roof, a table, rubble), take the
/// surface's height from the scan, correlated with the height as it is (`h_ground = h -
/// (C l)_down - z`: its error is the height's plus the scan's noise), so that the next
/// scans hold the height above it; such a scan is `Taken` (a new surface is counted in
/// `State::ground_resets`). The laser holds the height above the surface, not the height
/// above the ellipsoid: a vertical error the INS made before the surface was taken stays
/// for the barometer and GNSS to correct.
pub fn laser_height(st: &mut State, scan: &LaserScan, cfg: &NavConfig) -> Outcome {
    let Some((depth, spread)) = surface_depth(st, scan, cfg) else { return Outcome::Skipped };
    let mount_down = (st.ins.c_bn() * Vector3::from(cfg.laser_down_position_m)).z;
    let laser_h = st.ins.lla.alt_m - mount_down;
    let r = cfg.laser_height_sigma_m.powi(2) + spread * spread;
    if !st.ground_set {
        take_ground(st, laser_h - depth, r);
        return Outcome::Taken;
    }
    let y = depth - (laser_h - st.extra[GROUND - NAV]);
    let mut h = Row::zeros();
    h[(0, POSITION + 2)] = -1.0;
    h[(0, GROUND)] = -1.0;
    match st.update(Vector1::new(y), h, Vector1::new(r), cfg.gate_chi2_1dof) {
        Err(UpdateError::Gated { .. }) => {
            take_ground(st, laser_h - depth, r);
            st.ground_resets += 1;
            Outcome::Taken
        }
        other => outcome(other, 1),
    }
}

/// Sets the surface's height to `height_m`, taken from a scan with noise variance `r`
/// against the present height: its error is the height's (`-dr_down`) plus the scan's.
fn take_ground(st: &mut State, height_m: f64, r: f64) {
    st.flush_covariance();
    let p = &mut st.kf.p;
    let column: SMatrix<f64, S, 1> = -p.column(POSITION + 2);
    let var = p[(POSITION + 2, POSITION + 2)] + r;
    p.set_column(GROUND, &column);
    p.set_row(GROUND, &column.transpose());
    p[(GROUND, GROUND)] = var;
    st.extra[GROUND - NAV] = height_m;
    st.ground_set = true;
}

/// Magnetic heading: the field measured in the body, levelled with the estimate's
/// attitude, against the declination.
///
/// The sensitivity to the tilt errors is the heading's derivative at the field the
/// estimate predicts (horizontal along the declination, at the measured dip `m_z / m_h`),
/// not at the measured field: the measured field's east component carries the noise that
/// also makes the innovation, and a sensitivity taken from it correlates with the
/// innovation. That product has a mean, `E[h_E y]`, which pushed the tilt and the
/// accelerometer bias together (a direction nothing observes at rest) on the ground: 1.5
/// deg of pitch before take-off with a perfect IMU, 5.6 deg with the magnetometer's noise
/// at its true 0.7 deg (`open_sky`, seed 2, 8 s after alignment: 0.2 and 0.7 deg/s).
pub fn mag(st: &mut State, m: &MagSample, samples: u32, cfg: &NavConfig) -> Outcome {
    let m_n = st.ins.c_bn() * m.field_ut;
    let mh2 = m_n.x * m_n.x + m_n.y * m_n.y;
    if mh2 < 1.0 {
        return Outcome::Skipped;
    }
    let (heading, tilt) = mag_heading(&m_n, cfg.declination_deg.to_radians());
    let y = wrap_pi(heading);
    let mut h = Row::zeros();
    h[(0, ATTITUDE)] = tilt[0];
    h[(0, ATTITUDE + 1)] = tilt[1];
    h[(0, ATTITUDE + 2)] = 1.0;
    let r = cfg.mag_heading_sigma_deg.to_radians().powi(2) / f64::from(samples.max(1));
    outcome(st.update(Vector1::new(y), h, Vector1::new(r), cfg.gate_chi2_1dof), 1)
}

/// What a magnetometer's field levelled into NED, `m_l`, says of the heading: the
/// declination less the field's azimuth (the heading's error when `m_l` was levelled with
/// the estimate's attitude; the heading itself when levelled with the tilt alone), and
/// how a tilt error (north, east) turns it, taken at the field the heading predicts
/// (horizontal along the declination, at the measured dip; see [`mag`]).
pub fn mag_heading(m_l: &Vector3<f64>, declination: f64) -> (f64, [f64; 2]) {
    let dip = m_l.z / (m_l.x * m_l.x + m_l.y * m_l.y).sqrt().max(1e-9);
    (declination - m_l.y.atan2(m_l.x), [-declination.cos() * dip, -declination.sin() * dip])
}

/// An angle into (-pi, pi].
pub fn wrap_pi(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let w = a.rem_euclid(t);
    if w > std::f64::consts::PI { w - t } else { w }
}

/// The antenna's offset from the IMU in NED, m.
fn antenna_in_ned(st: &State, cfg: &NavConfig) -> Vector3<f64> {
    st.ins.c_bn() * Vector3::from(cfg.gnss_antenna_m)
}

/// The receiver's fix, loosely coupled; `lag_s` is how much later than the state the fix
/// holds (the state's velocity carries it there).
pub fn fix(st: &mut State, f: &GnssFix, lag_s: f64, cfg: &NavConfig) -> Outcome {
    let per_dop = match f.mode {
        FixMode::Standalone => cfg.fix_sigma_per_dop_m,
        FixMode::Dgps => cfg.dgps_sigma_per_dop_m,
        FixMode::RtkFixed => cfg.rtk_sigma_m,
    };
    let (sh, sv) = match f.mode {
        FixMode::RtkFixed => (per_dop, 2.0 * per_dop),
        _ => (per_dop * f.hdop.max(0.5) / std::f64::consts::SQRT_2, per_dop * f.vdop.max(0.5)),
    };
    let lever = antenna_in_ned(st, cfg);
    let at = Lla::from_deg(f.lat_deg, f.lon_deg, f.alt_m);
    let y: Vector3<f64> = st.ins.ned_offset_to(&at) - lever - st.ins.v_in_ned * lag_s;
    let mut h = SMatrix::<f64, 3, S>::zeros();
    h.fixed_view_mut::<3, 3>(0, POSITION).copy_from(&Matrix3::identity());
    h.fixed_view_mut::<3, 3>(0, ATTITUDE).copy_from(&(-skew(&lever)));
    let r = Vector3::new(sh * sh, sh * sh, sv * sv);
    outcome(st.update(y, h, r, cfg.gate_chi2_3dof), 3)
}

/// One satellite as the tight coupling sees it from the present state.
pub(super) struct Geometry {
    /// Line of sight, NED unit vector from the antenna to the satellite.
    pub(super) e_ned: Vector3<f64>,
    /// The predicted geometric range (with the Earth's rotation in transit), m.
    pub(super) range_m: f64,
    /// The satellite's velocity in the reception frame, ECEF m/s.
    pub(super) sat_vel: Vector3<f64>,
    /// Line of sight in ECEF.
    pub(super) e_ecef: Vector3<f64>,
}

pub(super) fn geometry(o: &GnssObservation, ant_ecef: &Vector3<f64>, ned_from_ecef: &Matrix3<f64>) -> Geometry {
    let sat = sat_in_reception_frame(&Vector3::from(o.sat_pos_ecef_m), ant_ecef);
    let d = sat - ant_ecef;
    let range_m = d.norm();
    let e_ecef = d / range_m;
    // The same turn of the Earth during the transit applies to the velocity.
    let theta = navcore::gnss::OMEGA_E_RAD_S * range_m / navcore::gnss::C_MPS;
    let (s, c) = theta.sin_cos();
    let v = Vector3::from(o.sat_vel_ecef_mps);
    let sat_vel = Vector3::new(c * v.x + s * v.y, -s * v.x + c * v.y, v.z);
    Geometry { e_ned: ned_from_ecef * e_ecef, range_m, sat_vel, e_ecef }
}

/// The pseudorange's white noise of one observation, m, inflated for a probable
/// reflection ([`nlos_suspect`]).
pub fn pseudorange_sigma_m(o: &GnssObservation, cfg: &NavConfig) -> f64 {
    let thermal = cfg.pseudorange_sigma_45dbhz_m * 10f64.powf((45.0 - o.cn0_dbhz) / 20.0);
    let resid = cfg.pseudorange_sigma_residual_m / o.elevation_deg.to_radians().sin().max(0.2);
    let sigma = (thermal * thermal + resid * resid).sqrt();
    if nlos_suspect(o, cfg) { sigma * cfg.nlos_sigma_scale } else { sigma }
}

/// True when a signal is weaker than a line-of-sight one at its elevation by more than
/// [`NavConfig::nlos_cn0_deficit_db`]: what a receiver can tell of a reflection (C/N0
/// against the antenna's curve), not the simulation's `path`.
pub fn nlos_suspect(o: &GnssObservation, cfg: &NavConfig) -> bool {
    let s = o.elevation_deg.to_radians().sin().max(0.0);
    let los = cfg.los_cn0_horizon_dbhz + (cfg.los_cn0_zenith_dbhz - cfg.los_cn0_horizon_dbhz) * s;
    o.cn0_dbhz < los - cfg.nlos_cn0_deficit_db
}

/// The single-layer (350 km) ionospheric obliquity factor at an elevation.
pub fn iono_obliquity(elev_rad: f64) -> f64 {
    let k = 6_371.0 / (6_371.0 + 350.0) * elev_rad.cos();
    1.0 / (1.0 - k * k).sqrt()
}

/// The tropospheric mapping function (`1.001 / sqrt(0.002001 + sin^2 el)`, the simple
/// form receivers use).
pub fn tropo_mapping(elev_rad: f64) -> f64 {
    1.001 / (0.002_001 + elev_rad.sin().powi(2)).sqrt()
}

/// How long a slot keeps a satellite no longer used, s.
const SLOT_HOLD_S: f64 = 30.0;

/// The slot of a satellite's range bias, taking a free (or the longest unused) one for a
/// new satellite with its prior; `None` when every slot is in recent use.
fn slot_of(st: &mut State, key: (msgs::sensors::Constellation, u8), cfg: &NavConfig) -> Option<usize> {
    let t = st.time;
    if let Some(i) = st.slots.iter().position(|s| s.is_some_and(|s| s.key == key)) {
        if let Some(s) = st.slots[i].as_mut() {
            s.last_used = t;
        }
        return Some(i);
    }
    let free = (0..SAT_SLOTS)
        .filter(|&i| st.slots[i].is_none_or(|s| t.since(s.last_used).as_secs_f64() > SLOT_HOLD_S))
        .min_by_key(|&i| st.slots[i].map_or(SimTime::ZERO, |s| s.last_used))?;
    st.slots[free] = Some(SatSlot { key, last_used: t });
    st.reset_state(SAT0 + free, 0.0, cfg.satellite_range_sigma_m.powi(2));
    Some(free)
}

/// A satellite the filter uses: above the elevation mask and strong enough.
pub(super) fn usable(o: &GnssObservation, cfg: &NavConfig) -> bool {
    o.elevation_deg >= cfg.elevation_mask_deg && o.cn0_dbhz >= cfg.min_cn0_dbhz
}

/// What the tight coupling did with an epoch.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TightResult {
    /// Pseudoranges fused, with their NIS.
    pub fused: Vec<f64>,
    /// Pseudoranges refused by the gate.
    pub refused: u32,
    /// Range rates fused, with their NIS.
    pub rates_fused: Vec<f64>,
    /// Range rates refused.
    pub rates_refused: u32,
    /// Satellites below the mask or too weak.
    pub unused: u32,
    /// The carrier-phase differences ([`NavConfig::carrier_phase`]).
    pub carrier: super::carrier::CarrierResult,
}

/// The pseudoranges and Doppler of an epoch, tightly coupled; `lag_s` as in [`fix`].
pub fn tight(st: &mut State, ep: &GnssEpoch, lag_s: f64, cfg: &NavConfig) -> TightResult {
    let mut res = TightResult::default();
    let mut obs: Vec<&GnssObservation> = Vec::new();
    for o in &ep.observations {
        if usable(o, cfg) {
            obs.push(o);
        } else {
            res.unused += 1;
        }
    }
    if obs.is_empty() {
        return res;
    }
    obs.sort_by(|a, b| b.elevation_deg.total_cmp(&a.elevation_deg));
    if !st.clock_set {
        set_clock(st, &obs, lag_s, cfg);
    }
    if cfg.carrier_phase {
        res.carrier = super::carrier::differences(st, ep, lag_s, cfg);
    }
    for o in &obs {
        let Some(slot) = slot_of(st, (o.constellation, o.prn), cfg) else {
            res.unused += 1;
            continue;
        };
        let (y, h, r) = range_row(st, o, Some(slot), lag_s, cfg);
        match st.update(Vector1::new(y), h, Vector1::new(r), cfg.gate_chi2_1dof) {
            Ok(nis) => res.fused.push(nis),
            Err(UpdateError::Gated { .. }) => res.refused += 1,
            Err(UpdateError::Singular) => {}
        }
    }
    for o in &obs {
        let (y, h, r) = rate_row(st, o, cfg);
        match st.update(Vector1::new(y), h, Vector1::new(r), cfg.gate_chi2_1dof) {
            Ok(nis) => res.rates_fused.push(nis),
            Err(UpdateError::Gated { .. }) => res.rates_refused += 1,
            Err(UpdateError::Singular) => {}
        }
    }
    if cfg.carrier_phase {
        super::carrier::remember(st, ep, lag_s, cfg);
    }
    res
}

/// The antenna's ECEF position (at `lag_s` after the state) and the NED rotation there.
pub(super) fn antenna_ecef(st: &State, lag_s: f64, cfg: &NavConfig) -> (Vector3<f64>, Matrix3<f64>, Vector3<f64>) {
    let lever = antenna_in_ned(st, cfg);
    let l = st.ins.lla;
    let r = ned_from_ecef_rotation(l.lat_rad, l.lon_rad);
    let offset = lever + st.ins.v_in_ned * lag_s;
    (ecef_from_lla(&l) + r.transpose() * offset, r, lever)
}

/// Pseudorange innovation, sensitivity and noise of one satellite (its range bias in
/// `slot`; without one, the bias's prior is counted as noise).
fn range_row(st: &State, o: &GnssObservation, slot: Option<usize>, lag_s: f64, cfg: &NavConfig) -> (f64, Row, f64) {
    let (ant, r, lever) = antenna_ecef(st, lag_s, cfg);
    let g = geometry(o, &ant, &r);
    let el = o.elevation_deg.to_radians();
    let (fi, mt) = (iono_obliquity(el), tropo_mapping(el));
    let z = o.pseudorange_m + o.sat_clock_bias_m - o.iono_model_m - o.tropo_model_m;
    let sat_bias = slot.map_or(0.0, |k| st.extra[SAT0 + k - NAV]);
    let correlated = fi * st.extra[IONO - NAV] + mt * st.extra[TROPO - NAV] + sat_bias;
    let y = z - (g.range_m + st.clock_m + st.clock_drift_mps * lag_s + correlated);
    let mut h = Row::zeros();
    let hp = -g.e_ned.transpose();
    h.fixed_view_mut::<1, 3>(0, POSITION).copy_from(&hp);
    h.fixed_view_mut::<1, 3>(0, ATTITUDE).copy_from(&(g.e_ned.transpose() * skew(&lever)));
    h[(0, CLOCK)] = 1.0;
    h[(0, IONO)] = fi;
    h[(0, TROPO)] = mt;
    let mut r = pseudorange_sigma_m(o, cfg).powi(2);
    match slot {
        Some(k) => h[(0, SAT0 + k)] = 1.0,
        None => r += cfg.satellite_range_sigma_m.powi(2),
    }
    (y, h, r)
}

/// The antenna's velocity, NED m/s: the IMU's plus the lever arm's turn `C (w x l)`.
fn antenna_velocity(st: &State, cfg: &NavConfig) -> Vector3<f64> {
    st.ins.v_in_ned + st.ins.c_bn() * st.ins.rate_rad_s().cross(&Vector3::from(cfg.gnss_antenna_m))
}

/// Range-rate innovation, sensitivity and noise of one satellite.
fn rate_row(st: &State, o: &GnssObservation, cfg: &NavConfig) -> (f64, Row, f64) {
    let (ant, r, _) = antenna_ecef(st, 0.0, cfg);
    let g = geometry(o, &ant, &r);
    let v_ecef = r.transpose() * antenna_velocity(st, cfg);
    let z = -LAMBDA_L1_M * o.doppler_hz;
    let y = z - (g.e_ecef.dot(&(g.sat_vel - v_ecef)) + st.clock_drift_mps);
    let mut h = Row::zeros();
    h.fixed_view_mut::<1, 3>(0, VELOCITY).copy_from(&(-g.e_ned.transpose()));
    h[(0, CLOCK_DRIFT)] = 1.0;
    let scale = if nlos_suspect(o, cfg) { cfg.nlos_sigma_scale } else { 1.0 };
    (y, h, (cfg.doppler_sigma_mps * scale).powi(2))
}

/// The first pseudorange epoch sets the clock: the median of the ranges' residuals from the
/// present position (bias) and of the range rates' (drift), with a variance that covers
/// the position's uncertainty.
fn set_clock(st: &mut State, obs: &[&GnssObservation], lag_s: f64, cfg: &NavConfig) {
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (ant, r, _) = antenna_ecef(st, lag_s, cfg);
    let v_ecef = r.transpose() * antenna_velocity(st, cfg);
    let mut bias = Vec::new();
    let mut drift = Vec::new();
    for o in obs {
        let g = geometry(o, &ant, &r);
        bias.push(o.pseudorange_m + o.sat_clock_bias_m - o.iono_model_m - o.tropo_model_m - g.range_m);
        drift.push(-LAMBDA_L1_M * o.doppler_hz - g.e_ecef.dot(&(g.sat_vel - v_ecef)));
    }
    let pos_var =
        st.kf.p[(POSITION, POSITION)] + st.kf.p[(POSITION + 1, POSITION + 1)] + st.kf.p[(POSITION + 2, POSITION + 2)];
    st.reset_state(CLOCK, median(bias), pos_var + 25.0);
    st.reset_state(CLOCK_DRIFT, median(drift), 1.0);
    st.clock_set = true;
}

/// How far an epoch's satellites, taken together, put the antenna from the INS: one offset
/// (3 axes, NED) and a clock term fitted to the epoch's innovations by generalised least
/// squares, weighted by their full covariance (the filter's `H P H^T` and the noise, so
/// that the atmosphere's and the orbits' errors, shared by the satellites and carried in
/// the state, are not counted as evidence), before anything of the epoch is fused.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Agreement {
    /// The fitted offset, NED: m for the pseudoranges, m/s for the range rates.
    pub offset_ned: Vector3<f64>,
    /// Its chi-square against its covariance, 3 degrees of freedom: how far the
    /// satellites together put the antenna from the INS.
    pub chi2: f64,
    /// The chi-square of its horizontal part alone, 2 degrees of freedom.
    pub horizontal_chi2: f64,
    /// The satellites agree with each other on that offset: at least 6 of them, and the
    /// fit's residual chi-square (n - 4 degrees of freedom) inside its 99.9 % bound. A
    /// reflection or a satellite's fault moves one of them; a spoofer moves them all.
    pub agree: bool,
}

/// An epoch's [`Agreement`]s: the pseudoranges' position offset and the range rates'
/// velocity offset.
#[derive(Debug, Clone, PartialEq)]
pub struct Consistency {
    /// From the pseudoranges.
    pub position: Agreement,
    /// From the range rates (Doppler).
    pub velocity: Agreement,
    /// Satellites used (above the mask, strong enough, not suspected of a reflection),
    /// sorted.
    pub satellites: Vec<(msgs::sensors::Constellation, u8)>,
}

/// The epoch's [`Consistency`] with the INS (the state is not changed but for the
/// covariance's pending propagation, which any update does first), from the satellites
/// that look like line-of-sight signals (a group of reflections from one street can move
/// together, as a spoofer's signals do); `None` before the clock is set or with fewer than
/// five of them.
pub fn consistency(st: &mut State, ep: &GnssEpoch, lag_s: f64, cfg: &NavConfig) -> Option<Consistency> {
    if !st.clock_set {
        return None;
    }
    let obs: Vec<&GnssObservation> =
        ep.observations.iter().filter(|o| usable(o, cfg) && !nlos_suspect(o, cfg)).collect();
    if obs.len() < 5 {
        return None;
    }
    st.flush_covariance();
    let mut ranges = Vec::with_capacity(obs.len());
    let mut rates = Vec::with_capacity(obs.len());
    for o in &obs {
        let key = (o.constellation, o.prn);
        let slot = st.slots.iter().position(|s| s.is_some_and(|s| s.key == key));
        ranges.push(range_row(st, o, slot, lag_s, cfg));
        rates.push(rate_row(st, o, cfg));
    }
    let p = &st.kf.p;
    let mut satellites: Vec<_> = obs.iter().map(|o| (o.constellation, o.prn)).collect();
    satellites.sort();
    Some(Consistency {
        position: agreement(p, &ranges, POSITION, CLOCK)?,
        velocity: agreement(p, &rates, VELOCITY, CLOCK_DRIFT)?,
        satellites,
    })
}

/// The fit of [`Agreement`] to `rows` (innovation, sensitivity, noise variance): the offset
/// is the error state at `offset_at` (3 axes), the clock term the one at `clock_at`.
fn agreement(p: &super::filter::Cov, rows: &[(f64, Row, f64)], offset_at: usize, clock_at: usize) -> Option<Agreement> {
    use nalgebra::{DMatrix, DVector};
    let n = rows.len();
    let h = DMatrix::from_fn(n, S, |i, j| rows[i].1[(0, j)]);
    // H P H^T from P H^T over each row's few non-zero entries.
    let mut cov = DMatrix::zeros(n, n);
    for (i, (_, hi, r)) in rows.iter().enumerate() {
        let mut u = nalgebra::SVector::<f64, S>::zeros();
        for (k, hk) in hi.iter().enumerate() {
            if *hk != 0.0 {
                u.axpy(*hk, &p.column(k), 1.0);
            }
        }
        for (j, (_, hj, _)) in rows.iter().enumerate() {
            cov[(j, i)] = hj.transpose().dot(&u);
        }
        cov[(i, i)] += r;
    }
    let chol = cov.cholesky()?;
    let y = DVector::from_fn(n, |i, _| rows[i].0);
    let a = DMatrix::from_fn(n, 4, |i, j| h[(i, if j < 3 { offset_at + j } else { clock_at })]);
    let w_a = chol.solve(&a);
    let normal_inv = (a.transpose() * &w_a).try_inverse()?;
    let x = &normal_inv * (a.transpose() * chol.solve(&y));
    let offset = Vector3::new(x[0], x[1], x[2]);
    let offset_cov = Matrix3::from_fn(|i, j| normal_inv[(i, j)]);
    let chi2 = offset.dot(&(offset_cov.try_inverse()? * offset));
    let ne = nalgebra::Vector2::new(offset.x, offset.y);
    let horizontal_chi2 = ne.dot(&(offset_cov.fixed_view::<2, 2>(0, 0).into_owned().try_inverse()? * ne));
    let residual = &y - &a * &x;
    let fit_chi2 = residual.dot(&chol.solve(&residual));
    let agree = n >= 6 && fit_chi2 <= chi2_999(n - 4);
    Some(Agreement { offset_ned: offset, chi2, horizontal_chi2, agree })
}

/// The 99.9 % point of chi-square with `k` degrees of freedom (Wilson-Hilferty's cube-root
/// approximation: 13.9 for 2, against 13.8; 26.3 for 8, against 26.1).
fn chi2_999(k: usize) -> f64 {
    let k = k as f64;
    let c = 2.0 / (9.0 * k);
    k * (1.0 - c + 3.090_2 * c.sqrt()).powi(3)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A down scan of a surface at `surface_m` (ellipsoidal) from a laser whose IMU is at
    /// `alt_m` with `st`'s attitude, every other return `rough_m` deeper.
    fn down_scan(st: &State, alt_m: f64, surface_m: f64, rough_m: f64, cfg: &NavConfig) -> LaserScan {
        let [r, p, y] = cfg.laser_down_rpy_deg.map(f64::to_radians);
        let ned_from_mount = st.ins.ned_from_body * UnitQuaternion::from_euler_angles(r, p, y);
        let laser_h = alt_m - (st.ins.c_bn() * Vector3::from(cfg.laser_down_position_m)).z;
        let (first, step) = (-135f64.to_radians(), 0.25f64.to_radians());
        let ranges_m = (0..1081)
            .map(|k| {
                let a = first + f64::from(k) * step;
                let down = (ned_from_mount * Vector3::new(a.cos(), a.sin(), 0.0)).z;
                let depth = laser_h - surface_m + if k % 2 == 1 { rough_m } else { 0.0 };
                if down > 0.05 && depth / down < 30.0 { (depth / down) as f32 } else { 0.0 }
            })
            .collect();
        LaserScan::instant(st.time, "down", first, step, ranges_m)
    }

    /// The beams tested are a window around the vertical's direction in the scan plane:
    /// over many attitudes (and a mount turned to face up, where the window wraps past
    /// +-180 deg) the depth and spread are those of testing every beam, to the bit.
    #[test]
    fn only_the_beams_near_the_vertical_are_tested_and_they_are_the_same() {
        let mut st = crate::nav::tests::state();
        let all_beams = |st: &State, scan: &LaserScan, cfg: &NavConfig| {
            let [r, p, y] = cfg.laser_down_rpy_deg.map(f64::to_radians);
            let m = st.ins.ned_from_body * UnitQuaternion::from_euler_angles(r, p, y);
            let c = cfg.laser_nadir_window_deg.to_radians().cos();
            let mut d: Vec<f64> = (0..scan.ranges_m.len())
                .filter_map(|k| {
                    let a = scan.angle_min_rad + k as f64 * scan.angle_increment_rad;
                    let down = (m * Vector3::new(a.cos(), a.sin(), 0.0)).z;
                    (scan.ranges_m[k] > 0.0 && down >= c).then(|| f64::from(scan.ranges_m[k]) * down)
                })
                .collect();
            d.sort_by(f64::total_cmp);
            d
        };
        let mut seen = [0; 3];
        for (i, rpy) in [[0.0, -90.0, 0.0], [180.0, 90.0, 0.0], [0.0, -60.0, 30.0]].iter().enumerate() {
            let cfg = NavConfig {
                laser_down_rpy_deg: *rpy,
                laser_nadir_window_deg: 25.0,
                laser_flat_m: 1e6,
                ..NavConfig::default()
            };
            for k in 0..40 {
                let (roll, pitch) = ((k as f64 * 7.0 - 140.0).to_radians(), (k as f64 * 3.0 - 60.0).to_radians());
                st.ins.ned_from_body = UnitQuaternion::from_euler_angles(roll * 0.2, pitch * 0.3, k as f64);
                let mut scan = down_scan(&st, 100.0, 90.0, 0.0, &cfg);
                if i == 1 {
                    // A scan from 45 to 315 deg, past +-180 deg, where the vertical lies.
                    scan.angle_min_rad = 45f64.to_radians();
                    scan.ranges_m.iter_mut().for_each(|r| *r = 10.0);
                }
                let want = all_beams(&st, &scan, &cfg);
                let got = surface_depth(&st, &scan, &cfg);
                if want.len() >= cfg.laser_min_beams as usize {
                    seen[i] += 1;
                    let median = {
                        let x = 0.5 * (want.len() - 1) as f64;
                        let (j, f) = (x.floor() as usize, x.fract());
                        want[j] + f * (want[(j + 1).min(want.len() - 1)] - want[j])
                    };
                    assert_eq!(got.map(|g| g.0), Some(median), "attitude {k}, mount {rpy:?}");
                } else {
                    assert!(got.is_none());
                }
            }
        }
        assert!(seen.iter().all(|n| *n >= 5), "attitudes with a surface, per mount: {seen:?}");
    }

    /// The first scan takes the surface (correlated with the height: its error is the
    /// height's); later scans correct the height above it; a scan over a 2 m roof is a new
    /// surface, taken again and counted, the height left alone; rubble (a spread of returns)
    /// and no returns give nothing; a 15 deg roll reads the same depth.
    #[test]
    fn the_down_laser_holds_the_height_above_the_surface_and_takes_a_new_one_at_an_edge() {
        let cfg = NavConfig::default();
        let mut st = crate::nav::tests::state();
        let g = GROUND - NAV;
        assert_eq!(
            {
                let scan = down_scan(&st, 100.0, 90.0, 0.0, &cfg);
                laser_height(&mut st, &scan, &cfg)
            },
            Outcome::Taken
        );
        assert!(st.ground_set && (st.extra[g] - 90.0).abs() < 1e-4, "surface {}", st.extra[g]);
        assert_eq!(st.kf.p[(GROUND, POSITION + 2)], -st.kf.p[(POSITION + 2, POSITION + 2)]);
        // The height drifts while unaided; the truth is 0.3 m higher than the INS says.
        st.kf.p[(POSITION + 2, POSITION + 2)] += 1.0;
        let o = {
            let scan = down_scan(&st, 100.3, 90.0, 0.0, &cfg);
            laser_height(&mut st, &scan, &cfg)
        };
        assert!(matches!(o, Outcome::Fused { .. }), "{o:?}");
        assert!((st.ins.lla.alt_m - 100.3).abs() < 0.05, "height {}", st.ins.lla.alt_m);
        assert!((st.extra[g] - 90.0).abs() < 0.05, "surface {}", st.extra[g]);
        // Over a roof 2 m up.
        let alt = st.ins.lla.alt_m;
        assert_eq!(
            {
                let scan = down_scan(&st, alt, 92.0, 0.0, &cfg);
                laser_height(&mut st, &scan, &cfg)
            },
            Outcome::Taken
        );
        assert_eq!(st.ground_resets, 1);
        assert!((st.extra[g] - 92.0).abs() < 1e-3 && st.ins.lla.alt_m == alt, "surface {}", st.extra[g]);
        // Rubble and nothing.
        let before = st.kf.p;
        assert_eq!(
            {
                let scan = down_scan(&st, alt, 92.0, 0.6, &cfg);
                laser_height(&mut st, &scan, &cfg)
            },
            Outcome::Skipped
        );
        let mut empty = down_scan(&st, alt, 92.0, 0.0, &cfg);
        empty.ranges_m.iter_mut().for_each(|r| *r = 0.0);
        assert_eq!(laser_height(&mut st, &empty, &cfg), Outcome::Skipped);
        assert_eq!((st.kf.p, st.ground_resets), (before, 1), "neither changed the filter");
        // Rolled 15 deg: the returns near the vertical still read the depth.
        st.ins.ned_from_body = UnitQuaternion::from_euler_angles(15f64.to_radians(), 0.0, 0.0);
        let (depth, spread) = surface_depth(&st, &down_scan(&st, alt, 92.0, 0.0, &cfg), &cfg).expect("a surface");
        let laser_h = alt - (st.ins.c_bn() * Vector3::from(cfg.laser_down_position_m)).z;
        assert!((depth - (laser_h - 92.0)).abs() < 1e-4 && spread < 1e-4, "depth {depth}, spread {spread}");
    }

    /// Gaussian draws from a fixed seed (xorshift64* and Box-Muller): the crate has no
    /// random-number dependency.
    fn gaussians(seed: u64) -> impl FnMut() -> f64 {
        let mut x = seed;
        let mut uniform = move || {
            x ^= x >> 12;
            x ^= x << 25;
            x ^= x >> 27;
            ((x.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        move || (-2.0 * uniform().ln()).sqrt() * (std::f64::consts::TAU * uniform()).cos()
    }

    /// At rest, level and facing north in the field near Barcelona (45 uT, dip 54.5 deg,
    /// declination 1.5 deg), 500 magnetometer samples with 0.3 uT of noise per axis (10 s
    /// at 50 Hz), the tilt uncertain by 0.9 deg and nothing else aiding: the pitch (about
    /// east, which the heading hardly senses) stays where it was. With the tilt's
    /// sensitivity taken at the noisy measured field instead of the predicted one, the
    /// noise's product with the innovation has a mean, and the same samples walked the
    /// pitch 6.6 deg.
    #[test]
    fn noisy_magnetometer_samples_leave_the_tilt_where_it_was() {
        let mut st = crate::nav::tests::state();
        let cfg = NavConfig::default();
        st.kf.p = crate::nav::filter::Cov::identity() * 1e-8;
        let tilt = 0.9f64.to_radians().powi(2);
        st.kf.p[(ATTITUDE, ATTITUDE)] = tilt;
        st.kf.p[(ATTITUDE + 1, ATTITUDE + 1)] = tilt;
        st.kf.p[(ATTITUDE + 2, ATTITUDE + 2)] = 1.4f64.to_radians().powi(2);
        let (dip, dec) = (54.5f64.to_radians(), 1.5f64.to_radians());
        let field = Vector3::new(dip.cos() * dec.cos(), dip.cos() * dec.sin(), dip.sin()) * 45.0;
        let mut noise = gaussians(7);
        let mut fused = 0;
        for k in 0..500u64 {
            let n = Vector3::new(noise(), noise(), noise()) * 0.3;
            let m = MagSample { time: SimTime(k * 20_000_000), field_ut: field + n };
            fused += u32::from(matches!(mag(&mut st, &m, 1, &cfg), Outcome::Fused { .. }));
        }
        let (roll, pitch, yaw) = st.ins.ned_from_body.euler_angles();
        let deg = |a: f64| a.to_degrees();
        eprintln!("roll {:.3} pitch {:.3} yaw {:.3} deg, {fused} fused", deg(roll), deg(pitch), deg(yaw));
        assert!(fused >= 495, "{fused}");
        assert!(deg(pitch).abs() < 0.1, "the pitch walked {:.3} deg", deg(pitch));
        assert!(deg(yaw).abs() < 0.2 && deg(roll).abs() < 0.2, "roll {:.3} yaw {:.3} deg", deg(roll), deg(yaw));
    }

    /// The spoofing monitor's fit: signals consistent with the antenna where the INS is
    /// give small chi-squares; all of them moved 20 m north give that offset, large and
    /// agreed on; so does a 1 m/s velocity; one satellite 30 m off is a disagreement, not an
    /// offset; fewer than five satellites give nothing.
    #[test]
    fn the_epoch_fit_finds_an_offset_all_satellites_agree_on() {
        let cfg = NavConfig { gnss_antenna_m: [0.0; 3], ..NavConfig::default() };
        let mut st = crate::nav::tests::state();
        st.kf.p = super::super::filter::Cov::identity() * 0.01;
        let zero = Vector3::zeros();
        let ep = crate::nav::tests::epoch(&st, zero, zero, 0.0);
        let c = consistency(&mut st, &ep, 0.0, &cfg).expect("ten satellites");
        assert!(c.position.chi2 < 1e-3 && c.velocity.chi2 < 1e-3, "{c:?}");
        assert!(c.position.agree && c.velocity.agree && c.satellites.len() == 10);
        let north = Vector3::new(20.0, 0.0, 0.0);
        let ep = crate::nav::tests::epoch(&st, north, zero, 0.0);
        let c = consistency(&mut st, &ep, 0.0, &cfg).expect("fit");
        assert!((c.position.offset_ned - north).norm() < 0.01, "{:?}", c.position.offset_ned);
        assert!(c.position.chi2 > 100.0 && c.position.agree && c.velocity.chi2 < 1e-3, "{c:?}");
        let east = Vector3::new(0.0, 1.0, 0.0);
        let ep = crate::nav::tests::epoch(&st, zero, east, 0.0);
        let c = consistency(&mut st, &ep, 0.0, &cfg).expect("fit");
        assert!((c.velocity.offset_ned - east).norm() < 1e-4, "{:?}", c.velocity.offset_ned);
        assert!(c.velocity.chi2 > 30.0 && c.velocity.agree && c.position.chi2 < 1e-3, "{c:?}");
        let ep = crate::nav::tests::epoch(&st, zero, zero, 30.0);
        let c = consistency(&mut st, &ep, 0.0, &cfg).expect("fit");
        assert!(!c.position.agree && c.velocity.agree, "{c:?}");
        let mut few = crate::nav::tests::epoch(&st, north, zero, 0.0);
        few.observations.truncate(4);
        assert!(consistency(&mut st, &few, 0.0, &cfg).is_none());
    }

    #[test]
    fn angles_wrap_into_a_half_open_turn() {
        assert!((wrap_pi(3.0 * std::f64::consts::PI) - std::f64::consts::PI).abs() < 1e-12);
        assert!((wrap_pi(-0.5) + 0.5).abs() < 1e-12);
        assert!((wrap_pi(7.0) - (7.0 - std::f64::consts::TAU)).abs() < 1e-12);
    }
}
