//! End to end on a hand-built scene: rasters rendered on the fly by the CPU rasterizer, training,
//! `Predictor`, MC dropout and occlusion sensitivity.
#![allow(clippy::unwrap_used)]

use std::ops::ControlFlow;
use std::sync::Arc;

use crate::common::tiny;
use actorcast_scene::{DVec2, Lane, Predictor, SampleConfig, Scene, extract_samples};
use actorcast_zoo::{
    Backbone, BatchSource, Dataset, Decoder, HostBatch, LossKind, McDropout, TrainConfig, TrainedModel, add_epistemic, mc_dropout,
    mc_dropout_seeded, occlusion_sensitivity, predict_total_uncertainty, render_occlusion_png, train,
};

/// A straight two-lane road along +x with three vehicles at 4, 8 and 12 m/s.
fn road_scene() -> Scene {
    let lanes = vec![
        Lane { id: 1, centerline: vec![DVec2::new(-50.0, -2.0), DVec2::new(300.0, -2.0)], ..Default::default() },
        Lane { id: 2, centerline: vec![DVec2::new(300.0, 2.0), DVec2::new(-50.0, 2.0)], ..Default::default() },
    ];
    crate::common::straight_road(lanes, &[(1, 4.0, -2.0, 0.0), (2, 8.0, -2.0, 20.0), (3, 12.0, 2.0, 5.0)], 40)
}

#[test]
fn trains_on_rendered_rasters_and_predicts_through_the_predictor_trait() {
    let _guard = crate::common::serial();
    let scene = Arc::new(road_scene());
    let model = tiny(Backbone::MobilenetV2, Decoder::Fc, LossKind::Nll, 32);
    let sample_cfg = SampleConfig { horizon: model.horizon, ..SampleConfig::default() };
    let set = Dataset::from_scenes("train", vec![scene.clone()], &sample_cfg, &model).unwrap();
    assert_eq!(set.len(), 3 * (40 - 5 - 4 + 1));
    // The batch holds real rasters: the actor of interest (red) is drawn.
    let mut hb = HostBatch::default();
    set.fill(&[0, 1], &mut hb).unwrap();
    assert_eq!((hb.len, hb.size, hb.images.len()), (2, 32, 2 * 3 * 32 * 32));
    assert!(hb.images.iter().any(|&v| v > 0.5));
    // 4 m/s · 0.1 s ahead, on the lane.
    assert!((hb.targets[0] - 0.4).abs() < 1e-5 && hb.targets[1].abs() < 1e-5, "{:?}", &hb.targets[..2]);

    let tmp = tempfile::tempdir().unwrap();
    let tc = TrainConfig { iterations: 6, batch_size: 8, learning_rate: 1e-3, val_every: 3, loader_threads: 2, ..TrainConfig::default() };
    let report = train(&model, &tc, &set, Some(&set), tmp.path(), &mut |_| ControlFlow::Continue(())).unwrap();
    assert_eq!(report.history.len(), 2);

    let m = TrainedModel::load(&report.model_dir).unwrap();
    let samples = extract_samples(&scene, &sample_cfg).unwrap();
    let preds = m.predict_samples(&scene, &samples[..5]).unwrap();
    assert_eq!(preds.len(), 5);
    for p in &preds {
        p.validate(4).unwrap();
        assert!(p.sigma.is_some());
    }
    assert!(m.name().contains("MobileNet-v2"));

    // MC dropout: p = 0 gives no variance, p = 0.5 some; σ̂ is averaged.
    let none = mc_dropout(&m, &scene, &samples[..2], 10, 0.0).unwrap();
    assert!(none.iter().all(|r| r.variance.iter().all(|&v| v < 1e-9)));
    let some = mc_dropout(&m, &scene, &samples[..2], 20, 0.5).unwrap();
    assert_eq!((some.len(), some[0].mean.len(), some[0].passes), (2, 4, 20));
    assert!(some.iter().any(|r| r.variance.iter().any(|&v| v > 0.0)));
    assert!(some[0].mean_sigma.as_ref().is_some_and(|s| s.len() == 4));
    assert!(mc_dropout(&m, &scene, &samples[..1], 1, 0.5).is_err());

    // Total uncertainty: the deterministic positions, σ_total² = σ̂² + var_MC (p = 0: σ̂ itself).
    let total0 = predict_total_uncertainty(&m, &scene, &samples[..2], 10, 0.0).unwrap();
    let total = predict_total_uncertainty(&m, &scene, &samples[..2], 20, 0.5).unwrap();
    for (i, (t0, t)) in total0.iter().zip(&total).enumerate() {
        assert_eq!(t0.points, preds[i].points);
        assert_eq!(t.points, preds[i].points);
        let (s, s0, st) = (preds[i].sigma.as_ref().unwrap(), t0.sigma.as_ref().unwrap(), t.sigma.as_ref().unwrap());
        for h in 0..4 {
            assert!((s0[h] - s[h]).abs() < 1e-6, "p = 0 adds nothing");
            assert!(st[h] >= s[h] - 1e-9, "the epistemic part never lowers σ");
        }
    }
    let grew = total.iter().zip(&preds).any(|(t, p)| t.sigma.as_ref().unwrap().iter().zip(p.sigma.as_ref().unwrap()).any(|(a, b)| a > b));
    assert!(grew, "dropout at p = 0.5 spreads the positions");

    // Occlusion sensitivity over the 32 px raster with a 15 px box every 4 px (+ the flush edge).
    let occ = occlusion_sensitivity(&m, &scene, &samples[0], 15, 4).unwrap();
    assert_eq!(occ.grid_side, 6); // 0, 4, 8, 12, 16, 17
    assert_eq!(occ.grid.len(), 36);
    assert_eq!(occ.pixels.len(), 32 * 32);
    assert!(occ.grid.iter().all(|v| v.is_finite() && *v >= 0.0));
    assert!(occ.grid.iter().any(|&v| v > 0.0));
    let png = render_occlusion_png(&occ).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    assert!(occlusion_sensitivity(&m, &scene, &samples[0], 40, 4).is_err());
}

#[test]
fn a_dataset_rejects_samples_it_cannot_serve() {
    let _guard = crate::common::serial();
    let scene = Arc::new(road_scene());
    let model = tiny(Backbone::MobilenetV2, Decoder::Fc, LossKind::Mse, 32);
    let samples = extract_samples(&scene, &SampleConfig { horizon: 30, ..SampleConfig::default() }).unwrap();
    let e = Dataset::new("val", vec![scene.clone()], vec![(0, samples[0].clone())], &model).unwrap_err().to_string();
    assert!(e.contains("val") && e.contains("H = 4"), "{e}");
    let e = Dataset::new("val", vec![scene], vec![(3, samples[0].clone())], &model).unwrap_err().to_string();
    assert!(e.contains("scene 3"), "{e}");
}

/// Mean over samples and steps of one MC-dropout statistic.
fn mean_of(r: &[McDropout], f: impl Fn(&McDropout) -> &[f64]) -> f64 {
    let v: Vec<f64> = r.iter().flat_map(|m| f(m).iter().copied()).collect();
    v.iter().sum::<f64>() / v.len() as f64
}

#[test]
fn mc_dropout_on_host_slices_has_burns_law_and_is_reproducible() {
    let _guard = crate::common::serial();
    let scene = road_scene();
    let cfg = actorcast_zoo::ModelConfig {
        dropout: 0.5,
        ..tiny(Backbone::MobilenetV2, Decoder::Lstm { hidden: 16, increments: true }, LossKind::Nll, 32)
    };
    let device = burn::tensor::Device::flex();
    device.seed(7);
    let mut m = TrainedModel::from_net(cfg.init(&device), &device).unwrap();
    assert!(m.uses_fused_cnn(), "the host path needs the folded CNN");
    let sample_cfg = actorcast_scene::SampleConfig { horizon: cfg.horizon, ..actorcast_scene::SampleConfig::default() };
    let samples = extract_samples(&scene, &sample_cfg).unwrap();
    let samples = &samples[..6];

    // Reproducible: the same seed gives the same statistics, whatever ran in between; another
    // seed other masks; the batch size does not change a value.
    let a = mc_dropout_seeded(&m, &scene, samples, 40, 0.5, 11).unwrap();
    let _ = mc_dropout_seeded(&m, &scene, samples, 40, 0.5, 99).unwrap();
    assert_eq!(a, mc_dropout_seeded(&m, &scene, samples, 40, 0.5, 11).unwrap());
    assert_ne!(a, mc_dropout_seeded(&m, &scene, samples, 40, 0.5, 12).unwrap());
    assert_eq!(mc_dropout(&m, &scene, samples, 40, 0.5).unwrap(), mc_dropout(&m, &scene, samples, 40, 0.5).unwrap());
    let bs = m.batch_size;
    m.batch_size = 4;
    let rebatched = mc_dropout_seeded(&m, &scene, samples, 40, 0.5, 11).unwrap();
    for (x, y) in a.iter().zip(&rebatched) {
        for (u, v) in x.variance.iter().zip(&y.variance) {
            assert!((u - v).abs() <= 1e-5 * (1.0 + v.abs()), "batch 4 vs {bs}: {u} vs {v}");
        }
    }
    m.batch_size = bs;

    // p = 0 on host slices: no spread, and the mean is the deterministic prediction.
    let det = m.predict_raw(&scene, samples).unwrap();
    for (r, p) in mc_dropout(&m, &scene, samples, 4, 0.0).unwrap().iter().zip(&det) {
        assert!(r.variance.iter().all(|&v| v < 1e-9));
        for (a, b) in r.mean.iter().zip(&p.points) {
            assert!((*a - *b).length() < 1e-4, "{a} vs {b}");
        }
    }

    // The same law as burn's dropout (`set_fused_head(false)`): with 400 passes the mean spread
    // and the mean σ̂ agree to a few per cent (sampling error of the variance ≈ 7 % per value).
    let host = mc_dropout_seeded(&m, &scene, samples, 400, 0.5, 3).unwrap();
    m.set_fused_head(false);
    let burn = mc_dropout_seeded(&m, &scene, samples, 400, 0.5, 3).unwrap();
    let (vh, vb) = (mean_of(&host, |r| &r.variance), mean_of(&burn, |r| &r.variance));
    assert!(vb > 0.0 && (vh / vb - 1.0).abs() < 0.15, "mean MC variance: host {vh} vs burn {vb}");
    let (sh, sb) = (mean_of(&host, |r| r.mean_sigma.as_deref().unwrap()), mean_of(&burn, |r| r.mean_sigma.as_deref().unwrap()));
    assert!((sh / sb - 1.0).abs() < 0.05, "mean σ̂: host {sh} vs burn {sb}");
    // Burn's path is reproducible from the seed too.
    assert_eq!(burn, mc_dropout_seeded(&m, &scene, samples, 400, 0.5, 3).unwrap());
}

#[test]
fn add_epistemic_names_a_mismatch() {
    let p = actorcast_scene::Prediction { points: vec![DVec2::ZERO; 2], sigma: None, sigma_along_cross: None };
    let mc = McDropout {
        mean: vec![DVec2::ZERO; 2],
        var_x: vec![0.5; 2],
        var_y: vec![0.5; 2],
        variance: vec![1.0; 2],
        mean_sigma: None,
        passes: 2,
    };
    let e = add_epistemic(&mut [p.clone()], &[mc.clone(), mc.clone()]).unwrap_err().to_string();
    assert!(e.contains("1 predictions") && e.contains("2 samples"), "{e}");
    let e = add_epistemic(&mut [p.clone()], std::slice::from_ref(&mc)).unwrap_err().to_string();
    assert!(e.contains("sample 0") && e.contains("σ̂"), "{e}");
    let mut with = actorcast_scene::Prediction { sigma: Some(vec![1.0; 2]), ..p };
    add_epistemic(std::slice::from_mut(&mut with), &[mc]).unwrap();
    assert!(with.sigma.unwrap().iter().all(|&s| (s - 2f64.sqrt()).abs() < 1e-12), "σ_total² = 1 + 1");
}

/// The road scene, a tiny MobileNet-v2 with `loss` reading 3 past positions, the sample config of
/// its history and the training set they give.
fn with_past_positions(loss: LossKind) -> (Arc<Scene>, actorcast_zoo::ModelConfig, SampleConfig, Dataset) {
    let scene = Arc::new(road_scene());
    let model = actorcast_zoo::ModelConfig { state_history: 3, ..tiny(Backbone::MobilenetV2, Decoder::Fc, loss, 32) };
    let cfg = SampleConfig { horizon: model.horizon, history: model.sample_history(), ..SampleConfig::default() };
    let set = Dataset::from_scenes("train", vec![scene.clone()], &cfg, &model).unwrap();
    (scene, model, cfg, set)
}

/// A frame turned by 90° (its x axis along the actor's left): the road along the actor's heading
/// runs across the raster instead of up it, the past positions (behind) move to the actor's left
/// and the future (ahead) to its right, and the speed stays. An empty rotation list is the plain
/// fill; a list of the wrong length is refused.
#[test]
fn a_turned_frame_turns_the_raster_the_past_positions_and_the_targets_together() {
    let _guard = crate::common::serial();
    let (_, model, _, set) = with_past_positions(LossKind::Nll);
    let (mut plain, mut same, mut turned) = (HostBatch::default(), HostBatch::default(), HostBatch::default());
    set.fill(&[0], &mut plain).unwrap();
    set.fill_turned(&[0], &[], &mut same).unwrap();
    assert_eq!(plain, same);
    set.fill_turned(&[0], &[std::f64::consts::FRAC_PI_2], &mut turned).unwrap();
    let e = set.fill_turned(&[0], &[0.1, 0.2], &mut same).unwrap_err().to_string();
    assert!(e.contains("2 frame rotations for a batch of 1"), "{e}");

    let pos = model.scales.position_m;
    assert_eq!(plain.states[..3], turned.states[..3], "speed, acceleration and turn rate do not depend on the frame");
    for k in 1..=3 {
        let (x, y) = (plain.states[1 + 2 * k] as f64 * pos, plain.states[2 + 2 * k] as f64 * pos);
        let (xt, yt) = (turned.states[1 + 2 * k] as f64 * pos, turned.states[2 + 2 * k] as f64 * pos);
        assert!(x < -0.1 && (xt - y).abs() < 1e-4 && (yt + x).abs() < 1e-4, "past position {k}: ({x}, {y}) → ({xt}, {yt})");
    }
    for h in 0..model.horizon {
        let (x, y) = (plain.targets[2 * h], plain.targets[2 * h + 1]);
        let (xt, yt) = (turned.targets[2 * h], turned.targets[2 * h + 1]);
        assert!(x > 0.1 && (xt - y).abs() < 1e-5 && (yt + x).abs() < 1e-5, "target {h}: ({x}, {y}) → ({xt}, {yt})");
    }
    // Drawn pixels (any channel above black) on the actor's row and on its column.
    let n = model.raster.size;
    let (col, row) = (model.raster.actor_col, n - 1 - model.raster.actor_row_from_bottom);
    let drawn = |hb: &HostBatch, px: &mut dyn Iterator<Item = (usize, usize)>| {
        px.filter(|&(r, c)| (0..3).any(|ch| hb.images[(ch * n + r) * n + c] > 0.0)).count()
    };
    let along_row = |hb: &HostBatch| drawn(hb, &mut (0..n).map(|c| (row, c)));
    let along_col = |hb: &HostBatch| drawn(hb, &mut (0..n).map(|r| (r, col)));
    assert!(
        along_col(&plain) == n && along_row(&plain) < n / 2,
        "plain: road up the raster ({} / {})",
        along_col(&plain),
        along_row(&plain)
    );
    assert!(along_row(&turned) == n && along_col(&turned) < n / 2, "turned: road across ({} / {})", along_row(&turned), along_col(&turned));
}

#[test]
fn past_positions_reach_the_state_input_and_short_histories_are_named() {
    let _guard = crate::common::serial();
    let scene = Arc::new(road_scene());
    let model = actorcast_zoo::ModelConfig { state_history: 3, ..tiny(Backbone::MobilenetV2, Decoder::Fc, LossKind::Nll, 32) };
    model.validate().unwrap();
    assert_eq!((model.state_dim(), model.sample_history()), (9, 5), "the raster's K = 5 covers 3 past positions");
    // Samples of 3 states are too short for 3 past positions: the data set names the sample.
    let short_cfg = SampleConfig { horizon: model.horizon, history: 3, ..SampleConfig::default() };
    let short: Vec<_> = extract_samples(&scene, &short_cfg).unwrap().into_iter().map(|s| (0, s)).collect();
    let e = Dataset::new("train", vec![scene.clone()], short.clone(), &model).unwrap_err().to_string();
    assert!(e.contains("past states") && e.contains("actor 1"), "{e}");
    // With the model's own sample history, each state row holds [v, a, ω] then the past positions.
    let cfg = SampleConfig { horizon: model.horizon, history: model.sample_history(), ..SampleConfig::default() };
    let set = Dataset::from_scenes("train", vec![scene.clone()], &cfg, &model).unwrap();
    let mut hb = HostBatch::default();
    set.fill(&[0], &mut hb).unwrap();
    assert_eq!((hb.state_dim, hb.states.len()), (9, 9));
    let v = set.samples()[0].1.state_vector()[0];
    assert!((hb.states[0] as f64 - v / model.scales.speed).abs() < 1e-6, "{:?}", hb.states);
    // Straight ahead at v m/s: the actor was v · 0.1 k m behind, on its own axis.
    for k in 1..=3 {
        let (x, y) = (hb.states[1 + 2 * k] as f64 * model.scales.position_m, hb.states[2 + 2 * k] as f64 * model.scales.position_m);
        assert!((x + v * 0.1 * k as f64).abs() < 1e-4 && y.abs() < 1e-4, "past position {k}: ({x}, {y})");
    }
    // A trained model asks for that history and names an input that lacks it.
    let device = actorcast_zoo::DeviceKind::Cpu.device().unwrap();
    let trained = TrainedModel::from_net(model.init(&device), &device).unwrap();
    assert_eq!(trained.history(), 5);
    let ok = trained.predict_samples(&scene, &[set.samples()[0].1.clone()]).unwrap();
    assert_eq!(ok[0].points.len(), model.horizon);
    let e = trained.predict_samples(&scene, &[short[0].1.clone()]).unwrap_err().to_string();
    assert!(e.contains("actor 1") && e.contains("past positions"), "{e}");
}

/// The state-noise augmentation: the same run twice trains the same weights, without the noise
/// another; a resume with another noise and a model without past positions are refused by name.
#[test]
fn state_noise_moves_the_past_positions_reproducibly_and_needs_them() {
    let _guard = crate::common::serial();
    let (scene, model, cfg, set) = with_past_positions(LossKind::Mse);
    let tc = actorcast_zoo::TrainConfig {
        iterations: 4,
        batch_size: 2,
        learning_rate: 1e-3,
        checkpoint_every: 2,
        seed: 3,
        state_noise_m: 0.5,
        ..actorcast_zoo::TrainConfig::default()
    };
    // The draws: zero-mean, σ = 0.5 m, a fresh one per iteration, position and coordinate.
    let draws: Vec<f64> = (0..4000).map(|i| tc.state_noise(i / 40, (i / 4 % 10) as usize, (i % 4) as usize)).collect();
    let mean = draws.iter().sum::<f64>() / draws.len() as f64;
    let sd = (draws.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / draws.len() as f64).sqrt();
    assert!(mean.abs() < 0.03 && (sd - 0.5).abs() < 0.03, "mean {mean}, sd {sd}");
    assert_eq!(actorcast_zoo::TrainConfig { state_noise_m: 0.0, ..tc.clone() }.state_noise(1, 2, 3), 0.0);
    let run = |tc: &actorcast_zoo::TrainConfig, dir: &std::path::Path| {
        actorcast_zoo::train(&model, tc, &set, None, dir, &mut |_| ControlFlow::Continue(())).map(|r| r.final_train_loss)
    };
    let (a, b, c) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let (la, lb) = (run(&tc, a.path()).unwrap(), run(&tc, b.path()).unwrap());
    let lc = run(&actorcast_zoo::TrainConfig { state_noise_m: 0.0, ..tc.clone() }, c.path()).unwrap();
    assert_eq!(la, lb, "the same noise twice");
    assert_ne!(la, lc, "the noise changed nothing");
    let predicted = |d: &tempfile::TempDir| {
        let m = TrainedModel::load(&d.path().join("model")).unwrap();
        m.predict_samples(&scene, &[set.samples()[0].1.clone()]).unwrap()[0].points.clone()
    };
    assert!(predicted(&a) == predicted(&b) && predicted(&a) != predicted(&c), "the same weights twice, others without the noise");
    // Resuming a noisy run with another noise is another schedule.
    let other = actorcast_zoo::TrainConfig { resume: true, iterations: 6, state_noise_m: 0.2, ..tc.clone() };
    let e = run(&other, a.path()).unwrap_err().to_string();
    assert!(e.contains("another schedule") && e.contains("state noise"), "{e}");
    // No past positions: nothing to add noise to.
    let bare = actorcast_zoo::ModelConfig { state_history: 0, ..model.clone() };
    let bare_set = Dataset::from_scenes("train", vec![scene.clone()], &cfg, &bare).unwrap();
    let d = tempfile::tempdir().unwrap();
    let e = actorcast_zoo::train(&bare, &tc, &bare_set, None, d.path(), &mut |_| ControlFlow::Continue(())).unwrap_err().to_string();
    assert!(e.contains("state_noise_m") && e.contains("past positions"), "{e}");
    // Out of range: refused by name.
    let e = actorcast_zoo::TrainConfig { state_noise_m: 1.5, ..tc }.validate().unwrap_err().to_string();
    assert!(e.contains("state_noise_m"), "{e}");
}
