//! Noiseless CTRA propagation against closed-form trajectories.
#![allow(clippy::unwrap_used)]

use actorcast_scene::{DVec2, TrackedState, normalize_angle};
use actorcast_tracking::{CtraState, ctra_from_tracked, ctra_step, propagate, tracked_from_ctra, try_propagate};

fn state(heading: f64, speed: f64, accel: f64, yaw_rate: f64) -> TrackedState {
    tracked_from_ctra(&CtraState { x: 120.0, y: -35.0, heading, speed, accel, yaw_rate }, 4.0, 4.6, 1.9)
}

/// Constant speed v and yaw rate ω trace a circle of radius v/ω about c = p₀ + (v/ω)·left(θ₀);
/// `propagate` (30 steps of 0.1 s = 3 s) must sit on it to < 1 mm (it is exact up to round-off).
#[test]
fn constant_turn_rate_matches_the_circle_to_1mm() {
    for &(h0, v, w) in &[(0.3, 10.0, 0.4), (-2.9, 6.0, -0.8), (3.1, 15.0, 0.05), (1.0, 3.0, 1.2), (0.0, -4.0, 0.3)] {
        let s0 = state(h0, v, 0.0, w);
        let out = propagate(&s0, 30, 0.1);
        assert_eq!(out.len(), 30);
        let r = v / w;
        let c = s0.position + r * DVec2::new(-h0.sin(), h0.cos());
        let mut worst: f64 = 0.0;
        for (k, s) in out.iter().enumerate() {
            let t = 0.1 * (k + 1) as f64;
            let th = h0 + w * t;
            let truth = c + r * DVec2::new(th.sin(), -th.cos());
            worst = worst.max((s.position - truth).length());
            assert!(normalize_angle(s.heading - th).abs() < 1e-12);
            assert!((s.t - (4.0 + t)).abs() < 1e-12);
            assert!((s.speed() - v).abs() < 1e-9);
            assert!((s.yaw_rate - w).abs() < 1e-15);
            // Centripetal acceleration v·ω to the left, nothing along the heading.
            assert!((s.acceleration.length() - (v * w).abs()).abs() < 1e-9);
            assert!(s.longitudinal_acceleration().abs() < 1e-9);
        }
        assert!(worst < 1e-3, "heading {h0} v {v} w {w}: worst error {worst} m");
        assert!(worst < 1e-9, "exact integration should be at round-off level, got {worst} m");
    }
}

/// Straight line with constant acceleration: s(t) = v t + a t²/2 along the heading.
#[test]
fn straight_constant_acceleration_is_exact() {
    for &(h0, v, a) in &[(0.7, 8.0, 1.5), (-1.2, 14.0, -3.0), (std::f64::consts::PI, 0.0, 2.0)] {
        let s0 = state(h0, v, a, 0.0);
        let out = propagate(&s0, 30, 0.1);
        for (k, s) in out.iter().enumerate() {
            let t = 0.1 * (k + 1) as f64;
            let d = v * t + 0.5 * a * t * t;
            let truth = s0.position + d * DVec2::from_angle(h0);
            assert!((s.position - truth).length() < 1e-9, "{k}: {} vs {truth}", s.position);
            assert!((s.speed() - (v + a * t)).abs() < 1e-9);
            assert!((s.longitudinal_acceleration() - a).abs() < 1e-12);
            assert!(normalize_angle(s.heading - h0).abs() < 1e-15);
        }
    }
}

/// yaw_rate = 0 is handled exactly (no 0/0), and a tiny yaw rate is continuous with it.
#[test]
fn zero_and_tiny_yaw_rate() {
    let s = CtraState { x: 0.0, y: 0.0, heading: 0.0, speed: 10.0, accel: 0.0, yaw_rate: 0.0 };
    let n = ctra_step(&s, 3.0);
    assert_eq!(n.position(), DVec2::new(30.0, 0.0));
    assert_eq!(n.heading, 0.0);
    let eps = CtraState { yaw_rate: 1e-9, ..s };
    let m = ctra_step(&eps, 3.0);
    assert!((m.position() - n.position()).length() < 1e-6);
    // y ≈ v ω t² / 2 for small ω.
    assert!((m.y - 10.0 * 1e-9 * 9.0 / 2.0).abs() < 1e-15, "{}", m.y);
}

/// CTRA integration is exact, so one 3 s step equals thirty 0.1 s steps (with acceleration and
/// turning together, a spiral with no simple closed form), and both match a fine numerical quadrature.
#[test]
fn one_long_step_equals_many_short_steps_and_quadrature() {
    let s0 = CtraState { x: 5.0, y: 7.0, heading: 2.5, speed: 12.0, accel: -2.0, yaw_rate: 0.5 };
    let mut s = s0;
    for _ in 0..30 {
        s = ctra_step(&s, 0.1);
    }
    let once = ctra_step(&s0, 3.0);
    assert!((once.position() - s.position()).length() < 1e-9);
    assert!(normalize_angle(once.heading - s.heading).abs() < 1e-12);
    assert!((once.speed - s.speed).abs() < 1e-12);
    // Midpoint-rule quadrature of ∫ (v + a t)(cos, sin)(θ + ω t) dt with 300 000 panels.
    let n = 300_000;
    let h = 3.0 / n as f64;
    let mut p = s0.position();
    for i in 0..n {
        let t = (i as f64 + 0.5) * h;
        p += h * (s0.speed + s0.accel * t) * DVec2::from_angle(s0.heading + s0.yaw_rate * t);
    }
    assert!((p - once.position()).length() < 1e-6, "{p} vs {}", once.position());
}

#[test]
fn tracked_round_trip_and_try_propagate() {
    let s0 = state(-0.4, 9.0, 0.5, -0.2);
    let c = ctra_from_tracked(&s0);
    assert!((c.speed - 9.0).abs() < 1e-12 && (c.accel - 0.5).abs() < 1e-12 && (c.yaw_rate + 0.2).abs() < 1e-15);
    assert_eq!(try_propagate(&s0, 30, 0.1).unwrap(), propagate(&s0, 30, 0.1));
    assert!(propagate(&s0, 0, 0.1).is_empty());
}
