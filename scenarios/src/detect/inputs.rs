//! What `sartwin detect` reads: thermal images (8- or 16-bit grey PNG, JPEG, TIFF; a colour
//! image is turned into its luma, with a warning) from files and folders, or the
//! `/thermal/image` frames of a sartwin recording, and their labels: Pascal-VOC XML beside
//! each image (`NAME.xml`), a COCO JSON file (`--labels`, matched by `file_name`), or a
//! recording's `/thermal/truth` (its visible objects' tight boxes).
//!
//! Boxes are COCO's `[x, y, w, h]` in pixel-edge coordinates (a pixel `i` spans `[i, i+1)`).
//! VOC corners are taken as the VOC devkit defines them, 1-based and inclusive:
//! `x = xmin - 1`, `w = xmax - xmin + 1`.

use anyhow::{Context, Result, bail};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// One labelled object.
#[derive(Debug, Clone, PartialEq)]
pub struct Label {
    /// Its class as the labels name it (compared case-insensitively with "person").
    pub class: String,
    /// `[x, y, w, h]`, pixel edges.
    pub bbox: [f64; 4],
}

impl Label {
    /// A person.
    pub fn is_person(&self) -> bool {
        self.class.eq_ignore_ascii_case("person")
    }

    /// A region labellers mark as not to be scored.
    pub fn is_dont_care(&self) -> bool {
        self.class.eq_ignore_ascii_case("dontcare")
    }
}

/// One image to run the detector on.
#[derive(Debug, Clone)]
pub struct InputImage {
    /// File name (or `frame_NNNNNN` for a recording's frames).
    pub name: String,
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
    /// Counts, row-major (8-bit images widened).
    pub counts: Vec<u16>,
    /// Bits per sample in the source.
    pub bits: u8,
    /// Its labels, when any are known.
    pub labels: Option<Vec<Label>>,
}

const IMAGE_EXTENSIONS: [&str; 5] = ["png", "jpg", "jpeg", "tif", "tiff"];

/// Decodes an image file into counts.
pub fn decode(bytes: &[u8], what: &str) -> Result<(u32, u32, Vec<u16>, u8, bool)> {
    let img =
        image::load_from_memory(bytes).with_context(|| format!("{what}: not a readable PNG, JPEG or TIFF image"))?;
    let (w, h) = (img.width(), img.height());
    if w == 0 || h == 0 {
        bail!("{what}: an empty image ({w}x{h})");
    }
    use image::DynamicImage as D;
    Ok(match img {
        D::ImageLuma8(g) => (w, h, g.into_raw().into_iter().map(u16::from).collect(), 8, false),
        D::ImageLuma16(g) => (w, h, g.into_raw(), 16, false),
        D::ImageLumaA8(_) | D::ImageRgb8(_) | D::ImageRgba8(_) => {
            (w, h, img.to_luma8().into_raw().into_iter().map(u16::from).collect(), 8, true)
        }
        other => (w, h, other.to_luma16().into_raw(), 16, true),
    })
}

/// Pascal-VOC objects from the text of an annotation file.
pub fn voc_labels(xml: &str, what: &str) -> Result<Vec<Label>> {
    fn inner<'a>(s: &'a str, tag: &str) -> Option<&'a str> {
        let open = format!("<{tag}>");
        let start = s.find(&open)? + open.len();
        let end = s[start..].find(&format!("</{tag}>"))? + start;
        Some(s[start..end].trim())
    }
    let mut out = Vec::new();
    for (i, chunk) in xml.split("<object>").skip(1).enumerate() {
        let obj =
            &chunk[..chunk.find("</object>").with_context(|| format!("{what}: object {} is not closed", i + 1))?];
        let class = inner(obj, "name").with_context(|| format!("{what}: object {} has no <name>", i + 1))?;
        let b = inner(obj, "bndbox").with_context(|| format!("{what}: object {} ({class}) has no <bndbox>", i + 1))?;
        let mut v = [0.0; 4];
        for (k, tag) in ["xmin", "ymin", "xmax", "ymax"].iter().enumerate() {
            let text = inner(b, tag).with_context(|| format!("{what}: object {} has no <{tag}>", i + 1))?;
            v[k] = text
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .with_context(|| format!("{what}: object {}: <{tag}> is '{text}', not a number", i + 1))?;
        }
        if v[2] < v[0] || v[3] < v[1] {
            bail!("{what}: object {} ({class}): xmax/ymax below xmin/ymin", i + 1);
        }
        out.push(Label {
            class: class.to_string(),
            bbox: [v[0] - 1.0, v[1] - 1.0, v[2] - v[0] + 1.0, v[3] - v[1] + 1.0],
        });
    }
    Ok(out)
}

/// A COCO file's labels by image file name (its base name).
pub fn coco_labels(text: &str, what: &str) -> Result<BTreeMap<String, Vec<Label>>> {
    #[derive(serde::Deserialize)]
    struct Img {
        id: u64,
        file_name: String,
    }
    #[derive(serde::Deserialize)]
    struct Ann {
        image_id: u64,
        category_id: u64,
        bbox: [f64; 4],
    }
    #[derive(serde::Deserialize)]
    struct Cat {
        id: u64,
        name: String,
    }
    #[derive(serde::Deserialize)]
    struct Coco {
        images: Vec<Img>,
        annotations: Vec<Ann>,
        categories: Vec<Cat>,
    }
    let c: Coco = serde_json::from_str(text).with_context(|| format!("{what}: not a COCO detection file"))?;
    let cats: BTreeMap<u64, &str> = c.categories.iter().map(|k| (k.id, k.name.as_str())).collect();
    let names: BTreeMap<u64, String> = c
        .images
        .iter()
        .map(|i| {
            (i.id, Path::new(&i.file_name).file_name().map_or(i.file_name.clone(), |n| n.to_string_lossy().into()))
        })
        .collect();
    let mut out: BTreeMap<String, Vec<Label>> = names.values().map(|n| (n.clone(), Vec::new())).collect();
    for a in &c.annotations {
        let name = names
            .get(&a.image_id)
            .with_context(|| format!("{what}: an annotation of image {} that is not listed", a.image_id))?;
        let class =
            cats.get(&a.category_id).with_context(|| format!("{what}: category {} is not listed", a.category_id))?;
        out.entry(name.clone()).or_default().push(Label { class: class.to_string(), bbox: a.bbox });
    }
    Ok(out)
}

/// The image files among `paths` (folders are listed, not recursed), sorted by name.
pub fn image_files(paths: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let is_image = |p: &Path| {
        p.extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| IMAGE_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
    };
    let mut out = Vec::new();
    for p in paths {
        if p.is_dir() {
            let entries = std::fs::read_dir(p).with_context(|| format!("listing {}", p.display()))?;
            let mut files: Vec<PathBuf> =
                entries.filter_map(|e| e.ok().map(|e| e.path())).filter(|f| is_image(f)).collect();
            files.sort();
            if files.is_empty() {
                bail!("{}: no PNG, JPEG or TIFF images in this folder", p.display());
            }
            out.extend(files);
        } else if p.is_file() {
            out.push(p.clone());
        } else {
            bail!("{}: no such file or folder", p.display());
        }
    }
    Ok(out)
}

/// A recording's thermal frames with their truth.
pub fn recording_frames(bytes: &[u8], what: &str) -> Result<Vec<InputImage>> {
    if !bytes.starts_with(mcap::MAGIC) {
        bail!("{what}: not an MCAP file (it does not start with the MCAP magic)");
    }
    #[derive(serde::Deserialize)]
    struct Obj {
        class: String,
        visible: bool,
        bbox_px: Option<[u32; 4]>,
    }
    #[derive(serde::Deserialize)]
    struct Truth {
        objects: Vec<Obj>,
    }
    let mut images: BTreeMap<u64, InputImage> = BTreeMap::new();
    let mut truths: BTreeMap<u64, Vec<Label>> = BTreeMap::new();
    for m in mcap::read::MessageStream::new(bytes).with_context(|| format!("reading {what}"))? {
        let m = m.with_context(|| format!("reading {what}"))?;
        match m.channel.topic.as_str() {
            "/thermal/image" => {
                let img: foxglove::messages::CompressedImage = foxglove::Decode::decode(m.data.as_ref())
                    .map_err(|e| anyhow::anyhow!("{what}: /thermal/image at log time {}: {e}", m.log_time))?;
                let at = format!("{what}: /thermal/image at log time {}", m.log_time);
                let (width, height, counts, bits, _) = decode(&img.data, &at)?;
                let name = format!("frame_{:06}", images.len());
                images.insert(m.log_time, InputImage { name, width, height, counts, bits, labels: None });
            }
            "/thermal/truth" => {
                let t: Truth = serde_json::from_slice(&m.data)
                    .with_context(|| format!("{what}: /thermal/truth at log time {}", m.log_time))?;
                let labels = t
                    .objects
                    .iter()
                    .filter(|o| o.visible)
                    .filter_map(|o| o.bbox_px.map(|b| Label { class: o.class.clone(), bbox: b.map(f64::from) }))
                    .collect();
                truths.insert(m.log_time, labels);
            }
            _ => {}
        }
    }
    if images.is_empty() {
        bail!("{what}: no /thermal/image frames (was the thermal camera recorded?)");
    }
    Ok(images
        .into_iter()
        .map(|(t, mut img)| {
            img.labels = truths.remove(&t);
            img
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn voc_boxes_become_coco_boxes_and_bad_ones_are_named() {
        let xml = "<annotation><object><name>Person</name><bndbox><xmin>383</xmin><ymin>202</ymin>\
                   <xmax>396</xmax><ymax>220</ymax></bndbox></object></annotation>";
        let l = voc_labels(xml, "a.xml").expect("parses");
        assert_eq!(l, vec![Label { class: "Person".into(), bbox: [382.0, 201.0, 14.0, 19.0] }]);
        assert!(l[0].is_person());
        let bad = xml.replace("396", "abc");
        let e = voc_labels(&bad, "a.xml").expect_err("not a number").to_string();
        assert!(e.contains("a.xml") && e.contains("xmax") && e.contains("abc"), "{e}");
        assert!(voc_labels("<object><name>x</name>", "b.xml").is_err());
    }

    #[test]
    fn coco_labels_are_found_by_file_name() {
        let text = r#"{"images":[{"id":3,"file_name":"images/val/f1.png"}],
            "annotations":[{"image_id":3,"category_id":1,"bbox":[1,2,3,4]}],
            "categories":[{"id":1,"name":"person"}]}"#;
        let m = coco_labels(text, "c.json").expect("parses");
        assert_eq!(m["f1.png"], vec![Label { class: "person".into(), bbox: [1.0, 2.0, 3.0, 4.0] }]);
        assert!(coco_labels("{}", "c.json").is_err());
    }

    #[test]
    fn an_image_that_is_not_one_is_an_error_naming_it() {
        let e = decode(b"not an image", "x.png").expect_err("garbage").to_string();
        assert!(e.contains("x.png"), "{e}");
    }
}
