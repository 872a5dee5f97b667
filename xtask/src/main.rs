//! `cargo xtask`: the actorcast command line. Every subcommand wires library calls together; the
//! work itself lives in the crates (see `docs/ARCHITECTURE.md`).

use clap::{Parser, Subcommand};

mod bench;
mod evaluate;
mod features;
mod gpu_check;
mod import;
mod inspect;
mod pipeline;
mod predict;
mod ranks;
mod raster;
mod simulate;
mod test_cmd;
mod train;

/// actorcast: uncertainty-aware short-term motion prediction of traffic actors (Djuric et al. 2020).
#[derive(Parser)]
#[command(name = "cargo xtask", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Format check, clippy (warnings are errors) and every test, as CI runs them.
    Test(test_cmd::Args),
    /// Check that every build command (xtask, tests of one crate, benches) resolves the workspace's one feature set.
    Features(features::Args),
    /// The paper's experiment end to end: simulate, train, evaluate, report (default preset: quick).
    Pipeline(pipeline::Args),
    /// Score trained models and every baseline on any logs, with no training (scenes a model has seen are refused).
    Evaluate(evaluate::Args),
    /// Replay logs frame by frame through the onboard forecaster (a model or a baseline); write them with `/predictions`.
    Predict(predict::Args),
    /// Import WOMD TFRecords or AV2 scenario directories into actorcast MCAP logs (one per scenario).
    Import(import::Args),
    /// Show a log's topics, message counts, time span and map summary.
    Inspect(inspect::Args),
    /// Simulate the built-in urban traffic world into MCAP logs (`--png` top views, `--stats` realism figures).
    Simulate(simulate::Args),
    /// Render the paper's rasters (§3.1.1) of one time step of a log as PNGs plus a contact sheet.
    Raster(raster::Args),
    /// Train one network of the zoo (backbone, decoder, loss) on simulated scenes; resumable checkpoints; across processes under `mpirun` (`--features mpi`).
    Train(train::Args),
    /// Check the GPU path on the adapter wgpu finds: adapter, rasters/s, training samples/s, loss vs CPU, frame latency.
    GpuCheck(gpu_check::Args),
    /// Benchmark suite: figures + reference workload → target/bench/<sha>.json; --compare, --history, --peers.
    Bench(bench::Args),
}

impl Command {
    /// The subcommand as typed.
    fn name(&self) -> &'static str {
        match self {
            Command::Test(_) => "test",
            Command::Features(_) => "features",
            Command::Pipeline(_) => "pipeline",
            Command::Evaluate(_) => "evaluate",
            Command::Predict(_) => "predict",
            Command::Import(_) => "import",
            Command::Inspect(_) => "inspect",
            Command::Simulate(_) => "simulate",
            Command::Raster(_) => "raster",
            Command::Train(_) => "train",
            Command::GpuCheck(_) => "gpu-check",
            Command::Bench(_) => "bench",
        }
    }
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    // Training keeps its buffers in the process instead of re-faulting them every step.
    actorcast_zoo::tune_allocator_for_training();
    let ranks = ranks::Ranks::join(cli.command.name())?;
    let result = match cli.command {
        Command::Test(a) => test_cmd::run(a),
        Command::Features(a) => features::run(a),
        Command::Pipeline(a) => pipeline::run(a),
        Command::Evaluate(a) => evaluate::run(a),
        Command::Predict(a) => predict::run(a),
        Command::Import(a) => import::run(a),
        Command::Inspect(a) => inspect::run(a),
        Command::Simulate(a) => simulate::run(a),
        Command::Train(a) => train::run(a),
        Command::Raster(a) => raster::run(a),
        Command::Bench(a) => bench::run(a),
        Command::GpuCheck(a) => gpu_check::run(a),
    };
    result?;
    ranks.finish()
}
