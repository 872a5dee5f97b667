//! [`Collective`] on MPI (the `mpi` cargo feature): OpenMPI, MPICH or any MPI the `mpi` crate
//! (rsmpi) builds against, launched by `mpirun -np N …` or Slurm's `srun`.
//!
//! One thread of the process owns MPI (initialised there with `MPI_THREAD_FUNNELED`) and runs the
//! collectives it is sent; callers wait for each with a timeout. So a rank whose peer died or hangs
//! ends with a [`ZooError::Collective`] naming the operation and the timeout, never a hang. When
//! the launcher ends the job (a peer exited or was killed: `mpirun` then sends SIGTERM to the
//! others), a signal handler prints a named line for this rank, with what it was doing, before it
//! exits. Finished work stays: checkpoints are written atomically by rank 0, and the same command
//! with `--resume` continues from the latest on every rank.

use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender, channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use mpi::collective::SystemOperation;
use mpi::traits::{Communicator, CommunicatorCollectives, Root};

use super::collective::Collective;
use crate::error::ZooError;

/// Environment variables by which MPI launchers (OpenMPI's `mpirun`, MPICH's Hydra, Slurm's PMI-2
/// and PMIx) tell a process it is one rank of a job.
pub const LAUNCHER_VARIABLES: [&str; 4] = ["OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_RANK", "PMI_RANK"];

enum Job {
    F32(Vec<f32>),
    F64(Vec<f64>),
    Bytes(Vec<u8>),
    Stop,
}

enum Done {
    F32(Vec<f32>),
    F64(Vec<f64>),
    Bytes(Vec<u8>),
}

struct Channel {
    jobs: Sender<Job>,
    done: Receiver<Done>,
    /// Set once a call timed out: the MPI thread is stuck and must not be joined.
    broken: bool,
}

/// The MPI world of this process: rank, size and the collectives, run on MPI's own thread.
pub struct MpiWorld {
    rank: usize,
    size: usize,
    timeout: Duration,
    channel: Mutex<Channel>,
    thread: Mutex<Option<JoinHandle<()>>>,
    doing: Arc<Mutex<String>>,
}

impl MpiWorld {
    /// Whether a launcher started this process as a rank of a job ([`LAUNCHER_VARIABLES`]).
    pub fn launched() -> bool {
        LAUNCHER_VARIABLES.iter().any(|v| std::env::var_os(v).is_some())
    }

    /// Initialises MPI on a thread of its own. Each collective call waits at most `timeout` for the
    /// other ranks (choose it above the slowest step plus a checkpoint write).
    pub fn init(timeout: Duration) -> Result<Arc<Self>, ZooError> {
        let (jobs_tx, jobs_rx) = channel::<Job>();
        let (done_tx, done_rx) = channel::<Done>();
        let (ready_tx, ready_rx) = channel::<Result<(usize, usize), String>>();
        let thread = std::thread::Builder::new()
            .name("mpi".into())
            .spawn(move || mpi_thread(jobs_rx, done_tx, ready_tx))
            .map_err(|e| ZooError::Collective(format!("starting the MPI thread: {e}")))?;
        let (rank, size) = ready_rx
            .recv()
            .map_err(|_| ZooError::Collective("MPI initialisation ended the MPI thread".into()))?
            .map_err(ZooError::Collective)?;
        let doing = Arc::new(Mutex::new("starting".to_string()));
        install_signal_handler(rank, size, doing.clone())?;
        Ok(Arc::new(Self {
            rank,
            size,
            timeout,
            channel: Mutex::new(Channel { jobs: jobs_tx, done: done_rx, broken: false }),
            thread: Mutex::new(Some(thread)),
            doing,
        }))
    }

    /// Finalises MPI (`MPI_Finalize`, which waits for every rank): call it once, after the last
    /// collective, on success. After a failure, exit without it: the launcher then ends the job.
    pub fn finalize(&self) -> Result<(), ZooError> {
        let handle = {
            let ch = self.channel.lock().unwrap_or_else(|p| p.into_inner());
            if ch.broken {
                return Err(self.error("finalize", "an earlier collective timed out"));
            }
            let _ = ch.jobs.send(Job::Stop);
            self.thread.lock().unwrap_or_else(|p| p.into_inner()).take()
        };
        if let Some(h) = handle {
            h.join().map_err(|_| self.error("finalize", "the MPI thread panicked"))?;
        }
        Ok(())
    }

    fn error(&self, what: &str, reason: &str) -> ZooError {
        ZooError::Collective(format!("rank {} of {}: {what}: {reason}", self.rank, self.size))
    }

    fn call(&self, job: Job, what: &str) -> Result<Done, ZooError> {
        let mut ch = self.channel.lock().unwrap_or_else(|p| p.into_inner());
        if ch.broken {
            return Err(self.error(what, "an earlier collective timed out"));
        }
        *self.doing.lock().unwrap_or_else(|p| p.into_inner()) = format!("exchanging {what}");
        ch.jobs.send(job).map_err(|_| self.error(what, "the MPI thread has ended"))?;
        let out = match ch.done.recv_timeout(self.timeout) {
            Ok(d) => Ok(d),
            Err(RecvTimeoutError::Timeout) => {
                ch.broken = true;
                Err(self.error(
                    what,
                    &format!(
                        "no answer from the other ranks within {} s: a rank has died or hangs (the job cannot go on; \
                         the last checkpoint stays, and the same command with --resume continues from it)",
                        self.timeout.as_secs()
                    ),
                ))
            }
            Err(RecvTimeoutError::Disconnected) => Err(self.error(what, "the MPI thread has ended")),
        };
        *self.doing.lock().unwrap_or_else(|p| p.into_inner()) = format!("computing (after exchanging {what})");
        out
    }
}

impl Collective for MpiWorld {
    fn rank(&self) -> usize {
        self.rank
    }
    fn size(&self) -> usize {
        self.size
    }
    fn all_reduce_f32(&self, buf: &mut Vec<f32>, what: &str) -> Result<(), ZooError> {
        let len = buf.len();
        match self.call(Job::F32(std::mem::take(buf)), what)? {
            Done::F32(v) if v.len() == len => {
                *buf = v;
                Ok(())
            }
            _ => Err(self.error(what, "the MPI thread answered another request")),
        }
    }
    fn all_reduce_f64(&self, buf: &mut [f64], what: &str) -> Result<(), ZooError> {
        match self.call(Job::F64(buf.to_vec()), what)? {
            Done::F64(v) if v.len() == buf.len() => {
                buf.copy_from_slice(&v);
                Ok(())
            }
            _ => Err(self.error(what, "the MPI thread answered another request")),
        }
    }
    fn broadcast(&self, bytes: &mut Vec<u8>, what: &str) -> Result<(), ZooError> {
        match self.call(Job::Bytes(std::mem::take(bytes)), what)? {
            Done::Bytes(v) => {
                *bytes = v;
                Ok(())
            }
            _ => Err(self.error(what, "the MPI thread answered another request")),
        }
    }
}

/// MPI's thread: initialises MPI, reports rank and size, then runs collectives until `Stop` (then
/// `MPI_Finalize`, when the universe drops).
fn mpi_thread(jobs: Receiver<Job>, done: Sender<Done>, ready: Sender<Result<(usize, usize), String>>) {
    let Some((universe, _)) = mpi::initialize_with_threading(mpi::Threading::Funneled) else {
        let _ = ready.send(Err("MPI is initialised already in this process".into()));
        return;
    };
    let world = universe.world();
    let (rank, size) = (world.rank() as usize, world.size() as usize);
    if ready.send(Ok((rank, size))).is_err() {
        return;
    }
    let root = world.process_at_rank(0);
    while let Ok(job) = jobs.recv() {
        let out = match job {
            Job::F32(send) => {
                let mut recv = vec![0f32; send.len()];
                world.all_reduce_into(&send[..], &mut recv[..], SystemOperation::sum());
                Done::F32(recv)
            }
            Job::F64(send) => {
                let mut recv = vec![0f64; send.len()];
                world.all_reduce_into(&send[..], &mut recv[..], SystemOperation::sum());
                Done::F64(recv)
            }
            Job::Bytes(mut bytes) => {
                let mut len = bytes.len() as u64;
                root.broadcast_into(&mut len);
                bytes.resize(len as usize, 0);
                // Every rank knows the length now; an empty message is not sent (OpenMPI fails on
                // a zero-length broadcast of rsmpi's buffer).
                if len > 0 {
                    root.broadcast_into(&mut bytes[..]);
                }
                Done::Bytes(bytes)
            }
            Job::Stop => break,
        };
        if done.send(out).is_err() {
            break;
        }
    }
    drop(universe);
}

/// On SIGTERM, SIGINT or SIGHUP (what `mpirun` sends the other ranks when one fails, and what a
/// user's Ctrl-C or a lost terminal sends), one line naming this rank and what it was doing, then
/// exit with 128 + the signal.
fn install_signal_handler(rank: usize, size: usize, doing: Arc<Mutex<String>>) -> Result<(), ZooError> {
    use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};
    let mut signals = signal_hook::iterator::Signals::new([SIGTERM, SIGINT, SIGHUP])
        .map_err(|e| ZooError::Collective(format!("rank {rank} of {size}: installing the signal handler: {e}")))?;
    std::thread::Builder::new()
        .name("mpi-signals".into())
        .spawn(move || {
            if let Some(sig) = signals.forever().next() {
                let name = match sig {
                    SIGTERM => "SIGTERM",
                    SIGINT => "SIGINT",
                    _ => "SIGHUP",
                };
                let what = doing.lock().map(|d| d.clone()).unwrap_or_default();
                eprintln!(
                    "actorcast: rank {rank} of {size}: stopped by {name} while {what}: the job is ending (another rank \
                     failed, or the launcher was interrupted); the last checkpoint stays, and the same command with \
                     --resume continues from it"
                );
                std::process::exit(128 + sig);
            }
        })
        .map_err(|e| ZooError::Collective(format!("rank {rank} of {size}: starting the signal thread: {e}")))?;
    Ok(())
}
