//! Measurement models (thesis 3.5-3.6): each builds the innovation (measured minus
//! predicted from the nominal state), its sensitivity to the error states and its noise,
//! and applies it through the gate.
//!
//! - barometer: `h_baro = h + b_baro`;
//! - magnetometer heading: the field turned into NED by the attitude must point at the
//!   declination (the exact sensitivity, tilt terms included);
//! - GNSS fix (loose): the antenna `r + C_b^n l` against the fix;
//! - pseudoranges (tight, Eq. 3.22-3.24): `rho + dt_sat - I - T = |R3(w tau) r_sat -
//!   r_ant| + c dt_rcv + F(el) dI + m(el) dT + b_sat`, with the residual zenith delays
//!   and the satellite's range bias the filter carries ([`super::filter`]), one scalar
//!   update a satellite, highest first, each gated;
//! - Doppler range rates (the dynamics, Eq. 3.18-3.20's role with the Doppler instead of
//!   carrier-phase differences): `-lambda f_D = e . (v_sat - v_ant) + c dt_rcv'`.
//!
//! Every model uses only what a receiver or sensor reports (never the recorded `path`).

use super::config::NavConfig;
use super::filter::{BARO_BIAS, CLOCK, CLOCK_DRIFT, IONO, NAV, S, SAT_SLOTS, SAT0, SatSlot, State, TROPO};
use msgs::SimTime;
use msgs::geo::{Lla, ecef_from_lla, ned_from_ecef_rotation};
use msgs::sensors::{BaroSample, FixMode, GnssEpoch, GnssFix, GnssObservation, MagSample, isa_altitude_m};
use nalgebra::{Matrix3, SMatrix, Vector1, Vector3};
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

/// The barometer.
pub fn baro(st: &mut State, b: &BaroSample, cfg: &NavConfig) -> Outcome {
    let h_baro = isa_altitude_m(b.pressure_pa);
    let y = h_baro - (st.ins.lla.alt_m + st.baro_bias_m);
    let mut h = Row::zeros();
    h[(0, POSITION + 2)] = -1.0;
    h[(0, BARO_BIAS)] = 1.0;
    outcome(st.update(Vector1::new(y), h, Vector1::new(cfg.baro_sigma_m.powi(2)), cfg.gate_chi2_1dof), 1)
}

/// Magnetic heading.
pub fn mag(st: &mut State, m: &MagSample, cfg: &NavConfig) -> Outcome {
    let m_n = st.ins.c_bn() * m.field_ut;
    let mh2 = m_n.x * m_n.x + m_n.y * m_n.y;
    if mh2 < 1.0 {
        return Outcome::Skipped;
    }
    let y = wrap_pi(cfg.declination_deg.to_radians() - m_n.y.atan2(m_n.x));
    let mut h = Row::zeros();
    h[(0, ATTITUDE)] = -m_n.x * m_n.z / mh2;
    h[(0, ATTITUDE + 1)] = -m_n.y * m_n.z / mh2;
    h[(0, ATTITUDE + 2)] = 1.0;
    let r = cfg.mag_heading_sigma_deg.to_radians().powi(2);
    outcome(st.update(Vector1::new(y), h, Vector1::new(r), cfg.gate_chi2_1dof), 1)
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
struct Geometry {
    /// Line of sight, NED unit vector from the antenna to the satellite.
    e_ned: Vector3<f64>,
    /// The predicted geometric range (with the Earth's rotation in transit), m.
    range_m: f64,
    /// The satellite's velocity in the reception frame, ECEF m/s.
    sat_vel: Vector3<f64>,
    /// Line of sight in ECEF.
    e_ecef: Vector3<f64>,
}

fn geometry(o: &GnssObservation, ant_ecef: &Vector3<f64>, ned_from_ecef: &Matrix3<f64>) -> Geometry {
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
}

/// The pseudoranges and Doppler of an epoch, tightly coupled; `lag_s` as in [`fix`].
pub fn tight(st: &mut State, ep: &GnssEpoch, lag_s: f64, cfg: &NavConfig) -> TightResult {
    let mut res = TightResult::default();
    let mut obs: Vec<&GnssObservation> = Vec::new();
    for o in &ep.observations {
        if o.elevation_deg >= cfg.elevation_mask_deg && o.cn0_dbhz >= cfg.min_cn0_dbhz {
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
    for o in &obs {
        let Some(slot) = slot_of(st, (o.constellation, o.prn), cfg) else {
            res.unused += 1;
            continue;
        };
        let (y, h, r) = range_row(st, o, slot, lag_s, cfg);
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
    res
}

/// The antenna's ECEF position (at `lag_s` after the state) and the NED rotation there.
fn antenna_ecef(st: &State, lag_s: f64, cfg: &NavConfig) -> (Vector3<f64>, Matrix3<f64>, Vector3<f64>) {
    let lever = antenna_in_ned(st, cfg);
    let l = st.ins.lla;
    let r = ned_from_ecef_rotation(l.lat_rad, l.lon_rad);
    let offset = lever + st.ins.v_in_ned * lag_s;
    (ecef_from_lla(&l) + r.transpose() * offset, r, lever)
}

/// Pseudorange innovation, sensitivity and noise of one satellite (its range bias in
/// `slot`).
fn range_row(st: &State, o: &GnssObservation, slot: usize, lag_s: f64, cfg: &NavConfig) -> (f64, Row, f64) {
    let (ant, r, lever) = antenna_ecef(st, lag_s, cfg);
    let g = geometry(o, &ant, &r);
    let el = o.elevation_deg.to_radians();
    let (fi, mt) = (iono_obliquity(el), tropo_mapping(el));
    let z = o.pseudorange_m + o.sat_clock_bias_m - o.iono_model_m - o.tropo_model_m;
    let correlated = fi * st.extra[IONO - NAV] + mt * st.extra[TROPO - NAV] + st.extra[SAT0 + slot - NAV];
    let y = z - (g.range_m + st.clock_m + st.clock_drift_mps * lag_s + correlated);
    let mut h = Row::zeros();
    let hp = -g.e_ned.transpose();
    h.fixed_view_mut::<1, 3>(0, POSITION).copy_from(&hp);
    h.fixed_view_mut::<1, 3>(0, ATTITUDE).copy_from(&(g.e_ned.transpose() * skew(&lever)));
    h[(0, CLOCK)] = 1.0;
    h[(0, IONO)] = fi;
    h[(0, TROPO)] = mt;
    h[(0, SAT0 + slot)] = 1.0;
    (y, h, pseudorange_sigma_m(o, cfg).powi(2))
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn angles_wrap_into_a_half_open_turn() {
        assert!((wrap_pi(3.0 * std::f64::consts::PI) - std::f64::consts::PI).abs() < 1e-12);
        assert!((wrap_pi(-0.5) + 0.5).abs() < 1e-12);
        assert!((wrap_pi(7.0) - (7.0 - std::f64::consts::TAU)).abs() < 1e-12);
    }
}
