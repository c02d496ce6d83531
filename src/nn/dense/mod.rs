//! Dense / transformer layers with PyTorch semantics: the layers of LightGlue (and of D2S's MLP).
//!
//! Tensors are `ndarray` arrays in PyTorch's row-major layout. Token sequences are `N x C` matrices
//! (one row per keypoint); multi-head tensors are `H x N x d` (heads, tokens, head dimension). Every
//! function is generic over [`crate::Real`]; matrix products go through [`crate::Real::gemm`]. No
//! function reduces across threads: every output element is computed by one fixed sequence of
//! operations, so results are bit-identical for any rayon thread count.
//! - [`linear`](mod@linear): `y = x W^T + b` (`torch.nn.Linear`).
//! - [`activation`]: relu, gelu (erf form), sigmoid, log-sigmoid.
//! - [`softmax`](mod@softmax): softmax and log-softmax over any axis, max-subtracted.
//! - [`norm`]: layer norm with affine parameters.
//! - [`matmul`]: einsum-style batched matrix products.
//! - [`attention`]: scaled dot-product multi-head attention with an optional mask, tiled over
//!   query blocks.
//! - [`attention::bidirectional_attention`]: LightGlue's cross-attention, one similarity per head
//!   softmaxed along both axes.
//! - [`fused`]: the float32 attention of [`attention`] under `DESCSYNTH_ISA=avx2`, fused
//!   (scores, online softmax and the value product per L1 tile, AVX2 + FMA micro-kernel).
//! - [`rotary`]: LightGlue's learnable Fourier positional encoding applied as a rotary embedding.
//! - [`simd`]: run-time dispatched float32 softmax kernels (polynomial `exp`, maxima, sums).
//! - [`scratch`]: reusable per-thread buffers for the inference paths (no zeroing, no page faults).

pub mod activation;
pub mod attention;
pub mod fused;
pub mod linear;
pub mod matmul;
pub mod norm;
pub mod rotary;
pub mod scratch;
pub mod simd;
pub mod softmax;

pub use activation::{gelu, log_sigmoid, relu, sigmoid};
pub use attention::{bidirectional_attention, scaled_dot_product_attention};
pub use linear::{linear, linear_with, Linear};
pub use matmul::batched_matmul;
pub use norm::{layer_norm, LayerNorm};
pub use rotary::{apply_rotary, fourier_encoding, RotaryEncoding};
pub use softmax::{log_softmax, softmax};

/// Rows of `A` and `C` per task of [`gemm_row_tasks`].
pub const GEMM_ROW_TASK: usize = 512;

/// `C = alpha A op(B)` (`+ C` when `beta_one`) for row-major `A` (`m x k`, not transposed), as
/// fixed tasks of [`GEMM_ROW_TASK`] rows of `A` and `C` on the rayon pool, each a sequential
/// product. The split depends only on `m`, never on the thread count, and each row of `C` is
/// computed by one task, so results are bit-identical for any number of threads. Small products
/// (`m <= GEMM_ROW_TASK`) run on the calling thread.
///
/// Why: LightGlue runs the two images' layers side by side (`rayon::join`); when each image's
/// product is one sequential call, a core the host pauses leaves the other idle at the join.
/// Row tasks let the idle core take over the remaining rows.
#[allow(clippy::too_many_arguments)]
pub fn gemm_row_tasks<T: crate::Real>(
    m: usize,
    n: usize,
    k: usize,
    alpha: T,
    a: &[T],
    b: &[T],
    trans_b: bool,
    beta_one: bool,
    c: &mut [T],
) {
    use rayon::prelude::*;
    if m <= GEMM_ROW_TASK || n == 0 || k == 0 {
        T::gemm(m, n, k, alpha, a, false, b, trans_b, beta_one, c, false);
        return;
    }
    assert_eq!(
        a.len(),
        m * k,
        "gemm_row_tasks: A has {} elements, expected {m}x{k}",
        a.len()
    );
    assert_eq!(
        c.len(),
        m * n,
        "gemm_row_tasks: C has {} elements, expected {m}x{n}",
        c.len()
    );
    c.par_chunks_mut(GEMM_ROW_TASK * n)
        .zip(a.par_chunks(GEMM_ROW_TASK * k))
        .for_each(|(cc, ac)| {
            let rows = cc.len() / n;
            T::gemm(
                rows, n, k, alpha, ac, false, b, trans_b, beta_one, cc, false,
            );
        });
}

/// A contiguous row-major copy of `a` when it is not already (borrowed otherwise).
pub(crate) fn contiguous<'a, T: crate::Real, D: ndarray::Dimension>(
    a: &'a ndarray::ArrayView<'a, T, D>,
) -> std::borrow::Cow<'a, [T]> {
    match a.as_slice() {
        Some(s) => std::borrow::Cow::Borrowed(s),
        None => std::borrow::Cow::Owned(a.iter().copied().collect()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::util::rng::Rng;
    use crate::Real;

    #[test]
    fn gemm_row_tasks_equals_one_product_for_any_thread_count() {
        let mut rng = Rng::new(5);
        let (m, n, k) = (2 * GEMM_ROW_TASK + 77, 37, 19);
        let a: Vec<f32> = (0..m * k).map(|_| rng.normal() as f32).collect();
        let b: Vec<f32> = (0..n * k).map(|_| rng.normal() as f32).collect();
        let c0: Vec<f32> = (0..m * n).map(|_| rng.normal() as f32).collect();
        for beta_one in [false, true] {
            let mut want = c0.clone();
            f32::gemm(
                m, n, k, 0.5, &a, false, &b, true, beta_one, &mut want, false,
            );
            for threads in [1, 2] {
                let mut got = c0.clone();
                crate::util::on_threads(threads, || {
                    gemm_row_tasks(m, n, k, 0.5, &a, &b, true, beta_one, &mut got)
                });
                // same rows, same inner products: equal to within the kernel's own rounding
                for (x, y) in got.iter().zip(&want) {
                    assert!((x - y).abs() <= 1e-5 * y.abs().max(1.0), "{x} vs {y}");
                }
                if threads == 2 {
                    let mut one = c0.clone();
                    crate::util::on_threads(1, || {
                        gemm_row_tasks(m, n, k, 0.5, &a, &b, true, beta_one, &mut one)
                    });
                    assert!(got
                        .iter()
                        .zip(&one)
                        .all(|(x, y)| x.to_bits() == y.to_bits()));
                }
            }
        }
        // a small product takes the single-call path
        let mut small = vec![0.0f64; 6];
        gemm_row_tasks(
            2,
            3,
            1,
            1.0,
            &[1.0, 2.0],
            &[1.0, 2.0, 3.0],
            false,
            false,
            &mut small,
        );
        assert_eq!(small, vec![1.0, 2.0, 3.0, 2.0, 4.0, 6.0]);
    }
}
