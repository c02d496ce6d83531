//! Fully connected networks without biases, as tiny-cuda-nn's `FullyFusedMLP` / `CutlassMLP` that
//! nerfacto uses (`include/tiny-cuda-nn/networks/fully_fused_mlp.h`: bias-free layers, ReLU hidden
//! activation, a configurable output activation), with a hand-written backward pass.
//!
//! Layer `i`: `z_i = a_{i-1} W_i^T` (W_i is `out x in`, row-major, as a torch `Linear.weight`),
//! `a_i = act(z_i)`. Backward: `dz = da * act'(z)` (written in terms of `a`), `dW_i = dz^T a_{i-1}`,
//! `da_{i-1} = dz W_i`. Products go through [`Real::gemm`] sequentially: the trainer runs one
//! network call per fixed-size chunk of samples and sums the chunks' weight gradients in chunk
//! order, so results do not depend on the thread count.

// Numeric kernels index several arrays with one loop variable (corners, axes, features, layers);
// index loops state that correspondence more plainly than zipped iterators.
#![allow(clippy::needless_range_loop, clippy::too_many_arguments)]

use crate::util::rng::Rng;
use crate::Real;

/// Activation of a layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Activation {
    None,
    Relu,
    Sigmoid,
}

impl Activation {
    #[inline]
    fn apply<T: Real>(self, z: T) -> T {
        match self {
            Activation::None => z,
            Activation::Relu => z.max(T::zero()),
            Activation::Sigmoid => T::one() / (T::one() + (-z).exp()),
        }
    }
    /// Derivative expressed through the output `a = act(z)`.
    #[inline]
    fn grad_from_output<T: Real>(self, a: T) -> T {
        match self {
            Activation::None => T::one(),
            Activation::Relu => {
                if a > T::zero() {
                    T::one()
                } else {
                    T::zero()
                }
            }
            Activation::Sigmoid => a * (T::one() - a),
        }
    }
}

/// A bias-free MLP.
#[derive(Clone, Debug, PartialEq)]
pub struct Mlp<T: Real> {
    /// Layer widths, input first: `[in, hidden.., out]`.
    pub(in crate::nerf) dims: Vec<usize>,
    /// Per layer `out x in` row-major.
    pub(in crate::nerf) weights: Vec<Vec<T>>,
    pub hidden: Activation,
    pub output: Activation,
}

impl<T: Real> Mlp<T> {
    /// Xavier-uniform initialisation `U(-sqrt(6 / (in + out)), +)` (tcnn's
    /// `initialize_xavier_uniform`).
    pub fn new(dims: &[usize], hidden: Activation, output: Activation, rng: &mut Rng) -> Self {
        let weights = dims
            .windows(2)
            .map(|w| {
                let bound = (6.0 / (w[0] + w[1]) as f64).sqrt();
                (0..w[0] * w[1])
                    .map(|_| T::of(rng.uniform_range(-bound, bound)))
                    .collect()
            })
            .collect();
        Mlp {
            dims: dims.to_vec(),
            weights,
            hidden,
            output,
        }
    }

    /// Layer widths, input first: `[in, hidden.., out]`.
    pub fn dims(&self) -> &[usize] {
        &self.dims
    }

    /// Per layer the `out x in` weights, row-major.
    pub fn weights(&self) -> &[Vec<T>] {
        &self.weights
    }

    /// The weights of each layer for in-place changes (their shapes are fixed).
    pub fn weights_mut(&mut self) -> Vec<&mut [T]> {
        self.weights.iter_mut().map(|w| w.as_mut_slice()).collect()
    }

    /// Input width.
    pub fn in_dim(&self) -> usize {
        self.dims[0]
    }
    /// Output width.
    pub fn out_dim(&self) -> usize {
        self.dims[self.dims.len() - 1]
    }
    /// Number of parameters.
    pub fn num_params(&self) -> usize {
        self.weights.iter().map(|w| w.len()).sum()
    }

    fn act(&self, layer: usize) -> Activation {
        if layer + 1 == self.weights.len() {
            self.output
        } else {
            self.hidden
        }
    }

    /// Forward over `n` rows of `x` (`n x in`). `acts` receives the activations of every layer
    /// (reused between calls); the output is `acts.last()`.
    pub fn forward(&self, x: &[T], n: usize, acts: &mut Vec<Vec<T>>) {
        acts.resize_with(self.weights.len(), Vec::new);
        self.layer_product(0, n, x, &mut acts[0]);
        self.forward_from_first_preactivation(n, acts);
    }

    /// The forward pass after the first product: on entry `acts[0]` holds the first layer's
    /// pre-activation `z_1 = x W_1^T` of `n` rows (computed by the caller, e.g. as a sum of
    /// partial products over column blocks of `W_1`); applies its activation and the remaining
    /// layers, as [`Mlp::forward`] does.
    pub fn forward_from_first_preactivation(&self, n: usize, acts: &mut Vec<Vec<T>>) {
        let nl = self.weights.len();
        acts.resize_with(nl, Vec::new);
        for l in 0..nl {
            if l > 0 {
                let (prev, rest) = acts.split_at_mut(l);
                self.layer_product(l, n, &prev[l - 1], &mut rest[0]);
            }
            let a = self.act(l);
            if a != Activation::None {
                acts[l][..n * self.dims[l + 1]]
                    .iter_mut()
                    .for_each(|v| *v = a.apply(*v));
            }
        }
    }

    /// Layer `l`'s pre-activation `z = a W^T` of the `n` rows of `input` into `out` (resized to
    /// `n x out`).
    fn layer_product(&self, l: usize, n: usize, input: &[T], out: &mut Vec<T>) {
        let dout = self.dims[l + 1];
        out.resize(n * dout, T::zero());
        T::gemm(
            n,
            dout,
            self.dims[l],
            T::one(),
            input,
            false,
            &self.weights[l],
            true,
            false,
            out,
            false,
        );
    }

    /// Backward from `grad_out` (`dL/d out`, `n x out`, in its first `n out` values; consumed as
    /// scratch). Adds the weight gradients into `grad_w` (same layout as `weights`) and writes
    /// `dL/dx` into `grad_in` when given. `grad_out` and `scratch` only grow (see
    /// [`Mlp::backward_to_first_preactivation`]).
    pub fn backward(
        &self,
        x: &[T],
        n: usize,
        acts: &[Vec<T>],
        grad_out: &mut Vec<T>,
        scratch: &mut Vec<T>,
        grad_w: &mut [Vec<T>],
        grad_in: Option<&mut [T]>,
    ) {
        self.backward_to_first_preactivation(n, acts, grad_out, scratch, grad_w);
        let dz = &grad_out[..n * self.dims[1]];
        self.weight_gradient(0, n, dz, x, &mut grad_w[0]);
        if let Some(gi) = grad_in {
            self.input_gradient(0, n, dz, gi);
        }
    }

    /// The backward pass down to the first layer's pre-activation: adds the weight gradients of
    /// layers 2.. into `grad_w` and leaves `dL/dz_1` (`n x dims[1]`) in the first `n dims[1]`
    /// values of `grad_out`, for a caller that forms the first layer's products itself
    /// ([`Mlp::forward_from_first_preactivation`]). On entry `dL/d out` is in the first `n out`
    /// values of `grad_out`. The two buffers swap roles layer by layer and are never shortened,
    /// only lengthened where a layer needs more: kept between calls, they are then neither
    /// shortened nor zero-filled again (every value a layer reads, the layer before wrote).
    pub fn backward_to_first_preactivation(
        &self,
        n: usize,
        acts: &[Vec<T>],
        grad_out: &mut Vec<T>,
        scratch: &mut Vec<T>,
        grad_w: &mut [Vec<T>],
    ) {
        for l in (0..self.weights.len()).rev() {
            let len = n * self.dims[l + 1];
            let a = self.act(l);
            if a != Activation::None {
                for (g, o) in grad_out[..len].iter_mut().zip(&acts[l]) {
                    *g *= a.grad_from_output(*o);
                }
            }
            if l == 0 {
                break;
            }
            self.weight_gradient(l, n, &grad_out[..len], &acts[l - 1], &mut grad_w[l]);
            let need = n * self.dims[l];
            grow(scratch, need);
            self.input_gradient(l, n, &grad_out[..len], &mut scratch[..need]);
            std::mem::swap(grad_out, scratch);
        }
    }

    /// Layer `l`'s `dW += dz^T a` from its pre-activation gradient `dz` (`n x out`) and input `a`
    /// (`n x in`): `(out x n) (n x in)`.
    fn weight_gradient(&self, l: usize, n: usize, dz: &[T], input: &[T], grad_w: &mut [T]) {
        T::gemm(
            self.dims[l + 1],
            self.dims[l],
            n,
            T::one(),
            dz,
            true,
            input,
            false,
            true,
            grad_w,
            false,
        );
    }

    /// Layer `l`'s input gradient `dz W` (`n x in`) into `out`.
    fn input_gradient(&self, l: usize, n: usize, dz: &[T], out: &mut [T]) {
        T::gemm(
            n,
            self.dims[l],
            self.dims[l + 1],
            T::one(),
            dz,
            false,
            &self.weights[l],
            false,
            false,
            out,
            false,
        );
    }
}

/// Lengthens `v` to at least `len` values (zeros), never shortens it: a buffer kept between
/// calls whose sizes vary is then zero-filled only where it grows beyond every earlier size.
pub(crate) fn grow<T: Real>(v: &mut Vec<T>, len: usize) {
    if v.len() < len {
        v.resize(len, T::zero());
    }
}

/// Writes `src` into the first `src.len()` values of `v`, lengthening it only if needed
/// ([`grow`]).
pub(crate) fn fill_prefix<T: Real>(v: &mut Vec<T>, src: &[T]) {
    grow(v, src.len());
    v[..src.len()].copy_from_slice(src);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backward_matches_finite_differences() {
        let mut rng = Rng::new(7);
        for out_act in [Activation::None, Activation::Sigmoid] {
            let mlp = Mlp::<f64>::new(&[5, 8, 6, 3], Activation::Relu, out_act, &mut rng);
            let n = 4;
            let x: Vec<f64> = (0..n * 5).map(|_| rng.normal()).collect();
            let up: Vec<f64> = (0..n * 3).map(|_| rng.normal()).collect();
            let loss = |m: &Mlp<f64>, x: &[f64]| {
                let mut acts = Vec::new();
                m.forward(x, n, &mut acts);
                acts.last()
                    .unwrap()
                    .iter()
                    .zip(&up)
                    .map(|(a, b)| a * b)
                    .sum::<f64>()
            };
            let mut acts = Vec::new();
            mlp.forward(&x, n, &mut acts);
            let mut gw: Vec<Vec<f64>> = mlp.weights.iter().map(|w| vec![0.0; w.len()]).collect();
            let mut gi = vec![0.0; n * 5];
            let (mut g, mut s) = (up.clone(), Vec::new());
            mlp.backward(&x, n, &acts, &mut g, &mut s, &mut gw, Some(&mut gi));
            let h = 1e-6;
            for l in 0..3 {
                for i in 0..mlp.weights[l].len() {
                    let mut a = mlp.clone();
                    a.weights[l][i] += h;
                    let mut b = mlp.clone();
                    b.weights[l][i] -= h;
                    let fd = (loss(&a, &x) - loss(&b, &x)) / (2.0 * h);
                    assert!((fd - gw[l][i]).abs() < 1e-6 * (1.0 + fd.abs()), "w{l}[{i}]");
                }
            }
            crate::util::assert_gradient("x", &x, &gi, h, 1e-6, |a| loss(&mlp, a));
        }
    }
}
