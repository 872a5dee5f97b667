//! Scene spatial-index benches on a synthetic 5,000-lane city (the map of
//! `crates/scene/tests/spatial.rs`): `query_rect` with the raster's 30 m × 30 m window and
//! `lanes_within` 5 m (the lane-association radius of §4). `cargo bench -p actorcast-benches --bench scene`.
#![allow(missing_docs)] // criterion_group! generates an undocumented function.

use std::hint::black_box;
use std::time::Duration;

use actorcast_scene::{DVec2, Map, OrientedRect, grid_city_lanes};
use criterion::{Criterion, criterion_main};

/// 50 × 50 blocks of 100 m, an eastbound and a northbound lane per block (5,000 lanes, 3-point
/// centerlines with ±1.75 m boundaries).
fn city() -> Map {
    let (n, b) = (50, 100.0);
    let lanes = grid_city_lanes(n, b);
    Map::new(vec![], vec![], lanes, vec![]).unwrap_or_else(|e| panic!("{e}"))
}

/// Query points spread over the city (deterministic).
fn points(n: usize) -> Vec<DVec2> {
    (0..n).map(|k| DVec2::new(((k * 7919) % 5000) as f64 + 0.37, ((k * 104_729) % 5000) as f64 + 0.61)).collect()
}

fn bench(c: &mut Criterion) {
    let map = city();
    let pts = points(1024);
    let mut g = c.benchmark_group("scene");
    g.sample_size(20).measurement_time(Duration::from_secs(2)).warm_up_time(Duration::from_millis(500));
    let mut k = 0;
    g.bench_function("query_rect_30x30m_5000_lanes", |b| {
        b.iter(|| {
            k = (k + 1) % pts.len();
            // The raster's field of view: 25 m ahead, 5 m behind, 15 m each side (§3.1.1).
            let rect = OrientedRect { center: pts[k], heading: k as f64 * 0.1, half_length: 15.0, half_width: 15.0 };
            black_box(map.query_rect(black_box(&rect)))
        })
    });
    g.bench_function("lanes_within_5m_5000_lanes", |b| {
        b.iter(|| {
            k = (k + 1) % pts.len();
            black_box(map.lanes_within(black_box(pts[k]), 5.0))
        })
    });
    g.bench_function("map_new_5000_lanes", |b| b.iter(city));
    g.finish();
}

/// Written out instead of `criterion_group!`, whose generated `pub fn` trips `missing_docs`.
fn benches() {
    let mut c = Criterion::default().configure_from_args();
    bench(&mut c);
}

criterion_main!(benches);
