//! Levenberg-Marquardt refinement of the reprojection error (Levenberg 1944, Marquardt
//! 1963), on a left-multiplied rotation increment `R ← exp([ω]×) R`, `t ← t + δt`.
//!
//! Errors are measured in (undistorted) pixels: the normalised residual is mapped
//! through the upper 2×2 block of `K`, so the cost is the one RANSAC thresholds.

use nalgebra::{Matrix6, Vector2, Vector3, Vector6};

use crate::camera::{CameraFromModel, rotation_from_vector, skew};

/// The pixel-scaling part of `K`: `[[fx, s], [0, fy]]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PixelScale {
    /// Focal length along x, px.
    pub fx: f64,
    /// Skew, px.
    pub skew: f64,
    /// Focal length along y, px.
    pub fy: f64,
}

impl PixelScale {
    /// Pixel residual of a normalised residual.
    #[inline]
    pub fn apply(&self, d: Vector2<f64>) -> Vector2<f64> {
        Vector2::new(self.fx * d.x + self.skew * d.y, self.fy * d.y)
    }
}

/// Squared pixel reprojection error of one correspondence, `None` behind the camera.
#[inline]
pub fn squared_error_px(
    pose: &CameraFromModel,
    scale: &PixelScale,
    x_model: &Vector3<f64>,
    normalised: &Vector2<f64>,
) -> Option<f64> {
    let x = pose.transform(x_model);
    if x.z <= 0.0 {
        return None;
    }
    let d = Vector2::new(x.x / x.z - normalised.x, x.y / x.z - normalised.y);
    Some(scale.apply(d).norm_squared())
}

/// Root-mean-square pixel reprojection error over the given correspondences (points
/// behind the camera are skipped; `None` when none is in front).
pub fn rmse_px(
    pose: &CameraFromModel,
    scale: &PixelScale,
    points_3d: &[Vector3<f64>],
    normalised: &[Vector2<f64>],
) -> Option<f64> {
    let (mut sum, mut n) = (0.0, 0usize);
    for (p, m) in points_3d.iter().zip(normalised) {
        if let Some(e) = squared_error_px(pose, scale, p, m) {
            sum += e;
            n += 1;
        }
    }
    (n > 0).then(|| (sum / n as f64).sqrt())
}

fn cost(
    pose: &CameraFromModel,
    scale: &PixelScale,
    p3: &[Vector3<f64>],
    p2: &[Vector2<f64>],
) -> f64 {
    p3.iter()
        .zip(p2)
        .map(|(p, m)| squared_error_px(pose, scale, p, m).unwrap_or(1e12))
        .sum()
}

/// Refines `pose` by Levenberg-Marquardt on the summed squared pixel error; returns the
/// refined pose (never worse than the input).
pub fn refine_lm(
    pose: &CameraFromModel,
    scale: &PixelScale,
    points_3d: &[Vector3<f64>],
    normalised: &[Vector2<f64>],
    max_iterations: usize,
) -> CameraFromModel {
    let mut pose = *pose;
    let mut current = cost(&pose, scale, points_3d, normalised);
    let mut lambda = 1e-4;
    for _ in 0..max_iterations {
        let mut jtj = Matrix6::<f64>::zeros();
        let mut jtr = Vector6::<f64>::zeros();
        for (p, m) in points_3d.iter().zip(normalised) {
            let rp = pose.rotation * p;
            let x = rp + pose.translation;
            if x.z <= 1e-12 {
                continue;
            }
            let iz = 1.0 / x.z;
            let (u, v) = (x.x * iz, x.y * iz);
            let r = scale.apply(Vector2::new(u - m.x, v - m.y));
            // d(u, v)/dX
            let du = Vector3::new(iz, 0.0, -u * iz);
            let dv = Vector3::new(0.0, iz, -v * iz);
            let gx = du * scale.fx + dv * scale.skew;
            let gy = dv * scale.fy;
            // dX/dω = -[R p]×, dX/dt = I
            let minus_skew = -skew(&rp);
            for (g, res) in [(gx, r.x), (gy, r.y)] {
                let jw = minus_skew.transpose() * g;
                let j = Vector6::new(jw.x, jw.y, jw.z, g.x, g.y, g.z);
                jtj += j * j.transpose();
                jtr += j * res;
            }
        }
        let mut improved = false;
        for _ in 0..8 {
            let mut a = jtj;
            for i in 0..6 {
                a[(i, i)] += lambda * (jtj[(i, i)] + 1e-12);
            }
            let Some(delta) = a.cholesky().map(|c| c.solve(&(-jtr))) else {
                lambda *= 10.0;
                continue;
            };
            let omega = Vector3::new(delta[0], delta[1], delta[2]);
            let dt = Vector3::new(delta[3], delta[4], delta[5]);
            let cand = CameraFromModel::new(
                rotation_from_vector(&omega) * pose.rotation,
                pose.translation + dt,
            );
            let c = cost(&cand, scale, points_3d, normalised);
            if c.is_finite() && c <= current {
                let rel = (current - c) / current.max(1e-300);
                pose = cand;
                current = c;
                lambda = (lambda * 0.1).max(1e-12);
                improved = true;
                if rel < 1e-14 || delta.norm() < 1e-15 {
                    return orthonormalise(pose);
                }
                break;
            }
            lambda *= 10.0;
        }
        if !improved || current < 1e-28 {
            break;
        }
    }
    orthonormalise(pose)
}

/// Projects the rotation back onto SO(3) (SVD), removing accumulated round-off.
fn orthonormalise(pose: CameraFromModel) -> CameraFromModel {
    let svd = pose.rotation.svd(true, true);
    match (svd.u, svd.v_t) {
        (Some(u), Some(vt)) => {
            let r = u * vt;
            if r.determinant() > 0.0 {
                CameraFromModel::new(r, pose.translation)
            } else {
                pose
            }
        }
        _ => pose,
    }
}
