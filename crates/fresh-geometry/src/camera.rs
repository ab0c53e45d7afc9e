//! Pinhole camera with optional Brown-Conrady distortion, and poses named by direction.
//!
//! Conventions: a [`CameraFromModel`] maps model (object) coordinates to camera
//! coordinates, `x_cam = R · x_model + t`, the direction OpenCV's `solvePnP` and
//! PoseLib return. Quaternions are **scalar-first** `[w, x, y, z]` (the SPEED+ and
//! PoseLib order; SciPy's `as_quat` is scalar-last).

use nalgebra::{Matrix3, Vector2, Vector3};

use crate::error::{GeometryError, Result, check_finite};

/// Brown-Conrady lens distortion with OpenCV's rational radial term (its models of 4, 5
/// and 8 coefficients), applied to normalised points, never to images.
///
/// `x_d = x · ρ + 2 p1 x y + p2 (r² + 2 x²)`, `y_d = y · ρ + p1 (r² + 2 y²) + 2 p2 x y`
/// with `ρ = (1 + k1 r² + k2 r⁴ + k3 r⁶) / (1 + k4 r² + k5 r⁴ + k6 r⁶)` (Brown 1966,
/// "Decentering distortion of lenses"; the denominator is OpenCV's
/// `CALIB_RATIONAL_MODEL`, which the raw FRESH calibration uses).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BrownConrady {
    /// Radial coefficient of r².
    pub k1: f64,
    /// Radial coefficient of r⁴.
    pub k2: f64,
    /// Tangential coefficient p1.
    pub p1: f64,
    /// Tangential coefficient p2.
    pub p2: f64,
    /// Radial coefficient of r⁶.
    pub k3: f64,
    /// Rational denominator's coefficient of r².
    pub k4: f64,
    /// Rational denominator's coefficient of r⁴.
    pub k5: f64,
    /// Rational denominator's coefficient of r⁶.
    pub k6: f64,
}

impl BrownConrady {
    /// From OpenCV's coefficient order `[k1, k2, p1, p2, k3, k4, k5, k6]` (4, 5 or 8
    /// of them; missing ones are zero). The thin-prism and tilt terms of OpenCV's 12-
    /// and 14-coefficient models are refused.
    pub fn from_opencv(coefficients: &[f64]) -> Result<Self> {
        check_finite("distortion", coefficients)?;
        if coefficients.len() > 8 {
            return Err(crate::error::invalid(
                "distortion",
                format!("{} coefficients", coefficients.len()),
                "at most 8 (k1, k2, p1, p2, k3, k4, k5, k6) are supported: OpenCV's \
                 thin-prism and tilt terms are not",
            ));
        }
        let c = |i: usize| coefficients.get(i).copied().unwrap_or(0.0);
        Ok(Self {
            k1: c(0),
            k2: c(1),
            p1: c(2),
            p2: c(3),
            k3: c(4),
            k4: c(5),
            k5: c(6),
            k6: c(7),
        })
    }

    /// The radial factor `ρ(r²)`.
    #[inline]
    fn radial(&self, r2: f64) -> f64 {
        let num = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        let den = 1.0 + r2 * (self.k4 + r2 * (self.k5 + r2 * self.k6));
        num / den
    }

    /// True when every coefficient is zero.
    pub fn is_zero(&self) -> bool {
        *self == Self::default()
    }

    /// Distorts a normalised point.
    pub fn distort(&self, p: Vector2<f64>) -> Vector2<f64> {
        let (x, y) = (p.x, p.y);
        let r2 = x * x + y * y;
        let radial = self.radial(r2);
        Vector2::new(
            x * radial + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x),
            y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y,
        )
    }

    /// Inverts [`Self::distort`] by fixed-point iteration (20 rounds, enough for the
    /// moderate distortion of machine-vision lenses).
    pub fn undistort(&self, distorted: Vector2<f64>) -> Vector2<f64> {
        let mut p = distorted;
        for _ in 0..20 {
            let (x, y) = (p.x, p.y);
            let r2 = x * x + y * y;
            let radial = self.radial(r2);
            let dx = 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x);
            let dy = self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y;
            p = Vector2::new((distorted.x - dx) / radial, (distorted.y - dy) / radial);
        }
        p
    }
}

/// A pinhole camera `K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]` (pixels) with optional
/// distortion of points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PinholeCamera {
    k: Matrix3<f64>,
    k_inv: Matrix3<f64>,
    distortion: BrownConrady,
}

impl PinholeCamera {
    /// From a 3×3 intrinsic matrix; fails on a non-finite, singular or non-camera `K`.
    pub fn new(k: Matrix3<f64>) -> Result<Self> {
        Self::with_distortion(k, BrownConrady::default())
    }

    /// From a 3×3 intrinsic matrix and Brown-Conrady coefficients.
    pub fn with_distortion(k: Matrix3<f64>, distortion: BrownConrady) -> Result<Self> {
        check_finite("K", k.transpose().iter())?;
        let bad = |reason: String| Err(GeometryError::InvalidIntrinsics { reason });
        if k[(1, 0)] != 0.0 || k[(2, 0)] != 0.0 || k[(2, 1)] != 0.0 || k[(2, 2)] != 1.0 {
            return bad(format!(
                "the last row must be [0, 0, 1] and K[1,0] zero, got K[1,0]={}, last row [{}, {}, {}]",
                k[(1, 0)],
                k[(2, 0)],
                k[(2, 1)],
                k[(2, 2)]
            ));
        }
        if !(k[(0, 0)] > 0.0 && k[(1, 1)] > 0.0) {
            return bad(format!(
                "fx = {} and fy = {} must be positive (K is singular otherwise)",
                k[(0, 0)],
                k[(1, 1)]
            ));
        }
        let Some(k_inv) = k.try_inverse() else {
            return bad("K is singular".to_string());
        };
        Ok(Self {
            k,
            k_inv,
            distortion,
        })
    }

    /// The intrinsic matrix.
    pub fn k(&self) -> &Matrix3<f64> {
        &self.k
    }

    /// The distortion.
    pub fn distortion(&self) -> &BrownConrady {
        &self.distortion
    }

    /// Mean focal length in pixels, `(fx + fy) / 2`.
    pub fn mean_focal_px(&self) -> f64 {
        0.5 * (self.k[(0, 0)] + self.k[(1, 1)])
    }

    /// Pixel → undistorted normalised image coordinates (`z = 1` plane).
    pub fn normalise(&self, pixel: Vector2<f64>) -> Vector2<f64> {
        let h = self.k_inv * Vector3::new(pixel.x, pixel.y, 1.0);
        let p = Vector2::new(h.x / h.z, h.y / h.z);
        if self.distortion.is_zero() {
            p
        } else {
            self.distortion.undistort(p)
        }
    }

    /// Pixel → undistorted ("ideal") pixel: the point a distortion-free camera with the
    /// same `K` would see. RANSAC and refinement measure errors in these pixels.
    pub fn undistort_pixel(&self, pixel: Vector2<f64>) -> Vector2<f64> {
        if self.distortion.is_zero() {
            return pixel;
        }
        self.apply_k(self.normalise(pixel))
    }

    /// Normalised point → pixel through `K` only.
    pub fn apply_k(&self, p: Vector2<f64>) -> Vector2<f64> {
        let k = &self.k;
        Vector2::new(
            k[(0, 0)] * p.x + k[(0, 1)] * p.y + k[(0, 2)],
            k[(1, 1)] * p.y + k[(1, 2)],
        )
    }

    /// Projects a camera-frame point to (distorted) pixels; `None` behind the camera.
    pub fn project(&self, x_cam: Vector3<f64>) -> Option<Vector2<f64>> {
        if x_cam.z <= 0.0 {
            return None;
        }
        let p = Vector2::new(x_cam.x / x_cam.z, x_cam.y / x_cam.z);
        let p = if self.distortion.is_zero() {
            p
        } else {
            self.distortion.distort(p)
        };
        Some(self.apply_k(p))
    }
}

/// A rigid transform from the model (object) frame to the camera frame:
/// `x_cam = rotation · x_model + translation`. The translation is in the unit of the
/// model points (FRESH labels: millimetres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraFromModel {
    /// Rotation matrix (orthonormal, determinant +1).
    pub rotation: Matrix3<f64>,
    /// Translation, in the unit of the model points.
    pub translation: Vector3<f64>,
}

impl CameraFromModel {
    /// From a rotation matrix and a translation.
    pub fn new(rotation: Matrix3<f64>, translation: Vector3<f64>) -> Self {
        Self {
            rotation,
            translation,
        }
    }

    /// The identity rotation with a zero translation: OpenCV's "zero pose" (`rvec = tvec
    /// = 0`) that it leaves behind on failure.
    pub fn zero() -> Self {
        Self {
            rotation: Matrix3::identity(),
            translation: Vector3::zeros(),
        }
    }

    /// Applies the transform to a model point.
    pub fn transform(&self, x_model: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * x_model + self.translation
    }

    /// The inverse transform, `model_from_camera`.
    pub fn inverse(&self) -> (Matrix3<f64>, Vector3<f64>) {
        let rt = self.rotation.transpose();
        (rt, -(rt * self.translation))
    }

    /// The rotation as a unit quaternion, scalar-first `[w, x, y, z]`, with `w ≥ 0`.
    pub fn quaternion_wxyz(&self) -> [f64; 4] {
        rotation_to_quaternion_wxyz(&self.rotation)
    }

    /// From a scalar-first quaternion `[w, x, y, z]` (normalised here) and a translation.
    pub fn from_quaternion_wxyz(q: [f64; 4], translation: Vector3<f64>) -> Result<Self> {
        Ok(Self {
            rotation: quaternion_wxyz_to_rotation(q)?,
            translation,
        })
    }
}

/// Rotation matrix → unit quaternion `[w, x, y, z]` with `w ≥ 0`, by Shepperd's method
/// (the largest of the four squared components is taken first, for stability).
pub fn rotation_to_quaternion_wxyz(r: &Matrix3<f64>) -> [f64; 4] {
    let tr = r[(0, 0)] + r[(1, 1)] + r[(2, 2)];
    let cands = [tr, r[(0, 0)], r[(1, 1)], r[(2, 2)]];
    let mut best = 0;
    for i in 1..4 {
        if cands[i] > cands[best] {
            best = i;
        }
    }
    let mut q = match best {
        0 => {
            let s = 2.0 * (1.0 + tr).sqrt();
            [
                0.25 * s,
                (r[(2, 1)] - r[(1, 2)]) / s,
                (r[(0, 2)] - r[(2, 0)]) / s,
                (r[(1, 0)] - r[(0, 1)]) / s,
            ]
        }
        1 => {
            let s = 2.0 * (1.0 + r[(0, 0)] - r[(1, 1)] - r[(2, 2)]).sqrt();
            [
                (r[(2, 1)] - r[(1, 2)]) / s,
                0.25 * s,
                (r[(0, 1)] + r[(1, 0)]) / s,
                (r[(0, 2)] + r[(2, 0)]) / s,
            ]
        }
        2 => {
            let s = 2.0 * (1.0 + r[(1, 1)] - r[(0, 0)] - r[(2, 2)]).sqrt();
            [
                (r[(0, 2)] - r[(2, 0)]) / s,
                (r[(0, 1)] + r[(1, 0)]) / s,
                0.25 * s,
                (r[(1, 2)] + r[(2, 1)]) / s,
            ]
        }
        _ => {
            let s = 2.0 * (1.0 + r[(2, 2)] - r[(0, 0)] - r[(1, 1)]).sqrt();
            [
                (r[(1, 0)] - r[(0, 1)]) / s,
                (r[(0, 2)] + r[(2, 0)]) / s,
                (r[(1, 2)] + r[(2, 1)]) / s,
                0.25 * s,
            ]
        }
    };
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    let sign = if q[0] < 0.0 { -1.0 } else { 1.0 };
    for v in &mut q {
        *v *= sign / n;
    }
    q
}

/// Scalar-first quaternion `[w, x, y, z]` → rotation matrix; the quaternion is normalised
/// first and must not be zero or non-finite.
pub fn quaternion_wxyz_to_rotation(q: [f64; 4]) -> Result<Matrix3<f64>> {
    check_finite("quaternion", q.iter())?;
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if n < 1e-12 {
        return Err(crate::error::invalid(
            "quaternion",
            format!("{q:?}"),
            "has zero norm",
        ));
    }
    let [w, x, y, z] = q.map(|v| v / n);
    Ok(Matrix3::new(
        1.0 - 2.0 * (y * y + z * z),
        2.0 * (x * y - w * z),
        2.0 * (x * z + w * y),
        2.0 * (x * y + w * z),
        1.0 - 2.0 * (x * x + z * z),
        2.0 * (y * z - w * x),
        2.0 * (x * z - w * y),
        2.0 * (y * z + w * x),
        1.0 - 2.0 * (x * x + y * y),
    ))
}

/// The rotation `exp([ω]×)` of a rotation vector (Rodrigues' formula).
pub fn rotation_from_vector(omega: &Vector3<f64>) -> Matrix3<f64> {
    let theta = omega.norm();
    let w = skew(omega);
    if theta < 1e-8 {
        return Matrix3::identity() + w + 0.5 * w * w;
    }
    Matrix3::identity()
        + w * (theta.sin() / theta)
        + w * w * ((1.0 - theta.cos()) / (theta * theta))
}

/// The cross-product matrix `[v]×`.
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quaternion_round_trip() {
        for omega in [
            Vector3::new(0.1, -0.2, 0.3),
            Vector3::new(3.0, 0.1, 0.0),
            Vector3::new(0.0, 3.1, 0.05),
            Vector3::new(0.0, 0.0, -3.1),
        ] {
            let r = rotation_from_vector(&omega);
            let q = rotation_to_quaternion_wxyz(&r);
            assert!(q[0] >= 0.0);
            let r2 = quaternion_wxyz_to_rotation(q).expect("finite");
            assert!((r - r2).norm() < 1e-12, "{r} vs {r2}");
        }
    }

    #[test]
    fn distortion_round_trip() {
        let d = BrownConrady {
            k1: -0.2,
            k2: 0.05,
            p1: 1e-3,
            p2: -2e-3,
            ..BrownConrady::default()
        };
        let p = Vector2::new(0.2, -0.15);
        let back = d.undistort(d.distort(p));
        assert!((back - p).norm() < 1e-10);
    }

    #[test]
    fn rational_distortion() {
        // OpenCV's order k1, k2, p1, p2, k3, k4, k5, k6.
        let d = BrownConrady::from_opencv(&[-0.3, 0.6, 1e-3, -2e-3, -5.0, 0.1, -0.2, 0.3])
            .expect("8 coefficients");
        let p = Vector2::new(0.2, -0.15);
        let r2: f64 = 0.2 * 0.2 + 0.15 * 0.15;
        let rho = (1.0 - 0.3 * r2 + 0.6 * r2 * r2 - 5.0 * r2.powi(3))
            / (1.0 + 0.1 * r2 - 0.2 * r2 * r2 + 0.3 * r2.powi(3));
        let want_x = 0.2 * rho + 2.0 * 1e-3 * 0.2 * -0.15 + -2e-3 * (r2 + 2.0 * 0.04);
        assert!((d.distort(p).x - want_x).abs() < 1e-15);
        assert!((d.undistort(d.distort(p)) - p).norm() < 1e-10);
        assert!(BrownConrady::from_opencv(&[0.0; 12]).is_err());
    }

    #[test]
    fn singular_k_is_refused() {
        let k = Matrix3::new(0.0, 0.0, 400.0, 0.0, 1000.0, 360.0, 0.0, 0.0, 1.0);
        let err = PinholeCamera::new(k).expect_err("singular");
        assert!(err.to_string().contains("fx = 0"));
    }
}
