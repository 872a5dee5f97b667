//! Bad scene and map data give an `Err` naming the record and field; random garbage never panics.
#![allow(clippy::unwrap_used)]

use std::sync::Arc;

use actorcast_scene::{
    ActorClass, DVec2, Lane, LineKind, Map, MapLine, OrientedRect, Polygon, SampleConfig, Scene, SceneError, SceneMeta, StateCovariance,
    TimeGrid, Track, TrackedState, extract_samples,
};
use proptest::prelude::*;

fn st(t: f64, x: f64) -> TrackedState {
    TrackedState::moving(t, DVec2::new(x, 0.0), DVec2::new(10.0, 0.0))
}

fn track(id: u64, grid: &TimeGrid, n: usize) -> Track {
    Track { id, class: ActorClass::Vehicle, first_step: 0, states: (0..n).map(|k| Some(st(grid.time(k), k as f64))).collect() }
}

fn build(tracks: Vec<Track>, grid: TimeGrid) -> Result<Scene, SceneError> {
    Scene::new("s1", Arc::new(Map::empty()), tracks, grid, SceneMeta::default())
}

/// A time grid far longer than its tracks (here `usize::MAX` steps) is walked only where tracks are:
/// extraction once looped over every grid step (found hanging by the property below).
#[test]
fn a_huge_time_grid_with_short_tracks_extracts_quickly() {
    let grid = TimeGrid { t0: 0.0, dt: 0.1, len: usize::MAX };
    let mut late = track(2, &grid, 30);
    late.first_step = 1_000;
    for (k, s) in late.states.iter_mut().enumerate() {
        s.as_mut().unwrap().t = grid.time(1_000 + k);
    }
    let scene = build(vec![track(1, &grid, 30), late], grid).unwrap();
    let c = SampleConfig { history: 5, horizon: 10, stride: 3, keep_static: true, ..Default::default() };
    let samples = extract_samples(&scene, &c).unwrap();
    // Steps 4, 7, …, 19 for track 1 (windows 0..=29) and, on the same stride grid, 1006 … 1018 for
    // track 2 (its first full history ends at 1004).
    let steps: Vec<(u64, usize)> = samples.iter().map(|s| (s.actor, s.step)).collect();
    let want: Vec<(u64, usize)> = (4..20).step_by(3).map(|k| (1, k)).chain((1_006..1_020).step_by(3).map(|k| (2, k))).collect();
    assert_eq!(steps, want);
}

/// Track 7 with state 2 modified by `f`; returns the error message.
fn err_with(f: impl FnOnce(&mut TrackedState)) -> String {
    let grid = TimeGrid::hz10(0.0, 10);
    let mut tr = track(7, &grid, 5);
    f(tr.states[2].as_mut().unwrap());
    build(vec![track(1, &grid, 5), tr], grid).unwrap_err().to_string()
}

#[test]
fn non_finite_state_fields_are_named() {
    assert_eq!(err_with(|s| s.position.x = f64::NAN), "scene s1 track 7 step 2: field `position.x` is not finite (NaN)");
    for (field, msg) in [
        ("position.y", err_with(|s| s.position.y = f64::INFINITY)),
        ("velocity.x", err_with(|s| s.velocity.x = f64::NAN)),
        ("acceleration.y", err_with(|s| s.acceleration.y = f64::NEG_INFINITY)),
        ("heading", err_with(|s| s.heading = f64::NAN)),
        ("yaw_rate", err_with(|s| s.yaw_rate = f64::NAN)),
        ("t", err_with(|s| s.t = f64::NAN)),
        ("covariance", err_with(|s| s.covariance = Some(StateCovariance([[f64::NAN; 6]; 6])))),
    ] {
        assert!(msg.starts_with("scene s1 track 7 step 2: field"), "{msg}");
        assert!(msg.contains(&format!("`{field}`")), "{field}: {msg}");
    }
}

#[test]
fn non_positive_box_is_named() {
    assert_eq!(err_with(|s| s.length = 0.0), "scene s1 track 7 step 2: field `length` is invalid: 0 m is not positive");
    let m = err_with(|s| s.width = -1.0);
    assert!(m.contains("`width`") && m.contains("not positive"), "{m}");
}

#[test]
fn time_off_grid_and_out_of_order_are_rejected() {
    let m = err_with(|s| s.t = 0.25);
    assert_eq!(m, "scene s1 track 7 step 2: field `t` = 0.25 s is off the 0.1 s grid starting at 0 s");
    // Time going backwards (states 2 and 3 swapped) puts state 2 off its own grid time.
    let grid = TimeGrid::hz10(0.0, 10);
    let mut tr = track(7, &grid, 5);
    tr.states.swap(2, 3);
    let e = build(vec![tr], grid).unwrap_err();
    assert!(matches!(e, SceneError::OffGrid { .. }), "{e}");
    assert!(e.to_string().contains("track 7 step 2"), "{e}");
    // A repeated time (state 3 stamped like state 2).
    let mut tr = track(7, &grid, 5);
    tr.states[3].as_mut().unwrap().t = grid.time(2);
    assert!(build(vec![tr], grid).unwrap_err().to_string().contains("track 7 step 3: field `t`"));
}

#[test]
fn duplicate_track_ids_and_overlong_tracks() {
    let grid = TimeGrid::hz10(0.0, 10);
    let e = build(vec![track(3, &grid, 5), track(4, &grid, 5), track(3, &grid, 2)], grid).unwrap_err();
    assert_eq!(e, SceneError::DuplicateId { what: "track", id: 3 });
    assert_eq!(e.to_string(), "duplicate track id 3");
    let mut tr = track(5, &grid, 8);
    tr.first_step = 3;
    for (k, s) in tr.states.iter_mut().enumerate() {
        s.as_mut().unwrap().t = grid.time(k + 3);
    }
    let m = build(vec![tr], grid).unwrap_err().to_string();
    assert!(m.contains("track 5") && m.contains("`states`") && m.contains("3..11"), "{m}");
}

#[test]
fn bad_grid_is_named() {
    for dt in [0.0, -0.1, f64::NAN] {
        let m = build(vec![], TimeGrid { t0: 0.0, dt, len: 10 }).unwrap_err().to_string();
        assert!(m.contains("`grid.dt`"), "{m}");
    }
    let m = build(vec![], TimeGrid { t0: f64::INFINITY, dt: 0.1, len: 10 }).unwrap_err().to_string();
    assert!(m.contains("`grid.t0`"), "{m}");
}

#[test]
fn bad_map_data_is_named() {
    let lane =
        |id, succ: Vec<u64>| Lane { id, centerline: vec![DVec2::ZERO, DVec2::new(10.0, 0.0)], successors: succ, ..Default::default() };
    let e = Map::new(vec![], vec![], vec![lane(1, vec![2]), lane(2, vec![3])], vec![]).unwrap_err();
    assert_eq!(e.to_string(), "lane 2: field `successors` refers to unknown lane 3");
    let mut l = lane(4, vec![]);
    l.left_neighbors = vec![99];
    let e = Map::new(vec![], vec![], vec![l], vec![]).unwrap_err();
    assert_eq!(e, SceneError::UnknownLane { lane: 4, field: "left_neighbors", target: 99 });
    let mut l = lane(5, vec![]);
    l.right_boundary = vec![DVec2::new(0.0, f64::NAN)];
    assert!(Map::new(vec![], vec![], vec![l], vec![]).unwrap_err().to_string().contains("lane 5 right_boundary: field `y`"));
    let mut l = lane(6, vec![]);
    l.centerline.truncate(1);
    assert!(Map::new(vec![], vec![], vec![l], vec![]).unwrap_err().to_string().contains("lane 6: field `centerline`"));
    let mut l = lane(8, vec![]);
    l.speed_limit = Some(-3.0);
    assert!(Map::new(vec![], vec![], vec![l], vec![]).unwrap_err().to_string().contains("`speed_limit`"));
    let tri = Polygon::new(vec![DVec2::ZERO, DVec2::X]);
    let m = Map::new(vec![], vec![tri], vec![], vec![]).unwrap_err().to_string();
    assert!(m.starts_with("crosswalk polygon 0: field `points`"), "{m}");
    let bad = Polygon::new(vec![DVec2::ZERO, DVec2::X, DVec2::new(f64::INFINITY, 1.0)]);
    assert!(Map::new(vec![bad], vec![], vec![], vec![]).unwrap_err().to_string().starts_with("road polygon 0: field `x`"));
    let line = MapLine { kind: LineKind::RoadEdge, points: vec![DVec2::new(f64::NAN, 0.0)] };
    assert!(Map::new(vec![], vec![], vec![], vec![line]).unwrap_err().to_string().starts_with("map line 0: field `x`"));
}

#[test]
fn bad_sample_config_is_named() {
    let grid = TimeGrid::hz10(0.0, 40);
    let s = build(vec![track(1, &grid, 40)], grid).unwrap();
    for (field, c) in [
        ("history", SampleConfig { history: 0, ..Default::default() }),
        ("horizon", SampleConfig { horizon: 0, ..Default::default() }),
        ("stride", SampleConfig { stride: 0, ..Default::default() }),
        ("static_max_displacement", SampleConfig { static_max_displacement: f64::NAN, ..Default::default() }),
        ("static_max_displacement", SampleConfig { static_max_displacement: -1.0, ..Default::default() }),
    ] {
        let m = extract_samples(&s, &c).unwrap_err().to_string();
        assert!(m.contains(&format!("`{field}`")), "{field}: {m}");
    }
}

fn any_f64() -> impl Strategy<Value = f64> {
    prop_oneof![
        6 => -100.0..100.0f64,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(0.0),
        1 => Just(1e300),
        1 => any::<f64>(),
    ]
}

fn point() -> impl Strategy<Value = DVec2> {
    (any_f64(), any_f64()).prop_map(|(x, y)| DVec2::new(x, y))
}

fn lane() -> impl Strategy<Value = Lane> {
    (
        0u64..8,
        prop::collection::vec(point(), 0..5),
        prop::collection::vec(point(), 0..3),
        prop::collection::vec(0u64..10, 0..3),
        prop::option::of(any_f64()),
    )
        .prop_map(|(id, centerline, left_boundary, successors, speed_limit)| Lane {
            id,
            centerline,
            left_boundary,
            successors,
            speed_limit,
            ..Default::default()
        })
}

fn map_parts() -> impl Strategy<Value = (Vec<Polygon>, Vec<Lane>, Vec<MapLine>)> {
    (
        prop::collection::vec(prop::collection::vec(point(), 0..6).prop_map(Polygon::new), 0..3),
        prop::collection::vec(lane(), 0..6),
        prop::collection::vec(
            prop::collection::vec(point(), 0..4).prop_map(|points| MapLine { kind: LineKind::LaneMarking, points }),
            0..3,
        ),
    )
}

fn state() -> impl Strategy<Value = Option<TrackedState>> {
    prop::option::weighted(0.8, (any_f64(), point(), any_f64(), any_f64(), any_f64(), prop::bool::ANY)).prop_map(|o| {
        o.map(|(t, position, heading, length, width, on_grid)| TrackedState {
            t: if on_grid { f64::NAN } else { t },
            position,
            velocity: DVec2::new(1.0, 0.0),
            acceleration: DVec2::ZERO,
            heading,
            yaw_rate: 0.0,
            length,
            width,
            covariance: None,
        })
    })
}

fn tracks() -> impl Strategy<Value = Vec<Track>> {
    prop::collection::vec(
        (0u64..5, prop_oneof![Just(0usize), 0usize..20, Just(usize::MAX), Just(usize::MAX - 3)], prop::collection::vec(state(), 0..25)),
        0..4,
    )
    .prop_map(|v| v.into_iter().map(|(id, first_step, states)| Track { id, class: ActorClass::Vehicle, first_step, states }).collect())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    /// Map::new and every query never panic, whatever the numbers.
    #[test]
    fn map_new_and_queries_never_panic((polys, lanes, lines) in map_parts(), p in point(), r in any_f64(), h in any_f64()) {
        if let Ok(map) = Map::new(polys.clone(), polys, lanes, lines) {
            let _ = map.query_rect(&OrientedRect { center: p, heading: h, half_length: r, half_width: 2.0 });
            let _ = map.lanes_within(p, r);
            let _ = map.query_radius(p, r);
            let _ = map.bounds();
        }
    }

    /// Scene::new and extract_samples never panic; a scene that validates gives samples whose
    /// numbers are finite (with random configs, including huge K and H).
    #[test]
    fn scene_new_and_extract_never_panic(
        tr in tracks(),
        t0 in any_f64(), dt in prop_oneof![Just(0.1), any_f64()], len in prop_oneof![0usize..40, Just(usize::MAX)],
        history in prop_oneof![0usize..8, Just(usize::MAX)], horizon in prop_oneof![0usize..35, Just(usize::MAX)],
        stride in 0usize..4, thr in any_f64(),
    ) {
        // Put half of the states on the grid so validation gets past the time check.
        let grid = TimeGrid { t0, dt, len };
        let tr: Vec<Track> = tr.into_iter().map(|mut t| {
            let first = t.first_step;
            for (k, s) in t.states.iter_mut().enumerate() {
                if let Some(s) = s.as_mut() && s.t.is_nan() {
                    s.t = grid.time(first.wrapping_add(k));
                }
            }
            t
        }).collect();
        if let Ok(scene) = Scene::new("p", Arc::new(Map::empty()), tr, grid, SceneMeta::default()) {
            let c = SampleConfig { history, horizon, stride, static_max_displacement: thr, keep_static: true, ..Default::default() };
            if let Ok(samples) = extract_samples(&scene, &c) {
                for s in samples {
                    prop_assert!(s.future.iter().all(|p| p.is_finite()));
                    prop_assert_eq!(s.history.len(), history);
                    prop_assert_eq!(s.future.len(), horizon);
                }
            }
        }
    }
}

/// A track whose `first_step` is so large that `first_step + states.len()` overflows must be
/// rejected as lying outside the grid, not wrap around and pass.
#[test]
fn overflowing_first_step_is_rejected() {
    let grid = TimeGrid::hz10(0.0, 10);
    let mut tr = track(2, &grid, 3);
    tr.first_step = usize::MAX - 1;
    for (k, s) in tr.states.iter_mut().enumerate() {
        s.as_mut().unwrap().t = grid.time(tr.first_step.wrapping_add(k));
    }
    let e = build(vec![tr], grid).unwrap_err();
    assert!(e.to_string().contains("track 2: field `states`"), "{e}");
}

/// K + H overflowing `usize` yields no windows rather than wrapping.
#[test]
fn overflowing_window_length_yields_nothing() {
    let grid = TimeGrid::hz10(0.0, 40);
    let s = build(vec![track(1, &grid, 40)], grid).unwrap();
    for (history, horizon) in [(usize::MAX, 1), (2, usize::MAX), (usize::MAX, usize::MAX)] {
        let c = SampleConfig { history, horizon, ..Default::default() };
        assert!(extract_samples(&s, &c).unwrap().is_empty());
    }
}
