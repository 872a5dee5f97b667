//! Calibration per direction (along / across the predicted direction of travel): hand-computed
//! numbers, calibrated vs. isotropic predictors on anisotropic errors, `Evaluation` / `metrics.json`
//! integration and bad input.
#![allow(clippy::unwrap_used)]

use actorcast_metrics::*;
use actorcast_scene::{ActorFrame, AlongCrossSigma, DVec2, Prediction, PredictorInput, Sample, TrackedState};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// A sample of `actor` whose ground-truth future is `future` (headings 0).
fn sample(actor: u64, future: Vec<DVec2>) -> Sample {
    let cur = TrackedState { width: 1.8, ..TrackedState::moving(1.0, DVec2::ZERO, DVec2::new(10.0, 0.0)) };
    let h = future.len();
    Sample {
        input: PredictorInput { track_index: 0, actor, step: 10, t: cur.t, current: cur, frame: ActorFrame::of(&cur), history: vec![cur] },
        future,
        future_headings: vec![0.0; h],
        is_static: false,
    }
}

/// A left-turning arc of H = 30 points at 1 m per step (the direction of travel changes by 3° a step).
fn arc() -> Vec<DVec2> {
    let mut p = DVec2::ZERO;
    (0..30)
        .map(|h| {
            p += DVec2::from_angle((h as f64 * 3.0).to_radians());
            p
        })
        .collect()
}

fn gauss_nll(e: f64, s: f64) -> f64 {
    s.ln() + 0.5 * (2.0 * std::f64::consts::PI).ln() + e * e / (2.0 * s * s)
}

#[test]
fn hand_computed_per_direction_numbers() {
    // Prediction along +x then turning to +y: tangents +x at step 0, +y at step 1.
    let pred = Prediction::with_along_cross(
        vec![DVec2::new(2.0, 0.0), DVec2::new(2.0, 2.0)],
        vec![AlongCrossSigma { along: 1.0, cross: 2.0 }, AlongCrossSigma { along: 0.5, cross: 1.0 }],
    );
    // Truth (3, 4): along +1, cross +4; truth (1, 2): along 0, cross +1 (left of +y is −x).
    let s = sample(1, vec![DVec2::new(3.0, 4.0), DVec2::new(1.0, 2.0)]);
    let mut st = AlongCrossStats::new(&[0.5], 0.1).unwrap();
    st.add_all(std::slice::from_ref(&s), std::slice::from_ref(&pred)).unwrap();
    let r = st.report(0.95, &[1, 2]).unwrap();
    assert_eq!((r.sigma_source, r.direction.as_str()), (SigmaSource::Predicted, "predicted tangent"));
    let (a, c) = (&r.along.per_step, &r.cross.per_step);
    assert!((a[0].nll.mean - gauss_nll(1.0, 1.0)).abs() < 1e-12, "{:?}", a[0].nll);
    assert!((c[0].nll.mean - gauss_nll(4.0, 2.0)).abs() < 1e-12);
    assert!((a[1].nll.mean - gauss_nll(0.0, 0.5)).abs() < 1e-12);
    assert!((c[1].nll.mean - gauss_nll(1.0, 1.0)).abs() < 1e-12);
    // Within one σ: along 1 ≤ 1 (boundary counts), cross 4 > 2; step 1: 0 ≤ 0.5, 1 ≤ 1.
    assert_eq!((a[0].coverage_68.mean, c[0].coverage_68.mean, a[1].coverage_68.mean, c[1].coverage_68.mean), (1.0, 0.0, 1.0, 1.0));
    assert_eq!((a[0].sharpness.mean, c[0].sharpness.mean), (1.0, 2.0));
    // Level 0.5 → z = 0.674: along step 0: 1/1 > z → observed 0, error 0.5; cross step 1: 1 > 0.674 → 0.5.
    assert!((a[0].calibration_error - 0.5).abs() < 1e-12 && (a[1].calibration_error - 0.5).abs() < 1e-12);
    assert_eq!((r.reliability_along.len(), r.reliability_cross.len()), (2, 2));

    // An isotropic σ̂ = 2 splits into √2 per direction.
    let iso = Prediction::new(pred.points.clone(), Some(vec![2.0, 2.0]));
    let mut st = AlongCrossStats::with_defaults();
    st.add_all(std::slice::from_ref(&s), std::slice::from_ref(&iso)).unwrap();
    let r = st.report(0.95, &[]).unwrap();
    assert_eq!(r.sigma_source, SigmaSource::Isotropic);
    assert!((r.cross.per_step[0].nll.mean - gauss_nll(4.0, 2.0f64.sqrt())).abs() < 1e-12);
    // Mixing the two kinds in one accumulator is refused, naming the sample.
    let e = st.add_all(std::slice::from_ref(&s), std::slice::from_ref(&pred)).unwrap_err().to_string();
    assert!(e.contains("sample 0") && e.contains("predicted") && e.contains("isotropic"), "{e}");
}

#[test]
fn along_cross_sigma_is_calibrated_per_direction_where_one_sigma_is_not() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let truth = arc();
    // Every prediction follows the arc; the truth is prediction + e_a u + e_c n in the prediction's
    // own direction of travel u (n = u turned left), e_a ~ N(0, 1.2²), e_c ~ N(0, 0.3²).
    let dirs = actorcast_scene::travel_directions(&truth);
    let (na, nc) = (Normal::new(0.0, 1.2).unwrap(), Normal::new(0.0, 0.3).unwrap());
    let samples: Vec<Sample> = (0..4000)
        .map(|i| sample(i, truth.iter().zip(&dirs).map(|(p, u)| *p + *u * na.sample(&mut rng) + u.perp() * nc.sample(&mut rng)).collect()))
        .collect();
    let preds_pts = vec![truth.clone(); samples.len()];
    let ac: Vec<Prediction> =
        preds_pts.iter().map(|p| Prediction::with_along_cross(p.clone(), vec![AlongCrossSigma { along: 1.2, cross: 0.3 }; 30])).collect();
    // The isotropic model with the same radial σ (E[d²] right): σ̂/√2 ≈ 0.87 in both directions.
    let iso: Vec<Prediction> = ac.iter().map(|p| Prediction::new(p.points.clone(), p.sigma.clone())).collect();
    let mut ev = Evaluation::new(EvalConfig::default()).unwrap();
    ev.evaluate("AC", &samples, &ac).unwrap();
    ev.evaluate("ISO", &samples, &iso).unwrap();
    let rep = ev.report().unwrap();
    let (a, i) = (rep.method("AC").unwrap().along_cross.clone().unwrap(), rep.method("ISO").unwrap().along_cross.clone().unwrap());
    assert_eq!((a.sigma_source, i.sigma_source), (SigmaSource::Predicted, SigmaSource::Isotropic));
    let (ea, ec) = (a.along.mean_over_horizon.clone(), a.cross.mean_over_horizon.clone());
    let (ia, ic) = (i.along.mean_over_horizon.clone(), i.cross.mean_over_horizon.clone());
    eprintln!(
        "along/cross σ: CE along {:.3} cross {:.3}; isotropic: CE along {:.3} cross {:.3}",
        ea.calibration_error, ec.calibration_error, ia.calibration_error, ic.calibration_error
    );
    // Calibrated per direction: coverage at nominal, small calibration error, E[NLL] = log σ + ½ log 2π + ½.
    assert!(ea.calibration_error < 0.02 && ec.calibration_error < 0.02, "{ea:?} {ec:?}");
    assert!((ea.coverage_68 - COVERAGE_68).abs() < 0.01 && (ec.coverage_68 - COVERAGE_68).abs() < 0.01);
    let want = |s: f64| s.ln() + 0.5 * (2.0 * std::f64::consts::PI).ln() + 0.5;
    assert!((ea.nll - want(1.2)).abs() < 0.02 && (ec.nll - want(0.3)).abs() < 0.02, "{} {}", ea.nll, ec.nll);
    // One σ̂: over-confident along (0.87 < 1.2) and under-confident across (0.87 ≫ 0.3).
    // P(|e| ≤ 0.87) along = erf(0.87/(1.2√2)) ≈ 0.53; across ≈ 1.
    let s = 1.2f64.hypot(0.3) / std::f64::consts::SQRT_2;
    let p_along = statrs::function::erf::erf(s / (1.2 * std::f64::consts::SQRT_2));
    assert!((ia.coverage_68 - p_along).abs() < 0.01, "{} vs {p_along}", ia.coverage_68);
    assert!(ic.coverage_68 > 0.99, "{}", ic.coverage_68);
    assert!(ia.calibration_error > 0.1 && ic.calibration_error > 0.2, "{ia:?} {ic:?}");
    // The 2-D NLL is lower with the right shape.
    assert!(ea.nll + ec.nll < ia.nll + ic.nll - 0.3);
    // Both still have the radial-σ calibration of Eq. 4, and metrics.json carries `along_cross`.
    assert!(rep.method("AC").unwrap().calibration.is_some());
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("metrics.json");
    rep.write_json(&path).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.contains("\"along_cross\"") && text.contains("\"sigma_source\": \"predicted\""));
    assert_eq!(MetricsReport::read_json(&path).unwrap(), rep);
    // The markdown table: one row per method at 1, 2, 3 s and the mean, or only the predicted ones.
    let md = rep.along_cross_table_markdown(false);
    assert!(md.contains("| AC | predicted | 1 s |") && md.contains("| ISO | isotropic σ̂/√2 | mean over horizon |"), "{md}");
    assert!(!rep.along_cross_table_markdown(true).contains("| ISO |"));
    // Methods without σ have none.
    let none: Vec<Prediction> = ac.iter().map(|p| Prediction::new(p.points.clone(), None)).collect();
    ev.evaluate("POINT", &samples, &none).unwrap();
    assert!(ev.report().unwrap().method("POINT").unwrap().along_cross.is_none());
}

#[test]
fn bad_along_cross_predictions_are_rejected_by_name() {
    let s = sample(7, arc());
    let good = Prediction::with_along_cross(arc(), vec![AlongCrossSigma { along: 1.0, cross: 0.5 }; 30]);
    let mut bad = good.clone();
    bad.sigma_along_cross.as_mut().unwrap()[3].cross = -0.1;
    let mut ev = Evaluation::new(EvalConfig::default()).unwrap();
    let e = ev.evaluate("AC", &[s.clone(), s.clone()], &[good.clone(), bad.clone()]).unwrap_err().to_string();
    assert!(e.contains("AC") && e.contains("sample 1") && e.contains("sigma_along_cross 3.cross = -0.1"), "{e}");
    assert_eq!(ev.sample_count("AC"), 0, "nothing recorded");
    // A method keeps one kind of σ.
    ev.evaluate("AC", std::slice::from_ref(&s), std::slice::from_ref(&good)).unwrap();
    let iso = Prediction::new(good.points.clone(), good.sigma.clone());
    let e = ev.evaluate("AC", std::slice::from_ref(&s), std::slice::from_ref(&iso)).unwrap_err().to_string();
    assert!(e.contains("no sigma_along_cross"), "{e}");
    // The standalone accumulator validates too.
    let mut st = AlongCrossStats::with_defaults();
    assert!(st.add_all(std::slice::from_ref(&s), std::slice::from_ref(&bad)).unwrap_err().to_string().contains("3.cross"));
    assert!(st.add_all(std::slice::from_ref(&s), &[Prediction::new(arc(), None)]).unwrap_err().to_string().contains("no sigma"));
    assert!(st.along().horizon() == 0 && st.source().is_none());
    // Merging statistics of different σ sources is refused; same sources merge into one pass.
    let mut a = AlongCrossStats::with_defaults();
    a.add_all(std::slice::from_ref(&s), std::slice::from_ref(&good)).unwrap();
    let mut b = AlongCrossStats::with_defaults();
    b.add_all(std::slice::from_ref(&s), std::slice::from_ref(&iso)).unwrap();
    assert!(a.merge(&b).is_err());
    let mut c = AlongCrossStats::with_defaults();
    c.add_all(std::slice::from_ref(&s), std::slice::from_ref(&good)).unwrap();
    a.merge(&c).unwrap();
    assert_eq!(a.along().count(1), 2);
}
