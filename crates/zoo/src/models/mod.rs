//! The networks: the four base CNNs of §4 ([`backbone`]), the full [`TrajectoryNet`] (features ‖
//! state → FC → output layer or LSTM decoder) and its serialisable [`ModelConfig`].

pub mod backbone;
pub(crate) mod config;
pub(crate) mod trajectory;

pub use backbone::Features;
pub use config::{Backbone, Decoder, LossKind, ModelConfig, Scales, SigmaKind};
pub use trajectory::{DecoderNet, DropoutMode, LstmDecoder, NetOutput, TrajectoryNet};
