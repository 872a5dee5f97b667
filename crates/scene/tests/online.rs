//! Scene-adaptive σ ([`OnlineSigma`]): the factor follows a scene's error scale, stays 1 on calibrated
//! errors, never looks ahead of what a vehicle knows, and rejects bad input by name.
#![allow(clippy::unwrap_used)]

use actorcast_scene::{
    ActorFrame, DVec2, DeploymentSigma, DeploymentSigmaConfig, OnlinePooling, OnlineSigma, OnlineSigmaConfig, Prediction, PredictorInput,
    Sample, SceneError, TrackedState, calibration_error,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

const H: usize = 30;

fn field_of(e: SceneError) -> &'static str {
    match e {
        SceneError::Invalid { field, .. } => field,
        other => panic!("{other}"),
    }
}

fn sample(track: usize, step: usize, future: Vec<DVec2>) -> Sample {
    let state = TrackedState::moving(step as f64 * 0.1, DVec2::ZERO, DVec2::new(5.0, 0.0));
    let n = future.len();
    Sample {
        input: PredictorInput {
            track_index: track,
            actor: track as u64,
            step,
            t: step as f64 * 0.1,
            current: state,
            frame: ActorFrame::new(DVec2::ZERO, 0.0),
            history: vec![state],
        },
        future,
        future_headings: vec![0.0; n],
        is_static: false,
    }
}

/// A scene of `tracks` actors predicted at every grid step 0 … `steps` − 1, with σ = 1 + 0.1 h and
/// errors half-normal with `scale` × σ.
fn scene(tracks: usize, steps: usize, scale: f64, seed: u64) -> (Vec<Sample>, Vec<Prediction>) {
    scene_with(tracks, steps, |_| scale, seed)
}

/// [`scene`] with errors half-normal with `scale(h)` × σ at horizon step h.
fn scene_with(tracks: usize, steps: usize, scale: impl Fn(usize) -> f64, seed: u64) -> (Vec<Sample>, Vec<Prediction>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let normal = Normal::new(0.0, 1.0).unwrap();
    let mut samples = Vec::new();
    let mut preds = Vec::new();
    for step in 0..steps {
        for track in 0..tracks {
            let sigma: Vec<f64> = (0..H).map(|h| 1.0 + 0.1 * h as f64).collect();
            let points = vec![DVec2::ZERO; H];
            let future = sigma.iter().enumerate().map(|(h, s)| DVec2::new((normal.sample(&mut rng) * scale(h) * s).abs(), 0.0)).collect();
            samples.push(sample(track, step, future));
            preds.push(Prediction { points, sigma: Some(sigma), sigma_along_cross: None });
        }
    }
    (samples, preds)
}

/// Mean calibration error over the horizon of predictions made after grid step `from`.
fn ce_after(samples: &[Sample], preds: &[Prediction], from: usize) -> f64 {
    (0..H)
        .map(|h| {
            let pairs: Vec<(f64, f64)> = samples
                .iter()
                .zip(preds)
                .filter(|(s, _)| s.step >= from)
                .map(|(s, p)| (s.future[h].distance(p.points[h]), p.sigma.as_ref().unwrap()[h]))
                .collect();
            calibration_error(&pairs)
        })
        .sum::<f64>()
        / H as f64
}

#[test]
fn the_factor_follows_a_scene_whose_errors_are_twice_its_sigma() {
    // 8 actors for 80 steps, errors 2 σ: the static σ is far off; after the first seconds the adapted
    // one is nearly calibrated.
    let (samples, preds) = scene(8, 80, 2.0, 1);
    let online = OnlineSigma::replay(&samples, &preds, OnlineSigmaConfig::default()).unwrap();
    let (before, after) = (ce_after(&samples, &preds, 40), ce_after(&samples, &online, 40));
    assert!(before > 0.2 && after < 0.04, "static {before}, online {after}");
    // Positions are never touched; the first predictions (nothing known yet) keep their σ.
    assert!(samples.iter().zip(&online).zip(&preds).all(|((_, a), b)| a.points == b.points));
    assert_eq!(online[0].sigma, preds[0].sigma);
    // The factor at the end approaches 2 (n / (n + n₀) of the way in log space).
    let mut a = OnlineSigma::new(H, OnlineSigmaConfig::default()).unwrap();
    for (s, p) in samples.iter().zip(&preds) {
        for h in 0..H {
            a.observe(h, s.future[h].distance(p.points[h]), p.sigma.as_ref().unwrap()[h]).unwrap();
        }
    }
    for h in [0, 9, 29] {
        let f = a.factor(h);
        assert!((f - 2.0).abs() < 0.1, "step {h}: factor {f}");
        assert_eq!(a.count(h), 640);
    }
}

#[test]
fn calibrated_errors_keep_the_factor_near_one() {
    let (samples, preds) = scene(8, 80, 1.0, 2);
    let online = OnlineSigma::replay(&samples, &preds, OnlineSigmaConfig::default()).unwrap();
    let ratios: Vec<f64> = online
        .iter()
        .zip(&preds)
        .filter(|(_, p)| p.sigma.is_some())
        .map(|(a, p)| a.sigma.as_ref().unwrap()[9] / p.sigma.as_ref().unwrap()[9])
        .collect();
    let last = ratios[ratios.len() - 1];
    assert!((last - 1.0).abs() < 0.1, "factor at 1 s after 80 steps {last}");
    assert!(ce_after(&samples, &online, 40) < 0.04);
}

#[test]
fn a_prediction_uses_only_errors_known_at_its_time() {
    // Track 0 at step 0 with errors 3 σ; track 1 predicted at step 3. Step h of the first prediction is
    // known from step h + 1 on, so at step 3 steps 0, 1, 2 have one error each and the rest none.
    let cfg = OnlineSigmaConfig { prior_weight: 0.0, min_errors: 1, window: 10, pooling: OnlinePooling::PerStep, ..Default::default() };
    let first = sample(0, 0, (0..H).map(|_| DVec2::new(3.0, 0.0)).collect());
    let second = sample(1, 3, vec![DVec2::ZERO; H]);
    let p = Prediction { points: vec![DVec2::ZERO; H], sigma: Some(vec![1.0; H]), sigma_along_cross: None };
    // Given out of time order: the replay sorts by step.
    let out = OnlineSigma::replay(&[second, first], &[p.clone(), p.clone()], cfg).unwrap();
    let got = out[0].sigma.as_ref().unwrap();
    for (h, s) in got.iter().enumerate() {
        // One ratio 3: its Q–Q slope is 3 / mean level quantile … clamped below 4, above 1.
        if h < 3 { assert!(*s > 1.5, "step {h}: {s}") } else { assert_eq!(*s, 1.0, "step {h} looked ahead") }
    }
    assert_eq!(out[1].sigma, p.sigma, "nothing was known at step 0");
    // Along/cross σ keep their ratio.
    let mut a = OnlineSigma::new(2, cfg).unwrap();
    a.observe(0, 2.0, 1.0).unwrap();
    let mut q = Prediction::with_along_cross(vec![DVec2::ZERO; 2], vec![actorcast_scene::AlongCrossSigma { along: 3.0, cross: 4.0 }; 2]);
    a.apply(&mut q).unwrap();
    let ac = q.sigma_along_cross.as_ref().unwrap();
    let f = a.factor(0);
    assert!((ac[0].along - 3.0 * f).abs() < 1e-12 && (ac[0].cross - 4.0 * f).abs() < 1e-12 && ac[1].along == 3.0);
    assert!((q.sigma.as_ref().unwrap()[0] - 5.0 * f).abs() < 1e-9);
}

#[test]
fn the_window_forgets_and_all_zero_errors_cannot_shrink_sigma_to_nothing() {
    let cfg = OnlineSigmaConfig { prior_weight: 0.0, min_errors: 2, window: 3, pooling: OnlinePooling::PerStep, ..Default::default() };
    let mut a = OnlineSigma::new(1, cfg).unwrap();
    a.observe(0, 5.0, 1.0).unwrap();
    assert_eq!(a.factor(0), 1.0, "one error is below min_errors");
    for _ in 0..3 {
        a.observe(0, 0.0, 1.0).unwrap();
    }
    assert_eq!(a.count(0), 3);
    assert_eq!(a.factor(0), 0.25, "three zeros (the 5 m error forgotten): clamped at ¼");
    assert_eq!(a.factor(7), 1.0, "beyond the horizon");
    a.reset();
    assert_eq!((a.count(0), a.factor(0)), (0, 1.0), "reset forgets");
}

#[test]
fn bad_input_is_named() {
    let mut a = OnlineSigma::new(2, OnlineSigmaConfig::default()).unwrap();
    assert_eq!(field_of(a.observe(2, 1.0, 1.0).unwrap_err()), "step");
    assert_eq!(field_of(a.observe(0, f64::NAN, 1.0).unwrap_err()), "d");
    assert_eq!(field_of(a.observe(0, -1.0, 1.0).unwrap_err()), "d");
    assert_eq!(field_of(a.observe(0, 1.0, 0.0).unwrap_err()), "sigma");
    assert_eq!(a.count(0), 0, "rejected errors are not kept");
    assert_eq!(field_of(OnlineSigma::new(0, OnlineSigmaConfig::default()).unwrap_err()), "horizon");
    let bad = |cfg: OnlineSigmaConfig| field_of(OnlineSigma::new(3, cfg).unwrap_err());
    assert_eq!(bad(OnlineSigmaConfig { prior_weight: f64::NAN, ..Default::default() }), "prior_weight");
    assert_eq!(bad(OnlineSigmaConfig { prior_weight: -1.0, ..Default::default() }), "prior_weight");
    assert_eq!(bad(OnlineSigmaConfig { min_errors: 0, ..Default::default() }), "min_errors");
    let per_step = OnlineSigmaConfig { pooling: OnlinePooling::PerStep, ..Default::default() };
    assert_eq!(bad(OnlineSigmaConfig { min_errors: 5, window: 4, ..per_step }), "window");
    assert_eq!(bad(OnlineSigmaConfig { window: 0, ..Default::default() }), "window");
    assert_eq!(bad(OnlineSigmaConfig { step_prior_weight: -1.0, ..Default::default() }), "step_prior_weight");
    assert_eq!(bad(OnlineSigmaConfig { step_prior_weight: f64::INFINITY, ..Default::default() }), "step_prior_weight");
    let mut long = Prediction { points: vec![DVec2::ZERO; 3], sigma: Some(vec![1.0; 3]), sigma_along_cross: None };
    assert_eq!(field_of(a.apply(&mut long).unwrap_err()), "sigma");
    let (s, p) = scene(1, 2, 1.0, 3);
    assert_eq!(field_of(OnlineSigma::replay(&s, &p[..1], OnlineSigmaConfig::default()).unwrap_err()), "predictions");
    // A σ ≤ 0 inside a replay names the track and step it came from.
    let mut p0 = p.clone();
    p0[0].sigma.as_mut().unwrap()[0] = 0.0;
    let e = OnlineSigma::replay(&s, &p0, OnlineSigmaConfig::default()).unwrap_err().to_string();
    assert!(e.contains("track 0 step 0") && e.contains("sigma"), "{e}");
    // Predictions without σ pass through.
    let none: Vec<Prediction> = p.iter().map(|q| Prediction { sigma: None, ..q.clone() }).collect();
    assert_eq!(OnlineSigma::replay(&s, &none, OnlineSigmaConfig::default()).unwrap(), none);
}

#[test]
fn the_scene_factor_adapts_the_three_second_sigma_before_any_three_second_error_is_known() {
    // Errors 2 σ at every step. Step 30's first error (of the prediction made at step 0) is known at
    // step 30, so a per-step factor leaves the 3 s σ of every earlier prediction as it was; the scene's
    // factor has the short steps' errors from step 1 on, alone (`Scene`) or where a step has too few
    // of its own (`Partial`, the default).
    let (samples, preds) = scene(8, 80, 2.0, 1);
    assert_eq!(OnlineSigmaConfig::default().pooling, OnlinePooling::Partial, "the default");
    let with = |pooling| OnlineSigma::replay(&samples, &preds, OnlineSigmaConfig { pooling, ..Default::default() }).unwrap();
    let (scene_wide, partial, stepwise) = (with(OnlinePooling::Scene), with(OnlinePooling::Partial), with(OnlinePooling::PerStep));
    let early = |s: &Sample| (5..30).contains(&s.step);
    for (i, (s, p)) in samples.iter().zip(&preds).enumerate() {
        let sigma = |out: &[Prediction]| out[i].sigma.clone().unwrap();
        let (orig, a, b, c) = (p.sigma.as_ref().unwrap(), sigma(&scene_wide), sigma(&partial), sigma(&stepwise));
        if early(s) {
            assert_eq!(c[29], orig[29], "step {}: no 3 s error is known yet", s.step);
            assert!(a[29] > 1.5 * orig[29], "step {}: the scene's factor {}", s.step, a[29] / orig[29]);
            assert_eq!(b[29], a[29], "step {}: no 3 s error of its own, so the scene's factor", s.step);
        }
        // `Scene`: one factor for every step of a prediction.
        let f0 = a[0] / orig[0];
        assert!(a.iter().zip(orig).all(|(x, o)| (x / o - f0).abs() < 1e-12));
    }
    // So the early predictions are better calibrated at 3 s.
    let ce_3s = |out: &[Prediction]| {
        let pairs: Vec<(f64, f64)> = samples
            .iter()
            .zip(out)
            .filter(|(s, _)| early(s))
            .map(|(s, p)| (s.future[29].distance(p.points[29]), p.sigma.as_ref().unwrap()[29]))
            .collect();
        calibration_error(&pairs)
    };
    let (a, b, c) = (ce_3s(&scene_wide), ce_3s(&partial), ce_3s(&stepwise));
    assert!(a < 0.05 && b < 0.05 && c > 0.2, "3 s calibration error of the early predictions: scene {a}, partial {b}, per step {c}");
}

#[test]
fn a_step_whose_errors_differ_from_the_scene_s_moves_toward_its_own_scale() {
    // Errors 1 σ at every step but the first, whose errors are 3 σ. The scene's factor is near 1; with
    // partial pooling step 0 follows its own errors as they come, in proportion n / (n + n₁).
    let cfg = OnlineSigmaConfig { prior_weight: 0.0, step_prior_weight: 50.0, ..Default::default() };
    let mut a = OnlineSigma::new(H, cfg).unwrap();
    let mut scene_only = OnlineSigma::new(H, OnlineSigmaConfig { pooling: OnlinePooling::Scene, ..cfg }).unwrap();
    let (samples, preds) = scene(8, 80, 1.0, 4);
    for (s, p) in samples.iter().zip(&preds) {
        for h in 0..H {
            let d = s.future[h].distance(p.points[h]) * if h == 0 { 3.0 } else { 1.0 };
            let sigma = p.sigma.as_ref().unwrap()[h];
            a.observe(h, d, sigma).unwrap();
            scene_only.observe(h, d, sigma).unwrap();
        }
    }
    let (own, scene_f) = (a.factor(0), scene_only.factor(0));
    assert!(scene_f < 1.3, "the scene's factor {scene_f}");
    // 640 errors of its own: w = 640 / 690.
    assert!(own > 2.5 && own < 3.2, "step 0 {own}");
    assert!((a.factor(20) - 1.0).abs() < 0.15, "step 20 {}", a.factor(20));
}

#[test]
fn the_scene_factor_counts_the_errors_of_every_step_together() {
    let cfg = OnlineSigmaConfig { prior_weight: 0.0, min_errors: 3, window: 2, pooling: OnlinePooling::Scene, ..Default::default() };
    let mut a = OnlineSigma::new(3, cfg).unwrap();
    a.observe(0, 2.0, 1.0).unwrap();
    a.observe(1, 2.0, 1.0).unwrap();
    assert_eq!(a.factor(2), 1.0, "two errors in all are below min_errors");
    a.observe(0, 2.0, 1.0).unwrap();
    let f = a.factor(2);
    assert!(f > 1.5 && f == a.factor(0) && f == a.factor(1), "three in all: one factor {f} for every step, step 2 included");
    assert_eq!((a.count(0), a.count(1), a.count(2)), (2, 1, 0), "counts stay per step");
    // The window is per step: step 0 keeps its last two.
    a.observe(0, 0.0, 1.0).unwrap();
    a.observe(0, 0.0, 1.0).unwrap();
    assert_eq!(a.count(0), 2);
    assert!(a.factor(1) < f, "the new zeros lower the one factor");
    assert_eq!(a.factor(3), 1.0, "beyond the horizon");
}

#[test]
fn each_pooling_parses_from_its_command_line_name() {
    use actorcast_scene::OnlinePooling;
    for p in OnlinePooling::ALL {
        assert_eq!(p.id().parse::<OnlinePooling>(), Ok(p));
    }
    assert_eq!(OnlinePooling::ALL.map(OnlinePooling::id), ["partial", "scene", "per-step"]);
    let e = "per_step".parse::<OnlinePooling>().unwrap_err();
    assert!(e.contains("per_step") && e.contains("per-step"), "{e}");
}

/// Mean calibration error over the horizon of every prediction of `scenes` (samples, predictions).
fn ce_of(scenes: &[(Vec<Sample>, Vec<Prediction>)]) -> f64 {
    let (s, p): (Vec<Sample>, Vec<Prediction>) = scenes.iter().flat_map(|(s, p)| s.iter().cloned().zip(p.iter().cloned())).unzip();
    ce_after(&s, &p, 0)
}

#[test]
fn the_deployment_learns_a_profile_the_map_gets_wrong_from_earlier_scenes() {
    // Every scene's errors are 1 σ at 0.1 s rising to 2 σ at 3 s: a map whose profile over the
    // horizon is off. Within a scene the online factor takes the short steps' level to the 3 s σ
    // until 3 s errors arrive; the deployment carries each step's own scale from the scenes before.
    let profile = |h: usize| 1.0 + h as f64 / (H - 1) as f64;
    let scenes: Vec<_> = (0..6).map(|k| scene_with(6, 60, profile, 10 + k)).collect();
    let mut dep = DeploymentSigma::new(H, DeploymentSigmaConfig::default()).unwrap();
    assert!((0..H).all(|h| dep.factor(h) == 1.0) && dep.scenes() == 0);
    let online = OnlineSigmaConfig::default();
    let mut carried = Vec::new();
    let mut alone = Vec::new();
    for (k, (s, p)) in scenes.iter().enumerate() {
        let o = OnlineSigma::replay(s, p, online).unwrap();
        let d = dep.replay_scene(s, p, online).unwrap();
        if k == 0 {
            assert_eq!(d, o, "the first scene has no deployment factor");
        } else {
            carried.push((s.clone(), d));
            alone.push((s.clone(), o));
        }
    }
    assert_eq!(dep.scenes(), 6);
    // Each step's factor is its scale over the earlier scenes (6 × 6 × 60 errors a step, n_g = 20).
    for h in [0, 14, 29] {
        let f = dep.factor(h);
        assert!((f / profile(h) - 1.0).abs() < 0.06, "step {h}: factor {f} for scale {}", profile(h));
        assert_eq!(dep.count(h), 6 * 6 * 60);
    }
    let (with, without) = (ce_of(&carried), ce_of(&alone));
    assert!(with < 0.8 * without, "with the deployment {with:.4}, online alone {without:.4}");
}

#[test]
fn the_deployment_counts_a_scene_only_once_it_has_ended_and_against_sigma_as_given() {
    let mut dep = DeploymentSigma::new(2, DeploymentSigmaConfig { prior_weight: 0.0, min_errors: 2, window: 4 }).unwrap();
    for _ in 0..3 {
        dep.observe(0, 3.0, 1.0).unwrap();
    }
    assert_eq!((dep.factor(0), dep.count(0)), (1.0, 0), "the scene has not ended");
    dep.end_scene();
    // Three ratios of 3 (n_g = 0): the factor is their quantile scale; the step without errors stays 1.
    let f3 = dep.factor(0);
    assert!(f3 > 1.0 && dep.factor(1) == 1.0 && dep.count(0) == 3, "{f3}");
    // The same ratios again, fed against a σ twice as large with d twice as large: the same ratios,
    // so the same factor (the factor already applied is never part of a ratio).
    for _ in 0..3 {
        dep.observe(0, 6.0, 2.0).unwrap();
    }
    dep.end_scene();
    assert!((dep.factor(0) - f3).abs() < 1e-12, "{} vs {f3}", dep.factor(0));
    assert_eq!(dep.count(0), 4, "the window keeps the last 4");
    assert_eq!(dep.scenes(), 2);
    // replay_scene observes against σ as given, not as the deployment scaled it.
    let (s, p) = scene(2, 40, 1.0, 5);
    let mut a = DeploymentSigma::new(H, DeploymentSigmaConfig::default()).unwrap();
    let mut b = a.clone();
    a.replay_scene(&s, &p, OnlineSigmaConfig::default()).unwrap();
    a.replay_scene(&s, &p, OnlineSigmaConfig::default()).unwrap();
    for _ in 0..2 {
        for (si, pi) in s.iter().zip(&p) {
            for h in 0..H {
                b.observe(h, pi.points[h].distance(si.future[h]), pi.sigma.as_ref().unwrap()[h]).unwrap();
            }
        }
        b.end_scene();
    }
    assert_eq!(a, b);
}

#[test]
fn a_deployment_state_survives_a_file_and_bad_input_is_named() {
    let (s, p) = scene(3, 50, 1.5, 7);
    let mut dep = DeploymentSigma::new(H, DeploymentSigmaConfig::default()).unwrap();
    dep.replay_scene(&s, &p, OnlineSigmaConfig::default()).unwrap();
    let json = serde_json::to_string(&dep).unwrap();
    let back: DeploymentSigma = serde_json::from_str(&json).unwrap();
    back.validate().unwrap();
    assert_eq!(back, dep);
    // A state whose factors or ratios were edited out of range is refused by field.
    let mut v: serde_json::Value = serde_json::from_str(&json).unwrap();
    v["factors"][3] = serde_json::json!(9.0);
    assert_eq!(field_of(serde_json::from_value::<DeploymentSigma>(v.clone()).unwrap().validate().unwrap_err()), "factors");
    v["factors"][3] = serde_json::json!(1.0);
    v["ratios"][0][0] = serde_json::json!(-1.0);
    assert_eq!(field_of(serde_json::from_value::<DeploymentSigma>(v.clone()).unwrap().validate().unwrap_err()), "ratios");
    v["ratios"][0][0] = serde_json::json!(1.0);
    v["factors"] = serde_json::json!([1.0]);
    assert_eq!(field_of(serde_json::from_value::<DeploymentSigma>(v).unwrap().validate().unwrap_err()), "ratios");

    let mut d = DeploymentSigma::new(2, DeploymentSigmaConfig::default()).unwrap();
    assert_eq!(field_of(d.observe(2, 1.0, 1.0).unwrap_err()), "step");
    assert_eq!(field_of(d.observe(0, f64::NAN, 1.0).unwrap_err()), "d");
    assert_eq!(field_of(d.observe(0, 1.0, -1.0).unwrap_err()), "sigma");
    assert_eq!(field_of(DeploymentSigma::new(0, DeploymentSigmaConfig::default()).unwrap_err()), "horizon");
    let bad = |cfg: DeploymentSigmaConfig| field_of(DeploymentSigma::new(3, cfg).unwrap_err());
    assert_eq!(bad(DeploymentSigmaConfig { prior_weight: f64::NAN, ..Default::default() }), "prior_weight");
    assert_eq!(bad(DeploymentSigmaConfig { min_errors: 0, ..Default::default() }), "min_errors");
    assert_eq!(bad(DeploymentSigmaConfig { min_errors: 5, window: 4, ..Default::default() }), "window");
    let mut long = Prediction { points: vec![DVec2::ZERO; 3], sigma: Some(vec![1.0; 3]), sigma_along_cross: None };
    assert_eq!(field_of(d.apply(&mut long).unwrap_err()), "sigma");
    assert_eq!(field_of(dep.replay_scene(&s, &p[..1], OnlineSigmaConfig::default()).unwrap_err()), "predictions");
    let mut p0 = p.clone();
    p0[4].sigma.as_mut().unwrap()[0] = 0.0;
    let e = dep.clone().replay_scene(&s, &p0, OnlineSigmaConfig::default()).unwrap_err().to_string();
    assert!(e.contains("sigma"), "{e}");
}
