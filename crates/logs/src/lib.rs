//! # actorcast-logs
//!
//! Every file format of actorcast lives here (see `docs/crates/logs.md`):
//!
//! * [`av2`]: Argoverse 2 Motion Forecasting scenario directories (parquet + map JSON) → `Scene`.
//! * [`womd`]: Waymo Open Motion Dataset `Scenario` TFRecords → [`actorcast_scene::Scene`].
//! * [`log`]: the actorcast log (MCAP, protobuf with embedded descriptors, zstd chunks, indexes) and
//!   its Foxglove views; [`log::write_scene`] / [`log::read_scene`] round-trip a scene exactly.
//! * [`tfrecord`]: the TFRecord framing (masked CRC-32C checked).
//!
//! Importers never leak a dataset's own types: everything comes out as `actorcast-scene` types, and
//! every bad input is an [`LogError`] naming the file, the record and the field.

pub mod av2;
mod error;
pub mod log;
pub mod source;
pub mod tfrecord;
pub mod womd;

pub use error::LogError;
pub use log::{LogReader, LogWriter, PredictionSet, read_scene, write_scene};
pub use source::{Format, Importer, Outcome, Source, list_sources, log_file_name};
