//! The top-view renderer produces a PNG of the right size with the map drawn.

#![allow(clippy::unwrap_used)]

use actorcast_sim::{RenderOptions, SimConfig, World, render_png};

#[test]
fn renders_a_png_top_view() {
    let cfg = SimConfig {
        scenes: 1,
        seconds: std::env::var("SIM_RENDER_SECONDS").ok().and_then(|s| s.parse().ok()).unwrap_or(8.0),
        ..SimConfig::default()
    };
    let scenes = World::generate(&cfg, 3).unwrap();
    let png = render_png(&scenes[0], &RenderOptions { size_px: 256, step: 40, ..RenderOptions::default() }).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    // IHDR width/height.
    assert_eq!(u32::from_be_bytes([png[16], png[17], png[18], png[19]]), 256);
    assert_eq!(u32::from_be_bytes([png[20], png[21], png[22], png[23]]), 256);
    assert!(png.len() > 5_000, "a map with roads compresses to more than a blank image: {} bytes", png.len());
    // `SIM_RENDER_OUT=docs/sim_scene.png` writes the full-size picture of seed 0, scene 0 at t = 10 s
    // (what `cargo xtask simulate --seed 0 --png` renders).
    if let Ok(path) = std::env::var("SIM_RENDER_OUT") {
        let scenes = World::generate(&SimConfig { scenes: 1, ..SimConfig::default() }, 0).unwrap();
        let step = scenes[0].scene.grid.len / 2;
        let full = render_png(&scenes[0], &RenderOptions { size_px: 1400, step, ..RenderOptions::default() }).unwrap();
        std::fs::write(path, full).unwrap();
    }
}
