//! The workloads of `cargo xtask bench`. Each returns one value per repeat; `--quick` shrinks every
//! workload (and drops the smoke pipeline) so the whole suite takes seconds.

use std::hint::black_box;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;
use std::time::Instant;

use actorcast_raster::{CpuRasterizer, PreparedMap, RasterBatch, RasterConfig, RasterTarget};
use actorcast_scene::{ActorClass, SampleConfig, Scene, extract_samples};
use actorcast_sim::{SimConfig, World};
use actorcast_zoo::{
    BatchSource, Dataset, DeviceKind, DropoutMode, ModelConfig, SigmaKind, StreamConfig, StreamedDataset, TrainConfig, TrainedModel,
    ZooError,
};
use anyhow::{Context, bail};

use super::record::{Better, Threads};
use actorcast_experiment::{LogStore, Preset, PresetName};

/// The real WOMD scene of the raster figures (`shared/data/womd`, scenario `637f20cafde22ff8`).
pub const WOMD_SCENE: &str = "motion_data_one_scenario.tfrecord";
/// The second WOMD sample, also read by the import figure.
pub const WOMD_SECOND: &str = "womd_scenario_input.tfrecord";

/// `shared/data/womd` beside the workspace.
pub fn womd_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join("..").join("shared").join("data").join("womd")
}

/// Sizes of one suite run.
#[derive(Debug, Clone, Copy)]
pub struct Size {
    /// `--quick`.
    pub quick: bool,
    /// Repeats per figure.
    pub repeats: usize,
    /// Minimum seconds of one repeat of a timed loop.
    pub min_s: f64,
}

/// What a workload measured: its repeats, and how to read them.
pub struct Measured {
    /// Figure key.
    pub key: &'static str,
    /// Label for the table.
    pub label: String,
    /// Unit.
    pub unit: &'static str,
    /// Direction.
    pub better: Better,
    /// Cores used.
    pub threads: Threads,
    /// One value per repeat.
    pub samples: Vec<f64>,
}

/// Runs `work` (returning units of work done) until `min_s` have passed; units per second.
fn rate(min_s: f64, mut work: impl FnMut() -> anyhow::Result<f64>) -> anyhow::Result<f64> {
    let t = Instant::now();
    let mut units = 0.0;
    loop {
        units += work()?;
        let dt = t.elapsed().as_secs_f64();
        if dt >= min_s {
            return Ok(units / dt);
        }
    }
}

/// Mean milliseconds per call of `work` over at least `min_s`.
fn latency_ms(min_s: f64, mut work: impl FnMut() -> anyhow::Result<()>) -> anyhow::Result<f64> {
    let t = Instant::now();
    let mut calls = 0u32;
    loop {
        work()?;
        calls += 1;
        let dt = t.elapsed().as_secs_f64();
        if dt >= min_s {
            return Ok(1e3 * dt / f64::from(calls));
        }
    }
}

fn repeat(n: usize, mut f: impl FnMut() -> anyhow::Result<f64>) -> anyhow::Result<Vec<f64>> {
    f()?; // warm-up: caches, allocator, lazily built tables
    (0..n).map(|_| f()).collect()
}

/// The WOMD scene and every valid vehicle at its current step (as `benches/benches/raster.rs`).
fn womd_targets() -> anyhow::Result<(Scene, Vec<RasterTarget>)> {
    let path = womd_dir().join(WOMD_SCENE);
    let scene = actorcast_logs::womd::read_tfrecord(&path)
        .with_context(|| format!("reading {}", path.display()))?
        .into_iter()
        .next()
        .with_context(|| format!("{} holds no scenario", path.display()))?;
    let step = scene.meta.current_step.unwrap_or(10);
    let targets = RasterTarget::tracked_at(&scene, step, &[ActorClass::Vehicle]);
    Ok((scene, targets))
}

/// CPU rasters of the WOMD scene at the paper's configuration (300 px, 0.1 m/px, K = 5): one thread
/// (`render_one` per vehicle on this thread) and all cores (`render` of four frames' targets).
pub fn raster(size: Size) -> anyhow::Result<Vec<Measured>> {
    let (scene, targets) = womd_targets()?;
    let cfg = if size.quick { RasterConfig::with_size_same_view(64) } else { RasterConfig::default() };
    let map = PreparedMap::new(&scene.map, &cfg);
    let cpu = CpuRasterizer::new(cfg.clone())?;
    let mut one = vec![0u8; 3 * cfg.size * cfg.size];
    let single = repeat(size.repeats, || {
        rate(size.min_s, || {
            for t in &targets {
                cpu.render_one(&scene, &map, *t, &mut one)?;
            }
            black_box(&one);
            Ok(targets.len() as f64)
        })
    })?;
    let many: Vec<RasterTarget> = (0..4).flat_map(|_| targets.iter().copied()).collect();
    let mut out = RasterBatch::new(&cfg);
    let all = repeat(size.repeats, || {
        rate(size.min_s, || {
            black_box(cpu.render(&scene, &map, &many, &mut out)?);
            Ok(many.len() as f64)
        })
    })?;
    let label = |what: &str| format!("raster WOMD {} px, {} vehicles, {what}", cfg.size, targets.len());
    Ok(vec![
        Measured {
            key: "raster_womd_1t",
            label: label("1 thread"),
            unit: "rasters/s",
            better: Better::Higher,
            threads: Threads::One,
            samples: single,
        },
        Measured {
            key: "raster_womd_all",
            label: label("all cores"),
            unit: "rasters/s",
            better: Better::Higher,
            threads: Threads::All,
            samples: all,
        },
    ])
}

/// The network of the quick preset (its Eq. 2 stage, the bulk of its training steps) and its
/// training schedule, and the model inference is timed on (its last isotropic-σ̂ stage, the Eq. 5
/// model the run is judged by); `--quick` uses the smoke preset's.
fn preset_model(size: Size) -> (ModelConfig, TrainConfig, ModelConfig) {
    let preset = Preset::new(if size.quick { PresetName::Smoke } else { PresetName::Quick }, 42);
    let first = &preset.models[0];
    let last = preset.models.iter().rev().find(|m| m.model.sigma == SigmaKind::Isotropic).unwrap_or(first);
    (first.model.clone(), first.train.clone(), last.model.clone())
}

fn describe(m: &ModelConfig, batch: usize) -> String {
    format!("{}, {} px, batch {batch}", m.display_name(), m.raster.size)
}

/// Simulated scenes of the default world, for training and inference inputs.
fn sim_scenes(n: usize, seconds: f64) -> anyhow::Result<Vec<Arc<Scene>>> {
    let world = World::new(SimConfig { scenes: n, seconds, ..SimConfig::default() }, 7)?;
    (0..n).map(|i| Ok(Arc::new(world.scene(i)?.scene))).collect()
}

/// Training samples/s of `zoo::train` (the pipeline's loop: rasters rendered by the loader, Adam
/// steps on rayon's pool) at the quick preset's model and batch; each repeat is a window of steps
/// after a warm-up, timed from the progress callback. Measured twice, on the same scenes: held in
/// memory (`zoo_train`, a [`Dataset`]) and streamed from their logs (`zoo_train_streamed`, a
/// [`StreamedDataset`] over a [`LogStore`]: each scene read, cut and prepared again every epoch).
pub fn train(size: Size, tmp: &Path) -> anyhow::Result<Vec<Measured>> {
    let (model, preset_train, _) = preset_model(size);
    let scenes = sim_scenes(2, if size.quick { 10.0 } else { 20.0 })?;
    let sample_cfg = SampleConfig { history: model.sample_history(), horizon: model.horizon, ..SampleConfig::default() };
    let logs: Vec<String> = (0..scenes.len()).map(|i| format!("logs/scene-{i}.mcap")).collect();
    std::fs::create_dir_all(tmp.join("logs")).with_context(|| format!("creating {}", tmp.join("logs").display()))?;
    for (sc, name) in scenes.iter().zip(&logs) {
        actorcast_experiment::write_log(&tmp.join(name), sc, &[])?;
    }
    let set = Dataset::from_scenes("bench", scenes, &sample_cfg, &model)?;
    let store = Arc::new(LogStore::new(tmp, &logs));
    let streamed = StreamedDataset::new("bench", store, &sample_cfg, &model, StreamConfig::default())?;
    let mut out = Vec::new();
    for (key, source, how) in
        [("zoo_train", &set as &dyn BatchSource, "in memory"), ("zoo_train_streamed", &streamed as &dyn BatchSource, "streamed from logs")]
    {
        let (samples, batch) = train_windows(size, &model, &preset_train, source, &tmp.join(key))?;
        out.push(Measured {
            key,
            label: format!("train {}, {how}", describe(&model, batch)),
            unit: "samples/s",
            better: Better::Higher,
            threads: Threads::All,
            samples,
        });
    }
    Ok(out)
}

/// Samples/s of each timing window of one training run on `source`, and the batch size.
fn train_windows(
    size: Size,
    model: &ModelConfig,
    preset_train: &TrainConfig,
    source: &dyn BatchSource,
    dir: &Path,
) -> anyhow::Result<(Vec<f64>, usize)> {
    let warmup = if size.quick { 1 } else { 3 };
    let window = if size.quick { 1 } else { 6 };
    let total = warmup + window * size.repeats as u64;
    let cfg = TrainConfig {
        iterations: total,
        checkpoint_every: total + 1,
        val_every: total + 1,
        resume: false,
        patience: None,
        init_from: None,
        ..preset_train.clone()
    };
    let batch = cfg.batch_size;
    let mut marks: Vec<Instant> = Vec::new();
    let result = actorcast_zoo::train_source(model, &cfg, source, None, dir, &mut |p| {
        if p.iteration >= warmup && (p.iteration - warmup) % window == 0 {
            marks.push(Instant::now());
        }
        if p.iteration >= total { ControlFlow::Break(()) } else { ControlFlow::Continue(()) }
    });
    match result {
        Ok(_) | Err(ZooError::Interrupted(_)) => {}
        Err(e) => return Err(e.into()),
    }
    if marks.len() != size.repeats + 1 {
        bail!("training stopped after {} of {} timing marks", marks.len(), size.repeats + 1);
    }
    Ok((marks.windows(2).map(|w| (window as usize * batch) as f64 / (w[1] - w[0]).as_secs_f64()).collect(), batch))
}

/// Forward-pass latency (no autodiff, dropout off) of the quick preset's predicting network on
/// pre-rendered inputs, batch 1 and batch 32.
pub fn infer(size: Size) -> anyhow::Result<Vec<Measured>> {
    let (_, _, model) = preset_model(size);
    let scenes = sim_scenes(1, 10.0)?;
    let sample_cfg = SampleConfig { history: model.sample_history(), horizon: model.horizon, ..SampleConfig::default() };
    let samples = extract_samples(&scenes[0], &sample_cfg)?;
    if samples.len() < 32 {
        bail!("the inference scene has only {} samples", samples.len());
    }
    let device = DeviceKind::Cpu.device()?;
    let trained = TrainedModel::from_net(model.init(&device), &device)?;
    let mut out = Vec::new();
    for (key, batch) in [("zoo_infer_b1", 1usize), ("zoo_infer_b32", 32)] {
        let hb = trained.host_batch(&scenes[0], &samples[..batch])?;
        let ms = repeat(size.repeats, || {
            latency_ms(size.min_s, || {
                black_box(trained.forward_host(&hb, DropoutMode::Off)?);
                Ok(())
            })
        })?;
        out.push(Measured {
            key,
            label: format!("inference {}", describe(&model, batch)),
            unit: "ms/batch",
            better: Better::Lower,
            threads: Threads::All,
            samples: ms,
        });
    }
    Ok(out)
}

/// Scene-seconds of the built-in world simulated per second (`World::scene`: map, traffic, noisy
/// detector, UKF) on this thread, with the default configuration (20 s scenes).
pub fn sim(size: Size) -> anyhow::Result<Measured> {
    let cfg = if size.quick { SimConfig { seconds: 5.0, ..SimConfig::default() } } else { SimConfig::default() };
    let world = World::new(cfg.clone(), 1)?;
    let mut i = 0;
    let samples = repeat(size.repeats, || {
        rate(size.min_s, || {
            i += 1;
            black_box(world.scene(i)?);
            Ok(cfg.seconds)
        })
    })?;
    Ok(Measured {
        key: "sim_scene_seconds",
        label: format!("simulate {} s scenes (traffic + detector + UKF), 1 thread", cfg.seconds),
        unit: "scene-s/s",
        better: Better::Higher,
        threads: Threads::One,
        samples,
    })
}

/// WOMD import throughput: both sample TFRecords decoded from memory (framing, protobuf, map and
/// track conversion) on this thread, MB (10⁶ bytes) of TFRecord per second.
pub fn import(size: Size) -> anyhow::Result<Measured> {
    let files = [womd_dir().join(WOMD_SCENE), womd_dir().join(WOMD_SECOND)];
    let bytes: Vec<Vec<u8>> =
        files.iter().map(|f| std::fs::read(f).with_context(|| format!("reading {}", f.display()))).collect::<Result<_, _>>()?;
    let total: usize = bytes.iter().map(Vec::len).sum();
    let samples = repeat(size.repeats, || {
        rate(size.min_s, || {
            for (f, b) in files.iter().zip(&bytes) {
                let (ok, errs) = actorcast_logs::womd::read_tfrecord_bytes_lenient(f, b);
                if ok.is_empty() || !errs.is_empty() {
                    bail!("{}: {} scenarios, {} errors", f.display(), ok.len(), errs.len());
                }
                black_box(ok);
            }
            Ok(total as f64 / 1e6)
        })
    })?;
    Ok(Measured {
        key: "womd_import",
        label: format!("WOMD import, {} files, {:.2} MB, 1 thread", files.len(), total as f64 / 1e6),
        unit: "MB/s",
        better: Better::Higher,
        threads: Threads::One,
        samples,
    })
}

/// Wall time of `cargo xtask pipeline --preset smoke` (this binary, a fresh temp folder per repeat,
/// no warm-up run).
pub fn smoke_pipeline(repeats: usize, tmp: &Path) -> anyhow::Result<Measured> {
    let exe = std::env::current_exe().context("locating this binary")?;
    let mut samples = Vec::new();
    for r in 0..repeats {
        let out = tmp.join(format!("smoke-{r}"));
        let t = Instant::now();
        let res = Command::new(&exe)
            .args(["pipeline", "--preset", "smoke", "--out"])
            .arg(&out)
            .env("ACTORCAST_NO_PROGRESS", "1")
            .output()
            .with_context(|| format!("running {}", exe.display()))?;
        let dt = t.elapsed().as_secs_f64();
        if !res.status.success() {
            bail!("`pipeline --preset smoke` failed ({}):\n{}", res.status, String::from_utf8_lossy(&res.stderr));
        }
        samples.push(dt);
        let _ = std::fs::remove_dir_all(&out);
    }
    Ok(Measured {
        key: "smoke_pipeline",
        label: "cargo xtask pipeline --preset smoke, wall time".into(),
        unit: "s",
        better: Better::Lower,
        threads: Threads::All,
        samples,
    })
}
