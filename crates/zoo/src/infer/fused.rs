//! MobileNet-v2's features for inference on the CPU through the channels-last kernels with batch norm
//! folded in (`actorcast_kernels::FoldedConv`): one pass over memory per layer where burn's NCHW
//! layers take three (conv, batch norm + ReLU6, residual add), and each inverted residual block
//! fused band by band (`actorcast_kernels::InvertedResidual`: its expanded rows never leave the
//! cache). [`TrainedModel`](crate::TrainedModel) uses it on burn's CPU backend, with the head and
//! decoder on host slices as well when no dropout is asked for (`crate::infer::fused_head`).

use std::sync::Mutex;

use actorcast_kernels::{Activation, FoldedConv, InvertedResidual, Nhwc};

use crate::error::ZooError;
use crate::models::{INFER_MICRO_PIXELS, MobileNetV2};

/// A MobileNet-v2 with its batch norms folded into its convolutions (weights copied at build time:
/// build it again after the network's weights change).
#[derive(Debug)]
pub(crate) struct FusedMobileNet {
    stem: FoldedConv,
    blocks: Vec<InvertedResidual>,
    last: FoldedConv,
    /// Activation buffers kept between calls (one pair per thread predicting at once), so a tracker
    /// frame reuses the last frame's memory instead of mapping fresh pages.
    buffers: Mutex<Vec<[Nhwc; 2]>>,
}

fn empty() -> Nhwc {
    Nhwc { n: 0, h: 0, w: 0, c: 0, data: Vec::new() }
}

fn fold(what: &str, conv: &burn::nn::conv::Conv2d, bn: &burn::nn::BatchNorm, act: Activation) -> Result<FoldedConv, ZooError> {
    FoldedConv::new(conv, Some(bn), act).map_err(|e| ZooError::Output(format!("folding MobileNet-v2's {what}: {e}")))
}

impl FusedMobileNet {
    /// Folds `m` (its batch norms' running statistics).
    pub(crate) fn new(m: &MobileNetV2) -> Result<Self, ZooError> {
        let blocks = m
            .blocks
            .iter()
            .enumerate()
            .map(|(i, b)| {
                let expand = match &b.expand {
                    Some(e) => Some(fold(&format!("block {i} expansion"), &e.conv, &e.bn, Activation::Relu6)?),
                    None => None,
                };
                let dw = fold(&format!("block {i} depthwise conv"), &b.dw, &b.dw_bn, Activation::Relu6)?;
                let project = fold(&format!("block {i} projection"), &b.project, &b.project_bn, Activation::Identity)?;
                InvertedResidual::new(expand, dw, project, b.residual)
                    .map_err(|e| ZooError::Output(format!("fusing MobileNet-v2's block {i}: {e}")))
            })
            .collect::<Result<_, ZooError>>()?;
        Ok(Self {
            stem: fold("stem", &m.stem, &m.stem_bn, Activation::Relu6)?,
            blocks,
            last: fold("last conv", &m.last, &m.last_bn, Activation::Relu6)?,
            buffers: Mutex::new(Vec::new()),
        })
    }

    /// Feature length F.
    pub(crate) fn out_features(&self) -> usize {
        self.last.out_channels()
    }

    /// The features `[n, F]` of `n` planar `[3, size, size]` rasters (a host batch's images), in
    /// micro-batches of [`INFER_MICRO_PIXELS`] raster pixels (as burn's layers run at inference:
    /// a micro-batch's block inputs and outputs stay in the caches from one block to the next),
    /// the layers ping-ponging between two buffers.
    pub(crate) fn features(&self, images: &[f32], n: usize, size: usize) -> Result<Vec<f32>, ZooError> {
        let err = |e: String| ZooError::Output(format!("MobileNet-v2 inference: {e}"));
        let per = 3 * size * size;
        if images.len() < n * per {
            return Err(err(format!("{} image values for {n} rasters of 3 × {size} × {size}", images.len())));
        }
        let micro = (INFER_MICRO_PIXELS / (size * size).max(1)).max(1);
        let pooled = self.buffers.lock().unwrap_or_else(|p| p.into_inner()).pop();
        let [mut x, mut y] = pooled.unwrap_or_else(|| [empty(), empty()]);
        let mut out = Vec::with_capacity(n * self.out_features());
        for start in (0..n).step_by(micro) {
            let m = micro.min(n - start);
            let input = Nhwc::from_nchw(&images[start * per..(start + m) * per], m, 3, size, size)
                .ok_or_else(|| err(format!("rasters {start}..{} are not 3 × {size} × {size}", start + m)))?;
            self.stem.forward_into(&input, None, &mut x).map_err(err)?;
            for b in &self.blocks {
                b.forward_into(&x, &mut y).map_err(err)?;
                std::mem::swap(&mut x, &mut y);
            }
            self.last.forward_into(&x, None, &mut y).map_err(err)?;
            out.extend(y.mean_over_pixels());
        }
        let mut pool = self.buffers.lock().unwrap_or_else(|p| p.into_inner());
        if pool.len() < 4 {
            pool.push([x, y]);
        }
        Ok(out)
    }
}
