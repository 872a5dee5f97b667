//! The networks: the four base CNNs of §4 (one file each), the blocks they share, the [`Features`]
//! enum that dispatches between them, and the full [`TrajectoryNet`] (features ‖ state → FC → output
//! layer or LSTM decoder) with its serialisable [`ModelConfig`].
//!
//! Their convs, FC layers and batch norms run on the CPU kernels of [`actorcast_kernels`].

pub(crate) mod alexnet;
pub(crate) mod bottleneck;
pub(crate) mod config;
pub(crate) mod conv_bn;
pub(crate) mod features;
pub(crate) mod inverted_residual;
pub(crate) mod layers;
pub(crate) mod lstm;
pub(crate) mod mobilenet_v2;
pub(crate) mod resnet;
pub(crate) mod trajectory;
pub(crate) mod vgg;

pub use alexnet::{AlexNet, AlexNetConfig};
pub use bottleneck::{Bottleneck, BottleneckConfig};
pub use config::{Backbone, Decoder, LossKind, ModelConfig, Scales, SigmaKind};
pub use conv_bn::{ConvBn, ConvBnConfig};
pub use features::{Features, FeaturesConfig, INFER_MICRO_PIXELS, min_raster_size};
pub use inverted_residual::{InvertedResidual, InvertedResidualConfig};
pub use layers::{Dropout, trainable_params};
pub use lstm::{LstmDecoder, LstmDecoderConfig};
pub use mobilenet_v2::{MobileNetV2, MobileNetV2Config, make_divisible};
pub use resnet::{ResNet50, ResNet50Config};
pub use trajectory::{DecoderNet, DropoutMode, NetOutput, TrajectoryNet};
pub use vgg::{Vgg19, Vgg19Config};
