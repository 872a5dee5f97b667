//! The fixed reference workload every figure is divided by: a 192 × 192 f32 matrix product (plain
//! Rust, i-k-j loops the compiler vectorises; compute-bound, in L2) and a 32 MiB memory copy
//! (bandwidth-bound, past the caches). Its score is the geometric mean of the two rates (GFLOP/s and
//! GB/s), so a machine twice as fast at both scores twice as high. Measured on one thread, and on every
//! thread of rayon's pool at once (the sum of the threads' scores: what the "all cores" figures can
//! get on a machine shared with other jobs).

use std::hint::black_box;
use std::time::Instant;

/// Side of the square matrices.
const N: usize = 192;
/// Bytes copied per memory pass.
const COPY_BYTES: usize = 32 << 20;

/// What [`score_single`] and [`score_all`] time, for the stored run.
pub const DESCRIPTION: &str = "sqrt(GFLOP/s of a 192x192 f32 GEMM x GB/s of a 32 MiB copy), plain Rust";

fn gemm(a: &[f32], b: &[f32], c: &mut [f32]) {
    c.fill(0.0);
    for i in 0..N {
        let row = &mut c[i * N..(i + 1) * N];
        for k in 0..N {
            let aik = a[i * N + k];
            let brow = &b[k * N..(k + 1) * N];
            for (cj, bj) in row.iter_mut().zip(brow) {
                *cj += aik * bj;
            }
        }
    }
}

/// One thread's score over about `seconds` (half GEMM, half copy).
pub fn score_single(seconds: f64) -> f64 {
    let a: Vec<f32> = (0..N * N).map(|i| ((i % 17) as f32) * 0.01).collect();
    let b: Vec<f32> = (0..N * N).map(|i| ((i % 13) as f32) * 0.02).collect();
    let mut c = vec![0f32; N * N];
    let half = (seconds / 2.0).max(1e-3);
    gemm(&a, &b, &mut c);
    let t = Instant::now();
    let mut products = 0u64;
    while t.elapsed().as_secs_f64() < half {
        gemm(black_box(&a), black_box(&b), &mut c);
        black_box(&c);
        products += 1;
    }
    let gflops = products as f64 * 2.0 * (N * N * N) as f64 / t.elapsed().as_secs_f64() / 1e9;

    let src = vec![1u8; COPY_BYTES];
    let mut dst = vec![0u8; COPY_BYTES];
    dst.copy_from_slice(&src);
    let t = Instant::now();
    let mut copies = 0u64;
    while t.elapsed().as_secs_f64() < half {
        dst.copy_from_slice(black_box(&src));
        black_box(&dst);
        copies += 1;
    }
    let gbps = copies as f64 * COPY_BYTES as f64 / t.elapsed().as_secs_f64() / 1e9;
    (gflops * gbps).sqrt()
}

/// Every thread of rayon's pool running [`score_single`] at once; the sum of their scores.
pub fn score_all(seconds: f64) -> f64 {
    rayon::broadcast(|_| score_single(seconds)).into_iter().sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gemm_is_a_matrix_product() {
        let a: Vec<f32> = (0..N * N).map(|i| (i % 7) as f32).collect();
        let mut id = vec![0f32; N * N];
        for i in 0..N {
            id[i * N + i] = 1.0;
        }
        let mut c = vec![0f32; N * N];
        gemm(&a, &id, &mut c);
        assert_eq!(a, c);
    }

    #[test]
    fn scores_are_positive() {
        assert!(score_single(0.01) > 0.0);
        assert!(score_all(0.01) > 0.0);
    }
}
