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
    // The along/cross-track σ row (beyond the paper): per-direction calibration raw and recalibrated,
    // in metrics.json and in its report section.
    let ac = methods.iter().find(|m| m["name"].as_str().unwrap().contains("along/cross σ")).expect("an along/cross σ row");
    for key in ["along_cross", "along_cross_raw"] {
        assert_eq!(ac[key]["sigma_source"], "predicted", "{key}");
        for dir in ["along", "cross"] {
            let s = &ac[key][dir]["mean_over_horizon"];
            let (ce, nll) = (s["calibration_error"].as_f64().unwrap(), s["nll"].as_f64().unwrap());
            assert!(ce.is_finite() && (0.0..=1.0).contains(&ce) && nll.is_finite(), "{key}.{dir}: {s}");
            eprintln!("smoke {key}.{dir}: calibration error {ce:.3}, NLL {nll:.3}");
        }
    }
    assert!(ac["calibration"]["mean_over_horizon"]["calibration_error"].as_f64().is_some());
    assert!(report.contains("## Along/cross-track σ (beyond the paper)") && report.contains("along/cross NLL"), "{report}");
    assert!(report.contains("reliability_along_cross.png"));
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
    let fit = |model: &str| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(out.join("models").join(model).join("calibration_fit.json")).unwrap()).unwrap()
    };
    let v = fit("mnv2-lstm-eq5");
    assert_eq!((v["fit"].as_str(), v["folds"].as_array().unwrap().len()), (Some("validation"), 1), "{v:#}");
    assert!(v["held_out_calibration_error"].is_null(), "one fold has no held-out estimate: {v:#}");
    assert!(!out.join("models/folds").exists(), "simulated runs fit on the validation split alone");

    // `--calibration cross-fit` on the same run folder: the models are kept, each fold's Eq. 5 chains
    // are trained, the maps refitted on four folds, and the report redone.
    let cross =
        xtask().args(["pipeline", "--preset", "smoke", "--seed", "3", "--calibration", "cross-fit", "--out"]).arg(&out).output().unwrap();
    let log = String::from_utf8_lossy(&cross.stderr);
    assert!(cross.status.success(), "{log}");
    for step in ["[data] up to date", "[train-mnv2-lstm-eq2] up to date", "[fold3-train-mnv2-lstm-eq5-ac] running", "[report] running"] {
        assert!(log.contains(step), "{step}\n{log}");
    }
    let split: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("data/split.json")).unwrap()).unwrap();
    let n = |k: &str| split[k].as_array().unwrap().len() as u64;
    for model in ["mnv2-lstm-eq5", "mnv2-lstm-eq5-ac"] {
        let v = fit(model);
        assert_eq!(v["fit"], "cross_fit", "{v:#}");
        let folds = v["folds"].as_array().unwrap();
        assert_eq!(folds.len(), 4, "{v:#}");
        assert_eq!(folds.iter().map(|f| f["scenes"].as_u64().unwrap()).sum::<u64>(), n("train") + n("val"), "{v:#}");
        assert_eq!(folds[0]["model"], format!("models/{model}/model"));
        assert_eq!(folds[3]["model"], format!("models/folds/fold3/{model}/model"));
        let held = v["held_out_calibration_error"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&held), "{v:#}");
        // The family fitted is the candidate with the lowest held-out error among those with (or
        // without) covariates, and covariates only where they pass the NLL rule.
        let cands = v["candidates"].as_array().unwrap();
        assert_eq!(cands.len(), 8, "{v:#}");
        let ce = |c: &serde_json::Value| c["held_out_calibration_error"].as_f64().unwrap();
        let nll = |c: &serde_json::Value| c["held_out_nll"].as_f64().unwrap();
        let best_of = |cov: bool| cands.iter().filter(|c| c["covariates"] == cov).min_by(|a, b| ce(a).total_cmp(&ce(b))).unwrap();
        let (plain, with) = (best_of(false), best_of(true));
        let covariates = v["covariates"].as_bool().unwrap();
        let takes = nll(with) <= nll(plain) - actorcast_experiment::COVARIATE_MIN_NLL_GAIN
            && ce(with) <= ce(plain) + actorcast_experiment::COVARIATE_MAX_CE_LOSS;
        assert_eq!(covariates, takes, "{v:#}");
        let best = if covariates { with } else { plain };
        assert_eq!(best["method"], v["method"], "{v:#}");
        assert!((ce(best) - held).abs() < 1e-9, "{v:#}");
        assert!((nll(best) - v["held_out_nll"].as_f64().unwrap()).abs() < 1e-9, "{v:#}");
        assert!(out.join(format!("models/folds/fold1/{model}/model/weights.bpk")).is_file());
    }
    // Fold models only predict; they are never calibrated themselves.
    assert!(!out.join("models/folds/fold1/mnv2-lstm-eq5/model/calibration.json").exists());
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        report.contains("*cross-fitted* over the training and validation scenes")
            && report.contains("| cross-fit |")
            && report.contains("| 4 |"),
        "{report}"
    );
}

#[test]
fn killed_training_resumes_without_redoing_finished_steps() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    // With a weight average and a training seed of its own: the average is checkpointed and resumed too.
    let args = |c: &mut Command| {
        c.args([
            "pipeline",
            "--preset",
            "smoke",
            "--seed",
            "5",
            "--train-seed",
            "11",
            "--weight-average",
            "0.9",
            "--rotation",
            "5",
            "--iterations",
            "400",
            "--out",
        ])
        .arg(&out);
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
    let latest: serde_json::Value = serde_json::from_slice(&std::fs::read(ckpts.join("latest.json")).unwrap()).unwrap();
    assert!(ckpts.join(latest["dir"].as_str().unwrap()).join("average.bpk").is_file(), "the checkpoint holds the weight average");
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
    // Every network trained with the training seed and the average; the split kept `--seed`'s.
    let preset: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("preset.json")).unwrap()).unwrap();
    for m in preset["models"].as_array().unwrap() {
        let t = &m["train"];
        assert_eq!(
            (t["seed"].as_u64(), t["weight_average"].as_f64(), t["rotation_deg"].as_f64()),
            (Some(11), Some(0.9), Some(5.0)),
            "{m:#}"
        );
    }
    let split = std::fs::read(out.join("data/split.json")).unwrap();
    let plain = dir.path().join("plain");
    let o = xtask().args(["pipeline", "--preset", "smoke", "--seed", "5", "--iterations", "1", "--out"]).arg(&plain).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(std::fs::read(plain.join("data/split.json")).unwrap(), split, "--train-seed moved the split");

    // A decay outside [0, 1) is refused by name before any work.
    let bad = dir.path().join("bad");
    let o = xtask().args(["pipeline", "--preset", "smoke", "--weight-average", "1.5", "--out"]).arg(&bad).output().unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("weight average 1.5"), "{e}");
    assert!(!bad.join("steps").exists(), "a refused run did no work");
    // So is a rotation beyond 45°.
    let o = xtask().args(["pipeline", "--preset", "smoke", "--rotation", "50", "--out"]).arg(&bad).output().unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("rotation augmentation 50°") && e.contains("rotation_deg"), "{e}");
    assert!(!bad.join("steps").exists(), "a refused run did no work");
    // And a state noise above 1 m, or one for a run whose networks read no past positions (the
    // simulated presets').
    let o = xtask().args(["pipeline", "--preset", "smoke", "--state-noise", "2", "--out"]).arg(&bad).output().unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("state noise 2 m") && e.contains("state_noise_m"), "{e}");
    let o = xtask().args(["pipeline", "--preset", "smoke", "--state-noise", "0.1", "--out"]).arg(&bad).output().unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("reads past positions") && e.contains("--data"), "{e}");
    assert!(!bad.join("steps").exists(), "a refused run did no work");
}

/// `--preset large` is the quick preset's chain on a streamed world (here cut to 10 scenes and 4
/// iterations, and streamed from 4 scenes on, as its 2,000 would be).
#[test]
fn large_preset_trains_the_quick_networks_on_a_streamed_world() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let o = xtask()
        .args(["pipeline", "--preset", "large", "--seed", "2", "--scenes", "10", "--iterations", "4", "--resident-scenes", "4", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let log = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{log}");
    assert!(log.contains("more than 4 scenes, so every part streams from its logs"), "{log}");
    let preset: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("preset.json")).unwrap()).unwrap();
    assert_eq!((preset["name"].as_str(), preset["sim"]["scenes"].as_u64()), (Some("Large"), Some(10)), "{preset:#}");
    let models: Vec<(&str, u64)> = preset["models"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| (m["key"].as_str().unwrap(), m["model"]["raster"]["size"].as_u64().unwrap()))
        .collect();
    assert_eq!(models, [("mnv2-lstm-eq2", 64), ("mnv2-lstm-eq5", 64), ("mnv2-lstm-eq5-ac", 64)], "the quick preset's networks");
    assert!(std::fs::read_to_string(out.join("report.md")).unwrap().contains("## Table 1"));
}

/// `../shared/data` beside the checkout (the real-data fixtures, see its README).
fn shared_data() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data")
}

#[test]
fn smoke_pipeline_runs_on_real_logs_of_every_format_and_keeps_the_good_ones() {
    let data = shared_data();
    let dir = tempfile::tempdir().unwrap();
    // An MCAP input: one WOMD scenario imported by `cargo xtask import`.
    let mcap_dir = dir.path().join("mcap");
    let import = xtask()
        .args(["import", "--format", "womd", "--out"])
        .arg(&mcap_dir)
        .arg(data.join("womd/motion_data_one_scenario.tfrecord"))
        .output()
        .unwrap();
    assert!(import.status.success(), "{}", String::from_utf8_lossy(&import.stderr));
    // Bad inputs beside the good ones: a truncated shard and a shard with a bit flip in a payload.
    let bad_dir = dir.path().join("bad");
    std::fs::create_dir_all(&bad_dir).unwrap();
    let shard = std::fs::read(data.join("womd/womd_scenario_input.tfrecord")).unwrap();
    std::fs::write(bad_dir.join("truncated.tfrecord"), &shard[..shard.len() / 2]).unwrap();
    let mut flipped = shard.clone();
    flipped[shard.len() / 3] ^= 0x10;
    std::fs::write(bad_dir.join("flipped.tfrecord"), &flipped).unwrap();

    let out = dir.path().join("run");
    let pipeline = || {
        xtask()
            .args([
                "pipeline",
                "--preset",
                "smoke",
                "--seed",
                "1",
                "--scenes",
                "8",
                "--resident-scenes",
                "4",
                "--state-noise",
                "0.1",
                "--out",
            ])
            .arg(&out)
            .arg("--data")
            .arg(data.join("womd/val15"))
            .arg(data.join("av2"))
            .arg(&mcap_dir)
            .arg(&bad_dir)
            .output()
            .unwrap()
    };
    let run = pipeline();
    let log = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "pipeline --data failed:\n{log}");
    assert!(!log.contains("panicked"), "{log}");
    assert!(log.contains("truncated.tfrecord") && log.contains("flipped.tfrecord"), "bad shards must be named:\n{log}");
    // The simulated pretraining scenes (`--scenes`, the smoke preset's 6 otherwise) are generated
    // as training reads them, never written.
    assert!(log.contains("from 8 simulated scenes, generated as training reads them, through 64 open scenes, at most"), "{log}");
    assert!(!out.join("data/sim").exists(), "no simulated log is written");
    // The sim-to-real model's directory still names every simulated scene it was pretrained on.
    let prov: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("models/s2r-mnv2-lstm-eq5/model/provenance.json")).unwrap()).unwrap();
    let pretrained = prov["seen"].as_object().unwrap().values().filter(|v| *v == "pretrain").count();
    assert_eq!(pretrained, 8, "{:#}", prov["seen"]);
    // A run of more than `--resident-scenes` scenes reads every part from its logs when needed
    // (the cross-fit folds too).
    let samples = log.lines().find(|l| l.starts_with("[samples] train")).unwrap_or_else(|| panic!("{log}"));
    assert!(samples.ends_with("more than 4 scenes, so every part streams from its logs"), "{samples}");

    // 15 val15 scenes + 1 AV2 + 1 MCAP; the bad shards give nothing (their one scenario is damaged).
    let summary: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("data/import.json")).unwrap()).unwrap();
    let names = summary["names"].as_array().unwrap();
    assert_eq!(names.len(), 17, "{summary:#}");
    let formats: Vec<&str> = summary["sources"].as_array().unwrap().iter().map(|s| s["format"].as_str().unwrap()).collect();
    for f in ["Womd", "Av2", "Mcap"] {
        assert!(formats.contains(&f), "{formats:?}");
    }
    let bad: Vec<&serde_json::Value> =
        summary["sources"].as_array().unwrap().iter().filter(|s| !s["errors"].as_array().unwrap().is_empty()).collect();
    assert_eq!(bad.len(), 2, "{summary:#}");
    let split: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("data/split.json")).unwrap()).unwrap();
    assert_eq!(
        split["train"].as_array().unwrap().len() + split["val"].as_array().unwrap().len() + split["test"].as_array().unwrap().len(),
        17
    );
    assert!(split.get("pretrain").is_none(), "{split:#}");

    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    for section in [
        "## Table 1",
        "## Reliability",
        "## Calibration of σ̂: raw and recalibrated",
        "## Waymo Open Motion metrics",
        "## Lane follower",
        "### Validation at each checkpoint",
        "## Run facts",
    ] {
        assert!(report.contains(section), "report.md lacks {section}");
    }
    assert!(report.contains("every moving vehicle"), "val15's scenes name no tracks_to_predict:\n{report}");
    for model in ["mnv2-lstm-eq5", "s2r-mnv2-lstm-eq5"] {
        let cal = out.join("models").join(model).join("model/calibration.json");
        assert!(cal.is_file(), "{} missing", cal.display());
        // Real runs cross-fit the map over the training and validation scenes by default.
        let fit: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("models").join(model).join("calibration_fit.json")).unwrap()).unwrap();
        assert_eq!((fit["fit"].as_str(), fit["folds"].as_array().unwrap().len()), (Some("cross_fit"), 4), "{fit:#}");
    }
    // The sim-to-real chain's fold models start from the one shared simulated pretraining.
    assert!(log.contains("[fold1-train-s2r-mnv2-lstm-eq2] running") && !log.contains("fold1-train-sim-"), "{log}");
    assert!(report.contains("*cross-fitted*"), "{report}");
    let diag: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("lane_assoc_diagnostics.json")).unwrap()).unwrap();
    assert!(diag["samples"].as_u64().unwrap() > 0);
    let metrics: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("metrics.json")).unwrap()).unwrap();
    for m in metrics["methods"].as_array().unwrap() {
        let ade = m["womd"]["steps"][0]["min_ade"]["mean"].as_f64().unwrap_or(f64::NAN);
        assert!(ade.is_finite() && ade >= 0.0, "{}: WOMD minADE {ade}", m["name"]);
        if m["name"].as_str().unwrap().contains("Eq. 5") {
            assert!(m["calibration"]["mean_over_horizon"]["calibration_error"].as_f64().is_some(), "{}", m["name"]);
            assert!(m["calibration_raw"]["mean_over_horizon"]["calibration_error"].as_f64().is_some(), "{}", m["name"]);
            // How the map was fitted, as in the model's calibration_fit.json.
            let map = &m["calibration_map"];
            assert_eq!(map["fit"], "cross_fit", "{}: {map:#}", m["name"]);
            assert!(map["covariates"].is_boolean() && map["held_out_nll"].as_f64().is_some(), "{}: {map:#}", m["name"]);
            // The floor: the best map fitted on these test errors themselves.
            let floor = &m["calibration_floor"];
            let ce = floor["calibration_error"].as_f64().unwrap_or(f64::NAN);
            assert!((0.0..1.0).contains(&ce) && floor["covariates"].is_boolean() && floor["samples"].as_u64() > Some(0), "{floor:#}");
        }
    }
    let methods: Vec<&str> = metrics["methods"].as_array().unwrap().iter().map(|m| m["name"].as_str().unwrap()).collect();
    for want in ["UKF", "Linear", "Lane-assoc", "Lane-assoc (oracle)"] {
        assert!(methods.contains(&want), "{methods:?}");
    }
    assert!(methods.iter().any(|n| n.contains("Eq. 5") && n.contains("sim → real")), "{methods:?}");
    assert!(methods.iter().any(|n| n.contains("Eq. 5") && !n.contains("sim")), "{methods:?}");

    // `--state-noise` reached every network that reads past positions (here all of them).
    let preset: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("preset.json")).unwrap()).unwrap();
    for m in preset["models"].as_array().unwrap() {
        let reads_past = m["model"]["state_history"].as_u64().unwrap_or(0) > 0;
        assert_eq!(m["train"]["state_noise_m"].as_f64(), reads_past.then_some(0.1), "{m:#}");
        assert!(reads_past, "the real-data chains read past positions: {m:#}");
    }

    // The rerun finds the import up to date.
    let again = pipeline();
    assert!(again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("[data] up to date"));
}

#[test]
fn pipeline_data_names_an_input_it_cannot_read() {
    let dir = tempfile::tempdir().unwrap();
    let notes = dir.path().join("notes.txt");
    std::fs::write(&notes, "not a log").unwrap();
    let out = dir.path().join("run");
    let run = xtask().args(["pipeline", "--preset", "smoke", "--out"]).arg(&out).arg("--data").arg(&notes).output().unwrap();
    assert!(!run.status.success());
    let log = String::from_utf8_lossy(&run.stderr);
    assert!(log.contains("notes.txt") && log.contains("--format"), "{log}");
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let run = xtask().args(["pipeline", "--preset", "smoke", "--out"]).arg(&out).arg("--data").arg(&empty).output().unwrap();
    assert!(!run.status.success());
    assert!(String::from_utf8_lossy(&run.stderr).contains("no WOMD"), "{}", String::from_utf8_lossy(&run.stderr));
}
