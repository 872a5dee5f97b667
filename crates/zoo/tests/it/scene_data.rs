//! End to end on a hand-built scene: rasters rendered on the fly by the CPU rasterizer, training,
//! `Predictor`, MC dropout and occlusion sensitivity.
#![allow(clippy::unwrap_used)]

use std::ops::ControlFlow;
use std::sync::Arc;

use crate::common::tiny;
use actorcast_scene::{DVec2, Lane, Predictor, SampleConfig, Scene, extract_samples};
use actorcast_zoo::{
    Backbone, BatchSource, Dataset, Decoder, HostBatch, LossKind, TrainConfig, TrainedModel, mc_dropout, occlusion_sensitivity,
    predict_total_uncertainty, render_occlusion_png, train,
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
