//! Host batches: rasters, scaled states and targets of N samples in host memory, rendered by the CPU
//! rasterizer and turned into tensors. Shared by training (`train`) and inference (`infer`).

use std::cell::RefCell;

use actorcast_raster::{CpuRasterizer, PreparedMap, RasterTarget};
use actorcast_scene::{ActorFrame, PredictorInput, Sample, Scene};
use burn::tensor::{Device, Tensor, TensorData};
use rayon::prelude::*;

use crate::error::ZooError;
use crate::models::config::ModelConfig;

/// One batch in host memory, ready to become tensors.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct HostBatch {
    /// Number of samples N.
    pub len: usize,
    /// Raster side n.
    pub size: usize,
    /// Horizon H.
    pub horizon: usize,
    /// `[N, 3, n, n]` RGB in [0, 1] (raster bytes / 255), planar, row 0 = top.
    pub images: Vec<f32>,
    /// Width D of a state row ([`ModelConfig::state_dim`]: 3, or 3 + 2k with k past positions).
    pub state_dim: usize,
    /// `[N, D]` scaled state: speed / `scales.speed`, acceleration / `scales.acceleration`, heading
    /// change rate / `scales.yaw_rate`, then the past positions / `scales.position_m`
    /// ([`ModelConfig::state_scales`]).
    pub states: Vec<f32>,
    /// `[N, H, 2]` ground-truth future positions, actor frame, metres.
    pub targets: Vec<f32>,
}

impl HostBatch {
    /// Resizes every buffer for `len` samples of `state_dim`-wide states.
    pub fn reset(&mut self, len: usize, size: usize, horizon: usize, state_dim: usize) {
        self.len = len;
        self.size = size;
        self.horizon = horizon;
        self.state_dim = state_dim;
        self.images.resize(len * 3 * size * size, 0.0);
        self.states.resize(len * state_dim, 0.0);
        self.targets.resize(len * horizon * 2, 0.0);
    }

    /// Splits the batch into `parts` consecutive slices of `⌈N / parts⌉` samples (the last shorter;
    /// fewer slices when N < parts; one empty batch stays one).
    pub fn split(&self, parts: usize) -> Vec<HostBatch> {
        let per = self.len.div_ceil(parts.max(1)).max(1);
        let (img, st, tg) = (3 * self.size * self.size, self.state_dim, self.horizon * 2);
        let mut out = Vec::new();
        let mut start = 0;
        loop {
            let len = per.min(self.len - start);
            out.push(HostBatch {
                len,
                size: self.size,
                horizon: self.horizon,
                state_dim: self.state_dim,
                images: self.images[start * img..(start + len) * img].to_vec(),
                states: self.states[start * st..(start + len) * st].to_vec(),
                targets: self.targets[start * tg..(start + len) * tg].to_vec(),
            });
            start += len;
            if start >= self.len {
                return out;
            }
        }
    }
}

/// The scaled state input of a sample (or of any predictor input) for a model: its
/// [`ModelConfig::state_features`] over [`ModelConfig::state_scales`], [`ModelConfig::state_dim`]
/// values. An error names the actor and step when the input holds fewer past states than the model reads.
pub fn scaled_state(sample: &PredictorInput, model: &ModelConfig) -> Result<Vec<f32>, ZooError> {
    let mut out = vec![0.0; model.state_dim()];
    write_scaled_states([sample], model, &mut out)?;
    Ok(out)
}

/// Writes the scaled states of `inputs` into `dst` (`D` values each, in order), with the model's
/// scales computed once.
pub(crate) fn write_scaled_states<'a>(
    inputs: impl IntoIterator<Item = &'a PredictorInput>,
    model: &ModelConfig,
    dst: &mut [f32],
) -> Result<(), ZooError> {
    let scales = model.state_scales();
    for (s, row) in inputs.into_iter().zip(dst.chunks_exact_mut(scales.len())) {
        for ((d, x), sc) in row.iter_mut().zip(model.state_features(s)?).zip(&scales) {
            *d = (x / sc) as f32;
        }
    }
    Ok(())
}

thread_local! {
    static RASTER_SCRATCH: RefCell<Vec<u8>> = const { RefCell::new(Vec::new()) };
}

/// The CPU rasterizer of a model's raster config; a bad config is an error naming the field.
pub(crate) fn cpu_rasterizer(cfg: &actorcast_raster::RasterConfig) -> Result<CpuRasterizer, ZooError> {
    CpuRasterizer::new(cfg.clone()).map_err(|e| ZooError::config("model config", "raster", e.to_string()))
}

/// Renders `items` (scene, its prepared map, sample) into `out` for `model` (its state input and
/// horizon): rasters in parallel (rayon), scaled states, and targets (zeros for a sample whose future
/// is not `model.horizon` long).
pub fn render_batch(
    rasterizer: &CpuRasterizer,
    items: &[(&Scene, &PreparedMap, &Sample)],
    model: &ModelConfig,
    out: &mut HostBatch,
) -> Result<(), ZooError> {
    render_batch_turned(rasterizer, items, model, &[], out)
}

/// [`render_batch`] with sample k seen in its actor frame turned by `rotations[k]` radians
/// (counter-clockwise; an empty slice turns none): the raster
/// ([`CpuRasterizer::render_one_turned`]), the past positions of the state and the target
/// positions together, so that the sample is the same motion seen by an actor whose heading
/// estimate was off by that angle. Speed, acceleration and heading change rate do not depend on
/// the frame. Training augmentation ([`TrainConfig::rotation_deg`](crate::TrainConfig::rotation_deg)).
pub fn render_batch_turned(
    rasterizer: &CpuRasterizer,
    items: &[(&Scene, &PreparedMap, &Sample)],
    model: &ModelConfig,
    rotations: &[f64],
    out: &mut HostBatch,
) -> Result<(), ZooError> {
    let inputs: Vec<(&Scene, &PreparedMap, &PredictorInput)> = items.iter().map(|(sc, m, s)| (*sc, *m, &s.input)).collect();
    render_inputs_turned(rasterizer, &inputs, model, rotations, out)?;
    let h = model.horizon;
    for (k, (_, _, s)) in items.iter().enumerate() {
        if s.future.len() == h {
            // A point p of the actor frame is R(−rotation)·p in the turned one.
            let (sin, cos) = (-rotations.get(k).copied().unwrap_or(0.0)).sin_cos();
            let t = &mut out.targets[k * h * 2..(k + 1) * h * 2];
            for (i, p) in s.future.iter().enumerate() {
                t[2 * i] = (cos * p.x - sin * p.y) as f32;
                t[2 * i + 1] = (sin * p.x + cos * p.y) as f32;
            }
        }
    }
    Ok(())
}

/// Renders predictor inputs (no labels: inference, online forecasting) into `out` for `model`,
/// reusing its buffers: rasters in parallel (rayon), scaled states, and zero targets.
pub fn render_inputs(
    rasterizer: &CpuRasterizer,
    items: &[(&Scene, &PreparedMap, &PredictorInput)],
    model: &ModelConfig,
    out: &mut HostBatch,
) -> Result<(), ZooError> {
    render_inputs_turned(rasterizer, items, model, &[], out)
}

/// [`render_inputs`] with input k seen in its actor frame turned by `rotations[k]` (empty: none):
/// its raster drawn in the turned frame, its state's past positions read in it.
fn render_inputs_turned(
    rasterizer: &CpuRasterizer,
    items: &[(&Scene, &PreparedMap, &PredictorInput)],
    model: &ModelConfig,
    rotations: &[f64],
    out: &mut HostBatch,
) -> Result<(), ZooError> {
    if !rotations.is_empty() && rotations.len() != items.len() {
        return Err(ZooError::Input(format!("{} frame rotations for a batch of {} samples", rotations.len(), items.len())));
    }
    let turn = |k: usize| rotations.get(k).copied().unwrap_or(0.0);
    // A turned input: the same states in the frame whose x axis is heading + rotation.
    let turned: Vec<Option<PredictorInput>> = items
        .iter()
        .enumerate()
        .map(|(k, (_, _, s))| {
            let r = turn(k);
            (r != 0.0).then(|| PredictorInput { frame: ActorFrame::new(s.frame.origin, s.frame.heading + r), ..(*s).clone() })
        })
        .collect();
    let n = rasterizer.config().size;
    let px = 3 * n * n;
    let d = model.state_dim();
    out.reset(items.len(), n, model.horizon, d);
    out.images.par_chunks_mut(px).zip(items.par_iter()).enumerate().try_for_each(|(k, (dst, (scene, map, s)))| {
        RASTER_SCRATCH.with(|buf| {
            let mut buf = buf.borrow_mut();
            buf.resize(px, 0);
            rasterizer
                .render_one_turned(scene, map, RasterTarget::from(*s), turn(k), &mut buf)
                .map_err(|e| ZooError::Raster { scene: scene.id.clone(), source: e })?;
            for (d, &b) in dst.iter_mut().zip(buf.iter()) {
                *d = b as f32 * (1.0 / 255.0);
            }
            Ok::<(), ZooError>(())
        })
    })?;
    write_scaled_states(items.iter().zip(&turned).map(|((_, _, s), t)| t.as_ref().unwrap_or(s)), model, &mut out.states)?;
    out.targets.fill(0.0);
    Ok(())
}

/// Host batch → (image `[N,3,n,n]`, state `[N,D]`, target `[N,H,2]`) tensors on `device`.
pub(crate) fn to_tensors(hb: &HostBatch, device: &Device) -> (Tensor<4>, Tensor<2>, Tensor<3>) {
    let (n, s, h) = (hb.len, hb.size, hb.horizon);
    let image = Tensor::from_data(TensorData::new(hb.images.clone(), [n, 3, s, s]), device);
    let state = Tensor::from_data(TensorData::new(hb.states.clone(), [n, hb.state_dim]), device);
    let target = Tensor::from_data(TensorData::new(hb.targets.clone(), [n, h, 2]), device);
    (image, state, target)
}
