//! Hand-built scenes for the golden-pixel tests.
#![allow(dead_code)]

use std::sync::Arc;

use actorcast_raster::{CpuRasterizer, PreparedMap, RasterBatch, RasterConfig, RasterTarget};
use actorcast_scene::{ActorClass, ActorFrame, DVec2, Lane, Map, MapLine, Polygon, Scene, SceneMeta, TimeGrid, Track, TrackedState};

/// A state at grid step `step` (10 Hz).
pub fn state(step: usize, pos: DVec2, heading: f64, length: f64, width: f64) -> TrackedState {
    TrackedState {
        t: step as f64 * 0.1,
        position: pos,
        velocity: DVec2::ZERO,
        acceleration: DVec2::ZERO,
        heading,
        yaw_rate: 0.0,
        length,
        width,
        covariance: None,
    }
}

/// A track with one state per step from step 0.
pub fn track(id: u64, class: ActorClass, states: Vec<TrackedState>) -> Track {
    Track { id, class, first_step: 0, states: states.into_iter().map(Some).collect() }
}

/// A scene over `steps` grid steps.
pub fn scene(map: Map, tracks: Vec<Track>, steps: usize) -> Scene {
    Scene::new("test", Arc::new(map), tracks, TimeGrid::hz10(0.0, steps), SceneMeta::default()).expect("valid scene")
}

/// A lane whose centerline runs through actor-frame points `a` → `b` of `frame`.
pub fn lane(id: u64, frame: &ActorFrame, a: (f64, f64), b: (f64, f64)) -> Lane {
    let pts = [a, b].map(|(x, y)| frame.to_world(DVec2::new(x, y)));
    Lane { id, centerline: pts.to_vec(), ..Default::default() }
}

/// A polygon from actor-frame points.
pub fn poly(frame: &ActorFrame, pts: &[(f64, f64)]) -> Polygon {
    Polygon::new(pts.iter().map(|&(x, y)| frame.to_world(DVec2::new(x, y))).collect())
}

/// A map line from actor-frame points.
pub fn line(frame: &ActorFrame, pts: &[(f64, f64)]) -> MapLine {
    MapLine { kind: actorcast_scene::LineKind::LaneMarking, points: pts.iter().map(|&(x, y)| frame.to_world(DVec2::new(x, y))).collect() }
}

/// Renders one raster with the CPU path.
pub fn render(cfg: &RasterConfig, scene: &Scene, target: RasterTarget) -> Vec<u8> {
    let r = CpuRasterizer::new(cfg.clone()).expect("config");
    let map = PreparedMap::new(&scene.map, cfg);
    let mut batch = RasterBatch::new(cfg);
    r.render(scene, &map, &[target], &mut batch).expect("render");
    batch.raster(0).to_vec()
}

/// RGB of pixel (`col`, `row` from the top).
pub fn px(raster: &[u8], n: usize, col: usize, row: usize) -> [u8; 3] {
    let p = n * n;
    let i = row * n + col;
    [raster[i], raster[p + i], raster[2 * p + i]]
}

/// Number of pixels of colour `c`.
pub fn count(raster: &[u8], n: usize, c: [u8; 3]) -> usize {
    let p = n * n;
    (0..p).filter(|&i| raster[i] == c[0] && raster[p + i] == c[1] && raster[2 * p + i] == c[2]).count()
}
