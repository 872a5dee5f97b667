//! Training data: scenes + samples → host batches (rasters rendered on the fly), and the prefetching
//! loader that feeds the training loop.

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::mpsc::{Receiver, sync_channel};

use actorcast_raster::{CpuRasterizer, PreparedMap, RasterConfig};
use actorcast_scene::{Sample, SampleConfig, Scene, extract_samples};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::batch::{HostBatch, render_batch_turned};
use crate::error::ZooError;
use crate::models::config::ModelConfig;

/// Anything that can fill host batches by sample index: a [`Dataset`] (CPU rasterizer), or a source
/// of pre-rendered rasters, a GPU rasterizer, a synthetic set in tests.
pub trait BatchSource: Send + Sync {
    /// Number of samples.
    fn len(&self) -> usize;
    /// Whether there are no samples.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Raster side n the batches have.
    fn raster_size(&self) -> usize;
    /// Horizon H of the targets.
    fn horizon(&self) -> usize;
    /// Fills `out` with the samples `indices` (in this order).
    fn fill(&self, indices: &[usize], out: &mut HostBatch) -> Result<(), ZooError>;
    /// [`fill`](Self::fill) with sample k seen in its actor frame turned by `rotations[k]` radians
    /// (raster, past positions and targets together: [`crate::render_batch_turned`]), the training
    /// augmentation of [`TrainConfig::rotation_deg`](crate::TrainConfig::rotation_deg); an empty
    /// slice turns none. By default a source cannot turn its samples and refuses any rotation but 0.
    fn fill_turned(&self, indices: &[usize], rotations: &[f64], out: &mut HostBatch) -> Result<(), ZooError> {
        if rotations.iter().all(|&r| r == 0.0) {
            return self.fill(indices, out);
        }
        Err(ZooError::data("batch source", "this source cannot turn its samples' frames (TrainConfig::rotation_deg must be 0)"))
    }
    /// The training batches of `epoch`, a function of `(seed, epoch)` alone (a resumed run skips
    /// to its batch): by default [`epoch_batches`], a seeded permutation of every sample; a
    /// [`StreamedDataset`](super::stream::StreamedDataset) draws through a window of open scenes.
    fn epoch_batches(&self, batch_size: usize, seed: u64, epoch: u64) -> Vec<Vec<usize>> {
        epoch_batches(self.len(), batch_size, seed, epoch)
    }
    /// The batches the next [`fill`](Self::fill) calls come from (a [`Loader`] says so before it
    /// starts), so a source that reads its data on demand knows when a part is no longer needed.
    /// Nothing by default.
    fn plan(&self, _batches: &[Vec<usize>]) {}
}

/// Scenes and their samples, with maps prepared once each; rasters are rendered on demand with the
/// [`CpuRasterizer`] (in parallel over the batch with rayon).
#[derive(Debug, Clone)]
pub struct Dataset {
    name: String,
    scenes: Vec<Arc<Scene>>,
    samples: Vec<(usize, Sample)>,
    prepared: Vec<Arc<PreparedMap>>,
    rasterizer: CpuRasterizer,
    /// The model the batches are for (its state input, scales and horizon).
    model: ModelConfig,
}

impl Dataset {
    /// A data set of given samples (`(scene index, sample)`), for a model configuration (its raster
    /// config, horizon and scales). Fails on a sample naming a missing scene or of the wrong horizon.
    pub fn new(
        name: impl Into<String>,
        scenes: Vec<Arc<Scene>>,
        samples: Vec<(usize, Sample)>,
        model: &ModelConfig,
    ) -> Result<Self, ZooError> {
        let name = name.into();
        let rasterizer = crate::batch::cpu_rasterizer(&model.raster)?;
        for (k, (si, s)) in samples.iter().enumerate() {
            if *si >= scenes.len() {
                return Err(ZooError::data(&name, format!("sample {k} names scene {si} but there are {} scenes", scenes.len())));
            }
            check_sample(&name, k, &scenes[*si], s, model)?;
        }
        let prepared = prepare_maps(&scenes, &model.raster);
        Ok(Self { name, scenes, samples, prepared, rasterizer, model: model.clone() })
    }

    /// Every sample of `scenes` under `sample_cfg` (whose horizon must equal the model's).
    pub fn from_scenes(
        name: impl Into<String>,
        scenes: Vec<Arc<Scene>>,
        sample_cfg: &SampleConfig,
        model: &ModelConfig,
    ) -> Result<Self, ZooError> {
        let name = name.into();
        let mut samples = Vec::new();
        for (si, sc) in scenes.iter().enumerate() {
            let s = extract_samples(sc, sample_cfg).map_err(|e| ZooError::data(&name, format!("scene {}: {e}", sc.id)))?;
            samples.extend(s.into_iter().map(|s| (si, s)));
        }
        Self::new(name, scenes, samples, model)
    }

    /// The data set's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The scenes.
    pub fn scenes(&self) -> &[Arc<Scene>] {
        &self.scenes
    }

    /// The samples, `(scene index, sample)`.
    pub fn samples(&self) -> &[(usize, Sample)] {
        &self.samples
    }
}

/// Checks that sample `k` (of `scene`) fits `model`: its horizon and the past states its state
/// input reads.
pub(super) fn check_sample(name: &str, k: usize, scene: &Scene, s: &Sample, model: &ModelConfig) -> Result<(), ZooError> {
    if s.future.len() != model.horizon {
        return Err(ZooError::data(
            name,
            format!(
                "sample {k} (scene {}, step {}) has {} future points, the model predicts H = {}",
                scene.id,
                s.step,
                s.future.len(),
                model.horizon
            ),
        ));
    }
    if s.input.history.len() < model.min_sample_history() {
        return Err(ZooError::data(
            name,
            format!(
                "sample {k} (scene {}, actor {}, step {}) holds {} past states, the model's state input reads {} past positions (sample history ≥ {})",
                scene.id,
                s.input.actor,
                s.step,
                s.input.history.len(),
                model.state_history,
                model.min_sample_history()
            ),
        ));
    }
    Ok(())
}

/// Prepares each distinct map (by `Arc` identity) once; returns one entry per scene.
fn prepare_maps(scenes: &[Arc<Scene>], cfg: &RasterConfig) -> Vec<Arc<PreparedMap>> {
    let mut by_map: HashMap<*const actorcast_scene::Map, Arc<PreparedMap>> = HashMap::new();
    scenes.iter().map(|s| by_map.entry(Arc::as_ptr(&s.map)).or_insert_with(|| Arc::new(PreparedMap::new(&s.map, cfg))).clone()).collect()
}

impl BatchSource for Dataset {
    fn len(&self) -> usize {
        self.samples.len()
    }

    fn raster_size(&self) -> usize {
        self.rasterizer.config().size
    }

    fn horizon(&self) -> usize {
        self.model.horizon
    }

    fn fill(&self, indices: &[usize], out: &mut HostBatch) -> Result<(), ZooError> {
        self.fill_turned(indices, &[], out)
    }

    fn fill_turned(&self, indices: &[usize], rotations: &[f64], out: &mut HostBatch) -> Result<(), ZooError> {
        if let Some(&bad) = indices.iter().find(|&&i| i >= self.samples.len()) {
            return Err(ZooError::data(&self.name, format!("sample index {bad} out of range ({} samples)", self.samples.len())));
        }
        let items: Vec<(&Scene, &PreparedMap, &Sample)> = indices
            .iter()
            .map(|&i| {
                let (si, s) = &self.samples[i];
                (&*self.scenes[*si], &*self.prepared[*si], s)
            })
            .collect();
        render_batch_turned(&self.rasterizer, &items, &self.model, rotations, out)
    }
}

/// The batches of one epoch: a permutation of `0..len` seeded by `(seed, epoch)`, cut into batches of
/// `batch_size` (the last, shorter one dropped unless it is the only one, so batch norm always sees
/// full batches).
pub fn epoch_batches(len: usize, batch_size: usize, seed: u64, epoch: u64) -> Vec<Vec<usize>> {
    let mut order: Vec<usize> = (0..len).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ epoch.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    order.shuffle(&mut rng);
    cut_batches(&order, batch_size)
}

/// `order` cut into batches of `batch_size`, the last, shorter one dropped unless it is the only one.
pub(super) fn cut_batches(order: &[usize], batch_size: usize) -> Vec<Vec<usize>> {
    let mut out: Vec<Vec<usize>> = order.chunks(batch_size.max(1)).map(|c| c.to_vec()).collect();
    if out.len() > 1 && out.last().is_some_and(|b| b.len() < batch_size) {
        out.pop();
    }
    out
}

/// In-order batches of `0..len` (validation: every sample once, the last batch may be short).
pub fn sequential_batches(len: usize, batch_size: usize) -> Vec<Vec<usize>> {
    (0..len).collect::<Vec<_>>().chunks(batch_size.max(1)).map(|c| c.to_vec()).collect()
}

/// In-order batches of at most `max` samples of `0..len` spread evenly over it (sample `⌊i·len/n⌋`
/// for i < n = min(max, len); all of them when `max` is `None` or not below `len`): validation on a
/// budget. Samples are cut scene after scene, so the first `max` would be the first few scenes (the
/// quick preset's first 1,024 of 16,406 were about 3 of its 49 validation scenes) and the model
/// kept would be the one that suits those; spread, every scene counts. A streamed set reads only
/// the scenes that hold a chosen sample.
pub fn spread_batches(len: usize, max: Option<usize>, batch_size: usize) -> Vec<Vec<usize>> {
    let n = max.map_or(len, |m| m.min(len));
    if n == len {
        return sequential_batches(len, batch_size);
    }
    let picked: Vec<usize> = (0..n).map(|i| (i as u128 * len as u128 / n as u128) as usize).collect();
    picked.chunks(batch_size.max(1)).map(|c| c.to_vec()).collect()
}

/// A prefetching loader: `threads` workers fill batches `w, w + threads, …` ahead of the consumer
/// through bounded channels (`prefetch` batches each), and [`Loader::next`] returns them in order.
/// Must live inside a [`std::thread::scope`].
pub struct Loader {
    rxs: Vec<Receiver<Result<HostBatch, ZooError>>>,
    next: usize,
    total: usize,
}

impl Loader {
    /// Starts the workers in `scope`.
    pub fn spawn<'scope, 'env>(
        scope: &'scope std::thread::Scope<'scope, 'env>,
        source: &'env dyn BatchSource,
        batches: Vec<Vec<usize>>,
        threads: usize,
        prefetch: usize,
    ) -> Self {
        Self::spawn_turned(scope, source, batches, Vec::new(), threads, prefetch)
    }

    /// [`spawn`](Self::spawn) with batch b's samples in frames turned by `rotations[b]`
    /// ([`BatchSource::fill_turned`]); batches past the end of `rotations` are not turned.
    pub fn spawn_turned<'scope, 'env>(
        scope: &'scope std::thread::Scope<'scope, 'env>,
        source: &'env dyn BatchSource,
        batches: Vec<Vec<usize>>,
        rotations: Vec<Vec<f64>>,
        threads: usize,
        prefetch: usize,
    ) -> Self {
        let threads = threads.max(1);
        let rotations = Arc::new(rotations);
        source.plan(&batches);
        let total = batches.len();
        let batches = Arc::new(batches);
        let mut rxs = Vec::with_capacity(threads);
        for w in 0..threads {
            let (tx, rx) = sync_channel(prefetch.max(1));
            rxs.push(rx);
            let batches = Arc::clone(&batches);
            let rotations = Arc::clone(&rotations);
            scope.spawn(move || {
                for b in (w..batches.len()).step_by(threads) {
                    let mut hb = HostBatch::default();
                    let turn = rotations.get(b).map_or(&[][..], Vec::as_slice);
                    let r = source.fill_turned(&batches[b], turn, &mut hb).map(|_| hb);
                    let failed = r.is_err();
                    if tx.send(r).is_err() || failed {
                        return;
                    }
                }
            });
        }
        Self { rxs, next: 0, total }
    }

    /// Number of batches this loader yields.
    pub fn total(&self) -> usize {
        self.total
    }
}

impl Iterator for Loader {
    type Item = Result<HostBatch, ZooError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.next >= self.total {
            return None;
        }
        let w = self.next % self.rxs.len();
        self.next += 1;
        Some(self.rxs[w].recv().unwrap_or_else(|_| Err(ZooError::Interrupted("a data loader worker stopped".into()))))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn epoch_order_is_seeded_and_complete() {
        let a = epoch_batches(10, 3, 7, 0);
        assert_eq!(a, epoch_batches(10, 3, 7, 0));
        assert_ne!(a, epoch_batches(10, 3, 7, 1));
        assert_eq!(a.len(), 3); // 10 = 3 + 3 + 3 + 1, the short one dropped
        let mut all: Vec<usize> = epoch_batches(9, 3, 7, 0).concat();
        all.sort();
        assert_eq!(all, (0..9).collect::<Vec<_>>());
        assert_eq!(epoch_batches(2, 64, 1, 0).len(), 1);
        assert_eq!(sequential_batches(5, 2), vec![vec![0, 1], vec![2, 3], vec![4]]);
    }

    #[test]
    fn a_validation_budget_spreads_over_the_whole_set() {
        let b = spread_batches(10, Some(4), 3);
        assert_eq!(b, vec![vec![0, 2, 5], vec![7]]);
        assert_eq!(spread_batches(5, None, 2), sequential_batches(5, 2));
        assert_eq!(spread_batches(5, Some(9), 2), sequential_batches(5, 2));
        let many: Vec<usize> = spread_batches(33_000, Some(1024), 64).concat();
        assert_eq!(many.len(), 1024);
        assert!(many.windows(2).all(|w| w[0] < w[1]), "distinct and in order");
        assert!(many[1023] > 32_000, "the last samples are reached: {}", many[1023]);
        assert!(spread_batches(0, Some(4), 3).is_empty());
    }

    #[test]
    fn split_keeps_every_sample_in_order() {
        let mut hb = HostBatch::default();
        hb.reset(5, 2, 3, 7);
        assert_eq!(hb.states.len(), 35);
        for (i, v) in hb.images.iter_mut().enumerate() {
            *v = i as f32;
        }
        for (i, v) in hb.states.iter_mut().enumerate() {
            *v = 0.5 * i as f32;
        }
        for (i, v) in hb.targets.iter_mut().enumerate() {
            *v = -(i as f32);
        }
        let parts = hb.split(2);
        assert_eq!(parts.iter().map(|p| p.len).collect::<Vec<_>>(), vec![3, 2]);
        let images: Vec<f32> = parts.iter().flat_map(|p| p.images.clone()).collect();
        let targets: Vec<f32> = parts.iter().flat_map(|p| p.targets.clone()).collect();
        let states: Vec<f32> = parts.iter().flat_map(|p| p.states.clone()).collect();
        assert_eq!((images, targets, states), (hb.images.clone(), hb.targets.clone(), hb.states.clone()));
        assert!(parts.iter().all(|p| p.state_dim == 7 && p.states.len() == 7 * p.len));
        assert_eq!(hb.split(8).len(), 5);
        assert_eq!(hb.split(1), vec![hb.clone()]);
    }
}
