//! `scenarios`: scenario files, the lockstep runner that wires `sim`, `flight` and
//! `copilot` together, MCAP recording, evaluation, outputs and the `sartwin` CLI.
//!
//! This is the only crate that knows everything is simulated. It may depend on all the
//! others. Main types: [`schema::Scenario`] (the TOML format, with validation that names
//! file and line), [`runner::run`] (one run: a scheduler over the run's tasks, see
//! [`runner::schedule`], with its sinks [`stats`] and [`recording`]), [`eval::evaluate`]
//! (pass/fail checks). [`estimator`] holds the autopilot's truth-plus-errors stand-in and
//! the power module, the only places where truth reaches the autopilot's inputs.

/// `println!` that never panics: when stdout is a closed pipe (`sartwin run | head`), the
/// text is dropped and the command goes on to finish and write its outputs, instead of
/// dying mid-run (Rust's `println!` panics on a broken pipe, and turning SIGPIPE back on
/// would take `unsafe`).
#[macro_export]
macro_rules! outln {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($arg)*);
    }};
}

/// `print!` that never panics (see [`outln!`]).
#[macro_export]
macro_rules! out {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = write!(std::io::stdout(), $($arg)*);
    }};
}

pub mod allan;
pub mod altitude;
pub mod build;
pub mod cameras;
pub mod dataset;
pub mod decimal;
pub mod detect;
pub mod estimator;
pub mod eval;
pub mod fuzz;
pub mod gcs;
pub mod link;
pub mod map;
pub mod navstats;
pub mod outputs;
pub mod recorder;
pub mod recording;
pub mod recover;
pub mod replay;
pub mod runner;
pub mod schema;
pub mod sensing;
pub mod stats;
pub mod sweep;
pub mod victims;

use std::path::Path;

/// The scenarios shipped in `scenarios/*.toml`, embedded so the binary runs anywhere.
pub const SHIPPED: &[(&str, &str)] = &[
    ("waypoints", include_str!("../waypoints.toml")),
    ("hover", include_str!("../hover.toml")),
    ("link_loss", include_str!("../link_loss.toml")),
    ("hall", include_str!("../hall.toml")),
    ("urban_canyon", include_str!("../urban_canyon.toml")),
    ("open_sky", include_str!("../open_sky.toml")),
    ("gcs_sandbox", include_str!("../gcs_sandbox.toml")),
    ("shipwreck", include_str!("../shipwreck.toml")),
    ("rubble_field", include_str!("../rubble_field.toml")),
    ("campus", include_str!("../campus.toml")),
];

/// The default scenario of `sartwin run`.
pub const DEFAULT_SCENARIO: &str = "waypoints";

/// Loads a scenario by shipped name or by path. Returns the name to show in messages and
/// the parsed scenario.
pub fn load(name_or_path: &str) -> Result<(String, schema::Scenario), LoadError> {
    let path = Path::new(name_or_path);
    if path.is_file() || name_or_path.ends_with(".toml") || name_or_path.contains(std::path::MAIN_SEPARATOR) {
        let io = |e: std::io::Error| LoadError::Io(name_or_path.to_string(), e.to_string());
        // Read at most one byte past the limit: `validate /dev/zero` ends there.
        let mut bytes = Vec::new();
        std::io::Read::read_to_end(
            &mut std::io::Read::take(std::fs::File::open(path).map_err(io)?, schema::MAX_SCENARIO_BYTES as u64 + 1),
            &mut bytes,
        )
        .map_err(io)?;
        let s = schema::parse_bytes(name_or_path, &bytes)?;
        return Ok((name_or_path.to_string(), s));
    }
    match SHIPPED.iter().find(|(n, _)| *n == name_or_path) {
        Some((n, src)) => {
            let file = format!("scenarios/{n}.toml");
            Ok((file.clone(), schema::parse(&file, src)?))
        }
        None => Err(LoadError::Unknown(name_or_path.to_string())),
    }
}

fn shipped_names() -> String {
    SHIPPED.iter().map(|s| s.0).collect::<Vec<_>>().join(", ")
}

/// Why a scenario could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// Not a file and not a shipped name.
    #[error("no scenario '{0}': give a path to a .toml file or one of: {names}", names = shipped_names())]
    Unknown(String),
    /// The file could not be read.
    #[error("{0}: {1}")]
    Io(String, String),
    /// Parse or validation problems.
    #[error("{0}")]
    Invalid(#[from] schema::ScenarioError),
}
