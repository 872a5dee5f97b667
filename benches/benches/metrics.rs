//! Metrics benches over 1 M samples: `Evaluation::evaluate` (validation, displacement /
//! along / cross-track errors, reliability counts for a method with σ̂) and `Evaluation::report`
//! (Table 1 intervals, per-horizon curves). 10,000 synthetic samples (H = 30) are fed 100 times,
//! so the work is that of 1 M samples without 3 GB of `Sample`s. Run with `RAYON_NUM_THREADS=1`
//! for one core. `cargo bench -p actorcast-benches --bench metrics`.

// `criterion_group!` generates an undocumented public function.
#![allow(missing_docs)]

use std::hint::black_box;
use std::time::Duration;

use actorcast_metrics::{EvalConfig, Evaluation};
use actorcast_scene::{ActorFrame, DVec2, Prediction, PredictorInput, Sample, TrackedState};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};

const CHUNK: usize = 10_000;
const REPEAT: usize = 100;

fn data() -> (Vec<Sample>, Vec<Prediction>) {
    let mut samples = Vec::with_capacity(CHUNK);
    let mut preds = Vec::with_capacity(CHUNK);
    for i in 0..CHUNK {
        let cur = TrackedState::moving(0.0, DVec2::ZERO, DVec2::new(10.0, 0.0));
        let w = (i % 97) as f64 / 97.0 - 0.5;
        let future: Vec<DVec2> = (1..=30).map(|h| DVec2::new(h as f64, w * h as f64 * 0.05)).collect();
        let headings: Vec<f64> = (1..=30).map(|h| w * 0.01 * h as f64).collect();
        let points = future.iter().enumerate().map(|(h, p)| *p + DVec2::new(0.03 * h as f64 * w, 0.2 * w)).collect();
        preds.push(Prediction::new(points, Some((1..=30).map(|h| 0.1 + 0.02 * h as f64).collect())));
        samples.push(Sample {
            input: PredictorInput {
                track_index: 0,
                actor: i as u64,
                step: 10,
                t: 1.0,
                current: cur,
                frame: ActorFrame::of(&cur),
                history: vec![cur],
            },
            future,
            future_headings: headings,
            is_static: false,
        });
    }
    (samples, preds)
}

fn filled(samples: &[Sample], preds: &[Prediction]) -> Evaluation {
    let mut ev = Evaluation::new(EvalConfig::default()).unwrap_or_else(|e| panic!("{e}"));
    for _ in 0..REPEAT {
        ev.evaluate("M", samples, preds).unwrap_or_else(|e| panic!("{e}"));
    }
    ev
}

fn bench(c: &mut Criterion) {
    let (samples, preds) = data();
    let mut g = c.benchmark_group("metrics_1m");
    g.sample_size(10).measurement_time(Duration::from_secs(5)).warm_up_time(Duration::from_millis(500));
    g.throughput(Throughput::Elements((CHUNK * REPEAT) as u64));
    g.bench_function("evaluate_1m_samples_with_sigma", |b| b.iter(|| black_box(filled(&samples, &preds))));
    let ev = filled(&samples, &preds);
    g.bench_function("report_1m_samples", |b| b.iter(|| black_box(ev.report())));
    // The same report at 100 k samples (below the bootstrap cap: 1,000 percentile-bootstrap resamples).
    let mut small = Evaluation::new(EvalConfig::default()).unwrap_or_else(|e| panic!("{e}"));
    for _ in 0..10 {
        small.evaluate("M", &samples, &preds).unwrap_or_else(|e| panic!("{e}"));
    }
    g.throughput(Throughput::Elements((CHUNK * 10) as u64));
    g.bench_function("report_100k_samples_bootstrap", |b| b.iter(|| black_box(small.report())));
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
