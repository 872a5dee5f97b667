//! `cargo xtask train`: trains one network of the zoo on simulated scenes (the embedded default data)
//! and writes `model/` (model.json + weights.bpk), `checkpoints/` and `train_report.json`.

use std::ops::ControlFlow;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use actorcast_experiment::{SceneSplit, SimStore, split_by_scene};
use actorcast_raster::RasterConfig;
use actorcast_scene::{SampleConfig, Scene};
use actorcast_sim::{SimConfig, World};
use actorcast_zoo::{
    Backbone, BatchSource, Dataset, Decoder, DeviceKind, LossKind, ModelConfig, SceneStore, SigmaKind, StreamConfig, StreamedDataset,
    TrainConfig,
};
use anyhow::{Context, bail};
use indicatif::ProgressBar;

/// Train a model (AlexNet / VGG-19 / ResNet-50 / MobileNet-v2, FC or LSTM decoder, Eq. 2 or Eq. 5).
#[derive(clap::Args)]
pub struct Args {
    /// Data source: `sim` (scenes of `actorcast_sim::World::generate`).
    #[arg(long, default_value = "sim")]
    data: String,
    /// Simulated scenes to generate (at least 5), split 3:1:1 by scene like the pipeline's
    /// (`actorcast_experiment::split_by_scene`, seeded with `--sim-seed`): the model trains on the
    /// training part and validates on the validation part; the test part is held out. Up to 256
    /// scenes are generated into memory; more stream: each scene is generated whenever training
    /// needs it (through 64 open scenes, every scene within the run's budget), so any number fits
    /// in bounded memory.
    #[arg(long, default_value_t = 16)]
    sim_scenes: usize,
    /// Seed of the simulated world.
    #[arg(long, default_value_t = 1)]
    sim_seed: u64,
    /// Output directory.
    #[arg(long, default_value = "target/actorcast/train")]
    out: PathBuf,
    /// A `ModelConfig` JSON file (overrides the model flags below).
    #[arg(long)]
    model_config: Option<PathBuf>,
    /// Base CNN: alexnet, vgg19, resnet50, mobilenet_v2.
    #[arg(long, default_value = "mobilenet_v2")]
    backbone: String,
    /// Channel width multiplier (MobileNet-v2's α).
    #[arg(long, default_value_t = 1.0)]
    width: f64,
    /// Raster side in px (the field of view stays the paper's: 0.1 m/px at 300 px).
    #[arg(long, default_value_t = 300)]
    size: usize,
    /// Decoder: fc, lstm (per-step displacements summed) or lstm-absolute (positions per step).
    #[arg(long, default_value = "fc")]
    decoder: String,
    /// Loss: mse (Eq. 2) or nll (Eq. 5).
    #[arg(long, default_value = "mse")]
    loss: String,
    /// σ of an nll model: isotropic (Eq. 5, one σ̂ per step) or along-cross (σ along and across the
    /// predicted direction of travel, beyond the paper).
    #[arg(long, value_enum, default_value_t = SigmaArg::Isotropic)]
    sigma: SigmaArg,
    /// σ of an nll model as a probe of the decoder, with this pre-activation gain (beyond the
    /// paper; `ModelConfig::sigma_probe`): σ's loss trains only the σ rows of the output layer,
    /// `GAIN` times as fast, and never the positions' weights.
    #[arg(long, value_name = "GAIN")]
    sigma_probe: Option<f64>,
    /// Size of the FC layer.
    #[arg(long, default_value_t = 4096)]
    head_size: usize,
    /// Drop the state input (ablation).
    #[arg(long)]
    no_state: bool,
    /// History frames drawn (K = 1: no fading).
    #[arg(long, default_value_t = 5)]
    history: usize,
    /// Optimizer steps.
    #[arg(long, default_value_t = 2000)]
    iterations: u64,
    /// Batch size.
    #[arg(long, default_value_t = 64)]
    batch: usize,
    /// Initial learning rate.
    #[arg(long, default_value_t = 1e-4)]
    lr: f64,
    /// Learning-rate decay ×0.9 every this many steps (paper: 20,000).
    #[arg(long, default_value_t = 20_000)]
    lr_decay_every: u64,
    /// Clip gradients to this global L2 norm (default: no clipping, as the paper).
    #[arg(long)]
    grad_clip: Option<f64>,
    /// Checkpoint interval, steps.
    #[arg(long, default_value_t = 500)]
    checkpoint_every: u64,
    /// Validation interval, steps.
    #[arg(long, default_value_t = 500)]
    val_every: u64,
    /// Validate on at most this many samples.
    #[arg(long)]
    val_max: Option<usize>,
    /// Stop after this many validations in a row without a new best (early stopping; the saved model
    /// is the best validated one either way). Default: train every step.
    #[arg(long)]
    patience: Option<usize>,
    /// Seed of initialisation, data order and dropout.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Validate, select and save a moving average of the weights with this decay per step (about
    /// the last 1 / (1 − d) steps) instead of the last weights (default: the last, as the paper).
    #[arg(long)]
    weight_average: Option<f64>,
    /// Augment the training samples: each seen in its actor frame turned by an angle drawn from ±
    /// this many degrees at every step (raster, past positions and targets together; at most 45).
    /// Default 0: none, as the paper.
    #[arg(long, value_name = "DEG", default_value_t = 0.0)]
    rotation: f64,
    /// Continue from the latest checkpoint in `--out`.
    #[arg(long)]
    resume: bool,
    /// Fine-tune from a trained model directory (Eq. 5 from Eq. 2).
    #[arg(long)]
    init_from: Option<PathBuf>,
    /// Device: cpu, wgpu, cuda, cuda:N; a comma-separated list trains data-parallel (batch size per
    /// device).
    #[arg(long, default_value = "cpu")]
    device: String,
}

fn model_config(a: &Args) -> anyhow::Result<ModelConfig> {
    if let Some(p) = &a.model_config {
        return Ok(ModelConfig::load(p)?);
    }
    let backbone = match a.backbone.as_str() {
        "alexnet" => Backbone::Alexnet,
        "vgg19" => Backbone::Vgg19,
        "resnet50" => Backbone::Resnet50,
        "mobilenet_v2" | "mnv2" => Backbone::MobilenetV2,
        b => bail!("--backbone {b}: expected alexnet, vgg19, resnet50 or mobilenet_v2"),
    };
    let decoder = match a.decoder.as_str() {
        "fc" => Decoder::Fc,
        "lstm" => Decoder::Lstm { hidden: 128, increments: true },
        "lstm-absolute" => Decoder::Lstm { hidden: 128, increments: false },
        d => bail!("--decoder {d}: expected fc, lstm or lstm-absolute"),
    };
    let loss = match a.loss.as_str() {
        "mse" => LossKind::Mse,
        "nll" => LossKind::Nll,
        l => bail!("--loss {l}: expected mse or nll"),
    };
    let sigma = match a.sigma {
        SigmaArg::Isotropic => SigmaKind::Isotropic,
        SigmaArg::AlongCross => SigmaKind::AlongCross,
    };
    let raster = RasterConfig { history: a.history, ..RasterConfig::with_size_same_view(a.size) };
    let cfg = ModelConfig {
        backbone,
        width: a.width,
        use_state: !a.no_state,
        head_size: a.head_size,
        decoder,
        loss,
        sigma,
        sigma_probe: a.sigma_probe,
        raster,
        ..ModelConfig::default()
    };
    cfg.validate()?;
    Ok(cfg)
}

/// `--sigma`: the σ head of an nll model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SigmaArg {
    /// One σ̂ per step (Eq. 5).
    Isotropic,
    /// σ along and across the predicted direction of travel (beyond the paper).
    AlongCross,
}

/// A scene store that advances a progress bar on every scene it gives until [`Counting::done`]
/// (the count of a stream's samples, before training reads the scenes again).
struct Counting<S> {
    inner: S,
    bar: Mutex<Option<ProgressBar>>,
}

impl<S> Counting<S> {
    fn done(&self) {
        if let Ok(mut b) = self.bar.lock() {
            *b = None;
        }
    }
}

impl<S: SceneStore> SceneStore for Counting<S> {
    fn len(&self) -> usize {
        self.inner.len()
    }

    fn name(&self, index: usize) -> String {
        self.inner.name(index)
    }

    fn load(&self, index: usize) -> Result<Scene, String> {
        let scene = self.inner.load(index);
        if let Ok(b) = self.bar.lock()
            && let Some(b) = &*b
        {
            b.inc(1);
        }
        scene
    }
}

/// Runs the subcommand.
pub fn run(a: Args) -> anyhow::Result<()> {
    let model = model_config(&a)?;
    if a.data != "sim" {
        bail!("--data {}: only `sim` is supported here (the pipeline reads logs through actorcast-logs)", a.data);
    }
    // Under `mpirun` every rank builds the same data and trains its share; rank 0 alone speaks and writes.
    let world = actorcast_zoo::collective::world();
    let writer = world.rank() == 0;
    let say = |line: String| {
        if writer {
            eprintln!("{line}");
        }
    };
    let devices = DeviceKind::parse_list(&a.device)?;
    let sim = SimConfig { scenes: a.sim_scenes.max(5), ..SimConfig::default() };
    let sample_cfg = SampleConfig { history: model.sample_history(), horizon: model.horizon, ..SampleConfig::default() };
    let streamed = sim.scenes > actorcast_experiment::DEFAULT_RESIDENT_SCENES;
    let (train_set, val_set, n_train, n_val, n_test): (Box<dyn BatchSource>, Box<dyn BatchSource>, usize, usize, usize) = if streamed {
        // The same split by scene id, without generating a scene: ids are known from the index.
        let world = World::new(sim.clone(), a.sim_seed).context("configuring the simulated world")?;
        let ids: Vec<(String, usize)> = (0..sim.scenes).map(|i| (world.scene_id(i), i)).collect();
        let SceneSplit { train, val, test } = split_by_scene(ids, a.sim_seed, |(id, _)| id.as_str())?;
        let indices = |part: Vec<(String, usize)>| part.into_iter().map(|(_, i)| i).collect::<Vec<usize>>();
        let (n_train, n_val, n_test) = (train.len(), val.len(), test.len());
        say(format!("streaming {} simulated scenes (seed {}), each generated when training needs it …", sim.scenes, a.sim_seed));
        let budget = a.iterations * a.batch as u64 * devices.len().max(1) as u64;
        let stream = StreamConfig::covering(StreamConfig::default().open_scenes, budget, n_train);
        // Counting generates every scene once (minutes for 100,000): a progress bar while it does.
        let bar = if writer { actorcast_experiment::progress_bar((n_train + n_val) as u64, "count") } else { ProgressBar::hidden() };
        let store = |part| Arc::new(Counting { inner: SimStore::new(world.clone(), indices(part)), bar: Mutex::new(Some(bar.clone())) });
        let (train_store, val_store) = (store(train), store(val));
        let train_set = StreamedDataset::new("train", train_store.clone(), &sample_cfg, &model, stream)?;
        let val_set =
            StreamedDataset::new("val", val_store.clone(), &sample_cfg, &model, StreamConfig { samples_per_scene: None, ..stream })?;
        for s in [&train_store, &val_store] {
            s.done();
        }
        bar.finish_and_clear();
        (Box::new(train_set), Box::new(val_set), n_train, n_val, n_test)
    } else {
        say(format!("generating {} simulated scenes (seed {}) …", sim.scenes, a.sim_seed));
        let scenes: Vec<Arc<Scene>> =
            World::generate(&sim, a.sim_seed).context("simulating scenes")?.into_iter().map(|s| Arc::new(s.scene)).collect();
        let SceneSplit { train, val, test } = split_by_scene(scenes, a.sim_seed, |s| s.id.as_str())?;
        let (n_train, n_val, n_test) = (train.len(), val.len(), test.len());
        let train_set = Dataset::from_scenes("train", train, &sample_cfg, &model)?;
        let val_set = Dataset::from_scenes("val", val, &sample_cfg, &model)?;
        (Box::new(train_set), Box::new(val_set), n_train, n_val, n_test)
    };
    say(format!(
        "{}: {} training samples ({n_train} scenes), {} validation samples ({n_val} scenes); {n_test} test scenes held out{}{}",
        model.display_name(),
        train_set.len(),
        val_set.len(),
        if streamed { "; streamed through 64 open scenes" } else { "" },
        if world.size() > 1 { format!("; {} ranks share each batch", world.size()) } else { String::new() }
    ));
    let tc = TrainConfig {
        iterations: a.iterations,
        batch_size: a.batch,
        learning_rate: a.lr,
        lr_decay_every: a.lr_decay_every,
        grad_clip_norm: a.grad_clip,
        checkpoint_every: a.checkpoint_every,
        val_every: a.val_every,
        val_max_samples: a.val_max,
        patience: a.patience,
        seed: a.seed,
        weight_average: a.weight_average,
        rotation_deg: a.rotation,
        resume: a.resume,
        init_from: a.init_from.clone(),
        device: devices[0],
        devices: if devices.len() > 1 { devices.clone() } else { Vec::new() },
        ..TrainConfig::default()
    };
    let bar = if writer { actorcast_experiment::progress_bar(tc.iterations, "train") } else { ProgressBar::hidden() };
    let mut last_val = String::new();
    let report = actorcast_zoo::train_source(&model, &tc, &*train_set, Some(&*val_set), &a.out, &mut |p| {
        if let Some(v) = p.val {
            last_val = format!(" | val loss {:.3} DE {:.2} m", v.loss, v.displacement_m);
        }
        bar.set_position(p.iteration);
        bar.set_message(format!("loss {:.3} lr {:.1e} {:.1} samples/s{last_val}", p.loss, p.learning_rate, p.samples_per_sec));
        ControlFlow::Continue(())
    })?;
    bar.finish();
    say(format!(
        "done: {} iterations{}, {:.1} samples/s, final train loss {:.3}{}{}; model in {}",
        report.iterations,
        tc.early_stop_note(&report).map(|note| format!(" ({note})")).unwrap_or_default(),
        report.samples_per_sec,
        report.final_train_loss,
        report
            .best_val
            .map(|v| format!(", best val loss {:.3} / DE {:.2} m at {}", v.loss, v.displacement_m, v.iteration))
            .unwrap_or_default(),
        if report.ranks > 1 {
            format!("; {} ranks, {:.1} s of {:.1} in the gradient all-reduce", report.ranks, report.collective_seconds, report.seconds)
        } else {
            String::new()
        },
        report.model_dir.display()
    ));
    Ok(())
}
