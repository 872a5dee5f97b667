//! End-to-end tests of `cargo xtask predict`: an imported real WOMD log, an imported AV2 scenario and a
//! simulated log replayed frame by frame through the onboard forecaster; the written log's
//! predictions equal the offline predictions of the same model at the same times, and the Python
//! `mcap` reader decodes it.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use actorcast_logs::{LogReader, read_scene};
use actorcast_scene::{Predictor, SampleConfig, SigmaCalibration, extract_samples};
use actorcast_zoo::burn::tensor::Device;
use actorcast_zoo::{ModelConfig, TrainedModel, save_calibration, save_model_dir};

fn xtask() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_actorcast-xtask"));
    c.env("ACTORCAST_NO_PROGRESS", "1");
    c
}

fn ok(mut c: Command) -> String {
    let run = c.output().unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout).into_owned();
    assert!(run.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&run.stderr));
    stdout
}

fn failure(mut c: Command) -> String {
    let run = c.output().unwrap();
    assert!(!run.status.success(), "{}", String::from_utf8_lossy(&run.stdout));
    String::from_utf8_lossy(&run.stderr).into_owned()
}

/// One real WOMD scenario imported as a log.
fn womd_log(dir: &Path) -> PathBuf {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/womd/val15/48b0814dee9301a0.tfrecord");
    let out = dir.join("logs");
    let mut c = xtask();
    c.args(["import", "--format", "womd", "--out"]).arg(&out).arg(src);
    ok(c);
    out.join("48b0814dee9301a0.mcap")
}

/// A narrow Eq. 5 network with random weights and K = 5 (the history the forecaster must keep),
/// saved with a calibration so the forecasts' σ are the calibrated ones.
fn model_dir(dir: &Path) -> (PathBuf, TrainedModel) {
    let cfg = ModelConfig { head_size: 32, ..ModelConfig::mobilenet_v2_nll(0.25, 32) };
    let path = dir.join("model");
    save_model_dir(&cfg.init(&Device::flex()), &path).unwrap();
    let scales: Vec<f64> = (0..cfg.horizon).map(|h| 0.8 + 0.05 * h as f64).collect();
    save_calibration(&path, &SigmaCalibration::from_scales(&scales).unwrap()).unwrap();
    (path.clone(), TrainedModel::load(&path).unwrap())
}

#[test]
fn predict_replays_a_real_log_as_the_offline_pipeline_predicts_it() {
    let tmp = tempfile::tempdir().unwrap();
    let log = womd_log(tmp.path());
    let (dir, model) = model_dir(tmp.path());
    let out = tmp.path().join("out");
    let mut c = xtask();
    c.arg("predict").arg(&log).arg("--model").arg(&dir).arg("--out").arg(&out);
    let stdout = ok(c);
    assert!(stdout.contains("latency p50") && stdout.contains("p99") && stdout.contains("against the log's future"), "{stdout}");
    let written = out.join("48b0814dee9301a0.mcap");
    let summary: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("predict.json")).unwrap()).unwrap();
    assert_eq!(summary["history"], 5);
    assert!(summary["latency"]["p50_ms"].as_f64().unwrap() > 0.0);
    assert!(summary["logs"][0]["errors"]["ade_m"].as_f64().unwrap().is_finite());

    // The written log's predictions are the offline ones of the same model at the same (actor, step).
    let scene = read_scene(&log).unwrap();
    let samples = extract_samples(&scene, &SampleConfig { keep_static: true, ..SampleConfig::default() }).unwrap();
    let offline = model.predict_samples(&scene, &samples).unwrap();
    let by_key: HashMap<(u64, usize), usize> = samples.iter().enumerate().map(|(i, s)| ((s.actor, s.step), i)).collect();
    let logged = LogReader::open(&written).unwrap().predictions(None).unwrap();
    assert_eq!(summary["logs"][0]["forecasts"].as_u64().unwrap() as usize, logged.len());
    let mut compared = 0;
    for p in &logged {
        assert_eq!(p.model, model.name());
        let Some(&i) = by_key.get(&(p.actor, p.step)) else { continue };
        let s = &samples[i];
        for (w, q) in p.points_world.iter().zip(&offline[i].points) {
            assert!(w.distance(s.frame.to_world(*q)) < 1e-4, "actor {} step {}", p.actor, p.step);
        }
        let (a, b) = (p.sigma.as_ref().unwrap(), offline[i].sigma.as_ref().unwrap());
        assert!(a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-4));
        compared += 1;
    }
    assert!(compared >= 20, "{compared} of {} logged predictions have an offline sample", logged.len());

    // An independent reader decodes it: every message, and one predicted point to the last digit.
    let python = std::env::var("ACTORCAST_PYTHON").unwrap_or_else(|_| "python3".into());
    let probe = Command::new(&python).args(["-c", "import mcap, mcap_protobuf"]).output();
    if !matches!(&probe, Ok(o) if o.status.success()) {
        assert!(std::env::var_os("CI").is_none(), "CI is set but {python} cannot import mcap / mcap_protobuf");
        eprintln!("SKIPPED the Python check: pip install mcap mcap-protobuf-support");
        return;
    }
    let p = &logged[logged.len() / 2];
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../crates/logs/tests/python/check_log.py");
    let run = Command::new(&python)
        .arg(script)
        .arg(&written)
        .arg(format!("predictions={}", logged.len()))
        .arg(format!("count:/tracks={}", scene.grid.len))
        .arg(format!("point:{}:{}:29:x={:?}", p.step, p.actor, p.points_world[29].x))
        .arg(format!("point:{}:{}:29:sigma={:?}", p.step, p.actor, p.sigma.as_ref().unwrap()[29]))
        .output()
        .unwrap();
    assert!(run.status.success(), "{}{}", String::from_utf8_lossy(&run.stdout), String::from_utf8_lossy(&run.stderr));
}

#[test]
fn predict_with_online_sigma_adapts_sigma_to_the_log_and_keeps_the_positions() {
    // The random-weight model's σ is far from its errors on this real log, in level and in its
    // profile over the horizon; the scene-adaptive σ learns the log's error scale from the forecasts
    // already scored, frame by frame.
    let tmp = tempfile::tempdir().unwrap();
    let log = womd_log(tmp.path());
    let (dir, _) = model_dir(tmp.path());
    let run = |online: Option<&str>| -> (serde_json::Value, Vec<actorcast_logs::PredictionSet>) {
        let out = tmp.path().join(online.unwrap_or("plain"));
        let mut c = xtask();
        c.arg("predict").arg(&log).arg("--model").arg(&dir).arg("--out").arg(&out);
        match online {
            Some("default") => {
                c.arg("--online-sigma");
            }
            Some(pooling) => {
                c.args(["--online-sigma", "--online-pooling", pooling]);
            }
            None => {}
        }
        let stdout = ok(c);
        assert!(stdout.contains("σ calibration error"), "{stdout}");
        let summary = serde_json::from_slice(&std::fs::read(out.join("predict.json")).unwrap()).unwrap();
        (summary, LogReader::open(&out.join("48b0814dee9301a0.mcap")).unwrap().predictions(None).unwrap())
    };
    let (plain, a) = run(None);
    let (per_step, b) = run(Some("per-step"));
    let (partial, c) = run(Some("default"));
    let (_, d) = run(Some("scene"));
    assert!(plain["online_sigma"].is_null());
    assert_eq!(per_step["online_sigma"]["pooling"], "per_step");
    assert_eq!(partial["online_sigma"]["pooling"], "partial", "the default");
    // Each step's own factor fixes a wrong profile too.
    let ce = |v: &serde_json::Value| v["logs"][0]["errors"]["calibration_error"].as_f64().unwrap();
    assert!(ce(&per_step) < 0.8 * ce(&plain), "per step {} vs plain {}", ce(&per_step), ce(&plain));
    assert_eq!((a.len(), b.len(), c.len()), (d.len(), d.len(), d.len()));
    let mut changed = 0;
    let mut early_3s = [0usize; 3];
    let first = a[0].step;
    for (((p, q), r), s) in a.iter().zip(&b).zip(&c).zip(&d) {
        for x in [q, r, s] {
            assert_eq!((p.actor, p.step, &p.points_world), (x.actor, x.step, &x.points_world), "positions are never changed");
        }
        changed += usize::from(p.sigma != q.sigma);
        // Within 3 s of the first forecast no 3 s error is known: only the scene's factor moves
        // the 3 s σ, alone or for the steps short of their own errors.
        if p.step < first + 30 {
            let at_3s = |x: &actorcast_logs::PredictionSet| x.sigma.as_ref().unwrap()[29];
            for (k, x) in [q, r, s].iter().enumerate() {
                early_3s[k] += usize::from(at_3s(p) != at_3s(x));
            }
        }
    }
    // The first frames have no scored forecast yet: their σ is the model's.
    assert_eq!((a[0].sigma == b[0].sigma, a[0].sigma == c[0].sigma), (true, true));
    assert!(changed > a.len() / 2, "{changed} of {} forecasts adapted", a.len());
    assert_eq!(early_3s[0], 0, "per step: no 3 s error is known in the first 3 s");
    assert!(early_3s[1] > 0 && early_3s[2] > 0, "{early_3s:?}");
    // The pooling needs the online σ.
    let mut c = xtask();
    c.arg("predict").arg(&log).arg("--model").arg(&dir).arg("--out").arg(tmp.path().join("x"));
    c.args(["--online-pooling", "scene"]);
    let out = c.output().unwrap();
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("--online-sigma"));
}

#[test]
fn predict_with_a_deployment_carries_sigma_from_log_to_log_and_run_to_run() {
    // Two real logs through the random-weight model, whose σ is far off there. With `--deployment`,
    // the first log's σ is the model's (no scene has ended yet); the second's is the model's times
    // the per-step factors the first log's errors gave, whether both logs are replayed in one run or
    // the second in a later run from the saved state.
    let tmp = tempfile::tempdir().unwrap();
    let log1 = womd_log(tmp.path());
    let logs = log1.parent().unwrap().to_path_buf();
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/womd/val15/641ead285b0c7516.tfrecord");
    let mut c = xtask();
    c.args(["import", "--format", "womd", "--out"]).arg(&logs).arg(src);
    ok(c);
    let log2 = logs.join("641ead285b0c7516.mcap");
    let (dir, _) = model_dir(tmp.path());
    let run = |name: &str, inputs: &[&Path], deployment: Option<&Path>| -> (String, serde_json::Value) {
        let out = tmp.path().join(name);
        let mut c = xtask();
        c.arg("predict").args(inputs).arg("--model").arg(&dir).arg("--out").arg(&out);
        if let Some(d) = deployment {
            c.arg("--deployment").arg(d);
        }
        let stdout = ok(c);
        (stdout, serde_json::from_slice(&std::fs::read(out.join("predict.json")).unwrap()).unwrap())
    };
    let sigmas = |name: &str, log: &Path| -> Vec<Vec<f64>> {
        let sets = LogReader::open(&tmp.path().join(name).join(log.file_name().unwrap())).unwrap().predictions(None).unwrap();
        sets.into_iter().map(|p| p.sigma.unwrap()).collect()
    };
    let (both, one) = (tmp.path().join("both.json"), tmp.path().join("one.json"));
    let (_, plain) = run("plain", &[&logs], None);
    assert!(plain["deployment"].is_null());
    // One run over the folder (both logs), and the first log alone, then the second from its state.
    let (stdout, carried) = run("both", &[&logs], Some(&both));
    assert!(stdout.contains("deployment: 2 scenes counted (0 before this run)"), "{stdout}");
    assert_eq!((carried["deployment"]["scenes_before"].as_u64(), carried["deployment"]["scenes_after"].as_u64()), (Some(0), Some(2)));
    run("first", &[&log1], Some(&one));
    let state: actorcast_scene::DeploymentSigma = serde_json::from_slice(&std::fs::read(&one).unwrap()).unwrap();
    assert_eq!(state.scenes(), 1);
    let (_, later) = run("later", &[&log2], Some(&one));
    assert_eq!(later["deployment"]["scenes_before"].as_u64(), Some(1));
    assert_eq!(sigmas("both", &log1), sigmas("plain", &log1), "no scene has ended before the first log");
    let (with, without) = (sigmas("both", &log2), sigmas("plain", &log2));
    assert_eq!(with, sigmas("later", &log2), "the saved state carries to the next run as within one");
    let mut moved = 0;
    for (w, p) in with.iter().zip(&without) {
        for (h, (a, b)) in w.iter().zip(p).enumerate() {
            assert!((a - b * state.factor(h)).abs() <= 1e-6 * b, "step {h}: {a} against {b} × {}", state.factor(h));
            moved += usize::from(state.factor(h) != 1.0);
        }
    }
    assert!(moved > 0 && !with.is_empty());
    // The second log's σ calibration error falls with the first log's factors.
    let ce = |v: &serde_json::Value| v["logs"][1]["errors"]["calibration_error"].as_f64().unwrap();
    assert!(ce(&carried) < ce(&plain), "{} with, {} without", ce(&carried), ce(&plain));

    // A file that is not a deployment's state, and one for a shorter horizon, are refused by name.
    let bad = tmp.path().join("bad.json");
    std::fs::write(&bad, "{}").unwrap();
    let mut c = xtask();
    c.arg("predict").arg(&log1).arg("--model").arg(&dir).arg("--out").arg(tmp.path().join("bad")).arg("--deployment").arg(&bad);
    let err = failure(c);
    assert!(err.contains("--deployment") && err.contains("bad.json") && err.contains("not a deployment state"), "{err}");
    let short = tmp.path().join("short.json");
    let state = actorcast_scene::DeploymentSigma::new(2, actorcast_scene::DeploymentSigmaConfig::default()).unwrap();
    std::fs::write(&short, serde_json::to_vec(&state).unwrap()).unwrap();
    let mut c = xtask();
    c.arg("predict").arg(&log1).arg("--model").arg(&dir).arg("--out").arg(tmp.path().join("short")).arg("--deployment").arg(&short);
    let err = failure(c);
    assert!(err.contains("deployment of H = 2 steps"), "{err}");
}

#[test]
fn predict_on_the_wgpu_device_equals_the_offline_predictions_there() {
    // `--device wgpu`: the model on the shared wgpu device (lavapipe in CI), its rasters rendered on
    // the device straight into the input tensor, online as offline.
    let tmp = tempfile::tempdir().unwrap();
    let (dir, _) = model_dir(tmp.path());
    let model = match TrainedModel::load_with(&dir, actorcast_zoo::DeviceKind::Wgpu) {
        Ok(m) => m,
        Err(e) if std::env::var_os("CI").is_none() => {
            eprintln!("skipping: no wgpu adapter ({e}); install mesa-vulkan-drivers for lavapipe");
            return;
        }
        Err(e) => panic!("CI is set but the wgpu device is unusable: {e}"),
    };
    assert!(model.rasterizes_on_device());
    let log = womd_log(tmp.path());
    let out = tmp.path().join("out");
    let mut c = xtask();
    c.arg("predict").arg(&log).arg("--model").arg(&dir).args(["--device", "wgpu", "--out"]).arg(&out);
    let stdout = ok(c);
    assert!(stdout.contains("latency p50"), "{stdout}");
    let scene = read_scene(&log).unwrap();
    let samples = extract_samples(&scene, &SampleConfig { keep_static: true, ..SampleConfig::default() }).unwrap();
    let offline = model.predict_samples(&scene, &samples).unwrap();
    let by_key: HashMap<(u64, usize), usize> = samples.iter().enumerate().map(|(i, s)| ((s.actor, s.step), i)).collect();
    let logged = LogReader::open(&out.join("48b0814dee9301a0.mcap")).unwrap().predictions(None).unwrap();
    let mut compared = 0;
    for p in &logged {
        let Some(&i) = by_key.get(&(p.actor, p.step)) else { continue };
        for (w, q) in p.points_world.iter().zip(&offline[i].points) {
            assert!(w.distance(samples[i].frame.to_world(*q)) < 1e-4, "actor {} step {}", p.actor, p.step);
        }
        compared += 1;
    }
    assert!(compared >= 20, "{compared} of {} logged predictions have an offline sample", logged.len());
    // A device the build does not have is a named error.
    let mut c = xtask();
    c.arg("predict").arg(&log).arg("--model").arg(&dir).args(["--device", "tpu", "--out"]).arg(tmp.path().join("o2"));
    assert!(failure(c).contains("unknown device `tpu`"));
}

#[test]
fn predict_runs_a_baseline_on_a_simulated_log_and_names_bad_inputs() {
    let tmp = tempfile::tempdir().unwrap();
    let sim = tmp.path().join("sim");
    let mut c = xtask();
    c.args(["simulate", "--scenes", "1", "--seconds", "6", "--seed", "3", "--out"]).arg(&sim);
    ok(c);
    let log = std::fs::read_dir(&sim).unwrap().map(|e| e.unwrap().path()).find(|p| p.extension().is_some_and(|e| e == "mcap")).unwrap();
    let out = tmp.path().join("out");
    let mut c = xtask();
    c.arg("predict").arg(&log).args(["--baseline", "lane-assoc", "--out"]).arg(&out);
    let stdout = ok(c);
    assert!(stdout.contains("Lane-assoc") && stdout.contains("latency p50"), "{stdout}");
    let logged_lane = LogReader::open(&out.join(log.file_name().unwrap())).unwrap().predictions(None).unwrap();
    assert!(!logged_lane.is_empty() && logged_lane.iter().all(|p| p.points_world.len() == 30 && p.sigma.is_none()));

    // An imported Argoverse 2 scenario, with the UKF.
    let av2 = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/av2/0a1e6f0a-1817-4a98-b02e-db8c9327d151");
    let av2_logs = tmp.path().join("av2");
    let mut c = xtask();
    c.args(["import", "--format", "av2", "--out"]).arg(&av2_logs).arg(&av2);
    ok(c);
    let av2_log =
        std::fs::read_dir(&av2_logs).unwrap().map(|e| e.unwrap().path()).find(|p| p.extension().is_some_and(|e| e == "mcap")).unwrap();
    let mut c = xtask();
    c.arg("predict").arg(&av2_log).args(["--baseline", "ukf", "--out"]).arg(tmp.path().join("av2-out"));
    let stdout = ok(c);
    assert!(stdout.contains("UKF") && stdout.contains("against the log's future"), "{stdout}");
    let logged = LogReader::open(&tmp.path().join("av2-out").join(av2_log.file_name().unwrap())).unwrap().predictions(None).unwrap();
    assert!(logged.len() > 100, "{} AV2 forecasts", logged.len());

    // A folder replays every log in it, as the log named alone does; its WOMD files are refused
    // with the import to run first, and two logs with one name (one output) by name.
    let out_dir = tmp.path().join("out-dir");
    let mut c = xtask();
    c.arg("predict").arg(&sim).args(["--baseline", "lane-assoc", "--out"]).arg(&out_dir);
    let stdout = ok(c);
    assert!(stdout.contains("wrote 1 logs"), "{stdout}");
    assert_eq!(LogReader::open(&out_dir.join(log.file_name().unwrap())).unwrap().predictions(None).unwrap(), logged_lane);
    let womd = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/womd/val15");
    let mut c = xtask();
    c.arg("predict").arg(&womd).args(["--baseline", "ukf", "--out"]).arg(tmp.path().join("womd-out"));
    let err = failure(c);
    assert!(
        err.contains("val15: womd input") && err.contains("cargo xtask import --out DIR") && err.contains(".tfrecord among them"),
        "{err}"
    );
    let shard = std::fs::read_dir(&womd).unwrap().map(|e| e.unwrap().path()).find(|p| p.to_string_lossy().ends_with(".tfrecord")).unwrap();
    let mut c = xtask();
    c.arg("predict").arg(&shard).args(["--baseline", "ukf", "--out"]).arg(tmp.path().join("womd-out"));
    let err = failure(c);
    assert!(err.contains(".tfrecord: womd input; predict replays actorcast logs"), "{err}");
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    for d in [&a, &b] {
        std::fs::create_dir_all(d).unwrap();
        std::fs::copy(&log, d.join("x.mcap")).unwrap();
    }
    let mut c = xtask();
    c.arg("predict").arg(&a).arg(&b).args(["--baseline", "ukf", "--out"]).arg(tmp.path().join("ab-out"));
    let err = failure(c);
    assert!(err.contains("one file name") && err.contains("a/x.mcap") && err.contains("b/x.mcap"), "{err}");
    let mut c = xtask();
    c.arg("predict").arg(&a).arg(a.join("x.mcap")).args(["--baseline", "ukf", "--out"]).arg(tmp.path().join("aa-out"));
    assert!(ok(c).contains("wrote 1 logs"));

    // A missing log, a missing model directory, no predictor, and an output over the input.
    let mut c = xtask();
    c.arg("predict").arg(tmp.path().join("nope.mcap")).args(["--baseline", "ukf", "--out"]).arg(&out);
    assert!(failure(c).contains("nope.mcap"));
    let mut c = xtask();
    c.arg("predict").arg(&log).arg("--model").arg(tmp.path().join("no-model")).arg("--out").arg(&out);
    assert!(failure(c).contains("no-model"));
    let mut c = xtask();
    c.arg("predict").arg(&log).arg("--out").arg(&out);
    assert!(failure(c).contains("--model"));
    let mut c = xtask();
    c.arg("predict").arg(&log).args(["--baseline", "ukf", "--out"]).arg(&sim);
    assert!(failure(c).contains("overwrite"));
}
