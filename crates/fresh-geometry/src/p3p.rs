//! Minimal three-point absolute pose (P3P) after Persson and Nordberg, "Lambda Twist:
//! An Accurate Fast Robust Perspective Three Point (P3P) Solver", ECCV 2018.
//! Implemented from the paper's derivation, not from its reference code.
//!
//! With unit bearings `yᵢ` and depths `λᵢ`, the three distance constraints
//! `‖λᵢyᵢ − λⱼyⱼ‖² = ‖xᵢ − xⱼ‖²` are homogeneous quadrics in `Λ = (λ₁, λ₂, λ₃)`. Two
//! combinations `D₁`, `D₂` vanish on every solution; a member `D₀ = D₁ + γD₂` of their
//! pencil with `det D₀ = 0` (a cubic in γ) is a pair of lines, found from its
//! eigen-decomposition. On each line the remaining quadric is a quadratic in
//! `τ = λ₂/λ₃`; each positive root gives depths, refined by Gauss-Newton, and the pose
//! follows from the three point pairs by `R = Y X⁻¹` with the cross-product third column.

use nalgebra::{Matrix3, SymmetricEigen, Vector2, Vector3};

use crate::camera::CameraFromModel;

/// Up to four poses consistent with three model points and their normalised image
/// coordinates. Degenerate inputs (collinear points, coincident bearings) give none.
pub fn p3p(points_3d: &[Vector3<f64>; 3], normalised: &[Vector2<f64>; 3]) -> Vec<CameraFromModel> {
    let (sols, n) = p3p_fixed(points_3d, normalised);
    sols[..n].to_vec()
}

/// [`p3p`] without heap allocation: the solutions are the first `n` entries.
pub fn p3p_fixed(
    points_3d: &[Vector3<f64>; 3],
    normalised: &[Vector2<f64>; 3],
) -> ([CameraFromModel; 4], usize) {
    let mut out = [CameraFromModel::zero(); 4];
    let mut n_out = 0;
    let y: [Vector3<f64>; 3] = normalised.map(|m| Vector3::new(m.x, m.y, 1.0).normalize());
    let x = points_3d;
    let a12 = (x[0] - x[1]).norm_squared();
    let a13 = (x[0] - x[2]).norm_squared();
    let a23 = (x[1] - x[2]).norm_squared();
    if a12 < 1e-24 || a13 < 1e-24 || a23 < 1e-24 {
        return (out, 0);
    }
    let b12 = y[0].dot(&y[1]);
    let b13 = y[0].dot(&y[2]);
    let b23 = y[1].dot(&y[2]);
    // Quadric matrices of the three constraints, Λᵀ Mij Λ = aij.
    let m12 = Matrix3::new(1.0, -b12, 0.0, -b12, 1.0, 0.0, 0.0, 0.0, 0.0);
    let m13 = Matrix3::new(1.0, 0.0, -b13, 0.0, 0.0, 0.0, -b13, 0.0, 1.0);
    let m23 = Matrix3::new(0.0, 0.0, 0.0, 0.0, 1.0, -b23, 0.0, -b23, 1.0);
    let d1 = m12 * a23 - m23 * a12;
    let d2 = m13 * a23 - m23 * a13;
    // det(D1 + γ D2) = c3 γ³ + c2 γ² + c1 γ + c0.
    let c3 = d2.determinant();
    let c2 = (d1 * adjugate(&d2)).trace();
    let c1 = (adjugate(&d1) * d2).trace();
    let c0 = d1.determinant();
    let (gammas, n_gammas) = real_cubic_roots(c3, c2, c1, c0);
    for &gamma in &gammas[..n_gammas] {
        let d0 = d1 + d2 * gamma;
        let Some((s1, s2, e1, e2)) = line_pair_eigen(&d0) else {
            continue; // a pair of complex lines: no real solution on this member
        };
        let s = (-s2 / s1).sqrt();
        for sign in [1.0, -1.0] {
            // σ1(e1·Λ)² + σ2(e2·Λ)² = 0 ⇔ (e1 ∓ sqrt(-σ2/σ1) e2)·Λ = 0: two lines.
            let nrm = e1 - e2 * (sign * s);
            if nrm.x.abs() < 1e-14 {
                continue;
            }
            let w0 = -nrm.y / nrm.x;
            let w1 = -nrm.z / nrm.x;
            // a23·(eq12) − a12·(eq23) with λ1 = w0 λ2 + w1 λ3, in τ = λ2/λ3.
            let qa = a23 * (w0 * w0 + 1.0 - 2.0 * b12 * w0) - a12;
            let qb = a23 * (2.0 * w0 * w1 - 2.0 * b12 * w1) + 2.0 * a12 * b23;
            let qc = a23 * w1 * w1 - a12;
            let (taus, n_taus) = real_quadratic_roots(qa, qb, qc);
            for &tau in &taus[..n_taus] {
                if tau <= 0.0 {
                    continue;
                }
                let den = tau * tau - 2.0 * b23 * tau + 1.0;
                if den <= 0.0 {
                    continue;
                }
                let l3 = (a23 / den).sqrt();
                let l2 = tau * l3;
                let l1 = w0 * l2 + w1 * l3;
                if l1 <= 0.0 {
                    continue;
                }
                let l = refine_depths([l1, l2, l3], [a12, a13, a23], [b12, b13, b23]);
                if let Some(pose) = pose_from_depths(&l, &y, x)
                    && n_out < out.len()
                {
                    out[n_out] = pose;
                    n_out += 1;
                }
            }
        }
        if n_out > 0 {
            break; // one degenerate member holds all real solutions
        }
    }
    (out, n_out)
}

/// The two eigenvalues of largest magnitude of the symmetric `D₀` (singular: its third
/// eigenvalue is zero) and their unit eigenvectors, or `None` when they have the same
/// sign (complex lines). Closed form (the characteristic polynomial is `λ(λ² − tr λ + m)`,
/// the eigenvectors are cross products of rows of `D₀ − λI`, as in Lambda Twist), with
/// the general symmetric eigen-decomposition as the fallback when a cross product is
/// ill-conditioned (repeated eigenvalues).
fn line_pair_eigen(d0: &Matrix3<f64>) -> Option<(f64, f64, Vector3<f64>, Vector3<f64>)> {
    let tr = d0.trace();
    let m = d0[(0, 0)] * d0[(1, 1)] - d0[(0, 1)] * d0[(1, 0)] + d0[(0, 0)] * d0[(2, 2)]
        - d0[(0, 2)] * d0[(2, 0)]
        + d0[(1, 1)] * d0[(2, 2)]
        - d0[(1, 2)] * d0[(2, 1)];
    let scale = d0.norm();
    // Opposite signs ⇔ m < 0; the eigenvalues are (tr ± √(tr² − 4m)) / 2. Near m = 0 the
    // sign is decided by the general decomposition.
    if m >= 0.0 {
        return if m < 1e-10 * scale * scale {
            fallback_eigen(d0)
        } else {
            None
        };
    }
    let sq = (tr * tr - 4.0 * m).sqrt();
    let (la, lb) = if tr >= 0.0 {
        let big = 0.5 * (tr + sq);
        (big, m / big)
    } else {
        let big = 0.5 * (tr - sq);
        (big, m / big)
    };
    let ev = |l: f64| -> Option<Vector3<f64>> {
        let a = d0 - Matrix3::identity() * l;
        let (r0, r1, r2) = (
            a.row(0).transpose(),
            a.row(1).transpose(),
            a.row(2).transpose(),
        );
        let c = [r0.cross(&r1), r0.cross(&r2), r1.cross(&r2)];
        let (best, n2) = c
            .iter()
            .map(|v| (v, v.norm_squared()))
            .fold((&c[0], -1.0), |acc, x| if x.1 > acc.1 { x } else { acc });
        (n2 > (1e-10 * scale * scale).powi(2)).then(|| best / n2.sqrt())
    };
    match (ev(la), ev(lb)) {
        (Some(e1), Some(e2)) => Some((la, lb, e1, e2)),
        _ => fallback_eigen(d0),
    }
}

/// [`line_pair_eigen`] by the general symmetric eigen-decomposition.
fn fallback_eigen(d0: &Matrix3<f64>) -> Option<(f64, f64, Vector3<f64>, Vector3<f64>)> {
    let eig = SymmetricEigen::new(*d0);
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&a, &b| {
        eig.eigenvalues[b]
            .abs()
            .total_cmp(&eig.eigenvalues[a].abs())
    });
    let (s1, s2) = (eig.eigenvalues[idx[0]], eig.eigenvalues[idx[1]]);
    if s1 * s2 >= 0.0 {
        return None;
    }
    let e1 = eig.eigenvectors.column(idx[0]).into_owned();
    let e2 = eig.eigenvectors.column(idx[1]).into_owned();
    Some((s1, s2, e1, e2))
}

fn adjugate(m: &Matrix3<f64>) -> Matrix3<f64> {
    let c = |r0: usize, r1: usize, c0: usize, c1: usize| {
        m[(r0, c0)] * m[(r1, c1)] - m[(r0, c1)] * m[(r1, c0)]
    };
    Matrix3::new(
        c(1, 2, 1, 2),
        -c(0, 2, 1, 2),
        c(0, 1, 1, 2),
        -c(1, 2, 0, 2),
        c(0, 2, 0, 2),
        -c(0, 1, 0, 2),
        c(1, 2, 0, 1),
        -c(0, 2, 0, 1),
        c(0, 1, 0, 1),
    )
}

/// Real roots of `a x² + b x + c` (a linear equation when `a` vanishes): the first `n`.
fn real_quadratic_roots(a: f64, b: f64, c: f64) -> ([f64; 2], usize) {
    let scale = a.abs().max(b.abs()).max(c.abs());
    if scale == 0.0 {
        return ([0.0; 2], 0);
    }
    if a.abs() < 1e-14 * scale {
        return if b.abs() > 0.0 {
            ([-c / b, 0.0], 1)
        } else {
            ([0.0; 2], 0)
        };
    }
    let disc = b * b - 4.0 * a * c;
    if disc < 0.0 {
        return ([0.0; 2], 0);
    }
    let sq = disc.sqrt();
    let q = -0.5 * (b + b.signum() * sq);
    if q == 0.0 {
        return ([0.0; 2], 1);
    }
    ([q / a, c / q], 2)
}

/// Real roots of a cubic, the largest first, each polished by Newton's method: the
/// first `n`.
fn real_cubic_roots(a: f64, b: f64, c: f64, d: f64) -> ([f64; 3], usize) {
    let scale = a.abs().max(b.abs()).max(c.abs()).max(d.abs());
    if scale == 0.0 {
        return ([0.0; 3], 0);
    }
    if a.abs() < 1e-14 * scale {
        let (r, n) = real_quadratic_roots(b, c, d);
        return ([r[0], r[1], 0.0], n);
    }
    let (p2, p1, p0) = (b / a, c / a, d / a);
    // Depressed cubic t³ + p t + q with x = t − p2/3.
    let shift = p2 / 3.0;
    let p = p1 - p2 * p2 / 3.0;
    let q = 2.0 * p2 * p2 * p2 / 27.0 - p2 * p1 / 3.0 + p0;
    let disc = q * q / 4.0 + p * p * p / 27.0;
    let (mut all, n) = if disc > 0.0 {
        let s = disc.sqrt();
        (
            [
                (-q / 2.0 + s).cbrt() + (-q / 2.0 - s).cbrt() - shift,
                0.0,
                0.0,
            ],
            1,
        )
    } else if p.abs() < 1e-300 {
        ([-shift, 0.0, 0.0], 1)
    } else {
        let r = (-p / 3.0).sqrt();
        let phi = ((3.0 * q) / (2.0 * p * r)).clamp(-1.0, 1.0).acos() / 3.0;
        (
            [0, 1, 2].map(|k| {
                2.0 * r * (phi - 2.0 * std::f64::consts::PI * k as f64 / 3.0).cos() - shift
            }),
            3,
        )
    };
    let roots = &mut all[..n];
    for r in roots.iter_mut() {
        for _ in 0..3 {
            let f = ((a * *r + b) * *r + c) * *r + d;
            let df = (3.0 * a * *r + 2.0 * b) * *r + c;
            if df.abs() < 1e-300 {
                break;
            }
            *r -= f / df;
        }
    }
    roots.sort_by(|x, y| y.total_cmp(x));
    (all, n)
}

/// Gauss-Newton on the three distance equations in the depths (the paper's refinement).
fn refine_depths(mut l: [f64; 3], a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    let [a12, a13, a23] = a;
    let [b12, b13, b23] = b;
    for _ in 0..3 {
        let [l1, l2, l3] = l;
        let r = Vector3::new(
            l1 * l1 + l2 * l2 - 2.0 * b12 * l1 * l2 - a12,
            l1 * l1 + l3 * l3 - 2.0 * b13 * l1 * l3 - a13,
            l2 * l2 + l3 * l3 - 2.0 * b23 * l2 * l3 - a23,
        );
        if r.norm() < 1e-15 * a12.max(a13).max(a23) {
            break;
        }
        let j = Matrix3::new(
            2.0 * l1 - 2.0 * b12 * l2,
            2.0 * l2 - 2.0 * b12 * l1,
            0.0,
            2.0 * l1 - 2.0 * b13 * l3,
            0.0,
            2.0 * l3 - 2.0 * b13 * l1,
            0.0,
            2.0 * l2 - 2.0 * b23 * l3,
            2.0 * l3 - 2.0 * b23 * l2,
        );
        let Some(inv) = j.try_inverse() else { break };
        let dl = inv * r;
        let next = [l1 - dl.x, l2 - dl.y, l3 - dl.z];
        if next.iter().any(|v| !v.is_finite() || *v <= 0.0) {
            break;
        }
        l = next;
    }
    l
}

fn pose_from_depths(
    l: &[f64; 3],
    y: &[Vector3<f64>; 3],
    x: &[Vector3<f64>; 3],
) -> Option<CameraFromModel> {
    let c = [y[0] * l[0], y[1] * l[1], y[2] * l[2]];
    let dx1 = x[0] - x[1];
    let dx2 = x[0] - x[2];
    let dy1 = c[0] - c[1];
    let dy2 = c[0] - c[2];
    let xm = Matrix3::from_columns(&[dx1, dx2, dx1.cross(&dx2)]);
    let ym = Matrix3::from_columns(&[dy1, dy2, dy1.cross(&dy2)]);
    let r = ym * xm.try_inverse()?;
    let t = c[0] - r * x[0];
    (r.iter().all(|v| v.is_finite()) && t.iter().all(|v| v.is_finite()))
        .then_some(CameraFromModel::new(r, t))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::rotation_from_vector;

    #[test]
    fn recovers_a_known_pose() {
        let r = rotation_from_vector(&Vector3::new(0.3, -0.5, 0.2));
        let t = Vector3::new(0.1, -0.05, 1.0);
        let x = [
            Vector3::new(0.1, 0.2, -0.1),
            Vector3::new(-0.2, 0.1, 0.05),
            Vector3::new(0.05, -0.2, 0.1),
        ];
        let m = x.map(|p| {
            let c = r * p + t;
            Vector2::new(c.x / c.z, c.y / c.z)
        });
        let sols = p3p(&x, &m);
        assert!(!sols.is_empty());
        let best = sols
            .iter()
            .map(|s| (s.rotation - r).norm() + (s.translation - t).norm())
            .fold(f64::INFINITY, f64::min);
        assert!(best < 1e-9, "best {best}, {} solutions", sols.len());
    }
}
