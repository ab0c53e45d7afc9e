//! EPnP: Lepetit, Moreno-Noguer and Fua, "EPnP: An Accurate O(n) Solution to the PnP
//! Problem", IJCV 81(2), 2009. Implemented from the paper.
//!
//! The model points are written as barycentric combinations of four control points
//! (three for planar sets, Sec. 3.4 of the paper) placed on the data's principal axes;
//! the camera-frame control points lie in the null space of `MᵀM` (`M` is 2n×12); the
//! null-space weights β come from the inter-control-point distances in the four cases
//! N = 1…4 of Sec. 3.3 (N = 4 by the paper's linearisation of the β₁ products), each
//! refined by Gauss-Newton on the distance constraints (Sec. 3.5). The sign is fixed by
//! putting the points in front of the camera, and the pose comes from the
//! camera/model point pairs by the SVD absolute orientation with the reflection guard of
//! Umeyama (1991). Among the cases the one with the lowest reprojection error wins.
//!
//! Inputs are normalised image coordinates (`K⁻¹ · pixel`, undistorted), so the
//! arithmetic is scale-free; all of it is in `f64`.

use nalgebra::{DMatrix, DVector, Matrix3, SymmetricEigen, Vector2, Vector3};

use crate::camera::CameraFromModel;

/// Ratio λ₃/λ₁ of the principal variances below which the set is treated as planar
/// only (the general path's fourth control point would be degenerate).
const PLANAR_RATIO: f64 = 1e-10;
/// Ratio below which both the planar and the general path run and the better wins.
const NEAR_PLANAR_RATIO: f64 = 1e-3;

/// EPnP on `n ≥ 4` model points and their normalised image coordinates. Returns `None`
/// when the configuration is degenerate (coincident or collinear points, non-finite
/// arithmetic). The result is the closed-form estimate, without iterative refinement.
pub fn epnp(points_3d: &[Vector3<f64>], normalised: &[Vector2<f64>]) -> Option<CameraFromModel> {
    let n = points_3d.len();
    if n < 4 || normalised.len() != n {
        return None;
    }
    let nf = n as f64;
    let centroid = points_3d.iter().fold(Vector3::zeros(), |a, p| a + p) / nf;
    let mut cov = Matrix3::zeros();
    for p in points_3d {
        let d = p - centroid;
        cov += d * d.transpose();
    }
    let eig = SymmetricEigen::new(cov);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let lam: [f64; 3] = order.map(|i| eig.eigenvalues[i].max(0.0));
    let axes: [Vector3<f64>; 3] = order.map(|i| eig.eigenvectors.column(i).into_owned());
    if lam[0] <= 0.0 || lam[1] <= lam[0] * PLANAR_RATIO {
        return None; // coincident or collinear
    }
    let ratio = lam[2] / lam[0];
    let mut best: Option<(f64, CameraFromModel)> = None;
    let mut consider = |pose: Option<CameraFromModel>| {
        if let Some(pose) = pose {
            let err = reprojection_sq_sum(&pose, points_3d, normalised);
            if err.is_finite() && best.as_ref().is_none_or(|(e, _)| err < *e) {
                best = Some((err, pose));
            }
        }
    };
    if ratio > PLANAR_RATIO {
        let controls: Vec<Vector3<f64>> = std::iter::once(centroid)
            .chain((0..3).map(|j| centroid + axes[j] * (lam[j] / nf).sqrt()))
            .collect();
        for pose in solve_with_controls(points_3d, normalised, &controls) {
            consider(Some(pose));
        }
    }
    if ratio < NEAR_PLANAR_RATIO {
        let controls: Vec<Vector3<f64>> = std::iter::once(centroid)
            .chain((0..2).map(|j| centroid + axes[j] * (lam[j] / nf).sqrt()))
            .collect();
        for pose in solve_with_controls(points_3d, normalised, &controls) {
            consider(Some(pose));
        }
    }
    best.map(|(_, p)| p)
}

/// Sum of squared reprojection errors in normalised coordinates (points behind the
/// camera cost a large constant).
pub(crate) fn reprojection_sq_sum(
    pose: &CameraFromModel,
    points_3d: &[Vector3<f64>],
    normalised: &[Vector2<f64>],
) -> f64 {
    points_3d
        .iter()
        .zip(normalised)
        .map(|(p, m)| {
            let x = pose.transform(p);
            if x.z <= 0.0 {
                1e6
            } else {
                (x.x / x.z - m.x).powi(2) + (x.y / x.z - m.y).powi(2)
            }
        })
        .sum()
}

/// Barycentric coordinates of every point with respect to the control points (4 for
/// the general case, 3 for the planar case, where the points are projected on the
/// plane of the first two principal axes).
fn barycentric(points_3d: &[Vector3<f64>], controls: &[Vector3<f64>]) -> Option<Vec<[f64; 4]>> {
    let c0 = controls[0];
    let nc = controls.len();
    let mut out = Vec::with_capacity(points_3d.len());
    if nc == 4 {
        let basis = Matrix3::from_columns(&[controls[1] - c0, controls[2] - c0, controls[3] - c0]);
        let inv = basis.try_inverse()?;
        for p in points_3d {
            let a = inv * (p - c0);
            out.push([1.0 - a.x - a.y - a.z, a.x, a.y, a.z]);
        }
    } else {
        let e1 = controls[1] - c0;
        let e2 = controls[2] - c0;
        let (n1, n2) = (e1.norm_squared(), e2.norm_squared());
        for p in points_3d {
            let d = p - c0;
            let (a1, a2) = (d.dot(&e1) / n1, d.dot(&e2) / n2);
            out.push([1.0 - a1 - a2, a1, a2, 0.0]);
        }
    }
    Some(out)
}

/// All β cases for one set of control points; returns the candidate poses.
fn solve_with_controls(
    points_3d: &[Vector3<f64>],
    normalised: &[Vector2<f64>],
    controls: &[Vector3<f64>],
) -> Vec<CameraFromModel> {
    let nc = controls.len();
    let dim = 3 * nc;
    let Some(alphas) = barycentric(points_3d, controls) else {
        return Vec::new();
    };
    // MᵀM accumulated row by row (M is 2n × 3nc).
    let mut mtm = DMatrix::<f64>::zeros(dim, dim);
    let mut row = vec![0.0; dim];
    for (a, m) in alphas.iter().zip(normalised) {
        for (coord, obs) in [(0usize, m.x), (1usize, m.y)] {
            row.iter_mut().for_each(|v| *v = 0.0);
            for j in 0..nc {
                row[3 * j + coord] = a[j];
                row[3 * j + 2] = -a[j] * obs;
            }
            for r in 0..dim {
                if row[r] == 0.0 {
                    continue;
                }
                for c in 0..dim {
                    mtm[(r, c)] += row[r] * row[c];
                }
            }
        }
    }
    let eig = SymmetricEigen::new(mtm);
    let mut order: Vec<usize> = (0..dim).collect();
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let n_null = if nc == 4 { 4 } else { 3 };
    let null: Vec<DVector<f64>> = order[..n_null]
        .iter()
        .map(|&i| eig.eigenvectors.column(i).into_owned())
        .collect();

    // Distance constraints between control points.
    let pairs: Vec<(usize, usize)> = (0..nc)
        .flat_map(|a| ((a + 1)..nc).map(move |b| (a, b)))
        .collect();
    let rho: Vec<f64> = pairs
        .iter()
        .map(|&(a, b)| (controls[a] - controls[b]).norm_squared())
        .collect();
    let diff = |k: usize, (a, b): (usize, usize)| -> Vector3<f64> {
        let v = &null[k];
        Vector3::new(
            v[3 * a] - v[3 * b],
            v[3 * a + 1] - v[3 * b + 1],
            v[3 * a + 2] - v[3 * b + 2],
        )
    };
    // d[p][k]: difference vector of pair p in null vector k.
    let d: Vec<Vec<Vector3<f64>>> = pairs
        .iter()
        .map(|&pr| (0..n_null).map(|k| diff(k, pr)).collect())
        .collect();

    let mut poses = Vec::with_capacity(n_null);
    for case in 1..=n_null {
        let Some(beta0) = initial_betas(case, &d, &rho) else {
            continue;
        };
        let beta = gauss_newton_betas(beta0, &d, &rho);
        if let Some(pose) = pose_from_betas(&beta, &null, &alphas, points_3d, nc) {
            poses.push(pose);
        }
    }
    poses
}

/// The closed-form β of case `n` (Sec. 3.3): linear least squares on the products of β.
fn initial_betas(n: usize, d: &[Vec<Vector3<f64>>], rho: &[f64]) -> Option<Vec<f64>> {
    let np = rho.len();
    match n {
        1 => {
            let (mut num, mut den) = (0.0, 0.0);
            for p in 0..np {
                let l = d[p][0].norm();
                num += l * rho[p].sqrt();
                den += l * l;
            }
            (den > 0.0).then(|| vec![num / den])
        }
        2 => {
            // [β11, β12, β22]
            let l = DMatrix::from_fn(np, 3, |p, c| match c {
                0 => d[p][0].dot(&d[p][0]),
                1 => 2.0 * d[p][0].dot(&d[p][1]),
                _ => d[p][1].dot(&d[p][1]),
            });
            let x = lstsq(l, rho)?;
            let b1 = x[0].abs().sqrt();
            let b2 = x[2].abs().sqrt() * x[1].signum();
            Some(vec![b1, b2])
        }
        3 if d[0].len() == 4 => {
            // [β11, β12, β13, β22, β23, β33]
            let idx = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)];
            let l = DMatrix::from_fn(np, 6, |p, c| {
                let (i, j) = idx[c];
                let f = if i == j { 1.0 } else { 2.0 };
                f * d[p][i].dot(&d[p][j])
            });
            let x = lstsq(l, rho)?;
            let b1 = x[0].abs().sqrt();
            Some(vec![
                b1,
                x[3].abs().sqrt() * x[1].signum(),
                x[5].abs().sqrt() * x[2].signum(),
            ])
        }
        _ => {
            // Linearisation on the products with β1 only: [β11, β12, …, β1n].
            let k = d[0].len();
            let l = DMatrix::from_fn(np, k, |p, c| {
                let f = if c == 0 { 1.0 } else { 2.0 };
                f * d[p][0].dot(&d[p][c])
            });
            let x = lstsq(l, rho)?;
            let b1 = x[0].abs().sqrt();
            if b1 == 0.0 {
                return None;
            }
            Some(
                (0..k)
                    .map(|c| if c == 0 { b1 } else { x[c] / b1 })
                    .collect(),
            )
        }
    }
}

/// Least squares by SVD (rank-robust).
fn lstsq(l: DMatrix<f64>, rho: &[f64]) -> Option<DVector<f64>> {
    let b = DVector::from_column_slice(rho);
    let svd = l.svd(true, true);
    let x = svd.solve(&b, 1e-12).ok()?;
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// Gauss-Newton on the distance constraints `‖Σ βk dk‖² = ρ` (Sec. 3.5).
fn gauss_newton_betas(mut beta: Vec<f64>, d: &[Vec<Vector3<f64>>], rho: &[f64]) -> Vec<f64> {
    let k = beta.len();
    for _ in 0..10 {
        let mut jtj = DMatrix::<f64>::zeros(k, k);
        let mut jtr = DVector::<f64>::zeros(k);
        let mut cost = 0.0;
        for p in 0..rho.len() {
            let v = (0..k).fold(Vector3::zeros(), |acc, i| acc + d[p][i] * beta[i]);
            let r = v.norm_squared() - rho[p];
            cost += r * r;
            let j: Vec<f64> = (0..k).map(|i| 2.0 * v.dot(&d[p][i])).collect();
            for a in 0..k {
                jtr[a] += j[a] * r;
                for b in 0..k {
                    jtj[(a, b)] += j[a] * j[b];
                }
            }
        }
        if cost < 1e-30 {
            break;
        }
        let Some(delta) = jtj
            .clone()
            .cholesky()
            .map(|c| c.solve(&jtr))
            .or_else(|| jtj.svd(true, true).solve(&jtr, 1e-14).ok())
        else {
            break;
        };
        if !delta.iter().all(|v| v.is_finite()) {
            break;
        }
        for i in 0..k {
            beta[i] -= delta[i];
        }
        if delta.norm() < 1e-15 * (1.0 + beta.iter().map(|b| b * b).sum::<f64>().sqrt()) {
            break;
        }
    }
    beta
}

/// Camera-frame control points from β, the sign fix, then the absolute orientation.
fn pose_from_betas(
    beta: &[f64],
    null: &[DVector<f64>],
    alphas: &[[f64; 4]],
    points_3d: &[Vector3<f64>],
    nc: usize,
) -> Option<CameraFromModel> {
    let mut cc = [Vector3::zeros(); 4];
    for (j, c) in cc.iter_mut().enumerate().take(nc) {
        for (k, b) in beta.iter().enumerate() {
            *c += Vector3::new(null[k][3 * j], null[k][3 * j + 1], null[k][3 * j + 2]) * *b;
        }
    }
    let mut pc: Vec<Vector3<f64>> = alphas
        .iter()
        .map(|a| (0..nc).fold(Vector3::zeros(), |acc, j| acc + cc[j] * a[j]))
        .collect();
    let mean_z = pc.iter().map(|p| p.z).sum::<f64>();
    if mean_z < 0.0 {
        pc.iter_mut().for_each(|p| *p = -*p);
    }
    absolute_orientation(points_3d, &pc)
}

/// Rotation and translation with `camera ≈ R · model + t` in the least-squares sense
/// (SVD of the cross-covariance, determinant guard against reflections, Umeyama 1991).
pub(crate) fn absolute_orientation(
    model: &[Vector3<f64>],
    camera: &[Vector3<f64>],
) -> Option<CameraFromModel> {
    let n = model.len() as f64;
    let cm = model.iter().fold(Vector3::zeros(), |a, p| a + p) / n;
    let cc = camera.iter().fold(Vector3::zeros(), |a, p| a + p) / n;
    let mut h = Matrix3::zeros();
    for (m, c) in model.iter().zip(camera) {
        h += (c - cc) * (m - cm).transpose();
    }
    let svd = h.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let mut s = Matrix3::identity();
    if (u * vt).determinant() < 0.0 {
        s[(2, 2)] = -1.0;
    }
    let r = u * s * vt;
    let t = cc - r * cm;
    (r.iter().all(|v| v.is_finite()) && t.iter().all(|v| v.is_finite()))
        .then_some(CameraFromModel::new(r, t))
}
