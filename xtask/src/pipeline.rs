//! `cargo xtask pipeline`: the paper's §4 experiment end to end on our data. The experiment lives in
//! `actorcast-experiment` (steps, presets, split, evaluation, report); this module parses the
//! command line into its [`ExperimentConfig`] and runs it.

use std::path::{Path, PathBuf};

use actorcast_experiment::{CalibrationFit, DataFormat, ExperimentConfig, PresetName, Prior};
use actorcast_zoo::DeviceKind;
use anyhow::Context;
use clap::builder::{PossibleValuesParser, TypedValueParser};

/// Options of `cargo xtask pipeline`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// Sizes and models: quick (default, ~14 min on 2 CPU cores), large (quick's networks on 2,000
    /// simulated scenes streamed from their logs; with --data, quick's chains with every stage
    /// trained on samples turned by up to ±10°, a few minutes longer), smoke (< 3 min), ablation (Table 1's twelve rows, reduced
    /// size) or paper (full size, for a GPU).
    #[arg(long, default_value = "quick", value_parser = PossibleValuesParser::new(PresetName::ALL.map(PresetName::id)).try_map(|s| s.parse::<PresetName>()))]
    pub preset: PresetName,
    /// Where models train: cpu (burn flex), wgpu or cuda[:N] (needs the zoo's `wgpu` / `cuda` feature);
    /// a comma-separated list (`cuda:0,cuda:1`) trains data-parallel, batch size per device.
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Seed of the simulated world, the split, initialisation and data order.
    #[arg(long, default_value_t = 42)]
    pub seed: u64,
    /// Run folder (default `target/actorcast/<preset>-seed<seed>`). Rerunning with the same folder
    /// resumes: finished steps are skipped, training continues from its last checkpoint.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Number of simulated scenes (overrides the preset); with `--data`, the simulated scenes the
    /// sim-to-real chain pretrains on, generated as training reads them (never written).
    #[arg(long)]
    pub scenes: Option<usize>,
    /// Training iterations of the point models (fine-tuning stages get a third; overrides the preset).
    #[arg(long)]
    pub iterations: Option<u64>,
    /// Use real logs instead of the simulated world: one or more files or folders, formats mixed —
    /// WOMD `Scenario` TFRecords (`*.tfrecord*`, any number of scenarios per shard), Argoverse 2
    /// scenario folders (`scenario_*.parquet` + map JSON), actorcast MCAP logs (`*.mcap`); folders are
    /// searched four levels deep. The run also pretrains a model on the built-in world and fine-tunes
    /// it on the real training split (the sim-to-real rows of Table 1).
    #[arg(long, num_args = 1..)]
    pub data: Vec<PathBuf>,
    /// The cross-set protocol: test on these logs (files or folders, as `--data`) and train and
    /// validate on every scene of `--data` (3:1 by scene) instead of holding out a fifth of it. Train
    /// on one dataset, test on another (e.g. `--data womd/val15 --test-data womd/val40`).
    #[arg(long, num_args = 1.., requires = "data")]
    pub test_data: Vec<PathBuf>,
    /// Read every `--data` input as this format (default: told by each file's name).
    #[arg(long, value_parser = PossibleValuesParser::new(DataFormat::ALL.map(DataFormat::id)).try_map(|s| s.parse::<DataFormat>()))]
    pub format: Option<DataFormat>,
    /// Where each Eq. 5 model's σ̂ recalibration is fitted: `validation` (its raw predictions on the
    /// validation split; the default on simulated data and for the paper preset) or `cross-fit`
    /// (the default with `--data`: the Eq. 5 chains are trained again on three more folds of the
    /// training scenes, and the map is fitted on out-of-fold predictions over the training and
    /// validation scenes, four times as many; about 2× the training time of a real run).
    #[arg(long, value_parser = PossibleValuesParser::new(CalibrationFit::ALL.map(CalibrationFit::id)).try_map(|s| s.parse::<CalibrationFit>()))]
    pub calibration: Option<CalibrationFit>,
    /// What every network starts from, its output being a residual to it: `none` (the paper; the
    /// default on simulated data), `constant-velocity`, or `linear` (the default with `--data`: the
    /// linear model fitted on the training split on the network's state input, with WOMD's 10 past
    /// positions on real data; refitted per cross-fit fold).
    #[arg(long, value_parser = PossibleValuesParser::new(Prior::ALL.map(Prior::id)).try_map(|s| s.parse::<Prior>()))]
    pub prior: Option<Prior>,
    /// Hold the run's scenes in memory when there are at most this many (train, validation and test
    /// together; default 256); a larger run reads every part from its logs whenever a step needs
    /// it and trains streamed through 64 open scenes, so memory stays bounded however much data
    /// there is. 0 always streams.
    #[arg(long)]
    pub resident_scenes: Option<usize>,
    /// Seed of the networks' initialisation, data order and dropout masks only (default: `--seed`);
    /// the simulated world and the split stay `--seed`'s. Two runs that differ only here show how
    /// far a model's figures move with training noise alone, on the same test scenes.
    #[arg(long)]
    pub train_seed: Option<u64>,
    /// Validate, select and save every network's moving average of its weights with this decay per
    /// step (about the last 1 / (1 − d) steps; overrides the preset); 0 keeps the last weights, as
    /// the paper does.
    #[arg(long)]
    pub weight_average: Option<f64>,
    /// Augment every network's training samples: each seen in its actor frame turned by an angle
    /// drawn from ± this many degrees at every step (raster, past positions and targets together;
    /// overrides the preset, at most 45); 0 turns none, as the paper.
    #[arg(long, value_name = "DEG")]
    pub rotation: Option<f64>,
    /// Augment the training samples of every network that reads past positions (the real-data
    /// chains): each past position of the state moves by Gaussian noise of this standard deviation
    /// in metres at every step (at most 1), for the network's input alone (the fitted linear prior
    /// acts on the clean positions); 0 adds none, as the paper.
    #[arg(long, value_name = "M")]
    pub state_noise: Option<f64>,
}

/// The experiment these options describe.
pub fn config(a: Args) -> anyhow::Result<ExperimentConfig> {
    let devices = DeviceKind::parse_list(&a.device).with_context(|| format!("--device {}", a.device))?;
    let out = a.out.unwrap_or_else(|| {
        let target = std::env::var_os("CARGO_TARGET_DIR")
            .map(PathBuf::from)
            .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join("target"));
        actorcast_experiment::default_run_dir(&target, a.preset, a.seed)
    });
    Ok(ExperimentConfig {
        preset: a.preset,
        devices,
        seed: a.seed,
        out,
        scenes: a.scenes,
        iterations: a.iterations,
        data: a.data,
        test_data: a.test_data,
        format: a.format,
        calibration: a.calibration,
        prior: a.prior,
        resident_scenes: a.resident_scenes,
        train_seed: a.train_seed,
        weight_average: a.weight_average,
        rotation_deg: a.rotation,
        state_noise_m: a.state_noise,
    })
}

/// Runs the pipeline. Under `mpirun` every rank runs it: the training steps share each batch across
/// the ranks, rank 0 writes the run folder, and rank r > 0 writes its copy into `<out>/ranks/<r>/`
/// (every other step runs on each rank alike).
pub fn run(a: Args) -> anyhow::Result<()> {
    let mut cfg = config(a)?;
    let world = actorcast_zoo::collective::world();
    if world.rank() > 0 {
        cfg.out = cfg.out.join("ranks").join(world.rank().to_string());
    }
    actorcast_experiment::run(&cfg)?;
    Ok(())
}
