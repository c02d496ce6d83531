//! Camera pose refinement: nerfacto's camera optimizer in mode `SO3xR3`.
//!
//! Upstream: nerfstudio `cameras/camera_optimizers.py::CameraOptimizer` (a learnable 6-vector
//! `tau_i = (t_i, w_i)` per training image, zero-initialised; `apply_to_raybundle` moves every
//! training ray of image `i` as `o' = o + t_i`, `d' = R(w_i) d`) and `cameras/lie_groups.py::
//! exp_map_SO3xR3` (the exponential map of the direct product SO(3) x R^3):
//!
//! `theta = sqrt(max(|w|^2, 1e-4))`, `R = I + (sin theta / theta) [w]_x + ((1 - cos theta) /
//! theta^2) [w]_x^2`, translation `t` as it is.
//!
//! The clamp makes `R` slightly non-orthonormal for `|w| < 0.01` (the factors are those of
//! `theta = 0.01`), as upstream; the backward pass follows the clamp (no gradient through `theta`
//! below it, as torch's `clamp`). The regulariser is nerfstudio's `camera_opt_regularizer`:
//! `lambda_t mean_i |t_i| + lambda_w mean_i |w_i|` (norms, not squares; its gradient at a zero
//! vector is taken as zero). Sampling along the moved ray carries no gradient (the sample distances
//! are constants of the step), as in nerfstudio, where samplers run on detached rays' distances.

// Small fixed-size matrix algebra indexes rows and columns with loop variables; index loops state
// that more plainly than zipped iterators.
#![allow(clippy::needless_range_loop)]

use crate::Real;

/// Pose refinement mode (nerfstudio `CameraOptimizerConfig.mode`; `SE3` is not implemented).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum CameraOptMode {
    /// No refinement (the poses are used as given).
    Off,
    /// `SO(3) x R^3` exponential map of a per-image 6-vector.
    So3xR3,
}

/// Configuration of the pose refinement (nerfacto's defaults: Adam lr 1e-3 decaying to 1e-4,
/// eps 1e-15, `trans_l2_penalty` 1e-2, `rot_l2_penalty` 1e-3).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CameraOptConfig {
    pub mode: CameraOptMode,
    /// Initial Adam learning rate of the 6-vectors.
    pub lr: f64,
    /// Final learning rate (exponential decay over the run, as the field's).
    pub lr_final: f64,
    /// Weight of `mean_i |t_i|` (metres).
    pub trans_l2_penalty: f64,
    /// Weight of `mean_i |w_i|` (radians).
    pub rot_l2_penalty: f64,
    /// Keep the first training view's pose fixed (nerfstudio's `non_trainable_camera_indices =
    /// [0]`): the corrections of all views can otherwise drift together, moving the reconstruction
    /// away from the frame of the poses that novel views are given in.
    #[serde(default)]
    pub fix_first: bool,
}

impl Default for CameraOptConfig {
    fn default() -> Self {
        CameraOptConfig {
            mode: CameraOptMode::Off,
            lr: 1e-3,
            lr_final: 1e-4,
            trans_l2_penalty: 1e-2,
            rot_l2_penalty: 1e-3,
            fix_first: true,
        }
    }
}

impl CameraOptConfig {
    /// nerfacto's `SO3xR3` optimizer with its default rates and penalties.
    pub fn so3xr3() -> Self {
        CameraOptConfig {
            mode: CameraOptMode::So3xR3,
            ..Self::default()
        }
    }
    /// Whether refinement is on.
    pub fn enabled(&self) -> bool {
        self.mode != CameraOptMode::Off
    }
}

/// The clamp of `|w|^2` in `exp_map_SO3xR3` (`torch.clamp(nrms, 1e-4)`).
pub const MIN_SQUARED_ANGLE: f64 = 1e-4;

/// A pose correction `[R | t]` (`3 x 4` in upstream): applied to a ray as `o' = o + t`, `d' = R d`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseCorrection<T> {
    pub rot: [[T; 3]; 3],
    pub trans: [T; 3],
}

impl<T: Real> PoseCorrection<T> {
    /// The identity correction.
    pub fn identity() -> Self {
        let (o, z) = (T::one(), T::zero());
        PoseCorrection {
            rot: [[o, z, z], [z, o, z], [z, z, o]],
            trans: [z; 3],
        }
    }
    /// `(o + t, R d)`.
    pub fn apply(&self, o: &[f64; 3], d: &[f64; 3]) -> ([f64; 3], [f64; 3]) {
        let r = |i: usize, j: usize| self.rot[i][j].to_f64_lossless();
        let mut o2 = [0.0; 3];
        let mut d2 = [0.0; 3];
        for i in 0..3 {
            o2[i] = o[i] + self.trans[i].to_f64_lossless();
            d2[i] = r(i, 0) * d[0] + r(i, 1) * d[1] + r(i, 2) * d[2];
        }
        (o2, d2)
    }
}

/// The skew matrix `[w]_x` (upstream's `skews`).
fn skew<T: Real>(w: &[T; 3]) -> [[T; 3]; 3] {
    let z = T::zero();
    [[z, -w[2], w[1]], [w[2], z, -w[0]], [-w[1], w[0], z]]
}

fn matmul<T: Real>(a: &[[T; 3]; 3], b: &[[T; 3]; 3]) -> [[T; 3]; 3] {
    let mut c = [[T::zero(); 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            for k in 0..3 {
                c[i][j] += a[i][k] * b[k][j];
            }
        }
    }
    c
}

fn transpose<T: Real>(a: &[[T; 3]; 3]) -> [[T; 3]; 3] {
    let mut c = [[T::zero(); 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            c[i][j] = a[j][i];
        }
    }
    c
}

/// `theta`, `sin theta / theta`, `(1 - cos theta) / theta^2` and whether the clamp is inactive.
fn factors<T: Real>(w: &[T; 3]) -> (T, T, T, bool) {
    let nrms = w[0] * w[0] + w[1] * w[1] + w[2] * w[2];
    let min = T::of(MIN_SQUARED_ANGLE);
    let free = nrms >= min;
    let theta = if free { nrms } else { min }.sqrt();
    let inv = T::one() / theta;
    let fac1 = inv * theta.sin();
    let fac2 = inv * inv * (T::one() - theta.cos());
    (theta, fac1, fac2, free)
}

/// `exp_map_SO3xR3(tau)` for `tau = (t_x, t_y, t_z, w_x, w_y, w_z)` (translation first, as
/// upstream).
pub fn exp_map_so3xr3<T: Real>(tau: &[T; 6]) -> PoseCorrection<T> {
    let w = [tau[3], tau[4], tau[5]];
    let (_, fac1, fac2, _) = factors(&w);
    let k = skew(&w);
    let k2 = matmul(&k, &k);
    let mut rot = [[T::zero(); 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            rot[i][j] =
                fac1 * k[i][j] + fac2 * k2[i][j] + if i == j { T::one() } else { T::zero() };
        }
    }
    PoseCorrection {
        rot,
        trans: [tau[0], tau[1], tau[2]],
    }
}

/// Backward of [`exp_map_so3xr3`]: `dL/dtau` from `dL/dR` (`g_rot`) and `dL/dt` (`g_trans`).
///
/// With `K = [w]_x`: `dL/dK = f1 G + f2 (G K^T + K^T G)`, `dL/df1 = <G, K>`, `dL/df2 = <G, K^2>`,
/// `df1/dtheta = (theta cos theta - sin theta) / theta^2`, `df2/dtheta = (theta sin theta -
/// 2 (1 - cos theta)) / theta^3`, `dtheta/dw = w / theta` where the clamp is inactive (else 0),
/// and `dL/dw = (K_21 - K_12, K_02 - K_20, K_10 - K_01)` of `dL/dK`.
pub fn exp_map_so3xr3_backward<T: Real>(
    tau: &[T; 6],
    g_rot: &[[T; 3]; 3],
    g_trans: &[T; 3],
) -> [T; 6] {
    let w = [tau[3], tau[4], tau[5]];
    let (theta, fac1, fac2, free) = factors(&w);
    let k = skew(&w);
    let k2 = matmul(&k, &k);
    let kt = transpose(&k);
    let gk_t = matmul(g_rot, &kt);
    let kt_g = matmul(&kt, g_rot);
    let mut gk = [[T::zero(); 3]; 3];
    let (mut gf1, mut gf2) = (T::zero(), T::zero());
    for i in 0..3 {
        for j in 0..3 {
            gk[i][j] = fac1 * g_rot[i][j] + fac2 * (gk_t[i][j] + kt_g[i][j]);
            gf1 += g_rot[i][j] * k[i][j];
            gf2 += g_rot[i][j] * k2[i][j];
        }
    }
    let mut gw = [
        gk[2][1] - gk[1][2],
        gk[0][2] - gk[2][0],
        gk[1][0] - gk[0][1],
    ];
    if free {
        let (s, c) = (theta.sin(), theta.cos());
        let df1 = (theta * c - s) / (theta * theta);
        let df2 = (theta * s - T::of(2.0) * (T::one() - c)) / (theta * theta * theta);
        let gtheta = gf1 * df1 + gf2 * df2;
        for a in 0..3 {
            gw[a] += gtheta * w[a] / theta;
        }
    }
    [g_trans[0], g_trans[1], g_trans[2], gw[0], gw[1], gw[2]]
}

/// nerfstudio's `camera_opt_regularizer` over `n` adjustments (`n x 6`): `lambda_t mean |t_i| +
/// lambda_w mean |w_i|`, and its gradient added into `grad` (zero at a zero vector).
pub fn regulariser<T: Real>(adjust: &[T], cfg: &CameraOptConfig, grad: &mut [T]) -> f64 {
    let n = adjust.len() / 6;
    if n == 0 || !cfg.enabled() {
        return 0.0;
    }
    let mut loss = 0.0;
    for i in 0..n {
        for (off, lambda) in [(0, cfg.trans_l2_penalty), (3, cfg.rot_l2_penalty)] {
            let v = &adjust[6 * i + off..6 * i + off + 3];
            let norm = v
                .iter()
                .map(|x| x.to_f64_lossless().powi(2))
                .sum::<f64>()
                .sqrt();
            loss += lambda * norm / n as f64;
            if norm > 0.0 {
                for k in 0..3 {
                    grad[6 * i + off + k] +=
                        T::of(lambda / n as f64 * v[k].to_f64_lossless() / norm);
                }
            }
        }
    }
    loss
}

/// What [`apply_to_rays`] returns (the `oracle camera-opt` contract, docs/ORACLE.md).
#[derive(Clone, Debug, PartialEq)]
pub struct RayCorrection<T> {
    /// `C x 3 x 4` row-major `[R | t]` per camera (upstream's `correction_matrices`).
    pub correction_matrices: Vec<T>,
    /// Corrected origins and directions, `R x 3` each.
    pub origins: Vec<T>,
    pub directions: Vec<T>,
    /// `dL/d pose_adjustment` (`C x 6`) for the upstream gradients of the corrected rays.
    pub grad_pose_adjustment: Vec<T>,
    /// nerfstudio's `camera_opt_regularizer` and its gradient (`C x 6`).
    pub regularizer: f64,
    pub grad_regularizer: Vec<T>,
}

/// nerfstudio `CameraOptimizer.apply_to_raybundle` on `R` rays and its backward pass: camera `c`
/// of ray `r` (`indices[r] < C`), `pose_adjustment` `C x 6`, origins / directions `R x 3`,
/// upstream gradients of the corrected origins and directions `R x 3`. `dL/dt_c = sum_r g_o`,
/// `dL/dR_c = sum_r g_d d_r^T`, then [`exp_map_so3xr3_backward`].
#[allow(clippy::too_many_arguments)]
pub fn apply_to_rays<T: Real>(
    pose_adjustment: &[T],
    cfg: &CameraOptConfig,
    indices: &[usize],
    origins: &[T],
    directions: &[T],
    grad_origins: &[T],
    grad_directions: &[T],
) -> Result<RayCorrection<T>, crate::nerf::NerfError> {
    use crate::nerf::NerfError;
    if pose_adjustment.is_empty() || !pose_adjustment.len().is_multiple_of(6) {
        return Err(NerfError::Shape(format!(
            "pose_adjustment has {} values, expected C x 6 with C >= 1",
            pose_adjustment.len()
        )));
    }
    let c = pose_adjustment.len() / 6;
    let r = indices.len();
    for (name, v) in [
        ("origins", origins),
        ("directions", directions),
        ("upstream_grad_origins", grad_origins),
        ("upstream_grad_directions", grad_directions),
    ] {
        if v.len() != 3 * r {
            return Err(NerfError::Shape(format!(
                "{name} has {} values, expected {r} x 3 (one row per camera index)",
                v.len()
            )));
        }
    }
    if let Some((i, k)) = indices.iter().enumerate().find(|(_, k)| **k >= c) {
        return Err(NerfError::Input(format!(
            "camera_indices[{i}] = {k} but pose_adjustment has {c} rows"
        )));
    }
    let corr: Vec<PoseCorrection<T>> = pose_adjustment
        .chunks(6)
        .map(|a| exp_map_so3xr3(&[a[0], a[1], a[2], a[3], a[4], a[5]]))
        .collect();
    let mut out = RayCorrection {
        correction_matrices: Vec::with_capacity(12 * c),
        origins: vec![T::zero(); 3 * r],
        directions: vec![T::zero(); 3 * r],
        grad_pose_adjustment: vec![T::zero(); 6 * c],
        regularizer: 0.0,
        grad_regularizer: vec![T::zero(); 6 * c],
    };
    for k in &corr {
        for i in 0..3 {
            out.correction_matrices.extend_from_slice(&k.rot[i]);
            out.correction_matrices.push(k.trans[i]);
        }
    }
    let mut g_rot = vec![[[T::zero(); 3]; 3]; c];
    let mut g_trans = vec![[T::zero(); 3]; c];
    for (ri, &ci) in indices.iter().enumerate() {
        let k = &corr[ci];
        let d = &directions[3 * ri..3 * ri + 3];
        for a in 0..3 {
            out.origins[3 * ri + a] = origins[3 * ri + a] + k.trans[a];
            out.directions[3 * ri + a] =
                k.rot[a][0] * d[0] + k.rot[a][1] * d[1] + k.rot[a][2] * d[2];
            g_trans[ci][a] += grad_origins[3 * ri + a];
            for b in 0..3 {
                g_rot[ci][a][b] += grad_directions[3 * ri + a] * d[b];
            }
        }
    }
    for ci in 0..c {
        let a = &pose_adjustment[6 * ci..6 * ci + 6];
        let g = exp_map_so3xr3_backward(
            &[a[0], a[1], a[2], a[3], a[4], a[5]],
            &g_rot[ci],
            &g_trans[ci],
        );
        out.grad_pose_adjustment[6 * ci..6 * ci + 6].copy_from_slice(&g);
    }
    let on = CameraOptConfig {
        mode: CameraOptMode::So3xR3,
        ..*cfg
    };
    out.regularizer = regulariser(pose_adjustment, &on, &mut out.grad_regularizer);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn loss(tau: &[f64; 6], gr: &[[f64; 3]; 3], gt: &[f64; 3]) -> f64 {
        let c = exp_map_so3xr3(tau);
        let mut s = 0.0;
        for i in 0..3 {
            s += gt[i] * c.trans[i];
            for j in 0..3 {
                s += gr[i][j] * c.rot[i][j];
            }
        }
        s
    }

    #[test]
    fn exp_map_backward_matches_central_differences() {
        let gr: [[f64; 3]; 3] = [[0.3, -1.1, 0.7], [0.2, 0.9, -0.4], [-0.6, 0.5, 1.3]];
        let gt: [f64; 3] = [0.4, -0.2, 0.8];
        // above the clamp (large and small angles) and below it (constant factors)
        let taus: [[f64; 6]; 4] = [
            [0.1, -0.2, 0.3, 0.5, -0.3, 0.9],
            [0.0, 0.0, 0.0, 0.02, -0.011, 0.015],
            [0.0, 0.0, 0.0, 0.003, 0.002, -0.004],
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        ];
        for tau in taus {
            let g = exp_map_so3xr3_backward(&tau, &gr, &gt);
            let at = |t: &[f64]| loss(&[t[0], t[1], t[2], t[3], t[4], t[5]], &gr, &gt);
            crate::util::assert_gradient(&format!("tau {tau:?}"), &tau, &g, 1e-7, 1e-7, at);
        }
    }

    #[test]
    fn exp_map_is_a_rotation_above_the_clamp_and_identity_at_zero() {
        let c = exp_map_so3xr3(&[0.0f64, 0.0, 0.0, 0.3, -0.2, 0.1]);
        let rtr = matmul(&transpose(&c.rot), &c.rot);
        for i in 0..3 {
            for j in 0..3 {
                let e = if i == j { 1.0 } else { 0.0 };
                assert!((rtr[i][j] - e).abs() < 1e-14);
            }
        }
        // rotation about w by |w|: w itself is fixed
        let d = c.apply(&[0.0; 3], &[0.3, -0.2, 0.1]).1;
        assert!((d[0] - 0.3).abs() < 1e-15 && (d[1] + 0.2).abs() < 1e-15);
        let i = exp_map_so3xr3(&[0.0f64; 6]);
        assert_eq!(i.rot, PoseCorrection::<f64>::identity().rot);
        let rodrigues_angle: f64 = ((c.rot[0][0] + c.rot[1][1] + c.rot[2][2] - 1.0) / 2.0).acos();
        assert!((rodrigues_angle - (0.14f64).sqrt()).abs() < 1e-12);
    }

    #[test]
    fn ray_correction_backward_matches_central_differences_and_bad_shapes_are_errors() {
        let cfg = CameraOptConfig::so3xr3();
        let adj: Vec<f64> = vec![
            0.01, -0.02, 0.03, 0.2, -0.1, 0.05, 0.0, 0.0, 0.0, 0.004, 0.0, -0.003,
        ];
        let idx = [0usize, 1, 1, 0];
        let o: Vec<f64> = (0..12).map(|i| 0.1 * i as f64 - 0.4).collect();
        let d: Vec<f64> = (0..12).map(|i| ((i * 7 % 5) as f64 - 2.0) * 0.3).collect();
        let go: Vec<f64> = (0..12).map(|i| ((i * 3 % 7) as f64 - 3.0) * 0.2).collect();
        let gd: Vec<f64> = (0..12).map(|i| ((i * 5 % 11) as f64 - 5.0) * 0.1).collect();
        let f = |a: &[f64]| {
            let r = apply_to_rays(a, &cfg, &idx, &o, &d, &go, &gd).unwrap();
            r.origins.iter().zip(&go).map(|(x, g)| x * g).sum::<f64>()
                + r.directions
                    .iter()
                    .zip(&gd)
                    .map(|(x, g)| x * g)
                    .sum::<f64>()
        };
        let r = apply_to_rays(&adj, &cfg, &idx, &o, &d, &go, &gd).unwrap();
        for k in 0..12 {
            let h = 1e-7;
            let (mut a, mut b) = (adj.clone(), adj.clone());
            a[k] += h;
            b[k] -= h;
            let fd = (f(&a) - f(&b)) / (2.0 * h);
            assert!(
                (fd - r.grad_pose_adjustment[k]).abs() < 1e-7 * (1.0 + fd.abs()),
                "k {k}"
            );
        }
        assert_eq!(r.correction_matrices.len(), 24);
        assert!(apply_to_rays(&adj[..5], &cfg, &idx, &o, &d, &go, &gd).is_err());
        assert!(apply_to_rays(&adj, &cfg, &[0, 2, 1, 0], &o, &d, &go, &gd).is_err());
        assert!(apply_to_rays(&adj, &cfg, &idx[..3], &o, &d, &go, &gd).is_err());
    }

    #[test]
    fn regulariser_gradient_matches_central_differences() {
        let cfg = CameraOptConfig::so3xr3();
        let adj: Vec<f64> = vec![
            0.01, -0.02, 0.03, 0.001, 0.002, -0.003, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        ];
        let mut g = vec![0.0; adj.len()];
        regulariser(&adj, &cfg, &mut g);
        for k in 0..6 {
            let h = 1e-8;
            let (mut a, mut b) = (adj.clone(), adj.clone());
            a[k] += h;
            b[k] -= h;
            let mut s = vec![0.0; adj.len()];
            let fd = (regulariser(&a, &cfg, &mut s) - regulariser(&b, &cfg, &mut s)) / (2.0 * h);
            assert!((fd - g[k]).abs() < 1e-7, "k {k}: {} vs {fd}", g[k]);
        }
        assert!(g[6..].iter().all(|v| *v == 0.0));
    }
}
