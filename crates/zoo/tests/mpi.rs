//! Training across processes on MPI, on loopback: `cargo test --release -p actorcast-zoo --features
//! mpi --test mpi` (needs `mpirun` of OpenMPI or MPICH on PATH; `cargo xtask test` runs it when
//! one is installed).
//!
//! The binary is both the tests and the ranks. Run plainly, it runs each test, and a test launches
//! `mpirun -np 2 <this binary>` with `ACTORCAST_MPI_TEST_OUT` set; a process started that way is a
//! rank: it joins the MPI world and trains (`rank_main`).
#![allow(clippy::unwrap_used, missing_docs)]

#[path = "it/common/mod.rs"]
mod common;

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use actorcast_zoo::burn::module::{Module, ModuleVisitor, Param};
use actorcast_zoo::burn::tensor::Tensor;
use actorcast_zoo::collective::set_world;
use actorcast_zoo::mpi::MpiWorld;
use actorcast_zoo::{Backbone, Decoder, DeviceKind, LossKind, ModelConfig, TrainConfig, TrainReport, TrainedModel, train_source};
use common::{Synthetic, tiny};

const OUT: &str = "ACTORCAST_MPI_TEST_OUT";
const ITERATIONS: &str = "ACTORCAST_MPI_TEST_ITERATIONS";
const RESUME: &str = "ACTORCAST_MPI_TEST_RESUME";
/// Rank 1 writes its pid to `<out>/rank1.pid` after this step and stops there, for the test to kill.
const STALL_AT: &str = "ACTORCAST_MPI_TEST_STALL_AT";

/// AlexNet (no batch norm, so a split batch changes nothing but the summation order) with an LSTM
/// decoder and dropout 0.5 at both of its sites, so the ranks' dropout seeds matter.
fn model() -> ModelConfig {
    ModelConfig { dropout: 0.5, ..tiny(Backbone::Alexnet, Decoder::Lstm { hidden: 8, increments: true }, LossKind::Mse, 64) }
}

fn data() -> Synthetic {
    Synthetic::new(10, 64, 4, 3)
}

/// Batch 3 a device; 10 samples give 1 full global batch of 6 an epoch with two ranks (or two
/// replicas), so the runs cross epochs. Checkpoints every 2 steps.
fn config(iterations: u64, devices: Vec<DeviceKind>, resume: bool) -> TrainConfig {
    TrainConfig {
        iterations,
        batch_size: 3,
        learning_rate: 1e-3,
        checkpoint_every: 2,
        seed: 11,
        resume,
        devices,
        loader_threads: 1,
        ..TrainConfig::default()
    }
}

fn env_u64(name: &str) -> Option<u64> {
    std::env::var(name).ok().and_then(|v| v.parse().ok())
}

/// One rank of a job the tests launched.
fn rank_main(out: &Path) -> Result<(), Box<dyn std::error::Error>> {
    let world = MpiWorld::init(Duration::from_secs(env_u64("ACTORCAST_MPI_TEST_TIMEOUT").unwrap_or(60)))?;
    set_world(world.clone())?;
    use actorcast_zoo::collective::Collective;
    let rank = world.rank();
    let iterations = env_u64(ITERATIONS).unwrap_or(4);
    let stall = env_u64(STALL_AT);
    let cfg = config(iterations, Vec::new(), std::env::var_os(RESUME).is_some());
    let report = train_source(&model(), &cfg, &data(), None, out, &mut |p| {
        if rank == 1 && stall == Some(p.iteration) {
            let _ = std::fs::write(out.join("rank1.pid"), std::process::id().to_string());
            loop {
                std::thread::sleep(Duration::from_secs(1));
            }
        }
        ControlFlow::Continue(())
    })?;
    eprintln!("rank {rank}: trained {} iterations, loss {}", report.iterations, report.final_train_loss);
    world.finalize()?;
    Ok(())
}

/// `mpirun -np 2` of this binary as ranks writing under `out`, with extra environment.
fn mpirun(out: &Path, env: &[(&str, String)]) -> Command {
    let mut c = Command::new("mpirun");
    c.args(["-np", "2"]).arg(std::env::current_exe().unwrap());
    // OpenMPI: two ranks on however many cores, as root in CI containers, no single-copy
    // shared-memory mechanism (ptrace is often restricted in containers); MPICH ignores these.
    for (k, v) in [
        ("OMPI_MCA_rmaps_base_oversubscribe", "1"),
        ("OMPI_ALLOW_RUN_AS_ROOT", "1"),
        ("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1"),
        ("OMPI_MCA_btl_vader_single_copy_mechanism", "none"),
    ] {
        c.env(k, v);
    }
    c.env(OUT, out);
    for (k, v) in env {
        c.env(k, v);
    }
    c.stdin(Stdio::null());
    c
}

fn run_job(out: &Path, env: &[(&str, String)]) -> String {
    let o = mpirun(out, env).output().expect("starting mpirun");
    let text = format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "the 2-rank job failed ({}):\n{text}", o.status);
    text
}

/// The same schedule in this process on two replicas of one CPU device.
fn two_replicas(iterations: u64, out: &Path) -> TrainReport {
    let cfg = config(iterations, vec![DeviceKind::Cpu, DeviceKind::Cpu], false);
    train_source(&model(), &cfg, &data(), None, out, &mut |_| ControlFlow::Continue(())).unwrap()
}

/// Every float parameter of the saved model, in visiting order (the record file also holds
/// parameter ids, which differ between processes).
fn weights(dir: &Path) -> Vec<f32> {
    struct Flat(Vec<f32>);
    impl ModuleVisitor for Flat {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            self.0.extend(param.val().into_data().try_to_vec::<f32>().unwrap());
        }
    }
    let model = TrainedModel::load(&dir.join("model")).unwrap();
    let mut flat = Flat(Vec::new());
    model.net().visit(&mut flat);
    assert!(!flat.0.is_empty());
    flat.0
}

fn report(dir: &Path) -> TrainReport {
    serde_json::from_slice(&std::fs::read(dir.join("train_report.json")).unwrap()).unwrap()
}

fn two_ranks_equal_one_process_with_two_replicas() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let local = two_replicas(4, a.path());
    let text = run_job(b.path(), &[(ITERATIONS, "4".into())]);
    assert!(text.contains("rank 0: trained 4 iterations") && text.contains("rank 1: trained 4 iterations"), "{text}");
    let job = report(b.path());
    assert_eq!(job.iterations, 4);
    assert_eq!(job.final_train_loss, local.final_train_loss, "mean loss of the last steps");
    assert!(weights(a.path()) == weights(b.path()), "the 2-rank job's weights differ from the 2-replica run's");
    // Another seed gives other weights (the comparison can fail).
    let c = tempfile::tempdir().unwrap();
    let other = TrainConfig { seed: 12, ..config(4, vec![DeviceKind::Cpu, DeviceKind::Cpu], false) };
    train_source(&model(), &other, &data(), None, c.path(), &mut |_| ControlFlow::Continue(())).unwrap();
    assert!(weights(a.path()) != weights(c.path()));
}

fn a_killed_rank_ends_the_job_with_a_named_error_and_the_job_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path();
    let mut child = mpirun(out, &[(ITERATIONS, "6".into()), (STALL_AT, "3".into()), ("ACTORCAST_MPI_TEST_TIMEOUT", "30".into())])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("starting mpirun");
    let pid_file = out.join("rank1.pid");
    let started = Instant::now();
    while !pid_file.exists() {
        assert!(started.elapsed() < Duration::from_secs(300), "rank 1 never reached step 3");
        if let Some(status) = child.try_wait().unwrap() {
            panic!("the job ended before rank 1 reached step 3: {status}");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let pid = std::fs::read_to_string(&pid_file).unwrap();
    assert!(Command::new("kill").args(["-9", pid.trim()]).status().unwrap().success());
    // The job must end by itself (the collective's timeout is 30 s): never a hang.
    let killed = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if killed.elapsed() > Duration::from_secs(120) {
            let _ = child.kill();
            panic!("the job hung after rank 1 was killed");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let o = child.wait_with_output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(!o.status.success(), "{text}");
    assert!(
        text.contains("actorcast: rank 0 of 2: stopped by SIGTERM while exchanging")
            || (text.contains("rank 0 of 2: the") && text.contains("no answer from the other ranks")),
        "rank 0 did not name the failure:\n{text}"
    );
    // The checkpoint of step 2 stayed; the restarted job resumes from it, and ends where an
    // uninterrupted run does.
    assert!(out.join("checkpoints").join("latest.json").exists(), "{text}");
    std::fs::remove_file(&pid_file).unwrap();
    let resumed = run_job(out, &[(ITERATIONS, "6".into()), (RESUME, "1".into())]);
    let job = report(out);
    assert_eq!(job.resumed_from, Some(2), "{resumed}");
    eprintln!("{text}\n--- resumed:\n{resumed}");
    let whole = tempfile::tempdir().unwrap();
    two_replicas(6, whole.path());
    assert!(weights(out) == weights(whole.path()), "the resumed job's weights differ from an uninterrupted run's");
}

fn main() {
    if let Some(out) = std::env::var_os(OUT) {
        if let Err(e) = rank_main(&PathBuf::from(out)) {
            eprintln!("rank failed: {e}");
            std::process::exit(1);
        }
        return;
    }
    let filter: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with('-')).collect();
    let tests: [(&str, fn()); 2] = [
        ("two_ranks_equal_one_process_with_two_replicas", two_ranks_equal_one_process_with_two_replicas),
        (
            "a_killed_rank_ends_the_job_with_a_named_error_and_the_job_resumes",
            a_killed_rank_ends_the_job_with_a_named_error_and_the_job_resumes,
        ),
    ];
    let mut ran = 0;
    for (name, test) in tests {
        if !filter.is_empty() && !filter.iter().any(|f| name.contains(f.as_str())) {
            continue;
        }
        eprintln!("test {name} ...");
        let t = Instant::now();
        test();
        eprintln!("test {name} ... ok ({:.1} s)", t.elapsed().as_secs_f64());
        ran += 1;
    }
    eprintln!("test result: ok. {ran} passed");
}
