//! MobileNet-v2's features for inference on the CPU through the channels-last kernels with batch norm
//! folded in (`actorcast_kernels::FoldedConv`): one pass over memory per layer where burn's NCHW
//! layers take three (conv, batch norm + ReLU6, residual add), and every 1 × 1 conv one GEMM over the
//! batch's pixels. [`TrainedModel`](crate::TrainedModel) uses it on burn's CPU backend; the head and
//! decoder stay burn's.

use std::sync::Mutex;

use actorcast_kernels::{Activation, FoldedConv, Nhwc};

use crate::error::ZooError;
use crate::models::{INFER_MICRO_PIXELS, MobileNetV2};

/// One inverted residual, folded.
#[derive(Debug)]
struct Block {
    expand: Option<FoldedConv>,
    dw: FoldedConv,
    project: FoldedConv,
    residual: bool,
}

/// A MobileNet-v2 with its batch norms folded into its convolutions (weights copied at build time:
/// build it again after the network's weights change).
#[derive(Debug)]
pub(crate) struct FusedMobileNet {
    stem: FoldedConv,
    blocks: Vec<Block>,
    last: FoldedConv,
    /// Activation buffers kept between calls (one set per thread predicting at once), so a tracker
    /// frame reuses the last frame's memory instead of mapping fresh pages.
    buffers: Mutex<Vec<[Nhwc; 3]>>,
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
                Ok(Block {
                    expand: match &b.expand {
                        Some(e) => Some(fold(&format!("block {i} expansion"), &e.conv, &e.bn, Activation::Relu6)?),
                        None => None,
                    },
                    dw: fold(&format!("block {i} depthwise conv"), &b.dw, &b.dw_bn, Activation::Relu6)?,
                    project: fold(&format!("block {i} projection"), &b.project, &b.project_bn, Activation::Identity)?,
                    residual: b.residual,
                })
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
    /// a micro-batch's activations stay in the caches from one layer to the next), the layers
    /// ping-ponging between four buffers.
    pub(crate) fn features(&self, images: &[f32], n: usize, size: usize) -> Result<Vec<f32>, ZooError> {
        let err = |e: String| ZooError::Output(format!("MobileNet-v2 inference: {e}"));
        let per = 3 * size * size;
        if images.len() < n * per {
            return Err(err(format!("{} image values for {n} rasters of 3 × {size} × {size}", images.len())));
        }
        let micro = (INFER_MICRO_PIXELS / (size * size).max(1)).max(1);
        let pooled = self.buffers.lock().unwrap_or_else(|p| p.into_inner()).pop();
        let [mut x, mut e, mut y] = pooled.unwrap_or_else(|| [empty(), empty(), empty()]);
        let mut out = Vec::with_capacity(n * self.out_features());
        for start in (0..n).step_by(micro) {
            let m = micro.min(n - start);
            let input = Nhwc::from_nchw(&images[start * per..(start + m) * per], m, 3, size, size)
                .ok_or_else(|| err(format!("rasters {start}..{} are not 3 × {size} × {size}", start + m)))?;
            self.stem.forward_into(&input, None, &mut x).map_err(err)?;
            for b in &self.blocks {
                let dw_in = match &b.expand {
                    Some(c) => {
                        c.forward_into(&x, None, &mut e).map_err(err)?;
                        &e
                    }
                    None => &x,
                };
                b.dw.forward_into(dw_in, None, &mut y).map_err(err)?;
                // The projection writes into the expansion's buffer (free again), then becomes x.
                let mut next = std::mem::replace(&mut e, empty());
                b.project.forward_into(&y, b.residual.then_some(&x), &mut next).map_err(err)?;
                e = std::mem::replace(&mut x, next);
            }
            self.last.forward_into(&x, None, &mut y).map_err(err)?;
            out.extend(y.mean_over_pixels());
        }
        let mut pool = self.buffers.lock().unwrap_or_else(|p| p.into_inner());
        if pool.len() < 4 {
            pool.push([x, e, y]);
        }
        Ok(out)
    }
}
