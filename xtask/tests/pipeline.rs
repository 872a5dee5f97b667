//! End-to-end tests of `cargo xtask pipeline --preset smoke`: the whole §4 experiment on a tiny
//! simulated city, and resuming after a kill during training.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn xtask() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_actorcast-xtask"));
    c.env("ACTORCAST_NO_PROGRESS", "1");
    c
}

fn assert_png(path: &Path) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    let reader = decoder.read_info().unwrap_or_else(|e| panic!("{} is not a valid PNG: {e}", path.display()));
    let info = reader.info();
    assert!(info.width > 0 && info.height > 0, "{}", path.display());
}

#[test]
fn smoke_preset_writes_a_complete_report() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let status = xtask().args(["pipeline", "--preset", "smoke", "--seed", "3", "--out"]).arg(&out).status().unwrap();
    assert!(status.success(), "pipeline failed: {status}");

    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    for section in ["## Table 1", "## Error vs horizon", "## Reliability", "## Case studies", "## Run facts"] {
        assert!(report.contains(section), "report.md lacks {section}");
    }
    let metrics: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("metrics.json")).unwrap()).unwrap();
    let methods = metrics["methods"].as_array().expect("methods array");
    let names: Vec<&str> = methods.iter().map(|m| m["name"].as_str().unwrap()).collect();
    for want in ["UKF", "Linear", "Lane-assoc", "Lane-assoc (oracle)"] {
        assert!(names.contains(&want), "metrics.json lacks {want}: {names:?}");
    }
    assert!(names.iter().any(|n| n.contains("MobileNet-v2") && n.contains("Eq. 5")), "{names:?}");
    for m in methods {
        for k in ["displacement", "along_track", "cross_track"] {
            let v = m[k]["mean"].as_f64().unwrap_or(f64::NAN);
            assert!(v.is_finite() && v >= 0.0, "{} {k} = {v}", m["name"]);
        }
        assert_eq!(m["per_horizon"].as_array().unwrap().len(), 30);
    }
    // Every image the report links exists and decodes.
    let mut images = 0;
    for part in report.split(['(', '"']) {
        if let Some(end) = part.find(".png") {
            let rel = &part[..end + 4];
            if !rel.contains(' ') && !rel.starts_with("http") {
                assert_png(&out.join(rel));
                images += 1;
            }
        }
    }
    assert!(images >= 5, "only {images} images linked");
    for f in ["plots/horizon_displacement.svg", "test_scene_predictions.mcap", "baselines/linear.json"] {
        assert!(std::fs::metadata(out.join(f)).map(|m| m.len() > 0).unwrap_or(false), "{f} missing or empty");
    }

    // A second run finds every step up to date.
    let again = xtask().args(["pipeline", "--preset", "smoke", "--seed", "3", "--out"]).arg(&out).output().unwrap();
    assert!(again.status.success());
    let log = String::from_utf8_lossy(&again.stderr);
    for step in ["[data] up to date", "[linear] up to date", "[report] up to date"] {
        assert!(log.contains(step), "rerun did not skip: {step}\n{log}");
    }
}

#[test]
fn killed_training_resumes_without_redoing_finished_steps() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let args = |c: &mut Command| {
        c.args(["pipeline", "--preset", "smoke", "--seed", "5", "--iterations", "400", "--out"]).arg(&out);
    };
    let mut cmd = xtask();
    args(&mut cmd);
    let mut child = cmd.stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
    let ckpts = out.join("models/mnv2-lstm-eq2/checkpoints");
    let t = Instant::now();
    loop {
        // `latest.json` is the checkpoint's commit point (a `.ckpt-….tmp` folder may be half written).
        if ckpts.join("latest.json").is_file() {
            break;
        }
        if let Some(status) = child.try_wait().unwrap() {
            panic!("pipeline ended ({status}) before writing a checkpoint");
        }
        assert!(t.elapsed() < Duration::from_secs(300), "no checkpoint after 300 s");
        std::thread::sleep(Duration::from_millis(100));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(out.join("steps/data.json").is_file(), "the finished data step must be recorded");
    assert!(!out.join("steps/train-mnv2-lstm-eq2.json").is_file(), "training was killed, so it is not finished");

    let mut cmd = xtask();
    args(&mut cmd);
    let rerun = cmd.output().unwrap();
    let log = String::from_utf8_lossy(&rerun.stderr);
    assert!(rerun.status.success(), "{log}");
    assert!(log.contains("[data] up to date"), "{log}");
    assert!(log.contains("[linear] up to date"), "{log}");
    assert!(log.contains("[train-mnv2-lstm-eq2] resumed from iteration"), "{log}");
    assert!(out.join("report.md").is_file());
}
