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
    /// The default wgpu adapter (Vulkan / Metal / DX12), shared with the rasterizer
    /// (`gpu::shared_wgpu_device`, feature `wgpu`).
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
            DeviceKind::Wgpu => crate::gpu::shared_wgpu_device(),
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

    /// Parses a comma-separated device list (`cuda:0,cuda:1`; data-parallel training when it has more
    /// than one entry, see [`crate::TrainConfig::devices`]); each entry as [`parse`](Self::parse).
    pub fn parse_list(s: &str) -> Result<Vec<Self>, ZooError> {
        let list = s.split(',').map(|d| Self::parse(d.trim())).collect::<Result<Vec<_>, _>>()?;
        if list.is_empty() {
            return Err(ZooError::Device("empty device list".into()));
        }
        Ok(list)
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

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn parses_device_lists() {
        assert_eq!(DeviceKind::parse_list("cpu").ok(), Some(vec![DeviceKind::Cpu]));
        assert_eq!(DeviceKind::parse_list("cuda:0, cuda:1").ok(), Some(vec![DeviceKind::Cuda(0), DeviceKind::Cuda(1)]));
        let e = DeviceKind::parse_list("cpu,tpu").unwrap_err().to_string();
        assert!(e.contains("tpu"), "{e}");
        assert!(DeviceKind::parse_list("cpu,").is_err());
    }
}
