//! AV2 importer against the real sample in `shared/data/av2` (values read independently with
//! pyarrow, `tests/python/av2_values.py`, and Python's json for the map).

use std::path::PathBuf;

use actorcast_logs::{LogError, av2};
use actorcast_scene::ActorClass;

fn dir() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data/av2/0a1e6f0a-1817-4a98-b02e-db8c9327d151"))
}

#[test]
fn sample_scenario_counts_and_values() {
    let (s, report) = av2::read_scenario_detailed(&dir()).expect("import");
    assert_eq!(s.id, "0a1e6f0a-1817-4a98-b02e-db8c9327d151");
    assert_eq!(s.tracks.len(), 58);
    assert_eq!(s.tracks.iter().filter(|t| t.class == ActorClass::Vehicle).count(), 32);
    assert_eq!(s.tracks.iter().filter(|t| t.class == ActorClass::Pedestrian).count(), 12);
    assert_eq!(s.map.lanes().len(), 71);
    assert_eq!(s.map.crosswalks().len(), 6);
    assert_eq!(s.map.roads().len(), 2);
    assert_eq!(report.dropped_lane_refs, 17, "predecessor/successor ids outside the archive (counted with Python json)");
    assert_eq!(s.grid.len, 110);
    assert!((s.grid.t0 - 315_986_559.459_579).abs() < 1e-6);
    assert_eq!(s.meta.source, "av2");
    assert_eq!(s.meta.tracks_to_predict, vec![138951, 139344]);
    assert_eq!(s.meta.current_step, Some(49));
    let focal = s.track(138951).expect("focal");
    assert_eq!(focal.class, ActorClass::Vehicle);
    let st = focal.state_at(49).expect("state");
    assert_eq!(st.position.x, -421.9219115808992);
    assert_eq!(st.position.y, 1445.48246131829);
    assert_eq!(st.velocity.y, 1.8460643405343407);
    assert!((st.heading - 1.489601601953002).abs() < 1e-12);
    assert_eq!((st.length, st.width), (4.5, 2.0));
    // The ego ("AV") gets an id above every numeric id and is the SDC.
    let sdc = s.meta.sdc_track.expect("sdc");
    assert!(s.tracks.iter().all(|t| t.id <= sdc));
    let av = s.track(sdc).expect("AV").state_at(0).expect("AV at 0");
    assert_eq!(av.position.x, -433.71031511630383);
    assert_eq!(av.position.y, 1326.4229802368);
    // Crosswalk polygon from the two edges of crossing 13294505.
    assert!(s.map.crosswalks().iter().any(|c| c.points
        == vec![
            actorcast_scene::DVec2::new(-435.15, 1475.88),
            actorcast_scene::DVec2::new(-436.23, 1462.4),
            actorcast_scene::DVec2::new(-432.61, 1462.08),
            actorcast_scene::DVec2::new(-431.73, 1476.2),
        ]));
    let lane = s.map.lane(205119120).expect("lane");
    assert_eq!(lane.centerline[0], actorcast_scene::DVec2::new(-438.53, 1317.34));
    assert_eq!(lane.left_neighbors, vec![205119290]);
}

#[test]
fn missing_column_names_the_column() {
    // A parquet without `heading`: write one with the parquet crate's writer from a schema string.
    use parquet::data_type::{ByteArray, ByteArrayType, DoubleType, Int64Type};
    use parquet::file::writer::SerializedFileWriter;
    use std::sync::Arc;
    let tmp = tempfile::tempdir().expect("tmp");
    let d = tmp.path().join("scn");
    std::fs::create_dir(&d).expect("mkdir");
    let map = std::fs::read(dir().join("log_map_archive_0a1e6f0a-1817-4a98-b02e-db8c9327d151.json")).expect("map");
    std::fs::write(d.join("log_map_archive_x.json"), map).expect("write map");
    let schema = Arc::new(
        parquet::schema::parser::parse_message_type(
            "message schema { required binary track_id (UTF8); required int64 timestep; required double position_x; }",
        )
        .expect("schema"),
    );
    let file = std::fs::File::create(d.join("scenario_x.parquet")).expect("create");
    let mut w = SerializedFileWriter::new(file, schema, Default::default()).expect("writer");
    let mut rg = w.next_row_group().expect("rg");
    let mut c = rg.next_column().expect("col").expect("col");
    c.typed::<ByteArrayType>().write_batch(&[ByteArray::from("1")], None, None).expect("write");
    c.close().expect("close");
    let mut c = rg.next_column().expect("col").expect("col");
    c.typed::<Int64Type>().write_batch(&[0], None, None).expect("write");
    c.close().expect("close");
    let mut c = rg.next_column().expect("col").expect("col");
    c.typed::<DoubleType>().write_batch(&[1.0], None, None).expect("write");
    c.close().expect("close");
    rg.close().expect("rg close");
    w.close().expect("close");
    let e = av2::read_scenario(&d).expect_err("missing columns");
    match &e {
        LogError::Invalid { path, field, .. } => {
            assert!(path.ends_with("scenario_x.parquet"), "{e}");
            assert_eq!(field, "object_type");
        }
        other => panic!("{other}"),
    }
}

#[test]
fn bad_map_and_missing_files() {
    let tmp = tempfile::tempdir().expect("tmp");
    let e = av2::read_scenario(tmp.path()).expect_err("empty dir");
    assert_eq!(e.field(), Some("scenario_*.parquet"));
    let d = tmp.path().join("s");
    std::fs::create_dir(&d).expect("mkdir");
    std::fs::copy(dir().join("scenario_0a1e6f0a-1817-4a98-b02e-db8c9327d151.parquet"), d.join("scenario_y.parquet")).expect("copy");
    std::fs::write(
        d.join("log_map_archive_y.json"),
        br#"{"lane_segments": {"1": {"id": 1, "centerline": [{"x": 0, "y": 0}], "left_lane_boundary": [], "right_lane_boundary": []}}, "#,
    )
    .expect("w");
    let e = av2::read_scenario(&d).expect_err("truncated json");
    assert_eq!(e.field(), Some("map archive"));
    assert!(e.to_string().contains("log_map_archive_y.json"));
}
