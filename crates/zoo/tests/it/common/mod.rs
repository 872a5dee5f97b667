#![allow(dead_code)]

use std::sync::{Arc, Mutex, MutexGuard};

use actorcast_raster::RasterConfig;
use actorcast_scene::{ActorClass, DVec2, Lane, Map, Polygon, Scene, SceneMeta, TimeGrid, Track, TrackedState};
use actorcast_zoo::{Backbone, BatchSource, Decoder, HostBatch, LossKind, ModelConfig, ZooError};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// burn's flex RNG is process-global and every test in this binary draws from it (initial weights,
/// dropout masks, batches): each test holds this lock, or draws interleave across test threads and
/// seeded runs stop being reproducible.
static RNG: Mutex<()> = Mutex::new(());

/// A progress callback that stops the run, like a kill, after step `n`.
pub fn stop_at(n: u64) -> impl FnMut(&actorcast_zoo::TrainProgress) -> std::ops::ControlFlow<()> {
    move |p| if p.iteration == n { std::ops::ControlFlow::Break(()) } else { std::ops::ControlFlow::Continue(()) }
}

/// Takes the binary-wide RNG lock for the rest of the test.
pub fn serial() -> MutexGuard<'static, ()> {
    RNG.lock().unwrap_or_else(|p| p.into_inner())
}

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
        out.reset(indices.len(), self.size, self.horizon, 3);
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

/// A straight road along +x (y in [−4, 4] m), with the given lanes, `steps` steps at 10 Hz, and one
/// vehicle per `(id, speed m/s, y, x at t = 0)` driving along +x at constant speed.
pub fn straight_road(lanes: Vec<Lane>, vehicles: &[(u64, f64, f64, f64)], steps: usize) -> Scene {
    let road = Polygon::new(vec![DVec2::new(-50.0, -4.0), DVec2::new(300.0, -4.0), DVec2::new(300.0, 4.0), DVec2::new(-50.0, 4.0)]);
    let map = Map::new(vec![road], vec![], lanes, vec![]).expect("map");
    let tracks = vehicles
        .iter()
        .map(|&(id, v, y, x0)| Track {
            id,
            class: ActorClass::Vehicle,
            first_step: 0,
            states: (0..steps)
                .map(|k| {
                    let t = k as f64 * 0.1;
                    Some(TrackedState { width: 1.8, ..TrackedState::moving(t, DVec2::new(x0 + v * t, y), DVec2::new(v, 0.0)) })
                })
                .collect(),
        })
        .collect();
    Scene::new("road", Arc::new(map), tracks, TimeGrid::hz10(0.0, steps), SceneMeta::default()).expect("scene")
}

/// The outputs (x, y, no dropout) of the models saved in `a` and `b` on one random probe batch of
/// two `size` px rasters and 3-D states: equal weights give equal outputs.
pub fn probe_outputs(a: &std::path::Path, b: &std::path::Path, size: usize) -> (Vec<f32>, Vec<f32>) {
    use actorcast_zoo::burn::tensor::{Device, Distribution, Tensor};
    let d = Device::flex();
    let (a, b) = (actorcast_zoo::TrainedModel::load(a).expect("model a"), actorcast_zoo::TrainedModel::load(b).expect("model b"));
    let img = Tensor::<4>::random([2, 3, size, size], Distribution::Uniform(0.0, 1.0), &d);
    let st = Tensor::<2>::random([2, 3], Distribution::Uniform(-1.0, 1.0), &d);
    let out = |m: &actorcast_zoo::TrainedModel, img, st| {
        m.net().forward(img, st, actorcast_zoo::DropoutMode::Off).xy.into_data().try_to_vec::<f32>().expect("outputs")
    };
    (out(&a, img.clone(), st.clone()), out(&b, img, st))
}
