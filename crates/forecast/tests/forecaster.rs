//! The forecaster against the offline path (same predictions for the same model and times) and
//! its documented policies for bad frames.
#![allow(clippy::unwrap_used)]

use std::collections::HashMap;
use std::sync::Arc;

use actorcast_baselines::{LaneAssoc, LaneAssocConfig, LaneAssocMode, UkfBaseline};
use actorcast_forecast::{ForecastError, Forecaster, ForecasterConfig, SkipReason, TrackedActor, TrackerFrame};
use actorcast_scene::{
    ActorClass, ActorCovariates, CalibrationMethod, DVec2, Map, Predictor, SampleConfig, Scene, SigmaCalibration, TrackedState,
    extract_samples, step_errors,
};
use actorcast_sim::{SimConfig, World};
use actorcast_zoo::burn::tensor::Device;
use actorcast_zoo::{ModelConfig, TrainedModel};

fn sim_scene() -> Scene {
    let cfg = SimConfig { scenes: 1, seconds: 6.0, ..SimConfig::default() };
    World::generate(&cfg, 3).unwrap().remove(0).scene
}

/// Replays `scene` through a forecaster of `predictor` and compares every forecast with the
/// offline prediction of the sample at the same actor and step; returns how many were compared.
fn replay_matches_offline<P: Predictor>(scene: &Scene, predictor: P, tol: f64) -> usize {
    let k = predictor.history();
    let samples = extract_samples(scene, &SampleConfig { history: k, keep_static: true, ..SampleConfig::default() }).unwrap();
    let offline = predictor.predict_samples(scene, &samples).unwrap();
    let by_key: HashMap<(u64, usize), usize> = samples.iter().enumerate().map(|(i, s)| ((s.actor, s.step), i)).collect();
    let cfg = ForecasterConfig { keep_static: true, ..ForecasterConfig::default() };
    let mut f = Forecaster::new(Arc::clone(&scene.map), predictor, cfg).unwrap();
    assert_eq!(f.history(), k);
    let mut compared = 0;
    for frame in TrackerFrame::replay(scene) {
        let out = f.push(&frame).unwrap();
        for fc in &out.forecasts {
            let Some(&i) = by_key.get(&(fc.actor, out.step)) else { continue };
            let (a, b) = (&fc.prediction, &offline[i]);
            assert_eq!(a.points.len(), b.points.len());
            for (p, q) in a.points.iter().zip(&b.points) {
                assert!(p.distance(*q) <= tol, "actor {} step {}: {p} vs offline {q}", fc.actor, out.step);
            }
            for (w, p) in fc.points_world.iter().zip(&b.points) {
                assert!(w.distance(samples[i].frame.to_world(*p)) <= tol);
            }
            match (&a.sigma, &b.sigma) {
                (Some(x), Some(y)) => x.iter().zip(y).for_each(|(u, v)| assert!((u - v).abs() <= tol)),
                (None, None) => {}
                other => panic!("σ differs: {other:?}"),
            }
            compared += 1;
        }
    }
    compared
}

#[test]
fn baselines_forecast_live_exactly_as_offline() {
    let scene = sim_scene();
    let la = LaneAssoc::new(LaneAssocConfig::default(), LaneAssocMode::BestAligned).unwrap();
    assert!(replay_matches_offline(&scene, la, 1e-9) > 50);
    assert!(replay_matches_offline(&scene, UkfBaseline::default(), 1e-9) > 50);
}

#[test]
fn a_trained_model_forecasts_live_as_offline_with_its_history() {
    let scene = sim_scene();
    let cfg = ModelConfig { head_size: 32, ..ModelConfig::mobilenet_v2_nll(0.25, 32) };
    let device = Device::flex();
    let model = TrainedModel::from_net(cfg.init(&device), &device).unwrap();
    assert_eq!(model.history(), 5);
    assert!(replay_matches_offline(&scene, model, 1e-4) > 50);
}

#[test]
fn a_covariate_calibration_sees_the_same_neighbours_live_as_offline() {
    // The covariates (speed, acceleration, yaw rate, neighbours within 20 m) come from the scene the
    // forecaster assembles from its frames: they must equal the offline scene's.
    let scene = sim_scene();
    let cfg = ModelConfig { head_size: 32, ..ModelConfig::mobilenet_v2_nll(0.25, 32) };
    let device = Device::flex();
    let model = TrainedModel::from_net(cfg.init(&device), &device).unwrap();
    let samples = extract_samples(&scene, &SampleConfig { history: 5, horizon: cfg.horizon, ..SampleConfig::default() }).unwrap();
    let raw = model.predict_raw(&scene, &samples).unwrap();
    let steps = step_errors(samples.iter().zip(&raw)).unwrap();
    let cov: Vec<ActorCovariates> = samples.iter().map(|s| ActorCovariates::of(&scene, &s.input)).collect();
    assert!(cov.iter().any(|c| c.values()[3] != cov[0].values()[3]), "the neighbour counts differ between actors");
    let cal = SigmaCalibration::fit_errors_with_covariates(&steps, &cov, CalibrationMethod::Scaling).unwrap();
    let model = model.with_calibration(cal).unwrap();
    assert!(replay_matches_offline(&scene, model, 1e-4) > 50);
}

fn car(t: f64, x: f64, speed: f64) -> TrackedState {
    TrackedState::moving(t, DVec2::new(x, 0.0), DVec2::new(speed, 0.0))
}

fn frame(t: f64, actors: &[(u64, ActorClass, TrackedState)]) -> TrackerFrame {
    TrackerFrame { t, actors: actors.iter().map(|&(id, class, state)| TrackedActor { id, class, state }).collect() }
}

fn ukf_forecaster(history: usize) -> Forecaster<UkfBaseline> {
    Forecaster::new(Arc::new(Map::empty()), UkfBaseline::default(), ForecasterConfig { history, ..ForecasterConfig::default() }).unwrap()
}

#[test]
fn frames_out_of_order_duplicate_or_off_grid_are_rejected_and_change_nothing() {
    let mut f = ukf_forecaster(3);
    let v = ActorClass::Vehicle;
    f.push(&frame(10.0, &[(1, v, car(10.0, 0.0, 10.0))])).unwrap();
    f.push(&frame(10.1, &[(1, v, car(10.1, 1.0, 10.0))])).unwrap();
    let dup = f.push(&frame(10.1, &[(1, v, car(10.1, 1.0, 10.0))])).unwrap_err();
    assert!(matches!(dup, ForecastError::OutOfOrder { .. }), "{dup}");
    assert!(dup.to_string().contains("time order"), "{dup}");
    assert!(matches!(f.push(&frame(10.0, &[])).unwrap_err(), ForecastError::OutOfOrder { .. }));
    let off = f.push(&frame(10.15, &[(1, v, car(10.15, 1.5, 10.0))])).unwrap_err();
    assert!(matches!(off, ForecastError::OffGrid { .. }) && off.to_string().contains("field `t`"), "{off}");
    assert!(matches!(f.push(&frame(f64::NAN, &[])).unwrap_err(), ForecastError::NonFiniteTime(_)));
    // Nothing above changed the history: the next frame completes K = 3 (small clock jitter is fine).
    let out = f.push(&frame(10.201, &[(1, v, car(10.2, 2.0, 10.0))])).unwrap();
    assert_eq!(out.step, 2);
    assert_eq!(out.forecasts.len(), 1, "{:?}", out.skipped);
    assert!((out.forecasts[0].points_world[29].x - 32.0).abs() < 1e-6);
}

#[test]
fn a_gap_new_ids_and_bad_states_are_skipped_with_their_reason() {
    let mut f = ukf_forecaster(2);
    let (v, p) = (ActorClass::Vehicle, ActorClass::Pedestrian);
    let out = f.push(&frame(0.0, &[(1, v, car(0.0, 0.0, 10.0)), (2, p, car(0.0, 5.0, 1.0))])).unwrap();
    assert_eq!(out.skipped.len(), 2);
    assert_eq!(out.skipped[0].reason, SkipReason::TooLittleHistory { have: 1, need: 2 });
    assert_eq!(out.skipped[1].reason, SkipReason::Class(p));
    let mut nan = car(0.1, 9.0, 10.0);
    nan.velocity.x = f64::NAN;
    let parked = car(0.1, 20.0, 0.0);
    let out = f
        .push(&frame(
            0.1,
            &[(1, v, car(0.1, 1.0, 10.0)), (3, v, nan), (4, v, car(0.1, 30.0, 5.0)), (4, v, car(0.1, 31.0, 5.0)), (5, v, parked)],
        ))
        .unwrap();
    assert_eq!(out.forecasts.iter().map(|f| f.actor).collect::<Vec<_>>(), vec![1]);
    let reasons: Vec<(u64, String)> = out.skipped.iter().map(|s| (s.actor, s.reason.to_string())).collect();
    assert!(reasons[0].0 == 3 && reasons[0].1.contains("velocity.x"), "{reasons:?}");
    assert_eq!(out.skipped[1].reason, SkipReason::DuplicateId);
    assert!(matches!(out.skipped[2].reason, SkipReason::TooLittleHistory { have: 1, need: 2 }));
    // Actor 5 at rest: static once it has its history.
    let out = f.push(&frame(0.2, &[(1, v, car(0.2, 2.0, 10.0)), (5, v, car(0.2, 20.0, 0.0))])).unwrap();
    assert!(matches!(out.skipped[0].reason, SkipReason::Static { .. }), "{:?}", out.skipped);
    // Two frames missing: actor 1 needs K consecutive states again.
    let out = f.push(&frame(0.5, &[(1, v, car(0.5, 5.0, 10.0))])).unwrap();
    assert_eq!(out.step, 5);
    assert_eq!(out.skipped[0].reason, SkipReason::TooLittleHistory { have: 1, need: 2 });
    let out = f.push(&frame(0.6, &[(1, v, car(0.6, 6.0, 10.0))])).unwrap();
    assert_eq!(out.forecasts.len(), 1);
    // A state whose time is not the frame's is not stored.
    let out = f.push(&frame(0.7, &[(1, v, car(0.4, 7.0, 10.0))])).unwrap();
    assert!(out.skipped[0].reason.to_string().contains("field `t`"), "{:?}", out.skipped);
    // A reset starts a new grid: earlier times are accepted again.
    f.reset();
    assert_eq!(f.push(&frame(0.0, &[])).unwrap().step, 0);
}

#[test]
fn an_oracle_or_a_bad_config_is_refused() {
    let oracle = LaneAssoc::new(LaneAssocConfig::default(), LaneAssocMode::Oracle).unwrap();
    let e = Forecaster::new(Arc::new(Map::empty()), oracle, ForecasterConfig::default()).unwrap_err();
    assert!(matches!(e, ForecastError::NotCausal(_)) && e.to_string().contains("oracle"), "{e}");
    for cfg in [
        ForecasterConfig { dt: 0.0, ..ForecasterConfig::default() },
        ForecasterConfig { history: 0, ..ForecasterConfig::default() },
        ForecasterConfig { time_tolerance: 0.5, ..ForecasterConfig::default() },
        ForecasterConfig { static_max_speed: f64::NAN, ..ForecasterConfig::default() },
    ] {
        let e = Forecaster::new(Arc::new(Map::empty()), UkfBaseline::default(), cfg).unwrap_err();
        assert!(matches!(e, ForecastError::Config { .. }) && e.to_string().contains("field `"), "{e}");
    }
}

/// Predicts that every actor stays where it is, with σ = 1 m at every step.
struct StandStill;

impl Predictor for StandStill {
    fn name(&self) -> &str {
        "stand still"
    }

    fn predict(
        &self,
        _scene: &Scene,
        inputs: &[actorcast_scene::PredictorInput],
    ) -> Result<Vec<actorcast_scene::Prediction>, actorcast_scene::PredictError> {
        Ok(inputs
            .iter()
            .map(|_| actorcast_scene::Prediction { points: vec![DVec2::ZERO; 30], sigma: Some(vec![1.0; 30]), sigma_along_cross: None })
            .collect())
    }
}

#[test]
fn online_sigma_scales_each_forecast_by_the_errors_known_at_its_frame() {
    use actorcast_scene::{OnlinePooling, OnlineSigmaConfig};
    // Three cars at 2 m/s: the stand-still forecast made at frame j misses step h by 0.2 (h + 1) m,
    // known at frame j + h + 1. An adapter fed exactly those errors gives the expected factors, with
    // each pooling of the errors.
    for pooling in [OnlinePooling::PerStep, OnlinePooling::Scene, OnlinePooling::Partial] {
        online_sigma_case(OnlineSigmaConfig { pooling, ..OnlineSigmaConfig::default() });
    }
}

fn online_sigma_case(cfg: actorcast_scene::OnlineSigmaConfig) {
    use actorcast_scene::{OnlinePooling, OnlineSigma, OnlineSigmaConfig};
    let mut online =
        Forecaster::new(Arc::new(Map::empty()), StandStill, ForecasterConfig { online_sigma: Some(cfg), ..ForecasterConfig::default() })
            .unwrap();
    let mut plain = Forecaster::new(Arc::new(Map::empty()), StandStill, ForecasterConfig::default()).unwrap();
    let mut want = OnlineSigma::new(30, cfg).unwrap();
    let mut adapted = 0;
    for s in 0..60usize {
        let t = s as f64 * 0.1;
        let f = frame(
            t,
            &[
                (1, ActorClass::Vehicle, car(t, 2.0 * t, 2.0)),
                (2, ActorClass::Vehicle, car(t, 50.0 + 2.0 * t, 2.0)),
                (3, ActorClass::Vehicle, car(t, -40.0 + 2.0 * t, 2.0)),
            ],
        );
        // The errors due at frame s: step h of the forecasts made at frame s − h − 1, one per car.
        for h in 0..30 {
            if s > h {
                for _ in 0..3 {
                    want.observe(h, 0.2 * (h + 1) as f64, 1.0).unwrap();
                }
            }
        }
        let a = online.push(&f).unwrap();
        let b = plain.push(&f).unwrap();
        assert_eq!(a.forecasts.len(), 3);
        for (x, y) in a.forecasts.iter().zip(&b.forecasts) {
            assert_eq!(x.points_world, y.points_world, "positions are never changed");
            assert_eq!(y.sigma.as_deref(), Some(&[1.0; 30][..]), "no adaptation without the option");
            let sx = x.sigma.as_ref().unwrap();
            assert_eq!(x.prediction.sigma.as_ref(), Some(sx));
            for (h, v) in sx.iter().enumerate() {
                let f = want.factor(h);
                assert!((v - f).abs() < 1e-12, "frame {s} step {h}: σ {v} vs expected {f}");
            }
            adapted += usize::from(sx[0] != 1.0);
        }
    }
    assert!(adapted > 100, "{adapted}");
    assert_eq!(online.online_sigma().unwrap().count(0), 177);
    if cfg.pooling == OnlinePooling::PerStep {
        // Step 0's factor after 59 frames: the errors are 0.2 m for σ 1, so it has shrunk well below 1.
        assert!(want.factor(0) < 0.3);
    } else if cfg.pooling == OnlinePooling::Scene {
        // One factor for the scene, from the errors of every step (0.2 m … 6 m for σ 1).
        assert_eq!(want.factor(0), want.factor(29));
        assert!(want.factor(0) > 0.3 && want.factor(0) < 4.0, "{}", want.factor(0));
    } else {
        // Step 0's 177 errors of its own pull it below the scene's factor.
        assert!(want.factor(0) < want.factor(29), "{} {}", want.factor(0), want.factor(29));
    }
    // reset forgets the scene.
    online.reset();
    assert_eq!(online.online_sigma().unwrap().count(0), 0);
    let bad = ForecasterConfig { online_sigma: Some(OnlineSigmaConfig { min_errors: 0, ..cfg }), ..ForecasterConfig::default() };
    let e = Forecaster::new(Arc::new(Map::empty()), StandStill, bad).unwrap_err();
    assert!(e.to_string().contains("online_sigma") && e.to_string().contains("min_errors"), "{e}");
}

#[test]
fn a_deployment_scales_sigma_by_the_scenes_before_and_counts_a_scene_when_it_ends() {
    use actorcast_scene::{DeploymentSigma, DeploymentSigmaConfig};
    // Two cars at 2 m/s forecast standing still for 40 frames (a scene): step h's errors are
    // 0.2 (h + 1) m for σ 1. The first scene's σ is the predictor's; after `reset` (the scene ends),
    // every σ at step h is the factor of those errors, the same a deployment fed them by hand gives.
    let cfg = DeploymentSigmaConfig::default();
    let mut f = Forecaster::new(
        Arc::new(Map::empty()),
        StandStill,
        ForecasterConfig { deployment_sigma: Some(cfg), ..ForecasterConfig::default() },
    )
    .unwrap();
    let mut want = DeploymentSigma::new(30, cfg).unwrap();
    let scene = |f: &mut Forecaster<StandStill>, want: Option<&mut DeploymentSigma>| -> Vec<Vec<f64>> {
        let mut sigmas = Vec::new();
        let mut want = want;
        for s in 0..40usize {
            let t = s as f64 * 0.1;
            let out = f
                .push(&frame(t, &[(1, ActorClass::Vehicle, car(t, 2.0 * t, 2.0)), (2, ActorClass::Vehicle, car(t, 30.0 + 2.0 * t, 2.0))]))
                .unwrap();
            if let Some(w) = want.as_deref_mut() {
                for h in (0..30).filter(|&h| s > h) {
                    for _ in 0..2 {
                        w.observe(h, 0.2 * (h + 1) as f64, 1.0).unwrap();
                    }
                }
            }
            sigmas.extend(out.forecasts.into_iter().map(|fc| fc.sigma.unwrap()));
        }
        sigmas
    };
    let first = scene(&mut f, Some(&mut want));
    assert!(first.iter().all(|s| s == &vec![1.0; 30]), "no scene has ended yet");
    assert_eq!(f.deployment().unwrap().scenes(), 0);
    f.reset();
    want.end_scene();
    // The forecaster fed the errors a vehicle knew, against σ as given (to the rounding of the
    // distances between world positions).
    let got = f.deployment().unwrap();
    assert_eq!(got.scenes(), 1);
    for h in 0..30 {
        assert_eq!(got.count(h), want.count(h), "step {h}");
        assert!((got.factor(h) - want.factor(h)).abs() < 1e-9, "step {h}: {} vs {}", got.factor(h), want.factor(h));
    }
    let second = scene(&mut f, None);
    for s in &second {
        for (h, v) in s.iter().enumerate() {
            assert!((v - want.factor(h)).abs() < 1e-9, "step {h}: σ {v} vs {}", want.factor(h));
        }
    }
    assert!(want.factor(0) < 0.5 && want.factor(29) > 1.5, "{} {}", want.factor(0), want.factor(29));
    // Handed back with the second scene counted; a forecaster given it carries it on.
    let state = f.take_deployment().unwrap();
    assert_eq!(state.scenes(), 2);
    let mut g = Forecaster::new(Arc::new(Map::empty()), StandStill, ForecasterConfig::default()).unwrap();
    g.set_deployment(Some(state.clone()));
    let third = scene(&mut g, None);
    assert!((third[0][29] - state.factor(29)).abs() < 1e-12);
    let bad = ForecasterConfig { deployment_sigma: Some(DeploymentSigmaConfig { min_errors: 0, ..cfg }), ..ForecasterConfig::default() };
    assert!(Forecaster::new(Arc::new(Map::empty()), StandStill, bad).unwrap_err().to_string().contains("deployment_sigma"));
}
