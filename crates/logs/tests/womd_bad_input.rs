//! Bad WOMD input: truncation, bit flips, wrong CRCs, another message, NaN coordinates, and a
//! mutation test over the real files. Every failure must be an `Err` naming file, record and field.

use std::path::{Path, PathBuf};

use actorcast_logs::tfrecord::frame_record;
use actorcast_logs::{LogError, womd};
use proptest::prelude::*;
use prost::Message;

fn data(name: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data/womd")).join(name)
}

fn real(name: &str) -> Vec<u8> {
    std::fs::read(data(name)).expect("read sample")
}

/// The payload of a single-record file.
fn payload(name: &str) -> Vec<u8> {
    let b = real(name);
    let n = u64::from_le_bytes(b[..8].try_into().expect("8 bytes")) as usize;
    b[12..12 + n].to_vec()
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).expect("write");
    p
}

fn invalid(e: &LogError) -> (&str, &str) {
    match e {
        LogError::Invalid { record, field, .. } => (record.as_str(), field.as_str()),
        other => panic!("expected a data error, got {other}"),
    }
}

#[test]
fn truncated_file_names_file_record_and_field() {
    let dir = tempfile::tempdir().expect("tmp");
    let mut bytes = real("motion_data_one_scenario.tfrecord");
    bytes.truncate(bytes.len() - 1000);
    let p = write(dir.path(), "trunc.tfrecord", &bytes);
    let e = womd::read_tfrecord(&p).expect_err("truncated");
    let msg = e.to_string();
    assert!(msg.contains("trunc.tfrecord") && msg.contains("record 0") && msg.contains("length"), "{msg}");
    assert!(msg.contains("truncated"), "{msg}");
    // Cut inside the header.
    let p = write(dir.path(), "hdr.tfrecord", &bytes[..5]);
    let (ok, errs) = womd::read_tfrecord_lenient(&p);
    assert!(ok.is_empty());
    assert_eq!(invalid(&errs[0]), ("record 0", "length"));
    // A huge length prefix with a correct length CRC: refused before allocating.
    let len = (1u64 << 60).to_le_bytes();
    let mut huge = len.to_vec();
    huge.extend_from_slice(&actorcast_logs::tfrecord::masked_crc32c(&len).to_le_bytes());
    huge.extend_from_slice(&[0u8; 64]);
    let (ok, errs) = womd::read_tfrecord_bytes_lenient(Path::new("huge.tfrecord"), &huge);
    assert!(ok.is_empty());
    assert_eq!(invalid(&errs[0]), ("record 0", "length"));
    assert!(errs[0].to_string().contains("only 64 left"), "{}", errs[0]);
}

#[test]
fn bit_flip_in_payload_is_a_payload_crc_error_and_batch_keeps_the_good() {
    let dir = tempfile::tempdir().expect("tmp");
    let a = real("motion_data_one_scenario.tfrecord");
    let b = real("womd_scenario_input.tfrecord");
    let mut flipped = a.clone();
    flipped[5000] ^= 0x10;
    let mut all = a.clone();
    all.extend_from_slice(&flipped);
    all.extend_from_slice(&b);
    let p = write(dir.path(), "three.tfrecord", &all);
    let e = womd::read_tfrecord(&p).expect_err("strict stops");
    assert_eq!(invalid(&e), ("record 1", "payload crc"));
    assert!(e.to_string().contains("three.tfrecord"));
    let (ok, errs) = womd::read_tfrecord_lenient(&p);
    assert_eq!(ok.iter().map(|s| s.id.as_str()).collect::<Vec<_>>(), vec!["637f20cafde22ff8", "ee519cf571686d19"]);
    assert_eq!(errs.len(), 1);
    assert_eq!(invalid(&errs[0]), ("record 1", "payload crc"));
}

#[test]
fn wrong_length_crc_is_fatal() {
    let dir = tempfile::tempdir().expect("tmp");
    let mut a = real("motion_data_one_scenario.tfrecord");
    a[8] ^= 0xff;
    let p = write(dir.path(), "lencrc.tfrecord", &a);
    let e = womd::read_tfrecord(&p).expect_err("bad length crc");
    assert_eq!(invalid(&e), ("record 0", "length crc"));
}

#[test]
fn another_message_is_rejected_with_the_field() {
    let dir = tempfile::tempdir().expect("tmp");
    // A MapPoint is a valid protobuf but not a Scenario: field 1 is a double where Scenario has
    // repeated doubles, fields 2 and 3 are doubles where Scenario has messages.
    let point = womd::proto::MapPoint { x: Some(1.0), y: Some(2.0), z: Some(3.0) }.encode_to_vec();
    let p = write(dir.path(), "point.tfrecord", &frame_record(&point));
    let e = womd::read_tfrecord(&p).expect_err("not a scenario");
    let (rec, field) = invalid(&e);
    assert_eq!((rec, field), ("record 0", "Scenario"), "{e}");
    // A message whose fields happen to decode but lacks the scenario's identity.
    let empty = womd::proto::Scenario::default().encode_to_vec();
    let p = write(dir.path(), "empty.tfrecord", &frame_record(&empty));
    let e = womd::read_tfrecord(&p).expect_err("no id");
    assert_eq!(invalid(&e).1, "scenario_id");
    // Arbitrary bytes.
    let p = write(dir.path(), "junk.tfrecord", &frame_record(&[0xff; 64]));
    assert_eq!(invalid(&womd::read_tfrecord(&p).expect_err("junk")).1, "Scenario");
}

#[test]
fn nan_coordinates_are_rejected_with_the_field() {
    let dir = tempfile::tempdir().expect("tmp");
    let mut sc = womd::proto::Scenario::decode(payload("motion_data_one_scenario.tfrecord").as_slice()).expect("decode");
    let st = sc.tracks[3].states.iter_mut().find(|s| s.valid == Some(true)).expect("a valid state");
    st.center_y = Some(f64::NAN);
    let p = write(dir.path(), "nan.tfrecord", &frame_record(&sc.encode_to_vec()));
    let e = womd::read_tfrecord(&p).expect_err("NaN state");
    let (rec, field) = invalid(&e);
    assert!(rec.contains("record 0") && rec.contains("track 3"), "{rec}");
    assert_eq!(field, "tracks.states.center_y");

    let mut sc = womd::proto::Scenario::decode(payload("motion_data_one_scenario.tfrecord").as_slice()).expect("decode");
    let lane = sc.map_features.iter_mut().find_map(|f| f.lane.as_mut()).expect("a lane");
    lane.polyline[1].x = Some(f64::INFINITY);
    let p = write(dir.path(), "nanlane.tfrecord", &frame_record(&sc.encode_to_vec()));
    let e = womd::read_tfrecord(&p).expect_err("inf lane point");
    assert_eq!(invalid(&e).1, "lane.polyline[1].x", "{e}");
}

#[test]
fn dangling_lane_refs_are_dropped_and_counted() {
    let mut sc = womd::proto::Scenario::decode(payload("womd_scenario_input.tfrecord").as_slice()).expect("decode");
    let base = womd::decode_scenario(&sc.encode_to_vec(), Path::new("x"), 0).expect("ok").report;
    let lane = sc.map_features.iter_mut().find_map(|f| f.lane.as_mut()).expect("a lane");
    lane.exit_lanes.push(987_654_321);
    lane.entry_lanes.push(-5);
    let r = womd::decode_scenario(&sc.encode_to_vec(), Path::new("x"), 0).expect("still imports").report;
    assert_eq!(r.dropped_lane_refs, base.dropped_lane_refs + 2);
}

fn mutate(bytes: &[u8], cut: usize, flips: &[(usize, u8)]) -> Vec<u8> {
    let mut b = bytes[..cut.min(bytes.len())].to_vec();
    for &(i, m) in flips {
        if !b.is_empty() {
            let n = b.len();
            b[i % n] ^= m.max(1);
        }
    }
    b
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, failure_persistence: None, ..ProptestConfig::default() })]

    /// Raw file mutations: truncations anywhere and bit flips anywhere (headers included). No panic,
    /// and a changed file never yields more scenarios than it holds.
    #[test]
    fn raw_mutations_never_panic(cut in 0usize..1_000_000, flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..4)) {
        let bytes = real("motion_data_one_scenario.tfrecord");
        let m = mutate(&bytes, cut, &flips);
        let (ok, errs) = womd::read_tfrecord_bytes_lenient(Path::new("mutated.tfrecord"), &m);
        prop_assert!(ok.len() <= 1);
        if m != bytes {
            prop_assert!(ok.len() + errs.len() >= 1 || m.is_empty());
        }
        for e in &errs {
            prop_assert!(e.to_string().contains("mutated.tfrecord"));
            prop_assert!(e.record().is_some() && e.field().is_some());
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, failure_persistence: None, ..ProptestConfig::default() })]

    /// Payload mutations re-framed with a correct CRC, so the protobuf decoder and the converter see
    /// the damage. No panic; errors name the record.
    #[test]
    fn reframed_payload_mutations_never_panic(cut in 0usize..1_000_000, flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..6)) {
        let p = payload("womd_scenario_input.tfrecord");
        let m = mutate(&p, cut, &flips);
        let framed = frame_record(&m);
        let (ok, errs) = womd::read_tfrecord_bytes_lenient(Path::new("reframed.tfrecord"), &framed);
        prop_assert_eq!(ok.len() + errs.len(), 1);
        for e in &errs {
            prop_assert!(e.record().is_some_and(|r| r.starts_with("record 0")));
        }
    }
}
