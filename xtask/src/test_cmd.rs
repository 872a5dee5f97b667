//! `cargo xtask test`: what CI runs.

use std::process::Command;

use anyhow::{Context, bail};

/// Options of `cargo xtask test`.
#[derive(clap::Args)]
pub struct Args {
    /// Skip `cargo fmt --check` and clippy (with and without the zoo's `wgpu` feature); run the tests only.
    #[arg(long)]
    pub tests_only: bool,
}

fn cargo(args: &[&str]) -> anyhow::Result<()> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    eprintln!("+ cargo {}", args.join(" "));
    let status = Command::new(&cargo).args(args).status().with_context(|| format!("running {cargo}"))?;
    if !status.success() {
        bail!("`cargo {}` failed ({status})", args.join(" "));
    }
    Ok(())
}

/// Runs the checks in order and stops at the first failure.
pub fn run(a: Args) -> anyhow::Result<()> {
    if !a.tests_only {
        cargo(&["fmt", "--all", "--check"])?;
        cargo(&["clippy", "--release", "--workspace", "--all-targets", "--", "-D", "warnings"])?;
        // The GPU path (burn's wgpu backend, the rasterizer's wgpu device) compiled too, so it
        // cannot rot on CPU-only CI machines (≈ 2 minutes on 2 cores: the CPU build's checks are reused).
        cargo(&["clippy", "--release", "--workspace", "--all-targets", "--features", "actorcast-zoo/wgpu", "--", "-D", "warnings"])?;
    }
    cargo(&["test", "--release", "--workspace", "--no-fail-fast"])?;
    Ok(())
}
