//! Throwaway A/B timing of the folded CNN path vs burn's layers.
#![allow(clippy::unwrap_used, missing_docs)]
use std::time::Instant;

use actorcast_raster::RasterConfig;
use actorcast_zoo::burn::tensor::Device;
use actorcast_zoo::{Backbone, Decoder, DropoutMode, HostBatch, LossKind, ModelConfig, TrainedModel, TrajectoryNet};

fn main() {
    let lstm = Decoder::Lstm { hidden: 128, increments: true };
    for &(width, size, n, head, decoder) in &[
        (0.5, 64usize, 50usize, 512usize, lstm),
        (1.0, 300, 32, 4096, Decoder::Fc),
        (1.0, 300, 1, 4096, Decoder::Fc),
        (1.0, 300, 50, 4096, lstm),
    ] {
        let cfg = ModelConfig {
            backbone: Backbone::MobilenetV2,
            width,
            head_size: head,
            decoder,
            loss: LossKind::Nll,
            raster: if size == 300 { RasterConfig::default() } else { RasterConfig::with_size_same_view(size) },
            ..ModelConfig::default()
        };
        let device = Device::flex();
        let mut m = TrainedModel::from_net(TrajectoryNet::new(&cfg, &device), &device).unwrap();
        let mut hb = HostBatch::default();
        hb.reset(n, size, cfg.horizon);
        for (i, v) in hb.images.iter_mut().enumerate() {
            *v = ((i * 37) % 101) as f32 / 101.0;
        }
        let only = std::env::var("ONLY").ok();
        if only.as_deref().is_some_and(|o| o != format!("{size}-{n}")) {
            continue;
        }
        let modes: &[bool] = if only.is_some() { &[true] } else { &[true, false, true, false] };
        for &on in modes {
            m.set_fused_cnn(on);
            let _ = m.forward_host(&hb, DropoutMode::Off).unwrap();
            let reps = if size == 300 && n > 1 { 5 } else { 15 };
            let mut ts = Vec::new();
            for _ in 0..reps {
                let t = Instant::now();
                let _ = m.forward_host(&hb, DropoutMode::Off).unwrap();
                ts.push(t.elapsed().as_secs_f64() * 1e3);
            }
            ts.sort_by(f64::total_cmp);
            println!("×{width} {size}px n={n} {decoder:?} fused={on}: median {:.1} ms (min {:.1})", ts[ts.len() / 2], ts[0]);
        }
    }
}
