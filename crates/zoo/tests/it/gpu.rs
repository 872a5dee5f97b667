//! The device path (feature `wgpu`, lavapipe in CI): rasters written straight into the input tensor
//! on the wgpu device burn and the rasterizer share, against the host path.
#![allow(clippy::unwrap_used, clippy::expect_used)]
#![cfg(feature = "wgpu")]

use crate::common::{straight_road, tiny};
use actorcast_raster::{GpuRasterizer, PreparedMap, RasterBatch, RasterTarget};
use actorcast_scene::{Lane, Predictor, PredictorInput, Scene};
use actorcast_zoo::gpu::{DeviceRaster, shared_wgpu_device};
use actorcast_zoo::{Backbone, Decoder, DeviceKind, DropoutMode, HostBatch, LossKind, TrainedModel, scaled_state};

/// The shared device's rasterizer, or `None` (skip) where no adapter exists outside CI.
fn device_raster(cfg: &actorcast_raster::RasterConfig) -> Option<DeviceRaster> {
    match DeviceRaster::new(cfg.clone()) {
        Ok(d) => Some(d),
        Err(e) if std::env::var_os("CI").is_some() => panic!("CI is set but the shared wgpu device is unusable: {e}"),
        Err(e) => {
            eprintln!("skipping the device-raster test: {e} (install mesa-vulkan-drivers for lavapipe)");
            None
        }
    }
}

fn road() -> Scene {
    let lane = Lane {
        id: 1,
        centerline: (0..60).map(|i| actorcast_scene::DVec2::new(-50.0 + 6.0 * i as f64, 0.0)).collect(),
        ..Default::default()
    };
    let vehicles: Vec<(u64, f64, f64, f64)> =
        (0..12).map(|i| (i, 4.0 + i as f64, if i % 2 == 0 { -2.0 } else { 2.0 }, 7.0 * i as f64)).collect();
    straight_road(vec![lane], &vehicles, 40)
}

/// 70 inputs (more than one 64-layer texture group): every vehicle at steps 10, 20, 30, …
fn inputs(scene: &Scene) -> Vec<PredictorInput> {
    (0..scene.tracks.len())
        .flat_map(|ti| [10, 20, 30, 35, 39, 25].map(|step| PredictorInput::at(scene, ti, step, 5).unwrap()))
        .take(70)
        .collect()
}

#[test]
fn device_images_equal_the_read_back_rasters_divided_by_255() {
    let _guard = crate::common::serial();
    let model = tiny(Backbone::MobilenetV2, Decoder::Fc, LossKind::Nll, 32);
    let Some(dr) = device_raster(&model.raster) else { return };
    let scene = road();
    let batch = inputs(&scene);
    assert_eq!(batch.len(), 70);
    let prepared = PreparedMap::new(&scene.map, &model.raster);
    let images = dr.images(&scene, &prepared, &batch).unwrap();
    assert_eq!(images.dims(), [70, 3, 32, 32]);
    assert_eq!(&images.device(), dr.device());
    let values = images.into_data().try_to_vec::<f32>().unwrap();

    // The same rasters through the rasterizer's own buffer, read back.
    let gpu: &GpuRasterizer = dr.rasterizer();
    let targets: Vec<RasterTarget> = batch.iter().map(RasterTarget::from).collect();
    let mut read_back = RasterBatch::new(&model.raster);
    gpu.render(&scene, &gpu.upload_map(&prepared).unwrap(), &targets, &mut read_back).unwrap();
    let bad = values.iter().zip(read_back.as_slice()).filter(|(v, b)| v.to_bits() != (**b as f32 * (1.0 / 255.0)).to_bits()).count();
    assert_eq!(values.len(), read_back.as_slice().len());
    assert_eq!(bad, 0, "{bad} values differ");
    assert!(values.iter().any(|&v| v > 0.0), "the rasters are not blank");

    // An empty batch is an empty tensor.
    assert_eq!(dr.images(&scene, &prepared, &[] as &[PredictorInput]).unwrap().dims(), [0, 3, 32, 32]);
}

#[test]
fn a_model_on_the_shared_device_predicts_from_device_rasters_as_from_the_same_rasters_on_the_host() {
    let _guard = crate::common::serial();
    let model = tiny(Backbone::MobilenetV2, Decoder::Lstm { hidden: 16, increments: true }, LossKind::Nll, 32);
    let Some(dr) = device_raster(&model.raster) else { return };
    let dir = tempfile::tempdir().unwrap();
    let cpu = actorcast_zoo::burn::tensor::Device::flex();
    cpu.seed(3);
    actorcast_zoo::save_model_dir(&model.init(&cpu), dir.path()).unwrap();
    let mut on_device = TrainedModel::load_with(dir.path(), DeviceKind::Wgpu).unwrap();
    assert_eq!(on_device.device(), &shared_wgpu_device().unwrap());
    assert!(on_device.rasterizes_on_device());
    on_device.batch_size = 32;
    let scene = road();
    let batch = inputs(&scene);
    let device_preds = on_device.predict_raw(&scene, &batch).unwrap();
    assert_eq!(device_preds.len(), 70);

    // The same rasters (GPU rasterizer, read back) and states as a host batch, same model and device.
    let gpu = dr.rasterizer();
    let prepared = PreparedMap::new(&scene.map, &model.raster);
    let targets: Vec<RasterTarget> = batch.iter().map(RasterTarget::from).collect();
    let mut rb = RasterBatch::new(&model.raster);
    gpu.render(&scene, &gpu.upload_map(&prepared).unwrap(), &targets, &mut rb).unwrap();
    let mut worst = 0f64;
    for (c, chunk) in batch.chunks(32).enumerate() {
        let px = 3 * 32 * 32;
        let mut hb = HostBatch::default();
        hb.reset(chunk.len(), 32, model.horizon, model.state_dim());
        for (d, &b) in hb.images.iter_mut().zip(&rb.as_slice()[c * 32 * px..]) {
            *d = b as f32 * (1.0 / 255.0);
        }
        for (k, s) in chunk.iter().enumerate() {
            let d = model.state_dim();
            hb.states[d * k..d * (k + 1)].copy_from_slice(&scaled_state(s, &model).unwrap());
        }
        let host = on_device.forward_host(&hb, DropoutMode::Off).unwrap();
        for i in 0..chunk.len() {
            let (a, b) = (host.prediction(i), &device_preds[c * 32 + i]);
            for h in 0..model.horizon {
                worst = worst.max(a.points[h].distance(b.points[h]));
                worst = worst.max((a.sigma.as_ref().unwrap()[h] - b.sigma.as_ref().unwrap()[h]).abs());
            }
        }
    }
    assert!(worst <= 1e-6, "device-raster and host-raster predictions differ by {worst}");

    // The host path on the same device (CPU rasterizer) and the CPU model agree up to edge pixels.
    on_device.set_device_raster(false);
    assert!(!on_device.rasterizes_on_device());
    let host_preds = on_device.predict(&scene, &batch).unwrap();
    let on_cpu = TrainedModel::load(dir.path()).unwrap();
    assert!(!on_cpu.rasterizes_on_device());
    let cpu_preds = on_cpu.predict(&scene, &batch).unwrap();
    let gap = |x: &[actorcast_scene::Prediction], y: &[actorcast_scene::Prediction]| {
        x.iter().zip(y).flat_map(|(a, b)| a.points.iter().zip(&b.points).map(|(p, q)| p.distance(*q))).fold(0.0f64, f64::max)
    };
    let (backend_gap, raster_gap) = (gap(&host_preds, &cpu_preds), gap(&device_preds, &host_preds));
    eprintln!("wgpu vs CPU backend: {backend_gap:.2e} m; device vs host rasters: {raster_gap:.2e} m");
    assert!(backend_gap <= 1e-3, "the wgpu and CPU backends differ by {backend_gap} m on the same rasters");
    assert!(raster_gap <= 0.05, "GPU and CPU rasters move predictions by {raster_gap} m");
}

#[test]
fn a_model_off_the_shared_device_renders_on_the_host() {
    let _guard = crate::common::serial();
    let model = tiny(Backbone::MobilenetV2, Decoder::Fc, LossKind::Mse, 32);
    let cpu = actorcast_zoo::burn::tensor::Device::flex();
    let m = TrainedModel::from_net(model.init(&cpu), &cpu).unwrap();
    assert!(!m.rasterizes_on_device());
    let scene = road();
    let batch = inputs(&scene);
    assert_eq!(m.predict(&scene, &batch[..3]).unwrap().len(), 3);
}
