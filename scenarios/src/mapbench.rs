//! `sartwin bench --map`: the aerial mapping of 100 of the rubble field's mapping images
//! (640x480, the mapping camera's resolution) into a georeferenced mosaic, stage by stage:
//! features (ORB), pre-selection and matching with verification, bundle adjustment, tracks
//! and mosaic. Target (issue 17): at most 60 s for the 100 on this 2-core machine. With
//! `--colmap PYTHON` (an interpreter with pycolmap, e.g. `.venv/bin/python`) the same images
//! go through COLMAP's SIFT extraction, sequential matching and incremental mapping in the
//! same run, for the ratio.
//!
//! The images come from a flight of the shipped rubble field (its map at the end of the
//! run switched off: that is what is timed here), or from `--recording RUN.mcap`.

use crate::bench::{Report, say};
use copilot::mapping::{Gray, MapParams, Mapper, Pose, orb};
use scenarios::runner;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Images mapped.
const IMAGES: usize = 100;

/// The COLMAP script: extraction, matching, mapping, each timed (stdout: three lines
/// `stage seconds`, then `registered N`).
const COLMAP: &str = r#"
import sys, time, pathlib, pycolmap
images, work = pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2])
db = work / "db.db"
ro = pycolmap.ImageReaderOptions()
ro.camera_model = "OPENCV"
ro.camera_params = sys.argv[3]
eo = pycolmap.FeatureExtractionOptions()
eo.sift.max_num_features = 2048
t0 = time.time()
pycolmap.extract_features(db, images, camera_mode=pycolmap.CameraMode.SINGLE, reader_options=ro, extraction_options=eo, device=pycolmap.Device.cpu)
t1 = time.time()
po = pycolmap.SequentialPairingOptions()
po.overlap = 8
pycolmap.match_sequential(db, pairing_options=po, device=pycolmap.Device.cpu)
t2 = time.time()
mo = pycolmap.IncrementalPipelineOptions()
mo.ba_refine_focal_length = False
mo.ba_refine_principal_point = False
mo.ba_refine_extra_params = False
recs = pycolmap.incremental_mapping(db, images, work / "sparse", options=mo)
t3 = time.time()
print("features", t1 - t0)
print("matching", t2 - t1)
print("mapping", t3 - t2)
print("registered", max((r.num_reg_images() for r in recs.values()), default=0))
"#;

/// The recording to map: the given one, or a fresh flight of the rubble field.
fn recording(given: Option<&Path>, dir: &Path) -> anyhow::Result<PathBuf> {
    if let Some(p) = given {
        return Ok(p.to_path_buf());
    }
    let mut s = scenarios::load("rubble_field")?.1.without_victim_search();
    s.copilot.mapping = None;
    s.expect = Default::default();
    let mut opts = runner::RunOptions::headless(dir.to_path_buf());
    opts.plots = false;
    runner::run(&s, &opts)?;
    Ok(dir.join("run.mcap"))
}

/// Times the mapping (and COLMAP with `colmap`) on `IMAGES` images.
pub fn map(out: &mut Report, runs: u32, given: Option<&Path>, colmap: Option<&Path>) -> anyhow::Result<()> {
    let dir = std::env::temp_dir().join(format!("sartwin-bench-map-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let mcap = recording(given, &dir)?;
    let bytes = std::fs::read(&mcap)?;
    let mut rec = scenarios::map::read(&bytes, &mcap.display().to_string())?;
    // Past the climb: the survey's images.
    let first = rec.images.iter().position(|i| i.time.as_secs_f64() > 20.0).unwrap_or(0);
    rec.images = rec.images.split_off(first);
    rec.images.truncate(IMAGES);
    let poses: Vec<Pose> = rec.estimates.iter().map(Pose::from).collect();
    let plane = scenarios::map::takeoff_alt_m(&rec.estimates).unwrap_or(0.0);
    let camera = scenarios::map::mapping_camera(rec.pitch_down_deg);
    let tagged: Vec<_> =
        rec.images.iter().filter_map(|i| Some((i, copilot::mapping::geotag(&poses, i.time)?))).collect();
    say!(
        out,
        "{} images of {}x{} from {}",
        tagged.len(),
        camera.pinhole.width_px,
        camera.pinhole.height_px,
        mcap.display()
    );
    let mut ours = f64::INFINITY;
    for round in 0..runs.max(1) {
        let params = MapParams::default();
        let t = Instant::now();
        for (img, _) in &tagged {
            std::hint::black_box(orb(
                &Gray::from_rgb8(img.width as usize, img.height as usize, &img.data),
                &params.orb,
            ));
        }
        let features = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let mut mapper = Mapper::new(camera, params, plane);
        // (`build` = tracks, the adjustment, the mosaic; the adjustment is timed alone below.)
        for (img, pose) in &tagged {
            mapper.add(img, pose.clone());
        }
        let add = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let map = mapper.build()?;
        let build = t.elapsed().as_secs_f64();
        let mut problem = mapper.adjustment_problem().ok_or_else(|| anyhow::anyhow!("no verified pair"))?;
        let t = Instant::now();
        std::hint::black_box(copilot::mapping::adjust::adjust(&mut problem, &mapper.params.adjust));
        let adjust = t.elapsed().as_secs_f64();
        // An in-flight map of the same images (what the copilot makes at a leg's end).
        let t = Instant::now();
        let preview = mapper.build_preview(mapper.params.in_flight_side_px)?;
        let in_flight = t.elapsed().as_secs_f64();
        let total = add + build;
        ours = ours.min(total);
        let r = &map.report;
        say!(
            out,
            "round {}: {:.1} s in all ({:.2} s an image): features {:.1} s, pre-selection and matching {:.1} s ({} pairs), bundle adjustment {:.1} s ({} points), tracks and mosaic {:.1} s ({}x{} px)",
            round + 1,
            total,
            total / tagged.len() as f64,
            features,
            add - features,
            r.pairs_tried,
            adjust,
            r.adjust.map_or(0, |a| a.points),
            (build - adjust).max(0.0),
            r.width,
            r.height
        );
        say!(
            out,
            "round {}: an in-flight map of them ({}x{} px) {:.1} s, {:.2}x the final map's making",
            round + 1,
            preview.report.width,
            preview.report.height,
            in_flight,
            in_flight / build.max(1e-9)
        );
    }
    say!(out, "target: 100 images in at most 60 s: {}", if ours <= 60.0 { "met" } else { "NOT met" });
    if let Some(python) = colmap {
        let colmap_s = run_colmap(out, python, &tagged.iter().map(|(i, _)| *i).collect::<Vec<_>>(), &dir)?;
        say!(out, "ours against COLMAP on the same images: {:.2}x faster", colmap_s / ours);
    }
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

/// COLMAP on the images (written as PNG files), its stages' times; the total, s.
fn run_colmap(
    out: &mut Report,
    python: &Path,
    images: &[&msgs::sensors::CameraImage],
    dir: &Path,
) -> anyhow::Result<f64> {
    let folder = dir.join("colmap-images");
    std::fs::create_dir_all(&folder)?;
    for img in images {
        let path = folder.join(format!("{:015}.png", img.time.0));
        scenarios::dataset::write_png(&path, img.width, img.height, scenarios::dataset::PngData::Rgb8(&img.data))?;
    }
    let cal = sensors_sim::thermal::mapping_camera_calibration();
    let (k, d) = (cal.k, cal.distortion);
    let params = format!("{},{},{},{},{},{},{},{}", k[0][0], k[1][1], k[0][2], k[1][2], d[0], d[1], d[2], d[3]);
    let work = dir.join("colmap");
    std::fs::create_dir_all(&work)?;
    let o = std::process::Command::new(python)
        .args(["-c", COLMAP])
        .arg(&folder)
        .arg(&work)
        .arg(params)
        .output()
        .map_err(|e| anyhow::anyhow!("running {}: {e}", python.display()))?;
    anyhow::ensure!(
        o.status.success(),
        "COLMAP failed: {}",
        String::from_utf8_lossy(&o.stderr).lines().last().unwrap_or("")
    );
    let text = String::from_utf8_lossy(&o.stdout);
    let value = |name: &str| -> f64 {
        text.lines().find_map(|l| l.strip_prefix(name).and_then(|v| v.trim().parse().ok())).unwrap_or(f64::NAN)
    };
    let (f, m, b) = (value("features "), value("matching "), value("mapping "));
    say!(
        out,
        "COLMAP (pycolmap, CPU, SIFT 2048, sequential matching, incremental mapping): {:.1} s: features {f:.1} s, matching {m:.1} s, mapping {b:.1} s; {} of {} images registered",
        f + m + b,
        value("registered "),
        images.len()
    );
    Ok(f + m + b)
}
