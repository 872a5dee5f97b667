//! `cargo xtask evaluate`: trained models and every baseline on any data, with no training
//! (`actorcast_experiment::evaluate`).

use std::path::{Path, PathBuf};

use actorcast_experiment::{DataFormat, EvaluateConfig};
use actorcast_zoo::DeviceKind;
use anyhow::Context;
use clap::builder::{PossibleValuesParser, TypedValueParser};

/// Options of `cargo xtask evaluate`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// A trained model directory (`<run>/models/<key>/model`, or `<run>/models/<key>`), with the
    /// `provenance.json` and `linear.json` the pipeline writes there; repeat for several models. The
    /// baselines use the first model's linear fit (fitted on its training split).
    #[arg(long = "model", value_name = "DIR", required = true)]
    pub models: Vec<PathBuf>,
    /// The logs to score: files or folders, formats mixed, as `pipeline --data` takes them. A scene a
    /// model has seen (training, validation, pretraining) is refused by name.
    #[arg(long, num_args = 1.., required = true)]
    pub data: Vec<PathBuf>,
    /// Read every `--data` input as this format (default: told by each file's name).
    #[arg(long, value_parser = PossibleValuesParser::new(DataFormat::ALL.map(DataFormat::id)).try_map(|s| s.parse::<DataFormat>()))]
    pub format: Option<DataFormat>,
    /// Output folder (default `target/actorcast/evaluate`): `report.md`, `metrics.json`, plots, `data/`.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Where the models predict: cpu or wgpu (cuda[:N] with the zoo's `cuda` feature).
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Leave out the scenes a model has seen and score the others, instead of refusing.
    #[arg(long)]
    pub skip_seen: bool,
    /// Hold the scenes in memory when there are at most this many (default: the model's preset,
    /// 256); more are read from their logs whenever the evaluation needs them, so memory stays
    /// bounded however much data there is. 0 always streams.
    #[arg(long)]
    pub resident_scenes: Option<usize>,
}

/// Runs the evaluation.
pub fn run(a: Args) -> anyhow::Result<()> {
    let device = DeviceKind::parse(&a.device).with_context(|| format!("--device {}", a.device))?;
    let out = a.out.unwrap_or_else(|| {
        let target = std::env::var_os("CARGO_TARGET_DIR")
            .map(PathBuf::from)
            .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join("target"));
        target.join("actorcast").join("evaluate")
    });
    let cfg = EvaluateConfig {
        models: a.models,
        data: a.data,
        format: a.format,
        out,
        device,
        skip_seen: a.skip_seen,
        resident_scenes: a.resident_scenes,
    };
    actorcast_experiment::evaluate(&cfg)?;
    Ok(())
}
