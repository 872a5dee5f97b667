//! Random truncations and bit flips of the real AV2 parquet and of an actorcast MCAP log: readers
//! must return `Err` (naming the file) or a valid result, never panic.

use std::path::PathBuf;

use actorcast_logs::{LogReader, av2, log, womd};
use proptest::prelude::*;

const AV2: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data/av2/0a1e6f0a-1817-4a98-b02e-db8c9327d151");

fn mutate(bytes: &[u8], cut: usize, flips: &[(usize, u8)]) -> Vec<u8> {
    let mut b = bytes[..cut.min(bytes.len())].to_vec();
    let n = b.len();
    if n > 0 {
        for &(i, m) in flips {
            b[i % n] ^= m.max(1);
        }
    }
    b
}

fn mcap_bytes() -> Vec<u8> {
    let p = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data/womd/motion_data_one_scenario.tfrecord"));
    let scene = womd::read_tfrecord(&p).expect("import").remove(0);
    let dir = tempfile::tempdir().expect("tmp");
    let path = dir.path().join("m.mcap");
    log::write_scene(&path, &scene, &[]).expect("write");
    std::fs::read(&path).expect("read")
}

/// Mutations that once made the parquet decoder panic (found by the property below).
#[test]
fn known_parquet_decoder_panics_are_errors() {
    let src = PathBuf::from(AV2);
    let pq = std::fs::read(src.join("scenario_0a1e6f0a-1817-4a98-b02e-db8c9327d151.parquet")).expect("pq");
    let tmp = tempfile::tempdir().expect("tmp");
    let pqp = tmp.path().join("scenario_m.parquet");
    std::fs::write(&pqp, mutate(&pq, 123_374, &[(6_505_718_660_432_950_605, 77)])).expect("w");
    match av2::read_files(&pqp, &src.join("log_map_archive_0a1e6f0a-1817-4a98-b02e-db8c9327d151.json")) {
        Ok((s, _)) => assert!(s.validate().is_ok()),
        Err(e) => assert!(e.to_string().contains("scenario_m.parquet"), "{e}"),
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 200, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn av2_parquet_mutations_never_panic(cut in 0usize..200_000, flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..4)) {
        let src = PathBuf::from(AV2);
        let pq = std::fs::read(src.join("scenario_0a1e6f0a-1817-4a98-b02e-db8c9327d151.parquet")).expect("pq");
        let tmp = tempfile::tempdir().expect("tmp");
        let pqp = tmp.path().join("scenario_m.parquet");
        std::fs::write(&pqp, mutate(&pq, cut, &flips)).expect("w");
        match av2::read_files(&pqp, &src.join("log_map_archive_0a1e6f0a-1817-4a98-b02e-db8c9327d151.json")) {
            Ok((s, _)) => prop_assert!(s.validate().is_ok()),
            Err(e) => prop_assert!(e.to_string().contains("scenario_m.parquet"), "{}", e),
        }
    }

    #[test]
    fn mcap_mutations_never_panic(cut in 0usize..400_000, flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..4)) {
        thread_local!(static BYTES: Vec<u8> = mcap_bytes());
        let m = BYTES.with(|b| mutate(b, cut, &flips));
        let tmp = tempfile::tempdir().expect("tmp");
        let p = tmp.path().join("mut.mcap");
        std::fs::write(&p, &m).expect("w");
        match LogReader::open(&p).and_then(|r| r.read_scene()) {
            Ok(s) => prop_assert!(s.validate().is_ok()),
            Err(e) => prop_assert!(e.to_string().contains("mut.mcap"), "{}", e),
        }
    }
}
