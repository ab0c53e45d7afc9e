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
//!
//! Everything is fixed-size (no heap allocation per call): `MᵀM` is accumulated from
//! per-point sums of `ααᵀ` weighted by `1, u, v, u² + v²` without building `M`, and the
//! camera points are affine in the model points (`c = c₀ + D B (p − c̄)`), so the
//! cross-covariance of the absolute orientation is `D B Σ`, with `Σ` the model
//! scatter matrix already computed for the control points.

use nalgebra::{Matrix3, Matrix4, SMatrix, SVector, SymmetricEigen, Vector2, Vector3, Vector4};

use crate::camera::CameraFromModel;

/// Ratio λ₃/λ₁ of the principal variances below which the set is treated as planar
/// only (the general path's fourth control point would be degenerate).
const PLANAR_RATIO: f64 = 1e-10;
/// Ratio below which both the planar and the general path run and the better wins.
const NEAR_PLANAR_RATIO: f64 = 1e-3;

/// The control-point pairs `(a, b)`, `a < b`, in the order of the distance constraints
/// (the first three are the planar case's pairs).
const PAIRS: [(usize, usize); 6] = [(0, 1), (0, 2), (1, 2), (0, 3), (1, 3), (2, 3)];

/// EPnP on `n ≥ 4` model points and their normalised image coordinates. Returns `None`
/// when the configuration is degenerate (coincident or collinear points, non-finite
/// arithmetic). From five points on the result is the closed-form estimate, without
/// iterative refinement.
///
/// Exactly four points leave EPnP a four-dimensional null space that its three β cases
/// do not span: plain EPnP returned a wrong pose on 457 of 1,000 noise-free four-point
/// problems. Four points therefore go to [`four_points`] (P3P, disambiguated by the
/// fourth point, then Levenberg-Marquardt), which is exact on noise-free input.
pub fn epnp(points_3d: &[Vector3<f64>], normalised: &[Vector2<f64>]) -> Option<CameraFromModel> {
    let n = points_3d.len();
    if n < 4 || normalised.len() != n {
        return None;
    }
    if n == 4 {
        return four_points(points_3d, normalised);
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
    let mut consider = |pose: CameraFromModel| {
        let err = reprojection_sq_sum(&pose, points_3d, normalised);
        if err.is_finite() && best.as_ref().is_none_or(|(e, _)| err < *e) {
            best = Some((err, pose));
        }
    };
    let mut controls = [centroid; 4];
    for j in 0..3 {
        controls[j + 1] = centroid + axes[j] * (lam[j] / nf).sqrt();
    }
    let input = Input {
        points_3d,
        normalised,
        centroid,
        cov: &cov,
    };
    if ratio > PLANAR_RATIO {
        solve_with_controls(&input, &controls, 4, &mut consider);
    }
    if ratio < NEAR_PLANAR_RATIO {
        solve_with_controls(&input, &controls, 3, &mut consider);
    }
    best.map(|(_, p)| p)
}

/// The pose of four correspondences: the P3P solutions of each of the four triples
/// (Lambda Twist, [`crate::p3p`]), the one with the lowest reprojection error over all
/// four points kept and refined by Levenberg-Marquardt on them. `None` when no triple
/// gives a solution in front of the camera (collinear or coincident points).
pub fn four_points(
    points_3d: &[Vector3<f64>],
    normalised: &[Vector2<f64>],
) -> Option<CameraFromModel> {
    if points_3d.len() != 4 || normalised.len() != 4 {
        return None;
    }
    let mut best: Option<(f64, CameraFromModel)> = None;
    for skip in 0..4 {
        let idx: Vec<usize> = (0..4).filter(|&i| i != skip).collect();
        let x = [points_3d[idx[0]], points_3d[idx[1]], points_3d[idx[2]]];
        let y = [normalised[idx[0]], normalised[idx[1]], normalised[idx[2]]];
        let (sols, k) = crate::p3p::p3p_fixed(&x, &y);
        for pose in &sols[..k] {
            let err = reprojection_sq_sum(pose, points_3d, normalised);
            if err.is_finite() && best.as_ref().is_none_or(|(e, _)| err < *e) {
                best = Some((err, *pose));
            }
        }
    }
    let (_, pose) = best?;
    // Unit pixel scale: the cost is the normalised one, which only rescales LM's.
    let unit = crate::refine::PixelScale {
        fx: 1.0,
        skew: 0.0,
        fy: 1.0,
    };
    Some(crate::refine::refine_lm(
        &pose, &unit, points_3d, normalised, 10,
    ))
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

/// The correspondences and their first and second moments.
struct Input<'a> {
    points_3d: &'a [Vector3<f64>],
    normalised: &'a [Vector2<f64>],
    centroid: Vector3<f64>,
    /// Scatter matrix `Σ (p − c̄)(p − c̄)ᵀ`.
    cov: &'a Matrix3<f64>,
}

/// `B` with `(α₁, α₂, α₃) = B (p − c₀)` (barycentric coordinates, `α₀ = 1 − Σ αⱼ`) for 4
/// control points, or for 3 (the planar case: the points are projected on the plane of
/// the first two principal axes, `α₃ = 0`).
fn barycentric_map(controls: &[Vector3<f64>; 4], nc: usize) -> Option<Matrix3<f64>> {
    let c0 = controls[0];
    if nc == 4 {
        Matrix3::from_columns(&[controls[1] - c0, controls[2] - c0, controls[3] - c0]).try_inverse()
    } else {
        let e1 = controls[1] - c0;
        let e2 = controls[2] - c0;
        let (n1, n2) = (e1.norm_squared(), e2.norm_squared());
        Some(Matrix3::from_rows(&[
            (e1 / n1).transpose(),
            (e2 / n2).transpose(),
            Vector3::zeros().transpose(),
        ]))
    }
}

/// `MᵀM` (3nc × 3nc) accumulated from the correspondences without building `M`: the
/// 3×3 block `(j, k)` is `Σ αⱼαₖ [[1, 0, −u], [0, 1, −v], [−u, −v, u² + v²]]`.
fn accumulate_mtm<const D: usize>(
    input: &Input<'_>,
    b: &Matrix3<f64>,
    c0: &Vector3<f64>,
    nc: usize,
) -> SMatrix<f64, D, D> {
    // s[w][j][k]: Σ αⱼαₖ·w with w ∈ {1, u, v, u² + v²} (upper triangle only).
    let mut s = [[[0.0f64; 4]; 4]; 4];
    for (p, m) in input.points_3d.iter().zip(input.normalised) {
        let a3 = b * (p - c0);
        let a = [1.0 - a3.x - a3.y - a3.z, a3.x, a3.y, a3.z];
        let w = [1.0, m.x, m.y, m.x * m.x + m.y * m.y];
        for j in 0..nc {
            for k in j..nc {
                let ajk = a[j] * a[k];
                for (sw, ww) in s.iter_mut().zip(w) {
                    sw[j][k] += ajk * ww;
                }
            }
        }
    }
    let mut mtm = SMatrix::<f64, D, D>::zeros();
    for j in 0..nc {
        for k in 0..nc {
            let (lo, hi) = if j <= k { (j, k) } else { (k, j) };
            let (one, u, v, w) = (s[0][lo][hi], s[1][lo][hi], s[2][lo][hi], s[3][lo][hi]);
            let (r, c) = (3 * j, 3 * k);
            mtm[(r, c)] = one;
            mtm[(r + 1, c + 1)] = one;
            mtm[(r, c + 2)] = -u;
            mtm[(r + 2, c)] = -u;
            mtm[(r + 1, c + 2)] = -v;
            mtm[(r + 2, c + 1)] = -v;
            mtm[(r + 2, c + 2)] = w;
        }
    }
    mtm
}

/// The `n_null` eigenvectors of the smallest eigenvalues, as `null[k][j]`: control point
/// `j` of null vector `k`.
fn smallest_eigenvectors<const D: usize>(
    values: &SVector<f64, D>,
    vectors: &SMatrix<f64, D, D>,
    nc: usize,
    n_null: usize,
) -> [[Vector3<f64>; 4]; 4] {
    let mut order = [0usize; 12];
    for (i, o) in order.iter_mut().enumerate().take(D) {
        *o = i;
    }
    order[..D].sort_by(|&a, &b| values[a].total_cmp(&values[b]));
    let mut null = [[Vector3::zeros(); 4]; 4];
    for (nk, &i) in null.iter_mut().zip(&order[..n_null]) {
        for (j, c) in nk.iter_mut().enumerate().take(nc) {
            *c = Vector3::new(
                vectors[(3 * j, i)],
                vectors[(3 * j + 1, i)],
                vectors[(3 * j + 2, i)],
            );
        }
    }
    null
}

/// All β cases for one set of `nc` control points; each candidate pose goes to `consider`.
fn solve_with_controls(
    input: &Input<'_>,
    controls: &[Vector3<f64>; 4],
    nc: usize,
    consider: &mut impl FnMut(CameraFromModel),
) {
    let c0 = controls[0];
    let Some(b) = barycentric_map(controls, nc) else {
        return;
    };
    let n_null = if nc == 4 { 4 } else { 3 };
    let null = if nc == 4 {
        let eig = SymmetricEigen::new(accumulate_mtm::<12>(input, &b, &c0, nc));
        smallest_eigenvectors(&eig.eigenvalues, &eig.eigenvectors, nc, n_null)
    } else {
        let eig = SymmetricEigen::new(accumulate_mtm::<9>(input, &b, &c0, nc));
        smallest_eigenvectors(&eig.eigenvalues, &eig.eigenvectors, nc, n_null)
    };

    // Distance constraints between control points; d[p][k]: difference vector of pair p
    // in null vector k.
    let np = if nc == 4 { 6 } else { 3 };
    let mut rho = [0.0; 6];
    let mut d = [[Vector3::zeros(); 4]; 6];
    for (p, &(a, bb)) in PAIRS.iter().enumerate().take(np) {
        rho[p] = (controls[a] - controls[bb]).norm_squared();
        for k in 0..n_null {
            d[p][k] = null[k][a] - null[k][bb];
        }
    }
    let betas = Betas {
        d: &d,
        rho: &rho,
        np,
        k: n_null,
    };
    for case in 1..=n_null {
        let Some((beta0, k)) = betas.initial(case) else {
            continue;
        };
        let beta = betas.gauss_newton(beta0, k);
        if let Some(pose) = pose_from_betas(&beta, &null, &b, input, nc) {
            consider(pose);
        }
    }
}

/// Linear least squares by SVD (rank-robust), `None` unless finite.
macro_rules! lstsq {
    ($l:expr, $rho:expr) => {{
        let svd = $l.svd(true, true);
        svd.solve(&$rho, 1e-12)
            .ok()
            .filter(|x| x.iter().all(|v| v.is_finite()))
    }};
}

/// The distance constraints `‖Σ βₖ dₚₖ‖² = ρₚ` over `np` pairs and `k` null vectors.
struct Betas<'a> {
    d: &'a [[Vector3<f64>; 4]; 6],
    rho: &'a [f64; 6],
    np: usize,
    k: usize,
}

impl Betas<'_> {
    /// The closed-form β of case `n` (Sec. 3.3): linear least squares on the products of
    /// β. Returns β (padded with zeros) and its length.
    fn initial(&self, n: usize) -> Option<(Vector4<f64>, usize)> {
        let (d, rho, np) = (self.d, self.rho, self.np);
        match n {
            1 => {
                let (mut num, mut den) = (0.0, 0.0);
                for p in 0..np {
                    let l = d[p][0].norm();
                    num += l * rho[p].sqrt();
                    den += l * l;
                }
                (den > 0.0).then(|| (Vector4::new(num / den, 0.0, 0.0, 0.0), 1))
            }
            2 => {
                // [β11, β12, β22]
                let f = |p: usize, c: usize| match c {
                    0 => d[p][0].dot(&d[p][0]),
                    1 => 2.0 * d[p][0].dot(&d[p][1]),
                    _ => d[p][1].dot(&d[p][1]),
                };
                let x = if np == 6 {
                    lstsq!(
                        SMatrix::<f64, 6, 3>::from_fn(f),
                        SVector::<f64, 6>::from(*rho)
                    )?
                } else {
                    lstsq!(
                        SMatrix::<f64, 3, 3>::from_fn(f),
                        Vector3::new(rho[0], rho[1], rho[2])
                    )?
                };
                let b1 = x[0].abs().sqrt();
                let b2 = x[2].abs().sqrt() * x[1].signum();
                Some((Vector4::new(b1, b2, 0.0, 0.0), 2))
            }
            3 if self.k == 4 => {
                // [β11, β12, β13, β22, β23, β33]
                let idx = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)];
                let l = SMatrix::<f64, 6, 6>::from_fn(|p, c| {
                    let (i, j) = idx[c];
                    let f = if i == j { 1.0 } else { 2.0 };
                    f * d[p][i].dot(&d[p][j])
                });
                let x = lstsq!(l, SVector::<f64, 6>::from(*rho))?;
                let b1 = x[0].abs().sqrt();
                Some((
                    Vector4::new(
                        b1,
                        x[3].abs().sqrt() * x[1].signum(),
                        x[5].abs().sqrt() * x[2].signum(),
                        0.0,
                    ),
                    3,
                ))
            }
            _ => {
                // Linearisation on the products with β1 only: [β11, β12, …, β1k].
                let k = self.k;
                let f = |p: usize, c: usize| {
                    let f = if c == 0 { 1.0 } else { 2.0 };
                    f * d[p][0].dot(&d[p][c])
                };
                let mut x = Vector4::zeros();
                if k == 4 {
                    x = lstsq!(
                        SMatrix::<f64, 6, 4>::from_fn(f),
                        SVector::<f64, 6>::from(*rho)
                    )?;
                } else {
                    let y = lstsq!(
                        SMatrix::<f64, 3, 3>::from_fn(f),
                        Vector3::new(rho[0], rho[1], rho[2])
                    )?;
                    x.fixed_rows_mut::<3>(0).copy_from(&y);
                }
                let b1 = x[0].abs().sqrt();
                if b1 == 0.0 {
                    return None;
                }
                let mut beta = Vector4::zeros();
                beta[0] = b1;
                for c in 1..k {
                    beta[c] = x[c] / b1;
                }
                Some((beta, k))
            }
        }
    }

    /// Gauss-Newton on the distance constraints `‖Σ βk dk‖² = ρ` (Sec. 3.5), on the first
    /// `k` entries of β (the normal equations are padded with an identity block, which
    /// leaves the others at zero).
    fn gauss_newton(&self, mut beta: Vector4<f64>, k: usize) -> Vector4<f64> {
        let (d, rho) = (self.d, self.rho);
        for _ in 0..10 {
            let mut jtj = Matrix4::<f64>::zeros();
            let mut jtr = Vector4::<f64>::zeros();
            let mut cost = 0.0;
            for p in 0..self.np {
                let v = (0..k).fold(Vector3::zeros(), |acc, i| acc + d[p][i] * beta[i]);
                let r = v.norm_squared() - rho[p];
                cost += r * r;
                let mut j = [0.0; 4];
                for i in 0..k {
                    j[i] = 2.0 * v.dot(&d[p][i]);
                }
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
            for i in k..4 {
                jtj[(i, i)] = 1.0;
            }
            let Some(delta) = jtj
                .cholesky()
                .map(|c| c.solve(&jtr))
                .or_else(|| jtj.svd(true, true).solve(&jtr, 1e-14).ok())
            else {
                break;
            };
            if !delta.iter().all(|v| v.is_finite()) {
                break;
            }
            beta -= delta;
            if delta.norm() < 1e-15 * (1.0 + beta.norm()) {
                break;
            }
        }
        beta
    }
}

/// Camera-frame control points from β, the sign fix, then the absolute orientation.
///
/// Every camera point is `cᵢ = c₀ + D B (pᵢ − c̄)` with `D = [c₁ − c₀, c₂ − c₀, c₃ − c₀]`
/// (the camera control points, `c₃ = c₀` in the planar case) and `c̄` the model centroid
/// (= the first control point), so their mean is `c₀` and their cross-covariance with
/// the model points is `D B Σ`.
fn pose_from_betas(
    beta: &Vector4<f64>,
    null: &[[Vector3<f64>; 4]; 4],
    b: &Matrix3<f64>,
    input: &Input<'_>,
    nc: usize,
) -> Option<CameraFromModel> {
    let mut cc = [Vector3::zeros(); 4];
    for (j, c) in cc.iter_mut().enumerate().take(nc) {
        for (k, bk) in beta.iter().enumerate() {
            *c += null[k][j] * *bk;
        }
    }
    let mut dm = Matrix3::zeros();
    for j in 1..nc {
        dm.set_column(j - 1, &(cc[j] - cc[0]));
    }
    let sign = if cc[0].z < 0.0 { -1.0 } else { 1.0 };
    let h = dm * b * input.cov * sign;
    orientation_from_cross_covariance(&h, &(cc[0] * sign), &input.centroid)
}

/// Rotation and translation with `camera ≈ R · model + t` in the least-squares sense
/// from the cross-covariance `H = Σ (cᵢ − c̄)(mᵢ − m̄)ᵀ` and the two centroids (SVD,
/// determinant guard against reflections, Umeyama 1991).
fn orientation_from_cross_covariance(
    h: &Matrix3<f64>,
    cc: &Vector3<f64>,
    cm: &Vector3<f64>,
) -> Option<CameraFromModel> {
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
