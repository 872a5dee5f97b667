//! Rasters straight into the network's input on a wgpu device (feature `wgpu`).
//!
//! burn's wgpu runtime and [`GpuRasterizer`] run on one wgpu device and one queue: the process's
//! shared setup ([`shared_wgpu_device`]), brought up once by burn and handed to the rasterizer. A
//! batch's input tensor `[N, 3, n, n]` is allocated by burn on that device, and the rasterizer's
//! repack pass writes the rasters into the tensor's own storage as `f32` (`byte / 255`, bit-identical
//! to the host path's [`crate::render_inputs`] on the same raster bytes). No raster is read back to
//! the host or uploaded again between rasterizing and the forward pass; only the `[N, D]` state
//! vectors travel from the host. Ordering needs no wait: burn's pending work is submitted before
//! the raster pass, and the forward pass is submitted after it, on the same queue.
//!
//! [`TrainedModel`](crate::TrainedModel) uses this path whenever its device is the shared wgpu device.
//! GPU rasters equal the CPU rasterizer's except for pixels whose centre lies on a shape's edge
//! (`actorcast_raster::gpu`'s module docs).

use std::sync::{Arc, OnceLock};

use actorcast_raster::{GpuMap, GpuRasterizer, PreparedMap, RasterConfig, RasterTarget};
use actorcast_scene::{Map, PredictorInput, Scene};
use burn::backend::{BackendTensor, DispatchDevice, DispatchTensorKind};
use burn::cubecl::wgpu::{AutoCompiler, WgpuServer};
use burn::tensor::wgpu::WgpuSetup;
use burn::tensor::{DType, Device, Tensor};

use crate::error::ZooError;
use crate::infer::map_cache::MapCache;

/// The process's wgpu device shared by burn and the rasterizer (or why it could not be opened).
static SHARED: OnceLock<Result<(Device, WgpuSetup), String>> = OnceLock::new();

/// burn's device on the default wgpu adapter, brought up once per process with its wgpu handles
/// kept, so the rasterizer can run on the same device and queue ([`DeviceRaster`]).
/// [`DeviceKind::Wgpu`](crate::DeviceKind::Wgpu) resolves to it.
///
/// Errors when no adapter exists, or when burn's default wgpu runtime was already brought up by
/// other code (e.g. `Device::wgpu(..)` used before any actorcast-zoo call): its handles cannot be
/// recovered then, so create wgpu devices through `DeviceKind::Wgpu`.
pub fn shared_wgpu_device() -> Result<Device, ZooError> {
    shared().map(|(d, _)| d.clone())
}

/// The adapter behind [`shared_wgpu_device`] (name, API, device type, driver), bringing it up if needed.
pub fn shared_wgpu_adapter() -> Result<burn::tensor::wgpu::wgpu::AdapterInfo, ZooError> {
    shared().map(|(_, setup)| setup.adapter.get_info())
}

fn shared() -> Result<&'static (Device, WgpuSetup), ZooError> {
    SHARED
        .get_or_init(|| Device::wgpu_options().init_with_setup().map_err(|e| format!("opening burn's wgpu runtime: {e}")))
        .as_ref()
        .map_err(|e| ZooError::Device(e.clone()))
}

/// Whether `device` is the shared wgpu device of [`shared_wgpu_device`] (already brought up).
pub(crate) fn is_shared_wgpu(device: &Device) -> bool {
    matches!(device.as_dispatch().clone().inner(), DispatchDevice::Cube(_))
        && SHARED.get().and_then(|r| r.as_ref().ok()).is_some_and(|(d, _)| d == device)
}

/// A [`GpuRasterizer`] on the shared wgpu device that renders batches into burn tensors there.
#[derive(Debug)]
pub struct DeviceRaster {
    device: Device,
    rasterizer: GpuRasterizer,
    maps: MapCache<GpuMap>,
}

impl DeviceRaster {
    /// A rasterizer for `cfg` on [`shared_wgpu_device`].
    pub fn new(cfg: RasterConfig) -> Result<Self, ZooError> {
        let (device, setup) = shared()?;
        let rasterizer = GpuRasterizer::new_with_device(cfg, setup.device.clone(), setup.queue.clone())
            .map_err(|e| ZooError::Device(format!("the rasterizer on burn's wgpu device: {e}")))?;
        Ok(Self { device: device.clone(), rasterizer, maps: MapCache::default() })
    }

    /// The burn device the tensors live on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// The rasterizer (its adapter name says whether Vulkan reached a real GPU or llvmpipe).
    pub fn rasterizer(&self) -> &GpuRasterizer {
        &self.rasterizer
    }

    /// The uploaded map of `map` (`prepared` is its [`PreparedMap`]; cached by identity).
    fn gpu_map(&self, map: &Arc<Map>, prepared: &PreparedMap) -> Result<Arc<GpuMap>, ZooError> {
        self.maps
            .get_or_try_insert(map, || self.rasterizer.upload_map(prepared).map_err(|e| ZooError::Device(format!("uploading a map: {e}"))))
    }

    /// The `[N, 3, n, n]` input images of `inputs` (all of `scene`, whose map `prepared` is), rendered
    /// into a new tensor on the device without leaving it.
    pub fn images<I: AsRef<PredictorInput>>(&self, scene: &Scene, prepared: &PreparedMap, inputs: &[I]) -> Result<Tensor<4>, ZooError> {
        let n = self.rasterizer.config().size;
        let targets: Vec<RasterTarget> = inputs.iter().map(|s| RasterTarget::from(s.as_ref())).collect();
        let map = self.gpu_map(&scene.map, prepared)?;
        let raster_err = |e| ZooError::Raster { scene: scene.id.clone(), source: e };
        if targets.is_empty() {
            return Ok(Tensor::zeros([0, 3, n, n], &self.device));
        }
        // A written tensor (an unfilled allocation may not exist yet), then its storage.
        let dispatch = Tensor::<4>::zeros([targets.len(), 3, n, n], &self.device).into_dispatch();
        let DispatchTensorKind::Cube(BackendTensor::Float(cube)) = &dispatch.kind else {
            return Err(ZooError::Device("the input tensor is not a float tensor on burn's wgpu backend".into()));
        };
        if cube.dtype != DType::F32 || !cube.is_contiguous() {
            return Err(ZooError::Device(format!("the input tensor is {:?}, not contiguous f32", cube.dtype)));
        }
        let resource = cube
            .client
            .get_resource::<WgpuServer<AutoCompiler>>(cube.handle.clone())
            .map_err(|e| ZooError::Device(format!("the input tensor's wgpu buffer: {e:?}")))?;
        // burn's queued work (the fill) goes to the queue first; the rasters are written after it.
        cube.client.flush().map_err(|e| ZooError::Device(format!("flushing burn's wgpu queue: {e:?}")))?;
        let r = resource.resource();
        let bytes = (targets.len() * 3 * n * n * 4) as u64;
        if r.size < bytes {
            return Err(ZooError::Device(format!("the input tensor's storage holds {} bytes, the rasters need {bytes}", r.size)));
        }
        self.rasterizer.render_to_f32(scene, &map, &targets, &r.buffer, r.offset).map_err(raster_err)?;
        drop(resource);
        Ok(Tensor::from_dispatch(dispatch))
    }
}
