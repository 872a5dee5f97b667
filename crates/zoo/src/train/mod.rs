//! Training (§4 Training): the loop ([`trainer`]), its settings and reports ([`config`]), checkpoints
//! with exact resume, fine-tuning an Eq. 5 model from an Eq. 2 one, the data path (samples → rasters →
//! host batches in prefetching workers; [`StreamedDataset`] reads scenes on demand through a bounded window), data-parallel steps over several devices, the losses, and the
//! one-pass Adam.

pub(crate) mod average;
pub(crate) mod checkpoint;
pub mod collective;
pub(crate) mod config;
pub(crate) mod data;
pub(crate) mod fine_tune;
pub mod loss;
#[cfg(feature = "mpi")]
pub mod mpi;
pub mod parallel;
pub(crate) mod stream;
pub(crate) mod trainer;

pub use actorcast_kernels::{FusedAdam, adam_optimizer};
pub use config::{SelectBy, SigmaInit, TrainConfig, TrainProgress, TrainReport, ValMetrics};
pub use data::{BatchSource, Dataset, Loader, epoch_batches, sequential_batches, spread_batches};
pub use stream::{SceneStore, StreamConfig, StreamedDataset};
pub use trainer::{optimizer_step, train, train_source, validate};
