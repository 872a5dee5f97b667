//! End-to-end test of `cargo xtask gpu-check --size smoke` on whatever adapter the machine has
//! (lavapipe in CI): every part runs, the JSON holds its figures, the loss matches the CPU's.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::Command;

fn xtask() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_actorcast-xtask"));
    c.env("ACTORCAST_NO_PROGRESS", "1");
    c
}

#[test]
fn gpu_check_prepared_folder_runs_every_part_and_writes_its_figures() {
    // As on a GPU machine: the prepared folder only (binary gzipped, scene, run.sh), at the smoke size.
    let dir = tempfile::tempdir().unwrap();
    let carry = dir.path().join("gpu-check");
    let prep = xtask().args(["gpu-check", "--prepare"]).arg(&carry).output().unwrap();
    assert!(prep.status.success(), "{}", String::from_utf8_lossy(&prep.stderr));
    let total: u64 =
        ["actorcast-xtask.gz", "scene.tfrecord", "run.sh"].iter().map(|f| std::fs::metadata(carry.join(f)).unwrap().len()).sum();
    assert!(total < 64 << 20, "the prepared folder is {total} bytes, more than a GPU machine takes");
    let out = dir.path().join("gpu-check.json");
    let run = Command::new("sh")
        .arg(carry.join("run.sh"))
        .env("GPU_CHECK_SIZE", "smoke")
        .env("OUT", dir.path())
        .env("ACTORCAST_NO_PROGRESS", "1")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&run.stderr).into_owned();
    if !run.status.success() && std::env::var_os("CI").is_none() && stderr.contains("opening the shared wgpu device") {
        eprintln!("skipping: no wgpu adapter here (install mesa-vulkan-drivers for lavapipe)\n{stderr}");
        return;
    }
    assert!(run.status.success(), "{stdout}\n{stderr}");
    for part in ["adapter:", "(a) rasters 32 px", "(b) training", "after 20 seeded steps", "(d) forecaster, 10 vehicles"] {
        assert!(stdout.contains(part), "missing `{part}` in\n{stdout}");
    }
    let j: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    assert_eq!(j["size"], "smoke");
    assert!(!j["adapter"]["name"].as_str().unwrap().is_empty());
    assert!(j["adapter"]["real_gpu"].is_boolean());
    assert_eq!(j["raster"]["tensor_equals_read_back"], true);
    assert!(j["raster"]["rasters_per_sec"].as_f64().unwrap() > 0.0);
    assert!(j["raster"]["into_tensor_per_sec"].as_f64().unwrap() > 0.0);
    assert!(j["raster"]["cpu_mismatch_fraction"].as_f64().unwrap() < 0.05);
    assert!(j["training"][0]["samples_per_sec"].as_f64().unwrap() > 0.0);
    let loss = &j["loss"];
    assert!(loss["relative_difference"].as_f64().unwrap() <= loss["tolerance"].as_f64().unwrap());
    assert!(loss["first_relative_difference"].as_f64().unwrap() <= loss["first_tolerance"].as_f64().unwrap());
    assert!(loss["first_tolerance"].as_f64().unwrap() <= 1e-4);
    assert!(loss["cpu_loss"].as_f64().unwrap() > 0.0);
    assert_eq!(j["forecast"]["actors"], 10);
    assert!(j["forecast"]["latency"]["p50_ms"].as_f64().unwrap() > 0.0);

    // A missing scene file is a named error.
    let run = xtask().args(["gpu-check", "--size", "smoke", "--womd", "/nonexistent/scene.tfrecord"]).output().unwrap();
    assert!(!run.status.success());
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(stderr.contains("/nonexistent/scene.tfrecord"), "{stderr}");
}
