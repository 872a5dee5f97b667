//! A model directory with and without `calibration.json`: loading, calibrated vs raw predictions,
//! saving, and named errors.
#![allow(clippy::unwrap_used)]

use crate::common::tiny;
use actorcast_scene::{
    ActorCovariates, Calibrated, CalibrationMethod, Predictor, SampleConfig, Scene, SigmaCalibration, extract_samples, step_errors,
};
use actorcast_zoo::burn::tensor::Device;
use actorcast_zoo::{Backbone, CALIBRATION_FILE, Decoder, LossKind, TrainedModel, save_calibration, save_model_dir};

/// A straight road along +x with two vehicles.
fn road_scene() -> Scene {
    crate::common::straight_road(vec![], &[(1, 4.0, -2.0, 0.0), (2, 9.0, 2.0, 10.0)], 12)
}

const SCALES: [f64; 4] = [0.5, 1.25, 2.0, 3.5];

/// An untrained tiny Eq. 5 model saved as `root/model`, the road scene and its samples.
fn tiny_model_dir(root: &std::path::Path) -> (std::path::PathBuf, Scene, Vec<actorcast_scene::Sample>) {
    let dir = root.join("model");
    let cfg = tiny(Backbone::MobilenetV2, Decoder::Fc, LossKind::Nll, 32);
    save_model_dir(&cfg.init(&Device::flex()), &dir).unwrap();
    let scene = road_scene();
    let samples = extract_samples(&scene, &SampleConfig { horizon: cfg.horizon, ..SampleConfig::default() }).unwrap();
    (dir, scene, samples)
}

#[test]
fn a_model_directory_with_and_without_calibration() {
    let _guard = crate::common::serial();
    let tmp = tempfile::tempdir().unwrap();
    let (dir, scene, samples) = tiny_model_dir(tmp.path());
    assert!(samples.len() >= 4);

    // Without calibration.json: loads, and predictions are the raw ones.
    let plain = TrainedModel::load(&dir).unwrap();
    assert!(plain.calibration().is_none());
    let raw = plain.predict_raw(&scene, &samples).unwrap();
    assert_eq!(plain.predict_samples(&scene, &samples).unwrap(), raw);

    // With it: σ = raw σ̂ × the step's scale, positions unchanged.
    let cal = SigmaCalibration::from_scales(&SCALES).unwrap();
    save_calibration(&dir, &cal).unwrap();
    assert!(dir.join(CALIBRATION_FILE).exists());
    let m = TrainedModel::load(&dir).unwrap();
    assert_eq!(m.calibration(), Some(&cal));
    let calibrated = m.predict_samples(&scene, &samples).unwrap();
    let raw_again = m.predict_raw(&scene, &samples).unwrap();
    assert_eq!(m.predict_batch(&scene, &samples).unwrap(), calibrated);
    for ((c, r), r0) in calibrated.iter().zip(&raw_again).zip(&raw) {
        assert_eq!(c.points, r.points);
        let (cs, rs) = (c.sigma.as_ref().unwrap(), r.sigma.as_ref().unwrap());
        for h in 0..4 {
            assert_eq!(cs[h], rs[h] * SCALES[h]);
            // The same weights as the directory without the calibration.
            assert!((rs[h] - r0.sigma.as_ref().unwrap()[h]).abs() <= 1e-6 * rs[h]);
        }
    }
    // The generic wrapper over the uncalibrated model gives the same σ.
    let wrapped = Calibrated::new(plain, cal.clone());
    let w = wrapped.predict_samples(&scene, &samples).unwrap();
    for (a, b) in w.iter().zip(&calibrated) {
        for (x, y) in a.sigma.as_ref().unwrap().iter().zip(b.sigma.as_ref().unwrap()) {
            assert!((x - y).abs() <= 1e-6 * y);
        }
    }

    // TrainedModel::save keeps the calibration; save_model_dir (new weights) drops it.
    let copy = tmp.path().join("copy");
    m.save(&copy).unwrap();
    assert_eq!(TrainedModel::load(&copy).unwrap().calibration(), Some(&cal));
    save_model_dir(m.net(), &copy).unwrap();
    assert!(!copy.join(CALIBRATION_FILE).exists());
    assert!(TrainedModel::load(&copy).unwrap().calibration().is_none());

    // set / remove / with.
    let mut m = m;
    m.set_calibration(None).unwrap();
    assert_eq!(m.predict_samples(&scene, &samples).unwrap(), m.predict_raw(&scene, &samples).unwrap());
    let fitted = SigmaCalibration::fit(samples.iter().zip(&raw), CalibrationMethod::Scaling).unwrap();
    let m = m.with_calibration(fitted.clone()).unwrap();
    assert_eq!(m.calibration(), Some(&fitted));
}

#[test]
fn a_covariate_calibration_is_applied_with_each_actors_covariates() {
    let _guard = crate::common::serial();
    let tmp = tempfile::tempdir().unwrap();
    let (dir, scene, samples) = tiny_model_dir(tmp.path());
    let plain = TrainedModel::load(&dir).unwrap();
    let raw = plain.predict_raw(&scene, &samples).unwrap();
    // Fit on the raw predictions with the samples' own covariates (the two actors differ in speed).
    let steps = step_errors(samples.iter().zip(&raw)).unwrap();
    let cov: Vec<ActorCovariates> = samples.iter().map(|s| ActorCovariates::of(&scene, &s.input)).collect();
    let cal = SigmaCalibration::fit_errors_with_covariates(&steps, &cov, CalibrationMethod::Scaling).unwrap();
    assert!(cal.needs_covariates());
    save_calibration(&dir, &cal).unwrap();
    let m = TrainedModel::load(&dir).unwrap();
    assert_eq!(m.calibration(), Some(&cal));
    let got = m.predict_samples(&scene, &samples).unwrap();
    for ((p, r), x) in got.iter().zip(&raw).zip(&cov) {
        assert_eq!(p.points, r.points);
        for (h, (s, s0)) in p.sigma.as_ref().unwrap().iter().zip(r.sigma.as_ref().unwrap()).enumerate() {
            let want = cal.sigma_for(h, *s0, Some(x)).unwrap();
            assert!((s - want).abs() <= 1e-6 * want, "step {h}: {s} vs {want}");
        }
    }
}

#[test]
fn a_bad_or_mismatched_calibration_is_a_named_error() {
    let _guard = crate::common::serial();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("model");
    let cfg = tiny(Backbone::MobilenetV2, Decoder::Fc, LossKind::Nll, 32);
    save_model_dir(&cfg.init(&Device::flex()), &dir).unwrap();

    let cal_path = dir.join(CALIBRATION_FILE);
    std::fs::write(&cal_path, r#"{"version": 1, "steps": [{"map": {"scale": 1.0}}, {"map": {"scale": -1.0}}]}"#).unwrap();
    let e = TrainedModel::load(&dir).unwrap_err().to_string();
    assert!(e.contains("calibration.json") && e.contains("step 1") && e.contains("`scale`"), "{e}");
    std::fs::write(&cal_path, "{").unwrap();
    let e = TrainedModel::load(&dir).unwrap_err().to_string();
    assert!(e.contains("calibration.json") && e.contains("`json`"), "{e}");
    // Another horizon.
    SigmaCalibration::from_scales(&[1.0; 3]).unwrap().save(&cal_path).unwrap();
    let e = TrainedModel::load(&dir).unwrap_err().to_string();
    assert!(e.contains("calibration.json") && e.contains("`steps`") && e.contains("H = 4"), "{e}");
    let e = save_calibration(&dir, &SigmaCalibration::from_scales(&[1.0; 3]).unwrap()).unwrap_err().to_string();
    assert!(e.contains("model.json") && e.contains("`steps`"), "{e}");
    std::fs::remove_file(&cal_path).unwrap();
    let mut m = TrainedModel::load(&dir).unwrap();
    assert!(m.set_calibration(Some(SigmaCalibration::from_scales(&[1.0; 5]).unwrap())).is_err());
    assert!(m.calibration().is_none());

    // An Eq. 2 model predicts no σ̂: nothing to calibrate.
    let mse = tmp.path().join("mse");
    save_model_dir(&tiny(Backbone::MobilenetV2, Decoder::Fc, LossKind::Mse, 32).init(&Device::flex()), &mse).unwrap();
    let e = save_calibration(&mse, &SigmaCalibration::from_scales(&SCALES).unwrap()).unwrap_err().to_string();
    assert!(e.contains("`calibration`") && e.contains("Eq. 2"), "{e}");
    // A directory that is no model.
    assert!(save_calibration(&tmp.path().join("none"), &SigmaCalibration::from_scales(&SCALES).unwrap()).is_err());
}
