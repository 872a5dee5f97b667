//! The three baselines on synthetic scenes with known answers.
#![allow(clippy::unwrap_used)]

use std::f64::consts::FRAC_PI_2;
use std::sync::Arc;

use actorcast_baselines::*;
use actorcast_scene::{
    ActorClass, ActorFrame, DVec2, Lane, Map, Prediction, Predictor, PredictorInput, Sample, SampleConfig, Scene, SceneMeta, TimeGrid,
    Track, TrackedState, extract_samples,
};

fn state(t: f64, pos: DVec2, heading: f64, speed: f64, yaw_rate: f64) -> TrackedState {
    TrackedState {
        t,
        position: pos,
        velocity: DVec2::from_angle(heading) * speed,
        acceleration: DVec2::ZERO,
        heading,
        yaw_rate,
        length: 4.5,
        width: 1.9,
        covariance: None,
    }
}

fn lane(id: u64, centerline: Vec<DVec2>, successors: Vec<u64>) -> Lane {
    Lane { id, centerline, successors, ..Default::default() }
}

/// One actor whose ground truth is `truth(t) -> (position, heading)`, tracked with speed `speed` and
/// yaw rate `yaw_rate`, for 40 steps; returns the scene and its first sample (t_j = 0.4 s, H = 30).
fn scene_with(map: Map, speed: f64, yaw_rate: f64, truth: impl Fn(f64) -> (DVec2, f64)) -> (Scene, Sample) {
    let states = (0..40)
        .map(|k| {
            let t = k as f64 * 0.1;
            let (p, h) = truth(t - 0.4);
            Some(state(t, p, h, speed, yaw_rate))
        })
        .collect();
    let track = Track { id: 1, class: ActorClass::Vehicle, first_step: 0, states };
    let scene = Scene::new("synthetic", Arc::new(map), vec![track], TimeGrid::hz10(0.0, 40), SceneMeta::default()).unwrap();
    let samples = extract_samples(&scene, &SampleConfig { keep_static: true, ..Default::default() }).unwrap();
    let first = samples[0].clone();
    assert_eq!(first.step, 4);
    (scene, first)
}

fn err_at(p: &Prediction, s: &Sample, h: usize) -> f64 {
    p.points[h - 1].distance(s.future[h - 1])
}

/// Lane-assoc without the poor-association gate: these scenes test path following, and several give
/// the tracker a yaw rate of 0 on a curve on purpose (the gate would fall back there, see
/// `poor_association_gate_uses_the_yaw_rate`).
fn lane_assoc(mode: LaneAssocMode) -> LaneAssoc {
    LaneAssoc::new(LaneAssocConfig { max_kinematic_distance: 0.0, ..Default::default() }, mode).unwrap()
}

fn predict(p: &dyn Predictor, scene: &Scene, s: &Sample) -> Prediction {
    let out = p.predict_samples(scene, std::slice::from_ref(s)).unwrap();
    assert_eq!(out.len(), 1);
    out[0].validate(30).unwrap();
    out.into_iter().next().unwrap()
}

#[test]
fn straight_lane_constant_speed() {
    // A lane along +x with 10 m vertices; actor on it at 12 m/s.
    let map =
        Map::new(vec![], vec![], vec![lane(1, (0..=60).map(|i| DVec2::new(-100.0 + 10.0 * i as f64, 0.0)).collect(), vec![])], vec![])
            .unwrap();
    let (scene, s) = scene_with(map, 12.0, 0.0, |t| (DVec2::new(12.0 * t, 0.0), 0.0));
    let ukf = predict(&UkfBaseline::default(), &scene, &s);
    assert!(err_at(&ukf, &s, 30) < 1e-9, "UKF {}", err_at(&ukf, &s, 30));
    for mode in [LaneAssocMode::Oracle, LaneAssocMode::BestAligned] {
        let la = lane_assoc(mode);
        let p = predict(&la, &scene, &s);
        let e = err_at(&p, &s, 30);
        eprintln!("straight lane, {mode:?}: {e:.2e} m at 3 s");
        assert!(e < 0.05, "{mode:?}: {e} m at 3 s");
        let (_, info) = la.predict_one(&scene.map, &s, 0.1);
        assert_eq!(info.lane, Some(1));
        assert!(info.fallback.is_none());
    }
    assert_eq!(lane_assoc(LaneAssocMode::Oracle).name(), "Lane-assoc (oracle)");
    assert_eq!(lane_assoc(LaneAssocMode::BestAligned).name(), "Lane-assoc");
}

/// A lane that runs straight along +x to the origin, turns left on a quarter circle of radius `r`
/// (1° vertices) and continues straight along +y.
fn quarter_circle_map(r: f64) -> Map {
    let approach = lane(1, vec![DVec2::new(-50.0, 0.0), DVec2::new(0.0, 0.0)], vec![2]);
    let arc =
        lane(2, (0..=90).map(|d| DVec2::new(r * (d as f64).to_radians().sin(), r - r * (d as f64).to_radians().cos())).collect(), vec![3]);
    let exit = lane(3, vec![DVec2::new(r, r), DVec2::new(r, r + 100.0)], vec![]);
    Map::new(vec![], vec![], vec![approach, arc, exit], vec![]).unwrap()
}

#[test]
fn quarter_circle_lane_constant_speed() {
    let (r, v) = (25.0, 8.0);
    // Ground truth on the circle from the arc's start; the tracker reports zero yaw rate (it has
    // not caught the turn), so the UKF drives straight on.
    let truth = |t: f64| {
        let phi = (v * t / r).max(0.0);
        if t < 0.0 { (DVec2::new(v * t, 0.0), 0.0) } else { (DVec2::new(r * phi.sin(), r - r * phi.cos()), phi) }
    };
    let (scene, s) = scene_with(quarter_circle_map(r), v, 0.0, truth);
    assert_eq!(s.current.position, DVec2::ZERO);
    let ukf = predict(&UkfBaseline::default(), &scene, &s);
    let e_ukf = err_at(&ukf, &s, 30);
    // Straight 24 m vs 24 m of arc on R = 25 m: chord error ≈ 2R·sin²(φ/2)·… ≈ 10 m.
    assert!(e_ukf > 5.0, "UKF {e_ukf}");
    for mode in [LaneAssocMode::Oracle, LaneAssocMode::BestAligned] {
        let p = predict(&lane_assoc(mode), &scene, &s);
        let e = err_at(&p, &s, 30);
        let ade: f64 = (1..=30).map(|h| err_at(&p, &s, h)).sum::<f64>() / 30.0;
        // Bound: 0.25 m at 3 s (pure pursuit on a circle is exact from a tangent start; what is left
        // is the 1° polygon and the entry from the straight approach lane's lookahead).
        eprintln!("quarter circle, {mode:?}: {e:.3} m at 3 s, ADE {ade:.3} m; UKF {e_ukf:.2} m at 3 s");
        assert!(e < 0.25, "{mode:?}: {e} m at 3 s (UKF {e_ukf})");
        assert!(ade < 0.15, "{mode:?}: ADE {ade}");
    }
}

/// A linear model that ignores the state and predicts straight ahead at `v` m/s.
fn straight_ahead_model(v: f64) -> LinearBaseline {
    LinearBaseline {
        horizon: 30,
        ridge: 0.0,
        history_steps: 0,
        train_samples: 1,
        feature_mean: vec![0.0; 3],
        feature_scale: vec![1.0; 3],
        weights: vec![vec![0.0; 3]; 60],
        bias: (0..60).map(|o| if o % 2 == 0 { v * 0.1 * (o / 2 + 1) as f64 } else { 0.0 }).collect(),
    }
}

#[test]
fn learned_progress_follows_the_lane_at_the_models_distances() {
    // Truth drives the quarter circle at 8 m/s; the tracker under-reports 4 m/s. The constant-speed
    // lane-assoc falls 12 m behind; with the linear model's progress (straight ahead at 8 m/s) it
    // follows the circle at the right distance.
    let (r, v) = (25.0, 8.0);
    let truth = |t: f64| {
        let phi = (v * t / r).max(0.0);
        if t < 0.0 { (DVec2::new(v * t, 0.0), 0.0) } else { (DVec2::new(r * phi.sin(), r - r * phi.cos()), phi) }
    };
    let (scene, s) = scene_with(quarter_circle_map(r), 4.0, 0.0, truth);
    let slow = predict(&lane_assoc(LaneAssocMode::BestAligned), &scene, &s);
    assert!(err_at(&slow, &s, 30) > 10.0, "constant speed: {}", err_at(&slow, &s, 30));
    for mode in [LaneAssocMode::Oracle, LaneAssocMode::BestAligned] {
        let la = lane_assoc(mode).with_progress(straight_ahead_model(v)).with_label("Lane-assoc (learned progress)");
        assert_eq!(la.name(), "Lane-assoc (learned progress)");
        let p = predict(&la, &scene, &s);
        let e = err_at(&p, &s, 30);
        eprintln!("learned progress, {mode:?}: {e:.3} m at 3 s");
        assert!(e < 0.25, "{mode:?}: {e} m at 3 s");
        // The approach lane or the arc (both start at the actor).
        let (_, info) = la.predict_one(&scene.map, &s, 0.1);
        assert!(matches!(info.lane, Some(1 | 2)) && info.fallback.is_none(), "{info:?}");
    }
    // No lane to follow: the model's own prediction. A model predicting no motion: stationary.
    let empty = Map::new(vec![], vec![], vec![], vec![]).unwrap();
    let (scene, s) = scene_with(empty, 4.0, 0.0, |t| (DVec2::new(4.0 * t, 0.0), 0.0));
    let la = lane_assoc(LaneAssocMode::BestAligned).with_progress(straight_ahead_model(8.0));
    let p = predict(&la, &scene, &s);
    assert_eq!(p.points, straight_ahead_model(8.0).predict_input(&s).unwrap());
    assert_eq!(la.predict_one(&scene.map, &s, 0.1).1.fallback, Some(FallbackReason::NoLaneInRadius));
    let still = lane_assoc(LaneAssocMode::BestAligned).with_progress(straight_ahead_model(0.0));
    let (p, info) = still.predict_one(&scene.map, &s, 0.1);
    assert!(p.points.iter().all(|q| *q == DVec2::ZERO));
    assert_eq!(info.fallback, Some(FallbackReason::Stationary));
}

#[test]
fn branching_oracle_and_best_aligned() {
    // Lane 1 along +x to the origin, then straight (lane 2) or a right turn of radius 15 m (lane 3).
    let r = 15.0;
    let straight = lane(2, vec![DVec2::ZERO, DVec2::new(100.0, 0.0)], vec![]);
    let right =
        lane(3, (0..=90).map(|d| DVec2::new(r * (d as f64).to_radians().sin(), -r + r * (d as f64).to_radians().cos())).collect(), vec![4]);
    let exit = lane(4, vec![DVec2::new(r, -r), DVec2::new(r, -r - 100.0)], vec![]);
    let approach = lane(1, vec![DVec2::new(-30.0, 0.0), DVec2::new(-10.0, 0.0), DVec2::ZERO], vec![2, 3]);
    let map = Map::new(vec![], vec![], vec![approach, straight, right, exit], vec![]).unwrap();
    let v = 6.0;
    // The actor is 6 m before the junction and turns right.
    let truth = |t: f64| {
        let s = v * t - 6.0;
        if s < 0.0 {
            (DVec2::new(s, 0.0), 0.0)
        } else {
            let phi = (s / r).min(FRAC_PI_2);
            (DVec2::new(r * phi.sin(), -r + r * phi.cos()), -phi)
        }
    };
    let (scene, s) = scene_with(map, v, 0.0, truth);
    let oracle = lane_assoc(LaneAssocMode::Oracle);
    let honest = lane_assoc(LaneAssocMode::BestAligned);
    let (po, io) = oracle.predict_one(&scene.map, &s, 0.1);
    let (ph, ih) = honest.predict_one(&scene.map, &s, 0.1);
    // Both see the two branches (plus the successors' own paths).
    assert!(io.candidates >= 2 && ih.candidates == io.candidates);
    let ade = |p: &Prediction| (1..=30).map(|h| err_at(p, &s, h)).sum::<f64>() / 30.0;
    assert!(ade(&po) < 0.6, "oracle ADE {}", ade(&po));
    // The honest choice follows the straightest path and so misses the turn.
    assert!(ade(&ph) > ade(&po) + 1.0, "honest {} vs oracle {}", ade(&ph), ade(&po));
    assert!(ph.points[29].y.abs() < 0.5 && ph.points[29].x > 15.0, "honest goes straight: {:?}", ph.points[29]);
}

#[test]
fn fallbacks_no_lane_wrong_direction_lane_end_and_zero_speed() {
    // No lane at all: CTRA fallback = the UKF prediction.
    let truth = |t: f64| (DVec2::new(10.0 * t, 0.0), 0.0);
    let (scene, s) = scene_with(Map::empty(), 10.0, 0.0, truth);
    let (p, info) = lane_assoc(LaneAssocMode::BestAligned).predict_one(&scene.map, &s, 0.1);
    assert_eq!(info.fallback, Some(FallbackReason::NoLaneInRadius));
    assert_eq!(p, UkfBaseline::default().predict_one(&s, 0.1));
    // Only an opposite-direction lane nearby: not associated.
    let opposite = Map::new(vec![], vec![], vec![lane(9, vec![DVec2::new(100.0, 3.0), DVec2::new(-100.0, 3.0)], vec![])], vec![]).unwrap();
    let (scene, s) = scene_with(opposite, 10.0, 0.0, truth);
    let (_, info) = lane_assoc(LaneAssocMode::Oracle).predict_one(&scene.map, &s, 0.1);
    assert_eq!(info.fallback, Some(FallbackReason::HeadingGate));
    // A lane ending 10 m ahead without successors: continue straight past its end.
    let short = Map::new(vec![], vec![], vec![lane(5, vec![DVec2::new(-20.0, 0.0), DVec2::new(10.0, 0.0)], vec![])], vec![]).unwrap();
    let (scene, s) = scene_with(short, 10.0, 0.0, truth);
    let la = lane_assoc(LaneAssocMode::BestAligned);
    let p = predict(&la, &scene, &s);
    assert!(err_at(&p, &s, 30) < 0.05, "{}", err_at(&p, &s, 30));
    // Zero speed: stationary at the origin of the actor frame.
    let (scene, s) = scene_with(quarter_circle_map(20.0), 0.0, 0.0, |_| (DVec2::new(-5.0, 0.0), 0.0));
    let mut ks = s.clone();
    ks.is_static = true;
    let (p, info) = la.predict_one(&scene.map, &ks, 0.1);
    assert_eq!(info.fallback, Some(FallbackReason::Stationary));
    assert!(p.points.iter().all(|q| *q == DVec2::ZERO));
    assert_eq!(p.points.len(), 30);
    // A reversing actor falls back too, and a sample without a future gets the configured horizon.
    let mut rev = s.clone();
    rev.current.velocity = DVec2::new(-3.0, 0.0);
    rev.future.clear();
    rev.future_headings.clear();
    let (p, info) = la.predict_one(&scene.map, &rev, 0.1);
    assert_eq!(info.fallback, Some(FallbackReason::Reversing));
    assert_eq!(p.points.len(), 30);
    assert!(p.points.iter().all(|q| q.is_finite()) && p.points[29].x < -8.0);
    // Non-finite state: no panic, stationary.
    let mut nan = s.clone();
    nan.current.velocity = DVec2::new(f64::NAN, 0.0);
    assert!(la.predict_one(&scene.map, &nan, 0.1).0.points.iter().all(|q| q.is_finite()));
}

#[test]
fn lateral_offset_converges_or_is_kept() {
    // The actor drives 1.2 m left of the lane centerline and stays there.
    let map = Map::new(vec![], vec![], vec![lane(1, vec![DVec2::new(-50.0, 0.0), DVec2::new(300.0, 0.0)], vec![])], vec![]).unwrap();
    let (scene, s) = scene_with(map, 10.0, 0.0, |t| (DVec2::new(10.0 * t, 1.2), 0.0));
    let snap = LaneAssoc::new(LaneAssocConfig { keep_lateral_offset: false, ..Default::default() }, LaneAssocMode::BestAligned).unwrap();
    let (p, info) = snap.predict_one(&scene.map, &s, 0.1);
    // Without keep_lateral_offset pure pursuit converges onto the centerline (y → −1.2 in the actor
    // frame), unless the poor-association gate sees that the actor does not converge.
    if info.fallback.is_none() {
        assert!((p.points[29].y + 1.2).abs() < 0.2, "{:?}", p.points[29]);
    }
    let snap = LaneAssoc::new(
        LaneAssocConfig { keep_lateral_offset: false, max_kinematic_distance: 0.0, ..Default::default() },
        LaneAssocMode::BestAligned,
    )
    .unwrap();
    let (p, _) = snap.predict_one(&scene.map, &s, 0.1);
    assert!((p.points[29].y + 1.2).abs() < 0.2, "{:?}", p.points[29]);
    // Default: the offset is kept.
    let (p, info) = LaneAssoc::new(LaneAssocConfig::default(), LaneAssocMode::BestAligned).unwrap().predict_one(&scene.map, &s, 0.1);
    assert!(info.fallback.is_none() && err_at(&p, &s, 30) < 0.05, "{:?} {info:?}", p.points[29]);
    // A decaying offset ends between the two.
    let decay = LaneAssoc::new(
        LaneAssocConfig { lateral_offset_decay_s: 1.0, max_kinematic_distance: 0.0, ..Default::default() },
        LaneAssocMode::BestAligned,
    )
    .unwrap();
    let (p, _) = decay.predict_one(&scene.map, &s, 0.1);
    assert!(p.points[29].y < -0.5 && p.points[29].y > -1.2, "{:?}", p.points[29]);
}

#[test]
fn poor_association_gate_uses_the_yaw_rate() {
    // The quarter circle at 8 m/s: a tracker yaw rate of 0 says "straight on", which no lane does
    // over 2 s → poor association, the fallback (CTRA) prediction; the yaw rate of the turn (v / R)
    // agrees with the arc → the lane is followed.
    let (r, v) = (25.0, 8.0);
    let truth = |t: f64| {
        let phi = (v * t / r).max(0.0);
        if t < 0.0 { (DVec2::new(v * t, 0.0), 0.0) } else { (DVec2::new(r * phi.sin(), r - r * phi.cos()), phi) }
    };
    let la = LaneAssoc::new(LaneAssocConfig::default(), LaneAssocMode::BestAligned).unwrap();
    let (_, s) = scene_with(quarter_circle_map(r), v, 0.0, truth);
    let (p, info) = la.predict_one(&quarter_circle_map(r), &s, 0.1);
    assert_eq!(info.fallback, Some(FallbackReason::PoorAssociation));
    assert_eq!(p, UkfBaseline::default().predict_one(&s, 0.1));
    let (scene, s) = scene_with(quarter_circle_map(r), v, v / r, truth);
    for mode in [LaneAssocMode::BestAligned, LaneAssocMode::Oracle] {
        let la = LaneAssoc::new(LaneAssocConfig::default(), mode).unwrap();
        let (p, info) = la.predict_one(&scene.map, &s, 0.1);
        assert!(info.fallback.is_none(), "{info:?}");
        assert!(err_at(&p, &s, 30) < 0.25, "{mode:?}: {}", err_at(&p, &s, 30));
        let d = la.diagnose(&scene, std::slice::from_ref(&s));
        assert_eq!((d.samples, d.followed, d.truth_samples), (1, 1, 1));
        d.check().unwrap();
    }
    // Straightest (the old honest choice) has no gate.
    let old =
        LaneAssoc::new(LaneAssocConfig { choice: HonestChoice::Straightest, ..Default::default() }, LaneAssocMode::BestAligned).unwrap();
    let (_, s) = scene_with(quarter_circle_map(r), v, 0.0, truth);
    assert!(old.predict_one(&quarter_circle_map(r), &s, 0.1).1.fallback.is_none());
}

#[test]
fn constant_acceleration_profile_stops_a_braking_vehicle() {
    let map = Map::new(vec![], vec![], vec![lane(1, vec![DVec2::new(-50.0, 0.0), DVec2::new(200.0, 0.0)], vec![])], vec![]).unwrap();
    let (scene, mut s) = scene_with(map, 4.0, 0.0, |t| (DVec2::new(4.0 * t, 0.0), 0.0));
    s.current.acceleration = DVec2::new(-2.0, 0.0);
    let cfg = LaneAssocConfig { speed: SpeedProfile::ConstantAcceleration, ..Default::default() };
    let la = LaneAssoc::new(cfg, LaneAssocMode::BestAligned).unwrap();
    let (p, _) = la.predict_one(&scene.map, &s, 0.1);
    // v²/(2a) = 4 m, then it stays.
    assert!((p.points[29].x - 4.0).abs() < 0.02, "{:?}", p.points[29]);
    assert!((p.points[25].x - p.points[29].x).abs() < 1e-9);
    // The UKF (pure CTRA) reverses; with stop_at_zero_speed it stops at the same place.
    let ukf = UkfBaseline::default().predict_one(&s, 0.1);
    // x(3 s) = 4·3 − ½·2·3² = 3 m: it peaked at 4 m at 2 s and backed up.
    assert!((ukf.points[29].x - 3.0).abs() < 1e-6, "{:?}", ukf.points[29]);
    let stop = UkfBaseline::new(UkfBaselineConfig { stop_at_zero_speed: true, ..Default::default() }).predict_one(&s, 0.1);
    assert!((stop.points[29].x - 4.0).abs() < 1e-6, "{:?}", stop.points[29]);
    // Bad configs are rejected with the field named.
    let err = LaneAssoc::new(LaneAssocConfig { radius: -1.0, ..Default::default() }, LaneAssocMode::Oracle).unwrap_err().to_string();
    assert!(err.contains("radius"), "{err}");
}

/// A sample with state (v, a, ω) and a future given by `f(h, state)`.
fn linear_sample(i: usize, v: f64, a: f64, w: f64, f: impl Fn(usize, [f64; 3]) -> DVec2) -> Sample {
    let mut cur = state(0.0, DVec2::new(3.0, -2.0), 0.7, v, w);
    cur.acceleration = DVec2::from_angle(0.7) * a;
    let x = cur.state_vector();
    Sample {
        input: PredictorInput {
            track_index: 0,
            actor: i as u64,
            step: 4,
            t: 0.4,
            current: cur,
            frame: ActorFrame::of(&cur),
            history: vec![cur],
        },
        future: (1..=30).map(|h| f(h, x)).collect(),
        future_headings: vec![0.0; 30],
        is_static: false,
    }
}

#[test]
fn linear_model_recovers_known_coefficients_and_round_trips() {
    use rand::{Rng, SeedableRng};
    use rand_distr::{Distribution, Normal};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let noise = Normal::new(0.0, 0.05).unwrap();
    // x_h = 0.1 + t·v + ½t²·a ; y_h = −0.2 + 0.5·t²·v·ω·… (linear in the features: 3·t·ω + 0.01·h).
    let truth = |h: usize, x: [f64; 3]| {
        let t = h as f64 * 0.1;
        DVec2::new(0.1 + t * x[0] + 0.5 * t * t * x[1], -0.2 + 3.0 * t * x[2] + 0.01 * h as f64)
    };
    let samples: Vec<Sample> = (0..3000)
        .map(|i| {
            let (v, a, w) = (rng.random_range(0.0..20.0), rng.random_range(-3.0..3.0), rng.random_range(-0.5..0.5));
            let mut s = linear_sample(i, v, a, w, truth);
            for p in &mut s.future {
                p.x += noise.sample(&mut rng);
                p.y += noise.sample(&mut rng);
            }
            s
        })
        .collect();
    let m = LinearBaseline::fit(&samples, &LinearConfig::default()).unwrap();
    assert_eq!(m.horizon, 30);
    let c = m.coefficients();
    for h in 1..=30 {
        let t = h as f64 * 0.1;
        let (cx, cy) = (&c[2 * (h - 1)], &c[2 * (h - 1) + 1]);
        let expect_x = [0.1, t, 0.5 * t * t, 0.0];
        let expect_y = [-0.2 + 0.01 * h as f64, 0.0, 0.0, 3.0 * t];
        for k in 0..4 {
            assert!((cx[k] - expect_x[k]).abs() < 0.01, "h {h} x coef {k}: {} vs {}", cx[k], expect_x[k]);
            assert!((cy[k] - expect_y[k]).abs() < 0.02, "h {h} y coef {k}: {} vs {}", cy[k], expect_y[k]);
        }
    }
    // Predictions through the Predictor trait match the model.
    let scene = Scene::new("x", Arc::new(Map::empty()), vec![], TimeGrid::hz10(0.0, 1), SceneMeta::default()).unwrap();
    let preds = m.predict_samples(&scene, &samples[..5]).unwrap();
    for (p, s) in preds.iter().zip(&samples) {
        p.validate(30).unwrap();
        let exact = truth(30, s.state_vector());
        assert!(p.points[29].distance(exact) < 0.05);
    }
    assert_eq!(m.name(), "Linear");

    // Ridge shrinks the weights.
    let ridge = LinearBaseline::fit(&samples, &LinearConfig { ridge: 3000.0, ..LinearConfig::default() }).unwrap();
    let norm = |m: &LinearBaseline| m.weights.iter().flatten().map(|w| w * w).sum::<f64>();
    assert!(norm(&ridge) < 0.4 * norm(&m), "{} vs {}", norm(&ridge), norm(&m));

    // Save / load round trip; broken files name the file and field.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("linear.json");
    m.save(&path).unwrap();
    assert_eq!(LinearBaseline::load(&path).unwrap(), m);
    assert!(std::fs::read_dir(dir.path()).unwrap().count() == 1, "temp file left behind");
    let mut broken = m.clone();
    broken.bias.pop();
    broken.save(&dir.path().join("short.json")).unwrap();
    let err = LinearBaseline::load(&dir.path().join("short.json")).unwrap_err().to_string();
    assert!(err.contains("short.json") && err.contains("`bias`"), "{err}");
    std::fs::write(dir.path().join("junk.json"), "{\"horizon\": 3").unwrap();
    let err = LinearBaseline::load(&dir.path().join("junk.json")).unwrap_err().to_string();
    assert!(err.contains("junk.json"), "{err}");
    let err = LinearBaseline::load(&dir.path().join("missing.json")).unwrap_err().to_string();
    assert!(err.contains("missing.json"), "{err}");
}

#[test]
fn linear_model_degenerate_data() {
    // Every sample has ω = 0: the normal matrix is singular; the SVD path gives ω weight 0.
    let samples: Vec<Sample> = (0..50)
        .map(|i| linear_sample(i, 1.0 + i as f64 * 0.3, (i % 7) as f64 * 0.2 - 0.5, 0.0, |h, x| DVec2::new(h as f64 * 0.1 * x[0], 0.0)))
        .collect();
    let m = LinearBaseline::fit(&samples, &LinearConfig::default()).unwrap();
    assert!(m.weights.iter().flatten().all(|w| w.is_finite()));
    assert!(m.coefficients().iter().all(|c| c[3].abs() < 1e-9));
    assert!((m.coefficients()[58][1] - 3.0).abs() < 1e-6);
    // No samples, a negative ridge and mixed horizons are errors.
    assert!(LinearBaseline::fit(&[], &LinearConfig::default()).is_err());
    assert!(
        LinearBaseline::fit(&samples, &LinearConfig { ridge: -1.0, ..LinearConfig::default() }).unwrap_err().to_string().contains("ridge")
    );
    let mut mixed = samples.clone();
    mixed[3].future.pop();
    assert!(LinearBaseline::fit(&mixed, &LinearConfig::default()).unwrap_err().to_string().contains("horizon"));
}

#[test]
fn linear_model_on_past_positions_recovers_their_coefficients_and_names_short_histories() {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    // Futures that depend on where the actor was 0.1 s and 0.2 s ago (actor frame), not on its
    // tracked velocity: x_h = 2·t·(−x₋₁) + 0.5·x₋₂, y_h = −3·t·y₋₁.
    let k = 2;
    let samples: Vec<Sample> = (0..400)
        .map(|i| {
            let (v, heading) = (rng.random_range(0.0..15.0), rng.random_range(-3.0..3.0));
            let cur = state(0.3, DVec2::new(1.0, 2.0), heading, v, 0.0);
            let frame = ActorFrame::of(&cur);
            let past: Vec<DVec2> = (0..k).map(|_| DVec2::new(rng.random_range(-2.0..0.0), rng.random_range(-0.3..0.3))).collect();
            let mut history: Vec<TrackedState> =
                past.iter().rev().enumerate().map(|(j, p)| state(0.1 * j as f64, frame.to_world(*p), heading, v, 0.0)).collect();
            history.push(cur);
            let future = (1..=30)
                .map(|h| {
                    let t = h as f64 * 0.1;
                    DVec2::new(2.0 * t * -past[0].x + 0.5 * past[1].x, -3.0 * t * past[0].y)
                })
                .collect();
            Sample {
                input: PredictorInput { track_index: 0, actor: i as u64, step: 3, t: 0.3, current: cur, frame, history },
                future,
                future_headings: vec![0.0; 30],
                is_static: false,
            }
        })
        .collect();
    let cfg = LinearConfig { history_steps: k, ..LinearConfig::default() };
    let m = LinearBaseline::fit(&samples, &cfg).unwrap();
    assert_eq!((m.feature_len(), m.history(), m.name()), (7, 3, "Linear (state + past positions)"));
    let c = m.coefficients();
    // Row layout: [bias, c_v, c_a, c_ω, c_x₋₁, c_y₋₁, c_x₋₂, c_y₋₂].
    let (cx, cy) = (&c[58], &c[59]);
    assert!((cx[4] + 6.0).abs() < 1e-6 && (cx[6] - 0.5).abs() < 1e-6 && cx[1].abs() < 1e-6, "{cx:?}");
    assert!((cy[5] + 9.0).abs() < 1e-6 && cy[4].abs() < 1e-6, "{cy:?}");
    let scene = Scene::new("x", Arc::new(Map::empty()), vec![], TimeGrid::hz10(0.0, 1), SceneMeta::default()).unwrap();
    for (p, s) in m.predict_samples(&scene, &samples[..5]).unwrap().iter().zip(&samples) {
        assert!(p.points[29].distance(s.future[29]) < 1e-6);
    }
    // Round trip with its history; the paper's file has no `history_steps` field.
    let dir = tempfile::tempdir().unwrap();
    m.save(&dir.path().join("k2.json")).unwrap();
    assert_eq!(LinearBaseline::load(&dir.path().join("k2.json")).unwrap(), m);
    let plain = serde_json::to_string(&straight_ahead_model(1.0)).unwrap();
    assert!(!plain.contains("history_steps"), "{plain}");
    // A sample with too short a history is named, when fitting and when predicting.
    let mut short = samples[..3].to_vec();
    short[1].input.history.remove(0);
    let e = LinearBaseline::fit(&short, &cfg).unwrap_err().to_string();
    assert!(e.contains("actor 1") && e.contains("past positions"), "{e}");
    let e = m.predict_samples(&scene, &short[1..2]).unwrap_err().to_string();
    assert!(e.contains("actor 1"), "{e}");
    // A file whose rows do not match its history is refused with the field named.
    let mut bad = m.clone();
    bad.feature_mean.pop();
    bad.save(&dir.path().join("bad.json")).unwrap();
    let e = LinearBaseline::load(&dir.path().join("bad.json")).unwrap_err().to_string();
    assert!(e.contains("bad.json") && e.contains("feature_mean"), "{e}");
}
