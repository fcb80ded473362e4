//! Feature-level stereo camera (the VI-sensor pair, thesis 2.3.2.3, calibration in
//! `assets/calibration/vi_sensor.toml`), simulated the way estimator simulators do it:
//! persistent landmarks seeded on the world's surfaces; each frame projects the visible
//! ones into both cameras with occlusion checks (a coarse depth map of the left image drops
//! those certainly behind a wall, see `sim::depth`, then a ray cast from each camera centre),
//! pixel noise, a feature budget, persistent track ids and realistic track loss. Pixel
//! positions are reported to a thousandth of a pixel, as a tracker's float output is.
//!
//! Landmarks: at a texture density per material (features per square metre, from
//! `assets/stereo/textures.toml`, overridden per scenario by `texture_density_per_m2`). On
//! the ground (slab or terrain, and floors under roofs), generated lazily per 10 m cell from
//! the cell's own seed, so an endless field costs nothing until seen; on every other static
//! surface (boxes, buildings, extrusions, hulls: each collider's triangles, area-weighted,
//! on the outside of closed solids), generated at start.
//! Tracks: a landmark keeps its track id while it stays in both images every frame; a
//! frame out of view, an occlusion or a random loss (`track_loss_probability`) ends the
//! track, and a later re-detection gets a new id. The budget keeps running tracks first,
//! then new detections nearest the camera.

use crate::{ConfigError, check, check_rate};
use msgs::sensors::{StereoFeature, StereoFeatures};
use msgs::state::TruthState;
use msgs::{SimDuration, SimTime};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};

/// One camera of the stereo rig, as its calibration file gives it (the pinhole model of
/// its `k` is [`StereoCamera::pinhole`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StereoCamera {
    /// Intrinsic matrix K (rows).
    pub k: [[f64; 3]; 3],
    /// Translation of T_cam_imu, m.
    pub t_cam_imu_m: [f64; 3],
    /// Rotation of T_cam_imu, quaternion [x, y, z, w].
    pub q_cam_imu_xyzw: [f64; 4],
}

impl StereoCamera {
    /// Its pinhole model on a `width x height` image.
    pub fn pinhole(&self, width_px: u32, height_px: u32) -> msgs::camera::Pinhole {
        msgs::camera::Pinhole::from_k(&self.k, width_px, height_px)
    }
}

/// The stereo rig's calibration (the format of `assets/calibration/vi_sensor.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StereoCalibration {
    /// Image width, px.
    pub width_px: u32,
    /// Image height, px.
    pub height_px: u32,
    /// Mount of the VI-sensor IMU frame on the body: roll, pitch, yaw (ZYX), degrees.
    pub body_from_imu_rpy_deg: [f64; 3],
    /// Position of the VI-sensor IMU in the body frame, m.
    pub imu_position_m: [f64; 3],
    /// Left camera.
    pub cam0: StereoCamera,
    /// Right camera.
    pub cam1: StereoCamera,
}

/// The VI-sensor calibration shipped in `assets/calibration/vi_sensor.toml` (thesis Eq. 2.3-2.4).
pub fn vi_sensor_calibration() -> StereoCalibration {
    match toml::from_str(include_str!("../../assets/calibration/vi_sensor.toml")) {
        Ok(c) => c,
        Err(e) => panic!("assets/calibration/vi_sensor.toml is part of the build and must parse: {e}"),
    }
}

/// Stereo parameters (`[sensors.stereo]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StereoParams {
    /// Frame rate, Hz.
    pub rate_hz: f64,
    /// Most features reported per frame.
    pub feature_budget: u32,
    /// Pixel noise standard deviation, px.
    pub pixel_noise_sigma_px: f64,
    /// Farthest landmark considered, m.
    pub max_range_m: f64,
    /// Landmarks per square metre by material, overriding `assets/stereo/textures.toml`.
    pub texture_density_per_m2: BTreeMap<String, f64>,
    /// Chance per frame that a running track is lost, 0..1.
    pub track_loss_probability: f64,
}

impl Default for StereoParams {
    fn default() -> StereoParams {
        StereoParams {
            rate_hz: 20.0,
            feature_budget: 150,
            pixel_noise_sigma_px: 0.5,
            max_range_m: 40.0,
            texture_density_per_m2: BTreeMap::new(),
            track_loss_probability: 0.02,
        }
    }
}

/// The default texture densities, `assets/stereo/textures.toml` (part of the build).
fn texture_table() -> &'static TextureTable {
    static TABLE: std::sync::OnceLock<TextureTable> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| match toml::from_str(include_str!("../../assets/stereo/textures.toml")) {
        Ok(t) => t,
        Err(e) => panic!("assets/stereo/textures.toml is part of the build and must parse: {e}"),
    })
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TextureTable {
    density_per_m2: BTreeMap<String, f64>,
}

impl StereoParams {
    /// Features per square metre on `material`: the scenario's override, else the asset
    /// table's entry, else the scenario's `default`, else the table's.
    pub fn density_per_m2(&self, material: &str) -> f64 {
        let table = &texture_table().density_per_m2;
        self.texture_density_per_m2
            .get(material)
            .or_else(|| table.get(material))
            .or_else(|| self.texture_density_per_m2.get("default"))
            .or_else(|| table.get("default"))
            .copied()
            .unwrap_or(0.0)
    }

    /// Every out-of-range value.
    pub fn validate(&self) -> Vec<ConfigError> {
        let mut e = Vec::new();
        check_rate(self.rate_hz, 1.0, 100.0, &mut e);
        check(
            "feature_budget",
            (1..=2000).contains(&self.feature_budget),
            format!("expected 1..2000, got {}", self.feature_budget),
            &mut e,
        );
        check("pixel_noise_sigma_px", (0.0..=10.0).contains(&self.pixel_noise_sigma_px), "expected 0..10 px", &mut e);
        check("max_range_m", self.max_range_m > 0.5 && self.max_range_m <= 200.0, "expected 0.5..200 m", &mut e);
        for (material, d) in &self.texture_density_per_m2 {
            check(
                &format!("texture_density_per_m2.{material}"),
                (0.0..=5.0).contains(d),
                format!("expected 0..5 features per m^2, got {d}"),
                &mut e,
            );
        }
        check("track_loss_probability", (0.0..=1.0).contains(&self.track_loss_probability), "expected 0..1", &mut e);
        e
    }
}

struct Cam {
    intrinsics: msgs::camera::Pinhole,
    /// Rotation taking body vectors into the camera frame.
    cam_from_body: UnitQuaternion<f64>,
    /// Camera centre in the body frame, m.
    centre_in_body: Vector3<f64>,
}

impl Cam {
    /// Eq. 2.1, for points at least 0.2 m in front (the VI-sensor's near limit).
    fn project(&self, p_in_cam: &Vector3<f64>) -> Option<[f64; 2]> {
        self.intrinsics.project(p_in_cam, 0.2)
    }
}

const CELL_M: f64 = 10.0;
/// Sample spacing of the occlusion-culling depth map, px.
const DEPTH_CELL_PX: u32 = 8;

/// A landmark: id, position (NED), outward normal of its surface.
type Landmark = (u64, Vector3<f64>, Vector3<f64>);
/// Landmarks by 10 m cell.
type LandmarkGrid = BTreeMap<(i64, i64), Cell>;

/// The landmarks of one grid cell and their height range (NED z), for culling whole cells.
#[derive(Debug, Clone, Default)]
struct Cell {
    landmarks: Vec<Landmark>,
    z_lo: f64,
    z_hi: f64,
}

impl Cell {
    fn push(&mut self, l: Landmark) {
        if self.landmarks.is_empty() {
            (self.z_lo, self.z_hi) = (l.1.z, l.1.z);
        }
        self.z_lo = self.z_lo.min(l.1.z);
        self.z_hi = self.z_hi.max(l.1.z);
        self.landmarks.push(l);
    }
    /// True when the cell's box lies wholly on the outer side of one of `planes` (unit
    /// normal, offset: inside is `normal . (p - c) > offset`), so none of its landmarks can
    /// be in view: for each plane, the box corner farthest along the normal decides.
    fn outside(&self, key: (i64, i64), c: &Vector3<f64>, planes: &[(Vector3<f64>, f64)]) -> bool {
        let (x0, y0) = (key.0 as f64 * CELL_M, key.1 as f64 * CELL_M);
        planes.iter().any(|(n, offset)| {
            let far = Vector3::new(
                if n.x > 0.0 { x0 + CELL_M } else { x0 },
                if n.y > 0.0 { y0 + CELL_M } else { y0 },
                if n.z > 0.0 { self.z_hi } else { self.z_lo },
            );
            (far - c).dot(n) <= *offset
        })
    }
}
/// A landmark seen in both images: id, distance, left and right pixels, position, and
/// whether its track is running.
type Candidate = (u64, f64, [f64; 2], [f64; 2], Vector3<f64>, bool);

fn cell_of(p: &Vector3<f64>) -> (i64, i64) {
    ((p.x / CELL_M).floor() as i64, (p.y / CELL_M).floor() as i64)
}

/// The stereo camera.
pub struct Stereo {
    p: StereoParams,
    width: f64,
    height: f64,
    cams: [Cam; 2],
    rng: ChaCha8Rng,
    seed: u64,
    period: SimDuration,
    next: SimTime,
    /// Landmarks by 10 m cell: (id, position NED, outward normal of their surface). Ground
    /// landmarks get ids from their cell.
    landmarks: LandmarkGrid,
    /// The highest texture density of the ground's materials (ground cells draw this many
    /// candidates and keep each with the density of the material it lands on).
    ground_max_density: f64,
    cells: BTreeSet<(i64, i64)>,
    tracks: BTreeMap<u64, u64>, // landmark id -> track id
    next_track: u64,
    /// Where the last frame's features truly are, in their order.
    truth: Vec<LandmarkTruth>,
}

/// Ground truth for one feature of a frame: the landmark it images. Not part of what the
/// camera outputs (a visual-odometry developer checks triangulations against it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LandmarkTruth {
    /// The feature's track id.
    pub track_id: u64,
    /// The landmark, NED m.
    pub position_ned_m: Vector3<f64>,
}

impl Stereo {
    /// A stereo camera on `world` with its own RNG stream; wall and roof landmarks are
    /// seeded now, ground landmarks as their cells come into range.
    pub fn new(p: StereoParams, cal: &StereoCalibration, world: &sim::World, seed: u64) -> Stereo {
        let [r, pch, y] = cal.body_from_imu_rpy_deg.map(f64::to_radians);
        let body_from_imu = UnitQuaternion::from_euler_angles(r, pch, y);
        let imu_pos = Vector3::from(cal.imu_position_m);
        let cam = |c: &StereoCamera| {
            let [qx, qy, qz, qw] = c.q_cam_imu_xyzw;
            let cam_from_imu = UnitQuaternion::from_quaternion(Quaternion::new(qw, qx, qy, qz));
            let t = Vector3::from(c.t_cam_imu_m);
            // Camera centre in the IMU frame: p_cam = R p_imu + t = 0.
            let centre_in_imu = -(cam_from_imu.inverse() * t);
            Cam {
                intrinsics: c.pinhole(cal.width_px, cal.height_px),
                cam_from_body: cam_from_imu * body_from_imu.inverse(),
                centre_in_body: imu_pos + body_from_imu * centre_in_imu,
            }
        };
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut landmarks = LandmarkGrid::new();
        // Every static surface but the ground: each triangle gets area x density landmarks
        // (rounded at random, so small triangles are not lost), just outside its face.
        let mut next_id: u64 = 1 << 62;
        let meshes = world.surface_meshes();
        for m in meshes.iter().filter(|m| !m.ground) {
            let density = p.density_per_m2(&m.material);
            if density <= 0.0 {
                continue;
            }
            let normals = m.outward_normals();
            for (t, outward) in m.triangles.iter().zip(normals) {
                let [a, b, c] = t.map(|i| Vector3::from(m.positions_ned[i as usize]).cast::<f64>());
                let cross = (b - a).cross(&(c - a));
                let area = 0.5 * cross.norm();
                let Some(normal) = outward.or_else(|| cross.try_normalize(1e-12)) else { continue };
                let n = ((area * density + rng.random::<f64>()).floor() as usize).min(20_000);
                for _ in 0..n {
                    let (r1, r2) = (rng.random::<f64>().sqrt(), rng.random::<f64>());
                    let on_face = a * (1.0 - r1) + b * (r1 * (1.0 - r2)) + c * (r1 * r2);
                    // Just outside the face so the occlusion ray reaches it.
                    let pt = on_face + normal * 0.01;
                    landmarks.entry(cell_of(&pt)).or_default().push((next_id, pt, normal));
                    next_id += 1;
                }
            }
        }
        let ground_max_density =
            meshes.iter().filter(|m| m.ground).map(|m| p.density_per_m2(&m.material)).fold(0.0, f64::max);
        let period = SimDuration::from_rate_hz(p.rate_hz);
        Stereo {
            width: cal.width_px as f64,
            height: cal.height_px as f64,
            cams: [cam(&cal.cam0), cam(&cal.cam1)],
            p,
            rng,
            seed,
            period,
            next: SimTime::ZERO,
            landmarks,
            ground_max_density,
            cells: BTreeSet::new(),
            tracks: BTreeMap::new(),
            next_track: 1,
            truth: Vec::new(),
        }
    }

    /// The baseline between the camera centres, m.
    pub fn baseline_m(&self) -> f64 {
        (self.cams[1].centre_in_body - self.cams[0].centre_in_body).norm()
    }

    /// True when a frame is due.
    pub fn due(&self, t: SimTime) -> bool {
        t >= self.next
    }

    fn ensure_ground_cells(&mut self, world: &sim::World, centre: &Vector3<f64>) {
        let r = self.p.max_range_m;
        let (i0, i1) = (((centre.x - r) / CELL_M).floor() as i64, ((centre.x + r) / CELL_M).floor() as i64);
        let (j0, j1) = (((centre.y - r) / CELL_M).floor() as i64, ((centre.y + r) / CELL_M).floor() as i64);
        for i in i0..=i1 {
            for j in j0..=j1 {
                if !self.cells.insert((i, j)) {
                    continue;
                }
                let cell_seed = msgs::seed::stream_seed(self.seed, &format!("ground_cell/{i}/{j}"));
                let mut rng = ChaCha8Rng::seed_from_u64(cell_seed);
                let n = (CELL_M * CELL_M * self.ground_max_density).round() as u64;
                for k in 0..n {
                    let north = (i as f64 + rng.random::<f64>()) * CELL_M;
                    let east = (j as f64 + rng.random::<f64>()) * CELL_M;
                    let keep = rng.random::<f64>();
                    // On the ground or terrain, also under roofs (floors are textured too);
                    // nothing where there is no ground (water, void).
                    let ground_up = world.terrain.as_ref().map_or(0.0, |t| t.height_m(north, east));
                    if let Some((up, material)) = world.surface_at_m(north, east, ground_up + 0.5)
                        && (up - ground_up).abs() < 0.3
                        && keep * self.ground_max_density < self.p.density_per_m2(material)
                    {
                        let id = ((i as u64 & 0xFFFFF) << 40) | ((j as u64 & 0xFFFFF) << 20) | k;
                        let pt = Vector3::new(north, east, -up - 0.01);
                        self.landmarks.entry(cell_of(&pt)).or_default().push((id, pt, -Vector3::z()));
                    }
                }
            }
        }
    }

    /// The landmarks behind the last frame's features, one per feature in the same order.
    pub fn truth(&self) -> &[LandmarkTruth] {
        &self.truth
    }

    /// The landmarks both cameras see at `centres` (NED) with rotations `cam_from_ned`,
    /// the left looking along `forward`: within range, in front, on a face turned to it,
    /// inside both images and not behind a wall on the left image's coarse depth map
    /// (the exact occlusion test is [`StereoCamera::frame`]'s, on the few it keeps).
    fn candidates(
        &self,
        world: &sim::World,
        centres: &[Vector3<f64>],
        cam_from_ned: &[nalgebra::Rotation3<f64>; 2],
        forward: &Vector3<f64>,
    ) -> Vec<Candidate> {
        let forward = *forward;
        let r2 = self.p.max_range_m * self.p.max_range_m;
        // Landmarks certainly behind a wall are dropped on a coarse depth map of the left
        // image before sorting and the exact ray casts (most indoors are; see sim::depth).
        let depth = world.depth_map(
            &sim::depth::DepthCamera {
                centre_ned: centres[0],
                cam_from_ned: cam_from_ned[0].into_inner(),
                intrinsics: self.cams[0].intrinsics,
            },
            DEPTH_CELL_PX,
            self.p.max_range_m,
        );
        let mut visible: Vec<Candidate> = Vec::new();
        let r = self.p.max_range_m;
        let c = centres[0];
        let (i0, i1) = (((c.x - r) / CELL_M).floor() as i64, ((c.x + r) / CELL_M).floor() as i64);
        let (j0, j1) = (((c.y - r) / CELL_M).floor() as i64, ((c.y + r) / CELL_M).floor() as i64);
        // Whole cells outside the left camera's view are skipped: behind it (the 0.2 m test
        // below) or beyond one of the four planes through its image edges.
        let ned_from_cam0 = cam_from_ned[0].inverse();
        let k0 = self.cams[0].intrinsics;
        let corner = |u: f64, v: f64| k0.ray([u, v]);
        let (tl, tr, br, bl) =
            (corner(0.0, 0.0), corner(self.width, 0.0), corner(self.width, self.height), corner(0.0, self.height));
        let mut planes = vec![(forward, 0.2)];
        for (a, b) in [(tl, bl), (tr, br), (tl, tr), (bl, br)] {
            let n = a.cross(&b);
            let n = if n.z < 0.0 { -n } else { n }; // the optical axis is inside
            if let Some(n) = (ned_from_cam0 * n).try_normalize(1e-12) {
                planes.push((n, 0.0));
            }
        }
        let near = (i0..=i1)
            .flat_map(|i| (j0..=j1).map(move |j| (i, j)))
            .filter_map(|key| self.landmarks.get(&key).filter(|cell| !cell.outside(key, &c, &planes)))
            .flat_map(|cell| &cell.landmarks);
        for &(id, lm, normal) in near {
            let d0 = lm - centres[0];
            // Too far, behind the camera, or on a face turned away from it.
            if d0.dot(&forward) <= 0.2 || d0.norm_squared() > r2 || d0.dot(&normal) >= 0.0 {
                continue;
            }
            let mut px = [[0.0; 2]; 2];
            let mut ok = true;
            for (k, cam) in self.cams.iter().enumerate() {
                let d = lm - centres[k];
                let p_cam = cam_from_ned[k] * d;
                match cam.project(&p_cam) {
                    Some(uv) if k == 0 && depth.hidden(uv[0], uv[1], p_cam.z) => {
                        ok = false;
                        break;
                    }
                    Some(uv) if uv[0] >= 0.0 && uv[0] < self.width && uv[1] >= 0.0 && uv[1] < self.height => px[k] = uv,
                    _ => {
                        ok = false;
                        break;
                    }
                }
            }
            if ok {
                visible.push((id, d0.norm(), px[0], px[1], lm, self.tracks.contains_key(&id)));
            }
        }
        visible
    }

    /// One frame at `t` from the vehicle's truth.
    pub fn frame(&mut self, t: SimTime, truth: &TruthState, world: &sim::World) -> StereoFeatures {
        self.next += self.period;
        self.ensure_ground_cells(world, &truth.p_in_ned);
        let q = truth.ned_from_body;
        let centres: Vec<Vector3<f64>> = self.cams.iter().map(|c| truth.p_in_ned + q * c.centre_in_body).collect();
        // NED to camera, once per frame for both cameras.
        let body_from_ned = q.inverse().to_rotation_matrix();
        let cam_from_ned = self.cams.each_ref().map(|c| c.cam_from_body.to_rotation_matrix() * body_from_ned);
        let forward = q * (self.cams[0].cam_from_body.inverse() * Vector3::z());
        let mut visible = self.candidates(world, &centres, &cam_from_ned, &forward);
        // Running tracks first, then the nearest new detections, within the budget; each
        // candidate must pass the occlusion check from both cameras.
        // Keys are unique (the id breaks ties), so the order is deterministic. Only the first
        // few budgets' worth are ordered up front; the rest only if occlusions use them up.
        let cmp = |a: &Candidate, b: &Candidate| (!a.5).cmp(&!b.5).then(a.1.total_cmp(&b.1)).then(a.0.cmp(&b.0));
        let k = (4 * self.p.feature_budget as usize).min(visible.len());
        if k < visible.len() {
            visible.select_nth_unstable_by(k, cmp);
        }
        visible[..k].sort_unstable_by(cmp);
        let mut sorted_rest = false;
        let mut features = Vec::new();
        self.truth.clear();
        let mut seen = BTreeMap::new();
        let mut idx = 0;
        let caster = world.ray_caster();
        while idx < visible.len() {
            if idx == k && !sorted_rest {
                visible[k..].sort_unstable_by(cmp);
                sorted_rest = true;
            }
            let (id, _, l, r, lm, _) = visible[idx];
            idx += 1;
            if features.len() >= self.p.feature_budget as usize {
                break;
            }
            let clear = centres.iter().all(|c| {
                let d = lm - c;
                let n = d.norm();
                caster.cast_m(c, &(d / n), n - 0.02).is_none()
            });
            if !clear {
                continue;
            }
            let running = self.tracks.get(&id).copied();
            let lost = running.is_some() && self.rng.random::<f64>() < self.p.track_loss_probability;
            let track_id = match running {
                Some(tid) if !lost => tid,
                _ => {
                    self.next_track += 1;
                    self.next_track - 1
                }
            };
            let s = self.p.pixel_noise_sigma_px;
            // Sub-pixel positions to a thousandth of a pixel (far below the tracker's noise).
            let milli = |x: f64| (x * 1000.0).round() / 1000.0;
            let mut noisy = |uv: [f64; 2]| {
                let (a, b): (f64, f64) = (StandardNormal.sample(&mut self.rng), StandardNormal.sample(&mut self.rng));
                [milli(uv[0] + a * s), milli(uv[1] + b * s)]
            };
            features.push(StereoFeature { track_id, left_px: noisy(l), right_px: noisy(r) });
            self.truth.push(LandmarkTruth { track_id, position_ned_m: lm });
            seen.insert(id, track_id);
        }
        // Tracks not seen this frame are over.
        self.tracks = seen;
        StereoFeatures { time: t, features }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sim::{Shape, World, WorldSpec};

    fn calibration() -> StereoCalibration {
        vi_sensor_calibration()
    }

    #[test]
    fn the_thesis_calibration_gives_an_11_cm_baseline_looking_forward() {
        let w = World::build(&WorldSpec::default(), 9.8).expect("world");
        let s = Stereo::new(StereoParams::default(), &calibration(), &w, 1);
        assert!((s.baseline_m() - 0.108).abs() < 0.002, "baseline {}", s.baseline_m());
        // The optical axis (camera z) is body forward, image right is body right.
        let fwd = s.cams[0].cam_from_body.inverse() * Vector3::z();
        let right = s.cams[0].cam_from_body.inverse() * Vector3::x();
        assert!(fwd.x > 0.99 && right.y > 0.99, "{fwd:?} {right:?}");
        // cam1 is to the right of cam0.
        assert!(s.cams[1].centre_in_body.y > s.cams[0].centre_in_body.y);
    }

    /// Landmarks follow each material's texture density: the shipped table parses and is in
    /// range, a scenario override wins, and every static solid (here an L-shaped extrusion,
    /// a trimesh) gets landmarks on its outside at its density.
    #[test]
    fn landmark_density_follows_the_material() {
        let table = &texture_table().density_per_m2;
        assert!(table.contains_key("default") && table.values().all(|d| (0.0..=5.0).contains(d)));
        let p = StereoParams { texture_density_per_m2: [("rubble".to_string(), 4.0)].into(), ..Default::default() };
        assert_eq!(p.density_per_m2("rubble"), 4.0);
        assert_eq!(p.density_per_m2("concrete"), table["concrete"]);
        assert_eq!(p.density_per_m2("unobtainium"), table["default"]);
        let dflt = StereoParams { texture_density_per_m2: [("default".to_string(), 3.0)].into(), ..Default::default() };
        assert_eq!((dflt.density_per_m2("unobtainium"), dflt.density_per_m2("wood")), (3.0, table["wood"]));
        let bad = StereoParams { texture_density_per_m2: [("wood".to_string(), 9.0)].into(), ..Default::default() };
        assert!(bad.validate().iter().any(|e| e.to_string().contains("texture_density_per_m2.wood")));
        // An L prism 12 m tall: footprint perimeter 40 m, so 480 m^2 of walls plus 2 x 64 m^2
        // of roof and floor; at 2 per m^2 about 1,216 landmarks, all outside the solid.
        let l = vec![[0.0, 0.0], [10.0, 0.0], [10.0, 4.0], [4.0, 4.0], [4.0, 10.0], [0.0, 10.0]];
        let spec = WorldSpec {
            shapes: vec![
                Shape::Ground { half_size_m: 100.0, material: "grass".into() },
                Shape::Extrusion(sim::Extrusion {
                    footprint_ne_m: l,
                    base_m: 0.0,
                    height_m: 12.0,
                    material: "brick".into(),
                }),
            ],
        };
        let w = World::build(&spec, 9.8).expect("world");
        let p = StereoParams { texture_density_per_m2: [("brick".to_string(), 2.0)].into(), ..Default::default() };
        let s = Stereo::new(p, &calibration(), &w, 4);
        let lms: Vec<_> = s.landmarks.values().flat_map(|c| &c.landmarks).collect();
        assert!((1_100..1_330).contains(&lms.len()), "{} landmarks", lms.len());
        for (_, pt, n) in &lms {
            // Outside: a step along the normal leaves the solid, a step against it enters.
            let inside = |q: Vector3<f64>| {
                let (x, y, up) = (q.x, q.y, -q.z);
                (0.0..12.0).contains(&up)
                    && (0.0..10.0).contains(&x)
                    && (0.0..10.0).contains(&y)
                    && (x < 4.0 || y < 4.0)
            };
            assert!(!inside(pt + n * 0.005) && inside(pt - n * 0.05), "landmark {pt:?} normal {n:?}");
        }
    }

    #[test]
    fn a_wall_ahead_gives_features_with_the_disparity_of_its_distance_and_tracks_persist() {
        // A wall 10 m ahead (north face at 10 m), vehicle at 3 m, facing north.
        let spec = WorldSpec {
            shapes: vec![
                Shape::Ground { half_size_m: 200.0, material: "grass".into() },
                Shape::Box(sim::Block {
                    center_neu_m: [11.0, 0.0, 10.0],
                    size_m: [2.0, 40.0, 20.0],
                    yaw_deg: 0.0,
                    material: "concrete".into(),
                }),
            ],
        };
        let w = World::build(&spec, 9.8).expect("world");
        let p = StereoParams {
            pixel_noise_sigma_px: 0.0,
            track_loss_probability: 0.0,
            texture_density_per_m2: [("grass".to_string(), 0.0), ("concrete".to_string(), 2.0)].into(),
            ..Default::default()
        };
        let mut s = Stereo::new(p, &calibration(), &w, 2);
        let truth = TruthState::at_rest(SimTime::ZERO, Vector3::new(0.0, 0.0, -3.0));
        let f1 = s.frame(SimTime::ZERO, &truth, &w);
        // About 130 m^2 of wall in view at 2 per m^2: the 150-feature budget is full.
        assert_eq!(f1.features.len(), 150);
        // The truth behind each feature: its landmark, on the wall's face (x = 9.99 m),
        // which projects (noise-free here) to the reported pixels in both cameras.
        assert_eq!(s.truth().len(), f1.features.len());
        for (f, lm) in f1.features.iter().zip(s.truth()) {
            assert_eq!(f.track_id, lm.track_id);
            assert!((lm.position_ned_m.x - 9.99).abs() < 0.02, "landmark at {:?}", lm.position_ned_m);
            for (k, px) in [f.left_px, f.right_px].iter().enumerate() {
                let cam = &s.cams[k];
                let d = lm.position_ned_m - (truth.p_in_ned + truth.ned_from_body * cam.centre_in_body);
                let uv = cam.project(&(cam.cam_from_body * (truth.ned_from_body.inverse() * d))).expect("in front");
                assert!((uv[0] - px[0]).abs() < 6e-4 && (uv[1] - px[1]).abs() < 6e-4, "cam{k}: {uv:?} vs {px:?}");
            }
        }
        // With an ideal rectified rig (same K, same rotation, 10.8 cm baseline) every
        // feature's disparity gives the wall's depth exactly: Z = f b / (u_left - u_right).
        let mut ideal = calibration();
        let q = [0.0, 0.0, -std::f64::consts::FRAC_1_SQRT_2, std::f64::consts::FRAC_1_SQRT_2];
        ideal.cam1.k = ideal.cam0.k;
        ideal.cam0.q_cam_imu_xyzw = q;
        ideal.cam1.q_cam_imu_xyzw = q;
        // Centres at imu y = -0.054 (left) and +0.054: t = -R c, and R maps imu y to camera x
        // (as in the thesis' values: cam0's t_x is positive, cam1's negative).
        ideal.cam0.t_cam_imu_m = [0.054, 0.0, 0.0];
        ideal.cam1.t_cam_imu_m = [-0.054, 0.0, 0.0];
        let p_ideal = StereoParams {
            pixel_noise_sigma_px: 0.0,
            texture_density_per_m2: [("grass".to_string(), 0.0), ("concrete".to_string(), 2.0)].into(),
            ..Default::default()
        };
        let mut rect = Stereo::new(p_ideal, &ideal, &w, 2);
        assert!((rect.baseline_m() - 0.108).abs() < 1e-9);
        let z = 10.0 - 0.01 - rect.cams[0].centre_in_body.x;
        for f in rect.frame(SimTime::ZERO, &truth, &w).features {
            // Pixels are reported to 1/1000 px, so the disparity is exact to 0.001 px.
            let disparity = f.left_px[0] - f.right_px[0];
            let want = 467.27 * 0.108 / z;
            assert!((disparity - want).abs() < 1.001e-3, "disparity {disparity:.4} px vs {want:.4} px ({z:.3} m)");
            assert!((f.left_px[1] - f.right_px[1]).abs() < 1e-9, "rectified rows");
        }
        // The next frame keeps the same track ids (no loss configured).
        let f2 = s.frame(SimTime(50_000_000), &truth, &w);
        let ids1: BTreeSet<u64> = f1.features.iter().map(|f| f.track_id).collect();
        let kept = f2.features.iter().filter(|f| ids1.contains(&f.track_id)).count();
        assert_eq!(kept, f2.features.len());
        // Turn around: the wall is behind, its tracks end; a later look gives new ids.
        let mut away = truth;
        away.ned_from_body = UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::PI);
        let f3 = s.frame(SimTime(100_000_000), &away, &w);
        assert!(f3.features.iter().all(|f| !ids1.contains(&f.track_id)));
        let f4 = s.frame(SimTime(150_000_000), &truth, &w);
        assert!(!f4.features.is_empty() && f4.features.iter().all(|f| !ids1.contains(&f.track_id)));
    }

    #[test]
    fn a_wall_hides_the_landmarks_behind_it() {
        // Ground landmarks ahead, and a wall between the camera and most of them.
        let spec = WorldSpec {
            shapes: vec![
                Shape::Ground { half_size_m: 200.0, material: "grass".into() },
                Shape::Box(sim::Block {
                    center_neu_m: [6.0, 0.0, 5.0],
                    size_m: [0.5, 60.0, 10.0],
                    yaw_deg: 0.0,
                    material: "concrete".into(),
                }),
            ],
        };
        let w = World::build(&spec, 9.8).expect("world");
        let p = StereoParams {
            texture_density_per_m2: [("grass".to_string(), 1.0), ("concrete".to_string(), 0.0)].into(),
            feature_budget: 2000,
            ..Default::default()
        };
        let mut s = Stereo::new(p, &calibration(), &w, 3);
        let mut truth = TruthState::at_rest(SimTime::ZERO, Vector3::new(0.0, 0.0, -2.0));
        truth.ned_from_body = UnitQuaternion::from_euler_angles(0.0, -20f64.to_radians(), 0.0); // look down a little
        let f = s.frame(SimTime::ZERO, &truth, &w);
        assert!(!f.features.is_empty());
        let n_before = s
            .landmarks
            .values()
            .flat_map(|c| &c.landmarks)
            .filter(|(_, l, _)| l.x < 5.75 && l.x > 0.0 && l.y.abs() < 10.0)
            .count();
        assert!(f.features.len() <= n_before, "{} features, {} landmarks before the wall", f.features.len(), n_before);
    }
}
