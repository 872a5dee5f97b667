//! # actorcast-zoo
//!
//! The networks of Djuric et al., "Uncertainty-aware Short-term Motion Prediction of Traffic Actors for
//! Autonomous Driving" (WACV 2020), in Burn 0.22, and everything to train and inspect them:
//!
//! * [`Features`]: the four base CNNs of §4 — AlexNet, VGG-19, ResNet-50 (v1.5 bottlenecks),
//!   MobileNet-v2 (inverted residuals, ReLU6, width multiplier) — usable at any raster size.
//! * [`TrajectoryNet`]: §3.3 / Fig. 2: base CNN ‖ 3-D state (velocity, acceleration, heading change
//!   rate) → FC 4,096 → output layer of 2H (Eq. 2) or 3H (Eq. 5); or Fig. 3: the LSTM(128) decoder.
//! * [`loss`]: Eq. 2 (mean squared displacement) and Eq. 5 (half-normal NLL, σ̂ via a stable softplus
//!   with a floor).
//! * [`train`] / [`train_source`]: Adam, 10⁻⁴ × 0.9 every 20,000 iterations, batch 64; rasters rendered
//!   on the fly by [`actorcast_raster::CpuRasterizer`] in prefetching workers; atomic checkpoints with
//!   exact resume; validation; early stopping; fine-tuning an Eq. 5 model from an Eq. 2 one.
//! * [`TrainedModel`]: `model.json` + `weights.bpk` (+ an optional `calibration.json`, a σ̂
//!   recalibration applied to every prediction; [`save_calibration`]), loadable without the training
//!   code; implements [`actorcast_scene::Predictor`].
//! * [`analysis`]: MC dropout (epistemic variance) and occlusion sensitivity (§4 case studies).
//!
//! Everything runs on burn's pure-Rust CPU backend (`Device::flex()`) by default; features `wgpu`
//! and `cuda` add those devices ([`DeviceKind`]).

mod batch;
mod device;
mod error;
mod infer;
mod model_dir;
mod models;
mod seed;
mod train;

pub mod backbone {
    //! The four base CNNs of §4, faithful to their original layer tables (as torchvision implements
    //! them), usable at any raster size: AlexNet and VGG-19 end in adaptive average pooling (6 × 6 and
    //! 7 × 7, as torchvision) before flattening; ResNet-50 and MobileNet-v2 end in global average pooling.
    //!
    //! Every backbone maps `[N, 3, n, n]` (RGB in [0, 1]) to `[N, F]` features, `F` =
    //! [`Features::out_features`]. Defined under `src/models/` (one file per network and per block).
    //!
    //! Networks and blocks are built as burn's own layers are, from a config with `init(device)`:
    //! [`FeaturesConfig`] (a backbone and its width) and each network's ([`AlexNetConfig`],
    //! [`Vgg19Config`], [`ResNet50Config`], [`MobileNetV2Config`]); the blocks' [`BottleneckConfig`],
    //! [`InvertedResidualConfig`], [`ConvBnConfig`] and the convs' [`SquareConvConfig`]. The whole
    //! network is [`ModelConfig::init`](crate::ModelConfig::init).

    pub use crate::models::{
        AlexNet, AlexNetConfig, Bottleneck, BottleneckConfig, ConvBn, ConvBnConfig, Features, FeaturesConfig, INFER_MICRO_PIXELS,
        InvertedResidual, InvertedResidualConfig, MobileNetV2, MobileNetV2Config, ResNet50, ResNet50Config, Vgg19, Vgg19Config,
        make_divisible, min_raster_size, trainable_params,
    };
    pub use actorcast_kernels::{SquareConvConfig, relu6};
}
pub use infer::analysis;
#[cfg(feature = "wgpu")]
pub use infer::gpu;
#[cfg(feature = "mpi")]
pub use train::mpi;
pub use train::{collective, loss, parallel};

pub use actorcast_kernels::{on_cpu_pool, tune_allocator_for_training};
pub use batch::{HostBatch, render_batch, render_batch_turned, render_inputs, scaled_state};
pub use device::DeviceKind;
pub use error::ZooError;
pub use infer::{
    BatchPrediction, MC_DROPOUT_SEED, McDropout, OcclusionMap, TrainedModel, add_epistemic, mc_dropout, mc_dropout_seeded,
    occlusion_sensitivity, predict_total_uncertainty, render_occlusion_png,
};
pub use model_dir::{CALIBRATION_FILE, CONFIG_FILE, WEIGHTS_FILE, save_calibration, save_model_dir};
pub use models::{
    Backbone, Decoder, DecoderNet, Dropout, DropoutMode, Features, LossKind, LstmDecoder, LstmDecoderConfig, ModelConfig, NetOutput,
    Scales, SigmaKind, TrajectoryNet,
};
pub use train::{
    BatchSource, Dataset, FusedAdam, Loader, SceneStore, SelectBy, SigmaInit, StreamConfig, StreamedDataset, TrainConfig, TrainProgress,
    TrainReport, ValMetrics, adam_optimizer, epoch_batches, optimizer_step, sequential_batches, spread_batches, train, train_source,
    validate,
};

/// Re-exported so callers name devices and tensors with the same burn version.
pub use burn;
