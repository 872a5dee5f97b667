//! End-to-end tests of the cross-set protocol (`cargo xtask pipeline --data A --test-data B`, both
//! directions between `val15` and `val40`, which come from different releases and converters) and of
//! `cargo xtask evaluate`: a run's models scored on its own test logs give its report's figures, a
//! scene a model has seen is refused by name (or left out with `--skip-seen`), and bad model folders
//! are named.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn xtask() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_actorcast-xtask"));
    c.env("ACTORCAST_NO_PROGRESS", "1");
    c
}

fn womd() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/womd")
}

/// The first `n` scenario files of a `womd/` folder, by name.
fn scenarios(set: &str, n: usize) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(womd().join(set))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "tfrecord") && !p.to_string_lossy().contains("_max_"))
        .collect();
    files.sort();
    files.truncate(n);
    assert_eq!(files.len(), n, "{set} has fewer than {n} scenarios");
    files
}

fn ok(o: Output, what: &str) -> String {
    let log = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "{what} failed:\n{log}");
    assert!(!log.contains("panicked"), "{what}:\n{log}");
    log
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))).unwrap()
}

/// `pipeline --preset smoke --data fit --test-data test` (and `extra`) into `out`.
fn cross_set(out: &Path, fit: &[PathBuf], test: &[PathBuf], extra: &[&str]) {
    let mut c = xtask();
    c.args(["pipeline", "--preset", "smoke", "--seed", "1", "--out"]).arg(out).arg("--data").args(fit).arg("--test-data").args(test);
    ok(c.args(extra).output().unwrap(), "pipeline --test-data");
}

/// Row 0 (x at 0.1 s) of a fitted linear baseline's coefficients: `[bias, c_v, c_a, c_ω]` in raw units.
fn linear_row0(lin: &serde_json::Value) -> [f64; 4] {
    let f = |v: &serde_json::Value| v.as_f64().unwrap();
    let (w, mean, scale) = (&lin["weights"][0], &lin["feature_mean"], &lin["feature_scale"]);
    let c: Vec<f64> = (0..3).map(|i| f(&w[i]) / f(&scale[i])).collect();
    let b0 = f(&lin["bias"][0]) - (0..3).map(|i| c[i] * f(&mean[i])).sum::<f64>();
    [b0, c[0], c[1], c[2]]
}

/// The ids (file stems) of the split part `part` of a run.
fn part_ids(run: &Path, part: &str) -> Vec<String> {
    let split = json(&run.join("data/split.json"));
    let mut ids: Vec<String> = split[part]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| Path::new(n.as_str().unwrap()).file_stem().unwrap().to_string_lossy().into_owned())
        .collect();
    ids.sort();
    ids
}

fn stems(files: &[PathBuf]) -> Vec<String> {
    let mut v: Vec<String> = files.iter().map(|f| f.file_stem().unwrap().to_string_lossy().into_owned()).collect();
    v.sort();
    v
}

/// The run's model folders in preset order.
fn model_dirs(run: &Path) -> Vec<PathBuf> {
    json(&run.join("preset.json"))["models"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| run.join("models").join(m["key"].as_str().unwrap()).join("model"))
        .collect()
}

fn evaluate(models: &[PathBuf], data: &[PathBuf], out: &Path, extra: &[&str]) -> Output {
    let mut c = xtask();
    c.arg("evaluate");
    for m in models {
        c.arg("--model").arg(m);
    }
    c.arg("--data").args(data).arg("--out").arg(out).args(extra);
    c.output().unwrap()
}

#[test]
fn cross_set_protocol_both_directions_and_evaluate_on_unseen_scenes() {
    let dir = tempfile::tempdir().unwrap();
    let (v15, v40) = (scenarios("val15", 5), scenarios("val40", 5));

    // val15 → val40: every val15 scene trains or validates, every val40 scene tests.
    let run = dir.path().join("15-to-40");
    cross_set(&run, &v15, &v40, &[]);
    assert_eq!(part_ids(&run, "test"), stems(&v40));
    let mut fit_ids = part_ids(&run, "train");
    fit_ids.extend(part_ids(&run, "val"));
    fit_ids.sort();
    assert_eq!(fit_ids, stems(&v15));
    assert_eq!(part_ids(&run, "val").len(), 1, "a quarter of the 5 fit scenes validate");
    let report = std::fs::read_to_string(run.join("report.md")).unwrap();
    assert!(report.contains("## Table 1") && report.contains("## Waymo Open Motion metrics"), "{report}");

    // Every model folder is self-contained.
    let models = model_dirs(&run);
    for m in &models {
        for f in ["model.json", "weights.bpk", "linear.json", "provenance.json"] {
            assert!(m.join(f).is_file(), "{} lacks {f}", m.display());
        }
        let p = json(&m.join("provenance.json"));
        assert_eq!(p["seen"].as_object().unwrap().iter().filter(|(_, v)| *v != "pretrain").count(), 5, "{p:#}");
        assert_eq!(p["test_scenes"].as_array().unwrap().len(), 5);
    }

    // The run's models on the run's own test logs: the same figures as the run's report.
    let test_logs: Vec<PathBuf> =
        json(&run.join("data/split.json"))["test"].as_array().unwrap().iter().map(|n| run.join(n.as_str().unwrap())).collect();
    // Read from their logs scene by scene (`--resident-scenes 0`), as a dataset too large for memory is.
    let ev = dir.path().join("ev-own-test");
    let log = ok(evaluate(&models, &test_logs, &ev, &["--resident-scenes", "0"]), "evaluate on the run's test logs");
    assert!(log.contains("[samples] test") && log.contains("scenes, streamed from their logs"), "{log}");
    let (a, b) = (json(&run.join("metrics.json")), json(&ev.join("metrics.json")));
    assert!(!a["methods"].as_array().unwrap().is_empty());
    assert_eq!(a["methods"], b["methods"], "evaluate must reproduce the pipeline's metrics on the same test split");
    // Beside each recalibrated model's online σ, the one carried over the 5 test scenes as one
    // deployment: from the second scene on, it differs.
    let online: Vec<&serde_json::Value> =
        a["methods"].as_array().unwrap().iter().filter(|x| x.get("calibration_online").is_some()).collect();
    assert!(!online.is_empty());
    for m in online {
        let (o, d) = (&m["calibration_online"]["per_step"], &m["calibration_deployment"]["per_step"]);
        assert_eq!(d.as_array().map(Vec::len), Some(30), "{}", m["name"]);
        assert_ne!(o, d, "{}", m["name"]);
    }
    assert!(report.contains("recalibrated + online + deployment"), "{report}");
    let ev_report = std::fs::read_to_string(ev.join("report.md")).unwrap();
    assert!(ev_report.starts_with("# actorcast evaluation:") && ev_report.contains("none of them seen by the models"), "{ev_report}");
    for section in ["## Table 1", "## Reliability", "## Lane follower", "## Run facts"] {
        assert!(ev_report.contains(section), "evaluate's report lacks {section}");
    }

    // A training scene is refused by name; with --skip-seen only the unseen ones are scored.
    let seen = evaluate(&models[1..2], &v15, &dir.path().join("ev-seen"), &[]);
    assert!(!seen.status.success());
    let msg = String::from_utf8_lossy(&seen.stderr);
    assert!(msg.contains("--skip-seen") && (msg.contains("training split") || msg.contains("validation split")), "{msg}");
    assert!(stems(&v15).iter().any(|id| msg.contains(id.as_str())), "the scene is named: {msg}");
    let mixed: Vec<PathBuf> = v15.iter().chain(&v40).cloned().collect();
    let ev = dir.path().join("ev-skip");
    ok(evaluate(&models[1..2], &mixed, &ev, &["--skip-seen"]), "evaluate --skip-seen");
    let rec = json(&ev.join("evaluate.json"));
    assert_eq!((rec["scenes"].as_u64(), rec["skipped_seen"].as_array().unwrap().len()), (Some(5), 5), "{rec:#}");

    // val40 → val15, the other direction, with every network starting at the fitted linear model.
    let back = dir.path().join("40-to-15");
    cross_set(&back, &v40, &v15, &["--prior", "linear"]);
    let want = linear_row0(&json(&back.join("baselines/linear.json")));
    for m in model_dirs(&back) {
        let cfg = json(&m.join("model.json"));
        let rows = cfg["linear_prior"].as_array().unwrap_or_else(|| panic!("{}: no linear prior", m.display()));
        assert_eq!(rows.len(), 60, "2H rows");
        // The state input and the prior read the 10 past positions WOMD gives: a bias and 3 + 20 coefficients.
        assert_eq!(cfg["state_history"].as_u64(), Some(10), "{}", m.display());
        let got: Vec<f64> = rows[0].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        assert_eq!(got.len(), 24, "{}", m.display());
        // The same fit stands beside the model as a baseline of its own, for `evaluate`.
        let past = json(&m.join("linear-past.json"));
        assert_eq!(past["history_steps"].as_u64(), Some(10), "{}", m.display());
        // Not the 3-D state's fit of linear.json.
        assert!((0..4).any(|k| (got[k] - want[k]).abs() > 1e-6 * (1.0 + want[k].abs())), "{}: {got:?} vs {want:?}", m.display());
        assert!(cfg.get("kinematic_prior").is_none(), "one prior at a time");
        // The residual's scale was chosen on the validation split and is the model's.
        let root = m.parent().unwrap();
        let choice = json(&root.join("residual_scale.json"));
        assert_eq!(choice["ade"].as_array().unwrap().len(), 11, "{choice:#}");
        let chosen = choice["chosen"].as_f64().unwrap();
        assert_eq!(cfg["residual_scale"].as_f64().unwrap_or(1.0), chosen, "{}", m.display());
    }
    // A cross-fit fold's networks start at the linear model of the fold's own training scenes.
    let fold = json(&back.join("models/folds/fold1/mnv2-lstm-eq2/model/model.json"));
    let fold_row: Vec<f64> = fold["linear_prior"][0].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    assert_eq!(fold_row.len(), 24);
    assert_ne!(fold_row, want.to_vec(), "the fold's prior is fitted without its held-out scenes");
    assert_eq!(part_ids(&back, "test"), stems(&v15));
    let m = json(&back.join("metrics.json"));
    let names: Vec<&str> = m["methods"].as_array().unwrap().iter().map(|x| x["name"].as_str().unwrap()).collect();
    assert!(names.contains(&"Linear") && names.iter().any(|n| n.contains("Eq. 5")), "{names:?}");
    assert!(names.contains(&"Linear (state + past positions)"), "the networks' prior is a row of its own: {names:?}");
}

#[test]
fn evaluate_names_bad_model_folders_and_test_data_needs_data() {
    let bad_prior = xtask().args(["pipeline", "--preset", "smoke", "--prior", "quadratic"]).output().unwrap();
    assert!(!bad_prior.status.success());
    assert!(String::from_utf8_lossy(&bad_prior.stderr).contains("constant-velocity"), "{}", String::from_utf8_lossy(&bad_prior.stderr));
    let dir = tempfile::tempdir().unwrap();
    let data = scenarios("val15", 1);
    let missing = evaluate(&[dir.path().join("nope")], &data, &dir.path().join("o1"), &[]);
    assert!(!missing.status.success());
    assert!(String::from_utf8_lossy(&missing.stderr).contains("no such directory"), "{}", String::from_utf8_lossy(&missing.stderr));

    // A model folder without its provenance (e.g. weights copied by hand) is named.
    let bare = dir.path().join("bare");
    std::fs::create_dir_all(&bare).unwrap();
    std::fs::write(bare.join("model.json"), "{}").unwrap();
    let o = evaluate(std::slice::from_ref(&bare), &data, &dir.path().join("o2"), &[]);
    assert!(!o.status.success());
    let msg = String::from_utf8_lossy(&o.stderr);
    assert!(msg.contains("provenance.json") && msg.contains("bare"), "{msg}");

    let o = xtask().args(["pipeline", "--preset", "smoke", "--test-data"]).args(&data).output().unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--data"), "{}", String::from_utf8_lossy(&o.stderr));
}
