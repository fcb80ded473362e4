//! Helpers for sartwin's end-to-end tests: run a shipped scenario into a fresh folder and
//! read back what it recorded.

use scenarios::runner::{RunData, RunOptions, run};
use std::path::PathBuf;

/// The folder of one test's run under the target directory.
pub fn run_dir(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../target/test-runs")
        .join(name)
}

/// A fresh, empty [`run_dir`].
pub fn test_dir(name: &str) -> PathBuf {
    let d = run_dir(name);
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// Runs a shipped scenario headless (no plots) and evaluates it.
pub fn fly(name: &str, seed: Option<u64>, dir: &str) -> (RunData, Vec<scenarios::eval::Check>) {
    let (_, s) = scenarios::load(name).expect("shipped scenario loads");
    let mut opts = RunOptions::headless(test_dir(dir));
    opts.seed = seed;
    opts.plots = false;
    let d = run(&s, &opts).expect("run completes");
    let checks = scenarios::eval::evaluate(&s, &d);
    (d, checks)
}

/// Messages of an MCAP file as (topic, log_time, payload), in file order.
pub fn mcap_messages(path: &std::path::Path) -> Vec<(String, u64, Vec<u8>)> {
    let bytes = std::fs::read(path).expect("mcap readable");
    mcap::MessageStream::new(&bytes)
        .expect("mcap parses")
        .map(|m| {
            let m = m.expect("message decodes");
            (m.channel.topic.clone(), m.log_time, m.data.into_owned())
        })
        .collect()
}
