//! The receiver's fixes: standalone weighted least squares, and differential (DGPS, RTK fixed) on the shared `navcore` solver.

use super::*;
use msgs::sensors::{BaseObservations, Constellation, FixMode, GnssFix, GnssObservation};
use nalgebra::Vector3;
use navcore::gnss::{RangeRow, fix_at, geometric_range_m, solve};

/// Weighted least-squares position and clock from code observations corrected with the
/// broadcast satellite clocks and atmosphere models (weights from C/N0), starting from `guess` (ECEF); `None` under four
/// satellites or when the geometry is singular.
pub fn wls_fix(obs: &[GnssObservation], p: &GnssParams, guess: Vector3<f64>) -> Option<GnssFix> {
    let rows: Vec<RangeRow> = obs
        .iter()
        .map(|o| RangeRow {
            sat: Vector3::from(o.sat_pos_ecef_m),
            range_m: o.smoothed_pseudorange_m + o.sat_clock_bias_m - o.iono_model_m - o.tropo_model_m,
            weight: 1.0 / p.code_sigma_m(o.cn0_dbhz).powi(2),
        })
        .collect();
    let (x, q) = solve(&rows, guess)?;
    Some(fix_at(&x, &q, &rows, FixMode::Standalone))
}

/// A differential fix from the rover's and the base's observations of one epoch: RTK fixed
/// when at least `rtk.min_satellites` satellites with `resolved` integers (rover minus base,
/// cycles) pass the residual check, else DGPS on the common satellites; `None` under four
/// common satellites. The solved clock is the rover's minus the base's.
pub fn differential_fix(
    rover: &[GnssObservation],
    base: &BaseObservations,
    resolved: &[((Constellation, u8), f64)],
    p: &GnssParams,
    rtk: &RtkParams,
    guess: Vector3<f64>,
) -> Option<GnssFix> {
    let lambda = LAMBDA_L1_M;
    let site = Vector3::from(base.antenna_ecef_m);
    // Pairs of (rover, base) observations of the same satellite.
    let pairs: Vec<(&GnssObservation, &GnssObservation)> = rover
        .iter()
        .filter_map(|r| {
            base.observations.iter().find(|b| b.constellation == r.constellation && b.prn == r.prn).map(|b| (r, b))
        })
        .collect();
    // A single difference plus the base's known range: the rover's range and the
    // differenced clock (the satellite clocks' offsets at the two transmit times, which
    // differ by microseconds, corrected).
    let base_range = |r: &GnssObservation, b: &GnssObservation| {
        geometric_range_m(&Vector3::from(b.sat_pos_ecef_m), &site) + r.sat_clock_bias_m - b.sat_clock_bias_m
    };
    let mut phase: Vec<RangeRow> = pairs
        .iter()
        .filter_map(|(r, b)| {
            let (_, n) = resolved.iter().find(|(key, _)| *key == (r.constellation, r.prn))?;
            let sigma2 = p.phase_sigma_m(r.cn0_dbhz).powi(2) + p.phase_sigma_m(b.cn0_dbhz).powi(2);
            Some(RangeRow {
                sat: Vector3::from(r.sat_pos_ecef_m),
                range_m: (r.carrier_phase_cycles - b.carrier_phase_cycles - n) * lambda + base_range(r, b),
                weight: 1.0 / sigma2,
            })
        })
        .collect();
    while phase.len() >= usize::from(rtk.min_satellites) {
        let Some((x, q)) = solve(&phase, guess) else { break };
        // The worst residual, in sigma: drop that satellite and try again.
        let (worst, z) = phase
            .iter()
            .enumerate()
            .map(|(i, row)| (i, row.normalised_residual(&x)))
            .fold((0, 0.0), |a, b| if b.1 > a.1 { b } else { a });
        if z <= rtk.residual_gate_sigma {
            return Some(fix_at(&x, &q, &phase, FixMode::RtkFixed));
        }
        phase.remove(worst);
    }
    let code: Vec<RangeRow> = pairs
        .iter()
        .map(|(r, b)| RangeRow {
            sat: Vector3::from(r.sat_pos_ecef_m),
            range_m: r.smoothed_pseudorange_m - b.smoothed_pseudorange_m + base_range(r, b),
            weight: 1.0 / (p.code_sigma_m(r.cn0_dbhz).powi(2) + p.code_sigma_m(b.cn0_dbhz).powi(2)),
        })
        .collect();
    let (x, q) = solve(&code, guess)?;
    Some(fix_at(&x, &q, &code, FixMode::Dgps))
}
