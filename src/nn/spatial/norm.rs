//! Normalisation layers with PyTorch's formulas: `BatchNorm2d` in eval mode, `InstanceNorm2d`
//! (training-style statistics of each sample and channel) and `F.normalize` (L2).

use crate::io::weights::WeightReader;
use crate::nn::error::expect_per_channel;
use crate::nn::{NnError, NnResult};
use crate::Real;
use ndarray::{Array1, Array2, Array4, Axis};
use rayon::prelude::*;

/// Eval-mode batch norm (`nn.BatchNorm2d(C, affine).eval()`):
/// `y = (x - mean) / sqrt(var + eps) * w + b`, evaluated as torch does,
/// `a = w / sqrt(var + eps)`, `y = x a + (b - mean a)` (ATen `batch_norm_cpu_collect_linear_and_constant_terms`).
#[derive(Clone, Debug)]
pub struct BatchNorm<T> {
    /// Running mean, `C`.
    running_mean: Array1<T>,
    /// Running (unbiased) variance, `C`.
    running_var: Array1<T>,
    /// Affine scale, `C` (none for `affine=False`).
    weight: Option<Array1<T>>,
    /// Affine shift, `C`.
    bias: Option<Array1<T>>,
    /// Added to the variance; torch's default 1e-5.
    eps: f64,
}

impl<T: Real> BatchNorm<T> {
    /// A layer from its running statistics and optional affine parameters, all of length `C`;
    /// errors when the lengths disagree or a variance is negative or not finite.
    pub fn new(
        running_mean: Array1<T>,
        running_var: Array1<T>,
        weight: Option<Array1<T>>,
        bias: Option<Array1<T>>,
        eps: f64,
    ) -> NnResult<Self> {
        let c = running_mean.len();
        for (name, len) in [
            ("running_var", Some(running_var.len())),
            ("weight", weight.as_ref().map(|w| w.len())),
            ("bias", bias.as_ref().map(|b| b.len())),
        ] {
            if let Some(len) = len.filter(|&l| l != c) {
                return Err(NnError::shape_mismatch(
                    "BatchNorm::new",
                    [c],
                    [len],
                    format!("{name} length must equal running_mean's"),
                ));
            }
        }
        if running_var
            .iter()
            .any(|v| !(v.is_finite() && *v >= T::zero()))
        {
            return Err(NnError::Input(
                "running_var has a negative or non-finite entry".into(),
            ));
        }
        Ok(BatchNorm {
            running_mean,
            running_var,
            weight,
            bias,
            eps,
        })
    }

    /// Running mean, `C`.
    pub fn running_mean(&self) -> &Array1<T> {
        &self.running_mean
    }

    /// Running (unbiased) variance, `C`.
    pub fn running_var(&self) -> &Array1<T> {
        &self.running_var
    }

    /// Affine scale, `C` (none for `affine=False`).
    pub fn weight(&self) -> Option<&Array1<T>> {
        self.weight.as_ref()
    }

    /// Affine shift, `C` (none for `affine=False`).
    pub fn bias(&self) -> Option<&Array1<T>> {
        self.bias.as_ref()
    }

    /// Added to the variance.
    pub fn eps(&self) -> f64 {
        self.eps
    }

    /// Reads `prefix.running_mean`, `prefix.running_var` (and `prefix.weight`, `prefix.bias` when
    /// `affine`); `prefix.num_batches_tracked` is read and ignored when present.
    pub fn from_reader(
        r: &mut WeightReader<'_>,
        prefix: &str,
        channels: usize,
        affine: bool,
    ) -> NnResult<Self> {
        let take1 = |r: &mut WeightReader<'_>, name: &str| -> NnResult<Array1<T>> {
            r.take::<T>(&format!("{prefix}.{name}"), &[channels])?
                .into_dimensionality::<ndarray::Ix1>()
                .map_err(|e| NnError::Input(format!("{prefix}.{name}: {e}")))
        };
        let running_mean = take1(r, "running_mean")?;
        let running_var = take1(r, "running_var")?;
        let (weight, bias) = if affine {
            (Some(take1(r, "weight")?), Some(take1(r, "bias")?))
        } else {
            (None, None)
        };
        let nbt = format!("{prefix}.num_batches_tracked");
        if r.has(&nbt) {
            r.ignore_matching(|k| k == nbt);
        }
        // the lengths are checked by `take1`; a bad variance is named with the prefix
        BatchNorm::new(running_mean, running_var, weight, bias, 1e-5).map_err(|e| match e {
            NnError::Input(m) => NnError::Input(format!("{prefix}.{m}")),
            e => e,
        })
    }

    /// Number of channels.
    pub fn channels(&self) -> usize {
        self.running_mean.len()
    }

    /// Per-channel `(a, b)` with `y = x a + b` (see the type's doc).
    pub fn alpha_beta(&self) -> (Vec<T>, Vec<T>) {
        let eps = T::of(self.eps);
        (0..self.channels())
            .map(|c| {
                let invstd = T::one() / (self.running_var[c] + eps).sqrt();
                let a = match &self.weight {
                    Some(w) => invstd * w[c],
                    None => invstd,
                };
                let shift = self.bias.as_ref().map_or(T::zero(), |b| b[c]);
                (a, shift - self.running_mean[c] * a)
            })
            .unzip()
    }
}

/// Applies an eval-mode batch norm to `N x C x H x W`.
pub fn batch_norm_eval<T: Real>(x: &Array4<T>, bn: &BatchNorm<T>) -> NnResult<Array4<T>> {
    let c = x.dim().1;
    if c != bn.channels() {
        return Err(NnError::shape_mismatch(
            "batch_norm",
            x.shape(),
            [bn.channels()],
            "channels differ",
        ));
    }
    let (a, b) = bn.alpha_beta();
    let mut y = x.as_standard_layout().into_owned();
    for mut img in y.axis_iter_mut(Axis(0)) {
        for (ci, mut plane) in img.axis_iter_mut(Axis(0)).enumerate() {
            plane.mapv_inplace(|v| v * a[ci] + b[ci]);
        }
    }
    Ok(y)
}

/// `nn.InstanceNorm2d(C, eps, affine)` (torch defaults: eps 1e-5, affine off, no running stats):
/// per sample and channel `mu = mean(x)`, `var = mean((x - mu)^2)` (biased),
/// `y = x a + (b - mu a)` with `a = w / sqrt(var + eps)`.
pub fn instance_norm2d<T: Real>(
    x: &Array4<T>,
    eps: f64,
    affine: Option<(&Array1<T>, &Array1<T>)>,
) -> NnResult<Array4<T>> {
    let (_, c, h, w) = x.dim();
    if h * w == 0 {
        return Err(NnError::BadShape {
            op: "instance_norm2d",
            shape: x.shape().to_vec(),
            why: "empty spatial plane".into(),
        });
    }
    if let Some((g, b)) = affine {
        expect_per_channel(
            "instance_norm2d",
            x.shape(),
            c,
            (g.len(), b.len()),
            "affine parameters must have C entries",
        )?;
    }
    let mut y = x.as_standard_layout().into_owned();
    let plane = h * w;
    let cnt = T::of(plane as f64);
    let eps = T::of(eps);
    let flat = y
        .as_slice_mut()
        .ok_or_else(|| NnError::Input("instance_norm2d: layout".into()))?;
    let planes = flat.len() / plane;
    let stats = |p: &[T]| {
        let mean = plane_sum(p, |v| v) / cnt;
        let var = plane_sum(p, |v| (v - mean) * (v - mean)) / cnt;
        (mean, T::one() / (var + eps).sqrt())
    };
    let coef = |ci: usize, mean: T, invstd: T| match affine {
        Some((g, bb)) => (invstd * g[ci], bb[ci] - mean * invstd * g[ci]),
        None => (invstd, -mean * invstd),
    };
    if planes >= 2 * rayon::current_num_threads() {
        flat.par_chunks_mut(plane).enumerate().for_each(|(i, p)| {
            let (mean, invstd) = stats(p);
            let (a, b) = coef(i % c, mean, invstd);
            for v in p.iter_mut() {
                *v = *v * a + b;
            }
        });
    } else {
        // few planes (XFeat's single grey plane): statistics and the affine pass split inside
        for (i, p) in flat.chunks_mut(plane).enumerate() {
            let (mean, invstd) = stats(p);
            let (a, b) = coef(i % c, mean, invstd);
            p.par_chunks_mut(1 << 14).for_each(|ch| {
                for v in ch.iter_mut() {
                    *v = *v * a + b;
                }
            });
        }
    }
    Ok(y)
}

/// `sum_i f(p_i)`. Float64 (the oracle) sums in index order. Float32 planes of at least
/// [`SUM_CHUNK`] values are summed per chunk of that size in parallel, each chunk in 16 strided
/// partial sums combined in order, and the chunk sums added in chunk order: a fixed order, so the
/// result does not depend on the thread count.
fn plane_sum<T: Real>(p: &[T], f: impl Fn(T) -> T + Sync) -> T {
    if T::NAME != "f32" || p.len() < SUM_CHUNK {
        return p.iter().fold(T::zero(), |s, &v| s + f(v));
    }
    let parts: Vec<T> = p
        .par_chunks(SUM_CHUNK)
        .map(|ch| {
            let mut acc = [T::zero(); 16];
            let mut it = ch.chunks_exact(16);
            for blk in &mut it {
                for (a, &v) in acc.iter_mut().zip(blk) {
                    *a += f(v);
                }
            }
            for (a, &v) in acc.iter_mut().zip(it.remainder()) {
                *a += f(v);
            }
            acc.iter().fold(T::zero(), |s, &v| s + v)
        })
        .collect();
    parts.iter().fold(T::zero(), |s, &v| s + v)
}

/// Chunk length of the float32 [`plane_sum`].
const SUM_CHUNK: usize = 1 << 13;

/// `F.normalize(x, p=2, dim=1)`: `x / max(||x||_2, eps)` over the channel axis of `N x C x H x W`
/// (torch's default eps 1e-12).
pub fn l2_normalize_channels<T: Real>(x: &Array4<T>, eps: f64) -> Array4<T> {
    let (_, c, h, w) = x.dim();
    let mut y = x.as_standard_layout().into_owned();
    let plane = h * w;
    let eps = T::of(eps);
    if let Some(flat) = y.as_slice_mut() {
        let mut norms = vec![T::zero(); plane];
        const PIX: usize = 512;
        for img in flat.chunks_mut((c * plane).max(1)) {
            // per pixel: sum of squares in channel order, then max(sqrt, eps)
            norms.par_chunks_mut(PIX).enumerate().for_each(|(k, nv)| {
                nv.fill(T::zero());
                let o = k * PIX;
                for p in img.chunks(plane.max(1)) {
                    for (n, &v) in nv.iter_mut().zip(&p[o..]) {
                        *n += v * v;
                    }
                }
                for n in nv.iter_mut() {
                    *n = n.sqrt().max(eps);
                }
            });
            img.par_chunks_mut(plane.max(1)).for_each(|p| {
                for (v, &nv) in p.iter_mut().zip(&norms) {
                    *v /= nv;
                }
            });
        }
    }
    y
}

/// `F.normalize(x, p=2, dim=-1)` on a `K x D` matrix: each row divided by `max(||row||_2, eps)`.
pub fn l2_normalize_rows<T: Real>(x: &Array2<T>, eps: f64) -> Array2<T> {
    let eps = T::of(eps);
    let mut y = x.to_owned();
    for mut row in y.rows_mut() {
        let n = row
            .iter()
            .fold(T::zero(), |s, &v| s + v * v)
            .sqrt()
            .max(eps);
        row.mapv_inplace(|v| v / n);
    }
    y
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::util::rng::Rng;

    /// The float32 chunked statistics of a large single plane: close to float64 and
    /// bit-identical for 1 and 2 threads; the normalised plane has mean 0 and variance 1.
    #[test]
    fn instance_norm_single_large_plane_f32() {
        let mut rng = Rng::new(4);
        let x = Array4::from_shape_fn((1, 1, 211, 307), |_| 3.0 + 2.0 * rng.normal());
        let want = instance_norm2d(&x, 1e-5, None).unwrap();
        let x32 = x.mapv(|v| v as f32);
        let run =
            |t: usize| crate::util::on_threads(t, || instance_norm2d(&x32, 1e-5, None).unwrap());
        let (one, two) = (run(1), run(2));
        for ((a, b), e) in one.iter().zip(two.iter()).zip(want.iter()) {
            assert_eq!(a.to_bits(), b.to_bits());
            assert!((*a as f64 - e).abs() < 2e-5, "{a} vs {e}");
        }
        let n = want.len() as f64;
        let mean = want.iter().sum::<f64>() / n;
        let var = want.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n;
        assert!(
            mean.abs() < 1e-12 && (var - 1.0).abs() < 1e-4,
            "{mean} {var}"
        );
    }
}
