//! A saved, trained network: `model.json` (the [`ModelConfig`]) + `weights.bpk` (burn's burnpack
//! record) in one directory, loadable without the training code; implements the shared
//! [`Predictor`] trait (rasterize → forward → [`Prediction`]).
//!
//! A model directory may also hold `calibration.json`, a [`SigmaCalibration`] of the model's σ̂
//! fitted on held-out predictions (e.g. the validation split; [`save_calibration`](crate::save_calibration) writes it).
//! [`TrainedModel::load`] loads it when present, and [`TrainedModel::predict_batch`] and
//! [`Predictor::predict`] apply it, so every consumer gets calibrated σ (Eq. 4: "we expect 68 % of
//! observed errors to be within the predicted one sigma"); [`TrainedModel::predict_raw`] gives the
//! network's own σ̂. A calibration belongs to one set of weights: [`save_model_dir`](crate::save_model_dir) (new weights, e.g.
//! from training) writes a directory without it, so re-saving or retraining a model drops its
//! calibration and it must be fitted again; [`TrainedModel::save`] (the same weights) keeps it.

use actorcast_kernels::on_cpu_pool;
use std::path::Path;
use std::sync::{Arc, Mutex};

use actorcast_raster::{CpuRasterizer, PreparedMap};
use actorcast_scene::{Map, PredictError, Prediction, Predictor, PredictorInput, Sample, Scene, SigmaCalibration};
use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};

use crate::batch::{HostBatch, render_inputs, to_tensors};
use crate::device::DeviceKind;
use crate::error::ZooError;
use crate::infer::fused::FusedMobileNet;
use crate::infer::fused_head::FusedHead;
use crate::infer::map_cache::MapCache;
use crate::infer::prediction::BatchPrediction;
use crate::model_dir::{
    CALIBRATION_FILE, CONFIG_FILE, WEIGHTS_FILE, calibration_file_error, check_calibration, load_weights, lock, save_dir,
};
use crate::models::config::ModelConfig;
use crate::models::{DropoutMode, Features, NetOutput, TrajectoryNet};

/// A trained network ready for inference.
#[derive(Debug)]
pub struct TrainedModel {
    net: TrajectoryNet,
    device: Device,
    rasterizer: CpuRasterizer,
    name: String,
    /// Samples per forward pass in [`Predictor::predict`] (default 32).
    pub batch_size: usize,
    maps: MapCache<PreparedMap>,
    /// Host batches kept between calls, so repeated predictions (one per tracker frame) render into
    /// the same buffers instead of allocating a raster batch each time (the input tensor handed to
    /// burn is still one copy of the batch per forward pass).
    batches: Mutex<Vec<HostBatch>>,
    calibration: Option<SigmaCalibration>,
    /// Whether batches on the shared wgpu device are rasterized there ([`TrainedModel::set_device_raster`]).
    device_raster: bool,
    /// The device rasterizer, made on first use (or why it could not be).
    #[cfg(feature = "wgpu")]
    gpu: std::sync::OnceLock<Result<crate::infer::gpu::DeviceRaster, String>>,
    /// Whether a MobileNet-v2 on burn's CPU backend runs its CNN through the folded channels-last
    /// kernels ([`TrainedModel::set_fused_cnn`]).
    fused_cnn: bool,
    /// Those kernels' folded network, made on first use (`None`: this model does not use them).
    fused: std::sync::OnceLock<Option<FusedMobileNet>>,
    /// The head and decoder on host slices, made on first use beside the folded CNN (`None`: they
    /// could not be copied, and burn's layers run them).
    fused_head: std::sync::OnceLock<Option<FusedHead>>,
    /// Whether the head and decoder run on host slices beside the folded CNN ([`TrainedModel::set_fused_head`]).
    fused_head_on: bool,
}

impl TrainedModel {
    /// Loads `dir/model.json` + `dir/weights.bpk` onto the CPU, and `dir/calibration.json` when the
    /// directory holds one (a directory without it loads uncalibrated).
    pub fn load(dir: &Path) -> Result<Self, ZooError> {
        Self::load_with(dir, DeviceKind::Cpu)
    }

    /// Loads onto `device`.
    pub fn load_with(dir: &Path, device: DeviceKind) -> Result<Self, ZooError> {
        Self::load_on(dir, &device.device()?)
    }

    pub(crate) fn load_on(dir: &Path, device: &Device) -> Result<Self, ZooError> {
        let cfg = ModelConfig::load(&dir.join(CONFIG_FILE))?;
        let net = load_weights(cfg.init(device), &dir.join(WEIGHTS_FILE))?;
        let mut model = Self::from_net(net, device)?;
        let cal_path = dir.join(CALIBRATION_FILE);
        match std::fs::metadata(&cal_path) {
            Ok(_) => {
                let cal = SigmaCalibration::load(&cal_path).map_err(|e| calibration_file_error(&cal_path, e))?;
                check_calibration(model.config(), &cal, &cal_path.display().to_string())?;
                model.calibration = Some(cal);
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(ZooError::io(&cal_path, "reading", e)),
        }
        Ok(model)
    }

    /// Wraps a network (e.g. straight from training).
    pub fn from_net(net: TrajectoryNet, device: &Device) -> Result<Self, ZooError> {
        let cfg = net.config().clone();
        cfg.validate()?;
        let rasterizer = crate::batch::cpu_rasterizer(&cfg.raster)?;
        Ok(Self {
            net: net.valid(),
            device: device.clone(),
            rasterizer,
            name: cfg.display_name(),
            batch_size: 32,
            maps: MapCache::default(),
            batches: Mutex::new(Vec::new()),
            device_raster: true,
            #[cfg(feature = "wgpu")]
            gpu: std::sync::OnceLock::new(),
            fused_cnn: true,
            fused: std::sync::OnceLock::new(),
            fused_head: std::sync::OnceLock::new(),
            fused_head_on: true,
            calibration: None,
        })
    }

    /// The σ̂ calibration applied by [`TrainedModel::predict_batch`] (none: raw σ̂). A model that has
    /// one is already calibrated: wrapping it in [`actorcast_scene::Calibrated`] as well would map σ̂
    /// twice.
    pub fn calibration(&self) -> Option<&SigmaCalibration> {
        self.calibration.as_ref()
    }

    /// Sets (or with `None` removes) the σ̂ calibration. It must cover the model's horizon H, and the
    /// model must predict σ̂ (Eq. 5); otherwise nothing changes.
    pub fn set_calibration(&mut self, calibration: Option<SigmaCalibration>) -> Result<(), ZooError> {
        if let Some(cal) = &calibration {
            check_calibration(self.config(), cal, "calibration")?;
        }
        self.calibration = calibration;
        Ok(())
    }

    /// The model with this σ̂ calibration (see [`TrainedModel::set_calibration`]).
    pub fn with_calibration(mut self, calibration: SigmaCalibration) -> Result<Self, ZooError> {
        self.set_calibration(Some(calibration))?;
        Ok(self)
    }

    /// The configuration.
    pub fn config(&self) -> &ModelConfig {
        self.net.config()
    }

    /// The network.
    pub fn net(&self) -> &TrajectoryNet {
        &self.net
    }

    /// The device it runs on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// The network, consumed.
    pub fn into_net(self) -> TrajectoryNet {
        self.net
    }

    /// Renames the model (the [`Predictor::name`]).
    pub fn with_name(mut self, name: impl Into<String>) -> Self {
        self.name = name.into();
        self
    }

    /// Saves to `dir` (atomically: written beside it, then renamed into place), with its calibration
    /// as `calibration.json` when it has one (the weights are the ones it was fitted for).
    pub fn save(&self, dir: &Path) -> Result<(), ZooError> {
        save_dir(&self.net, self.calibration.as_ref(), dir)
    }

    /// The prepared map of `map` (cached by identity, the last 16 maps).
    pub fn prepared_map(&self, map: &Arc<Map>) -> Arc<PreparedMap> {
        self.maps.get_or_insert(map, || PreparedMap::new(map, &self.config().raster))
    }

    /// Renders the rasters and inputs of `inputs` (all of `scene`; [`Sample`]s or
    /// [`PredictorInput`]s) into a new host batch.
    pub fn host_batch<I: AsRef<PredictorInput>>(&self, scene: &Scene, inputs: &[I]) -> Result<HostBatch, ZooError> {
        let mut hb = HostBatch::default();
        self.render_into(scene, inputs, &mut hb)?;
        Ok(hb)
    }

    /// Renders the rasters and inputs of `inputs` (all of `scene`) into `hb`, reusing its buffers.
    pub fn render_into<I: AsRef<PredictorInput>>(&self, scene: &Scene, inputs: &[I], hb: &mut HostBatch) -> Result<(), ZooError> {
        let map = self.prepared_map(&scene.map);
        let items: Vec<_> = inputs.iter().map(|s| (scene, &*map, s.as_ref())).collect();
        render_inputs(&self.rasterizer, &items, self.config(), hb)
    }

    /// A host batch from the pool (or a new one); give it back with [`TrainedModel::recycle`].
    fn pooled_batch(&self) -> HostBatch {
        lock(&self.batches).pop().unwrap_or_default()
    }

    fn recycle(&self, hb: HostBatch) {
        let mut pool = lock(&self.batches);
        // One buffer per thread that predicts at once is enough.
        if pool.len() < 4 {
            pool.push(hb);
        }
    }

    /// Whether a MobileNet-v2 on burn's CPU backend computes its CNN features with the channels-last
    /// kernels that fold batch norm into the convolutions (`actorcast_kernels::FoldedConv`; default
    /// `true`): the same features to rounding (≤ 1e-4 relative, tested), one pass over memory per
    /// layer instead of three. With it, a forward pass without dropout, and the passes of
    /// [`crate::mc_dropout`], also run the head and decoder on host slices (the FC layer, the LSTM
    /// decoder's steps; same values to rounding, tested) instead of burn's ops. `false` runs burn's layers throughout. Other backbones and
    /// devices always run burn's layers.
    pub fn set_fused_cnn(&mut self, on: bool) {
        self.fused_cnn = on;
    }

    /// Whether, beside the folded CNN ([`TrainedModel::set_fused_cnn`]), a forward pass without
    /// dropout and the passes of [`crate::mc_dropout`] run the head and decoder on host slices
    /// (default `true`; same values to rounding, and MC-dropout statistics of the same law, tested)
    /// or through burn's ops (`false`, e.g. to measure the difference).
    pub fn set_fused_head(&mut self, on: bool) {
        self.fused_head_on = on;
    }

    /// Whether this model's CNN runs through the folded channels-last kernels (see
    /// [`TrainedModel::set_fused_cnn`]).
    pub fn uses_fused_cnn(&self) -> bool {
        self.fused_engine().is_some()
    }

    /// The folded MobileNet-v2, when this model uses it.
    fn fused_engine(&self) -> Option<&FusedMobileNet> {
        if !self.fused_cnn || self.device.is_autodiff() || !actorcast_kernels::is_flex(self.device.as_dispatch()) {
            return None;
        }
        self.fused
            .get_or_init(|| match &self.net.features {
                Features::MobilenetV2(m) => FusedMobileNet::new(m).ok(),
                _ => None,
            })
            .as_ref()
    }

    /// One forward pass over a host batch: the network's raw σ̂ (no calibration; see
    /// [`TrainedModel::predict_batch`]).
    pub fn forward_host(&self, hb: &HostBatch, mode: DropoutMode) -> Result<BatchPrediction, ZooError> {
        if mode == DropoutMode::Off
            && let Some(engine) = self.fused_engine()
            && let Some(head) = self.fused_head()
        {
            return self.forward_on_host(engine, head, hb);
        }
        if let Some(f) = self.fused_features(hb) {
            let (f, state) = (f?, self.state_tensor(hb)?);
            return self.run_net(hb.len, move |net| net.forward_features(f, state, mode));
        }
        let (image, state, _) = to_tensors(hb, &self.device);
        self.forward_tensors(image, state, hb.len, mode)
    }

    /// Monte-Carlo dropout passes over a host batch on host slices (the folded CNN once, then
    /// [`FusedHead::forward_mc`]) when this model runs both the folded CNN and the host head;
    /// `None`: it runs burn's layers.
    pub(crate) fn mc_on_host(
        &self,
        hb: &HostBatch,
        passes: usize,
        p: f64,
        seed: u64,
        first: usize,
    ) -> Option<Result<BatchPrediction, ZooError>> {
        let engine = self.fused_engine()?;
        let head = self.fused_head()?;
        let n = hb.len;
        Some(batch_states(hb, self.config().state_dim()).and_then(|states| {
            on_cpu_pool(&self.device, || {
                let features = engine.features(&hb.images, n, hb.size)?;
                head.forward_mc(&features, states, n, passes, p as f32, seed, first)
            })
        }))
    }

    /// The head and decoder on host slices, beside the folded CNN (see [`FusedHead`]).
    fn fused_head(&self) -> Option<&FusedHead> {
        if !self.fused_head_on {
            return None;
        }
        self.fused_head.get_or_init(|| FusedHead::new(&self.net).ok()).as_ref()
    }

    /// A forward pass without dropout wholly on host slices: the folded CNN, then the head and
    /// decoder ([`FusedHead`]), each splitting its rows over the CPU pool once, with no burn op on
    /// the way (a tracker frame's batch is a few dozen rows, where burn's per-op dispatch and rayon
    /// wake-ups cost more than the decoder's arithmetic).
    fn forward_on_host(&self, engine: &FusedMobileNet, head: &FusedHead, hb: &HostBatch) -> Result<BatchPrediction, ZooError> {
        let (n, states) = (hb.len, batch_states(hb, self.config().state_dim())?);
        on_cpu_pool(&self.device, || {
            let features = engine.features(&hb.images, n, hb.size)?;
            head.forward(&features, states, n)
        })
    }

    /// A host batch encoded as [`TrajectoryNet::encode`] does (the base CNN's features `[N, F]`,
    /// then the state when the config uses it), with the state tensor `[N, D]`: the CNN through the
    /// folded kernels when this model uses them ([`TrainedModel::set_fused_cnn`]).
    pub fn encode_host(&self, hb: &HostBatch) -> Result<(Tensor<2>, Tensor<2>), ZooError> {
        if let Some(f) = self.fused_features(hb) {
            let (f, state) = (f?, self.state_tensor(hb)?);
            let encoded = if self.config().use_state { Tensor::cat(vec![f, state.clone()], 1) } else { f };
            return Ok((encoded, state));
        }
        let (image, state, _) = to_tensors(hb, &self.device);
        Ok((on_cpu_pool(&self.device, || self.net.encode(image, state.clone())), state))
    }

    /// The base CNN's features `[N, F]` of a host batch through the folded kernels, when this model
    /// uses them (`None`: it runs burn's layers).
    fn fused_features(&self, hb: &HostBatch) -> Option<Result<Tensor<2>, ZooError>> {
        let engine = self.fused_engine()?;
        let n = hb.len;
        Some(
            on_cpu_pool(&self.device, || engine.features(&hb.images, n, hb.size))
                .map(|features| Tensor::<2>::from_data(TensorData::new(features, [n, engine.out_features()]), &self.device)),
        )
    }

    /// A host batch's scaled states as a `[N, D]` tensor on the model's device.
    fn state_tensor(&self, hb: &HostBatch) -> Result<Tensor<2>, ZooError> {
        let d = self.config().state_dim();
        Ok(Tensor::<2>::from_data(TensorData::new(batch_states(hb, d)?.to_vec(), [hb.len, d]), &self.device))
    }

    /// One forward pass over input tensors on the model's device (`image` `[N, 3, n, n]`, `state`
    /// `[N, D]`): the network's raw σ̂.
    fn forward_tensors(&self, image: Tensor<4>, state: Tensor<2>, len: usize, mode: DropoutMode) -> Result<BatchPrediction, ZooError> {
        self.run_net(len, move |net| net.forward(image, state, mode))
    }

    /// Runs `forward` (the network's output for `len` samples) on the CPU pool and reads it back.
    fn run_net(&self, len: usize, forward: impl FnOnce(&TrajectoryNet) -> NetOutput + Send) -> Result<BatchPrediction, ZooError> {
        let net = &self.net;
        let (xy, sigma, sigma_along_cross) = on_cpu_pool(&self.device, || -> Result<_, ZooError> {
            let out = forward(net);
            let xy = out.xy.into_data().try_to_vec::<f32>().map_err(|e| ZooError::Output(format!("{e:?}")))?;
            let sigma = match out.sigma {
                Some(s) => Some(s.into_data().try_to_vec::<f32>().map_err(|e| ZooError::Output(format!("{e:?}")))?),
                None => None,
            };
            let ac = match out.sigma_along_cross {
                Some(s) => Some(s.into_data().try_to_vec::<f32>().map_err(|e| ZooError::Output(format!("{e:?}")))?),
                None => None,
            };
            Ok((xy, sigma, ac))
        })?;
        let h = self.config().horizon;
        if xy.len() != len * h * 2 {
            return Err(ZooError::Output(format!("{} position values for {len} samples × H = {h}", xy.len())));
        }
        if let Some(ac) = &sigma_along_cross
            && ac.len() != len * h * 2
        {
            return Err(ZooError::Output(format!("{} along/cross σ values for {len} samples × H = {h}", ac.len())));
        }
        Ok(BatchPrediction { len, horizon: h, xy, sigma, sigma_along_cross })
    }

    /// Whether batches on the shared wgpu device ([`crate::DeviceKind::Wgpu`]) are rasterized on that
    /// device straight into the input tensor (default `true`; without the `wgpu` feature, or on
    /// another device, batches are rendered on the host by the CPU rasterizer). GPU rasters differ
    /// from CPU rasters only in pixels whose centre lies on a shape's edge.
    pub fn set_device_raster(&mut self, on: bool) {
        self.device_raster = on;
    }

    /// Whether this model's batches are rasterized on its device (see [`TrainedModel::set_device_raster`]).
    pub fn rasterizes_on_device(&self) -> bool {
        #[cfg(feature = "wgpu")]
        {
            self.device_raster && crate::infer::gpu::is_shared_wgpu(&self.device)
        }
        #[cfg(not(feature = "wgpu"))]
        {
            false
        }
    }

    /// The device rasterizer, when this model uses one.
    #[cfg(feature = "wgpu")]
    fn device_rasterizer(&self) -> Result<Option<&crate::infer::gpu::DeviceRaster>, ZooError> {
        if !self.rasterizes_on_device() {
            return Ok(None);
        }
        match self.gpu.get_or_init(|| crate::infer::gpu::DeviceRaster::new(self.config().raster.clone()).map_err(|e| e.to_string())) {
            Ok(g) => Ok(Some(g)),
            Err(e) => Err(ZooError::Device(format!("{e} (TrainedModel::set_device_raster(false) renders on the host instead)"))),
        }
    }

    /// One forward pass over `inputs` (all of `scene`) rasterized on the device: the raw σ̂.
    #[cfg(feature = "wgpu")]
    fn forward_on_device<I: AsRef<PredictorInput>>(
        &self,
        gpu: &crate::infer::gpu::DeviceRaster,
        scene: &Scene,
        inputs: &[I],
        mode: DropoutMode,
    ) -> Result<BatchPrediction, ZooError> {
        let prepared = self.prepared_map(&scene.map);
        let image = gpu.images(scene, &prepared, inputs)?;
        let d = self.config().state_dim();
        let mut states = vec![0.0; inputs.len() * d];
        crate::batch::write_scaled_states(inputs.iter().map(|s| s.as_ref()), self.config(), &mut states)?;
        let state = Tensor::<2>::from_data(burn::tensor::TensorData::new(states, [inputs.len(), d]), &self.device);
        self.forward_tensors(image, state, inputs.len(), mode)
    }

    /// Predicts `inputs` of `scene` ([`Sample`]s or [`PredictorInput`]s) in batches of
    /// [`TrainedModel::batch_size`], with σ̂ mapped by the model's calibration when it has one
    /// ([`TrainedModel::calibration`]).
    pub fn predict_batch<I: AsRef<PredictorInput>>(&self, scene: &Scene, inputs: &[I]) -> Result<Vec<Prediction>, ZooError> {
        let mut out = self.predict_raw(scene, inputs)?;
        self.calibrate(scene, inputs, &mut out)?;
        Ok(out)
    }

    /// Maps the raw σ̂ of `preds` (this model's [`TrainedModel::predict_raw`] of `inputs` of `scene`,
    /// aligned with them) by the model's calibration, in place; without a calibration it leaves them
    /// as they are. `predict_raw` then `calibrate` is [`TrainedModel::predict_batch`], so a caller
    /// that needs both the raw and the calibrated σ predicts once.
    pub fn calibrate<I: AsRef<PredictorInput>>(&self, scene: &Scene, inputs: &[I], preds: &mut [Prediction]) -> Result<(), ZooError> {
        let Some(cal) = &self.calibration else { return Ok(()) };
        if preds.len() != inputs.len() {
            return Err(ZooError::Output(format!(
                "calibrating scene {}: {} predictions for {} inputs",
                scene.id,
                preds.len(),
                inputs.len()
            )));
        }
        for (p, s) in preds.iter_mut().zip(inputs) {
            let s = s.as_ref();
            cal.apply_in(scene, s, p)
                .map_err(|e| ZooError::Output(format!("calibrating scene {} track {} step {}: {e}", scene.id, s.track_index, s.step)))?;
        }
        Ok(())
    }

    /// Predicts `inputs` of `scene` with the network's raw σ̂ (no calibration), in batches of
    /// [`TrainedModel::batch_size`]: what a calibration is fitted on, and the "raw" of a raw vs
    /// recalibrated comparison. The raster batch is rendered into a pooled buffer.
    pub fn predict_raw<I: AsRef<PredictorInput>>(&self, scene: &Scene, inputs: &[I]) -> Result<Vec<Prediction>, ZooError> {
        let mut out = Vec::with_capacity(inputs.len());
        #[cfg(feature = "wgpu")]
        if let Some(gpu) = self.device_rasterizer()? {
            for chunk in inputs.chunks(self.batch_size.max(1)) {
                let p = self.forward_on_device(gpu, scene, chunk, DropoutMode::Off)?;
                out.extend((0..p.len).map(|i| p.prediction(i)));
            }
            return Ok(out);
        }
        let mut hb = self.pooled_batch();
        for chunk in inputs.chunks(self.batch_size.max(1)) {
            self.render_into(scene, chunk, &mut hb)?;
            let p = self.forward_host(&hb, DropoutMode::Off)?;
            out.extend((0..p.len).map(|i| p.prediction(i)));
        }
        self.recycle(hb);
        Ok(out)
    }

    fn predict_checked<I: AsRef<PredictorInput>>(&self, scene: &Scene, inputs: &[I]) -> Result<Vec<Prediction>, PredictError> {
        let preds = self.predict_batch(scene, inputs).map_err(|e| PredictError::new(format!("{}: {e}", self.name)))?;
        for (p, s) in preds.iter().zip(inputs) {
            let s = s.as_ref();
            p.validate(self.config().horizon).map_err(|e| {
                PredictError::new(format!("{}: scene {} track {} step {}: {e}", self.name, scene.id, s.track_index, s.step))
            })?;
        }
        Ok(preds)
    }
}

impl Predictor for TrainedModel {
    fn name(&self) -> &str {
        &self.name
    }

    fn predict(&self, scene: &Scene, inputs: &[PredictorInput]) -> Result<Vec<Prediction>, PredictError> {
        self.predict_checked(scene, inputs)
    }

    fn predict_samples(&self, scene: &Scene, samples: &[Sample]) -> Result<Vec<Prediction>, PredictError> {
        self.predict_checked(scene, samples)
    }

    /// The raster's history K (§3.1.1: boxes at t_{j−K+1} … t_j), or more when the state input reads
    /// more past positions ([`ModelConfig::min_sample_history`]).
    fn history(&self) -> usize {
        self.config().sample_history()
    }
}

/// A host batch's scaled states `[N, D]` (an error when the batch holds other widths or fewer).
fn batch_states(hb: &HostBatch, d: usize) -> Result<&[f32], ZooError> {
    let n = hb.len;
    if hb.state_dim != d {
        return Err(ZooError::Output(format!("a host batch of {}-wide states for a model that reads {d}", hb.state_dim)));
    }
    hb.states.get(..n * d).ok_or_else(|| ZooError::Output(format!("{} state values for {n} samples", hb.states.len())))
}
