//! The GPU path on hand-built scenes: exact colours (hues, fading) and pixel-identical output to the CPU
//! where no edge falls near a pixel centre; batches larger than one texture-array chunk.
#![allow(clippy::unwrap_used, clippy::expect_used)]
#![cfg(feature = "gpu")]

mod common;

use actorcast_raster::{CpuRasterizer, GpuRasterizer, PreparedMap, RasterBatch, RasterConfig, RasterTarget};
use actorcast_scene::{ActorClass, ActorFrame, DVec2, Map};
use common::*;

fn gpu(cfg: &RasterConfig) -> Option<GpuRasterizer> {
    match GpuRasterizer::new(cfg.clone()) {
        Ok(g) => Some(g),
        Err(e) if std::env::var_os("CI").is_some() => panic!("CI is set but no GPU adapter is usable: {e}"),
        Err(e) => {
            eprintln!("skipping the GPU test: {e} (install mesa-vulkan-drivers for lavapipe)");
            None
        }
    }
}

#[test]
fn gpu_equals_cpu_on_golden_scene() {
    let cfg = RasterConfig::default();
    let Some(g) = gpu(&cfg) else { return };
    let n = cfg.size;
    let f = ActorFrame::new(DVec2::new(0.0, 0.0), 0.0);
    let road = poly(&f, &[(-10.0, -20.0), (30.0, -20.0), (30.0, 20.0), (-10.0, 20.0)]);
    let cw = poly(&f, &[(5.02, -20.0), (15.02, -20.0), (15.02, 20.0), (5.02, 20.0)]);
    let lanes = vec![
        lane(1, &f, (-10.0, 5.02), (30.0, 5.02)),
        lane(2, &f, (30.0, -5.02), (-10.0, -5.02)),
        lane(3, &f, (17.02, -20.0), (17.02, 20.0)),
        lane(4, &f, (20.02, 20.0), (20.02, -20.0)),
    ];
    let map = Map::new(vec![road], vec![cw], lanes, vec![line(&f, &[(-10.0, 7.02), (30.0, 7.02)])]).unwrap();
    // Actor of interest and a second actor moving 1 m per step, boxes 0.55 m (edges off pixel centres).
    let mk = |y: f64| (0..5).map(|k| state(k, f.to_world(DVec2::new(k as f64 - 4.0, y)), 0.0, 0.55, 0.55)).collect::<Vec<_>>();
    let s = scene(map, vec![track(1, ActorClass::Vehicle, mk(0.0)), track(2, ActorClass::Vehicle, mk(-2.5))], 5);
    let pm = PreparedMap::new(&s.map, &cfg);
    let targets = [RasterTarget { track_index: 0, step: 4 }];
    let mut a = RasterBatch::new(&cfg);
    CpuRasterizer::new(cfg.clone()).unwrap().render(&s, &pm, &targets, &mut a).unwrap();
    let mut b = RasterBatch::new(&cfg);
    g.render(&s, &g.upload_map(&pm).unwrap(), &targets, &mut b).unwrap();
    let (ra, rb) = (a.raster(0), b.raster(0));
    assert_eq!(px(rb, n, 100, 200), [255, 0, 0]);
    assert_eq!(px(rb, n, 200, 200), [0, 255, 255]);
    assert_eq!(px(rb, n, 50, 79), [128, 255, 0]);
    assert_eq!(px(rb, n, 50, 49), [128, 0, 255]);
    for (k, v) in [255u8, 230, 204, 179, 153].into_iter().enumerate() {
        assert_eq!(px(rb, n, 150, 249 + 10 * k), [v, 0, 0], "GPU actor of interest k = {k}");
        assert_eq!(px(rb, n, 175, 249 + 10 * k), [v, v, 0], "GPU other actor k = {k}");
    }
    assert_eq!(px(rb, n, 250, 149), cfg.colors.crosswalk);
    assert_eq!(px(rb, n, 80, 200), cfg.colors.lane_boundary);
    assert_eq!(px(rb, n, 250, 220), cfg.colors.road);
    let diff = (0..n * n).filter(|&p| px(ra, n, p % n, p / n) != px(rb, n, p % n, p / n)).count();
    assert_eq!(diff, 0, "GPU and CPU differ on {diff} pixels of a scene without edge ties");
}

#[test]
fn gpu_batches_beyond_one_chunk_and_buffer_api() {
    // 100 × 100 preset, 70 rasters (> 64 texture layers): every raster equals the CPU's.
    let cfg = RasterConfig::with_size_same_view(100);
    let Some(g) = gpu(&cfg) else { return };
    let f = ActorFrame::new(DVec2::new(5.0, 5.0), 0.3);
    let map = Map::new(vec![], vec![], vec![lane(1, &f, (-10.0, 5.02), (30.0, 5.02))], vec![]).unwrap();
    let states = (0..70).map(|k| state(k, f.to_world(DVec2::new(k as f64 * 0.37, 0.0)), 0.3, 0.55, 0.55)).collect();
    let s = scene(map, vec![track(1, ActorClass::Vehicle, states)], 70);
    let pm = PreparedMap::new(&s.map, &cfg);
    let targets: Vec<RasterTarget> = (0..70).map(|step| RasterTarget { track_index: 0, step }).collect();
    let gm = g.upload_map(&pm).unwrap();
    let gb = g.render_to_buffer(&s, &gm, &targets).unwrap();
    assert_eq!(gb.len, 70);
    assert!(gb.buffer.size() as usize >= gb.byte_len());
    let mut host = vec![0u8; gb.byte_len()];
    g.read_back(&gb, &mut host).unwrap();
    let mut a = RasterBatch::new(&cfg);
    CpuRasterizer::new(cfg.clone()).unwrap().render(&s, &pm, &targets, &mut a).unwrap();
    let per = 3 * 100 * 100;
    let mut worst = 0usize;
    for i in 0..70 {
        let d = a.raster(i).iter().zip(&host[i * per..(i + 1) * per]).filter(|(x, y)| x != y).count();
        worst = worst.max(d);
    }
    // Edges may tie at a few pixel centres; the layout (order of rasters and planes) must match exactly.
    assert!(worst <= 30, "worst raster differs in {worst} bytes");
    // An empty batch is fine.
    let e = g.render_to_buffer(&s, &gm, &[]).unwrap();
    assert_eq!(e.len, 0);
}

#[test]
fn gpu_f32_output_equals_the_packed_rasters_divided_by_255() {
    // 70 rasters (two texture-array groups) written as f32 at an offset that is not a multiple of the
    // storage alignment, into a buffer with a sentinel before and after: values = bytes / 255 exactly
    // (the host input path's `b as f32 * (1.0 / 255.0)`), nothing outside the range touched.
    let cfg = RasterConfig::with_size_same_view(24);
    let Some(g) = gpu(&cfg) else { return };
    let f = ActorFrame::new(DVec2::new(5.0, 5.0), 0.3);
    let map = Map::new(vec![], vec![], vec![lane(1, &f, (-10.0, 5.02), (30.0, 5.02))], vec![]).unwrap();
    let states = (0..70).map(|k| state(k, f.to_world(DVec2::new(k as f64 * 0.37, 0.0)), 0.3, 0.55, 0.55)).collect();
    let s = scene(map, vec![track(1, ActorClass::Vehicle, states)], 70);
    let pm = PreparedMap::new(&s.map, &cfg);
    let targets: Vec<RasterTarget> = (0..70).map(|step| RasterTarget { track_index: 0, step }).collect();
    let gm = g.upload_map(&pm).unwrap();
    let mut packed = RasterBatch::new(&cfg);
    g.render(&s, &gm, &targets, &mut packed).unwrap();

    use actorcast_raster::wgpu;
    let values = 70 * 3 * 24 * 24;
    let offset = 260u64;
    let total = offset + values as u64 * 4 + 64;
    let sentinel: Vec<u8> = (0..total).map(|i| (i % 251) as u8).collect();
    let buffer = wgpu::util::DeviceExt::create_buffer_init(
        g.device(),
        &wgpu::util::BufferInitDescriptor {
            label: Some("test f32 rasters"),
            contents: &sentinel,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
        },
    );
    let stats = g.render_to_f32(&s, &gm, &targets, &buffer, offset).unwrap();
    assert_eq!(stats.rasters, 70);
    let mut bytes = vec![0u8; total as usize];
    g.read_buffer(&buffer, 0, &mut bytes).unwrap();
    assert_eq!(&bytes[..offset as usize], &sentinel[..offset as usize], "bytes before the offset changed");
    let end = offset as usize + values * 4;
    assert_eq!(&bytes[end..], &sentinel[end..], "bytes after the rasters changed");
    let floats: Vec<f32> = bytes[offset as usize..end].chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    let bad = floats.iter().zip(packed.as_slice()).filter(|(v, b)| v.to_bits() != (**b as f32 * (1.0 / 255.0)).to_bits()).count();
    assert_eq!(bad, 0, "{bad} of {values} values differ from the packed rasters / 255");

    // Misuse is a named error, never a write out of bounds.
    let e = g.render_to_f32(&s, &gm, &targets, &buffer, 2).unwrap_err().to_string();
    assert!(e.contains("multiple of 4"), "{e}");
    let e = g.render_to_f32(&s, &gm, &targets, &buffer, total - 8).unwrap_err().to_string();
    assert!(e.contains("bytes after the offset"), "{e}");
    let small = g.device().create_buffer(&wgpu::BufferDescriptor {
        label: None,
        size: 1 << 20,
        usage: wgpu::BufferUsages::COPY_SRC,
        mapped_at_creation: false,
    });
    let e = g.render_to_f32(&s, &gm, &targets[..1], &small, 0).unwrap_err().to_string();
    assert!(e.contains("STORAGE"), "{e}");
}
