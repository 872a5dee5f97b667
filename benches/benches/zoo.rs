//! Model-zoo benches on burn's CPU backend (`Device::flex()`): MobileNet-v2 + state + FC 4096 + 3H
//! output (Eq. 5), the configuration of `shared/anchors/tf_mnv2.py`, so the figures compare 1:1 with
//! TensorFlow's.
//!
//! * `zoo_train/<size>px_w<α>_b<batch>`: one Adam step (forward, Eq. 5 loss, backward, update) on a
//!   fixed random batch; throughput in samples/s. 300 px ×1.0 at batch 16 (the paper's raster), 100 px
//!   ×0.5 at batch 64 (the anchor's reduced run), and the candidate quick-preset sizes at batch 32.
//! * `zoo_infer/<size>px_w<α>_b<batch>`: one forward pass without autodiff, batch 1 and 32.
//!
//! `cargo bench -p actorcast-benches --bench zoo` (set `ZOO_BENCH_QUICK=1` to skip the 300 px cases).

// `criterion_group!` generates an undocumented public function.
#![allow(missing_docs)]

use std::hint::black_box;
use std::time::Duration;

use actorcast_raster::RasterConfig;
use actorcast_zoo::burn::module::Module;
use actorcast_zoo::burn::tensor::{Device, Distribution, Tensor};
use actorcast_zoo::{Backbone, Decoder, DropoutMode, LossKind, ModelConfig};
use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};

fn config(size: usize, width: f64) -> ModelConfig {
    ModelConfig {
        backbone: Backbone::MobilenetV2,
        width,
        decoder: Decoder::Fc,
        loss: LossKind::Nll,
        raster: RasterConfig::with_size_same_view(size),
        ..ModelConfig::default()
    }
}

fn cases() -> Vec<(usize, f64, usize)> {
    let mut v = vec![(100, 0.5, 64), (100, 0.5, 32), (100, 0.25, 32), (64, 0.5, 32), (64, 0.25, 32)];
    if std::env::var_os("ZOO_BENCH_QUICK").is_none() {
        v.insert(0, (300, 1.0, 16));
    }
    v
}

fn train(c: &mut Criterion) {
    // As `cargo xtask` does for its training runs.
    actorcast_zoo::tune_allocator_for_training();
    let mut g = c.benchmark_group("zoo_train");
    g.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(8));
    let device = Device::flex().autodiff();
    for (size, width, batch) in cases() {
        let cfg = config(size, width);
        let mut net = Some(cfg.init(&device));
        let mut optim = actorcast_zoo::adam_optimizer(1e-7, None);
        let img = Tensor::<4>::random([batch, 3, size, size], Distribution::Uniform(0.0, 1.0), &device);
        let st = Tensor::<2>::random([batch, 3], Distribution::Uniform(-1.0, 1.0), &device);
        let tgt = Tensor::<3>::random([batch, cfg.horizon, 2], Distribution::Uniform(-5.0, 20.0), &device);
        g.throughput(Throughput::Elements(batch as u64));
        g.bench_function(BenchmarkId::from_parameter(format!("{size}px_w{width}_b{batch}")), |b| {
            // As `train` runs each step: on a thread of rayon's pool.
            b.iter(|| {
                let Some(m) = net.take() else { return };
                let m = actorcast_zoo::optimizer_step(m, &mut optim, 1e-4, img.clone(), st.clone(), tgt.clone(), 0);
                // Reading one weight back waits for the step to finish.
                black_box(m.fc.bias.as_ref().map(|b| b.val().into_data()));
                net = Some(m);
            })
        });
    }
    g.finish();
}

fn infer(c: &mut Criterion) {
    actorcast_zoo::tune_allocator_for_training();
    let mut g = c.benchmark_group("zoo_infer");
    g.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(5));
    let device = Device::flex();
    for (size, width) in [(300, 1.0), (100, 0.5), (64, 0.25)] {
        if size == 300 && std::env::var_os("ZOO_BENCH_QUICK").is_some() {
            continue;
        }
        let net = config(size, width).init(&device).valid();
        for batch in [1usize, 32] {
            let img = Tensor::<4>::random([batch, 3, size, size], Distribution::Uniform(0.0, 1.0), &device);
            let st = Tensor::<2>::random([batch, 3], Distribution::Uniform(-1.0, 1.0), &device);
            g.throughput(Throughput::Elements(batch as u64));
            g.bench_function(BenchmarkId::from_parameter(format!("{size}px_w{width}_b{batch}")), |b| {
                b.iter(|| {
                    actorcast_zoo::on_cpu_pool(&device, || black_box(net.forward(img.clone(), st.clone(), DropoutMode::Off).xy.into_data()))
                })
            });
        }
    }
    g.finish();
}

criterion_group!(benches, train, infer);
criterion_main!(benches);
