//! The UKF on noisy synthetic detections with an independently integrated ground truth.
#![allow(clippy::unwrap_used)]

use actorcast_scene::{DVec2, TrackedState, normalize_angle};
use actorcast_tracking::{Detection, UkfConfig, filter_detections};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

const DT: f64 = 0.1;
/// Detector noise of the scenarios: σ_pos = 0.2 m per coordinate, σ_heading = 2°.
const SIGMA_POS: f64 = 0.2;
const SIGMA_HEADING_DEG: f64 = 2.0;
/// Outputs before this step are the settling period (1.5 s) and are not scored.
const SETTLE: usize = 15;

#[derive(Debug, Clone, Copy)]
struct Truth {
    p: DVec2,
    heading: f64,
    speed: f64,
}

/// Ground truth by fine (1 ms, midpoint) integration of continuous speed and yaw-rate profiles,
/// independent of the tracker's CTRA code.
fn integrate(h0: f64, steps: usize, speed: impl Fn(f64) -> f64, yaw_rate: impl Fn(f64) -> f64) -> Vec<Truth> {
    let sub = 100;
    let h = DT / sub as f64;
    let (mut p, mut th) = (DVec2::new(50.0, -20.0), h0);
    let mut out = vec![Truth { p, heading: th, speed: speed(0.0) }];
    for k in 0..steps - 1 {
        for i in 0..sub {
            let t = k as f64 * DT + (i as f64 + 0.5) * h;
            let th_mid = th + 0.5 * h * yaw_rate(t);
            p += h * speed(t) * DVec2::from_angle(th_mid);
            th += h * yaw_rate(t);
        }
        let t = (k + 1) as f64 * DT;
        out.push(Truth { p, heading: th, speed: speed(t) });
    }
    out
}

fn smoothstep(u: f64) -> f64 {
    let u = u.clamp(0.0, 1.0);
    u * u * (3.0 - 2.0 * u)
}

/// A car braking 12 → 6 m/s over t = 1…4 s (peak −3 m/s², peak jerk 4 m/s³) and turning 90° left
/// over t = 3…7 s (yaw rate π/4·sin² ramp, peak 0.785 rad/s), 9 s in all.
fn braking_turn(h0: f64) -> Vec<Truth> {
    let wp = std::f64::consts::FRAC_PI_4;
    integrate(
        h0,
        91,
        |t| 12.0 - 6.0 * smoothstep((t - 1.0) / 3.0),
        move |t| if (3.0..7.0).contains(&t) { wp * (std::f64::consts::PI * (t - 3.0) / 4.0).sin().powi(2) } else { 0.0 },
    )
}

fn detections(truth: &[Truth], seed: u64, drop: f64) -> Vec<Option<Detection>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let np = Normal::new(0.0, SIGMA_POS).unwrap();
    let nh = Normal::new(0.0, SIGMA_HEADING_DEG.to_radians()).unwrap();
    truth
        .iter()
        .enumerate()
        .map(|(k, tr)| {
            let d = Detection {
                t: k as f64 * DT,
                position: tr.p + DVec2::new(np.sample(&mut rng), np.sample(&mut rng)),
                heading: normalize_angle(tr.heading + nh.sample(&mut rng)),
                length: 4.6 + 0.1 * np.sample(&mut rng),
                width: 1.9 + 0.1 * np.sample(&mut rng),
                speed: None,
            };
            let dropped = k > 0 && rng.random::<f64>() < drop;
            (!dropped).then_some(d)
        })
        .collect()
}

#[derive(Debug)]
struct Scores {
    rms_speed: f64,
    rms_heading_deg: f64,
    rms_pos: f64,
    scored: usize,
}

fn score(truth: &[Truth], out: &[Option<TrackedState>]) -> Scores {
    let (mut se, mut he, mut pe, mut n) = (0.0, 0.0, 0.0, 0usize);
    for (tr, s) in truth.iter().zip(out).skip(SETTLE) {
        let Some(s) = s else { continue };
        se += (s.speed() - tr.speed).powi(2);
        he += normalize_angle(s.heading - tr.heading).to_degrees().powi(2);
        pe += (s.position - tr.p).length_squared();
        n += 1;
    }
    let nf = n as f64;
    Scores { rms_speed: (se / nf).sqrt(), rms_heading_deg: (he / nf).sqrt(), rms_pos: (pe / nf).sqrt(), scored: n }
}

/// The same scores for the detections themselves (speed not scored: detections carry none).
fn raw_scores(truth: &[Truth], dets: &[Option<Detection>]) -> Scores {
    let (mut he, mut pe, mut n) = (0.0, 0.0, 0usize);
    for (tr, d) in truth.iter().zip(dets).skip(SETTLE) {
        let Some(d) = d else { continue };
        he += normalize_angle(d.heading - tr.heading).to_degrees().powi(2);
        pe += (d.position - tr.p).length_squared();
        n += 1;
    }
    let nf = n as f64;
    Scores { rms_speed: f64::NAN, rms_heading_deg: (he / nf).sqrt(), rms_pos: (pe / nf).sqrt(), scored: n }
}

/// Bounds for the braking turn with every detection, checked on each of 10 seeds (scored after the
/// 1.5 s settling time). Over 100 seeds with the default config the worst seed reached RMS speed
/// 0.59 m/s, heading 1.72°, position 0.196 m; the bounds leave ≈ 25 % margin. For scale: the raw
/// detections have heading RMS 2° and position RMS 0.28 m, and differencing them would give a speed
/// RMS ≈ 2.8 m/s. Most of the remaining speed error is lag at the braking onset.
const MAX_RMS_SPEED: f64 = 0.75;
const MAX_RMS_HEADING_DEG: f64 = 2.25;
const MAX_RMS_POS: f64 = 0.25;

#[test]
fn braking_turn_is_tracked_within_bounds() {
    let truth = braking_turn(0.4);
    let cfg = UkfConfig::default();
    for seed in 0..10 {
        let dets = detections(&truth, seed, 0.0);
        let out = filter_detections(&dets, 0.0, DT, &cfg).unwrap();
        assert!(out.iter().all(Option::is_some));
        let s = score(&truth, &out);
        eprintln!("seed {seed}: {s:?}");
        assert!(s.rms_speed < MAX_RMS_SPEED, "seed {seed}: {s:?}");
        assert!(s.rms_heading_deg < MAX_RMS_HEADING_DEG, "seed {seed}: {s:?}");
        assert!(s.rms_pos < MAX_RMS_POS, "seed {seed}: {s:?}");
        // The filter beats the raw detections it was fed.
        let raw = raw_scores(&truth, &dets);
        assert!(s.rms_heading_deg < raw.rms_heading_deg && s.rms_pos < raw.rms_pos, "seed {seed}: {s:?} vs raw {raw:?}");
        // Every state carries a finite, symmetric covariance with positive variances.
        for st in out.iter().flatten() {
            let c = st.covariance.unwrap().0;
            assert!((0..6).all(|i| c[i][i] > 0.0 && (0..6).all(|j| (c[i][j] - c[j][i]).abs() < 1e-9)));
            assert!((st.length - 4.6).abs() < 0.1 && (st.width - 1.9).abs() < 0.1);
        }
    }
}

/// 10 % of detections dropped at random: same scenario, bounds 20 % looser, coasted states scored too
/// (worst of 100 seeds: speed 0.635 m/s, heading 2.15°, position 0.235 m).
#[test]
fn ten_percent_dropped_detections_still_track() {
    let truth = braking_turn(-1.0);
    let cfg = UkfConfig::default();
    for seed in 100..110 {
        let dets = detections(&truth, seed, 0.1);
        let dropped = dets.iter().filter(|d| d.is_none()).count();
        assert!(dropped >= 3, "seed {seed}: only {dropped} dropped");
        let out = filter_detections(&dets, 0.0, DT, &cfg).unwrap();
        let s = score(&truth, &out);
        eprintln!("seed {seed} ({dropped} dropped): {s:?}");
        assert_eq!(s.scored, truth.len() - SETTLE, "short gaps are coasted, not dropped");
        assert!(s.rms_speed < 1.2 * MAX_RMS_SPEED, "seed {seed}: {s:?}");
        assert!(s.rms_heading_deg < 1.2 * MAX_RMS_HEADING_DEG, "seed {seed}: {s:?}");
        assert!(s.rms_pos < 1.2 * MAX_RMS_POS, "seed {seed}: {s:?}");
    }
}

/// Driving west-north-west (heading π − 0.6) and turning 90° left: the true heading crosses +π → −π
/// at t ≈ 4.5 s. The filtered heading, unwrapped, must never jump between steps, and must follow the
/// truth there as well as anywhere (worst of 100 seeds: speed 0.60 m/s, heading 1.91°, position 0.195 m).
#[test]
fn heading_across_pi_stays_continuous() {
    let truth = braking_turn(std::f64::consts::PI - 0.6);
    assert!(truth.first().unwrap().heading < std::f64::consts::PI && truth.last().unwrap().heading > std::f64::consts::PI);
    let cfg = UkfConfig::default();
    for seed in 200..205 {
        let out = filter_detections(&detections(&truth, seed, 0.0), 0.0, DT, &cfg).unwrap();
        let h: Vec<f64> = out.iter().map(|s| s.unwrap().heading).collect();
        assert!(h.iter().all(|v| *v > -std::f64::consts::PI && *v <= std::f64::consts::PI));
        let mut wraps = 0;
        for w in h.windows(2) {
            let raw = w[1] - w[0];
            let step = normalize_angle(raw);
            assert!(step.abs() < 0.15, "seed {seed}: heading step {step} rad");
            if (raw - step).abs() > 1.0 {
                wraps += 1;
            }
        }
        assert_eq!(wraps, 1, "seed {seed}: the (−π, π] output wraps exactly once");
        let s = score(&truth, &out);
        eprintln!("seed {seed}: {s:?}");
        assert!(s.rms_speed < MAX_RMS_SPEED && s.rms_heading_deg < MAX_RMS_HEADING_DEG && s.rms_pos < MAX_RMS_POS, "seed {seed}: {s:?}");
    }
}

/// Alignment and coasting: `None` before the first detection, coasting through ≤ max_coast misses,
/// `None` after, and a fresh track (box mean reset) at the next detection.
#[test]
fn coasting_and_reinitialisation() {
    let truth = braking_turn(0.0);
    let mut dets = detections(&truth, 7, 0.0);
    let cfg = UkfConfig { max_coast: 3, ..Default::default() };
    for d in dets.iter_mut().take(4) {
        *d = None;
    }
    for d in dets.iter_mut().skip(30).take(3) {
        *d = None; // a 3-step gap: coasted
    }
    for d in dets.iter_mut().skip(50).take(6) {
        *d = None; // a 6-step gap: 3 coasted, then dropped
    }
    for d in dets.iter_mut().skip(56).flatten() {
        d.length = 9.0;
    }
    let out = filter_detections(&dets, 0.0, DT, &cfg).unwrap();
    assert_eq!(out.len(), dets.len());
    assert!(out[..4].iter().all(Option::is_none));
    assert!(out[4..56].iter().enumerate().all(|(i, s)| s.is_some() != (53..56).contains(&(i + 4))));
    assert!(out[56..].iter().all(Option::is_some));
    // Coasting grows the position variance.
    let var = |k: usize| out[k].unwrap().covariance.unwrap().0[0][0];
    assert!(var(30) > var(29) && var(31) > var(30) && var(33) < var(32));
    // Grid time stamps, and the box mean restarts with the new segment.
    assert!((out[10].unwrap().t - 1.0).abs() < 1e-12);
    assert_eq!(out[56].unwrap().length, 9.0);
    assert!(out[52].unwrap().length < 5.0);
    // Re-initialised from one detection: speed unknown again (σ = init_speed_sigma).
    assert!(out[56].unwrap().covariance.unwrap().0[3][3] == cfg.init_speed_sigma.powi(2));
}

/// Detections with a measured speed (σ 0.5 m/s) tighten the speed estimate further.
#[test]
fn measured_speed_is_fused() {
    let truth = braking_turn(0.4);
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let nv = Normal::new(0.0, 0.5).unwrap();
    let mut dets = detections(&truth, 3, 0.0);
    for (d, tr) in dets.iter_mut().zip(&truth) {
        if let Some(d) = d {
            d.speed = Some(tr.speed + nv.sample(&mut rng));
        }
    }
    let cfg = UkfConfig::default();
    let with = score(&truth, &filter_detections(&dets, 0.0, DT, &cfg).unwrap());
    let without = score(&truth, &filter_detections(&dets, 0.0, DT, &UkfConfig { speed_sigma: None, ..cfg }).unwrap());
    eprintln!("with speed {with:?}, without {without:?}");
    assert!(with.rms_speed < without.rms_speed, "{with:?} vs {without:?}");
}
