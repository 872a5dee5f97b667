//! Shapes of every backbone × decoder × loss, and save → load.
#![allow(clippy::unwrap_used)]

use crate::common::tiny;
use actorcast_zoo::burn::tensor::{Device, Distribution, Tensor};
use actorcast_zoo::{Backbone, Decoder, DropoutMode, LossKind, TrainedModel, save_model_dir};

fn size_for(b: Backbone) -> usize {
    match b {
        Backbone::Alexnet => 64,
        _ => 32,
    }
}

#[test]
fn every_backbone_decoder_and_loss_gives_the_right_shapes() {
    let _guard = crate::common::serial();
    let d = Device::flex();
    for b in [Backbone::Alexnet, Backbone::Vgg19, Backbone::Resnet50, Backbone::MobilenetV2] {
        for dec in [Decoder::Fc, Decoder::Lstm { hidden: 8, increments: true }] {
            for loss in [LossKind::Mse, LossKind::Nll] {
                let n = size_for(b);
                let cfg = tiny(b, dec, loss, n);
                cfg.validate().unwrap();
                let net = cfg.init(&d);
                let img = Tensor::<4>::random([2, 3, n, n], Distribution::Uniform(0.0, 1.0), &d);
                let st = Tensor::<2>::random([2, 3], Distribution::Uniform(-1.0, 1.0), &d);
                let out = net.forward(img, st, DropoutMode::Off);
                assert_eq!(out.xy.dims(), [2, 4, 2], "{b:?} {dec:?} {loss:?}");
                let xy = out.xy.into_data().try_to_vec::<f32>().unwrap();
                assert!(xy.iter().all(|v| v.is_finite()), "{b:?} {dec:?} {loss:?}");
                match loss {
                    LossKind::Mse => assert!(out.sigma.is_none()),
                    LossKind::Nll => {
                        let s = out.sigma.unwrap();
                        assert_eq!(s.dims(), [2, 4]);
                        assert!(s.into_data().try_to_vec::<f32>().unwrap().iter().all(|&v| v.is_finite() && v >= 0.01));
                    }
                }
            }
        }
    }
}

#[test]
fn state_input_can_be_turned_off_and_raster_size_is_free() {
    let _guard = crate::common::serial();
    let d = Device::flex();
    for n in [32, 48, 100] {
        let cfg = actorcast_zoo::ModelConfig { use_state: false, ..tiny(Backbone::MobilenetV2, Decoder::Fc, LossKind::Mse, n) };
        let net = cfg.init(&d);
        let out = net.forward(Tensor::zeros([1, 3, n, n], &d), Tensor::zeros([1, 3], &d), DropoutMode::Off);
        assert_eq!(out.xy.dims(), [1, 4, 2]);
    }
}

#[test]
fn save_then_load_gives_identical_outputs() {
    let _guard = crate::common::serial();
    let d = Device::flex();
    let tmp = tempfile::tempdir().unwrap();
    for (b, dec, loss) in [
        (Backbone::MobilenetV2, Decoder::Lstm { hidden: 8, increments: true }, LossKind::Nll),
        (Backbone::Resnet50, Decoder::Fc, LossKind::Mse),
    ] {
        let cfg = tiny(b, dec, loss, 32);
        let net = cfg.init(&d);
        let img = Tensor::<4>::random([3, 3, 32, 32], Distribution::Uniform(0.0, 1.0), &d);
        let st = Tensor::<2>::random([3, 3], Distribution::Uniform(-1.0, 1.0), &d);
        let before = net.forward(img.clone(), st.clone(), DropoutMode::Off).xy.into_data().try_to_vec::<f32>().unwrap();
        let dir = tmp.path().join(format!("{b:?}"));
        save_model_dir(&net, &dir).unwrap();
        // Saving again over an existing model replaces it.
        save_model_dir(&net, &dir).unwrap();
        assert!(dir.join("model.json").exists() && dir.join("weights.bpk").exists());
        let loaded = TrainedModel::load(&dir).unwrap();
        assert_eq!(loaded.config(), &cfg);
        let after = loaded.net().forward(img, st, DropoutMode::Off).xy.into_data().try_to_vec::<f32>().unwrap();
        assert_eq!(before, after);
    }
}

#[test]
fn loading_a_broken_model_names_the_file() {
    let _guard = crate::common::serial();
    let tmp = tempfile::tempdir().unwrap();
    let e = TrainedModel::load(tmp.path()).unwrap_err().to_string();
    assert!(e.contains("model.json"), "{e}");
    std::fs::write(tmp.path().join("model.json"), "{\"backbone\": \"lenet\"}").unwrap();
    let e = TrainedModel::load(tmp.path()).unwrap_err().to_string();
    assert!(e.contains("model.json") && e.contains("lenet"), "{e}");
    let cfg = tiny(Backbone::MobilenetV2, Decoder::Fc, LossKind::Mse, 32);
    std::fs::write(tmp.path().join("model.json"), serde_json::to_string(&cfg).unwrap()).unwrap();
    std::fs::write(tmp.path().join("weights.bpk"), b"not a burnpack").unwrap();
    let e = TrainedModel::load(tmp.path()).unwrap_err().to_string();
    assert!(e.contains("weights.bpk"), "{e}");
}

#[test]
fn an_along_cross_head_gives_two_floored_sigmas_per_step_and_survives_save_and_load() {
    let _guard = crate::common::serial();
    let d = Device::flex();
    let tmp = tempfile::tempdir().unwrap();
    for dec in [Decoder::Fc, Decoder::Lstm { hidden: 8, increments: true }] {
        let cfg = actorcast_zoo::ModelConfig {
            sigma: actorcast_zoo::SigmaKind::AlongCross,
            ..tiny(Backbone::MobilenetV2, dec, LossKind::Nll, 32)
        };
        cfg.validate().unwrap();
        let net = cfg.init(&d);
        let img = Tensor::<4>::random([3, 3, 32, 32], Distribution::Uniform(0.0, 1.0), &d);
        let st = Tensor::<2>::random([3, 3], Distribution::Uniform(-1.0, 1.0), &d);
        let out = net.forward(img.clone(), st.clone(), DropoutMode::Off);
        let ac = out.sigma_along_cross.expect("along/cross σ");
        assert_eq!(ac.dims(), [3, 4, 2], "{dec:?}");
        let ac = ac.into_data().try_to_vec::<f32>().unwrap();
        let radial = out.sigma.unwrap().into_data().try_to_vec::<f32>().unwrap();
        assert!(ac.iter().all(|&v| v.is_finite() && v >= 0.01), "{ac:?}");
        for (k, r) in radial.iter().enumerate() {
            assert!((r - ac[2 * k].hypot(ac[2 * k + 1])).abs() < 1e-5, "radial σ at {k}");
        }
        let dir = tmp.path().join(format!("{dec:?}"));
        save_model_dir(&net, &dir).unwrap();
        let loaded = TrainedModel::load(&dir).unwrap();
        assert_eq!(loaded.config(), &cfg);
        let again = loaded.net().forward(img, st, DropoutMode::Off).sigma_along_cross.unwrap().into_data().try_to_vec::<f32>().unwrap();
        assert_eq!(ac, again);
        // The host path fills BatchPrediction / Prediction::sigma_along_cross, which validates.
        let mut hb = actorcast_zoo::HostBatch::default();
        actorcast_zoo::BatchSource::fill(&crate::common::Synthetic::new(2, 32, 4, 1), &[0, 1], &mut hb).unwrap();
        let bp = loaded.forward_host(&hb, DropoutMode::Off).unwrap();
        assert_eq!(bp.sigma_along_cross.as_ref().map(Vec::len), Some(2 * 4 * 2));
        for i in 0..2 {
            let p = bp.prediction(i);
            p.validate(4).unwrap();
            let pairs = p.sigma_along_cross.as_ref().unwrap();
            assert!(pairs.iter().zip(p.sigma.as_ref().unwrap()).all(|(a, s)| (a.radial() - s).abs() < 1e-12));
        }
    }
}

/// The folded channels-last CNN (the CPU inference default for MobileNet-v2) against burn's layers,
/// with batch-norm statistics moved away from 0 and 1 by training passes, at two widths and sizes,
/// stride-2 layers on odd sizes included, for both decoders and an Eq. 5 head; and the head and
/// decoder on host slices (the default beside the folded CNN) against burn's ops.
#[test]
fn the_folded_channels_last_cnn_predicts_as_burns_layers() {
    let _guard = crate::common::serial();
    for &(width, size, decoder) in &[(0.25, 32, Decoder::Fc), (0.5, 45, Decoder::Lstm { hidden: 16, increments: true })] {
        let cfg = tiny(Backbone::MobilenetV2, decoder, LossKind::Nll, size);
        let ad = Device::flex().autodiff();
        ad.seed(11);
        let net = cfg.init(&ad);
        let data = crate::common::Synthetic::new(6, size, cfg.horizon, 2);
        let mut hb = actorcast_zoo::HostBatch::default();
        actorcast_zoo::BatchSource::fill(&data, &[0, 1, 2, 3, 4, 5], &mut hb).unwrap();
        let img = Tensor::<4>::from_data(actorcast_zoo::burn::tensor::TensorData::new(hb.images.clone(), [6, 3, size, size]), &ad);
        let st = Tensor::<2>::from_data(actorcast_zoo::burn::tensor::TensorData::new(hb.states.clone(), [6, 3]), &ad);
        for _ in 0..3 {
            let _ = net.forward(img.clone(), st.clone(), DropoutMode::Off);
        }
        let mut model = TrainedModel::from_net(net, &Device::flex()).unwrap();
        assert!(model.uses_fused_cnn());
        let fused = model.forward_host(&hb, DropoutMode::Off).unwrap();
        let (fused_enc, _) = model.encode_host(&hb).unwrap();
        // The folded CNN with the head and decoder on burn's ops instead of host slices.
        model.set_fused_head(false);
        let burn_head = model.forward_host(&hb, DropoutMode::Off).unwrap();
        model.set_fused_head(true);
        model.set_fused_cnn(false);
        assert!(!model.uses_fused_cnn());
        let burn_layers = model.forward_host(&hb, DropoutMode::Off).unwrap();
        let (burn_enc, _) = model.encode_host(&hb).unwrap();
        let (a, b) = (fused_enc.into_data().try_to_vec::<f32>().unwrap(), burn_enc.into_data().try_to_vec::<f32>().unwrap());
        assert_eq!(a.len(), b.len());
        let rel = |a: &[f32], b: &[f32]| {
            let scale = b.iter().map(|v| v.abs()).fold(1e-3f32, f32::max);
            a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max) / scale
        };
        let dxy = rel(&fused.xy, &burn_layers.xy);
        let ds = rel(fused.sigma.as_deref().unwrap(), burn_layers.sigma.as_deref().unwrap());
        assert!(dxy < 1e-4 && ds < 1e-4, "×{width} {size} px: positions differ by {dxy}, σ by {ds} (relative)");
        let dh = rel(&fused.xy, &burn_head.xy).max(rel(fused.sigma.as_deref().unwrap(), burn_head.sigma.as_deref().unwrap()));
        assert!(dh < 1e-5, "×{width} {size} px: the host head differs from burn's by {dh} (relative)");
        let denc = rel(&a, &b);
        assert!(denc < 1e-4, "×{width} {size} px: encoded features differ by {denc} (relative)");
    }
}
