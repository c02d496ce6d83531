//! The reverse sweep: vector-Jacobian products of every op.

use super::tape::{contiguous, shape_err, Op, Tape, Var};
use crate::nn::dense::matmul::gemm_batched;
use crate::nn::{NnError, NnResult};
use crate::Real;
use ndarray::{ArrayD, Axis, IxDyn, Zip};
use rayon::prelude::*;

/// Gradients of a scalar with respect to the leaves of a tape (inputs and parameters).
pub struct Gradients<T: Real> {
    leaves: Vec<Option<ArrayD<T>>>,
    params: Vec<(usize, ArrayD<T>)>,
}

impl<T: Real> Gradients<T> {
    /// The gradient of leaf `v` (`None` when it does not influence the output or is a constant).
    pub fn of(&self, v: Var) -> Option<&ArrayD<T>> {
        self.leaves.get(v.0).and_then(|g| g.as_ref())
    }

    /// The gradient of every parameter fed to the tape, summed over repeated uses, indexed by
    /// parameter id (`num_params` entries; `None` for parameters that were not used).
    pub fn params(&self, num_params: usize) -> Vec<Option<ArrayD<T>>> {
        let mut out: Vec<Option<ArrayD<T>>> = vec![None; num_params];
        for (id, g) in &self.params {
            if *id < num_params {
                match &mut out[*id] {
                    Some(acc) => *acc += g,
                    slot => *slot = Some(g.clone()),
                }
            }
        }
        out
    }
}

/// The upstream gradient `g` combined element by element (in parallel) with the same-shaped `x`
/// by `f(dg, x_i)`: the backward pass of an element-wise operation.
fn grad_zip<T: Real>(
    g: &ArrayD<T>,
    x: &ArrayD<T>,
    f: impl Fn(&mut T, T) + Sync + Send,
) -> ArrayD<T> {
    let mut d = g.clone();
    Zip::from(&mut d).and(x).par_for_each(|d, &v| f(d, v));
    d
}

fn accumulate<T: Real>(grads: &mut [Option<ArrayD<T>>], v: Var, g: ArrayD<T>) {
    match &mut grads[v.0] {
        Some(acc) => {
            Zip::from(acc).and(&g).par_for_each(|a, &b| *a += b);
        }
        slot => *slot = Some(g),
    }
}

impl<T: Real> Tape<T> {
    /// Reverse-mode sweep from the scalar `output` (seed gradient 1).
    ///
    /// Each node's incoming gradient is complete when it is reached (nodes are recorded in
    /// topological order), then its vector-Jacobian product is added to its inputs; gradients of
    /// intermediate nodes are dropped as soon as they are consumed.
    pub fn backward(&self, output: Var) -> NnResult<Gradients<T>> {
        let out_len = self.value(output).len();
        if out_len != 1 {
            return Err(NnError::BadShape {
                op: "backward",
                shape: self.shape(output).to_vec(),
                why: "backward needs a scalar output".into(),
            });
        }
        let n = self.nodes.len();
        let mut grads: Vec<Option<ArrayD<T>>> = vec![None; n];
        let mut params = Vec::new();
        grads[output.0] = Some(ArrayD::from_elem(self.value(output).raw_dim(), T::one()));
        for i in (0..=output.0).rev() {
            let node = &self.nodes[i];
            if !node.needs_grad {
                grads[i] = None;
                continue;
            }
            match &node.op {
                Op::Leaf => continue,
                Op::Param(id) => {
                    if let Some(g) = grads[i].take() {
                        params.push((*id, g));
                    }
                    continue;
                }
                _ => {}
            }
            let Some(g) = grads[i].take() else { continue };
            self.backward_node(i, &g, &mut grads)?;
        }
        Ok(Gradients {
            leaves: grads,
            params,
        })
    }

    fn val(&self, v: Var) -> &ArrayD<T> {
        &self.nodes[v.0].value
    }

    fn wants(&self, v: Var) -> bool {
        self.nodes[v.0].needs_grad
    }

    fn backward_node(
        &self,
        i: usize,
        g: &ArrayD<T>,
        grads: &mut [Option<ArrayD<T>>],
    ) -> NnResult<()> {
        let node = &self.nodes[i];
        let y: &ArrayD<T> = &node.value;
        match &node.op {
            Op::Leaf | Op::Param(_) => {}
            Op::Linear { w, b, x } => {
                let ws = self.val(*w).shape().to_vec();
                let (cout, cin) = (ws[0], ws[1]);
                let nn = self.val(*x).shape()[1];
                let gs = contiguous(g);
                if self.wants(*w) {
                    // dW = dY X^T
                    let xv = contiguous(self.val(*x));
                    let dw = gemm_batched(1, cout, cin, nn, T::one(), &gs, false, &xv, true);
                    let dw = ArrayD::from_shape_vec(IxDyn(&ws), dw).map_err(shape_err("linear"))?;
                    accumulate(grads, *w, dw);
                }
                if let Some(b) = b {
                    if self.wants(*b) {
                        let db: Vec<T> = gs
                            .par_chunks(nn.max(1))
                            .map(|row| row.iter().fold(T::zero(), |a, &v| a + v))
                            .collect();
                        let db = ArrayD::from_shape_vec(IxDyn(&[cout]), db)
                            .map_err(shape_err("linear"))?;
                        accumulate(grads, *b, db);
                    }
                }
                if self.wants(*x) {
                    // dX = W^T dY
                    let wv = contiguous(self.val(*w));
                    let dx = gemm_batched(1, cin, nn, cout, T::one(), &wv, true, &gs, false);
                    let dx = ArrayD::from_shape_vec(IxDyn(&[cin, nn]), dx)
                        .map_err(shape_err("linear"))?;
                    accumulate(grads, *x, dx);
                }
            }
            Op::Matmul {
                a,
                b,
                ta,
                tb,
                alpha,
            } => {
                let (ta, tb, alpha) = (*ta, *tb, T::of(*alpha));
                let sa = self.val(*a).shape().to_vec();
                let sb = self.val(*b).shape().to_vec();
                let r = sa.len();
                let batch = if r == 3 { sa[0] } else { 1 };
                let (m, k) = if ta {
                    (sa[r - 1], sa[r - 2])
                } else {
                    (sa[r - 2], sa[r - 1])
                };
                let nn = if tb { sb[r - 2] } else { sb[r - 1] };
                let gs = contiguous(g);
                let av = contiguous(self.val(*a));
                let bv = contiguous(self.val(*b));
                if self.wants(*a) {
                    let da = if ta {
                        // A^T is m x k, A is k x m: dA = alpha op(B) dC^T
                        gemm_batched(batch, k, m, nn, alpha, &bv, tb, &gs, true)
                    } else {
                        // dA = alpha dC op(B)^T
                        gemm_batched(batch, m, k, nn, alpha, &gs, false, &bv, !tb)
                    };
                    let da = ArrayD::from_shape_vec(IxDyn(&sa), da).map_err(shape_err("matmul"))?;
                    accumulate(grads, *a, da);
                }
                if self.wants(*b) {
                    let db = if tb {
                        // B is n x k: dB = alpha dC^T op(A)
                        gemm_batched(batch, nn, k, m, alpha, &gs, true, &av, ta)
                    } else {
                        // dB = alpha op(A)^T dC
                        gemm_batched(batch, k, nn, m, alpha, &av, !ta, &gs, false)
                    };
                    let db = ArrayD::from_shape_vec(IxDyn(&sb), db).map_err(shape_err("matmul"))?;
                    accumulate(grads, *b, db);
                }
            }
            Op::Attention { q, k, v, scale } => {
                let probs = node.aux.as_ref().ok_or_else(|| {
                    NnError::Input("attention: probabilities were not kept (inference tape)".into())
                })?;
                let sq = self.val(*q).shape().to_vec();
                let sk = self.val(*k).shape().to_vec();
                let (h, d, n, m) = (sq[0], sq[1], sq[2], sk[2]);
                let s = T::of(*scale);
                let gs = contiguous(g);
                let qv = contiguous(self.val(*q));
                let kv = contiguous(self.val(*k));
                let vv = contiguous(self.val(*v));
                let pv = contiguous(probs);
                let mut dq = vec![T::zero(); h * d * n];
                let mut dk = vec![T::zero(); h * d * m];
                let mut dv = vec![T::zero(); h * d * m];
                // one N x M scratch per head; heads in parallel with single-threaded GEMMs
                // (each head's gradients depend only on its own data: deterministic)
                let mut ds = vec![T::zero(); h * n * m];
                let (qv, kv, vv, pv, gs) = (&qv[..], &kv[..], &vv[..], &pv[..], &gs[..]);
                dq.par_chunks_mut((d * n).max(1))
                    .zip(dk.par_chunks_mut((d * m).max(1)))
                    .zip(dv.par_chunks_mut((d * m).max(1)))
                    .zip(ds.par_chunks_mut((n * m).max(1)))
                    .enumerate()
                    .for_each(|(hh, (((dqh, dkh), dvh), dsh))| {
                        let go = &gs[hh * d * n..(hh + 1) * d * n];
                        let p = &pv[hh * n * m..(hh + 1) * n * m];
                        let qh = &qv[hh * d * n..(hh + 1) * d * n];
                        let kh = &kv[hh * d * m..(hh + 1) * d * m];
                        let vh = &vv[hh * d * m..(hh + 1) * d * m];
                        // dV = dO P  (d x M)
                        T::gemm(d, m, n, T::one(), go, false, p, false, false, dvh, false);
                        // dP = dO^T V  (N x M)
                        T::gemm(n, m, d, T::one(), go, true, vh, false, false, dsh, false);
                        // dS = P * (dP - rowsum(dP * P))
                        dsh.chunks_mut(m.max(1))
                            .zip(p.chunks(m.max(1)))
                            .for_each(|(dr, pr)| {
                                let dot =
                                    dr.iter().zip(pr).fold(T::zero(), |a, (&x, &y)| a + x * y);
                                dr.iter_mut()
                                    .zip(pr)
                                    .for_each(|(x, &y)| *x = y * (*x - dot));
                            });
                        // dQ = scale K dS^T (d x N), dK = scale Q dS (d x M)
                        T::gemm(d, n, m, s, kh, false, dsh, true, false, dqh, false);
                        T::gemm(d, m, n, s, qh, false, dsh, false, false, dkh, false);
                    });
                if self.wants(*q) {
                    accumulate(
                        grads,
                        *q,
                        ArrayD::from_shape_vec(IxDyn(&sq), dq).map_err(shape_err("attention"))?,
                    );
                }
                if self.wants(*k) {
                    accumulate(
                        grads,
                        *k,
                        ArrayD::from_shape_vec(IxDyn(&sk), dk).map_err(shape_err("attention"))?,
                    );
                }
                if self.wants(*v) {
                    accumulate(
                        grads,
                        *v,
                        ArrayD::from_shape_vec(IxDyn(&sk), dv).map_err(shape_err("attention"))?,
                    );
                }
            }
            Op::Reshape(x) => {
                let shape = self.val(*x).shape().to_vec();
                let data = contiguous(g).into_owned();
                accumulate(
                    grads,
                    *x,
                    ArrayD::from_shape_vec(IxDyn(&shape), data).map_err(shape_err("reshape"))?,
                );
            }
            Op::IndexSelect { x, axis, idx } => {
                let mut dx = ArrayD::zeros(self.val(*x).raw_dim());
                for (j, &src) in idx.iter().enumerate() {
                    let mut dst = dx.index_axis_mut(Axis(*axis), src);
                    dst += &g.index_axis(Axis(*axis), j);
                }
                accumulate(grads, *x, dx);
            }
            Op::Concat { xs, axis } => {
                let mut start = 0;
                for &x in xs {
                    let len = self.val(x).shape()[*axis];
                    if self.wants(x) {
                        let part = g
                            .slice_axis(Axis(*axis), ndarray::Slice::from(start..start + len))
                            .as_standard_layout()
                            .into_owned();
                        accumulate(grads, x, part);
                    }
                    start += len;
                }
            }
            Op::Relu(x) => {
                let dx = grad_zip(g, y, |d, yv| {
                    if yv <= T::zero() {
                        *d = T::zero()
                    }
                });
                accumulate(grads, *x, dx);
            }
            Op::Tanh(x) => {
                accumulate(grads, *x, grad_zip(g, y, |d, yv| *d *= T::one() - yv * yv));
            }
            Op::Abs(x) => {
                let dx = grad_zip(g, self.val(*x), |d, xv| {
                    *d = if xv > T::zero() {
                        *d
                    } else if xv < T::zero() {
                        -*d
                    } else {
                        T::zero()
                    }
                });
                accumulate(grads, *x, dx);
            }
            Op::Recip(x) => {
                // d(1/x) = -1/x^2 = -y^2
                accumulate(grads, *x, grad_zip(g, y, |d, yv| *d = -*d * yv * yv));
            }
            Op::Sqrt(x) => {
                accumulate(grads, *x, grad_zip(g, y, |d, yv| *d /= yv + yv));
            }
            Op::Clamp { x, lo, hi } => {
                let (l, h) = (T::of(*lo), T::of(*hi));
                let dx = grad_zip(g, self.val(*x), |d, xv| {
                    if xv < l || xv > h {
                        *d = T::zero()
                    }
                });
                accumulate(grads, *x, dx);
            }
            Op::Add(a, b) => {
                if self.wants(*a) {
                    accumulate(grads, *a, g.clone());
                }
                if self.wants(*b) {
                    accumulate(grads, *b, g.clone());
                }
            }
            Op::Sub(a, b) => {
                if self.wants(*a) {
                    accumulate(grads, *a, g.clone());
                }
                if self.wants(*b) {
                    accumulate(grads, *b, g.mapv(|v| -v));
                }
            }
            Op::Mul(a, b) => {
                if self.wants(*a) {
                    accumulate(grads, *a, grad_zip(g, self.val(*b), |d, bv| *d *= bv));
                }
                if self.wants(*b) {
                    accumulate(grads, *b, grad_zip(g, self.val(*a), |d, av| *d *= av));
                }
            }
            Op::Div(a, b) => {
                if self.wants(*a) {
                    accumulate(grads, *a, grad_zip(g, self.val(*b), |d, bv| *d /= bv));
                }
                if self.wants(*b) {
                    // d(a/b)/db = -a/b^2 = -y/b
                    let mut db = g.clone();
                    Zip::from(&mut db)
                        .and(y)
                        .and(self.val(*b))
                        .par_for_each(|d, &yv, &bv| *d = -*d * yv / bv);
                    accumulate(grads, *b, db);
                }
            }
            Op::Scale(x, c) => {
                let cc = T::of(*c);
                accumulate(grads, *x, g.mapv(|v| v * cc));
            }
            Op::AddScalar(x) => accumulate(grads, *x, g.clone()),
            Op::Sum(x) => {
                let gv = g.iter().copied().next().unwrap_or_else(T::zero);
                accumulate(grads, *x, ArrayD::from_elem(self.val(*x).raw_dim(), gv));
            }
            Op::Mean(x) => {
                let gv = g.iter().copied().next().unwrap_or_else(T::zero);
                let cnt = T::of(self.val(*x).len() as f64);
                accumulate(
                    grads,
                    *x,
                    ArrayD::from_elem(self.val(*x).raw_dim(), gv / cnt),
                );
            }
            Op::SumAxis { x, axis } => {
                let gx = g.clone().insert_axis(Axis(*axis));
                let dx = gx
                    .broadcast(self.val(*x).raw_dim())
                    .ok_or_else(|| NnError::Input("sum_axis: broadcast failed".into()))?
                    .to_owned();
                accumulate(grads, *x, dx);
            }
            Op::L2Norm { x, axis } => {
                let xv = self.val(*x);
                let mut dx = xv.clone();
                Zip::from(dx.lanes_mut(Axis(*axis))).and(y).and(g).for_each(
                    |mut lane, &yv, &gv| {
                        if yv > T::zero() {
                            let f = gv / yv;
                            lane.iter_mut().for_each(|v| *v *= f);
                        } else {
                            lane.fill(T::zero());
                        }
                    },
                );
                accumulate(grads, *x, dx);
            }
            Op::Softmax { x, axis } => {
                // dx = y * (g - sum(g * y))
                let mut dx = g.clone();
                Zip::from(dx.lanes_mut(Axis(*axis)))
                    .and(y.lanes(Axis(*axis)))
                    .for_each(|mut gl, yl| {
                        let dot = gl
                            .iter()
                            .zip(yl.iter())
                            .fold(T::zero(), |a, (&u, &w)| a + u * w);
                        gl.iter_mut()
                            .zip(yl.iter())
                            .for_each(|(u, &w)| *u = w * (*u - dot));
                    });
                accumulate(grads, *x, dx);
            }
        }
        Ok(())
    }
}
