//! Scene-adaptive σ ([`OnlineSigma`]): the factor follows a scene's error scale, stays 1 on calibrated
//! errors, never looks ahead of what a vehicle knows, and rejects bad input by name.
#![allow(clippy::unwrap_used)]

use actorcast_scene::{
    ActorFrame, DVec2, OnlineSigma, OnlineSigmaConfig, Prediction, PredictorInput, Sample, SceneError, TrackedState, calibration_error,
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
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let normal = Normal::new(0.0, 1.0).unwrap();
    let mut samples = Vec::new();
    let mut preds = Vec::new();
    for step in 0..steps {
        for track in 0..tracks {
            let sigma: Vec<f64> = (0..H).map(|h| 1.0 + 0.1 * h as f64).collect();
            let points = vec![DVec2::ZERO; H];
            let future = sigma.iter().map(|s| DVec2::new((normal.sample(&mut rng) * scale * s).abs(), 0.0)).collect();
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
    let cfg = OnlineSigmaConfig { prior_weight: 0.0, min_errors: 1, window: 10 };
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
    let cfg = OnlineSigmaConfig { prior_weight: 0.0, min_errors: 2, window: 3 };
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
    assert_eq!(bad(OnlineSigmaConfig { min_errors: 5, window: 4, ..Default::default() }), "window");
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
