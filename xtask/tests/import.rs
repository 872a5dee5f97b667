//! End-to-end tests of `cargo xtask import`: a multi-scenario shard streamed to one log per scenario,
//! a damaged record skipped and named (or, with `--strict`, the run stopped at it).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::Command;

fn xtask() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_actorcast-xtask"));
    c.env("ACTORCAST_NO_PROGRESS", "1");
    c
}

fn womd(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/womd").join(name)
}

/// Three records in one shard: good, payload bit-flipped (its CRC no longer matches), good.
fn shard(dir: &Path) -> PathBuf {
    let a = std::fs::read(womd("motion_data_one_scenario.tfrecord")).unwrap();
    let mut b = std::fs::read(womd("womd_scenario_input.tfrecord")).unwrap();
    let mid = b.len() / 2;
    b[mid] ^= 0x40;
    let c = std::fs::read(womd("val15/48b0814dee9301a0.tfrecord")).unwrap();
    let path = dir.join("mixed.tfrecord-00000-of-00001");
    std::fs::write(&path, [a, b, c].concat()).unwrap();
    path
}

#[test]
fn import_streams_a_shard_and_skips_the_damaged_record() {
    let dir = tempfile::tempdir().unwrap();
    let input = shard(dir.path());
    let out = dir.path().join("logs");
    let run = xtask().args(["import", "--format", "womd", "--out"]).arg(&out).arg(&input).output().unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&run.stderr));
    assert!(stdout.contains("wrote 2 logs"), "{stdout}");
    assert!(stdout.contains("record 1") && stdout.contains("payload crc"), "the damaged record is named: {stdout}");
    let mut logs: Vec<String> = std::fs::read_dir(&out).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    logs.sort();
    assert_eq!(logs, ["48b0814dee9301a0.mcap", "637f20cafde22ff8.mcap"]);

    let strict =
        xtask().args(["import", "--strict", "--format", "womd", "--out"]).arg(dir.path().join("strict")).arg(&input).output().unwrap();
    assert!(!strict.status.success());
    let err = String::from_utf8_lossy(&strict.stderr);
    assert!(err.contains("--strict") && err.contains("record 1"), "{err}");
}

#[test]
fn import_takes_folders_and_mixed_formats_as_pipeline_data_does() {
    let dir = tempfile::tempdir().unwrap();
    // A folder of WOMD files (and its SHA256SUMS, passed over), an AV2 scenario folder, no --format.
    let av2 = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/av2");
    let out = dir.path().join("logs");
    let run = xtask().args(["import", "--out"]).arg(&out).arg(womd("val15")).arg(&av2).output().unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&run.stderr));
    assert!(stdout.contains("wrote 16 logs from 16 inputs") && !stdout.contains("bad scenario"), "{stdout}");
    assert_eq!(std::fs::read_dir(&out).unwrap().count(), 16);
    // The logs import again as MCAP (told by name): the same ids are duplicates of nothing new.
    let again = dir.path().join("again");
    let run = xtask().args(["import", "--out"]).arg(&again).arg(&out).output().unwrap();
    assert!(String::from_utf8_lossy(&run.stdout).contains("wrote 16 logs"), "{}", String::from_utf8_lossy(&run.stdout));
    // A file of no known format is named, not counted as a bad scenario.
    let notes = dir.path().join("notes.txt");
    std::fs::write(&notes, "x").unwrap();
    let run = xtask().args(["import", "--out"]).arg(dir.path().join("o")).arg(&notes).output().unwrap();
    assert!(!run.status.success());
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(err.contains("notes.txt") && err.contains("--format"), "{err}");
}

#[test]
fn a_parquet_file_that_makes_the_decoder_panic_is_a_named_error_and_prints_no_panic() {
    let input = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/fuzz/av2-parquet-panic");
    let dir = tempfile::tempdir().unwrap();
    let run = xtask().args(["import", "--format", "av2", "--out"]).arg(dir.path().join("logs")).arg(&input).output().unwrap();
    let (stdout, stderr) = (String::from_utf8_lossy(&run.stdout), String::from_utf8_lossy(&run.stderr));
    assert!(!run.status.success(), "nothing could be imported");
    assert!(!stdout.contains("panicked") && !stderr.contains("panicked"), "a panic reached the terminal:\n{stderr}");
    assert!(stdout.contains("scenario_0a1e6f0a") && stdout.contains("parquet"), "{stdout}\n{stderr}");
}
