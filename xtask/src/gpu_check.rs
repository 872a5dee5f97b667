//! `cargo xtask gpu-check`: the GPU path on whatever adapter wgpu finds, in one prepared run.
//!
//! Prints the adapter and whether Vulkan (or Metal / DX12) reached a real GPU rather than a software
//! rasterizer such as llvmpipe, then measures on the device that burn and the rasterizer share
//! (`actorcast_zoo::gpu`):
//!
//! * (a) rasters/s for the first scenario of a real WOMD TFRecord (every vehicle of step 10,
//!   repeated to fill the batch): into a raster buffer, and straight into the network's input
//!   tensor; the tensor must equal the read-back rasters / 255 exactly.
//! * (b) training samples/s on `wgpu` for the quick preset's network (MobileNet-v2 ×0.5, 64 px,
//!   LSTM decoder, FC 512) and the paper's (MobileNet-v2 ×1.0, 300 px, LSTM decoder, FC 4,096,
//!   batch 64; §4 Training), steady state (after the first steps' kernel compilation).
//! * (c) the training loss on `wgpu` against the CPU from the same initial weights and batches: the
//!   first step within [`FIRST_LOSS_TOLERANCE`] relative, the 20th within [`LOSS_TOLERANCE`].
//! * (d) the forecaster's frame latency for 50 vehicles (one raster batch, one forward pass) with
//!   the paper's network on the device.
//!
//! `--size smoke` shrinks every part (32 px rasters, a ×0.25 network, 8 samples a batch, 10
//! actors) so it runs in seconds on lavapipe: CI runs it. `--size full` is the check for a GPU
//! machine (under 8 minutes on one). The default `--size auto` picks `full` on a real GPU and `smoke`
//! on a software adapter. `--out FILE` writes the figures as JSON. `--prepare DIR` writes
//! what a GPU machine without a Rust toolchain needs (this binary gzipped, the scene, `run.sh`).

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use actorcast_forecast::synthetic::{lane_frame, lane_spots};
use actorcast_forecast::{Forecaster, ForecasterConfig};
use actorcast_raster::{CpuRasterizer, PreparedMap, RasterBatch, RasterConfig, RasterTarget};
use actorcast_scene::{PredictorInput, SampleConfig, Scene, extract_samples};
use actorcast_zoo::burn::tensor::Device;
use actorcast_zoo::gpu::DeviceRaster;
use actorcast_zoo::{Backbone, Dataset, Decoder, DeviceKind, LossKind, ModelConfig, TrainConfig, TrainedModel};
use anyhow::{Context, bail, ensure};
use serde::Serialize;

use crate::predict::Latency;
use actorcast_scene::write_atomic;

/// Largest relative difference between the CPU's and the device's loss of the first step: the same
/// weights and the same batch, so only the order of floating-point reductions differs (lavapipe:
/// 9 × 10⁻⁷).
pub const FIRST_LOSS_TOLERANCE: f64 = 1e-4;

/// Largest relative difference between the CPU's and the device's loss after [`LOSS_STEPS`] seeded
/// steps. Adam's normalised updates amplify the first step's rounding differences in the parameters
/// whose gradients are near zero, so the runs drift apart slowly (lavapipe: 7.7 × 10⁻³ after 20 steps
/// of the smoke network).
pub const LOSS_TOLERANCE: f64 = 2e-2;

/// Seeded steps of part (c).
const LOSS_STEPS: u64 = 20;

/// The `paper` preset's training iterations: 200,000 Eq. 2 + 100,000 Eq. 5 (batch 64).
const PAPER_ITERATIONS: u64 = 300_000;

/// Hours `iterations` steps of batch 64 take at `rate` samples/s.
fn hours(iterations: u64, rate: f64) -> f64 {
    iterations as f64 * 64.0 / rate / 3600.0
}

/// How much work each part does.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Size {
    /// `full` on a real GPU, `smoke` on a software adapter (the default).
    Auto,
    /// Tiny rasters and a narrow network: seconds on a software adapter (what CI runs).
    Smoke,
    /// The paper's sizes: 300 px, MobileNet-v2 ×1.0, batch 64, 50 actors (a real GPU).
    Full,
}

/// Check the GPU path on the adapter wgpu finds: adapter, rasters/s, training samples/s, loss vs CPU, frame latency.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// `smoke` (seconds on lavapipe; CI), `full` (the paper's sizes; a GPU machine) or `auto`: full on
    /// a real GPU, smoke on a software adapter.
    #[arg(long, value_enum, default_value = "auto")]
    pub size: Size,
    /// WOMD TFRecord whose first scenario is rasterized and trained on
    /// (default: `../shared/data/womd/motion_data_one_scenario.tfrecord` beside the checkout).
    #[arg(long)]
    pub womd: Option<PathBuf>,
    /// Write the figures as JSON to this file.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Fail when the adapter is not a real GPU (e.g. llvmpipe).
    #[arg(long)]
    pub require_gpu: bool,
    /// Instead of checking here, write a folder to carry to a GPU machine: this binary gzipped
    /// (`actorcast-xtask.gz`), the WOMD scene (`scene.tfrecord`) and `run.sh`, which unpacks the binary
    /// and runs the check (`GPU_CHECK_SIZE`, default `auto`; JSON to `$OUT` or the folder).
    #[arg(long, value_name = "DIR")]
    pub prepare: Option<PathBuf>,
}

/// The script `--prepare` writes beside the binary.
const RUN_SH: &str = r#"#!/bin/sh
# Runs `cargo xtask gpu-check` from this folder (written by `cargo xtask gpu-check --prepare`):
# unpacks the binary, checks the GPU wgpu finds, writes gpu-check.json to $OUT (or this folder).
set -eu
here="$(cd "$(dirname "$0")" && pwd)"
out="${OUT:-$here}"
gunzip -c "$here/actorcast-xtask.gz" > "$here/actorcast-xtask"
chmod +x "$here/actorcast-xtask"
"$here/actorcast-xtask" gpu-check --size "${GPU_CHECK_SIZE:-auto}" --womd "$here/scene.tfrecord" --out "$out/gpu-check.json"
"#;

/// Writes the folder of `--prepare`.
fn prepare(dir: &Path, womd: &Path) -> anyhow::Result<()> {
    use std::io::Write;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let exe = std::env::current_exe().context("locating this binary")?;
    let bytes = std::fs::read(&exe).with_context(|| format!("reading {}", exe.display()))?;
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    gz.write_all(&bytes)?;
    let gz = gz.finish()?;
    write_atomic(&dir.join("actorcast-xtask.gz"), &gz)?;
    let scene = std::fs::read(womd).with_context(|| format!("reading {} (give another WOMD TFRecord with --womd)", womd.display()))?;
    write_atomic(&dir.join("scene.tfrecord"), &scene)?;
    write_atomic(&dir.join("run.sh"), RUN_SH.as_bytes())?;
    println!(
        "wrote {}: actorcast-xtask.gz ({:.1} MiB), scene.tfrecord, run.sh; on the GPU machine run `sh {}/run.sh`",
        dir.display(),
        gz.len() as f64 / (1 << 20) as f64,
        dir.display()
    );
    Ok(())
}

/// The adapter wgpu chose.
#[derive(Debug, Clone, Serialize)]
pub struct AdapterReport {
    /// Adapter name (e.g. "NVIDIA H100 80GB HBM3", "llvmpipe (LLVM 15.0.7, 256 bits)").
    pub name: String,
    /// Graphics API (Vulkan, Metal, Dx12, Gl).
    pub backend: String,
    /// Discrete / integrated / virtual GPU, or CPU for a software adapter.
    pub device_type: String,
    /// Driver name and version.
    pub driver: String,
    /// Whether the adapter is a real GPU (not a CPU / software adapter).
    pub real_gpu: bool,
}

/// Part (a).
#[derive(Debug, Clone, Serialize)]
pub struct RasterReport {
    /// Raster side, pixels.
    pub size_px: usize,
    /// Rasters per call.
    pub batch: usize,
    /// Into the rasterizer's own `u8` buffer, waited for, rasters per second.
    pub rasters_per_sec: f64,
    /// Straight into the input tensor (`f32`), waited for, rasters per second.
    pub into_tensor_per_sec: f64,
    /// The input tensor equals the read-back rasters / 255, bit for bit.
    pub tensor_equals_read_back: bool,
    /// Fraction of channel values where the GPU raster differs from the CPU rasterizer's (edge pixels).
    pub cpu_mismatch_fraction: f64,
}

/// One network of part (b).
#[derive(Debug, Clone, Serialize)]
pub struct TrainingReport {
    /// Which network.
    pub network: String,
    /// Raster side, pixels.
    pub size_px: usize,
    /// Samples per step.
    pub batch: usize,
    /// Steps timed (after the warm-up steps).
    pub steps: u64,
    /// Steady-state training throughput on the device, samples per second.
    pub samples_per_sec: f64,
    /// For the paper's network: hours that 20,000 iterations of batch 64 (one learning-rate period
    /// of §4 Training) take at this rate on one device.
    pub hours_per_20k_iterations: Option<f64>,
    /// For the paper's network: hours of the `paper` preset's whole schedule (200,000 Eq. 2 +
    /// 100,000 Eq. 5 iterations of batch 64) at this rate on one device.
    pub paper_preset_hours: Option<f64>,
}

/// Part (c).
#[derive(Debug, Clone, Serialize)]
pub struct LossReport {
    /// Seeded steps on each device.
    pub steps: u64,
    /// Loss of the first step (before any update) on the CPU: the same weights and batch on both.
    pub cpu_first_loss: f64,
    /// Loss of the first step on the device.
    pub device_first_loss: f64,
    /// Loss of the last step on the CPU.
    pub cpu_loss: f64,
    /// Loss of the last step on the device.
    pub device_loss: f64,
    /// |device − CPU| / |CPU| of the first step.
    pub first_relative_difference: f64,
    /// The tolerance the first step's difference must be within.
    pub first_tolerance: f64,
    /// |device − CPU| / |CPU| after the seeded steps.
    pub relative_difference: f64,
    /// The tolerance it must be within.
    pub tolerance: f64,
}

/// Part (d).
#[derive(Debug, Clone, Serialize)]
pub struct ForecastReport {
    /// Vehicles per frame.
    pub actors: usize,
    /// The network.
    pub network: String,
    /// Frame latency.
    pub latency: Latency,
}

/// Everything `gpu-check` measured.
#[derive(Debug, Clone, Serialize)]
pub struct GpuCheckReport {
    /// The size run (`smoke` or `full`; `auto` resolved by the adapter).
    pub size: Size,
    /// The adapter.
    pub adapter: AdapterReport,
    /// (a) Rasters.
    pub raster: RasterReport,
    /// (b) Training throughput.
    pub training: Vec<TrainingReport>,
    /// (c) Loss against the CPU.
    pub loss: LossReport,
    /// (d) Forecaster latency.
    pub forecast: ForecastReport,
    /// Wall time of the whole check, seconds.
    pub seconds: f64,
}

/// The sizes of one run.
struct Plan {
    raster_px: usize,
    raster_batch: usize,
    raster_secs: f64,
    quick: ModelConfig,
    paper: Option<ModelConfig>,
    train_batch: usize,
    warmup_steps: u64,
    timed_steps: u64,
    actors: usize,
    frames: usize,
}

fn mnv2(width: f64, size: usize, head: usize) -> ModelConfig {
    ModelConfig {
        backbone: Backbone::MobilenetV2,
        width,
        use_state: true,
        head_size: head,
        decoder: Decoder::Lstm { hidden: 128, increments: true },
        loss: LossKind::Mse,
        raster: if size == 300 { RasterConfig::default() } else { RasterConfig::with_size_same_view(size) },
        ..ModelConfig::default()
    }
}

impl Plan {
    fn of(size: Size) -> Self {
        match size {
            Size::Smoke | Size::Auto => Self {
                raster_px: 32,
                raster_batch: 16,
                raster_secs: 0.3,
                quick: mnv2(0.25, 32, 64),
                paper: None,
                train_batch: 8,
                warmup_steps: 2,
                timed_steps: 3,
                actors: 10,
                frames: 5,
            },
            Size::Full => Self {
                raster_px: 300,
                raster_batch: 256,
                raster_secs: 3.0,
                quick: mnv2(0.5, 64, 512),
                paper: Some(mnv2(1.0, 300, 4096)),
                train_batch: 64,
                warmup_steps: 5,
                timed_steps: 20,
                actors: 50,
                frames: 30,
            },
        }
    }
}

fn default_womd() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/womd/motion_data_one_scenario.tfrecord")
}

/// Runs the check.
pub fn run(args: Args) -> anyhow::Result<()> {
    let started = Instant::now();
    let womd = args.womd.clone().unwrap_or_else(default_womd);
    if let Some(dir) = &args.prepare {
        return prepare(dir, &womd);
    }
    let scene = actorcast_logs::womd::read_tfrecord(&womd)
        .with_context(|| format!("reading {} (give another WOMD TFRecord with --womd)", womd.display()))?
        .into_iter()
        .next()
        .with_context(|| format!("{} holds no scenario", womd.display()))?;
    let scene = Arc::new(scene);

    let adapter = adapter_report(&actorcast_zoo::gpu::shared_wgpu_adapter().context("opening the shared wgpu device")?);
    println!(
        "adapter: {} ({}, {}, driver {}): {}",
        adapter.name,
        adapter.backend,
        adapter.device_type,
        adapter.driver,
        if adapter.real_gpu { "a real GPU" } else { "NOT a real GPU (software adapter)" }
    );
    if args.require_gpu && !adapter.real_gpu {
        bail!("--require-gpu: the adapter {} is not a real GPU", adapter.name);
    }
    let size = match args.size {
        Size::Auto if adapter.real_gpu => Size::Full,
        Size::Auto => Size::Smoke,
        s => s,
    };
    println!("size: {size:?}{}", if args.size == Size::Auto { " (auto: full on a real GPU, smoke on a software adapter)" } else { "" });
    let plan = Plan::of(size);
    let raster = DeviceRaster::new(RasterConfig::with_size_same_view(plan.raster_px)).context("opening the shared wgpu device")?;

    let raster_report = check_rasters(&raster, &scene, &plan)?;
    println!(
        "(a) rasters {} px, batch {}: {:.0} rasters/s into a buffer, {:.0} rasters/s into the input tensor; tensor = read-back: {}; \
         differs from the CPU rasterizer in {:.4} % of values",
        raster_report.size_px,
        raster_report.batch,
        raster_report.rasters_per_sec,
        raster_report.into_tensor_per_sec,
        raster_report.tensor_equals_read_back,
        raster_report.cpu_mismatch_fraction * 100.0
    );
    ensure!(raster_report.tensor_equals_read_back, "the rasters written into the input tensor differ from the read-back rasters");

    let work = std::env::temp_dir().join(format!("actorcast-gpu-check-{}", std::process::id()));
    let result = train_parts(&scene, &plan, &work);
    let _ = std::fs::remove_dir_all(&work);
    let (training, loss) = result?;
    for t in &training {
        let paper = match (t.hours_per_20k_iterations, t.paper_preset_hours) {
            (Some(a), Some(b)) => format!("; 20,000 iterations of batch 64: {a:.1} h, the paper preset's 300,000: {b:.1} h"),
            _ => String::new(),
        };
        println!(
            "(b) training {} ({} px, batch {}): {:.1} samples/s on the device{paper}",
            t.network, t.size_px, t.batch, t.samples_per_sec
        );
    }
    println!(
        "(c) loss of the first step: CPU {:.6}, device {:.6} (relative difference {:.2e}, tolerance {:.0e}); after {} seeded steps: \
         CPU {:.6}, device {:.6} (relative difference {:.2e}, tolerance {:.0e})",
        loss.cpu_first_loss,
        loss.device_first_loss,
        loss.first_relative_difference,
        loss.first_tolerance,
        loss.steps,
        loss.cpu_loss,
        loss.device_loss,
        loss.relative_difference,
        loss.tolerance
    );
    ensure!(
        loss.first_relative_difference <= loss.first_tolerance,
        "the device's first-step loss differs from the CPU's by {:.2e} relative (tolerance {:.0e})",
        loss.first_relative_difference,
        loss.first_tolerance
    );
    ensure!(
        loss.relative_difference <= loss.tolerance,
        "the device's loss differs from the CPU's by {:.2e} relative (tolerance {:.0e})",
        loss.relative_difference,
        loss.tolerance
    );

    let forecast = check_forecast(&scene, &plan)?;
    println!(
        "(d) forecaster, {} vehicles, {}: p50 {:.2} ms, p99 {:.2} ms per frame ({} frames)",
        forecast.actors, forecast.network, forecast.latency.p50_ms, forecast.latency.p99_ms, forecast.latency.frames
    );
    let report =
        GpuCheckReport { size, adapter, raster: raster_report, training, loss, forecast, seconds: started.elapsed().as_secs_f64() };
    println!("gpu-check done in {:.1} s", report.seconds);
    if let Some(out) = &args.out {
        write_atomic(out, &serde_json::to_vec_pretty(&report)?)?;
        println!("wrote {}", out.display());
    }
    Ok(())
}

fn adapter_report(info: &actorcast_raster::wgpu::AdapterInfo) -> AdapterReport {
    AdapterReport {
        name: info.name.clone(),
        backend: format!("{:?}", info.backend),
        device_type: format!("{:?}", info.device_type),
        driver: format!("{} {}", info.driver, info.driver_info).trim().to_string(),
        real_gpu: info.device_type != actorcast_raster::wgpu::DeviceType::Cpu && !info.name.to_lowercase().contains("llvmpipe"),
    }
}

/// Every vehicle input of `scene` at step 10, repeated to `n`.
fn inputs(scene: &Scene, n: usize) -> anyhow::Result<Vec<PredictorInput>> {
    let step = 10.min(scene.grid.len.saturating_sub(1));
    let one: Vec<PredictorInput> = (0..scene.tracks.len()).filter_map(|ti| PredictorInput::at(scene, ti, step, 5)).collect();
    ensure!(!one.is_empty(), "scene {} has no actor with 5 states up to step {step}", scene.id);
    Ok(one.iter().cycle().take(n).cloned().collect())
}

fn check_rasters(raster: &DeviceRaster, scene: &Arc<Scene>, plan: &Plan) -> anyhow::Result<RasterReport> {
    let cfg = raster.rasterizer().config().clone();
    let batch = inputs(scene, plan.raster_batch)?;
    let targets: Vec<RasterTarget> = batch.iter().map(RasterTarget::from).collect();
    let prepared = PreparedMap::new(&scene.map, &cfg);
    let gmap = raster.rasterizer().upload_map(&prepared)?;
    let gpu = raster.rasterizer();
    let wait = || gpu.device().poll(actorcast_raster::wgpu::PollType::wait_indefinitely()).map(|_| ());

    let rate = |f: &mut dyn FnMut() -> anyhow::Result<()>| -> anyhow::Result<f64> {
        f()?; // warm-up (pipeline compilation)
        let t0 = Instant::now();
        let mut calls = 0usize;
        while calls == 0 || t0.elapsed().as_secs_f64() < plan.raster_secs {
            f()?;
            calls += 1;
        }
        Ok((calls * targets.len()) as f64 / t0.elapsed().as_secs_f64())
    };
    let rasters_per_sec = rate(&mut || {
        gpu.render_to_buffer(scene, &gmap, &targets)?;
        wait()?;
        Ok(())
    })?;
    let into_tensor_per_sec = rate(&mut || {
        let t = raster.images(scene, &prepared, &batch)?;
        wait()?;
        drop(t);
        Ok(())
    })?;

    let mut read_back = RasterBatch::new(&cfg);
    gpu.render(scene, &gmap, &targets, &mut read_back)?;
    let tensor = raster.images(scene, &prepared, &batch)?.into_data().try_to_vec::<f32>().map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let tensor_equals_read_back = tensor.len() == read_back.as_slice().len()
        && tensor.iter().zip(read_back.as_slice()).all(|(&v, &b)| v.to_bits() == (b as f32 * (1.0 / 255.0)).to_bits());
    let mut cpu = RasterBatch::new(&cfg);
    CpuRasterizer::new(cfg.clone())?.render(scene, &prepared, &targets, &mut cpu)?;
    let differ = cpu.as_slice().iter().zip(read_back.as_slice()).filter(|(a, b)| a != b).count();
    Ok(RasterReport {
        size_px: cfg.size,
        batch: targets.len(),
        rasters_per_sec,
        into_tensor_per_sec,
        tensor_equals_read_back,
        cpu_mismatch_fraction: differ as f64 / cpu.as_slice().len().max(1) as f64,
    })
}

/// A training set of `scene`'s samples for `model`.
fn dataset(scene: &Arc<Scene>, model: &ModelConfig) -> anyhow::Result<Dataset> {
    let sc = SampleConfig { history: model.sample_history(), horizon: model.horizon, ..SampleConfig::default() };
    let samples = extract_samples(scene, &sc)?.into_iter().map(|s| (0, s)).collect();
    Ok(Dataset::new("gpu-check", vec![Arc::clone(scene)], samples, model)?)
}

/// Seeded initial weights of `model`, saved to `dir` (so both devices start from the same ones).
fn initial_weights(model: &ModelConfig, dir: &Path) -> anyhow::Result<()> {
    let cpu = Device::flex();
    cpu.seed(7);
    actorcast_zoo::save_model_dir(&model.init(&cpu), dir)?;
    Ok(())
}

/// Trains `steps` steps from the weights in `init` on `device`: every step's loss and the time
/// each step ended.
fn run_steps(
    data: &Dataset,
    model: &ModelConfig,
    init: &Path,
    device: DeviceKind,
    batch: usize,
    steps: u64,
    out: &Path,
) -> anyhow::Result<(Vec<f64>, Vec<Instant>)> {
    let cfg = TrainConfig {
        iterations: steps,
        batch_size: batch,
        seed: 7,
        checkpoint_every: steps + 1,
        val_every: steps + 1,
        init_from: Some(init.to_path_buf()),
        device,
        loader_threads: 2,
        ..TrainConfig::default()
    };
    let mut losses = Vec::new();
    let mut ends = Vec::new();
    actorcast_zoo::train(model, &cfg, data, None, out, &mut |p| {
        losses.push(p.loss);
        ends.push(Instant::now());
        ControlFlow::Continue(())
    })
    .with_context(|| format!("training {} on {device:?}", model.display_name()))?;
    Ok((losses, ends))
}

type TrainParts = (Vec<TrainingReport>, LossReport);

fn train_parts(scene: &Arc<Scene>, plan: &Plan, work: &Path) -> anyhow::Result<TrainParts> {
    let mut training = Vec::new();
    let mut loss = None;
    let nets = std::iter::once(("quick", &plan.quick)).chain(plan.paper.as_ref().map(|p| ("paper", p)));
    for (key, model) in nets {
        let data = dataset(scene, model)?;
        let init = work.join(key).join("init");
        initial_weights(model, &init)?;
        let steps = plan.warmup_steps + plan.timed_steps;
        let (losses, ends) =
            run_steps(&data, model, &init, DeviceKind::Wgpu, plan.train_batch, steps.max(LOSS_STEPS), &work.join(key).join("wgpu"))?;
        let w = plan.warmup_steps as usize - 1;
        let timed = (steps as usize - 1 - w) as u64;
        let secs = ends[steps as usize - 1].duration_since(ends[w]).as_secs_f64().max(1e-9);
        let rate = (timed as usize * plan.train_batch) as f64 / secs;
        training.push(TrainingReport {
            network: model.display_name(),
            size_px: model.raster.size,
            batch: plan.train_batch,
            steps: timed,
            samples_per_sec: rate,
            hours_per_20k_iterations: (key == "paper").then(|| hours(20_000, rate)),
            paper_preset_hours: (key == "paper").then(|| hours(PAPER_ITERATIONS, rate)),
        });
        if key == "quick" {
            let (cpu, _) = run_steps(&data, model, &init, DeviceKind::Cpu, plan.train_batch, LOSS_STEPS, &work.join(key).join("cpu"))?;
            let (c, d) = (cpu[LOSS_STEPS as usize - 1], losses[LOSS_STEPS as usize - 1]);
            loss = Some(LossReport {
                steps: LOSS_STEPS,
                cpu_first_loss: cpu[0],
                device_first_loss: losses[0],
                first_relative_difference: (losses[0] - cpu[0]).abs() / cpu[0].abs().max(1e-12),
                first_tolerance: FIRST_LOSS_TOLERANCE,
                cpu_loss: c,
                device_loss: d,
                relative_difference: (d - c).abs() / c.abs().max(1e-12),
                tolerance: LOSS_TOLERANCE,
            });
        }
    }
    Ok((training, loss.context("no loss comparison ran")?))
}

fn check_forecast(scene: &Arc<Scene>, plan: &Plan) -> anyhow::Result<ForecastReport> {
    let model = plan.paper.clone().unwrap_or_else(|| plan.quick.clone());
    let model = ModelConfig { loss: LossKind::Nll, ..model };
    let device = DeviceKind::Wgpu.device()?;
    let mut m = TrainedModel::from_net(model.init(&device), &device)?;
    m.batch_size = 1024;
    ensure!(m.rasterizes_on_device(), "the model on the shared wgpu device does not rasterize there");
    let name = model.display_name();
    let spots = lane_spots(&scene.map, plan.actors, 8.0);
    ensure!(spots.len() == plan.actors, "the map of scene {} has room for {} vehicles 8 m apart", scene.id, spots.len());
    let mut f = Forecaster::new(Arc::clone(&scene.map), Arc::new(m), ForecasterConfig::default())?;
    let k = f.history();
    let mut latencies = Vec::new();
    // The first full frame compiles the kernels: not timed.
    for step in 0..k + plan.frames {
        let t0 = Instant::now();
        let out = f.push(&lane_frame(&spots, step, 8.0))?;
        let d = t0.elapsed();
        if step >= k {
            ensure!(out.forecasts.len() == plan.actors, "frame {step}: {} forecasts for {} vehicles", out.forecasts.len(), plan.actors);
            latencies.push(d);
        }
    }
    let latency = Latency::of(latencies).context("no frame timed")?;
    Ok(ForecastReport { actors: plan.actors, network: name, latency })
}
