//! Presets: data sizes, raster and model configurations, training schedules.
//!
//! * `quick` (default): fits a 2-core CPU in under 15 minutes (13.9 min measured on an idle 2-core Xeon). Keeps the paper's field of view
//!   (25 m ahead, 5 m behind, 15 m each side) with coarser pixels, a width-reduced MobileNet-v2 with
//!   the LSTM decoder, and the paper's two-stage schedule (Eq. 2 point model, then Eq. 5 fine-tuned
//!   from it, §4 Training) shortened, plus (beyond the paper) an along/cross-track σ model fine-tuned
//!   from the same point model with the same Eq. 5 schedule.
//! * `smoke`: the whole pipeline in well under 3 minutes, for the test suite.
//! * `ablation`: the twelve rows of Table 1 at reduced size.
//! * `paper`: the paper's configuration (300 px at 0.1 m/px, K = 5, batch 64, Adam 10⁻⁴ × 0.9 every
//!   20,000 iterations, FC 4,096), meant for a GPU.

use actorcast_raster::RasterConfig;
use actorcast_sim::SimConfig;
use actorcast_zoo::{Backbone, Decoder, LossKind, ModelConfig, SelectBy, SigmaInit, SigmaKind, TrainConfig};
use serde::{Deserialize, Serialize};

/// A preset's name (on the command line: `quick`, `large`, `smoke`, `ablation`, `paper`; see [`PresetName::id`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum PresetName {
    /// Under 15 minutes on a 2-core CPU; shows the paper's ordering of methods.
    Quick,
    /// The quick preset with more data and more training: on simulated data a world of
    /// [`LARGE_SIM_SCENES`] scenes, streamed; beside real data (`--data`) quick's chains with
    /// every stage trained on samples turned by up to ±10°, which lets the Eq. 2 stages train
    /// their whole budget.
    Large,
    /// Under 3 minutes; used by the test suite.
    Smoke,
    /// The twelve rows of Table 1 at reduced size.
    Ablation,
    /// The paper's full configuration, for a GPU.
    Paper,
}

impl PresetName {
    /// Every preset, in the order the command line lists them.
    pub const ALL: [PresetName; 5] = [PresetName::Quick, PresetName::Large, PresetName::Smoke, PresetName::Ablation, PresetName::Paper];

    /// The stable lowercase id (`quick`, `large`, `smoke`, `ablation`, `paper`).
    pub fn id(self) -> &'static str {
        match self {
            PresetName::Quick => "quick",
            PresetName::Large => "large",
            PresetName::Smoke => "smoke",
            PresetName::Ablation => "ablation",
            PresetName::Paper => "paper",
        }
    }
}

impl std::str::FromStr for PresetName {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|p| p.id() == s)
            .ok_or_else(|| format!("unknown preset `{s}` (expected quick, large, smoke, ablation or paper)"))
    }
}

/// One learned model of a preset.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ModelSpec {
    /// Folder name under `models/`.
    pub key: String,
    /// The model's architecture, loss and raster.
    pub model: ModelConfig,
    /// Its training schedule.
    pub train: TrainConfig,
    /// Key of the model whose weights initialise this one (the paper's Eq. 5 fine-tuning).
    pub init_from: Option<String>,
    /// Which scenes it trains on.
    #[serde(default, skip_serializing_if = "TrainOn::is_split")]
    pub train_on: TrainOn,
    /// Tells models of one architecture apart in tables (e.g. `sim → real`); part of the method name.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub variant: Option<String>,
    /// Start the network at the run's fitted linear model ([`Prior::Linear`]): when the model
    /// trains, its `model.linear_prior` is filled with the coefficients of the linear baseline fitted
    /// on the training scenes of its run (of its fold, for a cross-fit fold model).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub linear_prior: bool,
}

/// What the networks start from, their output being a residual to it (beyond the paper; see
/// [`ModelConfig::kinematic_prior`] and [`ModelConfig::linear_prior`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Prior {
    /// No prior: the network predicts positions itself (the paper; the simulated presets).
    None,
    /// The constant-velocity rollout along the heading.
    ConstantVelocity,
    /// The linear model fitted on the training split (§4 Baselines 2, the best kinematic baseline of
    /// Table 1) on the network's own state input: with its past positions
    /// ([`ModelConfig::state_history`]) on real runs, their default.
    Linear,
}

impl Prior {
    /// Every choice, in the order the command line lists them.
    pub const ALL: [Prior; 3] = [Prior::None, Prior::ConstantVelocity, Prior::Linear];

    /// The command line's name (`none`, `constant-velocity`, `linear`).
    pub fn id(self) -> &'static str {
        match self {
            Prior::None => "none",
            Prior::ConstantVelocity => "constant-velocity",
            Prior::Linear => "linear",
        }
    }
}

impl std::str::FromStr for Prior {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|c| c.id() == s)
            .ok_or_else(|| format!("unknown prior `{s}` (expected none, constant-velocity or linear)"))
    }
}

/// The scenes a model trains on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrainOn {
    /// The run's training split (simulated scenes, or the real logs of `--data`).
    #[default]
    Split,
    /// Simulated scenes generated for pretraining beside real `--data` (the sim-to-real schedule).
    Sim,
}

impl TrainOn {
    fn is_split(&self) -> bool {
        *self == TrainOn::Split
    }
}

impl ModelSpec {
    /// The Table 1 "Raster" column.
    pub fn raster_label(&self) -> &'static str {
        if self.model.raster.history > 1 { "w/ fading" } else { "w/o fading" }
    }

    /// The method name used in tables, plots and `metrics.json`.
    pub fn method_name(&self) -> String {
        let mut extra = String::new();
        if self.model.raster.history <= 1 {
            extra.push_str(", no fading");
        }
        if let Some(v) = &self.variant {
            extra.push_str(", ");
            extra.push_str(v);
        }
        let mut name = self.model.display_name();
        if !extra.is_empty() && name.ends_with(')') {
            name.pop();
            name.push_str(&extra);
            name.push(')');
        }
        name
    }
}

/// Everything a run needs besides the seed and the device.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Preset {
    /// Which preset.
    pub name: PresetName,
    /// The simulated world (number and length of scenes, traffic).
    pub sim: SimConfig,
    /// Use every n-th step as t_j for training samples.
    pub train_stride: usize,
    /// Use every n-th step as t_j for validation and test samples.
    pub eval_stride: usize,
    /// Models, trained in order (a model's `init_from` must come earlier).
    pub models: Vec<ModelSpec>,
    /// MC-dropout passes for the case studies (§4: 100).
    pub mc_passes: usize,
    /// Occlusion sweep stride, px (the box is 15 × 15 px at 300 px, scaled to the raster size).
    pub occlusion_stride: usize,
    /// Bootstrap resamples for the intervals.
    pub bootstrap_resamples: usize,
    /// Where each Eq. 5 model's σ̂ recalibration is fitted (beyond the paper).
    #[serde(default)]
    pub calibration: CalibrationFit,
    /// Simulated pretraining scenes open at once while they stream from their logs
    /// ([`actorcast_zoo::StreamConfig::open_scenes`]): the shuffle window, and the bound on how
    /// many of them are in memory.
    #[serde(default = "default_open_scenes")]
    pub stream_open_scenes: usize,
    /// A run of at most this many scenes (train, validation and test together) holds them in
    /// memory; a larger one reads every part (the cross-fit folds too) from its logs whenever a
    /// step goes through it, and its models train streamed through [`Preset::stream_open_scenes`]
    /// open scenes, so its memory does not grow with its data (`--resident-scenes` overrides it).
    #[serde(default = "default_resident_scenes")]
    pub resident_scenes: usize,
}

/// [`Preset::resident_scenes`] of every preset: the 55 real scenes of `../shared/data/womd` and
/// the quick preset's 240 simulated ones stay in memory, a 1,000-scenario dataset streams (a
/// simulated 20 s scene takes about 2.8 MB in memory with its samples).
pub const DEFAULT_RESIDENT_SCENES: usize = 256;

fn default_resident_scenes() -> usize {
    DEFAULT_RESIDENT_SCENES
}

fn default_open_scenes() -> usize {
    actorcast_zoo::StreamConfig::default().open_scenes
}

/// Simulated scenes of the [`PresetName::Large`] preset's world on simulated data: 2,000 of 20 s
/// (the quick preset's 240 × 8.3, so 1,200 training scenes; more than
/// [`DEFAULT_RESIDENT_SCENES`], so every part streams from its logs).
///
/// Its real-data chains pretrain on quick's 160 simulated scenes, chosen on validation: with the
/// rotation, the sim → real Eq. 5 stage's validation displacement as trained was 1.065 / 1.013 m
/// (val15 / val40 validation splits) on 160 scenes against 1.081 / 1.072 m on 2,000, and the best
/// model's 0.932 / 0.984 m against 0.932 / 0.985 m. Without it, 160, 2,000 and 10,000 scenes
/// were within 0.006 m of each other (`docs/bench-history.md`, 2026-12-24).
pub const LARGE_SIM_SCENES: usize = 2_000;

/// The number of folds of [`CalibrationFit::CrossFit`]: the 3:1:1 split's training and validation
/// scenes are four fifths, so four folds of one fifth each, and every fold model trains on three
/// fifths, as many scenes as the run's own model.
pub const CROSS_FIT_FOLDS: usize = 4;

/// Where the σ̂ recalibration of each Eq. 5 model is fitted (beyond the paper; never on test scenes).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CalibrationFit {
    /// On the model's own raw predictions on the validation split (one fifth of the scenes). Enough
    /// where the split has many scenes (the simulated presets: 48).
    #[default]
    Validation,
    /// Cross-fitted over the training and validation scenes, for small real splits: the validation
    /// split is fold 0 (predicted by the run's model) and the training split is cut into
    /// [`CROSS_FIT_FOLDS`]` − 1` more folds; for each, the Eq. 5 chains (every model the Eq. 5 models
    /// start from that trains on the split; simulated pretraining is shared) are trained again on the
    /// other training scenes plus the validation scenes, with the same schedules, validated on the
    /// held-out fold, and predict it. The map is fitted on all four folds' out-of-fold predictions:
    /// four times the validation split's scenes, and no prediction of a scene by a model trained on it.
    CrossFit,
}

impl CalibrationFit {
    /// Every choice, in the order the command line lists them.
    pub const ALL: [CalibrationFit; 2] = [CalibrationFit::Validation, CalibrationFit::CrossFit];

    /// The command line's name (`validation`, `cross-fit`).
    pub fn id(self) -> &'static str {
        match self {
            CalibrationFit::Validation => "validation",
            CalibrationFit::CrossFit => "cross-fit",
        }
    }
}

impl std::str::FromStr for CalibrationFit {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|c| c.id() == s)
            .ok_or_else(|| format!("unknown calibration fit `{s}` (expected validation or cross-fit)"))
    }
}

fn mnv2(width: f64, raster: &RasterConfig, decoder: Decoder, loss: LossKind, head: usize) -> ModelConfig {
    ModelConfig {
        backbone: Backbone::MobilenetV2,
        width,
        use_state: true,
        head_size: head,
        decoder,
        loss,
        raster: raster.clone(),
        ..ModelConfig::default()
    }
}

fn schedule(iterations: u64, batch: usize, lr: f64, decay_every: u64, seed: u64) -> TrainConfig {
    TrainConfig {
        iterations,
        batch_size: batch,
        learning_rate: lr,
        lr_decay: 0.9,
        lr_decay_every: decay_every,
        seed,
        checkpoint_every: (iterations / 10).max(10),
        val_every: (iterations / 5).max(10),
        val_max_samples: Some(1024),
        resume: true,
        loader_threads: 1,
        prefetch: 3,
        ..TrainConfig::default()
    }
}

/// The point model (Eq. 2) and its uncertainty fine-tune (Eq. 5), as the paper trains its best model,
/// then (beyond the paper) the same fine-tune of the same point model with along/cross-track σ
/// ([`along_cross_stage`]).
fn two_stage(prefix: &str, point: ModelConfig, t1: TrainConfig, mut t2: TrainConfig) -> Vec<ModelSpec> {
    // σ̂ starts at the point model's error per step (a constant 1 m start left the short fine-tune
    // underconfident at 1 s and overconfident at 3 s).
    t2.sigma_init = SigmaInit::FromErrors;
    let mut unc = point.clone();
    unc.loss = LossKind::Nll;
    let point_key = format!("{prefix}-eq2");
    let eq5 = ModelSpec {
        key: format!("{prefix}-eq5"),
        model: unc,
        train: t2,
        init_from: Some(point_key.clone()),
        train_on: TrainOn::Split,
        variant: None,
        linear_prior: false,
    };
    let ac = along_cross_stage(&eq5);
    vec![
        ModelSpec {
            key: point_key,
            model: point,
            train: t1,
            init_from: None,
            train_on: TrainOn::Split,
            variant: None,
            linear_prior: false,
        },
        eq5,
        ac,
    ]
}

/// Past positions in the state input of [`Preset::for_real_data`]'s networks: the 10 past states at
/// 10 Hz that WOMD scenarios give (1 s).
pub const REAL_STATE_HISTORY: usize = 10;

/// The along/cross-track σ variant of an Eq. 5 stage (key `<key>-ac`, method name "… (Eq. 5,
/// along/cross σ)"): the same point model, schedule and `SigmaInit::FromErrors` (σ_along and σ_cross
/// start at the point model's RMS along- and cross-track errors per step), with two σ per step
/// ([`SigmaKind::AlongCross`]).
fn along_cross_stage(eq5: &ModelSpec) -> ModelSpec {
    let mut ac = eq5.clone();
    ac.key = format!("{}-ac", eq5.key);
    ac.model.sigma = SigmaKind::AlongCross;
    ac
}

/// Iteration counts of [`Preset::for_real_data`]'s chains (the Eq. 5 stages keep the preset's).
#[derive(Debug, Clone, Copy)]
struct RealSchedule {
    /// Simulated scenes for pretraining.
    sim_scenes: usize,
    /// Eq. 2 steps on the real split alone, and the learning-rate halving period.
    real: u64,
    real_decay_every: u64,
    /// Eq. 2 pretraining steps on the simulated scenes, and the halving period.
    pretrain: u64,
    pretrain_decay_every: u64,
    /// Eq. 2 fine-tuning steps on the real split after pretraining, their starting rate and halving period.
    finetune: u64,
    finetune_lr: f64,
    finetune_decay_every: u64,
    /// Validations per training run.
    validations: u64,
    /// Early stopping of the Eq. 2 stages ([`TrainConfig::patience`]): stop after this many
    /// validations in a row without a new best. The saved model is the best validated one either
    /// way, so stopping only saves the steps after it.
    patience: Option<usize>,
    /// Rotation augmentation of every stage of the chains, the simulated pretraining included
    /// ([`TrainConfig::rotation_deg`], degrees; 0: none).
    rotation_deg: f64,
}

impl RealSchedule {
    fn of(name: PresetName) -> Self {
        match name {
            PresetName::Smoke => Self {
                sim_scenes: 6,
                real: 40,
                real_decay_every: 20_000,
                pretrain: 40,
                pretrain_decay_every: 20_000,
                finetune: 20,
                finetune_lr: 5e-4,
                finetune_decay_every: 20_000,
                validations: 2,
                patience: None,
                rotation_deg: 0.0,
            },
            // Two chains in the quick budget: at most 1,500 + 1,500 + 800 Eq. 2 steps and two 300-step
            // Eq. 5 stages (4,400 steps, as many as the simulated quick preset trains). On the real
            // validation splits of `val15`, `val40` and both pooled, the real-only and the simulated
            // Eq. 2 stages were best at their first validation (step 300; later ones overfit the
            // ~30 training scenes), and in none of 15 Eq. 2 stages (cross-fit folds included) did a
            // new best follow a validation without one: a patience of 1 validation stops them at
            // step 600 and saves the same models (`docs/bench-history.md`, 2026-12-24).
            PresetName::Quick | PresetName::Ablation | PresetName::Large => Self {
                sim_scenes: 160,
                real: 1_500,
                real_decay_every: 400,
                pretrain: 1_500,
                pretrain_decay_every: 400,
                finetune: 800,
                finetune_lr: 3e-4,
                finetune_decay_every: 200,
                validations: 5,
                patience: Some(1),
                // The large preset turns every training sample by up to ±10° (quick keeps its
                // 20-minute budget on 50 real scenes): on both cross-set directions this lowers
                // the validation displacement of every real-split stage as trained (val40's
                // Eq. 2 1.089 → 1.006 m, Eq. 5 1.034 → 0.994 m), and the Eq. 2 stages keep
                // improving to the end of their budget instead of overfitting after step 300.
                rotation_deg: if name == PresetName::Large { 10.0 } else { 0.0 },
            },
            PresetName::Paper => Self {
                sim_scenes: 500,
                real: 200_000,
                real_decay_every: 20_000,
                pretrain: 200_000,
                pretrain_decay_every: 20_000,
                finetune: 100_000,
                finetune_lr: 1e-4,
                finetune_decay_every: 20_000,
                validations: 10,
                patience: None,
                rotation_deg: 0.0,
            },
        }
    }
}

impl Preset {
    /// The preset's configuration for a seed.
    pub fn new(name: PresetName, seed: u64) -> Self {
        let lstm = Decoder::Lstm { hidden: 128, increments: true };
        match name {
            PresetName::Smoke => {
                let raster = RasterConfig::with_size_same_view(32);
                let point = mnv2(0.25, &raster, lstm, LossKind::Mse, 64);
                let mut t1 = schedule(40, 8, 1e-3, 20_000, seed);
                t1.val_max_samples = Some(64);
                let mut t2 = schedule(20, 8, 1e-3, 20_000, seed);
                t2.val_max_samples = Some(64);
                Preset {
                    name,
                    sim: SimConfig { scenes: 6, seconds: 10.0, ..SimConfig::default() },
                    train_stride: 5,
                    eval_stride: 10,
                    models: two_stage("mnv2-lstm", point, t1, t2),
                    mc_passes: 8,
                    occlusion_stride: 8,
                    bootstrap_resamples: 200,
                    calibration: CalibrationFit::Validation,
                    stream_open_scenes: default_open_scenes(),
                    resident_scenes: DEFAULT_RESIDENT_SCENES,
                }
            }
            PresetName::Quick => {
                let raster = RasterConfig::with_size_same_view(64);
                let point = mnv2(0.5, &raster, lstm, LossKind::Mse, 512);
                Preset {
                    name,
                    sim: SimConfig { scenes: 240, seconds: 20.0, ..SimConfig::default() },
                    train_stride: 1,
                    eval_stride: 2,
                    // A short schedule needs a steeper decay than the paper's ×0.9 per 20,000 steps: ×0.5
                    // every 1,100 (Eq. 2, validated every 400 steps to keep the best of eleven) and every 150
                    // (Eq. 5, from a lower 10⁻⁴: the fine-tune starts from a trained model and σ̂ = 1 m
                    // everywhere) steps. The fine-tune keeps the validated iteration with the best
                    // displacement: this short, its NLL keeps falling (σ̂ still sharpening) after its
                    // positions have started to get worse.
                    //
                    // Beyond the paper, for an endpoint that does not move with training noise or the
                    // CPU's rounding (chosen on validation, `docs/bench-history.md`, 2026-12-24): every
                    // stage validates and keeps its weight average at d = 0.998 (the fine-tunes' from the
                    // Eq. 2 weights they start from), and the fine-tunes ramp their rate up over 60
                    // steps. Two training seeds on one split then give Eq. 5 within 0.001 m and Eq. 2
                    // within 0.004 m, against 0.04 m without.
                    models: two_stage(
                        "mnv2-lstm",
                        point,
                        TrainConfig {
                            lr_decay: 0.5,
                            val_every: 400,
                            weight_average: Some(0.998),
                            ..schedule(4_400, 32, 1e-3, 1_100, seed)
                        },
                        TrainConfig {
                            lr_decay: 0.5,
                            select_by: SelectBy::Displacement,
                            warmup_steps: 60,
                            weight_average: Some(0.998),
                            ..schedule(300, 32, 1e-4, 150, seed)
                        },
                    ),
                    mc_passes: 100,
                    occlusion_stride: 4,
                    bootstrap_resamples: 1_000,
                    calibration: CalibrationFit::Validation,
                    stream_open_scenes: default_open_scenes(),
                    resident_scenes: DEFAULT_RESIDENT_SCENES,
                }
            }
            PresetName::Large => {
                let quick = Preset::new(PresetName::Quick, seed);
                Preset { name, sim: SimConfig { scenes: LARGE_SIM_SCENES, ..quick.sim.clone() }, ..quick }
            }
            PresetName::Ablation => {
                let fading = RasterConfig::with_size_same_view(64);
                let no_fading = RasterConfig { history: 1, ..fading.clone() };
                let t = || schedule(2_000, 32, 1e-3, 1_000, seed);
                let model = |backbone: Backbone, raster: &RasterConfig, state: bool| ModelConfig {
                    backbone,
                    width: 0.5,
                    use_state: state,
                    head_size: 512,
                    raster: raster.clone(),
                    ..ModelConfig::default()
                };
                let spec = |key: &str, m: ModelConfig| ModelSpec {
                    key: key.into(),
                    model: m,
                    train: t(),
                    init_from: None,
                    train_on: TrainOn::Split,
                    variant: None,
                    linear_prior: false,
                };
                let mut models = vec![
                    spec("alexnet-nofade-nostate", model(Backbone::Alexnet, &no_fading, false)),
                    spec("alexnet-fade-nostate", model(Backbone::Alexnet, &fading, false)),
                    spec("alexnet-nofade-state", model(Backbone::Alexnet, &no_fading, true)),
                    spec("alexnet-fade-state", model(Backbone::Alexnet, &fading, true)),
                    spec("vgg19", model(Backbone::Vgg19, &fading, true)),
                    spec("resnet50", model(Backbone::Resnet50, &fading, true)),
                    spec("mnv2-eq2", model(Backbone::MobilenetV2, &fading, true)),
                ];
                let mut eq5 = model(Backbone::MobilenetV2, &fading, true);
                eq5.loss = LossKind::Nll;
                models.push(ModelSpec {
                    key: "mnv2-eq5".into(),
                    model: eq5,
                    train: TrainConfig { sigma_init: SigmaInit::FromErrors, ..schedule(800, 32, 3e-4, 400, seed) },
                    init_from: Some("mnv2-eq2".into()),
                    train_on: TrainOn::Split,
                    variant: None,
                    linear_prior: false,
                });
                let lstm_point = mnv2(0.5, &fading, lstm, LossKind::Mse, 512);
                models.extend(two_stage("mnv2-lstm", lstm_point, t(), schedule(800, 32, 3e-4, 400, seed)));
                Preset {
                    name,
                    sim: SimConfig { scenes: 40, seconds: 20.0, ..SimConfig::default() },
                    train_stride: 2,
                    eval_stride: 5,
                    models,
                    mc_passes: 100,
                    occlusion_stride: 4,
                    bootstrap_resamples: 1_000,
                    calibration: CalibrationFit::Validation,
                    stream_open_scenes: default_open_scenes(),
                    resident_scenes: DEFAULT_RESIDENT_SCENES,
                }
            }
            PresetName::Paper => {
                let raster = RasterConfig::default();
                let point = mnv2(1.0, &raster, lstm, LossKind::Mse, 4096);
                Preset {
                    name,
                    sim: SimConfig { scenes: 500, seconds: 20.0, ..SimConfig::default() },
                    train_stride: 1,
                    eval_stride: 1,
                    models: two_stage(
                        "mnv2-lstm",
                        point,
                        schedule(200_000, 64, 1e-4, 20_000, seed),
                        schedule(100_000, 64, 1e-4, 20_000, seed),
                    ),
                    mc_passes: 100,
                    occlusion_stride: 5,
                    bootstrap_resamples: 1_000,
                    calibration: CalibrationFit::Validation,
                    stream_open_scenes: default_open_scenes(),
                    resident_scenes: DEFAULT_RESIDENT_SCENES,
                }
            }
        }
    }

    /// The preset for real logs (`--data`, §4's real-traffic setting): the preset's own two-stage
    /// model (Eq. 2, then Eq. 5 fine-tuned from it) trains on the real training split alone, and a
    /// second chain of the same network is *pretrained on the built-in world* (`sim` scenes, free and
    /// plentiful), fine-tuned on the real training split, then given its Eq. 5 stage. Both chains'
    /// rows stand in Table 1; every model is validated (and its saved iteration chosen) on the real
    /// validation split. The networks read the state and its [`REAL_STATE_HISTORY`] past positions
    /// ([`ModelConfig::state_history`]) and predict the residual to the linear model fitted on the
    /// same input on their training scenes ([`ModelSpec::linear_prior`]).
    ///
    /// An along/cross-track σ stage of the preset (the last model, fine-tuned from the same point
    /// model) is kept for the real-split chain, with the same input and prior; the sim-to-real chain
    /// gets none (one beyond-the-paper row is enough to compare, and the budget stays the preset's).
    ///
    /// The σ̂ recalibration is cross-fitted ([`CalibrationFit::CrossFit`]) except in the paper preset
    /// (whose 200,000-step chains would train three more times): a real validation split of a few
    /// dozen scenes is too few to fit per-step maps that carry over to other scenes.
    pub fn for_real_data(mut self) -> Self {
        if self.name != PresetName::Paper {
            self.calibration = CalibrationFit::CrossFit;
        }
        let along_cross = match self.models.last() {
            Some(m) if m.model.along_cross() => self.models.pop(),
            _ => None,
        };
        let n = self.models.len();
        let chain_ok = n >= 2 && self.models[n - 1].init_from.as_deref() == Some(self.models[n - 2].key.as_str());
        if !chain_ok {
            self.models.extend(along_cross);
            return self;
        }
        let s = RealSchedule::of(self.name);
        let (mut point, mut unc) = (self.models[n - 2].clone(), self.models[n - 1].clone());
        // Real training splits are small: start every network at the linear model fitted on its
        // training scenes, reading the state and the 10 past positions WOMD gives (1 s at 10 Hz),
        // which the networks read too. On the validation splits of `val15` and `val40` this linear
        // model is 19 % and 29 % closer than the one on the 3-D state (`docs/bench-history.md`).
        for m in [&mut point, &mut unc] {
            m.model.kinematic_prior = false;
            m.model.state_history = REAL_STATE_HISTORY;
            m.linear_prior = true;
        }
        let retime = |mut t: TrainConfig, iterations: u64, lr: f64, every: u64| {
            t.iterations = iterations;
            t.learning_rate = lr;
            t.lr_decay_every = every;
            t.checkpoint_every = (iterations / 10).max(10);
            t.val_every = (iterations / s.validations).max(10);
            t.patience = s.patience;
            t
        };
        self.sim.scenes = s.sim_scenes;
        let real_point =
            ModelSpec { train: retime(point.train.clone(), s.real, point.train.learning_rate, s.real_decay_every), ..point.clone() };
        let pre_key = format!("sim-{}", point.key);
        let pre = ModelSpec {
            key: pre_key.clone(),
            train: retime(point.train.clone(), s.pretrain, point.train.learning_rate, s.pretrain_decay_every),
            train_on: TrainOn::Sim,
            variant: Some("sim only".into()),
            ..point.clone()
        };
        let ft_key = format!("s2r-{}", point.key);
        let ft = ModelSpec {
            key: ft_key.clone(),
            train: retime(point.train.clone(), s.finetune, s.finetune_lr, s.finetune_decay_every),
            init_from: Some(pre_key),
            variant: Some("sim → real".into()),
            ..point.clone()
        };
        let ft_unc =
            ModelSpec { key: format!("s2r-{}", unc.key), init_from: Some(ft_key), variant: Some("sim → real".into()), ..unc.clone() };
        let real_ac = along_cross.map(|_| along_cross_stage(&unc));
        self.models.truncate(n - 2);
        self.models.extend([real_point, unc, pre, ft, ft_unc]);
        self.models.extend(real_ac);
        for m in &mut self.models {
            m.train.rotation_deg = s.rotation_deg;
        }
        self
    }

    /// The models [`CalibrationFit::CrossFit`] trains again per fold, in preset order: every Eq. 5
    /// (NLL) model and the models it starts from, transitively, that train on the split (models
    /// pretrained on simulated scenes never see a real scene, so every fold shares them).
    pub fn cross_fit_models(&self) -> Vec<&ModelSpec> {
        let mut needed = vec![false; self.models.len()];
        for i in (0..self.models.len()).rev() {
            let m = &self.models[i];
            if m.model.loss == LossKind::Nll {
                needed[i] = true;
            }
            if needed[i]
                && let Some(p) = &m.init_from
                && let Some(j) = self.models[..i].iter().position(|x| &x.key == p)
            {
                needed[j] = true;
            }
        }
        self.models.iter().zip(needed).filter(|(m, n)| *n && m.train_on == TrainOn::Split).map(|(m, _)| m).collect()
    }

    /// Every model starts from `prior` (overrides the preset's: none on simulated data, the linear
    /// model on the state and past positions on real data). A model without the state input keeps none.
    pub fn with_prior(mut self, prior: Prior) -> Self {
        for m in &mut self.models {
            let on = m.model.use_state;
            m.model.kinematic_prior = on && prior == Prior::ConstantVelocity;
            m.model.linear_prior = None;
            m.linear_prior = on && prior == Prior::Linear;
        }
        self
    }

    /// Overrides the number of scenes.
    pub fn with_scenes(mut self, scenes: usize) -> Self {
        self.sim.scenes = scenes;
        self
    }

    /// Overrides every model's iteration count (fine-tuning stages get a third of it), keeping the
    /// checkpoint and validation cadence proportional.
    pub fn with_iterations(mut self, iterations: u64) -> Self {
        for m in &mut self.models {
            let it = if m.init_from.is_some() { (iterations / 3).max(1) } else { iterations };
            m.train.iterations = it;
            m.train.checkpoint_every = (it / 10).max(10);
            m.train.val_every = (it / 5).max(10);
        }
        self
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn every_training_preset_has_one_along_cross_row_fine_tuned_from_its_point_model() {
        for name in PresetName::ALL {
            for real in [false, true] {
                let p = if real { Preset::new(name, 0).for_real_data() } else { Preset::new(name, 0) };
                let ac: Vec<&ModelSpec> = p.models.iter().filter(|m| m.model.along_cross()).collect();
                assert_eq!(ac.len(), 1, "{name:?} real {real}");
                let ac = ac[0];
                let eq5 = p.models.iter().find(|m| m.key == ac.key.trim_end_matches("-ac")).unwrap();
                // The same stage as the isotropic Eq. 5 model but for the σ head.
                assert_eq!(ac.init_from, eq5.init_from, "{name:?}");
                assert_eq!(ac.train, eq5.train);
                assert_eq!(ModelConfig { sigma: SigmaKind::Isotropic, ..ac.model.clone() }, eq5.model);
                assert_eq!(ac.train.sigma_init, SigmaInit::FromErrors);
                assert!(ac.method_name().contains("along/cross σ"), "{}", ac.method_name());
                // Its source is trained before it.
                let src = p.models.iter().position(|m| Some(&m.key) == ac.init_from.as_ref()).unwrap();
                assert!(src < p.models.iter().position(|m| m.key == ac.key).unwrap());
                ac.model.validate().unwrap();
                if real {
                    assert!(ac.linear_prior && !ac.model.kinematic_prior && ac.variant.is_none());
                    // Both chains' networks (six) read the 10 past positions and start at the linear
                    // model on the same input; the ablation's other rows stay as they are.
                    let chain: Vec<&ModelSpec> = p.models.iter().filter(|m| m.linear_prior).collect();
                    assert_eq!(chain.len(), 6, "{name:?}");
                    assert!(chain.iter().all(|m| m.model.state_history == REAL_STATE_HISTORY && !m.model.kinematic_prior));
                    assert!(p.models.iter().all(|m| m.linear_prior || m.model.state_history == 0));
                }
            }
        }
        let smoke = Preset::new(PresetName::Smoke, 0);
        let ac = smoke.models.iter().find(|m| m.model.along_cross()).unwrap();
        assert_eq!((ac.key.as_str(), ac.train.iterations), ("mnv2-lstm-eq5-ac", 20), "the smoke row stays tiny");
        assert_eq!(ac.method_name(), "MobileNet-v2 ×0.25 LSTM (Eq. 5, along/cross σ)");
    }

    #[test]
    fn the_large_preset_is_the_quick_one_on_thousands_of_streamed_scenes_or_turned_real_samples() {
        for real in [false, true] {
            let of = |name| if real { Preset::new(name, 7).for_real_data() } else { Preset::new(name, 7) };
            let (quick, large) = (of(PresetName::Quick), of(PresetName::Large));
            // Thousands of simulated scenes, streamed; beside real data quick's 160 pretraining scenes.
            let want = if real { quick.sim.scenes } else { LARGE_SIM_SCENES };
            assert_eq!(large.sim.scenes, want, "real {real}");
            assert!(real || (large.sim.scenes > 8 * quick.sim.scenes && large.sim.scenes > large.resident_scenes));
            let mut same = serde_json::to_value(&large).unwrap();
            same["name"] = serde_json::to_value(PresetName::Quick).unwrap();
            same["sim"]["scenes"] = quick.sim.scenes.into(); // a no-op beside real data
            // Beside real data its chains turn their samples (the test below), quick's do not.
            for m in same["models"].as_array_mut().unwrap() {
                let turned = m["train"].as_object_mut().unwrap().remove("rotation_deg");
                assert_eq!(turned.is_some(), real, "real {real}");
            }
            assert_eq!(same, serde_json::to_value(&quick).unwrap(), "real {real}");
        }
        assert_eq!("large".parse::<PresetName>(), Ok(PresetName::Large));
        assert!("huge".parse::<PresetName>().unwrap_err().contains("quick, large, smoke"));
    }

    #[test]
    fn the_large_real_chains_turn_every_training_sample_by_up_to_ten_degrees() {
        let large = Preset::new(PresetName::Large, 0).for_real_data();
        assert_eq!(large.models.len(), 6, "both chains and the along/cross stage");
        assert!(large.models.iter().all(|m| m.train.rotation_deg == 10.0), "the simulated pretraining too");
        // Every other preset and data turn nothing (quick keeps its time budget).
        for name in PresetName::ALL {
            assert!(Preset::new(name, 0).models.iter().all(|m| m.train.rotation_deg == 0.0), "{name:?}");
            if name != PresetName::Large {
                assert!(Preset::new(name, 0).for_real_data().models.iter().all(|m| m.train.rotation_deg == 0.0), "{name:?}");
            }
        }
    }

    #[test]
    fn the_quick_real_chains_stop_their_eq2_stages_at_the_first_validation_without_a_new_best() {
        let quick = Preset::new(PresetName::Quick, 0).for_real_data();
        for m in &quick.models {
            let want = (m.model.loss == LossKind::Mse).then_some(1);
            assert_eq!(m.train.patience, want, "{}", m.key);
            if want.is_some() {
                assert_eq!(m.train.iterations / m.train.val_every, 5, "{}: five validations", m.key);
            }
        }
        assert_eq!(quick.models.iter().filter(|m| m.train.patience.is_some()).count(), 3, "real, simulated and sim → real Eq. 2");
        // The simulated preset, the paper's schedule and the smoke run keep every step.
        for p in [
            Preset::new(PresetName::Quick, 0),
            Preset::new(PresetName::Paper, 0).for_real_data(),
            Preset::new(PresetName::Smoke, 0).for_real_data(),
        ] {
            assert!(p.models.iter().all(|m| m.train.patience.is_none()), "{:?}", p.name);
        }
    }

    #[test]
    fn real_runs_cross_fit_their_calibration_and_retrain_only_the_eq5_chains() {
        for name in PresetName::ALL {
            assert_eq!(Preset::new(name, 0).calibration, CalibrationFit::Validation, "{name:?}");
            let want = if name == PresetName::Paper { CalibrationFit::Validation } else { CalibrationFit::CrossFit };
            assert_eq!(Preset::new(name, 0).for_real_data().calibration, want, "{name:?}");
        }
        let keys = |p: &Preset| p.cross_fit_models().iter().map(|m| m.key.clone()).collect::<Vec<_>>();
        // The real chains: both point models and the three σ stages; the simulated pretraining is shared.
        assert_eq!(
            keys(&Preset::new(PresetName::Quick, 0).for_real_data()),
            ["mnv2-lstm-eq2", "mnv2-lstm-eq5", "s2r-mnv2-lstm-eq2", "s2r-mnv2-lstm-eq5", "mnv2-lstm-eq5-ac"]
        );
        // The ablation's point-only rows calibrate nothing, so no fold retrains them.
        assert_eq!(
            keys(&Preset::new(PresetName::Ablation, 0)),
            ["mnv2-eq2", "mnv2-eq5", "mnv2-lstm-eq2", "mnv2-lstm-eq5", "mnv2-lstm-eq5-ac"]
        );
        for c in CalibrationFit::ALL {
            assert_eq!(c.id().parse::<CalibrationFit>(), Ok(c));
        }
        assert!("crossfit".parse::<CalibrationFit>().unwrap_err().contains("expected validation or cross-fit"));
    }
}
