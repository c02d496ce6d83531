//! Dense / transformer layers with PyTorch semantics: the layers of LightGlue (and of D2S's MLP).
//!
//! Tensors are `ndarray` arrays in PyTorch's row-major layout. Token sequences are `N x C` matrices
//! (one row per keypoint); multi-head tensors are `H x N x d` (heads, tokens, head dimension). Every
//! function is generic over [`crate::Real`]; matrix products go through [`crate::Real::gemm`]. No
//! function reduces across threads: every output element is computed by one fixed sequence of
//! operations, so results are bit-identical for any rayon thread count.
//! - [`linear`]: `y = x W^T + b` (`torch.nn.Linear`).
//! - [`activation`]: relu, gelu (erf form), sigmoid, log-sigmoid.
//! - [`softmax`]: softmax and log-softmax over any axis, max-subtracted.
//! - [`norm`]: layer norm with affine parameters.
//! - [`matmul`]: einsum-style batched matrix products.
//! - [`attention`]: scaled dot-product multi-head attention with an optional mask, tiled over
//!   query blocks.
//! - [`attention::bidirectional_attention`]: LightGlue's cross-attention, one similarity per head
//!   softmaxed along both axes.
//! - [`rotary`]: LightGlue's learnable Fourier positional encoding applied as a rotary embedding.
//! - [`simd`]: run-time dispatched float32 softmax kernels (polynomial `exp`, maxima, sums).
//! - [`scratch`]: reusable per-thread buffers for the inference paths (no zeroing, no page faults).

pub mod activation;
pub mod attention;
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

/// A contiguous row-major copy of `a` when it is not already (borrowed otherwise).
pub(crate) fn contiguous<'a, T: crate::Real, D: ndarray::Dimension>(
    a: &'a ndarray::ArrayView<'a, T, D>,
) -> std::borrow::Cow<'a, [T]> {
    match a.as_slice() {
        Some(s) => std::borrow::Cow::Borrowed(s),
        None => std::borrow::Cow::Owned(a.iter().copied().collect()),
    }
}
