//! Tracking benches: one UKF filter step (predict + update) and a 30-step CTRA propagation (the UKF
//! baseline's per-sample cost). `cargo bench -p actorcast-benches --bench tracking`.
#![allow(missing_docs)] // criterion_group! generates an undocumented function.

use std::hint::black_box;
use std::time::Duration;

use actorcast_scene::DVec2;
use actorcast_tracking::{
    CtraState, Detection, Ukf, UkfConfig, filter_detections, propagate, propagate_with_covariance, tracked_from_ctra,
};
use criterion::{Criterion, criterion_main};

/// A car at 10 m/s turning at 0.2 rad/s, detected at 10 Hz with a small deterministic wobble.
fn detections(n: usize) -> Vec<Option<Detection>> {
    let mut s = CtraState { x: 0.0, y: 0.0, heading: 0.3, speed: 10.0, accel: -0.5, yaw_rate: 0.2 };
    (0..n)
        .map(|k| {
            let wobble = ((k * 7919) % 13) as f64 / 13.0 - 0.5;
            let d = Detection {
                t: k as f64 * 0.1,
                position: s.position() + DVec2::new(0.2 * wobble, -0.15 * wobble),
                heading: s.heading + 0.02 * wobble,
                length: 4.6,
                width: 1.9,
                speed: None,
            };
            s = actorcast_tracking::ctra_step(&s, 0.1);
            Some(d)
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let cfg = UkfConfig::default();
    let dets: Vec<Detection> = detections(200).into_iter().flatten().collect();
    let mut g = c.benchmark_group("tracking");
    g.sample_size(20).measurement_time(Duration::from_secs(2)).warm_up_time(Duration::from_millis(500));

    g.bench_function("ukf_step_predict_update", |b| {
        let mut f = Ukf::new(&cfg, &dets[0]).unwrap_or_else(|e| panic!("{e}"));
        let mut k = 1;
        b.iter(|| {
            if k == dets.len() {
                f = Ukf::new(&cfg, &dets[0]).unwrap_or_else(|e| panic!("{e}"));
                k = 1;
            }
            f.predict(0.1).unwrap_or_else(|e| panic!("{e}"));
            f.update(black_box(&dets[k])).unwrap_or_else(|e| panic!("{e}"));
            k += 1;
            black_box(f.state())
        })
    });

    let track = detections(91);
    g.bench_function("filter_detections_91_steps", |b| b.iter(|| filter_detections(black_box(&track), 0.0, 0.1, &cfg)));

    let st = tracked_from_ctra(&CtraState { x: 3.0, y: 4.0, heading: 0.7, speed: 12.0, accel: -1.0, yaw_rate: 0.15 }, 0.0, 4.6, 1.9);
    g.bench_function("propagate_30_steps", |b| b.iter(|| propagate(black_box(&st), 30, 0.1)));
    g.bench_function("propagate_with_covariance_30_steps", |b| b.iter(|| propagate_with_covariance(black_box(&st), 30, 0.1, &cfg)));
    g.finish();
}

/// Written out instead of `criterion_group!`, whose generated `pub fn` trips `missing_docs`.
fn benches() {
    let mut c = Criterion::default().configure_from_args();
    bench(&mut c);
}

criterion_main!(benches);
