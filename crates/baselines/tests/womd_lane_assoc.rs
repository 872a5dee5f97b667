//! Lane-assoc on the real WOMD val15 scenes of `shared/data/womd/val15` (see its README): the
//! diagnostics are consistent and the issue #14 targets hold — the oracle's cross-track error within
//! 1.5× the paper's 0.19 m (Table 1), and the honest lane follower's displacement below the linear
//! model's.
//!
//! The linear model (also lane-assoc's progress model) is cross-fitted over two halves of the scenes
//! (alternating by file name), so no scene is predicted by a model fitted on it.
#![allow(clippy::unwrap_used)]

use std::path::PathBuf;

use actorcast_baselines::{LaneAssoc, LaneAssocConfig, LaneAssocDiagnostics, LaneAssocMode, LinearBaseline, LinearConfig};
use actorcast_metrics::{ErrorKind, sample_errors};
use actorcast_scene::{Predictor, Sample, SampleConfig, Scene, extract_samples};

fn val15() -> Vec<(Scene, Vec<Sample>)> {
    let dir = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data/womd/val15"));
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "tfrecord"))
        .collect();
    files.sort();
    assert_eq!(files.len(), 15, "val15 holds 15 scenarios");
    let cfg = SampleConfig { stride: 5, ..Default::default() };
    files
        .iter()
        .map(|f| {
            let (mut scenes, errs) = actorcast_logs::womd::read_tfrecord_lenient(f);
            assert!(errs.is_empty() && scenes.len() == 1, "{}: {errs:?}", f.display());
            let scene = scenes.remove(0);
            let samples = extract_samples(&scene, &cfg).unwrap();
            (scene, samples)
        })
        .collect()
}

#[test]
fn lane_assoc_on_real_val15_scenes() {
    let scenes = val15();
    let half = |k: usize| scenes.iter().enumerate().filter(move |(i, _)| i % 2 == k).flat_map(|(_, (_, s))| s.iter());
    let linear = [0, 1].map(|k| LinearBaseline::fit(half(k), &LinearConfig::default()).unwrap());
    // Sums of the horizon-mean errors: [displacement, cross-track] per method.
    let mut sums = [[0.0f64; 2]; 3];
    let mut n = 0usize;
    let mut diag = LaneAssocDiagnostics::default();
    let mut oracle_diag = LaneAssocDiagnostics::default();
    for (i, (scene, samples)) in scenes.iter().enumerate() {
        let model = &linear[1 - i % 2];
        let honest = LaneAssoc::new(LaneAssocConfig::default(), LaneAssocMode::BestAligned).unwrap().with_progress(model.clone());
        let oracle = LaneAssoc::new(LaneAssocConfig::default(), LaneAssocMode::Oracle).unwrap().with_progress(model.clone());
        let preds = [
            model.predict_samples(scene, samples).unwrap(),
            honest.predict_samples(scene, samples).unwrap(),
            oracle.predict_samples(scene, samples).unwrap(),
        ];
        for (m, p) in preds.iter().enumerate() {
            for (s, q) in samples.iter().zip(p) {
                q.validate(s.future.len()).unwrap();
                let e = sample_errors(s, q);
                sums[m][0] += e.horizon_mean(ErrorKind::Displacement);
                sums[m][1] += e.horizon_mean(ErrorKind::CrossTrack);
            }
        }
        n += samples.len();
        let d = honest.diagnose(scene, samples);
        d.check().unwrap();
        assert_eq!(d.samples as usize, samples.len());
        // The diagnosed outcome is the prediction's.
        let followed = samples.iter().filter(|s| honest.predict_one(&scene.map, s, scene.grid.dt).1.fallback.is_none()).count();
        assert_eq!(d.followed as usize, followed, "{}", scene.id);
        diag.merge(&d);
        let od = oracle.diagnose(scene, samples);
        od.check().unwrap();
        // Both modes share the association and fallback decisions.
        assert_eq!((od.followed, od.fallbacks(), od.truth_samples), (d.followed, d.fallbacks(), d.truth_samples));
        oracle_diag += &od;
    }
    diag.check().unwrap();
    assert_eq!(diag.scenes, 15);
    assert_eq!(diag.samples as usize, n);
    assert!(n > 800, "{n} samples");
    let mean = |m: usize, k: usize| sums[m][k] / n as f64;
    let (lin, hon, ora) = ((mean(0, 0), mean(0, 1)), (mean(1, 0), mean(1, 1)), (mean(2, 0), mean(2, 1)));
    eprintln!("{n} samples: Linear {lin:.3?}, Lane-assoc {hon:.3?}, Lane-assoc (oracle) {ora:.3?} (displacement, cross-track)");
    eprintln!("{}", diag.markdown());
    // Most samples follow a lane; the rates are rates.
    let rates = diag.rates();
    assert!(rates.iter().all(|r| r.rate.is_finite() && (r.name.starts_with("mean_") || (0.0..=1.0).contains(&r.rate))));
    assert!(rates[0].name == "followed" && rates[0].rate > 0.6, "{:?}", rates[0]);
    // The diagnostics' own error sums agree with the oracle beating the honest choice.
    assert!(diag.oracle_ade_sum <= diag.honest_ade_sum);
    // Round trip through JSON.
    let back: LaneAssocDiagnostics = serde_json::from_str(&serde_json::to_string(&diag).unwrap()).unwrap();
    assert_eq!(back, diag);
    // Targets (issue #14): oracle cross-track ≤ 1.5 × 0.19 m (measured 0.218 m), and the honest lane
    // follower's displacement below the linear model's (measured 1.203 vs 1.237 m).
    assert!(ora.1 <= 0.285 - 0.02, "oracle cross-track {:.3} m", ora.1);
    assert!(hon.0 < lin.0 - 0.005, "Lane-assoc displacement {:.3} m vs Linear {:.3} m", hon.0, lin.0);
    assert!(ora.0 <= hon.0 + 1e-9, "oracle {:.3} m vs honest {:.3} m", ora.0, hon.0);
}
