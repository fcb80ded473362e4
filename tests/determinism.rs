//! One seed, one recording: two runs give byte-identical MCAP message payloads; another seed
//! changes them.

use sartwin_tests::{fly, mcap_messages, run_dir};
use sha2::{Digest, Sha256};

fn digest(dir: &str) -> (usize, [u8; 32]) {
    let msgs = mcap_messages(&run_dir(dir).join("run.mcap"));
    let mut h = Sha256::new();
    for (topic, t, data) in &msgs {
        h.update(topic.as_bytes());
        h.update(t.to_le_bytes());
        h.update(data);
    }
    (msgs.len(), h.finalize().into())
}

#[test]
fn same_seed_gives_identical_mcap_payloads() {
    let (a, _) = fly("link_loss", Some(7), "det_a");
    let da = digest("det_a");
    let (b, _) = fly("link_loss", Some(7), "det_b");
    let db = digest("det_b");
    assert!(da.0 > 1000, "recorded {} messages", da.0);
    assert_eq!(da, db, "payloads differ between two runs of seed 7");
    assert_eq!(a.final_p, b.final_p);
    // The whole file is identical too.
    let fa = std::fs::read(run_dir("det_a").join("run.mcap")).expect("a");
    let fb = std::fs::read(run_dir("det_b").join("run.mcap")).expect("b");
    assert!(fa == fb, "MCAP files differ byte-wise");
}

#[test]
fn another_seed_changes_the_recording() {
    fly("hover", Some(1), "seed_1");
    fly("hover", Some(2), "seed_2");
    assert_ne!(digest("seed_1").1, digest("seed_2").1);
}
