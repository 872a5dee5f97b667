//! The CPU kernels behind the networks: burn backend extensions on `Flex` / `Autodiff<Flex>` for
//! the layers where burn's generic CPU ops were slow (depthwise, stem and 1 × 1 convolutions, FC
//! layers, training-mode batch norm with a fused activation), the `gemm` calls they share, helpers for
//! reaching `Flex` tensors' buffers, and the glibc allocator settings for training. Every `unsafe`
//! block of the crate lives here. On other devices each op falls back to burn's own layer.

pub(crate) mod alloc;
pub(crate) mod batchnorm;
pub(crate) mod dense;
pub(crate) mod depthwise;
pub(crate) mod flex_ext;
pub(crate) mod matmul;
pub(crate) mod pointwise;
pub(crate) mod stem;
