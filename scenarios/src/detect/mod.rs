//! `sartwin detect PATH...`: the copilot's victim detector (thesis 5.1.2-5.1.3: normalize,
//! smooth, threshold, dilate, label, filter by size; [`copilot::thermal`]) on stored thermal
//! images or a recording's frames, with the same parameters a flight uses.
//!
//! Writes under `--out`:
//! - `detections.json`: COCO results (`image_id`, `category_id` 1 = person, `bbox` in pixel
//!   edges, `score` = the blob's peak grey level / 255);
//! - `ground_truth.json` (when labels are known): the labels as a COCO detection file with
//!   the same image ids, so `pycocotools` can evaluate `detections.json` against it;
//! - `annotated/NAME.png`: the normalized image false-coloured, detections in green,
//!   labelled persons in white, other labels in grey;
//! - `detect.json`: the parameters, the scores, each image's counts, the time per frame.
//!
//! **Scoring (persons).** Detections and labelled persons are matched one to one, greedily,
//! best overlap first. Three rules are reported, each on its own line:
//! - `iou`: the boxes overlap with IoU >= 0.3;
//! - `centroid`: the blob's centroid falls inside the labelled box;
//! - `either` (the headline figure): IoU >= 0.3 or the centroid inside; a hot-spot blob often
//!   covers only the warmest part of a person (head and torso), so its box is smaller than a
//!   labeller's while its centroid is on the person.
//!
//! An unmatched detection is a false positive; one whose centroid falls on another labelled
//! object (a bicycle's rider, a car's engine) is counted as such and also tallied by that
//! class, and one whose centroid is in a `DontCare` region is not counted. Precision = TP / (TP + FP), recall =
//! TP / persons, F1 their harmonic mean.

pub mod inputs;

use crate::dataset::{PngData, write_png};
use anyhow::{Context, Result};
use copilot::thermal::{Blob, ColorMap, Detector, SearchParams, normalize};
use inputs::{InputImage, Label};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// What to run on and where to write.
#[derive(Debug, Clone)]
pub struct DetectOptions {
    /// Images, folders of images, or `.mcap` recordings.
    pub inputs: Vec<PathBuf>,
    /// A COCO labels file (else VOC XML beside each image, or a recording's truth).
    pub labels: Option<PathBuf>,
    /// Output folder.
    pub out: PathBuf,
    /// The detector's parameters (the `[copilot.thermal]` table's).
    pub params: SearchParams,
    /// The annotated images' colour map.
    pub colour: ColorMap,
    /// Write annotated images.
    pub annotate: bool,
}

/// How a detection is matched to a labelled person.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum MatchRule {
    /// IoU >= 0.3.
    Iou,
    /// The centroid inside the box.
    Centroid,
    /// Either.
    Either,
}

/// The IoU a match needs under [`MatchRule::Iou`].
pub const MIN_IOU: f64 = 0.3;

/// Precision, recall and F1 under one rule.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Score {
    /// Detections matched to a person.
    pub true_positives: u64,
    /// Detections matched to none.
    pub false_positives: u64,
    /// Persons no detection matched.
    pub false_negatives: u64,
    /// Of the false positives, those on other labelled classes, by class.
    pub false_positives_on: BTreeMap<String, u64>,
    /// TP / (TP + FP).
    pub precision: f64,
    /// TP / persons.
    pub recall: f64,
    /// 2 P R / (P + R).
    pub f1: f64,
}

impl Score {
    fn add(&mut self, o: &Score) {
        self.true_positives += o.true_positives;
        self.false_positives += o.false_positives;
        self.false_negatives += o.false_negatives;
        for (k, v) in &o.false_positives_on {
            *self.false_positives_on.entry(k.clone()).or_default() += v;
        }
    }

    fn finish(&mut self) {
        let (tp, fp, fn_) = (self.true_positives as f64, self.false_positives as f64, self.false_negatives as f64);
        self.precision = if tp + fp > 0.0 { tp / (tp + fp) } else { 0.0 };
        self.recall = if tp + fn_ > 0.0 { tp / (tp + fn_) } else { 0.0 };
        let s = self.precision + self.recall;
        self.f1 = if s > 0.0 { 2.0 * self.precision * self.recall / s } else { 0.0 };
    }
}

/// A detection's box in pixel edges.
fn edges(b: &Blob) -> [f64; 4] {
    [b.bbox[0] as f64, b.bbox[1] as f64, b.bbox[2] as f64, b.bbox[3] as f64]
}

/// Intersection over union of two `[x, y, w, h]` boxes.
pub fn iou(a: [f64; 4], b: [f64; 4]) -> f64 {
    let ix = (a[0] + a[2]).min(b[0] + b[2]) - a[0].max(b[0]);
    let iy = (a[1] + a[3]).min(b[1] + b[3]) - a[1].max(b[1]);
    if ix <= 0.0 || iy <= 0.0 {
        return 0.0;
    }
    let inter = ix * iy;
    inter / (a[2] * a[3] + b[2] * b[3] - inter)
}

/// Whether the blob's centroid (pixel centres at integers) lies in `[x, y, w, h]`.
fn centroid_in(b: &Blob, l: [f64; 4]) -> bool {
    let (x, y) = (b.centroid_px[0] + 0.5, b.centroid_px[1] + 0.5);
    (l[0]..=l[0] + l[2]).contains(&x) && (l[1]..=l[1] + l[3]).contains(&y)
}

fn hits(b: &Blob, l: &Label, rule: MatchRule) -> Option<f64> {
    let o = iou(edges(b), l.bbox);
    let ok = match rule {
        MatchRule::Iou => o >= MIN_IOU,
        MatchRule::Centroid => centroid_in(b, l.bbox),
        MatchRule::Either => o >= MIN_IOU || centroid_in(b, l.bbox),
    };
    ok.then_some(o)
}

/// One image's score under `rule`.
pub fn score(blobs: &[Blob], labels: &[Label], rule: MatchRule) -> Score {
    let persons: Vec<&Label> = labels.iter().filter(|l| l.is_person()).collect();
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (bi, b) in blobs.iter().enumerate() {
        for (li, l) in persons.iter().enumerate() {
            if let Some(o) = hits(b, l, rule) {
                pairs.push((o, bi, li));
            }
        }
    }
    pairs.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
    let (mut blob_used, mut label_used) = (vec![false; blobs.len()], vec![false; persons.len()]);
    let mut s = Score::default();
    for (_, bi, li) in pairs {
        if !blob_used[bi] && !label_used[li] {
            (blob_used[bi], label_used[li]) = (true, true);
            s.true_positives += 1;
        }
    }
    for (b, _) in blobs.iter().zip(&blob_used).filter(|(_, u)| !**u) {
        let others: Vec<&Label> = labels.iter().filter(|l| !l.is_person() && centroid_in(b, l.bbox)).collect();
        if others.iter().any(|l| l.is_dont_care()) {
            continue;
        }
        s.false_positives += 1;
        if let Some(l) = others.first() {
            *s.false_positives_on.entry(l.class.to_ascii_lowercase()).or_default() += 1;
        }
    }
    s.false_negatives = label_used.iter().filter(|u| !**u).count() as u64;
    s
}

/// One image's outcome, as `detect.json` lists it.
#[derive(Debug, Clone, Serialize)]
pub struct ImageOutcome {
    /// File name.
    pub name: String,
    /// COCO image id (from 1, in input order).
    pub id: u64,
    /// Detections.
    pub detections: usize,
    /// Labelled persons (none: not labelled).
    pub persons: Option<usize>,
    /// True positives under the `either` rule.
    pub hits: Option<u64>,
}

/// What `sartwin detect` found.
#[derive(Debug, Clone, Serialize)]
pub struct DetectSummary {
    /// The parameters used.
    pub params: SearchParams,
    /// Images processed.
    pub images: usize,
    /// Images that could not be read, with why.
    pub failed: Vec<String>,
    /// Detections in all.
    pub detections: usize,
    /// Labelled persons in all (images with labels only).
    pub persons: usize,
    /// Per rule (images with labels only).
    pub scores: BTreeMap<MatchRule, Score>,
    /// Mean time for normalization and detection per frame, ms (this machine, one core).
    pub ms_per_frame: f64,
    /// Per image.
    pub per_image: Vec<ImageOutcome>,
}

/// Loads every input: images (with labels) and recordings; unreadable images are listed.
fn load(opts: &DetectOptions) -> Result<(Vec<InputImage>, Vec<String>)> {
    let coco = match &opts.labels {
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            Some(inputs::coco_labels(&text, &p.display().to_string())?)
        }
        None => None,
    };
    let (recordings, files): (Vec<PathBuf>, Vec<PathBuf>) =
        opts.inputs.iter().cloned().partition(|p| p.extension().is_some_and(|e| e == "mcap"));
    let mut images = Vec::new();
    for r in &recordings {
        let bytes = std::fs::read(r).with_context(|| format!("reading {}", r.display()))?;
        images.extend(inputs::recording_frames(&bytes, &r.display().to_string())?);
    }
    let mut failed = Vec::new();
    let files = if files.is_empty() { Vec::new() } else { inputs::image_files(&files)? };
    for f in files {
        let what = f.display().to_string();
        let name = f.file_name().map_or(what.clone(), |n| n.to_string_lossy().into_owned());
        let loaded =
            std::fs::read(&f).with_context(|| format!("reading {what}")).and_then(|b| inputs::decode(&b, &what));
        let (width, height, counts, bits, colour) = match loaded {
            Ok(v) => v,
            Err(e) => {
                failed.push(format!("{e:#}"));
                continue;
            }
        };
        if colour {
            eprintln!(
                "warning: {what} is a colour image: its luma is used (a false-coloured thermal image is not its counts)"
            );
        }
        let labels = match &coco {
            Some(c) => c.get(&name).cloned(),
            None => {
                let xml = f.with_extension("xml");
                match std::fs::read_to_string(&xml) {
                    Ok(text) => Some(inputs::voc_labels(&text, &xml.display().to_string())?),
                    Err(_) => None,
                }
            }
        };
        images.push(InputImage { name, width, height, counts, bits, labels });
    }
    Ok((images, failed))
}

pub(crate) fn progress(n: usize) -> Option<indicatif::ProgressBar> {
    use std::io::IsTerminal;
    if !std::io::stderr().is_terminal() || std::env::var_os("CI").is_some() || n < 20 {
        return None;
    }
    let bar = indicatif::ProgressBar::new(n as u64);
    if let Ok(style) = indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} images  {per_sec}  eta {eta}") {
        bar.set_style(style);
    }
    Some(bar)
}

/// Runs the detector on every input and writes the outputs.
pub fn run(opts: &DetectOptions) -> Result<DetectSummary> {
    if let Some(p) = opts.params.problem() {
        anyhow::bail!("detector parameters: {p}");
    }
    let (images, failed) = load(opts)?;
    std::fs::create_dir_all(opts.out.join("annotated")).with_context(|| format!("creating {}", opts.out.display()))?;
    let mut detector = Detector::default();
    let (mut results, mut gt_images, mut gt_anns) = (Vec::new(), Vec::new(), Vec::new());
    let mut totals: BTreeMap<MatchRule, Score> = BTreeMap::new();
    let (mut per_image, mut elapsed, mut persons) = (Vec::new(), 0.0, 0usize);
    let bar = progress(images.len());
    let mut mono8 = Vec::new();
    for (k, img) in images.iter().enumerate() {
        let id = k as u64 + 1;
        let started = std::time::Instant::now();
        normalize(&img.counts, &opts.params.normalization, &mut mono8);
        let blobs = detector.detect(&mono8, img.width as usize, &opts.params.detector);
        elapsed += started.elapsed().as_secs_f64();
        for b in &blobs {
            results.push(serde_json::json!({
                "image_id": id, "category_id": 1, "bbox": b.bbox, "area": b.area,
                "score": b.peak as f64 / 255.0,
            }));
        }
        let mut hits = None;
        if let Some(labels) = &img.labels {
            for rule in [MatchRule::Iou, MatchRule::Centroid, MatchRule::Either] {
                let s = score(&blobs, labels, rule);
                if rule == MatchRule::Either {
                    hits = Some(s.true_positives);
                }
                totals.entry(rule).or_default().add(&s);
            }
            persons += labels.iter().filter(|l| l.is_person()).count();
            gt_images
                .push(serde_json::json!({"id": id, "file_name": img.name, "width": img.width, "height": img.height}));
            for l in labels {
                let category = if l.is_person() { 1 } else { 2 };
                gt_anns.push(serde_json::json!({
                    "id": gt_anns.len() + 1, "image_id": id, "category_id": category, "bbox": l.bbox,
                    "area": l.bbox[2] * l.bbox[3], "iscrowd": 0,
                }));
            }
        }
        if opts.annotate {
            annotate(&opts.out.join("annotated").join(png_name(&img.name)), img, &mono8, &blobs, opts.colour)?;
        }
        let n_persons = img.labels.as_ref().map(|l| l.iter().filter(|l| l.is_person()).count());
        per_image.push(ImageOutcome { name: img.name.clone(), id, detections: blobs.len(), persons: n_persons, hits });
        if let Some(b) = &bar {
            b.inc(1);
        }
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    for s in totals.values_mut() {
        s.finish();
    }
    write_json(&opts.out.join("detections.json"), &serde_json::Value::Array(results))?;
    if !gt_images.is_empty() {
        let cats = serde_json::json!([{"id": 1, "name": "person"}, {"id": 2, "name": "other"}]);
        let gt = serde_json::json!({"images": gt_images, "annotations": gt_anns, "categories": cats});
        write_json(&opts.out.join("ground_truth.json"), &gt)?;
    }
    let summary = DetectSummary {
        params: opts.params,
        images: images.len(),
        failed,
        detections: per_image.iter().map(|p| p.detections).sum(),
        persons,
        scores: totals,
        ms_per_frame: if images.is_empty() { 0.0 } else { elapsed * 1e3 / images.len() as f64 },
        per_image,
    };
    write_json(&opts.out.join("detect.json"), &serde_json::to_value(&summary)?)?;
    Ok(summary)
}

fn png_name(name: &str) -> String {
    let stem = Path::new(name).file_stem().map_or(name.to_string(), |s| s.to_string_lossy().into_owned());
    format!("{stem}.png")
}

fn write_json(path: &Path, v: &serde_json::Value) -> Result<()> {
    crate::outputs::write_whole(path, (serde_json::to_string_pretty(v)? + "\n").as_bytes())
}

/// Draws a one-pixel rectangle outline `[x, y, w, h]` (pixel edges) into RGB bytes.
fn outline(rgb: &mut [u8], width: u32, height: u32, b: [f64; 4], colour: [u8; 3]) {
    let (w, h) = (width as i64, height as i64);
    let x0 = (b[0].floor() as i64).clamp(0, w - 1);
    let y0 = (b[1].floor() as i64).clamp(0, h - 1);
    let x1 = ((b[0] + b[2]).ceil() as i64 - 1).clamp(0, w - 1);
    let y1 = ((b[1] + b[3]).ceil() as i64 - 1).clamp(0, h - 1);
    let mut put = |x: i64, y: i64| {
        let i = ((y * w + x) * 3) as usize;
        rgb[i..i + 3].copy_from_slice(&colour);
    };
    for x in x0..=x1 {
        put(x, y0);
        put(x, y1);
    }
    for y in y0..=y1 {
        put(x0, y);
        put(x1, y);
    }
}

fn annotate(path: &Path, img: &InputImage, mono8: &[u8], blobs: &[Blob], colour: ColorMap) -> Result<()> {
    let mut rgb = colour.colour(mono8);
    for l in img.labels.iter().flatten() {
        let c = if l.is_person() { [255, 255, 255] } else { [128, 128, 128] };
        outline(
            &mut rgb,
            img.width,
            img.height,
            [l.bbox[0] - 1.0, l.bbox[1] - 1.0, l.bbox[2] + 2.0, l.bbox[3] + 2.0],
            c,
        );
    }
    for b in blobs {
        outline(&mut rgb, img.width, img.height, edges(b), [0, 255, 0]);
    }
    write_png(path, img.width, img.height, PngData::Rgb8(&rgb))
}

/// The terminal table.
pub fn print_summary(s: &DetectSummary, out: &Path) {
    println!(
        "detect: {} images, {} detections, {:.3} ms a frame (normalize + detect)",
        s.images, s.detections, s.ms_per_frame
    );
    if s.persons > 0 {
        println!(
            "  {} labelled persons; a hit is matched one to one (IoU >= {MIN_IOU}, or the centroid in the box)",
            s.persons
        );
        println!("  {:<9} {:>5} {:>5} {:>5} {:>9} {:>7} {:>6}", "rule", "TP", "FP", "FN", "precision", "recall", "F1");
        for (rule, sc) in &s.scores {
            let name = serde_json::to_value(rule).ok().and_then(|v| v.as_str().map(String::from)).unwrap_or_default();
            println!(
                "  {:<9} {:>5} {:>5} {:>5} {:>9.3} {:>7.3} {:>6.3}",
                name, sc.true_positives, sc.false_positives, sc.false_negatives, sc.precision, sc.recall, sc.f1
            );
        }
        if let Some(e) = s.scores.get(&MatchRule::Either)
            && !e.false_positives_on.is_empty()
        {
            let on: Vec<String> = e.false_positives_on.iter().map(|(k, v)| format!("{v} on {k}")).collect();
            println!("  false positives on other labelled objects: {}", on.join(", "));
        }
    }
    for f in &s.failed {
        println!("  could not read: {f}");
    }
    println!("  wrote {}", out.display());
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blob(bbox: [u32; 4], c: [f64; 2]) -> Blob {
        Blob { area: bbox[2] * bbox[3], bbox, centroid_px: c, peak: 250 }
    }

    #[test]
    fn matching_is_one_to_one_and_the_rules_differ_as_documented() {
        let labels = vec![
            Label { class: "Person".into(), bbox: [10.0, 10.0, 10.0, 20.0] },
            Label { class: "Bicycle".into(), bbox: [100.0, 100.0, 10.0, 10.0] },
            Label { class: "DontCare".into(), bbox: [200.0, 0.0, 50.0, 50.0] },
        ];
        // A small blob on the person's head: centroid inside, IoU 16/200.
        let head = blob([12, 10, 4, 4], [13.5, 11.5]);
        let dup = blob([11, 12, 5, 5], [13.0, 14.0]);
        let on_bike = blob([101, 101, 8, 8], [104.5, 104.5]);
        let on_dont_care = blob([210, 10, 5, 5], [212.0, 12.0]);
        let blobs = [head, dup, on_bike, on_dont_care];
        let by_iou = score(&blobs, &labels, MatchRule::Iou);
        assert_eq!((by_iou.true_positives, by_iou.false_positives, by_iou.false_negatives), (0, 3, 1));
        let either = score(&blobs, &labels, MatchRule::Either);
        assert_eq!((either.true_positives, either.false_positives, either.false_negatives), (1, 2, 0));
        assert_eq!(either.false_positives_on.get("bicycle"), Some(&1));
        let mut total = Score::default();
        total.add(&either);
        total.finish();
        assert!((total.precision - 1.0 / 3.0).abs() < 1e-12 && (total.recall - 1.0).abs() < 1e-12);
        assert!((iou([0.0, 0.0, 2.0, 2.0], [1.0, 1.0, 2.0, 2.0]) - 1.0 / 7.0).abs() < 1e-12);
    }
}
