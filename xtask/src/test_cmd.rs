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

/// Runs the checks in order and stops at the first failure; the MPI tests last, where an MPI is
/// installed.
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
    mpi_tests(a.tests_only)
}

/// Whether `mpirun` and `mpicc` (an MPI with its compiler wrapper, which the `mpi` crate's build
/// asks for its flags) are on the search path `path`.
fn mpi_installed(path: Option<&std::ffi::OsStr>) -> bool {
    let found = |tool: &str| path.is_some_and(|paths| std::env::split_paths(paths).any(|d| d.join(tool).is_file()));
    found("mpirun") && found("mpicc")
}

/// The features that build the MPI path: the zoo's collective and `xtask train` under `mpirun`.
const MPI_FEATURES: &str = "actorcast-zoo/mpi,actorcast-xtask/mpi";

/// With an MPI installed (`mpirun` and `mpicc` on PATH), lints the MPI path and runs the 2-rank
/// tests (`crates/zoo/tests/mpi.rs`, `xtask/tests/train_mpi.rs`); without one, says so and passes:
/// the default build needs no MPI.
fn mpi_tests(tests_only: bool) -> anyhow::Result<()> {
    if !mpi_installed(std::env::var_os("PATH").as_deref()) {
        eprintln!(
            "skipping the MPI tests: no `mpirun` and `mpicc` on PATH (Debian: apt-get install openmpi-bin libopenmpi-dev libclang-dev)"
        );
        return Ok(());
    }
    let packages = ["--package", "actorcast-zoo", "--package", "actorcast-xtask", "--features", MPI_FEATURES];
    if !tests_only {
        let mut args = vec!["clippy", "--release"];
        args.extend(packages);
        args.extend(["--lib", "--bins", "--test", "mpi", "--test", "train_mpi", "--", "-D", "warnings"]);
        cargo(&args)?;
    }
    let mut args = vec!["test", "--release"];
    args.extend(packages);
    args.extend(["--test", "mpi", "--test", "train_mpi"]);
    cargo(&args)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_mpi_tests_need_mpirun_and_mpicc_on_the_path() {
        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        let path = std::env::join_paths([dir.path()]).unwrap_or_else(|e| panic!("{e}"));
        assert!(!mpi_installed(None));
        assert!(!mpi_installed(Some(&path)), "an empty folder has no MPI");
        std::fs::write(dir.path().join("mpirun"), "").unwrap_or_else(|e| panic!("{e}"));
        assert!(!mpi_installed(Some(&path)), "mpirun without mpicc cannot build the mpi crate");
        std::fs::write(dir.path().join("mpicc"), "").unwrap_or_else(|e| panic!("{e}"));
        assert!(mpi_installed(Some(&path)));
    }
}
