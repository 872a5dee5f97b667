//! Training across processes (§4 Training: the paper ran synchronous data parallelism on 16 GPUs
//! with Horovod). Every process ("rank") of a job runs the same training loop on its own share of
//! every step's batch and the ranks meet in one collective a step: the element-wise sum of their
//! gradients (an all-reduce), after which every rank takes the same optimizer step, so the weights
//! never diverge and no parameter broadcast is needed.
//!
//! [`Collective`] is that seam. [`SingleProcess`] is the default (one rank, nothing exchanged); with
//! the `mpi` cargo feature, [`crate::mpi::MpiWorld`] runs it on MPI (`mpirun`, `srun`), the engine
//! Horovod itself runs on. The trainer reads the process's collective from [`world`]: a program
//! launched under MPI installs one with [`set_world`] at start-up, before it trains.
//!
//! What the trainer does with N ranks (and D local devices on each):
//! - the global batch is `batch_size × D × N`; epoch order is the seeded shuffle of one process;
//!   rank r takes the r-th contiguous slice of every batch ([`rank_slice`], the split
//!   [`crate::HostBatch::split`] makes over local devices), so only its own rasters are rendered;
//! - each replica's loss is weighted by its share of the *global* batch and its dropout masks are
//!   seeded by its global replica index `r × D + i`: N ranks of one device compute exactly what
//!   one process with N replicas does, and their summed gradients equal it (bit for bit with two
//!   ranks, where a sum has one order; to rounding beyond);
//! - validation batches are dealt round-robin to the ranks and the sums are all-reduced;
//! - rank 0 alone writes checkpoints, the model and the report (a rank given an output folder of
//!   its own writes its copy of the model and report there); a resumed job reads rank 0's latest
//!   checkpoint on every rank (its path is broadcast).

use std::sync::{Arc, OnceLock};

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};

use crate::error::ZooError;
use crate::models::TrajectoryNet;

/// The collective operations a data-parallel job needs, between the ranks of one job.
///
/// Every rank must call the same operations in the same order with buffers of the same length
/// (the trainer does). Implementations end a call that cannot complete (a rank died, the network
/// failed) with an error naming the operation, never a hang.
pub trait Collective: Send + Sync {
    /// This process's rank, `0..size()`.
    fn rank(&self) -> usize;
    /// The number of ranks in the job.
    fn size(&self) -> usize;
    /// Replaces `buf` with the element-wise sum of every rank's `buf`. `what` names the exchange in
    /// errors (e.g. "the gradients of step 12"). The buffer is owned, so an implementation can hand
    /// a step's gradients (megabytes) to its transport and back without copying them.
    fn all_reduce_f32(&self, buf: &mut Vec<f32>, what: &str) -> Result<(), ZooError>;
    /// [`Collective::all_reduce_f32`] for `f64` (losses and metric sums).
    fn all_reduce_f64(&self, buf: &mut [f64], what: &str) -> Result<(), ZooError>;
    /// Replaces `bytes` on every rank with rank 0's.
    fn broadcast(&self, bytes: &mut Vec<u8>, what: &str) -> Result<(), ZooError>;
}

/// One process, one rank: every collective is the identity.
#[derive(Debug, Clone, Copy, Default)]
pub struct SingleProcess;

impl Collective for SingleProcess {
    fn rank(&self) -> usize {
        0
    }
    fn size(&self) -> usize {
        1
    }
    fn all_reduce_f32(&self, _: &mut Vec<f32>, _: &str) -> Result<(), ZooError> {
        Ok(())
    }
    fn all_reduce_f64(&self, _: &mut [f64], _: &str) -> Result<(), ZooError> {
        Ok(())
    }
    fn broadcast(&self, _: &mut Vec<u8>, _: &str) -> Result<(), ZooError> {
        Ok(())
    }
}

static WORLD: OnceLock<Arc<dyn Collective>> = OnceLock::new();

/// Installs the process's collective (once, before training). Fails if one is installed already.
pub fn set_world(world: Arc<dyn Collective>) -> Result<(), ZooError> {
    let (rank, size) = (world.rank(), world.size());
    WORLD.set(world).map_err(|_| ZooError::Collective(format!("rank {rank} of {size}: a collective is installed already")))
}

/// The process's collective: the one [`set_world`] installed, else [`SingleProcess`].
pub fn world() -> Arc<dyn Collective> {
    WORLD.get().cloned().unwrap_or_else(|| Arc::new(SingleProcess))
}

/// Rank `rank`'s contiguous share of a batch of `indices` split over `size` ranks: the chunks
/// [`crate::HostBatch::split`] makes (⌈n / size⌉ each, the last ones shorter or empty).
pub fn rank_slice(indices: &[usize], rank: usize, size: usize) -> &[usize] {
    &indices[rank_range(indices.len(), rank, size)]
}

/// The positions in a batch of `len` samples that [`rank_slice`] gives rank `rank` of `size`.
pub fn rank_range(len: usize, rank: usize, size: usize) -> std::ops::Range<usize> {
    let per = len.div_ceil(size.max(1)).max(1);
    (rank * per).min(len)..((rank + 1) * per).min(len)
}

/// Sums one step's gradients and loss over every rank of `world`: every rank gets the same
/// gradients back, so the same optimizer step follows. A one-rank world returns them untouched.
pub(crate) fn all_reduce_step(
    world: &dyn Collective,
    net: &TrajectoryNet,
    grads: GradientsParams,
    loss: f64,
    iteration: u64,
) -> Result<(GradientsParams, f64), ZooError> {
    if world.size() == 1 {
        return Ok((grads, loss));
    }
    let mut flat = Flatten { grads, values: Vec::new(), device: None, error: None };
    net.visit(&mut flat);
    if let Some(e) = flat.error {
        return Err(e);
    }
    let Flatten { grads, mut values, device, .. } = flat;
    // The loss and the gradient length first: ranks whose networks differ end here, named, instead
    // of in an all-reduce of mismatched lengths.
    let mut head = [loss, values.len() as f64];
    world.all_reduce_f64(&mut head, &format!("the loss of step {}", iteration + 1))?;
    let expected = values.len() as f64 * world.size() as f64;
    if head[1] != expected {
        return Err(ZooError::Collective(format!(
            "rank {} of {}: step {}: the ranks' gradients differ in length ({} values here, {} over all ranks): \
             every rank must train the same model",
            world.rank(),
            world.size(),
            iteration + 1,
            values.len(),
            head[1]
        )));
    }
    world.all_reduce_f32(&mut values, &format!("the gradients of step {}", iteration + 1))?;
    let Some(device) = device else {
        return Ok((grads, head[0]));
    };
    let mut rebuild = Rebuild { grads, values: &values, at: 0, device };
    net.visit(&mut rebuild);
    Ok((rebuild.grads, head[0]))
}

/// Moves every float parameter's gradient out of `grads` into one flat buffer, in visiting order.
struct Flatten {
    grads: GradientsParams,
    values: Vec<f32>,
    device: Option<Device>,
    error: Option<ZooError>,
}

impl ModuleVisitor for Flatten {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if self.error.is_some() {
            return;
        }
        // Kept in place: `Rebuild` replaces it with the summed values.
        let Some(g) = self.grads.get::<D>(param.id) else {
            return;
        };
        self.device.get_or_insert_with(|| g.device());
        match g.into_data().try_to_vec::<f32>() {
            Ok(v) => self.values.extend_from_slice(&v),
            Err(e) => self.error = Some(ZooError::Output(format!("reading a gradient for the all-reduce: {e:?}"))),
        }
    }
}

/// Writes the summed buffer back into `grads`, parameter by parameter, in the order of [`Flatten`].
struct Rebuild<'a> {
    grads: GradientsParams,
    values: &'a [f32],
    at: usize,
    device: Device,
}

impl ModuleVisitor for Rebuild<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let Some(g) = self.grads.get::<D>(param.id) else {
            return;
        };
        let shape = g.shape();
        let n = shape.num_elements();
        let summed = Tensor::<D>::from_data(TensorData::new(self.values[self.at..self.at + n].to_vec(), shape), &self.device);
        self.at += n;
        self.grads.register::<D>(param.id, summed);
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::batch::to_tensors;
    use crate::models::DropoutMode;
    use crate::train::loss;
    use crate::train::parallel::tests::{batch, mnv2_quarter};

    /// `n` ranks that all hold what this one holds: a sum is `n ×` the value.
    struct Copies(usize);

    impl Collective for Copies {
        fn rank(&self) -> usize {
            0
        }
        fn size(&self) -> usize {
            self.0
        }
        fn all_reduce_f32(&self, buf: &mut Vec<f32>, _: &str) -> Result<(), ZooError> {
            buf.iter_mut().for_each(|v| *v *= self.0 as f32);
            Ok(())
        }
        fn all_reduce_f64(&self, buf: &mut [f64], _: &str) -> Result<(), ZooError> {
            buf.iter_mut().for_each(|v| *v *= self.0 as f64);
            Ok(())
        }
        fn broadcast(&self, _: &mut Vec<u8>, _: &str) -> Result<(), ZooError> {
            Ok(())
        }
    }

    #[test]
    fn a_step_all_reduce_sums_every_gradient_and_the_loss() {
        let dev = Device::flex().autodiff();
        let cfg = mnv2_quarter(16);
        let net = cfg.init(&dev);
        let (image, state, target) = to_tensors(&batch(2, 32, cfg.horizon), &dev);
        let l = loss::loss(&net.forward(image, state, DropoutMode::Off), target);
        let grads = GradientsParams::from_grads(l.backward(), &net);
        let n = grads.len();
        let w = net.fc.weight.id;
        let before: Tensor<2> = grads.get(w).unwrap();
        let (summed, loss) = all_reduce_step(&Copies(3), &net, grads, 1.25, 0).unwrap();
        assert_eq!(loss, 3.75);
        assert_eq!(summed.len(), n, "every gradient comes back");
        let after: Tensor<2> = summed.get(w).unwrap();
        let (b, a) = (before.into_data().try_to_vec::<f32>().unwrap(), after.into_data().try_to_vec::<f32>().unwrap());
        assert!(b.iter().any(|&v| v != 0.0));
        assert!(b.iter().zip(&a).all(|(x, y)| x * 3.0 == *y), "the FC weight's gradient is not summed");
    }

    #[test]
    fn rank_slices_are_the_host_batch_split() {
        let idx: Vec<usize> = (10..17).collect();
        let parts: Vec<&[usize]> = (0..3).map(|r| rank_slice(&idx, r, 3)).collect();
        assert_eq!(parts, vec![&[10, 11, 12][..], &[13, 14, 15][..], &[16][..]]);
        assert_eq!(rank_slice(&idx, 0, 1), &idx[..]);
        // More ranks than samples: the last ranks get none.
        assert!(rank_slice(&[1, 2], 2, 3).is_empty());
        assert_eq!((0..3).map(|r| rank_range(7, r, 3)).collect::<Vec<_>>(), vec![0..3, 3..6, 6..7]);
        let mut hb = crate::HostBatch::default();
        hb.reset(7, 1, 1, 3);
        let lens: Vec<usize> = hb.split(3).iter().map(|b| b.len).collect();
        assert_eq!(lens, parts.iter().map(|p| p.len()).collect::<Vec<_>>());
    }

    #[test]
    fn a_single_process_world_is_the_identity() {
        let w = world();
        assert_eq!((w.rank(), w.size()), (0, 1));
        let mut v = vec![1.5f32, -2.0];
        w.all_reduce_f32(&mut v, "test").unwrap();
        assert_eq!(v, vec![1.5, -2.0]);
        let mut b = b"path".to_vec();
        w.broadcast(&mut b, "test").unwrap();
        assert_eq!(b, b"path");
    }
}
