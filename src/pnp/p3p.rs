//! Minimal absolute-pose solver: Lambda Twist P3P (Persson & Nordberg, "Lambda Twist: An Accurate Fast
//! Robust Perspective Three Point (P3P) Solver", ECCV 2018), as poselib 2.x uses it
//! (`PoseLib/solvers/p3p.cc`, function `p3p`). Knows nothing of RANSAC.
//!
//! Unknowns: the depths λ_i > 0 along the unit bearings y_i of three world points X_i, with
//! `λ_i y_i = R X_i + t`. Rigidity gives three quadrics
//! `λ_i² + λ_j² - 2 b_ij λ_i λ_j = a_ij`, `a_ij = |X_i - X_j|²`, `b_ij = y_i · y_j`.
//! Eliminating the scale gives two homogeneous quadrics `Λᵀ D1 Λ = 0` (= a23·(12) − a12·(23)) and
//! `Λᵀ D2 Λ = 0` (= a23·(13) − a13·(23)). A real root γ of the cubic `det(D1 + γ D2) = 0` makes
//! `D0 = D1 + γ D2` a degenerate conic: with its non-zero eigenpairs (σ1, e1), (σ2, e2) it factors
//! into the two planes `(e1 ∓ s e2) · Λ = 0`, `s = sqrt(−σ2/σ1)`. On each plane one depth is linear
//! in the other two; substituting gives a quadratic in τ (a depth ratio), the scale follows from one
//! rigidity equation, a few Gauss-Newton steps polish λ, and the pose comes from aligning the
//! triangles `[λ1y1 − λ2y2, λ1y1 − λ3y3, ×]` and `[X1 − X2, X1 − X3, ×]`.
// `!(x > 0.0)` is deliberate throughout: it is true for NaN, which must be rejected too.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use nalgebra::{Matrix3, Vector3};

use crate::geometry::pose::CamFromWorld;

/// Tolerance on the discriminant of the plane quadratic under which it is treated as a double root.
const DOUBLE_ROOT_TOL: f64 = 1e-12;

/// All real, positive-depth poses `x_cam = R X + t` with `λ_i bearings[i] = R points[i] + t`.
///
/// `bearings` need not be unit length (they are normalised here). Appends at most four poses to
/// `out` (cleared first) and returns how many. Degenerate triples (coincident or collinear world
/// points, parallel bearings) give zero poses, never a non-finite one.
pub fn p3p(
    bearings: &[Vector3<f64>; 3],
    points: &[Vector3<f64>; 3],
    out: &mut Vec<CamFromWorld<f64>>,
) -> usize {
    out.clear();
    let y = [
        normalize(&bearings[0]),
        normalize(&bearings[1]),
        normalize(&bearings[2]),
    ];
    let (y, x) = match (y[0], y[1], y[2]) {
        (Some(a), Some(b), Some(c)) => ([a, b, c], points),
        _ => return 0,
    };
    let d12 = x[0] - x[1];
    let d13 = x[0] - x[2];
    let d23 = x[1] - x[2];
    let a12 = d12.norm_squared();
    let a13 = d13.norm_squared();
    let a23 = d23.norm_squared();
    let b12 = y[0].dot(&y[1]);
    let b13 = y[0].dot(&y[2]);
    let b23 = y[1].dot(&y[2]);
    let nx = d12.cross(&d13);
    // Collinear or coincident world points: the triangle has no area and the pose is not defined.
    let scale2 = a12.max(a13).max(a23);
    if !(nx.norm_squared() > 1e-20 * scale2 * scale2) {
        return 0;
    }
    let xx = Matrix3::from_columns(&[d12, d13, nx]);
    let xx_inv = match xx.try_inverse() {
        Some(m) => m,
        None => return 0,
    };

    // D1 = a23 (12) - a12 (23), D2 = a23 (13) - a13 (23) as symmetric matrices of the homogeneous
    // quadrics in (λ1, λ2, λ3).
    let d1 = Matrix3::new(
        a23,
        -a23 * b12,
        0.0,
        -a23 * b12,
        a23 - a12,
        a12 * b23,
        0.0,
        a12 * b23,
        -a12,
    );
    let d2 = Matrix3::new(
        a23,
        0.0,
        -a23 * b13,
        0.0,
        -a13,
        a13 * b23,
        -a23 * b13,
        a13 * b23,
        a23 - a13,
    );
    // det(D1 + γ D2) = c3 γ³ + c2 γ² + c1 γ + c0.
    let cof1 = cofactor(&d1);
    let cof2 = cofactor(&d2);
    let c3 = d2.determinant();
    let c2 = d1.component_mul(&cof2).sum();
    let c1 = d2.component_mul(&cof1).sum();
    let c0 = d1.determinant();
    let gamma = match real_cubic_root(c3, c2, c1, c0) {
        Some(g) => g,
        None => return 0,
    };
    let d0 = d1 + d2 * gamma;
    let (sig1, e1, sig2, e2) = match eig_rank2_symmetric(&d0) {
        Some(v) => v,
        None => return 0,
    };
    let ratio = -sig2 / sig1;
    if !(ratio >= 0.0) {
        return 0;
    }
    let s0 = ratio.sqrt();
    for s in [s0, -s0] {
        // The plane u · Λ = 0.
        let u = e1 - e2 * s;
        let switch_12 = u.x.abs() < u.y.abs();
        // λp = w0 λq + w1 λ3 with τ = λ3 / λq: (p, q) = (2, 1) when switch_12, else (1, 2).
        // b_q3, a_q3 are the coefficients of the pair (q, 3).
        let (w0, w1, qa, qb, qc, b_q3, a_q3) = if switch_12 {
            if u.y == 0.0 {
                continue;
            }
            // λ2 = w0 λ1 + w1 λ3, τ = λ3 / λ1; a13·(23) = a23·(13) gives qa τ² + qb τ + qc = 0.
            let w0 = -u.x / u.y;
            let w1 = -u.z / u.y;
            let qa = a13 * (w1 * w1 - 2.0 * b23 * w1 + 1.0) - a23;
            let qb = 2.0 * (a13 * w0 * w1 - a13 * b23 * w0 + a23 * b13);
            let qc = a13 * w0 * w0 - a23;
            (w0, w1, qa, qb, qc, b13, a13)
        } else {
            if u.x == 0.0 {
                continue;
            }
            // λ1 = w0 λ2 + w1 λ3, τ = λ3 / λ2; a13·(12) = a12·(13) gives qa τ² + qb τ + qc = 0.
            let w0 = -u.y / u.x;
            let w1 = -u.z / u.x;
            let qa = (a13 - a12) * w1 * w1 + 2.0 * a12 * b13 * w1 - a12;
            let qb = 2.0 * ((a13 - a12) * w0 * w1 - a13 * b12 * w1 + a12 * b13 * w0);
            let qc = (a13 - a12) * w0 * w0 - 2.0 * a13 * b12 * w0 + a13;
            (w0, w1, qa, qb, qc, b23, a23)
        };
        for tau in quadratic_roots(qa, qb, qc).into_iter().flatten() {
            if !(tau > 0.0) {
                continue;
            }
            let den = tau * (tau - 2.0 * b_q3) + 1.0;
            if !(den > 0.0) {
                continue;
            }
            let lq = (a_q3 / den).sqrt();
            let l3 = tau * lq;
            let lp = w0 * lq + w1 * l3;
            if !(lp > 0.0) {
                continue;
            }
            let lambdas = if switch_12 {
                [lq, lp, l3]
            } else {
                [lp, lq, l3]
            };
            push_pose(&y, x, &xx_inv, lambdas, [a12, a13, a23, b12, b13, b23], out);
        }
    }
    out.len()
}

fn normalize(v: &Vector3<f64>) -> Option<Vector3<f64>> {
    let n = v.norm();
    if n > 0.0 && n.is_finite() {
        Some(v / n)
    } else {
        None
    }
}

/// Cofactor matrix (adjugate transposed; equal to the adjugate for symmetric input).
fn cofactor(m: &Matrix3<f64>) -> Matrix3<f64> {
    let c0 = m.column(1).cross(&m.column(2));
    let c1 = m.column(2).cross(&m.column(0));
    let c2 = m.column(0).cross(&m.column(1));
    Matrix3::from_columns(&[c0, c1, c2])
}

/// One real root of `c3 x³ + c2 x² + c1 x + c0` (the largest when there are three), by the
/// closed form followed by two Newton steps.
fn real_cubic_root(c3: f64, c2: f64, c1: f64, c0: f64) -> Option<f64> {
    if !(c3.abs() > 0.0) || !c3.is_finite() {
        return None;
    }
    let (b, c, d) = (c2 / c3, c1 / c3, c0 / c3);
    // Depressed cubic x = z - b/3: z³ + p z + q = 0.
    let p = c - b * b / 3.0;
    let q = (2.0 * b * b * b - 9.0 * b * c) / 27.0 + d;
    let disc = q * q / 4.0 + p * p * p / 27.0;
    let mut x = if disc > 0.0 {
        let sq = disc.sqrt();
        (-q / 2.0 + sq).cbrt() + (-q / 2.0 - sq).cbrt() - b / 3.0
    } else if p < 0.0 {
        let arg = (3.0 * q / (2.0 * p) * (-3.0 / p).sqrt()).clamp(-1.0, 1.0);
        2.0 * (-p / 3.0).sqrt() * (arg.acos() / 3.0).cos() - b / 3.0
    } else {
        // p = q = 0: triple root.
        -b / 3.0
    };
    for _ in 0..2 {
        let f = ((x + b) * x + c) * x + d;
        let df = (3.0 * x + 2.0 * b) * x + c;
        if df != 0.0 {
            let nx = x - f / df;
            if nx.is_finite() {
                x = nx;
            }
        }
    }
    x.is_finite().then_some(x)
}

/// The two non-zero eigenpairs (σ1, e1, σ2, e2) of a symmetric 3x3 matrix with one zero eigenvalue,
/// |σ1| >= |σ2|. σ1 + σ2 = trace, σ1 σ2 = sum of the principal 2x2 minors; each eigenvector is the
/// best-conditioned cross product of two rows of (M − σ I).
fn eig_rank2_symmetric(m: &Matrix3<f64>) -> Option<(f64, Vector3<f64>, f64, Vector3<f64>)> {
    let tr = m.trace();
    let minors = m[(0, 0)] * m[(1, 1)] - m[(0, 1)] * m[(0, 1)] + m[(0, 0)] * m[(2, 2)]
        - m[(0, 2)] * m[(0, 2)]
        + m[(1, 1)] * m[(2, 2)]
        - m[(1, 2)] * m[(1, 2)];
    let disc = (tr * tr / 4.0 - minors).max(0.0).sqrt();
    let (mut s1, mut s2) = (tr / 2.0 + disc, tr / 2.0 - disc);
    if s1.abs() < s2.abs() {
        std::mem::swap(&mut s1, &mut s2);
    }
    if !(s1.abs() > 0.0) {
        return None;
    }
    let e1 = null_vector(&(m - Matrix3::identity() * s1))?;
    let e2 = null_vector(&(m - Matrix3::identity() * s2))?;
    Some((s1, e1, s2, e2))
}

/// A unit vector spanning the (approximate) null space of a rank-2 matrix.
fn null_vector(a: &Matrix3<f64>) -> Option<Vector3<f64>> {
    let r0 = a.row(0).transpose();
    let r1 = a.row(1).transpose();
    let r2 = a.row(2).transpose();
    let cands = [r0.cross(&r1), r0.cross(&r2), r1.cross(&r2)];
    let best = cands
        .iter()
        .copied()
        .max_by(|p, q| p.norm_squared().total_cmp(&q.norm_squared()))?;
    normalize(&best)
}

/// The real roots of `a τ² + b τ + c` (a possibly zero); slightly negative discriminants count as a
/// double root. Uses the cancellation-free form.
fn quadratic_roots(a: f64, b: f64, c: f64) -> [Option<f64>; 2] {
    if a == 0.0 {
        return if b != 0.0 {
            [Some(-c / b), None]
        } else {
            [None, None]
        };
    }
    let disc = b * b - 4.0 * a * c;
    if disc < -DOUBLE_ROOT_TOL {
        return [None, None];
    }
    let sq = disc.max(0.0).sqrt();
    let qq = -0.5 * (b + b.signum() * sq);
    if qq == 0.0 {
        return [Some(0.0), None];
    }
    let r1 = qq / a;
    let r2 = c / qq;
    if disc < DOUBLE_ROOT_TOL {
        [Some(r1), None]
    } else {
        [Some(r1), Some(r2)]
    }
}

/// Polishes λ by Gauss-Newton on the three rigidity equations and appends the aligned pose.
fn push_pose(
    y: &[Vector3<f64>; 3],
    x: &[Vector3<f64>; 3],
    xx_inv: &Matrix3<f64>,
    lambda: [f64; 3],
    ab: [f64; 6],
    out: &mut Vec<CamFromWorld<f64>>,
) {
    let [a12, a13, a23, b12, b13, b23] = ab;
    let mut l = Vector3::new(lambda[0], lambda[1], lambda[2]);
    let tol = 1e-15 * (a12 + a13 + a23);
    for _ in 0..5 {
        let r = Vector3::new(
            l.x * l.x + l.y * l.y - 2.0 * b12 * l.x * l.y - a12,
            l.x * l.x + l.z * l.z - 2.0 * b13 * l.x * l.z - a13,
            l.y * l.y + l.z * l.z - 2.0 * b23 * l.y * l.z - a23,
        );
        if r.abs().sum() <= tol {
            break;
        }
        let j = Matrix3::new(
            2.0 * (l.x - b12 * l.y),
            2.0 * (l.y - b12 * l.x),
            0.0,
            2.0 * (l.x - b13 * l.z),
            0.0,
            2.0 * (l.z - b13 * l.x),
            0.0,
            2.0 * (l.y - b23 * l.z),
            2.0 * (l.z - b23 * l.y),
        );
        match j.try_inverse() {
            Some(ji) => {
                let nl = l - ji * r;
                if nl.iter().all(|v| v.is_finite()) {
                    l = nl;
                } else {
                    break;
                }
            }
            None => break,
        }
    }
    if !(l.x > 0.0 && l.y > 0.0 && l.z > 0.0) {
        return;
    }
    let v1 = y[0] * l.x - y[1] * l.y;
    let v2 = y[0] * l.x - y[2] * l.z;
    let yy = Matrix3::from_columns(&[v1, v2, v1.cross(&v2)]);
    let r = yy * xx_inv;
    let t = y[0] * l.x - r * x[0];
    if r.iter().chain(t.iter()).all(|v| v.is_finite()) {
        out.push(CamFromWorld::new(r, t));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::quaternion::Quat;
    use crate::util::rng::Rng;

    fn random_pose(rng: &mut Rng) -> CamFromWorld<f64> {
        let q = Quat::new(rng.normal(), rng.normal(), rng.normal(), rng.normal())
            .normalized()
            .unwrap();
        CamFromWorld::from_quat(&q, Vector3::new(rng.normal(), rng.normal(), rng.normal()))
    }

    #[test]
    fn recovers_the_true_pose_among_the_solutions() {
        let mut rng = Rng::new(7);
        let mut out = Vec::new();
        let mut checked = 0;
        for _ in 0..2000 {
            let gt = random_pose(&mut rng);
            let mut y = [Vector3::zeros(); 3];
            let mut x = [Vector3::zeros(); 3];
            for k in 0..3 {
                let pc = Vector3::new(
                    rng.uniform_range(-1.0, 1.0),
                    rng.uniform_range(-1.0, 1.0),
                    rng.uniform_range(1.0, 5.0),
                );
                y[k] = pc;
                x[k] = gt.inverse().transform_point(&pc);
            }
            let n = p3p(&y, &x, &mut out);
            assert!(n <= 4);
            let best = out
                .iter()
                .map(|p| {
                    (p.rotation - gt.rotation).norm() + (p.translation - gt.translation).norm()
                })
                .fold(f64::INFINITY, f64::min);
            assert!(best < 1e-8, "best error {best}, {n} solutions");
            checked += 1;
        }
        assert_eq!(checked, 2000);
    }

    #[test]
    fn collinear_points_give_no_pose() {
        let y = [
            Vector3::new(0.0, 0.0, 1.0),
            Vector3::new(0.1, 0.0, 1.0),
            Vector3::new(0.2, 0.0, 1.0),
        ];
        let x = [
            Vector3::new(0.0, 0.0, 2.0),
            Vector3::new(0.2, 0.0, 2.0),
            Vector3::new(0.4, 0.0, 2.0),
        ];
        let mut out = Vec::new();
        assert_eq!(p3p(&y, &x, &mut out), 0);
        let x = [Vector3::new(0.0, 0.0, 2.0); 3];
        assert_eq!(p3p(&y, &x, &mut out), 0);
    }

    #[test]
    fn cubic_root_is_a_root() {
        for &(a, b, c, d) in &[
            (1.0, -6.0, 11.0, -6.0),
            (2.0, 0.0, 3.0, 5.0),
            (1.0, 0.0, 0.0, 0.0),
        ] {
            let x = real_cubic_root(a, b, c, d).unwrap();
            assert!((((a * x + b) * x + c) * x + d).abs() < 1e-12, "{x}");
        }
        assert_eq!(real_cubic_root(1.0, -6.0, 11.0, -6.0), Some(3.0));
    }
}
