//! 2D laser scanners (Hokuyo UTM-30LX-like: 270 deg, 1081 beams, 40 Hz, 30 m), mounted
//! forward-horizontal and downward-vertical (cross-track) as in thesis section 3.10. Each
//! beam is a ray against the static world (the vehicle's own body is excluded), computed for
//! the whole sweep at once by cutting the scan plane with the world's triangles
//! ([`sim::World::cast_fan_hits`], the same ranges as Rapier ray casts); the scan plane tilts
//! with the body. Range noise is Gaussian, 1 cm up to 10 m and 3 cm beyond (the UTM-30LX's
//! datasheet accuracy); ranges are whole millimetres.
//!
//! **Return strength.** A Lambertian return's power goes as `rho cos(incidence) / r^2`, with
//! `rho` the material's diffuse reflectance at 905 nm (`laser_reflectance` in
//! `assets/thermal/materials.toml`). The detection threshold is set by `dark_range_m`: the
//! range at which a 10% target at normal incidence is still seen (10 m; a 90% white target
//! then reaches 30 m), with a soft edge (the detection probability is
//! `r^8 / (1 + r^8)` for `r` the power over the threshold: a logistic of the power's
//! logarithm, 1/8 wide), so dark surfaces (asphalt, water) and grazing ones drop
//! out first and far ones flicker. `intensities` report the power in whole arbitrary
//! units: 3000 for a 90% target at 10 m, normal incidence (no noise of their own is
//! modelled).
//!
//! **Mixed pixels.** The beam's footprint is taken as two angular steps wide (its divergence
//! is assumed, not from a datasheet); it is sampled at its centre and at both neighbouring
//! beams' directions, weighted 1/2, 1/4, 1/4. The
//! receiver sees one echo per group of samples within `echo_merge_m` in range of each other
//! (the pulse's length: their echoes overlap), at the group's power-weighted mean range; it
//! reports the first echo strong enough to detect. A footprint straddling a depth edge
//! closer than that gives a range between the two surfaces (a mixed pixel, the "veiling"
//! points of real scans); a wider edge gives the near surface when enough of the footprint
//! is on it, else the far one.
//!
//! **Motion skew.** The mirror turns once per `1 / rate_hz`; beam k is measured
//! `(N - 1 - k) * time_increment_s` before the sweep's end, when the scanner was elsewhere
//! (the vehicle's velocity and body rates carried back). Each beam's range is corrected to
//! first order: the ray from the earlier pose meets the plane of the surface the end-pose
//! ray hit (exact while the beam stays on that surface). `LaserScan::time` is the sweep's end.

use crate::{ConfigError, check, check_rate};
use msgs::sensors::LaserScan;
use msgs::state::TruthState;
use msgs::{SimDuration, SimTime};
use nalgebra::{UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// Laser parameters (`[sensors.laser_forward]`, `[sensors.laser_down]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LaserParams {
    /// Sweep rate, Hz.
    pub rate_hz: f64,
    /// Field of view, degrees, centred on the mount's x axis.
    pub fov_deg: f64,
    /// Beams per sweep.
    pub beams: u32,
    /// Maximum range, m.
    pub max_range_m: f64,
    /// Minimum range, m.
    pub min_range_m: f64,
    /// Range noise sigma up to 10 m, m.
    pub noise_sigma_near_m: f64,
    /// Range noise sigma beyond 10 m, m.
    pub noise_sigma_far_m: f64,
    /// Mount position in the body frame (FRD), m.
    pub position_m: [f64; 3],
    /// Range at which a 10% Lambertian target at normal incidence is still detected, m (the
    /// detection threshold; a 90% target reaches three times as far).
    pub dark_range_m: f64,
    /// Depth within which the echoes of one beam's footprint merge into one (mixed pixels), m.
    pub echo_merge_m: f64,
    /// Mount attitude as roll, pitch, yaw (ZYX) from the body frame, degrees. The scan plane
    /// is the mount's x-y plane, the centre beam its x axis. Forward-horizontal: [0, 0, 0];
    /// downward cross-track ([`LaserParams::down`]): [0, -90, 0], centre beam down, sweeping
    /// from left to right across the track.
    pub rpy_deg: [f64; 3],
}

impl Default for LaserParams {
    fn default() -> LaserParams {
        LaserParams {
            rate_hz: 40.0,
            fov_deg: 270.0,
            beams: 1081,
            max_range_m: 30.0,
            min_range_m: 0.1,
            noise_sigma_near_m: 0.01,
            noise_sigma_far_m: 0.03,
            dark_range_m: 10.0,
            echo_merge_m: 0.6,
            position_m: [0.15, 0.0, -0.05],
            rpy_deg: [0.0, 0.0, 0.0],
        }
    }
}

impl LaserParams {
    /// The downward-vertical cross-track mount: the scan plane is the body's y-z plane and
    /// the centre beam points straight down.
    pub fn down() -> LaserParams {
        LaserParams { position_m: [0.0, 0.0, 0.12], rpy_deg: [0.0, -90.0, 0.0], ..Default::default() }
    }
    /// Every out-of-range value.
    pub fn validate(&self) -> Vec<ConfigError> {
        let mut e = Vec::new();
        check_rate(self.rate_hz, 1.0, 100.0, &mut e);
        check(
            "fov_deg",
            self.fov_deg > 0.0 && self.fov_deg <= 360.0,
            format!("expected 0..360 degrees, got {}", self.fov_deg),
            &mut e,
        );
        check(
            "beams",
            (2..=10_000).contains(&self.beams),
            format!("expected 2..10000 beams, got {}", self.beams),
            &mut e,
        );
        check(
            "max_range_m",
            self.max_range_m > self.min_range_m && self.max_range_m <= 1000.0,
            "expected min_range_m < max_range_m <= 1000",
            &mut e,
        );
        check("min_range_m", self.min_range_m >= 0.0, format!("expected >= 0, got {}", self.min_range_m), &mut e);
        check(
            "noise_sigma_near_m",
            self.noise_sigma_near_m >= 0.0 && self.noise_sigma_far_m >= 0.0,
            "expected noise sigmas >= 0",
            &mut e,
        );
        check(
            "dark_range_m",
            self.dark_range_m > 0.0 && self.dark_range_m <= self.max_range_m,
            format!("expected 0 < dark_range_m <= max_range_m, got {}", self.dark_range_m),
            &mut e,
        );
        check(
            "echo_merge_m",
            (0.0..=10.0).contains(&self.echo_merge_m),
            format!("expected 0..10 m, got {}", self.echo_merge_m),
            &mut e,
        );
        check(
            "position_m",
            self.position_m.iter().all(|x| x.is_finite() && x.abs() < 5.0),
            "expected finite values within 5 m",
            &mut e,
        );
        check("rpy_deg", self.rpy_deg.iter().all(|x| x.is_finite()), "expected finite angles", &mut e);
        e
    }
    /// Rotation from the mount frame to the body frame.
    pub fn body_from_mount(&self) -> UnitQuaternion<f64> {
        let [r, p, y] = self.rpy_deg.map(f64::to_radians);
        UnitQuaternion::from_euler_angles(r, p, y)
    }
}

/// A laser scanner.
pub struct Laser {
    name: String,
    p: LaserParams,
    rng: ChaCha8Rng,
    period: SimDuration,
    next: SimTime,
    fan: sim::fan::Fan,
    angle_min: f64,
    increment: f64,
    /// Laser reflectance by the world's fan material index, and the names it was made for.
    reflectance: Vec<f64>,
    reflectance_for: Vec<String>,
    materials: crate::thermal::Materials,
}

/// One sample of a beam's footprint: range, and its return power (reflectance x
/// cos(incidence) / range^2, times the sample's share of the footprint).
#[derive(Debug, Clone, Copy)]
struct Sample {
    range_m: f64,
    power: f64,
    normal: Vector3<f64>,
}

/// Beam `i`'s footprint sample along `dir` (NED), its normal turned towards the scanner
/// (`reflectance` by the world's material index).
fn sample(reflectance: &[f64], hits: &sim::fan::FanHits<'_>, i: usize, dir: Vector3<f64>) -> Option<Sample> {
    let range_m = hits.range_m(i)?;
    let (n, material) = hits.surface(i);
    let along = n.dot(&dir);
    let normal = if along > 0.0 { -n } else { n };
    let rho = reflectance.get(material as usize).copied().unwrap_or(0.3);
    Some(Sample { range_m, power: rho * along.abs().min(1.0) / (range_m * range_m).max(0.0025), normal })
}

/// The detection threshold for a `dark_range_m`: a 10% target's power there.
fn threshold(p: &LaserParams) -> f64 {
    0.1 / (p.dark_range_m * p.dark_range_m)
}

/// Intensity units: a 90% target at 10 m, normal incidence, reads 3000.
const INTENSITY_PER_POWER: f64 = 3000.0 / (0.9 / 100.0);

impl Laser {
    /// A scanner called `name` with its own RNG stream.
    pub fn new(name: &str, p: LaserParams, seed: u64) -> Laser {
        let fov = p.fov_deg.to_radians();
        let increment = fov / (p.beams - 1) as f64;
        let angle_min = -fov / 2.0;
        let fan = sim::fan::Fan::new(angle_min, increment, p.beams as usize);
        let period = SimDuration::from_rate_hz(p.rate_hz);
        Laser {
            name: name.to_string(),
            p,
            rng: ChaCha8Rng::seed_from_u64(seed),
            period,
            next: SimTime::ZERO,
            fan,
            angle_min,
            increment,
            reflectance: Vec::new(),
            reflectance_for: Vec::new(),
            materials: crate::thermal::Materials::shipped(),
        }
    }
    /// True when a sweep is due.
    pub fn due(&self, t: SimTime) -> bool {
        t >= self.next
    }
    /// The scanner's name (its frame id).
    pub fn name(&self) -> &str {
        &self.name
    }
    /// Parameters.
    pub fn params(&self) -> &LaserParams {
        &self.p
    }
    /// Time between beams, s: the mirror's turn (one per sweep period) over 2 pi.
    pub fn time_increment_s(&self) -> f64 {
        self.period.as_secs_f64() * self.increment / std::f64::consts::TAU
    }

    /// The reflectance table for `world`'s materials (rebuilt when the world changes).
    fn update_reflectance(&mut self, world: &sim::World) {
        let names = world.fan_materials();
        if self.reflectance_for.as_slice() != names {
            self.reflectance = names.iter().map(|m| self.materials.get(m).laser_reflectance.clamp(0.0, 1.0)).collect();
            self.reflectance_for = names.to_vec();
        }
    }

    /// One sweep ending at `t` from the vehicle's truth, against the world's static colliders.
    pub fn scan(&mut self, t: SimTime, truth: &TruthState, world: &sim::World) -> LaserScan {
        self.next += self.period;
        let q = truth.ned_from_body * self.p.body_from_mount();
        let origin = truth.p_in_ned + truth.ned_from_body * Vector3::from(self.p.position_m);
        let max = self.p.max_range_m;
        let n = self.p.beams as usize;
        let (ax, ay) = (q * Vector3::x(), q * Vector3::y());
        let in_ned = |d: &[f64; 2]| ax * d[0] + ay * d[1];
        self.update_reflectance(world);
        let hits = world.cast_fan_hits(&self.fan, &origin, &q, max);
        let dt = self.time_increment_s();
        let skew = Skew::new(truth, &self.p);
        let (th, merge) = (threshold(&self.p), self.p.echo_merge_m);
        let (near, far, min) = (self.p.noise_sigma_near_m, self.p.noise_sigma_far_m, self.p.min_range_m);
        let mut ranges_m = Vec::with_capacity(n);
        let mut intensities = Vec::with_capacity(n);
        // The footprint: the beam's own direction (half the weight) and its neighbours'
        // (a quarter each), in a window sliding along the sweep.
        let dirs = self.fan.dirs();
        let reflectance = &self.reflectance;
        let at = |i: usize| sample(reflectance, &hits, i, in_ned(&dirs[i]));
        let (mut previous, mut current) = (None, if n > 0 { at(0) } else { None });
        let quarter = |x: Option<Sample>| x.map(|s| Sample { power: 0.25 * s.power, ..s });
        for (i, d) in dirs.iter().enumerate() {
            let next = if i + 1 < n { at(i + 1) } else { None };
            let dir = in_ned(d);
            let footprint = [current.map(|s| Sample { power: 0.5 * s.power, ..s }), quarter(next), quarter(previous)];
            (previous, current) = (current, next);
            let echo = first_echo(&footprint, merge, 1.0 / th, &mut self.rng);
            let Some((r, power, normal)) = echo else {
                ranges_m.push(0.0);
                intensities.push(0.0);
                continue;
            };
            let nz: f64 = StandardNormal.sample(&mut self.rng);
            let sigma = if r <= 10.0 { near } else { far };
            let noise = nz * sigma;
            let m = r + noise;
            // Motion skew: the beam left from where the scanner was `tau` before the end
            // (centimetres: the range limits are judged before it, its result only stored).
            let tau = (n - 1 - i) as f64 * dt;
            let skewed = (skew.range(&dir, r, &normal, tau) + noise).clamp(min, max);
            // The UTM-30LX reports whole millimetres: rounded to the nearest (ties to
            // even) by adding and taking away 1.5 * 2^52, past which an f64 has no
            // fraction bits (f64::round is a libm call on baseline x86-64, a saturating
            // cast a dozen instructions, and this runs ~90 thousand times a simulated
            // second; ranges are far below 2^51 mm). Back to metres by a multiplication
            // (a division's latency, on every beam's chain, cost a third of the sweep): the
            // f32 it gives is the nearest to the millimetre but for a value within 1e-16 of
            // an f32 rounding midpoint.
            const ROUND: f64 = 6_755_399_441_055_744.0;
            if m < min || m > max {
                ranges_m.push(0.0);
                intensities.push(0.0);
            } else {
                ranges_m.push(((skewed * 1000.0 + ROUND - ROUND) * 0.001) as f32);
                // Intensities in whole units (the scanner's are integers).
                intensities.push(((power * INTENSITY_PER_POWER).min(65_535.0) + ROUND - ROUND) as f32);
            }
        }
        LaserScan {
            time: t,
            frame_id: self.name.clone(),
            angle_min_rad: self.angle_min,
            angle_increment_rad: self.increment,
            time_increment_s: dt,
            range_min_m: self.p.min_range_m,
            range_max_m: max,
            ranges_m,
            intensities,
        }
    }
}

/// Detection of an echo of `ratio = scaled / r2` times the threshold's power: always above
/// 3x, never below 1/3x, in between with the probability `ratio^8 / (1 + ratio^8)` (a
/// logistic of the power's logarithm, 1/8 wide). Compared without dividing (a division's
/// result feeding a branch stalls the sweep's loop); drawn only in the band.
fn detected(scaled: f64, r2: f64, rng: &mut ChaCha8Rng) -> bool {
    if scaled >= 3.0 * r2 {
        true
    } else if 3.0 * scaled <= r2 {
        false
    } else {
        let ratio = scaled / r2;
        let r8 = (ratio * ratio).powi(2).powi(2);
        rng.random::<f64>() < r8 / (1.0 + r8)
    }
}

/// The first detectable echo of a footprint's samples: samples within `merge` of each other
/// in range form one echo (power-weighted mean range, summed power); echoes are tried
/// nearest first, each detected by [`detected`] against the threshold (`inv_th` its
/// reciprocal). Returns the range, power and the strongest sample's normal.
fn first_echo(
    footprint: &[Option<Sample>; 3],
    merge: f64,
    inv_th: f64,
    rng: &mut ChaCha8Rng,
) -> Option<(f64, f64, Vector3<f64>)> {
    // The common case: the whole footprint on one surface (one echo).
    if let [Some(a), Some(b), Some(c)] = footprint {
        let (lo, hi) = (a.range_m.min(b.range_m).min(c.range_m), a.range_m.max(b.range_m).max(c.range_m));
        if hi - lo <= merge {
            let power = a.power + b.power + c.power;
            if power <= 0.0 || !detected(power * inv_th, 1.0, rng) {
                return None;
            }
            return Some(((a.range_m * a.power + b.range_m * b.power + c.range_m * c.power) / power, power, a.normal));
        }
    }
    let mut s = [footprint[0], footprint[1], footprint[2]];
    // Nearest first (three elements: a sorting network; no return sorts last).
    let key = |x: &Option<Sample>| x.map_or(f64::INFINITY, |x| x.range_m);
    for (a, b) in [(0, 1), (1, 2), (0, 1)] {
        if key(&s[b]) < key(&s[a]) {
            s.swap(a, b);
        }
    }
    let n = s.iter().take_while(|x| x.is_some()).count();
    let mut k = 0;
    while k < n {
        let mut j = k + 1;
        while j < n && key(&s[j]) - key(&s[j - 1]) <= merge {
            j += 1;
        }
        let (mut power, mut moment, mut strongest) = (0.0, 0.0, None::<(f64, Sample)>);
        for x in s[k..j].iter().flatten() {
            let p = x.power;
            power += p;
            moment += x.range_m * p;
            if strongest.is_none_or(|(bp, _)| p > bp) {
                strongest = Some((p, *x));
            }
        }
        if let Some((_, best)) = strongest.filter(|_| power > 0.0)
            && detected(power * inv_th, 1.0, rng)
        {
            return Some((moment / power, power, best.normal));
        }
        k = j;
    }
    None
}

/// The scanner's motion over a sweep, to first order: where the scanner was `tau` before
/// the sweep's end (velocity and body rates held), for each beam's range to the plane of
/// the surface it hit from the end pose.
struct Skew {
    moving: bool,
    /// The mount's velocity in NED (the vehicle's and the body rates' on the lever arm), m/s.
    mount_velocity: Vector3<f64>,
    /// Body rates in NED, rad/s.
    omega: Vector3<f64>,
}

impl Skew {
    fn new(truth: &TruthState, p: &LaserParams) -> Skew {
        let lever = truth.ned_from_body * Vector3::from(p.position_m);
        let omega = truth.ned_from_body * truth.omega_in_body_rad_s;
        // Moving enough to matter: the largest skew over a sweep (at most a period, at the
        // longest range) above a tenth of a millimetre.
        let period = 1.0 / p.rate_hz;
        let largest = (truth.v_in_ned.norm() + omega.norm() * (p.max_range_m + lever.norm())) * period;
        Skew { moving: largest > 1e-4, mount_velocity: truth.v_in_ned + omega.cross(&lever), omega }
    }

    /// The range of the beam `dir` (which reached `r` on a surface of normal `normal` from
    /// the end pose) from the pose `tau` earlier: the scanner was `mount_velocity tau`
    /// back and the beam turned by `-omega tau` (small: a degree at most over a sweep; first
    /// order). `r` itself when that plane is edge-on to the earlier ray or the correction is
    /// implausibly large (the beam would have left that surface).
    fn range(&self, dir: &Vector3<f64>, r: f64, normal: &Vector3<f64>, tau: f64) -> f64 {
        if !self.moving || tau <= 0.0 {
            return r;
        }
        // n . (hit - earlier origin) and n . (earlier direction), with hit - origin = r dir.
        let facing0 = normal.dot(dir);
        let num = r * facing0 + tau * normal.dot(&self.mount_velocity);
        let facing = facing0 - tau * self.omega.dot(&dir.cross(normal));
        if facing > -1e-3 {
            return r;
        }
        // r2 = num / facing (> 0, within 0.5 m of r), decided before dividing.
        if num < 0.0 && (num - r * facing).abs() < -0.5 * facing { num / facing } else { r }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sim::{Shape, World, WorldSpec};

    fn room() -> World {
        // A 20 m x 10 m x 6 m hall around the origin, no doors.
        let spec = WorldSpec {
            shapes: vec![
                Shape::Ground { half_size_m: 100.0, material: "concrete".into() },
                Shape::Building(sim::Building {
                    center_ne_m: [0.0, 0.0],
                    size_m: [20.0, 10.0],
                    height_m: 6.0,
                    yaw_deg: 0.0,
                    wall_thickness_m: 0.2,
                    rooms: 1,
                    doors: vec![],
                    material: "concrete".into(),
                }),
            ],
        };
        World::build(&spec, 9.8).expect("world")
    }

    #[test]
    fn forward_scan_in_a_hall_sees_the_walls_where_they_are() {
        let w = room();
        let p =
            LaserParams { noise_sigma_near_m: 0.0, noise_sigma_far_m: 0.0, position_m: [0.0; 3], ..Default::default() };
        let mut l = Laser::new("forward", p, 1);
        let truth = TruthState::at_rest(SimTime::ZERO, Vector3::new(0.0, 0.0, -2.0));
        let s = l.scan(SimTime::ZERO, &truth, &w);
        assert_eq!(s.ranges_m.len(), 1081);
        let centre = s.ranges_m[540]; // straight ahead: the north wall's inside at 9.8 m
        assert!((centre - 9.8).abs() < 1e-3, "{centre}");
        let right = s.ranges_m[540 + 360]; // +90 deg: the east wall at 4.8 m
        assert!((right - 4.8).abs() < 1e-3, "{right}");
        // A closed hall returns every beam but a few grazing ones in the corners.
        let lost = s.ranges_m.iter().filter(|&&r| r == 0.0).count();
        assert!(lost < 20, "{lost} beams lost in a closed hall");
        assert_eq!(s.intensities.len(), 1081);
        assert!((s.time_increment_s - 0.025 / 1440.0).abs() < 1e-9, "{}", s.time_increment_s);
    }

    fn wall_world(material: &str, north_m: f64) -> World {
        // A 40 m wide, 10 m high wall whose face is the plane north = `north_m`, and a
        // 1 m pillar of concrete in front of it, 2 m to the east.
        let spec = WorldSpec {
            shapes: vec![Shape::Box(sim::Block {
                center_neu_m: [north_m + 0.5, 0.0, 5.0],
                size_m: [1.0, 40.0, 10.0],
                yaw_deg: 0.0,
                material: material.into(),
            })],
        };
        World::build(&spec, 9.8).expect("world")
    }

    fn quiet() -> LaserParams {
        LaserParams { noise_sigma_near_m: 0.0, noise_sigma_far_m: 0.0, position_m: [0.0; 3], ..Default::default() }
    }

    fn returned(s: &LaserScan, lo: usize, hi: usize) -> f64 {
        s.ranges_m[lo..hi].iter().filter(|&&r| r > 0.0).count() as f64 / (hi - lo) as f64
    }

    /// Return strength: a dark (asphalt, 10%) wall at 12 m is past the 10 m a 10% target
    /// reaches and drops out, a concrete one (35%) returns; along a wall, beams that meet it
    /// at grazing incidence drop out first; intensities go with reflectance.
    #[test]
    fn dark_and_grazing_surfaces_drop_out_and_intensity_follows_reflectance() {
        let truth = TruthState::at_rest(SimTime::ZERO, Vector3::new(0.0, 0.0, -2.0));
        let ahead = (520, 561); // +-5 deg about straight ahead
        let mut l = Laser::new("forward", quiet(), 1);
        let dark = l.scan(SimTime::ZERO, &truth, &wall_world("asphalt", 12.0));
        let grey = l.scan(SimTime::ZERO, &truth, &wall_world("concrete", 12.0));
        assert!(returned(&dark, ahead.0, ahead.1) < 0.1, "asphalt at 12 m: {}", returned(&dark, ahead.0, ahead.1));
        assert!(returned(&grey, ahead.0, ahead.1) > 0.9);
        let near_dark = l.scan(SimTime::ZERO, &truth, &wall_world("asphalt", 6.0));
        let near_grey = l.scan(SimTime::ZERO, &truth, &wall_world("concrete", 6.0));
        let ratio = near_grey.intensities[540] / near_dark.intensities[540];
        assert!((ratio - 3.5).abs() < 0.7, "intensity ratio {ratio} (reflectances 0.35 / 0.1)");
        // 6 m of a concrete wall 40 m wide: beams towards its ends meet it at 73 deg and more
        // (cos < 0.3) beyond 20 m: they drop, the face-on ones do not.
        let wide = l.scan(SimTime::ZERO, &truth, &wall_world("concrete", 6.0));
        assert!(returned(&wide, ahead.0, ahead.1) == 1.0);
        let grazing = (540 - 300, 540 - 290); // 72.5-75 deg to the left
        assert!(returned(&wide, grazing.0, grazing.1) < 0.5, "{}", returned(&wide, grazing.0, grazing.1));
    }

    /// Mixed pixels: a footprint straddling the edge of a box 0.3 m in front of a wall
    /// returns ranges between the two; with the box 3 m in front, no beam lands between.
    #[test]
    fn footprints_on_a_depth_edge_give_mixed_pixels_only_when_the_echoes_merge() {
        let edge = |gap: f64| {
            let spec = WorldSpec {
                shapes: vec![
                    // The wall's face is the plane north = 5.
                    Shape::Box(sim::Block {
                        center_neu_m: [5.5, 0.0, 5.0],
                        size_m: [1.0, 40.0, 10.0],
                        yaw_deg: 0.0,
                        material: "concrete".into(),
                    }),
                    // A box against it, `gap` deep, from east = 0 to 4: its west edge is on
                    // the beam straight ahead.
                    Shape::Box(sim::Block {
                        center_neu_m: [5.0 - gap / 2.0, 2.0, 5.0],
                        size_m: [gap, 4.0, 10.0],
                        yaw_deg: 0.0,
                        material: "concrete".into(),
                    }),
                ],
            };
            let w = World::build(&spec, 9.8).expect("world");
            let truth = TruthState::at_rest(SimTime::ZERO, Vector3::new(0.0, 0.0, -2.0));
            let mut between = 0;
            for k in 0..40u64 {
                let s = Laser::new("forward", quiet(), k).scan(SimTime::ZERO, &truth, &w);
                let mixed = |&&r: &&f32| f64::from(r) > 5.0 - gap + 0.02 && f64::from(r) < 5.0 - 0.02;
                between += s.ranges_m[535..546].iter().filter(mixed).count();
            }
            between
        };
        assert!(edge(0.3) > 20, "a 0.3 m step: {} mixed ranges", edge(0.3));
        assert_eq!(edge(3.0), 0, "a 3 m step: no range between the surfaces");
    }

    /// Motion skew: flying at 4 m/s towards the hall's north wall, the beam straight ahead
    /// was measured 9.4 ms before the sweep's end, 3.8 cm farther from the wall.
    #[test]
    fn a_moving_scanner_measures_each_beam_from_where_it_was() {
        let w = room();
        let mut l = Laser::new("forward", quiet(), 5);
        let mut truth = TruthState::at_rest(SimTime::ZERO, Vector3::new(0.0, 0.0, -2.0));
        truth.v_in_ned = Vector3::new(4.0, 0.0, 0.0);
        let s = l.scan(SimTime::ZERO, &truth, &w);
        let tau = 540.0 * s.time_increment_s;
        assert!(
            (f64::from(s.ranges_m[540]) - (9.8 + 4.0 * tau)).abs() < 1.5e-3,
            "{} vs {}",
            s.ranges_m[540],
            9.8 + 4.0 * tau
        );
        // The last beam is measured at the end: no skew.
        let still = Laser::new("forward", quiet(), 5).scan(
            SimTime::ZERO,
            &TruthState::at_rest(SimTime::ZERO, truth.p_in_ned),
            &w,
        );
        assert!((s.ranges_m[1080] - still.ranges_m[1080]).abs() < 1.5e-3);
    }

    #[test]
    fn down_scan_sees_the_ground_and_tilts_with_the_body_and_noise_is_centimetric() {
        let w = room();
        let p = LaserParams { position_m: [0.0; 3], ..LaserParams::down() };
        let mut l = Laser::new("down", p, 2);
        let truth = TruthState::at_rest(SimTime::ZERO, Vector3::new(0.0, 0.0, -3.0));
        let s = l.scan(SimTime::ZERO, &truth, &w);
        let centre: Vec<f32> = s.ranges_m[530..551].to_vec();
        let mean = centre.iter().sum::<f32>() / centre.len() as f32;
        assert!((mean - 3.0).abs() < 0.02, "down to the floor: {mean}");
        // Rolled 20 degrees, the centre beam hits the floor at 3 / cos 20.
        let mut tilted = truth;
        tilted.ned_from_body = UnitQuaternion::from_euler_angles(20f64.to_radians(), 0.0, 0.0);
        let mut quiet =
            Laser::new("down", LaserParams { position_m: [0.0; 3], noise_sigma_near_m: 0.0, ..LaserParams::down() }, 3);
        let r = quiet.scan(SimTime::ZERO, &tilted, &w).ranges_m[540] as f64;
        assert!((r - 3.0 / 20f64.to_radians().cos()).abs() < 1e-3, "{r}");
        // Noise: the spread of repeated centre ranges is about 1 cm.
        let reps: Vec<f64> = (0..400).map(|k| l.scan(SimTime(k), &truth, &w).ranges_m[540] as f64).collect();
        let m = reps.iter().sum::<f64>() / reps.len() as f64;
        let sd = (reps.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / reps.len() as f64).sqrt();
        assert!((sd - 0.01).abs() < 0.002, "range noise sd {sd}");
        // Whole millimetres (each range the f32 nearest its millimetre), spread over tens of
        // distinct values by the noise.
        for r in s.ranges_m.iter().copied().chain(reps.iter().map(|&x| x as f32)) {
            let mm = (f64::from(r) * 1000.0).round();
            assert_eq!((mm / 1000.0) as f32, r, "{r} m is not a whole millimetre");
        }
        let distinct: std::collections::BTreeSet<u32> = reps.iter().map(|x| (x * 1000.0).round() as u32).collect();
        assert!(distinct.len() > 30, "{} distinct millimetre ranges", distinct.len());
    }

    #[test]
    fn out_of_range_beams_report_no_return() {
        let spec = WorldSpec { shapes: vec![Shape::Ground { half_size_m: 100.0, material: "grass".into() }] };
        let w = World::build(&spec, 9.8).expect("world");
        let mut l = Laser::new("forward", LaserParams { position_m: [0.0; 3], ..Default::default() }, 4);
        let truth = TruthState::at_rest(SimTime::ZERO, Vector3::new(0.0, 0.0, -20.0));
        let s = l.scan(SimTime::ZERO, &truth, &w);
        assert!(s.ranges_m.iter().all(|&r| r == 0.0), "level at 20 m over open ground: nothing in the plane");
    }
}
