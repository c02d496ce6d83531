//! Layer normalisation (`torch.nn.LayerNorm` over the last dimension, affine).

use crate::io::weights::{WeightReader, WeightsError};
use crate::nn::error::expect_per_channel;
use crate::nn::{NnError, NnResult};
use crate::Real;
use ndarray::{Array1, Array2, ArrayView1, ArrayView2};
use rayon::prelude::*;

/// `y = (x - mean) / sqrt(var + eps) * gamma + beta` over each row of `x` (`N x C`), with the
/// biased variance `var = mean((x - mean)^2)` (torch's `layer_norm`; two-pass mean and variance).
pub fn layer_norm<T: Real>(
    x: ArrayView2<T>,
    gamma: ArrayView1<T>,
    beta: ArrayView1<T>,
    eps: T,
) -> NnResult<Array2<T>> {
    let c = x.ncols();
    expect_per_channel(
        "layer_norm",
        x.shape(),
        c,
        (gamma.len(), beta.len()),
        "gamma and beta must have one entry per column",
    )?;
    if c == 0 {
        return Err(NnError::BadShape {
            op: "layer_norm",
            shape: x.shape().to_vec(),
            why: "no columns to normalise".into(),
        });
    }
    let mut y = x.as_standard_layout().into_owned();
    let g = gamma.to_vec();
    let b = beta.to_vec();
    y.as_slice_mut()
        .expect("standard layout")
        .par_chunks_mut(c * 16)
        .for_each(|rows| {
            for row in rows.chunks_exact_mut(c) {
                layer_norm_row(row, &g, &b, eps);
            }
        });
    Ok(y)
}

/// Sum of `x` with 16 partial sums (element `i` into sum `i mod 16`) combined pairwise in a fixed
/// order: vectorisable, and the same order for every row and thread count.
#[inline(always)]
fn lane_sum<T: Real>(x: &[T], f: impl Fn(T) -> T) -> T {
    let mut acc = [T::zero(); 16];
    let mut chunks = x.chunks_exact(16);
    for ch in &mut chunks {
        for l in 0..16 {
            acc[l] += f(ch[l]);
        }
    }
    for (l, &v) in chunks.remainder().iter().enumerate() {
        acc[l] += f(v);
    }
    let mut w = 8;
    while w > 0 {
        for l in 0..w {
            acc[l] += acc[l + w];
        }
        w /= 2;
    }
    acc[0]
}

/// Layer norm of one row in place: `mean = sum x / C`, `var = sum (x - mean)^2 / C` (both with
/// `lane_sum`), `x <- (x - mean) / sqrt(var + eps) * gamma + beta`.
#[inline]
pub fn layer_norm_row<T: Real>(row: &mut [T], gamma: &[T], beta: &[T], eps: T) {
    let inv_c = T::one() / T::of(row.len() as f64);
    let mean = lane_sum(row, |v| v) * inv_c;
    let var = lane_sum(row, |v| (v - mean) * (v - mean)) * inv_c;
    let rstd = T::one() / (var + eps).sqrt();
    for ((v, &g), &b) in row.iter_mut().zip(gamma).zip(beta) {
        *v = (*v - mean) * rstd * g + b;
    }
}

/// A `torch.nn.LayerNorm(C, elementwise_affine=True)` module (eps 1e-5).
#[derive(Clone, Debug, PartialEq)]
pub struct LayerNorm<T> {
    /// Scale, one per channel.
    weight: Array1<T>,
    /// Shift, one per channel.
    bias: Array1<T>,
    /// Added to the variance (torch's default 1e-5).
    eps: T,
}

impl<T: Real> LayerNorm<T> {
    /// Scale, one per channel.
    pub fn weight(&self) -> &Array1<T> {
        &self.weight
    }

    /// Shift, one per channel (as many as [`LayerNorm::weight`]).
    pub fn bias(&self) -> &Array1<T> {
        &self.bias
    }

    /// Added to the variance.
    pub fn eps(&self) -> T {
        self.eps
    }

    /// Takes `{prefix}.weight` and `{prefix}.bias` (both `C`) from `r`.
    pub fn load(r: &mut WeightReader, prefix: &str, c: usize) -> Result<Self, WeightsError> {
        let w = r.take::<T>(&format!("{prefix}.weight"), &[c])?;
        let b = r.take::<T>(&format!("{prefix}.bias"), &[c])?;
        Ok(LayerNorm {
            weight: w.into_dimensionality().expect("shape checked"),
            bias: b.into_dimensionality().expect("shape checked"),
            eps: T::of(1e-5),
        })
    }

    /// Normalises each row of `x`.
    pub fn forward(&self, x: ArrayView2<T>) -> NnResult<Array2<T>> {
        layer_norm(x, self.weight.view(), self.bias.view(), self.eps)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;

    #[test]
    fn hand_computed() {
        // row [1, 2, 3]: mean 2, var 2/3
        let x = array![[1.0f64, 2.0, 3.0], [5.0, 5.0, 5.0]];
        let g = array![1.0, 2.0, 1.0];
        let b = array![0.0, 0.0, 0.5];
        let y = layer_norm(x.view(), g.view(), b.view(), 1e-5).unwrap();
        let s = (2.0f64 / 3.0 + 1e-5).sqrt();
        assert!((y[[0, 0]] + 1.0 / s).abs() < 1e-15);
        assert!((y[[0, 1]] - 0.0).abs() < 1e-15);
        assert!((y[[0, 2]] - (1.0 / s + 0.5)).abs() < 1e-15);
        // a constant row maps to beta
        assert_eq!(y.row(1).to_vec(), vec![0.0, 0.0, 0.5]);
        // a wide row (several 16-lane chunks and a remainder) against the two-pass definition
        let w: Vec<f64> = (0..37).map(|i| ((i * 7 % 13) as f64 - 6.0) * 0.3).collect();
        let x = Array2::from_shape_vec((1, 37), w.clone()).unwrap();
        let g = Array1::from_elem(37, 1.5);
        let b = Array1::from_elem(37, -0.25);
        let y = layer_norm(x.view(), g.view(), b.view(), 1e-5).unwrap();
        let mean = w.iter().sum::<f64>() / 37.0;
        let var = w.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / 37.0;
        for (got, v) in y.iter().zip(&w) {
            let want = (v - mean) / (var + 1e-5).sqrt() * 1.5 - 0.25;
            assert!((got - want).abs() < 1e-14, "{got} vs {want}");
        }
        let bad = array![1.0, 2.0];
        assert!(layer_norm(x.view(), bad.view(), b.view(), 1e-5).is_err());
    }
}
