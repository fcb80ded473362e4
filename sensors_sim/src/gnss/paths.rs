//! How a satellite's signal reaches the antenna through the world: the direct path, a
//! knife-edge diffraction over a roof edge, specular reflections off facades (up to two
//! bounces, off any wall in range, found by tracing rays), and the ground reflection.
//!
//! Reflections use the image rule for vertical walls (double bounces only for a satellite
//! whose direct path is blocked): a bounce mirrors the horizontal part
//! of the direction and keeps the elevation, so a signal from direction `u` (towards the
//! satellite) that bounced off walls with normals `a` then `b` arrives from `M_b M_a u`.
//! The walls' orientations are the world's (each box's two axes, each extruded footprint's
//! edges, at most [`MAX_WALL_ORIENTATIONS`]); for each sequence of mirrors a ray is shot
//! from the antenna along the arrival direction, reflected at every wall it meets with that
//! wall's orientation, and kept when it leaves the last wall towards the satellite unblocked.
//! The extra path is the traced path's length minus the direct one's (`sum of legs +
//! u . (antenna - last bounce)`), so a facade 60 m away across a square gives tens of metres,
//! whatever the street's width. Each bounce keeps `wall_reflection_loss_db` less amplitude
//! and turns the carrier by half a cycle.
//!
//! Diffraction: when the direct path is blocked by a wall, the roof edge above the point
//! it hits is a knife edge; the Fresnel-Kirchhoff parameter `v = h sqrt(2 / (lambda d))`
//! (h the edge's clearance over the direct ray, d its distance) gives the loss
//! `J(v) = 6.9 + 20 log10(sqrt((v - 0.1)^2 + 1) + v - 0.1)` dB (ITU-R P.526), so a satellite
//! a degree or two behind a roof line still arrives, weakened, with centimetres of delay.
//! Vertical-edge diffraction (round a building's corner) and the shadow loss of a direct
//! path grazing an edge are not modelled.
//!
//! The ground reflection (a direct signal's mirror image in the surface under the antenna,
//! delay `2 h sin(elevation)`) arrives from below the antenna's horizon and keeps only
//! `ground_reflection_loss_db` less (the antenna's rejection below the horizon with the
//! ground's reflection; about -30 dB for a patch on a drone's top plate, the frame shading it).

use super::constellation::LAMBDA_L1_M;
use msgs::sensors::SignalPath;
use nalgebra::Vector3;
use sim::RayCaster;

/// At most this many wall orientations (lines of normals) take part in reflections.
pub const MAX_WALL_ORIENTATIONS: usize = 6;
/// Longest leg of a reflected path, m.
pub const MAX_LEG_M: f64 = 1_000.0;

/// One way a satellite's signal arrives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Path {
    /// What the path is.
    pub kind: SignalPath,
    /// Its identity (the same path keeps it from epoch to epoch): 0 direct, 1 ground, 2
    /// diffracted, 3.. a sequence of wall orientations.
    pub id: u32,
    /// Amplitude relative to an unobstructed direct signal.
    pub amplitude: f64,
    /// Extra path over the direct one, m.
    pub delay_m: f64,
    /// Carrier phase relative to the direct path's, rad (the delay's and half a cycle per
    /// bounce).
    pub phase_rad: f64,
}

impl Path {
    fn new(kind: SignalPath, id: u32, amplitude: f64, delay_m: f64, bounces: u32) -> Path {
        let phase_rad = -2.0 * std::f64::consts::PI * delay_m / LAMBDA_L1_M + std::f64::consts::PI * f64::from(bounces);
        Path { kind, id, amplitude, delay_m, phase_rad }
    }
}

/// The world's wall orientations, found once.
#[derive(Debug, Clone, PartialEq)]
pub struct Tracer {
    /// Horizontal unit normals, one per orientation (a normal and its opposite are one).
    pub normals: Vec<Vector3<f64>>,
}

/// Knife-edge diffraction loss (ITU-R P.526), dB, for `v > -0.78` (0 below).
pub fn knife_edge_loss_db(v: f64) -> f64 {
    if v <= -0.78 { 0.0 } else { 6.9 + 20.0 * (((v - 0.1).powi(2) + 1.0).sqrt() + v - 0.1).log10() }
}

/// Mirror of a direction in a vertical wall of horizontal normal `n`.
fn mirror(d: &Vector3<f64>, n: &Vector3<f64>) -> Vector3<f64> {
    d - n * (2.0 * d.dot(n))
}

impl Tracer {
    /// The orientations of the world's walls (boxes' axes, extruded footprints' edges).
    pub fn new(world: &sim::World) -> Tracer {
        let mut normals: Vec<Vector3<f64>> = Vec::new();
        let mut add = |n: Vector3<f64>| {
            if n.norm() > 1e-9 && normals.len() < MAX_WALL_ORIENTATIONS {
                let n = n.normalize();
                if normals.iter().all(|m| m.dot(&n).abs() < (0.5f64).to_radians().cos()) {
                    normals.push(n);
                }
            }
        };
        for b in &world.boxes {
            let (s, c) = b.yaw_rad.sin_cos();
            add(Vector3::new(c, s, 0.0));
            add(Vector3::new(-s, c, 0.0));
        }
        // Raised prisms (a tree's crown) are not reflectors: foliage scatters.
        for footprint in world.extrusions.iter().filter(|x| x.base_m == 0.0).map(|x| &x.footprint_ne_m) {
            for k in 0..footprint.len() {
                let (p, q) = (footprint[k], footprint[(k + 1) % footprint.len()]);
                add(Vector3::new(-(q[1] - p[1]), q[0] - p[0], 0.0));
            }
        }
        Tracer { normals }
    }

    /// Every path from direction `u` (unit, NED, towards the satellite) to `antenna` (NED),
    /// direct or diffracted first; `height_m` is the antenna's height over the surface
    /// below it (for the ground reflection), `None` over nothing.
    pub fn paths(
        &self,
        caster: &RayCaster<'_>,
        antenna: &Vector3<f64>,
        u: &Vector3<f64>,
        height_m: Option<f64>,
        losses: &PathLosses,
    ) -> Vec<Path> {
        let mut out = Vec::new();
        let blocked = caster.cast_normal_m(antenna, u, 5_000.0);
        match blocked {
            None => {
                out.push(Path::new(SignalPath::Direct, 0, 1.0, 0.0, 0));
                if let Some(h) = height_m.filter(|h| *h > 0.0) {
                    let a = db_to_amplitude(losses.ground_reflection_loss_db);
                    out.push(Path::new(SignalPath::Reflected, 1, a, 2.0 * h * (-u.z), 1));
                }
            }
            Some((s, n)) => {
                if let Some(p) = diffraction(caster, antenna, u, s, &n) {
                    out.push(p);
                }
            }
        }
        if !self.normals.is_empty() && losses.reflections {
            let a = db_to_amplitude(losses.wall_reflection_loss_db);
            let mut id = 3;
            for na in &self.normals {
                // One bounce off an `a` wall.
                if let Some(d) = trace(caster, antenna, u, &[na]) {
                    out.push(Path::new(SignalPath::Reflected, id, a, d, 1));
                }
                id += 1;
                for nb in &self.normals {
                    // Off an `a` wall, then a `b` wall (two facing facades of a street when
                    // they are parallel). Only for a blocked satellite: next to a direct
                    // signal a double bounce (a tenth of its amplitude) is left out, for
                    // the tracing's cost.
                    if blocked.is_some()
                        && let Some(d) = trace(caster, antenna, u, &[na, nb])
                    {
                        out.push(Path::new(SignalPath::Reflected, id, a * a, d, 2));
                    }
                    id += 1;
                }
            }
        }
        out
    }
}

/// Losses of the paths that are not direct.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathLosses {
    /// Trace reflections off walls at all.
    pub reflections: bool,
    /// Amplitude lost at each wall bounce, dB.
    pub wall_reflection_loss_db: f64,
    /// Amplitude of the ground reflection below the direct's, dB.
    pub ground_reflection_loss_db: f64,
}

/// Decibels of power to an amplitude ratio.
pub fn db_to_amplitude(db: f64) -> f64 {
    10f64.powf(-db / 20.0)
}

/// The extra path of a signal from `u` that bounced off walls of the given orientations in
/// that order (first the satellite's side), traced back from the antenna; `None` when a
/// leg is blocked, meets a wall of another orientation or the ground, or is too long.
fn trace(caster: &RayCaster<'_>, antenna: &Vector3<f64>, u: &Vector3<f64>, walls: &[&Vector3<f64>]) -> Option<f64> {
    // Arrival direction: mirror u in each wall, first to last.
    let mut dirs = vec![*u];
    for n in walls {
        let next = mirror(dirs.last()?, n);
        dirs.push(next);
    }
    // Back from the antenna: the last wall first.
    let mut at = *antenna;
    let mut bounce = at;
    let mut legs = 0.0;
    let mut last = *antenna;
    for (k, n_expected) in walls.iter().enumerate().rev() {
        let dir = dirs[k + 1];
        let (s, n) = caster.cast_normal_m(&at, &dir, MAX_LEG_M)?;
        if n.z.abs() > 0.1 || n.dot(n_expected).abs() < 0.999 {
            return None;
        }
        at += dir * s;
        legs += (at - last).norm();
        last = at;
        bounce = at;
        at += n * 0.02; // the next leg starts just off the wall
    }
    if caster.cast_m(&at, u, 5_000.0).is_some() {
        return None;
    }
    Some(legs + u.dot(&(antenna - bounce)))
}

/// The knife edge over the wall that blocks the direct path at distance `s` (normal `n`):
/// the roof edge above the hit, when the antenna sees it and the satellite is clear of it.
fn diffraction(
    caster: &RayCaster<'_>,
    antenna: &Vector3<f64>,
    u: &Vector3<f64>,
    s: f64,
    n: &Vector3<f64>,
) -> Option<Path> {
    if n.z.abs() > 0.3 {
        return None; // blocked by a roof or a ceiling: no edge to go round
    }
    let hit = antenna + u * s;
    let nh = Vector3::new(n.x, n.y, 0.0).normalize();
    // The roof over the hit: down from high above, just inside the wall.
    let above = Vector3::new(hit.x - nh.x * 0.05, hit.y - nh.y * 0.05, hit.z.min(antenna.z) - 2_000.0);
    let down = caster.cast_m(&above, &Vector3::z(), 4_000.0)?;
    let top_z = above.z + down;
    let h = hit.z - top_z; // the edge's height over the ray's hit (NED z grows down)
    if h <= 0.0 {
        return None;
    }
    let edge = Vector3::new(hit.x + nh.x * 0.02, hit.y + nh.y * 0.02, top_z - 0.02);
    let to_edge = edge - antenna;
    let d = to_edge.norm();
    if caster.cast_m(antenna, &(to_edge / d), d - 0.05).is_some() || caster.cast_m(&edge, u, 5_000.0).is_some() {
        return None;
    }
    let elev_cos = (1.0 - u.z * u.z).max(0.0).sqrt();
    let v = h * elev_cos * (2.0 / (LAMBDA_L1_M * d)).sqrt();
    let loss = knife_edge_loss_db(v);
    (loss < 40.0).then(|| Path::new(SignalPath::Diffracted, 2, db_to_amplitude(loss), d + u.dot(&(antenna - edge)), 0))
}
