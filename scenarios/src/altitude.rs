//! `sartwin detect-altitude SCENARIO`: the victim detector's rate against the flying height
//! (thesis 5.1.5: "the maximum altitude at which we could detect victims was 45 meters ...
//! an altitude of 20 to 25 meters has been a good compromise").
//!
//! For each altitude, `sartwin dataset`'s machinery renders `--frames` views of the
//! scenario's scene with the camera at exactly that height above the aimed-at point (the
//! scenario's `[dataset]` pitch range and conditions), and the copilot's detector (the
//! scenario's `[copilot.thermal]` parameters, else the defaults) runs on the raw 14-bit
//! frames as the copilot receives them; the labels are the dataset's (persons with at least
//! `min_label_px` visible pixels, boxes padded as a labeller's). Recall, precision and F1
//! (the `either` rule of `sartwin detect`) per altitude go to `altitude.csv`,
//! `altitude.json` and `altitude.png`; each altitude's frames stay in `alt_NNN/`.

use crate::detect::{DetectOptions, MatchRule};
use crate::outputs::{plot_err, register_font};
use anyhow::{Context, bail};
use plotters::prelude::*;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// One altitude's figures.
#[derive(Debug, Clone, Serialize)]
pub struct AltitudeRow {
    /// Camera height above the aimed-at point, m.
    pub altitude_m: f64,
    /// Labelled persons.
    pub persons: usize,
    /// The detector's score (`either` rule).
    pub score: crate::detect::Score,
}

/// Runs the sweep over `altitudes` with `frames` views each into `out`.
pub fn sweep(
    s: &crate::schema::Scenario,
    altitudes: &[f64],
    frames: u32,
    seed: u64,
    out: &Path,
) -> anyhow::Result<Vec<AltitudeRow>> {
    if altitudes.is_empty() || altitudes.iter().any(|a| !(2.0..=500.0).contains(a)) {
        bail!("altitudes must be 2..=500 m (got {altitudes:?})");
    }
    if frames == 0 {
        bail!("--frames must be at least 1");
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let params = s.copilot.thermal.unwrap_or_default();
    let mut rows = Vec::new();
    for &a in altitudes {
        let mut sc = s.clone();
        sc.dataset.altitude_m = [a, a];
        let dir = out.join(format!("alt_{:03}", a.round() as u32));
        let opts = crate::dataset::DatasetOptions {
            out: dir.clone(),
            frames,
            seed,
            split: 1.0,
            masks: false,
            progress: false,
        };
        crate::dataset::generate(&sc, &opts).with_context(|| format!("rendering the views at {a} m"))?;
        let d = DetectOptions {
            inputs: vec![dir.join("raw16").join("train")],
            labels: Some(dir.join("annotations").join("instances_train.json")),
            out: dir.join("detect"),
            params,
            colour: copilot::thermal::ColorMap::Iron,
            annotate: false,
        };
        let summary = crate::detect::run(&d)?;
        let score = summary.scores.get(&MatchRule::Either).cloned().unwrap_or_default();
        crate::outln!(
            "  {a:>5.0} m: {:>4} persons, recall {:.3}, precision {:.3}, F1 {:.3}",
            summary.persons,
            score.recall,
            score.precision,
            score.f1
        );
        rows.push(AltitudeRow { altitude_m: a, persons: summary.persons, score });
    }
    write_outputs(out, &rows)?;
    Ok(rows)
}

fn write_outputs(out: &Path, rows: &[AltitudeRow]) -> anyhow::Result<()> {
    let mut csv =
        String::from("altitude_m,persons,true_positives,false_positives,false_negatives,recall,precision,f1\n");
    for r in rows {
        let s = &r.score;
        csv.push_str(&format!(
            "{},{},{},{},{},{:.4},{:.4},{:.4}\n",
            r.altitude_m,
            r.persons,
            s.true_positives,
            s.false_positives,
            s.false_negatives,
            s.recall,
            s.precision,
            s.f1
        ));
    }
    let write = |name: &str, text: String| -> anyhow::Result<()> {
        let p: PathBuf = out.join(name);
        crate::outputs::write_whole(&p, text.as_bytes())
    };
    write("altitude.csv", csv)?;
    write("altitude.json", serde_json::to_string_pretty(rows)? + "\n")?;
    plot(&out.join("altitude.png"), rows)
}

fn plot(path: &Path, rows: &[AltitudeRow]) -> anyhow::Result<()> {
    register_font();
    let root = BitMapBackend::new(path, (900, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_err)?;
    let lo = rows.iter().map(|r| r.altitude_m).fold(f64::INFINITY, f64::min) - 2.0;
    let hi = rows.iter().map(|r| r.altitude_m).fold(0.0, f64::max) + 2.0;
    let mut c = ChartBuilder::on(&root)
        .caption(
            "victim detection against altitude (grey: the thesis's 20-25 m profile; red: 45 m)",
            ("sans-serif", 16),
        )
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(45)
        .build_cartesian_2d(lo..hi, 0.0..1.05)
        .map_err(plot_err)?;
    c.configure_mesh().x_desc("camera height above the victims, m").y_desc("fraction").draw().map_err(plot_err)?;
    c.draw_series(std::iter::once(Rectangle::new([(20.0, 0.0), (25.0, 1.05)], BLACK.mix(0.08).filled())))
        .map_err(plot_err)?;
    c.draw_series(LineSeries::new([(45.0, 0.0), (45.0, 1.05)], RED.mix(0.6))).map_err(plot_err)?;
    type Pick = fn(&AltitudeRow) -> f64;
    let series: [(&str, RGBColor, Pick); 3] = [
        ("recall", BLUE, |r| r.score.recall),
        ("precision", GREEN, |r| r.score.precision),
        ("F1", MAGENTA, |r| r.score.f1),
    ];
    for (name, colour, f) in series {
        c.draw_series(LineSeries::new(rows.iter().map(|r| (r.altitude_m, f(r))), colour.stroke_width(2)))
            .map_err(plot_err)?
            .label(name)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 15, y)], colour.stroke_width(2)));
        c.draw_series(rows.iter().map(|r| Circle::new((r.altitude_m, f(r)), 3, colour.filled()))).map_err(plot_err)?;
    }
    c.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(plot_err)?;
    root.present().map_err(plot_err)?;
    Ok(())
}
