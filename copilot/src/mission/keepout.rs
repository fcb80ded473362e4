//! Keep-out zones: what the operator knows of the obstacles around the search (a wreck's
//! bridge house and funnel, a building), drawn as prisms, a footprint and a top, as a
//! ground station draws exclusion fences. The copilot senses no obstacle in flight (the
//! thesis's vehicle did not either: its operator flew the approach); the rescue plans its
//! GUIDED legs clear of these zones by `clearance_m` ([`crate::mission::RescueParams`]).
//! They come from the scenario (what the operator drew before the flight); a ground station
//! cannot upload or change them in flight (MAVLink's fence protocol, MAV_MISSION_TYPE_FENCE,
//! is not implemented), and the search's own lines do not avoid them (they fly above the
//! zones' tops in the shipped scenarios). The way home does: where the straight line home
//! at the present height passes a zone, the rescue climbs above it before the RTL.

use msgs::geo::{Lla, LocalFrame};
use msgs::planar::{Point, to_polygon};
use nalgebra::Vector3;

/// One zone: a footprint (latitude, longitude) and the height of its top (WGS84, m).
#[derive(Debug, Clone, PartialEq)]
pub struct KeepOut {
    frame: LocalFrame,
    footprint_ne_m: Vec<Point>,
    top_alt_m: f64,
}

impl KeepOut {
    /// A zone over `footprint` (its vertices in order; the heights are not used) up to
    /// `top_alt_m`.
    pub fn new(footprint: &[Lla], top_alt_m: f64) -> KeepOut {
        let frame =
            LocalFrame::new(footprint.first().copied().unwrap_or(Lla { lat_rad: 0.0, lon_rad: 0.0, alt_m: 0.0 }));
        let footprint_ne_m = footprint.iter().map(|v| frame.ned_from_lla(v)).map(|p| [p.x, p.y]).collect();
        KeepOut { frame, footprint_ne_m, top_alt_m }
    }

    /// The height of its top, WGS84 m.
    pub fn top_alt_m(&self) -> f64 {
        self.top_alt_m
    }

    /// `p` is within `clearance_m` of the zone: horizontally within it of the footprint (or
    /// inside), and below its top plus it.
    pub fn near(&self, p: &Lla, clearance_m: f64) -> bool {
        if p.alt_m >= self.top_alt_m + clearance_m {
            return false;
        }
        let q = self.frame.ned_from_lla(&Lla { alt_m: self.frame.origin().alt_m, ..*p });
        to_polygon([q.x, q.y], &self.footprint_ne_m) < clearance_m
    }
}

/// A straight leg from `from` to `to` (NED m in `frame`) passes within `clearance_m` of a zone,
/// sampled every metre.
pub fn leg_blocked(
    zones: &[KeepOut],
    frame: &LocalFrame,
    from: Vector3<f64>,
    to: Vector3<f64>,
    clearance_m: f64,
) -> bool {
    if zones.is_empty() {
        return false;
    }
    let steps = ((to - from).norm().ceil() as usize).clamp(1, 10_000);
    (0..=steps).any(|k| {
        let p = frame.lla_from_ned(&(from + (to - from) * (k as f64 / steps as f64)));
        zones.iter().any(|z| z.near(&p, clearance_m))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 6 m x 7 m house 5 m tall on a 3 m deck (top 8 m): a point beside it is near it
    /// below its top plus the clearance and not above; a leg through it is blocked and one
    /// past it is not.
    #[test]
    fn a_zone_is_near_what_is_beside_or_below_its_top_and_a_leg_through_it_is_blocked() {
        let frame = LocalFrame::new(Lla::from_deg(42.047, 3.233, 0.0));
        let at = |n: f64, e: f64, up: f64| frame.lla_from_ned(&Vector3::new(n, e, -up));
        let house =
            KeepOut::new(&[at(-17.0, -3.5, 0.0), at(-11.0, -3.5, 0.0), at(-11.0, 3.5, 0.0), at(-17.0, 3.5, 0.0)], 8.0);
        assert!(house.near(&at(-14.0, 5.0, 6.0), 3.0), "1.5 m off its side, below its top");
        assert!(!house.near(&at(-14.0, 5.0, 11.5), 3.0), "above its top and the clearance");
        assert!(!house.near(&at(-14.0, 7.0, 6.0), 3.0), "3.5 m off its side");
        assert!(house.near(&at(-14.0, 0.0, 2.0), 0.5), "inside");
        let zones = [house];
        let blocked = |a: [f64; 3], b: [f64; 3]| {
            leg_blocked(&zones, &frame, Vector3::new(a[0], a[1], -a[2]), Vector3::new(b[0], b[1], -b[2]), 3.0)
        };
        assert!(blocked([-14.0, -30.0, 6.0], [-14.0, 30.0, 6.0]), "through it at 6 m");
        assert!(!blocked([-14.0, -30.0, 22.0], [-14.0, 30.0, 22.0]), "over it at 22 m");
        assert!(!blocked([0.0, -30.0, 6.0], [0.0, 30.0, 6.0]), "11 m north of it");
        assert!(!leg_blocked(&[], &frame, Vector3::zeros(), Vector3::new(100.0, 0.0, 0.0), 3.0), "no zones");
    }
}
