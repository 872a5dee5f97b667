//! Which burn device runs the network.

use burn::tensor::Device;
use serde::{Deserialize, Serialize};

use crate::error::ZooError;

/// A compute device. `Cpu` (burn's pure-Rust `flex` backend) is always available; `Wgpu` and `Cuda`
/// need the crate features of the same names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DeviceKind {
    /// `Device::flex()`: multi-threaded (rayon) SIMD CPU kernels.
    #[default]
    Cpu,
    /// `Device::wgpu(default)`: the default wgpu adapter (Vulkan / Metal / DX12).
    Wgpu,
    /// `Device::cuda(i)`.
    Cuda(usize),
}

impl DeviceKind {
    /// The burn device (without autodiff).
    pub fn device(self) -> Result<Device, ZooError> {
        match self {
            DeviceKind::Cpu => Ok(Device::flex()),
            #[cfg(feature = "wgpu")]
            DeviceKind::Wgpu => Ok(Device::wgpu(Default::default())),
            #[cfg(not(feature = "wgpu"))]
            DeviceKind::Wgpu => Err(ZooError::Device("wgpu requested but actorcast-zoo was built without the `wgpu` feature".into())),
            #[cfg(feature = "cuda")]
            DeviceKind::Cuda(i) => Ok(Device::cuda(i)),
            #[cfg(not(feature = "cuda"))]
            DeviceKind::Cuda(i) => {
                Err(ZooError::Device(format!("CUDA device {i} requested but actorcast-zoo was built without the `cuda` feature")))
            }
        }
    }

    /// Parses `cpu`, `wgpu`, `cuda` (= `cuda:0`) or `cuda:N`.
    pub fn parse(s: &str) -> Result<Self, ZooError> {
        match s {
            "cpu" | "flex" => Ok(DeviceKind::Cpu),
            "wgpu" => Ok(DeviceKind::Wgpu),
            "cuda" => Ok(DeviceKind::Cuda(0)),
            _ => s
                .strip_prefix("cuda:")
                .and_then(|i| i.parse().ok())
                .map(DeviceKind::Cuda)
                .ok_or_else(|| ZooError::Device(format!("unknown device `{s}` (expected cpu, wgpu, cuda or cuda:N)"))),
        }
    }
}
