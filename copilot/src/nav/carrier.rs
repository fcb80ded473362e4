//! Sequential carrier-phase differences (thesis 3.6, Eq. 3.18-3.20: the thesis's own
//! "pseudoranges/carrier phases with inertial delta-v, delta-theta"): between two
//! consecutive epochs, a satellite tracked without a slip changes its carrier phase by the
//! change of its range, to millimetres, with the integer ambiguity gone. Against the INS's
//! own change of position over the interval, that measures the INS's velocity error
//! integrated over the interval (and, through the specific force, its tilt and
//! accelerometer errors), with the lever arm's turn (Eq. 3.20's `delta xi`).
//!
//! - Measurement, per satellite `j`: `z_j = lambda (phi_j(t_m) - phi_j(t_m-1))` against
//!   `rho_j(t_m) - rho_j(t_m-1)`, each `rho` the carrier's model with the broadcast
//!   models, `|R3(w tau) r_sat - r_ant| - dt_sat + T - I`, at the antenna the filter held
//!   then: at `t_m-1` after that epoch's updates, at `t_m` before this one's, less the
//!   position corrections the filter injected between the two (a barometer's update moves
//!   the estimate, not the antenna), and with what its velocity and attitude corrections
//!   within the interval changed of the INS's motion.
//! - Sensitivity: the INS's position-change error is `integral of dv ~ dt dv(t_m) - dt^2/2
//!   dv'(t_m)` with `dv' = F_v dx` (the filter's own `F`: `-[f x]` on the attitude, `-C` on
//!   the accelerometer biases, `-C diag(f)` on their scale factors), and the attitude
//!   error's own change over the interval through `[f x]` (`dt^3/6 [f x] C` on the gyro
//!   biases), projected on the line of sight as a pseudorange's position is; plus the
//!   lever arm's turn,
//!   `e^T [xi(t_m) - xi(t_m-1)] x` on the attitude. This is Eq. 3.20's `Phi` integral to
//!   first order in the interval, about the present error state, as the thesis does (no
//!   copy of the past state is kept: the process noise over the interval is counted in
//!   [`NavConfig::carrier_sigma_m`]).
//! - The receiver's clock: its change over the interval is the same for every satellite,
//!   so it is removed rather than estimated (the thesis's "difference of differences",
//!   which "removes the receiver clock drift error"): the whitened differences are
//!   projected on the complement of the clock's direction by a Householder reflection,
//!   giving `n - 1` independent unit-variance combinations, fused one by one. The filter's
//!   clock model (a random walk of 0.05 m/s/sqrt(s) on the drift) would otherwise swamp
//!   millimetres.
//! - What is used: satellites above the mask, in both epochs, locked since before the
//!   previous one (`lock_time_s` at least the interval: a slip or a re-acquisition
//!   restarts it), not suspected reflected by their C/N0 ([`super::measure::nlos_suspect`]: a
//!   reflection's path length changes as the vehicle moves); at least
//!   [`NavConfig::carrier_min_satellites`]. Before anything is fused the combinations'
//!   chi-square is tested (`n - 1` degrees of freedom, 99.9 %); while it fails, the
//!   satellite farthest from the others' common change is left out (an undetected slip or
//!   a reflection that keeps its C/N0).
//!
//! Only what a receiver reports is used (never the recorded `path`).
//!
//! Measured ([`NavConfig::carrier_phase`] has the figures): the velocity about 15 % closer
//! to the truth in every one of 40 `open_sky` flights, consistent (the combinations' NIS
//! 0.89), the position no better (its error is the pseudoranges' biases). Not yet: the
//! past state kept as a copy in the filter (stochastic cloning), which the heading-gyro
//! fault seems to need: the model about the present error state holds the reopened heading
//! badly (see [`NavConfig::carrier_phase`]).

use super::config::NavConfig;
use super::filter::{ACCEL_SCALE, GYRO_SCALE, S, State};
use super::measure::{LAMBDA_L1_M, antenna_ecef, geometry, nlos_suspect, usable};
use msgs::SimTime;
use msgs::sensors::{Constellation, GnssEpoch, GnssObservation};
use nalgebra::{DMatrix, DVector, Matrix3, SMatrix, SVector, Vector3};
use navcore::eskf::{ACCEL_BIAS, ATTITUDE, GYRO_BIAS, VELOCITY};
use navcore::skew;

/// The most satellites remembered from an epoch.
pub const CARRIER_SATS: usize = 24;

/// One satellite's carrier at the last epoch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CarrierSat {
    /// The satellite.
    pub key: (Constellation, u8),
    /// Its carrier phase, m (ambiguity included).
    pub phase_m: f64,
    /// Its carrier's model at the antenna the filter then held, m (without the receiver's
    /// clock).
    pub model_m: f64,
}

/// What the last epoch left for the next one's differences. Kept in the filter's state,
/// so that a rewind and replay sees the same.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CarrierMemory {
    /// The last epoch's time and the lever arm there, NED m.
    pub at: Option<(SimTime, Vector3<f64>)>,
    /// The position corrections injected since (NED, m): not motion of the antenna.
    pub injected_ned: Vector3<f64>,
    /// The velocity corrections injected since, each times the time from the last epoch
    /// to it (NED, m): before it the velocity's error was larger by it, which the INS's
    /// change of position carries.
    pub injected_v: Vector3<f64>,
    /// The attitude corrections injected since, each times half the square of that time
    /// (rad s^2): before it the attitude's error turned the specific force by it.
    pub injected_psi: Vector3<f64>,
    /// Its satellites.
    pub sats: [Option<CarrierSat>; CARRIER_SATS],
}

/// What the differences of an epoch did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CarrierResult {
    /// The combinations fused, with their NIS (one degree of freedom each).
    pub fused: Vec<f64>,
    /// Satellites left out by the chi-square test, or every one when too few remained.
    pub refused: u32,
}

type Row = SMatrix<f64, 1, S>;

/// The carrier's model of one satellite at an antenna (ECEF), m, without the receiver's
/// clock: the range with the Earth's turn, less the satellite's clock, with the
/// troposphere's delay and the ionosphere's advance.
fn model_m(o: &GnssObservation, ant: &Vector3<f64>, ned_from_ecef: &Matrix3<f64>) -> f64 {
    geometry(o, ant, ned_from_ecef).range_m - o.sat_clock_bias_m + o.tropo_model_m - o.iono_model_m
}

/// The satellites whose differences can be formed: usable, not suspect, with a carrier.
fn candidates<'a>(ep: &'a GnssEpoch, cfg: &NavConfig) -> impl Iterator<Item = &'a GnssObservation> {
    ep.observations.iter().filter(move |o| usable(o, cfg) && !nlos_suspect(o, cfg) && o.carrier_phase_cycles != 0.0)
}

/// Fuses the epoch's carrier differences (before its pseudoranges: the state is the one
/// the INS carried from the last epoch); `lag_s` as in [`super::measure::fix`].
pub fn differences(st: &mut State, ep: &GnssEpoch, lag_s: f64, cfg: &NavConfig) -> CarrierResult {
    let mut res = CarrierResult::default();
    let Some((t0, lever0)) = st.carrier.at else { return res };
    let dt = ep.time.since(t0).as_secs_f64();
    if !(dt > 0.0 && dt <= cfg.carrier_max_interval_s) {
        return res;
    }
    let (ant, r, lever) = antenna_ecef(st, lag_s, cfg);
    // The antenna as the INS alone moved it: the injected corrections taken back.
    let moved = ant - r.transpose() * st.carrier.injected_ned;
    let rows = sensitivity(st, dt, &(lever - lever0));
    // What the velocity and attitude corrections injected within the interval changed of
    // the INS's change of position (the model holds the present errors over all of it).
    let f_n = st.ins.c_bn() * st.ins.specific_force_mps2();
    let within = st.carrier.injected_v + skew(&f_n) * st.carrier.injected_psi;
    let mut sats: Vec<(f64, Row, f64)> = Vec::new();
    for o in candidates(ep, cfg).filter(|o| o.lock_time_s >= dt - 1e-3) {
        let Some(prev) = st.carrier.sats.iter().flatten().find(|s| s.key == (o.constellation, o.prn)) else {
            continue;
        };
        let z = o.carrier_phase_cycles * LAMBDA_L1_M - prev.phase_m;
        let e = geometry(o, &ant, &r).e_ned;
        let y = z - (model_m(o, &moved, &r) - prev.model_m) + e.dot(&within);
        let h = -e.transpose() * rows.0 + e.transpose() * rows.1;
        sats.push((y, h, cfg.carrier_sigma_m));
    }
    fuse(st, sats, cfg, &mut res);
    res
}

/// The INS's position-change error over `dt` as rows on the error state (NED, 3 x S): the
/// velocity's `dt dv` less `dt^2 / 2` of its rate (`F_v dx`); and the lever arm's turn
/// (3 x S, on the attitude) for the change `d_lever` of the lever arm in NED.
fn sensitivity(st: &State, dt: f64, d_lever: &Vector3<f64>) -> (SMatrix<f64, 3, S>, SMatrix<f64, 3, S>) {
    let c = st.ins.c_bn();
    let f_b = st.ins.specific_force_mps2();
    let f_n = c * f_b;
    let (half, sixth) = (0.5 * dt * dt, dt * dt * dt / 6.0);
    let mut motion = SMatrix::<f64, 3, S>::zeros();
    motion.fixed_view_mut::<3, 3>(0, VELOCITY).copy_from(&(Matrix3::identity() * dt));
    // -dt^2/2 F_v: F_v's attitude block is -[f x], its biases' -C, their scale's -C diag(f).
    motion.fixed_view_mut::<3, 3>(0, ATTITUDE).copy_from(&(skew(&f_n) * half));
    motion.fixed_view_mut::<3, 3>(0, ACCEL_BIAS).copy_from(&(c * half));
    motion.fixed_view_mut::<3, 3>(0, ACCEL_SCALE).copy_from(&(c * Matrix3::from_diagonal(&f_b) * half));
    // The attitude error's own change over the interval (F_psi: -C on the gyro biases, -C
    // diag(w) on their scale factors), through [f x], dt^3/6.
    let w_b = st.ins.rate_rad_s();
    motion.fixed_view_mut::<3, 3>(0, GYRO_BIAS).copy_from(&(skew(&f_n) * c * sixth));
    motion.fixed_view_mut::<3, 3>(0, GYRO_SCALE).copy_from(&(skew(&f_n) * c * Matrix3::from_diagonal(&w_b) * sixth));
    let mut lever = SMatrix::<f64, 3, S>::zeros();
    lever.fixed_view_mut::<3, 3>(0, ATTITUDE).copy_from(&skew(d_lever));
    (motion, lever)
}

/// Tests and fuses the differences `(innovation, sensitivity, sigma)`, the clock's common
/// change projected out.
fn fuse(st: &mut State, mut sats: Vec<(f64, Row, f64)>, cfg: &NavConfig, res: &mut CarrierResult) {
    loop {
        if sats.len() < cfg.carrier_min_satellites.max(2) as usize {
            res.refused += sats.len() as u32;
            return;
        }
        let (y, h) = combinations(&sats);
        let m = y.len();
        let p = DMatrix::from_column_slice(S, S, st.kf.p.as_slice());
        let s = &h * p * h.transpose() + DMatrix::<f64>::identity(m, m);
        let chi2 = s.cholesky().map(|l| y.dot(&l.solve(&y)));
        if chi2.is_some_and(|c| c <= chi2_999(m)) {
            // The innovations were all formed at the prior: each later one less what the
            // corrections injected since explain (the closed loop zeroes the error state).
            st.flush_covariance();
            let mut injected = SVector::<f64, S>::zeros();
            for i in 0..m {
                let row = SVector::<f64, S>::from_fn(|j, _| h[(i, j)]);
                let yi = y[i] - row.dot(&injected);
                if let Ok((dx, nis)) = st.kf.update_scalar(yi, &row, 1.0, Some(cfg.gate_chi2_1dof)) {
                    st.inject(&dx);
                    injected += dx;
                    res.fused.push(nis);
                }
            }
            return;
        }
        // Leave out the satellite farthest from the others' common change.
        let w: f64 = sats.iter().map(|s| 1.0 / (s.2 * s.2)).sum();
        let common = sats.iter().map(|s| s.0 / (s.2 * s.2)).sum::<f64>() / w;
        let worst = (0..sats.len())
            .max_by(|&a, &b| {
                let da = ((sats[a].0 - common) / sats[a].2).abs();
                let db = ((sats[b].0 - common) / sats[b].2).abs();
                da.total_cmp(&db)
            })
            .unwrap_or(0);
        sats.remove(worst);
        res.refused += 1;
    }
}

/// The `n - 1` unit-variance combinations of `n` differences that the clock's common
/// change does not enter: whitened by their sigmas, then the Householder reflection that
/// takes the clock's whitened direction `w = (1/sigma_j)` to the first axis; its other
/// columns span the complement. Returns their innovations and sensitivities (rows).
fn combinations(sats: &[(f64, Row, f64)]) -> (DVector<f64>, DMatrix<f64>) {
    let n = sats.len();
    let w = DVector::from_fn(n, |j, _| 1.0 / sats[j].2);
    let u = &w / w.norm();
    // v = u + sign(u_0) e_0 (stable); Q = I - 2 v v^T / (v^T v) maps u to -sign e_0.
    let mut v = u.clone();
    v[0] += if u[0] >= 0.0 { 1.0 } else { -1.0 };
    let q = DMatrix::<f64>::identity(n, n) - &v * v.transpose() * (2.0 / v.dot(&v));
    let yw = DVector::from_fn(n, |j, _| sats[j].0 / sats[j].2);
    let hw = DMatrix::from_fn(n, S, |j, k| sats[j].1[(0, k)] / sats[j].2);
    let basis = q.columns(1, n - 1).transpose();
    (&basis * yw, &basis * hw)
}

/// The chi-square's 99.9 % point with `k` degrees of freedom (Wilson-Hilferty).
fn chi2_999(k: usize) -> f64 {
    let k = k as f64;
    let z = 3.090_232;
    k * (1.0 - 2.0 / (9.0 * k) + z * (2.0 / (9.0 * k)).sqrt()).powi(3)
}

/// Remembers the epoch for the next one's differences, after its updates: each usable
/// satellite's carrier and its model at the antenna the filter now holds.
pub fn remember(st: &mut State, ep: &GnssEpoch, lag_s: f64, cfg: &NavConfig) {
    let (ant, r, lever) = antenna_ecef(st, lag_s, cfg);
    let mut sats = [None; CARRIER_SATS];
    for (slot, o) in sats.iter_mut().zip(candidates(ep, cfg)) {
        *slot = Some(CarrierSat {
            key: (o.constellation, o.prn),
            phase_m: o.carrier_phase_cycles * LAMBDA_L1_M,
            model_m: model_m(o, &ant, &r),
        });
    }
    st.carrier = CarrierMemory { at: Some((ep.time, lever)), sats, ..CarrierMemory::default() };
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The test sky of ten satellites ([`crate::nav::tests::epoch`]) at `t`, seen at
    /// `antenna` (NED from the state's place) with the receiver's clock at `clock_m`, with
    /// carrier phases, each with its own ambiguity.
    fn epoch(st: &State, t: f64, antenna: Vector3<f64>, clock_m: f64) -> GnssEpoch {
        let mut ep = crate::nav::tests::epoch(st, antenna, Vector3::zeros(), 0.0);
        ep.time = SimTime::from_secs_f64(t);
        ep.gps_time_s = t;
        for (k, o) in ep.observations.iter_mut().enumerate() {
            o.pseudorange_m += clock_m;
            o.carrier_phase_cycles = o.pseudorange_m / LAMBDA_L1_M + 1000.0 * k as f64;
            o.lock_time_s = 10.0 + t;
        }
        ep
    }

    /// A state whose velocity alone is uncertain (0.1 m/s), at rest.
    fn uncertain_velocity() -> State {
        let mut st = crate::nav::tests::state();
        st.kf.p = crate::nav::filter::Cov::identity() * 1e-10;
        for i in 0..3 {
            st.kf.p[(VELOCITY + i, VELOCITY + i)] = 0.01;
        }
        st
    }

    /// The antenna moved 5 cm north in a second while the INS stayed put, and the
    /// receiver's clock jumped 3 m: the differences correct the velocity north by about
    /// 5 cm/s, whatever the clock did, with every satellite's combination fused. A
    /// satellite locked again within the second is left out; one that slipped 10 cycles
    /// unflagged is refused by the chi-square test and the rest still give the velocity.
    #[test]
    fn the_carrier_measures_the_motion_the_ins_missed_whatever_the_clock() {
        let cfg = NavConfig { carrier_phase: true, ..NavConfig::default() };
        let run = |edit: &dyn Fn(&mut GnssEpoch)| {
            let mut st = uncertain_velocity();
            let ep0 = epoch(&st, 0.0, Vector3::zeros(), 10.0);
            remember(&mut st, &ep0, 0.0, &cfg);
            st.time = SimTime::from_secs_f64(1.0);
            let mut ep1 = epoch(&st, 1.0, Vector3::new(0.05, 0.0, 0.0), 13.0);
            edit(&mut ep1);
            let r = differences(&mut st, &ep1, 0.0, &cfg);
            (st.ins.v_in_ned, r)
        };
        let (v, r) = run(&|_| {});
        assert_eq!((r.fused.len(), r.refused), (9, 0));
        assert!((v.x - 0.05).abs() < 0.002 && v.y.abs() < 0.002 && v.z.abs() < 0.002, "{v:?}");
        let (v, r) = run(&|ep| ep.observations[3].lock_time_s = 0.4);
        assert_eq!((r.fused.len(), r.refused), (8, 0), "the re-locked satellite is not differenced");
        assert!((v.x - 0.05).abs() < 0.002, "{v:?}");
        let (v, r) = run(&|ep| ep.observations[5].carrier_phase_cycles += 10.0);
        assert_eq!((r.fused.len(), r.refused), (8, 1), "the slip is refused");
        assert!((v.x - 0.05).abs() < 0.002 && v.y.abs() < 0.002, "{v:?}");
        // Without the last epoch remembered, or two seconds later, nothing is differenced.
        let mut st = uncertain_velocity();
        st.time = SimTime::from_secs_f64(1.0);
        let ep = epoch(&st, 1.0, Vector3::zeros(), 0.0);
        assert_eq!(differences(&mut st, &ep, 0.0, &cfg), CarrierResult::default());
        let mut st = uncertain_velocity();
        let ep = epoch(&st, 0.0, Vector3::zeros(), 0.0);
        remember(&mut st, &ep, 0.0, &cfg);
        let later = epoch(&st, 2.0, Vector3::zeros(), 0.0);
        assert_eq!(differences(&mut st, &later, 0.0, &cfg), CarrierResult::default());
    }

    /// The combinations are orthonormal, unit-variance once whitened, and blind to a change
    /// common to every satellite (the clock).
    #[test]
    fn the_combinations_do_not_see_the_clock() {
        let mk = |y: f64, k: usize, sigma: f64| {
            let mut h = Row::zeros();
            h[(0, VELOCITY + k % 3)] = 1.0 + k as f64 * 0.1;
            (y, h, sigma)
        };
        let sats: Vec<_> = (0..6).map(|k| mk(0.01 * k as f64, k, 0.005 + 0.002 * k as f64)).collect();
        let (y, h) = combinations(&sats);
        assert_eq!((y.len(), h.nrows()), (5, 5));
        let shifted: Vec<_> = sats.iter().map(|s| (s.0 + 3.7, s.1, s.2)).collect();
        let (y2, _) = combinations(&shifted);
        assert!((y - y2).abs().max() < 1e-9, "a common 3.7 m change is not seen");
        // The whitened noise (identity) maps to the identity: the basis is orthonormal.
        let w = DVector::from_fn(6, |j, _| 1.0 / sats[j].2);
        let n = sats.len();
        let mut v = &w / w.norm();
        v[0] += 1.0;
        let q = DMatrix::<f64>::identity(n, n) - &v * v.transpose() * (2.0 / v.dot(&v));
        let b = q.columns(1, n - 1).into_owned();
        assert!((b.transpose() * &b - DMatrix::<f64>::identity(n - 1, n - 1)).abs().max() < 1e-12);
    }

    #[test]
    fn the_chi_square_points_are_close_to_the_tables() {
        for (k, table) in [(1, 10.83), (4, 18.47), (9, 27.88), (15, 37.70)] {
            assert!((chi2_999(k) / table - 1.0).abs() < 0.04, "{k}: {} against {table}", chi2_999(k));
        }
    }
}
