//! The actorcast MCAP log: exact round trip of a real WOMD scene, seeking by time and topic, and bad
//! logs (cut mid-chunk, not an MCAP).

use std::path::PathBuf;

use actorcast_logs::log::{self, TOPIC_MAP, TOPIC_PREDICTIONS, TOPIC_SCENE, TOPIC_SCENE_INFO, TOPIC_SCENE_MAP, TOPIC_TF, TOPIC_TRACKS};
use actorcast_logs::{LogError, LogReader, LogWriter, PredictionSet, womd};
use actorcast_scene::{DVec2, Scene, StateCovariance};

fn womd_scene() -> Scene {
    let p = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data/womd/motion_data_one_scenario.tfrecord"));
    womd::read_tfrecord(&p).expect("import").remove(0)
}

fn predictions(scene: &Scene) -> Vec<PredictionSet> {
    let mut v = Vec::new();
    for (k, &actor) in scene.meta.tracks_to_predict.iter().enumerate() {
        let st = scene.track(actor).and_then(|t| t.state_at(10)).expect("state");
        let pts: Vec<DVec2> = (1..=30).map(|h| st.position + st.velocity * (h as f64 * 0.1)).collect();
        let sigma = (k != 1).then(|| (1..=30).map(|h| 0.1 * h as f64).collect());
        v.push(PredictionSet { model: "linear".into(), step: 10, actor, points_world: pts, sigma });
    }
    v
}

#[test]
fn womd_scene_round_trips_exactly() {
    let dir = tempfile::tempdir().expect("tmp");
    let path = dir.path().join("scene.mcap");
    let mut scene = womd_scene();
    // Exercise covariance and a gap-carrying track too.
    let c = StateCovariance(std::array::from_fn(|i| std::array::from_fn(|j| (i * 6 + j) as f64 * 0.01)));
    if let Some(s) = scene.tracks[0].states.iter_mut().flatten().next() {
        s.covariance = Some(c);
    }
    let preds = predictions(&scene);
    log::write_scene(&path, &scene, &preds).expect("write");
    let back = log::read_scene(&path).expect("read");
    assert_eq!(back, scene, "lossless round trip");
    assert_eq!(log::read_predictions(&path).expect("preds"), preds);
    // No temporary file left beside the log.
    let names: Vec<_> = std::fs::read_dir(dir.path()).expect("ls").map(|e| e.expect("entry").file_name()).collect();
    assert_eq!(names.len(), 1, "{names:?}");

    let r = LogReader::open(&path).expect("open");
    let s = r.summary();
    let count = |t: &str| s.topics.iter().find(|x| x.topic == t).map_or(0, |x| x.messages);
    assert_eq!(count(TOPIC_SCENE_INFO), 1);
    assert_eq!(count(TOPIC_MAP), 1);
    assert_eq!(count(TOPIC_SCENE_MAP), 1);
    assert_eq!(count(TOPIC_TRACKS), 91);
    assert_eq!(count(TOPIC_SCENE), 91);
    assert_eq!(count(TOPIC_PREDICTIONS), 1);
    // world→map once + world→sdc for each step the SDC is tracked.
    let sdc_steps = scene.track(scene.meta.sdc_track.expect("sdc")).expect("sdc track").len_present() as u64;
    assert_eq!(count(TOPIC_TF), 1 + sdc_steps);
    assert_eq!(s.time_span, Some((0, 9_000_000_000)));
    assert!(s.chunks >= 1);
    let schema = |t: &str| s.topics.iter().find(|x| x.topic == t).map(|x| x.schema.clone()).unwrap_or_default();
    assert_eq!(schema(TOPIC_TRACKS), "actorcast.v1.TrackedObjects");
    assert_eq!(schema(TOPIC_SCENE), "foxglove.SceneUpdate");
    assert_eq!(schema(TOPIC_TF), "foxglove.FrameTransform");
}

#[test]
fn seeks_by_time_range_and_topic() {
    let dir = tempfile::tempdir().expect("tmp");
    let path = dir.path().join("seek.mcap");
    let scene = womd_scene();
    log::write_scene(&path, &scene, &[]).expect("write");
    let r = LogReader::open(&path).expect("open");
    let frames = r.frames(Some((2.0, 3.0))).expect("frames");
    assert_eq!(frames.iter().map(|f| f.step).collect::<Vec<_>>(), (20..30).collect::<Vec<u64>>());
    for f in &frames {
        let want = log::frame_pb(&scene, f.step as usize);
        assert_eq!(f, &want);
    }
    let msgs: Vec<_> = r.messages(&[TOPIC_TRACKS, TOPIC_MAP], Some((0.0, 0.35))).expect("iter").collect::<Result<_, _>>().expect("msgs");
    let topics: Vec<&str> = msgs.iter().map(|m| m.topic.as_str()).collect();
    assert_eq!(topics, vec![TOPIC_MAP, TOPIC_TRACKS, TOPIC_TRACKS, TOPIC_TRACKS, TOPIC_TRACKS]);
    assert!(msgs.windows(2).all(|w| w[0].log_time <= w[1].log_time));
}

#[test]
fn streaming_writer_and_images() {
    let dir = tempfile::tempdir().expect("tmp");
    let path = dir.path().join("stream.mcap");
    let scene = womd_scene();
    let mut w = LogWriter::create(&path).expect("create");
    w.write_map(0.0, &scene.map).expect("map");
    for step in 0..5 {
        let objs: Vec<_> = scene.tracks.iter().filter_map(|t| t.state_at(step).map(|s| (t.id, t.class, *s))).collect();
        w.write_frame(step, scene.grid.time(step), &objs).expect("frame");
    }
    let png = [0x89u8, b'P', b'N', b'G', b'\r', b'\n', 0x1a, b'\n', 0, 0];
    w.write_image("/raster", 0.1, &png).expect("image");
    assert!(w.write_image("/raster", 0.1, b"GIF89a").is_err());
    let bad = PredictionSet { model: "m".into(), step: 3, actor: 1, points_world: vec![DVec2::ZERO; 3], sigma: Some(vec![1.0]) };
    let e = w.write_predictions(3, 0.3, &[bad]).expect_err("sigma count");
    assert_eq!(e.field(), Some("sigma"));
    assert!(!path.exists(), "nothing at the target until finish");
    w.finish().expect("finish");
    let r = LogReader::open(&path).expect("open");
    assert_eq!(r.frames(None).expect("frames").len(), 5);
    let img: Vec<_> = r.messages(&["/raster"], None).expect("iter").collect::<Result<_, _>>().expect("img");
    assert_eq!(img.len(), 1);
}

#[test]
fn log_cut_mid_chunk_is_an_error_naming_the_file() {
    let dir = tempfile::tempdir().expect("tmp");
    let path = dir.path().join("full.mcap");
    log::write_scene(&path, &womd_scene(), &[]).expect("write");
    let bytes = std::fs::read(&path).expect("read");
    for cut in [bytes.len() / 2, bytes.len() - 10, 30] {
        let p = dir.path().join(format!("cut{cut}.mcap"));
        std::fs::write(&p, &bytes[..cut]).expect("write");
        let e = LogReader::open(&p).err().expect("cut log fails");
        let msg = e.to_string();
        assert!(msg.contains(&format!("cut{cut}.mcap")), "{msg}");
        assert!(matches!(e, LogError::Invalid { .. }), "{msg}");
        assert!(log::read_scene(&p).is_err());
    }
    // A corrupted chunk body (summary intact) fails when that chunk is read.
    let mut bad = bytes.clone();
    let r = LogReader::open(&path).expect("open");
    let s = r.summary();
    assert!(s.messages > 0);
    for b in bad.iter_mut().skip(200).take(2000) {
        *b ^= 0x5a;
    }
    let p = dir.path().join("corrupt.mcap");
    std::fs::write(&p, &bad).expect("write");
    let e = LogReader::open(&p).and_then(|r| r.read_scene()).expect_err("corrupt chunk");
    assert!(e.to_string().contains("corrupt.mcap"), "{e}");
    // Not an MCAP at all.
    let p = dir.path().join("not.mcap");
    std::fs::write(&p, b"hello world, definitely not an mcap file at all").expect("write");
    assert!(LogReader::open(&p).is_err());
}

/// `read_scene` reads every topic in one pass and still refuses a log with two maps or with no
/// scene info, naming the file and the topic.
#[test]
fn a_log_with_two_maps_or_no_scene_info_is_refused_by_name() {
    let scene = womd_scene();
    let dir = tempfile::tempdir().expect("ok");
    let two_maps = dir.path().join("two_maps.mcap");
    let mut w = LogWriter::create(&two_maps).expect("ok");
    w.write_scene_info(&scene).expect("ok");
    w.write_map(0.0, &scene.map).expect("ok");
    w.write_map(0.0, &scene.map).expect("ok");
    w.finish().expect("ok");
    let e = log::read_scene(&two_maps).expect_err("refused").to_string();
    assert!(e.contains("two_maps.mcap") && e.contains(TOPIC_MAP) && e.contains("2 messages, expected exactly 1"), "{e}");

    let no_info = dir.path().join("no_info.mcap");
    let mut w = LogWriter::create(&no_info).expect("ok");
    w.write_map(0.0, &scene.map).expect("ok");
    w.finish().expect("ok");
    let e = log::read_scene(&no_info).expect_err("refused").to_string();
    assert!(e.contains("no_info.mcap") && e.contains(TOPIC_SCENE_INFO) && e.contains("0 messages"), "{e}");
}
