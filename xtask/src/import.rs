//! `cargo xtask import`: dataset files → one actorcast MCAP log per scenario.

use std::path::{Path, PathBuf};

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

fn scenes_of(format: Format, input: &Path, strict: bool) -> (Vec<Scene>, Vec<LogError>) {
    match format {
        Format::Womd if strict => match womd::read_tfrecord(input) {
            Ok(s) => (s, Vec::new()),
            Err(e) => (Vec::new(), vec![e]),
        },
        Format::Womd => womd::read_tfrecord_lenient(input),
        Format::Av2 => match av2::read_scenario(input) {
            Ok(s) => (vec![s], Vec::new()),
            Err(e) => (Vec::new(), vec![e]),
        },
    }
}

/// Runs the import.
pub fn run(args: Args) -> anyhow::Result<()> {
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let bar = ProgressBar::new(args.inputs.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} inputs {msg} [{elapsed_precise}]")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let (mut written, mut bad) = (0usize, Vec::new());
    for input in &args.inputs {
        let (scenes, errs) = scenes_of(args.format, input, args.strict);
        if args.strict
            && let Some(e) = errs.first()
        {
            bar.abandon();
            bail!("stopping at the first bad scenario (--strict): {e}");
        }
        bad.extend(errs.iter().map(|e| e.to_string()));
        for s in scenes {
            let path = args.out.join(log_name(&s.id));
            match log::write_scene(&path, &s, &[]) {
                Ok(()) => written += 1,
                Err(e) if args.strict => {
                    bar.abandon();
                    bail!("stopping at the first bad scenario (--strict): {e}");
                }
                Err(e) => bad.push(e.to_string()),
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
