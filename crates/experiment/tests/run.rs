//! The experiment through the library API alone (no command line): the smoke preset end to end,
//! then a rerun into the same folder, which finds every step up to date.
#![allow(clippy::unwrap_used)]

use actorcast_experiment::{ExperimentConfig, MethodId, PAPER_TABLE, PresetName, paper_row};

#[test]
fn smoke_run_through_the_library_and_resume() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = ExperimentConfig { seed: 5, ..ExperimentConfig::new(PresetName::Smoke, dir.path().join("run")) };
    let out = actorcast_experiment::run(&cfg).unwrap();
    let metrics = std::fs::read(&out.metrics).unwrap();
    let report = std::fs::read_to_string(&out.report).unwrap();
    assert!(report.contains("## Table 1"), "{report}");
    // The paper's Lane-assoc stands beside our oracle lane follower, found by id.
    let oracle = paper_row(&MethodId::LaneAssocOracle).unwrap();
    assert!(PAPER_TABLE.contains(oracle));
    let line = report.lines().find(|l| l.starts_with("| Lane-assoc (oracle) |")).unwrap();
    assert!(line.ends_with(&format!("{:.2} / {:.2} / {:.2} |", oracle.displacement, oracle.along_track, oracle.cross_track)), "{line}");

    let stamp = |name: &str| std::fs::read(out.run_dir.join("steps").join(format!("{name}.json"))).unwrap();
    let before = stamp("report");
    let again = actorcast_experiment::run(&cfg).unwrap();
    assert_eq!(again.run_dir, out.run_dir);
    assert_eq!(std::fs::read(&again.metrics).unwrap(), metrics, "a rerun redid or changed the evaluation");
    assert_eq!(stamp("report"), before, "the report step ran again");
}
