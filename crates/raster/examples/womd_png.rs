//! Renders example rasters of the WOMD sample (scenario 637f20cafde22ff8, t = 10) as PNGs:
//! `cargo run --release -p actorcast-raster --example womd_png -- OUT_DIR [TRACK_INDEX …]`.
//! With `--future`, overlays the ground-truth future (dotted green, as in the paper's Fig. 1c).
//! (The full tool is `cargo xtask raster`.)
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};

use actorcast_raster::{CpuRasterizer, PreparedMap, RasterBatch, RasterConfig, RasterTarget, draw_trajectory};
use actorcast_scene::{ActorClass, ActorFrame, DVec2};

const WOMD: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data/womd/motion_data_one_scenario.tfrecord");

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    let future = args.iter().any(|a| a == "--future");
    args.retain(|a| a != "--future");
    let out = PathBuf::from(args.first().ok_or("usage: womd_png OUT_DIR [TRACK_INDEX …] [--future]")?);
    let scene = actorcast_logs::womd::read_tfrecord(Path::new(WOMD))?.remove(0);
    let step = scene.meta.current_step.unwrap_or(10);
    let picks: Vec<usize> = args[1..].iter().map(|s| s.parse()).collect::<Result<_, _>>()?;
    let targets: Vec<RasterTarget> = scene
        .tracks
        .iter()
        .enumerate()
        .filter(|(i, t)| t.class == ActorClass::Vehicle && t.state_at(step).is_some() && (picks.is_empty() || picks.contains(i)))
        .map(|(i, _)| RasterTarget { track_index: i, step })
        .collect();
    let cfg = RasterConfig::default();
    let map = PreparedMap::new(&scene.map, &cfg);
    let mut batch = RasterBatch::new(&cfg);
    let stats = CpuRasterizer::new(cfg.clone())?.render(&scene, &map, &targets, &mut batch)?;
    println!(
        "prepared map: {} polygons, {} segments, {} skipped; {} rasters: {} map items, {} boxes drawn",
        map.polygon_count(),
        map.segment_count(),
        map.skipped(),
        stats.rasters,
        stats.map_items,
        stats.boxes_drawn
    );
    std::fs::create_dir_all(&out)?;
    for (i, t) in targets.iter().enumerate() {
        let tr = &scene.tracks[t.track_index];
        if future && let Some(cur) = tr.state_at(step) {
            let f = ActorFrame::of(cur);
            let pts: Vec<DVec2> = (step + 1..=step + 30).filter_map(|s| tr.state_at(s)).map(|s| f.to_actor(s.position)).collect();
            if let Some(r) = batch.raster_mut(i) {
                draw_trajectory(r, &cfg, &pts, [0, 255, 0], true)?;
            }
        }
        let path = out.join(format!("track{}-id{}.png", t.track_index, tr.id));
        std::fs::write(&path, batch.to_png(i)?)?;
        let st = tr.state_at(step).map(|s| s.speed()).unwrap_or(0.0);
        println!("{} speed {st:.1} m/s", path.display());
    }
    Ok(())
}
