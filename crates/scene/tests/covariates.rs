//! Actor covariates of the σ̂ recalibration (beyond the paper): hand-computed covariates, a fit that
//! finds a known dependence, application through `Calibrated`, save / load and named errors.
#![allow(clippy::unwrap_used)]

mod common;

use common::{Fixed, field_of};

use std::sync::Arc;

use actorcast_scene::{
    ActorClass, ActorCovariates, COVARIATE_NAMES, Calibrated, CalibrationMethod, DVec2, Map, Predictor, PredictorInput, Scene, SceneMeta,
    SigmaCalibration, TimeGrid, Track, TrackedState, calibration_error,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

fn at(t: f64, position: DVec2, velocity: DVec2) -> TrackedState {
    TrackedState::moving(t, position, velocity)
}

/// Four tracks over 3 steps: the actor (track 0) at the origin at 8 m/s, accelerating at 2 m/s² and
/// turning at 0.3 rad/s; one neighbour 10 m away, one 25 m away, one 10 m away but only tracked at
/// steps 0 and 2.
fn scene() -> Scene {
    let map = Map::new(vec![], vec![], vec![], vec![]).unwrap();
    let actor = TrackedState { acceleration: DVec2::new(2.0, 0.5), yaw_rate: -0.3, ..at(0.1, DVec2::ZERO, DVec2::new(8.0, 0.0)) };
    let track = |id, states: Vec<Option<TrackedState>>| Track { id, class: ActorClass::Vehicle, first_step: 0, states };
    let near = |t: f64| Some(at(t, DVec2::new(6.0, 8.0), DVec2::ZERO));
    let far = |t: f64| Some(at(t, DVec2::new(25.0, 0.0), DVec2::ZERO));
    let gap = |t: f64| Some(at(t, DVec2::new(0.0, -10.0), DVec2::ZERO));
    let tracks = vec![
        track(
            1,
            vec![
                Some(at(0.0, DVec2::new(-0.8, 0.0), DVec2::new(8.0, 0.0))),
                Some(actor),
                Some(at(0.2, DVec2::new(0.8, 0.0), DVec2::new(8.0, 0.0))),
            ],
        ),
        track(2, vec![near(0.0), near(0.1), near(0.2)]),
        track(3, vec![far(0.0), far(0.1), far(0.2)]),
        track(4, vec![gap(0.0), None, gap(0.2)]),
    ];
    Scene::new("cov", Arc::new(map), tracks, TimeGrid::hz10(0.0, 3), SceneMeta::default()).unwrap()
}

fn input(scene: &Scene) -> PredictorInput {
    PredictorInput::at(scene, 0, 1, 2).unwrap()
}

#[test]
fn covariates_are_computed_from_the_state_and_the_neighbours_at_the_same_step() {
    let s = scene();
    let x = ActorCovariates::of(&s, &input(&s));
    let want = [8f64.ln_1p(), 2f64.ln_1p(), 3f64.ln_1p(), 1f64.ln_1p()];
    for (k, (got, w)) in x.values().iter().zip(want).enumerate() {
        assert!((got - w).abs() < 1e-12, "{}: {got} vs {w}", COVARIATE_NAMES[k]);
    }
    // At step 2 the gapped neighbour is back within 20 m.
    let later = PredictorInput::at(&s, 0, 2, 2).unwrap();
    assert!((ActorCovariates::of(&s, &later).values()[3] - 2f64.ln_1p()).abs() < 1e-12);
    assert!(ActorCovariates::from_values([1.0, f64::NAN, 0.0, 0.0]).is_err());
}

/// Per-step pairs and covariates of `n` actors whose error scale is 0.4·(1 + speed)^0.8 (σ̂ = 1 for all)
/// over `horizon` steps.
fn speed_dependent(n: usize, seed: u64, horizon: usize) -> (Vec<Vec<(f64, f64)>>, Vec<ActorCovariates>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut steps = vec![Vec::with_capacity(n); horizon];
    let mut cov = Vec::with_capacity(n);
    for _ in 0..n {
        let speed: f64 = rng.random_range(0.0..15.0);
        let neighbours: f64 = rng.random_range(0.0..6.0_f64).floor();
        cov.push(ActorCovariates::from_values([speed.ln_1p(), rng.random_range(0.0..1.0), 0.2, neighbours.ln_1p()]).unwrap());
        let scale = 0.4 * (1.0 + speed).powf(0.8);
        for (h, st) in steps.iter_mut().enumerate() {
            let d: f64 = Normal::new(0.0, scale * (1.0 + h as f64)).unwrap().sample(&mut rng);
            st.push((d.abs(), 1.0));
        }
    }
    (steps, cov)
}

fn nll(pairs: &[(f64, f64)]) -> f64 {
    pairs.iter().map(|&(d, s)| s.ln() + d * d / (2.0 * s * s) + 0.5 * (std::f64::consts::PI / 2.0).ln()).sum::<f64>() / pairs.len() as f64
}

#[test]
fn a_speed_dependent_error_scale_is_found_and_carries_over_to_held_out_actors() {
    let (fit_on, cov) = speed_dependent(4000, 1, 3);
    let (held, held_cov) = speed_dependent(4000, 2, 3);
    let with = SigmaCalibration::fit_errors_with_covariates(&fit_on, &cov, CalibrationMethod::Quantile).unwrap();
    let without = SigmaCalibration::fit_errors(&fit_on, CalibrationMethod::Quantile).unwrap();
    assert!(with.needs_covariates() && !without.needs_covariates());
    for (h, pairs) in held.iter().enumerate() {
        let a: Vec<(f64, f64)> = pairs.iter().zip(&held_cov).map(|(&(d, s), x)| (d, with.sigma_for(h, s, Some(x)).unwrap())).collect();
        let b: Vec<(f64, f64)> = pairs.iter().map(|&(d, s)| (d, without.sigma(h, s).unwrap())).collect();
        // Both are calibrated on the pool; only the covariate map tells slow from fast actors.
        assert!(calibration_error(&a) < 0.02, "step {h}: {}", calibration_error(&a));
        assert!(nll(&a) < nll(&b) - 0.15, "step {h}: NLL {} with, {} without", nll(&a), nll(&b));
    }
    // The slope on speed is positive and the others near zero; the fit stats keep the raw error.
    let m = with.covariates().unwrap();
    assert!(m.beta.iter().all(|b| b[0] > 0.5 && b[1].abs() < 0.1 && b[3].abs() < 0.1), "{:?}", m.beta);
    for (st, pairs) in with.steps().iter().zip(&fit_on) {
        assert_eq!(st.fit.unwrap().raw_error, calibration_error(pairs));
    }
    // Monotone in σ̂ for fixed covariates.
    let x = held_cov[0];
    let mut last = 0.0;
    for k in 1..200 {
        let s = with.sigma_for(1, k as f64 * 0.05, Some(&x)).unwrap();
        assert!(s > last);
        last = s;
    }
}

#[test]
fn a_covariate_map_round_trips_and_old_files_still_load() {
    let (steps, cov) = speed_dependent(600, 3, 2);
    let cal = SigmaCalibration::fit_errors_with_covariates(&steps, &cov, CalibrationMethod::default()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("calibration.json");
    cal.save(&path).unwrap();
    assert_eq!(SigmaCalibration::load(&path).unwrap(), cal);
    // Version 1 (no covariates) still loads; a version 1 file cannot carry covariates.
    let v1 = SigmaCalibration::from_json(r#"{"version": 1, "steps": [{"map": {"scale": 2.0}}]}"#).unwrap();
    assert_eq!(v1.sigma(0, 1.0).unwrap(), 2.0);
    let text = std::fs::read_to_string(&path).unwrap();
    let e = SigmaCalibration::from_json(&text.replacen("\"version\": 2", "\"version\": 1", 1)).unwrap_err();
    assert_eq!(field_of(e), "covariates");
    // Covariates this version does not compute, and slopes for another horizon, are refused by name.
    let e = SigmaCalibration::from_json(&text.replacen("ln1p_speed", "speed", 1)).unwrap_err();
    assert_eq!(field_of(e), "names");
    let mut json: serde_json::Value = serde_json::from_str(&text).unwrap();
    json["covariates"]["beta"].as_array_mut().unwrap().pop();
    let e = SigmaCalibration::from_json(&json.to_string()).unwrap_err();
    assert_eq!(field_of(e), "beta");
    let mut json: serde_json::Value = serde_json::from_str(&text).unwrap();
    json["covariates"]["sd"][2] = serde_json::json!(0.0);
    assert_eq!(field_of(SigmaCalibration::from_json(&json.to_string()).unwrap_err()), "sd");
}

#[test]
fn fits_reject_covariates_that_do_not_match_the_errors() {
    let (steps, cov) = speed_dependent(50, 4, 2);
    let e = SigmaCalibration::fit_errors_with_covariates(&steps, &cov[..49], CalibrationMethod::Scaling).unwrap_err();
    assert!(e.to_string().contains("50 errors for 49 covariate rows"), "{e}");
    let e = SigmaCalibration::fit_errors_with_covariates(&steps, &[], CalibrationMethod::Scaling).unwrap_err();
    assert!(e.to_string().contains("no actors"), "{e}");
}

#[test]
fn calibrated_computes_the_covariates_from_the_scene() {
    let s = scene();
    let (steps, cov) = speed_dependent(800, 5, 2);
    let cal = SigmaCalibration::fit_errors_with_covariates(&steps, &cov, CalibrationMethod::Scaling).unwrap();
    let inp = input(&s);
    let got = Calibrated::new(Fixed, cal.clone()).predict(&s, std::slice::from_ref(&inp)).unwrap();
    let x = ActorCovariates::of(&s, &inp);
    let want = [cal.sigma_for(0, 1.0, Some(&x)).unwrap(), cal.sigma_for(1, 1.0, Some(&x)).unwrap()];
    assert_eq!(got[0].sigma.as_deref(), Some(&want[..]));
    // Without covariates the map refuses to guess, naming what is missing (and leaves σ̂ alone).
    let mut p = Fixed.predict(&s, &[inp]).unwrap().remove(0);
    let e = cal.apply(&mut p).unwrap_err();
    assert_eq!(field_of(e), "covariates");
    assert_eq!(p.sigma, Some(vec![1.0, 1.0]));
}
