//! Helpers shared by the CPU-backend extensions: reaching `Flex` tensors' buffers, parallel fills,
//! the bias add (the autodiff glue is [`crate::graph`]).

use burn::backend::DispatchDevice;
use burn::backend::flex::{FlexTensor, Layout};
use burn::module::Param;
use burn::tensor::Tensor;
use std::mem::MaybeUninit;

use burn::tensor::{Bytes, DType, Shape};

/// Elements per rayon task, at least: small late-layer planes would otherwise be thousands of tiny
/// tasks (coarser grains took MobileNet-v2 training from 53 to 63 samples/s at 100 px).
pub(crate) const GRAIN: usize = 16_384;

/// Whether tensors on `device` run on burn's CPU backend (with or without autodiff).
pub fn is_flex(device: &DispatchDevice) -> bool {
    matches!(device.clone().inner(), DispatchDevice::Flex(_))
}

/// The f32 values of a contiguous tensor (empty for another dtype or layout; callers check both).
pub(crate) fn f32_slice(t: &FlexTensor) -> &[f32] {
    t.as_slice::<f32>().unwrap_or(&[])
}

/// `t` with a buffer holding exactly its elements in order: `t` itself when it already does (a view
/// is copied out). Unlike `to_contiguous` this keeps an unshared buffer unshared, so it can be
/// written in place.
pub(crate) fn exact(t: FlexTensor) -> FlexTensor {
    let n = t.layout().num_elements();
    let whole = t.layout().contiguous_offsets() == Some((0, n)) && t.bytes().len() == n * t.dtype().size();
    if whole { t } else { t.to_contiguous() }
}

/// `y` plus a conv's per-channel `bias` (none: `y`).
pub(crate) fn add_channel_bias(y: Tensor<4>, bias: Option<&Param<Tensor<1>>>) -> Tensor<4> {
    match bias {
        Some(b) => {
            let c = b.dims()[0];
            y + b.val().reshape([1, c, 1, 1])
        }
        None => y,
    }
}

/// The shapes of an op's input `x` and weight `w` when both are f32 tensors of rank `rank`.
pub(crate) fn f32_shapes<'a>(x: &'a FlexTensor, w: &'a FlexTensor, rank: usize) -> Option<(&'a Shape, &'a Shape)> {
    let (xs, ws) = (x.layout().shape(), w.layout().shape());
    let ok = x.dtype() == DType::F32 && w.dtype() == DType::F32 && xs.num_dims() == rank && ws.num_dims() == rank;
    ok.then_some((xs, ws))
}

/// A contiguous f32 tensor owning `data`.
pub(crate) fn f32_tensor(data: Vec<f32>, shape: impl Into<Shape>) -> FlexTensor {
    FlexTensor::new(Bytes::from_elems(data), Layout::contiguous(shape.into()), DType::F32)
}

/// Runs `f` on a thread of rayon's pool when `device` is burn's CPU backend (else here).
///
/// The CPU kernels split their work over rayon's pool, one thread per core. Called from outside the
/// pool, a step's serial parts (graph bookkeeping, small ops) run on a third thread while the pool's
/// threads spin and yield beside it on the same cores; run inside the pool, the serial parts have a
/// core to themselves and the waiting thread runs the other half of each parallel op. MobileNet-v2 at
/// 64 px trained 12 % faster this way (222 → 248 samples/s on 2 cores).
pub fn on_cpu_pool<R: Send>(device: &burn::tensor::Device, f: impl FnOnce() -> R + Send) -> R {
    if is_flex(device.as_dispatch()) && rayon::current_thread_index().is_none() { rayon::scope(|_| f()) } else { f() }
}

/// Writes one output chunk of [`par_fill`], front to back.
pub(crate) struct Filler<'a> {
    slots: &'a mut [MaybeUninit<f32>],
    written: usize,
}

impl Filler<'_> {
    /// Appends `values`, up to the end of the chunk.
    #[inline(always)]
    pub(crate) fn extend(&mut self, values: impl IntoIterator<Item = f32>) {
        let mut n = 0;
        for (slot, v) in self.slots[self.written..].iter_mut().zip(values) {
            slot.write(v);
            n += 1;
        }
        self.written += n;
    }
}

/// A vector of `len` values written in parallel chunks (values `k·chunk_len ..` for chunk `k`, the
/// last possibly shorter; at least `min_len` chunks per rayon task) by `fill(k, filler)`, without a
/// zero pass first: zero-filling each output and then overwriting it was two full writes of memory
/// where one does (≈ 6 % of a MobileNet-v2 step at 64 px). Values `fill` does not write are 0.
#[allow(unsafe_code)]
pub(crate) fn par_fill(len: usize, chunk_len: usize, min_len: usize, fill: impl Fn(usize, &mut Filler<'_>) + Sync) -> Vec<f32> {
    use rayon::prelude::*;
    if len == 0 || chunk_len == 0 {
        return vec![0.0; len];
    }
    let mut out: Vec<f32> = Vec::with_capacity(len);
    out.spare_capacity_mut()[..len].par_chunks_mut(chunk_len).with_min_len(min_len.max(1)).enumerate().for_each(|(k, slots)| {
        let mut f = Filler { slots, written: 0 };
        fill(k, &mut f);
        let Filler { slots, written } = f;
        for slot in &mut slots[written..] {
            slot.write(0.0);
        }
    });
    // SAFETY: the chunks above partition the first `len` slots; in each, `Filler::extend` wrote the
    // first `written` slots (it counts only the slots it writes) and the loop after `fill` the rest.
    // A panic in any chunk propagates before this line, leaving `out` empty.
    unsafe { out.set_len(len) };
    out
}

/// `vec![0.0; len]`, zero-filled by the rayon pool: an output buffer's first touch (page faults and
/// the zeroing pass) would otherwise run serially on the thread that records the autodiff graph,
/// ≈ 7 % of a MobileNet-v2 training step with both cores otherwise idle.
///
/// The pool writes blocks of sixteen zeros (one 64-byte store each; one `f32` at a time, through
/// rayon's collect, took 11 % of a 64 px training step), and the block vector is reinterpreted as
/// `f32`s in place (`bytemuck`, no copy).
///
/// Buffers of 32 MiB and more (glibc's largest mmap threshold) come from `calloc`'s fresh zero pages
/// instead: nothing to fill, and their first touch happens in the caller's parallel writes.
pub(crate) fn par_zeros(len: usize) -> Vec<f32> {
    use rayon::prelude::*;
    const LANES: usize = 16;
    if len >= (32 << 20) / std::mem::size_of::<f32>() || len < GRAIN {
        return vec![0.0f32; len];
    }
    let blocks = len.div_ceil(LANES);
    let mut v: Vec<[f32; LANES]> = Vec::with_capacity(blocks);
    v.par_extend(rayon::iter::repeat_n([0.0f32; LANES], blocks).with_min_len(GRAIN / LANES));
    match bytemuck::allocation::try_cast_vec::<[f32; LANES], f32>(v) {
        Ok(mut v) => {
            v.truncate(len);
            v
        }
        // Unreachable (`[f32; 16]` has `f32`'s alignment and a multiple of its size).
        Err(_) => vec![0.0f32; len],
    }
}

/// Checks shared by the extensions' tests.
#[cfg(test)]
#[allow(clippy::unwrap_used)]
pub(crate) mod testing {
    use burn::module::Param;
    use burn::tensor::{Distribution, Gradients, Tensor};

    pub(crate) fn max_abs<const D: usize>(t: Tensor<D>) -> f32 {
        t.abs().max().into_scalar()
    }

    /// Checks an extension's output `ours` against burn's `theirs` for the same tracked input `x`:
    /// shapes, forward values to `fwd_tol`, and the input gradient to 10⁻⁴ under one random upstream
    /// gradient. Returns both backward passes' gradients (for the parameters' checks).
    pub(crate) fn same_as_burn<const D: usize>(
        what: &str,
        x: &Tensor<D>,
        ours: Tensor<D>,
        theirs: Tensor<D>,
        fwd_tol: f32,
    ) -> (Gradients, Gradients) {
        assert_eq!(ours.dims(), theirs.dims(), "{what}: shapes");
        let d = max_abs(ours.clone() - theirs.clone());
        assert!(d < fwd_tol, "{what}: forward differs by {d}");
        let up = Tensor::<D>::random(ours.dims(), Distribution::Uniform(-1.0, 1.0), &ours.device());
        let g1 = (ours * up.clone()).sum().backward();
        let g2 = (theirs * up).sum().backward();
        let dx = max_abs(x.grad(&g1).unwrap() - x.grad(&g2).unwrap());
        assert!(dx < 1e-4, "{what}: input gradients differ by {dx}");
        (g1, g2)
    }

    /// The largest difference between `p`'s gradients in the two backward passes `g`.
    pub(crate) fn grad_diff<const K: usize>(p: &Param<Tensor<K>>, g: &(Gradients, Gradients)) -> f32 {
        max_abs(p.grad(&g.0).unwrap() - p.grad(&g.1).unwrap())
    }

    /// `Some(gradient difference)` of an optional bias.
    pub(crate) fn bias_diff(b: Option<&Param<Tensor<1>>>, g: &(Gradients, Gradients)) -> f32 {
        b.map_or(0.0, |b| grad_diff(b, g))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn on_cpu_pool_runs_cpu_work_on_a_pool_thread_and_returns_its_value() {
        let flex = burn::tensor::Device::flex();
        assert!(rayon::current_thread_index().is_none());
        assert!(on_cpu_pool(&flex, || rayon::current_thread_index().is_some()));
        assert_eq!(on_cpu_pool(&flex, || 7), 7);
        // Already on the pool: runs in place.
        let nested = on_cpu_pool(&flex, || {
            let outer = rayon::current_thread_index();
            on_cpu_pool(&flex, || rayon::current_thread_index() == outer)
        });
        assert!(nested);
    }

    #[test]
    fn par_fill_writes_each_chunk_and_zeros_what_a_chunk_leaves() {
        // Chunks of 7 over 31 values (the last one 3 long); chunk k writes k + 2 values at most.
        let v = par_fill(31, 7, 1, |k, out| out.extend((0..k + 2).map(|i| (10 * k + i) as f32 + 1.0)));
        assert_eq!(v.len(), 31);
        for (idx, &x) in v.iter().enumerate() {
            let (k, i) = (idx / 7, idx % 7);
            let want = if i < k + 2 { (10 * k + i) as f32 + 1.0 } else { 0.0 };
            assert_eq!(x, want, "value {idx}");
        }
        // Two calls append; values past the chunk are dropped.
        let v = par_fill(4, 4, 1, |_, out| {
            out.extend([1.0, 2.0]);
            out.extend([3.0, 4.0, 5.0]);
        });
        assert_eq!(v, [1.0, 2.0, 3.0, 4.0]);
        assert!(par_fill(0, 4, 1, |_, out| out.extend([1.0])).is_empty());
    }

    #[test]
    fn par_zeros_is_len_zeros_for_small_odd_and_huge_lengths() {
        for len in [0, 1, 15, 17, GRAIN - 1, GRAIN, GRAIN * 3 + 5, (32 << 20) / 4 + 3] {
            let v = par_zeros(len);
            assert_eq!(v.len(), len);
            assert!(v.iter().all(|&x| x == 0.0), "len {len}");
        }
    }
}
