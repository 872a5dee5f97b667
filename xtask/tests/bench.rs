//! Tests of `cargo xtask bench`: the smallest end-to-end run (`--quick`), the comparison on recorded
//! numbers (the committed Xeon baseline in `benches/baselines/`: a deliberately slowed figure is
//! flagged, run-to-run noise is not), baselines per CPU kind and their re-recording, bad compare
//! files, and `--history`.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use serde_json::Value;

fn xtask() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_actorcast-xtask"));
    c.env("ACTORCAST_NO_PROGRESS", "1");
    c
}

/// The committed baseline of the CPU kind the suite was first recorded on.
fn baseline() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../benches/baselines/intel-r-xeon-r-processor-2-00ghz-avx512-2c.json")
}

fn read(path: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))).unwrap()
}

fn write(path: &Path, v: &Value) {
    std::fs::write(path, serde_json::to_vec_pretty(v).unwrap()).unwrap();
}

fn text(o: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr))
}

/// Rewrites a stats object's samples with `f` and recomputes its summary (as the binary does).
fn map_stats(stats: &mut Value, f: impl Fn(f64) -> f64) {
    let mut s: Vec<f64> = stats["samples"].as_array().unwrap().iter().map(|v| f(v.as_f64().unwrap())).collect();
    stats["samples"] = serde_json::json!(s);
    s.sort_by(f64::total_cmp);
    let n = s.len();
    let median = if n % 2 == 1 { s[n / 2] } else { 0.5 * (s[n / 2 - 1] + s[n / 2]) };
    stats["median"] = median.into();
    stats["min"] = s[0].into();
    stats["max"] = s[n - 1].into();
    stats["spread"] = ((s[n - 1] - s[0]) / median).into();
}

fn figure<'a>(run: &'a mut Value, key: &str) -> &'a mut Value {
    run["figures"].as_array_mut().unwrap().iter_mut().find(|f| f["key"] == key).unwrap_or_else(|| panic!("no figure {key}"))
}

fn compare(old: &Path, new: &Path) -> Output {
    xtask().args(["bench", "--compare"]).arg(old).arg("--current").arg(new).output().unwrap()
}

#[test]
fn quick_run_writes_the_record_prints_the_table_and_compares_with_itself() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run.json");
    let t = Instant::now();
    let o = xtask().args(["bench", "--quick", "--out"]).arg(&out).output().unwrap();
    assert!(o.status.success(), "{}", text(&o));
    assert!(t.elapsed() < Duration::from_secs(60), "--quick took {:?}", t.elapsed());
    let stdout = String::from_utf8_lossy(&o.stdout);
    let run = read(&out);
    assert_eq!(run["schema"], 1);
    assert_eq!(run["quick"], true);
    assert!(run["machine"]["cores"].as_u64().unwrap() >= 1);
    assert!(!run["machine"]["cpu_model"].as_str().unwrap().is_empty());
    assert!(run["toolchain"].as_str().unwrap().contains("rustc") || run["toolchain"] == "unknown");
    assert!(run["reference"]["single_thread"]["median"].as_f64().unwrap() > 0.0);
    let keys: Vec<&str> = run["figures"].as_array().unwrap().iter().map(|f| f["key"].as_str().unwrap()).collect();
    for k in ["zoo_train", "zoo_train_streamed", "zoo_infer_b1", "zoo_infer_b32", "sim_scene_seconds"] {
        assert!(keys.contains(&k), "{k} missing: {keys:?}");
    }
    for f in run["figures"].as_array().unwrap() {
        assert_eq!(f["raw"]["samples"].as_array().unwrap().len(), 2, "{f}");
        assert!(f["normalised"]["median"].as_f64().unwrap() > 0.0, "{f}");
        assert!(stdout.contains(f["key"].as_str().unwrap()), "table lacks {}:\n{stdout}", f["key"]);
    }
    assert!(run["skipped"].as_array().unwrap().iter().any(|s| s["key"] == "smoke_pipeline"));
    // JSON round trip through the binary's reader: a run compared with itself changes nothing.
    let o = compare(&out, &out);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("no regression"), "{}", text(&o));
    // A quick run does not mix with a full one.
    let o = compare(&baseline(), &out);
    assert!(!o.status.success());
    assert!(text(&o).contains("--quick"), "{}", text(&o));
}

#[test]
fn a_deliberately_slowed_raster_loop_is_flagged_and_noise_is_not() {
    let dir = tempfile::tempdir().unwrap();
    let base = read(&baseline());
    // An injected 5 ms sleep per raster in the single-thread raster loop: 1/rate grows by 5 ms.
    let mut slowed = base.clone();
    let fig = figure(&mut slowed, "raster_womd_1t");
    let r = fig["raw"]["median"].as_f64().unwrap() / fig["normalised"]["median"].as_f64().unwrap();
    map_stats(&mut fig["raw"], |v| 1.0 / (1.0 / v + 0.005));
    map_stats(&mut fig["normalised"], |v| 1.0 / (1.0 / (v * r) + 0.005) / r);
    let slow = dir.path().join("slowed.json");
    write(&slow, &slowed);
    let o = compare(&baseline(), &slow);
    assert!(!o.status.success(), "slowed raster not flagged:\n{}", text(&o));
    let t = text(&o);
    assert!(t.contains("REGRESSED") && t.contains("benchmark regression") && t.contains("raster_womd_1t"), "{t}");
    assert_eq!(t.matches("REGRESSED").count(), 1, "only the slowed figure regresses:\n{t}");

    // Run-to-run noise: every figure moved by up to ±12 % (beyond what two runs on a loaded machine
    // differed by), half of them for the worse.
    let mut noisy = base.clone();
    for (i, f) in noisy["figures"].as_array_mut().unwrap().iter_mut().enumerate() {
        let k = if i % 2 == 0 { 0.88 } else { 1.12 };
        map_stats(&mut f["raw"], |v| v * k);
        map_stats(&mut f["normalised"], |v| v * k);
    }
    let noise = dir.path().join("noisy.json");
    write(&noise, &noisy);
    let o = compare(&baseline(), &noise);
    assert!(o.status.success(), "noise flagged:\n{}", text(&o));
}

/// The gate per CPU kind, through the binary: a kind without a baseline records its first; one
/// 3× faster run does not move it (the median of two is the slower); two more do; inference 2×
/// slower than them then fails on the same kind and is not pooled, while the kind's first baseline
/// would have passed it.
#[test]
fn baselines_per_cpu_kind_are_the_median_of_recorded_runs_so_half_of_a_speedup_lost_fails() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("baselines");
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::copy(baseline(), dir.join("intel-r-xeon-r-processor-2-00ghz-avx512-2c.json")).unwrap();
    let mut run = read(&baseline());
    run["machine"]["cpu_model"] = "AMD EPYC 7B13".into();
    let at = |run: &mut Value, stamp: &str| run["recorded_at"] = stamp.into();
    let scale = |run: &mut Value, k: f64| {
        for key in ["zoo_infer_b1", "zoo_infer_b32"] {
            let f = figure(run, key);
            map_stats(&mut f["raw"], |v| v * k);
            map_stats(&mut f["normalised"], |v| v * k);
        }
    };
    let step = |run: &Value, name: &str| {
        let path = tmp.path().join(name);
        write(&path, run);
        xtask().args(["bench", "--compare"]).arg(&dir).arg("--current").arg(&path).arg("--record").arg(&dir).output().unwrap()
    };
    let own = dir.join("amd-epyc-7b13-avx512-2c.json");
    let b32 = || {
        read(&own)["figures"].as_array().unwrap().iter().find(|f| f["key"] == "zoo_infer_b32").unwrap()["raw"]["median"].as_f64().unwrap()
    };
    at(&mut run, "2026-12-20T00:00:00Z");
    let o = step(&run, "first.json");
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(t.contains("no baseline for this CPU kind") && t.contains("threshold doubled"), "{t}");
    assert!(t.contains("as the first baseline of this CPU kind"), "{t}");
    assert!(own.is_file());
    let first = tmp.path().join("first.json");
    let slow_b32 = b32();

    scale(&mut run, 1.0 / 3.0);
    for (i, day) in ["21", "22", "23"].into_iter().enumerate() {
        at(&mut run, &format!("2026-12-{day}T00:00:00Z"));
        let o = step(&run, &format!("fast{day}.json"));
        let t = text(&o);
        assert!(o.status.success(), "{t}");
        assert!(t.contains(&format!("the median of {} run(s)", i + 2)), "{t}");
        if i == 0 {
            assert_eq!(b32(), slow_b32, "one fast run moved the baseline");
        }
    }
    assert!((b32() - slow_b32 / 3.0).abs() < 1e-9 * slow_b32, "three fast runs did not move the baseline");

    scale(&mut run, 2.0);
    at(&mut run, "2026-12-24T00:00:00Z");
    let o = step(&run, "slow.json");
    let t = text(&o);
    assert!(!o.status.success(), "2× slower inference than the kind's pooled baseline passed:\n{t}");
    assert!(t.contains("benchmark regression") && t.contains("zoo_infer_b32"), "{t}");
    assert!(t.contains("not pooled"), "{t}");
    assert_eq!(read(&own)["pool"].as_array().unwrap().len(), 4, "a regressed run is not pooled");
    // Against the kind's first baseline the same run reads as faster: the gate needs the pool.
    let o = compare(&first, &tmp.path().join("slow.json"));
    assert!(o.status.success(), "{}", text(&o));
}

#[test]
fn bad_or_missing_compare_files_give_named_errors_before_measuring() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope.json");
    let t = Instant::now();
    let o = xtask().args(["bench", "--compare"]).arg(&missing).output().unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("nope.json") && e.contains("cannot read the file"), "{e}");
    assert!(t.elapsed() < Duration::from_secs(10), "measured before reading the baseline");

    let garbage = dir.path().join("garbage.json");
    std::fs::write(&garbage, b"{ not json").unwrap();
    let o = compare(&garbage, &baseline());
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("garbage.json") && e.contains("not a bench run"), "{e}");

    let mut old = read(&baseline());
    old["schema"] = 99.into();
    let other = dir.path().join("schema99.json");
    write(&other, &old);
    let o = compare(&other, &baseline());
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("schema99.json") && e.contains("schema 99"), "{e}");

    let wrong = dir.path().join("wrong.json");
    write(&wrong, &serde_json::json!({"schema": 1, "figures": "no"}));
    let o = compare(&wrong, &baseline());
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("not a bench run"));
}

#[test]
fn history_plots_one_png_per_figure() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("runs");
    std::fs::create_dir_all(&runs).unwrap();
    let base = read(&baseline());
    write(&runs.join("a.json"), &base);
    let mut later = base.clone();
    later["recorded_at"] = "2099-01-01T00:00:00Z".into();
    later["git_sha"] = "1234567890abcdef1234567890abcdef12345678".into();
    map_stats(&mut figure(&mut later, "zoo_train")["normalised"], |v| v * 1.1);
    write(&runs.join("b.json"), &later);
    std::fs::write(runs.join("notes.json"), b"[]").unwrap(); // not a run: named and skipped
    let plots = dir.path().join("plots");
    let o = xtask().args(["bench", "--history"]).arg(&runs).arg("--plots").arg(&plots).output().unwrap();
    assert!(o.status.success(), "{}", text(&o));
    assert!(String::from_utf8_lossy(&o.stderr).contains("notes.json"));
    for f in base["figures"].as_array().unwrap() {
        let png = plots.join(format!("{}.png", f["key"].as_str().unwrap()));
        let bytes = std::fs::read(&png).unwrap_or_else(|e| panic!("{}: {e}", png.display()));
        let reader = png::Decoder::new(std::io::Cursor::new(bytes)).read_info().unwrap();
        assert!(reader.info().width > 0);
    }
    let o = xtask().args(["bench", "--history"]).arg(dir.path().join("empty-missing")).output().unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("cannot read the folder"));
}

#[test]
fn peers_only_runs_the_side_by_side_or_names_what_is_missing() {
    // The side-by-side's sizes mean nothing without it: refused before anything is measured.
    for flag in ["--peer-size", "--peer-alpha"] {
        let o = xtask().args(["bench", flag, "1"]).output().unwrap();
        assert!(!o.status.success(), "{flag} alone: {}", text(&o));
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains("--peers") && err.contains(flag), "{flag}: {err}");
    }
    let o = xtask().args(["bench", "--peers-only", "--peer-size", "8"]).output().unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--peer-size 8 is outside"), "{}", text(&o));

    let o = xtask().args(["bench", "--peers-only", "--peer-size", "32", "--peer-alpha", "0.35"]).output().unwrap();
    let tf = Command::new("python3").args(["-c", "import tensorflow"]).output().is_ok_and(|o| o.status.success());
    if tf {
        assert!(o.status.success(), "{}", text(&o));
        let out = String::from_utf8_lossy(&o.stdout);
        for label in ["train MobileNet-v2 x0.35 + FC 4096, Eq. 5, 32 px, batch 32", "batch 1", "batch 32: ours"] {
            assert!(out.contains(label), "{label} missing:\n{out}");
        }
        assert_eq!(out.lines().filter(|l| l.starts_with("peer: ") && l.contains("× TensorFlow's speed")).count(), 3, "{out}");
    } else {
        assert!(!o.status.success());
        assert!(String::from_utf8_lossy(&o.stderr).contains("TensorFlow is not available"), "{}", text(&o));
    }
}
