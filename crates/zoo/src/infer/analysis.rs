//! The case-study analyses of §4: Monte-Carlo dropout (epistemic uncertainty) and occlusion
//! sensitivity (which parts of the raster the model looks at).

use actorcast_raster::rgb_to_png;
use actorcast_scene::{DVec2, Prediction, Predictor, PredictorInput, Scene};
use burn::tensor::Tensor;

use crate::batch::HostBatch;
use crate::error::ZooError;
use crate::infer::trained::TrainedModel;
use crate::models::{Dropout, DropoutMode};
use crate::seed::mix;

/// MC-dropout statistics of one sample's trajectory.
#[derive(Debug, Clone, PartialEq)]
pub struct McDropout {
    /// Mean position per horizon step over the passes, metres, actor frame.
    pub mean: Vec<DVec2>,
    /// Variance of x per step, m².
    pub var_x: Vec<f64>,
    /// Variance of y per step, m².
    pub var_y: Vec<f64>,
    /// Per-point epistemic variance var_x + var_y (trace of the covariance), m².
    pub variance: Vec<f64>,
    /// Mean σ̂ (aleatoric, Eq. 5 models) per step over the passes, metres.
    pub mean_sigma: Option<Vec<f64>>,
    /// Passes run.
    pub passes: usize,
}

/// The seed of [`mc_dropout`]'s masks.
pub const MC_DROPOUT_SEED: u64 = 0x6D63_5F64_726F_706F;

/// §4: "dropping out 50 % of randomly selected nodes in the fully-connected layers …, repeating the
/// process 100 times, and visualizing variance of the resulting trajectory points". Dropout with
/// probability `p` on the head's hidden FC outputs, `passes` times; the base CNN runs once (it has no
/// dropout), and the passes run as one batch through the head. Samples must all be of `scene`.
///
/// The masks are drawn from [`MC_DROPOUT_SEED`]: the same inputs give the same statistics, whatever
/// ran before in the process ([`mc_dropout_seeded`] draws others).
pub fn mc_dropout<I: AsRef<PredictorInput>>(
    model: &TrainedModel,
    scene: &Scene,
    samples: &[I],
    passes: usize,
    p: f64,
) -> Result<Vec<McDropout>, ZooError> {
    mc_dropout_seeded(model, scene, samples, passes, p, MC_DROPOUT_SEED)
}

/// [`mc_dropout`] with the masks drawn from `seed`. On the CPU with the folded MobileNet-v2 and
/// the host head (the default there) the passes run on host slices, each (pass, sample) with its
/// own mask stream from `seed` and the sample's index in `samples`, so the result does not depend
/// on the batch size or the threads; otherwise through burn's layers, the device's generator
/// seeded from `seed` per batch.
pub fn mc_dropout_seeded<I: AsRef<PredictorInput>>(
    model: &TrainedModel,
    scene: &Scene,
    samples: &[I],
    passes: usize,
    p: f64,
    seed: u64,
) -> Result<Vec<McDropout>, ZooError> {
    if passes < 2 {
        return Err(ZooError::config("mc_dropout", "passes", format!("{passes}: need at least 2 passes for a variance")));
    }
    if !(p.is_finite() && (0.0..1.0).contains(&p)) {
        return Err(ZooError::config("mc_dropout", "p", format!("{p} is not in [0, 1)")));
    }
    let h = model.config().horizon;
    let bs = model.batch_size.max(1);
    let mut out = Vec::with_capacity(samples.len());
    for (ci, chunk) in samples.chunks(bs).enumerate() {
        let hb = model.host_batch(scene, chunk)?;
        let n = hb.len;
        let (xy, sig) = match model.mc_on_host(&hb, passes, p, seed, ci * bs) {
            Some(b) => {
                let b = b?;
                (b.xy, b.sigma)
            }
            None => {
                let (f, state) = model.encode_host(&hb)?;
                let prior = model.net().kinematic_prior(&state);
                let d = f.dims()[1];
                // [passes · n, d]: pass-major copies of the features.
                let rep: Tensor<2> = f.reshape([1, n, d]).repeat_dim(0, passes).reshape([passes * n, d]);
                let mut o = model.net().decode(rep, Dropout::new(p, mix(seed, (ci * bs) as u64)));
                if let Some(offset) = prior {
                    o.xy = model.net().add_prior(o.xy, offset.reshape([1, n, h, 2]).repeat_dim(0, passes).reshape([passes * n, h, 2]));
                }
                let xy = o.xy.into_data().try_to_vec::<f32>().map_err(|e| ZooError::Output(format!("{e:?}")))?;
                let sig = match o.sigma {
                    Some(s) => Some(s.into_data().try_to_vec::<f32>().map_err(|e| ZooError::Output(format!("{e:?}")))?),
                    None => None,
                };
                (xy, sig)
            }
        };
        for i in 0..n {
            let mut r = McDropout {
                mean: Vec::with_capacity(h),
                var_x: Vec::with_capacity(h),
                var_y: Vec::with_capacity(h),
                variance: Vec::with_capacity(h),
                mean_sigma: sig.as_ref().map(|_| Vec::with_capacity(h)),
                passes,
            };
            for t in 0..h {
                let (mut sx, mut sy, mut sxx, mut syy, mut ss) = (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0.0f64);
                for k in 0..passes {
                    let j = (k * n + i) * h + t;
                    let (x, y) = (xy[2 * j] as f64, xy[2 * j + 1] as f64);
                    sx += x;
                    sy += y;
                    sxx += x * x;
                    syy += y * y;
                    if let Some(s) = &sig {
                        ss += s[j] as f64;
                    }
                }
                let m = passes as f64;
                let (mx, my) = (sx / m, sy / m);
                // Unbiased sample variance.
                let vx = ((sxx - m * mx * mx) / (m - 1.0)).max(0.0);
                let vy = ((syy - m * my * my) / (m - 1.0)).max(0.0);
                r.mean.push(DVec2::new(mx, my));
                r.var_x.push(vx);
                r.var_y.push(vy);
                r.variance.push(vx + vy);
                if let Some(ms) = &mut r.mean_sigma {
                    ms.push(ss / m);
                }
            }
            out.push(r);
        }
    }
    Ok(out)
}

/// Total uncertainty (beyond the paper): the model's σ̂ (aleatoric; recalibrated when the model has
/// a calibration) combined with the MC-dropout spread of its positions (epistemic):
/// σ_total² = σ̂² + var_MC, with var_MC = var_x + var_y over `passes` dropout passes at probability
/// `p` ([`mc_dropout`]). Positions are the deterministic prediction (dropout off). The paper shows
/// MC-dropout spread only in case studies; this makes it a σ a reliability diagram can judge, so a
/// user sees whether epistemic spread adds calibration on unfamiliar scenes. The result is isotropic:
/// a model's along/cross-track σ ([`Prediction::sigma_along_cross`]) are left out.
pub fn predict_total_uncertainty<I: AsRef<PredictorInput>>(
    model: &TrainedModel,
    scene: &Scene,
    samples: &[I],
    passes: usize,
    p: f64,
) -> Result<Vec<Prediction>, ZooError> {
    let mut preds = model.predict_batch(scene, samples)?;
    let mc = mc_dropout(model, scene, samples, passes, p)?;
    add_epistemic(&mut preds, &mc).map_err(|e| match e {
        ZooError::Output(m) => ZooError::Output(format!("{}: {m}", model.name())),
        other => other,
    })?;
    Ok(preds)
}

/// Combines deterministic predictions (a model's [`TrainedModel::predict_batch`], dropout off) with
/// the [`mc_dropout`] statistics of the same samples, in place: σ_total² = σ̂² + var_MC per step (see
/// [`predict_total_uncertainty`], which is this after predicting both). A caller that already has
/// the deterministic predictions (an evaluation) runs only the dropout passes. The along/cross-track
/// σ are removed (the total is isotropic). Errors name the first sample without σ̂ or whose
/// statistics do not match.
pub fn add_epistemic(preds: &mut [Prediction], mc: &[McDropout]) -> Result<(), ZooError> {
    if preds.len() != mc.len() {
        return Err(ZooError::Output(format!("{} predictions but MC-dropout statistics of {} samples", preds.len(), mc.len())));
    }
    for (i, (pred, m)) in preds.iter_mut().zip(mc).enumerate() {
        let Some(sigma) = pred.sigma.as_mut() else {
            return Err(ZooError::Output(format!("sample {i}: total uncertainty needs an Eq. 5 model (σ̂)")));
        };
        if sigma.len() != m.variance.len() {
            return Err(ZooError::Output(format!("sample {i}: {} σ̂ steps but {} MC-dropout variances", sigma.len(), m.variance.len())));
        }
        for (s, v) in sigma.iter_mut().zip(&m.variance) {
            *s = (*s * *s + v).sqrt();
        }
        // The total is isotropic (the MC spread is not split along/across the track): a model's
        // along/cross-track σ would no longer match it.
        pred.sigma_along_cross = None;
    }
    Ok(())
}

/// An occlusion-sensitivity map over one raster.
#[derive(Debug, Clone, PartialEq)]
pub struct OcclusionMap {
    /// Raster side n.
    pub size: usize,
    /// Occluder side, px (paper: 15).
    pub box_px: usize,
    /// Sweep stride, px.
    pub stride: usize,
    /// Per box position (row-major over the sweep grid): the mean over the horizon of the distance
    /// between the occluded and the unoccluded prediction, metres.
    pub grid: Vec<f64>,
    /// Sweep positions per side.
    pub grid_side: usize,
    /// Per pixel (row-major, row 0 = top): the mean of `grid` over the boxes covering it, metres.
    pub pixels: Vec<f64>,
    /// The unoccluded raster (planar CHW u8), for overlays.
    pub raster: Vec<u8>,
}

/// §4 (after Zeiler & Fergus): "We swept a 15 × 15 black box across the raster and visualized the
/// amount of change in the output compared to a non-occluded raster (as measured by the average
/// displacement error)". Positions every `stride` px (the last flush with the edge); forward passes in
/// batches of the model's batch size.
pub fn occlusion_sensitivity(
    model: &TrainedModel,
    scene: &Scene,
    sample: &PredictorInput,
    box_px: usize,
    stride: usize,
) -> Result<OcclusionMap, ZooError> {
    let base = model.host_batch(scene, std::slice::from_ref(sample))?;
    let n = base.size;
    if box_px == 0 || box_px > n {
        return Err(ZooError::config("occlusion_sensitivity", "box_px", format!("{box_px} is not in 1..={n}")));
    }
    if stride == 0 {
        return Err(ZooError::config("occlusion_sensitivity", "stride", "must be at least 1"));
    }
    let reference = model.forward_host(&base, DropoutMode::Off)?;
    let mut starts: Vec<usize> = (0..=n - box_px).step_by(stride).collect();
    if starts.last() != Some(&(n - box_px)) {
        starts.push(n - box_px);
    }
    let side = starts.len();
    let positions: Vec<(usize, usize)> = starts.iter().flat_map(|&r| starts.iter().map(move |&c| (r, c))).collect();
    let h = model.config().horizon;
    let px = 3 * n * n;
    let mut grid = Vec::with_capacity(positions.len());
    for chunk in positions.chunks(model.batch_size.max(1)) {
        let mut hb = HostBatch::default();
        hb.reset(chunk.len(), n, h, base.state_dim);
        for (k, &(r0, c0)) in chunk.iter().enumerate() {
            let img = &mut hb.images[k * px..(k + 1) * px];
            img.copy_from_slice(&base.images[..px]);
            for ch in 0..3 {
                for r in r0..r0 + box_px {
                    let row = (ch * n + r) * n;
                    img[row + c0..row + c0 + box_px].fill(0.0);
                }
            }
            hb.states[base.state_dim * k..base.state_dim * (k + 1)].copy_from_slice(&base.states[..base.state_dim]);
        }
        let p = model.forward_host(&hb, DropoutMode::Off)?;
        for k in 0..chunk.len() {
            let de: f64 = (0..h).map(|t| (p.point(k, t) - reference.point(0, t)).length()).sum::<f64>() / h as f64;
            grid.push(de);
        }
    }
    let mut sum = vec![0.0f64; n * n];
    let mut cnt = vec![0u32; n * n];
    for (&(r0, c0), &v) in positions.iter().zip(&grid) {
        for r in r0..r0 + box_px {
            for c in c0..c0 + box_px {
                sum[r * n + c] += v;
                cnt[r * n + c] += 1;
            }
        }
    }
    let pixels = sum.iter().zip(&cnt).map(|(&s, &c)| if c > 0 { s / c as f64 } else { 0.0 }).collect();
    let raster = base.images[..px].iter().map(|&v| (v * 255.0).round().clamp(0.0, 255.0) as u8).collect();
    Ok(OcclusionMap { size: n, box_px, stride, grid, grid_side: side, pixels, raster })
}

/// A heat colour (black → red → yellow → white) for t in [0, 1].
fn heat(t: f64) -> [f64; 3] {
    let t = t.clamp(0.0, 1.0) * 3.0;
    [t.min(1.0), (t - 1.0).clamp(0.0, 1.0), (t - 2.0).clamp(0.0, 1.0)]
}

/// Renders the map as a PNG: the raster dimmed to 40 % grey-scale, with the sensitivity (normalised
/// to its maximum) blended over it in a heat palette (opacity grows with sensitivity).
pub fn render_occlusion_png(map: &OcclusionMap) -> Result<Vec<u8>, ZooError> {
    let n = map.size;
    let max = map.pixels.iter().cloned().fold(0.0f64, f64::max);
    let mut rgb = vec![0u8; n * n * 3];
    for i in 0..n * n {
        let g = (map.raster[i] as f64 * 0.299 + map.raster[n * n + i] as f64 * 0.587 + map.raster[2 * n * n + i] as f64 * 0.114) * 0.4;
        let t = if max > 0.0 { map.pixels[i] / max } else { 0.0 };
        let c = heat(t);
        let a = 0.15 + 0.85 * t;
        for (dst, ck) in rgb[3 * i..3 * i + 3].iter_mut().zip(c) {
            *dst = (g * (1.0 - a) + 255.0 * ck * a).round().clamp(0.0, 255.0) as u8;
        }
    }
    rgb_to_png(&rgb, n, n).map_err(|e| ZooError::Output(format!("occlusion PNG: {e}")))
}
