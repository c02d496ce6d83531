//! The floating-point scalar every numeric kernel is generic over (`f32` and `f64`).
//!
//! The `f64` path is the ground truth; the `f32` path is what fast GPU implementations are compared
//! against. Both share one code path: kernels are written once against [`Real`].

use std::fmt::{Debug, Display};

/// A real scalar type: `f32` or `f64`.
///
/// Besides arithmetic it carries the matrix product ([`Real::gemm`]), dispatched to faer's
/// concrete kernels so generic code never needs faer's trait bounds.
pub trait Real:
    num_traits::Float
    + num_traits::FromPrimitive
    + num_traits::NumAssign
    + std::iter::Sum
    + Default
    + Debug
    + Display
    + Send
    + Sync
    + 'static
    + ndarray::LinalgScalar
    + ndarray::ScalarOperand
{
    /// `"f32"` or `"f64"`, for reports and file names.
    const NAME: &'static str;
    /// Converts from `f64` (rounding to nearest for `f32`).
    fn of(x: f64) -> Self;
    /// Widens to `f64` (exact).
    fn to_f64_lossless(self) -> f64;
    /// Row-major matrix product `C = alpha * op(A) * op(B) + beta * C` through faer.
    ///
    /// `a` is `m x k` (or `k x m` when `trans_a`), `b` is `k x n` (or `n x k` when `trans_b`),
    /// `c` is `m x n`; all dense row-major. `beta` must be 0 or 1 (faer's `Replace` / `Add`).
    /// Runs on the rayon pool when `parallel` is set; faer splits the output, not the reduction
    /// dimension, so the result does not depend on the number of threads.
    #[allow(clippy::too_many_arguments)]
    fn gemm(
        m: usize,
        n: usize,
        k: usize,
        alpha: Self,
        a: &[Self],
        trans_a: bool,
        b: &[Self],
        trans_b: bool,
        beta_one: bool,
        c: &mut [Self],
        parallel: bool,
    );
}

/// faer's threshold (`PAR_THRESHOLD_MNK` in `faer::linalg::matmul`) above which a product with
/// `Par::Rayon` runs on several threads.
const FAER_PAR_THRESHOLD_MNK: usize = 4096;

/// Executes `vzeroupper` when the CPU has AVX (a no-op elsewhere).
///
/// faer's x86 matrix kernels (private-gemm-x86, hand-written AVX-512 / AVX2) return without
/// `vzeroupper`. While the upper halves of the vector registers are dirty, every legacy-SSE
/// instruction (all code of this crate built for the x86-64 baseline, and the glibc calls it
/// makes) pays a state-transition penalty: measured here, a loop of `expf` calls ran 50x slower
/// after one GEMM (36 ms -> 1.5-2 s for 4M calls) and at full speed again after `vzeroupper`.
/// [`Real::gemm`] therefore calls this after every product, on every pool thread when the
/// product ran in parallel.
#[inline]
pub fn clear_upper_vector_state() {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx") {
            // SAFETY: `zeroupper_avx` only requires the `avx` target feature, detected just above.
            unsafe { zeroupper_avx() }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
fn zeroupper_avx() {
    std::arch::x86_64::_mm256_zeroupper();
}

macro_rules! impl_real {
    ($t:ty, $name:expr) => {
        impl Real for $t {
            const NAME: &'static str = $name;
            #[inline(always)]
            fn of(x: f64) -> Self {
                x as $t
            }
            #[inline(always)]
            fn to_f64_lossless(self) -> f64 {
                self as f64
            }
            fn gemm(
                m: usize,
                n: usize,
                k: usize,
                alpha: Self,
                a: &[Self],
                trans_a: bool,
                b: &[Self],
                trans_b: bool,
                beta_one: bool,
                c: &mut [Self],
                parallel: bool,
            ) {
                assert_eq!(
                    a.len(),
                    m * k,
                    "gemm: A has {} elements, expected {}x{}",
                    a.len(),
                    m,
                    k
                );
                assert_eq!(
                    b.len(),
                    k * n,
                    "gemm: B has {} elements, expected {}x{}",
                    b.len(),
                    k,
                    n
                );
                assert_eq!(
                    c.len(),
                    m * n,
                    "gemm: C has {} elements, expected {}x{}",
                    c.len(),
                    m,
                    n
                );
                if m == 0 || n == 0 {
                    return;
                }
                let lhs = if trans_a {
                    faer::MatRef::from_row_major_slice(a, k, m).transpose()
                } else {
                    faer::MatRef::from_row_major_slice(a, m, k)
                };
                let rhs = if trans_b {
                    faer::MatRef::from_row_major_slice(b, n, k).transpose()
                } else {
                    faer::MatRef::from_row_major_slice(b, k, n)
                };
                let dst = faer::MatMut::from_row_major_slice_mut(c, m, n);
                let accum = if beta_one {
                    faer::Accum::Add
                } else {
                    faer::Accum::Replace
                };
                let par = if parallel && rayon::current_num_threads() > 1 {
                    faer::Par::rayon(0)
                } else {
                    faer::Par::Seq
                };
                let went_parallel = matches!(par, faer::Par::Rayon(_))
                    && m * n * k >= FAER_PAR_THRESHOLD_MNK * std::mem::size_of::<$t>();
                faer::linalg::matmul::matmul(dst, accum, lhs, rhs, alpha, par);
                // faer's AVX-512 kernels return with dirty upper vector state: clear it on every
                // thread that may have run them, or all later SSE code there runs ~50x slower.
                if went_parallel {
                    rayon::broadcast(|_| clear_upper_vector_state());
                }
                clear_upper_vector_state();
            }
        }
    };
}

impl_real!(f32, "f32");
impl_real!(f64, "f64");

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(m: usize, n: usize, k: usize, a: &[f64], b: &[f64]) -> Vec<f64> {
        let mut c = vec![0.0; m * n];
        for i in 0..m {
            for j in 0..n {
                for p in 0..k {
                    c[i * n + j] += a[i * k + p] * b[p * n + j];
                }
            }
        }
        c
    }

    #[test]
    fn gemm_replace_never_reads_the_destination() {
        // scratch buffers are reused with stale contents (nn::dense::scratch): a product that
        // replaces C must not read it, or a stale NaN would leak in as NaN * 0
        for &(m, n, k) in &[
            (1, 1, 1),
            (3, 2, 0),
            (7, 5, 9),
            (64, 2048, 64),
            (64, 64, 2048),
            (130, 97, 33),
        ] {
            let a: Vec<f64> = (0..m * k).map(|i| ((i * 37 % 11) as f64) - 5.0).collect();
            let b: Vec<f64> = (0..k * n).map(|i| ((i * 13 % 7) as f64) * 0.5).collect();
            let want = naive(m, n, k, &a, &b);
            for par in [false, true] {
                let mut c = vec![f64::NAN; m * n];
                f64::gemm(m, n, k, 1.0, &a, false, &b, false, false, &mut c, par);
                assert_eq!(c, want, "f64 {m}x{n}x{k}");
                let a32: Vec<f32> = a.iter().map(|&x| x as f32).collect();
                let b32: Vec<f32> = b.iter().map(|&x| x as f32).collect();
                let mut c32 = vec![f32::NAN; m * n];
                f32::gemm(m, n, k, 1.0, &a32, false, &b32, false, false, &mut c32, par);
                assert!(c32.iter().all(|x| x.is_finite()), "f32 {m}x{n}x{k}");
                for (x, w) in c32.iter().zip(&want) {
                    assert!((*x as f64 - w).abs() <= 1e-4 * (1.0 + w.abs()));
                }
            }
        }
    }

    #[test]
    fn gemm_matches_naive_with_transposes() {
        let (m, n, k) = (7, 5, 9);
        let a: Vec<f64> = (0..m * k).map(|i| ((i * 37 % 11) as f64) - 5.0).collect();
        let b: Vec<f64> = (0..k * n).map(|i| ((i * 13 % 7) as f64) * 0.5).collect();
        let want = naive(m, n, k, &a, &b);
        let mut c = vec![0.0; m * n];
        f64::gemm(m, n, k, 1.0, &a, false, &b, false, false, &mut c, true);
        assert_eq!(c, want);
        // transpose both inputs explicitly and ask gemm to undo it
        let mut at = vec![0.0; m * k];
        for i in 0..m {
            for p in 0..k {
                at[p * m + i] = a[i * k + p];
            }
        }
        let mut bt = vec![0.0; k * n];
        for p in 0..k {
            for j in 0..n {
                bt[j * k + p] = b[p * n + j];
            }
        }
        let mut c2 = vec![1.0; m * n];
        f64::gemm(m, n, k, 2.0, &at, true, &bt, true, true, &mut c2, false);
        for i in 0..m * n {
            assert_eq!(c2[i], 1.0 + 2.0 * want[i]);
        }
    }
}
