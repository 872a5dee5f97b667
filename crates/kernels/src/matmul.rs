//! The `gemm` calls behind the CPU-backend extensions ([`crate::pointwise`], [`crate::dense`]): the
//! crate's one audited use of `unsafe` for matrix products.
//!
//! [`gemm_into`] writes (or accumulates) one product into an initialised slice; [`gemm_out`] builds a
//! new vector out of products without zero-filling it first. A zero pass over every output buffer was
//! ≈ 7 % of a MobileNet-v2 training step at 64 px: a full write of memory that the product then
//! writes again.

use std::mem::MaybeUninit;

use rayon::prelude::*;

pub(crate) use gemm::Parallelism;

/// A read-only matrix view: element `(i, j)` at `data[i·rs + j·cs]`.
#[derive(Clone, Copy)]
pub(crate) struct Mat<'a> {
    pub data: &'a [f32],
    pub rs: usize,
    pub cs: usize,
}

/// One product `lhs · rhs`: `lhs` `rows × inner`, `rhs` `inner × cols`.
#[derive(Clone, Copy)]
pub(crate) struct Product<'a> {
    pub lhs: Mat<'a>,
    pub rhs: Mat<'a>,
    pub rows: usize,
    pub inner: usize,
    pub cols: usize,
}

impl Product<'_> {
    /// Checks that both views hold every element the product reads, and that it is not empty.
    ///
    /// # Panics
    /// When a view is too short for its shape and strides, or a size is 0 (a bug in the caller).
    fn check(&self) {
        let last = |v: Mat<'_>, r: usize, c: usize| (r - 1) * v.rs + (c - 1) * v.cs;
        assert!(self.rows > 0 && self.inner > 0 && self.cols > 0, "empty product");
        assert!(last(self.lhs, self.rows, self.inner) < self.lhs.data.len(), "left operand view too short");
        assert!(last(self.rhs, self.inner, self.cols) < self.rhs.data.len(), "right operand view too short");
    }

    /// `dst = lhs · rhs` (`dst += lhs · rhs` when `accumulate`), row-major `rows × cols`.
    ///
    /// # Safety
    /// `dst` must be valid for writes of `rows · cols` f32s (and, when `accumulate`, hold initialised
    /// values there) and alias neither operand. [`Self::check`] must have passed.
    #[allow(unsafe_code)]
    unsafe fn run(&self, dst: *mut f32, accumulate: bool, par: Parallelism) {
        let (l, r) = (self.lhs, self.rhs);
        // SAFETY: `check` bounds every index gemm reads (`lhs`: i·rs + k·cs for i < rows, k < inner;
        // `rhs`: k·rs + j·cs for k < inner, j < cols) inside the operand slices; the caller guarantees
        // `dst` (written at i·cols + j). With `read_dst = false` gemm writes every element of `dst`
        // (`dst = 1·lhs·rhs`) and reads none of it.
        unsafe {
            gemm::gemm(
                self.rows,
                self.cols,
                self.inner,
                dst,
                1,
                self.cols as isize,
                accumulate,
                l.data.as_ptr(),
                l.cs as isize,
                l.rs as isize,
                r.data.as_ptr(),
                r.cs as isize,
                r.rs as isize,
                1.0,
                1.0,
                false,
                false,
                false,
                par,
            );
        }
    }
}

/// `dst = p` (or `dst += p` when `accumulate`), `dst` row-major `rows × cols`; one thread.
///
/// # Panics
/// When `dst` or a view is too short for the product (a bug in the caller, checked before any
/// memory is touched).
#[allow(unsafe_code)]
pub(crate) fn gemm_into(dst: &mut [f32], p: Product<'_>, accumulate: bool) {
    p.check();
    assert!(dst.len() >= p.rows * p.cols, "output view too short");
    // SAFETY: `dst` is an initialised, exclusively borrowed slice of at least rows·cols values.
    unsafe { p.run(dst.as_mut_ptr(), accumulate, Parallelism::None) }
}

/// `dst = p` into uninitialised `dst` (row-major `rows × cols`, exactly its length); one thread.
/// Returns `dst`, now initialised.
///
/// # Panics
/// When `dst` is not `rows · cols` long or a view is too short (a bug in the caller, checked before
/// any memory is touched).
#[allow(unsafe_code)]
pub(crate) fn gemm_uninit<'d>(dst: &'d mut [MaybeUninit<f32>], p: Product<'_>) -> &'d mut [f32] {
    p.check();
    assert_eq!(dst.len(), p.rows * p.cols, "output view is not the product's size");
    // SAFETY: `dst` is exclusively borrowed, exactly rows·cols slots, aliasing no operand (shared
    // borrows), written in full without being read (`accumulate = false`).
    unsafe { p.run(dst.as_mut_ptr().cast::<f32>(), false, Parallelism::None) };
    // SAFETY: every slot was just written; `MaybeUninit<f32>` and `f32` have the same layout.
    unsafe { &mut *(std::ptr::from_mut::<[MaybeUninit<f32>]>(dst) as *mut [f32]) }
}

/// A vector of `len` values made of row-major products, chunk `k` (values `k·chunk_len ..`, the last
/// chunk possibly shorter) being `product(k)` (whose `rows · cols` must be the chunk's length),
/// computed in parallel over chunks (at least `min_len` chunks per rayon task) with `par` threads
/// inside each product, and never zero-filled.
///
/// # Panics
/// When a product's size is not its chunk's or a view is too short for it (a bug in the caller).
#[allow(unsafe_code)]
pub(crate) fn gemm_out<'a>(
    len: usize,
    chunk_len: usize,
    min_len: usize,
    par: Parallelism,
    product: impl Fn(usize) -> Product<'a> + Sync,
) -> Vec<f32> {
    if len == 0 || chunk_len == 0 {
        return Vec::new();
    }
    let mut out: Vec<f32> = Vec::with_capacity(len);
    let run = |k: usize, dst: &mut [MaybeUninit<f32>]| {
        let p = product(k);
        p.check();
        assert_eq!(p.rows * p.cols, dst.len(), "product {k} does not fill its output chunk");
        // SAFETY: `dst` is an exclusively borrowed run of exactly rows·cols slots of `out`'s
        // capacity, aliasing no operand (they are borrowed shared, `out` is new), written without
        // being read (`accumulate = false`).
        unsafe { p.run(dst.as_mut_ptr().cast::<f32>(), false, par) }
    };
    let slots = &mut out.spare_capacity_mut()[..len];
    if len <= chunk_len {
        run(0, slots);
    } else {
        slots.par_chunks_mut(chunk_len).with_min_len(min_len.max(1)).enumerate().for_each(|(k, dst)| run(k, dst));
    }
    // SAFETY: the first `len` slots are the chunks above, each written in full by one
    // product (its size asserted equal to the chunk's); a panic in any of them propagates before
    // this line, leaving `out` empty.
    unsafe { out.set_len(len) };
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The naive product, in f64.
    fn naive(p: Product<'_>) -> Vec<f32> {
        let mut out = vec![0.0f32; p.rows * p.cols];
        for i in 0..p.rows {
            for j in 0..p.cols {
                let s: f64 = (0..p.inner)
                    .map(|k| p.lhs.data[i * p.lhs.rs + k * p.lhs.cs] as f64 * p.rhs.data[k * p.rhs.rs + j * p.rhs.cs] as f64)
                    .sum();
                out[i * p.cols + j] = s as f32;
            }
        }
        out
    }

    fn values(n: usize, seed: usize) -> Vec<f32> {
        (0..n).map(|i| ((i * 37 + seed * 11) % 29) as f32 / 7.0 - 2.0).collect()
    }

    #[test]
    fn gemm_out_equals_the_naive_products_chunk_by_chunk_with_strided_views() {
        let (rows, inner, cols) = (5, 7, 3);
        let a = values(4 * rows * inner, 1);
        let b = values(inner * cols, 2);
        // Chunk k: A_k (row-major) · Bᵀ read through strides (b holds Bᵀ as cols × inner).
        let product = |k: usize| Product {
            lhs: Mat { data: &a[k * rows * inner..(k + 1) * rows * inner], rs: inner, cs: 1 },
            rhs: Mat { data: &b, rs: 1, cs: inner },
            rows,
            inner,
            cols,
        };
        for par in [Parallelism::None, Parallelism::Rayon(0)] {
            let out = gemm_out(4 * rows * cols, rows * cols, 1, par, product);
            assert_eq!(out.len(), 4 * rows * cols);
            for k in 0..4 {
                let want = naive(product(k));
                for (g, w) in out[k * rows * cols..(k + 1) * rows * cols].iter().zip(&want) {
                    assert!((g - w).abs() < 1e-4, "chunk {k}: {g} vs {w}");
                }
            }
        }
        assert!(gemm_out(0, 6, 1, Parallelism::None, product).is_empty());
        // A shorter last chunk: three full chunks and two rows of a fourth.
        let short = |k: usize| Product { rows: if k == 3 { 2 } else { rows }, ..product(k) };
        let out = gemm_out(3 * rows * cols + 2 * cols, rows * cols, 1, Parallelism::None, short);
        let want = naive(short(3));
        for (g, w) in out[3 * rows * cols..].iter().zip(&want) {
            assert!((g - w).abs() < 1e-4);
        }
    }

    #[test]
    fn gemm_into_accumulates_when_asked() {
        let a = values(6, 3);
        let b = values(6, 4);
        let p = Product { lhs: Mat { data: &a, rs: 3, cs: 1 }, rhs: Mat { data: &b, rs: 2, cs: 1 }, rows: 2, inner: 3, cols: 2 };
        let want = naive(p);
        let mut dst = vec![1.0f32; 4];
        gemm_into(&mut dst, p, true);
        for (g, w) in dst.iter().zip(&want) {
            assert!((g - (w + 1.0)).abs() < 1e-4);
        }
        gemm_into(&mut dst, p, false);
        for (g, w) in dst.iter().zip(&want) {
            assert!((g - w).abs() < 1e-4);
        }
    }

    #[test]
    #[should_panic(expected = "does not fill its output chunk")]
    fn gemm_out_refuses_a_product_smaller_than_its_chunk() {
        let a = values(4, 0);
        let _ = gemm_out(10, 5, 1, Parallelism::None, |_| Product {
            lhs: Mat { data: &a, rs: 2, cs: 1 },
            rhs: Mat { data: &a, rs: 2, cs: 1 },
            rows: 2,
            inner: 2,
            cols: 2,
        });
    }

    #[test]
    #[should_panic(expected = "right operand view too short")]
    fn a_short_view_is_refused_before_gemm_runs() {
        let a = values(4, 0);
        let mut dst = vec![0.0; 4];
        gemm_into(
            &mut dst,
            Product { lhs: Mat { data: &a, rs: 2, cs: 1 }, rhs: Mat { data: &a[..3], rs: 2, cs: 1 }, rows: 2, inner: 2, cols: 2 },
            false,
        );
    }
}
