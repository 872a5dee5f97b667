//! Cross-check with an independent reader: the PyPI `mcap` + `mcap-protobuf-support` packages decode
//! every message of a log of the real WOMD scene using only the descriptors embedded in the file.
//!
//! Skips (with a message) when `python3` or the packages are missing, unless the `CI` environment
//! variable is set: then it fails. `ACTORCAST_PYTHON` overrides the interpreter.

use std::path::PathBuf;
use std::process::Command;

use actorcast_logs::{PredictionSet, log, womd};
use actorcast_scene::DVec2;

#[test]
fn python_mcap_reads_every_message() {
    let python = std::env::var("ACTORCAST_PYTHON").unwrap_or_else(|_| "python3".into());
    let probe = Command::new(&python).args(["-c", "import mcap, mcap_protobuf"]).output();
    let available = matches!(&probe, Ok(o) if o.status.success());
    if !available {
        let why = match &probe {
            Ok(o) => String::from_utf8_lossy(&o.stderr).into_owned(),
            Err(e) => e.to_string(),
        };
        assert!(std::env::var_os("CI").is_none(), "CI is set but {python} cannot import mcap / mcap_protobuf: {why}");
        eprintln!(
            "SKIPPED python_mcap_reads_every_message: {python} lacks `mcap` / `mcap-protobuf-support` ({why}); pip install mcap mcap-protobuf-support"
        );
        return;
    }
    let data = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data/womd/motion_data_one_scenario.tfrecord"));
    let scene = womd::read_tfrecord(&data).expect("import").remove(0);
    let preds: Vec<PredictionSet> = scene
        .meta
        .tracks_to_predict
        .iter()
        .map(|&actor| PredictionSet {
            model: "test".into(),
            step: 10,
            actor,
            points_world: (0..30).map(|h| DVec2::new(h as f64, 0.0)).collect(),
            sigma: Some(vec![0.5; 30]),
        })
        .collect();
    let dir = tempfile::tempdir().expect("tmp");
    let path = dir.path().join("womd.mcap");
    log::write_scene(&path, &scene, &preds).expect("write");
    let objects: usize = scene.tracks.iter().map(|t| t.len_present()).sum();
    let t0 = &scene.tracks[0];
    let st = t0.state_at(10).expect("state");
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/python/check_log.py");
    let out = Command::new(&python)
        .arg(script)
        .arg(&path)
        .args([
            "count:/scene_info=1".to_string(),
            "count:/map=1".into(),
            "count:/tracks=91".into(),
            "count:/scene=91".into(),
            "count:/scene/map=1".into(),
            "count:/predictions=1".into(),
            format!("predictions={}", preds.len()),
            format!("objects={objects}"),
            format!("scene_id={}", scene.id),
            "schema:/tracks=actorcast.v1.TrackedObjects".into(),
            "schema:/scene=foxglove.SceneUpdate".into(),
            "schema:/tf=foxglove.FrameTransform".into(),
            format!("object:10:{}:x={:.17e}", t0.id, st.position.x),
            format!("object:10:{}:y={:.17e}", t0.id, st.position.y),
            format!("object:10:{}:length={:.17e}", t0.id, st.length),
        ])
        .output()
        .expect("run python");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    eprintln!("{stdout}{stderr}");
    assert!(out.status.success(), "check_log.py failed:\n{stdout}\n{stderr}");
    assert!(stdout.contains("messages decoded"));
}
