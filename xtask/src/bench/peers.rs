//! `--peers`: the TensorFlow anchor (`shared/anchors/tf_mnv2.py`, the paper's framework) beside the
//! same network in the zoo — MobileNet-v2 + state + FC 4096 + 3H output, half-normal NLL, Adam — on
//! fixed random inputs, when `python3` can import `tensorflow`. By default at the quick preset's
//! width (×0.5), raster (64 px) and batch (32); `--peer-size 300 --peer-alpha 1.0` is the paper's
//! network on its 300 px raster ([`PeerConfig`]).

use std::hint::black_box;
use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use actorcast_raster::RasterConfig;
use actorcast_zoo::burn::tensor::{Device, Distribution, Tensor};
use actorcast_zoo::{Backbone, Decoder, DropoutMode, HostBatch, LossKind, ModelConfig, TrainedModel};
use anyhow::{Context, bail};

use super::record::{Better, Peer};

/// Training steps timed on each side (after one warm-up step).
const STEPS: usize = 5;
/// Inference calls timed on our side per batch size (after one warm-up call).
const INFER_CALLS: usize = 10;

/// The network and sizes both sides run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PeerConfig {
    /// Raster side, pixels (the quick preset's 64 by default; the paper's 300).
    pub size: usize,
    /// MobileNet-v2 width multiplier (0.5 by default; the paper's 1.0).
    pub alpha: f64,
}

/// Training batch, and the larger inference batch (inference is timed at batch 1 and 32: the
/// anchor's fixed sizes).
const BATCH: usize = 32;

impl Default for PeerConfig {
    fn default() -> Self {
        Self { size: 64, alpha: 0.5 }
    }
}

impl PeerConfig {
    /// Refuses sizes the anchor or our network cannot run.
    pub fn validate(&self) -> anyhow::Result<()> {
        if !(32..=1024).contains(&self.size) {
            bail!("--peer-size {} is outside 32–1024 px", self.size);
        }
        if !(self.alpha.is_finite() && self.alpha > 0.0 && self.alpha <= 2.0) {
            bail!("--peer-alpha {} is not in (0, 2]", self.alpha);
        }
        Ok(())
    }
}

fn anchor() -> PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/anchors/tf_mnv2.py")
}

/// Whether `python3 -c "import tensorflow"` works.
pub fn tensorflow_available() -> bool {
    Command::new("python3").args(["-c", "import tensorflow"]).output().map(|o| o.status.success()).unwrap_or(false)
}

/// The figure after `marker` on the line starting with `prefix` (e.g. `train:` … `samples/s`).
fn parse_before(text: &str, prefix: &str, unit: &str) -> Option<f64> {
    let line = text.lines().find(|l| l.starts_with(prefix))?;
    let head = &line[..line.find(unit)?];
    head.split_whitespace().last()?.parse().ok()
}

fn ours(pc: PeerConfig) -> anyhow::Result<(f64, f64, f64)> {
    let PeerConfig { size, alpha } = pc;
    let batch = BATCH;
    let cfg = ModelConfig {
        backbone: Backbone::MobilenetV2,
        width: alpha,
        decoder: Decoder::Fc,
        loss: LossKind::Nll,
        raster: RasterConfig::with_size_same_view(size),
        ..ModelConfig::default()
    };
    let device = Device::flex().autodiff();
    let mut net = Some(cfg.init(&device));
    let mut optim = actorcast_zoo::adam_optimizer(1e-7, None);
    let img = Tensor::<4>::random([batch, 3, size, size], Distribution::Uniform(0.0, 1.0), &device);
    let st = Tensor::<2>::random([batch, 3], Distribution::Uniform(-1.0, 1.0), &device);
    let tgt = Tensor::<3>::random([batch, cfg.horizon, 2], Distribution::Uniform(-5.0, 20.0), &device);
    let mut step = || {
        let Some(m) = net.take() else { return };
        let m = actorcast_zoo::optimizer_step(m, &mut optim, 1e-4, img.clone(), st.clone(), tgt.clone(), 0);
        black_box(m.fc.bias.as_ref().map(|b| b.val().into_data()));
        net = Some(m);
    };
    step();
    let t = Instant::now();
    for _ in 0..STEPS {
        step();
    }
    let train = (STEPS * batch) as f64 / t.elapsed().as_secs_f64();
    // Inference as a user runs it: a host batch through `TrainedModel` (on the CPU, MobileNet-v2's
    // CNN in the folded channels-last kernels).
    let plain = Device::flex();
    let inf = TrainedModel::from_net(cfg.init(&plain), &plain)?;
    let mut lat = [0.0; 2];
    for (slot, b) in lat.iter_mut().zip([1usize, batch]) {
        let mut hb = HostBatch::default();
        hb.reset(b, size, cfg.horizon, cfg.state_dim());
        for (i, v) in hb.images.iter_mut().enumerate() {
            *v = ((i * 7919) % 1000) as f32 / 1000.0;
        }
        let run = || inf.forward_host(&hb, DropoutMode::Off).map(|p| black_box(p.xy.len()));
        run()?;
        let t = Instant::now();
        for _ in 0..INFER_CALLS {
            run()?;
        }
        *slot = 1e3 * t.elapsed().as_secs_f64() / INFER_CALLS as f64;
    }
    Ok((train, lat[0], lat[1]))
}

/// Runs the anchor and our network; `Ok(None)` with the reason printed when TensorFlow is missing.
pub fn run(pc: PeerConfig) -> anyhow::Result<Option<Vec<Peer>>> {
    pc.validate()?;
    let PeerConfig { size, alpha } = pc;
    let batch = BATCH;
    if !tensorflow_available() {
        eprintln!("peers: skipped (`python3 -c \"import tensorflow\"` fails; `pip install tensorflow-cpu` to enable)");
        return Ok(None);
    }
    let script = anchor();
    if !script.exists() {
        eprintln!("peers: skipped ({} not found)", script.display());
        return Ok(None);
    }
    eprintln!("peers: TensorFlow anchor {} --size {size} --batch {batch} --alpha {alpha} --steps {STEPS}", script.display());
    let out = Command::new("python3")
        .arg(&script)
        .args(["--size", &size.to_string(), "--batch", &batch.to_string(), "--alpha", &alpha.to_string(), "--steps", &STEPS.to_string()])
        .output()
        .context("running the TensorFlow anchor")?;
    if !out.status.success() {
        bail!("the TensorFlow anchor failed ({}):\n{}", out.status, String::from_utf8_lossy(&out.stderr));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let tf_train = parse_before(&text, "train:", "samples/s");
    let tf_b1 = parse_before(&text, "infer: batch=1 ", "ms/batch");
    let tf_bn = parse_before(&text, &format!("infer: batch={batch} "), "ms/batch");
    let (Some(tf_train), Some(tf_b1), Some(tf_bn)) = (tf_train, tf_b1, tf_bn) else {
        bail!("could not read the TensorFlow anchor's output:\n{text}");
    };
    eprintln!("peers: the same network in the zoo");
    let (train, b1, bn) = ours(pc)?;
    let name = format!("MobileNet-v2 x{alpha} + FC 4096, Eq. 5, {size} px");
    Ok(Some(vec![
        Peer {
            label: format!("train {name}, batch {batch}"),
            unit: "samples/s".into(),
            ours: train,
            theirs: tf_train,
            better: Better::Higher,
        },
        Peer { label: format!("inference {name}, batch 1"), unit: "ms/batch".into(), ours: b1, theirs: tf_b1, better: Better::Lower },
        Peer { label: format!("inference {name}, batch {batch}"), unit: "ms/batch".into(), ours: bn, theirs: tf_bn, better: Better::Lower },
    ]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_the_anchor_output() {
        let text = "train: size=64 batch=32 alpha=0.5 123.45 samples/s (259 ms/step)\n\
                    infer: batch=1 12.3 ms/batch, 81.3 samples/s\n\
                    infer: batch=32 45.6 ms/batch, 701.8 samples/s\n";
        assert_eq!(parse_before(text, "train:", "samples/s"), Some(123.45));
        assert_eq!(parse_before(text, "infer: batch=1 ", "ms/batch"), Some(12.3));
        assert_eq!(parse_before(text, "infer: batch=32 ", "ms/batch"), Some(45.6));
    }

    #[test]
    fn peer_sizes_outside_what_both_sides_run_are_refused() {
        assert!(PeerConfig::default().validate().is_ok());
        assert!(PeerConfig { size: 300, alpha: 1.0 }.validate().is_ok());
        for bad in [
            PeerConfig { size: 8, ..PeerConfig::default() },
            PeerConfig { alpha: 0.0, ..PeerConfig::default() },
            PeerConfig { alpha: f64::NAN, ..PeerConfig::default() },
        ] {
            let e = bad.validate().expect_err("refused").to_string();
            assert!(e.contains("--peer-"), "{e}");
        }
    }
}
