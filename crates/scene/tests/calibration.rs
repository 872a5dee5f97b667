//! σ̂ recalibration (issue #15 item 2): monotone maps, identity on calibrated data, fixing a known scale
//! error, the isotonic map where scaling is not enough, save / load, and named errors.
#![allow(clippy::unwrap_used)]

mod common;

use common::{Fixed, field_of};

use std::sync::Arc;

use actorcast_scene::{
    ActorFrame, AlongCrossSigma, Calibrated, CalibrationMethod, DVec2, Map, Prediction, Predictor, PredictorInput, Sample, Scene,
    SceneMeta, SigmaCalibration, StepMap, TimeGrid, TrackedState, calibration_error, step_errors,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

const H: usize = 30;

/// (d, σ̂) per step: σ̂ ~ U(0.3, 3) · (1 + h/10), d ~ FN(0, (true_sigma(h, σ̂))²).
fn synthetic(n: usize, seed: u64, true_sigma: impl Fn(usize, f64) -> f64) -> Vec<Vec<(f64, f64)>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..H)
        .map(|h| {
            (0..n)
                .map(|_| {
                    let s = rng.random_range(0.3..3.0) * (1.0 + h as f64 / 10.0);
                    let d: f64 = Normal::new(0.0, true_sigma(h, s)).unwrap().sample(&mut rng);
                    (d.abs(), s)
                })
                .collect()
        })
        .collect()
}

/// The calibration error of each step after `cal`.
fn errors_after(cal: &SigmaCalibration, data: &[Vec<(f64, f64)>]) -> Vec<f64> {
    data.iter()
        .enumerate()
        .map(|(h, pairs)| calibration_error(&pairs.iter().map(|&(d, s)| (d, cal.sigma(h, s).unwrap())).collect::<Vec<_>>()))
        .collect()
}

/// 0.6 at the first step rising linearly to 1.7 at the last.
fn scale_error(h: usize) -> f64 {
    0.6 + 1.1 * h as f64 / (H - 1) as f64
}

/// σ grows faster than σ̂ (σ̂² / 2): one scale per step cannot fit every σ̂.
fn heteroscedastic(_h: usize, s: f64) -> f64 {
    0.5 * s * s
}

fn state(t: f64) -> TrackedState {
    TrackedState { width: 1.8, ..TrackedState::moving(t, DVec2::ZERO, DVec2::new(5.0, 0.0)) }
}

fn sample(step: usize, future: Vec<DVec2>) -> Sample {
    let n = future.len();
    Sample {
        input: PredictorInput {
            track_index: 0,
            actor: 1,
            step,
            t: step as f64 * 0.1,
            current: state(step as f64 * 0.1),
            frame: ActorFrame::new(DVec2::ZERO, 0.0),
            history: vec![state(step as f64 * 0.1)],
        },
        future,
        future_headings: vec![0.0; n],
        is_static: false,
    }
}

#[test]
fn the_map_is_monotone_for_every_method() {
    let data = synthetic(3000, 1, |h, s| heteroscedastic(h, s) * scale_error(h));
    for method in [CalibrationMethod::Scaling, CalibrationMethod::Quantile, CalibrationMethod::Isotonic, CalibrationMethod::default()] {
        let cal = SigmaCalibration::fit_errors(&data, method).unwrap();
        assert_eq!(cal.horizon(), H);
        for h in 0..H {
            let mut prev = 0.0;
            for k in 0..2000 {
                let s = 0.01 * 1.005f64.powi(k);
                let v = cal.sigma(h, s).unwrap();
                assert!(v.is_finite() && v > prev, "{method:?} step {h}: σ'({s}) = {v} ≤ {prev}");
                prev = v;
            }
        }
    }
}

#[test]
fn a_calibrated_set_gets_the_identity() {
    // 20,000 errors per step: the scale's standard error is 0.5·√(2/n) = 0.5 %.
    let data = synthetic(20_000, 2, |_, s| s);
    let cal = SigmaCalibration::fit_errors(&data, CalibrationMethod::Scaling).unwrap();
    for (h, st) in cal.steps().iter().enumerate() {
        let StepMap::Scale(k) = st.map else { panic!("step {h}: {:?}", st.map) };
        assert!((k - 1.0).abs() < 0.02, "step {h}: scale {k}");
        let fit = st.fit.unwrap();
        assert_eq!(fit.samples, 20_000);
        assert!(fit.raw_error < 0.02 && fit.error < 0.02, "step {h}: {fit:?}");
    }
    // The quantile scale too (its standard error is larger than the likelihood scale's: ≈ 1 %).
    let q = SigmaCalibration::fit_errors(&data, CalibrationMethod::Quantile).unwrap();
    for (h, st) in q.steps().iter().enumerate() {
        let StepMap::Scale(k) = st.map else { panic!("step {h}: {:?}", st.map) };
        assert!((k - 1.0).abs() < 0.03, "step {h}: quantile scale {k}");
        assert!(st.fit.unwrap().error < 0.02, "step {h}: {:?}", st.fit);
    }
    // Calibrated already: auto keeps scaling everywhere.
    let auto = SigmaCalibration::fit_errors(&data, CalibrationMethod::default()).unwrap();
    assert!(auto.steps().iter().all(|st| matches!(st.map, StepMap::Scale(_))));
    // The isotonic map is the identity too, within its bins' sampling error: 1,000 errors per bin give
    // a knot's scale a standard error of about 2.3 %; held out, it stays calibrated.
    let iso = SigmaCalibration::fit_errors(&data, CalibrationMethod::Isotonic).unwrap();
    let held_out = synthetic(5000, 7, |_, s| s);
    let mut ratios = Vec::new();
    for (h, st) in iso.steps().iter().enumerate() {
        let StepMap::Isotonic { sigma_hat, sigma } = &st.map else { panic!("step {h}: {:?}", st.map) };
        assert!(sigma_hat.len() >= 5, "step {h}: {} knots", sigma_hat.len());
        for (x, y) in sigma_hat.iter().zip(sigma) {
            assert!((y / x - 1.0).abs() < 0.1, "step {h}: σ'({x}) = {y}");
            ratios.push(y / x);
        }
    }
    ratios.sort_by(f64::total_cmp);
    assert!((ratios[ratios.len() / 2] - 1.0).abs() < 0.01, "median σ'/σ̂ {}", ratios[ratios.len() / 2]);
    let after = errors_after(&iso, &held_out);
    assert!(after.iter().all(|&e| e < 0.02), "isotonic on calibrated data {after:?}");
}

#[test]
fn a_known_scale_error_is_fixed_on_held_out_data() {
    // Fitted from (sample, prediction) pairs, as on a validation split: true σ = 0.6 σ̂ at the first
    // step (under-confident) … 1.7 σ̂ at the last (over-confident).
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let normal = Normal::new(0.0, 1.0).unwrap();
    let mut draw = |n: usize| -> Vec<(Sample, Prediction)> {
        (0..n)
            .map(|i| {
                let points: Vec<DVec2> = (1..=H).map(|h| DVec2::new(0.5 * h as f64, 0.0)).collect();
                let sigma: Vec<f64> = (0..H).map(|h| rng.random_range(0.2..2.0) * (1.0 + h as f64 / 10.0)).collect();
                let future = points
                    .iter()
                    .zip(&sigma)
                    .enumerate()
                    .map(|(h, (p, s))| {
                        // A 2-D offset whose length is half-normal with σ = scale_error(h)·σ̂.
                        let d = (normal.sample(&mut rng) * scale_error(h) * s).abs();
                        let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
                        *p + d * DVec2::new(a.cos(), a.sin())
                    })
                    .collect();
                (sample(i, future), Prediction { points, sigma: Some(sigma), sigma_along_cross: None })
            })
            .collect()
    };
    let val = draw(5000);
    let test = draw(5000);
    let cal = SigmaCalibration::fit(val.iter().map(|(s, p)| (s, p)), CalibrationMethod::default()).unwrap();
    let test_errors = step_errors(test.iter().map(|(s, p)| (s, p))).unwrap();
    let raw: Vec<f64> = test_errors.iter().map(|p| calibration_error(p)).collect();
    let after = errors_after(&cal, &test_errors);
    assert!(raw[0] > 0.1 && raw[H - 1] > 0.1, "raw {raw:?}");
    assert!(after.iter().all(|&e| e < 0.03), "recalibrated {after:?}");
    for (h, st) in cal.steps().iter().enumerate() {
        let k = cal.sigma(h, 1.0).unwrap();
        assert!((k / scale_error(h) - 1.0).abs() < 0.05, "step {h}: scale {k} vs {}", scale_error(h));
        assert!(matches!(st.map, StepMap::Scale(_)), "step {h}: {:?}", st.map);
    }
    // apply on a prediction = the per-step map; positions unchanged.
    let mut p = test[0].1.clone();
    cal.apply(&mut p).unwrap();
    assert_eq!(p.points, test[0].1.points);
    let raw_sigma = test[0].1.sigma.as_ref().unwrap();
    for (h, (a, b)) in p.sigma.unwrap().iter().zip(raw_sigma).enumerate() {
        assert_eq!(*a, cal.sigma(h, *b).unwrap());
    }
}

#[test]
fn quantile_scaling_keeps_coverage_where_heavy_tails_pull_the_likelihood_scale() {
    // σ̂ = 1, and d half-normal with σ = 1 for 90 % of the errors and σ = 4 for the rest (manoeuvres):
    // the likelihood scale √(0.9 + 0.1·16) ≈ 1.58 is pulled up by the tail and covers the bulk too
    // generously; the quantile scale (≈ 1.2) follows the coverage the calibration error measures.
    let draw = |seed: u64| -> Vec<Vec<(f64, f64)>> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let normal = Normal::new(0.0, 1.0).unwrap();
        (0..3)
            .map(|_| {
                (0..5000)
                    .map(|_| {
                        let tail: f64 = if rng.random_range(0.0..1.0) < 0.1 { 4.0 } else { 1.0 };
                        (normal.sample(&mut rng) * tail).abs().max(1e-9)
                    })
                    .map(|d: f64| (d, 1.0))
                    .collect()
            })
            .collect()
    };
    let (fit_on, held_out) = (draw(8), draw(9));
    let ml = SigmaCalibration::fit_errors(&fit_on, CalibrationMethod::Scaling).unwrap();
    let q = SigmaCalibration::fit_errors(&fit_on, CalibrationMethod::Quantile).unwrap();
    for h in 0..3 {
        let (kml, kq) = (ml.sigma(h, 1.0).unwrap(), q.sigma(h, 1.0).unwrap());
        assert!((kml - 1.58).abs() < 0.06, "step {h}: likelihood scale {kml}");
        assert!((1.1..1.3).contains(&kq), "step {h}: quantile scale {kq}");
    }
    let (e_ml, e_q) = (errors_after(&ml, &held_out), errors_after(&q, &held_out));
    for h in 0..3 {
        assert!(e_ml[h] > 0.08 && e_q[h] < 0.045 && e_q[h] < e_ml[h] - 0.05, "step {h}: likelihood {} vs quantile {}", e_ml[h], e_q[h]);
    }
    // Saved with its family's name, and read back the same.
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("calibration.json");
    q.save(&path).unwrap();
    assert!(std::fs::read_to_string(&path).unwrap().contains(r#""method": "quantile""#));
    assert_eq!(SigmaCalibration::load(&path).unwrap(), q);
}

#[test]
fn isotonic_fixes_what_scaling_cannot() {
    let fit_on = synthetic(5000, 4, heteroscedastic);
    let held_out = synthetic(5000, 5, heteroscedastic);
    let scaled = errors_after(&SigmaCalibration::fit_errors(&fit_on, CalibrationMethod::Scaling).unwrap(), &held_out);
    let auto = SigmaCalibration::fit_errors(&fit_on, CalibrationMethod::default()).unwrap();
    let after = errors_after(&auto, &held_out);
    assert!(scaled.iter().all(|&e| e > 0.03), "scaled {scaled:?}");
    assert!(after.iter().all(|&e| e < 0.02), "auto {after:?}");
    for st in auto.steps() {
        assert!(matches!(st.map, StepMap::Isotonic { .. }), "{:?}", st.map);
        let fit = st.fit.unwrap();
        assert!(fit.error < fit.raw_error, "{fit:?}");
    }
}

#[test]
fn save_then_load_is_bit_identical() {
    let tmp = tempfile::tempdir().unwrap();
    // Scales at some steps, isotonic maps at others.
    let data = synthetic(2000, 6, |h, s| if h % 2 == 0 { 1.3 * s } else { heteroscedastic(h, s) });
    let cal = SigmaCalibration::fit_errors(&data, CalibrationMethod::default()).unwrap();
    assert!(cal.steps().iter().any(|s| matches!(s.map, StepMap::Scale(_))));
    assert!(cal.steps().iter().any(|s| matches!(s.map, StepMap::Isotonic { .. })));
    let path = tmp.path().join("calibration.json");
    cal.save(&path).unwrap();
    let back = SigmaCalibration::load(&path).unwrap();
    assert_eq!(back, cal);
    let bits = |c: &SigmaCalibration| -> Vec<u64> {
        c.steps()
            .iter()
            .flat_map(|st| {
                let mut v: Vec<u64> = match &st.map {
                    StepMap::Scale(k) => vec![k.to_bits()],
                    StepMap::Isotonic { sigma_hat, sigma } => sigma_hat.iter().chain(sigma).map(|x| x.to_bits()).collect(),
                };
                let f = st.fit.unwrap();
                v.extend([f.samples, f.raw_error.to_bits(), f.error.to_bits()]);
                v
            })
            .collect()
    };
    assert_eq!(bits(&back), bits(&cal));
    // Saving again over it gives the same bytes, and leaves no temporary file behind.
    let first = std::fs::read(&path).unwrap();
    back.save(&path).unwrap();
    assert_eq!(std::fs::read(&path).unwrap(), first);
    assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 1);
    // A hand-made one round-trips too (no method, no fit stats).
    let hand = SigmaCalibration::from_scales(&[0.5, 1.0, 2.0]).unwrap();
    hand.save(&path).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(!text.contains("method") && !text.contains("fit"), "{text}");
    assert_eq!(SigmaCalibration::load(&path).unwrap(), hand);
}

fn load_text(text: &str) -> String {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("calibration.json");
    std::fs::write(&path, text).unwrap();
    let e = SigmaCalibration::load(&path).unwrap_err().to_string();
    assert!(e.contains("calibration.json"), "{e}");
    e
}

#[test]
fn bad_files_are_rejected_with_named_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let missing = tmp.path().join("nope.json");
    let e = SigmaCalibration::load(&missing).unwrap_err().to_string();
    assert!(e.contains("nope.json") && e.contains("`file`"), "{e}");

    let e = load_text("{ not json");
    assert!(e.contains("`json`"), "{e}");
    let e = load_text(r#"{"version": 1}"#);
    assert!(e.contains("steps"), "{e}");
    let e = load_text(r#"{"version": 1, "steps": [{"map": {"scale": 1.0}}], "extra": 3}"#);
    assert!(e.contains("extra"), "{e}");
    let e = load_text(r#"{"version": 1, "steps": [{"map": {"scael": 1.0}}]}"#);
    assert!(e.contains("scael"), "{e}");
    let e = load_text(r#"{"version": 3, "steps": [{"map": {"scale": 1.0}}]}"#);
    assert!(e.contains("`version`"), "{e}");
    let e = load_text(r#"{"version": 1, "steps": []}"#);
    assert!(e.contains("`steps`"), "{e}");
    let e = load_text(r#"{"version": 1, "steps": [{"map": {"scale": 1.0}}, {"map": {"scale": -2.0}}]}"#);
    assert!(e.contains("step 1") && e.contains("`scale`"), "{e}");
    let e = load_text(r#"{"version": 1, "steps": [{"map": {"scale": 0.0}}]}"#);
    assert!(e.contains("`scale`"), "{e}");
    let e = load_text(r#"{"version": 1, "steps": [{"map": {"isotonic": {"sigma_hat": [1.0, 0.5], "sigma": [1.0, 2.0]}}}]}"#);
    assert!(e.contains("`sigma_hat`") && e.contains("monotone"), "{e}");
    let e = load_text(r#"{"version": 1, "steps": [{"map": {"isotonic": {"sigma_hat": [0.5, 1.0], "sigma": [2.0, 1.0]}}}]}"#);
    assert!(e.contains("`sigma`") && e.contains("monotone"), "{e}");
    let e = load_text(r#"{"version": 1, "steps": [{"map": {"isotonic": {"sigma_hat": [0.5, 1.0], "sigma": [2.0]}}}]}"#);
    assert!(e.contains("`sigma`"), "{e}");
    let e = load_text(r#"{"version": 1, "steps": [{"map": {"isotonic": {"sigma_hat": [], "sigma": []}}}]}"#);
    assert!(e.contains("`sigma_hat`"), "{e}");
    let e = load_text(r#"{"version": 1, "steps": [{"map": {"isotonic": {"sigma_hat": [-1.0, 1.0], "sigma": [1.0, 2.0]}}}]}"#);
    assert!(e.contains("`sigma_hat`"), "{e}");
    let e = load_text(r#"{"version": 1, "steps": [{"map": {"scale": 1.0}, "fit": {"samples": 0, "raw_error": 0.1, "error": 0.0}}]}"#);
    assert!(e.contains("`samples`"), "{e}");
    let e = load_text(r#"{"version": 1, "steps": [{"map": {"scale": 1.0}, "fit": {"samples": 3, "raw_error": 1.5, "error": 0.0}}]}"#);
    assert!(e.contains("`raw_error`"), "{e}");
    let e = load_text(r#"{"version": 1, "method": {"auto": {"threshold": -1}}, "steps": [{"map": {"scale": 1.0}}]}"#);
    assert!(e.contains("`threshold`"), "{e}");
    let e = load_text(r#"{"version": 1, "method": "magic", "steps": [{"map": {"scale": 1.0}}]}"#);
    assert!(e.contains("magic"), "{e}");
    // The file error on saving names the path too (here its folder is a file).
    std::fs::write(tmp.path().join("plain"), "").unwrap();
    let e = SigmaCalibration::from_scales(&[1.0]).unwrap().save(&tmp.path().join("plain/c.json")).unwrap_err().to_string();
    assert!(e.contains("c.json"), "{e}");
}

#[test]
fn fits_reject_empty_input_and_bad_numbers() {
    let fit = |steps: Vec<Vec<(f64, f64)>>| SigmaCalibration::fit_errors(&steps, CalibrationMethod::default()).map(|_| ()).unwrap_err();
    assert_eq!(field_of(fit(vec![])), "steps");
    assert_eq!(field_of(fit(vec![vec![(1.0, 1.0)], vec![]])), "pairs");
    assert_eq!(field_of(fit(vec![vec![(f64::NAN, 1.0)]])), "d");
    assert_eq!(field_of(fit(vec![vec![(-1.0, 1.0)]])), "d");
    assert_eq!(field_of(fit(vec![vec![(1.0, f64::NAN)]])), "sigma_hat");
    assert_eq!(field_of(fit(vec![vec![(1.0, f64::INFINITY)]])), "sigma_hat");
    assert_eq!(field_of(fit(vec![vec![(1.0, 0.0)]])), "sigma_hat");
    let e = fit(vec![vec![(1.0, 1.0)], vec![(0.0, 1.0), (0.0, 2.0)]]);
    assert!(e.to_string().contains("step 1") && e.to_string().contains("zero"), "{e}");
    for method in [CalibrationMethod::Scaling, CalibrationMethod::Quantile, CalibrationMethod::Isotonic] {
        let e = SigmaCalibration::fit_errors(&[vec![(0.0, 1.0)]], method).unwrap_err();
        assert!(e.to_string().contains("zero"), "{method:?}: {e}");
    }
    let e = SigmaCalibration::fit_errors(&[vec![(1.0, 1.0)]], CalibrationMethod::Auto { threshold: f64::NAN }).unwrap_err();
    assert_eq!(field_of(e), "threshold");
    let e = SigmaCalibration::from_scales(&[1.0, f64::NAN]).unwrap_err();
    assert!(e.to_string().contains("step 1") && e.to_string().contains("`scale`"), "{e}");

    // From (sample, prediction) pairs.
    let none: Vec<(Sample, Prediction)> = vec![];
    let e = SigmaCalibration::fit(none.iter().map(|(s, p)| (s, p)), CalibrationMethod::default()).unwrap_err();
    assert_eq!(field_of(e), "pairs");
    let good = (
        sample(0, vec![DVec2::X, DVec2::Y]),
        Prediction { points: vec![DVec2::ZERO; 2], sigma: Some(vec![1.0, 1.0]), sigma_along_cross: None },
    );
    let check = |pairs: Vec<(Sample, Prediction)>| field_of(step_errors(pairs.iter().map(|(s, p)| (s, p))).unwrap_err());
    assert_eq!(check(vec![(good.0.clone(), Prediction { sigma: None, ..good.1.clone() })]), "sigma");
    assert_eq!(check(vec![(good.0.clone(), Prediction { sigma: Some(vec![1.0, f64::NAN]), ..good.1.clone() })]), "sigma_hat");
    assert_eq!(check(vec![(good.0.clone(), Prediction { sigma: Some(vec![1.0]), ..good.1.clone() })]), "sigma");
    assert_eq!(check(vec![(good.0.clone(), Prediction { points: vec![DVec2::ZERO, DVec2::NAN], ..good.1.clone() })]), "points");
    assert_eq!(check(vec![(sample(0, vec![DVec2::X, DVec2::NAN]), good.1.clone())]), "future");
    assert_eq!(check(vec![(sample(0, vec![DVec2::X]), good.1.clone())]), "future");
    let short = (sample(1, vec![DVec2::X]), Prediction { points: vec![DVec2::ZERO], sigma: Some(vec![1.0]), sigma_along_cross: None });
    let e = step_errors([(&good.0, &good.1), (&short.0, &short.1)]).unwrap_err();
    assert!(e.to_string().contains("pair 1"), "{e}");
    assert_eq!(field_of(e), "points");
    let errs = step_errors([(&good.0, &good.1)]).unwrap();
    assert_eq!(errs, vec![vec![(1.0, 1.0)], vec![(1.0, 1.0)]]);
}

#[test]
fn apply_checks_the_prediction() {
    let cal = SigmaCalibration::from_scales(&[2.0, 3.0]).unwrap();
    let mut p = Prediction { points: vec![DVec2::ZERO; 2], sigma: Some(vec![1.0, 0.5]), sigma_along_cross: None };
    cal.apply(&mut p).unwrap();
    assert_eq!(p.sigma, Some(vec![2.0, 1.5]));
    let mut no_sigma = Prediction { points: vec![DVec2::ZERO; 2], sigma: None, sigma_along_cross: None };
    cal.apply(&mut no_sigma).unwrap();
    assert_eq!(no_sigma.sigma, None);
    let mut wrong = Prediction { points: vec![DVec2::ZERO; 3], sigma: Some(vec![1.0; 3]), sigma_along_cross: None };
    assert_eq!(field_of(cal.apply(&mut wrong).unwrap_err()), "sigma");
    let mut bad = Prediction { points: vec![DVec2::ZERO; 2], sigma: Some(vec![1.0, -1.0]), sigma_along_cross: None };
    assert!(cal.apply(&mut bad).is_err());
    assert_eq!(bad.sigma, Some(vec![1.0, -1.0]), "nothing changes on error");
    assert!(cal.sigma(2, 1.0).is_err());
    assert!(cal.sigma(0, 0.0).is_err());

    // Along/cross-track σ scale with the radial σ̂ (ratio kept): (3, 4) → radial 5 → ×2 and ×3.
    let ac = vec![AlongCrossSigma { along: 3.0, cross: 4.0 }; 2];
    let mut p = Prediction::with_along_cross(vec![DVec2::ZERO; 2], ac);
    cal.apply(&mut p).unwrap();
    assert_eq!(p.sigma, Some(vec![10.0, 15.0]));
    let got = p.sigma_along_cross.as_ref().unwrap();
    assert!((got[0].along - 6.0).abs() < 1e-12 && (got[0].cross - 8.0).abs() < 1e-12, "{got:?}");
    assert!((got[1].along - 9.0).abs() < 1e-12 && (got[1].cross - 12.0).abs() < 1e-12, "{got:?}");
    p.validate(2).unwrap();
    let mut short = Prediction::with_along_cross(vec![DVec2::ZERO; 2], vec![AlongCrossSigma { along: 3.0, cross: 4.0 }; 2]);
    short.sigma_along_cross.as_mut().unwrap().pop();
    assert_eq!(field_of(cal.apply(&mut short).unwrap_err()), "sigma_along_cross");
}

#[test]
fn calibrated_wraps_any_predictor() {
    let map = Map::new(vec![], vec![], vec![], vec![]).unwrap();
    let scene = Scene::new("empty", Arc::new(map), vec![], TimeGrid::hz10(0.0, 10), SceneMeta::default()).unwrap();
    let samples = vec![sample(0, vec![DVec2::X; 2]), sample(1, vec![DVec2::X; 2])];
    let wrapped = Calibrated::new(Fixed, SigmaCalibration::from_scales(&[0.5, 4.0]).unwrap());
    assert_eq!(wrapped.name(), "Fixed (recalibrated)");
    let preds = wrapped.predict_samples(&scene, &samples).unwrap();
    assert_eq!(preds.len(), 2);
    assert!(preds.iter().all(|p| p.sigma == Some(vec![0.5, 4.0]) && p.points == vec![DVec2::ZERO; 2]));
    assert_eq!(wrapped.inner().predict_samples(&scene, &samples).unwrap()[0].sigma, Some(vec![1.0, 1.0]));
    // A calibration for another horizon is an error naming the sample, not a panic.
    let wrong = Calibrated::new(Fixed, SigmaCalibration::from_scales(&[1.0; 3]).unwrap()).with_name("W");
    let e = wrong.predict_samples(&scene, &samples).unwrap_err().to_string();
    assert!(e.starts_with("W: scene empty track 0 step 0"), "{e}");
}
