//! A [`BatchSource`] over scenes read one at a time from a [`SceneStore`] (logs on disk, the
//! simulator), so a training set is bounded in memory by a window of open scenes, not by its size.
//!
//! The paper trained on 7.8 M samples (§4); one WOMD scene held in memory costs ~1.6 MB, its
//! samples ~1.7 MB and its prepared map up to 3.3 MB at 300 px, so a whole dataset cannot be held.
//! [`StreamedDataset`] counts each scene's samples once (one scene at a time), then each epoch reads
//! the scenes in a seeded order through a window of at most [`StreamConfig::open_scenes`] scenes:
//! every sample of the epoch is drawn uniformly from the samples left in the open scenes, and a
//! scene whose samples are all drawn makes room for the next. Batches are rendered exactly as a
//! [`Dataset`](super::data::Dataset)'s are; a scene is opened (read, cut, map prepared) when a batch
//! first needs it and dropped when the batches planned for it ([`BatchSource::plan`]) are filled.
//!
//! With [`StreamConfig::samples_per_scene`] an epoch takes a seeded subset of each scene's samples
//! (another each epoch), so a short run still sees every scene.
//!
//! The order is a function of (seed, epoch) and the counts alone, so a resumed run skips to the
//! exact batch of its checkpoint mid-epoch and trains as an uninterrupted one. The order itself is
//! 8 bytes a sample drawn (62 MB for the paper's 7.8 M samples; with a cap, of the cap times the
//! scenes); scenes, samples and rasters are bounded by the window and the loader's queue.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};

use actorcast_raster::{CpuRasterizer, PreparedMap};
use actorcast_scene::{Sample, SampleConfig, Scene, extract_samples};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::data::{BatchSource, check_sample, cut_batches};
use crate::batch::{HostBatch, render_batch_turned};
use crate::error::ZooError;
use crate::models::config::ModelConfig;

/// Scenes a [`StreamedDataset`] reads by index, as often as it needs them. `load(i)` must return
/// the same scene every time (a log file, a seeded simulation).
pub trait SceneStore: Send + Sync {
    /// Number of scenes.
    fn len(&self) -> usize;
    /// Whether there are none.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// A name for scene `index` in messages (its file, its id).
    fn name(&self, index: usize) -> String;
    /// Reads scene `index`; the error names the file or record at fault.
    fn load(&self, index: usize) -> Result<Scene, String>;
}

/// Settings of a [`StreamedDataset`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct StreamConfig {
    /// Scenes open at once while an epoch is drawn (≥ 1): the shuffle window, and with the loader's
    /// queue the bound on scenes in memory. Default 64.
    pub open_scenes: usize,
    /// At most this many samples of each scene an epoch (a seeded subset, another each epoch);
    /// `None`: all of them. A scene leaves the window only when its samples of the epoch are drawn,
    /// so a run of N samples sees about N / m + `open_scenes` scenes of m samples each: a short run
    /// on many long scenes needs the cap to see them all ([`StreamConfig::covering`]).
    pub samples_per_scene: Option<usize>,
}

impl Default for StreamConfig {
    fn default() -> Self {
        Self { open_scenes: 64, samples_per_scene: None }
    }
}

impl StreamConfig {
    /// Checks the settings: at least one open scene.
    fn check(&self) -> Result<(), ZooError> {
        if self.open_scenes == 0 {
            return Err(ZooError::config("stream config", "open_scenes", "must be at least 1"));
        }
        Ok(())
    }

    /// `open_scenes`, with the cap that lets `samples` training samples (iterations × batch) cover
    /// each of `scenes` scenes once: ⌈samples / scenes⌉ a scene an epoch (at least 1).
    pub fn covering(open_scenes: usize, samples: u64, scenes: usize) -> Self {
        let per = samples.div_ceil(scenes.max(1) as u64).max(1);
        Self { open_scenes, samples_per_scene: Some(usize::try_from(per).unwrap_or(usize::MAX)) }
    }
}

/// A scene in memory: read, cut into samples, its map prepared for the rasterizer.
struct Open {
    scene: Scene,
    prepared: PreparedMap,
    /// The scene's samples by index; only those the planned batches fill are kept (all when the
    /// fills were not planned), so a capped epoch holds a few of each open scene's samples.
    samples: Vec<Option<Sample>>,
}

type Slot = Arc<OnceLock<Result<Arc<Open>, String>>>;

/// A scene's count: `Ok(Ok((samples, id)))`, `Ok(Err(why))` for a scene to skip, `Err` for a
/// sample the model cannot read.
type Counted = Result<Result<(usize, String), String>, ZooError>;

#[derive(Default)]
struct Cache {
    /// Open scenes by position in `StreamedDataset::scenes`.
    open: HashMap<usize, Slot>,
    /// Samples of each scene that the planned batches still have to fill.
    pending: HashMap<usize, usize>,
    /// The sample indices (within their scene, sorted) the planned batches fill, per scene.
    needed: HashMap<usize, Vec<usize>>,
    /// Most scenes open at once so far.
    peak: usize,
    /// Scenes opened so far (a scene opened again in a later epoch counts again).
    opened: u64,
}

/// A training or validation set streamed from a [`SceneStore`]: see the module docs.
pub struct StreamedDataset {
    name: String,
    store: Arc<dyn SceneStore>,
    sample_cfg: SampleConfig,
    model: ModelConfig,
    rasterizer: CpuRasterizer,
    cfg: StreamConfig,
    /// Store indices of the scenes with samples, in store order.
    scenes: Vec<usize>,
    /// `starts[p]..starts[p + 1]` are the sample indices of scene `scenes[p]`.
    starts: Vec<usize>,
    /// `Scene::id` of each scene in `scenes`.
    ids: Vec<String>,
    skipped: Vec<(String, String)>,
    cache: Mutex<Cache>,
}

impl std::fmt::Debug for StreamedDataset {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StreamedDataset")
            .field("name", &self.name)
            .field("scenes", &self.scenes.len())
            .field("samples", &self.len())
            .field("skipped", &self.skipped.len())
            .field("cfg", &self.cfg)
            .finish_non_exhaustive()
    }
}

/// Whether `model` predicts the horizon of samples cut with `sample_cfg`.
fn check_horizon(name: &str, sample_cfg: &SampleConfig, model: &ModelConfig) -> Result<(), ZooError> {
    if model.horizon != sample_cfg.horizon {
        return Err(ZooError::data(
            name,
            format!("samples are cut with H = {}, the model predicts H = {}", sample_cfg.horizon, model.horizon),
        ));
    }
    Ok(())
}

/// Whether `model` can read samples cut with `sample_cfg`: the same horizon, and no more past
/// states than they hold.
fn check_model(name: &str, sample_cfg: &SampleConfig, model: &ModelConfig) -> Result<(), ZooError> {
    check_horizon(name, sample_cfg, model)?;
    if model.min_sample_history() > sample_cfg.history {
        return Err(ZooError::data(
            name,
            format!(
                "samples hold {} past states, the model's state input reads {} past positions (sample history ≥ {})",
                sample_cfg.history,
                model.state_history,
                model.min_sample_history()
            ),
        ));
    }
    Ok(())
}

impl StreamedDataset {
    /// Counts the samples of every scene of `store` under `sample_cfg` (in parallel, one scene a
    /// worker at a time) for a model configuration. A scene that cannot be read is named and
    /// skipped ([`StreamedDataset::skipped`]), as the batch import skips a bad record; a sample the
    /// model cannot read (another horizon, too short a history) is an error naming it.
    pub fn new(
        name: impl Into<String>,
        store: Arc<dyn SceneStore>,
        sample_cfg: &SampleConfig,
        model: &ModelConfig,
        cfg: StreamConfig,
    ) -> Result<Self, ZooError> {
        let name = name.into();
        cfg.check()?;
        // The history is checked sample by sample below, naming the first one the model cannot read.
        check_horizon(&name, sample_cfg, model)?;
        let rasterizer = crate::batch::cpu_rasterizer(&model.raster)?;
        let counted: Vec<Counted> = (0..store.len())
            .into_par_iter()
            .map(|i| {
                let scene = match store.load(i) {
                    Ok(s) => s,
                    Err(e) => return Ok(Err(e)),
                };
                let samples = match extract_samples(&scene, sample_cfg) {
                    Ok(s) => s,
                    Err(e) => return Ok(Err(format!("scene {}: {e}", scene.id))),
                };
                for (k, s) in samples.iter().enumerate() {
                    check_sample(&name, k, &scene, s, model)?;
                }
                Ok(Ok((samples.len(), scene.id)))
            })
            .collect();
        let counted = counted.into_iter().collect::<Result<Vec<_>, ZooError>>()?;
        Ok(Self::assemble(name, store, sample_cfg, model, rasterizer, cfg, counted))
    }

    /// A stream over `store` whose scenes' samples under `sample_cfg` are already counted
    /// (`counts[i]`: the samples and `Scene::id` of scene i, as [`StreamedDataset::new`] would count
    /// them), without reading a scene: the model's horizon and state input are checked against
    /// `sample_cfg`, as [`StreamedDataset::for_model`] checks them.
    pub fn from_counts(
        name: impl Into<String>,
        store: Arc<dyn SceneStore>,
        sample_cfg: &SampleConfig,
        model: &ModelConfig,
        cfg: StreamConfig,
        counts: Vec<(usize, String)>,
    ) -> Result<Self, ZooError> {
        let name = name.into();
        cfg.check()?;
        if counts.len() != store.len() {
            return Err(ZooError::data(&name, format!("{} counts for a store of {} scenes", counts.len(), store.len())));
        }
        check_model(&name, sample_cfg, model)?;
        let rasterizer = crate::batch::cpu_rasterizer(&model.raster)?;
        Ok(Self::assemble(name, store, sample_cfg, model, rasterizer, cfg, counts.into_iter().map(Ok).collect()))
    }

    /// The set of the scenes with samples among `counted` (per store scene: its samples and id, or
    /// why it cannot be read).
    fn assemble(
        name: String,
        store: Arc<dyn SceneStore>,
        sample_cfg: &SampleConfig,
        model: &ModelConfig,
        rasterizer: CpuRasterizer,
        cfg: StreamConfig,
        counted: Vec<Result<(usize, String), String>>,
    ) -> Self {
        let (mut scenes, mut starts, mut ids, mut skipped) = (Vec::new(), vec![0usize], Vec::new(), Vec::new());
        for (i, c) in counted.into_iter().enumerate() {
            match c {
                Ok((0, _)) => {}
                Ok((n, id)) => {
                    scenes.push(i);
                    starts.push(starts[starts.len() - 1] + n);
                    ids.push(id);
                }
                Err(e) => skipped.push((store.name(i), e)),
            }
        }
        Self {
            name,
            store,
            sample_cfg: sample_cfg.clone(),
            model: model.clone(),
            rasterizer,
            cfg,
            scenes,
            starts,
            ids,
            skipped,
            cache: Mutex::new(Cache::default()),
        }
    }

    /// The same scenes and counts for another model (its raster and state input), without counting
    /// again: the samples were cut with this set's [`SampleConfig`], so the model must predict its
    /// horizon and read no more past states than it holds.
    pub fn for_model(&self, model: &ModelConfig) -> Result<Self, ZooError> {
        check_model(&self.name, &self.sample_cfg, model)?;
        let rasterizer = crate::batch::cpu_rasterizer(&model.raster)?;
        Ok(Self {
            name: self.name.clone(),
            store: Arc::clone(&self.store),
            sample_cfg: self.sample_cfg.clone(),
            model: model.clone(),
            rasterizer,
            cfg: self.cfg,
            scenes: self.scenes.clone(),
            starts: self.starts.clone(),
            ids: self.ids.clone(),
            skipped: self.skipped.clone(),
            cache: Mutex::new(Cache::default()),
        })
    }

    /// Its settings.
    pub fn config(&self) -> StreamConfig {
        self.cfg
    }

    /// The same scenes and counts read with other settings (another window or cap), without
    /// counting again.
    pub fn with_config(mut self, cfg: StreamConfig) -> Result<Self, ZooError> {
        cfg.check()?;
        self.cfg = cfg;
        Ok(self)
    }

    /// `Scene::id` of every scene with samples, in store order.
    pub fn scene_ids(&self) -> &[String] {
        &self.ids
    }

    /// The data set's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Number of scenes with samples.
    pub fn scene_count(&self) -> usize {
        self.scenes.len()
    }

    /// Scenes that could not be read, `(name, why)`, in store order.
    pub fn skipped(&self) -> &[(String, String)] {
        &self.skipped
    }

    /// The most scenes that were in memory at once so far.
    pub fn peak_open_scenes(&self) -> usize {
        self.lock().peak
    }

    /// How many times a scene was opened so far (once per scene per epoch when the window holds).
    pub fn scenes_opened(&self) -> u64 {
        self.lock().opened
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Cache> {
        // A worker that panicked mid-fill leaves counts only; they stay usable.
        self.cache.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// The scene position and the sample within it of sample `index`.
    fn locate(&self, index: usize) -> (usize, usize) {
        let p = self.starts.partition_point(|&s| s <= index) - 1;
        (p, index - self.starts[p])
    }

    /// Reads scene position `p` again, cuts it (keeping the samples `keep`, or all) and prepares
    /// its map.
    fn open(&self, p: usize, keep: Option<&[usize]>) -> Result<Arc<Open>, String> {
        let i = self.scenes[p];
        let scene = self.store.load(i)?;
        let samples = extract_samples(&scene, &self.sample_cfg).map_err(|e| format!("scene {}: {e}", scene.id))?;
        let want = self.starts[p + 1] - self.starts[p];
        if samples.len() != want {
            return Err(format!(
                "{}: {} samples now, {want} when counted (a scene store must return the same scene every time)",
                self.store.name(i),
                samples.len()
            ));
        }
        let samples =
            samples.into_iter().enumerate().map(|(k, s)| keep.is_none_or(|ks| ks.binary_search(&k).is_ok()).then_some(s)).collect();
        let prepared = PreparedMap::new(&scene.map, &self.model.raster);
        Ok(Arc::new(Open { scene, prepared, samples }))
    }
}

impl BatchSource for StreamedDataset {
    fn len(&self) -> usize {
        self.starts[self.starts.len() - 1]
    }

    fn raster_size(&self) -> usize {
        self.rasterizer.config().size
    }

    fn horizon(&self) -> usize {
        self.model.horizon
    }

    /// The epoch's order through the window of open scenes (module docs), cut as
    /// [`epoch_batches`](super::data::epoch_batches) cuts.
    fn epoch_batches(&self, batch_size: usize, seed: u64, epoch: u64) -> Vec<Vec<usize>> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ epoch.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0x5354_5245_414D);
        let mut scene_order: Vec<usize> = (0..self.scenes.len()).collect();
        scene_order.shuffle(&mut rng);
        let mut next = scene_order.into_iter();
        let mut window: Vec<Vec<usize>> = Vec::with_capacity(self.cfg.open_scenes);
        let mut left = 0usize;
        // An epoch draws every sample, or at most the cap of each scene: reserve that, not the
        // whole set (8 bytes a sample: 309 MB for the 38.6 M samples of 60,000 simulated scenes).
        let drawn = self.cfg.samples_per_scene.map_or(self.len(), |cap| (cap.max(1) * self.scenes.len()).min(self.len()));
        let mut order = Vec::with_capacity(drawn);
        loop {
            while window.len() < self.cfg.open_scenes {
                let Some(p) = next.next() else { break };
                let mut s: Vec<usize> = (self.starts[p]..self.starts[p + 1]).collect();
                s.shuffle(&mut rng);
                if let Some(cap) = self.cfg.samples_per_scene {
                    s.truncate(cap.max(1));
                }
                left += s.len();
                window.push(s);
            }
            if left == 0 {
                break;
            }
            let mut r = rng.random_range(0..left);
            let w = window.iter().position(|s| {
                if r < s.len() {
                    true
                } else {
                    r -= s.len();
                    false
                }
            });
            let w = w.unwrap_or(window.len() - 1);
            order.extend(window[w].pop());
            left -= 1;
            if window[w].is_empty() {
                window.swap_remove(w);
            }
        }
        cut_batches(&order, batch_size)
    }

    fn plan(&self, batches: &[Vec<usize>]) {
        let mut pending: HashMap<usize, usize> = HashMap::new();
        let mut needed: HashMap<usize, Vec<usize>> = HashMap::new();
        for &i in batches.iter().flatten().filter(|&&i| i < self.len()) {
            let (p, k) = self.locate(i);
            *pending.entry(p).or_default() += 1;
            needed.entry(p).or_default().push(k);
        }
        for ks in needed.values_mut() {
            ks.sort_unstable();
            ks.dedup();
        }
        let mut c = self.lock();
        c.open.retain(|p, _| pending.contains_key(p));
        c.pending = pending;
        c.needed = needed;
    }

    fn fill(&self, indices: &[usize], out: &mut HostBatch) -> Result<(), ZooError> {
        self.fill_turned(indices, &[], out)
    }

    fn fill_turned(&self, indices: &[usize], rotations: &[f64], out: &mut HostBatch) -> Result<(), ZooError> {
        if let Some(&bad) = indices.iter().find(|&&i| i >= self.len()) {
            return Err(ZooError::data(&self.name, format!("sample index {bad} out of range ({} samples)", self.len())));
        }
        let located: Vec<(usize, usize)> = indices.iter().map(|&i| self.locate(i)).collect();
        let mut slots: Vec<(usize, Slot, Option<Vec<usize>>)> = Vec::new();
        {
            let mut c = self.lock();
            for &(p, _) in &located {
                if slots.iter().any(|(q, _, _)| *q == p) {
                    continue;
                }
                let slot = Arc::clone(c.open.entry(p).or_default());
                slots.push((p, slot, c.needed.get(&p).cloned()));
            }
            c.peak = c.peak.max(c.open.len());
        }
        let mut opened: HashMap<usize, Arc<Open>> = HashMap::new();
        let mut newly = 0;
        for (p, slot, keep) in &slots {
            let mut fresh = false;
            let r = slot.get_or_init(|| {
                fresh = true;
                self.open(*p, keep.as_deref())
            });
            newly += u64::from(fresh);
            match r {
                Ok(o) => {
                    opened.insert(*p, Arc::clone(o));
                }
                Err(e) => return Err(ZooError::data(&self.name, e.clone())),
            }
        }
        // A sample the plan did not name, of a scene opened for planned ones: that scene whole.
        let mut whole: HashMap<usize, Arc<Open>> = HashMap::new();
        for &(p, k) in &located {
            if opened[&p].samples[k].is_none() && !whole.contains_key(&p) {
                whole.insert(p, self.open(p, None).map_err(|e| ZooError::data(&self.name, e))?);
            }
        }
        let items: Vec<(&Scene, &PreparedMap, &Sample)> = located
            .iter()
            .filter_map(|(p, k)| {
                let o = if opened[p].samples[*k].is_some() { &opened[p] } else { &whole[p] };
                Some((&o.scene, &o.prepared, o.samples[*k].as_ref()?))
            })
            .collect();
        if items.len() != located.len() {
            return Err(ZooError::data(&self.name, "a sample could not be cut from its scene"));
        }
        let rendered = render_batch_turned(&self.rasterizer, &items, &self.model, rotations, out);
        let mut c = self.lock();
        c.opened += newly;
        for &(p, _) in &located {
            let done = match c.pending.get_mut(&p) {
                Some(n) => {
                    *n = n.saturating_sub(1);
                    *n == 0
                }
                // Not planned (a direct fill): nothing else will need it.
                None => true,
            };
            if done {
                c.pending.remove(&p);
                c.open.remove(&p);
            }
        }
        rendered
    }
}
