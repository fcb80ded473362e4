//! The copilot's victim search as a run records and reports it:
//!
//! - `/copilot/thermal/image`: the normalized frame, false-coloured (iron), as the thesis's
//!   operator saw it (Fig. 46), at the thermal camera's record rate;
//! - `/copilot/thermal/detections`: `foxglove.ImageAnnotations` on those frames: every blob
//!   in yellow, image tracks in orange, confirmed ones (georeferenced) in red with their ids;
//! - `/copilot/victims` (`sartwin.Victims`, JSON): every victim track, once a second;
//! - `/copilot/victims/fix`: a `foxglove.LocationFix` per confirmed victim, once a second
//!   (`frame_id` = `victim/ID`, the covariance in ENU), for Foxglove's map;
//! - `/copilot/victims/scene`: a `foxglove.SceneUpdate` with a sphere and a label per
//!   confirmed victim in the world's NED frame;
//! - at the end, `victims.geojson` (RFC 7946 points, WGS84 longitude-latitude) and
//!   `victims.kml` (placemarks), the confirmed victims with their last estimates, and
//!   `victims.png` (the victims' true drift and the tracks' estimates over the vehicle's
//!   track).

use crate::recording::stamp;
use copilot::thermal::{FrameResult, Victim};
use foxglove::messages as fg;
use msgs::geo::LocalFrame;
use schemars::JsonSchema;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::Path;

/// One victim track as recorded.
#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct VictimMsg {
    /// Track id.
    pub id: u64,
    /// Latitude, deg.
    pub lat_deg: f64,
    /// Longitude, deg.
    pub lon_deg: f64,
    /// Velocity north, east, m/s.
    pub velocity_ne_mps: [f64; 2],
    /// Position sigmas north, east, m.
    pub sigma_ne_m: [f64; 2],
    /// Points fused.
    pub updates: u32,
    /// First seen, s since the run's start.
    pub first_seen_s: f64,
    /// Last seen, s.
    pub last_seen_s: f64,
    /// The highest raw thermal count it was seen at (`minimum_peak_counts`).
    pub peak_counts: u16,
    /// Reported.
    pub confirmed: bool,
}

/// `/copilot/victims`.
#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct VictimsMsg {
    /// Every track.
    pub victims: Vec<VictimMsg>,
}

impl From<&Victim> for VictimMsg {
    fn from(v: &Victim) -> VictimMsg {
        VictimMsg {
            id: v.id,
            lat_deg: v.position.lat_deg(),
            lon_deg: v.position.lon_deg(),
            velocity_ne_mps: v.velocity_ne_mps,
            sigma_ne_m: v.sigma_ne_m,
            updates: v.updates,
            first_seen_s: v.first_seen.as_secs_f64(),
            last_seen_s: v.time.as_secs_f64(),
            peak_counts: v.peak_counts,
            confirmed: v.confirmed,
        }
    }
}

fn color(r: f64, g: f64, b: f64) -> Option<fg::Color> {
    crate::recording::color(r, g, b, 1.0)
}

/// The detections of one frame as image annotations.
pub fn detections(result: &FrameResult, ns: u64) -> fg::ImageAnnotations {
    use fg::points_annotation::Type;
    let mut ann = fg::ImageAnnotations { timestamp: stamp(ns), ..Default::default() };
    let mut add = |bbox: [u32; 4], c: Option<fg::Color>, label: Option<String>| {
        let [x, y, w, h] = bbox.map(f64::from);
        let corners = [(x, y), (x + w, y), (x + w, y + h), (x, y + h)];
        ann.points.push(fg::PointsAnnotation {
            timestamp: stamp(ns),
            r#type: Type::LineLoop as i32,
            points: corners.iter().map(|&(x, y)| fg::Point2 { x, y }).collect(),
            outline_color: c,
            thickness: 1.0,
            ..Default::default()
        });
        if let Some(text) = label {
            ann.texts.push(fg::TextAnnotation {
                timestamp: stamp(ns),
                position: Some(fg::Point2 { x, y: (y - 2.0).max(0.0) }),
                text,
                font_size: 10.0,
                text_color: color(1.0, 1.0, 1.0),
                ..Default::default()
            });
        }
    };
    for b in &result.blobs {
        add(b.bbox, color(1.0, 1.0, 0.0), None);
    }
    for t in result.tracks.iter().filter(|t| t.missed == 0) {
        let victim = result.fixes.iter().find(|(id, _, _)| *id == t.id).map(|(_, _, v)| *v);
        let (c, label) = match (t.confirmed, victim) {
            (true, Some(v)) => (color(1.0, 0.1, 0.1), Some(format!("victim {v}"))),
            (true, None) => (color(1.0, 0.1, 0.1), Some(format!("track {}", t.id))),
            (false, _) => (color(1.0, 0.55, 0.0), None),
        };
        add(t.blob.bbox, c, label);
    }
    ann
}

/// A confirmed victim's `foxglove.LocationFix` (covariance ENU).
pub fn fix(v: &Victim, ns: u64) -> fg::LocationFix {
    let (sn, se) = (v.sigma_ne_m[0], v.sigma_ne_m[1]);
    fg::LocationFix {
        timestamp: stamp(ns),
        frame_id: format!("victim/{}", v.id),
        latitude: v.position.lat_deg(),
        longitude: v.position.lon_deg(),
        altitude: v.position.alt_m,
        position_covariance: vec![se * se, 0.0, 0.0, 0.0, sn * sn, 0.0, 0.0, 0.0, 1.0],
        position_covariance_type: fg::location_fix::PositionCovarianceType::DiagonalKnown as i32,
        ..Default::default()
    }
}

/// The confirmed victims as spheres with labels in the world's NED frame.
pub fn scene(victims: &[Victim], frame: &LocalFrame, ns: u64) -> fg::SceneUpdate {
    let confirmed: Vec<&Victim> = victims.iter().filter(|v| v.confirmed).collect();
    let at = |v: &Victim| {
        let p = frame.ned_from_lla(&v.position);
        fg::Pose {
            position: Some(fg::Vector3 { x: p.x, y: p.y, z: p.z }),
            orientation: Some(fg::Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 }),
        }
    };
    let spheres = confirmed
        .iter()
        .map(|v| fg::SpherePrimitive {
            pose: Some(at(v)),
            size: Some(fg::Vector3 { x: 1.5, y: 1.5, z: 1.5 }),
            color: color(1.0, 0.1, 0.1),
        })
        .collect();
    let texts = confirmed
        .iter()
        .map(|v| fg::TextPrimitive {
            pose: Some(at(v)),
            billboard: true,
            font_size: 14.0,
            scale_invariant: true,
            color: color(1.0, 1.0, 1.0),
            text: format!("victim {}", v.id),
        })
        .collect();
    let entity = fg::SceneEntity {
        timestamp: stamp(ns),
        frame_id: "ned".into(),
        id: "victims".into(),
        frame_locked: true,
        spheres,
        texts,
        ..Default::default()
    };
    fg::SceneUpdate { deletions: Vec::new(), entities: vec![entity] }
}

/// `victims.geojson`: the confirmed victims as a FeatureCollection of points.
pub fn write_geojson(path: &Path, victims: &[Victim]) -> anyhow::Result<()> {
    let features: Vec<serde_json::Value> = victims
        .iter()
        .filter(|v| v.confirmed)
        .map(|v| {
            serde_json::json!({
                "type": "Feature",
                "geometry": {"type": "Point", "coordinates": [v.position.lon_deg(), v.position.lat_deg()]},
                "properties": {
                    "id": v.id, "sigma_north_m": v.sigma_ne_m[0], "sigma_east_m": v.sigma_ne_m[1],
                    "velocity_north_mps": v.velocity_ne_mps[0], "velocity_east_mps": v.velocity_ne_mps[1],
                    "first_seen_s": v.first_seen.as_secs_f64(), "last_seen_s": v.time.as_secs_f64(),
                    "updates": v.updates,
                },
            })
        })
        .collect();
    let doc = serde_json::json!({"type": "FeatureCollection", "features": features});
    crate::outputs::write_whole(path, (serde_json::to_string_pretty(&doc)? + "\n").as_bytes())
}

/// `victims.kml`: one placemark per confirmed victim.
pub fn write_kml(path: &Path, victims: &[Victim], run_name: &str) -> anyhow::Result<()> {
    let mut k = String::from(
        "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<kml xmlns=\"http://www.opengis.net/kml/2.2\">\n<Document>\n",
    );
    let esc = |s: &str| s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;");
    let _ = writeln!(k, "  <name>{} victims</name>", esc(run_name));
    for v in victims.iter().filter(|v| v.confirmed) {
        let _ = writeln!(
            k,
            "  <Placemark>\n    <name>victim {}</name>\n    <description>+/- {:.1} m north, {:.1} m east; drifting {:.2} m/s north, {:.2} m/s east; first seen {:.1} s, last {:.1} s</description>\n    <Point><coordinates>{:.8},{:.8},0</coordinates></Point>\n  </Placemark>",
            v.id,
            v.sigma_ne_m[0],
            v.sigma_ne_m[1],
            v.velocity_ne_mps[0],
            v.velocity_ne_mps[1],
            v.first_seen.as_secs_f64(),
            v.time.as_secs_f64(),
            v.position.lon_deg(),
            v.position.lat_deg()
        );
    }
    k.push_str("</Document>\n</kml>\n");
    crate::outputs::write_whole(path, k.as_bytes())
}

/// How the victim search did against the truth (`summary.json` `search`).
///
/// A confirmed track belongs to the true victim nearest its last estimate (at the time of
/// that estimate) when within [`MATCH_RADIUS_M`]; a confirmed track near none is a false
/// one. A victim's track is the one of its tracks with the most points; its georeferencing
/// error is that track's final distance, its drift error the difference of that track's
/// velocity from the true drift.
#[derive(Debug, Clone, Default, Serialize)]
pub struct SearchSummary {
    /// Thermal frames processed.
    pub frames: u64,
    /// Frames with the detector on (above the minimum altitude, with a pose).
    pub frames_detecting: u64,
    /// Blobs detected in all.
    pub blobs: u64,
    /// Per true victim, in scenario order.
    pub victims: Vec<VictimOutcome>,
    /// Confirmed tracks near no true victim.
    pub false_tracks: u32,
    /// Confirmed tracks in all.
    pub confirmed_tracks: u32,
    /// Median georeferencing error of the confirmed victims, m.
    pub median_error_m: Option<f64>,
    /// Every georeferenced point against the nearest true victim at its time: median, m.
    pub point_error_median_m: Option<f64>,
    /// ... 95th percentile, m.
    pub point_error_p95_m: Option<f64>,
    /// Points farther than the match radius from every victim.
    pub points_unmatched: u64,
    /// First victim confirmed, s.
    pub first_confirmed_s: Option<f64>,
    /// Last of the victims confirmed (all of them confirmed), s.
    pub all_confirmed_s: Option<f64>,
    /// The lifejacket, when the gripper released it.
    pub lifejacket: Option<LifejacketOutcome>,
    /// The final tracks (for victims.geojson and victims.kml).
    #[serde(skip)]
    pub tracks: Vec<Victim>,
    /// Each true victim's path over the run: north, east at the start and at the end, m
    /// (for victims.png).
    #[serde(skip)]
    pub truth_paths: Vec<[[f64; 2]; 2]>,
    /// The confirmed tracks' final estimates, north, east (m), with whether each is false.
    #[serde(skip)]
    pub track_points: Vec<([f64; 2], bool)>,
}

/// Where the lifejacket fell against the victims (scored when it lands: the distance to
/// the nearest true victim then, on the water plane).
#[derive(Debug, Clone, Default, Serialize)]
pub struct LifejacketOutcome {
    /// When the gripper released it, s.
    pub released_s: f64,
    /// How long it fell, s.
    pub fall_s: f64,
    /// Its height above where it landed at the release, m.
    pub release_height_m: f64,
    /// Where it landed, north and east of the origin, m.
    pub landed_ne_m: [f64; 2],
    /// It landed in the water (else on a deck or a roof).
    pub in_water: bool,
    /// The nearest true victim when it landed (index in `[[thermal.victims]]`).
    pub victim: Option<usize>,
    /// Its horizontal distance from that victim, m.
    pub distance_m: Option<f64>,
    /// The nearest distractor (index in `[[thermal.distractors]]`) when it is nearer than
    /// every victim: the rescue went for a false track.
    pub distractor: Option<usize>,
    /// Its horizontal distance from that distractor, m.
    pub distractor_distance_m: Option<f64>,
}

/// One true victim's outcome.
#[derive(Debug, Clone, Default, Serialize)]
pub struct VictimOutcome {
    /// Index in `[[thermal.victims]]`.
    pub index: usize,
    /// Frames the camera saw it in (visible in the thermal truth).
    pub frames_visible: u64,
    /// Its track (the confirmed one of its with the most points), if any.
    pub track: Option<u64>,
    /// Points in that track.
    pub updates: u32,
    /// Confirmed tracks it has (more than one: the tracker lost it and began again).
    pub tracks: u32,
    /// When the first of its tracks was confirmed, s.
    pub first_seen_s: Option<f64>,
    /// Final distance from the truth, m.
    pub error_m: Option<f64>,
    /// |estimated - true drift|, m/s.
    pub drift_error_mps: Option<f64>,
    /// True drift speed, m/s.
    pub drift_mps: f64,
}

/// A confirmed track belongs to a victim within this distance.
pub const MATCH_RADIUS_M: f64 = 5.0;

/// Gathers the search's outputs during a run.
pub struct SearchStats {
    truth: Vec<sensors_sim::thermal::VictimSpec>,
    distractors: Vec<sensors_sim::thermal::DistractorSpec>,
    frame: LocalFrame,
    summary: SearchSummary,
    point_errors: Vec<f64>,
    confirmed_at: std::collections::BTreeMap<u64, f64>,
}

impl SearchStats {
    /// For the scenario's victims and distractors (where a lifejacket dropped onto a false
    /// track is told) in the world frame `frame`.
    pub fn new(
        truth: Vec<sensors_sim::thermal::VictimSpec>,
        distractors: Vec<sensors_sim::thermal::DistractorSpec>,
        frame: LocalFrame,
    ) -> SearchStats {
        let victims = (0..truth.len()).map(|index| VictimOutcome { index, ..Default::default() }).collect();
        SearchStats {
            truth,
            distractors,
            frame,
            summary: SearchSummary { victims, ..Default::default() },
            point_errors: Vec::new(),
            confirmed_at: Default::default(),
        }
    }

    /// Victim `i`'s true position at `t_s`.
    fn truth_at(&self, i: usize, t_s: f64) -> msgs::geo::Lla {
        let [n, e, u] = self.truth[i].position_at(t_s);
        self.frame.lla_from_ned(&nalgebra::Vector3::new(n, e, -u))
    }

    /// The nearest true victim to `p` at `t_s`, with its distance.
    fn nearest(&self, p: &msgs::geo::Lla, t_s: f64) -> Option<(usize, f64)> {
        (0..self.truth.len())
            .map(|i| (i, msgs::geo::haversine_m(p, &self.truth_at(i, t_s))))
            .min_by(|a, b| a.1.total_cmp(&b.1))
    }

    /// The lifejacket landed (`None`: on nothing within two minutes of falling); only the
    /// first counts (the vehicle carries one). Returns the text for the run's events.
    pub fn lifejacket(
        &mut self,
        released_s: f64,
        release_p: &nalgebra::Vector3<f64>,
        l: Option<sim::payload::Landing>,
    ) -> String {
        if self.summary.lifejacket.is_some() {
            return "payload: the gripper opened again, with nothing left in it".into();
        }
        let Some(l) = l else {
            self.summary.lifejacket = Some(LifejacketOutcome { released_s, ..Default::default() });
            return "payload: the lifejacket fell onto nothing".into();
        };
        let t = released_s + l.fall_s;
        // The nearest of some positions (north, east, up) to where it landed: index, distance.
        let nearest_of = |at: &mut dyn Iterator<Item = [f64; 3]>| {
            at.map(|[n, e, _]| (n - l.p_in_ned.x).hypot(e - l.p_in_ned.y))
                .enumerate()
                .min_by(|a, b| a.1.total_cmp(&b.1))
        };
        let nearest = nearest_of(&mut self.truth.iter().map(|v| v.position_at(t)));
        let distractor = nearest_of(&mut self.distractors.iter().map(|d| d.position_at(t)))
            .filter(|(_, d)| nearest.is_none_or(|v| *d < v.1));
        let o = LifejacketOutcome {
            distractor: distractor.map(|d| d.0),
            distractor_distance_m: distractor.map(|d| d.1),
            released_s,
            fall_s: l.fall_s,
            release_height_m: l.p_in_ned.z - release_p.z,
            landed_ne_m: [l.p_in_ned.x, l.p_in_ned.y],
            in_water: l.in_water,
            victim: nearest.map(|n| n.0),
            distance_m: nearest.map(|n| n.1),
        };
        let nearer = distractor.map_or(String::new(), |(i, d)| format!(" ({d:.2} m from distractor {i})"));
        let text = match nearest {
            Some((i, d)) => format!(
                "payload: the lifejacket landed {} {d:.2} m from victim {i}{nearer}, {:.1} s after its release from {:.1} m",
                if l.in_water { "in the water" } else { "on a surface" },
                l.fall_s,
                o.release_height_m
            ),
            None => "payload: the lifejacket landed, with no victim in the scene".into(),
        };
        self.summary.lifejacket = Some(o);
        text
    }

    /// One frame's truth: which victims (instances 1..) the camera saw.
    pub fn seen(&mut self, objects: &[sensors_sim::thermal::ObjectTruth]) {
        for o in objects.iter().filter(|o| o.visible) {
            if let Some(v) = self.summary.victims.get_mut(o.instance as usize - 1).filter(|_| o.instance >= 1) {
                v.frames_visible += 1;
            }
        }
    }

    /// One frame's search output.
    pub fn output(&mut self, th: &copilot::ThermalOutput) {
        let r = &th.result;
        self.summary.frames += 1;
        self.summary.frames_detecting += u64::from(!r.gated);
        self.summary.blobs += r.blobs.len() as u64;
        let t = r.time.as_secs_f64();
        for (_, f, _) in &r.fixes {
            match self.nearest(&f.position, t) {
                Some((_, d)) if d <= MATCH_RADIUS_M => self.point_errors.push(d),
                _ => self.summary.points_unmatched += 1,
            }
        }
        for v in th.victims.iter().filter(|v| v.confirmed) {
            self.confirmed_at.entry(v.id).or_insert(t);
        }
        self.summary.tracks.clone_from(&th.victims);
    }

    /// The figures at the end of the run (`end_s`: its length).
    pub fn finish(mut self, end_s: f64) -> SearchSummary {
        let confirmed: Vec<Victim> = self.summary.tracks.iter().filter(|v| v.confirmed).copied().collect();
        self.summary.confirmed_tracks = confirmed.len() as u32;
        let ne = |p: [f64; 3]| [p[0], p[1]];
        self.summary.truth_paths =
            self.truth.iter().map(|v| [ne(v.position_at(0.0)), ne(v.position_at(end_s))]).collect();
        for v in &confirmed {
            let t = v.time.as_secs_f64();
            let p = self.frame.ned_from_lla(&v.position);
            let matched = self.nearest(&v.position, t).is_some_and(|(_, d)| d <= MATCH_RADIUS_M);
            self.summary.track_points.push(([p.x, p.y], !matched));
            match self.nearest(&v.position, t) {
                Some((i, d)) if d <= MATCH_RADIUS_M => {
                    let drift = self.truth[i].drift_ne_mps;
                    let dv = (v.velocity_ne_mps[0] - drift[0]).hypot(v.velocity_ne_mps[1] - drift[1]);
                    let o = &mut self.summary.victims[i];
                    if o.updates < v.updates {
                        (o.track, o.error_m, o.drift_error_mps, o.updates) = (Some(v.id), Some(d), Some(dv), v.updates);
                    }
                    let first = self.confirmed_at.get(&v.id).copied();
                    o.first_seen_s = match (o.first_seen_s, first) {
                        (Some(a), Some(b)) => Some(a.min(b)),
                        (a, b) => a.or(b),
                    };
                    o.tracks += 1;
                }
                _ => self.summary.false_tracks += 1,
            }
        }
        for o in self.summary.victims.iter_mut() {
            let d = self.truth[o.index].drift_ne_mps;
            o.drift_mps = d[0].hypot(d[1]);
        }
        let mut errors: Vec<f64> = self.summary.victims.iter().filter_map(|o| o.error_m).collect();
        self.summary.median_error_m = median(&mut errors);
        self.summary.point_error_median_m = median(&mut self.point_errors.clone());
        self.summary.point_error_p95_m = percentile(&mut self.point_errors, 0.95);
        let firsts: Vec<f64> = self.summary.victims.iter().filter_map(|o| o.first_seen_s).collect();
        self.summary.first_confirmed_s = firsts.iter().copied().reduce(f64::min);
        let all = firsts.len() == self.summary.victims.len() && !firsts.is_empty();
        self.summary.all_confirmed_s = all.then(|| firsts.iter().copied().fold(0.0, f64::max));
        self.summary
    }
}

/// `victims.png`: the vehicle's track, each victim's true drift over the run (grey line from
/// a hollow circle at the start to a dot at the end), and the confirmed tracks' final
/// estimates (red crosses; black ones are false tracks), north up.
pub fn write_plot(path: &Path, d: &crate::stats::RunData, s: &SearchSummary) -> anyhow::Result<()> {
    use crate::outputs::plot_err;
    use plotters::prelude::*;
    crate::outputs::register_font();
    let root = BitMapBackend::new(path, (800, 800)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_err)?;
    let mut xs: Vec<f64> = d.samples.iter().map(|p| p.p[1]).collect();
    let mut ys: Vec<f64> = d.samples.iter().map(|p| p.p[0]).collect();
    for p in s.truth_paths.iter().flatten().chain(s.track_points.iter().map(|(p, _)| p)) {
        xs.push(p[1]);
        ys.push(p[0]);
    }
    let range = |v: &[f64]| {
        (v.iter().copied().fold(f64::INFINITY, f64::min), v.iter().copied().fold(f64::NEG_INFINITY, f64::max))
    };
    let ((x0, x1), (y0, y1)) = (range(&xs), range(&ys));
    if !(x0.is_finite() && y0.is_finite()) {
        return Ok(());
    }
    let half = ((x1 - x0).max(y1 - y0) / 2.0).max(5.0) * 1.1;
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    let confirmed = s.victims.iter().filter(|v| v.track.is_some()).count();
    let caption = format!(
        "{}: victims ({confirmed}/{} confirmed, median error {}, {} false tracks)",
        d.scenario,
        s.victims.len(),
        s.median_error_m.map_or("-".into(), |e| format!("{e:.2} m")),
        s.false_tracks
    );
    let mut c = ChartBuilder::on(&root)
        .caption(caption, ("sans-serif", 18))
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(cx - half..cx + half, cy - half..cy + half)
        .map_err(plot_err)?;
    c.configure_mesh().x_desc("east (m)").y_desc("north (m)").draw().map_err(plot_err)?;
    c.draw_series(LineSeries::new(d.samples.iter().map(|p| (p.p[1], p.p[0])), BLUE.mix(0.5)))
        .map_err(plot_err)?
        .label("vehicle")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.mix(0.5)));
    for [a, b] in &s.truth_paths {
        c.draw_series(LineSeries::new([(a[1], a[0]), (b[1], b[0])], BLACK.mix(0.4).stroke_width(2)))
            .map_err(plot_err)?;
        c.draw_series([Circle::new((a[1], a[0]), 4, BLACK.mix(0.5))]).map_err(plot_err)?;
    }
    c.draw_series(s.truth_paths.iter().map(|[_, b]| Circle::new((b[1], b[0]), 4, BLACK.mix(0.6).filled())))
        .map_err(plot_err)?
        .label("victim at the end (truth)")
        .legend(|(x, y)| Circle::new((x + 10, y), 4, BLACK.mix(0.6).filled()));
    c.draw_series(
        s.track_points.iter().map(|(p, f)| Cross::new((p[1], p[0]), 6, if *f { BLACK } else { RED }.stroke_width(2))),
    )
    .map_err(plot_err)?
    .label("confirmed track (black: false)")
    .legend(|(x, y)| Cross::new((x + 10, y), 5, RED.stroke_width(2)));
    c.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(plot_err)?;
    root.present().map_err(plot_err)?;
    Ok(())
}

fn median(v: &mut [f64]) -> Option<f64> {
    percentile(v, 0.5)
}

fn percentile(v: &mut [f64], q: f64) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let k = ((v.len() - 1) as f64 * q).round() as usize;
    Some(v[k])
}

#[cfg(test)]
mod tests {
    use super::*;
    use copilot::thermal::{Scaling, Victim};
    use msgs::SimTime;
    use msgs::geo::Lla;
    use sensors_sim::thermal::{Clothing, VictimPose, VictimSpec};

    fn spec(n: f64, e: f64, drift: [f64; 2]) -> VictimSpec {
        VictimSpec {
            position_neu_m: [n, e, 0.0],
            yaw_deg: 0.0,
            pose: VictimPose::Floating,
            clothing: Clothing::Medium,
            submersion: 0.5,
            skin_c: 33.5,
            drift_ne_mps: drift,
        }
    }

    fn track(frame: &LocalFrame, id: u64, ne: [f64; 2], v: [f64; 2], updates: u32, t_s: f64) -> Victim {
        Victim {
            id,
            position: frame.lla_from_ned(&nalgebra::Vector3::new(ne[0], ne[1], 0.0)),
            velocity_ne_mps: v,
            sigma_ne_m: [1.0, 1.0],
            updates,
            first_seen: SimTime::ZERO,
            time: SimTime::from_secs_f64(t_s),
            peak_counts: 5000,
            confirmed: updates >= 3,
        }
    }

    #[test]
    fn tracks_are_matched_to_victims_where_they_were_and_the_rest_are_false() {
        let frame = LocalFrame::new(Lla::from_deg(42.0, 3.0, 0.0));
        let mut st = SearchStats::new(vec![spec(0.0, 0.0, [0.0, 0.5]), spec(40.0, 0.0, [0.0, 0.0])], Vec::new(), frame);
        // At 20 s victim 0 has drifted 10 m east. Its main track (50 points) is 1 m off with a
        // 0.1 m/s drift error; a second short track of it (4 points) is 0.5 m off; a third
        // track sits where victim 0 *started* (a false one: nothing is there at 20 s); one
        // unconfirmed track is not counted at all. Victim 1 has no track.
        let victims = vec![
            track(&frame, 1, [0.0, 11.0], [0.0, 0.4], 50, 20.0),
            track(&frame, 2, [0.5, 10.0], [0.0, 0.0], 4, 20.0),
            track(&frame, 3, [0.0, 0.0], [0.0, 0.0], 9, 20.0),
            track(&frame, 4, [40.0, 0.0], [0.0, 0.0], 2, 20.0),
        ];
        let result = FrameResult {
            time: SimTime::from_secs_f64(20.0),
            mono8: Vec::new(),
            scaling: Scaling { lowest: 0, highest: 0, mean: 0.0, alpha: 0.0, beta: 0.0 },
            blobs: Vec::new(),
            tracks: Vec::new(),
            fixes: Vec::new(),
            gated: false,
        };
        st.output(&copilot::ThermalOutput { result, victims, plane_alt_m: 0.0, width: 640, height: 512 });
        let s = st.finish(20.0);
        assert_eq!((s.confirmed_tracks, s.false_tracks), (3, 1));
        let v0 = &s.victims[0];
        assert_eq!((v0.track, v0.tracks, v0.updates), (Some(1), 2, 50), "{v0:?}");
        assert!(
            (v0.error_m.expect("matched") - 1.0).abs() < 0.01
                && (v0.drift_error_mps.expect("drift") - 0.1).abs() < 1e-9
        );
        assert_eq!(s.victims[1].track, None);
        assert!((s.median_error_m.expect("one") - 1.0).abs() < 0.01);
        assert_eq!(s.all_confirmed_s, None);
    }
}
