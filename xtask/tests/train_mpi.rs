//! End-to-end test of `mpirun -np 2 actorcast-xtask train …` (the `mpi` feature; needs `mpirun` of
//! OpenMPI or MPICH on PATH; `cargo xtask test` runs it when one is installed): the 2-rank job ends
//! with the weights of one process training two replicas (`--device cpu,cpu`), and only rank 0
//! writes and reports.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::{Command, Output, Stdio};

use actorcast_zoo::TrainedModel;
use actorcast_zoo::burn::module::{Module, ModuleVisitor, Param};
use actorcast_zoo::burn::tensor::Tensor;

const XTASK: &str = env!("CARGO_BIN_EXE_actorcast-xtask");

/// A tiny AlexNet with an LSTM decoder and dropout (no batch norm: a split batch changes nothing
/// but the summation order), validated at steps 2 and 4.
const ARGS: [&str; 22] = [
    "train",
    "--sim-scenes",
    "5",
    "--backbone",
    "alexnet",
    "--size",
    "64",
    "--width",
    "0.0625",
    "--head-size",
    "16",
    "--decoder",
    "lstm",
    "--iterations",
    "4",
    "--batch",
    "3",
    "--val-every",
    "2",
    "--val-max",
    "8",
    "--checkpoint-every",
];

fn run(mut c: Command) -> (Output, String) {
    let o = c.stdin(Stdio::null()).output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    (o, text)
}

fn train(out: &Path) -> Command {
    let mut c = Command::new(XTASK);
    c.env("ACTORCAST_NO_PROGRESS", "1").args(ARGS).arg("2").arg("--out").arg(out);
    c
}

fn mpirun(out: &Path) -> Command {
    let mut c = Command::new("mpirun");
    c.args(["-np", "2", XTASK]).args(ARGS).arg("2").arg("--out").arg(out);
    // OpenMPI: two ranks on any core count, as root in CI containers, no single-copy shared
    // memory (ptrace is often restricted in containers); MPICH ignores these.
    c.env("OMPI_MCA_rmaps_base_oversubscribe", "1")
        .env("OMPI_ALLOW_RUN_AS_ROOT", "1")
        .env("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
        .env("OMPI_MCA_btl_vader_single_copy_mechanism", "none")
        .env("ACTORCAST_NO_PROGRESS", "1")
        // A rank that stops must not hold the test for the default 10 minutes.
        .env("ACTORCAST_COLLECTIVE_TIMEOUT_S", "120");
    c
}

/// One MPI job at a time: two jobs side by side would share the two cores four ways.
fn serial() -> std::sync::MutexGuard<'static, ()> {
    static JOBS: std::sync::Mutex<()> = std::sync::Mutex::new(());
    JOBS.lock().unwrap_or_else(|p| p.into_inner())
}

fn weights(dir: &Path) -> Vec<f32> {
    struct Flat(Vec<f32>);
    impl ModuleVisitor for Flat {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            self.0.extend(param.val().into_data().try_to_vec::<f32>().unwrap());
        }
    }
    let mut flat = Flat(Vec::new());
    TrainedModel::load(&dir.join("model")).unwrap().net().visit(&mut flat);
    flat.0
}

#[test]
fn two_ranks_train_what_one_process_with_two_replicas_does() {
    let _one_job = serial();
    let tmp = tempfile::tempdir().unwrap();
    let (one, job) = (tmp.path().join("one"), tmp.path().join("job"));
    let (o, text) = run({
        let mut c = train(&one);
        c.args(["--device", "cpu,cpu"]);
        c
    });
    assert!(o.status.success(), "{text}");
    let (o, text) = run(mpirun(&job));
    assert!(o.status.success(), "{text}");
    assert!(text.contains("2 ranks share each batch"), "{text}");
    assert_eq!(text.matches("generating 5 simulated scenes").count(), 1, "only rank 0 speaks:\n{text}");
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(job.join("train_report.json")).unwrap()).unwrap();
    assert_eq!(report["iterations"], 4, "{report:#}");
    assert_eq!(report["history"].as_array().unwrap().len(), 2, "validated at 2 and 4: {report:#}");
    let (a, b) = (weights(&one), weights(&job));
    assert!(!a.is_empty() && a == b, "the 2-rank job's weights differ from the 2-replica run's");

    // Resuming the finished job on another number of ranks is refused by name.
    let (o, text) = run({
        let mut c = train(&job);
        c.arg("--resume");
        c
    });
    assert!(!o.status.success());
    assert!(text.contains("2 rank(s)"), "{text}");
}

/// `mpirun -np 2 actorcast-xtask pipeline --preset smoke`: the run folder is rank 0's (report,
/// metrics, models trained on 2 ranks); rank 1's copy lies in `ranks/1/`.
#[test]
fn the_smoke_pipeline_runs_on_two_ranks() {
    let _one_job = serial();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("run");
    // `mpirun(..)` builds a train command line: take its environment only.
    let mut c = Command::new("mpirun");
    for (k, v) in mpirun(&out).get_envs() {
        if let Some(v) = v {
            c.env(k, v);
        }
    }
    c.args(["-np", "2", XTASK, "pipeline", "--preset", "smoke", "--out"]).arg(&out);
    let (o, text) = run(c);
    assert!(o.status.success(), "{text}");
    assert!(out.join("report.md").is_file() && out.join("metrics.json").is_file(), "{text}");
    assert!(out.join("ranks").join("1").join("metrics.json").is_file(), "rank 1's copy: {text}");
    let reports: Vec<_> = walk(&out.join("models")).into_iter().filter(|p| p.ends_with("train_report.json")).collect();
    assert!(!reports.is_empty(), "no train_report.json under {}", out.display());
    for r in reports {
        let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&r).unwrap()).unwrap();
        assert_eq!(v["ranks"], 2, "{}: {v:#}", r.display());
    }
}

fn walk(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}
