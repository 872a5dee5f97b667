//! Golden-pixel tests of the CPU rasterizer on hand-built scenes (§3.1.1).
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use actorcast_raster::{CpuRasterizer, PreparedMap, RasterBatch, RasterConfig, RasterError, RasterTarget, draw_trajectory};
use actorcast_scene::{ActorClass, ActorFrame, DVec2, Map, Scene, Track};
use common::*;

const RED: [u8; 3] = [255, 0, 0];
const CYAN: [u8; 3] = [0, 255, 255];
const YELLOW: [u8; 3] = [255, 255, 0];
const BLACK: [u8; 3] = [0, 0, 0];

fn k1() -> RasterConfig {
    RasterConfig { history: 1, ..Default::default() }
}

#[test]
fn actor_centroid_on_pixel_150_50_and_heading_up() {
    let cfg = k1();
    let n = cfg.size;
    // Heading 0.7 rad in the world; 4.05 m × 2.05 m so no edge falls on a pixel centre.
    let pos = DVec2::new(123.4, -56.7);
    let s = scene(Map::empty(), vec![track(1, ActorClass::Vehicle, vec![state(0, pos, 0.7, 4.05, 2.05)])], 1);
    let r = render(&cfg, &s, RasterTarget { track_index: 0, step: 0 });
    // Pixel (150, 50) from the bottom-left = row 249 from the top.
    assert_eq!(px(&r, n, 150, n - 1 - 50), RED);
    // The box is 41 rows tall (length, vertical: heading up) and 21 columns wide, centred there.
    let mut rows = (usize::MAX, 0);
    let mut cols = (usize::MAX, 0);
    for row in 0..n {
        for col in 0..n {
            if px(&r, n, col, row) == RED {
                rows = (rows.0.min(row), rows.1.max(row));
                cols = (cols.0.min(col), cols.1.max(col));
            }
        }
    }
    assert_eq!(rows, (229, 269), "length axis must be vertical");
    assert_eq!(cols, (140, 160));
    assert_eq!(count(&r, n, RED), 41 * 21);
    assert_eq!(count(&r, n, BLACK), n * n - 41 * 21);
    // Forward (world heading 0.7) is up: a point 10 m ahead in the world lands 100 px above.
    let (c, row) = cfg.actor_to_pixel(ActorFrame::new(pos, 0.7).to_actor(pos + DVec2::from_angle(0.7) * 10.0));
    assert!((c - 150.5).abs() < 1e-9 && (row - 149.5).abs() < 1e-9);
}

#[test]
fn lane_direction_hues() {
    let cfg = k1();
    let n = cfg.size;
    // Heading 0 so the crossing lanes are exactly ±90°.
    let pos = DVec2::new(10.0, 20.0);
    let f = ActorFrame::new(pos, 0.0);
    let lanes = vec![
        lane(1, &f, (-10.0, 5.02), (30.0, 5.02)),   // parallel, 5.02 m left → column 100.3
        lane(2, &f, (30.0, -5.02), (-10.0, -5.02)), // opposite, 5.02 m right → column 200.7
        lane(3, &f, (15.02, -20.0), (15.02, 20.0)), // crossing right → left: +90°, row 99.3
        lane(4, &f, (20.02, 20.0), (20.02, -20.0)), // crossing left → right: 270°, row 49.3
    ];
    let map = Map::new(vec![], vec![], lanes, vec![]).unwrap();
    let s = scene(map, vec![track(1, ActorClass::Vehicle, vec![state(0, pos, 0.0, 4.05, 2.05)])], 1);
    let r = render(&cfg, &s, RasterTarget { track_index: 0, step: 0 });
    // Centerlines are 2 px wide: [99.3, 101.3) → columns 99, 100 (edges never on a pixel centre).
    assert_eq!(px(&r, n, 100, 200), RED);
    assert_eq!(px(&r, n, 99, 200), RED);
    assert_eq!(px(&r, n, 101, 200), BLACK);
    assert_eq!(px(&r, n, 200, 200), CYAN);
    assert_eq!(px(&r, n, 201, 200), CYAN);
    assert_eq!(px(&r, n, 202, 200), BLACK);
    // 15.02 m ahead → row 99.3: rows 98, 99.
    assert_eq!(px(&r, n, 50, 99), [128, 255, 0]);
    assert_eq!(px(&r, n, 50, 98), [128, 255, 0]);
    assert_eq!(px(&r, n, 50, 100), BLACK);
    assert_eq!(px(&r, n, 50, 49), [128, 0, 255]);

    // Rotated actor: the same lanes relative to it keep their colours.
    let f = ActorFrame::new(pos, 2.3);
    let lanes = vec![lane(1, &f, (-10.0, 5.02), (30.0, 5.02)), lane(2, &f, (30.0, -5.02), (-10.0, -5.02))];
    let map = Map::new(vec![], vec![], lanes, vec![]).unwrap();
    let s = scene(map, vec![track(1, ActorClass::Vehicle, vec![state(0, pos, 2.3, 4.05, 2.05)])], 1);
    let r = render(&cfg, &s, RasterTarget { track_index: 0, step: 0 });
    assert_eq!(px(&r, n, 100, 200), RED);
    assert_eq!(px(&r, n, 200, 200), CYAN);
}

/// An actor of interest and another actor both driving +1 m per step along the actor's heading.
fn moving_scene(heading: f64) -> Scene {
    let f = ActorFrame::new(DVec2::new(-30.0, 40.0), heading);
    let mk = |y: f64| (0..5).map(|k| state(k, f.to_world(DVec2::new(k as f64 - 4.0, y)), heading, 0.55, 0.55)).collect::<Vec<_>>();
    scene(Map::empty(), vec![track(7, ActorClass::Vehicle, mk(0.0)), track(8, ActorClass::Pedestrian, mk(5.0))], 5)
}

#[test]
fn history_fading_exact_values() {
    let cfg = RasterConfig::default();
    let n = cfg.size;
    let r = render(&cfg, &moving_scene(-1.1), RasterTarget { track_index: 0, step: 4 });
    // Box at t_{j−k} is k metres behind: row 249 + 10k. Brightness 1.0, 0.9, 0.8, 0.7, 0.6.
    let levels = [255u8, 230, 204, 179, 153];
    for (k, &v) in levels.iter().enumerate() {
        let row = 249 + 10 * k;
        assert_eq!(px(&r, n, 150, row), [v, 0, 0], "actor of interest k = {k}");
        assert_eq!(px(&r, n, 100, row), [v, v, 0], "other actor (any class) k = {k}");
    }
    // K = 1: only the current boxes.
    let r = render(&k1(), &moving_scene(-1.1), RasterTarget { track_index: 0, step: 4 });
    assert_eq!(px(&r, n, 150, 249), RED);
    assert_eq!(px(&r, n, 100, 249), YELLOW);
    assert_eq!(px(&r, n, 150, 259), BLACK);
    // At step 2 only steps 0..=2 exist: three boxes, no panic.
    let r = render(&cfg, &moving_scene(-1.1), RasterTarget { track_index: 1, step: 2 });
    assert_eq!(px(&r, n, 150, 249), RED);
    assert_eq!(px(&r, n, 150, 269), [204, 0, 0]);
    assert_eq!(px(&r, n, 150, 279), BLACK);
}

#[test]
fn layer_order_roads_crosswalks_boundaries_centerlines_boxes() {
    let cfg = k1();
    let n = cfg.size;
    let c = cfg.colors;
    let pos = DVec2::new(500.0, 500.0);
    let f = ActorFrame::new(pos, 0.4);
    // Road covers everything; crosswalk covers x in [5, 15]; a boundary line and a centerline both run
    // along y = 3.02 (column 120.3) and the centerline also along y = −3.02 (column 180.7).
    let road = poly(&f, &[(-10.0, -20.0), (30.0, -20.0), (30.0, 20.0), (-10.0, 20.0)]);
    let cw = poly(&f, &[(5.0, -20.0), (15.0, -20.0), (15.0, 20.0), (5.0, 20.0)]);
    let boundary = line(&f, &[(-10.0, 3.02), (30.0, 3.02)]);
    let mut l = lane(1, &f, (-10.0, 3.02), (30.0, 3.02));
    l.left_boundary = vec![f.to_world(DVec2::new(-10.0, -3.02)), f.to_world(DVec2::new(30.0, -3.02))];
    let l2 = lane(2, &f, (-10.0, -3.02), (30.0, -3.02));
    let map = Map::new(vec![road], vec![cw], vec![l, l2], vec![boundary]).unwrap();
    // Another actor sits on the lane at x = 10 (on the crosswalk), and one overlaps the actor of interest.
    let tracks = vec![
        track(1, ActorClass::Vehicle, vec![state(0, pos, 0.4, 4.05, 2.05)]),
        track(2, ActorClass::Vehicle, vec![state(0, f.to_world(DVec2::new(10.0, 3.02)), 0.4, 4.05, 2.05)]),
        track(3, ActorClass::Vehicle, vec![state(0, f.to_world(DVec2::new(0.0, 1.5)), 0.4, 4.05, 2.05)]),
    ];
    let s = scene(map, tracks, 1);
    let r = render(&cfg, &s, RasterTarget { track_index: 0, step: 0 });
    assert_eq!(px(&r, n, 250, 200), c.road, "road");
    assert_eq!(px(&r, n, 250, 149), c.crosswalk, "crosswalk over road (x = 10 → row 149.5)");
    // Boundary 1 px at column 120.3 → [119.8, 120.8) → column 120; the centerline (2 px: [119.3, 121.3) →
    // columns 119, 120) covers it.
    assert_eq!(px(&r, n, 119, 200), RED, "centerline over boundary");
    assert_eq!(px(&r, n, 120, 200), RED, "centerline over boundary");
    assert_eq!(px(&r, n, 121, 200), c.road);
    // Lane 1's left boundary along y = −3.02 (column 180) is under lane 2's centerline (columns 180, 181).
    assert_eq!(px(&r, n, 180, 200), RED);
    assert_eq!(px(&r, n, 181, 200), RED);
    assert_eq!(px(&r, n, 120, 149), YELLOW, "other actor over centerline and crosswalk");
    // Actor of interest over the overlapping other actor.
    assert_eq!(px(&r, n, 150, 249), RED);
    assert_eq!(px(&r, n, 135, 249), YELLOW, "the other actor's part outside the actor of interest");
}

#[test]
fn boundary_over_crosswalk() {
    let cfg = k1();
    let n = cfg.size;
    let pos = DVec2::new(0.0, 0.0);
    let f = ActorFrame::new(pos, 0.0);
    let cw = poly(&f, &[(5.0, -20.0), (15.0, -20.0), (15.0, 20.0), (5.0, 20.0)]);
    let map = Map::new(vec![], vec![cw], vec![], vec![line(&f, &[(-10.0, 7.02), (30.0, 7.02)])]).unwrap();
    let s = scene(map, vec![track(1, ActorClass::Vehicle, vec![state(0, pos, 0.0, 4.05, 2.05)])], 1);
    let r = render(&cfg, &s, RasterTarget { track_index: 0, step: 0 });
    // y = 7.02 → column 80.3; 1 px wide → centres in [79.8, 80.8) → column 80.
    assert_eq!(px(&r, n, 80, 149), cfg.colors.lane_boundary);
    assert_eq!(px(&r, n, 81, 149), cfg.colors.crosswalk);
    assert_eq!(px(&r, n, 80, 200), cfg.colors.lane_boundary);
    assert_eq!(px(&r, n, 79, 200), BLACK);
}

#[test]
fn clipping_and_boxes_across_the_border() {
    let cfg = k1();
    let n = cfg.size;
    let pos = DVec2::new(3.0, 4.0);
    let f = ActorFrame::new(pos, 0.0);
    // A road from 100 m behind to 2.05 m ahead (row 229 is the first inside … row 299), full width and beyond.
    let road = poly(&f, &[(-100.0, -100.0), (2.05, -100.0), (2.05, 100.0), (-100.0, 100.0)]);
    let map = Map::new(vec![road], vec![], vec![], vec![]).unwrap();
    // A box straddling the left border (15.05 m left is the border).
    let other = state(0, f.to_world(DVec2::new(10.0, 15.0)), 0.0, 4.05, 2.05);
    let s = scene(
        map,
        vec![track(1, ActorClass::Vehicle, vec![state(0, pos, 0.0, 0.55, 0.55)]), track(2, ActorClass::Cyclist, vec![other])],
        1,
    );
    let r = render(&cfg, &s, RasterTarget { track_index: 0, step: 0 });
    // Road rows: centres y with x ≤ 2.05 m → row ≥ 249.5 − 20.5 = 229.0 → rows 229..=299.
    let road_px = count(&r, n, cfg.colors.road);
    assert_eq!(px(&r, n, 0, 229), cfg.colors.road);
    assert_eq!(px(&r, n, 0, 228), BLACK);
    assert_eq!(px(&r, n, 299, 299), cfg.colors.road);
    let aoi = count(&r, n, RED);
    assert_eq!(aoi, 25, "0.55 m box = 5 × 5 px");
    assert_eq!(road_px + aoi, 71 * n);
    // Other actor: x = 10 ± 2.025 → rows 129..=169; y = 15 ± 1.025 → columns from 0 to ⌈0.5 + 10.25⌉ → 0..=10.
    assert_eq!(px(&r, n, 0, 150), YELLOW);
    assert_eq!(px(&r, n, 10, 150), YELLOW);
    assert_eq!(px(&r, n, 11, 150), BLACK);
    assert_eq!(count(&r, n, YELLOW), 41 * 11);
}

#[test]
fn degenerate_geometry_skipped_and_counted() {
    let cfg = k1();
    let f = ActorFrame::new(DVec2::ZERO, 0.0);
    let bowtie = poly(&f, &[(0.0, 0.0), (5.0, 5.0), (5.0, 0.0), (0.0, 5.0)]);
    let collinear = poly(&f, &[(0.0, 0.0), (1.0, 0.0), (2.0, 0.0)]);
    let ok = poly(&f, &[(1.0, 1.0), (3.0, 1.0), (3.0, 3.0)]);
    let mut l = lane(1, &f, (0.0, 0.0), (5.0, 0.0));
    l.centerline.insert(1, l.centerline[0]); // zero-length segment
    let map = Map::new(vec![bowtie, ok], vec![collinear], vec![l], vec![]).unwrap();
    let pm = PreparedMap::new(&map, &cfg);
    assert_eq!(pm.skipped(), 3);
    assert_eq!(pm.polygon_count(), 1);
    assert_eq!(pm.segment_count(), 1);
    // Non-finite and zero-size boxes (scene built by hand, bypassing validation) are skipped and counted.
    let mut s = scene(map, vec![track(1, ActorClass::Vehicle, vec![state(0, DVec2::ZERO, 0.0, 4.0, 2.0)])], 1);
    let mut nan = state(0, DVec2::new(3.0, 3.0), 0.0, f64::NAN, 2.0);
    s.tracks.push(Track { id: 2, class: ActorClass::Other, first_step: 0, states: vec![Some(nan)] });
    nan.length = 0.0;
    nan.position = DVec2::new(f64::INFINITY, 0.0);
    s.tracks.push(Track { id: 3, class: ActorClass::Other, first_step: 0, states: vec![Some(nan)] });
    let r = CpuRasterizer::new(cfg.clone()).unwrap();
    let mut out = RasterBatch::new(&cfg);
    let st = r.render(&s, &pm, &[RasterTarget { track_index: 0, step: 0 }], &mut out).unwrap();
    assert_eq!(st.skipped_boxes, 2);
    assert_eq!(st.skipped_geometry, 5);
    assert_eq!(st.rasters, 1);
    // A non-finite actor of interest is an error, not a panic.
    let err = r.render(&s, &pm, &[RasterTarget { track_index: 2, step: 0 }], &mut out).unwrap_err();
    assert!(err.to_string().contains("non-finite"), "{err}");
}

#[test]
fn bad_targets_and_buffers_are_errors() {
    let cfg = k1();
    let s = moving_scene(0.3);
    let r = CpuRasterizer::new(cfg.clone()).unwrap();
    let pm = PreparedMap::new(&s.map, &cfg);
    let mut out = RasterBatch::new(&cfg);
    let e = r.render(&s, &pm, &[RasterTarget { track_index: 0, step: 0 }, RasterTarget { track_index: 9, step: 0 }], &mut out).unwrap_err();
    assert!(matches!(e, RasterError::Target { index: 1, track_index: 9, .. }), "{e}");
    assert!(e.to_string().contains("no such track"), "{e}");
    let e = r.render(&s, &pm, &[RasterTarget { track_index: 0, step: 7 }], &mut out).unwrap_err();
    assert!(e.to_string().contains("not tracked at this step"), "{e}");
    let mut small = vec![0u8; 10];
    let e = r.render_one(&s, &pm, RasterTarget { track_index: 0, step: 0 }, &mut small).unwrap_err();
    assert!(matches!(e, RasterError::Buffer { expected: 270_000, got: 10, .. }), "{e}");
    // A map prepared for other line widths is refused.
    let other = PreparedMap::new(&s.map, &RasterConfig { centerline_width: 0.5, ..cfg.clone() });
    assert!(matches!(r.render(&s, &other, &[], &mut out), Err(RasterError::MapConfig { .. })));
    assert!(CpuRasterizer::new(RasterConfig { size: 0, ..cfg }).is_err());
}

#[test]
fn batch_matches_render_one_and_reuses_allocation() {
    let cfg = RasterConfig::default();
    let s = moving_scene(2.0);
    let r = CpuRasterizer::new(cfg.clone()).unwrap();
    let pm = PreparedMap::new(&s.map, &cfg);
    let targets: Vec<RasterTarget> = (0..5).flat_map(|step| (0..2).map(move |t| RasterTarget { track_index: t, step })).collect();
    let mut out = RasterBatch::new(&cfg);
    r.render(&s, &pm, &targets, &mut out).unwrap();
    assert_eq!(out.len(), 10);
    assert_eq!(out.as_slice().len(), 10 * 3 * 300 * 300);
    let ptr = out.as_slice().as_ptr();
    r.render(&s, &pm, &targets[..4], &mut out).unwrap();
    assert_eq!(out.len(), 4);
    assert_eq!(out.as_slice().as_ptr(), ptr, "shrinking keeps the allocation");
    r.render(&s, &pm, &targets, &mut out).unwrap();
    let mut one = vec![0u8; 3 * 300 * 300];
    for (i, t) in targets.iter().enumerate() {
        r.render_one(&s, &pm, *t, &mut one).unwrap();
        assert_eq!(out.raster(i), &one[..], "target {i}");
    }
    let png = out.to_png(3).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    assert!(out.to_png(10).is_err());
}

#[test]
fn trajectory_overlay() {
    let cfg = k1();
    let n = cfg.size;
    let mut r = vec![0u8; 3 * n * n];
    let pts: Vec<DVec2> = (1..=30).map(|i| DVec2::new(i as f64 * 0.8, 0.0)).collect();
    draw_trajectory(&mut r, &cfg, &pts, [0, 255, 0], true).unwrap();
    // Point at 0.8 m → row 241.5: a dot covers the centre pixel (150, 241).
    assert_eq!(px(&r, n, 150, 241), [0, 255, 0]);
    // Between dots (0.4 m from each, 4 px) nothing.
    assert_eq!(px(&r, n, 150, 237), BLACK);
    let mut r2 = vec![0u8; 3 * n * n];
    draw_trajectory(&mut r2, &cfg, &pts, [0, 0, 255], false).unwrap();
    assert_eq!(px(&r2, n, 150, 237), [0, 0, 255]);
    assert!(draw_trajectory(&mut r2[..5], &cfg, &pts, [0, 0, 255], false).is_err());
}
