//! `sartwin sweep`: one scenario flown with many seeds in parallel processes, or many
//! recordings replayed with one navigation configuration, and the navigation filter's
//! consistency over all of them (the Monte Carlo test of Bar-Shalom, Li and Kirubarajan,
//! *Estimation with Applications to Tracking and Navigation*, 2001, section 5.4.2).
//!
//! **Seeds** (`sartwin sweep SCENARIO --seeds N`): the scenario (with any `--set
//! table.key=value` applied to its text, and checked like any scenario file before anything
//! flies) is written to `OUT/scenario.toml` and flown once per seed, `--jobs` at a time, each
//! a `sartwin run` process of its own (`OUT/seed-S/`, its terminal output in
//! `OUT/logs/seed-S.txt`). **Recordings** (`sartwin sweep --recordings PATH...`): each
//! `run.mcap` (or every `*/run.mcap` under a folder, e.g. a seed sweep's) replayed with its
//! recorded navigation configuration, a `--nav` file's, and/or `--set copilot.nav.key=value`,
//! in threads (`OUT/replay-NAME/`).
//!
//! **What is compared**, per run and pooled (`sweep.csv`, `sweep.json`, `sweep.png`, and the
//! terminal):
//! - position RMSE (horizontal and vertical), attitude RMSE: pooled as the root of the mean
//!   square over every estimate of every run;
//! - position and velocity NEES (3 degrees of freedom each) and each sensor's NIS (per degree
//!   of freedom, over the whole run): the mean over the runs, against the two-sided 95 %
//!   bounds of the mean of N chi-square values (N runs: `chi2(N * dof) / (N * dof)`
//!   quantiles). A filter that is consistent lands inside; many published filters read
//!   around 4x their degrees of freedom (overconfident).
//! - the ensemble NEES against time: each run's NEES averaged over one-second bins (from
//!   its `nav.csv`), then over the runs; the fraction of the bins the average lies inside
//!   those bounds (about 95 % for a consistent filter) and the plot.
//!
//! Runs are independent, so the bounds hold for the mean over runs at one time exactly
//! (under the filter's own Gaussian assumptions); the time-averaged figures are compared
//! with the same bounds, which is lenient (a time average of correlated values varies less
//! than one value, but how much less depends on the correlation, which the filter does not
//! state). NIS counts accepted measurements only: a gate that refuses many biases it low.
//!
//! Exit status (`main`): 0 when every run ran, met its scenario's expectations and the
//! consistency figures lie inside their bounds; 1 otherwise (the table says which); 2 on
//! bad input.

use crate::navstats::{NavRow, NavSummary};
use anyhow::{Context, bail};
use plotters::prelude::*;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// The two-sided 95 % bounds of a chi-square variable with `dof` degrees of freedom
/// (Wilson and Hilferty's cube-root approximation: within 1 % of the exact quantiles from 20
/// degrees of freedom on, within 20 % at 3).
pub fn chi2_bounds_95(dof: f64) -> [f64; 2] {
    const Z: f64 = 1.959_963_984_540_054;
    let k = dof.max(1e-9);
    let a = 2.0 / (9.0 * k);
    let q = |z: f64| k * (1.0 - a + z * a.sqrt()).max(0.0).powi(3);
    [q(-Z), q(Z)]
}

/// The 95 % bounds of a mean of `n` independent chi-square values of `dof` degrees of
/// freedom each, per degree of freedom when `per_dof`.
pub fn mean_bounds_95(n: usize, dof: f64, per_dof: bool) -> [f64; 2] {
    let n = n.max(1) as f64;
    let [lo, hi] = chi2_bounds_95(n * dof);
    let scale = if per_dof { n * dof } else { n };
    [lo / scale, hi / scale]
}

/// Applies `table.key=value` settings to a scenario's text: the value is read as a TOML
/// value (a number, a boolean, a quoted string, an array or an inline table), or taken as a
/// string when it reads as none; missing tables are made. Errors name the setting.
pub fn apply_sets(text: &str, sets: &[String]) -> anyhow::Result<String> {
    let mut doc: toml_edit::DocumentMut = text.parse().context("the scenario is not TOML")?;
    for set in sets {
        let Some((path, value)) = set.split_once('=') else {
            bail!("--set '{set}': expected table.key=value");
        };
        let keys: Vec<&str> = path.trim().split('.').map(str::trim).collect();
        if keys.iter().any(|k| k.is_empty()) {
            bail!("--set '{set}': expected table.key=value (an empty key)");
        }
        let value = value.trim();
        let v: toml_edit::Value = value.parse().unwrap_or_else(|_| toml_edit::Value::from(value));
        let (last, tables) = keys.split_last().context("--set: an empty key")?;
        let mut item = doc.as_item_mut();
        for k in tables {
            let t = item.as_table_like_mut().with_context(|| format!("--set '{set}': '{k}' is not in a table"))?;
            if t.get(k).is_none() {
                let mut table = toml_edit::Table::new();
                table.set_implicit(true);
                t.insert(k, toml_edit::Item::Table(table));
            }
            item = t.get_mut(k).with_context(|| format!("--set '{set}': '{k}'"))?;
        }
        let t = item.as_table_like_mut().with_context(|| format!("--set '{set}': its parent is not a table"))?;
        t.insert(last, toml_edit::Item::Value(v));
    }
    Ok(doc.to_string())
}

/// One run of the sweep.
#[derive(Debug, Clone, Serialize)]
pub struct SweepRun {
    /// The seed (seed sweeps) or the recording's folder name (replays).
    pub label: String,
    /// Its folder.
    pub dir: PathBuf,
    /// Whether it ran and met its expectations (replays: whether it replayed).
    pub passed: bool,
    /// Why not, when it did not run (a crash, bad input).
    pub error: Option<String>,
    /// Its navigation figures (none without the filter).
    pub nav: Option<NavSummary>,
    /// Its estimates against the truth (for the ensemble NEES; not in sweep.json).
    #[serde(skip)]
    pub rows: Vec<NavRow>,
}

/// One pooled figure and its bounds.
#[derive(Debug, Clone, Serialize)]
pub struct Consistency {
    /// What (e.g. `nees_pos`, `nis_baro`).
    pub name: String,
    /// The mean over the runs.
    pub mean: f64,
    /// Its 95 % bounds.
    pub bounds: [f64; 2],
    /// Whether it lies inside.
    pub inside: bool,
}

/// The pooled figures.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Pooled {
    /// Runs with navigation figures.
    pub runs: usize,
    /// Root mean square over every estimate of every run, m and degrees.
    pub horizontal_rmse_m: f64,
    /// Vertical.
    pub vertical_rmse_m: f64,
    /// Roll and pitch.
    pub roll_pitch_rmse_deg: f64,
    /// Yaw.
    pub yaw_rmse_deg: f64,
    /// The largest horizontal error of any run, m.
    pub max_horizontal_error_m: f64,
    /// NEES and NIS means against their bounds.
    pub consistency: Vec<Consistency>,
    /// The one-second bins of the ensemble NEES (position, velocity) inside their bounds,
    /// as fractions.
    pub ensemble_inside: [f64; 2],
}

/// What a sweep found.
#[derive(Debug, Clone, Serialize)]
pub struct Sweep {
    /// The scenario or the recordings swept.
    pub what: String,
    /// The settings applied.
    pub sets: Vec<String>,
    /// Every run.
    pub runs: Vec<SweepRun>,
    /// Over all of them.
    pub pooled: Pooled,
    /// The ensemble NEES, per one-second bin.
    pub ensemble: Vec<EnsembleBin>,
    /// Wall time, s.
    pub wall_s: f64,
}

impl Sweep {
    /// Every run ran and met its expectations, and every consistency figure is inside.
    pub fn passed(&self) -> bool {
        self.runs.iter().all(|r| r.passed) && self.pooled.consistency.iter().all(|c| c.inside)
    }
}

/// One second of the ensemble NEES.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct EnsembleBin {
    /// The bin's start, s.
    pub t_s: f64,
    /// The mean over the runs of each run's mean position NEES in the bin.
    pub nees_pos: f64,
    /// The same for the velocity.
    pub nees_vel: f64,
    /// Runs with estimates in the bin.
    pub runs: usize,
}

/// A seed sweep's options.
#[derive(Debug, Clone)]
pub struct SeedSweep {
    /// Scenario name or path.
    pub scenario: String,
    /// The seeds flown.
    pub seeds: Vec<u64>,
    /// Processes at a time.
    pub jobs: usize,
    /// `table.key=value` settings.
    pub sets: Vec<String>,
    /// Output folder.
    pub out: PathBuf,
    /// The `sartwin` executable.
    pub exe: PathBuf,
    /// Draw each run's plots too.
    pub plots: bool,
    /// Show a progress bar on a terminal.
    pub progress: bool,
    /// Set to stop: no new runs start, the running ones are told to stop (SIGINT reaches
    /// them from the terminal), and the table covers what finished.
    pub stop: Arc<AtomicBool>,
}

/// The scenario's text by name or path.
fn scenario_text(name: &str) -> anyhow::Result<(String, String)> {
    if let Some((n, src)) = crate::SHIPPED.iter().find(|(n, _)| *n == name)
        && !Path::new(name).is_file()
    {
        return Ok((format!("scenarios/{n}.toml"), (*src).to_string()));
    }
    let text = std::fs::read_to_string(name).map_err(|e| anyhow::anyhow!("{name}: {e}"))?;
    Ok((name.to_string(), text))
}

fn bar(progress: bool, n: usize, what: &str) -> Option<indicatif::ProgressBar> {
    use std::io::IsTerminal;
    if !progress || !std::io::stderr().is_terminal() || std::env::var_os("CI").is_some() {
        return None;
    }
    let b = indicatif::ProgressBar::new(n as u64);
    let template = format!("{{bar:30}} {{pos}}/{{len}} {what}  {{msg}}  eta {{eta}}");
    if let Ok(style) = indicatif::ProgressStyle::with_template(&template) {
        b.set_style(style);
    }
    Some(b)
}

/// Flies the seeds and gathers their figures.
pub fn seeds(opts: &SeedSweep) -> anyhow::Result<Sweep> {
    let started = std::time::Instant::now();
    let (file, text) = scenario_text(&opts.scenario)?;
    let text = apply_sets(&text, &opts.sets).with_context(|| file.clone())?;
    let parsed =
        crate::schema::parse(&format!("{file} with the --set values"), &text).map_err(|e| anyhow::anyhow!("{e}"))?;
    std::fs::create_dir_all(opts.out.join("logs")).with_context(|| format!("creating {}", opts.out.display()))?;
    let path = opts.out.join("scenario.toml");
    let header = format!(
        "# {file} for `sartwin sweep`{}\n",
        if opts.sets.is_empty() { String::new() } else { format!(", with --set {}", opts.sets.join(" --set ")) }
    );
    std::fs::write(&path, format!("{header}{text}")).with_context(|| format!("writing {}", path.display()))?;
    let bar = bar(opts.progress, opts.seeds.len(), "seeds");
    let mut queue: std::collections::VecDeque<u64> = opts.seeds.iter().copied().collect();
    let mut running: Vec<(u64, Child)> = Vec::new();
    let mut runs = Vec::new();
    let (mut failed, mut done) = (0, 0);
    while !queue.is_empty() || !running.is_empty() {
        while running.len() < opts.jobs.max(1) && !opts.stop.load(Ordering::Relaxed) {
            let Some(seed) = queue.pop_front() else { break };
            running.push((seed, spawn(opts, &path, seed)?));
        }
        if opts.stop.load(Ordering::Relaxed) {
            queue.clear();
        }
        let mut still = Vec::new();
        for (seed, mut child) in running.drain(..) {
            match child.try_wait() {
                Ok(Some(status)) => {
                    let run = gather(&opts.out, seed, status.code());
                    done += 1;
                    failed += usize::from(!run.passed);
                    if let Some(b) = &bar {
                        b.inc(1);
                        b.set_message(format!("{failed} failed"));
                    }
                    runs.push(run);
                }
                Ok(None) => still.push((seed, child)),
                Err(e) => bail!("waiting for the run of seed {seed}: {e}"),
            }
        }
        running = still;
        if !running.is_empty() {
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    if done == 0 {
        bail!("no run finished");
    }
    runs.sort_by_key(|r| r.label.parse::<u64>().unwrap_or(u64::MAX));
    Ok(summarise(format!("{} ({})", parsed.name, file), opts.sets.clone(), runs, started.elapsed().as_secs_f64()))
}

fn seed_dir(out: &Path, seed: u64) -> PathBuf {
    out.join(format!("seed-{seed}"))
}

fn spawn(opts: &SeedSweep, scenario: &Path, seed: u64) -> anyhow::Result<Child> {
    let log_path = opts.out.join("logs").join(format!("seed-{seed}.txt"));
    let log = std::fs::File::create(&log_path).with_context(|| format!("creating {}", log_path.display()))?;
    let err = log.try_clone().with_context(|| format!("opening {}", log_path.display()))?;
    let mut cmd = Command::new(&opts.exe);
    cmd.arg("run").arg(scenario).arg("--seed").arg(seed.to_string()).arg("--out").arg(seed_dir(&opts.out, seed));
    cmd.arg("--force");
    if !opts.plots {
        cmd.arg("--no-plots");
    }
    cmd.stdin(Stdio::null()).stdout(log).stderr(err);
    cmd.spawn().with_context(|| format!("starting {}", opts.exe.display()))
}

/// A finished run's figures from its folder.
fn gather(out: &Path, seed: u64, code: Option<i32>) -> SweepRun {
    let dir = seed_dir(out, seed);
    let mut run = SweepRun {
        label: seed.to_string(),
        dir: dir.clone(),
        passed: code == Some(0),
        error: None,
        nav: None,
        rows: Vec::new(),
    };
    if !matches!(code, Some(0 | 1)) {
        let why = code.map_or("killed by a signal".to_string(), |c| format!("exit status {c}"));
        run.error = Some(format!("{why}; see logs/seed-{seed}.txt"));
        return run;
    }
    let summary = std::fs::read_to_string(dir.join("summary.json"))
        .map_err(anyhow::Error::from)
        .and_then(|s| Ok(serde_json::from_str::<serde_json::Value>(&s)?));
    match summary {
        Ok(v) => {
            run.nav = v["run"]["nav"].as_object().and_then(|_| serde_json::from_value(v["run"]["nav"].clone()).ok());
        }
        Err(e) => run.error = Some(format!("its summary.json: {e}")),
    }
    if run.nav.is_some() {
        match crate::navstats::read_csv(&dir.join("nav.csv")) {
            Ok(rows) => run.rows = rows,
            Err(e) => run.error = Some(format!("{e:#}")),
        }
    }
    run
}

/// A recording sweep's options.
#[derive(Debug, Clone)]
pub struct RecordingSweep {
    /// `run.mcap` files, or folders searched one level down for `*/run.mcap`.
    pub recordings: Vec<PathBuf>,
    /// The navigation keys to run instead of each recording's (a `--nav` file), before
    /// `sets`.
    pub nav: Option<copilot::NavConfig>,
    /// `copilot.nav.key=value` settings over each recording's (or `nav`'s) configuration.
    pub sets: Vec<String>,
    /// Threads at a time.
    pub jobs: usize,
    /// Output folder.
    pub out: PathBuf,
    /// Show a progress bar on a terminal.
    pub progress: bool,
}

/// The recordings a sweep replays: files as given, folders' `*/run.mcap` (sorted).
pub fn find_recordings(paths: &[PathBuf]) -> anyhow::Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for p in paths {
        if p.is_dir() {
            let mut found: Vec<PathBuf> = std::fs::read_dir(p)
                .with_context(|| format!("reading {}", p.display()))?
                .filter_map(|e| e.ok().map(|e| e.path().join("run.mcap")))
                .filter(|f| f.is_file())
                .collect();
            if p.join("run.mcap").is_file() {
                found.push(p.join("run.mcap"));
            }
            if found.is_empty() {
                bail!("{}: no run.mcap in it or in its folders", p.display());
            }
            found.sort();
            out.extend(found);
        } else if p.is_file() {
            out.push(p.clone());
        } else {
            bail!("{}: no such file or folder", p.display());
        }
    }
    Ok(out)
}

/// The configuration `sets` (`copilot.nav.key=value`) make of `base`.
pub fn nav_with_sets(base: &copilot::NavConfig, sets: &[String]) -> anyhow::Result<copilot::NavConfig> {
    if sets.is_empty() {
        return Ok(base.clone());
    }
    for s in sets {
        if !s.trim_start().starts_with("copilot.nav.") {
            bail!("--set '{s}': a replay changes only copilot.nav keys");
        }
    }
    let nav = toml::Value::try_from(base).context("writing the navigation configuration")?;
    let mut copilot = toml::Table::new();
    copilot.insert("nav".into(), nav);
    let mut doc = toml::Table::new();
    doc.insert("copilot".into(), toml::Value::Table(copilot));
    let text = toml::to_string(&doc).context("writing the navigation configuration")?;
    let text = apply_sets(&text, sets)?;
    let v: toml::Table = toml::from_str(&text).map_err(|e| anyhow::anyhow!("--set: {}", e.message()))?;
    let nav = v.get("copilot").and_then(|c| c.get("nav")).cloned().context("--set: no copilot.nav")?;
    let cfg: copilot::NavConfig =
        nav.try_into().map_err(|e: toml::de::Error| anyhow::anyhow!("--set: {}", e.message()))?;
    if let Some((key, why)) = cfg.problems().into_iter().next() {
        bail!("--set: copilot.nav.{key}: {why}");
    }
    Ok(cfg)
}

/// Replays the recordings and gathers their figures.
pub fn recordings(opts: &RecordingSweep) -> anyhow::Result<Sweep> {
    let started = std::time::Instant::now();
    let files = find_recordings(&opts.recordings)?;
    let bar = bar(opts.progress, files.len(), "recordings");
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results = std::sync::Mutex::new(Vec::new());
    std::thread::scope(|scope| {
        for _ in 0..opts.jobs.max(1).min(files.len()) {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(file) = files.get(i) else { break };
                    let run = replay_one(opts, file);
                    if let Some(b) = &bar {
                        b.inc(1);
                    }
                    if let Ok(mut r) = results.lock() {
                        r.push((i, run));
                    }
                }
            });
        }
    });
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let mut results = results.into_inner().unwrap_or_default();
    results.sort_by_key(|(i, _)| *i);
    let runs: Vec<SweepRun> = results.into_iter().map(|(_, r)| r).collect();
    if let Some(bad) = runs.iter().find(|r| r.error.as_deref().is_some_and(|e| e.starts_with("--set"))) {
        bail!("{}", bad.error.clone().unwrap_or_default());
    }
    let what = format!("{} recordings", runs.len());
    Ok(summarise(what, opts.sets.clone(), runs, started.elapsed().as_secs_f64()))
}

fn replay_one(opts: &RecordingSweep, file: &Path) -> SweepRun {
    let label = file
        .parent()
        .and_then(|p| p.file_name())
        .map_or_else(|| file.display().to_string(), |n| n.to_string_lossy().into_owned());
    let dir = opts.out.join(format!("replay-{label}"));
    let mut run = SweepRun { label, dir: dir.clone(), passed: false, error: None, nav: None, rows: Vec::new() };
    let result = (|| -> anyhow::Result<crate::replay::Replayed> {
        let bytes = std::fs::read(file).with_context(|| format!("reading {}", file.display()))?;
        let name = file.display().to_string();
        let base = match &opts.nav {
            Some(n) => n.clone(),
            None => crate::replay::recorded_nav(&bytes, &name)?,
        };
        let cfg = nav_with_sets(&base, &opts.sets)?;
        let r = crate::replay::replay(&bytes, &name, Some(cfg))?;
        crate::replay::write_outputs(&dir, &r)?;
        Ok(r)
    })();
    match result {
        Ok(r) => {
            run.passed = true;
            run.nav = Some(r.summary.clone());
            run.rows = r.rows;
        }
        Err(e) => run.error = Some(format!("{e:#}")),
    }
    run
}

/// Each sensor's NIS tallies in a run: (name, dof, sum).
fn nis_of(n: &NavSummary) -> Vec<(String, u64, f64)> {
    let mut out = Vec::new();
    for s in n.sensor_table.iter().flat_map(|t| &t.sensors) {
        let name = s.sensor.to_string();
        if s.run_nis.dof > 0 {
            out.push((
                if s.rate_nis.is_some() { format!("{name}_range") } else { name.clone() },
                s.run_nis.dof,
                s.run_nis.sum,
            ));
        }
        if let Some(r) = s.rate_nis.filter(|r| r.dof > 0) {
            out.push((format!("{name}_rate"), r.dof, r.sum));
        }
        if let Some(r) = s.carrier_nis.filter(|r| r.dof > 0) {
            out.push((format!("{name}_carrier"), r.dof, r.sum));
        }
    }
    out
}

/// The pooled figures and the ensemble NEES of `runs`.
pub fn summarise(what: String, sets: Vec<String>, runs: Vec<SweepRun>, wall_s: f64) -> Sweep {
    let navs: Vec<&NavSummary> = runs.iter().filter_map(|r| r.nav.as_ref()).filter(|n| n.estimates > 0).collect();
    let mut pooled = Pooled { runs: navs.len(), ..Pooled::default() };
    let total: f64 = navs.iter().map(|n| n.estimates as f64).sum::<f64>().max(1.0);
    let ms = |f: &dyn Fn(&NavSummary) -> f64| {
        (navs.iter().map(|n| f(n).powi(2) * n.estimates as f64).sum::<f64>() / total).sqrt()
    };
    pooled.horizontal_rmse_m = ms(&|n| n.horizontal_rmse_m);
    pooled.vertical_rmse_m = ms(&|n| n.vertical_rmse_m);
    pooled.roll_pitch_rmse_deg = ms(&|n| n.roll_pitch_rmse_deg);
    pooled.yaw_rmse_deg = ms(&|n| n.yaw_rmse_deg);
    pooled.max_horizontal_error_m = navs.iter().map(|n| n.max_horizontal_error_m).fold(0.0, f64::max);
    let k = navs.len();
    if k > 0 {
        let mut push = |name: &str, mean: f64, bounds: [f64; 2]| {
            let inside = mean >= bounds[0] && mean <= bounds[1];
            pooled.consistency.push(Consistency { name: name.into(), mean, bounds, inside });
        };
        let b3 = mean_bounds_95(k, 3.0, false);
        push("nees_pos", navs.iter().map(|n| n.mean_nees_pos).sum::<f64>() / k as f64, b3);
        push("nees_vel", navs.iter().map(|n| n.mean_nees_vel).sum::<f64>() / k as f64, b3);
        let mut names: Vec<String> = navs.iter().flat_map(|n| nis_of(n).into_iter().map(|x| x.0)).collect();
        names.sort();
        names.dedup();
        for name in names {
            let means: Vec<f64> = navs
                .iter()
                .filter_map(|n| nis_of(n).into_iter().find(|x| x.0 == name))
                .map(|(_, d, s)| s / d as f64)
                .collect();
            let mean = means.iter().sum::<f64>() / means.len().max(1) as f64;
            push(&format!("nis_{name}"), mean, mean_bounds_95(means.len(), 1.0, true));
        }
    }
    let ensemble = ensemble_nees(&runs);
    let b = mean_bounds_95(k, 3.0, false);
    let full: Vec<_> = ensemble.iter().filter(|e| e.runs == k && k > 0).collect();
    let frac = |f: &dyn Fn(&EnsembleBin) -> f64| {
        if full.is_empty() {
            0.0
        } else {
            full.iter().filter(|e| (b[0]..=b[1]).contains(&f(e))).count() as f64 / full.len() as f64
        }
    };
    pooled.ensemble_inside = [frac(&|e| e.nees_pos), frac(&|e| e.nees_vel)];
    Sweep { what, sets, runs, pooled, ensemble, wall_s }
}

/// Per one-second bin: the mean over runs of each run's mean NEES in the bin.
fn ensemble_nees(runs: &[SweepRun]) -> Vec<EnsembleBin> {
    let mut bins: std::collections::BTreeMap<i64, (f64, f64, usize)> = Default::default();
    for r in runs.iter().filter(|r| r.nav.is_some()) {
        let mut own: std::collections::BTreeMap<i64, (f64, f64, usize)> = Default::default();
        for row in r.rows.iter().filter(|x| x.nees_pos.is_finite() && x.nees_vel.is_finite()) {
            let e = own.entry(row.t_s.floor() as i64).or_default();
            (e.0, e.1, e.2) = (e.0 + row.nees_pos, e.1 + row.nees_vel, e.2 + 1);
        }
        for (t, (p, v, n)) in own {
            let e = bins.entry(t).or_default();
            (e.0, e.1, e.2) = (e.0 + p / n as f64, e.1 + v / n as f64, e.2 + 1);
        }
    }
    bins.into_iter()
        .map(|(t, (p, v, n))| EnsembleBin { t_s: t as f64, nees_pos: p / n as f64, nees_vel: v / n as f64, runs: n })
        .collect()
}

/// `sweep.csv` (one row per run, then `pooled`), `sweep.json` and `sweep.png` in `dir`.
pub fn write_outputs(dir: &Path, s: &Sweep) -> anyhow::Result<()> {
    use std::fmt::Write as _;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let nis_names: Vec<String> =
        s.pooled.consistency.iter().filter_map(|c| c.name.strip_prefix("nis_").map(str::to_string)).collect();
    let mut csv = String::from(
        "run,passed,estimates,horizontal_rmse_m,vertical_rmse_m,max_horizontal_error_m,roll_pitch_rmse_deg,yaw_rmse_deg,mean_nees_pos,mean_nees_vel,inside_3_sigma",
    );
    for n in &nis_names {
        let _ = write!(csv, ",nis_{n}");
    }
    csv.push_str(",error\n");
    for r in &s.runs {
        let _ = write!(csv, "{},{}", r.label, r.passed);
        match &r.nav {
            Some(n) => {
                let _ = write!(
                    csv,
                    ",{},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4}",
                    n.estimates,
                    n.horizontal_rmse_m,
                    n.vertical_rmse_m,
                    n.max_horizontal_error_m,
                    n.roll_pitch_rmse_deg,
                    n.yaw_rmse_deg,
                    n.mean_nees_pos,
                    n.mean_nees_vel,
                    n.inside_3_sigma
                );
                let tallies = nis_of(n);
                for name in &nis_names {
                    match tallies.iter().find(|x| &x.0 == name) {
                        Some((_, d, sum)) => {
                            let _ = write!(csv, ",{:.4}", sum / *d as f64);
                        }
                        None => csv.push(','),
                    }
                }
            }
            None => csv.push_str(&",".repeat(9 + nis_names.len())),
        }
        let _ = writeln!(csv, ",{}", r.error.as_deref().unwrap_or("").replace([',', '\n'], ";"));
    }
    let p = &s.pooled;
    let find = |n: &str| p.consistency.iter().find(|c| c.name == n).map_or(f64::NAN, |c| c.mean);
    let _ = write!(
        csv,
        "pooled,{},{},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},",
        s.passed(),
        p.runs,
        p.horizontal_rmse_m,
        p.vertical_rmse_m,
        p.max_horizontal_error_m,
        p.roll_pitch_rmse_deg,
        p.yaw_rmse_deg,
        find("nees_pos"),
        find("nees_vel")
    );
    for name in &nis_names {
        let _ = write!(csv, ",{:.4}", find(&format!("nis_{name}")));
    }
    csv.push_str(",\n");
    crate::outputs::write_whole(&dir.join("sweep.csv"), csv.as_bytes())?;
    crate::outputs::write_whole(&dir.join("sweep.json"), &serde_json::to_vec_pretty(s)?)?;
    write_plot(&dir.join("sweep.png"), s)
}

/// sweep.png: per run the horizontal and vertical RMSE, per run the mean NEES with the
/// bounds of one run's mean, and the ensemble NEES against time with its bounds.
fn write_plot(path: &Path, s: &Sweep) -> anyhow::Result<()> {
    use crate::outputs::plot_err;
    crate::outputs::register_font();
    let runs: Vec<(usize, &NavSummary)> = s.runs.iter().filter_map(|r| r.nav.as_ref()).enumerate().collect();
    let labels: Vec<&str> = s.runs.iter().filter(|r| r.nav.is_some()).map(|r| r.label.as_str()).collect();
    let label = |x: &f64| {
        let i = x.round();
        if (x - i).abs() < 0.01 && i >= 0.0 {
            labels.get(i as usize).copied().unwrap_or("").to_string()
        } else {
            String::new()
        }
    };
    let root = BitMapBackend::new(path, (1000, 1000)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_err)?;
    let panels = root.split_evenly((3, 1));
    let n = runs.len().max(1) as f64;
    let top = runs.iter().map(|(_, r)| r.horizontal_rmse_m.max(r.vertical_rmse_m)).fold(0.1, f64::max) * 1.15;
    let mut c = ChartBuilder::on(&panels[0])
        .caption(
            format!(
                "{}: position RMSE per run (pooled: {:.2} m horizontal, {:.2} m vertical)",
                s.what, s.pooled.horizontal_rmse_m, s.pooled.vertical_rmse_m
            ),
            ("sans-serif", 16),
        )
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(50)
        .build_cartesian_2d(-0.5..n - 0.5, 0.0..top)
        .map_err(plot_err)?;
    c.configure_mesh()
        .x_desc("run (seed or recording)")
        .x_label_formatter(&label)
        .y_desc("m")
        .draw()
        .map_err(plot_err)?;
    for (k, (label, colour, f)) in [
        ("horizontal", BLUE, (|r: &NavSummary| r.horizontal_rmse_m) as fn(&NavSummary) -> f64),
        ("vertical", GREEN, |r: &NavSummary| r.vertical_rmse_m),
    ]
    .into_iter()
    .enumerate()
    {
        let dx = if k == 0 { -0.2 } else { 0.0 };
        c.draw_series(runs.iter().map(|(i, r)| {
            Rectangle::new([(*i as f64 + dx - 0.0, 0.0), (*i as f64 + dx + 0.2, f(r))], colour.filled())
        }))
        .map_err(plot_err)?
        .label(label)
        .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 15, y + 5)], colour.filled()));
    }
    c.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(plot_err)?;
    let b1 = mean_bounds_95(1, 3.0, false);
    let top = runs.iter().map(|(_, r)| r.mean_nees_pos.max(r.mean_nees_vel)).fold(b1[1], f64::max) * 1.15;
    let mut c = ChartBuilder::on(&panels[1])
        .caption(
            "mean NEES per run (3 if consistent; red: the 95 % bounds of the mean over all runs)",
            ("sans-serif", 16),
        )
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(50)
        .build_cartesian_2d(-0.5..n - 0.5, 0.0..top)
        .map_err(plot_err)?;
    c.configure_mesh().x_desc("run (seed or recording)").x_label_formatter(&label).draw().map_err(plot_err)?;
    let bk = mean_bounds_95(runs.len(), 3.0, false);
    for y in bk {
        c.draw_series(LineSeries::new([(-0.5, y), (n - 0.5, y)], RED.mix(0.7))).map_err(plot_err)?;
    }
    for (label, colour, f) in [
        ("position", BLUE, (|r: &NavSummary| r.mean_nees_pos) as fn(&NavSummary) -> f64),
        ("velocity", MAGENTA, |r: &NavSummary| r.mean_nees_vel),
    ] {
        c.draw_series(runs.iter().map(|(i, r)| Circle::new((*i as f64, f(r)), 4, colour.filled())))
            .map_err(plot_err)?
            .label(label)
            .legend(move |(x, y)| Circle::new((x + 7, y), 4, colour.filled()));
    }
    c.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(plot_err)?;
    let e = &s.ensemble;
    let (t0, t1) = (e.first().map_or(0.0, |x| x.t_s), e.last().map_or(1.0, |x| x.t_s + 1.0));
    let top = e.iter().map(|x| x.nees_pos.max(x.nees_vel)).fold(bk[1], f64::max).min(bk[1] * 5.0) * 1.1;
    let mut c = ChartBuilder::on(&panels[2])
        .caption(
            format!(
                "ensemble NEES over {} runs (1 s bins; inside the bounds: {:.0} % position, {:.0} % velocity)",
                runs.len(),
                100.0 * s.pooled.ensemble_inside[0],
                100.0 * s.pooled.ensemble_inside[1]
            ),
            ("sans-serif", 16),
        )
        .margin(8)
        .x_label_area_size(30)
        .y_label_area_size(50)
        .build_cartesian_2d(t0..t1.max(t0 + 1.0), 0.0..top)
        .map_err(plot_err)?;
    c.configure_mesh().x_desc("time (s)").draw().map_err(plot_err)?;
    for y in bk {
        c.draw_series(LineSeries::new([(t0, y), (t1, y)], RED.mix(0.7))).map_err(plot_err)?;
    }
    for (label, colour, k) in [("position", BLUE, 1), ("velocity", MAGENTA, 2)] {
        let pts = e.iter().map(move |x| (x.t_s, if k == 1 { x.nees_pos } else { x.nees_vel }.min(top)));
        c.draw_series(LineSeries::new(pts, colour))
            .map_err(plot_err)?
            .label(label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour));
    }
    c.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(plot_err)?;
    root.present().map_err(plot_err)?;
    Ok(())
}

/// The terminal's table.
pub fn text(s: &Sweep) -> String {
    use std::fmt::Write as _;
    let mut t = String::new();
    let _ = writeln!(
        t,
        "sweep of {}{}: {} runs in {:.1} s",
        s.what,
        if s.sets.is_empty() { String::new() } else { format!(" with {}", s.sets.join(", ")) },
        s.runs.len(),
        s.wall_s
    );
    let _ = writeln!(
        t,
        "{:<10} {:<6} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8}",
        "run", "passed", "H rmse", "V rmse", "rp deg", "yaw deg", "NEES p", "NEES v"
    );
    for r in &s.runs {
        match (&r.nav, &r.error) {
            (Some(n), _) => {
                let _ = writeln!(
                    t,
                    "{:<10} {:<6} {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>8.2}",
                    r.label,
                    r.passed,
                    n.horizontal_rmse_m,
                    n.vertical_rmse_m,
                    n.roll_pitch_rmse_deg,
                    n.yaw_rmse_deg,
                    n.mean_nees_pos,
                    n.mean_nees_vel
                );
            }
            (None, Some(e)) => {
                let _ = writeln!(t, "{:<10} {:<6} {e}", r.label, r.passed);
            }
            (None, None) => {
                let _ = writeln!(t, "{:<10} {:<6} (no navigation filter)", r.label, r.passed);
            }
        }
    }
    let p = &s.pooled;
    if p.runs > 0 {
        let _ = writeln!(
            t,
            "pooled over {} runs: RMSE {:.2} m horizontal, {:.2} m vertical, roll/pitch {:.2} deg, yaw {:.2} deg; largest horizontal error {:.2} m",
            p.runs,
            p.horizontal_rmse_m,
            p.vertical_rmse_m,
            p.roll_pitch_rmse_deg,
            p.yaw_rmse_deg,
            p.max_horizontal_error_m
        );
        for c in &p.consistency {
            let _ = writeln!(
                t,
                "  {:<16} {:>7.3}  95% bounds [{:.3}, {:.3}]  {}",
                c.name,
                c.mean,
                c.bounds[0],
                c.bounds[1],
                if c.inside { "inside" } else { "OUTSIDE" }
            );
        }
        let _ = writeln!(
            t,
            "  ensemble NEES inside its bounds in {:.0} % (position) and {:.0} % (velocity) of the 1 s bins",
            100.0 * p.ensemble_inside[0],
            100.0 * p.ensemble_inside[1]
        );
    }
    let failed = s.runs.iter().filter(|r| !r.passed).count();
    let _ = writeln!(
        t,
        "{}",
        if s.passed() {
            "PASSED".to_string()
        } else {
            format!(
                "FAILED ({failed} runs failed; consistency figures outside: {})",
                p.consistency.iter().filter(|c| !c.inside).count()
            )
        }
    );
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The approximation against tabulated quantiles (scipy.stats.chi2.ppf).
    #[test]
    fn the_chi_square_bounds_match_the_tables() {
        for (k, lo, hi) in [(20.0, 9.591, 34.170), (60.0, 40.482, 83.298), (300.0, 253.912, 349.874)] {
            let [a, b] = chi2_bounds_95(k);
            assert!((a / lo - 1.0).abs() < 0.01 && (b / hi - 1.0).abs() < 0.01, "{k}: {a} {b}");
        }
        let [a, b] = mean_bounds_95(20, 3.0, false);
        assert!((a - 40.482 / 20.0).abs() < 0.03 && (b - 83.298 / 20.0).abs() < 0.03);
    }

    #[test]
    fn sets_change_existing_keys_and_make_missing_tables() {
        let text = "[run]\nseed = 1\n\n[copilot]\nsensors = [\"imu\"]\n";
        let out = apply_sets(
            text,
            &["run.seed=4".into(), "copilot.nav.gnss=tight".into(), "copilot.nav.baro_sigma_m = 0.5".into()],
        )
        .expect("applies");
        let v: toml::Table = toml::from_str(&out).expect("TOML");
        assert_eq!(v["run"]["seed"].as_integer(), Some(4));
        assert_eq!(v["copilot"]["nav"]["gnss"].as_str(), Some("tight"));
        assert_eq!(v["copilot"]["nav"]["baro_sigma_m"].as_float(), Some(0.5));
        assert_eq!(v["copilot"]["sensors"][0].as_str(), Some("imu"));
        for bad in ["run.seed", "=3", "run..seed=3", "run.seed.x=1"] {
            assert!(apply_sets(text, &[bad.to_string()]).is_err(), "{bad}");
        }
    }

    #[test]
    fn replay_sets_touch_only_the_navigation_keys() {
        let base = copilot::NavConfig::default();
        let cfg = nav_with_sets(&base, &["copilot.nav.baro_sigma_m=0.25".into()]).expect("applies");
        assert_eq!(cfg.baro_sigma_m, 0.25);
        assert!(nav_with_sets(&base, &["run.seed=2".into()]).is_err());
        assert!(nav_with_sets(&base, &["copilot.nav.no_such_key=2".into()]).is_err());
        assert!(nav_with_sets(&base, &["copilot.nav.baro_sigma_m=-1".into()]).is_err());
    }
}
