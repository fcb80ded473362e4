//! The 15-state error-state (complementary) Kalman filter of thesis section 3.5.
//!
//! The state is the error of the nominal navigation state ([`crate::strapdown::Nominal`]),
//! Eq. 3.16: `x = [dr^n, dv^n, dpsi_nb, dw_ib^b, df^b]`, position, velocity, attitude
//! (a small NED rotation), gyro bias and accelerometer bias errors, three each. After every
//! update the estimate is fed back into the nominal state and the error reset to zero
//! (closed loop), so only the covariance is carried between steps.
//!
//! The biases are modelled as random walks: Eq. 3.17's `tau^-1 I` bias terms with the
//! correlation time taken to infinity (a MEMS bias wanders without a reliable time
//! constant over a flight), driven by the bias random-walk densities of
//! [`ProcessNoise`].

use crate::skew;
use crate::strapdown::Step;
use nalgebra::{Matrix3, SMatrix, SVector};

/// Error states.
pub const N: usize = 15;
/// Index of the position error (NED m).
pub const POSITION: usize = 0;
/// Index of the velocity error (NED m/s).
pub const VELOCITY: usize = 3;
/// Index of the attitude error (rad, a rotation in NED).
pub const ATTITUDE: usize = 6;
/// Index of the gyro bias error (rad/s).
pub const GYRO_BIAS: usize = 9;
/// Index of the accelerometer bias error (m/s^2).
pub const ACCEL_BIAS: usize = 12;

/// An error-state vector (Eq. 3.16).
pub type ErrorVector = SVector<f64, N>;
/// A covariance or transition matrix of the error state.
pub type ErrorMatrix = SMatrix<f64, N, N>;

/// The IMU's noise as the filter models it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProcessNoise {
    /// Gyro white noise density, rad/s/sqrt(Hz).
    pub gyro_noise_rad_s_sqrt_hz: f64,
    /// Accelerometer white noise density, m/s^2/sqrt(Hz).
    pub accel_noise_mps2_sqrt_hz: f64,
    /// Gyro bias random walk, rad/s^2/sqrt(Hz).
    pub gyro_bias_walk_rad_s2_sqrt_hz: f64,
    /// Accelerometer bias random walk, m/s^3/sqrt(Hz).
    pub accel_bias_walk_mps3_sqrt_hz: f64,
}

/// Eq. 3.17: the continuous-time error dynamics `F` at a mechanization step, written with
/// rows as the state's derivatives (the thesis prints its transpose): `d(dr)/dt = dv`,
/// `d(dv)/dt = -[f^n x] dpsi - C_b^n df`, `d(dpsi)/dt = -C_b^n dw`, biases constant.
pub fn dynamics(step: &Step) -> ErrorMatrix {
    let r = step.ned_from_body;
    let f_n = r * step.specific_force_in_body_mps2;
    let mut fm = ErrorMatrix::zeros();
    fm.fixed_view_mut::<3, 3>(POSITION, VELOCITY).copy_from(&Matrix3::identity());
    fm.fixed_view_mut::<3, 3>(VELOCITY, ATTITUDE).copy_from(&(-skew(&f_n)));
    fm.fixed_view_mut::<3, 3>(VELOCITY, ACCEL_BIAS).copy_from(&(-r));
    fm.fixed_view_mut::<3, 3>(ATTITUDE, GYRO_BIAS).copy_from(&(-r));
    fm
}

/// Eq. 3.7, `Phi = exp(F dt)`, to first order: `I + F dt` (IMU steps of a few ms).
pub fn transition(step: &Step) -> ErrorMatrix {
    ErrorMatrix::identity() + dynamics(step) * step.dt_s
}

/// Eq. 3.7 to second order: `I + F dt + (F dt)^2 / 2` (the copilot's filter).
pub fn transition2(step: &Step) -> ErrorMatrix {
    let fdt = dynamics(step) * step.dt_s;
    ErrorMatrix::identity() + fdt + fdt * fdt * 0.5
}

/// Eq. 3.8: the discrete process noise of one step, diagonal: white noise on velocity and
/// attitude, random walks on the biases.
pub fn process_noise(q: &ProcessNoise, dt_s: f64) -> ErrorMatrix {
    let mut qd = ErrorMatrix::zeros();
    for i in 0..3 {
        qd[(VELOCITY + i, VELOCITY + i)] = q.accel_noise_mps2_sqrt_hz.powi(2) * dt_s;
        qd[(ATTITUDE + i, ATTITUDE + i)] = q.gyro_noise_rad_s_sqrt_hz.powi(2) * dt_s;
        qd[(GYRO_BIAS + i, GYRO_BIAS + i)] = q.gyro_bias_walk_rad_s2_sqrt_hz.powi(2) * dt_s;
        qd[(ACCEL_BIAS + i, ACCEL_BIAS + i)] = q.accel_bias_walk_mps3_sqrt_hz.powi(2) * dt_s;
    }
    qd
}

/// Why an update was not applied.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum UpdateError {
    /// The innovation covariance `H P H^T + R` is singular.
    Singular,
    /// The innovation's squared Mahalanobis distance exceeded the gate.
    Gated {
        /// The distance, squared.
        d2: f64,
    },
}

/// The error state's covariance, over the 15 states of Eq. 3.16 or an augmented state of
/// `S` (the copilot adds a barometer bias and the receiver's clock after them).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ErrorStateFilter<const S: usize = N> {
    /// `P`.
    pub p: SMatrix<f64, S, S>,
}

impl ErrorStateFilter {
    /// Eq. 3.10 over one mechanization step: `P = Phi P Phi^T + Q`.
    pub fn predict(&mut self, step: &Step, noise: &ProcessNoise) {
        let phi = transition(step);
        self.p = phi * self.p * phi.transpose() + process_noise(noise, step.dt_s);
    }
}

impl<const S: usize> ErrorStateFilter<S> {
    /// A filter with covariance `p`.
    pub fn new(p: SMatrix<f64, S, S>) -> ErrorStateFilter<S> {
        ErrorStateFilter { p }
    }

    /// Eq. 3.10 with a given transition and process noise, `P = Phi P Phi^T + Q`,
    /// symmetrised (rounding would otherwise let `P` drift from symmetry over millions of
    /// steps).
    pub fn predict_with(&mut self, phi: &SMatrix<f64, S, S>, q: &SMatrix<f64, S, S>) {
        let p = phi * self.p * phi.transpose() + q;
        self.p = (p + p.transpose()) * 0.5;
    }

    /// Eq. 3.12-3.14 for a measurement with innovation `y` (measured minus predicted),
    /// sensitivity `h` (Eq. 3.15's Jacobian) and independent noise variances `r_diag`:
    /// the gain `K = P H^T (H P H^T + R)^-1`, the error estimate `K y`, and the covariance
    /// in Joseph form `(I - K H) P (I - K H)^T + K R K^T` (Eq. 3.14, kept symmetric and
    /// positive). With `gate`, an innovation whose squared Mahalanobis distance
    /// `y^T S^-1 y` exceeds it is refused and nothing changes. Returns the error estimate,
    /// for [`crate::strapdown::Nominal::inject`].
    pub fn update<const M: usize>(
        &mut self,
        y: SVector<f64, M>,
        h: SMatrix<f64, M, S>,
        r_diag: SVector<f64, M>,
        gate: Option<f64>,
    ) -> Result<SVector<f64, S>, UpdateError> {
        self.update_nis(y, h, r_diag, gate).map(|(dx, _)| dx)
    }

    /// A scalar measurement (innovation `y`, sensitivity row `h`, noise variance `r`):
    /// the same as [`ErrorStateFilter::update_nis`] with `M = 1`, in `O(S^2)` instead of
    /// `O(S^3)`. The Joseph form `(I - K H) P (I - K H)^T + K r K^T` expands, with `u = P
    /// H^T` (summed over `H`'s non-zero entries only), to `P - K u^T - u K^T + (H u + r) K
    /// K^T`, which is what is computed, grouped as `P + K a^T - u K^T` with
    /// `a = (H u + r) K - u`: two multiply-adds an entry, on the lower triangle only (each
    /// column's part from the diagonal down is contiguous), mirrored onto the upper, so
    /// that `P` stays exactly symmetric (27 % fewer instructions in `open_sky`, counted by
    /// callgrind, than the full square computed both ways).
    pub fn update_scalar(
        &mut self,
        y: f64,
        h: &SVector<f64, S>,
        r: f64,
        gate: Option<f64>,
    ) -> Result<(SVector<f64, S>, f64), UpdateError> {
        // P h over h's non-zero entries (a measurement senses a few states).
        let mut u = SVector::<f64, S>::zeros();
        for (j, hj) in h.iter().enumerate() {
            if *hj != 0.0 {
                u.axpy(*hj, &self.p.column(j), 1.0);
            }
        }
        let s = h.dot(&u) + r;
        if !(s > 0.0) || !s.is_finite() {
            return Err(UpdateError::Singular);
        }
        let d2 = y * y / s;
        if !d2.is_finite() {
            return Err(UpdateError::Singular);
        }
        if gate.is_some_and(|g| d2 > g) {
            return Err(UpdateError::Gated { d2 });
        }
        let k = u / s;
        let hu = h.dot(&u);
        let c = hu + r;
        let (us, ks) = (u.as_slice(), k.as_slice());
        let p = self.p.as_mut_slice();
        // Column j from the diagonal down: entry (i, j) += k_i a_j - u_i k_j.
        for (j, col) in p.chunks_exact_mut(S).enumerate() {
            let (aj, nkj) = (c * ks[j] - us[j], -ks[j]);
            for ((x, ki), ui) in col[j..].iter_mut().zip(&ks[j..]).zip(&us[j..]) {
                *x += ki * aj + ui * nkj;
            }
        }
        // Mirrored: entry (j, i) is entry (i, j).
        for j in 0..S {
            for i in j + 1..S {
                p[i * S + j] = p[j * S + i];
            }
        }
        Ok((k * y, d2))
    }

    /// [`ErrorStateFilter::update`], also returning the normalised innovation squared
    /// `y^T S^-1 y` (NIS) the gate tested.
    pub fn update_nis<const M: usize>(
        &mut self,
        y: SVector<f64, M>,
        h: SMatrix<f64, M, S>,
        r_diag: SVector<f64, M>,
        gate: Option<f64>,
    ) -> Result<(SVector<f64, S>, f64), UpdateError> {
        let r = SMatrix::<f64, M, M>::from_diagonal(&r_diag);
        let s = h * self.p * h.transpose() + r;
        let s_inv = s.try_inverse().ok_or(UpdateError::Singular)?;
        let d2 = (y.transpose() * s_inv * y)[(0, 0)];
        if !d2.is_finite() {
            return Err(UpdateError::Singular);
        }
        if gate.is_some_and(|g| d2 > g) {
            return Err(UpdateError::Gated { d2 });
        }
        let k = self.p * h.transpose() * s_inv;
        let dx: SVector<f64, S> = k * y;
        let i_kh = SMatrix::<f64, S, S>::identity() - k * h;
        let p = i_kh * self.p * i_kh.transpose() + k * r * k.transpose();
        self.p = (p + p.transpose()) * 0.5;
        Ok((dx, d2))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn level_hover(dt_s: f64) -> Step {
        Step { ned_from_body: Matrix3::identity(), specific_force_in_body_mps2: Vector3::new(0.0, 0.0, -9.81), dt_s }
    }

    /// F couples what Eq. 3.17 says: velocity into position, tilt into velocity through the
    /// specific force (a roll error tips gravity's reaction east), the accelerometer bias
    /// into velocity and the gyro bias into attitude, and nothing else.
    #[test]
    fn the_dynamics_couple_the_states_as_eq_3_17_says() {
        let f = dynamics(&level_hover(0.01));
        assert_eq!(f[(0, 3)], 1.0);
        // d(dv_east)/d(droll): -[f x] with f = (0, 0, -9.81): row 4 (east), col 6 (roll).
        assert!((f[(4, 6)] - 9.81).abs() < 1e-12 && (f[(3, 7)] + 9.81).abs() < 1e-12);
        assert_eq!(f[(3, 12)], -1.0);
        assert_eq!(f[(6, 9)], -1.0);
        let nonzero = f.iter().filter(|v| **v != 0.0).count();
        assert_eq!(nonzero, 3 + 2 + 3 + 3, "{f}");
    }

    /// A position measurement on a prior of 25 m^2 with 1 m^2 noise: the gain and the
    /// posterior are the scalar filter's (25/26 of the innovation, variance 25/26), and a
    /// gate refuses an outlier without touching P.
    #[test]
    fn a_position_update_is_the_scalar_kalman_update_and_the_gate_refuses_outliers() {
        let mut kf = ErrorStateFilter::new(ErrorMatrix::identity() * 25.0);
        let mut h = SMatrix::<f64, 1, N>::zeros();
        h[(0, POSITION)] = 1.0;
        let dx = kf.update(SVector::<f64, 1>::new(2.6), h, SVector::<f64, 1>::new(1.0), None).expect("applied");
        assert!((dx[0] - 2.5).abs() < 1e-12 && dx.iter().skip(1).all(|v| *v == 0.0));
        assert!((kf.p[(0, 0)] - 25.0 / 26.0).abs() < 1e-12);
        let before = kf.p;
        let r = kf.update(SVector::<f64, 1>::new(100.0), h, SVector::<f64, 1>::new(1.0), Some(25.0));
        assert!(matches!(r, Err(UpdateError::Gated { d2 }) if d2 > 25.0));
        assert_eq!(kf.p, before);
    }

    /// The O(S^2) scalar update equals the general Joseph-form update on a correlated P.
    #[test]
    fn the_scalar_update_is_the_joseph_update() {
        let a = ErrorMatrix::from_fn(|i, j| ((i * 5 + j * 3) % 7) as f64 * 0.2 + if i == j { 1.0 } else { 0.0 });
        let p0 = a * a.transpose();
        let h = SVector::<f64, N>::from_fn(|i, _| match i % 4 {
            0 => 1.0,
            1 => 0.0,
            _ => 0.1 * i as f64,
        });
        let (mut general, mut scalar) = (ErrorStateFilter::new(p0), ErrorStateFilter::new(p0));
        let (dx1, nis1) = general
            .update_nis(SVector::<f64, 1>::new(0.7), h.transpose(), SVector::<f64, 1>::new(0.3), None)
            .expect("applied");
        let (dx2, nis2) = scalar.update_scalar(0.7, &h, 0.3, None).expect("applied");
        assert!((dx1 - dx2).norm() < 1e-9 && (nis1 - nis2).abs() < 1e-12);
        assert!((general.p - scalar.p).abs().max() < 1e-9 * p0.abs().max());
        assert_eq!(scalar.p, scalar.p.transpose(), "exactly symmetric");
    }

    /// Prediction grows the covariance by the noise densities: after 1 s of 100 Hz steps
    /// the velocity variance grows by accel_noise^2 * 1 s, and position variance follows.
    #[test]
    fn prediction_accumulates_the_modelled_noise() {
        let noise = ProcessNoise {
            gyro_noise_rad_s_sqrt_hz: 0.0,
            accel_noise_mps2_sqrt_hz: 0.1,
            gyro_bias_walk_rad_s2_sqrt_hz: 0.0,
            accel_bias_walk_mps3_sqrt_hz: 0.0,
        };
        let mut kf = ErrorStateFilter::new(ErrorMatrix::zeros());
        for _ in 0..100 {
            kf.predict(&level_hover(0.01), &noise);
        }
        assert!((kf.p[(3, 3)] - 0.01).abs() < 1e-12);
        // Integrated white velocity noise: position variance q t^3 / 3 (to the
        // discretisation's O(dt) error).
        assert!((kf.p[(0, 0)] - 0.01 / 3.0).abs() < 1e-4, "{}", kf.p[(0, 0)]);
    }
}
