//! The FRESH paper's test-time fusion: the cross-modal keypoint distance (CMKD, Sec.
//! "Cross-modal keypoint distance"), the Monte-Carlo-dropout uncertainty of each channel
//! (Sec. "Uncertainty-based decision-making"), and the decision between cross-modal
//! RANSAC on both channels and RANSAC on the less uncertain one.

use crate::camera::PinholeCamera;
use crate::error::{GeometryError, Result, check_finite, check_same_len, invalid};
use crate::gating::{BoxXyxy, check_box, diagonal};
use crate::ransac::{PnpResult, PointTags, RansacOptions, ransac_pnp};

/// Median of a non-empty slice (the mean of the two middle values for even lengths,
/// as NumPy's `median`).
pub fn median(values: &[f64]) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let h = v.len() / 2;
    Some(if v.len() % 2 == 1 {
        v[h]
    } else {
        0.5 * (v[h - 1] + v[h])
    })
}

/// CMKD, px: the median over landmarks of `‖m_rgb − m_event‖₂` (the paper's Eq. CMKD).
pub fn cmkd_px(keypoints_rgb: &[[f64; 2]], keypoints_event: &[[f64; 2]]) -> Result<f64> {
    check_same_len(
        "keypoints_rgb",
        keypoints_rgb.len(),
        "keypoints_event",
        keypoints_event.len(),
    )?;
    check_finite("keypoints_rgb", keypoints_rgb.iter().flatten())?;
    check_finite("keypoints_event", keypoints_event.iter().flatten())?;
    let d: Vec<f64> = keypoints_rgb
        .iter()
        .zip(keypoints_event)
        .map(|(a, b)| (a[0] - b[0]).hypot(a[1] - b[1]))
        .collect();
    median(&d).ok_or(GeometryError::TooFewPoints {
        argument: "keypoints_rgb",
        got: 0,
        needed: 1,
    })
}

/// The CMKD threshold `E = α · ‖diagonal(B)‖₂`, px.
pub fn cmkd_threshold_px(bbox: &BoxXyxy, alpha: f64) -> Result<f64> {
    check_box("bbox", bbox)?;
    if !(alpha.is_finite() && alpha >= 0.0) {
        return Err(invalid("alpha", alpha, "must be finite and non-negative"));
    }
    Ok(alpha * diagonal(bbox))
}

/// The paper's α calibration from synthetic keypoint labels: the mean over frames of the
/// largest (over landmarks) nearest-neighbour distance between a keypoint and the other
/// keypoints of the same frame, divided by that frame's box diagonal.
pub fn calibrate_alpha(keypoints: &[Vec<[f64; 2]>], boxes: &[BoxXyxy]) -> Result<f64> {
    check_same_len("keypoints", keypoints.len(), "boxes", boxes.len())?;
    if keypoints.is_empty() {
        return Err(GeometryError::TooFewPoints {
            argument: "keypoints",
            got: 0,
            needed: 1,
        });
    }
    let mut sum = 0.0;
    for (frame, (kp, b)) in keypoints.iter().zip(boxes).enumerate() {
        check_finite("keypoints", kp.iter().flatten())?;
        check_box("boxes", b)?;
        if kp.len() < 2 {
            return Err(invalid(
                "keypoints",
                format!("frame {frame} with {} keypoints", kp.len()),
                "needs at least 2",
            ));
        }
        let diag = diagonal(b);
        if diag <= 0.0 {
            return Err(invalid(
                "boxes",
                format!("frame {frame}: {b:?}"),
                "has a zero diagonal",
            ));
        }
        let mut worst: f64 = 0.0;
        for (i, p) in kp.iter().enumerate() {
            let nn = kp
                .iter()
                .enumerate()
                .filter(|(j, _)| *j != i)
                .map(|(_, q)| (p[0] - q[0]).hypot(p[1] - q[1]))
                .fold(f64::INFINITY, f64::min);
            worst = worst.max(nn);
        }
        sum += worst / diag;
    }
    Ok(sum / keypoints.len() as f64)
}

/// How per-landmark uncertainties are pooled into one per channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Aggregation {
    /// Mean over landmarks (the default).
    Mean,
    /// Median over landmarks (the authors' code).
    Median,
}

/// Options of [`channel_uncertainty_px`]; `Default` holds the paper's values
/// (3 σ, mean over landmarks, population standard deviation).
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub struct UncertaintyOptions {
    /// Multiple of the standard deviation (paper: 3; the authors' code: 2).
    pub k_sigma: f64,
    /// Pooling over landmarks (the authors' code: median).
    pub aggregation: Aggregation,
    /// Delta degrees of freedom of the standard deviation (0 = NumPy's default).
    pub ddof: usize,
}

impl Default for UncertaintyOptions {
    fn default() -> Self {
        Self {
            k_sigma: 3.0,
            aggregation: Aggregation::Mean,
            ddof: 0,
        }
    }
}

/// One channel's uncertainty, px, from `Q` Monte-Carlo (dropout) samples of its `Z`
/// keypoints, given row-major as `samples[(q · Z + z) · 2 + c]`: per landmark
/// `U_z = k · (std_x + std_y) / 2` over the samples, pooled over landmarks.
pub fn channel_uncertainty_px(
    samples: &[f64],
    q: usize,
    z: usize,
    options: &UncertaintyOptions,
) -> Result<f64> {
    if samples.len() != q * z * 2 {
        return Err(invalid(
            "samples",
            format!("{} values", samples.len()),
            format!("expected Q·Z·2 = {q}·{z}·2"),
        ));
    }
    if q <= options.ddof || q < 2 {
        return Err(GeometryError::TooFewPoints {
            argument: "samples (Monte-Carlo samples Q)",
            got: q,
            needed: 2.max(options.ddof + 1),
        });
    }
    if z == 0 {
        return Err(GeometryError::TooFewPoints {
            argument: "samples (landmarks Z)",
            got: 0,
            needed: 1,
        });
    }
    if !(options.k_sigma.is_finite() && options.k_sigma > 0.0) {
        return Err(invalid(
            "k_sigma",
            options.k_sigma,
            "must be finite and positive",
        ));
    }
    check_finite("samples", samples.iter())?;
    let std = |zi: usize, c: usize| {
        let mean = (0..q).map(|qi| samples[(qi * z + zi) * 2 + c]).sum::<f64>() / q as f64;
        let ss = (0..q)
            .map(|qi| (samples[(qi * z + zi) * 2 + c] - mean).powi(2))
            .sum::<f64>();
        (ss / (q - options.ddof) as f64).sqrt()
    };
    let per: Vec<f64> = (0..z)
        .map(|zi| options.k_sigma * 0.5 * (std(zi, 0) + std(zi, 1)))
        .collect();
    Ok(match options.aggregation {
        Aggregation::Mean => per.iter().sum::<f64>() / z as f64,
        Aggregation::Median => median(&per).unwrap_or(0.0),
    })
}

/// Which RANSAC the decision ran.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum FusionBranch {
    /// Cross-modal RANSAC on both channels (CMKD within the threshold).
    Both,
    /// RANSAC on the RGB keypoints only.
    RgbOnly,
    /// RANSAC on the event keypoints only.
    EventOnly,
}

impl FusionBranch {
    /// `both`, `rgb`, `event`.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Both => "both",
            Self::RgbOnly => "rgb",
            Self::EventOnly => "event",
        }
    }
}

/// Options of [`fuse`]; `Default` holds the paper's values.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub struct FusionOptions {
    /// CMKD threshold as a fraction of the box diagonal (paper: 0.2).
    pub alpha: f64,
    /// RANSAC options of whichever branch runs.
    pub ransac: RansacOptions,
}

impl Default for FusionOptions {
    fn default() -> Self {
        Self {
            alpha: 0.2,
            ransac: RansacOptions::default(),
        }
    }
}

/// The decision for one frame and its RANSAC result.
#[derive(Debug, Clone, PartialEq)]
pub struct FusionResult {
    /// The branch that ran.
    pub branch: FusionBranch,
    /// A sentence saying why.
    pub reason: String,
    /// CMKD, px.
    pub cmkd_px: f64,
    /// Threshold `α · diagonal`, px.
    pub threshold_px: f64,
    /// RGB uncertainty, px, if given.
    pub uncertainty_rgb_px: Option<f64>,
    /// Event uncertainty, px, if given.
    pub uncertainty_event_px: Option<f64>,
    /// RANSAC over `[rgb; event]` (2Z correspondences: the RGB ones first; channel 0 =
    /// RGB, 1 = event); in a single-channel branch the other channel's flags are false.
    pub pnp: PnpResult,
}

/// The paper's decision for one frame: if `CMKD ≤ α · diagonal(bbox)`, RANSAC on both
/// channels against the duplicated landmarks; otherwise RANSAC on the channel with the
/// lower uncertainty (RGB wins only when strictly lower, as in the paper). The
/// uncertainties are needed only when the channels disagree.
#[allow(clippy::too_many_arguments)]
pub fn fuse(
    landmarks_3d: &[[f64; 3]],
    keypoints_rgb: &[[f64; 2]],
    keypoints_event: &[[f64; 2]],
    bbox: &BoxXyxy,
    uncertainty_rgb_px: Option<f64>,
    uncertainty_event_px: Option<f64>,
    camera: &PinholeCamera,
    options: &FusionOptions,
) -> Result<FusionResult> {
    check_same_len(
        "keypoints_rgb",
        keypoints_rgb.len(),
        "landmarks_3d",
        landmarks_3d.len(),
    )?;
    let cmkd = cmkd_px(keypoints_rgb, keypoints_event)?;
    let threshold = cmkd_threshold_px(bbox, options.alpha)?;
    for (name, u) in [
        ("uncertainty_rgb", uncertainty_rgb_px),
        ("uncertainty_event", uncertainty_event_px),
    ] {
        if let Some(u) = u {
            check_finite(name, [u].iter())?;
        }
    }
    let z = landmarks_3d.len();
    let (branch, reason) = if cmkd <= threshold {
        (
            FusionBranch::Both,
            format!("CMKD {cmkd:.2} px ≤ threshold {threshold:.2} px: the channels agree"),
        )
    } else {
        let (Some(ur), Some(ue)) = (uncertainty_rgb_px, uncertainty_event_px) else {
            return Err(invalid(
                "uncertainty_rgb/uncertainty_event",
                "None",
                format!(
                    "both are needed: CMKD {cmkd:.2} px exceeds the threshold {threshold:.2} px"
                ),
            ));
        };
        if ur < ue {
            (
                FusionBranch::RgbOnly,
                format!(
                    "CMKD {cmkd:.2} px > threshold {threshold:.2} px and U_rgb {ur:.3} < U_event {ue:.3} px"
                ),
            )
        } else {
            (
                FusionBranch::EventOnly,
                format!(
                    "CMKD {cmkd:.2} px > threshold {threshold:.2} px and U_event {ue:.3} ≤ U_rgb {ur:.3} px"
                ),
            )
        }
    };
    let mut p2: Vec<[f64; 2]> = Vec::with_capacity(2 * z);
    let mut p3: Vec<[f64; 3]> = Vec::with_capacity(2 * z);
    let mut ch: Vec<u32> = Vec::with_capacity(2 * z);
    let mut ids: Vec<u32> = Vec::with_capacity(2 * z);
    if branch != FusionBranch::EventOnly {
        p2.extend_from_slice(keypoints_rgb);
        p3.extend_from_slice(landmarks_3d);
        ch.extend(std::iter::repeat_n(0, z));
        ids.extend(0..z as u32);
    }
    if branch != FusionBranch::RgbOnly {
        p2.extend_from_slice(keypoints_event);
        p3.extend_from_slice(landmarks_3d);
        ch.extend(std::iter::repeat_n(1, z));
        ids.extend(0..z as u32);
    }
    let tags = PointTags {
        channels: Some(&ch),
        landmarks: Some(&ids),
        confidence: None,
    };
    let mut pnp = ransac_pnp(&p2, &p3, camera, &tags, &options.ransac)?;
    // Expand to the 2Z layout.
    let mut mask = vec![false; 2 * z];
    let offset = if branch == FusionBranch::EventOnly {
        z
    } else {
        0
    };
    for (i, &m) in pnp.inliers.iter().enumerate() {
        mask[offset + i] = m;
    }
    pnp.inliers = mask;
    pnp.inliers_per_channel.resize(2, 0);
    Ok(FusionResult {
        branch,
        reason,
        cmkd_px: cmkd,
        threshold_px: threshold,
        uncertainty_rgb_px,
        uncertainty_event_px,
        pnp,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_even_odd() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), Some(2.5));
    }

    #[test]
    fn uncertainty_of_known_spread() {
        // Q = 2 samples of Z = 1 landmark: x ∈ {0, 2}, y ∈ {0, 4}: std 1 and 2.
        let s = [0.0, 0.0, 2.0, 4.0];
        let u = channel_uncertainty_px(&s, 2, 1, &UncertaintyOptions::default()).expect("ok");
        assert!((u - 3.0 * 1.5).abs() < 1e-12);
    }

    #[test]
    fn alpha_of_a_square() {
        let kp = vec![vec![[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]]];
        // nearest neighbours: 1, 1, 2 → max 2; diagonal of 3×4 box = 5.
        let a = calibrate_alpha(&kp, &[[0.0, 0.0, 3.0, 4.0]]).expect("ok");
        assert!((a - 0.4).abs() < 1e-12);
    }
}
