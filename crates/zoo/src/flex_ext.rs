//! Helpers shared by the CPU-backend extensions ([`crate::depthwise`], [`crate::batchnorm`]).

use burn::backend::DispatchDevice;
use burn::backend::flex::{FlexTensor, Layout};
use burn::tensor::{Bytes, DType, Shape};

/// Elements per rayon task, at least: small late-layer planes would otherwise be thousands of tiny
/// tasks (coarser grains took MobileNet-v2 training from 53 to 63 samples/s at 100 px).
pub(crate) const GRAIN: usize = 16_384;

/// Whether tensors on `device` run on burn's CPU backend (with or without autodiff).
pub(crate) fn is_flex(device: &DispatchDevice) -> bool {
    matches!(device.clone().inner(), DispatchDevice::Flex(_))
}

/// The f32 values of a contiguous tensor (empty for another dtype or layout; callers check both).
pub(crate) fn f32_slice(t: &FlexTensor) -> &[f32] {
    t.as_slice::<f32>().unwrap_or(&[])
}

/// A contiguous f32 tensor owning `data`.
pub(crate) fn f32_tensor(data: Vec<f32>, shape: impl Into<Shape>) -> FlexTensor {
    FlexTensor::new(Bytes::from_elems(data), Layout::contiguous(shape.into()), DType::F32)
}

/// `vec![0.0; len]`, zero-filled by the rayon pool: an output buffer's first touch (page faults and
/// the zeroing pass) would otherwise run serially on the thread that records the autodiff graph,
/// ≈ 7 % of a MobileNet-v2 training step with both cores otherwise idle.
///
/// Buffers of 32 MiB and more (glibc's largest mmap threshold) come from `calloc`'s fresh zero pages
/// instead: nothing to fill, and their first touch happens in the caller's parallel writes.
pub(crate) fn par_zeros(len: usize) -> Vec<f32> {
    use rayon::prelude::*;
    if len >= (32 << 20) / std::mem::size_of::<f32>() {
        return vec![0.0f32; len];
    }
    let mut v = Vec::with_capacity(len);
    v.par_extend(rayon::iter::repeat_n(0.0f32, len));
    v
}
