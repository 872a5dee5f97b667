//! Multi-process jobs: `mpirun -np N actorcast-xtask train …` (a build with `--features mpi`).
//! Each process is one rank of an MPI world ([`actorcast_zoo::collective`]); without the feature, a
//! process a launcher started as one of several ranks refuses to run, instead of training alone
//! beside the others and overwriting their output.

use anyhow::bail;

#[cfg(feature = "mpi")]
/// How long a rank waits in one collective for the others before it names the failure and stops
/// (seconds; `ACTORCAST_COLLECTIVE_TIMEOUT_S`): above the slowest step plus a checkpoint write.
pub const DEFAULT_TIMEOUT_S: u64 = 600;

/// The rank count a launcher gave this process (OpenMPI's `mpirun`; MPICH's Hydra and Slurm's
/// PMI-2 `srun`), if any.
#[cfg_attr(feature = "mpi", allow(dead_code))]
fn launched_size() -> Option<usize> {
    ["OMPI_COMM_WORLD_SIZE", "PMI_SIZE"].iter().find_map(|v| std::env::var(v).ok()?.parse().ok())
}

/// The process's MPI world, joined when a launcher started it (`None` for a plain run).
pub struct Ranks {
    #[cfg(feature = "mpi")]
    world: Option<std::sync::Arc<actorcast_zoo::mpi::MpiWorld>>,
}

impl Ranks {
    /// Joins the MPI world when a launcher started this process (and installs it as the trainer's
    /// collective), or refuses a multi-rank launch of a build without MPI.
    pub fn join(command: &str) -> anyhow::Result<Self> {
        #[cfg(feature = "mpi")]
        {
            use actorcast_zoo::mpi::MpiWorld;
            if !MpiWorld::launched() {
                return Ok(Self { world: None });
            }
            let timeout = match std::env::var("ACTORCAST_COLLECTIVE_TIMEOUT_S") {
                Ok(v) => v.parse().map_err(|_| anyhow::anyhow!("ACTORCAST_COLLECTIVE_TIMEOUT_S={v}: expected whole seconds"))?,
                Err(_) => DEFAULT_TIMEOUT_S,
            };
            let world = MpiWorld::init(std::time::Duration::from_secs(timeout))?;
            use actorcast_zoo::collective::Collective;
            if world.size() > 1 && !matches!(command, "train" | "pipeline") {
                bail!(
                    "rank {} of {}: `{command}` runs in one process; of the commands only `train` and `pipeline` run \
                     across ranks (mpirun -np N actorcast-xtask train …)",
                    world.rank(),
                    world.size()
                );
            }
            actorcast_zoo::collective::set_world(world.clone())?;
            Ok(Self { world: Some(world) })
        }
        #[cfg(not(feature = "mpi"))]
        {
            if let Some(n) = launched_size().filter(|&n| n > 1) {
                bail!(
                    "this process is one of {n} ranks started by an MPI launcher, but actorcast-xtask was built without \
                     MPI: build it with `cargo build --release -p actorcast-xtask --features mpi` and launch that binary \
                     (`{command}` would otherwise run {n} times side by side)"
                );
            }
            Ok(Self {})
        }
    }

    /// Ends the MPI world after a successful command (`MPI_Finalize`). After a failure the process
    /// exits without it, and the launcher ends the other ranks.
    pub fn finish(self) -> anyhow::Result<()> {
        #[cfg(feature = "mpi")]
        if let Some(w) = self.world {
            w.finalize()?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plain_process_is_rank_zero_of_one() {
        // The test runner is not started by a launcher.
        if launched_size().is_some() {
            return;
        }
        let r = Ranks::join("train").unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(actorcast_zoo::collective::world().rank(), 0);
        assert!(r.finish().is_ok());
    }
}
