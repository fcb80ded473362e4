//! Fast aerial mapping (thesis chapter 4) from the nadir mapping camera's geotagged images.
//!
//! [`Mapper`] takes the images one by one as they are captured, each with the copilot's
//! navigation estimate at its exposure ([`Pose`]: position, attitude and their
//! uncertainty; thesis 4.1's geotag), and does the matcher's work incrementally (4.2): the
//! image's features ([`features`], ORB), the earlier images close enough to overlap
//! (pre-selection by the haversine distance between the viewpoints, Eq. 4.1-4.3), and for
//! each of those the matches and their geometric verification ([`matching`]). A verified
//! pair must also agree with the geotags: the homography's transfer of the image centre
//! within `max_geotag_disagreement_px` of where the two poses put it (repetitive texture
//! can verify a wrong homography; the geotags cannot be that wrong).
//!
//! [`Mapper::build`] then makes the map: the adjustment of the poses on the matches
//! ([`adjust`], thesis 4.3), the mosaic on the flat ground (4.4) and its grid in WGS84
//! ([`mosaic`], 4.5), with Eq. 4.5 between the adjusted and the geotagged cameras as a
//! check ([`georef`]); [`Mapper::build_with_control`] ties the map to surveyed ground
//! control points by Eq. 4.5 (applied); [`classify`] classifies a map (4.7). Images that
//! matched no other image are left out and named in the report: over water or another
//! featureless surface nothing can be verified (thesis 6.1, "mapping on water is not
//! feasible"), and the mapper says so rather than paste unverified images into a map.
//!
//! **In flight** ([`MapParams::in_flight`]): the mapper notices where the flight's legs end
//! (a turn after at least `min_leg_images` images in one direction, from the geotags) and
//! [`Mapper::build_preview`] makes a map of the images so far, coarser (its longest side
//! `in_flight_side_px`): the thesis maps after landing; a rescue team wants the first
//! part while the drone still flies. Each is the whole adjustment again (warm starts are
//! not needed at these sizes: the rubble field's 11 in-flight maps add 19 s to its 88 s
//! run on this 2-core machine, 1.7 s each on average).
//!
//! **Oblique images**: nothing assumes a nadir mount. The pairing's viewpoint is where the
//! mount's axis meets the ground ahead ([`Shot::viewpoint`]) and its distance limit the
//! footprint at the slant range; the mosaic maps an image's ground up to
//! [`mosaic::MAX_GROUND_RANGE_AGL`] heights away and prefers the finer pixels where images
//! overlap.
//!
//! The mapper keeps every image's pixels for the mosaic (0.9 MB a 640x480 image: about
//! 300 MB for the rubble field's 333) and its features (about 0.1 MB).
//!
//! The take-off plane (the take-off point's height as the estimate had it before the
//! vehicle took off, less `plane_below_takeoff_m`: the thesis's relative altitude, as the
//! victim search does it; or an absolute height) serves the pairing and the points' start;
//! the mosaic projects onto the adjusted points' median height when the adjustment ran
//! ([`MapReport::plane_alt_m`]).

pub mod adjust;
pub mod classify;
pub mod features;
pub mod georef;
pub mod matching;
pub mod mosaic;
pub mod thermal;

pub use crate::thermal::{CameraModel as Camera, Pose};
pub use features::{Features, Gray, OrbParams, orb};
pub use matching::MatchParams;
pub use mosaic::{GeoGrid, Mosaic};
pub use thermal::ThermalMapParams;

use msgs::SimTime;
use msgs::geo::{Lla, LocalFrame, haversine_m};
use msgs::sensors::CameraImage;
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// Every parameter of the mapper.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MapParams {
    /// Features.
    pub orb: OrbParams,
    /// Matching and verification.
    pub matching: MatchParams,
    /// Images are paired when their viewpoints are closer than this, m. Unset: the nadir
    /// footprint's shorter side at the lower image's height, times `1 - min_pair_overlap`.
    pub pair_distance_m: Option<f64>,
    /// The overlap a pair is expected to have at least, for the default pairing distance.
    pub min_pair_overlap: f64,
    /// A verified homography may move the image centre this far from the geotags'
    /// prediction, px.
    pub max_geotag_disagreement_px: f64,
    /// The map's pixel size on the ground, m. Unset: the images' own at their median height.
    pub gsd_m: Option<f64>,
    /// The ground plane's WGS84 height, m, when known absolutely (unset: relative to the
    /// take-off point).
    pub plane_alt_m: Option<f64>,
    /// How far the ground lies below the take-off point's estimated height, m.
    pub plane_below_takeoff_m: f64,
    /// The bundle adjustment.
    pub adjust: adjust::AdjustParams,
    /// Maps in flight: a map of the images so far at the end of each leg, so that a rescue
    /// team has the first part while the drone still flies (`false`: only at the end).
    pub in_flight: bool,
    /// A leg ends where the direction of travel between successive images turns by more
    /// than this, deg.
    pub leg_turn_deg: f64,
    /// A leg has at least this many images (the turns between a lawnmower's lines have
    /// fewer, and end no leg).
    pub min_leg_images: usize,
    /// The in-flight maps' longest side, px: coarser than the final map's, to be quick.
    pub in_flight_side_px: usize,
}

impl Default for MapParams {
    fn default() -> MapParams {
        MapParams {
            orb: OrbParams::default(),
            matching: MatchParams::default(),
            pair_distance_m: None,
            min_pair_overlap: 0.3,
            max_geotag_disagreement_px: 40.0,
            gsd_m: None,
            plane_alt_m: None,
            plane_below_takeoff_m: 0.0,
            adjust: adjust::AdjustParams::default(),
            in_flight: true,
            leg_turn_deg: 45.0,
            min_leg_images: 8,
            in_flight_side_px: 1024,
        }
    }
}

impl MapParams {
    /// What is wrong with the parameters, naming the section, if anything.
    pub fn problem(&self) -> Option<String> {
        if let Some(p) = self.orb.problem() {
            return Some(format!("orb: {p}"));
        }
        if let Some(p) = self.matching.problem() {
            return Some(format!("matching: {p}"));
        }
        if let Some(p) = self.adjust.problem() {
            return Some(format!("adjust: {p}"));
        }
        let positive = |v: Option<f64>| v.is_none_or(|v| v > 0.0 && v < 10_000.0);
        if !positive(self.pair_distance_m) || !positive(self.gsd_m) {
            return Some("pair_distance_m and gsd_m must be positive lengths in metres when set".into());
        }
        if !(0.0..1.0).contains(&self.min_pair_overlap) {
            return Some(format!("min_pair_overlap must be in [0, 1) (got {})", self.min_pair_overlap));
        }
        if !(self.max_geotag_disagreement_px > 0.0) {
            return Some("max_geotag_disagreement_px must be positive".into());
        }
        if !(5.0..=175.0).contains(&self.leg_turn_deg) {
            return Some(format!("leg_turn_deg must be 5..=175 deg (got {})", self.leg_turn_deg));
        }
        if !(2..=10_000).contains(&self.min_leg_images) {
            return Some(format!("min_leg_images must be 2..=10000 (got {})", self.min_leg_images));
        }
        if !(64..=8192).contains(&self.in_flight_side_px) {
            return Some(format!("in_flight_side_px must be 64..=8192 px (got {})", self.in_flight_side_px));
        }
        if !(-100.0..=100.0).contains(&self.plane_below_takeoff_m) {
            return Some(format!("plane_below_takeoff_m must be -100..=100 m (got {})", self.plane_below_takeoff_m));
        }
        None
    }
}

/// Why no map could be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MapError {
    /// No image was given.
    #[error("no images to map")]
    NoImages,
    /// No pair of images could be verified.
    #[error(
        "no pair of the {0} images could be matched and verified: nothing can be mapped (over water or another featureless surface mapping is not feasible)"
    )]
    NoMatches(usize),
    /// The images do not meet the ground plane.
    #[error("the images' footprints do not meet the ground plane (is the camera pointing at the sky?)")]
    NoFootprint,
    /// The map would be too large.
    #[error("the map would be {0} x {1} pixels: too large (raise gsd_m)")]
    TooLarge(usize, usize),
}

/// An image the mapper keeps: its geotag, pixels, features.
pub struct Shot {
    /// Exposure time.
    pub time: SimTime,
    /// The geotag.
    pub pose: Pose,
    /// Row-major RGB.
    pub rgb: Vec<u8>,
    /// Its features.
    pub features: Features,
    /// The keypoints undistorted (ideal pinhole pixels through the calibration's `K`).
    pub undistorted: Vec<[f64; 2]>,
    /// The camera's pose in the mapper's frame from the geotag.
    pub camera: CameraPose,
    /// Its viewpoint for the pairing: the geotag's position, moved (for an oblique mount)
    /// to where the mount's axis, levelled on the geotag's heading, meets the plane.
    pub viewpoint: Lla,
}

/// A camera pose in the mapper's local NED frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraPose {
    /// Camera position, m.
    pub position_ned_m: Vector3<f64>,
    /// `camera_from_ned`.
    pub camera_from_ned: Matrix3<f64>,
}

/// A pair of images that was tried.
#[derive(Debug, Clone, PartialEq)]
pub struct Pair {
    /// The earlier image.
    pub a: usize,
    /// The later image.
    pub b: usize,
    /// Haversine distance between the viewpoints, m (Eq. 4.1-4.3).
    pub distance_m: f64,
    /// Mutual ratio-test matches.
    pub putative: usize,
    /// Verified matches `(keypoint in a, keypoint in b)` (empty: not verified).
    pub inliers: Vec<(u32, u32)>,
    /// Why a pair with a homography was refused, if it was.
    pub refused: Option<String>,
}

/// What adding an image did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Added {
    /// Its index.
    pub index: usize,
    /// Its keypoints.
    pub keypoints: usize,
    /// Earlier images in range (pairs tried).
    pub tried: usize,
    /// Pairs verified.
    pub verified: usize,
    /// The image began a new leg after a leg of at least `min_leg_images` images: the
    /// moment for an in-flight map ([`Mapper::build_preview`]).
    pub leg_ended: bool,
}

/// Where the flight's legs end, from the geotags: a leg is flown in one direction, and a
/// turn of more than `turn_deg` between its direction (from its first image to its last)
/// and the step to the next image ends it.
#[derive(Debug, Clone, Default)]
struct Legs {
    first: Option<[f64; 2]>,
    last: Option<[f64; 2]>,
    images: usize,
}

impl Legs {
    /// The next image's position (north, east, m); whether it ended a leg of at least
    /// `min_images` images.
    fn step(&mut self, p: [f64; 2], turn_deg: f64, min_images: usize) -> bool {
        let (Some(first), Some(last)) = (self.first, self.last) else {
            (self.first, self.last, self.images) = (Some(p), Some(p), 1);
            return false;
        };
        let step = [p[0] - last[0], p[1] - last[1]];
        let along = [last[0] - first[0], last[1] - first[1]];
        let (ns, na) = (step[0].hypot(step[1]), along[0].hypot(along[1]));
        // Hovering, or the leg's direction not yet known: the image belongs to the leg.
        if ns < 0.5 || na < 1.0 {
            self.last = Some(p);
            self.images += 1;
            return false;
        }
        let cos = (step[0] * along[0] + step[1] * along[1]) / (ns * na);
        if cos >= turn_deg.to_radians().cos() {
            self.last = Some(p);
            self.images += 1;
            return false;
        }
        let ended = self.images >= min_images;
        (self.first, self.last, self.images) = (Some(last), Some(p), 2);
        ended
    }
}

/// The incremental mapper.
pub struct Mapper {
    /// Its parameters.
    pub params: MapParams,
    camera: Camera,
    plane_alt_m: f64,
    frame: Option<LocalFrame>,
    shots: Vec<Shot>,
    pairs: Vec<Pair>,
    legs: Legs,
}

impl Mapper {
    /// A mapper for `camera`, mapping onto the ground at `plane_alt_m` (WGS84 height, m:
    /// the caller resolves the parameters' plane, [`MapParams::plane_alt_m`] or relative).
    pub fn new(camera: Camera, params: MapParams, plane_alt_m: f64) -> Mapper {
        Mapper { params, camera, plane_alt_m, frame: None, shots: Vec::new(), pairs: Vec::new(), legs: Legs::default() }
    }

    /// The camera.
    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// The ground plane's WGS84 height, m.
    pub fn plane_alt_m(&self) -> f64 {
        self.plane_alt_m
    }

    /// The local NED frame of the mapper (origin: the first image's viewpoint on the plane).
    pub fn frame(&self) -> Option<&LocalFrame> {
        self.frame.as_ref()
    }

    /// The images so far.
    pub fn shots(&self) -> &[Shot] {
        &self.shots
    }

    /// The pairs tried so far.
    pub fn pairs(&self) -> &[Pair] {
        &self.pairs
    }

    /// The camera pose a geotag gives, in `frame`.
    pub fn camera_pose(&self, frame: &LocalFrame, pose: &Pose) -> CameraPose {
        let r_nb = pose.attitude.to_rotation_matrix();
        let body = frame.ned_from_lla(&pose.position);
        CameraPose {
            position_ned_m: body + r_nb * self.camera.lever_arm_m,
            camera_from_ned: (r_nb.matrix() * self.camera.body_from_camera).transpose(),
        }
    }

    /// The mount's optical axis in the body frame.
    fn mount_axis(&self) -> Vector3<f64> {
        self.camera.body_from_camera * Vector3::z()
    }

    /// The footprint's shorter side at a camera height, m: the nadir footprint's, at the
    /// slant range along the mount's axis for an oblique mount.
    fn footprint_short_side_m(&self, camera: &CameraPose) -> f64 {
        let k = &self.camera.pinhole;
        let slant = (-camera.position_ned_m.z).max(0.0) / self.mount_axis().z.max(0.1);
        (slant * f64::from(k.width_px) / k.fx_px).min(slant * f64::from(k.height_px) / k.fy_px)
    }

    /// The pairing's viewpoint of a geotag (see [`Shot::viewpoint`]).
    fn viewpoint(&self, frame: &LocalFrame, pose: &Pose, camera: &CameraPose) -> Lla {
        let axis = self.mount_axis();
        let forward = axis.xy();
        if forward.norm() < 1e-9 || axis.z < 0.1 {
            return pose.position;
        }
        let (_, _, yaw) = pose.attitude.euler_angles();
        let (s, c) = yaw.sin_cos();
        let ahead = (-camera.position_ned_m.z).max(0.0) / axis.z;
        let offset = Vector3::new(c * forward.x - s * forward.y, s * forward.x + c * forward.y, 0.0) * ahead;
        let p = frame.ned_from_lla(&pose.position) + offset;
        frame.lla_from_ned(&p)
    }

    /// Adds an image with its geotag: its features, its pairs with the earlier images in
    /// range, their matches and verification.
    pub fn add(&mut self, image: &CameraImage, pose: Pose) -> Added {
        let gray = Gray::from_rgb8(image.width as usize, image.height as usize, &image.data);
        self.add_with_gray(image, &gray, pose)
    }

    /// [`Mapper::add`] with the features found on `gray` (the same size) rather than on the
    /// image's luma (a thermal frame's own contrast stretch, [`thermal`]).
    pub fn add_with_gray(&mut self, image: &CameraImage, gray: &Gray, pose: Pose) -> Added {
        let frame = *self.frame.get_or_insert_with(|| {
            LocalFrame::new(Lla::from_deg(pose.position.lat_deg(), pose.position.lon_deg(), self.plane_alt_m))
        });
        let features = orb(gray, &self.params.orb);
        let cam = &self.camera;
        let undistorted = features
            .keypoints
            .iter()
            .map(|k| {
                let r = cam.distortion.ray(&cam.pinhole, [f64::from(k.x), f64::from(k.y)]);
                [cam.pinhole.fx_px * r.x + cam.pinhole.cx_px, cam.pinhole.fy_px * r.y + cam.pinhole.cy_px]
            })
            .collect();
        let camera = self.camera_pose(&frame, &pose);
        let viewpoint = self.viewpoint(&frame, &pose, &camera);
        let shot = Shot { time: image.time, pose, rgb: image.data.clone(), features, undistorted, camera, viewpoint };
        let index = self.shots.len();
        let (mut tried, mut verified) = (0, 0);
        for a in 0..index {
            let distance_m = haversine_m(&self.shots[a].viewpoint, &shot.viewpoint);
            let limit = self.params.pair_distance_m.unwrap_or_else(|| {
                let side = self.footprint_short_side_m(&self.shots[a].camera).min(self.footprint_short_side_m(&camera));
                side * (1.0 - self.params.min_pair_overlap)
            });
            if distance_m > limit {
                continue;
            }
            tried += 1;
            let pair = self.verify(a, &shot, index, distance_m);
            verified += usize::from(!pair.inliers.is_empty());
            self.pairs.push(pair);
        }
        let keypoints = shot.features.keypoints.len();
        let p = shot.camera.position_ned_m;
        let leg_ended = self.legs.step([p.x, p.y], self.params.leg_turn_deg, self.params.min_leg_images);
        self.shots.push(shot);
        Added { index, keypoints, tried, verified, leg_ended }
    }

    /// Matches image `a` with the new `shot` (index `b`) and verifies the matches.
    fn verify(&self, a: usize, shot: &Shot, b: usize, distance_m: f64) -> Pair {
        let sa = &self.shots[a];
        let putative =
            matching::match_descriptors(&sa.features.descriptors, &shot.features.descriptors, &self.params.matching);
        let corr: Vec<_> = putative.iter().map(|&(i, j)| (sa.undistorted[i], shot.undistorted[j])).collect();
        let mut pair = Pair { a, b, distance_m, putative: putative.len(), inliers: Vec::new(), refused: None };
        let seed = (a as u64) << 32 | b as u64;
        let Some(v) = matching::ransac_homography(&corr, &self.params.matching, seed) else { return pair };
        // The geotags' prediction of where a's centre lands in b, through the ground plane.
        let k = &self.camera.pinhole;
        let centre = [k.cx_px, k.cy_px];
        let predicted = ground_transfer(k, &sa.camera, &shot.camera, centre);
        let verified = matching::apply(&v.h, centre);
        match (predicted, verified) {
            (Some(p), Some(q)) if (p[0] - q[0]).hypot(p[1] - q[1]) <= self.params.max_geotag_disagreement_px => {
                pair.inliers = v.inliers.iter().map(|&m| (putative[m].0 as u32, putative[m].1 as u32)).collect();
            }
            (Some(p), Some(q)) => {
                pair.refused = Some(format!(
                    "the homography moves the centre {:.0} px from the geotags' prediction",
                    (p[0] - q[0]).hypot(p[1] - q[1])
                ));
            }
            _ => pair.refused = Some("the geotags put the image centre off the other image's ground".into()),
        }
        pair
    }
}

/// The geotag of an exposure at `t` from a pose history in time order: the poses around
/// `t` interpolated (position linearly, attitude by slerp, the covariance of the nearer);
/// `None` when no pose lies within 0.1 s of `t`.
pub fn geotag(poses: &[Pose], t: SimTime) -> Option<Pose> {
    let i = poses.partition_point(|p| p.time <= t);
    let a = poses.get(i.checked_sub(1)?)?;
    let b = poses.get(i).unwrap_or(a);
    let gap = |p: &Pose| p.time.0.abs_diff(t.0);
    if gap(a).min(gap(b)) > 100_000_000 {
        return None;
    }
    let span = b.time.0.saturating_sub(a.time.0);
    let f = if span == 0 { 0.0 } else { (t.0 - a.time.0) as f64 / span as f64 };
    let lerp = |x: f64, y: f64| x + f * (y - x);
    let mut pose = if f < 0.5 { a.clone() } else { b.clone() };
    pose.time = t;
    pose.position = Lla::from_deg(
        lerp(a.position.lat_deg(), b.position.lat_deg()),
        lerp(a.position.lon_deg(), b.position.lon_deg()),
        lerp(a.position.alt_m, b.position.alt_m),
    );
    pose.attitude = a.attitude.slerp(&b.attitude, f);
    Some(pose)
}

/// Where ideal pixel `px` of camera `a` lands in camera `b` through the plane `z = 0`
/// (local NED), `None` when the ray misses it or lands behind `b`.
pub fn ground_transfer(k: &msgs::camera::Pinhole, a: &CameraPose, b: &CameraPose, px: [f64; 2]) -> Option<[f64; 2]> {
    let dir = a.camera_from_ned.transpose() * k.ray(px);
    let t = -a.position_ned_m.z / dir.z;
    if !(dir.z > 1e-6 && t > 0.0) {
        return None;
    }
    let g = a.position_ned_m + t * dir;
    k.project(&(b.camera_from_ned * (g - b.position_ned_m)), 0.1)
}

/// What a map's making did, for the run's summary.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MapReport {
    /// Images given.
    pub images: usize,
    /// Images in the map (in at least one verified pair).
    pub mapped: usize,
    /// Images left out, with their exposure times, s (no verified pair: a featureless
    /// surface such as water, or too little overlap).
    pub unmatched_times_s: Vec<f64>,
    /// Pairs pre-selected and tried.
    pub pairs_tried: usize,
    /// Pairs verified.
    pub pairs_verified: usize,
    /// Pairs with a homography the geotags refused.
    pub pairs_refused: usize,
    /// Median verified matches per verified pair.
    pub median_inliers: usize,
    /// Tracks (points seen by two or more images).
    pub tracks: usize,
    /// The adjustment, when it ran.
    pub adjust: Option<adjust::Report>,
    /// Eq. 4.5 between the adjusted and the geotagged camera centres (north, east; RANSAC,
    /// 2 m threshold): a check that the reconstruction kept to its geotags, not applied
    /// ([`georef`]).
    pub georef: Option<georef::Eq45>,
    /// The ground plane the images were projected onto, WGS84 height, m: the adjusted
    /// points' median height (the thesis's flat ground through the corrected points) when
    /// the adjustment ran with at least 100 points, else the take-off plane.
    pub plane_alt_m: f64,
    /// The take-off plane (relative altitude), WGS84 height, m.
    pub takeoff_plane_alt_m: f64,
    /// The adjusted points' median height above the take-off plane, m.
    pub points_median_height_m: Option<f64>,
    /// What the control points did, when some were given.
    pub control: Option<ControlReport>,
    /// The map's pixel size, m.
    pub gsd_m: f64,
    /// Map columns.
    pub width: usize,
    /// Map rows.
    pub height: usize,
    /// Fraction of the map's rectangle that images cover.
    pub coverage: f64,
}

/// The map and how it was made.
#[derive(Debug, Clone, PartialEq)]
pub struct Map {
    /// The north-aligned mosaic on its WGS84 grid.
    pub mosaic: Mosaic,
    /// The report.
    pub report: MapReport,
    /// Each mapped image's index and its camera pose as the map used it (adjusted).
    pub cameras: Vec<(usize, CameraPose)>,
    /// The local frame of the poses.
    pub frame: LocalFrame,
    /// The ground plane's down coordinate in `frame`, m.
    pub plane_down_m: f64,
    /// The control points' Eq. 4.5 from the plane's north-east in `frame` (where the
    /// cameras put a ground point) to the map's (where the map shows it), when applied.
    pub to_world: Option<georef::Affine>,
}

impl Map {
    /// Where the map shows the plane's point `p` (north, east in `frame`).
    pub fn shown(&self, p: [f64; 2]) -> [f64; 2] {
        self.to_world.as_ref().map_or(p, |f| f.apply(p))
    }

    /// A point (a camera's centre) moved as the map moved the plane's points, local NED.
    pub fn placed(&self, p: &Vector3<f64>) -> Vector3<f64> {
        let [n, e] = self.shown([p.x, p.y]);
        Vector3::new(n, e, p.z)
    }

    /// The plane's point (north, east in `frame`) that the map shows at `p`.
    pub fn plane_point(&self, p: [f64; 2]) -> [f64; 2] {
        self.to_world.as_ref().and_then(georef::Affine::inverse).map_or(p, |f| f.apply(p))
    }
}

/// A ground control point (thesis 4.5's control points): a point on the ground whose
/// position was surveyed (an RTK rover's, a painted target's), and where an operator marked
/// it in the images.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ControlPoint {
    /// Its name.
    pub name: String,
    /// Its surveyed position.
    pub position: Lla,
    /// Its marks: an image's exposure time and the pixel there (as the image has it, through
    /// the lens).
    pub marks: Vec<(SimTime, [f64; 2])>,
}

/// What the control points did to a map ([`Mapper::build_with_control`]).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ControlReport {
    /// Control points given.
    pub given: usize,
    /// Of them, marked in a mapped image (so located on the map).
    pub located: usize,
    /// `"affine"`: Eq. 4.5 by the thesis's RANSAC (three or more located, not collinear);
    /// `"shift"`: the mean offset (one or two, or no three in agreement); `"none"`.
    pub model: &'static str,
    /// Eq. 4.5's parameters, with `"affine"`.
    pub eq45: Option<georef::Eq45>,
    /// Each located point: its name, and its distance from its surveyed position on the map
    /// before and after, m.
    pub points: Vec<(String, f64, f64)>,
}

/// Control points within this of the fitted Eq. 4.5 agree with it, m.
const CONTROL_AGREEMENT_M: f64 = 1.0;

/// Largest map, pixels.
const MAX_MAP_PIXELS: usize = 64_000_000;

/// Tracks from the verified pairs: each a list of `(image, keypoint)`, seen by at least two
/// images and by each image once, the ones seen most first.
fn tracks(shots: &[Shot], pairs: &[Pair]) -> Vec<Vec<(usize, u32)>> {
    let offsets: Vec<usize> = shots
        .iter()
        .scan(0, |acc, s| {
            let o = *acc;
            *acc += s.features.keypoints.len();
            Some(o)
        })
        .collect();
    let total = shots.iter().map(|s| s.features.keypoints.len()).sum();
    let mut parent: Vec<usize> = (0..total).collect();
    let mut linked = vec![false; total];
    fn root(parent: &mut [usize], mut x: usize) -> usize {
        while parent[x] != x {
            parent[x] = parent[parent[x]];
            x = parent[x];
        }
        x
    }
    for p in pairs {
        for &(i, j) in &p.inliers {
            let (na, nb) = (offsets[p.a] + i as usize, offsets[p.b] + j as usize);
            linked[na] = true;
            linked[nb] = true;
            let (a, b) = (root(&mut parent, na), root(&mut parent, nb));
            if a != b {
                parent[a.max(b)] = a.min(b);
            }
        }
    }
    let mut nodes: Vec<(usize, usize, u32)> = Vec::new();
    for (img, o) in offsets.iter().enumerate() {
        for k in 0..shots[img].features.keypoints.len() {
            if linked[o + k] {
                nodes.push((root(&mut parent, o + k), img, k as u32));
            }
        }
    }
    nodes.sort_unstable();
    let mut out: Vec<Vec<(usize, u32)>> = nodes
        .chunk_by(|a, b| a.0 == b.0)
        .map(|g| g.iter().map(|&(_, img, k)| (img, k)).collect::<Vec<_>>())
        .filter(|t| t.len() >= 2 && t.windows(2).all(|w| w[0].0 != w[1].0))
        .collect();
    out.sort_by(|a, b| b.len().cmp(&a.len()).then(a[0].cmp(&b[0])));
    out
}

impl Mapper {
    /// The adjustment's problem over the mapped images (`used`, in order) and `tracks`.
    fn problem(&self, used: &[usize], tracks: &[Vec<(usize, u32)>]) -> adjust::Problem {
        let p = &self.params.adjust;
        let column = |i: usize| used.binary_search(&i).ok();
        let priors = used
            .iter()
            .map(|&i| {
                let s = &self.shots[i];
                let sp =
                    Vector3::from_fn(|a, _| s.pose.cov_pos_ned_m2[(a, a)].max(0.0).sqrt().max(p.min_position_sigma_m));
                let min_att = p.min_attitude_sigma_deg.to_radians();
                let sa = s.pose.sigma_att_rad.map(|v| v.max(min_att));
                adjust::Prior { pose: s.camera, sigma_position_m: sp, sigma_attitude_rad: sa }
            })
            .collect::<Vec<_>>();
        let (mut points, mut observations) = (Vec::new(), Vec::new());
        for t in tracks.iter().take(p.max_points) {
            // Start on the plane: the mean of the views' ground points.
            let grounds: Vec<Vector3<f64>> = t
                .iter()
                .filter_map(|&(img, k)| {
                    let c = &self.shots[img].camera;
                    let dir = c.camera_from_ned.transpose()
                        * self.camera.pinhole.ray(self.shots[img].undistorted[k as usize]);
                    let s = -c.position_ned_m.z / dir.z;
                    (dir.z > 1e-6 && s > 0.0).then(|| c.position_ned_m + s * dir)
                })
                .collect();
            if grounds.len() != t.len() {
                continue;
            }
            let j = points.len();
            points.push(grounds.iter().sum::<Vector3<f64>>() / grounds.len() as f64);
            for &(img, k) in t {
                let Some(camera) = column(img) else { continue };
                observations.push(adjust::Observation {
                    camera,
                    point: j,
                    px: self.shots[img].undistorted[k as usize],
                });
            }
        }
        adjust::Problem {
            pinhole: self.camera.pinhole,
            cameras: priors.iter().map(|p| p.pose).collect(),
            priors,
            points,
            observations,
        }
    }

    /// The images in at least one verified pair, in order.
    fn used(&self) -> Vec<usize> {
        let mut used: Vec<usize> =
            self.pairs.iter().filter(|p| !p.inliers.is_empty()).flat_map(|p| [p.a, p.b]).collect();
        used.sort_unstable();
        used.dedup();
        used
    }

    /// The bundle adjustment's problem over the images so far (as [`Mapper::build`] sets it
    /// up; for timing it alone), `None` before any pair is verified.
    pub fn adjustment_problem(&self) -> Option<adjust::Problem> {
        let used = self.used();
        (!used.is_empty()).then(|| self.problem(&used, &tracks(&self.shots, &self.pairs)))
    }

    /// Makes the map of the images so far: the adjustment, the mosaic, the report.
    pub fn build(&self) -> Result<Map, MapError> {
        self.build_at(None, &[])
    }

    /// Makes the map as [`Mapper::build`], tied to the world by ground control points
    /// (thesis 4.5): where the adjusted cameras put each point's marks on the plane (their
    /// mean), Eq. 4.5 from there to the surveyed positions (a shift with fewer than three),
    /// and the mosaic drawn through it. The geotags alone place a map as well as the
    /// receiver knew where it was (a standalone receiver's bias of metres moves the whole
    /// map); the control points place it as well as they were surveyed and marked.
    pub fn build_with_control(&self, control: &[ControlPoint]) -> Result<Map, MapError> {
        self.build_at(None, control)
    }

    /// Makes an in-flight map of the images so far: as [`Mapper::build`], with the pixel
    /// size raised where needed for the map's longest side to be at most `max_side_px`.
    pub fn build_preview(&self, max_side_px: usize) -> Result<Map, MapError> {
        self.build_at(Some(max_side_px.max(1)), &[])
    }

    /// Where the map on the plane `plane_down_m` of `frame` with `cameras` shows each control
    /// point, and the Eq. 4.5 that moves them onto their surveyed positions; `None` without
    /// control points.
    fn control(
        &self,
        frame: &LocalFrame,
        cameras: &[(usize, CameraPose)],
        plane_down_m: f64,
        control: &[ControlPoint],
    ) -> Option<(Option<georef::Affine>, ControlReport)> {
        if control.is_empty() {
            return None;
        }
        let k = &self.camera.pinhole;
        let (mut names, mut src, mut dst) = (Vec::new(), Vec::new(), Vec::new());
        for p in control {
            let grounds: Vec<[f64; 2]> = p
                .marks
                .iter()
                .filter_map(|(t, px)| {
                    let i = self.shots.binary_search_by_key(t, |s| s.time).ok()?;
                    let c = &cameras[cameras.binary_search_by_key(&i, |c| c.0).ok()?].1;
                    let dir = c.camera_from_ned.transpose() * self.camera.distortion.ray(k, *px);
                    let s = (plane_down_m - c.position_ned_m.z) / dir.z;
                    (dir.z > 1e-6 && s > 0.0).then(|| [c.position_ned_m.x + s * dir.x, c.position_ned_m.y + s * dir.y])
                })
                .collect();
            if grounds.is_empty() {
                continue;
            }
            let n = grounds.len() as f64;
            src.push([grounds.iter().map(|g| g[0]).sum::<f64>() / n, grounds.iter().map(|g| g[1]).sum::<f64>() / n]);
            let q = frame.ned_from_lla(&p.position);
            dst.push([q.x, q.y]);
            names.push(p.name.clone());
        }
        let fitted = if src.len() >= 3 { georef::ransac(&src, &dst, CONTROL_AGREEMENT_M, 200, 0x4_5C) } else { None };
        let (to_world, model, eq45) = match fitted {
            Some((f, e)) => (Some(f), "affine", Some(e)),
            None if !src.is_empty() => {
                let n = src.len() as f64;
                let mean = |c: usize| src.iter().zip(&dst).map(|(s, d)| d[c] - s[c]).sum::<f64>() / n;
                (Some(georef::Affine::shift([mean(0), mean(1)])), "shift", None)
            }
            None => (None, "none", None),
        };
        let miss = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
        let points = (0..src.len())
            .map(|i| {
                let after = to_world.as_ref().map_or(src[i], |f| f.apply(src[i]));
                (names[i].clone(), miss(src[i], dst[i]), miss(after, dst[i]))
            })
            .collect();
        Some((to_world, ControlReport { given: control.len(), located: src.len(), model, eq45, points }))
    }

    /// The map, its longest side at most `max_side_px` when given, through the control
    /// points when given.
    fn build_at(&self, max_side_px: Option<usize>, control: &[ControlPoint]) -> Result<Map, MapError> {
        let frame = *self.frame.as_ref().ok_or(MapError::NoImages)?;
        let verified: Vec<&Pair> = self.pairs.iter().filter(|p| !p.inliers.is_empty()).collect();
        let used = self.used();
        if used.is_empty() {
            return Err(MapError::NoMatches(self.shots.len()));
        }
        let tracks = tracks(&self.shots, &self.pairs);
        let mut problem = self.problem(&used, &tracks);
        let adjusted = self.params.adjust.enabled.then(|| adjust::adjust(&mut problem, &self.params.adjust));
        let mut heights: Vec<f64> = problem.points.iter().map(|x| -x.z).collect();
        heights.sort_by(f64::total_cmp);
        let median_height = heights.get(heights.len() / 2).copied();
        let plane_down_m = match median_height {
            Some(h) if adjusted.is_some() && heights.len() >= 100 => -h,
            _ => 0.0,
        };
        let cameras: Vec<(usize, CameraPose)> = used.iter().copied().zip(problem.cameras.iter().copied()).collect();
        let views: Vec<mosaic::View<'_>> = cameras
            .iter()
            .map(|(i, c)| mosaic::View {
                rgb: &self.shots[*i].rgb,
                position_ned_m: c.position_ned_m,
                camera_from_ned: c.camera_from_ned,
            })
            .collect();
        let (to_world, control) = self.control(&frame, &cameras, plane_down_m, control).unzip();
        let to_world = to_world.flatten();
        let footprints: Vec<Vec<[f64; 2]>> = views
            .iter()
            .filter_map(|v| mosaic::footprint(&self.camera, v, plane_down_m))
            .map(|fp| fp.into_iter().map(|p| to_world.as_ref().map_or(p, |f| f.apply(p))).collect())
            .collect();
        let mut agl: Vec<f64> = cameras.iter().map(|(_, c)| plane_down_m - c.position_ned_m.z).collect();
        agl.sort_by(f64::total_cmp);
        let mut gsd_m = self.params.gsd_m.unwrap_or(agl[agl.len() / 2].max(1.0) / self.camera.pinhole.fx_px);
        let mut grid = mosaic::grid_around(&frame, &footprints, gsd_m).ok_or(MapError::NoFootprint)?;
        if let Some(side) = max_side_px.filter(|&s| grid.width.max(grid.height) > s) {
            gsd_m *= grid.width.max(grid.height) as f64 / side as f64;
            grid = mosaic::grid_around(&frame, &footprints, gsd_m).ok_or(MapError::NoFootprint)?;
        }
        if grid.width.saturating_mul(grid.height) > MAX_MAP_PIXELS {
            return Err(MapError::TooLarge(grid.width, grid.height));
        }
        let mosaic = mosaic::blend(&self.camera, &frame, &views, plane_down_m, grid, to_world.as_ref());
        let (adjusted_ne, tagged_ne): (Vec<[f64; 2]>, Vec<[f64; 2]>) = cameras
            .iter()
            .map(|(i, c)| {
                let t = self.shots[*i].camera.position_ned_m;
                ([c.position_ned_m.x, c.position_ned_m.y], [t.x, t.y])
            })
            .unzip();
        let georef = georef::ransac(&adjusted_ne, &tagged_ne, 2.0, 200, 0x4_5).map(|(_, e)| e);
        let mut inliers: Vec<usize> = verified.iter().map(|p| p.inliers.len()).collect();
        inliers.sort_unstable();
        let report = MapReport {
            images: self.shots.len(),
            mapped: used.len(),
            unmatched_times_s: (0..self.shots.len())
                .filter(|i| used.binary_search(i).is_err())
                .map(|i| self.shots[i].time.as_secs_f64())
                .collect(),
            pairs_tried: self.pairs.len(),
            pairs_verified: verified.len(),
            pairs_refused: self.pairs.iter().filter(|p| p.refused.is_some()).count(),
            median_inliers: inliers[inliers.len() / 2],
            tracks: tracks.len(),
            adjust: adjusted,
            georef,
            plane_alt_m: self.plane_alt_m - plane_down_m,
            takeoff_plane_alt_m: self.plane_alt_m,
            points_median_height_m: median_height,
            control,
            gsd_m,
            width: grid.width,
            height: grid.height,
            coverage: mosaic.coverage(),
        };
        Ok(Map { mosaic, report, cameras, frame, plane_down_m, to_world })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use msgs::camera::{Distortion, Pinhole};
    use nalgebra::UnitQuaternion;

    /// A world-fixed texture: discs of 0.3-0.7 m on a jittered 1.5 m grid over a smooth
    /// gradient, grey levels 30-230.
    fn ground(n: f64, e: f64) -> u8 {
        let hash = |i: i64, j: i64, k: u64| {
            let mut h =
                (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (j as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F) ^ k;
            h ^= h >> 29;
            h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
            (h >> 11) as f64 / (1u64 << 53) as f64
        };
        let (ci, cj) = ((n / 1.5).floor() as i64, (e / 1.5).floor() as i64);
        let mut v = 110.0 + 20.0 * (n / 17.0).sin() + 20.0 * (e / 23.0).cos();
        for i in ci - 1..=ci + 1 {
            for j in cj - 1..=cj + 1 {
                let (cn, ce) = ((i as f64 + hash(i, j, 1)) * 1.5, (j as f64 + hash(i, j, 2)) * 1.5);
                if (n - cn).hypot(e - ce) < 0.3 + 0.4 * hash(i, j, 3) {
                    v = 30.0 + 200.0 * hash(i, j, 4);
                }
            }
        }
        v as u8
    }

    fn camera() -> Camera {
        Camera {
            pinhole: Pinhole { fx_px: 300.0, fy_px: 300.0, cx_px: 160.0, cy_px: 120.0, width_px: 320, height_px: 240 },
            distortion: Distortion([-0.05, 0.01, 0.0, 0.0, 0.0]),
            lever_arm_m: Vector3::zeros(),
            body_from_camera: msgs::camera::body_from_camera(90.0),
        }
    }

    /// The image a camera at `pose` (true) sees, grey in RGB.
    fn render(cam: &Camera, pose: &CameraPose, time: SimTime) -> CameraImage {
        let k = &cam.pinhole;
        let mut data = Vec::with_capacity((k.width_px * k.height_px * 3) as usize);
        for v in 0..k.height_px {
            for u in 0..k.width_px {
                let dir = pose.camera_from_ned.transpose() * cam.distortion.ray(k, [f64::from(u), f64::from(v)]);
                let g = pose.position_ned_m + dir * (-pose.position_ned_m.z / dir.z);
                let value = ground(g.x, g.y);
                data.extend([value; 3]);
            }
        }
        CameraImage { time, width: k.width_px, height: k.height_px, encoding: "rgb8".into(), data }
    }

    /// Mean absolute difference between a map's covered pixels and the ground at their
    /// points, grey levels, and how many pixels were compared.
    fn map_error(map: &Map, frame: &LocalFrame) -> (f64, u32) {
        let g = map.mosaic.grid;
        let [m_lat, m_lon] = mosaic::metres_per_deg(frame.origin().lat_deg());
        let (mut diff, mut n) = (0.0, 0);
        for row in (0..g.height).step_by(3) {
            for col in (0..g.width).step_by(3) {
                let px = &map.mosaic.rgba[(row * g.width + col) * 4..][..4];
                if px[3] == 0 {
                    continue;
                }
                let [lat, lon] = g.lat_lon([col as f64 + 0.5, row as f64 + 0.5]);
                let (north, east) =
                    ((lat - frame.origin().lat_deg()) * m_lat, (lon - frame.origin().lon_deg()) * m_lon);
                diff += (f64::from(px[0]) - f64::from(ground(north, east))).abs();
                n += 1;
            }
        }
        (diff / f64::from(n.max(1)), n)
    }

    /// Two lines of 7 images at 40 m, north along east 0 then south along east 18 (the image
    /// turned by 180 degrees), geotagged up to a metre and half a degree off (errors of zero
    /// mean over the block: the block's gauge is the geotags' average), into `mapper`; the
    /// true camera poses.
    fn fly_two_lines(mapper: &mut Mapper, frame: &LocalFrame) -> Vec<CameraPose> {
        fly_two_lines_tagged(mapper, frame, 1.0)
    }

    /// [`fly_two_lines`] with geotag position errors of up to `tag_error_m` a coordinate.
    fn fly_two_lines_tagged(mapper: &mut Mapper, frame: &LocalFrame, tag_error_m: f64) -> Vec<CameraPose> {
        let cam = *mapper.camera();
        let mut s = 5u64;
        let mut noise = move || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let mut errors: Vec<(Vector3<f64>, Vector3<f64>)> = (0..14)
            .map(|_| {
                let position = 2.0 * tag_error_m * Vector3::new(noise(), noise(), noise());
                (position, 0.02 * Vector3::new(noise(), noise(), noise()))
            })
            .collect();
        let mean =
            errors.iter().fold((Vector3::zeros(), Vector3::zeros()), |a, e| (a.0 + e.0 / 14.0, a.1 + e.1 / 14.0));
        for e in errors.iter_mut() {
            *e = (e.0 - mean.0, e.1 - mean.1);
        }
        let mut truth = Vec::new();
        for (i, (dp, da)) in errors.iter().enumerate() {
            let (n, e, yaw) =
                if i < 7 { (8.0 * i as f64, 0.0, 0.0) } else { (8.0 * (13 - i) as f64, 18.0, std::f64::consts::PI) };
            let attitude = UnitQuaternion::from_euler_angles(0.01 * noise(), 0.01 * noise(), yaw);
            let body = Vector3::new(n, e, -40.0);
            let true_pose = Pose {
                time: SimTime::from_secs_f64(i as f64),
                position: frame.lla_from_ned(&body),
                attitude,
                cov_pos_ned_m2: Matrix3::identity() * 0.33,
                sigma_att_rad: Vector3::repeat(0.006),
            };
            let camera_true = mapper.camera_pose(frame, &true_pose);
            let image = render(&cam, &camera_true, true_pose.time);
            let mut tag = true_pose.clone();
            tag.position = frame.lla_from_ned(&(body + dp));
            tag.attitude = UnitQuaternion::from_scaled_axis(*da) * attitude;
            mapper.add(&image, tag);
            truth.push(camera_true);
        }
        truth
    }

    #[test]
    fn two_lines_flown_both_ways_map_onto_the_ground_they_saw() {
        let frame = LocalFrame::new(Lla::from_deg(50.0, 5.0, 200.0));
        let mut mapper = Mapper::new(camera(), MapParams::default(), 200.0);
        let truth = fly_two_lines(&mut mapper, &frame);
        let map = mapper.build().expect("a map");
        let r = &map.report;
        assert_eq!(r.mapped, 14, "{r:?}");
        // Pairs across the lines (the half turn) are verified, not only along them.
        let across = mapper.pairs().iter().filter(|p| (p.a < 7) != (p.b < 7) && !p.inliers.is_empty()).count();
        assert!(across >= 6, "{across} pairs across the lines: {r:?}");
        let a = r.adjust.expect("adjusted");
        assert!(a.rmse_before_px > 3.0 && a.rmse_after_px < 0.6, "{a:?}");
        // The adjusted cameras' heights above the ground are closer to the truth than the
        // geotags' (a horizontal offset trades against a tilt over flat ground: those two
        // stay as the priors weigh them; the ground points they give do not, below).
        let rms = |d: &mut dyn Iterator<Item = f64>| {
            let d: Vec<_> = d.collect();
            (d.iter().map(|x| x * x).sum::<f64>() / d.len() as f64).sqrt()
        };
        let tags =
            rms(&mut mapper.shots().iter().zip(&truth).map(|(s, t)| s.camera.position_ned_m.z - t.position_ned_m.z));
        let heights = rms(&mut map
            .cameras
            .iter()
            .map(|(i, c)| c.position_ned_m.z - map.plane_down_m - truth[*i].position_ned_m.z));
        assert!(heights < 0.5 * tags, "camera height error {heights:.3} m adjusted, {tags:.3} m geotags");
        // The ground plane through the points is the true one (within the block scale the
        // geotags fix: 1 % at most).
        assert!(r.points_median_height_m.is_some_and(|h| h.abs() < 0.4), "{r:?}");
        // The mosaic shows the ground, and better than one of the geotags alone.
        let (err, n) = map_error(&map, &frame);
        let mut unadjusted = Mapper::new(
            camera(),
            MapParams { adjust: adjust::AdjustParams { enabled: false, ..Default::default() }, ..Default::default() },
            200.0,
        );
        fly_two_lines(&mut unadjusted, &frame);
        let (err_tags, _) = map_error(&unadjusted.build().expect("a map"), &frame);
        // (Measured: 7.9 and 22.1; resampling the sharp discs leaves a few levels even at
        // the true poses.)
        assert!(
            n > 10_000 && err < 10.0 && err < 0.5 * err_tags,
            "mean |map - ground| {err:.1} (geotags alone {err_tags:.1}) grey levels over {n} pixels; {r:?}"
        );
        assert!(r.coverage > 0.6, "{r:?}");
    }

    #[test]
    fn oblique_images_map_onto_the_ground_they_saw() {
        // The same two lines with the camera tilted 40 degrees forward of nadir (50 below
        // the horizon), geotags within 0.2 m (an oblique map's far field magnifies the
        // block's scale error, which the geotags alone fix): each line looks ahead, so the
        // two see the ground 67 m apart along it.
        let frame = LocalFrame::new(Lla::from_deg(50.0, 5.0, 200.0));
        let oblique = Camera { body_from_camera: msgs::camera::body_from_camera(50.0), ..camera() };
        let mut mapper = Mapper::new(oblique, MapParams::default(), 200.0);
        let truth = fly_two_lines_tagged(&mut mapper, &frame, 0.2);
        // The viewpoints are the axes' ground points, 40 / tan(50 deg) = 33.6 m ahead.
        let ahead = |i: usize| {
            let s = &mapper.shots()[i];
            let d = frame.ned_from_lla(&s.viewpoint) - frame.ned_from_lla(&s.pose.position);
            d.x
        };
        assert!((ahead(0) - 33.6).abs() < 1.5 && (ahead(10) + 33.6).abs() < 1.5, "{} {}", ahead(0), ahead(10));
        let map = mapper.build().expect("a map");
        let r = &map.report;
        assert_eq!(r.mapped, 14, "{r:?}");
        let a = r.adjust.expect("adjusted");
        assert!(a.rmse_after_px < 0.6, "{a:?}");
        let (err, n) = map_error(&map, &frame);
        let mut unadjusted = Mapper::new(
            oblique,
            MapParams { adjust: adjust::AdjustParams { enabled: false, ..Default::default() }, ..Default::default() },
            200.0,
        );
        fly_two_lines_tagged(&mut unadjusted, &frame, 0.2);
        let (err_tags, _) = map_error(&unadjusted.build().expect("a map"), &frame);
        // The far part of an oblique image resamples the sharp discs coarsely: the mosaic
        // from the true poses on the same grid is the floor. (Measured: 12.4 adjusted, 6.0
        // true poses, 22.0 geotags; what is left is the block's scale, which only the
        // geotags fix: the points' plane lies 8 cm high, 15 cm on the ground 1.9 heights
        // ahead.)
        let views: Vec<mosaic::View<'_>> = map
            .cameras
            .iter()
            .map(|(i, _)| mosaic::View {
                rgb: &mapper.shots()[*i].rgb,
                position_ned_m: truth[*i].position_ned_m,
                camera_from_ned: truth[*i].camera_from_ned,
            })
            .collect();
        let floor = Map { mosaic: mosaic::blend(&oblique, &frame, &views, 0.0, map.mosaic.grid, None), ..map.clone() };
        let (err_true, _) = map_error(&floor, &frame);
        println!(
            "oblique: mean |map - ground| {err:.1}, true poses {err_true:.1}, geotags {err_tags:.1} over {n} px; {r:?}"
        );
        assert!(
            n > 10_000 && err - err_true < 0.5 * (err_tags - err_true),
            "{err:.1} (true poses {err_true:.1}, geotags {err_tags:.1}) over {n}; {r:?}"
        );
    }

    #[test]
    fn legs_end_at_the_turns_after_long_lines_not_in_the_short_crossings() {
        // A lawnmower: three 100 m lines north-south, 10 m apart in images, joined by 20 m
        // crossings (two images), with a hover at the start of the second line.
        let mut path = Vec::new();
        for line in 0..3 {
            let e = 20.0 * f64::from(line);
            let north: Vec<f64> = (0..=10).map(|i| 10.0 * f64::from(i)).collect();
            let north = if line % 2 == 0 { north } else { north.into_iter().rev().collect() };
            if line == 1 {
                path.extend([[100.0, e], [100.0, e + 0.2]]);
            }
            path.extend(north.iter().map(|&n| [n, e]));
            if line < 2 {
                path.push([if line % 2 == 0 { 100.0 } else { 0.0 }, e + 10.0]);
            }
        }
        let mut legs = Legs::default();
        let ended: Vec<usize> =
            path.iter().enumerate().filter(|(_, p)| legs.step(**p, 45.0, 8)).map(|(i, _)| i).collect();
        // The first line's end is seen at the crossing's image (index 11); the second's at
        // the image after it (11 + 1 + 2 + 11 = 25).
        assert_eq!(ended, vec![11, 25], "{path:?}");
    }

    #[test]
    fn images_that_match_nothing_are_left_out_and_none_is_an_error() {
        let cam = camera();
        let mut mapper = Mapper::new(cam, MapParams::default(), 0.0);
        let flat = CameraImage {
            time: SimTime::ZERO,
            width: 320,
            height: 240,
            encoding: "rgb8".into(),
            data: vec![90; 320 * 240 * 3],
        };
        for i in 0..3 {
            let pose = Pose {
                time: SimTime::from_secs_f64(f64::from(i)),
                position: Lla::from_deg(50.0, 5.0 + 1e-5 * f64::from(i), 40.0),
                attitude: UnitQuaternion::identity(),
                cov_pos_ned_m2: Matrix3::identity(),
                sigma_att_rad: Vector3::repeat(0.01),
            };
            let added = mapper.add(&flat, pose);
            assert_eq!((added.keypoints, added.verified), (0, 0));
        }
        assert_eq!(mapper.pairs().len(), 3, "all three are within pairing distance");
        assert_eq!(mapper.build().err(), Some(MapError::NoMatches(3)));
    }
}
