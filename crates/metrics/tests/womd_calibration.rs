//! The Waymo Open Motion metrics (hand-computed cases from Waymo's `motion_metrics.cc` definitions)
//! and the calibration statistics, standalone and inside `Evaluation` / `metrics.json`, and their plots.
#![allow(clippy::unwrap_used)]

use std::collections::BTreeSet;
use std::f64::consts::FRAC_PI_2;

use actorcast_metrics::*;
use actorcast_scene::{ActorFrame, DVec2, Prediction, PredictorInput, Sample, SceneMeta, TrackedState};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// A sample of `actor` at step `step` with current speed `speed` (velocity along +x), driving +x
/// at 1 m per step, horizon `h`, every future heading `heading`.
fn sample_at(actor: u64, step: usize, h: usize, speed: f64, heading: f64) -> Sample {
    let cur = TrackedState { width: 1.8, ..TrackedState::moving(step as f64 * 0.1, DVec2::ZERO, DVec2::new(speed, 0.0)) };
    Sample {
        input: PredictorInput { track_index: 0, actor, step, t: cur.t, current: cur, frame: ActorFrame::of(&cur), history: vec![cur] },
        future: (1..=h).map(|k| DVec2::new(k as f64, 0.0)).collect(),
        future_headings: vec![heading; h],
        is_static: false,
    }
}

/// The ground truth with `offset` added at every step.
fn shifted(s: &Sample, offset: DVec2) -> Prediction {
    Prediction { points: s.future.iter().map(|p| *p + offset).collect(), sigma: None, sigma_along_cross: None }
}

fn womd() -> WomdMetrics {
    WomdMetrics::new(WomdConfig::default()).unwrap()
}

fn miss_at_3s(s: &Sample, p: &Prediction) -> bool {
    womd().evaluate_pair(s, p).unwrap()[0].unwrap().miss.unwrap()
}

#[test]
fn miss_uses_lateral_and_longitudinal_in_the_ground_truth_heading() {
    // 20 m/s: speed scale 1, thresholds lateral 1.0 m, longitudinal 2.0 m at 3 s.
    // An error of 1.5 m along +x: with the truth heading +x it is longitudinal (1.5 < 2): a hit.
    let s = sample_at(1, 10, 30, 20.0, 0.0);
    assert!(!miss_at_3s(&s, &shifted(&s, DVec2::new(1.5, 0.0))));
    // The same error with the truth heading +y (90°) is lateral (1.5 > 1): a miss.
    let s90 = sample_at(1, 10, 30, 20.0, FRAC_PI_2);
    assert!(miss_at_3s(&s90, &shifted(&s90, DVec2::new(1.5, 0.0))));
    // And 1.5 m along +y under heading 90° is longitudinal again: a hit; 2.5 m is a miss.
    assert!(!miss_at_3s(&s90, &shifted(&s90, DVec2::new(0.0, 1.5))));
    assert!(miss_at_3s(&s90, &shifted(&s90, DVec2::new(0.0, -2.5))));
    // The signed components: Waymo rotates by −heading; lateral is y, longitudinal is x.
    let (lat, lon) = lateral_longitudinal(DVec2::new(1.5, 0.0), DVec2::ZERO, FRAC_PI_2);
    assert!((lat + 1.5).abs() < 1e-12 && lon.abs() < 1e-12);
}

#[test]
fn speed_scale_is_half_interpolated_and_one() {
    let c = WomdConfig::default();
    assert_eq!(c.speed_scale(0.0), 0.5);
    assert_eq!(c.speed_scale(1.0), 0.5);
    assert_eq!(c.speed_scale(1.4), 0.5);
    assert!((c.speed_scale(6.2) - 0.75).abs() < 1e-12); // midway between 1.4 and 11
    assert!((c.speed_scale(1.4 + 0.25 * 9.6) - 0.625).abs() < 1e-12);
    assert_eq!(c.speed_scale(11.0), 1.0);
    assert_eq!(c.speed_scale(30.0), 1.0);
    // At 6.2 m/s the lateral threshold is 0.75 m: 0.7 m is a hit, 0.8 m a miss.
    let s = sample_at(1, 10, 30, 6.2, 0.0);
    assert!(!miss_at_3s(&s, &shifted(&s, DVec2::new(0.0, 0.7))));
    assert!(miss_at_3s(&s, &shifted(&s, DVec2::new(0.0, 0.8))));
    // At 1 m/s (scale 0.5) the longitudinal threshold is 1.0 m: 1.2 m misses, while at 20 m/s it hits.
    let slow = sample_at(1, 10, 30, 1.0, 0.0);
    assert!(miss_at_3s(&slow, &shifted(&slow, DVec2::new(1.2, 0.0))));
    let fast = sample_at(1, 10, 30, 20.0, 0.0);
    assert!(!miss_at_3s(&fast, &shifted(&fast, DVec2::new(1.2, 0.0))));
    // The speed is the norm of the velocity (Waymo's hypot(vx, vy)), not the signed speed along the
    // heading: a car reversing at 20 m/s has scale 1.
    let mut back = sample_at(1, 10, 30, 20.0, 0.0);
    back.current.velocity = DVec2::new(-20.0, 0.0);
    assert!(!miss_at_3s(&back, &shifted(&back, DVec2::new(1.2, 0.0))));
}

#[test]
fn boundary_is_a_hit_and_just_beyond_a_miss() {
    // Speed 0 → scale 0.5: scaled thresholds 0.5 m lateral, 1.0 m longitudinal; |d| / 0.5 is exact.
    let s = sample_at(1, 10, 30, 0.0, 0.0);
    assert!(!miss_at_3s(&s, &shifted(&s, DVec2::new(0.0, 0.5))), "exactly at the lateral threshold is a hit");
    assert!(!miss_at_3s(&s, &shifted(&s, DVec2::new(-1.0, -0.5))), "at both thresholds is a hit");
    assert!(miss_at_3s(&s, &shifted(&s, DVec2::new(0.0, 0.5 + 1e-9))));
    assert!(miss_at_3s(&s, &shifted(&s, DVec2::new(1.0 + 1e-9, 0.0))));
    // Scale 1 (20 m/s): exactly 1.0 m lateral / 2.0 m longitudinal are hits.
    let f = sample_at(1, 10, 30, 20.0, 0.0);
    assert!(!miss_at_3s(&f, &shifted(&f, DVec2::new(2.0, 1.0))));
    assert!(miss_at_3s(&f, &shifted(&f, DVec2::new(2.0, 1.000_001))));
}

#[test]
fn min_ade_uses_only_the_2hz_points() {
    // Error k metres at the k-th 2 Hz point (h = 5k), 100 m at every other step: minADE = mean(1…6) = 3.5,
    // minFDE = 6, whatever the 10 Hz points in between.
    let s = sample_at(1, 10, 30, 20.0, 0.0);
    let points: Vec<DVec2> =
        (1..=30).map(|h| s.future[h - 1] + if h % 5 == 0 { DVec2::new(0.0, (h / 5) as f64) } else { DVec2::new(100.0, 0.0) }).collect();
    let p = Prediction { points, sigma: None, sigma_along_cross: None };
    let m = womd().evaluate_pair(&s, &p).unwrap();
    let at3 = m[0].unwrap();
    assert!((at3.ade - 3.5).abs() < 1e-12 && (at3.fde - 6.0).abs() < 1e-12, "{at3:?}");
    assert_eq!(at3.miss, Some(true)); // 6 m lateral
    assert!(m[1].is_none() && m[2].is_none(), "5 s and 8 s lie beyond H = 30");
    // The accumulator and its report: one object.
    let mut w = womd();
    assert!(w.add(&ActorSelection::AllMoving, &s, &p).unwrap());
    let r = w.report(&BootstrapConfig::default());
    let st = r.at(3.0).unwrap();
    assert_eq!((st.objects, st.horizon_step, st.waymo_measurement_step, st.misses), (1, 30, 5, 1));
    assert_eq!(st.min_ade.unwrap().mean, 3.5);
    assert_eq!(st.miss_rate.unwrap().mean, 1.0);
    let st8 = r.at(8.0).unwrap();
    assert_eq!((st8.objects, st8.uncovered), (0, 1));
    assert!(st8.min_ade.is_none() && st8.miss_rate.is_none());
}

#[test]
fn shorter_horizons_evaluate_only_the_steps_covered() {
    let cfg = WomdConfig {
        steps: vec![WomdStepConfig::ade_fde_only(1.0), WomdStepConfig::ade_fde_only(2.0), WomdStepConfig::new(3.0, 1.0, 2.0)],
        ..Default::default()
    };
    let mut w = WomdMetrics::new(cfg).unwrap();
    // H = 20 prediction against a 30-step truth, and a 30-step prediction against a 20-step truth.
    let s30 = sample_at(1, 10, 30, 20.0, 0.0);
    let p20 = Prediction::new(s30.future[..20].iter().map(|p| *p + DVec2::new(0.0, 1.0)).collect(), None);
    let s20 = sample_at(2, 10, 20, 20.0, 0.0);
    let p30 = shifted(&s30, DVec2::new(0.0, 3.0));
    assert_eq!(w.add_all(&ActorSelection::AllMoving, &[s30.clone(), s20], &[p20, p30]).unwrap(), 2);
    let r = w.report(&BootstrapConfig::default());
    assert_eq!(r.at(1.0).unwrap().objects, 2);
    assert!((r.at(2.0).unwrap().min_fde.unwrap().mean - 2.0).abs() < 1e-12); // (1 + 3) / 2
    assert!(r.at(2.0).unwrap().miss_rate.is_none(), "no thresholds at 2 s");
    let st3 = r.at(3.0).unwrap();
    assert_eq!((st3.objects, st3.uncovered), (0, 2));
    // A bad step time is a config error.
    assert!(WomdMetrics::new(WomdConfig { steps: vec![WomdStepConfig::ade_fde_only(0.3)], ..Default::default() }).is_err());
}

#[test]
fn selection_merge_and_bad_input() {
    let meta = SceneMeta { tracks_to_predict: vec![1, 3], current_step: Some(10), ..Default::default() };
    let sel = ActorSelection::for_scene(&meta);
    assert_eq!(sel.kind(), SelectionKind::TracksToPredict);
    assert_eq!(ActorSelection::for_scene(&SceneMeta::default()), ActorSelection::AllMoving);
    let samples = vec![sample_at(1, 10, 30, 20.0, 0.0), sample_at(2, 10, 30, 20.0, 0.0), sample_at(3, 11, 30, 20.0, 0.0)];
    let preds: Vec<Prediction> = samples.iter().map(|s| shifted(s, DVec2::new(0.0, 2.0))).collect();
    let mut a = womd();
    assert_eq!(a.add_all(&sel, &samples, &preds).unwrap(), 2);
    // Waymo's protocol: tracks_to_predict at the current step only.
    let waymo = ActorSelection::waymo_protocol(&meta);
    assert_eq!(waymo, ActorSelection::TracksToPredict { ids: BTreeSet::from([1, 3]), step: Some(10) });
    let mut b = womd();
    assert_eq!(b.add_all(&waymo, &samples, &preds).unwrap(), 1);
    assert_eq!(a.selection().used(), "tracks_to_predict");
    // Static samples are never selected.
    let mut st = samples[1].clone();
    st.is_static = true;
    assert!(!b.add(&ActorSelection::AllMoving, &st, &preds[1]).unwrap());
    assert!(b.add(&ActorSelection::AllMoving, &samples[1], &preds[1]).unwrap());
    assert_eq!(b.selection(), SelectionSummary { tracks_to_predict: 1, all_moving: 1, not_selected: 3 });
    assert_eq!(b.selection().used(), "mixed");
    a.merge(&b).unwrap();
    assert_eq!(a.objects(), 4);
    let r = a.report(&BootstrapConfig::default());
    assert_eq!(r.at(3.0).unwrap().objects, 4);
    assert_eq!(r.at(3.0).unwrap().miss_rate.unwrap().mean, 1.0); // 2 m lateral
    assert!(a.merge(&WomdMetrics::new(WomdConfig { speed_scale_lower: 0.4, ..Default::default() }).unwrap()).is_err());
    // NaN: rejected naming the sample, nothing recorded.
    let mut bad = preds.clone();
    bad[2].points[29].x = f64::NAN;
    let mut c = womd();
    let err = c.add_all(&ActorSelection::AllMoving, &samples, &bad).unwrap_err().to_string();
    assert!(err.contains("sample 2") && err.contains("actor 3") && err.contains("point 29"), "{err}");
    assert_eq!(c.objects(), 0);
    assert!(c.add_all(&ActorSelection::AllMoving, &samples, &preds[..2]).is_err());
    let mut odd = samples[0].clone();
    odd.future_headings.pop();
    assert!(c.add(&ActorSelection::AllMoving, &odd, &preds[0]).is_err());
    // Serde round trip and the table.
    let json = serde_json::to_string(&r).unwrap();
    assert_eq!(serde_json::from_str::<WomdReport>(&json).unwrap(), r);
    let acc_json = serde_json::to_string(&a).unwrap();
    assert_eq!(serde_json::from_str::<WomdMetrics>(&acc_json).unwrap(), a);
    let md = womd_table_markdown(&[("M", &r)]);
    assert!(md.contains("| M | 4 | mixed | 3 s | 2.000 [2.000, 2.000] |"), "{md}");
    assert!(!md.contains("| 8 s |"), "steps without objects are left out: {md}");
}

/// Predictions whose displacement errors are half-normal with scale `true_sigma`, reporting
/// `reported_sigma`.
fn synthetic(samples: &[Sample], rng: &mut ChaCha8Rng, true_sigma: f64, reported_sigma: f64) -> Vec<Prediction> {
    let n = Normal::new(0.0, true_sigma).unwrap();
    samples
        .iter()
        .map(|s| {
            let points = s
                .future
                .iter()
                .map(|p| {
                    let d: f64 = n.sample(rng);
                    *p + DVec2::from_angle(rng.random_range(0.0..std::f64::consts::TAU)) * d.abs()
                })
                .collect();
            Prediction { points, sigma: Some(vec![reported_sigma; s.future.len()]), sigma_along_cross: None }
        })
        .collect()
}

#[test]
fn calibration_of_calibrated_and_overconfident_predictors() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let samples: Vec<Sample> = (0..4000).map(|i| sample_at(i, 10, 30, 10.0, 0.0)).collect();
    let mut cal = CalibrationStats::with_defaults();
    cal.add_all(&samples, &synthetic(&samples, &mut rng, 0.8, 0.8)).unwrap();
    let mut over = CalibrationStats::with_defaults();
    over.add_all(&samples, &synthetic(&samples, &mut rng, 0.8, 0.4)).unwrap();
    let (rc, ro) = (cal.report(0.95), over.report(0.95));
    assert_eq!(rc.per_step.len(), 30);
    // E[NLL] of a calibrated half-normal = log σ + ½ log(π/2) + ½.
    let expected_nll = 0.8f64.ln() + 0.5 * (std::f64::consts::PI / 2.0).ln() + 0.5;
    for st in &rc.per_step {
        // Binomial sd at n = 4,000: ≤ 0.0074; allow 4 sd.
        assert!((st.coverage_68.mean - COVERAGE_68).abs() < 0.03, "{st:?}");
        assert!((st.coverage_95.mean - 0.95).abs() < 0.015, "{st:?}");
        assert!((st.nll.mean - expected_nll).abs() < 0.05, "{} vs {expected_nll}", st.nll.mean);
        assert!(st.nll.contains(expected_nll) || (st.nll.mean - expected_nll).abs() < 0.05);
        assert!((st.sharpness.mean - 0.8).abs() < 1e-12);
        assert!(st.calibration_error < 0.03);
    }
    // σ̂ half the truth: P(d ≤ σ̂) = erf(1/(2√2)) ≈ 0.383, P(d ≤ 1.96 σ̂) = erf(0.98/√2) ≈ 0.673.
    let p68 = statrs::function::erf::erf(0.5 / std::f64::consts::SQRT_2);
    let p95 = statrs::function::erf::erf(half_normal_quantile(0.5, 0.95) / std::f64::consts::SQRT_2);
    for st in &ro.per_step {
        assert!((st.coverage_68.mean - p68).abs() < 0.03 && (st.coverage_95.mean - p95).abs() < 0.03, "{st:?}");
        assert!(st.nll.mean > expected_nll + 0.3);
    }
    assert!(ro.mean_over_horizon.calibration_error > 0.15 && rc.mean_over_horizon.calibration_error < 0.02);
    assert_eq!(cal.diagrams(&[10, 30]).len(), 2);
    // Merging halves equals one pass.
    let mut a = CalibrationStats::with_defaults();
    let mut b = CalibrationStats::with_defaults();
    let preds = synthetic(&samples[..100], &mut rng, 1.0, 1.0);
    a.add_all(&samples[..50], &preds[..50]).unwrap();
    b.add_all(&samples[50..100], &preds[50..]).unwrap();
    let mut whole = CalibrationStats::with_defaults();
    whole.add_all(&samples[..100], &preds).unwrap();
    a.merge(&b).unwrap();
    let (ra, rw) = (a.report(0.95), whole.report(0.95));
    for (x, y) in ra.per_step.iter().zip(&rw.per_step) {
        assert_eq!((x.samples, x.coverage_68.mean, x.calibration_error), (y.samples, y.coverage_68.mean, y.calibration_error));
        assert!((x.nll.mean - y.nll.mean).abs() < 1e-12);
    }
    assert!(a.merge(&CalibrationStats::new(&[0.5], 0.1).unwrap()).is_err());
    // Without σ̂, or with σ̂ = 0: rejected, nothing recorded.
    let mut c = CalibrationStats::with_defaults();
    let mut p = preds[0].clone();
    p.sigma = None;
    assert!(c.add(&samples[0], &p).unwrap_err().to_string().contains("no sigma"));
    p.sigma = Some(vec![0.0; 30]);
    assert!(c.add(&samples[0], &p).is_err());
    assert_eq!(c.horizon(), 0);
    // Shorter predictions fill the steps they cover.
    let mut short = preds[0].clone();
    short.points.truncate(20);
    short.sigma.as_mut().unwrap().truncate(20);
    c.add(&samples[0], &short).unwrap();
    assert_eq!((c.horizon(), c.count(20), c.count(21)), (20, 1, 0));
    // Serde and the table (rows at 1 s, 2 s, 3 s and the mean).
    let json = serde_json::to_string(&rc).unwrap();
    let back: CalibrationReport = serde_json::from_str(&json).unwrap();
    assert_eq!(back.per_step.len(), 30);
    let md = calibration_table_markdown(&[("raw", &ro), ("recalibrated", &rc)], &[1.0, 2.0, 3.0]);
    for row in ["| raw | 1 s | 4000 |", "| raw | 3 s |", "| recalibrated | 2 s |", "| recalibrated | mean over horizon |"] {
        assert!(md.contains(row), "{row} missing: {md}");
    }
}

#[test]
fn evaluation_carries_womd_and_calibration_into_metrics_json() {
    let tmp = tempfile::tempdir().unwrap();
    let keep = std::env::var_os("ACTORCAST_KEEP_PLOTS").map(std::path::PathBuf::from);
    let dir: &std::path::Path = keep.as_deref().unwrap_or(tmp.path());
    std::fs::create_dir_all(dir).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let samples: Vec<Sample> = (0..400).map(|i| sample_at(i % 4, 10 + i as usize / 4, 30, 8.0, 0.0)).collect();
    let mut ev = Evaluation::new(EvalConfig::default()).unwrap();
    let raw = synthetic(&samples, &mut rng, 0.8, 0.4);
    let recal = synthetic(&samples, &mut rng, 0.8, 0.8);
    let sel = ActorSelection::TracksToPredict { ids: BTreeSet::from([0, 1]), step: None };
    ev.evaluate_selected("raw", &samples, &raw, &sel).unwrap();
    ev.evaluate("recalibrated", &samples, &recal).unwrap();
    // The integrated WOMD numbers equal a standalone accumulator's.
    let mut w = womd();
    w.add_all(&sel, &samples, &raw).unwrap();
    assert_eq!(ev.womd("raw").unwrap(), &w);
    let r = ev.report().unwrap();
    let m = r.method("raw").unwrap();
    let wr = m.womd.as_ref().unwrap();
    assert_eq!(wr.at(3.0).unwrap().objects, 200);
    assert_eq!(wr.selection, SelectionSummary { tracks_to_predict: 200, all_moving: 0, not_selected: 200 });
    assert_eq!(r.method("recalibrated").unwrap().womd.as_ref().unwrap().at(3.0).unwrap().objects, 400);
    let c = m.calibration.as_ref().unwrap();
    assert_eq!(c.per_step.len(), 30);
    // Backward compatible: the old fields agree with the new statistics.
    assert_eq!(m.calibration_error_per_step, c.per_step.iter().map(|s| s.calibration_error).collect::<Vec<_>>());
    assert!((m.calibration_error.unwrap() - c.mean_over_horizon.calibration_error).abs() < 1e-12);
    assert_eq!(m.reliability.iter().map(|d| d.horizon_step).collect::<Vec<_>>(), vec![10, 30]);
    assert!(r.womd_table_markdown().contains("| raw | 200 | tracks_to_predict | 3 s |"));
    assert!(r.calibration_table_markdown().contains("| recalibrated | mean over horizon |"));
    // metrics.json round trip; a file written before the new fields still reads.
    let path = dir.join("metrics.json");
    r.write_json(&path).unwrap();
    assert_eq!(MetricsReport::read_json(&path).unwrap(), r);
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    for m in v["methods"].as_array_mut().unwrap() {
        let o = m.as_object_mut().unwrap();
        assert!(o.remove("womd").is_some() && o.remove("calibration").is_some());
    }
    v["config"].as_object_mut().unwrap().remove("womd");
    let old: MetricsReport = serde_json::from_value(v).unwrap();
    assert!(old.methods[0].womd.is_none() && old.methods[0].calibration.is_none());
    assert_eq!(old.config.womd, WomdConfig::default());

    // The two calibration plots.
    let reports: Vec<(&str, &CalibrationReport)> = r.methods.iter().map(|m| (m.name.as_str(), m.calibration.as_ref().unwrap())).collect();
    let f1 = plot_calibration_vs_horizon(&reports, "Calibration error vs horizon", &dir.join("calibration_vs_horizon")).unwrap();
    let variants: Vec<(&str, &[ReliabilityDiagram])> = r.methods.iter().map(|m| (m.name.as_str(), m.reliability.as_slice())).collect();
    let f2 = plot_reliability_panels(&variants, &[10, 30], "Reliability, raw vs recalibrated", &dir.join("reliability_variants")).unwrap();
    for (f, texts) in [
        (&f1, vec!["Prediction horizon [s]", "Calibration error", "raw (mean", "recalibrated (mean"]),
        (&f2, vec!["1.0 s", "3.0 s", "perfect calibration", "raw (cal. error", "recalibrated (cal. error"]),
    ] {
        let bytes = std::fs::read(&f.png).unwrap();
        let mut reader = png::Decoder::new(std::io::Cursor::new(bytes)).read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert!(info.width >= 600 && info.height >= 400);
        let inked = buf.chunks(3).filter(|p| p.iter().any(|&c| c < 200)).count();
        assert!(inked > 2000, "{}: only {inked} inked pixels", f.png.display());
        let svg = std::fs::read_to_string(&f.svg).unwrap();
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        for t in texts {
            assert!(svg.contains(t), "{}: `{t}` missing", f.svg.display());
        }
    }
    assert!(plot_calibration_vs_horizon(&[], "x", &dir.join("none")).is_err());
    assert!(plot_reliability_panels(&variants, &[7], "x", &dir.join("none")).is_err());
}
