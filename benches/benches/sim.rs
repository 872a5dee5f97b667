//! World generation throughput of the built-in traffic world (`actorcast-sim`).
//!
//! Throughput is reported in scene-seconds: one element = one simulated second of a scene, so
//! criterion's `elem/s` is "scene-seconds of traffic simulated per second of wall time" (one core:
//! criterion runs the closure on one thread). The target is ≥ 1,000.
#![allow(missing_docs)] // criterion_group! generates an undocumented function.

use std::hint::black_box;
use std::time::Duration;

use actorcast_sim::{SimConfig, World};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};

fn sim(c: &mut Criterion) {
    let cfg = SimConfig::default();
    let world = World::new(cfg.clone(), 1).expect("default config is valid");
    let mut g = c.benchmark_group("sim");
    g.sample_size(10).measurement_time(Duration::from_secs(6)).warm_up_time(Duration::from_secs(1));
    g.throughput(Throughput::Elements(cfg.seconds as u64));
    let mut i = 0;
    g.bench_function("traffic_only_20s_scene_incl_map", |b| {
        b.iter(|| {
            i += 1;
            black_box(world.simulate_truth(i).expect("simulates"))
        })
    });
    let mut j = 0;
    g.bench_function("scene_20s_with_detector_and_ukf", |b| {
        b.iter(|| {
            j += 1;
            black_box(world.scene(j).expect("simulates"))
        })
    });
    g.throughput(Throughput::Elements(1));
    let mut k = 0;
    g.bench_function("map_generation", |b| {
        b.iter(|| {
            k += 4;
            black_box(world.map(k).expect("map"))
        })
    });
    g.finish();
}

criterion_group!(benches, sim);
criterion_main!(benches);
