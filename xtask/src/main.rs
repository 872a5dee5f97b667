//! `cargo xtask`: the actorcast command line. Every subcommand wires library calls together; the
//! work itself lives in the crates (see `docs/ARCHITECTURE.md`).

use clap::{Parser, Subcommand};

mod test_cmd;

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
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Test(a) => test_cmd::run(a),
    }
}
