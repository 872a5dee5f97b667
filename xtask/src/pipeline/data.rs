//! Step 1: data. Simulated scenes (or imported logs) are written as actorcast MCAP logs under
//! `data/`, split 3:1:1 into train / validation / test *by scene* (§4: "used 3:1:1 split"), never by
//! sample, so no test actor's past is seen in training.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use actorcast_scene::{Sample, SampleConfig, Scene, extract_samples_with_stats};
use anyhow::{Context, bail};
use indicatif::{ProgressBar, ProgressStyle};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::cache::write_atomic;

/// Where the scenes come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize, Deserialize)]
pub enum DataFormat {
    /// Waymo Open Motion `Scenario` TFRecords (`*.tfrecord*`).
    Womd,
    /// Argoverse 2 motion-forecasting scenario folders (parquet + map JSON).
    Av2,
    /// actorcast MCAP logs (`*.mcap`).
    Mcap,
}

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

/// Progress bar style shared by the pipeline's bars.
pub fn bar(len: u64, what: &str) -> ProgressBar {
    let pb = if std::env::var_os("ACTORCAST_NO_PROGRESS").is_some() { ProgressBar::hidden() } else { ProgressBar::new(len) };
    if let Ok(style) = ProgressStyle::with_template("{prefix:>10} [{bar:30}] {pos}/{len} {msg} ({elapsed}, eta {eta})") {
        pb.set_style(style.progress_chars("=> "));
    }
    pb.set_prefix(what.to_string());
    pb
}

/// Generates the simulated scenes of `sim` and writes them as logs; returns the split.
pub fn simulate(run_dir: &Path, sim: &actorcast_sim::SimConfig, seed: u64) -> anyhow::Result<Split> {
    let world = actorcast_sim::World::new(sim.clone(), seed).context("configuring the simulated world")?;
    let data_dir = run_dir.join("data");
    std::fs::create_dir_all(&data_dir).with_context(|| format!("creating {}", data_dir.display()))?;
    let pb = bar(sim.scenes as u64, "simulate");
    let names: Vec<String> = (0..sim.scenes)
        .into_par_iter()
        .map(|i| -> anyhow::Result<String> {
            let sc = world.scene(i).with_context(|| format!("simulating scene {i}"))?;
            let name = format!("data/scene-{i:04}.mcap");
            write_log(&run_dir.join(&name), &sc.scene, &[])?;
            pb.inc(1);
            Ok(name)
        })
        .collect::<anyhow::Result<_>>()?;
    pb.finish_and_clear();
    split(names, seed)
}

/// Imports real logs from `input` (a file or a folder) and writes them as actorcast logs.
pub fn import(run_dir: &Path, input: &Path, format: DataFormat, seed: u64) -> anyhow::Result<Split> {
    let mut scenes: Vec<Scene> = Vec::new();
    let files = list_inputs(input, format)?;
    if files.is_empty() {
        bail!("{}: no {format:?} inputs found", input.display());
    }
    for f in &files {
        match format {
            DataFormat::Womd => {
                let (good, bad) = actorcast_logs::womd::read_tfrecord_lenient(f);
                for e in bad {
                    eprintln!("warning: skipped a bad scenario: {e}");
                }
                scenes.extend(good);
            }
            DataFormat::Av2 => scenes.push(actorcast_logs::av2::read_scenario(f)?),
            DataFormat::Mcap => scenes.push(actorcast_logs::read_scene(f)?),
        }
    }
    let mut names = Vec::with_capacity(scenes.len());
    for (i, s) in scenes.iter().enumerate() {
        let name = format!("data/scene-{i:04}.mcap");
        write_log(&run_dir.join(&name), s, &[])?;
        names.push(name);
    }
    split(names, seed)
}

fn list_inputs(input: &Path, format: DataFormat) -> anyhow::Result<Vec<PathBuf>> {
    let meta = std::fs::metadata(input).with_context(|| format!("reading {}", input.display()))?;
    if meta.is_file() {
        return Ok(vec![input.to_path_buf()]);
    }
    let mut out = Vec::new();
    for entry in std::fs::read_dir(input).with_context(|| format!("listing {}", input.display()))? {
        let p = entry.with_context(|| format!("listing {}", input.display()))?.path();
        let name = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let keep = match format {
            DataFormat::Womd => p.is_file() && name.contains(".tfrecord"),
            DataFormat::Av2 => p.is_dir(),
            DataFormat::Mcap => p.is_file() && name.ends_with(".mcap"),
        };
        if keep {
            out.push(p);
        }
    }
    out.sort();
    Ok(out)
}

/// Writes `scene` (with `predictions`) as an actorcast log: beside the target, then renamed, so a
/// kill never leaves half a log.
pub fn write_log(path: &Path, scene: &Scene, predictions: &[actorcast_logs::PredictionSet]) -> anyhow::Result<()> {
    let tmp = path.with_extension("mcap.partial");
    actorcast_logs::write_scene(&tmp, scene, predictions).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming {} to {}", tmp.display(), path.display()))?;
    Ok(())
}

/// Shuffles scene files with the seed and cuts 3:1:1.
fn split(mut names: Vec<String>, seed: u64) -> anyhow::Result<Split> {
    if names.len() < 5 {
        bail!("{} scenes: a 3:1:1 split by scene needs at least 5", names.len());
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x5117);
    names.shuffle(&mut rng);
    let n = names.len();
    let n_val = (n / 5).max(1);
    let n_test = (n / 5).max(1);
    let n_train = n - n_val - n_test;
    let test = names.split_off(n_train + n_val);
    let val = names.split_off(n_train);
    Ok(Split { train: names, val, test })
}

/// Writes the split.
pub fn save_split(run_dir: &Path, split: &Split) -> anyhow::Result<()> {
    write_atomic(&run_dir.join("data/split.json"), &serde_json::to_vec_pretty(split)?)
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

/// Scenes of one split part with their samples.
pub struct Part {
    /// The scenes.
    pub scenes: Vec<Arc<Scene>>,
    /// `(scene index, sample)` pairs, in scene order then sample order.
    pub samples: Vec<(usize, Sample)>,
    /// Samples removed as static.
    pub static_removed: usize,
}

/// Reads the logs of one part and cuts its samples.
pub fn load_part(run_dir: &Path, files: &[String], cfg: &SampleConfig) -> anyhow::Result<Part> {
    let scenes: Vec<Arc<Scene>> = files
        .par_iter()
        .map(|f| {
            let p = run_dir.join(f);
            actorcast_logs::read_scene(&p).map(Arc::new).with_context(|| format!("reading {}", p.display()))
        })
        .collect::<anyhow::Result<_>>()?;
    let mut samples = Vec::new();
    let mut static_removed = 0;
    for (i, s) in scenes.iter().enumerate() {
        let (v, st) = extract_samples_with_stats(s, cfg).with_context(|| format!("cutting samples of scene {}", s.id))?;
        static_removed += st.static_removed;
        samples.extend(v.into_iter().map(|x| (i, x)));
    }
    Ok(Part { scenes, samples, static_removed })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn split_is_by_scene_3_1_1_and_deterministic() {
        let names: Vec<String> = (0..10).map(|i| format!("s{i}")).collect();
        let a = split(names.clone(), 7).unwrap();
        let b = split(names.clone(), 7).unwrap();
        assert_eq!((a.train.len(), a.val.len(), a.test.len()), (6, 2, 2));
        assert_eq!(a.train, b.train);
        let mut all: Vec<String> = a.train.iter().chain(&a.val).chain(&a.test).cloned().collect();
        all.sort();
        let mut want = names;
        want.sort();
        assert_eq!(all, want);
        assert!(split(vec!["a".into(); 4], 1).is_err());
    }
}
