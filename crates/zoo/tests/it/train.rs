//! Training: overfitting, exact resume, fine-tuning, early stopping.
#![allow(clippy::unwrap_used)]

use std::ops::ControlFlow;

use crate::common::{Synthetic, serial, stop_at, tiny};
use actorcast_zoo::burn::tensor::{Device, Distribution, Tensor};
use actorcast_zoo::{
    Backbone, Decoder, DecoderNet, DropoutMode, LossKind, TrainConfig, TrainProgress, TrainedModel, ZooError, train_source,
};

fn quiet(_: &TrainProgress) -> ControlFlow<()> {
    ControlFlow::Continue(())
}

#[test]
fn a_model_overfits_a_handful_of_samples() {
    let _guard = serial();
    let cfg = tiny(Backbone::MobilenetV2, Decoder::Fc, LossKind::Mse, 32);
    let data = Synthetic::new(4, 32, 4, 1);
    let tc = TrainConfig { iterations: 150, batch_size: 4, learning_rate: 1e-3, checkpoint_every: 1000, ..TrainConfig::default() };
    let tmp = tempfile::tempdir().unwrap();
    let mut losses = Vec::new();
    let report = train_source(&cfg, &tc, &data, None, tmp.path(), &mut |p| {
        losses.push(p.loss);
        ControlFlow::Continue(())
    })
    .unwrap();
    assert_eq!(report.iterations, 150);
    let first = losses[..5].iter().sum::<f64>() / 5.0;
    let last = losses[losses.len() - 5..].iter().sum::<f64>() / 5.0;
    assert!(last < first / 10.0, "loss went from {first} to {last}");
    assert!(report.model_dir.join("weights.bpk").exists());
}

#[test]
fn data_parallel_training_over_two_devices_equals_one_device_with_the_whole_batch() {
    let _guard = serial();
    // AlexNet has no batch norm, so splitting a batch changes nothing but the summation order.
    let cfg = tiny(Backbone::Alexnet, Decoder::Fc, LossKind::Mse, 64);
    let data = Synthetic::new(8, 64, 4, 3);
    let run = |tc: &TrainConfig, dir: &std::path::Path| {
        let mut losses = Vec::new();
        let report = train_source(&cfg, tc, &data, None, dir, &mut |p| {
            losses.push(p.loss);
            ControlFlow::Continue(())
        })
        .unwrap();
        assert_eq!(report.iterations, tc.iterations);
        losses
    };
    // Two replicas of batch 3 against one device with batch 6; eight samples make every other step
    // two samples, split 1 + 1.
    let one = TrainConfig { iterations: 20, batch_size: 6, learning_rate: 1e-3, checkpoint_every: 10, seed: 4, ..TrainConfig::default() };
    let two = TrainConfig { batch_size: 3, devices: vec![actorcast_zoo::DeviceKind::Cpu, actorcast_zoo::DeviceKind::Cpu], ..one.clone() };
    assert_eq!(two.global_batch(), 6);
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let l1 = run(&one, a.path());
    let l2 = run(&two, b.path());
    for (i, (x, y)) in l1.iter().zip(&l2).enumerate() {
        assert!((x - y).abs() <= 1e-3 * x.abs().max(1e-3), "iteration {}: one device {x}, two {y}", i + 1);
    }
    assert!(l1[l1.len() - 1] < l1[0] / 2.0, "did not learn: {l1:?}");
    // Resuming on one device would change the step's batch: refused.
    let resume = TrainConfig { resume: true, devices: Vec::new(), ..two.clone() };
    let e = train_source(&cfg, &resume, &data, None, b.path(), &mut quiet).unwrap_err().to_string();
    assert!(e.contains("schedule"), "{e}");
}

#[test]
fn resume_after_an_interruption_continues_the_same_run() {
    let _guard = serial();
    let cfg = tiny(Backbone::MobilenetV2, Decoder::Lstm { hidden: 8, increments: true }, LossKind::Mse, 32);
    let cfg = actorcast_zoo::ModelConfig { dropout: 0.3, ..cfg };
    let data = Synthetic::new(6, 32, 4, 2);
    // 3 batches per epoch, so the run crosses epochs; the learning rate halves every 2 steps.
    let tc = TrainConfig {
        iterations: 7,
        batch_size: 2,
        learning_rate: 1e-3,
        lr_decay: 0.5,
        lr_decay_every: 2,
        checkpoint_every: 2,
        seed: 9,
        ..TrainConfig::default()
    };
    let full = tempfile::tempdir().unwrap();
    let mut full_lr = Vec::new();
    train_source(&cfg, &tc, &data, None, full.path(), &mut |p| {
        full_lr.push((p.iteration, p.learning_rate, p.loss));
        ControlFlow::Continue(())
    })
    .unwrap();

    let cut = tempfile::tempdir().unwrap();
    let err = train_source(&cfg, &tc, &data, None, cut.path(), &mut stop_at(5)).unwrap_err();
    assert!(matches!(err, ZooError::Interrupted(_)), "{err}");
    // The checkpoint after step 4 is the latest; resuming repeats step 5 onwards.
    let mut resumed = Vec::new();
    let report = train_source(&cfg, &TrainConfig { resume: true, ..tc.clone() }, &data, None, cut.path(), &mut |p| {
        resumed.push((p.iteration, p.learning_rate, p.loss));
        ControlFlow::Continue(())
    })
    .unwrap();
    assert_eq!(report.resumed_from, Some(4));
    assert_eq!(resumed.first().map(|r| r.0), Some(5));
    assert_eq!(resumed.len(), 3);
    for (r, f) in resumed.iter().zip(&full_lr[4..]) {
        assert_eq!(r.0, f.0);
        assert_eq!(r.1, f.1, "learning rate at iteration {}", r.0);
        assert!((r.2 - f.2).abs() <= 1e-5 * f.2.abs().max(1.0), "loss at iteration {}: {} vs {}", r.0, r.2, f.2);
    }
    assert_eq!(full_lr[4].1, 1e-3 * 0.25);

    // Same final weights: identical outputs on a probe batch.
    let (ya, yb) = crate::common::probe_outputs(&full.path().join("model"), &cut.path().join("model"), 32);
    for (x, y) in ya.iter().zip(&yb) {
        assert!((x - y).abs() <= 1e-5 * x.abs().max(1.0), "{x} vs {y}");
    }

    // A resume with another schedule is refused, naming the field.
    let e = train_source(&cfg, &TrainConfig { resume: true, batch_size: 3, ..tc }, &data, None, cut.path(), &mut quiet)
        .unwrap_err()
        .to_string();
    assert!(e.contains("schedule"), "{e}");
}

/// A run that keeps a weight average saves the average (not the last weights), checkpoints it, and
/// resumes to the same average; a resume with another decay, or a checkpoint without the average,
/// is refused by name.
#[test]
fn a_weight_averaged_run_saves_and_resumes_its_average() {
    let _guard = serial();
    let cfg = tiny(Backbone::MobilenetV2, Decoder::Lstm { hidden: 8, increments: true }, LossKind::Mse, 32);
    let cfg = actorcast_zoo::ModelConfig { dropout: 0.3, ..cfg };
    let data = Synthetic::new(6, 32, 4, 2);
    let plain = TrainConfig { iterations: 7, batch_size: 2, learning_rate: 1e-3, checkpoint_every: 2, seed: 9, ..TrainConfig::default() };
    let tc = TrainConfig { weight_average: Some(0.9), ..plain.clone() };
    let last = tempfile::tempdir().unwrap();
    train_source(&cfg, &plain, &data, None, last.path(), &mut quiet).unwrap();
    let full = tempfile::tempdir().unwrap();
    train_source(&cfg, &tc, &data, None, full.path(), &mut quiet).unwrap();
    // The largest gap between two saved models' outputs on one probe batch.
    let gap = |a: &std::path::Path, b: &std::path::Path| {
        let (x, y) = crate::common::probe_outputs(a, b, 32);
        x.iter().zip(&y).map(|(p, q)| (p - q).abs()).fold(0.0f32, f32::max)
    };
    // The same steps (the average does not touch training), but another saved network.
    let g = gap(&last.path().join("model"), &full.path().join("model"));
    assert!(g > 1e-4, "the averaged model equals the last weights (largest gap {g})");

    let cut = tempfile::tempdir().unwrap();
    let err = train_source(&cfg, &tc, &data, None, cut.path(), &mut stop_at(5)).unwrap_err();
    assert!(matches!(err, ZooError::Interrupted(_)), "{err}");
    let ckpt = cut.path().join("checkpoints").join("ckpt-0000000004");
    assert!(ckpt.join("average.bpk").exists(), "the checkpoint holds the average");
    // Another decay is another run.
    let e = train_source(&cfg, &TrainConfig { resume: true, weight_average: Some(0.5), ..tc.clone() }, &data, None, cut.path(), &mut quiet)
        .unwrap_err()
        .to_string();
    assert!(e.contains("weight average"), "{e}");
    let report = train_source(&cfg, &TrainConfig { resume: true, ..tc.clone() }, &data, None, cut.path(), &mut quiet).unwrap();
    assert_eq!(report.resumed_from, Some(4));
    let (yf, yc) = crate::common::probe_outputs(&full.path().join("model"), &cut.path().join("model"), 32);
    for (x, y) in yf.iter().zip(&yc) {
        assert!((x - y).abs() <= 1e-5 * x.abs().max(1.0), "resumed average {y} against uninterrupted {x}");
    }

    // A checkpoint that lost its average is named, not resumed from fresh weights.
    let broken = tempfile::tempdir().unwrap();
    train_source(&cfg, &TrainConfig { iterations: 4, ..tc.clone() }, &data, None, broken.path(), &mut stop_at(3)).unwrap_err();
    let ck = broken.path().join("checkpoints").join("ckpt-0000000002");
    std::fs::remove_file(ck.join("average.bpk")).unwrap();
    let e = train_source(&cfg, &TrainConfig { iterations: 4, resume: true, ..tc.clone() }, &data, None, broken.path(), &mut quiet)
        .unwrap_err()
        .to_string();
    assert!(e.contains("average.bpk") && e.contains("weight_average"), "{e}");
    // A fine-tune's average starts at the trained weights it starts from: at a decay near 1 it stays
    // there, while the fine-tune's last weights move away.
    let moved = tempfile::tempdir().unwrap();
    let anchored = tempfile::tempdir().unwrap();
    let ft = TrainConfig { learning_rate: 1e-2, init_from: Some(last.path().join("model")), ..plain.clone() };
    train_source(&cfg, &ft, &data, None, moved.path(), &mut quiet).unwrap();
    train_source(&cfg, &TrainConfig { weight_average: Some(0.999_999), ..ft }, &data, None, anchored.path(), &mut quiet).unwrap();
    let start = last.path().join("model");
    let (kept, away) = (gap(&start, &anchored.path().join("model")), gap(&start, &moved.path().join("model")));
    assert!(kept < 1e-3 * away.max(1e-3), "the fine-tune's average left its start by {kept} (its last weights by {away})");

    // A decay outside [0, 1) is refused before training.
    let e = train_source(&cfg, &TrainConfig { weight_average: Some(1.0), ..plain }, &data, None, broken.path(), &mut quiet)
        .unwrap_err()
        .to_string();
    assert!(e.contains("weight_average"), "{e}");
}

#[test]
fn an_uncertainty_model_fine_tunes_from_a_point_model() {
    let _guard = serial();
    let point = tiny(Backbone::MobilenetV2, Decoder::Fc, LossKind::Mse, 32);
    let data = Synthetic::new(4, 32, 4, 3);
    let tmp = tempfile::tempdir().unwrap();
    let tc = TrainConfig { iterations: 20, batch_size: 4, learning_rate: 1e-3, ..TrainConfig::default() };
    let r = train_source(&point, &tc, &data, None, &tmp.path().join("point"), &mut quiet).unwrap();
    let point_model = TrainedModel::load(&r.model_dir).unwrap();

    let unc = actorcast_zoo::ModelConfig { loss: LossKind::Nll, ..point.clone() };
    // One step at a learning rate too small to move anything: the xy outputs equal the point model's, σ̂ ≈ 1 m.
    let tc2 =
        TrainConfig { iterations: 1, batch_size: 4, learning_rate: 1e-12, init_from: Some(r.model_dir.clone()), ..TrainConfig::default() };
    let r2 = train_source(&unc, &tc2, &data, None, &tmp.path().join("unc"), &mut quiet).unwrap();
    let m = TrainedModel::load(&r2.model_dir).unwrap();
    assert_eq!(m.config().loss, LossKind::Nll);
    // Output layer: the x, y columns are the point model's, the σ̂ column starts at ≈ 1 m.
    let (DecoderNet::Fc(old), DecoderNet::Fc(new)) = (&point_model.net().decoder, &m.net().decoder) else { panic!("fc decoders") };
    let [d, _] = old.weight.val().dims();
    let wo = old.weight.val().into_data().try_to_vec::<f32>().unwrap();
    let wn = new.weight.val().reshape([d, 4, 3]).narrow(2, 0, 2).reshape([d, 8]).into_data().try_to_vec::<f32>().unwrap();
    for (x, y) in wo.iter().zip(&wn) {
        assert!((x - y).abs() < 1e-6, "{x} vs {y}");
    }
    let fo = point_model.net().fc.weight.val().into_data().try_to_vec::<f32>().unwrap();
    let fnew = m.net().fc.weight.val().into_data().try_to_vec::<f32>().unwrap();
    assert!(fo.iter().zip(&fnew).all(|(x, y)| (x - y).abs() < 1e-6));
    let dev = Device::flex();
    let img = Tensor::<4>::random([2, 3, 32, 32], Distribution::Uniform(0.0, 1.0), &dev);
    let st = Tensor::<2>::random([2, 3], Distribution::Uniform(-1.0, 1.0), &dev);
    let s = m.net().forward(img, st, DropoutMode::Off).sigma.unwrap().into_data().try_to_vec::<f32>().unwrap();
    assert!(s.iter().all(|&v| (v - 1.01).abs() < 0.01), "{s:?}");

    // A mismatched source is refused.
    let other = actorcast_zoo::ModelConfig { head_size: 16, ..unc };
    let e = train_source(&other, &tc2, &data, None, &tmp.path().join("bad"), &mut quiet).unwrap_err().to_string();
    assert!(e.contains("init_from"), "{e}");
}

#[test]
fn sigma_from_errors_starts_the_fine_tune_at_the_point_models_rms_error_per_step() {
    let _guard = serial();
    let point = tiny(Backbone::MobilenetV2, Decoder::Fc, LossKind::Mse, 32);
    let data = Synthetic::new(8, 32, 4, 5);
    let tmp = tempfile::tempdir().unwrap();
    let tc = TrainConfig { iterations: 10, batch_size: 4, learning_rate: 1e-3, ..TrainConfig::default() };
    let r = train_source(&point, &tc, &data, None, &tmp.path().join("point"), &mut quiet).unwrap();
    let point_model = TrainedModel::load(&r.model_dir).unwrap();
    // The point model's RMS displacement per step over the 8 samples, by hand.
    let mut hb = actorcast_zoo::HostBatch::default();
    actorcast_zoo::BatchSource::fill(&data, &(0..8).collect::<Vec<_>>(), &mut hb).unwrap();
    let p = point_model.forward_host(&hb, DropoutMode::Off).unwrap();
    let rms: Vec<f64> = (0..4)
        .map(|h| {
            let s: f64 = (0..8)
                .map(|i| {
                    let k = (i * 4 + h) * 2;
                    let (tx, ty) = (hb.targets[k] as f64, hb.targets[k + 1] as f64);
                    let q = p.point(i, h);
                    (q.x - tx).powi(2) + (q.y - ty).powi(2)
                })
                .sum();
            (s / 8.0).sqrt()
        })
        .collect();

    let unc = actorcast_zoo::ModelConfig { loss: LossKind::Nll, ..point.clone() };
    let tc2 = TrainConfig {
        iterations: 1,
        batch_size: 4,
        learning_rate: 1e-12,
        init_from: Some(r.model_dir.clone()),
        sigma_init: actorcast_zoo::SigmaInit::FromErrors,
        ..TrainConfig::default()
    };
    let r2 = train_source(&unc, &tc2, &data, None, &tmp.path().join("unc"), &mut quiet).unwrap();
    let m = TrainedModel::load(&r2.model_dir).unwrap();
    let prior = m.config().sigma_prior.clone().expect("the fine-tune records its per-step σ̂ scale");
    for (a, b) in prior.iter().zip(&rms) {
        assert!((a + m.config().sigma_min - b).abs() < 1e-3 * b.max(1.0), "prior {prior:?} vs RMS {rms:?}");
    }
    // σ̂ starts at the prior at every step.
    let q = m.forward_host(&hb, DropoutMode::Off).unwrap();
    let sig = q.sigma.unwrap();
    for i in 0..8 {
        for h in 0..4 {
            let want = prior[h] + m.config().sigma_min;
            assert!((sig[i * 4 + h] as f64 - want).abs() < 1e-3 * want.max(1.0), "σ̂ {} vs {want}", sig[i * 4 + h]);
        }
    }
    // A σ probe with gain 100 starts at the same σ̂: its bias is divided by the gain.
    let probe = actorcast_zoo::ModelConfig { sigma_probe: Some(100.0), ..unc.clone() };
    let r3 = train_source(&probe, &tc2, &data, None, &tmp.path().join("probe"), &mut quiet).unwrap();
    let mp = TrainedModel::load(&r3.model_dir).unwrap();
    assert_eq!(mp.config().sigma_probe, Some(100.0), "model.json keeps the probe");
    let sp = mp.forward_host(&hb, DropoutMode::Off).unwrap().sigma.unwrap();
    for (a, b) in sp.iter().zip(&sig) {
        assert!((a - b).abs() < 1e-3 * b.max(1.0), "probe σ̂ {a} vs {b}");
    }
    // A wrong-length prior is refused by name, and so is a probe of an Eq. 2 model or a bad gain.
    let bad = actorcast_zoo::ModelConfig { sigma_prior: Some(vec![1.0; 3]), ..unc.clone() };
    assert!(bad.validate().unwrap_err().to_string().contains("sigma_prior"));
    let e = actorcast_zoo::ModelConfig { sigma_probe: Some(10.0), ..point.clone() }.validate().unwrap_err().to_string();
    assert!(e.contains("sigma_probe") && e.contains("nll"), "{e}");
    for g in [0.0, -1.0, f64::NAN, 1e4] {
        let e = actorcast_zoo::ModelConfig { sigma_probe: Some(g), ..unc.clone() }.validate().unwrap_err().to_string();
        assert!(e.contains("sigma_probe"), "gain {g}: {e}");
    }
}

#[test]
fn a_kinematic_prior_adds_the_constant_velocity_rollout() {
    let _guard = serial();
    let cfg = actorcast_zoo::ModelConfig { kinematic_prior: true, ..tiny(Backbone::MobilenetV2, Decoder::Fc, LossKind::Mse, 32) };
    cfg.validate().unwrap();
    let dev = Device::flex();
    let net = cfg.init(&dev);
    let img = Tensor::<4>::random([2, 3, 32, 32], Distribution::Uniform(0.0, 1.0), &dev);
    let st = Tensor::<2>::from_data(actorcast_zoo::burn::tensor::TensorData::new(vec![1.2f32, 0.1, 0.0, -0.3, 0.0, 0.2], [2, 3]), &dev);
    let with = net.forward(img.clone(), st.clone(), DropoutMode::Off).xy.into_data().try_to_vec::<f32>().unwrap();
    let without = net.decode(net.encode(img, st), actorcast_zoo::Dropout::OFF).xy.into_data().try_to_vec::<f32>().unwrap();
    // v = 12 m/s and −3 m/s (scaled by 10 m/s): x_h = v · 0.1 s · h, y unchanged.
    for (i, v) in [12.0f32, -3.0].iter().enumerate() {
        for h in 0..4 {
            let k = (i * 4 + h) * 2;
            assert!((with[k] - without[k] - v * 0.1 * (h + 1) as f32).abs() < 1e-4, "sample {i} step {h}");
            assert!((with[k + 1] - without[k + 1]).abs() < 1e-6);
        }
    }
    let no_state = actorcast_zoo::ModelConfig { use_state: false, ..cfg };
    assert!(no_state.validate().unwrap_err().to_string().contains("kinematic_prior"));
}

#[test]
fn validation_runs_and_early_stopping_stops() {
    let _guard = serial();
    let cfg = tiny(Backbone::MobilenetV2, Decoder::Fc, LossKind::Nll, 32);
    let train_set = Synthetic::new(4, 32, 4, 4);
    let val_set = Synthetic::new(3, 32, 4, 5);
    let tmp = tempfile::tempdir().unwrap();
    // A learning rate of ~0 never improves the validation loss after the first check.
    let tc = TrainConfig { iterations: 50, batch_size: 2, learning_rate: 1e-12, val_every: 2, patience: Some(2), ..TrainConfig::default() };
    let r = train_source(&cfg, &tc, &train_set, Some(&val_set), tmp.path(), &mut quiet).unwrap();
    assert!(r.stopped_early);
    assert!(r.iterations < 50, "{}", r.iterations);
    let best = r.best_val.unwrap();
    assert_eq!(best.samples, 3);
    assert!(best.loss.is_finite() && best.displacement_m > 0.0);
    assert!(r.history.len() >= 3);
    // Resuming the stopped run trains nothing more: the same iteration, history and saved model.
    let first = tempfile::tempdir().unwrap();
    for f in ["model.json", "weights.bpk"] {
        std::fs::copy(r.model_dir.join(f), first.path().join(f)).unwrap();
    }
    let again = train_source(&cfg, &TrainConfig { resume: true, ..tc }, &train_set, Some(&val_set), tmp.path(), &mut quiet).unwrap();
    assert!(again.stopped_early);
    assert_eq!((again.resumed_from, again.iterations), (Some(r.iterations), r.iterations));
    assert_eq!(again.history, r.history);
    let (a, b) = crate::common::probe_outputs(first.path(), &again.model_dir, 32);
    assert_eq!(a, b, "the saved model is the stopped run's");
}

#[test]
fn the_saved_model_is_the_best_by_the_chosen_validation_figure() {
    let _guard = serial();
    let cfg = tiny(Backbone::MobilenetV2, Decoder::Fc, LossKind::Nll, 32);
    let train_set = Synthetic::new(4, 32, 4, 4);
    let val_set = Synthetic::new(3, 32, 4, 5);
    for select_by in [actorcast_zoo::SelectBy::Loss, actorcast_zoo::SelectBy::Displacement] {
        let tmp = tempfile::tempdir().unwrap();
        let tc = TrainConfig { iterations: 12, batch_size: 2, learning_rate: 3e-3, val_every: 2, select_by, ..TrainConfig::default() };
        let r = train_source(&cfg, &tc, &train_set, Some(&val_set), tmp.path(), &mut quiet).unwrap();
        let best = r.best_val.unwrap();
        let min = r.history.iter().map(|m| select_by.key(m)).fold(f64::INFINITY, f64::min);
        assert_eq!(select_by.key(&best), min, "{select_by:?}: {:?}", r.history);
        // The saved model is that iteration's: its validation figures come back.
        let m = TrainedModel::load(&r.model_dir).unwrap();
        let again = actorcast_zoo::validate(m.net(), &val_set, &tc, best.iteration).unwrap();
        assert!((again.displacement_m - best.displacement_m).abs() < 1e-4 * best.displacement_m, "{again:?} vs {best:?}");
    }
}

#[test]
fn seeded_runs_are_bit_identical() {
    let _guard = serial();
    // Batch 8 splits the parallel kernels' reductions into several chunks.
    let cfg = tiny(Backbone::MobilenetV2, Decoder::Lstm { hidden: 8, increments: true }, LossKind::Mse, 32);
    let data = Synthetic::new(16, 32, 4, 6);
    let tc = TrainConfig { iterations: 6, batch_size: 8, learning_rate: 1e-3, checkpoint_every: 100, seed: 3, ..TrainConfig::default() };
    let run = || {
        let tmp = tempfile::tempdir().unwrap();
        let mut losses = Vec::new();
        train_source(&cfg, &tc, &data, None, tmp.path(), &mut |p| {
            losses.push(p.loss.to_bits());
            ControlFlow::Continue(())
        })
        .unwrap();
        losses
    };
    let first = run();
    for _ in 0..2 {
        assert_eq!(run(), first);
    }
}

/// The point model's RMS along- and cross-track errors per step over `hb`, in its own direction of
/// travel (by hand, with the scene crate's rule).
fn rms_along_cross(p: &actorcast_zoo::BatchPrediction, hb: &actorcast_zoo::HostBatch) -> (Vec<f64>, Vec<f64>) {
    let (n, h) = (p.len, p.horizon);
    let (mut a, mut c) = (vec![0.0; h], vec![0.0; h]);
    for i in 0..n {
        let pts: Vec<actorcast_scene::DVec2> = (0..h).map(|t| p.point(i, t)).collect();
        for (t, u) in actorcast_scene::travel_directions(&pts).iter().enumerate() {
            let k = (i * h + t) * 2;
            let truth = actorcast_scene::DVec2::new(hb.targets[k] as f64, hb.targets[k + 1] as f64);
            let (ea, ec) = actorcast_scene::along_cross_error(pts[t], truth, *u);
            a[t] += ea * ea;
            c[t] += ec * ec;
        }
    }
    let rms = |v: Vec<f64>| v.into_iter().map(|s| (s / n as f64).sqrt()).collect();
    (rms(a), rms(c))
}

#[test]
fn an_along_cross_model_starts_at_the_point_models_rms_errors_per_direction_and_its_loss_falls() {
    let _guard = serial();
    let point = tiny(Backbone::MobilenetV2, Decoder::Lstm { hidden: 8, increments: true }, LossKind::Mse, 32);
    let data = Synthetic::new(8, 32, 4, 7);
    let tmp = tempfile::tempdir().unwrap();
    let tc = TrainConfig { iterations: 30, batch_size: 4, learning_rate: 1e-3, ..TrainConfig::default() };
    let r = train_source(&point, &tc, &data, None, &tmp.path().join("point"), &mut quiet).unwrap();
    let point_model = TrainedModel::load(&r.model_dir).unwrap();
    let mut hb = actorcast_zoo::HostBatch::default();
    actorcast_zoo::BatchSource::fill(&data, &(0..8).collect::<Vec<_>>(), &mut hb).unwrap();
    let (rms_a, rms_c) = rms_along_cross(&point_model.forward_host(&hb, DropoutMode::Off).unwrap(), &hb);

    let ac = actorcast_zoo::ModelConfig { loss: LossKind::Nll, sigma: actorcast_zoo::SigmaKind::AlongCross, ..point.clone() };
    let fine = |iterations, learning_rate, dir: &str, losses: &mut Vec<f64>| {
        let tc2 = TrainConfig {
            iterations,
            batch_size: 4,
            learning_rate,
            init_from: Some(r.model_dir.clone()),
            sigma_init: actorcast_zoo::SigmaInit::FromErrors,
            ..TrainConfig::default()
        };
        let r2 = train_source(&ac, &tc2, &data, None, &tmp.path().join(dir), &mut |p| {
            losses.push(p.loss);
            ControlFlow::Continue(())
        })
        .unwrap();
        TrainedModel::load(&r2.model_dir).unwrap()
    };
    // One step too small to move anything: the priors are the RMS errors per direction, σ starts there.
    let m = fine(1, 1e-12, "start", &mut Vec::new());
    let cfg = m.config().clone();
    assert_eq!(cfg.sigma, actorcast_zoo::SigmaKind::AlongCross);
    let (pa, pc) = (cfg.sigma_prior.clone().unwrap(), cfg.sigma_prior_cross.clone().expect("a cross-track prior"));
    for h in 0..4 {
        for (got, want) in [(pa[h], rms_a[h]), (pc[h], rms_c[h])] {
            let want = (want - cfg.sigma_min).max(cfg.sigma_min);
            assert!((got - want).abs() < 1e-3 * want.max(1.0), "step {h}: prior {got} vs RMS {want} ({pa:?} / {pc:?})");
        }
    }
    assert!(pa.iter().zip(&pc).any(|(a, c)| (a - c).abs() > 1e-3), "along and cross priors differ: {pa:?} / {pc:?}");
    let q = m.forward_host(&hb, DropoutMode::Off).unwrap();
    let (sig, sac) = (q.sigma.clone().unwrap(), q.sigma_along_cross.clone().unwrap());
    for i in 0..8 {
        for h in 0..4 {
            let (a, c) = (sac[(i * 4 + h) * 2] as f64, sac[(i * 4 + h) * 2 + 1] as f64);
            let (wa, wc) = (pa[h] + cfg.sigma_min, pc[h] + cfg.sigma_min);
            assert!((a - wa).abs() < 1e-3 * wa.max(1.0) && (c - wc).abs() < 1e-3 * wc.max(1.0), "σ ({a}, {c}) vs ({wa}, {wc})");
            assert!((sig[i * 4 + h] as f64 - a.hypot(c)).abs() < 1e-4 * a.hypot(c).max(1.0), "radial σ");
        }
    }
    // The shared prediction carries both, validated; a calibration keeps their ratio.
    let p = q.prediction(0);
    p.validate(4).unwrap();
    let s = p.sigma_along_cross.as_ref().unwrap();
    assert_eq!(p.sigma.as_ref().unwrap()[2], s[2].radial());

    // Training lowers the along/cross NLL.
    let mut losses = Vec::new();
    let trained = fine(60, 3e-3, "train", &mut losses);
    let first = losses[..10].iter().sum::<f64>() / 10.0;
    let last = losses[losses.len() - 10..].iter().sum::<f64>() / 10.0;
    eprintln!("along/cross NLL: first 10 steps {first:.3}, last 10 steps {last:.3}; curve {losses:.3?}");
    assert!(last < first - 1.0, "loss went from {first} to {last}");
    assert!(trained.forward_host(&hb, DropoutMode::Off).unwrap().sigma_along_cross.is_some());

    // An isotropic Eq. 5 model cannot continue as an along/cross one (the output layers differ).
    let iso = actorcast_zoo::ModelConfig { loss: LossKind::Nll, ..point };
    let tc3 = TrainConfig { iterations: 1, batch_size: 4, learning_rate: 1e-12, ..TrainConfig::default() };
    let r3 = train_source(&iso, &tc3, &data, None, &tmp.path().join("iso"), &mut quiet).unwrap();
    let tc4 = TrainConfig { init_from: Some(r3.model_dir), ..tc3 };
    let e = train_source(&ac, &tc4, &data, None, &tmp.path().join("bad"), &mut quiet).unwrap_err().to_string();
    assert!(e.contains("loss") && e.contains("σ kind"), "{e}");
}

#[test]
fn optimizer_step_fits_one_batch_as_a_training_step_does() {
    let _guard = serial();
    let cfg = tiny(Backbone::MobilenetV2, Decoder::Fc, LossKind::Mse, 32);
    let device = Device::flex().autodiff();
    device.seed(5);
    let mut net = cfg.init(&device);
    let mut optim = actorcast_zoo::adam_optimizer(1e-8, None);
    let img = Tensor::<4>::random([4, 3, 32, 32], Distribution::Uniform(0.0, 1.0), &device);
    let st = Tensor::<2>::random([4, 3], Distribution::Uniform(-1.0, 1.0), &device);
    let tgt = Tensor::<3>::random([4, cfg.horizon, 2], Distribution::Uniform(-5.0, 5.0), &device);
    let loss_of = |net: &actorcast_zoo::TrajectoryNet| -> f32 {
        let out = net.forward(img.clone(), st.clone(), DropoutMode::Off);
        actorcast_zoo::loss::loss(&out, tgt.clone()).into_scalar()
    };
    let before = loss_of(&net);
    for step in 0..30 {
        net = actorcast_zoo::optimizer_step(net, &mut optim, 1e-3, img.clone(), st.clone(), tgt.clone(), step);
    }
    let after = loss_of(&net);
    assert!(after.is_finite() && after < before / 2.0, "loss {before} → {after} after 30 steps on one batch");
}
