//! Bad input gives an `Err` naming the record and field, never a panic.
#![allow(clippy::unwrap_used)]

use actorcast_scene::{DVec2, TrackedState};
use actorcast_tracking::{
    CtraState, Detection, TrackingError, Ukf, UkfConfig, filter_detections, propagate, propagate_with_covariance, tracked_from_ctra,
    try_propagate,
};
use proptest::prelude::*;

fn det(k: usize) -> Detection {
    Detection { t: k as f64 * 0.1, position: DVec2::new(k as f64, 0.0), heading: 0.0, length: 4.5, width: 1.9, speed: None }
}

fn dets(n: usize) -> Vec<Option<Detection>> {
    (0..n).map(|k| Some(det(k))).collect()
}

fn err_of(mut f: impl FnMut(&mut Detection)) -> String {
    let mut d = dets(6);
    if let Some(x) = d[3].as_mut() {
        f(x);
    }
    filter_detections(&d, 0.0, 0.1, &UkfConfig::default()).unwrap_err().to_string()
}

#[test]
fn non_finite_detection_fields_are_named() {
    for (field, msg) in [
        ("position.x", err_of(|d| d.position.x = f64::NAN)),
        ("position.y", err_of(|d| d.position.y = f64::INFINITY)),
        ("heading", err_of(|d| d.heading = f64::NEG_INFINITY)),
        ("length", err_of(|d| d.length = f64::NAN)),
        ("width", err_of(|d| d.width = f64::INFINITY)),
        ("speed", err_of(|d| d.speed = Some(f64::NAN))),
        ("t", err_of(|d| d.t = f64::NAN)),
    ] {
        assert!(msg.starts_with("detection 3:"), "{msg}");
        assert!(msg.contains(&format!("`{field}`")), "{field}: {msg}");
        assert!(msg.contains("not finite"), "{msg}");
    }
}

#[test]
fn invalid_detection_values_are_named() {
    let m = err_of(|d| d.length = 0.0);
    assert_eq!(m, "detection 3: field `length` is invalid: 0 m is not positive");
    let m = err_of(|d| d.width = -1.0);
    assert!(m.contains("`width`") && m.contains("not positive"), "{m}");
    let m = err_of(|d| d.t = 0.5);
    assert!(m.starts_with("detection 3: field `t`") && m.contains("off the grid"), "{m}");
}

#[test]
fn bad_dt_and_t0_are_rejected() {
    for dt in [0.0, -0.1, f64::NAN, f64::INFINITY] {
        let e = filter_detections(&dets(3), 0.0, dt, &UkfConfig::default()).unwrap_err();
        assert!(matches!(e, TrackingError::InvalidDt { .. }), "{e}");
        assert!(e.to_string().contains("`dt`"), "{e}");
        let s = tracked_from_ctra(&CtraState::default(), 0.0, 4.0, 2.0);
        let e = try_propagate(&s, 3, dt).unwrap_err();
        assert!(e.to_string().contains("`dt`"), "{e}");
        assert!(propagate_with_covariance(&s, 3, dt, &UkfConfig::default()).is_err());
    }
    let e = filter_detections(&dets(3), f64::NAN, 0.1, &UkfConfig::default()).unwrap_err();
    assert!(e.to_string().contains("`t0`"), "{e}");
}

#[test]
fn bad_config_is_named() {
    for (field, cfg) in [
        ("position_sigma", UkfConfig { position_sigma: 0.0, ..Default::default() }),
        ("heading_sigma", UkfConfig { heading_sigma: f64::NAN, ..Default::default() }),
        ("speed_sigma", UkfConfig { speed_sigma: Some(-1.0), ..Default::default() }),
        ("jerk_sigma", UkfConfig { jerk_sigma: f64::INFINITY, ..Default::default() }),
        ("alpha", UkfConfig { alpha: 0.0, ..Default::default() }),
        ("kappa", UkfConfig { kappa: -6.0, ..Default::default() }),
    ] {
        let e = filter_detections(&dets(3), 0.0, 0.1, &cfg).unwrap_err();
        assert!(e.to_string().contains(&format!("`{field}`")), "{field}: {e}");
        assert!(Ukf::new(&cfg, &det(0)).is_err());
    }
}

#[test]
fn bad_tracked_state_is_named() {
    let mut s = tracked_from_ctra(&CtraState::default(), 0.0, 4.0, 2.0);
    s.velocity.x = f64::NAN;
    let e = try_propagate(&s, 3, 0.1).unwrap_err();
    assert!(e.to_string().contains("`velocity.x`"), "{e}");
    let e = Ukf::from_tracked(&UkfConfig::default(), &s).unwrap_err();
    assert!(e.to_string().contains("`velocity.x`"), "{e}");
    // Overflowing (finite) inputs are caught too.
    let huge = tracked_from_ctra(&CtraState { x: 1e308, speed: 1e308, accel: 1e308, ..Default::default() }, 0.0, 4.0, 2.0);
    assert!(matches!(try_propagate(&huge, 30, 0.1), Err(TrackingError::Diverged { .. })));
}

#[test]
fn config_round_trips_through_json_with_defaults() {
    let cfg: UkfConfig = serde_json::from_str(r#"{"position_sigma": 0.1, "speed_sigma": null}"#).unwrap();
    assert_eq!(cfg.position_sigma, 0.1);
    assert_eq!(cfg.speed_sigma, None);
    assert_eq!(cfg.jerk_sigma, UkfConfig::default().jerk_sigma);
    let back: UkfConfig = serde_json::from_str(&serde_json::to_string(&cfg).unwrap()).unwrap();
    assert_eq!(back, cfg);
}

/// Any f64, weighted towards the troublesome ones.
fn any_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        4 => -50.0..50.0f64,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(0.0),
        1 => Just(1e300),
        1 => Just(-1e300),
        1 => Just(1e-300),
        1 => any::<f64>(),
    ]
}

fn detection_at(k: usize) -> impl Strategy<Value = Option<Detection>> {
    let base = k as f64 * 0.1;
    prop::option::weighted(
        0.85,
        (any_f64(), any_f64(), any_f64(), any_f64(), any_f64(), any_f64(), prop::option::of(any_f64()), prop::bool::weighted(0.9))
            .prop_map(move |(x, y, h, l, w, dt_noise, v, on_grid)| {
                // Mostly on the grid and with a sane box, so the filter itself gets exercised.
                let t = if on_grid { base } else { base + dt_noise };
                let length = if l.is_finite() && l > 0.0 {
                    l
                } else if on_grid {
                    4.5
                } else {
                    l
                };
                Some(Detection { t, position: DVec2::new(x, y), heading: h, length, width: if w > 0.0 { w } else { 1.8 }, speed: v })
            }),
    )
    .prop_map(Option::flatten)
}

fn detections() -> impl Strategy<Value = Vec<Option<Detection>>> {
    (0usize..40).prop_flat_map(|n| (0..n).map(detection_at).collect::<Vec<_>>())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    /// filter_detections never panics; when it succeeds every output is a valid (finite) state.
    #[test]
    fn filter_detections_never_panics(d in detections(), dt in prop_oneof![3 => Just(0.1), 1 => any_f64()]) {
        if let Ok(out) = filter_detections(&d, 0.0, dt, &UkfConfig::default()) {
            prop_assert_eq!(out.len(), d.len());
            for s in out.iter().flatten() {
                prop_assert!(s.validate(|| "out".into()).is_ok(), "{:?}", s);
            }
        }
    }

    /// propagate never panics; try_propagate succeeds only with finite outputs.
    #[test]
    fn propagate_never_panics(
        a in prop::array::uniform6(any_f64()),
        steps in 0usize..40,
        dt in any_f64(),
    ) {
        let s: TrackedState = tracked_from_ctra(&CtraState::from_array(a), 0.0, 4.5, 1.9);
        let out = propagate(&s, steps, dt);
        prop_assert_eq!(out.len(), steps);
        if let Ok(out) = try_propagate(&s, steps, dt) {
            prop_assert!(out.iter().all(|s| s.position.is_finite() && s.velocity.is_finite()));
        }
        if let Ok(out) = propagate_with_covariance(&s, steps.min(10), dt, &UkfConfig::default()) {
            prop_assert!(out.iter().all(|s| s.validate(|| "out".into()).is_ok()));
        }
    }
}
