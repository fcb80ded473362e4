//! `navcore`: the navigation math both sides of the vehicle need, in one place (DESIGN.md,
//! "Shared pure libraries"). The autopilot's EKF (`flight::ekf`) wraps it; the copilot's
//! navigation filter (`copilot::nav`, thesis chapter 3) builds on the same functions; the
//! simulated receiver (`sensors_sim::gnss`) solves its fixes with [`gnss`].
//!
//! - [`strapdown`]: the flight controller's nominal state and its flat-frame mechanization
//!   (thesis Eq. 3.1-3.2, section 3.3), and the closed-loop feedback of estimated errors.
//! - [`ins`]: the copilot's mechanization in the local navigation frame, from the
//!   increments with coning and sculling, Earth and transport rate and normal gravity.
//! - [`eskf`]: the 15-state error-state (complementary) filter of section 3.5: the state
//!   vector (Eq. 3.16), its transition (Eq. 3.17 discretised by Eq. 3.7), covariance
//!   propagation (Eq. 3.10) and measurement updates (Eq. 3.12-3.14, in Joseph form; an
//!   O(n^2) form for scalar measurements) with an innovation gate, over the 15 states or an
//!   augmented state.
//! - [`gnss`]: the pseudorange model and weighted least squares for position and clock,
//!   with dilutions of precision.
//!
//! Pure functions and plain structs over `f64` nalgebra types; depends on `msgs` (geodesy)
//! and nothing else of ours. Frames: local NED navigation frame, body FRD; attitude errors
//! are small rotations in NED (`C_true = (I + [dpsi]x) C`).

pub mod eskf;
pub mod gnss;
pub mod ins;
pub mod strapdown;

use nalgebra::{Matrix3, Vector3};

/// The cross-product matrix `[v]x`: `[v]x w = v x w`.
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}
