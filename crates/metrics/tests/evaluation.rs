//! Integration tests of the evaluation: hand-computed tiny cases, validation, pairing, reliability of
#![allow(clippy::unwrap_used)]
//! synthetic predictors, `metrics.json` and the plots.

use actorcast_metrics::*;
use actorcast_scene::{ActorFrame, DVec2, Prediction, PredictorInput, Sample, TrackedState};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

fn state(t: f64) -> TrackedState {
    TrackedState { width: 1.8, ..TrackedState::moving(t, DVec2::ZERO, DVec2::new(10.0, 0.0)) }
}

/// A sample of actor `actor` at step `step` driving +x at 10 m/s (1 m per 0.1 s step), horizon `h`.
fn sample(actor: u64, step: usize, h: usize) -> Sample {
    let cur = state(step as f64 * 0.1);
    Sample {
        input: PredictorInput { track_index: 0, actor, step, t: cur.t, current: cur, frame: ActorFrame::of(&cur), history: vec![cur] },
        future: (1..=h).map(|k| DVec2::new(k as f64, 0.0)).collect(),
        future_headings: vec![0.0; h],
        is_static: false,
    }
}

fn pred(points: Vec<DVec2>, sigma: Option<Vec<f64>>) -> Prediction {
    Prediction { points, sigma, sigma_along_cross: None }
}

#[test]
fn hand_computed_table_numbers() {
    // Two samples, H = 2. Sample A: errors (3, 4) → d = 5 (along 3, cross 4) at h = 1; exact at h = 2.
    // Sample B: 1 m behind at both steps (d = along = 1, cross = 0).
    let s = vec![sample(1, 10, 2), sample(2, 10, 2)];
    let p =
        vec![pred(vec![DVec2::new(4.0, 4.0), DVec2::new(2.0, 0.0)], None), pred(vec![DVec2::new(0.0, 0.0), DVec2::new(1.0, 0.0)], None)];
    let mut ev = Evaluation::new(EvalConfig::default()).unwrap();
    ev.evaluate("M", &s, &p).unwrap();
    let r = ev.report().unwrap();
    let m = r.method("M").unwrap();
    // Horizon means: A = (2.5, 1.5, 2.0), B = (1, 1, 0) → Table 1 = (1.75, 1.25, 1.0).
    assert!((m.displacement.mean - 1.75).abs() < 1e-12);
    assert!((m.along_track.mean - 1.25).abs() < 1e-12);
    assert!((m.cross_track.mean - 1.0).abs() < 1e-12);
    // Bootstrap of two values {2.5, 1} lies within [1, 2.5].
    assert!(m.displacement.lo >= 1.0 - 1e-12 && m.displacement.hi <= 2.5 + 1e-12);
    // Per horizon: h = 1 → d mean (5 + 1)/2 = 3; h = 2 → (0 + 1)/2 = 0.5.
    assert!((m.per_horizon[0].displacement.mean - 3.0).abs() < 1e-12);
    assert!((m.per_horizon[1].displacement.mean - 0.5).abs() < 1e-12);
    assert!((m.per_horizon[1].horizon_s - 0.2).abs() < 1e-12);
    assert!((m.per_horizon[0].cross_track.mean - 2.0).abs() < 1e-12);
    assert_eq!(m.samples, 2);
    assert!(m.calibration_error.is_none() && m.reliability.is_empty());
}

#[test]
fn nan_prediction_is_rejected_naming_method_sample_and_step() {
    let s = vec![sample(1, 10, 3), sample(7, 42, 3)];
    let mut bad = vec![DVec2::new(1.0, 0.0), DVec2::new(2.0, 0.0), DVec2::new(3.0, 0.0)];
    bad[2].y = f64::NAN;
    let p = vec![pred(vec![DVec2::X; 3], None), pred(bad, None)];
    let mut ev = Evaluation::new(EvalConfig::default()).unwrap();
    let err = ev.evaluate("UKF", &s, &p).unwrap_err().to_string();
    assert!(err.contains("`UKF`"), "{err}");
    assert!(err.contains("sample 1"), "{err}");
    assert!(err.contains("actor 7") && err.contains("step 42"), "{err}");
    assert!(err.contains("point 2 is not finite"), "{err}");
    // Nothing was recorded.
    assert_eq!(ev.sample_count("UKF"), 0);
    // Wrong length and bad sigma are rejected too.
    let err = ev.evaluate("UKF", &s[..1], &[pred(vec![DVec2::X; 2], None)]).unwrap_err().to_string();
    assert!(err.contains("2 points, expected H = 3"), "{err}");
    let err = ev.evaluate("UKF", &s[..1], &[pred(vec![DVec2::X; 3], Some(vec![1.0, 0.0, 1.0]))]).unwrap_err().to_string();
    assert!(err.contains("sigma 1"), "{err}");
    let err = ev.evaluate("UKF", &s, &p[..1]).unwrap_err().to_string();
    assert!(err.contains("2 samples but 1 predictions"), "{err}");
}

#[test]
fn paired_difference_judges_two_methods_on_the_same_samples() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let h = 5;
    let samples: Vec<Sample> = (0..400).map(|i| sample(i, 10, h)).collect();
    // Method A: lateral offset uniform in [0, 4) m; method B: A's offset + 0.1 m (always worse by exactly 0.1 m).
    let offs: Vec<f64> = (0..400).map(|_| rng.random_range(0.0..4.0)).collect();
    let mk = |extra: f64| -> Vec<Prediction> {
        samples.iter().zip(&offs).map(|(s, o)| pred(s.future.iter().map(|p| *p + DVec2::new(0.0, o + extra)).collect(), None)).collect()
    };
    let mut ev = Evaluation::new(EvalConfig::default()).unwrap();
    ev.evaluate("A", &samples, &mk(0.0)).unwrap();
    ev.evaluate("B", &samples, &mk(0.1)).unwrap();
    let d = ev.paired_difference("A", "B").unwrap();
    assert!((d.displacement.mean + 0.1).abs() < 1e-9);
    // Every paired difference is exactly −0.1: the interval collapses onto it, though the two
    // methods' own intervals overlap.
    assert!((d.displacement.lo + 0.1).abs() < 1e-9 && (d.displacement.hi + 0.1).abs() < 1e-9, "{d:?}");
    let r = ev.report().unwrap();
    assert_eq!(r.paired.len(), 1);
    let (a, b) = (r.method("A").unwrap(), r.method("B").unwrap());
    assert!(a.displacement.hi > b.displacement.lo, "unpaired intervals overlap: {a:?} {b:?}");
    // Different sample sets cannot be paired.
    ev.evaluate("C", &samples[..10], &mk(0.0)[..10]).unwrap();
    assert!(ev.paired_difference("A", "C").is_err());
    assert!(ev.paired_difference("A", "nope").is_err());
}

/// Predictions whose displacement errors are drawn from a half-normal with scale `true_sigma`,
/// reporting `reported_sigma`.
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
                    let dir = DVec2::from_angle(rng.random_range(0.0..std::f64::consts::TAU));
                    *p + dir * d.abs()
                })
                .collect();
            pred(points, Some(vec![reported_sigma; s.future.len()]))
        })
        .collect()
}

#[test]
fn reliability_of_calibrated_and_overconfident_predictors() {
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let h = 30;
    let samples: Vec<Sample> = (0..2000).map(|i| sample(i, 10, h)).collect();
    let mut ev = Evaluation::new(EvalConfig::default()).unwrap();
    ev.evaluate("calibrated", &samples, &synthetic(&samples, &mut rng, 0.8, 0.8)).unwrap();
    ev.evaluate("overconfident", &samples, &synthetic(&samples, &mut rng, 0.8, 0.4)).unwrap();
    for step in [10, 30] {
        let cal = ev.reliability("calibrated", step).unwrap();
        assert_eq!(cal.samples, 2000);
        // Binomial sd at n = 2000 is ≤ 0.011; allow 4 sd.
        for (e, o) in cal.expected.iter().zip(&cal.observed) {
            assert!((e - o).abs() < 0.045, "calibrated at h = {step}: p = {e}, observed {o}");
        }
        assert!(cal.calibration_error() < 0.02, "{}", cal.calibration_error());
        // σ̂ half the truth: P(d ≤ q_p(σ/2)) = erf(erfinv(p)/2) < p for all p.
        let over = ev.reliability("overconfident", step).unwrap();
        for (e, o) in over.expected.iter().zip(&over.observed) {
            let exact = statrs::function::erf::erf(statrs::function::erf::erf_inv(*e) / 2.0);
            assert!(o < e, "over-confident must be below the diagonal: p = {e}, observed {o}");
            assert!((o - exact).abs() < 0.045, "p = {e}: observed {o}, theory {exact}");
        }
        assert!(over.calibration_error() > 0.15, "{}", over.calibration_error());
        assert!(over.mean_signed_gap() < -0.15);
    }
    let r = ev.report().unwrap();
    let m = r.method("overconfident").unwrap();
    assert_eq!(m.reliability.iter().map(|d| d.horizon_step).collect::<Vec<_>>(), vec![10, 30]);
    assert_eq!(m.calibration_error_per_step.len(), 30);
    assert!(m.calibration_error.unwrap() > 0.15);
    assert!(r.method("calibrated").unwrap().calibration_error.unwrap() < 0.02);
}

#[test]
fn metrics_json_round_trip_and_plots_are_valid() {
    // Set ACTORCAST_KEEP_PLOTS=<dir> to keep the figures for inspection.
    let tmp = tempfile::tempdir().unwrap();
    let keep = std::env::var_os("ACTORCAST_KEEP_PLOTS").map(std::path::PathBuf::from);
    let dir: &std::path::Path = keep.as_deref().unwrap_or(tmp.path());
    std::fs::create_dir_all(dir).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let samples: Vec<Sample> = (0..300).map(|i| sample(i % 3, 10 + i as usize, 30)).collect();
    let mut ev = Evaluation::new(EvalConfig::default()).unwrap();
    ev.evaluate("MNv2 (Eq. 5)", &samples, &synthetic(&samples, &mut rng, 0.5, 0.5)).unwrap();
    ev.evaluate("UKF", &samples, &synthetic(&samples, &mut rng, 1.0, 0.5)).unwrap();
    let r = ev.report().unwrap();
    let path = dir.join("metrics.json");
    r.write_json(&path).unwrap();
    let back = MetricsReport::read_json(&path).unwrap();
    assert_eq!(back.methods.len(), 2);
    assert_eq!(back.methods[0].name, "MNv2 (Eq. 5)");
    assert!((back.methods[1].displacement.mean - r.methods[1].displacement.mean).abs() < 1e-12);
    assert!(r.table_markdown().contains("| UKF | 300 |"));
    // Reading a broken file names it.
    std::fs::write(dir.join("bad.json"), b"{").unwrap();
    let err = MetricsReport::read_json(&dir.join("bad.json")).unwrap_err().to_string();
    assert!(err.contains("bad.json"), "{err}");

    let mut files = vec![plot_error_vs_horizon(&r, ErrorKind::Displacement, "Displacement error vs horizon", &dir.join("fig6")).unwrap()];
    let d10 = ev.reliability("MNv2 (Eq. 5)", 10).unwrap();
    let d30 = ev.reliability("MNv2 (Eq. 5)", 30).unwrap();
    files.push(plot_reliability(&[("MNv2", &d10), ("MNv2", &d30)], "Reliability, 1 s and 3 s", &dir.join("fig4")).unwrap());
    // One actor through an event: actor 0's samples.
    let idx: Vec<usize> = (0..samples.len()).filter(|&i| samples[i].actor == 0).collect();
    let s0: Vec<Sample> = idx.iter().map(|&i| samples[i].clone()).collect();
    let p_all = synthetic(&samples, &mut rng, 0.5, 0.5);
    let p0: Vec<Prediction> = idx.iter().map(|&i| p_all[i].clone()).collect();
    let hm = ErrorHeatmap::from_samples("MNv2", &s0, &p0, 0.1).unwrap();
    assert_eq!(hm.times.len(), 100);
    assert_eq!(hm.horizon(), 30);
    assert!(hm.times.windows(2).all(|w| w[1] > w[0]) && hm.times[0] == 0.0);
    files.push(plot_heatmap(&hm, HeatmapKind::CrossTrack, "Cross-track error, MNv2", None, &dir.join("fig5_cross")).unwrap());
    files.push(plot_heatmap(&hm, HeatmapKind::AlongTrack, "Along-track error, MNv2", Some(2.0), &dir.join("fig5_along")).unwrap());
    for f in &files {
        let bytes = std::fs::read(&f.png).unwrap();
        let dec = png::Decoder::new(std::io::Cursor::new(bytes));
        let mut reader = dec.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert!(info.width >= 600 && info.height >= 400);
        // Not blank: many non-white pixels.
        let inked = buf.chunks(3).filter(|p| p.iter().any(|&c| c < 200)).count();
        assert!(inked > 2000, "{}: only {inked} inked pixels", f.png.display());
        let svg = std::fs::read_to_string(&f.svg).unwrap();
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"), "{}", f.svg.display());
        assert!(svg.contains("<text"), "{}: no text", f.svg.display());
        assert!(svg.contains("[s]") || svg.contains("fraction"), "{}: axis label missing", f.svg.display());
    }
    // Axis descriptions and legends are in the SVG text.
    let svg = std::fs::read_to_string(&files[0].svg).unwrap();
    assert!(svg.contains("Prediction horizon [s]") && svg.contains("Displacement error [m]") && svg.contains("UKF (mean"));
    let svg = std::fs::read_to_string(&files[1].svg).unwrap();
    assert!(svg.contains("perfect calibration") && svg.contains("cal. error"));
    // A heatmap refuses samples of two actors.
    let err = ErrorHeatmap::from_samples("M", &samples[..2], &p_all[..2], 0.1).unwrap_err().to_string();
    assert!(err.contains("one actor"), "{err}");
}
