//! `sartwin bench --detect`: the victim detector's cost per 640x512 frame, step by step
//! (normalization, box filter, threshold, dilation, labelling with the size filter) on one
//! core, beside OpenCV doing the same steps on the same frames in the same run
//! (`tests/py/thesis_detector.py --bench`, with `cv2.setNumThreads(1)`), when a Python with
//! OpenCV is found (`.venv/bin/python`, else `python3`). Target: under 1 ms a frame, and no
//! slower than OpenCV.
//!
//! Frames: `--images PATH...` (thermal images or folders, as `sartwin detect` reads them),
//! else 20 procedural 14-bit frames (a textured background, warm roads and people-sized warm
//! spots).

use crate::bench::{Report, say};
use copilot::thermal::{Detector, SearchParams, StageTimes, normalize};
use scenarios::dataset::{PngData, write_png};
use std::path::{Path, PathBuf};

/// 14-bit frames with texture, roads and warm spots (deterministic).
fn procedural_frames(n: usize) -> Vec<(u32, u32, Vec<u16>)> {
    let (w, h) = (640usize, 512usize);
    let mut s = 0x2545_f491_4f6c_dd1du64;
    let mut rnd = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    (0..n)
        .map(|_| {
            let mut f = vec![0u16; w * h];
            let (gx, gy, road) = (rnd() * 200.0, rnd() * 200.0, rnd() * w as f64);
            for y in 0..h {
                for x in 0..w {
                    let tex = ((x as f64 * 0.05).sin() * (y as f64 * 0.07).cos()) * 60.0;
                    let on_road = ((x as f64 - road - 0.3 * y as f64).abs() < 6.0) as u8 as f64 * 150.0;
                    let v = 7000.0 + gx * x as f64 / w as f64 + gy * y as f64 / h as f64 + tex + on_road + rnd() * 25.0;
                    f[y * w + x] = v as u16;
                }
            }
            for _ in 0..15 {
                let (cx, cy) = (rnd() * (w - 20) as f64 + 10.0, rnd() * (h - 20) as f64 + 10.0);
                for y in (cy as usize - 4)..(cy as usize + 5) {
                    for x in (cx as usize - 3)..(cx as usize + 4) {
                        let d = ((x as f64 - cx) / 3.0).powi(2) + ((y as f64 - cy) / 4.0).powi(2);
                        if d <= 1.0 {
                            f[y * w + x] += 300;
                        }
                    }
                }
            }
            (w as u32, h as u32, f)
        })
        .collect()
}

fn load_images(paths: &[PathBuf]) -> anyhow::Result<Vec<(u32, u32, Vec<u16>)>> {
    let mut out = Vec::new();
    for f in scenarios::detect::inputs::image_files(paths)? {
        let bytes = std::fs::read(&f)?;
        let (w, h, c, _, _) = scenarios::detect::inputs::decode(&bytes, &f.display().to_string())?;
        out.push((w, h, c));
    }
    anyhow::ensure!(!out.is_empty(), "no images to time");
    Ok(out)
}

/// OpenCV's per-step times on the same frames (ms), when a Python with cv2 runs the script.
fn opencv_times(frames: &[(u32, u32, Vec<u16>)]) -> Option<serde_json::Value> {
    let dir = std::env::temp_dir().join(format!("sartwin-detect-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).ok()?;
    let mut files = Vec::new();
    for (i, (w, h, c)) in frames.iter().enumerate() {
        let p = dir.join(format!("f{i:03}.png"));
        write_png(&p, *w, *h, PngData::Gray16(c)).ok()?;
        files.push(p);
    }
    let script = Path::new("tests/py/thesis_detector.py");
    let python = if Path::new(".venv/bin/python").exists() { ".venv/bin/python" } else { "python3" };
    let out = std::process::Command::new(python).arg(script).arg("--bench").args(&files).output().ok();
    let _ = std::fs::remove_dir_all(&dir);
    let out = out.filter(|o| o.status.success())?;
    serde_json::from_slice(&out.stdout).ok()
}

/// The detector's bench.
pub fn detect(out: &mut Report, runs: u32, images: &[PathBuf]) -> anyhow::Result<()> {
    let frames = if images.is_empty() { procedural_frames(20) } else { load_images(images)? };
    let p = SearchParams::default();
    say!(out, "frames: {} ({})", frames.len(), if images.is_empty() { "procedural, 14-bit" } else { "given images" });
    let (mut det, mut mono8) = (Detector::default(), Vec::new());
    let mut best = [f64::INFINITY; 5];
    let mut blobs = 0;
    for _ in 0..runs.max(3) {
        let mut sum = [0.0; 5];
        blobs = 0;
        for (w, _, c) in &frames {
            let t0 = std::time::Instant::now();
            normalize(c, &p.normalization, &mut mono8);
            sum[0] += t0.elapsed().as_secs_f64();
            let (b, StageTimes { smooth_s, threshold_s, dilate_s, label_s }) =
                det.detect_timed(&mono8, *w as usize, &p.detector);
            blobs += b.len();
            for (k, v) in [smooth_s, threshold_s, dilate_s, label_s].into_iter().enumerate() {
                sum[k + 1] += v;
            }
        }
        for k in 0..5 {
            best[k] = best[k].min(sum[k] * 1e3 / frames.len() as f64);
        }
    }
    let total: f64 = best.iter().sum();
    let cv = opencv_times(&frames);
    let names = ["normalize", "smooth", "threshold", "dilate", "label"];
    say!(out, "per frame, ms (best of {} passes; one core)  sartwin   OpenCV   ratio", runs.max(3));
    for (k, name) in names.iter().enumerate() {
        let c = cv.as_ref().and_then(|v| v[name].as_f64());
        let (cs, ratio) = c.map_or(("-".into(), "-".into()), |c| (format!("{c:.3}"), format!("{:.2}", best[k] / c)));
        say!(out, "  {name:<44} {:>7.3} {cs:>8} {ratio:>7}", best[k]);
    }
    let c = cv.as_ref().and_then(|v| v["total"].as_f64());
    let (cs, ratio) = c.map_or(("-".into(), "-".into()), |c| (format!("{c:.3}"), format!("{:.2}", total / c)));
    say!(out, "  {:<44} {total:>7.3} {cs:>8} {ratio:>7}", "total");
    say!(
        out,
        "target: under 1 ms a frame ({}), no slower than OpenCV ({})",
        if total < 1.0 { "met" } else { "NOT met" },
        c.map_or("OpenCV not found".to_string(), |c| if total <= c { "met".into() } else { "NOT met".into() })
    );
    if let Some(v) = cv.as_ref().and_then(|v| v["opencv"].as_str().map(String::from)) {
        say!(out, "OpenCV {v}; {blobs} blobs a pass");
    }
    Ok(())
}
