//! `sartwin`: run, validate and list scenarios, and benchmark the loop.
//!
//! Exit codes: 0 when the run's expectations hold, 1 when they fail, 2 on bad input.

use anyhow::Context;
use clap::{Parser, Subcommand};
use scenarios::recorder::ChunkCompression;

mod bench;
mod detectbench;
mod mapbench;
mod navbench;
mod searchbench;
use scenarios::{eval, outputs, runner};
use std::net::{SocketAddr, ToSocketAddrs};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::Ordering;

#[derive(Parser)]
#[command(
    name = "sartwin",
    version,
    about = "Search-and-rescue MAV digital twin: headless scenarios, SITL autopilot over MAVLink, MCAP recording"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Option<Cmd>,
}

#[derive(Subcommand)]
enum Cmd {
    /// Fly a scenario (default: the waypoint mission) and write its outputs.
    Run(RunArgs),
    /// Check a scenario file and report every problem with its line.
    Validate {
        /// Scenario name or path.
        scenario: String,
    },
    /// List the shipped scenarios.
    List,
    /// Geodesy filter (for reference checks): reads lines `lat0 lon0 h0 lat lon h` (degrees,
    /// metres) and prints `n e d lat' lon' h'`: the NED of the point at the origin and the
    /// point recovered from that NED.
    #[command(hide = true)]
    Geo,
    /// Render a labelled thermal dataset (COCO + YOLO, 8-bit and raw 16-bit frames) from a
    /// scenario's world, victims and distractors, randomising viewpoint and conditions.
    Dataset {
        /// Scenario name or path (its [thermal] and [dataset] tables).
        scenario: String,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Frames in all.
        #[arg(long, default_value_t = 200)]
        frames: u32,
        /// Base seed (default: the scenario's).
        #[arg(long)]
        seed: Option<u64>,
        /// Fraction of scenario seeds in the training split.
        #[arg(long, default_value_t = 0.8)]
        split: f64,
        /// Also write instance masks (16-bit PNG ids).
        #[arg(long)]
        masks: bool,
    },
    /// Time a scenario (physics + sensors + autopilot + copilot link + recording), with each
    /// recording compression and without recording.
    Bench {
        /// Repetitions.
        #[arg(long, default_value_t = 3)]
        runs: u32,
        /// Scenario to time.
        #[arg(long, default_value = "waypoints")]
        scenario: String,
        /// Also time each sensor model alone (per call and per simulated second).
        #[arg(long)]
        sensors: bool,
        /// Time the copilot's navigation filter instead: its update rates alone, and a run
        /// of `open_sky` with and without it.
        #[arg(long)]
        nav: bool,
        /// Time the thermal camera instead: frames per second at 640x512 on a
        /// shipwreck-sized scene, and the dataset generation rate.
        #[arg(long)]
        thermal: bool,
        /// Time the victim detector instead: each step per 640x512 frame beside OpenCV's.
        #[arg(long)]
        detect: bool,
        /// Time the shipwreck trial instead: the thermal camera at 30 Hz with the victim
        /// search on every frame, beside the same without the search (real-time factors).
        #[arg(long)]
        search: bool,
        /// Time the aerial mapping instead: 100 of the rubble field's mapping images to a
        /// georeferenced mosaic, stage by stage (target: 60 s).
        #[arg(long)]
        map: bool,
        /// With --map: map this recording's images instead of flying the rubble field.
        #[arg(long, requires = "map")]
        recording: Option<PathBuf>,
        /// With --map: a Python with pycolmap (e.g. .venv/bin/python) to time COLMAP on
        /// the same images beside ours.
        #[arg(long, requires = "map")]
        colmap: Option<PathBuf>,
        /// With --detect: thermal images or folders to time on (default: procedural frames).
        #[arg(long, num_args = 1.., requires = "detect")]
        images: Vec<PathBuf>,
        /// Measure memory instead: a long recorded flight of the hall with every sensor,
        /// then many short runs in one process; RSS early, late and at peak, and soak.png.
        #[arg(long)]
        soak: bool,
        /// Simulated hours of the soak's flight.
        #[arg(long, default_value_t = 2.0, requires = "soak")]
        hours: f64,
        /// Short runs after the soak's flight.
        #[arg(long, default_value_t = 100, requires = "soak")]
        short_runs: u32,
        /// Folder for the soak's recording and plot (default: runs/soak).
        #[arg(long, requires = "soak")]
        out: Option<PathBuf>,
        /// Chunk compression the target is judged on (each round also flies the other two
        /// and no recording).
        #[arg(long, value_enum, default_value_t)]
        compression: ChunkCompression,
        /// Also write the report into this Markdown file (e.g. BENCHMARKS.md), replacing
        /// the section of the same command.
        #[arg(long)]
        report: Option<PathBuf>,
    },
    /// Characterise the simulated IMU as on a bench: a static record, its Allan deviation
    /// per axis against the model's curve, the random walks and in-run bias stability read
    /// from it; writes allan.png, allan.json and the record (imu_static.f64).
    Allan {
        /// Hours of static record.
        #[arg(long, default_value_t = 1.0)]
        hours: f64,
        /// IMU parameter set.
        #[arg(long, value_enum, default_value_t = ImuPresetArg::Adis16448)]
        preset: ImuPresetArg,
        /// Seed of the IMU's errors.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Output folder (default: runs/allan).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Rewrite a recording whose writer died (killed, out of disk) into a finished file
    /// that every MCAP reader opens: what its whole chunks hold.
    Recover {
        /// The unfinished run.mcap.
        input: PathBuf,
        /// Where to write (default: beside it, NAME.recovered.mcap).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Run the copilot's navigation again on a recording's sensor messages (the recorded
    /// configuration, or a changed one): estimate.tum and replay.json, and whether the
    /// estimates are the recorded ones byte for byte.
    Replay {
        /// A run.mcap of a scenario with [copilot.nav].
        input: PathBuf,
        /// A TOML file of navigation keys (those of [copilot.nav]) to run instead.
        #[arg(long)]
        nav: Option<PathBuf>,
        /// Output folder for estimate.tum and replay.json (default: only print).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Make the aerial map of a recording's mapping images (thesis chapter 4: ORB features,
    /// pairs pre-selected by the haversine distance, matches verified by homography, bundle
    /// adjustment on the geotags, mosaic on the flat ground): map.png, a GeoTIFF, KML, and
    /// map.json with the report (and with --scenario the error at the world's checkpoints).
    Map {
        /// A run.mcap with /mapping/image and the copilot's estimate (/copilot/nav).
        input: PathBuf,
        /// Output folder (default: the recording's folder: map.png, map.tif, map.kml, map.json).
        #[arg(long)]
        out: Option<PathBuf>,
        /// The scenario flown (name or path): its ground marks become checkpoints.
        #[arg(long)]
        scenario: Option<String>,
        /// A TOML file of mapping parameters (copilot::mapping::MapParams) to use.
        #[arg(long)]
        params: Option<PathBuf>,
    },
    /// Fly a scenario with many seeds in parallel processes (or replay many recordings
    /// with one navigation configuration) and test the navigation filter's consistency over
    /// all of them: per run and pooled RMSE, mean NEES and NIS against their chi-square
    /// bounds; sweep.csv, sweep.json and sweep.png. Exit status 1 when a run failed or a
    /// figure lies outside its bounds.
    Sweep {
        /// Scenario name or path (a seed sweep).
        #[arg(required_unless_present = "recordings", conflicts_with = "recordings")]
        scenario: Option<String>,
        /// Seeds to fly.
        #[arg(long, default_value_t = 20)]
        seeds: u32,
        /// The first seed (seeds FIRST, FIRST+1, ...).
        #[arg(long, default_value_t = 1)]
        first_seed: u64,
        /// Runs at a time (default: the machine's cores).
        #[arg(long)]
        jobs: Option<usize>,
        /// Change a scenario key first, e.g. copilot.nav.baro_sigma_m=0.3 (repeatable; with
        /// --recordings only copilot.nav keys).
        #[arg(long = "set", value_name = "TABLE.KEY=VALUE")]
        sets: Vec<String>,
        /// Replay these recordings instead (run.mcap files, or folders holding */run.mcap,
        /// such as an earlier sweep's).
        #[arg(long, num_args = 1..)]
        recordings: Vec<PathBuf>,
        /// With --recordings: a TOML file of navigation keys to run instead of each
        /// recording's.
        #[arg(long, requires = "recordings")]
        nav: Option<PathBuf>,
        /// Draw each run's plots too.
        #[arg(long)]
        plots: bool,
        /// Output folder (default: runs/sweep-SCENARIO, or runs/sweep-replay).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Run the copilot's victim detector (thesis 5.1.2-5.1.3) on thermal images (8- or
    /// 16-bit PNG, JPEG, TIFF; files or folders) or on recordings' thermal frames; write COCO
    /// results and annotated images, and with labels (VOC XML beside the images, a COCO file,
    /// or a recording's truth) print precision, recall and F1 for persons. Exit status 1 when
    /// an image could not be read (the others are still processed).
    Detect {
        /// Images, folders of images, or run.mcap recordings.
        #[arg(required = true)]
        inputs: Vec<PathBuf>,
        /// A COCO labels file (default: NAME.xml beside each image, or a recording's truth).
        #[arg(long)]
        labels: Option<PathBuf>,
        /// A TOML file of parameters: [normalization], [detector] (the scenario's
        /// [copilot.thermal] layout).
        #[arg(long)]
        params: Option<PathBuf>,
        /// Change a parameter, e.g. detector.intensity_threshold=190 (repeatable).
        #[arg(long = "set", value_name = "TABLE.KEY=VALUE")]
        sets: Vec<String>,
        /// Colour map of the annotated images: grey, iron or jet.
        #[arg(long, default_value = "iron")]
        colour: String,
        /// Skip the annotated images.
        #[arg(long)]
        no_annotate: bool,
        /// Output folder.
        #[arg(long, default_value = "runs/detect")]
        out: PathBuf,
    },
    /// The victim detector's recall and precision against altitude (thesis 5.1.5): views of
    /// a scenario's scene rendered at each height, the detector on the raw frames;
    /// altitude.csv, altitude.json and altitude.png.
    DetectAltitude {
        /// Scenario name or path (its [thermal], [dataset] and [copilot.thermal] tables).
        scenario: String,
        /// Lowest altitude, m.
        #[arg(long, default_value_t = 15.0)]
        from: f64,
        /// Highest altitude, m.
        #[arg(long, default_value_t = 60.0)]
        to: f64,
        /// Step, m.
        #[arg(long, default_value_t = 5.0)]
        step: f64,
        /// Views per altitude.
        #[arg(long, default_value_t = 20)]
        frames: u32,
        /// Seed (default: the scenario's).
        #[arg(long)]
        seed: Option<u64>,
        /// Output folder.
        #[arg(long, default_value = "runs/detect-altitude")]
        out: PathBuf,
    },
    /// Fuzz an edge with seeded hostile input and report what would have taken a run
    /// down (exit status 1 when anything did).
    #[command(subcommand)]
    Fuzz(FuzzTarget),
}

/// `sensors_sim::imu::ImuPreset` on the command line.
#[derive(Clone, Copy, clap::ValueEnum)]
enum ImuPresetArg {
    /// The ADIS16448 datasheet (the default of `[sensors.imu]`).
    Adis16448,
    /// The MAV simulators' values (RotorS, PX4 SITL).
    Rotors,
}

#[derive(Subcommand)]
enum FuzzTarget {
    /// Fly a scenario again and again with a hostile ground station on the GCS link:
    /// wild values in every message the autopilot acts on, random and corrupted frames,
    /// floods, and on a signed link unsigned, forged, replayed and stale frames.
    Mavlink {
        /// Frames to send in all.
        #[arg(long, default_value_t = 1_000_000)]
        frames: u64,
        /// Campaign seed (each run's seed is derived from it and printed with a finding).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Scenario flown.
        #[arg(long, default_value = "waypoints")]
        scenario: String,
        /// Sign the GCS link.
        #[arg(long)]
        signed: bool,
        /// Simulated seconds per run.
        #[arg(long, default_value_t = 60.0)]
        duration_s: f64,
        /// Folder for the runs' outputs (default: runs/fuzz-mavlink).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Mutate shipped scenarios (lines deleted, duplicated and swapped, extreme numbers,
    /// wrong types, unknown keys, truncation, bytes that are not UTF-8): every rejection
    /// must name its line, and every mutant the validator accepts must fly without error.
    Scenario {
        /// Mutants to try.
        #[arg(long, default_value_t = 10_000)]
        mutants: u64,
        /// Campaign seed (each mutant is derived from it and its index).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Scenario mutated (repeatable; default: every shipped one).
        #[arg(long)]
        scenario: Vec<String>,
        /// Simulated seconds each accepted mutant flies.
        #[arg(long, default_value_t = 2.0)]
        duration_s: f64,
        /// Folder for the runs' outputs and the findings (default: runs/fuzz-scenario).
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

#[derive(clap::Args, Default)]
struct RunArgs {
    /// Scenario name (see `sartwin list`) or path to a .toml file.
    scenario: Option<String>,
    /// Seed (default: the scenario's).
    #[arg(long)]
    seed: Option<u64>,
    /// Output folder (default: runs/<scenario>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Pace the simulation to the wall clock.
    #[arg(long)]
    realtime: bool,
    /// Speed factor for --realtime (2 = twice real time; default 1).
    #[arg(long)]
    speed: Option<f64>,
    /// Send telemetry to a ground station, e.g. udp:127.0.0.1:14550 (needs --realtime).
    #[arg(long)]
    gcs: Option<String>,
    /// Listen for the GCS on this address, e.g. 0.0.0.0:14551 (default: loopback; needed
    /// when the ground station is on another machine).
    #[arg(long)]
    gcs_bind: Option<String>,
    /// Sign the GCS link with this 64-hex-digit key (refuses unsigned commands).
    #[arg(long)]
    sign_key: Option<String>,
    /// Skip the PNG plots.
    #[arg(long)]
    no_plots: bool,
    /// Replace the run outputs in an --out folder that holds something else than a
    /// previous run of this scenario.
    #[arg(long)]
    force: bool,
    /// How run.mcap's chunks are compressed: lz4 (fast), zstd (smallest, for archiving) or
    /// none (fastest, largest).
    #[arg(long, value_enum, default_value_t)]
    compression: ChunkCompression,
}

/// The bench's command line as its report's heading: the arguments without `--report` and
/// its value.
fn bench_args(args: &[String]) -> String {
    let mut out = Vec::new();
    let mut skip = false;
    for a in args {
        if skip {
            skip = false;
            continue;
        }
        if a == "--report" {
            skip = true;
            continue;
        }
        out.push(a.as_str());
    }
    out.join(" ")
}

fn parse_gcs(s: &str) -> Result<SocketAddr, String> {
    let rest = s.strip_prefix("udp:").ok_or_else(|| format!("--gcs '{s}': expected udp:HOST:PORT"))?;
    rest.to_socket_addrs()
        .map_err(|e| format!("--gcs '{s}': {e}"))?
        .next()
        .ok_or_else(|| format!("--gcs '{s}': no address"))
}

fn parse_bind(s: &str) -> Result<SocketAddr, String> {
    let rest = s.strip_prefix("udp:").unwrap_or(s);
    rest.to_socket_addrs()
        .map_err(|e| format!("--gcs-bind '{s}': {e}"))?
        .next()
        .ok_or_else(|| format!("--gcs-bind '{s}': no address"))
}

/// Mesa's Vulkan drivers print "error: XDG_RUNTIME_DIR is invalid or not set in the
/// environment." when the renderer probes them on a machine with no login session (a CI
/// runner, a container, ssh without a session). That is not an error of ours, so the
/// process gives itself a private runtime directory (`$TMPDIR/sartwin-runtime-UID`, mode
/// 0700, owned by us, reused) by re-executing itself with `XDG_RUNTIME_DIR` set: the same
/// process (exec keeps the PID, so signals still reach it), before anything else happens.
/// Setting the variable in place would take `unsafe` (the workspace forbids it). Nothing
/// happens when the variable is set, or when the directory cannot be made safely.
#[cfg(target_os = "linux")]
fn give_ourselves_a_runtime_dir() {
    use std::os::unix::fs::{DirBuilderExt, MetadataExt, PermissionsExt};
    use std::os::unix::process::CommandExt;
    if std::env::var_os("XDG_RUNTIME_DIR").is_some() {
        return;
    }
    let Ok(me) = std::fs::metadata("/proc/self").map(|m| m.uid()) else { return };
    let dir = std::env::temp_dir().join(format!("sartwin-runtime-{me}"));
    let _ = std::fs::DirBuilder::new().mode(0o700).create(&dir);
    let ours = std::fs::symlink_metadata(&dir)
        .is_ok_and(|m| m.is_dir() && m.uid() == me && m.permissions().mode() & 0o777 == 0o700);
    let Ok(exe) = std::env::current_exe() else { return };
    if ours {
        // Only returns on failure; then we go on without it.
        let _ = std::process::Command::new(exe).args(std::env::args_os().skip(1)).env("XDG_RUNTIME_DIR", &dir).exec();
    }
}

#[cfg(not(target_os = "linux"))]
fn give_ourselves_a_runtime_dir() {}

fn main() -> ExitCode {
    give_ourselves_a_runtime_dir();
    let cli = Cli::parse();
    match cli.cmd.unwrap_or(Cmd::Run(RunArgs::default())) {
        Cmd::List => {
            for (name, src) in scenarios::SHIPPED {
                let desc = scenarios::schema::parse(name, src).map(|s| s.description).unwrap_or_default();
                scenarios::outln!("{name:<14} {desc}");
            }
            ExitCode::SUCCESS
        }
        Cmd::Validate { scenario } => match scenarios::load(&scenario) {
            Ok((file, _)) => {
                scenarios::outln!("{file}: ok");
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("{e}");
                ExitCode::from(2)
            }
        },
        Cmd::Run(args) => run(args),
        Cmd::Geo => geo(),
        Cmd::Dataset { scenario, out, frames, seed, split, masks } => {
            let (_file, s) = match scenarios::load(&scenario) {
                Ok(x) => x,
                Err(e) => {
                    eprintln!("{e}");
                    return ExitCode::from(2);
                }
            };
            let opts = scenarios::dataset::DatasetOptions {
                out,
                frames,
                seed: seed.unwrap_or(s.run.seed),
                split,
                masks,
                progress: true,
            };
            match scenarios::dataset::generate(&s, &opts) {
                Ok(sum) => {
                    scenarios::outln!(
                        "dataset: {} train + {} val frames ({} + {} scenario seeds), {} background frames, in {}",
                        sum.train_frames,
                        sum.val_frames,
                        sum.seeds.0,
                        sum.seeds.1,
                        sum.background_frames,
                        opts.out.display()
                    );
                    for (c, n) in &sum.boxes {
                        scenarios::outln!("  {c:<10} {n} boxes");
                    }
                    let n = (sum.train_frames + sum.val_frames) as f64;
                    scenarios::outln!("  {:.1} frames/s on {}", n / sum.wall_s, sum.device);
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("error: {e:#}");
                    ExitCode::from(2)
                }
            }
        }
        Cmd::Fuzz(target) => fuzz(target),
        Cmd::Allan { hours, preset, seed, out } => {
            use sensors_sim::imu::{ImuParams, ImuPreset};
            let p = ImuParams::preset(match preset {
                ImuPresetArg::Adis16448 => ImuPreset::Adis16448,
                ImuPresetArg::Rotors => ImuPreset::Rotors,
            });
            let dir = out.unwrap_or_else(|| PathBuf::from("runs/allan"));
            match scenarios::allan::characterise(&p, hours, seed, &dir) {
                Ok(_) => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("error: {e:#}");
                    ExitCode::from(2)
                }
            }
        }
        Cmd::Recover { input, out } => recover(&input, out),
        Cmd::Replay { input, nav, out } => replay(&input, nav, out),
        Cmd::Map { input, out, scenario, params } => map(&input, out, scenario, params),
        cmd @ Cmd::Bench { .. } => bench_command(cmd),
        cmd @ Cmd::Sweep { .. } => sweep(cmd),
        cmd @ Cmd::Detect { .. } => detect(cmd),
        cmd @ Cmd::DetectAltitude { .. } => detect_altitude(cmd),
    }
}

/// `sartwin detect-altitude ...`.
fn detect_altitude(cmd: Cmd) -> ExitCode {
    let Cmd::DetectAltitude { scenario, from, to, step, frames, seed, out } = cmd else {
        return ExitCode::from(2);
    };
    let run = || -> anyhow::Result<()> {
        let (_file, s) = scenarios::load(&scenario).map_err(|e| anyhow::anyhow!("{e}"))?;
        if !(step > 0.0 && from <= to && (to - from) / step <= 100.0) {
            anyhow::bail!("--from {from} --to {to} --step {step}: expected from <= to and at most 100 steps");
        }
        let n = ((to - from) / step + 1e-9).floor() as usize;
        let altitudes: Vec<f64> = (0..=n).map(|k| from + k as f64 * step).collect();
        scenarios::altitude::sweep(&s, &altitudes, frames, seed.unwrap_or(s.run.seed), &out)?;
        scenarios::outln!("wrote {}", out.join("altitude.png").display());
        Ok(())
    };
    exit_code(run())
}

/// `sartwin detect ...`.
fn detect(cmd: Cmd) -> ExitCode {
    let Cmd::Detect { inputs, labels, params, sets, colour, no_annotate, out } = cmd else {
        return ExitCode::from(2);
    };
    let result = (|| -> anyhow::Result<scenarios::detect::DetectSummary> {
        let text = match &params {
            Some(p) => std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?,
            None => String::new(),
        };
        let what = params.as_ref().map_or("the parameters".to_string(), |p| p.display().to_string());
        let text = scenarios::sweep::apply_sets(&text, &sets)?;
        let params: copilot::thermal::SearchParams =
            toml::from_str(&text).map_err(|e| anyhow::anyhow!("{what}: {}", e.message()))?;
        let colour = copilot::thermal::ColorMap::ALL
            .iter()
            .find(|(_, n)| *n == colour)
            .map(|(m, _)| *m)
            .with_context(|| format!("--colour {colour}: expected grey, iron or jet"))?;
        let opts = scenarios::detect::DetectOptions {
            inputs,
            labels,
            out: out.clone(),
            params,
            colour,
            annotate: !no_annotate,
        };
        let s = scenarios::detect::run(&opts)?;
        scenarios::detect::print_summary(&s, &out);
        Ok(s)
    })();
    match result {
        Ok(s) if s.failed.is_empty() => ExitCode::SUCCESS,
        Ok(_) => ExitCode::from(1),
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn read_nav_file(path: &std::path::Path) -> anyhow::Result<copilot::NavConfig> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let cfg: copilot::NavConfig =
        toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {}", path.display(), e.message()))?;
    if let Some((key, why)) = cfg.problems().into_iter().next() {
        anyhow::bail!("{}: {key}: {why}", path.display());
    }
    Ok(cfg)
}

/// `sartwin sweep ...`.
fn sweep(cmd: Cmd) -> ExitCode {
    let Cmd::Sweep { scenario, seeds, first_seed, jobs, sets, recordings, nav, plots, out } = cmd else {
        return ExitCode::from(2);
    };
    if seeds == 0 || seeds > 10_000 {
        eprintln!("error: --seeds {seeds}: expected 1 to 10000");
        return ExitCode::from(2);
    }
    let jobs = jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    if jobs == 0 || jobs > 256 {
        eprintln!("error: --jobs {jobs}: expected 1 to 256");
        return ExitCode::from(2);
    }
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = stop.clone();
    let _ = ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed));
    let result = (|| -> anyhow::Result<(scenarios::sweep::Sweep, PathBuf)> {
        match scenario {
            Some(name) => {
                let stem =
                    std::path::Path::new(&name).file_stem().map_or(name.clone(), |s| s.to_string_lossy().into_owned());
                let out = out.unwrap_or_else(|| PathBuf::from("runs").join(format!("sweep-{stem}")));
                let opts = scenarios::sweep::SeedSweep {
                    scenario: name,
                    seeds: (0..u64::from(seeds)).map(|i| first_seed.saturating_add(i)).collect(),
                    jobs,
                    sets,
                    out: out.clone(),
                    exe: std::env::current_exe().context("finding the sartwin executable")?,
                    plots,
                    progress: true,
                    stop,
                };
                Ok((scenarios::sweep::seeds(&opts)?, out))
            }
            None => {
                let out = out.unwrap_or_else(|| PathBuf::from("runs/sweep-replay"));
                let nav = nav.as_deref().map(read_nav_file).transpose()?;
                let opts =
                    scenarios::sweep::RecordingSweep { recordings, nav, sets, jobs, out: out.clone(), progress: true };
                Ok((scenarios::sweep::recordings(&opts)?, out))
            }
        }
    })();
    match result.and_then(|(s, out)| {
        scenarios::sweep::write_outputs(&out, &s)?;
        Ok((s, out))
    }) {
        Ok((s, out)) => {
            scenarios::out!("{}", scenarios::sweep::text(&s));
            scenarios::outln!("outputs in {}", out.display());
            if s.passed() { ExitCode::SUCCESS } else { ExitCode::from(1) }
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn recover(input: &std::path::Path, out: Option<PathBuf>) -> ExitCode {
    let out = out.unwrap_or_else(|| input.with_extension("recovered.mcap"));
    match scenarios::recover::recover(input, &out) {
        Ok(r) => {
            let how = match (&r.stopped, r.complete) {
                (_, true) => "the file was complete".to_string(),
                (Some(why), false) => format!("it stops there: {why}"),
                (None, false) => "it had no summary".to_string(),
            };
            scenarios::outln!(
                "{}: {} messages on {} channels, {:.1} simulated s, into {} ({how})",
                input.display(),
                r.messages,
                r.channels,
                r.span_s(),
                out.display()
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

/// `sartwin bench ...`: the chosen bench, its report written where asked.
fn bench_command(cmd: Cmd) -> ExitCode {
    let Cmd::Bench {
        runs,
        scenario,
        sensors,
        nav,
        thermal,
        detect,
        search,
        map,
        recording,
        colmap,
        images,
        soak,
        hours,
        short_runs,
        out: dir,
        compression,
        report,
    } = cmd
    else {
        return ExitCode::from(2);
    };
    let mut out = bench::Report::default();
    let result = if soak {
        if !(hours > 0.0 && hours <= 24.0) {
            eprintln!("error: --hours {hours}: expected 0 < hours <= 24");
            return ExitCode::from(2);
        }
        bench::soak(&mut out, hours, short_runs, &dir.unwrap_or_else(|| PathBuf::from("runs/soak")))
    } else if nav {
        navbench::nav(&mut out, runs)
    } else if thermal {
        bench::thermal(&mut out, runs)
    } else if detect {
        detectbench::detect(&mut out, runs, &images)
    } else if search {
        searchbench::search(&mut out, runs)
    } else if map {
        mapbench::map(&mut out, runs, recording.as_deref(), colmap.as_deref())
    } else {
        bench::scenario(&mut out, runs, &scenario, compression)
            .and_then(|()| if sensors { bench::sensors(&mut out) } else { Ok(()) })
    };
    let command = std::env::args().skip(1).collect::<Vec<_>>();
    let result = result.and_then(|()| match &report {
        Some(path) => out.write_section(path, &format!("sartwin {}", bench_args(&command))),
        None => Ok(()),
    });
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn replay(input: &std::path::Path, nav: Option<PathBuf>, out: Option<PathBuf>) -> ExitCode {
    let run = || -> anyhow::Result<scenarios::replay::Replayed> {
        let cfg = nav.as_deref().map(read_nav_file).transpose()?;
        let bytes = std::fs::read(input).with_context(|| format!("reading {}", input.display()))?;
        let started = std::time::Instant::now();
        let r = scenarios::replay::replay(&bytes, &input.display().to_string(), cfg)?;
        scenarios::outln!(
            "replayed {} estimates in {:.2} s (reading {:.2} s, filter {:.2} s); {} of the {} recorded identical{}; RMSE against the truth {:.2} m horizontal, {:.2} m vertical",
            r.estimates,
            started.elapsed().as_secs_f64(),
            r.wall_s.0,
            r.wall_s.1,
            r.identical,
            r.recorded_estimates,
            if r.recorded_configuration { " (the recorded configuration)" } else { " (a changed configuration)" },
            r.horizontal_rmse_m,
            r.vertical_rmse_m
        );
        if let Some(dir) = &out {
            scenarios::replay::write_outputs(dir, &r)?;
            scenarios::outln!("outputs in {}", dir.display());
        }
        Ok(r)
    };
    match run() {
        Ok(_) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

/// 0 on success; 2 with the error (and its causes) on stderr.
fn exit_code(r: anyhow::Result<()>) -> ExitCode {
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

/// `sartwin map ...`.
fn map(input: &std::path::Path, out: Option<PathBuf>, scenario: Option<String>, params: Option<PathBuf>) -> ExitCode {
    let run = || -> anyhow::Result<()> {
        let params = match &params {
            Some(path) => {
                let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
                let p = toml::from_str::<copilot::mapping::MapParams>(&text)
                    .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
                if let Some(why) = p.problem() {
                    anyhow::bail!("{}: {why}", path.display());
                }
                p
            }
            None => copilot::mapping::MapParams::default(),
        };
        let scenario = scenario.as_deref().map(scenarios::load).transpose().map_err(|e| anyhow::anyhow!("{e}"))?;
        let bytes = std::fs::read(input).with_context(|| format!("reading {}", input.display()))?;
        let started = std::time::Instant::now();
        let rec = scenarios::map::read(&bytes, &input.display().to_string())?;
        let mapper = scenarios::map::map_recording(&rec, params)?;
        let matched = started.elapsed().as_secs_f64();
        let s = scenario.as_ref().map(|(_, s)| s);
        let seed = s.map_or(0, |s| s.run.seed);
        let (map, checkpoints) = scenarios::map::make(s, &rec.world, &rec.truth, &mapper, seed)?;
        let r = &map.report;
        scenarios::outln!(
            "mapped {} of {} images in {:.1} s (features and matching {:.1} s): {} of {} pairs verified (median {} matches), {} tracks",
            r.mapped,
            r.images,
            started.elapsed().as_secs_f64(),
            matched,
            r.pairs_verified,
            r.pairs_tried,
            r.median_inliers,
            r.tracks
        );
        if let Some(a) = &r.adjust {
            scenarios::outln!(
                "bundle adjustment: {} cameras, {} points, reprojection RMSE {:.2} px -> {:.2} px ({:.0} % inliers), cameras moved {:.2} m RMS",
                a.cameras,
                a.points,
                a.rmse_before_px,
                a.rmse_after_px,
                100.0 * a.inlier_fraction,
                a.rms_camera_shift_m
            );
        }
        if !r.unmatched_times_s.is_empty() {
            scenarios::outln!(
                "{} images matched no other and are not in the map (too little overlap, or featureless ground such as water, which cannot be mapped)",
                r.unmatched_times_s.len()
            );
        }
        if let Some(c) = &checkpoints {
            scenarios::outln!(
                "checkpoints: {} seen, error median {:.2} m, 95th percentile {:.2} m (geotags alone: {:.2} m, {:.2} m)",
                c.count,
                c.median_m,
                c.p95_m,
                c.geotags_median_m,
                c.geotags_p95_m
            );
        }
        let dir = out.unwrap_or_else(|| input.parent().unwrap_or(std::path::Path::new(".")).to_path_buf());
        let name = scenario.as_ref().map_or("sartwin".to_string(), |(_, s)| s.name.clone());
        scenarios::map::write(&dir, "map", &name, &mapper, &map, checkpoints)?;
        if let Some((_, s)) = &scenario
            && let Some(c) = scenarios::map::classify_and_write(s, &rec.world, &rec.truth, &mapper, &map, &dir)?
        {
            let names = copilot::mapping::classify::Class::ALL.map(|c| c.name());
            scenarios::outln!(
                "classes: {:.1} % right over {} pixels; rows true, columns mapped ({}):",
                100.0 * c.accuracy,
                c.compared,
                names.join(", ")
            );
            for (name, row) in names.iter().zip(&c.confusion) {
                scenarios::outln!("  {name:>10} {row:?}");
            }
        }
        scenarios::outln!(
            "map {} x {} px at {:.3} m, {:.0} % covered: {}",
            r.width,
            r.height,
            r.gsd_m,
            100.0 * r.coverage,
            dir.join("map.tif").display()
        );
        Ok(())
    };
    exit_code(run())
}

fn fuzz(target: FuzzTarget) -> ExitCode {
    let duration_ok = |d: f64| {
        let ok = d > 0.0 && d <= 86_400.0;
        if !ok {
            eprintln!("error: --duration-s {d}: expected 0 < seconds <= 86400");
        }
        ok
    };
    let report = match target {
        FuzzTarget::Mavlink { frames, seed, scenario, signed, duration_s, out } => {
            if !duration_ok(duration_s) {
                return ExitCode::from(2);
            }
            let out = out.unwrap_or_else(|| PathBuf::from("runs/fuzz-mavlink"));
            let mut cfg = scenarios::fuzz::MavlinkFuzz::new(&scenario, frames, out);
            (cfg.seed, cfg.signed, cfg.duration_s, cfg.progress) = (seed, signed, duration_s, true);
            scenarios::fuzz::mavlink(&cfg).map(|r| (r.text(), r.clean()))
        }
        FuzzTarget::Scenario { mutants, seed, scenario, duration_s, out } => {
            if !duration_ok(duration_s) {
                return ExitCode::from(2);
            }
            let out = out.unwrap_or_else(|| PathBuf::from("runs/fuzz-scenario"));
            let mut cfg = scenarios::fuzz::scenario::ScenarioFuzz::new(mutants, out);
            (cfg.seed, cfg.duration_s, cfg.progress) = (seed, duration_s, true);
            if !scenario.is_empty() {
                cfg.scenarios = scenario;
            }
            scenarios::fuzz::scenario::scenarios(&cfg).map(|r| (r.text(), r.clean()))
        }
    };
    match report {
        Ok((text, clean)) => {
            scenarios::out!("{text}");
            if clean { ExitCode::SUCCESS } else { ExitCode::from(1) }
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn run(args: RunArgs) -> ExitCode {
    let name = args.scenario.clone().unwrap_or_else(|| scenarios::DEFAULT_SCENARIO.to_string());
    let (_file, scenario) = match scenarios::load(&name) {
        Ok(x) => x,
        Err(e) => {
            eprintln!("{e}");
            return ExitCode::from(2);
        }
    };
    let opts = match run_options(&args, &scenario.name) {
        Ok(o) => o,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    let stop = opts.stop.clone();
    let _ = ctrlc::set_handler(move || stop.store(true, Ordering::Relaxed));
    if let Some(g) = opts.gcs {
        eprintln!("sending MAVLink to {g} (system 1); Ctrl-C stops and writes the outputs");
    }
    match run_and_write(&scenario, &opts) {
        Ok(passed) => {
            scenarios::outln!("outputs in {}", opts.out_dir.display());
            if passed { ExitCode::SUCCESS } else { ExitCode::from(1) }
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

/// The run's options from its arguments; an option that would do nothing in this
/// combination is an error, as is an --out folder holding something else.
fn run_options(args: &RunArgs, scenario: &str) -> Result<runner::RunOptions, String> {
    let gcs = args.gcs.as_deref().map(parse_gcs).transpose()?;
    let gcs_bind = args.gcs_bind.as_deref().map(parse_bind).transpose()?;
    if gcs_bind.is_some() && gcs.is_none() {
        return Err("--gcs-bind needs --gcs udp:HOST:PORT (the ground station to send to)".into());
    }
    if gcs.is_some() && !args.realtime {
        return Err("--gcs needs --realtime (a ground station expects wall-clock pacing)".into());
    }
    let speed = args.speed.unwrap_or(1.0);
    if !(speed > 0.0 && speed <= 100.0) {
        return Err(format!("--speed {speed}: expected 0 < speed <= 100"));
    }
    if args.speed.is_some() && !args.realtime {
        return Err("--speed needs --realtime (a lockstep run goes as fast as it can)".into());
    }
    let key = args.sign_key.as_deref().map(mavwire::SigningKey::from_hex).transpose();
    let key = key.map_err(|e| format!("--sign-key: {e}"))?;
    if key.is_some() && gcs.is_none() {
        return Err("--sign-key needs --gcs (it signs the ground-station link)".into());
    }
    let out = args.out.clone().unwrap_or_else(|| PathBuf::from("runs").join(scenario));
    outputs::prepare_run_dir(&out, scenario, args.force).map_err(|e| format!("{e:#}"))?;
    let mut opts = runner::RunOptions::headless(out);
    opts.seed = args.seed;
    opts.realtime = args.realtime;
    opts.speed = speed;
    opts.gcs = gcs;
    opts.gcs_bind = gcs_bind;
    opts.gcs_sign_key = key;
    opts.plots = !args.no_plots;
    opts.compression = args.compression;
    opts.progress = true;
    opts.tum = true;
    Ok(opts)
}

fn run_and_write(s: &scenarios::schema::Scenario, opts: &runner::RunOptions) -> anyhow::Result<bool> {
    let data = runner::run(s, opts)?;
    let checks = eval::evaluate(s, &data);
    let passed = checks.iter().all(|c| c.passed);
    outputs::write_summary(&opts.out_dir, &data, &checks, passed)?;
    scenarios::navstats::write_csv(&opts.out_dir, &data.nav_rows)?;
    if let Some(search) = &data.search {
        scenarios::victims::write_geojson(&opts.out_dir.join("victims.geojson"), &search.tracks)?;
        scenarios::victims::write_kml(&opts.out_dir.join("victims.kml"), &search.tracks, &s.name)?;
    }
    if opts.plots {
        outputs::write_plots(&opts.out_dir, &data).context("drawing plots")?;
        outputs::write_gnss_plot(&opts.out_dir, &data).context("drawing the GNSS plot")?;
        outputs::write_sky_plot(&opts.out_dir, &data).context("drawing the sky plot")?;
        if let Some(search) = &data.search {
            scenarios::victims::write_plot(&opts.out_dir.join("victims.png"), &data, search)
                .context("drawing victims.png")?;
        }
        scenarios::navstats::write_plot(&opts.out_dir, &data).context("drawing the navigation plot")?;
    }
    scenarios::out!("{}", outputs::table(&data, &checks, passed));
    Ok(passed)
}

fn geo() -> ExitCode {
    use std::io::BufRead;
    for (i, line) in std::io::stdin().lock().lines().enumerate() {
        let Ok(line) = line else {
            return ExitCode::from(2);
        };
        let v: Result<Vec<f64>, _> = line.split_whitespace().map(str::parse::<f64>).collect();
        match v {
            Ok(v) if v.len() == 6 => {
                let f = msgs::geo::LocalFrame::new(msgs::geo::Lla::from_deg(v[0], v[1], v[2]));
                let ned = f.ned_from_lla(&msgs::geo::Lla::from_deg(v[3], v[4], v[5]));
                let back = f.lla_from_ned(&ned);
                scenarios::outln!(
                    "{:.9} {:.9} {:.9} {:.12} {:.12} {:.9}",
                    ned.x,
                    ned.y,
                    ned.z,
                    back.lat_deg(),
                    back.lon_deg(),
                    back.alt_m
                );
            }
            _ => {
                eprintln!("stdin line {}: expected six numbers 'lat0 lon0 h0 lat lon h'", i + 1);
                return ExitCode::from(2);
            }
        }
    }
    ExitCode::SUCCESS
}
