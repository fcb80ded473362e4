//! Docs that name paths are checked against the tree: every backticked repository path in
//! the READMEs and in crate docs (`//!`) must exist.

use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Backticked spans that look like paths inside the repository.
fn paths_in(text: &str) -> Vec<String> {
    let tops = ["copilot/", "sim/", "sensors_sim/", "flight/", "scenarios/", "tests/", "assets/", ".ci/"];
    text.split('`')
        .skip(1)
        .step_by(2)
        .filter(|s| !s.contains(' ') && !s.contains('<') && !s.contains('*') && tops.iter().any(|t| s.starts_with(t)))
        .map(|s| s.trim_end_matches(['.', ',', ':']).to_string())
        .collect()
}

fn rust_sources(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return;
    };
    for e in rd.flatten() {
        let p = e.path();
        let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if p.is_dir() && !matches!(name, "target" | ".git" | ".venv" | "runs") {
            rust_sources(&p, out);
        } else if name.ends_with(".rs") {
            out.push(p);
        }
    }
}

#[test]
fn every_documented_path_exists() {
    let root = root();
    let mut docs: Vec<(String, String)> = Vec::new();
    for f in ["README.md", "scenarios/README.md", "assets/schemas/README.md"] {
        let text = std::fs::read_to_string(root.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        docs.push((f.to_string(), text));
    }
    let mut sources = Vec::new();
    rust_sources(&root, &mut sources);
    for p in sources {
        let text = std::fs::read_to_string(&p).unwrap_or_default();
        let inner: String = text
            .lines()
            .filter(|l| l.trim_start().starts_with("//!") || l.trim_start().starts_with("///"))
            .collect::<Vec<_>>()
            .join("\n");
        docs.push((p.display().to_string(), inner));
    }
    let mut missing = Vec::new();
    let mut checked = 0;
    for (file, text) in &docs {
        for p in paths_in(text) {
            checked += 1;
            if !root.join(&p).exists() {
                missing.push(format!("{file} names `{p}`"));
            }
        }
    }
    assert!(checked >= 10, "only {checked} paths found: the scan is broken");
    assert!(missing.is_empty(), "missing paths:\n{}", missing.join("\n"));
}
