//! One seed, one recording: two runs give byte-identical MCAP message payloads; another seed
//! changes them; the chunk compression does not.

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

/// Each chunk compression (lz4, zstd, none) records the same messages, byte for byte; the
/// chunks say which one they use, and the compressed files are the smaller.
#[test]
fn every_chunk_compression_records_the_same_messages() {
    use scenarios::recorder::ChunkCompression;
    let (_, s) = scenarios::load("hover").expect("hover loads");
    let mut sizes = Vec::new();
    let mut digests = Vec::new();
    for (c, dir) in [
        (ChunkCompression::None, "comp_none"),
        (ChunkCompression::Lz4, "comp_lz4"),
        (ChunkCompression::Zstd, "comp_zstd"),
    ] {
        let mut opts = scenarios::runner::RunOptions::headless(sartwin_tests::test_dir(dir));
        opts.plots = false;
        opts.compression = c;
        scenarios::runner::run(&s, &opts).expect("hover runs");
        let path = run_dir(dir).join("run.mcap");
        let bytes = std::fs::read(&path).expect("recording");
        let summary = mcap::Summary::read(&bytes).expect("summary").expect("the file has a summary");
        assert!(summary.chunk_indexes.len() > 1, "{dir}: {} chunks", summary.chunk_indexes.len());
        for ci in &summary.chunk_indexes {
            assert_eq!(ci.compression, c.name(), "{dir}: a chunk compressed as '{}'", ci.compression);
        }
        sizes.push(bytes.len());
        digests.push(digest(dir));
    }
    assert!(digests[0].0 > 1000, "recorded {} messages", digests[0].0);
    assert_eq!(digests[0], digests[1], "lz4 changes the messages");
    assert_eq!(digests[0], digests[2], "zstd changes the messages");
    assert!(sizes[1] < sizes[0] && sizes[2] < sizes[1], "sizes none/lz4/zstd: {sizes:?}");
}
