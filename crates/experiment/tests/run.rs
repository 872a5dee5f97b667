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

/// Every part read from its logs (`resident_scenes` 0): the run streams its training, validation
/// and test scenes and gives the baselines exactly the figures of the same run in memory (the same
/// samples in the same order, the same linear fit); the models, trained on another sample order,
/// are scored on the same test samples.
#[test]
fn a_run_with_every_part_streamed_scores_the_same_samples_as_one_in_memory() {
    let dir = tempfile::tempdir().unwrap();
    let run = |name: &str, resident: Option<usize>| {
        let cfg =
            ExperimentConfig { seed: 6, resident_scenes: resident, ..ExperimentConfig::new(PresetName::Smoke, dir.path().join(name)) };
        let out = actorcast_experiment::run(&cfg).unwrap();
        let m: serde_json::Value = serde_json::from_slice(&std::fs::read(&out.metrics).unwrap()).unwrap();
        m["methods"].as_array().unwrap().clone()
    };
    let memory = run("memory", None);
    let streamed = run("streamed", Some(0));
    assert_eq!(memory.len(), streamed.len());
    let by_name = |ms: &[serde_json::Value], n: &str| ms.iter().find(|m| m["name"] == n).cloned();
    let mut baselines = 0;
    for m in &memory {
        let name = m["name"].as_str().unwrap();
        let other = by_name(&streamed, name).unwrap_or_else(|| panic!("{name} missing from the streamed run"));
        if ["UKF", "Linear", "Lane-assoc", "Lane-assoc (oracle)", "Lane-assoc (constant speed)"].contains(&name) {
            assert_eq!(m, &other, "{name}");
            baselines += 1;
        } else {
            assert_eq!(m["samples"], other["samples"], "{name} scored on other samples");
        }
    }
    assert_eq!(baselines, 5, "{memory:?}");
}
