//! A dropped payload (the lifejacket of thesis 6.1, Fig. 49-50) falling from the vehicle to
//! the first surface below: a point mass with quadratic drag against the air, released with
//! the vehicle's velocity, in the wind as it blows at the release (its gusts frozen for the
//! second or two of the fall; the mean wind's fall-off near the surface is kept). It lands on
//! the first static surface its path meets (a deck, a roof) or on the water plane.
//!
//! Decision: the drag is one number, the payload's terminal speed in still air, rather than
//! a mass, an area and a drag coefficient: it is what a drop test measures. The default,
//! 9 m/s, is a 0.6 kg foam lifejacket with about 0.12 m^2 of frontal area (drag coefficient
//! 1, sea-level air): `sqrt(2 m g / (rho Cd A))`.

use crate::{Wind, World};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// The payload.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PayloadParams {
    /// Terminal speed falling in still air, m/s.
    pub terminal_speed_mps: f64,
}

impl Default for PayloadParams {
    fn default() -> PayloadParams {
        PayloadParams { terminal_speed_mps: 9.0 }
    }
}

/// Where and when a payload came to rest.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Landing {
    /// Where it landed, NED m.
    pub p_in_ned: Vector3<f64>,
    /// Seconds from the release.
    pub fall_s: f64,
    /// It landed on the water plane (else on a static surface).
    pub in_water: bool,
}

/// The integration step, s.
const DT_S: f64 = 0.002;
/// A fall longer than this is given up (a release far above anything), s.
const MAX_FALL_S: f64 = 120.0;

/// Drops a payload released at `p` (NED) with velocity `v` (NED) and follows it to the first
/// surface: `None` when it meets none within two minutes (a release over the void).
pub fn fall(
    p: Vector3<f64>,
    v: Vector3<f64>,
    world: &World,
    wind: &Wind,
    gravity_mps2: f64,
    params: &PayloadParams,
) -> Option<Landing> {
    let k = gravity_mps2 / params.terminal_speed_mps.max(0.1).powi(2);
    let (mut p, mut v) = (p, v);
    let mut t = 0.0;
    while t < MAX_FALL_S {
        let air = v - wind.at(-p.z);
        let a = Vector3::new(0.0, 0.0, gravity_mps2) - k * air.norm() * air;
        let v_next = v + a * DT_S;
        let step = (v + v_next) * 0.5 * DT_S;
        let len = step.norm();
        if len > 0.0
            && let Some(d) = world.cast_ray_m(&p, &(step / len), len)
        {
            let frac = d / len;
            return Some(Landing { p_in_ned: p + step * frac, fall_s: t + DT_S * frac, in_water: false });
        }
        if let Some(z) = world.water_level_z_m
            && p.z + step.z >= z
        {
            let frac = ((z - p.z) / step.z).clamp(0.0, 1.0);
            return Some(Landing { p_in_ned: p + step * frac, fall_s: t + DT_S * frac, in_water: true });
        }
        (p, v, t) = (p + step, v_next, t + DT_S);
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Block, Shape, WindParams, WorldSpec};

    fn world(mut shapes: Vec<Shape>, water: bool) -> World {
        if water {
            shapes.push(Shape::Water { level_m: 0.0 });
        }
        World::build(&WorldSpec { shapes }, 9.81).expect("world")
    }

    fn sea() -> World {
        world(Vec::new(), true)
    }

    /// Dropped from 6 m at rest in still air it falls straight down, a little slower than in
    /// a vacuum (sqrt(2 h / g) = 1.106 s); a drop at 2 m/s carries forward.
    #[test]
    fn a_drop_in_still_air_falls_straight_and_a_moving_one_carries_forward() {
        let (w, calm) = (sea(), Wind::calm());
        let p = PayloadParams::default();
        let l = fall(Vector3::new(3.0, 4.0, -6.0), Vector3::zeros(), &w, &calm, 9.81, &p).expect("lands");
        assert!(l.in_water && (l.p_in_ned - Vector3::new(3.0, 4.0, 0.0)).norm() < 1e-6);
        assert!(l.fall_s > 1.106 && l.fall_s < 1.25, "{}", l.fall_s);
        let moving = fall(Vector3::new(0.0, 0.0, -6.0), Vector3::new(2.0, 0.0, 0.0), &w, &calm, 9.81, &p).expect("l");
        assert!(moving.p_in_ned.x > 1.5 && moving.p_in_ned.x < 2.2, "{}", moving.p_in_ned.x);
    }

    /// A 6 m/s wind blows it downwind, and the higher the release the farther: why the
    /// thesis's operator descended before the drop.
    #[test]
    fn the_wind_carries_it_farther_from_higher() {
        let w = sea();
        let params = WindParams { mean_in_ned_mps: Vector3::new(0.0, 6.0, 0.0), ..Default::default() };
        let wind = Wind::new(params, 1);
        let p = PayloadParams::default();
        let drift =
            |h: f64| fall(Vector3::new(0.0, 0.0, -h), Vector3::zeros(), &w, &wind, 9.81, &p).expect("l").p_in_ned.y;
        let (low, high) = (drift(5.0), drift(25.0));
        assert!(low > 0.3 && high > 3.0 * low, "{low} {high}");
    }

    /// A drop over a deck lands on it; one over the void lands nowhere.
    #[test]
    fn it_lands_on_the_first_surface_or_nowhere() {
        let hull =
            Block { center_neu_m: [0.0, 0.0, 1.5], size_m: [10.0, 10.0, 3.0], yaw_deg: 0.0, material: "steel".into() };
        let deck = world(vec![Shape::Box(hull)], true);
        let p = PayloadParams::default();
        let l = fall(Vector3::new(0.0, 0.0, -8.0), Vector3::zeros(), &deck, &Wind::calm(), 9.81, &p).expect("l");
        assert!(!l.in_water && (l.p_in_ned.z + 3.0).abs() < 1e-3, "{l:?}");
        let void = world(Vec::new(), false);
        assert_eq!(fall(Vector3::new(0.0, 0.0, -8.0), Vector3::zeros(), &void, &Wind::calm(), 9.81, &p), None);
    }
}
