//! Pose and detection metrics of the FRESH paper (Sec. "Pose Estimation Metrics", after
//! Park et al. 2023) and the ESA Kelvins / SPEED+ score.
//!
//! A frame without an estimate (`None`) counts as a failure in every success rate and
//! gets an infinite error.

use crate::camera::rotation_to_quaternion_wxyz;
use crate::error::{Result, check_finite, check_same_len, invalid};
use crate::gating::{BoxXyxy, iou};
use nalgebra::Matrix3;

/// ω = ‖t − t̂‖₂ per frame, in the labels' unit (FRESH: mm); ∞ without an estimate.
pub fn translation_errors(truth: &[[f64; 3]], estimate: &[Option<[f64; 3]>]) -> Result<Vec<f64>> {
    check_same_len(
        "translation_true",
        truth.len(),
        "translation_est",
        estimate.len(),
    )?;
    check_finite("translation_true", truth.iter().flatten())?;
    Ok(truth
        .iter()
        .zip(estimate)
        .map(|(t, e)| match e {
            Some(e) if e.iter().all(|v| v.is_finite()) => {
                ((t[0] - e[0]).powi(2) + (t[1] - e[1]).powi(2) + (t[2] - e[2]).powi(2)).sqrt()
            }
            _ => f64::INFINITY,
        })
        .collect())
}

fn normalise_q(q: &[f64; 4]) -> Option<[f64; 4]> {
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    (n.is_finite() && n > 1e-12).then(|| q.map(|v| v / n))
}

/// Angle between two unit quaternions, rad: `2 · arccos |⟨q, q̂⟩|`, the argument clipped
/// to [0, 1].
pub fn quaternion_angle_rad(q: &[f64; 4], q_hat: &[f64; 4]) -> Option<f64> {
    let (a, b) = (normalise_q(q)?, normalise_q(q_hat)?);
    let dot = (a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3])
        .abs()
        .min(1.0);
    Some(2.0 * dot.acos())
}

/// θ per frame, degrees, from scalar-first quaternions; ∞ without an estimate.
pub fn rotation_errors_deg(truth: &[[f64; 4]], estimate: &[Option<[f64; 4]>]) -> Result<Vec<f64>> {
    check_same_len(
        "quaternion_true",
        truth.len(),
        "quaternion_est",
        estimate.len(),
    )?;
    check_finite("quaternion_true", truth.iter().flatten())?;
    truth
        .iter()
        .zip(estimate)
        .enumerate()
        .map(|(i, (t, e))| {
            let Some(e) = e else { return Ok(f64::INFINITY) };
            let a = quaternion_angle_rad(t, e);
            match a {
                Some(a) => Ok(a.to_degrees()),
                None if normalise_q(t).is_none() => Err(invalid(
                    "quaternion_true",
                    format!("row {i}: {t:?}"),
                    "has zero norm",
                )),
                None => Ok(f64::INFINITY),
            }
        })
        .collect()
}

/// θ per frame, degrees, from rotation matrices.
pub fn rotation_errors_deg_from_matrices(
    truth: &[Matrix3<f64>],
    estimate: &[Option<Matrix3<f64>>],
) -> Result<Vec<f64>> {
    let qt: Vec<[f64; 4]> = truth.iter().map(rotation_to_quaternion_wxyz).collect();
    let qe: Vec<Option<[f64; 4]>> = estimate
        .iter()
        .map(|e| e.as_ref().map(rotation_to_quaternion_wxyz))
        .collect();
    rotation_errors_deg(&qt, &qe)
}

/// Fraction of the frames (all, or the `subset` indices, e.g. the paper's Ψ periods)
/// whose error is strictly below `threshold` (Ω with ρ = 10 mm, Θ with σ = 10°).
pub fn success_rate(errors: &[f64], threshold: f64, subset: Option<&[usize]>) -> Result<f64> {
    let pass = |e: f64| e.is_finite() && e < threshold;
    match subset {
        None => {
            if errors.is_empty() {
                return Err(invalid("errors", "[]", "needs at least one frame"));
            }
            Ok(errors.iter().filter(|&&e| pass(e)).count() as f64 / errors.len() as f64)
        }
        Some(idx) => {
            if idx.is_empty() {
                return Err(invalid("subset", "[]", "needs at least one frame index"));
            }
            let mut n = 0;
            for &i in idx {
                let Some(&e) = errors.get(i) else {
                    return Err(invalid(
                        "subset",
                        i,
                        format!("is out of range for {} frames", errors.len()),
                    ));
                };
                n += usize::from(pass(e));
            }
            Ok(n as f64 / idx.len() as f64)
        }
    }
}

/// IoU per frame.
pub fn ious(truth: &[BoxXyxy], estimate: &[BoxXyxy]) -> Result<Vec<f64>> {
    check_same_len("boxes_true", truth.len(), "boxes_est", estimate.len())?;
    check_finite("boxes_true", truth.iter().flatten())?;
    check_finite("boxes_est", estimate.iter().flatten())?;
    Ok(truth.iter().zip(estimate).map(|(a, b)| iou(a, b)).collect())
}

/// ESA Kelvins score per frame: `e_q` (rad) `+ ‖t − t̂‖ / ‖t‖`. With `spec2021`, the
/// SPEC2021 precision floor zeroes `e_q < 0.169°` and `e_t < 2.173·10⁻³`. ∞ without an
/// estimate.
pub fn kelvins_scores(
    q_true: &[[f64; 4]],
    t_true: &[[f64; 3]],
    estimate: &[Option<([f64; 4], [f64; 3])>],
    spec2021: bool,
) -> Result<Vec<f64>> {
    check_same_len(
        "quaternion_true",
        q_true.len(),
        "translation_true",
        t_true.len(),
    )?;
    check_same_len("quaternion_true", q_true.len(), "estimates", estimate.len())?;
    check_finite("quaternion_true", q_true.iter().flatten())?;
    check_finite("translation_true", t_true.iter().flatten())?;
    let mut out = Vec::with_capacity(q_true.len());
    for (i, ((q, t), e)) in q_true.iter().zip(t_true).zip(estimate).enumerate() {
        let Some((qe, te)) = e else {
            out.push(f64::INFINITY);
            continue;
        };
        let norm_t = (t[0] * t[0] + t[1] * t[1] + t[2] * t[2]).sqrt();
        if norm_t == 0.0 {
            return Err(invalid(
                "translation_true",
                format!("row {i}"),
                "is zero: e_t is undefined",
            ));
        }
        let Some(mut eq) = quaternion_angle_rad(q, qe) else {
            out.push(f64::INFINITY);
            continue;
        };
        let mut et = ((t[0] - te[0]).powi(2) + (t[1] - te[1]).powi(2) + (t[2] - te[2]).powi(2))
            .sqrt()
            / norm_t;
        if spec2021 {
            if eq < 0.169_f64.to_radians() {
                eq = 0.0;
            }
            if et < 2.173e-3 {
                et = 0.0;
            }
        }
        out.push(if et.is_finite() {
            eq + et
        } else {
            f64::INFINITY
        });
    }
    Ok(out)
}
