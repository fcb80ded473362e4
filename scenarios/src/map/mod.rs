//! `sartwin map RUN.mcap`: the copilot's aerial mapping ([`copilot::mapping`], thesis
//! chapter 4) on a recording's mapping images, and the map's files.
//!
//! **Geotags.** Each image (`/mapping/image`) is geotagged with the copilot's navigation
//! estimate (`/copilot/nav`) at its exposure time, interpolated between the two estimates
//! around it (position linearly, attitude by slerp, the covariance of the nearer): what the
//! onboard computer does with its own estimate (thesis 4.1). A recording without the
//! copilot's estimate (no `[copilot.nav]`) cannot be mapped.
//!
//! **Ground.** Unless the parameters give an absolute plane: the take-off point's height as
//! the estimate had it before take-off (the median of the estimates over the 2 s before the
//! estimate first climbs at 0.5 m/s), less `plane_below_takeoff_m`.
//!
//! **Camera.** The copilot's calibration file of the mapping camera
//! (`assets/calibration/mapping_camera.toml`: `K`, the lens, the mount).
//!
//! **Outputs** in the output folder: `map.png` (north-aligned RGBA, transparent where no
//! image saw the ground), `map.tif` (the same as a GeoTIFF in EPSG:4326, [`geotiff`]),
//! `map.kml` (a `GroundOverlay` of `map.png` and the cameras' track, for Google Earth) and
//! `map.json` (the report, the map's bounds, and with the scenario the checkpoints).
//!
//! **Checkpoints** (with the scenario, from the world's truth, never used to make the map):
//! the corners of the scenario's flat ground marks (`[[world.boxes]]` whose top is at most
//! 0.2 m above the ground: roads, yards, aprons). For each, every mapped image that truly
//! saw it (its true pose from `/mapping/truth`, the lens) gives the ground point that the
//! map's pose for that image puts it at; their blend (the mosaic's weights) is where the
//! map shows the mark, and the distance to the mark's true position is its error. The same
//! with the geotags' poses (no adjustment, onto the take-off plane) is reported beside it.
//!
//! **Control points** (with a scenario that has `[copilot.control_points]`, [`control`]):
//! some of those corners are surveyed and marked in the images, the map is drawn through
//! them, and they are left out of the checkpoints. `sartwin map --scenario` does the same
//! with the scenario's seed.
//!
//! **In flight**: the runner scores each of the copilot's in-flight maps at the checkpoints
//! as it comes ([`InFlightMap`]; without control points: those come after the flight).

pub mod classes;
pub mod control;
pub mod geotiff;

use crate::dataset::{PngData, write_png};
use anyhow::{Context, Result, bail};
use copilot::mapping::{Camera, CameraPose, Map, MapParams, Mapper, Pose};
use msgs::SimTime;
use msgs::geo::{Lla, LocalFrame};
use msgs::nav::NavEstimate;
use msgs::sensors::CameraImage;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;

/// What a recording gives the mapper.
pub struct Recorded {
    /// The world's frame (the recording's origin).
    pub world: LocalFrame,
    /// The copilot's estimates, in time order.
    pub estimates: Vec<NavEstimate>,
    /// The mapping images, in time order.
    pub images: Vec<CameraImage>,
    /// True camera poses in the world's frame, by image time (ns).
    pub truth: BTreeMap<u64, CameraPose>,
    /// The mapping camera's mount when the scenario tilted it, deg below the horizontal.
    pub pitch_down_deg: Option<f64>,
}

/// Reads what mapping needs from a recording.
pub fn read(bytes: &[u8], what: &str) -> Result<Recorded> {
    let wiring = crate::replay::wiring_of(bytes, what)?;
    let utc_ns = wiring.utc_start_s * 1_000_000_000;
    let [lat, lon, alt] = wiring.origin;
    let mut rec = Recorded {
        world: LocalFrame::new(Lla::from_deg(lat, lon, alt)),
        estimates: Vec::new(),
        images: Vec::new(),
        truth: BTreeMap::new(),
        pitch_down_deg: wiring.mapping_pitch_down_deg,
    };
    for m in mcap::read::MessageStream::new(bytes).with_context(|| format!("reading {what}"))? {
        let m = m.with_context(|| format!("reading {what}"))?;
        let t_ns = m.log_time.saturating_sub(utc_ns);
        let at = || format!("{what}: {} at {:.3} s", m.channel.topic, t_ns as f64 * 1e-9);
        match m.channel.topic.as_str() {
            "/copilot/nav" => rec.estimates.push(serde_json::from_slice(&m.data).with_context(at)?),
            "/mapping/image" => {
                let img: foxglove::messages::CompressedImage =
                    foxglove::Decode::decode(m.data.as_ref()).map_err(|e| anyhow::anyhow!("{}: {e}", at()))?;
                let rgb = image::load_from_memory_with_format(&img.data, image::ImageFormat::Png)
                    .with_context(|| format!("{}: not a PNG", at()))?
                    .to_rgb8();
                let (width, height) = rgb.dimensions();
                rec.images.push(CameraImage {
                    time: SimTime(t_ns),
                    width,
                    height,
                    encoding: "rgb8".into(),
                    data: rgb.into_raw(),
                });
            }
            "/mapping/truth" => {
                let t: crate::recording::MappingTruthMsg = serde_json::from_slice(&m.data).with_context(at)?;
                let [w, x, y, z] = t.ned_from_camera_wxyz;
                let q = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
                let pose = CameraPose {
                    position_ned_m: Vector3::from(t.camera_position_ned_m),
                    camera_from_ned: q.to_rotation_matrix().matrix().transpose(),
                };
                rec.truth.insert(t_ns, pose);
            }
            _ => {}
        }
    }
    rec.estimates.sort_by_key(|e| e.time);
    rec.images.sort_by_key(|i| i.time);
    if rec.images.is_empty() {
        bail!("{what}: no /mapping/image messages: the run had no [sensors.mapping]");
    }
    if rec.estimates.is_empty() {
        bail!("{what}: no /copilot/nav estimates to geotag the images with: the run had no [copilot.nav]");
    }
    Ok(rec)
}

/// The take-off point's estimated height: the median over the 2 s before the estimate
/// first climbs at 0.5 m/s (all of them when it never does).
pub fn takeoff_alt_m(estimates: &[NavEstimate]) -> Option<f64> {
    let climb = estimates.iter().position(|e| e.v_ned_mps[2] < -0.5).unwrap_or(estimates.len());
    let end = estimates.get(climb.saturating_sub(1))?.time;
    let mut alts: Vec<f64> = estimates[..climb.max(1)]
        .iter()
        .filter(|e| end.0.saturating_sub(e.time.0) <= 2_000_000_000)
        .map(|e| e.alt_m)
        .collect();
    alts.sort_by(f64::total_cmp);
    alts.get(alts.len() / 2).copied()
}

/// The mapping camera's calibration, its mount `pitch_down_deg` below the horizontal when
/// given (else the file's: nadir).
pub fn mapping_calibration(pitch_down_deg: Option<f64>) -> sensors_sim::thermal::CameraCalibration {
    let mut cal = sensors_sim::thermal::mapping_camera_calibration();
    if let Some(p) = pitch_down_deg {
        cal.pitch_down_from_horizontal_deg = p;
    }
    cal
}

/// The mapping camera as the copilot's calibration file has it, with the mount the
/// scenario flies (`[sensors.mapping] pitch_down_deg`; a recording keeps it).
pub fn mapping_camera(pitch_down_deg: Option<f64>) -> Camera {
    let cal = mapping_calibration(pitch_down_deg);
    Camera {
        pinhole: cal.pinhole(),
        distortion: cal.lens(),
        lever_arm_m: Vector3::from(cal.position_m),
        body_from_camera: msgs::camera::body_from_camera(cal.pitch_down_from_horizontal_deg),
    }
}

/// The mapper fed a recording's images, with a progress bar on a terminal.
pub fn map_recording(rec: &Recorded, params: MapParams) -> Result<Mapper> {
    if let Some(p) = params.problem() {
        bail!("mapping parameters: {p}");
    }
    let plane = match params.plane_alt_m {
        Some(h) => h,
        None => {
            takeoff_alt_m(&rec.estimates).context("no estimate to take the take-off height from")?
                - params.plane_below_takeoff_m
        }
    };
    let camera = mapping_camera(rec.pitch_down_deg);
    let mut mapper = Mapper::new(camera, params, plane);
    let poses: Vec<Pose> = rec.estimates.iter().map(Pose::from).collect();
    let bar = crate::detect::progress(rec.images.len());
    for img in &rec.images {
        if (img.width, img.height) != (camera.pinhole.width_px, camera.pinhole.height_px) {
            bail!(
                "the image at {:.3} s is {} x {}, the mapping camera's calibration {} x {}",
                img.time.as_secs_f64(),
                img.width,
                img.height,
                camera.pinhole.width_px,
                camera.pinhole.height_px
            );
        }
        if let Some(pose) = copilot::mapping::geotag(&poses, img.time) {
            mapper.add(img, pose);
        }
        if let Some(b) = &bar {
            b.inc(1);
        }
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    Ok(mapper)
}

/// The map's error at checkpoints.
#[derive(Debug, Clone, Serialize)]
pub struct Checkpoints {
    /// Checkpoints some mapped image saw.
    pub count: usize,
    /// Median horizontal error, m.
    pub median_m: f64,
    /// 95th percentile, m.
    pub p95_m: f64,
    /// The same with the geotags' poses (no adjustment): median, m.
    pub geotags_median_m: f64,
    /// The same: 95th percentile, m.
    pub geotags_p95_m: f64,
    /// Each checkpoint: its true north, east (world frame), the map's error and the
    /// geotags' error, m.
    pub points: Vec<[f64; 4]>,
}

/// The ground marks' corners in the world's frame (NED, the mark's top).
pub fn checkpoints_of(s: &crate::schema::Scenario) -> Vec<Vector3<f64>> {
    let mut out = Vec::new();
    for b in s.world.boxes.iter().filter(|b| b.center_neu_m[2] + b.size_m[2] / 2.0 <= 0.2) {
        let (sin, cos) = b.yaw_deg.to_radians().sin_cos();
        for (sn, se) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
            let (dn, de) = (sn * b.size_m[0] / 2.0, se * b.size_m[1] / 2.0);
            out.push(Vector3::new(
                b.center_neu_m[0] + cos * dn - sin * de,
                b.center_neu_m[1] + sin * dn + cos * de,
                -(b.center_neu_m[2] + b.size_m[2] / 2.0),
            ));
        }
    }
    out
}

/// Camera poses as a map placed its images: in `frame`, onto the plane `plane_down_m`,
/// through the control points' Eq. 4.5 when it had one.
#[derive(Clone, Copy)]
struct Placed<'a> {
    frame: &'a LocalFrame,
    plane_down_m: f64,
    poses: &'a [(usize, CameraPose)],
    to_world: Option<&'a copilot::mapping::georef::Affine>,
}

/// Where a map built with `poses` (mapper frame, by image index) shows the world point
/// `x`, north-east in the world's frame: the blend of each image's ground point for it.
fn shown_at(
    cam: &Camera,
    world: &LocalFrame,
    truth: &BTreeMap<u64, CameraPose>,
    mapper: &Mapper,
    placed: &Placed<'_>,
    x: &Vector3<f64>,
) -> Option<[f64; 2]> {
    let Placed { frame, plane_down_m, poses, to_world } = *placed;
    let k = &cam.pinhole;
    let (mut sum, mut weight) = ([0.0; 2], 0.0);
    for (i, pose) in poses {
        let shot = &mapper.shots()[*i];
        let Some(truth) = truth.get(&shot.time.0) else { continue };
        let Some(px) = cam.distortion.project(k, &(truth.camera_from_ned * (x - truth.position_ned_m)), 0.1) else {
            continue;
        };
        let edge = px[0].min(px[1]).min(f64::from(k.width_px) - 1.0 - px[0]).min(f64::from(k.height_px) - 1.0 - px[1]);
        if edge < 0.0 {
            continue;
        }
        let dir = pose.camera_from_ned.transpose() * cam.distortion.ray(k, px);
        let t = (plane_down_m - pose.position_ned_m.z) / dir.z;
        if !(dir.z > 1e-6 && t > 0.0) {
            continue;
        }
        let g = pose.position_ned_m + t * dir;
        let [n, e] = to_world.map_or([g.x, g.y], |f| f.apply([g.x, g.y]));
        let world = world.ned_from_lla(&frame.lla_from_ned(&Vector3::new(n, e, plane_down_m)));
        let w = copilot::mapping::mosaic::weight(
            edge,
            plane_down_m - pose.position_ned_m.z,
            (g - pose.position_ned_m).norm(),
        );
        sum[0] += w * world.x;
        sum[1] += w * world.y;
        weight += w;
    }
    (weight > 0.0).then(|| [sum[0] / weight, sum[1] / weight])
}

/// The map of `mapper`'s images and its error at the checkpoints, with the scenario: through
/// its `[copilot.control_points]` when it has them (the survey and the operator's marks
/// simulated with `seed`, [`control`]), scored at the checkpoints that are not control
/// points.
pub fn make(
    s: Option<&crate::schema::Scenario>,
    world: &LocalFrame,
    truth: &BTreeMap<u64, CameraPose>,
    mapper: &Mapper,
    seed: u64,
) -> Result<(Map, Option<Checkpoints>), copilot::mapping::MapError> {
    let (control, points) = match (s, s.and_then(|s| s.copilot.control_points.as_ref())) {
        (Some(s), Some(spec)) => control::control_points(s, spec, world, truth, mapper, seed),
        _ => (Vec::new(), Vec::new()),
    };
    let map = mapper.build_with_control(&points)?;
    let checkpoints = s.and_then(|s| checkpoints(s, world, truth, mapper, &map, &control));
    Ok((map, checkpoints))
}

/// The map's (and the geotags') error at the scenario's checkpoints but the `control` ones
/// (indices in [`checkpoints_of`]'s order), from the true camera poses (world frame `world`,
/// by image time in ns).
pub fn checkpoints(
    s: &crate::schema::Scenario,
    world: &LocalFrame,
    truth: &BTreeMap<u64, CameraPose>,
    mapper: &Mapper,
    map: &Map,
    control: &[usize],
) -> Option<Checkpoints> {
    let cam = mapper.camera();
    let geotags: Vec<(usize, CameraPose)> = map.cameras.iter().map(|(i, _)| (*i, mapper.shots()[*i].camera)).collect();
    let adjusted = Placed {
        frame: &map.frame,
        plane_down_m: map.plane_down_m,
        poses: &map.cameras,
        to_world: map.to_world.as_ref(),
    };
    let tagged = Placed { frame: &map.frame, plane_down_m: 0.0, poses: &geotags, to_world: None };
    let mut points = Vec::new();
    for (_, x) in checkpoints_of(s).into_iter().enumerate().filter(|(i, _)| !control.contains(i)) {
        let (Some(a), Some(g)) =
            (shown_at(cam, world, truth, mapper, &adjusted, &x), shown_at(cam, world, truth, mapper, &tagged, &x))
        else {
            continue;
        };
        points.push([x.x, x.y, (a[0] - x.x).hypot(a[1] - x.y), (g[0] - x.x).hypot(g[1] - x.y)]);
    }
    let pct = |col: usize, q: f64| {
        let mut v: Vec<f64> = points.iter().map(|p| p[col]).collect();
        v.sort_by(f64::total_cmp);
        v[((v.len() - 1) as f64 * q).round() as usize]
    };
    if points.is_empty() {
        return None;
    }
    let (median_m, p95_m, geotags_median_m, geotags_p95_m) = (pct(2, 0.5), pct(2, 0.95), pct(3, 0.5), pct(3, 0.95));
    Some(Checkpoints { count: points.len(), median_m, p95_m, geotags_median_m, geotags_p95_m, points })
}

/// `map.json`.
#[derive(Debug, Clone, Serialize)]
pub struct MapFile<'a> {
    /// How the map was made.
    pub report: &'a copilot::mapping::MapReport,
    /// The map's edges: north, south, east, west, deg (WGS84).
    pub bounds_deg: [f64; 4],
    /// The checkpoints, with the scenario.
    pub checkpoints: Option<Checkpoints>,
    /// The mapped cameras' centres as the map used them (adjusted): exposure time (s),
    /// latitude, longitude (deg), WGS84 height (m).
    pub cameras: Vec<[f64; 4]>,
    /// The parameters.
    pub params: MapParams,
}

/// The KML document: the map as a `GroundOverlay` and the mapped cameras' track.
pub fn kml(map: &Map, name: &str, image_href: &str) -> String {
    let g = &map.mosaic.grid;
    let track: Vec<String> = map
        .cameras
        .iter()
        .map(|(_, c)| {
            let p = map.frame.lla_from_ned(&map.placed(&c.position_ned_m));
            format!("{:.8},{:.8},{:.2}", p.lon_deg(), p.lat_deg(), p.alt_m)
        })
        .collect();
    format!(
        r#"<?xml version="1.0" encoding="UTF-8"?>
<kml xmlns="http://www.opengis.net/kml/2.2">
<Document>
<name>{name}</name>
<GroundOverlay>
<name>{name} map</name>
<Icon><href>{image_href}</href></Icon>
<LatLonBox><north>{:.9}</north><south>{:.9}</south><east>{:.9}</east><west>{:.9}</west></LatLonBox>
</GroundOverlay>
<Placemark>
<name>camera track</name>
<LineString><altitudeMode>absolute</altitudeMode><coordinates>{}</coordinates></LineString>
</Placemark>
</Document>
</kml>
"#,
        g.north_deg,
        g.south_deg(),
        g.east_deg(),
        g.west_deg,
        track.join(" ")
    )
}

/// Writes `STEM.png`, `STEM.tif`, `STEM.kml` and `STEM.json` into `dir` (`map`; the
/// thermal map's `thermal_map`).
pub fn write(
    dir: &Path,
    stem: &str,
    name: &str,
    mapper: &Mapper,
    map: &Map,
    checkpoints: Option<Checkpoints>,
) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let g = &map.mosaic.grid;
    write_png(&dir.join(format!("{stem}.png")), g.width as u32, g.height as u32, PngData::Rgba8(&map.mosaic.rgba))?;
    let tif = geotiff::encode(g, &map.mosaic.rgba)?;
    crate::outputs::write_whole(&dir.join(format!("{stem}.tif")), &tif)?;
    crate::outputs::write_whole(&dir.join(format!("{stem}.kml")), kml(map, name, &format!("{stem}.png")).as_bytes())?;
    let file = MapFile {
        report: &map.report,
        bounds_deg: [g.north_deg, g.south_deg(), g.east_deg(), g.west_deg],
        checkpoints,
        cameras: map
            .cameras
            .iter()
            .map(|(i, c)| {
                let p = map.frame.lla_from_ned(&map.placed(&c.position_ned_m));
                [mapper.shots()[*i].time.as_secs_f64(), p.lat_deg(), p.lon_deg(), p.alt_m]
            })
            .collect(),
        params: mapper.params,
    };
    crate::outputs::write_whole(&dir.join(format!("{stem}.json")), serde_json::to_string_pretty(&file)?.as_bytes())
}

/// `summary.json`'s `run.map`: the copilot's map at the end of a run.
#[derive(Debug, Clone, Serialize)]
pub struct MapSummary {
    /// How the map was made (none: it could not be).
    pub report: Option<copilot::mapping::MapReport>,
    /// Why there is no map.
    pub error: Option<String>,
    /// The map's error at the world's checkpoints.
    pub checkpoints: Option<Checkpoints>,
    /// The classified map against the truth (with `[copilot.classify]`).
    pub classes: Option<classes::ClassSummary>,
    /// Why the map could not be classified (with `[copilot.classify]`: too few samples).
    pub classes_error: Option<String>,
    /// The maps the copilot made in flight, at the end of each leg, in time order.
    pub in_flight: Vec<InFlightMap>,
}

/// One of the copilot's in-flight maps, scored against the checkpoints.
#[derive(Debug, Clone, Serialize)]
pub struct InFlightMap {
    /// When it was made, s.
    pub t_s: f64,
    /// Images taken so far.
    pub images: usize,
    /// Images in it.
    pub mapped: usize,
    /// Its pixel size, m.
    pub gsd_m: f64,
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// The reprojection RMSE after the adjustment, px.
    pub rmse_px: Option<f64>,
    /// Checkpoints in it.
    pub checkpoints: usize,
    /// Their median error, m.
    pub checkpoint_median_m: Option<f64>,
    /// Their 95th percentile, m.
    pub checkpoint_p95_m: Option<f64>,
}

impl InFlightMap {
    /// The summary of an in-flight map and its checkpoints.
    pub fn new(m: &copilot::MapOutput, c: Option<&Checkpoints>) -> InFlightMap {
        let r = &m.map.report;
        InFlightMap {
            t_s: m.time.as_secs_f64(),
            images: r.images,
            mapped: r.mapped,
            gsd_m: r.gsd_m,
            width: r.width,
            height: r.height,
            rmse_px: r.adjust.as_ref().map(|a| a.rmse_after_px),
            checkpoints: c.map_or(0, |c| c.count),
            checkpoint_median_m: c.map(|c| c.median_m),
            checkpoint_p95_m: c.map(|c| c.p95_m),
        }
    }
}

/// The copilot's map at the end of a run of `s`: made, scored against the checkpoints
/// (the true camera poses `truth` in the world frame `world`) and written into `dir`; the
/// map itself too, for the recording.
pub fn at_end_of_run(
    s: &crate::schema::Scenario,
    world: &LocalFrame,
    truth: &BTreeMap<u64, CameraPose>,
    mapper: Option<&Mapper>,
    dir: &Path,
    seed: u64,
) -> Result<(MapSummary, Option<Map>)> {
    let failed = |error: String| MapSummary {
        report: None,
        error: Some(error),
        checkpoints: None,
        classes: None,
        classes_error: None,
        in_flight: Vec::new(),
    };
    let Some(mapper) = mapper else {
        return Ok((failed("no mapping image was geotagged (none taken, or no estimate at their times)".into()), None));
    };
    match make(Some(s), world, truth, mapper, seed) {
        Ok((map, checkpoints)) => {
            write(dir, "map", &s.name, mapper, &map, checkpoints.clone())?;
            let (classes, classes_error) = match classify_and_write(s, world, truth, mapper, &map, dir) {
                Ok(c) => (c, None),
                Err(e) => (None, Some(format!("{e:#}"))),
            };
            let report = Some(map.report.clone());
            Ok((
                MapSummary { report, error: None, checkpoints, classes, classes_error, in_flight: Vec::new() },
                Some(map),
            ))
        }
        Err(e) => Ok((failed(e.to_string()), None)),
    }
}

/// The copilot's thermal map at the end of a run of `s` (with `[copilot.thermal_map]`):
/// made, scored at the checkpoints (the thermal camera's true poses `truth`) and written
/// into `dir` as `thermal_map.*`; the map too, for the recording.
pub fn thermal_at_end_of_run(
    s: &crate::schema::Scenario,
    world: &LocalFrame,
    truth: &BTreeMap<u64, CameraPose>,
    mapper: Option<&Mapper>,
    dir: &Path,
) -> Result<(MapSummary, Option<Map>)> {
    let summary = |report, error, checkpoints| MapSummary {
        report,
        error,
        checkpoints,
        classes: None,
        classes_error: None,
        in_flight: Vec::new(),
    };
    let Some(mapper) = mapper else {
        let why = "no thermal frame was geotagged (none taken, or no estimate at their times)";
        return Ok((summary(None, Some(why.into()), None), None));
    };
    match mapper.build() {
        Ok(map) => {
            let checkpoints = checkpoints(s, world, truth, mapper, &map, &[]);
            write(dir, "thermal_map", &s.name, mapper, &map, checkpoints.clone())?;
            Ok((summary(Some(map.report.clone()), None, checkpoints), Some(map)))
        }
        Err(e) => Ok((summary(None, Some(e.to_string()), None), None)),
    }
}

/// With `[copilot.classify]`: the classified map (`classes.png`, `classes.tif` in `dir`) and
/// its accuracy against the truth.
pub fn classify_and_write(
    s: &crate::schema::Scenario,
    world: &LocalFrame,
    truth: &BTreeMap<u64, CameraPose>,
    mapper: &Mapper,
    map: &Map,
    dir: &Path,
) -> Result<Option<classes::ClassSummary>> {
    let Some(spec) = &s.copilot.classify else { return Ok(None) };
    let (rgba, summary) = classes::classify(s, spec, world, truth, mapper, map)?;
    let g = &map.mosaic.grid;
    write_png(&dir.join("classes.png"), g.width as u32, g.height as u32, PngData::Rgba8(&rgba))?;
    crate::outputs::write_whole(&dir.join("classes.tif"), &geotiff::encode(g, &rgba)?)?;
    Ok(Some(summary))
}

/// The longest side of the map as recorded in the MCAP, px.
pub const RECORDED_MAP_SIDE_PX: usize = 1024;

/// The map as a `foxglove.Grid` in the `ned` frame of `world` (Foxglove's 3D panel draws
/// it under the trajectory): RGBA cells (`red`, `green`, `blue`, `alpha` fields), averaged
/// down to at most `max_side` cells a side. The grid's x axis points east and its y axis
/// south (a quarter turn about down from north-east), so its rows run as the image's.
pub fn grid(map: &Map, world: &LocalFrame, max_side: usize) -> foxglove::messages::Grid {
    use foxglove::messages as fg;
    let g = &map.mosaic.grid;
    let step = g.width.max(g.height).div_ceil(max_side.max(1)).max(1);
    let (w, h) = (g.width.div_ceil(step), g.height.div_ceil(step));
    let mut data = Vec::with_capacity(w * h * 4);
    for r in 0..h {
        for c in 0..w {
            let (mut sum, mut n) = ([0u32; 3], 0u32);
            for rr in r * step..((r + 1) * step).min(g.height) {
                for cc in c * step..((c + 1) * step).min(g.width) {
                    let p = &map.mosaic.rgba[(rr * g.width + cc) * 4..][..4];
                    if p[3] > 0 {
                        for k in 0..3 {
                            sum[k] += u32::from(p[k]);
                        }
                        n += 1;
                    }
                }
            }
            let mean = |k: usize| sum[k].checked_div(n).unwrap_or(0) as u8;
            data.extend([mean(0), mean(1), mean(2), if n > 0 { 255 } else { 0 }]);
        }
    }
    let corner = world.ned_from_lla(&Lla::from_deg(g.north_deg, g.west_deg, map.report.plane_alt_m));
    let field = |name: &str, offset: u32| fg::PackedElementField {
        name: name.into(),
        offset,
        r#type: fg::packed_element_field::NumericType::Uint8 as i32,
    };
    let [m_lat, m_lon] = copilot::mapping::mosaic::metres_per_deg(g.north_deg);
    let metres = [g.dlon_deg * m_lon, g.dlat_deg * m_lat];
    let half = std::f64::consts::FRAC_1_SQRT_2;
    fg::Grid {
        timestamp: None,
        frame_id: "ned".into(),
        pose: Some(fg::Pose {
            position: Some(fg::Vector3 { x: corner.x, y: corner.y, z: corner.z }),
            orientation: Some(fg::Quaternion { x: 0.0, y: 0.0, z: half, w: half }),
        }),
        column_count: w as u32,
        cell_size: Some(fg::Vector2 { x: metres[0] * step as f64, y: metres[1] * step as f64 }),
        row_stride: (w * 4) as u32,
        cell_stride: 4,
        fields: vec![field("red", 0), field("green", 1), field("blue", 2), field("alpha", 3)],
        data: data.into(),
    }
}

/// A true camera pose of the twin as the mapper's type.
pub fn camera_pose(p: &sensors_sim::thermal::CameraPose) -> CameraPose {
    CameraPose { position_ned_m: p.position_ned, camera_from_ned: p.ned_from_camera.matrix().transpose() }
}
