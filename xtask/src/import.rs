//! `cargo xtask import`: dataset files → one actorcast MCAP log per scenario.

use std::path::{Path, PathBuf};

use actorcast_logs::tfrecord::{RecordError, TfRecordReader};
use actorcast_logs::{LogError, av2, log, womd};
use actorcast_scene::Scene;
use anyhow::{Context, bail};
use indicatif::{ProgressBar, ProgressStyle};

/// Input dataset format.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum Format {
    /// Waymo Open Motion Dataset `Scenario` TFRecord files (any number of scenarios per file).
    Womd,
    /// Argoverse 2 Motion Forecasting scenario directories (`scenario_*.parquet` + `log_map_archive_*.json`).
    Av2,
}

/// Import dataset scenarios into actorcast logs (`<OUT>/<scenario id>.mcap`).
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Input dataset format.
    #[arg(long, value_enum)]
    pub format: Format,
    /// WOMD TFRecord files or AV2 scenario directories.
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// Output directory (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Stop at the first bad scenario instead of reporting it and keeping the good ones.
    #[arg(long)]
    pub strict: bool,
}

/// File name of a scenario's log: the id with anything but `[A-Za-z0-9_.-]` replaced by `_`.
fn log_name(id: &str) -> String {
    let s: String = id.chars().map(|c| if c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.') { c } else { '_' }).collect();
    format!("{s}.mcap")
}

/// Streams the scenarios of one input to `out`: a WOMD file record by record (each scene written and
/// dropped before the next is read, so a shard of any size fits in memory), an AV2 folder as one
/// scene. Returns `(written, bad)`; with `strict` the first bad scenario is an error.
fn import_one(format: Format, input: &Path, out: &Path, strict: bool, bad: &mut Vec<String>) -> anyhow::Result<usize> {
    let mut written = 0;
    let mut keep = |scene: Result<Scene, LogError>, bad: &mut Vec<String>| -> anyhow::Result<()> {
        let result = scene.and_then(|s| log::write_scene(&out.join(log_name(&s.id)), &s, &[]));
        match result {
            Ok(()) => written += 1,
            Err(e) if strict => bail!("stopping at the first bad scenario (--strict): {e}"),
            Err(e) => bad.push(e.to_string()),
        }
        Ok(())
    };
    match format {
        Format::Womd => {
            let reader = match TfRecordReader::open(input) {
                Ok(r) => r,
                Err(e) => {
                    keep(Err(e), bad)?;
                    return Ok(written);
                }
            };
            for (index, rec) in reader {
                let scene = match rec {
                    Ok(payload) => womd::decode_scenario(&payload, input, index).map(|i| i.scene),
                    Err(RecordError::Fatal(e) | RecordError::Skip(e)) => Err(e),
                };
                keep(scene, bad)?;
            }
        }
        Format::Av2 => keep(av2::read_scenario(input), bad)?,
    }
    Ok(written)
}

/// Runs the import.
pub fn run(args: Args) -> anyhow::Result<()> {
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let bar = ProgressBar::new(args.inputs.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} inputs {msg} [{elapsed_precise}]")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let (mut written, mut bad) = (0usize, Vec::<String>::new());
    for input in &args.inputs {
        match import_one(args.format, input, &args.out, args.strict, &mut bad) {
            Ok(n) => written += n,
            Err(e) => {
                bar.abandon();
                return Err(e);
            }
        }
        bar.set_message(format!("{written} logs, {} bad", bad.len()));
        bar.inc(1);
    }
    bar.finish();
    println!("wrote {written} logs to {}", args.out.display());
    if !bad.is_empty() {
        println!("{} bad scenario(s) skipped:", bad.len());
        for b in &bad {
            println!("  {b}");
        }
    }
    if written == 0 && !bad.is_empty() {
        bail!("no scenario could be imported");
    }
    Ok(())
}
