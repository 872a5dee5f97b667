//! # actorcast-logs
//!
//! Every file format of actorcast lives here (see `docs/crates/logs.md`):
//!
//! * [`womd`]: Waymo Open Motion Dataset `Scenario` TFRecords → [`actorcast_scene::Scene`].
//! * [`tfrecord`]: the TFRecord framing (masked CRC-32C checked).
//!
//! Importers never leak a dataset's own types: everything comes out as `actorcast-scene` types, and
//! every bad input is an [`LogError`] naming the file, the record and the field.

mod error;
pub mod tfrecord;
pub mod womd;

pub use error::LogError;
