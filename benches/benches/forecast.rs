//! Onboard forecaster latency: one tracker frame of N vehicles in, forecasts for all of them out
//! (rasterize every actor in one batch, one forward pass), on the real WOMD map of scene
//! `637f20cafde22ff8` (`shared/data/womd`), with the vehicles placed on its lanes 8 m apart,
//! driving at 8 m/s.
//!
//! * `forecast_frame/quick/<N>`: the quick preset's network (MobileNet-v2 ×0.5, 64 px, LSTM
//!   decoder, FC 512, Eq. 5), N = 10, 50, 100.
//! * `forecast_frame/paper/50`: the paper's network at its raster (MobileNet-v2 ×1.0, 300 px,
//!   LSTM decoder, FC 4096, Eq. 5); skipped with `FORECAST_BENCH_QUICK=1`.
//! * `forecast_frame/quick-burn-head/50`: the quick network with its CNN folded but its head and
//!   LSTM decoder on burn's ops (`TrainedModel::set_fused_head(false)`) instead of host slices,
//!   the default.
//! * `forecast_frame/quick-burn-layers/50`, `…/paper-burn-layers/50`: the same networks with their
//!   whole network on burn's layers (`TrainedModel::set_fused_cnn(false)`) instead of the folded
//!   channels-last kernels and the host head, the default.
//! * `forecast_frame/lane-assoc/50`: the lane follower, for scale.
//!
//! Weights are random (latency does not depend on them). `cargo bench -p actorcast-benches --bench forecast`.

// `criterion_group!` generates an undocumented public function.
#![allow(missing_docs)]

use std::hint::black_box;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use actorcast_baselines::{LaneAssoc, LaneAssocConfig, LaneAssocMode};
use actorcast_forecast::synthetic::{lane_frame, lane_spots};
use actorcast_forecast::{Forecaster, ForecasterConfig};
use actorcast_raster::RasterConfig;
use actorcast_scene::{Map, Predictor};
use actorcast_zoo::burn::tensor::Device;
use actorcast_zoo::{Backbone, Decoder, LossKind, ModelConfig, TrainedModel};
use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};

const WOMD: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data/womd/motion_data_one_scenario.tfrecord");
const SPEED: f64 = 8.0;

fn model(width: f64, size: usize, head: usize, fused_cnn: bool) -> TrainedModel {
    model_with(width, size, head, fused_cnn, true)
}

fn model_with(width: f64, size: usize, head: usize, fused_cnn: bool, fused_head: bool) -> TrainedModel {
    let cfg = ModelConfig {
        backbone: Backbone::MobilenetV2,
        width,
        use_state: true,
        head_size: head,
        decoder: Decoder::Lstm { hidden: 128, increments: true },
        loss: LossKind::Nll,
        raster: if size == 300 { RasterConfig::default() } else { RasterConfig::with_size_same_view(size) },
        ..ModelConfig::default()
    };
    let device = Device::flex();
    let mut m = TrainedModel::from_net(cfg.init(&device), &device).unwrap_or_else(|e| panic!("{e}"));
    m.batch_size = 1024;
    m.set_fused_cnn(fused_cnn);
    m.set_fused_head(fused_head);
    m
}

fn bench_one(c: &mut Criterion, group: &str, map: &Arc<Map>, predictor: Arc<dyn Predictor>, n: usize, samples: usize) {
    let spots = lane_spots(map, n, 8.0);
    assert_eq!(spots.len(), n, "the map has room for {} vehicles 8 m apart", spots.len());
    let mut f = Forecaster::new(Arc::clone(map), predictor, ForecasterConfig::default()).unwrap_or_else(|e| panic!("{e}"));
    let k = f.history();
    for step in 0..k - 1 {
        f.push(&lane_frame(&spots, step, SPEED)).unwrap_or_else(|e| panic!("{e}"));
    }
    let mut g = c.benchmark_group("forecast_frame");
    g.sample_size(samples).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(5));
    g.throughput(Throughput::Elements(n as u64));
    let mut step = k - 1;
    g.bench_function(BenchmarkId::new(group, n), |b| {
        b.iter(|| {
            let out = f.push(black_box(&lane_frame(&spots, step, SPEED))).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(out.forecasts.len(), n);
            step += 1;
            black_box(out)
        })
    });
    g.finish();
}

fn bench(c: &mut Criterion) {
    let scene = match actorcast_logs::womd::read_tfrecord(Path::new(WOMD)) {
        Ok(mut s) => s.remove(0),
        Err(e) => {
            eprintln!("skipping forecast bench: {e}");
            return;
        }
    };
    let map = Arc::clone(&scene.map);
    let quick: Arc<dyn Predictor> = Arc::new(model(0.5, 64, 512, true));
    for n in [10, 50, 100] {
        bench_one(c, "quick", &map, Arc::clone(&quick), n, 20);
    }
    bench_one(c, "quick-burn-head", &map, Arc::new(model_with(0.5, 64, 512, true, false)), 50, 20);
    bench_one(c, "quick-burn-layers", &map, Arc::new(model(0.5, 64, 512, false)), 50, 20);
    let la: Arc<dyn Predictor> =
        Arc::new(LaneAssoc::new(LaneAssocConfig::default(), LaneAssocMode::BestAligned).unwrap_or_else(|e| panic!("{e}")));
    bench_one(c, "lane-assoc", &map, la, 50, 20);
    if std::env::var_os("FORECAST_BENCH_QUICK").is_none() {
        bench_one(c, "paper", &map, Arc::new(model(1.0, 300, 4096, true)), 50, 10);
        bench_one(c, "paper-burn-layers", &map, Arc::new(model(1.0, 300, 4096, false)), 50, 10);
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
