//! The `sartwin` binary: exit codes (0 pass, 1 expectations fail, 2 bad input) and messages
//! that name what is wrong and where.

use std::process::Command;

fn sartwin(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_sartwin")).args(args).env("CI", "true").output().expect("runs");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn tmp(name: &str) -> std::path::PathBuf {
    let d = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("tmp dir");
    d
}

#[test]
fn list_names_every_shipped_scenario() {
    let (code, out, _) = sartwin(&["list"]);
    assert_eq!(code, 0);
    for n in ["waypoints", "hover", "link_loss", "gcs_sandbox"] {
        assert!(out.contains(n), "{out}");
    }
}

#[test]
fn a_malformed_scenario_exits_2_with_its_line() {
    let d = tmp("malformed");
    let f = d.join("bad.toml");
    std::fs::write(
        &f,
        "name = \"bad\"\n[world]\norigin = { lat_deg = 41.0, lon_deg = 2.0, alt_m = 10.0 }\n[run]\nduration_s = -5\n",
    )
    .expect("write");
    let path = f.to_str().expect("utf8");
    let (code, _, err) = sartwin(&["validate", path]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains(&format!("{path}:5: run.duration_s")), "{err}");
    let (code, _, err) = sartwin(&["run", path]);
    assert_eq!(code, 2, "{err}");
    std::fs::write(&f, "name = \"bad\"\n[world\n").expect("write");
    let (code, _, err) = sartwin(&["validate", path]);
    assert_eq!(code, 2);
    assert!(err.contains(&format!("{path}:2:")), "{err}");
}

#[test]
fn bad_arguments_exit_2() {
    assert_eq!(sartwin(&["run", "no_such_scenario"]).0, 2);
    assert_eq!(sartwin(&["run", "hover", "--gcs", "tcp:1.2.3.4:5", "--realtime"]).0, 2);
    assert_eq!(sartwin(&["run", "hover", "--gcs", "udp:127.0.0.1:14550"]).0, 2, "--gcs needs --realtime");
    let (code, _, err) = sartwin(&["run", "hover", "--gcs-bind", "127.0.0.1:0"]);
    assert!(code == 2 && err.contains("--gcs-bind needs --gcs"), "{code}: {err}");
    // A ground station on another machine needs an address to listen on: no silent 0.0.0.0.
    let (code, _, err) =
        sartwin(&["run", "hover", "--realtime", "--gcs", "udp:192.0.2.7:14550", "--out", "/dev/null/x"]);
    assert!(code == 2 && err.contains("--gcs-bind"), "{code}: {err}");
    let (code, _, err) = sartwin(&["run", "hover", "--sign-key", "abc"]);
    assert_eq!(code, 2);
    assert!(err.contains("64 hexadecimal digits"), "{err}");
    assert_eq!(sartwin(&["run", "--seed", "x"]).0, 2);
    // Options that would do nothing here are errors, not silently ignored.
    let key = "0f".repeat(32);
    let (code, _, err) = sartwin(&["run", "hover", "--sign-key", &key]);
    assert!(code == 2 && err.contains("--sign-key needs --gcs"), "{code}: {err}");
    let (code, _, err) = sartwin(&["run", "hover", "--speed", "2"]);
    assert!(code == 2 && err.contains("--speed needs --realtime"), "{code}: {err}");
    let (code, _, err) = sartwin(&["fuzz", "mavlink", "--duration-s=-1"]);
    assert!(code == 2 && err.contains("--duration-s"), "{code}: {err}");
}

/// `--out` never mixes two runs: a previous run of the same scenario is replaced (its
/// files removed first), anything else is refused unless `--force`, which replaces only
/// run outputs.
#[test]
fn out_refuses_a_folder_holding_something_else() {
    let d = tmp("out_folder");
    let out = d.to_str().expect("utf8");
    std::fs::create_dir_all(&d).expect("dir");
    std::fs::write(d.join("notes.txt"), "mine").expect("write");
    let (code, _, err) = sartwin(&["run", "hover", "--out", out, "--no-plots"]);
    assert!(code == 2 && err.contains("notes.txt") && err.contains("--force"), "{code}: {err}");
    assert!(!d.join("run.mcap").exists(), "nothing written");
    let (code, _, err) = sartwin(&["run", "hover", "--out", out, "--no-plots", "--force"]);
    assert_eq!(code, 0, "{err}");
    assert_eq!(std::fs::read_to_string(d.join("notes.txt")).expect("kept"), "mine");
    std::fs::remove_file(d.join("notes.txt")).expect("rm");
    // A stale plot of an earlier run of the same scenario is removed with its outputs.
    std::fs::write(d.join("gnss.png"), "stale").expect("write");
    assert_eq!(sartwin(&["run", "hover", "--out", out, "--no-plots"]).0, 0);
    assert!(!d.join("gnss.png").exists() && d.join("run.mcap").exists());
    let (code, _, err) = sartwin(&["run", "waypoints", "--out", out, "--no-plots"]);
    assert!(code == 2 && err.contains("a run of scenario 'hover'"), "{code}: {err}");
}

#[test]
fn a_run_writes_its_outputs_and_exits_0_when_expectations_hold() {
    let d = tmp("hover_run");
    let (code, out, err) = sartwin(&["run", "hover", "--out", d.to_str().expect("utf8")]);
    assert_eq!(code, 0, "{out}{err}");
    assert!(out.contains("PASSED") && out.contains("hover_altitude"), "{out}");
    for f in ["run.mcap", "summary.json", "truth.tum", "track.png", "altitude_speed.png"] {
        let len = std::fs::metadata(d.join(f)).map(|m| m.len()).unwrap_or(0);
        assert!(len > 100, "{f}: {len} bytes");
    }
    let tum = std::fs::read_to_string(d.join("truth.tum")).expect("tum");
    let first: Vec<f64> = tum.lines().next().expect("a line").split(' ').map(|x| x.parse().expect("number")).collect();
    assert_eq!(first.len(), 8);
}

#[test]
fn failing_expectations_exit_1() {
    let d = tmp("failing");
    let src = include_str!("../hover.toml").replace("alt_within_m = 0.2", "alt_within_m = 0.0001");
    let f = d.join("strict.toml");
    std::fs::write(&f, src).expect("write");
    let (code, out, _) =
        sartwin(&["run", f.to_str().expect("utf8"), "--out", d.join("out").to_str().expect("utf8"), "--no-plots"]);
    assert_eq!(code, 1, "{out}");
    assert!(out.contains("FAIL") && out.contains("FAILED"), "{out}");
}

#[test]
fn two_processes_with_one_seed_write_byte_identical_recordings() {
    // Guards against per-process randomness (hash-map seeds, addresses) reaching the output.
    let d = tmp("two_processes");
    let mut files = Vec::new();
    for k in 0..2 {
        let out = d.join(format!("run{k}"));
        let (code, o, e) =
            sartwin(&["run", "link_loss", "--seed", "5", "--out", out.to_str().expect("utf8"), "--no-plots"]);
        assert_eq!(code, 0, "{o}{e}");
        files.push(std::fs::read(out.join("run.mcap")).expect("mcap"));
    }
    assert!(files[0].len() > 100_000);
    assert!(files[0] == files[1], "recordings differ between processes");
}

#[test]
fn a_bad_thermal_table_exits_2_naming_key_and_line() {
    let d = tmp("bad_thermal");
    let f = d.join("bad.toml");
    std::fs::write(
        &f,
        "name = \"bad\"\n[world]\norigin = { lat_deg = 41.0, lon_deg = 2.0, alt_m = 10.0 }\n\
         [thermal.environment]\nambient_c = 90.0\n\
         [[thermal.victims]]\nposition_neu_m = [0.0, 0.0, 0.0]\nsubmersion = 2.0\n\
         [dataset]\naltitude_m = [60.0, 10.0]\n",
    )
    .expect("write");
    let path = f.to_str().expect("utf8");
    let (code, _, err) = sartwin(&["validate", path]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains(&format!("{path}:5: thermal.environment.ambient_c")), "{err}");
    assert!(err.contains("thermal.victims[0].submersion"), "{err}");
    assert!(err.contains(&format!("{path}:10: dataset.altitude_m")), "{err}");
    std::fs::write(
        &f,
        "name = \"bad\"\n[world]\n[[thermal.victims]]\nposition_neu_m = [0.0, 0.0]\npose = \"dancing\"\n",
    )
    .expect("write");
    let (code, _, err) = sartwin(&["validate", path]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains(&format!("{path}:")), "{err}");
}

#[test]
fn dataset_arguments_are_checked() {
    let d = tmp("dataset_args");
    let out = d.to_str().expect("utf8");
    let (code, _, err) = sartwin(&["dataset", "shipwreck", "--out", out, "--split", "1.5"]);
    assert_eq!(code, 2);
    assert!(err.contains("--split 1.5"), "{err}");
    let (code, _, err) = sartwin(&["dataset", "shipwreck", "--out", out, "--frames", "0"]);
    assert_eq!(code, 2);
    assert!(err.contains("--frames"), "{err}");
    assert_eq!(sartwin(&["dataset", "no_such_scenario", "--out", out]).0, 2);
    // A folder holding something else is not written into.
    std::fs::write(d.join("thesis.pdf"), b"x").expect("write");
    let (code, _, err) = sartwin(&["dataset", "shipwreck", "--out", out, "--frames", "2"]);
    assert_eq!(code, 2);
    assert!(err.contains("not a sartwin dataset") && err.contains("thesis.pdf"), "{err}");
    assert!(d.join("thesis.pdf").exists());
    assert_eq!(sartwin(&["dataset", "shipwreck"]).0, 2, "--out is required");
}

#[test]
fn a_dataset_is_written_and_identical_for_one_seed() {
    let run = |name: &str| {
        let d = tmp(name);
        let out = d.to_str().expect("utf8").to_string();
        let (code, stdout, err) = sartwin(&["dataset", "shipwreck", "--out", &out, "--frames", "6", "--seed", "9"]);
        assert_eq!(code, 0, "{err}");
        assert!(stdout.contains("person"), "{stdout}");
        d
    };
    let (a, b) = (run("dataset_a"), run("dataset_b"));
    // Rerunning smaller into the same folder leaves no stale frame of the bigger run.
    let out = a.to_str().expect("utf8");
    let (code, _, err) = sartwin(&["dataset", "shipwreck", "--out", out, "--frames", "2", "--seed", "9"]);
    assert_eq!(code, 0, "{err}");
    assert!(!a.join("labels/train/000006.txt").exists() && !a.join("labels/val/000006.txt").exists());
    let (a, b) = (run("dataset_a"), b);
    for f in ["annotations/instances_train.json", "metadata.jsonl", "labels/train/000001.txt", "raw16/train/000001.png"]
    {
        let (x, y) = (std::fs::read(a.join(f)).expect("a"), std::fs::read(b.join(f)).expect("b"));
        assert!(x == y, "{f} differs between two runs of one seed");
    }
    // A person in view of frame 1 has a box in its YOLO label.
    let label = std::fs::read_to_string(a.join("labels/train/000001.txt")).expect("label");
    let (w, h) = (640, 512);
    for line in label.lines() {
        let (cls, b) = scenarios::dataset::parse_yolo_line(line, w, h).expect("valid YOLO line");
        assert!(cls < sensors_sim::thermal::ObjectClass::ALL.len() && b[2] > 0.0 && b[3] > 0.0);
    }
    let sheet = std::fs::metadata(a.join("contact_sheet.png")).expect("contact sheet");
    assert!(sheet.len() > 1000);
}

/// Without a login session (no XDG_RUNTIME_DIR, as on a CI runner) the renderer's probe of
/// Mesa's Vulkan drivers prints nothing of its own to the user.
#[test]
fn no_runtime_dir_warning_reaches_the_user() {
    let d = tmp("no_xdg");
    let out = Command::new(env!("CARGO_BIN_EXE_sartwin"))
        .args(["dataset", "shipwreck", "--frames", "1", "--out"])
        .arg(d.join("ds"))
        .env("CI", "true")
        .env_remove("XDG_RUNTIME_DIR")
        .output()
        .expect("runs");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{err}");
    assert!(!err.contains("XDG_RUNTIME_DIR"), "{err}");
}

/// A full disk (here `run.mcap` leads to /dev/full) is an error naming the file; no
/// summary is written and the unfinished recording is set aside as run.incomplete.mcap.
#[cfg(target_os = "linux")]
#[test]
fn a_full_disk_names_the_file_and_leaves_no_finished_looking_outputs() {
    let d = tmp("disk_full");
    std::fs::create_dir_all(&d).expect("dir");
    std::os::unix::fs::symlink("/dev/full", d.join("run.mcap")).expect("symlink");
    let (code, _, err) = sartwin(&["run", "hover", "--out", d.to_str().expect("utf8"), "--no-plots", "--force"]);
    assert!(code == 2 && err.contains("run.mcap") && err.contains("No space left"), "{code}: {err}");
    assert!(err.contains("run.incomplete.mcap"), "{err}");
    assert!(!d.join("summary.json").exists() && !d.join("run.mcap").exists());
}

/// `sartwin recover` on a recording cut short writes a file the indexed reader opens; on
/// something that is not MCAP it exits 2 naming the file.
#[test]
fn recover_rewrites_a_cut_recording_and_refuses_what_is_not_one() {
    let d = tmp("recover_cli");
    let out = d.join("run");
    assert_eq!(sartwin(&["run", "hover", "--out", out.to_str().expect("utf8"), "--no-plots"]).0, 0);
    let bytes = std::fs::read(out.join("run.mcap")).expect("run.mcap");
    let cut = d.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).expect("write");
    let (code, stdout, err) = sartwin(&["recover", cut.to_str().expect("utf8")]);
    assert_eq!(code, 0, "{err}");
    assert!(stdout.contains("messages on") && stdout.contains("it stops there"), "{stdout}");
    let fixed = std::fs::read(d.join("cut.recovered.mcap")).expect("recovered file");
    let summary = mcap::Summary::read(&fixed).expect("reads").expect("has a summary");
    assert!(summary.stats.expect("stats").message_count > 1000);
    std::fs::write(d.join("junk.mcap"), b"not a recording").expect("write");
    let (code, _, err) = sartwin(&["recover", d.join("junk.mcap").to_str().expect("utf8")]);
    assert!(code == 2 && err.contains("junk.mcap") && err.contains("not an MCAP file"), "{code}: {err}");
}

/// `sartwin run | head -1`: the reader goes away after one line; the run still finishes,
/// writes its outputs and exits with its verdict (Rust's `println!` would panic, 101).
#[test]
fn a_closed_stdout_pipe_does_not_stop_a_run() {
    let d = tmp("closed_pipe");
    let mut child = Command::new(env!("CARGO_BIN_EXE_sartwin"))
        .args(["run", "hover", "--no-plots", "--out", d.to_str().expect("utf8")])
        .env("CI", "true")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("starts");
    drop(child.stdout.take());
    let status = child.wait().expect("ends");
    assert_eq!(status.code(), Some(0));
    for f in ["run.mcap", "summary.json", "truth.tum"] {
        assert!(d.join(f).exists(), "{f}");
    }
}

/// A seed sweep runs its seeds as processes and tabulates them; replaying its recordings
/// with their own configuration gives the same figures (the estimates are byte-identical);
/// a changed configuration gives other ones; bad settings exit 2 naming the setting.
#[test]
fn a_sweep_tabulates_its_seeds_and_a_replay_sweep_reproduces_them() {
    let d = tmp("sweep");
    let out = d.join("seeds");
    let o = out.to_str().expect("utf8");
    let (code, text, err) = sartwin(&[
        "sweep",
        "open_sky",
        "--seeds",
        "2",
        "--first-seed",
        "5",
        "--jobs",
        "2",
        "--set",
        "run.duration_s=40",
        "--out",
        o,
    ]);
    assert!(code == 0 || code == 1, "{text}{err}");
    assert!(
        text.contains("pooled over 2 runs") && text.contains("nees_vel") && text.contains("nis_gnss_range"),
        "{text}"
    );
    let csv = std::fs::read_to_string(out.join("sweep.csv")).expect("sweep.csv");
    let rows: Vec<&str> = csv.lines().collect();
    assert_eq!(rows.len(), 4, "{csv}");
    assert!(rows[1].starts_with("5,") && rows[2].starts_with("6,") && rows[3].starts_with("pooled,"), "{csv}");
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("sweep.json")).expect("sweep.json")).expect("JSON");
    assert!(std::fs::metadata(out.join("sweep.png")).map(|m| m.len()).unwrap_or(0) > 10_000);
    let scenario = std::fs::read_to_string(out.join("scenario.toml")).expect("scenario.toml");
    assert!(scenario.contains("duration_s = 40"), "{scenario}");
    let rmse = |v: &serde_json::Value| v["pooled"]["horizontal_rmse_m"].as_f64().expect("rmse");
    let h = rmse(&json);
    assert!(h > 0.0 && h < 10.0, "{h}");

    let again = d.join("again");
    let (code, text, err) = sartwin(&["sweep", "--recordings", o, "--out", again.to_str().expect("utf8")]);
    assert!(code == 0 || code == 1, "{text}{err}");
    let replayed: serde_json::Value =
        serde_json::from_slice(&std::fs::read(again.join("sweep.json")).expect("sweep.json")).expect("JSON");
    assert_eq!(rmse(&replayed), h, "{text}");
    let nees = |v: &serde_json::Value| v["pooled"]["consistency"][0]["mean"].as_f64().expect("nees");
    assert_eq!(nees(&replayed), nees(&json));

    let changed = d.join("changed");
    let (_, text, err) = sartwin(&[
        "sweep",
        "--recordings",
        o,
        "--set",
        "copilot.nav.pseudorange_sigma_residual_m=5.0",
        "--out",
        changed.to_str().expect("utf8"),
    ]);
    let bytes = std::fs::read(changed.join("sweep.json")).unwrap_or_else(|e| panic!("sweep.json: {e}\n{text}{err}"));
    let other: serde_json::Value = serde_json::from_slice(&bytes).expect("JSON");
    assert_ne!(rmse(&other), h);

    for (args, says) in [
        (vec!["sweep", "open_sky", "--set", "run.duration_s"], "expected table.key=value"),
        (vec!["sweep", "open_sky", "--set", "run.no_such_key=3"], "no_such_key"),
        (vec!["sweep", "open_sky", "--seeds", "0"], "--seeds 0"),
        (vec!["sweep", "--recordings", o, "--set", "run.seed=3"], "only copilot.nav keys"),
        (vec!["sweep", "--recordings", "/nonexistent/x.mcap"], "/nonexistent/x.mcap"),
    ] {
        let (code, _, err) = sartwin(&args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert!(err.contains(says), "{args:?}: {err}");
    }
}

#[test]
fn detect_finds_a_warm_spot_scores_it_and_names_an_unreadable_image() {
    let d = tmp("detect");
    let images = d.join("images");
    std::fs::create_dir_all(&images).expect("dir");
    // A 16-bit frame: a 7000-count background with a gentle ramp and one person-sized warm
    // spot (6 x 10 px, +400 counts), labelled in VOC; and a file that is not an image.
    let (w, h) = (160u32, 128u32);
    let mut counts: Vec<u16> = (0..w * h).map(|i| 7000 + ((i % w) / 8) as u16).collect();
    for y in 60..70 {
        for x in 80..86 {
            counts[(y * w + x) as usize] += 400;
        }
    }
    scenarios::dataset::write_png(&images.join("a.png"), w, h, scenarios::dataset::PngData::Gray16(&counts))
        .expect("png");
    std::fs::write(
        images.join("a.xml"),
        "<annotation><object><name>Person</name><bndbox><xmin>80</xmin><ymin>59</ymin><xmax>86</xmax><ymax>70</ymax></bndbox></object></annotation>",
    )
    .expect("xml");
    std::fs::write(images.join("b.png"), b"\x89PNG but not really").expect("garbage");
    let out = d.join("out");
    let (code, stdout, stderr) =
        sartwin(&["detect", images.to_str().expect("utf8"), "--out", out.to_str().expect("utf8")]);
    assert_eq!(code, 1, "one image was unreadable: {stdout}{stderr}");
    assert!(stdout.contains("b.png"), "{stdout}");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("detect.json")).expect("detect.json")).expect("json");
    let either = &summary["scores"]["either"];
    assert_eq!(
        (either["true_positives"].as_u64(), either["false_positives"].as_u64()),
        (Some(1), Some(0)),
        "{summary}"
    );
    assert!(out.join("annotated/a.png").exists());
    // Bad parameters: exit 2, naming the key.
    let (code, _, stderr) = sartwin(&[
        "detect",
        images.to_str().expect("utf8"),
        "--set",
        "detector.smoothing_factor=0",
        "--out",
        out.to_str().expect("utf8"),
    ]);
    assert_eq!(code, 2);
    assert!(stderr.contains("smoothing_factor"), "{stderr}");
    let (code, _, stderr) = sartwin(&["detect", images.to_str().expect("utf8"), "--set", "detector.threshold=3"]);
    assert_eq!(code, 2);
    assert!(stderr.contains("threshold"), "{stderr}");
}

#[test]
fn detect_altitude_tabulates_each_height_and_checks_its_range() {
    let d = tmp("detect_altitude");
    let out = d.join("out");
    let o = out.to_str().expect("utf8");
    let (code, stdout, stderr) = sartwin(&[
        "detect-altitude",
        "shipwreck",
        "--from",
        "20",
        "--to",
        "40",
        "--step",
        "20",
        "--frames",
        "3",
        "--out",
        o,
    ]);
    assert_eq!(code, 0, "{stdout}{stderr}");
    let csv = std::fs::read_to_string(out.join("altitude.csv")).expect("altitude.csv");
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    assert_eq!(rows.len(), 2, "{csv}");
    assert!(rows[0].starts_with("20,") && rows[1].starts_with("40,"), "{csv}");
    assert!(out.join("altitude.png").exists());
    let (code, _, stderr) = sartwin(&["detect-altitude", "shipwreck", "--from", "50", "--to", "20", "--out", o]);
    assert_eq!(code, 2);
    assert!(stderr.contains("--from"), "{stderr}");
}

#[test]
fn detection_falls_off_with_altitude_as_the_thesis_found() {
    // Thesis 5.1.5: reliable at 20-25 m, not above about 45 m. (Measured, seed 3, 80 views
    // an altitude: recall 0.92 at 20 m, 0.77 at 45 m, 0.69 at 60 m; F1 0.85, 0.63, 0.52. Seed
    // 4: recall 0.81, 0.68, 0.52. The fall is gradual, not the sharp limit the thesis
    // describes.)
    let d = tmp("detect_altitude_falls");
    let out = d.join("out");
    let o = out.to_str().expect("utf8");
    let args = ["detect-altitude", "shipwreck", "--from", "20", "--to", "60", "--step", "40", "--frames", "80"];
    let (code, stdout, stderr) = sartwin(&[&args[..], &["--seed", "3", "--out", o]].concat());
    assert_eq!(code, 0, "{stdout}{stderr}");
    let csv = std::fs::read_to_string(out.join("altitude.csv")).expect("altitude.csv");
    let col = |row: &str, i: usize| row.split(',').nth(i).and_then(|v| v.parse::<f64>().ok()).expect("a number");
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    assert_eq!(rows.len(), 2, "{csv}");
    let (low, high) = (rows[0], rows[1]);
    assert!(col(low, 0) == 20.0 && col(high, 0) == 60.0, "{csv}");
    // Recall (column 5) and F1 (column 7).
    assert!(col(low, 5) > 0.85 && col(low, 5) > col(high, 5) + 0.15, "{csv}");
    assert!(col(low, 7) > col(high, 7) + 0.2, "{csv}");
}

#[test]
fn a_bad_victim_search_table_exits_2_naming_key_and_line() {
    let d = tmp("bad_search");
    let ship = include_str!("../shipwreck.toml");
    let cases = [
        (ship.replace("sigma_p = 0.02", "sigma_p = 0.02\nsmoothing = 3"), "unknown field `smoothing`"),
        (
            ship.replace(
                "maximum_speed_mps = 0.6",
                "maximum_speed_mps = 0.6\n\n[copilot.thermal.detector]\nsmoothing_factor = 0",
            ),
            "copilot.thermal.detector: smoothing_factor must be 1..=31 px",
        ),
        (ship.replace(", \"thermal\"]", "]").replace(", thermal = 30", ""), "add \"thermal\" to copilot.sensors"),
        (
            ship.replace("maximum_speed_mps = 0.6", "maximum_speed_mps = -0.6"),
            "copilot.thermal.world_tracker: sigma_p, sigma_n, initial_speed_sigma_mps and maximum_speed_mps",
        ),
        (
            ship.replace("maximum_peak_counts = 6000", "maximum_peak_counts = 4000"),
            "copilot.thermal.world_tracker: minimum_peak_counts (4620) is above maximum_peak_counts (4000)",
        ),
        (
            ship.replace("height_offset_sigma_m = 0.7", "height_offset_sigma_m = -0.7"),
            "copilot.thermal.world_tracker: height_offset_sigma_m must be 0..=100 m",
        ),
        // The rescue's keep-out zones.
        (ship.replace("top_m = 12.0", "top_m = -1.0"), "copilot.keep_out[0].top_m: expected 0..2000 m above the origin"),
        (
            ship.replace(
                "polygon_ne_m = [[-20.0, -4.5], [-10.0, -4.5], [-10.0, 4.5], [-20.0, 4.5]]",
                "polygon_ne_m = [[-20.0, -4.5], [-10.0, -4.5]]",
            ),
            "copilot.keep_out[0].polygon_ne_m: expected 3 to 1000 vertices within the world, got 2",
        ),
        (ship.replace("top_m = 12.0", "top_m = 12.0\nheight = 3"), "unknown field `height`"),
        (
            ship.replace("[copilot.rescue]\ntarget = \"isolated\"\ndrop_height_m = 6.0\ntracking = true\n", ""),
            "copilot.keep_out: the zones keep the rescue's legs clear: add [copilot.rescue]",
        ),
        (
            ship.replace("drop_height_m = 6.0", "drop_height_m = 6.0\nclearance_m = 0.1"),
            "copilot.rescue: clearance_m must be 0.5..=50",
        ),
        (
            ship.replace("tracking = true", "tracking = true\ntracking_timeout_s = 0"),
            "copilot.rescue: tracking_timeout_s must be 1..=3600",
        ),
        // Beyond the counts' range: the line's number and the type.
        (ship.replace("minimum_peak_counts = 4620", "minimum_peak_counts = 70000"), "integer `70000`, expected u16"),
        // The navigation filter's monitors, in the same file.
        (
            ship.replace("gnss = \"tight\"", "gnss = \"tight\"\nspoofing_clear_s = -5.0"),
            "copilot.nav.spoofing_clear_s: expected a positive number",
        ),
        (ship.replace("gnss = \"tight\"", "gnss = \"tight\"\nins_drift_s = -1.0"), "copilot.nav.ins_drift_s"),
        // The down laser's keys.
        (
            ship.replace("gnss = \"tight\"", "gnss = \"tight\"\nlaser_nadir_window_deg = 90"),
            "copilot.nav.laser_nadir_window_deg: expected 0..60 degrees, got 90",
        ),
        (
            ship.replace("gnss = \"tight\"", "gnss = \"tight\"\nlaser_down_rpy_deg = [0, 1000, 0]"),
            "copilot.nav.laser_down_rpy_deg: expected degrees within 360",
        ),
        (ship.replace("gnss = \"tight\"", "gnss = \"tight\"\nlaser_min_beams = 0"), "copilot.nav.laser_min_beams"),
        (
            ship.replace(", \"thermal\"]", ", \"thermal\", \"laser_down\"]"),
            "copilot.sensors[5]: sensor 'laser_down' is not switched on: add [sensors.laser_down]",
        ),
        (ship.replace("gnss = \"tight\"", "gnss = \"tight\"\nspoofing_monitor = 3"), "integer `3`, expected a boolean"),
        (ship.replacen("drift_ne_mps = [0.10, 0.30]", "drift_ne_mps = [10.0, 0.30]", 1), "drift_ne_mps"),
        // A swimmer upstream of the hull, whom the current would carry through it.
        (
            ship.replace("position_neu_m = [24.0, -22.0, 0.0]", "position_neu_m = [2.0, -18.0, 0.0]"),
            "thermal.victims[3].drift_ne_mps: drifts into world.extrusions[0] at 39 s",
        ),
        (ship.replace("radius_m = 70.0", "radius_m = -70.0"), "copilot.search_plan: area.radius_m must be 1..10000 m"),
        (ship.replace("overlap = 0.2", "overlap = 0.95"), "copilot.search_plan: overlap must be 0..0.9"),
        (
            ship.replace("overlap = 0.2", "overlap = 0.2\nspeed_mps = 30.0"),
            "copilot.search_plan: speed_mps must be 0..20 m/s",
        ),
        (
            ship.replace("end = \"hold\"", "end = \"hold\"\nwaypoints = [{ ne_m = [5.0, 5.0], alt_m = 10.0, speed_mps = -1.0 }]"),
            "mission.waypoints[0].speed_mps",
        ),
        (ship.replace("end = \"hold\"", "end = \"rtl\""), "mission.end: the rescue flies on after the scan"),
        (ship.replace("drop_height_m = 6.0", "drop_height_m = 0.2"), "copilot.rescue: drop_height_m must be 1..=100"),
        (
            ship.replace(
                "end = \"hold\"",
                "end = \"hold\"\nlawnmower = { polygon_ne_m = [[0.0, 0.0], [9.0, 0.0], [9.0, 9.0]], alt_m = 5.0, spacing_m = 3.0 }",
            ),
            "mission.lawnmower: the copilot plans the search",
        ),
        (
            ship.replace("alt_m = 22.0\noverlap", "alt_m = 80.0\noverlap"),
            "copilot.search_plan: the camera sees nothing",
        ),
    ];
    for (i, (text, want)) in cases.iter().enumerate() {
        assert_ne!(text, ship, "case {i} changed nothing");
        let f = d.join(format!("bad{i}.toml"));
        std::fs::write(&f, text).expect("write");
        let (code, _, err) = sartwin(&["validate", f.to_str().expect("utf8")]);
        assert_eq!(code, 2, "case {i}: {err}");
        assert!(err.contains(want) && err.contains(&format!("bad{i}.toml:")), "case {i}: {err}");
    }
}

/// `sartwin map` on what is not a mapping recording, or with bad parameters: exit 2 with a
/// message naming the file and what is wrong, never a panic.
#[test]
fn map_refuses_bad_recordings_and_parameters_by_name() {
    let d = tmp("map_bad");
    let missing = d.join("none.mcap");
    let (code, _, err) = sartwin(&["map", missing.to_str().expect("utf8")]);
    assert!(code == 2 && err.contains("reading") && err.contains("none.mcap"), "{code}: {err}");
    let text = d.join("text.mcap");
    std::fs::write(&text, "not a recording").expect("write");
    let (code, _, err) = sartwin(&["map", text.to_str().expect("utf8")]);
    assert!(code == 2 && err.contains("not an MCAP file"), "{code}: {err}");

    // A recording with the copilot's estimate but no mapping camera.
    let src = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/open_sky.toml")).expect("open_sky");
    let short: String = src
        .lines()
        .map(|l| if l.starts_with("duration_s") { "duration_s = 6".to_string() } else { l.to_string() })
        .collect::<Vec<_>>()
        .join("\n");
    let scenario = d.join("short.toml");
    std::fs::write(&scenario, short).expect("write");
    let run = d.join("run");
    let (code, out, err) =
        sartwin(&["run", scenario.to_str().expect("utf8"), "--out", run.to_str().expect("utf8"), "--no-plots"]);
    assert!(code == 0 || code == 1, "{out}{err}");
    let mcap = run.join("run.mcap");
    let (code, _, err) = sartwin(&["map", mcap.to_str().expect("utf8")]);
    assert!(code == 2 && err.contains("no /mapping/image messages"), "{code}: {err}");
    // Cut short: an error, not a panic.
    let bytes = std::fs::read(&mcap).expect("mcap");
    let cut = d.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).expect("write");
    let (code, _, err) = sartwin(&["map", cut.to_str().expect("utf8")]);
    assert!(code == 2 && err.contains("cut.mcap") && !err.contains("panicked"), "{code}: {err}");

    for (params, says) in [("[orb]\nmax_features = 0\n", "orb: max_features"), ("[matching]\nratio_x = 1\n", "ratio_x")]
    {
        let p = d.join("params.toml");
        std::fs::write(&p, params).expect("write");
        let (code, _, err) = sartwin(&["map", mcap.to_str().expect("utf8"), "--params", p.to_str().expect("utf8")]);
        assert!(code == 2 && err.contains(says), "{params}: {code}: {err}");
    }
}
