//! Real spherical-harmonics direction encoding, degree 4 (16 components), with its backward pass.
//!
//! Component order and constants of nerfstudio `utils/math.py::components_from_spherical_harmonics`
//! (used by `field_components/encodings.py::SHEncoding`), which is also tiny-cuda-nn's order
//! (`include/tiny-cuda-nn/common_device.h`, `sh_enc`). The two differ only in sign: tcnn carries the
//! Condon-Shortley phase, so its components 1, 3, 5, 7, 9, 11, 13 and 15 are the negatives of
//! nerfstudio's ([`ShConvention`]). With `(x, y, z)` the unit direction:
//!
//! ```text
//! 0: 0.28209479177387814              8: 0.5462742152960396 (x² - y²)
//! 1: 0.4886025119029199 y             9: 0.5900435899266435 y (3x² - y²)
//! 2: 0.4886025119029199 z            10: 2.890611442640554 x y z
//! 3: 0.4886025119029199 x            11: 0.4570457994644658 y (5z² - 1)
//! 4: 1.0925484305920792 x y          12: 0.3731763325901154 z (5z² - 3)
//! 5: 1.0925484305920792 y z          13: 0.4570457994644658 x (5z² - 1)
//! 6: 0.9461746957575601 z² - 0.3153915652525200   14: 1.445305721320277 z (x² - y²)
//! 7: 1.0925484305920792 x z          15: 0.5900435899266435 x (x² - 3y²)
//! ```

// Numeric kernels index several arrays with one loop variable (corners, axes, features, layers);
// index loops state that correspondence more plainly than zipped iterators.
#![allow(clippy::needless_range_loop, clippy::too_many_arguments)]

use crate::Real;

/// Number of components of the degree-4 encoding.
pub const SH_DIM: usize = 16;

/// Sign convention of the odd components.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum ShConvention {
    /// nerfstudio's torch `SHEncoding` (the reference of `sh_encoding_f64.npz`).
    Nerfstudio,
    /// tiny-cuda-nn's `SphericalHarmonics` encoding (odd components negated).
    Tcnn,
}

impl std::str::FromStr for ShConvention {
    type Err = crate::nerf::NerfError;
    /// `nerfstudio` or `tcnn`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "nerfstudio" => Ok(ShConvention::Nerfstudio),
            "tcnn" => Ok(ShConvention::Tcnn),
            _ => Err(crate::nerf::NerfError::Config(format!(
                "unknown SH convention '{s}' (expected tcnn or nerfstudio)"
            ))),
        }
    }
}

#[inline]
fn sign<T: Real>(conv: ShConvention, k: usize) -> T {
    if conv == ShConvention::Tcnn && k % 2 == 1 {
        -T::one()
    } else {
        T::one()
    }
}

/// Encodes one unit direction into 16 components.
#[inline]
pub fn encode<T: Real>(conv: ShConvention, d: &[T; 3], out: &mut [T]) {
    let c = |v: f64| T::of(v);
    let (x, y, z) = (d[0], d[1], d[2]);
    let (xx, yy, zz) = (x * x, y * y, z * z);
    let v = [
        c(0.28209479177387814),
        c(0.4886025119029199) * y,
        c(0.4886025119029199) * z,
        c(0.4886025119029199) * x,
        c(1.0925484305920792) * x * y,
        c(1.0925484305920792) * y * z,
        c(0.9461746957575601) * zz - c(0.31539156525252),
        c(1.0925484305920792) * x * z,
        c(0.5462742152960396) * (xx - yy),
        c(0.5900435899266435) * y * (c(3.0) * xx - yy),
        c(2.890611442640554) * x * y * z,
        c(0.4570457994644658) * y * (c(5.0) * zz - T::one()),
        c(0.3731763325901154) * z * (c(5.0) * zz - c(3.0)),
        c(0.4570457994644658) * x * (c(5.0) * zz - T::one()),
        c(1.445305721320277) * z * (xx - yy),
        c(0.5900435899266435) * x * (xx - c(3.0) * yy),
    ];
    for k in 0..SH_DIM {
        out[k] = sign::<T>(conv, k) * v[k];
    }
}

/// Backward: `grad_dir[d] = sum_k g[k] d sh_k / d dir_d` (the direction taken as given, not
/// re-normalised, as upstream).
#[inline]
pub fn backward<T: Real>(conv: ShConvention, d: &[T; 3], g: &[T], grad_dir: &mut [T; 3]) {
    let c = |v: f64| T::of(v);
    let (x, y, z) = (d[0], d[1], d[2]);
    let (xx, yy, zz) = (x * x, y * y, z * z);
    let zero = T::zero();
    let two = c(2.0);
    // rows: component k, columns: d/dx, d/dy, d/dz
    let a1 = c(0.4886025119029199);
    let a4 = c(1.0925484305920792);
    let a6 = c(0.9461746957575601);
    let a8 = c(0.5462742152960396);
    let a9 = c(0.5900435899266435);
    let a10 = c(2.890611442640554);
    let a11 = c(0.4570457994644658);
    let a12 = c(0.3731763325901154);
    let a14 = c(1.445305721320277);
    let j: [[T; 3]; SH_DIM] = [
        [zero, zero, zero],
        [zero, a1, zero],
        [zero, zero, a1],
        [a1, zero, zero],
        [a4 * y, a4 * x, zero],
        [zero, a4 * z, a4 * y],
        [zero, zero, a6 * two * z],
        [a4 * z, zero, a4 * x],
        [a8 * two * x, -a8 * two * y, zero],
        [a9 * c(6.0) * x * y, a9 * (c(3.0) * xx - c(3.0) * yy), zero],
        [a10 * y * z, a10 * x * z, a10 * x * y],
        [zero, a11 * (c(5.0) * zz - T::one()), a11 * c(10.0) * y * z],
        [zero, zero, a12 * (c(15.0) * zz - c(3.0))],
        [a11 * (c(5.0) * zz - T::one()), zero, a11 * c(10.0) * x * z],
        [a14 * two * x * z, -a14 * two * y * z, a14 * (xx - yy)],
        [a9 * (c(3.0) * xx - c(3.0) * yy), -a9 * c(6.0) * x * y, zero],
    ];
    let mut acc = [zero; 3];
    for k in 0..SH_DIM {
        let gk = g[k] * sign::<T>(conv, k);
        for dd in 0..3 {
            acc[dd] += gk * j[k][dd];
        }
    }
    *grad_dir = acc;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::util::rng::Rng;

    #[test]
    fn backward_matches_finite_differences() {
        let mut rng = Rng::new(1);
        for conv in [ShConvention::Nerfstudio, ShConvention::Tcnn] {
            for _ in 0..20 {
                let d = [rng.normal(), rng.normal(), rng.normal()];
                let g: Vec<f64> = (0..SH_DIM).map(|_| rng.normal()).collect();
                let f = |d: &[f64]| {
                    let mut o = [0.0; SH_DIM];
                    encode(conv, &[d[0], d[1], d[2]], &mut o);
                    o.iter().zip(&g).map(|(a, b)| a * b).sum::<f64>()
                };
                let mut gd = [0.0; 3];
                backward(conv, &d, &g, &mut gd);
                crate::util::assert_gradient("direction", &d, &gd, 1e-6, 1e-6, f);
            }
        }
    }

    #[test]
    fn orthonormal_on_the_sphere() {
        // Monte-Carlo check of the orthonormality of the basis over the unit sphere.
        let mut rng = Rng::new(2);
        let n = 200_000;
        let mut gram = [[0.0f64; SH_DIM]; SH_DIM];
        for _ in 0..n {
            let v = [rng.normal(), rng.normal(), rng.normal()];
            let r = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            let d = [v[0] / r, v[1] / r, v[2] / r];
            let mut o = [0.0; SH_DIM];
            encode(ShConvention::Nerfstudio, &d, &mut o);
            for i in 0..SH_DIM {
                for j in 0..SH_DIM {
                    gram[i][j] += o[i] * o[j];
                }
            }
        }
        let area = 4.0 * std::f64::consts::PI;
        for i in 0..SH_DIM {
            for j in 0..SH_DIM {
                let v = gram[i][j] / n as f64 * area;
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((v - want).abs() < 0.03, "gram[{i}][{j}] = {v}");
            }
        }
    }
}
