//! The model configuration, as data (saved as `model.json` beside the weights).

use actorcast_raster::RasterConfig;
use serde::{Deserialize, Serialize};

use crate::error::ZooError;

/// Length of one horizon step, seconds (H steps at 10 Hz, §4).
pub const STEP_S: f64 = 0.1;

/// The base CNN that extracts features from the raster (§3.3: "we can use any existing CNN"; §4 compares
/// these four).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Backbone {
    /// AlexNet (Krizhevsky et al. 2012), torchvision's single-stream variant: 5 convs, 3 max-pools,
    /// then adaptive average pooling to 6 × 6 and flattening (9,216 features at width 1).
    Alexnet,
    /// VGG-19 (Simonyan & Zisserman 2015, configuration E): 16 3 × 3 convs in 5 stages, then adaptive
    /// average pooling to 7 × 7 and flattening (25,088 features at width 1).
    Vgg19,
    /// ResNet-50 (He et al. 2016) with v1.5 bottlenecks (stride on the 3 × 3 conv), then global
    /// average pooling (2,048 features at width 1).
    Resnet50,
    /// MobileNet-v2 (Sandler et al. 2018): inverted residuals with linear bottlenecks and ReLU6, then
    /// global average pooling (1,280 features for widths ≤ 1).
    MobilenetV2,
}

impl Backbone {
    /// Display name as in the paper's Table 1.
    pub fn display_name(self) -> &'static str {
        match self {
            Backbone::Alexnet => "AlexNet",
            Backbone::Vgg19 => "VGG-19",
            Backbone::Resnet50 => "ResNet-50",
            Backbone::MobilenetV2 => "MobileNet-v2",
        }
    }
}

/// How the trajectory is decoded from the FC-4096 features (§3.3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Decoder {
    /// Feed-forward (Fig. 2): an output layer of 2H (Eq. 2) or 3H (Eq. 5) after the FC layer.
    Fc,
    /// Recurrent (Fig. 3): FC 4096 → FC `hidden` as the initial LSTM input; LSTM of size `hidden`
    /// (paper: 128) with zero initial cell (and hidden) state; one output FC per step giving 2-D or
    /// 3-D. Later inputs: the LSTM's previous output h_{t−1} (same size as the initial input, so the
    /// cell needs no extra projection; see `docs/crates/zoo.md`).
    ///
    /// With `increments`, each step's output FC gives the step's displacement (x, y) and the positions
    /// are their running sums (σ̂ stays per step): the same network, but holding a speed is a constant
    /// output instead of a ramp the bounded LSTM state must trace, which short CPU schedules learn far
    /// faster. `false` (absolute positions per step) is what configs written without the field mean.
    Lstm {
        /// LSTM size (paper: 128).
        hidden: usize,
        /// Per-step outputs are displacements, summed into positions.
        #[serde(default)]
        increments: bool,
    },
}

/// The training objective (§3.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LossKind {
    /// Eq. 2: mean over the horizon of the squared displacement error; output 2H.
    Mse,
    /// Eq. 5: half-normal negative log-likelihood Σ_h d²/(2σ̂²) + log σ̂; output 3H (x, y, σ̂ per step).
    Nll,
}

impl LossKind {
    /// Values predicted per horizon step (2 or 3).
    pub fn per_step(self) -> usize {
        match self {
            LossKind::Mse => 2,
            LossKind::Nll => 3,
        }
    }

    /// `Eq. 2` or `Eq. 5`.
    pub fn equation(self) -> &'static str {
        match self {
            LossKind::Mse => "Eq. 2",
            LossKind::Nll => "Eq. 5",
        }
    }
}

/// How an Eq. 5 network expresses its uncertainty per horizon step (beyond the paper for
/// [`SigmaKind::AlongCross`]). Saved in `model.json` as `"sigma": "isotropic"` or `"along_cross"`; files
/// without the field are isotropic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SigmaKind {
    /// One σ̂ per step (Eq. 5, the paper's model): the half-normal NLL of the displacement d,
    /// Σ_h d²/(2σ̂²) + log σ̂. Output 3H (x, y, σ̂ per step).
    #[default]
    Isotropic,
    /// Two σ per step, along and across the predicted direction of travel (the trajectory's own tangent
    /// at step h, [`actorcast_scene::travel_directions`]): the Gaussian NLL of the 2-D error split into
    /// its along/cross components, Σ_h e_a²/(2σ_a²) + e_c²/(2σ_c²) + log σ_a + log σ_c
    /// ([`crate::loss::along_cross_nll_loss`]). The paper's errors are far from isotropic (Table 1,
    /// MobileNet-v2 LSTM, Eq. 5: along-track 0.60 m, cross-track 0.14 m averaged over 3 s), and its
    /// case studies speak of lower cross-track uncertainty at higher speed; one isotropic σ̂ cannot
    /// say either. Output 4H (x, y, σ_along, σ_cross per step). Needs `loss = nll`.
    AlongCross,
}

impl SigmaKind {
    fn is_isotropic(&self) -> bool {
        *self == SigmaKind::Isotropic
    }
}

/// Parses `"isotropic"` / `"along_cross"`; anything else is an error naming the field `sigma` and the
/// accepted values (serde's own message names neither the field nor, for a string, the record).
impl<'de> Deserialize<'de> for SigmaKind {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        match s.as_str() {
            "isotropic" => Ok(SigmaKind::Isotropic),
            "along_cross" => Ok(SigmaKind::AlongCross),
            other => {
                Err(serde::de::Error::custom(format!("field `sigma`: unknown σ kind {other:?}, expected \"isotropic\" or \"along_cross\"")))
            }
        }
    }
}

/// Constants that bring inputs and targets to order one (the network sees `value / scale`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Scales {
    /// Positions and σ̂: network units per metre are `1 / position_m` (default 10 m: a 3 s trajectory
    /// at urban speed is a few units).
    pub position_m: f64,
    /// Speed, m/s (default 10).
    pub speed: f64,
    /// Longitudinal acceleration, m/s² (default 3).
    pub acceleration: f64,
    /// Heading change rate, rad/s (default 0.5).
    pub yaw_rate: f64,
}

impl Default for Scales {
    fn default() -> Self {
        Self { position_m: 10.0, speed: 10.0, acceleration: 3.0, yaw_rate: 0.5 }
    }
}

/// Everything that defines a network, saved as `model.json` beside its weights so a saved model
/// loads without the code that trained it knowing its hyper-parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ModelConfig {
    /// Base CNN.
    pub backbone: Backbone,
    /// Channel width multiplier of the base CNN: MobileNet-v2's α (channels rounded to multiples of
    /// 8, as in the reference implementation); for the other backbones every conv's channel count is
    /// scaled and rounded (at least 1). 1.0 = the original network.
    pub width: f64,
    /// Concatenate the 3-D actor state (velocity, acceleration, heading change rate) with the CNN
    /// features (§3.3; the ablation of Table 1 turns it off).
    pub use_state: bool,
    /// Past positions k in the state input (beyond the paper, whose state is 3-D): the state becomes
    /// `[v, a, ω, x₋₁, y₋₁, …, x₋ₖ, y₋ₖ]` ([`actorcast_scene::PredictorInput::state_features`], the
    /// positions in the actor frame, metres, scaled by `scales.position_m`), [`ModelConfig::state_dim`]
    /// values. WOMD gives 10 past states at 10 Hz (k = 10); samples need a history of at least k + 1
    /// states ([`ModelConfig::min_sample_history`]). 0 (absent in `model.json`): the paper's state.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub state_history: usize,
    /// Size of the FC layer after the concatenation (paper: 4,096).
    pub head_size: usize,
    /// Feed-forward or LSTM decoder.
    pub decoder: Decoder,
    /// Eq. 2 or Eq. 5.
    pub loss: LossKind,
    /// One isotropic σ̂ per step (Eq. 5) or σ along / across the direction of travel (beyond the
    /// paper); only for `loss = nll`. Absent in `model.json` = isotropic (and not written for it).
    #[serde(default, skip_serializing_if = "SigmaKind::is_isotropic")]
    pub sigma: SigmaKind,
    /// Prediction horizon H in steps (paper: 30 = 3 s at 10 Hz).
    pub horizon: usize,
    /// Dropout probability on the outputs of the head's hidden FC layers during training (0 = none,
    /// the paper's training; MC dropout at test time sets its own p).
    pub dropout: f64,
    /// Lower bound on σ̂, metres: σ̂ = σ_min + position_m · softplus(raw), which keeps Eq. 5 finite.
    pub sigma_min: f64,
    /// Per-step σ̂ scale of an Eq. 5 network, metres (`horizon` values): σ̂_h = σ_min + prior_h ·
    /// softplus(raw_h) instead of `position_m · softplus(raw_h)`. [`crate::SigmaInit::FromErrors`]
    /// sets it to the point model's RMS displacement error per step (the half-normal maximum-likelihood
    /// σ of its errors), so the fine-tune starts calibrated on average at every horizon and the network
    /// only learns each sample's factor. `None`: one scale for every step (the paper's output).
    ///
    /// With [`SigmaKind::AlongCross`] this is the scale of σ_along (the point model's RMS along-track
    /// error per step, in its own direction of travel) and [`ModelConfig::sigma_prior_cross`] that of σ_cross.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma_prior: Option<Vec<f64>>,
    /// Per-step scale of σ_cross, metres (`horizon` values; [`SigmaKind::AlongCross`] only): σ_cross,h =
    /// σ_min + prior_h · softplus(raw_h). [`crate::SigmaInit::FromErrors`] sets it to the point model's
    /// RMS cross-track error per step. `None`: `position_m` for every step.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma_prior_cross: Option<Vec<f64>>,
    /// Predict the residual to a constant-velocity rollout (beyond the paper): positions =
    /// v · t_h along the actor's heading (the x axis of its frame, t_h = h × 0.1 s at 10 Hz) + the
    /// network's output, with v the state input's speed. The network then starts at the
    /// constant-velocity prediction and learns only what the map and the history change, which small
    /// real training sets cannot otherwise teach it in a short schedule. Needs `use_state`.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub kinematic_prior: bool,
    /// Predict the residual to a fitted linear model (§4 Baselines 2, beyond the paper): positions =
    /// the linear model's prediction from the state input + the network's output. One row per output
    /// (x₁, y₁, x₂, y₂, …: 2H rows) of `[bias, c_v, c_a, c_ω, c_x₋₁, c_y₋₁, …]` (1 +
    /// [`ModelConfig::state_dim`] values) in metres and raw units, as
    /// `actorcast_baselines::LinearBaseline::coefficients` gives them for a fit on the same
    /// `state_history`. The network starts at the best kinematic baseline of its training split
    /// instead of constant velocity. Needs `use_state`; excludes `kinematic_prior`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub linear_prior: Option<Vec<Vec<f64>>>,
    /// The network's residual to its prior (kinematic or linear) is multiplied by this factor in
    /// [0, 1] (beyond the paper; 1 during training): positions = prior + α · output. Chosen on the
    /// validation split after training (shrinkage toward the prior where the residual does not carry
    /// over to unseen scenes); 1 leaves the network as trained. Only with a prior.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub residual_scale: f64,
    /// The σ outputs as a *probe* of the decoder (beyond the paper; Eq. 5 models only): `Some(g)`
    /// computes them from a stop-gradient copy of the decoder's input to its output layer (the LSTM
    /// states h_t, or the FC decoder's features) with their pre-activation multiplied by g, so
    /// σ̂_h = σ_min + scale_h · softplus(g · raw_h). The σ loss then trains only the σ rows of the
    /// output layer, never the CNN, the head or the positions, and the gain lets Adam move those rows
    /// g times as fast. A short Eq. 5 fine-tune through the shared decoder learns one σ̂ per step
    /// (its per-actor spread stays under 1 %); a faster σ through the shared decoder memorises small
    /// real training sets and costs displacement. The forward values equal an ordinary head with
    /// those rows scaled by g. `None` (absent in `model.json`): the paper's shared head.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma_probe: Option<f64>,
    /// Input/target scaling constants.
    pub scales: Scales,
    /// The raster the network reads (size, resolution, history, fading …).
    pub raster: RasterConfig,
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            backbone: Backbone::MobilenetV2,
            width: 1.0,
            use_state: true,
            state_history: 0,
            head_size: 4096,
            decoder: Decoder::Fc,
            loss: LossKind::Mse,
            sigma: SigmaKind::Isotropic,
            horizon: 30,
            dropout: 0.0,
            sigma_min: 0.01,
            sigma_prior: None,
            sigma_prior_cross: None,
            kinematic_prior: false,
            linear_prior: None,
            residual_scale: 1.0,
            sigma_probe: None,
            scales: Scales::default(),
            raster: RasterConfig::default(),
        }
    }
}

impl ModelConfig {
    /// An Eq. 5 (NLL) MobileNet-v2 ×`width` with the FC decoder on `size` px rasters of the paper's
    /// 30 m view (300 px at 0.1 m/px, [`RasterConfig::with_size_same_view`]); every other field at its
    /// default (head 4,096, H = 30). Narrow and small, it is the quick model for examples and tests:
    /// `ModelConfig { head_size: 32, ..ModelConfig::mobilenet_v2_nll(0.25, 32) }`.
    pub fn mobilenet_v2_nll(width: f64, size: usize) -> Self {
        Self {
            backbone: Backbone::MobilenetV2,
            width,
            decoder: Decoder::Fc,
            loss: LossKind::Nll,
            raster: RasterConfig::with_size_same_view(size),
            ..Self::default()
        }
    }

    /// Display name, e.g. `MobileNet-v2 LSTM (Eq. 5)` or `MobileNet-v2 ×0.5 LSTM (Eq. 5, along/cross σ)`.
    pub fn display_name(&self) -> String {
        let dec = match self.decoder {
            Decoder::Fc => "",
            Decoder::Lstm { .. } => " LSTM",
        };
        let width = if (self.width - 1.0).abs() > 1e-9 { format!(" ×{}", self.width) } else { String::new() };
        let state = if self.use_state { "" } else { ", no state" };
        let sigma = if self.along_cross() { ", along/cross σ" } else { "" };
        format!("{}{width}{dec} ({}{sigma}{state})", self.backbone.display_name(), self.loss.equation())
    }

    /// Whether the network predicts σ along and across its direction of travel (an Eq. 5 model with
    /// [`SigmaKind::AlongCross`]).
    pub fn along_cross(&self) -> bool {
        self.loss == LossKind::Nll && self.sigma == SigmaKind::AlongCross
    }

    /// Values predicted per horizon step: 2 (Eq. 2), 3 (Eq. 5) or 4 (Eq. 5 with along/cross σ).
    pub fn per_step(&self) -> usize {
        if self.along_cross() { 4 } else { self.loss.per_step() }
    }

    /// Values the output layer produces per sample (2H, 3H or 4H).
    pub fn output_len(&self) -> usize {
        self.horizon * self.per_step()
    }

    /// Whether the network predicts a residual to a prior ([`ModelConfig::kinematic_prior`] or
    /// [`ModelConfig::linear_prior`]).
    pub fn has_prior(&self) -> bool {
        self.kinematic_prior || self.linear_prior.is_some()
    }

    /// Whether the network reads past positions: its state input is on with
    /// [`ModelConfig::state_history`] ≥ 1.
    pub fn reads_past_positions(&self) -> bool {
        self.use_state && self.state_history > 0
    }

    /// Width of the state input: 3 + 2k values for k = [`ModelConfig::state_history`] past positions.
    pub fn state_dim(&self) -> usize {
        actorcast_scene::state_feature_len(self.state_history)
    }

    /// The fewest states a sample's history must hold for this model's state input: k + 1.
    pub fn min_sample_history(&self) -> usize {
        self.state_history + 1
    }

    /// The history K a sample for this model holds (`SampleConfig::history`): the raster's K
    /// (§3.1.1), or k + 1 when the state input reads more past positions.
    pub fn sample_history(&self) -> usize {
        self.raster.history.max(self.min_sample_history()).max(1)
    }

    /// The scale of each state input (raw value / scale = network input): speed, acceleration, heading
    /// change rate, then `scales.position_m` for each past coordinate.
    pub fn state_scales(&self) -> Vec<f64> {
        let s = &self.scales;
        let mut out = vec![s.speed, s.acceleration, s.yaw_rate];
        out.resize(self.state_dim(), s.position_m);
        out
    }

    /// The raw state input of an actor ([`actorcast_scene::PredictorInput::state_features`] with
    /// this model's `state_history`); an error names the actor and step when its history is short.
    pub fn state_features(&self, input: &actorcast_scene::PredictorInput) -> Result<Vec<f64>, ZooError> {
        input.state_features(self.state_history).map_err(|e| ZooError::Input(e.to_string()))
    }

    /// The prior's H points (metres, actor frame) for an actor's raw state input (`state_dim` values,
    /// [`ModelConfig::state_features`]: m/s, m/s², rad/s, then metres), as the network adds it to its
    /// output: the constant-velocity rollout v · t_h along x, or the linear model; `None` without a
    /// prior or for a state of the wrong width.
    pub fn prior_points(&self, state: &[f64]) -> Option<Vec<actorcast_scene::DVec2>> {
        if state.len() != self.state_dim() {
            return None;
        }
        if let Some(rows) = &self.linear_prior {
            let out = |o: usize| rows[o][0] + rows[o][1..].iter().zip(state).map(|(c, x)| c * x).sum::<f64>();
            return Some((0..self.horizon).map(|h| actorcast_scene::DVec2::new(out(2 * h), out(2 * h + 1))).collect());
        }
        self.kinematic_prior.then(|| (1..=self.horizon).map(|k| actorcast_scene::DVec2::new(state[0] * k as f64 * STEP_S, 0.0)).collect())
    }

    /// Checks every field, and that the base CNN's feature map does not vanish at this raster size.
    pub fn validate(&self) -> Result<(), ZooError> {
        let rec = "model config";
        let bad = |field, reason: String| Err(ZooError::config(rec, field, reason));
        if !(self.width.is_finite() && self.width > 0.0 && self.width <= 4.0) {
            return bad("width", format!("{} is not in (0, 4]", self.width));
        }
        if self.state_history > 50 {
            return bad("state_history", format!("{} past positions is more than 50 (5 s at 10 Hz)", self.state_history));
        }
        if self.head_size == 0 {
            return bad("head_size", "must be at least 1".into());
        }
        if self.horizon == 0 || self.horizon > 1000 {
            return bad("horizon", format!("{} is not in 1..=1000", self.horizon));
        }
        if !(self.dropout.is_finite() && (0.0..1.0).contains(&self.dropout)) {
            return bad("dropout", format!("{} is not in [0, 1)", self.dropout));
        }
        if !(self.sigma_min.is_finite() && self.sigma_min > 0.0) {
            return bad("sigma_min", format!("{} is not a positive distance", self.sigma_min));
        }
        if self.kinematic_prior && !self.use_state {
            return bad("kinematic_prior", "needs use_state (the rollout's speed is the state input's)".into());
        }
        if !(self.residual_scale.is_finite() && (0.0..=1.0).contains(&self.residual_scale)) {
            return bad("residual_scale", format!("{} is not in [0, 1]", self.residual_scale));
        }
        if self.residual_scale != 1.0 && !self.has_prior() {
            return bad("residual_scale", "scales the residual to a prior: needs kinematic_prior or linear_prior".into());
        }
        if let Some(rows) = &self.linear_prior {
            if !self.use_state {
                return bad("linear_prior", "needs use_state (the linear model reads the state input)".into());
            }
            if self.kinematic_prior {
                return bad("linear_prior", "excludes kinematic_prior (one prior at a time)".into());
            }
            if rows.len() != 2 * self.horizon {
                return bad("linear_prior", format!("{} rows for 2H = {} outputs", rows.len(), 2 * self.horizon));
            }
            if let Some(i) = rows.iter().position(|r| r.len() != 1 + self.state_dim()) {
                return bad(
                    "linear_prior",
                    format!(
                        "row {i} has {} values, a bias and {} state coefficients need {}",
                        rows[i].len(),
                        self.state_dim(),
                        1 + self.state_dim()
                    ),
                );
            }
            if let Some(i) = rows.iter().position(|r| r.iter().any(|c| !c.is_finite())) {
                return bad("linear_prior", format!("row {i} is not finite: {:?}", rows[i]));
            }
        }
        if self.sigma == SigmaKind::AlongCross && self.loss != LossKind::Nll {
            return bad("sigma", "along_cross needs loss = nll (an Eq. 2 model predicts no σ)".into());
        }
        if let Some(g) = self.sigma_probe {
            if self.loss != LossKind::Nll {
                return bad("sigma_probe", "needs loss = nll (an Eq. 2 model predicts no σ)".into());
            }
            if !(g.is_finite() && g > 0.0 && g <= 1000.0) {
                return bad("sigma_probe", format!("gain {g} is not in (0, 1000]"));
            }
        }
        if self.sigma_prior_cross.is_some() && !self.along_cross() {
            return bad("sigma_prior_cross", "only a model with sigma = along_cross has a cross-track σ".into());
        }
        for (field, prior) in [("sigma_prior", &self.sigma_prior), ("sigma_prior_cross", &self.sigma_prior_cross)] {
            if let Some(p) = prior {
                if p.len() != self.horizon {
                    return bad(field, format!("{} values for H = {}", p.len(), self.horizon));
                }
                if let Some(h) = p.iter().position(|v| !(v.is_finite() && *v > 0.0)) {
                    return bad(field, format!("value {h} ({}) is not a positive distance", p[h]));
                }
            }
        }
        if let Decoder::Lstm { hidden, .. } = self.decoder
            && hidden == 0
        {
            return bad("decoder.hidden", "must be at least 1".into());
        }
        let s = &self.scales;
        for (field, v) in [
            ("scales.position_m", s.position_m),
            ("scales.speed", s.speed),
            ("scales.acceleration", s.acceleration),
            ("scales.yaw_rate", s.yaw_rate),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(field, format!("{v} is not a positive number"));
            }
        }
        self.raster.validate().map_err(|e| ZooError::config(rec, "raster", e.to_string()))?;
        let min = crate::models::min_raster_size(self.backbone);
        if self.raster.size < min {
            return bad(
                "raster.size",
                format!(
                    "{} px is too small for {}: its feature map vanishes below {min} px",
                    self.raster.size,
                    self.backbone.display_name()
                ),
            );
        }
        Ok(())
    }

    /// Reads and validates a `model.json`.
    pub fn load(path: &std::path::Path) -> Result<Self, ZooError> {
        let text = std::fs::read_to_string(path).map_err(|e| ZooError::io(path, "reading", e))?;
        let cfg: Self = serde_json::from_str(&text).map_err(|e| ZooError::Json { path: path.into(), source: e })?;
        cfg.validate().map_err(|e| match e {
            ZooError::Config { field, reason, .. } => ZooError::Config { record: path.display().to_string(), field, reason },
            other => other,
        })?;
        Ok(cfg)
    }
}

/// serde's default of [`ModelConfig::residual_scale`].
fn one() -> f64 {
    1.0
}

fn is_one(v: &f64) -> bool {
    *v == 1.0
}

fn is_zero(v: &usize) -> bool {
    *v == 0
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn default_is_the_papers_mnv2_and_round_trips_json() {
        let c = ModelConfig::default();
        assert_eq!((c.head_size, c.horizon, c.output_len()), (4096, 30, 60));
        c.validate().unwrap();
        let j = serde_json::to_string(&ModelConfig { decoder: Decoder::Lstm { hidden: 128, increments: true }, loss: LossKind::Nll, ..c })
            .unwrap();
        let back: ModelConfig = serde_json::from_str(&j).unwrap();
        assert_eq!(back.decoder, Decoder::Lstm { hidden: 128, increments: true });
        // Configs written before `increments` existed decode as absolute positions.
        let old: Decoder = serde_json::from_str(r#"{"lstm":{"hidden":64}}"#).unwrap();
        assert_eq!(old, Decoder::Lstm { hidden: 64, increments: false });
        assert_eq!(back.output_len(), 90);
        assert_eq!(back.display_name(), "MobileNet-v2 LSTM (Eq. 5)");
    }

    #[test]
    fn rejects_bad_fields_by_name() {
        let e = ModelConfig { dropout: 1.0, ..Default::default() }.validate().unwrap_err().to_string();
        assert!(e.contains("dropout"), "{e}");
        let e = ModelConfig { backbone: Backbone::Alexnet, raster: RasterConfig::with_size_same_view(32), ..Default::default() }
            .validate()
            .unwrap_err()
            .to_string();
        assert!(e.contains("raster.size"), "{e}");
        let e = ModelConfig { sigma: SigmaKind::AlongCross, ..Default::default() }.validate().unwrap_err().to_string();
        assert!(e.contains("sigma") && e.contains("loss = nll"), "{e}");
        let ac = ModelConfig { loss: LossKind::Nll, sigma: SigmaKind::AlongCross, ..Default::default() };
        let e = ModelConfig { sigma_prior_cross: Some(vec![1.0; 29]), ..ac.clone() }.validate().unwrap_err().to_string();
        assert!(e.contains("sigma_prior_cross") && e.contains("29 values"), "{e}");
        let e =
            ModelConfig { sigma: SigmaKind::Isotropic, sigma_prior_cross: Some(vec![1.0; 30]), ..ac }.validate().unwrap_err().to_string();
        assert!(e.contains("sigma_prior_cross"), "{e}");
    }

    #[test]
    fn along_cross_sigma_round_trips_and_old_files_are_isotropic() {
        let ac = ModelConfig { loss: LossKind::Nll, sigma: SigmaKind::AlongCross, width: 0.5, ..Default::default() };
        ac.validate().unwrap();
        assert_eq!((ac.per_step(), ac.output_len()), (4, 120));
        assert_eq!(ac.display_name(), "MobileNet-v2 ×0.5 (Eq. 5, along/cross σ)");
        let j = serde_json::to_string(&ac).unwrap();
        assert!(j.contains(r#""sigma":"along_cross""#), "{j}");
        assert_eq!(serde_json::from_str::<ModelConfig>(&j).unwrap(), ac);
        // Isotropic configs write no `sigma` key, so their JSON (and the pipeline's cache keys) are unchanged.
        let iso = ModelConfig { loss: LossKind::Nll, ..Default::default() };
        let j = serde_json::to_string(&iso).unwrap();
        assert!(!j.contains(r#""sigma""#), "{j}");
        assert_eq!(serde_json::from_str::<ModelConfig>(&j).unwrap().sigma, SigmaKind::Isotropic);
        assert_eq!(iso.per_step(), 3);
    }

    #[test]
    fn unknown_sigma_kind_names_the_field_and_the_file() {
        let dir = std::env::temp_dir().join(format!("actorcast-sigma-kind-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("model.json");
        std::fs::write(&path, r#"{"loss": "nll", "sigma": "anisotropic"}"#).unwrap();
        let e = ModelConfig::load(&path).unwrap_err().to_string();
        std::fs::remove_dir_all(&dir).unwrap();
        assert!(e.contains("model.json") && e.contains("field `sigma`") && e.contains("\"anisotropic\""), "{e}");
        assert!(e.contains("along_cross"), "{e}");
    }
}
