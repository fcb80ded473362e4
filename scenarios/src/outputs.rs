//! Run outputs besides the MCAP file: `summary.json`, `truth.tum` (TUM trajectory format:
//! `t x y z qx qy qz qw`, NED metres), `track.png` (top-down track with waypoints and home)
//! and `altitude_speed.png`, plus the terminal summary table.

use crate::eval::Check;
use crate::stats::{RunData, Sample};
use anyhow::Context;
use plotters::prelude::*;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// What a run folder holds (and what a new run of the same scenario replaces).
pub const RUN_FILES: [&str; 31] = [
    "run.mcap",
    "run.incomplete.mcap",
    "summary.json",
    "truth.tum",
    "truth.tum.partial",
    "estimate.tum",
    "estimate.tum.partial",
    "track.png",
    "altitude_speed.png",
    "gnss.png",
    "sky.png",
    "nav_errors.png",
    "nav.csv",
    "nav.partial",
    "victims.geojson",
    "victims.kml",
    "victims.png",
    "victims.partial",
    "map.png",
    "map.tif",
    "map.kml",
    "map.json",
    "map.partial",
    "classes.png",
    "classes.tif",
    "classes.partial",
    "thermal_map.png",
    "thermal_map.tif",
    "thermal_map.kml",
    "thermal_map.json",
    "thermal_map.partial",
];

/// Makes `dir` ready for a run of scenario `name`: a missing or empty folder is used as is;
/// a previous run's outputs are removed first (so a GNSS plot of an earlier run never sits
/// beside a run without GNSS) when that run was of the same scenario, or with `force`; any
/// other non-empty folder is refused rather than mixed into. Only [`RUN_FILES`] are ever
/// removed.
pub fn prepare_run_dir(dir: &Path, name: &str, force: bool) -> anyhow::Result<()> {
    let Ok(entries) = std::fs::read_dir(dir) else { return Ok(()) };
    let names: Vec<String> =
        entries.filter_map(|e| e.ok()).map(|e| e.file_name().to_string_lossy().into_owned()).collect();
    if names.is_empty() {
        return Ok(());
    }
    let foreign: Vec<&str> = names.iter().map(String::as_str).filter(|n| !RUN_FILES.contains(n)).collect();
    let previous = std::fs::read_to_string(dir.join("summary.json"))
        .ok()
        .and_then(|s| serde_json::from_str::<serde_json::Value>(&s).ok())
        .and_then(|v| v["run"]["scenario"].as_str().map(str::to_string));
    let same = previous.as_deref() == Some(name) && foreign.is_empty();
    if !same && !force {
        let why = match (&previous, foreign.is_empty()) {
            (Some(p), true) => format!("it holds a run of scenario '{p}'"),
            (_, false) => {
                format!("it holds other files ({})", foreign.iter().take(3).copied().collect::<Vec<_>>().join(", "))
            }
            (None, true) => "it holds run outputs without a summary (an interrupted run?)".to_string(),
        };
        anyhow::bail!(
            "--out {}: {why}; give a new or empty folder, or --force to replace the run outputs in it",
            dir.display()
        );
    }
    for n in RUN_FILES {
        let p = dir.join(n);
        if p.is_file() {
            std::fs::remove_file(&p).with_context(|| format!("removing the previous {}", p.display()))?;
        }
    }
    Ok(())
}

/// Writes `path` whole or not at all: into a temporary file beside it, renamed over it once
/// written (a full disk leaves no half summary that reads as a result).
pub fn write_whole(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    let tmp = path.with_extension("partial");
    let written = std::fs::write(&tmp, bytes).and_then(|()| std::fs::rename(&tmp, path));
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    written.with_context(|| format!("writing {}", path.display()))
}

/// Writes summary.json.
pub fn write_summary(dir: &Path, d: &RunData, checks: &[Check], passed: bool) -> anyhow::Result<()> {
    let v = serde_json::json!({"passed": passed, "checks": checks, "run": d, "gnss": d.gnss_stats(),
        "real_time_factor": if d.wall_time_s > 0.0 { d.sim_time_s / d.wall_time_s } else { 0.0 }});
    let path = dir.join("summary.json");
    write_whole(&path, serde_json::to_string_pretty(&v)?.as_bytes())
}

/// The truth trajectory in TUM format (`truth.tum`), written as the run goes, at the full
/// recording rate whatever the run's length: lines go to `truth.tum.partial`, renamed to
/// `truth.tum` by [`TumWriter::finish`]; dropped unfinished (a failed run), the partial file
/// is removed, so no truncated trajectory reads as a result.
pub struct TumWriter {
    out: Option<std::io::BufWriter<std::fs::File>>,
    tmp: PathBuf,
    path: PathBuf,
    error: Option<std::io::Error>,
    line: String,
}

impl TumWriter {
    /// Starts `dir/truth.tum.partial`.
    pub fn create(dir: &Path) -> anyhow::Result<TumWriter> {
        TumWriter::create_named(dir, "truth.tum")
    }

    /// Starts `dir/NAME.partial` (`estimate.tum`: the copilot's estimate).
    pub fn create_named(dir: &Path, name: &str) -> anyhow::Result<TumWriter> {
        let path = dir.join(name);
        let tmp = path.with_extension("tum.partial");
        let file = std::fs::File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        Ok(TumWriter { out: Some(std::io::BufWriter::new(file)), tmp, path, error: None, line: String::new() })
    }

    /// One line: `t x y z qx qy qz qw` (NED metres). The first write error is kept for
    /// [`TumWriter::finish`].
    pub fn push(&mut self, p: &Sample) {
        use std::io::Write as _;
        let (Some(out), None) = (self.out.as_mut(), &self.error) else { return };
        self.line.clear();
        // `{:.6}` for the time and position, `{:.9}` for the quaternion.
        for (k, (x, d)) in
            [p.t_s, p.p[0], p.p[1], p.p[2]].map(|x| (x, 6)).into_iter().chain(p.q.map(|x| (x, 9))).enumerate()
        {
            if k > 0 {
                self.line.push(' ');
            }
            crate::decimal::push(&mut self.line, x, d);
        }
        self.line.push('\n');
        if let Err(e) = out.write_all(self.line.as_bytes()) {
            self.error = Some(e);
        }
    }

    /// Flushes and renames the file to its name; an error names the file.
    pub fn finish(mut self) -> anyhow::Result<()> {
        let out = self.out.take();
        let done = match (self.error.take(), out) {
            (Some(e), _) => Err(e),
            (None, Some(out)) => out.into_inner().map_err(|e| e.into_error()).and_then(|f| f.sync_data()),
            (None, None) => Ok(()),
        }
        .and_then(|()| std::fs::rename(&self.tmp, &self.path));
        if done.is_err() {
            let _ = std::fs::remove_file(&self.tmp);
        }
        done.with_context(|| format!("writing {}", self.path.display()))
    }
}

impl Drop for TumWriter {
    fn drop(&mut self) {
        if self.out.take().is_some() {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// Plotters' errors carry the backend's error type; turn them into ours.
pub(crate) fn plot_err<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow::anyhow!("{e}")
}

/// A time series thinned for a plot `columns` pixels wide over `span` (its x, time,
/// increasing): in each pixel column its lowest and highest points, in their order, which
/// draws the same line at that resolution (a column's vertical span is what its pixels
/// show) with at most two points a column (a 122 s flight's 6000 estimates in the 1000
/// pixel `nav_errors.png`: under 1900 points a line). Points outside `span` or not finite
/// are dropped.
pub(crate) fn thin_for_plot(
    points: impl Iterator<Item = (f64, f64)>,
    span: &std::ops::Range<f64>,
    columns: usize,
) -> Vec<(f64, f64)> {
    let (width, columns) = (span.end - span.start, columns.max(1));
    let mut out = Vec::new();
    let close = |out: &mut Vec<(f64, f64)>, lo: (f64, f64), hi: (f64, f64)| {
        let (a, b) = if lo.0 <= hi.0 { (lo, hi) } else { (hi, lo) };
        out.push(a);
        if b != a {
            out.push(b);
        }
    };
    // The open column, its lowest and its highest point.
    type Column = (usize, (f64, f64), (f64, f64));
    let mut open: Option<Column> = None;
    for (x, y) in points {
        if !(x.is_finite() && y.is_finite() && span.contains(&x)) {
            continue;
        }
        let c = (((x - span.start) / width * columns as f64) as usize).min(columns - 1);
        match &mut open {
            Some((k, lo, hi)) if *k == c => {
                if y < lo.1 {
                    *lo = (x, y);
                } else if y > hi.1 {
                    *hi = (x, y);
                }
            }
            _ => {
                if let Some((_, lo, hi)) = open.take() {
                    close(&mut out, lo, hi);
                }
                open = Some((c, (x, y), (x, y)));
            }
        }
    }
    if let Some((_, lo, hi)) = open {
        close(&mut out, lo, hi);
    }
    out
}

/// Registers the embedded font as plotters' "sans-serif" (once per process).
pub fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// Draws track.png and altitude_speed.png.
pub fn write_plots(dir: &Path, d: &RunData) -> anyhow::Result<()> {
    register_font();
    let track = dir.join("track.png");
    {
        let root = BitMapBackend::new(&track, (800, 800)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err)?;
        // East on x, north on y.
        let mut xs: Vec<f64> = d.samples.iter().map(|s| s.p[1]).collect();
        let mut ys: Vec<f64> = d.samples.iter().map(|s| s.p[0]).collect();
        xs.extend(d.waypoints.iter().map(|w| w.0[1]));
        ys.extend(d.waypoints.iter().map(|w| w.0[0]));
        xs.push(d.home[1]);
        ys.push(d.home[0]);
        let (x0, x1) = bounds(&xs);
        let (y0, y1) = bounds(&ys);
        let half = ((x1 - x0).max(y1 - y0) / 2.0).max(5.0) * 1.1;
        let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
        let mut chart = ChartBuilder::on(&root)
            .caption(format!("{}: track (seed {})", d.scenario, d.seed), ("sans-serif", 24))
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(cx - half..cx + half, cy - half..cy + half)
            .map_err(plot_err)?;
        chart.configure_mesh().x_desc("east (m)").y_desc("north (m)").draw().map_err(plot_err)?;
        chart
            .draw_series(LineSeries::new(d.samples.iter().map(|s| (s.p[1], s.p[0])), &BLUE))
            .map_err(plot_err)?
            .label("truth")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE));
        chart
            .draw_series(d.waypoints.iter().map(|w| Circle::new((w.0[1], w.0[0]), 6, RED.stroke_width(2))))
            .map_err(plot_err)?
            .label("waypoints")
            .legend(|(x, y)| Circle::new((x + 10, y), 5, RED.stroke_width(2)));
        chart
            .draw_series(std::iter::once(TriangleMarker::new((d.home[1], d.home[0]), 9, GREEN.filled())))
            .map_err(plot_err)?
            .label("home")
            .legend(|(x, y)| TriangleMarker::new((x + 10, y), 6, GREEN.filled()));
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(plot_err)?;
        root.present().map_err(plot_err)?;
    }
    let alt = dir.join("altitude_speed.png");
    {
        let root = BitMapBackend::new(&alt, (1000, 700)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err)?;
        let (top, bottom) = root.split_vertically(350);
        let tmax = d.samples.last().map_or(1.0, |s| s.t_s).max(1.0);
        for (area, title, f, unit) in [
            (
                &top,
                "altitude above home",
                (|s: &crate::stats::Sample| s.alt_m) as fn(&crate::stats::Sample) -> f64,
                "m",
            ),
            (&bottom, "ground speed", |s: &crate::stats::Sample| s.speed_mps, "m/s"),
        ] {
            let vals: Vec<f64> = d.samples.iter().map(f).collect();
            let (lo, hi) = bounds(&vals);
            let pad = ((hi - lo) * 0.1).max(0.5);
            let mut chart = ChartBuilder::on(area)
                .caption(format!("{}: {title}", d.scenario), ("sans-serif", 20))
                .margin(10)
                .x_label_area_size(35)
                .y_label_area_size(50)
                .build_cartesian_2d(0.0..tmax, (lo - pad)..(hi + pad))
                .map_err(plot_err)?;
            chart.configure_mesh().x_desc("time (s)").y_desc(unit).draw().map_err(plot_err)?;
            chart.draw_series(LineSeries::new(d.samples.iter().map(|s| (s.t_s, f(s))), &BLUE)).map_err(plot_err)?;
        }
        root.present().map_err(plot_err)?;
    }
    Ok(())
}

/// gnss.png: satellites above the mask, tracked and in line of sight against time (thesis
/// Fig. 18), and the fix error against time; written only for runs with a receiver.
pub fn write_gnss_plot(dir: &Path, d: &RunData) -> anyhow::Result<()> {
    if d.gnss.is_empty() {
        return Ok(());
    }
    register_font();
    let path = dir.join("gnss.png");
    let root = BitMapBackend::new(&path, (1000, 700)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_err)?;
    let (top, bottom) = root.split_vertically(350);
    let tmax = d.gnss.last().map_or(1.0, |g| g.t_s).max(1.0);
    let smax = d.gnss.iter().map(|g| g.above_mask).max().unwrap_or(1) as f64 + 1.0;
    let mut chart = ChartBuilder::on(&top)
        .caption(format!("{}: satellites", d.scenario), ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..tmax, 0.0..smax)
        .map_err(plot_err)?;
    chart.configure_mesh().x_desc("time (s)").y_desc("satellites").draw().map_err(plot_err)?;
    for (label, colour, f) in [
        ("above mask", BLACK, (|g: &crate::stats::GnssRow| g.above_mask) as fn(&crate::stats::GnssRow) -> u8),
        ("tracked", BLUE, |g: &crate::stats::GnssRow| g.tracked),
        ("line of sight", GREEN, |g: &crate::stats::GnssRow| g.direct),
    ] {
        chart
            .draw_series(LineSeries::new(d.gnss.iter().map(|g| (g.t_s, f(g) as f64)), colour))
            .map_err(plot_err)?
            .label(label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour));
    }
    chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(plot_err)?;
    let emax = d.gnss.iter().filter_map(|g| g.fix_error_m.map(|e| e.0.max(e.1))).fold(1.0, f64::max) * 1.1;
    let mut chart = ChartBuilder::on(&bottom)
        .caption(format!("{}: fix error", d.scenario), ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..tmax, 0.0..emax)
        .map_err(plot_err)?;
    chart.configure_mesh().x_desc("time (s)").y_desc("m").draw().map_err(plot_err)?;
    chart
        .draw_series(d.gnss.iter().filter_map(|g| g.fix_error_m.map(|e| Circle::new((g.t_s, e.0), 2, BLUE.filled()))))
        .map_err(plot_err)?
        .label("horizontal")
        .legend(|(x, y)| Circle::new((x + 10, y), 3, BLUE.filled()));
    chart
        .draw_series(d.gnss.iter().filter_map(|g| g.fix_error_m.map(|e| Circle::new((g.t_s, e.1), 2, RED.filled()))))
        .map_err(plot_err)?
        .label("vertical")
        .legend(|(x, y)| Circle::new((x + 10, y), 3, RED.filled()));
    chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(plot_err)?;
    root.present().map_err(plot_err)?;
    Ok(())
}

/// sky.png: where the tracked satellites were (azimuth clockwise from north at the top,
/// elevation rings at 0, 30 and 60 deg), green in line of sight, orange by reflection.
pub fn write_sky_plot(dir: &Path, d: &RunData) -> anyhow::Result<()> {
    if d.gnss.is_empty() {
        return Ok(());
    }
    register_font();
    let path = dir.join("sky.png");
    let root = BitMapBackend::new(&path, (700, 740)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("{}: sky plot of tracked satellites", d.scenario), ("sans-serif", 20))
        .margin(20)
        .build_cartesian_2d(-95.0..95.0, -95.0..95.0)
        .map_err(plot_err)?;
    let grey = RGBColor(180, 180, 180);
    for el in [0.0f64, 30.0, 60.0] {
        let r = 90.0 - el;
        let ring: Vec<(f64, f64)> = (0..=72)
            .map(|k| {
                let a = (k as f64 * 5.0).to_radians();
                (r * a.sin(), r * a.cos())
            })
            .collect();
        chart.draw_series(std::iter::once(PathElement::new(ring, grey))).map_err(plot_err)?;
    }
    chart
        .draw_series(["N", "E", "S", "W"].iter().enumerate().map(|(k, l)| {
            let a = (k as f64 * 90.0).to_radians();
            Text::new(l.to_string(), (93.0 * a.sin() - 2.0, 93.0 * a.cos() + 3.0), ("sans-serif", 16))
        }))
        .map_err(plot_err)?;
    let xy = |az: f64, el: f64| {
        let r = 90.0 - el.clamp(0.0, 90.0);
        (r * az.to_radians().sin(), r * az.to_radians().cos())
    };
    let orange = RGBColor(230, 140, 0);
    chart
        .draw_series(d.gnss_sky.iter().filter(|s| s.4).map(|s| Circle::new(xy(s.2, s.3), 2, GREEN.filled())))
        .map_err(plot_err)?
        .label("line of sight")
        .legend(|(x, y)| Circle::new((x + 10, y), 4, GREEN.filled()));
    chart
        .draw_series(d.gnss_sky.iter().filter(|s| !s.4).map(|s| Circle::new(xy(s.2, s.3), 2, orange.filled())))
        .map_err(plot_err)?
        .label("reflected (NLOS)")
        .legend(move |(x, y)| Circle::new((x + 10, y), 4, orange.filled()));
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerLeft)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(plot_err)?;
    root.present().map_err(plot_err)?;
    Ok(())
}

fn bounds(v: &[f64]) -> (f64, f64) {
    let lo = v.iter().cloned().fold(f64::INFINITY, f64::min);
    let hi = v.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    if lo.is_finite() && hi.is_finite() { (lo, hi) } else { (0.0, 1.0) }
}

/// The copilot's navigation figures and its sensor table, for the terminal summary.
fn nav_lines(s: &mut String, n: &crate::navstats::NavSummary) {
    let _ = writeln!(
        s,
        "copilot nav: {} estimates, RMSE {:.2} m horizontal (receiver {}), {:.2} m vertical, roll/pitch {:.2} deg, yaw {:.2} deg; mean NEES position {:.1}, velocity {:.1} (3 if consistent)",
        n.estimates,
        n.horizontal_rmse_m,
        n.receiver_horizontal_rmse_m.map_or("-".to_string(), |r| format!("{r:.2} m")),
        n.vertical_rmse_m,
        n.roll_pitch_rmse_deg,
        n.yaw_rmse_deg,
        n.mean_nees_pos,
        n.mean_nees_vel
    );
    for r in n.sensor_table.iter().flat_map(|t| &t.sensors) {
        let _ = writeln!(
            s,
            "  {}: {} since {:.1} s ({}); {} messages, {} fused, {} refused, mean NIS {:.2}",
            r.sensor,
            copilot::nav::status::name(r.health),
            r.since_s,
            r.reason,
            r.messages,
            r.accepted,
            r.rejected,
            r.mean_nis
        );
    }
}

/// The end-of-run table for the terminal.
pub fn table(d: &RunData, checks: &[Check], passed: bool) -> String {
    let mut s = String::new();
    let rtf = if d.wall_time_s > 0.0 { d.sim_time_s / d.wall_time_s } else { 0.0 };
    let _ = writeln!(
        s,
        "scenario {}  seed {}  simulated {:.1} s in {:.2} s ({:.0}x real time)",
        d.scenario, d.seed, d.sim_time_s, d.wall_time_s, rtf
    );
    let _ = writeln!(
        s,
        "final mode {}  copilot {}  battery used {:.0} mAh  MCAP messages {}",
        d.final_mode, d.copilot_state, d.battery_used_mah, d.mcap_messages
    );
    if let Some(g) = d.gnss_stats() {
        if g.fix_fraction > 0.0 {
            let _ = writeln!(
                s,
                "gnss: {} epochs, fix in {:.1}%, horizontal error mean {:.2} m, 95% {:.2} m, max {:.2} m; vertical mean {:.2} m; {}-{} satellites tracked",
                g.epochs,
                g.fix_fraction * 100.0,
                g.horizontal_mean_m,
                g.horizontal_p95_m,
                g.horizontal_max_m,
                g.vertical_mean_m,
                g.tracked_min_max.0,
                g.tracked_min_max.1
            );
        } else {
            // Indoors, say: no error statistics to give.
            let _ = writeln!(
                s,
                "gnss: {} epochs, no fix in any of them; {}-{} satellites tracked",
                g.epochs, g.tracked_min_max.0, g.tracked_min_max.1
            );
        }
        // A differential receiver: how its epochs split between the fix modes.
        if g.by_mode.iter().any(|m| m.mode != msgs::sensors::FixMode::Standalone) {
            let parts: Vec<String> = g
                .by_mode
                .iter()
                .map(|m| {
                    let name = match m.mode {
                        msgs::sensors::FixMode::Standalone => "standalone",
                        msgs::sensors::FixMode::Dgps => "DGPS",
                        msgs::sensors::FixMode::RtkFixed => "RTK fixed",
                    };
                    format!(
                        "{name} {:.1}% (error {:.3} m horizontal, {:.3} m vertical)",
                        m.fraction * 100.0,
                        m.horizontal_mean_m,
                        m.vertical_mean_m
                    )
                })
                .collect();
            let _ = writeln!(s, "gnss fix modes: {}", parts.join(", "));
        }
    }
    if let Some(n) = &d.nav {
        nav_lines(&mut s, n);
    }
    if let Some(v) = &d.search {
        let confirmed = v.victims.iter().filter(|o| o.track.is_some()).count();
        let _ = writeln!(
            s,
            "victim search: {} frames ({} detecting), {}/{} victims confirmed (first at {}), median error {}, {} false of {} confirmed tracks",
            v.frames,
            v.frames_detecting,
            confirmed,
            v.victims.len(),
            v.first_confirmed_s.map_or("-".into(), |t| format!("{t:.1} s")),
            v.median_error_m.map_or("-".into(), |e| format!("{e:.2} m")),
            v.false_tracks,
            v.confirmed_tracks
        );
    }
    if let Some(m) = &d.map {
        map_line(&mut s, "map", m);
    }
    if let Some(m) = &d.thermal_map {
        map_line(&mut s, "thermal map", m);
    }
    if let Some(c) = &d.cameras {
        let _ = writeln!(
            s,
            "thermal: {} frames ({} recorded), {} FFC ({} frozen frames), victims in view in {} frames, {}/{} victims seen; mapping images {}; renderer {}",
            c.frames,
            c.recorded,
            c.ffc,
            c.frozen_frames,
            c.frames_with_victims,
            c.victims_seen,
            c.victims,
            c.mapping_images,
            c.device
        );
    }
    if !d.sensor_samples.is_empty() {
        let list: Vec<String> = d.sensor_samples.iter().map(|(k, v)| format!("{k} {v}")).collect();
        let _ = writeln!(s, "sensor samples: {}", list.join(", "));
        if !d.sensor_dropouts.is_empty() {
            let list: Vec<String> = d.sensor_dropouts.iter().map(|(k, v)| format!("{k} {v}")).collect();
            let _ = writeln!(s, "sensor dropouts (faults): {}", list.join(", "));
        }
    }
    let _ = writeln!(s, "{:<26} {:<6} {:<52} required", "check", "result", "measured");
    for c in checks {
        let _ = writeln!(
            s,
            "{:<26} {:<6} {:<52} {}",
            c.name,
            if c.passed { "pass" } else { "FAIL" },
            c.measured,
            c.required
        );
    }
    let _ = writeln!(s, "{}", if passed { "PASSED" } else { "FAILED" });
    s
}

/// The summary's line on the copilot's aerial map (or its thermal map), `label` first.
fn map_line(s: &mut String, label: &str, m: &crate::map::MapSummary) {
    use std::fmt::Write as _;
    let Some(r) = &m.report else {
        let _ = writeln!(s, "{label}: none ({})", m.error.as_deref().unwrap_or("no reason given"));
        return;
    };
    let adjusted = r.adjust.as_ref().map_or(String::new(), |a| {
        format!(", adjusted {:.2} -> {:.2} px reprojection RMSE", a.rmse_before_px, a.rmse_after_px)
    });
    let checked = m.checkpoints.as_ref().map_or(String::new(), |c| {
        format!(
            ", checkpoints {} median {:.2} m, 95% {:.2} m (geotags alone {:.2} m, {:.2} m)",
            c.count, c.median_m, c.p95_m, c.geotags_median_m, c.geotags_p95_m
        )
    });
    let classified = match (&m.classes, &m.classes_error) {
        (Some(c), _) => format!("; classes {:.1} % right over {} pixels", 100.0 * c.accuracy, c.compared),
        (None, Some(e)) => format!("; not classified: {e}"),
        (None, None) => String::new(),
    };
    let _ = writeln!(
        s,
        "{label}: {} of {} images, {} of {} pairs verified{adjusted}; {} x {} px at {:.3} m{checked}{classified}",
        r.mapped, r.images, r.pairs_verified, r.pairs_tried, r.width, r.height, r.gsd_m
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t_s: f64) -> Sample {
        Sample { t_s, p: [1.0, 2.0, -3.0], q: [0.0, 0.0, 0.0, 1.0], speed_mps: 0.0, alt_m: 3.0 }
    }

    /// Thinned for a plot, a noisy series keeps each column's lowest and highest points in
    /// their order (so every column spans what the whole series did there), at most two a
    /// column, and drops what is outside the span or not finite.
    #[test]
    fn a_series_thinned_for_a_plot_keeps_each_columns_extremes() {
        let points: Vec<(f64, f64)> =
            (0..6000).map(|k| (f64::from(k) * 0.02, ((f64::from(k) * 1.7).sin() * 3.0).round())).collect();
        let span = 0.0..120.0;
        let thin = thin_for_plot(points.iter().copied().chain([(50.0, f64::NAN), (130.0, 1.0)]), &span, 940);
        assert!(thin.len() <= 2 * 940 && thin.len() > 940, "{} points", thin.len());
        assert!(thin.windows(2).all(|w| w[0].0 < w[1].0), "in time order");
        let column = |x: f64| ((x / 120.0) * 940.0) as usize;
        for c in 0..940 {
            let all: Vec<f64> = points.iter().filter(|p| column(p.0) == c).map(|p| p.1).collect();
            let kept: Vec<f64> = thin.iter().filter(|p| column(p.0) == c).map(|p| p.1).collect();
            let (lo, hi) = all.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), y| (l.min(*y), h.max(*y)));
            assert!(kept.contains(&lo) && kept.contains(&hi) && kept.len() <= 2, "column {c}: {kept:?} of {all:?}");
        }
    }

    #[test]
    fn truth_tum_appears_whole_on_finish_and_never_half_written() {
        let dir = std::env::temp_dir().join(format!("sartwin-tum-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let mut w = TumWriter::create(&dir).expect("create");
        (0..3).for_each(|i| w.push(&sample(i as f64 * 0.02)));
        assert!(dir.join("truth.tum.partial").exists() && !dir.join("truth.tum").exists());
        w.finish().expect("finish");
        let text = std::fs::read_to_string(dir.join("truth.tum")).expect("tum");
        assert_eq!(text.lines().count(), 3);
        assert_eq!(
            text.lines().nth(1),
            Some("0.020000 1.000000 2.000000 -3.000000 0.000000000 0.000000000 0.000000000 1.000000000")
        );
        // A run that fails drops its writer: the partial file goes, the last whole one stays.
        let mut w = TumWriter::create(&dir).expect("create");
        w.push(&sample(0.0));
        drop(w);
        assert!(!dir.join("truth.tum.partial").exists());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
