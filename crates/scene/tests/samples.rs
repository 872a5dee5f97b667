//! Sample windows on hand-built scenes: exact counts, exact futures, gaps, static and class filters, order.
#![allow(clippy::unwrap_used)]

use std::sync::Arc;

use actorcast_scene::{
    ActorClass, DVec2, Map, SampleConfig, Scene, SceneMeta, TimeGrid, Track, TrackedState, extract_samples, extract_samples_with_stats,
    normalize_angle,
};

fn st(t: f64, p: DVec2, heading: f64, speed: f64, yaw_rate: f64) -> TrackedState {
    let f = DVec2::from_angle(heading);
    TrackedState {
        t,
        position: p,
        velocity: f * speed,
        acceleration: f.perp() * (speed * yaw_rate),
        heading: normalize_angle(heading),
        yaw_rate,
        length: 4.5,
        width: 1.9,
        covariance: None,
    }
}

/// A track moving in a straight line at `speed` along +x from `first_step` for `len` steps.
fn straight(id: u64, class: ActorClass, grid: &TimeGrid, first_step: usize, len: usize, y: f64, speed: f64) -> Track {
    let states =
        (first_step..first_step + len).map(|k| Some(st(grid.time(k), DVec2::new(speed * grid.time(k), y), 0.0, speed, 0.0))).collect();
    Track { id, class, first_step, states }
}

fn scene(grid: TimeGrid, tracks: Vec<Track>) -> Scene {
    Scene::new("hand-built", Arc::new(Map::empty()), tracks, grid, SceneMeta::default()).unwrap()
}

fn cfg(history: usize, horizon: usize, stride: usize) -> SampleConfig {
    SampleConfig { history, horizon, stride, ..SampleConfig::default() }
}

/// A fully observed moving track of L steps yields one window per j in K−1 … L−H−1 (step `stride`):
/// ⌈(L − H − K + 1) / stride⌉ of them.
#[test]
fn exact_window_counts() {
    let grid = TimeGrid::hz10(0.0, 91);
    // 15 m/s: even a K = 1, H = 1 window (0.1 s, 1.5 m) is above the 1 m static threshold.
    let s = scene(grid, vec![straight(1, ActorClass::Vehicle, &grid, 0, 91, 0.0, 15.0)]);
    for &(k, h, stride, expected) in
        &[(5, 30, 1, 57), (1, 30, 1, 61), (5, 30, 10, 6), (5, 30, 7, 9), (1, 1, 1, 90), (5, 86, 1, 1), (5, 87, 1, 0), (91, 1, 1, 0)]
    {
        let v = extract_samples(&s, &cfg(k, h, stride)).unwrap();
        assert_eq!(v.len(), expected, "K {k} H {h} stride {stride}");
        if let Some(first) = v.first() {
            assert_eq!(first.step, k - 1);
            assert_eq!(first.history.len(), k);
            assert_eq!(first.future.len(), h);
            assert_eq!(first.future_headings.len(), h);
            assert_eq!(first.history.last(), Some(&first.current));
        }
        assert!(v.windows(2).all(|w| w[1].step - w[0].step == stride));
    }
    // The paper's defaults (K = 5, H = 30): windows need 3.5 s of track.
    let d = SampleConfig::default();
    assert_eq!((d.history, d.horizon, d.stride), (5, 30, 1));
    assert_eq!(extract_samples(&s, &d).unwrap().len(), 57);
}

/// A constant-speed turn: the actor drives a circle of radius R = v/ω. In the actor frame at t_j the
/// future positions are (R sin ωτ, R (1 − cos ωτ)) and headings ωτ, for τ = 0.1 … 3 s.
#[test]
fn constant_speed_turn_futures_are_the_circle() {
    let (v, w, h0) = (8.0, 0.35, 2.8);
    let r = v / w;
    let grid = TimeGrid::hz10(12.5, 80);
    let c = DVec2::new(-300.0, 400.0);
    let states = (0..80)
        .map(|k| {
            let th = h0 + w * 0.1 * k as f64;
            // On the circle about c, moving counter-clockwise: position c + R (sin θ, −cos θ).
            Some(st(grid.time(k), c + r * DVec2::new(th.sin(), -th.cos()), th, v, w))
        })
        .collect();
    let s = scene(grid, vec![Track { id: 9, class: ActorClass::Vehicle, first_step: 0, states }]);
    let samples = extract_samples(&s, &SampleConfig::default()).unwrap();
    assert_eq!(samples.len(), 80 - 30 - 4);
    for smp in &samples {
        assert!((smp.t - (12.5 + 0.1 * smp.step as f64)).abs() < 1e-12);
        for (i, (p, hd)) in smp.future.iter().zip(&smp.future_headings).enumerate() {
            let a = w * 0.1 * (i + 1) as f64;
            let truth = DVec2::new(r * a.sin(), r * (1.0 - a.cos()));
            assert!((*p - truth).length() < 1e-9, "step {} i {i}: {p} vs {truth}", smp.step);
            assert!((hd - a).abs() < 1e-12);
        }
        // The paper's state vector: speed, longitudinal acceleration 0, yaw rate.
        let sv = smp.state_vector();
        assert!((sv[0] - v).abs() < 1e-12 && sv[1].abs() < 1e-12 && (sv[2] - w).abs() < 1e-15);
    }
}

/// A gap at step g removes exactly the windows j with j − K + 1 ≤ g ≤ j + H.
#[test]
fn windows_touching_a_gap_are_excluded() {
    let grid = TimeGrid::hz10(0.0, 60);
    let mut tr = straight(4, ActorClass::Vehicle, &grid, 0, 60, 0.0, 10.0);
    let g = 40;
    tr.states[g] = None;
    let s = scene(grid, vec![tr]);
    let (k, h) = (5, 10);
    let (v, stats) = extract_samples_with_stats(&s, &cfg(k, h, 1)).unwrap();
    let steps: Vec<usize> = v.iter().map(|x| x.step).collect();
    let expected: Vec<usize> = (k - 1..60 - h).filter(|&j| !(j + 1 - k <= g && g <= j + h)).collect();
    assert_eq!(steps, expected);
    assert_eq!(steps.first(), Some(&4));
    assert_eq!(steps.last(), Some(&49));
    assert!(!steps.contains(&30) && steps.contains(&29) && !steps.contains(&44) && steps.contains(&45));
    assert_eq!(stats.incomplete, 15);
    assert_eq!(stats.kept, expected.len());
    // A track that starts late only yields windows with a full history.
    let s = scene(grid, vec![straight(5, ActorClass::Vehicle, &grid, 20, 40, 0.0, 10.0)]);
    let v = extract_samples(&s, &cfg(k, h, 1)).unwrap();
    assert_eq!(v.first().unwrap().step, 24);
    assert_eq!(v.len(), 60 - h - 24);
}

/// The static rule: static when no state of the window is farther than the threshold from the
/// current position. At exactly the threshold the actor is static; just below the displacement it
/// is moving.
#[test]
fn static_filter_exactly_at_threshold() {
    let grid = TimeGrid::hz10(0.0, 3);
    // K = 1, H = 2: one window at j = 0; the last state is 0.75 m away (exact in binary).
    let states = [0.0, 0.25, 0.75].iter().enumerate().map(|(k, x)| Some(st(grid.time(k), DVec2::new(*x, 2.0), 0.0, 0.0, 0.0))).collect();
    let s = scene(grid, vec![Track { id: 1, class: ActorClass::Vehicle, first_step: 0, states }]);
    let at = |thr: f64, keep: bool| {
        let c = SampleConfig { history: 1, horizon: 2, static_max_displacement: thr, keep_static: keep, ..SampleConfig::default() };
        extract_samples_with_stats(&s, &c).unwrap()
    };
    let (v, stats) = at(0.75, false);
    assert!(v.is_empty());
    assert_eq!(stats.static_removed, 1);
    let (v, _) = at(0.75, true);
    assert_eq!(v.len(), 1);
    assert!(v[0].is_static);
    let (v, stats) = at(0.75f64.next_down(), false);
    assert_eq!(v.len(), 1);
    assert!(!v[0].is_static);
    assert_eq!(stats.static_removed, 0);
    // History counts too: a big move in the past makes the actor non-static.
    let states = [-5.0, 0.0, 0.0].iter().enumerate().map(|(k, x)| Some(st(grid.time(k), DVec2::new(*x, 0.0), 0.0, 0.0, 0.0))).collect();
    let s = scene(grid, vec![Track { id: 1, class: ActorClass::Vehicle, first_step: 0, states }]);
    let c = SampleConfig { history: 2, horizon: 1, ..SampleConfig::default() };
    let v = extract_samples(&s, &c).unwrap();
    assert_eq!(v.len(), 1);
    assert!(!v[0].is_static);
}

/// Only the configured classes are sampled (vehicles by default).
#[test]
fn class_filter() {
    let grid = TimeGrid::hz10(0.0, 40);
    let tracks = vec![
        straight(1, ActorClass::Pedestrian, &grid, 0, 40, 5.0, 1.5),
        straight(2, ActorClass::Vehicle, &grid, 0, 40, 0.0, 10.0),
        straight(3, ActorClass::Cyclist, &grid, 0, 40, -5.0, 5.0),
    ];
    let s = scene(grid, tracks);
    let c = SampleConfig { horizon: 10, ..SampleConfig::default() };
    let (v, stats) = extract_samples_with_stats(&s, &c).unwrap();
    assert!(v.iter().all(|x| x.actor == 2 && x.track_index == 1));
    assert_eq!(v.len(), 26);
    assert_eq!(stats.wrong_class, 2 * 26);
    let c = SampleConfig { horizon: 10, classes: vec![ActorClass::Pedestrian, ActorClass::Cyclist], ..SampleConfig::default() };
    let v = extract_samples(&s, &c).unwrap();
    assert_eq!(v.len(), 52);
    assert!(v.iter().all(|x| x.actor != 2));
    let c = SampleConfig { horizon: 10, classes: vec![], ..SampleConfig::default() };
    assert!(extract_samples(&s, &c).unwrap().is_empty());
}

/// Order: step-major, then track order (the order of `Scene::tracks`, not ids); deterministic.
#[test]
fn deterministic_step_major_order() {
    let grid = TimeGrid::hz10(0.0, 50);
    let tracks = vec![
        straight(30, ActorClass::Vehicle, &grid, 0, 50, 0.0, 10.0),
        straight(10, ActorClass::Vehicle, &grid, 10, 40, 4.0, 12.0),
        straight(20, ActorClass::Vehicle, &grid, 0, 30, 8.0, 8.0),
    ];
    let s = scene(grid, tracks);
    let c = SampleConfig { horizon: 10, ..SampleConfig::default() };
    let v = extract_samples(&s, &c).unwrap();
    let keys: Vec<(usize, usize)> = v.iter().map(|x| (x.step, x.track_index)).collect();
    let mut sorted = keys.clone();
    sorted.sort();
    assert_eq!(keys, sorted);
    // At step 14 all three tracks have full windows: in track order 30, 10, 20.
    let at14: Vec<u64> = v.iter().filter(|x| x.step == 14).map(|x| x.actor).collect();
    assert_eq!(at14, vec![30, 10, 20]);
    assert_eq!(v, extract_samples(&s, &c).unwrap());
    // Counts per track: 30 → steps 4..40, 10 → 14..40, 20 → 4..20.
    let n = |id| v.iter().filter(|x| x.actor == id).count();
    assert_eq!((n(30), n(10), n(20)), (36, 26, 16));
}
