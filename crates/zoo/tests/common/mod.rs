#![allow(dead_code)]

use actorcast_raster::RasterConfig;
use actorcast_zoo::{Backbone, BatchSource, Decoder, HostBatch, LossKind, ModelConfig, ZooError};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A tiny configuration: `size` px rasters, narrow backbone, small head, H = 4.
pub fn tiny(backbone: Backbone, decoder: Decoder, loss: LossKind, size: usize) -> ModelConfig {
    ModelConfig {
        backbone,
        width: match backbone {
            Backbone::MobilenetV2 => 0.25,
            _ => 0.0625,
        },
        head_size: 32,
        decoder,
        loss,
        horizon: 4,
        raster: RasterConfig::with_size_same_view(size),
        ..ModelConfig::default()
    }
}

/// Fixed random samples: images in [0, 1], states, and targets that depend on the state (so they are learnable).
pub struct Synthetic {
    pub size: usize,
    pub horizon: usize,
    pub images: Vec<Vec<f32>>,
    pub states: Vec<[f32; 3]>,
    pub targets: Vec<Vec<f32>>,
}

impl Synthetic {
    pub fn new(n: usize, size: usize, horizon: usize, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut images = Vec::new();
        let mut states = Vec::new();
        let mut targets = Vec::new();
        for _ in 0..n {
            images.push((0..3 * size * size).map(|_| rng.random::<f32>()).collect());
            let s = [rng.random_range(0.0..1.5f32), rng.random_range(-0.5..0.5f32), rng.random_range(-0.5..0.5f32)];
            states.push(s);
            let v = s[0] * 10.0;
            targets.push((1..=horizon).flat_map(|t| [v * 0.1 * t as f32, s[2] * t as f32]).collect());
        }
        Self { size, horizon, images, states, targets }
    }
}

impl BatchSource for Synthetic {
    fn len(&self) -> usize {
        self.images.len()
    }
    fn raster_size(&self) -> usize {
        self.size
    }
    fn horizon(&self) -> usize {
        self.horizon
    }
    fn fill(&self, indices: &[usize], out: &mut HostBatch) -> Result<(), ZooError> {
        out.reset(indices.len(), self.size, self.horizon);
        let px = 3 * self.size * self.size;
        let h2 = 2 * self.horizon;
        for (k, &i) in indices.iter().enumerate() {
            out.images[k * px..(k + 1) * px].copy_from_slice(&self.images[i]);
            out.states[3 * k..3 * k + 3].copy_from_slice(&self.states[i]);
            out.targets[k * h2..(k + 1) * h2].copy_from_slice(&self.targets[i]);
        }
        Ok(())
    }
}
