//! `cargo xtask test`: what CI runs.

use std::process::Command;

use anyhow::{Context, bail};

/// Options of `cargo xtask test`.
#[derive(clap::Args)]
pub struct Args {
    /// Skip `cargo fmt --check`, the one-feature-set check (`cargo xtask features`) and clippy (the workspace, and the zoo without its `wgpu` feature); run the tests only.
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
        // Every build command resolves the workspace's one feature set (no second build of burn).
        crate::features::run(crate::features::Args { write: false })?;
        // The workspace build includes the GPU path (xtask and the benches enable the zoo's `wgpu`
        // feature), so burn's wgpu backend and the device-raster code are linted and tested here.
        cargo(&["clippy", "--release", "--workspace", "--all-targets", "--", "-D", "warnings"])?;
        // A downstream crate's default build of the zoo (CPU only) still compiles cleanly.
        cargo(&["clippy", "--release", "--package", "actorcast-zoo", "--lib", "--", "-D", "warnings"])?;
    }
    cargo(&["test", "--release", "--workspace", "--no-fail-fast"])?;
    Ok(())
}
