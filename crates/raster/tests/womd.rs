//! Real data: WOMD scenario 637f20cafde22ff8 at t = 10 (the current index), every valid vehicle as the
//! actor of interest. CPU sanity, and GPU vs CPU agreement (feature `gpu`).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

use actorcast_raster::{CpuRasterizer, PreparedMap, RasterBatch, RasterConfig, RasterTarget};
use actorcast_scene::{ActorClass, Scene};

const WOMD: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data/womd/motion_data_one_scenario.tfrecord");

fn load() -> (Scene, Vec<RasterTarget>) {
    let mut scenes = actorcast_logs::womd::read_tfrecord(Path::new(WOMD)).expect("WOMD sample");
    let scene = scenes.remove(0);
    let step = scene.meta.current_step.unwrap_or(10);
    assert_eq!(step, 10);
    let targets = RasterTarget::tracked_at(&scene, step, &[ActorClass::Vehicle]);
    (scene, targets)
}

fn px(r: &[u8], n: usize, i: usize) -> [u8; 3] {
    [r[i], r[n * n + i], r[2 * n * n + i]]
}

#[test]
fn womd_cpu_rasters() {
    let (scene, targets) = load();
    assert_eq!(targets.len(), 45, "45 valid vehicles at t = 10");
    let cfg = RasterConfig::default();
    let map = PreparedMap::new(&scene.map, &cfg);
    assert!(map.polygon_count() > 150, "lane corridors and crosswalks: {}", map.polygon_count());
    let r = CpuRasterizer::new(cfg.clone()).unwrap();
    let mut out = RasterBatch::new(&cfg);
    let stats = r.render(&scene, &map, &targets, &mut out).unwrap();
    assert_eq!(stats.rasters, 45);
    assert_eq!(stats.skipped_boxes, 0);
    let n = cfg.size;
    let aoi = n * (n - 1 - cfg.actor_row_from_bottom) + cfg.actor_col;
    let mut with_road = 0;
    for i in 0..out.len() {
        let ras = out.raster(i);
        assert_eq!(px(ras, n, aoi), cfg.colors.actor_of_interest, "raster {i}: actor of interest at (150, 50)");
        if (0..n * n).filter(|&p| px(ras, n, p) == cfg.colors.road).count() > n * n / 20 {
            with_road += 1;
        }
    }
    // Most vehicles are on the road network (some are parked off it).
    assert!(with_road >= 30, "{with_road} of 45 rasters show road");
}

/// Whether pixel `i` of the CPU image has an 8-neighbour of another colour (it lies on a shape edge).
#[cfg(feature = "gpu")]
fn on_edge(r: &[u8], n: usize, i: usize) -> bool {
    let (x, y) = ((i % n) as i64, (i / n) as i64);
    let c = px(r, n, i);
    for dy in -1..=1 {
        for dx in -1..=1 {
            let (u, v) = (x + dx, y + dy);
            if (0..n as i64).contains(&u) && (0..n as i64).contains(&v) && px(r, n, (v * n as i64 + u) as usize) != c {
                return true;
            }
        }
    }
    false
}

/// Whether the centre of pixel `p` of target `t`'s raster lies within half a pixel of a road or crosswalk
/// polygon edge.
#[cfg(feature = "gpu")]
fn near_polygon_edge(scene: &Scene, cfg: &RasterConfig, t: RasterTarget, p: usize) -> bool {
    let n = cfg.size;
    let Some(st) = scene.tracks[t.track_index].state_at(t.step) else { return false };
    let f = actorcast_scene::ActorFrame::of(st);
    let w = f.to_world(cfg.pixel_to_actor((p % n) as f64 + 0.5, (p / n) as f64 + 0.5));
    scene.map.roads().iter().chain(scene.map.crosswalks()).any(|poly| {
        let m = poly.points.len();
        (0..m).any(|k| actorcast_scene::point_segment_distance(w, poly.points[k], poly.points[(k + 1) % m]) < 0.5 * cfg.resolution)
    })
}

/// The GPU rasterizer, or `None` (skip) when no adapter exists — a failure when `CI` is set.
#[cfg(feature = "gpu")]
pub fn gpu(cfg: &RasterConfig) -> Option<actorcast_raster::GpuRasterizer> {
    match actorcast_raster::GpuRasterizer::new(cfg.clone()) {
        Ok(g) => Some(g),
        Err(e) if std::env::var_os("CI").is_some() => panic!("CI is set but no GPU adapter is usable: {e}"),
        Err(e) => {
            eprintln!("skipping the GPU test: {e} (install mesa-vulkan-drivers for lavapipe)");
            None
        }
    }
}

#[cfg(feature = "gpu")]
#[test]
fn womd_gpu_matches_cpu() {
    let (scene, targets) = load();
    let cfg = RasterConfig::default();
    let Some(g) = gpu(&cfg) else { return };
    eprintln!("GPU adapter: {}", g.adapter_name());
    let map = PreparedMap::new(&scene.map, &cfg);
    let cpu = CpuRasterizer::new(cfg.clone()).unwrap();
    let mut a = RasterBatch::new(&cfg);
    let mut b = RasterBatch::new(&cfg);
    cpu.render(&scene, &map, &targets, &mut a).unwrap();
    let gmap = g.upload_map(&map).unwrap();
    let stats = g.render(&scene, &gmap, &targets, &mut b).unwrap();
    assert_eq!(stats.rasters, targets.len());
    assert_eq!(b.len(), a.len());
    let n = cfg.size;
    let (mut diff, mut off_edge) = (0usize, 0usize);
    for (i, target) in targets.iter().enumerate() {
        let (ra, rb) = (a.raster(i), b.raster(i));
        for p in 0..n * n {
            if px(ra, n, p) != px(rb, n, p) {
                diff += 1;
                // A pixel whose centre lies on a polygon edge (within half a pixel) is an edge pixel even
                // where both sides have the same colour (e.g. a lane corridor folding onto itself).
                if !on_edge(ra, n, p) && !near_polygon_edge(&scene, &cfg, *target, p) {
                    off_edge += 1;
                    if off_edge < 10 {
                        eprintln!("raster {i} pixel ({}, {}): cpu {:?} gpu {:?}", p % n, p / n, px(ra, n, p), px(rb, n, p));
                    }
                }
            }
        }
    }
    let total = a.len() * n * n;
    eprintln!("GPU vs CPU: {diff} of {total} pixels differ ({:.4} %), {off_edge} off an edge", 100.0 * diff as f64 / total as f64);
    assert!(diff * 100 <= total, "more than 1 % of the pixels differ: {diff} of {total}");
    assert_eq!(off_edge, 0, "every differing pixel must lie on a shape edge of the CPU image");
}
