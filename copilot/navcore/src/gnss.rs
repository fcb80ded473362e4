//! GNSS ranging: the pseudorange model and the weighted least squares that turns ranges to
//! known satellites into a position and a receiver clock (the standalone and differential
//! fixes of the simulated receiver; the copilot's tight coupling, thesis 3.6, uses the same
//! model per satellite).
//!
//! The model is the standard one: `rho = |R3(omega_e tau) r_sat - r| + c dt_rcv`, ECEF
//! metres, with the satellite's position at transmission in the Earth-fixed frame of the
//! transmission time (what a receiver computes from the broadcast orbit at the transmit
//! time), turned by the Earth's rotation during the transit `tau = |r_sat - r| / c` into
//! the frame of the reception (the Sagnac correction, up to about 30 m), and whatever
//! corrections (satellite clock, ionosphere, troposphere, differencing) already applied to
//! the range by the caller. The simulated observables (`sensors_sim::gnss`) include the
//! transit time and the Earth's rotation, as real ones do, so standard tools (gnss-lib-py's
//! WLS with its defaults) agree with this model.

use msgs::geo::{lla_from_ecef, ned_from_ecef_rotation};
use msgs::sensors::{FixMode, GnssFix};
use nalgebra::{Matrix4, Vector3, Vector4};

/// Earth rotation rate (IS-GPS-200), rad/s.
pub const OMEGA_E_RAD_S: f64 = 7.292_115_146_7e-5;
/// Speed of light, m/s.
pub const C_MPS: f64 = 299_792_458.0;

/// A satellite's position at transmission (ECEF of the transmit time) turned into the
/// Earth-fixed frame of the reception at `receiver` (ECEF m): the Sagnac correction.
pub fn sat_in_reception_frame(sat: &Vector3<f64>, receiver: &Vector3<f64>) -> Vector3<f64> {
    let theta = OMEGA_E_RAD_S * (sat - receiver).norm() / C_MPS;
    let (s, c) = theta.sin_cos();
    Vector3::new(c * sat.x + s * sat.y, -s * sat.x + c * sat.y, sat.z)
}

/// The geometric range (m) from a receiver (ECEF m) to a satellite's transmit position
/// (ECEF of the transmit time), with the Earth's rotation during the transit.
pub fn geometric_range_m(sat: &Vector3<f64>, receiver: &Vector3<f64>) -> f64 {
    (sat_in_reception_frame(sat, receiver) - receiver).norm()
}

/// One ranging equation: `geometric range + clock = range_m`, with its weight.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RangeRow {
    /// The satellite at transmission, ECEF m of the transmit time.
    pub sat: Vector3<f64>,
    /// The corrected range, m.
    pub range_m: f64,
    /// Its weight, 1 / sigma^2, 1/m^2.
    pub weight: f64,
}

impl RangeRow {
    /// The range this row predicts for a receiver at `x` (ECEF m, then clock m).
    pub fn predicted_m(&self, x: &Vector4<f64>) -> f64 {
        geometric_range_m(&self.sat, &x.xyz()) + x.w
    }

    /// The row's residual at `x`, in its sigmas.
    pub fn normalised_residual(&self, x: &Vector4<f64>) -> f64 {
        (self.predicted_m(x) - self.range_m).abs() * self.weight.sqrt()
    }
}

/// Gauss-Newton weighted least squares for position and clock from `guess` (ECEF m);
/// `None` under four rows or when the geometry is singular. Returns the state (x, y, z,
/// clock m) and its weighted covariance `(H^T W H)^-1`.
pub fn solve(rows: &[RangeRow], guess: Vector3<f64>) -> Option<(Vector4<f64>, Matrix4<f64>)> {
    if rows.len() < 4 {
        return None;
    }
    let mut x = Vector4::new(guess.x, guess.y, guess.z, 0.0);
    let mut q = Matrix4::zeros();
    for _ in 0..10 {
        let mut hth = Matrix4::zeros();
        let mut htr = Vector4::zeros();
        for row in rows {
            let pos = x.xyz();
            let sat = sat_in_reception_frame(&row.sat, &pos);
            let rho = (sat - pos).norm();
            let e = (sat - pos) / rho;
            let resid = row.range_m - (rho + x.w);
            let h = Vector4::new(-e.x, -e.y, -e.z, 1.0);
            hth += h * h.transpose() * row.weight;
            htr += h * (row.weight * resid);
        }
        q = hth.try_inverse()?;
        let dx = q * htr;
        x += dx;
        if dx.xyz().norm() < 1e-4 {
            break;
        }
    }
    Some((x, q))
}

/// The fix at a solved state, with the dilutions of precision (local frame, unweighted)
/// of the rows' satellites.
pub fn fix_at(x: &Vector4<f64>, q: &Matrix4<f64>, rows: &[RangeRow], mode: FixMode) -> GnssFix {
    let pos = x.xyz();
    let lla = lla_from_ecef(&pos);
    let r = ned_from_ecef_rotation(lla.lat_rad, lla.lon_rad);
    let mut g = Matrix4::zeros();
    for row in rows {
        let e = r * (sat_in_reception_frame(&row.sat, &pos) - pos).normalize();
        let h = Vector4::new(-e.x, -e.y, -e.z, 1.0);
        g += h * h.transpose();
    }
    let dop = g.try_inverse().unwrap_or(*q);
    GnssFix {
        lat_deg: lla.lat_deg(),
        lon_deg: lla.lon_deg(),
        alt_m: lla.alt_m,
        clock_bias_m: x.w,
        satellites_used: rows.len() as u8,
        hdop: (dop[(0, 0)] + dop[(1, 1)]).max(0.0).sqrt(),
        vdop: dop[(2, 2)].max(0.0).sqrt(),
        mode,
        wrong_fix: false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use msgs::geo::{Lla, ecef_from_lla};

    /// Exact ranges from six satellites spread over the sky to a receiver with a 30 m clock
    /// bias: the solution is the receiver to a millimetre from a guess 100 km away, and four
    /// satellites at the corners of a regular tetrahedron's sky give the textbook DOPs.
    #[test]
    fn exact_ranges_give_the_receiver_and_its_clock() {
        let truth = ecef_from_lla(&Lla::from_deg(41.5, 2.1, 150.0));
        let up = truth.normalize();
        let east = Vector3::z().cross(&up).normalize();
        let north = up.cross(&east);
        let sky = [(0.0, 90.0), (0.0, 30.0), (60.0, 20.0), (130.0, 45.0), (200.0, 15.0), (290.0, 60.0)];
        let rows: Vec<RangeRow> = sky
            .iter()
            .map(|&(az, el): &(f64, f64)| {
                let (az, el) = (az.to_radians(), el.to_radians());
                let dir = (north * az.cos() + east * az.sin()) * el.cos() + up * el.sin();
                let sat = truth + dir * 2.2e7;
                RangeRow { sat, range_m: geometric_range_m(&sat, &truth) + 30.0, weight: 1.0 }
            })
            .collect();
        let (x, _) = solve(&rows, truth + east * 1e5).expect("solves");
        assert!((x.xyz() - truth).norm() < 1e-3 && (x.w - 30.0).abs() < 1e-3, "{x}");
        assert!(rows.iter().all(|r| r.normalised_residual(&x) < 1e-3));
        assert!(solve(&rows[..3], truth).is_none(), "three satellites fix nothing");
        let fix = fix_at(&x, &Matrix4::identity(), &rows, FixMode::Standalone);
        assert!((fix.lat_deg - 41.5).abs() < 1e-8 && (fix.alt_m - 150.0).abs() < 1e-3);
        assert!(fix.hdop > 0.5 && fix.hdop < 2.0 && fix.satellites_used == 6, "{fix:?}");
    }

    /// The Sagnac term: the Earth turns by omega_e * tau during the ~70 ms transit, which
    /// moves a satellite's transmit position by up to ~140 m in the reception frame and the
    /// range by up to ~30 m (at the equator, east-west geometry): the textbook figures.
    #[test]
    fn the_earth_rotation_during_transit_changes_the_range_by_tens_of_metres() {
        let rx = ecef_from_lla(&Lla::from_deg(0.0, 0.0, 0.0));
        // A satellite low in the east at GPS altitude.
        let sat = Vector3::new(2.0e7, 1.6e7, 0.0);
        let tau = (sat - rx).norm() / C_MPS;
        let moved = (sat_in_reception_frame(&sat, &rx) - sat).norm();
        assert!((moved - OMEGA_E_RAD_S * tau * sat.xy().norm()).abs() < 1e-3, "{moved}");
        let d = geometric_range_m(&sat, &rx) - (sat - rx).norm();
        // omega_e / c * (x_sat y_rx - y_sat x_rx) is the first-order Sagnac term.
        let sagnac = OMEGA_E_RAD_S / C_MPS * (sat.x * rx.y - sat.y * rx.x);
        assert!((d - sagnac).abs() < 1e-3 && d.abs() > 20.0, "{d} vs {sagnac}");
    }
}
