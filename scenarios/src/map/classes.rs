//! The map's classification (thesis 4.7, [`copilot::mapping::classify`]) in a run or a
//! `sartwin map`: the training samples from the operator's regions, the classified map's
//! files, and its accuracy against the world's truth.
//!
//! **Samples** (`[copilot.classify] samples`): regions the operator outlines on the map,
//! each a polygon (north-east of the origin, m) and its class, as the thesis's user "defines
//! a region and assigns it to the desired class". The map's pixels inside them are the
//! samples (at most 20,000 a class, evenly strided).
//!
//! **Truth** (evaluation only): the class of the surface each map pixel shows. A flat-ground
//! mosaic shows at a ground point what its main image (the one the blend weighs most) saw
//! along the ray to it, which over a roof or a heap is the roof or the heap, displaced: so
//! the ray from that image's *true* camera, through the pixel the map's pose projects the
//! point to, is cast against the world's prisms (boxes, buildings, extrusions; their
//! materials) and the ground, and the first surface's material gives the class
//! ([`class_of_material`]). Pixels whose material has no class (people, engines) are not
//! counted. The accuracy is over a regular subsample of the map (at most 250,000 pixels).

use super::{CameraPose, Map, Mapper};
use crate::schema::Scenario;
use anyhow::Result;
use copilot::mapping::classify::{Class, ClassStats, Classifier, ClassifyParams};
use msgs::geo::{Lla, LocalFrame};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// One training region.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SampleRegion {
    /// Its class.
    pub class: Class,
    /// Its outline, north-east of the origin, m (at least three vertices).
    pub polygon_ne_m: Vec<[f64; 2]>,
}

/// `[copilot.classify]`: the map's classification.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClassifySpec {
    /// The operator's training regions.
    pub samples: Vec<SampleRegion>,
    /// The classifier's thresholds and morphology.
    pub params: ClassifyParams,
}

/// The class a material's surface belongs to (thesis 4.7's regions): grass and foliage are
/// vegetation; concrete, asphalt, road paint, steel (vehicles) and the default grey are
/// concrete (streets, grey roofs); metal roofs, wood and decks are houses (coloured roofs);
/// sand, gravel, rubble and rock are soil (bare ground, debris); water is water; people and
/// machinery have none.
pub fn class_of_material(name: &str) -> Option<Class> {
    Some(match name {
        "grass" | "foliage" => Class::Vegetation,
        "concrete" | "asphalt" | "road_paint" | "steel" | "default" => Class::Concrete,
        "metal_roof" | "wood" | "ship_deck" => Class::Houses,
        "sand" | "gravel" | "rubble" | "rock" => Class::Soil,
        "water" => Class::Water,
        _ => return None,
    })
}

/// `summary.json`'s `run.map.classes`.
#[derive(Debug, Clone, Serialize)]
pub struct ClassSummary {
    /// The learned classes.
    pub stats: Vec<ClassStats>,
    /// Map pixels compared with the truth.
    pub compared: u64,
    /// Fraction classified right.
    pub accuracy: f64,
    /// Counts: row the true class, column the map's, in `vegetation, concrete, houses,
    /// soil, water` order.
    pub confusion: [[u64; 5]; 5],
}

/// A vertical prism of the world: footprint, top height (m up) and material.
struct Prism {
    footprint: Vec<[f64; 2]>,
    top_m: f64,
    class: Option<Class>,
}

fn rectangle(c: [f64; 2], size: [f64; 2], yaw_deg: f64) -> Vec<[f64; 2]> {
    let (s, k) = yaw_deg.to_radians().sin_cos();
    [(1.0, 1.0), (1.0, -1.0), (-1.0, -1.0), (-1.0, 1.0)]
        .iter()
        .map(|(a, b)| {
            let (dn, de) = (a * size[0] / 2.0, b * size[1] / 2.0);
            [c[0] + k * dn - s * de, c[1] + s * dn + k * de]
        })
        .collect()
}

fn prisms(s: &Scenario) -> Vec<Prism> {
    let w = &s.world;
    let mut out = Vec::new();
    for b in &w.boxes {
        let footprint = rectangle([b.center_neu_m[0], b.center_neu_m[1]], [b.size_m[0], b.size_m[1]], b.yaw_deg);
        out.push(Prism {
            footprint,
            top_m: b.center_neu_m[2] + b.size_m[2] / 2.0,
            class: class_of_material(&b.material),
        });
    }
    for b in &w.buildings {
        let footprint = rectangle(b.center_ne_m, b.size_m, b.yaw_deg);
        out.push(Prism { footprint, top_m: b.height_m, class: class_of_material(&b.material) });
    }
    for e in &w.extrusions {
        out.push(Prism {
            footprint: e.footprint_ne_m.clone(),
            top_m: e.height_m,
            class: class_of_material(&e.material),
        });
    }
    out
}

fn inside(poly: &[[f64; 2]], p: [f64; 2]) -> bool {
    let mut odd = false;
    let mut j = poly.len() - 1;
    for i in 0..poly.len() {
        let (a, b) = (poly[i], poly[j]);
        if (a[1] > p[1]) != (b[1] > p[1]) && p[0] < (b[0] - a[0]) * (p[1] - a[1]) / (b[1] - a[1]) + a[0] {
            odd = !odd;
        }
        j = i;
    }
    odd
}

/// The class of the first surface the ray `c + t d` (world NED) meets.
fn first_surface(prisms: &[Prism], ground: Option<Class>, c: &Vector3<f64>, d: &Vector3<f64>) -> Option<Class> {
    let up = |t: f64| -(c.z + t * d.z);
    let mut best = (if d.z > 0.0 { -c.z / d.z } else { f64::INFINITY }, ground);
    for p in prisms.iter().filter(|p| p.top_m > 0.0) {
        if d.z > 0.0 {
            let t = (-p.top_m - c.z) / d.z;
            if t > 0.0 && t < best.0 && inside(&p.footprint, [c.x + t * d.x, c.y + t * d.y]) {
                best = (t, p.class);
            }
        }
        for (k, a) in p.footprint.iter().enumerate() {
            let b = p.footprint[(k + 1) % p.footprint.len()];
            // c + t d (north-east) = a + u (b - a).
            let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
            let det = d.x * (-ey) + ex * d.y;
            if det.abs() < 1e-12 {
                continue;
            }
            let (rx, ry) = (a[0] - c.x, a[1] - c.y);
            let t = (rx * (-ey) + ex * ry) / det;
            let u = (d.x * ry - d.y * rx) / det;
            if t > 0.0 && t < best.0 && (0.0..=1.0).contains(&u) && (0.0..=p.top_m).contains(&up(t)) {
                best = (t, p.class);
            }
        }
    }
    best.1
}

/// The samples the regions give on the map.
fn samples(spec: &ClassifySpec, map: &Map, world: &LocalFrame) -> Vec<(Class, [u8; 3])> {
    let g = &map.mosaic.grid;
    let mut per: BTreeMap<Class, Vec<[u8; 3]>> = BTreeMap::new();
    for row in 0..g.height {
        for col in 0..g.width {
            let px = &map.mosaic.rgba[(row * g.width + col) * 4..][..4];
            if px[3] == 0 {
                continue;
            }
            let [lat, lon] = g.lat_lon([col as f64 + 0.5, row as f64 + 0.5]);
            let ne = world.ned_from_lla(&Lla::from_deg(lat, lon, world.origin().alt_m));
            if let Some(r) = spec.samples.iter().find(|r| inside(&r.polygon_ne_m, [ne.x, ne.y])) {
                per.entry(r.class).or_default().push([px[0], px[1], px[2]]);
            }
        }
    }
    let mut out = Vec::new();
    for (class, v) in per {
        let stride = v.len().div_ceil(20_000).max(1);
        out.extend(v.into_iter().step_by(stride).map(|rgb| (class, rgb)));
    }
    out
}

/// The truth at one map pixel (see the module docs).
fn truth_at(
    mapper: &Mapper,
    map: &Map,
    truth: &BTreeMap<u64, CameraPose>,
    prisms: &[Prism],
    ground: Option<Class>,
    lat_lon: [f64; 2],
) -> Option<Class> {
    let cam = mapper.camera();
    let k = &cam.pinhole;
    let shown = map.frame.ned_from_lla(&Lla::from_deg(lat_lon[0], lat_lon[1], map.report.plane_alt_m));
    let [n, e] = map.plane_point([shown.x, shown.y]);
    let g = Vector3::new(n, e, shown.z);
    let mut best: Option<(f64, usize, [f64; 2])> = None;
    for (i, pose) in &map.cameras {
        let Some(px) = cam.distortion.project(k, &(pose.camera_from_ned * (g - pose.position_ned_m)), 0.1) else {
            continue;
        };
        let edge = px[0].min(px[1]).min(f64::from(k.width_px) - 1.0 - px[0]).min(f64::from(k.height_px) - 1.0 - px[1]);
        let w = copilot::mapping::mosaic::weight(edge, g.z - pose.position_ned_m.z, (g - pose.position_ned_m).norm());
        if edge >= 0.0 && best.is_none_or(|b| w > b.0) {
            best = Some((w, *i, px));
        }
    }
    let (_, i, px) = best?;
    let t = truth.get(&mapper.shots()[i].time.0)?;
    let d = t.camera_from_ned.transpose() * cam.distortion.ray(k, px);
    first_surface(prisms, ground, &t.position_ned_m, &d)
}

/// Classifies the map with the regions' samples: the classified RGBA layers (alpha 0 where
/// the map has none), and with the truth its accuracy.
pub fn classify(
    s: &Scenario,
    spec: &ClassifySpec,
    world: &LocalFrame,
    truth: &BTreeMap<u64, CameraPose>,
    mapper: &Mapper,
    map: &Map,
) -> Result<(Vec<u8>, ClassSummary)> {
    let classifier = Classifier::learn(&samples(spec, map, world), spec.params)
        .map_err(|e| anyhow::anyhow!("copilot.classify: {e}"))?;
    let g = &map.mosaic.grid;
    let classes = classifier.classify(&map.mosaic.rgba, g.width, g.height, map.report.gsd_m);
    let rgba: Vec<u8> = classes
        .iter()
        .flat_map(|c| {
            c.map_or([0, 0, 0, 0], |c| {
                let [r, g, b] = c.colour();
                [r, g, b, 255]
            })
        })
        .collect();
    let prisms = prisms(s);
    let ground = class_of_material(&s.world.ground_material);
    let step = ((g.width * g.height) as f64 / 250_000.0).sqrt().ceil().max(1.0) as usize;
    let mut confusion = [[0u64; 5]; 5];
    for row in (0..g.height).step_by(step) {
        for col in (0..g.width).step_by(step) {
            let Some(got) = classes[row * g.width + col] else { continue };
            let at = g.lat_lon([col as f64 + 0.5, row as f64 + 0.5]);
            if let Some(want) = truth_at(mapper, map, truth, &prisms, ground, at) {
                confusion[want.index()][got.index()] += 1;
            }
        }
    }
    let compared: u64 = confusion.iter().flatten().sum();
    let right: u64 = (0..5).map(|k| confusion[k][k]).sum();
    let summary = ClassSummary {
        stats: classifier.stats.clone(),
        compared,
        accuracy: right as f64 / compared.max(1) as f64,
        confusion,
    };
    Ok((rgba, summary))
}
