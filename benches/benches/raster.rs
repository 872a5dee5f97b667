//! Raster benches on the real WOMD scene `637f20cafde22ff8` (`shared/data/womd`) at t = 10 (the current
//! index), paper config (300 × 300 px, 0.1 m/px, K = 5), every valid vehicle (45) as the actor of
//! interest, all valid agents drawn: the setting of the peer figures in `shared/anchors/README.md`
//! (nuscenes-devkit 22 rasters/s, l5kit 61.5 rasters/s with RGB). Throughput = rasters per second.
//! `cargo bench -p actorcast-benches --bench raster`.
#![allow(missing_docs)] // criterion_group! generates an undocumented function.

use std::hint::black_box;
use std::path::Path;
use std::time::Duration;

use actorcast_raster::{CpuRasterizer, PreparedMap, RasterBatch, RasterConfig, RasterTarget};
use actorcast_scene::{ActorClass, Scene};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};

const WOMD: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data/womd/motion_data_one_scenario.tfrecord");

fn load() -> Option<(Scene, Vec<RasterTarget>)> {
    let scenes = match actorcast_logs::womd::read_tfrecord(Path::new(WOMD)) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("skipping raster bench: {e}");
            return None;
        }
    };
    let scene = scenes.into_iter().next()?;
    let step = scene.meta.current_step.unwrap_or(10);
    let targets = RasterTarget::tracked_at(&scene, step, &[ActorClass::Vehicle]);
    Some((scene, targets))
}

fn bench(c: &mut Criterion) {
    let Some((scene, targets)) = load() else { return };
    let mut g = c.benchmark_group("raster_womd_300px_k5");
    g.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(3));
    g.throughput(Throughput::Elements(targets.len() as u64));
    let cfg = RasterConfig::default();
    let map = PreparedMap::new(&scene.map, &cfg);
    eprintln!(
        "{} targets; prepared map: {} polygons, {} segments, {} skipped",
        targets.len(),
        map.polygon_count(),
        map.segment_count(),
        map.skipped()
    );
    let cpu = CpuRasterizer::new(cfg.clone()).expect("config");
    let mut out = RasterBatch::new(&cfg);
    g.bench_function("prepare_map", |b| b.iter(|| black_box(PreparedMap::new(&scene.map, &cfg))));
    let mut one = vec![0u8; 3 * cfg.size * cfg.size];
    g.bench_function("cpu_single_thread", |b| {
        b.iter(|| {
            for t in &targets {
                cpu.render_one(&scene, &map, *t, &mut one).expect("render");
            }
            black_box(&one);
        })
    });
    g.bench_function("cpu_all_cores", |b| b.iter(|| black_box(cpu.render(&scene, &map, &targets, &mut out).expect("render"))));
    // Four frames' worth of targets per call, as a training loader would batch them.
    let many: Vec<RasterTarget> = (0..4).flat_map(|_| targets.iter().copied()).collect();
    g.throughput(Throughput::Elements(many.len() as u64));
    g.bench_function("cpu_all_cores_batch180", |b| b.iter(|| black_box(cpu.render(&scene, &map, &many, &mut out).expect("render"))));
    g.throughput(Throughput::Elements(targets.len() as u64));
    match actorcast_raster::GpuRasterizer::new(cfg.clone()) {
        Ok(gpu) => {
            eprintln!("GPU adapter: {}", gpu.adapter_name());
            let gmap = gpu.upload_map(&map).expect("upload");
            g.bench_function("gpu_render_readback", |b| {
                b.iter(|| black_box(gpu.render(&scene, &gmap, &targets, &mut out).expect("render")))
            });
            g.bench_function("gpu_render_to_buffer", |b| {
                b.iter(|| {
                    let r = gpu.render_to_buffer(&scene, &gmap, &targets).expect("render");
                    gpu.device().poll(wgpu_wait()).ok();
                    black_box(r)
                })
            });
        }
        Err(e) => eprintln!("skipping GPU raster benches: {e}"),
    }
    g.finish();
}

fn wgpu_wait() -> actorcast_raster::PollType {
    actorcast_raster::PollType::wait_indefinitely()
}

criterion_group!(benches, bench);
criterion_main!(benches);
