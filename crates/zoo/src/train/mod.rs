//! Training (§4 Training): the loop, checkpoints and fine-tuning ([`trainer`]), the data path
//! (samples → rasters → host batches in prefetching workers), data-parallel steps over several
//! devices, the losses, and the one-pass Adam.

pub(crate) mod adam;
pub(crate) mod data;
pub mod loss;
pub mod parallel;
pub(crate) mod trainer;

pub use adam::{FusedAdam, adam_optimizer};
pub use data::{BatchSource, Dataset, HostBatch, Loader, epoch_batches, render_batch, render_inputs, scaled_state, sequential_batches};
pub use trainer::{SelectBy, SigmaInit, TrainConfig, TrainProgress, TrainReport, ValMetrics, train, train_source, validate};
