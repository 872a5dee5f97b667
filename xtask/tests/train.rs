//! End-to-end tests of `cargo xtask train`: a point model (Eq. 2) on simulated scenes, then an
//! Eq. 5 fine-tune from it with a σ probe; resuming; bad flags named.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::Command;

use actorcast_zoo::{LossKind, ModelConfig, TrainedModel};

fn xtask() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_actorcast-xtask"));
    c.env("ACTORCAST_NO_PROGRESS", "1");
    c
}

/// `xtask train` with a tiny network and schedule, writing to `out`.
fn train(out: &Path, extra: &[&str]) -> std::process::Output {
    train_on(5, out, extra)
}

fn train_on(scenes: usize, out: &Path, extra: &[&str]) -> std::process::Output {
    let mut c = xtask();
    c.args(["train", "--sim-scenes", &scenes.to_string()]);
    c.args([
        "--size",
        "32",
        "--width",
        "0.25",
        "--head-size",
        "16",
        "--decoder",
        "lstm",
        "--iterations",
        "4",
        "--batch",
        "4",
        "--val-every",
        "2",
        "--val-max",
        "8",
        "--checkpoint-every",
        "2",
        "--out",
    ])
    .arg(out)
    .args(extra);
    c.output().unwrap()
}

fn report(dir: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(dir.join("train_report.json")).unwrap()).unwrap()
}

#[test]
fn trains_a_point_model_then_fine_tunes_an_eq5_sigma_probe_from_it() {
    let tmp = tempfile::tempdir().unwrap();
    let point = tmp.path().join("point");
    let o = train(&point, &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r = report(&point);
    assert_eq!(r["iterations"], 4, "{r:#}");
    assert_eq!(r["history"].as_array().unwrap().len(), 2, "validated at 2 and 4: {r:#}");
    assert_eq!(TrainedModel::load(&point.join("model")).unwrap().config().loss, LossKind::Mse);

    // Eq. 5 from it, σ as a probe with gain 50: the model directory records the probe and predicts σ̂.
    // It keeps a weight average, which its checkpoints hold.
    let eq5 = tmp.path().join("eq5");
    let init = point.join("model");
    let eq5_args = ["--loss", "nll", "--sigma-probe", "50", "--weight-average", "0.5", "--init-from", init.to_str().unwrap()];
    let o = train(&eq5, &eq5_args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let cfg = ModelConfig::load(&eq5.join("model").join("model.json")).unwrap();
    assert_eq!((cfg.loss, cfg.sigma_probe), (LossKind::Nll, Some(50.0)));
    let m = TrainedModel::load(&eq5.join("model")).unwrap();
    assert!(m.config().sigma_probe.is_some());

    assert!(eq5.join("checkpoints/ckpt-0000000004/average.bpk").is_file(), "the checkpoint holds the weight average");

    // Rerun with --resume: the run is complete, nothing is trained again; without the average it
    // is another run, refused by name.
    let o = train(&eq5, &[&eq5_args[..], &["--resume"]].concat());
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(report(&eq5)["resumed_from"], 4, "{:#}", report(&eq5));
    let o = train(&eq5, &["--loss", "nll", "--sigma-probe", "50", "--resume", "--init-from", init.to_str().unwrap()]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("weight average"), "{e}");
}

/// More simulated scenes than fit the in-memory path (256): each is generated when training needs
/// it, and the run is as reproducible as one in memory, with the rotation augmentation too.
#[test]
fn many_simulated_scenes_stream_and_train_reproducibly() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b, plain) = (tmp.path().join("a"), tmp.path().join("b"), tmp.path().join("plain"));
    let o = train_on(300, &a, &["--rotation", "10"]);
    let log = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{log}");
    assert!(log.contains("streaming 300 simulated scenes") && log.contains("streamed through 64 open scenes"), "{log}");
    assert_eq!(report(&a)["iterations"], 4);
    assert!(train_on(300, &b, &["--rotation", "10"]).status.success());
    // The same seed trains the same network: the same losses and validation figures, to the bit.
    let (ra, rb) = (report(&a), report(&b));
    assert_eq!((&ra["final_train_loss"], &ra["history"]), (&rb["final_train_loss"], &rb["history"]));
    assert!(ra["history"].as_array().is_some_and(|h| h.len() == 2), "{ra:#}");
    // The rotations are drawn: without them the same run trains on other inputs.
    assert!(train_on(300, &plain, &[]).status.success());
    assert_ne!(ra["final_train_loss"], report(&plain)["final_train_loss"]);
}

#[test]
fn a_launch_as_several_mpi_ranks_without_the_mpi_feature_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("run");
    let o = xtask().env("OMPI_COMM_WORLD_SIZE", "2").env("OMPI_COMM_WORLD_RANK", "0").args(["train", "--out"]).arg(&out).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(err.contains("one of 2 ranks") && err.contains("--features mpi"), "{err}");
    assert!(!out.exists(), "nothing is written");
}

#[test]
fn bad_model_flags_are_named() {
    let tmp = tempfile::tempdir().unwrap();
    for (flags, want) in [
        (&["--sigma-probe", "10"][..], "sigma_probe"),
        (&["--loss", "nll", "--sigma-probe", "0"][..], "sigma_probe"),
        (&["--backbone", "lenet"][..], "--backbone lenet"),
        (&["--rotation", "60"][..], "rotation_deg"),
    ] {
        let o = train(&tmp.path().join("bad"), flags);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains(want), "{flags:?}: {err}");
    }
}

/// `--patience N` ends the run after N validations without a new best, says so, and keeps the best
/// validated model; `--resume` of the stopped run trains nothing more.
#[test]
fn patience_stops_a_run_whose_validation_stopped_improving() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("stop");
    let run = |extra: &[&str]| {
        let mut c = xtask();
        c.args(["train", "--sim-scenes", "5", "--size", "32", "--width", "0.25", "--head-size", "16", "--batch", "2"]);
        // A learning rate of ~0: after the first validation nothing improves but noise.
        c.args(["--iterations", "50", "--lr", "1e-12", "--val-every", "2", "--val-max", "8", "--checkpoint-every", "10"]);
        c.args(["--patience", "2", "--out"]).arg(&out).args(extra);
        c.output().unwrap()
    };
    let o = run(&[]);
    let log = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{log}");
    let r = report(&out);
    let n = r["iterations"].as_u64().unwrap();
    assert!(r["stopped_early"] == true && n < 50, "{r:#}");
    assert!(log.contains(&format!("done: {n} iterations (stopped early of 50: 2 validations without a new best)")), "{log}");
    let best = r["best_val"]["iteration"].as_u64().unwrap();
    let h = r["history"].as_array().unwrap();
    assert_eq!(h.last().unwrap()["iteration"].as_u64(), Some(n));
    assert_eq!(n, best + 4, "the second validation after the best ends it");
    let o = run(&["--resume"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let again = report(&out);
    assert_eq!((again["iterations"].as_u64(), again["resumed_from"].as_u64()), (Some(n), Some(n)), "{again:#}");
}
