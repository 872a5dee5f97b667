use thiserror::Error;

/// What went wrong while configuring or rendering rasters.
#[derive(Debug, Error)]
pub enum RasterError {
    /// A [`RasterConfig`](crate::RasterConfig) field is out of range.
    #[error("raster config: field `{field}`: {reason}")]
    Config {
        /// The offending field.
        field: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// A render target names no drawable actor.
    #[error("raster target {index} (track {track_index}, step {step}) in scene {scene}: {reason}")]
    Target {
        /// Position of the target in the slice passed to `render`.
        index: usize,
        /// The target's track index.
        track_index: usize,
        /// The target's grid step.
        step: usize,
        /// The scene id.
        scene: String,
        /// What is wrong (no such track, actor absent at the step, non-finite state …).
        reason: String,
    },
    /// An output slice or batch has the wrong size.
    #[error("raster output: {what}: expected {expected} bytes, got {got}")]
    Buffer {
        /// Which buffer.
        what: &'static str,
        /// Required length.
        expected: usize,
        /// Given length.
        got: usize,
    },
    /// A [`PreparedMap`](crate::PreparedMap) was built with other line widths than the rasterizer's config.
    #[error("prepared map was built for line widths {map_px:?} px but the rasterizer draws {cfg_px:?} px; rebuild it with this config")]
    MapConfig {
        /// (boundary, centerline) widths the map was prepared with, px.
        map_px: (f64, f64),
        /// (boundary, centerline) widths of the rasterizer's config, px.
        cfg_px: (f64, f64),
    },
    /// A raster index past the end of a batch.
    #[error("raster {index} out of range: the batch holds {len}")]
    Index {
        /// Requested index.
        index: usize,
        /// Batch length.
        len: usize,
    },
    /// PNG encoding failed.
    #[error("PNG encoding: {0}")]
    Png(String),
    /// No GPU adapter, or a device/pipeline/readback failure.
    #[error("GPU: {0}")]
    Gpu(String),
}
