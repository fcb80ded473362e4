//! The land detector, as ArduCopter's: landed after a second of low thrust and little
//! motion while a descent is wanted; lifted off when the thrust rises well above hover and
//! the vehicle climbs. "Little motion" is ArduCopter's descent rate under 1 m/s
//! (LAND_DETECTOR_VEL_MAX) with a horizontal speed under 1 m/s standing in for its
//! filtered-acceleration test: the estimate's velocity, whose noise with a standalone GNSS
//! fix is a few tenths of a m/s (a 0.3 m/s limit on the total speed kept a landed vehicle
//! at low thrust on its legs for 15 s with one seed of `open_sky`, until it tipped over).

/// Its state: how long the landing conditions have held.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LandDetector {
    held_s: f64,
}

/// Landed after the conditions held this long, s.
const CONFIRM_S: f64 = 1.0;

impl LandDetector {
    /// One loop in flight: true at touchdown. The conditions: a descent is wanted (or the
    /// pilot flies STABILIZE), the estimate's velocity `v_ned` is under 1 m/s vertically
    /// and horizontally, and the thrust under 60% of hover.
    pub fn touchdown(&mut self, descent_wanted: bool, v_ned: [f64; 3], thrust: f64, hover: f64, dt_s: f64) -> bool {
        let still = v_ned[2].abs() < 1.0 && v_ned[0].hypot(v_ned[1]) < 1.0;
        if descent_wanted && still && thrust < 0.6 * hover {
            self.held_s += dt_s;
            if self.held_s > CONFIRM_S {
                self.held_s = 0.0;
                return true;
            }
        } else {
            self.held_s = 0.0;
        }
        false
    }

    /// On the ground: clears the timer.
    pub fn reset(&mut self) {
        self.held_s = 0.0;
    }

    /// On the ground: lifted off once the thrust exceeds 90% of hover while climbing faster
    /// than 0.2 m/s (NED `vz < -0.2`).
    pub fn lifted_off(thrust: f64, hover: f64, vz_mps: f64) -> bool {
        thrust > 0.9 * hover && vz_mps < -0.2
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn touchdown_after_a_second_of_low_thrust_at_rest_and_not_while_moving() {
        let mut d = LandDetector::default();
        let slow = [0.3, 0.2, 0.4];
        let steps = (0..399).filter(|_| d.touchdown(true, slow, 0.2, 0.42, 0.0025)).count();
        assert_eq!(steps, 0, "not within a second");
        assert!((0..3).any(|_| d.touchdown(true, slow, 0.2, 0.42, 0.0025)));
        let mut d = LandDetector::default();
        assert!(!(0..1000).any(|_| d.touchdown(true, [0.0, 0.0, 1.2], 0.2, 0.42, 0.0025)), "descending");
        assert!(!(0..1000).any(|_| d.touchdown(true, [1.2, 0.0, 0.0], 0.2, 0.42, 0.0025)), "sliding");
        assert!(!(0..1000).any(|_| d.touchdown(false, [0.0; 3], 0.2, 0.42, 0.0025)), "no descent wanted");
        assert!(!(0..1000).any(|_| d.touchdown(true, [0.0; 3], 0.3, 0.42, 0.0025)), "thrust near hover");
        assert!(LandDetector::lifted_off(0.4, 0.42, -0.5) && !LandDetector::lifted_off(0.4, 0.42, 0.0));
    }
}
