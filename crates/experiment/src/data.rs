//! Step 1: data. Simulated scenes (or imported logs) are written as actorcast MCAP logs under
//! `data/`, split 3:1:1 into train / validation / test *by scene* ([`crate::split_by_scene`]).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use actorcast_logs::Outcome;
use actorcast_scene::{Sample, SampleConfig, Scene, extract_samples_with_stats, write_atomic};
use anyhow::{Context, bail};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::progress::progress_bar;
use crate::split::{SceneSplit, split_by_scene};

/// Where the scenes come from (on the command line: `womd`, `av2`, `mcap`): the one format type of
/// `actorcast-logs` ([`actorcast_logs::Format`]).
pub use actorcast_logs::Format as DataFormat;

/// The split, as written to `data/split.json`.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Split {
    /// Log files (relative to the run folder) of the training scenes.
    pub train: Vec<String>,
    /// … of the validation scenes.
    pub val: Vec<String>,
    /// … of the test scenes.
    pub test: Vec<String>,
}

/// Generates the simulated scenes of `sim` and writes them as logs; returns the split.
pub fn simulate(run_dir: &Path, sim: &actorcast_sim::SimConfig, seed: u64) -> anyhow::Result<Split> {
    split(simulate_logs(run_dir, sim, seed, "data")?, seed)
}

/// Generates the simulated scenes of `sim` as logs `<folder>/scene-NNNN.mcap` (relative to the run
/// folder); returns their names.
pub fn simulate_logs(run_dir: &Path, sim: &actorcast_sim::SimConfig, seed: u64, folder: &str) -> anyhow::Result<Vec<String>> {
    let world = actorcast_sim::World::new(sim.clone(), seed).context("configuring the simulated world")?;
    let data_dir = run_dir.join(folder);
    std::fs::create_dir_all(&data_dir).with_context(|| format!("creating {}", data_dir.display()))?;
    let pb = progress_bar(sim.scenes as u64, "simulate");
    let names: Vec<String> = (0..sim.scenes)
        .into_par_iter()
        .map(|i| -> anyhow::Result<String> {
            let sc = world.scene(i).with_context(|| format!("simulating scene {i}"))?;
            let name = format!("{folder}/scene-{i:04}.mcap");
            write_log(&run_dir.join(&name), &sc.scene, &[])?;
            pb.inc(1);
            Ok(name)
        })
        .collect::<anyhow::Result<_>>()?;
    pb.finish_and_clear();
    Ok(names)
}

/// Imports real logs from `inputs` (files or folders, formats mixed; `format` forces one format) and
/// writes each scenario as an actorcast log under `data/` as soon as it is decoded. A WOMD shard is
/// streamed record by record (as many records in flight as rayon has threads), so memory stays
/// bounded by the threads, not by the number of scenarios. Bad scenarios are reported on stderr and in
/// `data/import.json` and skipped; the good ones are kept. Returns the split: 3:1:1 by scene, or with
/// `test_inputs` (the cross-set protocol) every scene of `inputs` in training and validation (3:1,
/// [`crate::split_train_val`]) and every scene of `test_inputs` in the test split. A test scenario
/// with the id of a training one is kept in training only (reported as a duplicate).
pub fn import(run_dir: &Path, inputs: &[PathBuf], test_inputs: &[PathBuf], format: Option<DataFormat>, seed: u64) -> anyhow::Result<Split> {
    let sets: Vec<&[PathBuf]> = if test_inputs.is_empty() { vec![inputs] } else { vec![inputs, test_inputs] };
    let mut names = import_sets(run_dir, &sets, format)?;
    if test_inputs.is_empty() {
        return split(names.remove(0), seed);
    }
    let test = names.pop().unwrap_or_default();
    let fit = names.pop().unwrap_or_default();
    if fit.is_empty() || test.is_empty() {
        bail!("the cross-set split needs scenes on both sides: {} from --data, {} from --test-data", fit.len(), test.len());
    }
    let (train, val) = crate::split::split_train_val(fit, seed, |n| scene_id(n))?;
    Ok(Split { train, val, test })
}

/// Imports real logs (as [`import`] does) and returns every log written, sorted: the data of
/// `cargo xtask evaluate`, which splits nothing.
pub fn import_logs(run_dir: &Path, inputs: &[PathBuf], format: Option<DataFormat>) -> anyhow::Result<Vec<String>> {
    Ok(import_sets(run_dir, &[inputs], format)?.remove(0))
}

/// Imports each set of inputs in turn into `run_dir/data/` (one id is imported once across all sets)
/// and writes `data/import.json`; returns each set's logs, sorted.
fn import_sets(run_dir: &Path, sets: &[&[PathBuf]], format: Option<DataFormat>) -> anyhow::Result<Vec<Vec<String>>> {
    let data_dir = run_dir.join("data");
    let importer = actorcast_logs::Importer::new(&data_dir)?;
    let mut summary = ImportSummary::default();
    let mut per_set = Vec::with_capacity(sets.len());
    let mut n_sources = 0;
    for inputs in sets {
        let sources = actorcast_logs::list_sources(inputs, format).context("--data")?;
        n_sources += sources.len();
        let pb = progress_bar(sources.len() as u64, "import");
        let mut names = Vec::new();
        for source in &sources {
            pb.set_message(source.path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default());
            let outcomes = importer.import(source)?;
            let mut src = SourceSummary { path: source.path.display().to_string(), format: source.format, scenes: 0, errors: Vec::new() };
            for o in outcomes {
                match o {
                    Outcome::Written(name) => {
                        src.scenes += 1;
                        names.push(format!("data/{name}"));
                    }
                    Outcome::Duplicate(msg) => summary.duplicates.push(msg),
                    Outcome::Bad(msg) => src.errors.push(msg),
                }
            }
            src.errors.sort();
            for e in &src.errors {
                pb.suspend(|| eprintln!("warning: skipped a bad scenario: {e}"));
            }
            summary.sources.push(src);
            pb.inc(1);
        }
        pb.finish_and_clear();
        names.sort();
        summary.names.extend(names.iter().cloned());
        per_set.push(names);
    }
    summary.names.sort();
    summary.duplicates.sort();
    for d in &summary.duplicates {
        eprintln!("warning: {d}");
    }
    let bad: usize = summary.sources.iter().map(|s| s.errors.len()).sum();
    eprintln!("[import] {} scenes from {n_sources} sources ({bad} bad scenarios skipped)", summary.names.len());
    write_atomic(&data_dir.join("import.json"), &serde_json::to_vec_pretty(&summary)?)?;
    if summary.names.is_empty() {
        bail!("no scenario could be imported from {n_sources} source(s); see the warnings above");
    }
    Ok(per_set)
}

/// What the import step read, written to `data/import.json`.
#[derive(Debug, Default, Serialize, Deserialize)]
pub struct ImportSummary {
    /// Every input file or scenario folder, with what came of it.
    pub sources: Vec<SourceSummary>,
    /// Logs written (relative to the run folder), sorted.
    pub names: Vec<String>,
    /// Scenarios skipped because an earlier one had the same id.
    pub duplicates: Vec<String>,
}

/// One input of the import step.
#[derive(Debug, Serialize, Deserialize)]
pub struct SourceSummary {
    /// The file or folder.
    pub path: String,
    /// Its format.
    pub format: DataFormat,
    /// Scenarios imported from it.
    pub scenes: usize,
    /// Why its bad scenarios were skipped.
    pub errors: Vec<String>,
}

/// Writes `scene` (with `predictions`) as an actorcast log (`logs::write_scene` writes beside the
/// target and renames it into place, so a kill never leaves half a log).
pub fn write_log(path: &Path, scene: &Scene, predictions: &[actorcast_logs::PredictionSet]) -> anyhow::Result<()> {
    actorcast_logs::write_scene(path, scene, predictions).with_context(|| format!("writing {}", path.display()))
}

/// The scene id of a log under `data/`: its file stem (`data/<scenario id>.mcap`), which the split
/// hashes ([`crate::scene_draw`]).
fn scene_id(name: &str) -> &str {
    Path::new(name).file_stem().and_then(|s| s.to_str()).unwrap_or(name)
}

/// Splits scene files 3:1:1 by scene ([`split_by_scene`] of their ids).
fn split(names: Vec<String>, seed: u64) -> anyhow::Result<Split> {
    let SceneSplit { train, val, mut test } = split_by_scene(names, seed, |n| scene_id(n))?;
    // The test logs in name order, as `cargo xtask evaluate` reads any data: the same scenes give the
    // same samples in the same order, so the same bootstrap intervals.
    test.sort();
    Ok(Split { train, val, test })
}

/// Writes the split.
pub fn save_split(run_dir: &Path, split: &Split) -> anyhow::Result<()> {
    Ok(write_atomic(&run_dir.join("data/split.json"), &serde_json::to_vec_pretty(split)?)?)
}

/// Reads the split.
pub fn load_split(run_dir: &Path) -> anyhow::Result<Split> {
    let p = run_dir.join("data/split.json");
    let bytes = std::fs::read(&p).with_context(|| format!("reading {}", p.display()))?;
    serde_json::from_slice(&bytes).with_context(|| format!("parsing {}", p.display()))
}

/// Whether every log of the split is present.
pub fn split_ok(run_dir: &Path) -> bool {
    load_split(run_dir).is_ok_and(|s| s.train.iter().chain(&s.val).chain(&s.test).all(|f| run_dir.join(f).is_file()))
}

/// Logs of a run folder as a [`SceneStore`](actorcast_zoo::SceneStore): each scene read from its
/// file when a [`StreamedDataset`](actorcast_zoo::StreamedDataset) needs it.
#[derive(Debug, Clone)]
pub struct LogStore {
    run_dir: PathBuf,
    files: Vec<String>,
}

impl LogStore {
    /// The logs `files`, relative to `run_dir`.
    pub fn new(run_dir: &Path, files: &[String]) -> Self {
        Self { run_dir: run_dir.to_path_buf(), files: files.to_vec() }
    }
}

impl actorcast_zoo::SceneStore for LogStore {
    fn len(&self) -> usize {
        self.files.len()
    }

    fn name(&self, index: usize) -> String {
        self.run_dir.join(&self.files[index]).display().to_string()
    }

    fn load(&self, index: usize) -> Result<Scene, String> {
        let p = self.run_dir.join(&self.files[index]);
        actorcast_logs::read_scene(&p).map_err(|e| format!("reading {}: {e}", p.display()))
    }
}

/// The built-in simulated world as a [`SceneStore`](actorcast_zoo::SceneStore): scene
/// `indices[i]` is generated whenever a [`StreamedDataset`](actorcast_zoo::StreamedDataset) needs
/// it (each from its own seeded stream, so the same scene every time), never written and never
/// held, so a training run streams any number of simulated scenes in bounded memory.
#[derive(Debug, Clone)]
pub struct SimStore {
    world: actorcast_sim::World,
    indices: Vec<usize>,
}

impl SimStore {
    /// Scenes `indices` of `world`, in that order.
    pub fn new(world: actorcast_sim::World, indices: Vec<usize>) -> Self {
        Self { world, indices }
    }
}

impl actorcast_zoo::SceneStore for SimStore {
    fn len(&self) -> usize {
        self.indices.len()
    }

    fn name(&self, index: usize) -> String {
        self.world.scene_id(self.indices[index])
    }

    fn load(&self, index: usize) -> Result<Scene, String> {
        let i = self.indices[index];
        self.world.scene(i).map(|s| s.scene).map_err(|e| format!("simulating scene {i}: {e}"))
    }
}

/// What a [`Part`] keeps of each of its scenes, in memory or not.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneInfo {
    /// [`Scene::id`].
    pub id: String,
    /// Where it came from ([`actorcast_scene::SceneMeta::source`]: `sim`, `womd`, …).
    pub source: String,
    /// Its length, seconds.
    pub seconds: f64,
    /// Its samples under the part's [`SampleConfig`].
    pub samples: usize,
    /// Its samples removed as static.
    pub static_removed: usize,
}

/// The scenes of one split part with their samples: held in memory (the parts of a run of at most
/// [`Preset::resident_scenes`](crate::Preset::resident_scenes) scenes), or read from their logs
/// whenever a step goes through them, a few scenes at a time, so that a part's memory does not grow
/// with its scenes ([`Part::for_each_scene`]; training streams them through a
/// [`StreamedDataset`](actorcast_zoo::StreamedDataset), [`Part::batch_source`]). Either way a step
/// sees the same scenes and samples in the same order.
pub struct Part {
    run_dir: PathBuf,
    files: Vec<String>,
    cfg: SampleConfig,
    info: Vec<SceneInfo>,
    /// Each scene with its samples, when the part is held in memory.
    resident: Option<Vec<SceneSamples>>,
}

/// A scene with its samples.
type SceneSamples = (Arc<Scene>, Vec<Sample>);

/// Scenes read and cut at once by a part that streams from its logs: a few per worker.
fn stream_chunk() -> usize {
    2 * rayon::current_num_threads().max(1)
}

impl Part {
    /// Reads the logs `files` (relative to `run_dir`, in that order) and cuts their samples with
    /// `cfg`, in parallel; keeps the scenes and samples in memory when `in_memory`, else only each
    /// scene's [`SceneInfo`]. A log that cannot be read is an error naming it.
    pub fn load(run_dir: &Path, files: &[String], cfg: &SampleConfig, in_memory: bool) -> anyhow::Result<Part> {
        let pb = progress_bar(files.len() as u64, "samples");
        let read: Vec<(SceneInfo, Option<SceneSamples>)> = files
            .par_iter()
            .map(|f| {
                let (scene, samples, removed) = read_cut(run_dir, f, cfg)?;
                let info = info_of(&scene, samples.len(), removed);
                pb.inc(1);
                Ok((info, in_memory.then(|| (Arc::new(scene), samples))))
            })
            .collect::<anyhow::Result<_>>()?;
        pb.finish_and_clear();
        let (info, resident): (Vec<SceneInfo>, Vec<_>) = read.into_iter().unzip();
        let resident = in_memory.then(|| resident.into_iter().flatten().collect());
        Ok(Part { run_dir: run_dir.to_path_buf(), files: files.to_vec(), cfg: cfg.clone(), info, resident })
    }

    /// A part in memory of `scenes` (already read) cut with `cfg`.
    pub fn from_scenes(scenes: Vec<Arc<Scene>>, cfg: &SampleConfig) -> anyhow::Result<Part> {
        let mut resident = Vec::with_capacity(scenes.len());
        let mut info = Vec::with_capacity(scenes.len());
        for s in scenes {
            let (v, st) = extract_samples_with_stats(&s, cfg).with_context(|| format!("cutting samples of scene {}", s.id))?;
            info.push(info_of(&s, v.len(), st.static_removed));
            resident.push((s, v));
        }
        let files = resident.iter().map(|(s, _)| s.id.clone()).collect();
        Ok(Part { run_dir: PathBuf::new(), files, cfg: cfg.clone(), info, resident: Some(resident) })
    }

    /// A part without scenes.
    pub fn empty() -> Part {
        Part { run_dir: PathBuf::new(), files: Vec::new(), cfg: SampleConfig::default(), info: Vec::new(), resident: Some(Vec::new()) }
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.info.iter().map(|i| i.samples).sum()
    }

    /// Samples removed as static.
    pub fn static_removed(&self) -> usize {
        self.info.iter().map(|i| i.static_removed).sum()
    }

    /// Whether it has no sample.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Number of scenes (with or without samples).
    pub fn scene_count(&self) -> usize {
        self.info.len()
    }

    /// Each scene's facts, in order.
    pub fn info(&self) -> &[SceneInfo] {
        &self.info
    }

    /// Whether the scenes are held in memory.
    pub fn is_resident(&self) -> bool {
        self.resident.is_some()
    }

    /// The part with only the scenes `keep(info)` is true of (in memory or not, as it was).
    pub fn retain(mut self, keep: impl FnMut(&SceneInfo) -> bool) -> Part {
        let flags: Vec<bool> = self.info.iter().map(keep).collect();
        fn keep_flagged<T>(v: &mut Vec<T>, flags: &[bool]) {
            let mut it = flags.iter();
            v.retain(|_| *it.next().unwrap_or(&false));
        }
        keep_flagged(&mut self.info, &flags);
        keep_flagged(&mut self.files, &flags);
        if let Some(r) = &mut self.resident {
            keep_flagged(r, &flags);
        }
        self
    }

    /// Calls `f(scene index, scene, its samples)` for every scene in order (scenes without samples
    /// included). A part that streams reads and cuts [`stream_chunk`] scenes at a time in
    /// parallel, then hands them to `f` one by one.
    pub fn for_each_scene(&self, mut f: impl FnMut(usize, &Scene, &[Sample]) -> anyhow::Result<()>) -> anyhow::Result<()> {
        if let Some(r) = &self.resident {
            return r.iter().enumerate().try_for_each(|(i, (s, v))| f(i, s, v));
        }
        let per = stream_chunk();
        for (c, chunk) in self.files.chunks(per).enumerate() {
            let read: Vec<(Scene, Vec<Sample>, usize)> =
                chunk.par_iter().map(|name| read_cut(&self.run_dir, name, &self.cfg)).collect::<anyhow::Result<_>>()?;
            for (k, (scene, samples, _)) in read.iter().enumerate() {
                let i = c * per + k;
                if samples.len() != self.info[i].samples || scene.id != self.info[i].id {
                    bail!(
                        "{}: scene {} with {} samples now, scene {} with {} when the part was loaded (a log changed during the run)",
                        self.run_dir.join(&self.files[i]).display(),
                        scene.id,
                        samples.len(),
                        self.info[i].id,
                        self.info[i].samples
                    );
                }
                f(i, scene, samples)?;
            }
        }
        Ok(())
    }

    /// Scene `i` with its samples (read from its log when the part streams).
    pub fn scene(&self, i: usize) -> anyhow::Result<(Arc<Scene>, Vec<Sample>)> {
        if let Some(r) = &self.resident {
            return r.get(i).cloned().with_context(|| format!("scene index {i} of a part of {} scenes", r.len()));
        }
        let name = self.files.get(i).with_context(|| format!("scene index {i} of a part of {} scenes", self.files.len()))?;
        let (scene, samples, _) = read_cut(&self.run_dir, name, &self.cfg)?;
        Ok((Arc::new(scene), samples))
    }

    /// The part as training or validation data of `model`: a [`Dataset`](actorcast_zoo::Dataset)
    /// in memory, or a [`StreamedDataset`] over its logs with `stream`'s window.
    pub fn batch_source(
        &self,
        name: &str,
        model: &actorcast_zoo::ModelConfig,
        stream: actorcast_zoo::StreamConfig,
    ) -> anyhow::Result<Box<dyn actorcast_zoo::BatchSource>> {
        Ok(match &self.resident {
            Some(r) => {
                let scenes = r.iter().map(|(s, _)| Arc::clone(s)).collect();
                let samples = r.iter().enumerate().flat_map(|(i, (_, v))| v.iter().map(move |s| (i, s.clone()))).collect();
                Box::new(actorcast_zoo::Dataset::new(name, scenes, samples, model)?)
            }
            None => {
                // The part counted its scenes when it was loaded: the stream reads none to count.
                let store = Arc::new(LogStore::new(&self.run_dir, &self.files));
                let counts = self.info.iter().map(|i| (i.samples, i.id.clone())).collect();
                Box::new(actorcast_zoo::StreamedDataset::from_counts(name, store, &self.cfg, model, stream, counts)?)
            }
        })
    }

    /// The linear model of `cfg` fitted on every sample of the part, in order
    /// ([`actorcast_baselines::LinearAccumulator`]: O(H · D) numbers, not the samples).
    pub fn fit_linear(&self, cfg: &actorcast_baselines::LinearConfig) -> anyhow::Result<actorcast_baselines::LinearBaseline> {
        let mut acc = actorcast_baselines::LinearAccumulator::with_history(self.cfg.horizon, cfg.history_steps);
        self.for_each_scene(|_, scene, samples| {
            for s in samples {
                acc.add(s).with_context(|| format!("fitting the linear model on scene {}", scene.id))?;
            }
            Ok(())
        })?;
        if acc.is_empty() {
            bail!("fitting the linear model: no training samples");
        }
        Ok(acc.finish(cfg)?)
    }
}

/// Reads the log `name` (relative to `run_dir`) and cuts its samples; returns them and the number
/// removed as static.
fn read_cut(run_dir: &Path, name: &str, cfg: &SampleConfig) -> anyhow::Result<(Scene, Vec<Sample>, usize)> {
    let p = run_dir.join(name);
    let scene = actorcast_logs::read_scene(&p).with_context(|| format!("reading {}", p.display()))?;
    let (v, st) =
        extract_samples_with_stats(&scene, cfg).with_context(|| format!("cutting samples of scene {} ({})", scene.id, p.display()))?;
    Ok((scene, v, st.static_removed))
}

fn info_of(scene: &Scene, samples: usize, static_removed: usize) -> SceneInfo {
    SceneInfo {
        id: scene.id.clone(),
        source: scene.meta.source.clone(),
        seconds: scene.grid.len as f64 * scene.grid.dt,
        samples,
        static_removed,
    }
}

/// Reads logs (relative to `run_dir`), in the order given.
pub fn load_scenes(run_dir: &Path, files: &[String]) -> anyhow::Result<Vec<Arc<Scene>>> {
    files
        .par_iter()
        .map(|f| {
            let p = run_dir.join(f);
            actorcast_logs::read_scene(&p).map(Arc::new).with_context(|| format!("reading {}", p.display()))
        })
        .collect()
}
