//! `cargo xtask import`: dataset files and folders → one actorcast MCAP log per scenario, through the
//! same source module as the pipeline's `--data` (`actorcast_logs::source`).

use std::path::PathBuf;

use actorcast_logs::{Format, Importer, Outcome, list_sources};
use anyhow::{Context, bail};
use clap::builder::{PossibleValuesParser, TypedValueParser};

/// Import dataset scenarios into actorcast logs (`<OUT>/<scenario id>.mcap`).
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Read every input as this format (default: told by each file's name: `*.tfrecord*` WOMD,
    /// `*.mcap` actorcast logs, folders holding `scenario_*.parquet` Argoverse 2).
    #[arg(long, value_parser = PossibleValuesParser::new(Format::ALL.map(Format::id)).try_map(|s| s.parse::<Format>()))]
    pub format: Option<Format>,
    /// WOMD TFRecord files, AV2 scenario folders, MCAP logs, or folders holding any of them (searched
    /// four levels deep), formats mixed.
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// Output directory (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Fail when any scenario is bad instead of reporting it and keeping the good ones.
    #[arg(long)]
    pub strict: bool,
}

/// Runs the import.
pub fn run(args: Args) -> anyhow::Result<()> {
    let sources = list_sources(&args.inputs, args.format)?;
    let importer = Importer::new(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let bar = actorcast_experiment::progress_bar(sources.len() as u64, "import");
    let (mut written, mut bad, mut duplicates) = (0usize, Vec::<String>::new(), Vec::<String>::new());
    for src in &sources {
        for o in importer.import(src)? {
            match o {
                Outcome::Written(_) => written += 1,
                Outcome::Duplicate(m) => duplicates.push(m),
                Outcome::Bad(m) if args.strict => {
                    bar.abandon();
                    bail!("a bad scenario (--strict): {m}");
                }
                Outcome::Bad(m) => bad.push(m),
            }
        }
        bar.set_message(format!("{written} logs, {} bad", bad.len()));
        bar.inc(1);
    }
    bar.finish_and_clear();
    println!("wrote {written} logs from {} inputs to {}", sources.len(), args.out.display());
    for d in &duplicates {
        println!("skipped a duplicate: {d}");
    }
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
