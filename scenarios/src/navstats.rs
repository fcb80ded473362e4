//! How well the copilot's navigation did: every estimate compared with the truth at the
//! same time, for `summary.json` (`nav`), the `[expect.nav]` checks and `nav_errors.png`.
//!
//! Errors are estimate minus truth, position in the world's NED frame (the estimate's
//! geodetic position through the scenario's origin) at the IMU (the body origin: the IMU's
//! lever arm is zero in the shipped vehicles), attitude as the roll, pitch and yaw
//! differences after turning the estimate's attitude into the origin's NED frame. NEES:
//! the position and velocity errors' squared Mahalanobis distances under the estimate's
//! own covariance blocks (3 degrees of freedom each; a consistent filter averages 3, and
//! over N estimates the mean lies inside the chi-square bounds given with it).

use crate::outputs::{plot_err, register_font};
use crate::stats::{RunData, Trace};
use msgs::geo::{Lla, LocalFrame};
use msgs::nav::NavEstimate;
use msgs::state::TruthState;
use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};
use plotters::prelude::*;
use serde::{Deserialize, Serialize};

/// Error samples kept for the plot.
pub const MAX_NAV_ROWS: usize = 1 << 15;

/// One estimate against the truth.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct NavRow {
    /// Time, s.
    pub t_s: f64,
    /// Position error, NED m.
    pub err_m: [f64; 3],
    /// The estimate's position sigmas, NED m.
    pub sigma_m: [f64; 3],
    /// Roll, pitch, yaw errors, degrees.
    pub att_err_deg: [f64; 3],
    /// Velocity error, NED m/s.
    pub vel_err_mps: [f64; 3],
    /// The estimate's velocity sigmas, NED m/s.
    pub vel_sigma_mps: [f64; 3],
    /// Position NEES.
    pub nees_pos: f64,
    /// Velocity NEES.
    pub nees_vel: f64,
}

/// The run's navigation figures (`summary.json` `nav`).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct NavSummary {
    /// Estimates compared.
    pub estimates: u64,
    /// Horizontal position RMSE, m.
    pub horizontal_rmse_m: f64,
    /// Vertical position RMSE, m.
    pub vertical_rmse_m: f64,
    /// Largest horizontal error, m.
    pub max_horizontal_error_m: f64,
    /// Roll and pitch RMSE (both axes pooled), degrees.
    pub roll_pitch_rmse_deg: f64,
    /// Yaw RMSE, degrees.
    pub yaw_rmse_deg: f64,
    /// Mean position NEES (3 for a consistent filter).
    pub mean_nees_pos: f64,
    /// Mean velocity NEES.
    pub mean_nees_vel: f64,
    /// The two-sided 95 % bounds of a mean of N independent chi-square(3) values (N: the
    /// estimates a second, a conservative count of independent ones).
    pub nees_bounds_95: [f64; 2],
    /// Fraction of estimates whose horizontal error lies inside 3 sigma (per axis, both).
    pub inside_3_sigma: f64,
    /// The receiver's own horizontal fix RMSE over the same run, m (for comparison).
    pub receiver_horizontal_rmse_m: Option<f64>,
    /// Estimates in `inertial` mode (no aiding for over 2 s).
    pub inertial_estimates: u64,
    /// The longest time between estimates once aligned, s (a gap in the estimate).
    pub longest_gap_s: f64,
    /// When the filter aligned, s.
    pub aligned_at_s: Option<f64>,
    /// Measurements that arrived later than the filter's history reaches (not fused).
    pub late_measurements: u64,
    /// The down laser's height above the surface below against the truth's (the static
    /// world straight below the vehicle), RMSE over the estimates that had one, m; none
    /// without a down laser wired (and in a replay, which has no world).
    pub height_above_surface_rmse_m: Option<f64>,
    /// Estimates with a height above the surface.
    pub height_above_surface_estimates: u64,
    /// The copilot's sensor status table at the end of the run.
    pub sensor_table: Option<msgs::nav::SensorStatusTable>,
}

/// The accumulator.
#[derive(Debug, Clone)]
pub struct NavStats {
    frame: LocalFrame,
    sum_h2: f64,
    sum_v2: f64,
    sum_rp2: f64,
    sum_y2: f64,
    sum_nees_p: f64,
    sum_nees_v: f64,
    sum_hs2: f64,
    inside: u64,
    summary: NavSummary,
    last_t: Option<f64>,
    /// The error series.
    pub rows: Trace<NavRow>,
}

fn mat(a: &[f64; 9]) -> Matrix3<f64> {
    Matrix3::from_row_slice(a)
}

fn nees(err: &Vector3<f64>, cov: &Matrix3<f64>) -> f64 {
    cov.try_inverse().map_or(f64::NAN, |i| (err.transpose() * i * err)[(0, 0)])
}

impl NavStats {
    /// For a run in `frame`.
    pub fn new(frame: LocalFrame) -> NavStats {
        NavStats {
            frame,
            sum_h2: 0.0,
            sum_v2: 0.0,
            sum_rp2: 0.0,
            sum_y2: 0.0,
            sum_nees_p: 0.0,
            sum_nees_v: 0.0,
            sum_hs2: 0.0,
            inside: 0,
            summary: NavSummary::default(),
            last_t: None,
            rows: Trace::new(MAX_NAV_ROWS),
        }
    }

    /// One estimate with the truth at its time and, when it has a height above the
    /// surface below, the truth's (`surface_depth_m`: how far below the vehicle the static
    /// world is; none when nothing is within reach).
    pub fn estimate(&mut self, e: &NavEstimate, truth: &TruthState, surface_depth_m: Option<f64>) {
        if let (Some(h), Some(d)) = (e.height_above_surface_m, surface_depth_m) {
            self.summary.height_above_surface_estimates += 1;
            self.sum_hs2 += (h - d).powi(2);
        }
        let t_s = e.time.as_secs_f64();
        let s = &mut self.summary;
        s.aligned_at_s.get_or_insert(t_s);
        if let Some(l) = self.last_t {
            s.longest_gap_s = s.longest_gap_s.max(t_s - l);
        }
        self.last_t = Some(t_s);
        let lla = Lla::from_deg(e.lat_deg, e.lon_deg, e.alt_m);
        let err = self.frame.ned_from_lla(&lla) - truth.p_in_ned;
        let q = UnitQuaternion::from_quaternion(Quaternion::new(e.q_wxyz[0], e.q_wxyz[1], e.q_wxyz[2], e.q_wxyz[3]));
        let q_world = navcore::ins::attitude_in_frame(&lla, &q, &self.frame);
        let (r0, p0, y0) = truth.ned_from_body.euler_angles();
        let (r1, p1, y1) = q_world.euler_angles();
        let wrap = |a: f64| copilot::nav::measure::wrap_pi(a).to_degrees();
        let att = [wrap(r1 - r0), wrap(p1 - p0), wrap(y1 - y0)];
        let v_err = Vector3::from(e.v_ned_mps) - truth.v_in_ned;
        let np = nees(&err, &mat(&e.cov_pos_ned_m2));
        let nv = nees(&v_err, &mat(&e.cov_vel_ned_m2s2));
        s.estimates += 1;
        let h = err.xy().norm();
        s.max_horizontal_error_m = s.max_horizontal_error_m.max(h);
        if e.mode == "inertial" {
            s.inertial_estimates += 1;
        }
        self.sum_h2 += h * h;
        self.sum_v2 += err.z * err.z;
        self.sum_rp2 += (att[0].powi(2) + att[1].powi(2)) / 2.0;
        self.sum_y2 += att[2].powi(2);
        self.sum_nees_p += np;
        self.sum_nees_v += nv;
        if err.x.abs() <= 3.0 * e.sigma_pos_ned_m[0] && err.y.abs() <= 3.0 * e.sigma_pos_ned_m[1] {
            self.inside += 1;
        }
        self.rows.push(NavRow {
            t_s,
            err_m: err.into(),
            sigma_m: e.sigma_pos_ned_m,
            att_err_deg: att,
            vel_err_mps: v_err.into(),
            vel_sigma_mps: e.sigma_vel_ned_mps,
            nees_pos: np,
            nees_vel: nv,
        });
    }

    /// The figures, with the receiver's horizontal fix RMSE when known and the count of
    /// measurements that came too late.
    pub fn summary(&self, receiver_rmse_m: Option<f64>, late: u64) -> NavSummary {
        let mut s = self.summary.clone();
        s.late_measurements = late;
        let n = s.estimates.max(1) as f64;
        s.horizontal_rmse_m = (self.sum_h2 / n).sqrt();
        s.vertical_rmse_m = (self.sum_v2 / n).sqrt();
        s.roll_pitch_rmse_deg = (self.sum_rp2 / n).sqrt();
        s.yaw_rmse_deg = (self.sum_y2 / n).sqrt();
        s.mean_nees_pos = self.sum_nees_p / n;
        s.mean_nees_vel = self.sum_nees_v / n;
        s.inside_3_sigma = self.inside as f64 / n;
        let k = s.height_above_surface_estimates;
        s.height_above_surface_rmse_m = (k > 0).then(|| (self.sum_hs2 / k as f64).sqrt());
        s.receiver_horizontal_rmse_m = receiver_rmse_m;
        // Independent samples: about one a second of flight.
        let span = self.rows.last().map_or(0.0, |l| l.t_s) - self.summary.aligned_at_s.unwrap_or(0.0);
        let k = span.max(1.0);
        let half = 1.96 * (2.0 * 3.0 / k).sqrt();
        s.nees_bounds_95 = [(3.0 - half).max(0.0), 3.0 + half];
        s
    }
}

/// The columns of `nav.csv`.
pub const CSV_HEADER: &str = "t_s,err_n_m,err_e_m,err_d_m,sigma_n_m,sigma_e_m,sigma_d_m,roll_err_deg,pitch_err_deg,yaw_err_deg,\
verr_n_mps,verr_e_mps,verr_d_mps,vsigma_n_mps,vsigma_e_mps,vsigma_d_mps,nees_pos,nees_vel";

/// `nav.csv`: every estimate against the truth (the error series of `nav_errors.png`, up
/// to [`MAX_NAV_ROWS`] rows evenly spread over a long run), for `sartwin sweep` and for a
/// person's own plots. Written only for runs with the navigation filter.
pub fn write_csv(dir: &std::path::Path, rows: &[NavRow]) -> anyhow::Result<()> {
    if rows.is_empty() {
        return Ok(());
    }
    let mut text = String::with_capacity(rows.len() * 120);
    text.push_str(CSV_HEADER);
    text.push('\n');
    for r in rows {
        // `{:.3}` for the time, `{:.4}` for the rest.
        crate::decimal::push(&mut text, r.t_s, 3);
        let rest = r.err_m.iter().chain(&r.sigma_m).chain(&r.att_err_deg).chain(&r.vel_err_mps).chain(&r.vel_sigma_mps);
        for x in rest.chain(&[r.nees_pos, r.nees_vel]) {
            text.push(',');
            crate::decimal::push(&mut text, *x, 4);
        }
        text.push('\n');
    }
    crate::outputs::write_whole(&dir.join("nav.csv"), text.as_bytes())
}

/// Reads `nav.csv` back: the rows, or an error naming the file and the line.
pub fn read_csv(path: &std::path::Path) -> anyhow::Result<Vec<NavRow>> {
    use anyhow::Context as _;
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines();
    if lines.next() != Some(CSV_HEADER) {
        anyhow::bail!("{}: line 1: not the header of a nav.csv", path.display());
    }
    let mut rows = Vec::new();
    for (i, line) in lines.enumerate() {
        let v: Vec<f64> = line.split(',').map(str::parse).collect::<Result<_, _>>().ok().unwrap_or_default();
        if v.len() != 18 {
            anyhow::bail!("{}: line {}: expected 18 numbers", path.display(), i + 2);
        }
        rows.push(NavRow {
            t_s: v[0],
            err_m: [v[1], v[2], v[3]],
            sigma_m: [v[4], v[5], v[6]],
            att_err_deg: [v[7], v[8], v[9]],
            vel_err_mps: [v[10], v[11], v[12]],
            vel_sigma_mps: [v[13], v[14], v[15]],
            nees_pos: v[16],
            nees_vel: v[17],
        });
    }
    Ok(rows)
}

/// nav_errors.png: the copilot's position error north, east and down against time with
/// its own 3-sigma envelope, and its roll, pitch and yaw errors; written only for runs with
/// the navigation filter.
pub fn write_plot(dir: &std::path::Path, d: &RunData) -> anyhow::Result<()> {
    let rows = &d.nav_rows;
    let (Some(first), Some(last)) = (rows.first(), rows.last()) else { return Ok(()) };
    register_font();
    let path = dir.join("nav_errors.png");
    let root = BitMapBackend::new(&path, (1000, 1000)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_err)?;
    let panels = root.split_evenly((4, 1));
    let span = first.t_s..last.t_s.max(first.t_s + 1.0);
    // The plot's 1000 pixels less the label area and margins, about 940 columns.
    let whole = span.start..span.end + 1e-9;
    let thin = |points: &mut dyn Iterator<Item = (f64, f64)>| crate::outputs::thin_for_plot(points, &whole, 940);
    for (axis, name) in ["north", "east", "down"].iter().enumerate() {
        // The scale of the flight's 99th percentile, not of the alignment's first sigmas
        // (50 m before the first fix is fused), which left the errors of metres a flat line.
        let mut extent: Vec<f64> = rows.iter().map(|r| r.err_m[axis].abs().max(3.0 * r.sigma_m[axis])).collect();
        extent.sort_by(f64::total_cmp);
        let lim = extent.get(extent.len() * 99 / 100).copied().unwrap_or(0.0).max(0.1) * 1.1;
        let mut chart = ChartBuilder::on(&panels[axis])
            .caption(format!("{}: {name} error and 3 sigma", d.scenario), ("sans-serif", 18))
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(50)
            .build_cartesian_2d(span.clone(), -lim..lim)
            .map_err(plot_err)?;
        chart.configure_mesh().y_desc("m").draw().map_err(plot_err)?;
        for sign in [-3.0, 3.0] {
            let env = thin(&mut rows.iter().map(|r| (r.t_s, sign * r.sigma_m[axis])));
            chart.draw_series(LineSeries::new(env, RED.mix(0.7))).map_err(plot_err)?;
        }
        let err = thin(&mut rows.iter().map(|r| (r.t_s, r.err_m[axis])));
        chart.draw_series(LineSeries::new(err, &BLUE)).map_err(plot_err)?;
    }
    let lim = rows.iter().flat_map(|r| r.att_err_deg).map(f64::abs).fold(0.1, f64::max) * 1.1;
    let mut chart = ChartBuilder::on(&panels[3])
        .caption(format!("{}: attitude error", d.scenario), ("sans-serif", 18))
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(50)
        .build_cartesian_2d(span, -lim..lim)
        .map_err(plot_err)?;
    chart.configure_mesh().x_desc("time (s)").y_desc("deg").draw().map_err(plot_err)?;
    for (k, (label, colour)) in [("roll", BLUE), ("pitch", GREEN), ("yaw", RED)].into_iter().enumerate() {
        chart
            .draw_series(LineSeries::new(thin(&mut rows.iter().map(|r| (r.t_s, r.att_err_deg[k]))), colour))
            .map_err(plot_err)?
            .label(label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour));
    }
    chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(plot_err)?;
    root.present().map_err(plot_err)?;
    Ok(())
}
