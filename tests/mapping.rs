//! The shipped rubble field as a mapping test (issue 17, thesis chapter 4): its 333 images
//! become a map whose checkpoints, reprojection error and classification meet the
//! scenario's `[expect.map]`, and whose files are written.

#[test]
fn the_rubble_field_is_mapped_and_classified_within_its_expectations() {
    let (_, s) = scenarios::load("rubble_field").expect("shipped");
    let dir = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("mapping_rubble_field");
    let _ = std::fs::remove_dir_all(&dir);
    let mut opts = scenarios::runner::RunOptions::headless(dir.clone());
    opts.plots = false;
    let d = scenarios::runner::run(&s, &opts).expect("flies");
    let checks = scenarios::eval::evaluate(&s, &d);
    let map: Vec<_> = checks.iter().filter(|c| c.name.starts_with("map.")).collect();
    assert_eq!(map.len(), 6, "{checks:?}");
    for c in &checks {
        assert!(c.passed, "{}: {} (required {})", c.name, c.measured, c.required);
    }
    for f in ["map.png", "map.tif", "map.kml", "map.json", "classes.png", "classes.tif"] {
        assert!(dir.join(f).is_file(), "{f} missing");
    }
    let m = d.map.expect("a map summary");
    let c = m.classes.expect("classified");
    // Every class the world has on the map is found somewhere (no column of zeros where
    // its row has pixels).
    for k in 0..5 {
        let truth: u64 = c.confusion[k].iter().sum();
        let mapped: u64 = c.confusion.iter().map(|r| r[k]).sum();
        assert!(truth == 0 || mapped > 0, "class {k}: {:?}", c.confusion);
    }
}
