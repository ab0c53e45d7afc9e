//! PnP and RANSAC over correspondences tagged by channel.
//!
//! RANSAC after Fischler and Bolles (1981) with MSAC scoring (Torr and Zisserman 2000),
//! local optimisation of the best model (LO-RANSAC, Chum, Matas and Kittler 2003),
//! optional PROSAC ordering (Chum and Matas 2005) and adaptive termination. Hypotheses
//! come from P3P ([`crate::p3p`]) or from EPnP on five points ([`crate::epnp`], the
//! solver of OpenCV's `solvePnPRansac` the FRESH paper used). The final model is refit on
//! its inliers by EPnP followed by Levenberg-Marquardt ([`crate::refine`]).
//!
//! Correspondences of several channels (RGB, event, …) share their 3D landmarks, named
//! by explicit ids ([`PointTags::landmarks`]); the sampler draws distinct landmarks (a
//! channel-blind sampler draws the same landmark twice in about a quarter of five-point
//! samples).
//!
//! A success means a pose the data support ([`Acceptance`]): by default its inliers
//! must be more than chance explains (an a-contrario test, Moisan and Stival 2004), so
//! that correspondences with no true match fail instead of reporting the pose that a
//! handful of chance inliers fit. OpenCV's rule (at least 4 inliers), which the FRESH
//! paper's failure counts used, stays available as [`Acceptance::MinInliers`].

use nalgebra::{Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::camera::{CameraFromModel, PinholeCamera};
use crate::epnp::epnp;
use crate::error::{Result, check_finite, check_same_len, invalid};
use crate::p3p::{p3p, p3p_fixed};
use crate::refine::{PixelScale, refine_lm, rmse_px, squared_error_px};

/// The solver that turns a minimal sample into hypotheses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum MinimalSolver {
    /// Three-point solver, up to four hypotheses per sample (fast).
    P3p,
    /// EPnP on `sample_size ≥ 4` points, one hypothesis (OpenCV's choice: 5).
    Epnp {
        /// Points per sample.
        sample_size: usize,
    },
}

impl MinimalSolver {
    /// Points per sample.
    pub fn sample_size(&self) -> usize {
        match self {
            Self::P3p => 3,
            Self::Epnp { sample_size } => *sample_size,
        }
    }
}

/// When RANSAC stops.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum Iterations {
    /// Exactly this many samples (the FRESH paper: 10,000).
    Fixed(usize),
    /// Stop once the probability of having missed an all-inlier sample falls below
    /// `1 − confidence` (the standard bound `log(1 − p) / log(1 − wᵐ)`), within
    /// `[min_iterations, max_iterations]`.
    Adaptive {
        /// Required confidence, in (0, 1).
        confidence: f64,
        /// Lower bound on the samples drawn.
        min_iterations: usize,
        /// Upper bound on the samples drawn.
        max_iterations: usize,
    },
}

/// How the final model is refit on its inliers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum FinalRefit {
    /// Keep the best hypothesis (after local optimisation, if on).
    None,
    /// EPnP on the inliers (what OpenCV does).
    Epnp,
    /// EPnP on the inliers, then Levenberg-Marquardt on the reprojection error (the
    /// better of that and LM from the best hypothesis is kept).
    EpnpLm,
    /// Levenberg-Marquardt from the best hypothesis on its inliers, without the EPnP
    /// restart: enough after local optimisation, which already polished that
    /// hypothesis (measured: the same success rates, and 20 µs less per problem).
    Lm,
}

/// When a RANSAC result counts as a success.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum Acceptance {
    /// OpenCV's `solvePnPRansac` rule, the FRESH paper's counting: at least
    /// `min_inliers` inliers, holding at least 4 distinct landmarks. Chance inliers pass
    /// it: 36 correspondences with no true match "succeed" in nearly every call.
    MinInliers,
    /// [`Self::MinInliers`], and the inliers are more than chance explains. With `L`
    /// distinct landmarks, each seen at most `c` times, the 2D points spread over a
    /// bounding box of area `A` px² and the threshold `r` px, a landmark is a chance
    /// inlier of a pose with probability `q = 1 − (1 − min(1, π r² / A))^c`; a pose
    /// whose inliers hold `k` distinct landmarks has the number of false alarms
    /// `NFA = (L − 3) · C(L, k) · C(k, 3) · q^(k − 3)` (the tests: every minimal
    /// sample of 3 landmarks and every inlier count, as in Moisan and Stival's ORSA). A
    /// success needs `NFA ≤ max_nfa`; `max_nfa = 1` allows on average at most one
    /// chance success per problem over all the poses RANSAC could have found. It also
    /// fails poses whose keypoints are bunched within a few thresholds (`q` near 1),
    /// where a 20 px threshold cannot tell a pose from another.
    AContrario {
        /// The largest number of false alarms accepted (1: the usual a-contrario bound).
        max_nfa: f64,
    },
}

/// Options of [`ransac_pnp`]. `Default` is [`Self::fast`], the library's preset;
/// [`Self::paper`] is what the FRESH paper ran (OpenCV's `solvePnPRansac`), and
/// [`Self::fixed_10k`] the exhaustive 10,000-sample EPnP run.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub struct RansacOptions {
    /// Inlier threshold on the reprojection error, in (undistorted) pixels.
    pub threshold_px: f64,
    /// Stopping rule.
    pub iterations: Iterations,
    /// Hypothesis solver.
    pub minimal_solver: MinimalSolver,
    /// Local optimisation (LM on the inliers, re-scored) whenever a new best is found.
    pub local_optimisation: bool,
    /// Final refit on the inliers.
    pub final_refit: FinalRefit,
    /// Fewest inlier correspondences for a success (OpenCV: 4).
    pub min_inliers: usize,
    /// What a success must show besides `min_inliers`.
    pub acceptance: Acceptance,
    /// Seed of the sampler (ChaCha8).
    pub seed: u64,
    /// Order the samples by the per-point confidence (PROSAC) when one is given.
    pub prosac: bool,
    /// On failure, report OpenCV's zero pose (identity rotation, zero translation)
    /// instead of no pose, for evaluation parity with the paper (which counts it as a
    /// failure). The status still says it failed.
    pub zero_pose_on_failure: bool,
}

impl Default for RansacOptions {
    fn default() -> Self {
        Self::fast()
    }
}

impl RansacOptions {
    /// The library's preset: 20 px, P3P hypotheses, MSAC, local optimisation, adaptive
    /// termination at 0.999 confidence (at most 10,000 samples), an LM refit, and the
    /// a-contrario acceptance.
    pub fn fast() -> Self {
        Self {
            threshold_px: 20.0,
            iterations: Iterations::Adaptive {
                confidence: 0.999,
                min_iterations: 20,
                max_iterations: 10_000,
            },
            minimal_solver: MinimalSolver::P3p,
            local_optimisation: true,
            final_refit: FinalRefit::Lm,
            min_inliers: 4,
            acceptance: Acceptance::AContrario { max_nfa: 1.0 },
            seed: 0,
            prosac: false,
            zero_pose_on_failure: false,
        }
    }

    /// What the FRESH paper ran, OpenCV's `solvePnPRansac` with `SOLVEPNP_EPNP`: EPnP
    /// on samples of 5, at most 10,000 iterations, 20 px, adaptive at OpenCV's 0.99
    /// confidence, an EPnP refit on the inliers, OpenCV's success rule (at least 4
    /// inliers) and its zero pose on failure.
    pub fn paper() -> Self {
        Self {
            iterations: Iterations::Adaptive {
                confidence: 0.99,
                min_iterations: 1,
                max_iterations: 10_000,
            },
            minimal_solver: MinimalSolver::Epnp { sample_size: 5 },
            local_optimisation: false,
            final_refit: FinalRefit::Epnp,
            acceptance: Acceptance::MinInliers,
            zero_pose_on_failure: true,
            ..Self::fast()
        }
    }

    /// Exactly 10,000 EPnP samples of 5, an EPnP + LM refit and the a-contrario
    /// acceptance: the exhaustive run (0.2–0.6 s a problem), for comparisons.
    pub fn fixed_10k() -> Self {
        Self {
            iterations: Iterations::Fixed(10_000),
            minimal_solver: MinimalSolver::Epnp { sample_size: 5 },
            local_optimisation: false,
            final_refit: FinalRefit::EpnpLm,
            ..Self::fast()
        }
    }

    fn validate(&self) -> Result<()> {
        if !(self.threshold_px.is_finite() && self.threshold_px > 0.0) {
            return Err(invalid(
                "threshold_px",
                self.threshold_px,
                "must be finite and positive",
            ));
        }
        match self.iterations {
            Iterations::Fixed(0) => return Err(invalid("iterations", 0, "must be at least 1")),
            Iterations::Adaptive {
                confidence,
                min_iterations,
                max_iterations,
            } => {
                if !(confidence > 0.0 && confidence < 1.0) {
                    return Err(invalid("confidence", confidence, "must lie in (0, 1)"));
                }
                if max_iterations == 0 || min_iterations > max_iterations {
                    return Err(invalid(
                        "max_iterations",
                        max_iterations,
                        format!("must be ≥ 1 and ≥ min_iterations = {min_iterations}"),
                    ));
                }
            }
            _ => {}
        }
        if let MinimalSolver::Epnp { sample_size } = self.minimal_solver
            && sample_size < 4
        {
            return Err(invalid(
                "sample_size",
                sample_size,
                "EPnP needs at least 4 points",
            ));
        }
        if self.min_inliers < 4 {
            return Err(invalid(
                "min_inliers",
                self.min_inliers,
                "a pose needs at least 4 inliers",
            ));
        }
        if let Acceptance::AContrario { max_nfa } = self.acceptance
            && !(max_nfa.is_finite() && max_nfa > 0.0)
        {
            return Err(invalid("max_nfa", max_nfa, "must be finite and positive"));
        }
        Ok(())
    }
}

/// Why a pose is or is not reported.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum PoseStatus {
    /// A pose with enough inliers.
    Success,
    /// The best model has fewer inliers than required.
    TooFewInliers {
        /// Inliers of the best model.
        found: usize,
        /// Inliers required.
        needed: usize,
    },
    /// No usable model: fewer than 4 distinct landmarks, coincident, collinear or
    /// otherwise degenerate points.
    Degenerate {
        /// What was degenerate.
        reason: &'static str,
    },
    /// The best model's inliers are no more than chance explains
    /// ([`Acceptance::AContrario`]).
    Unsupported {
        /// Distinct landmarks among the inliers.
        landmarks: usize,
        /// Distinct landmarks that would have ruled chance out (`L + 1` when none
        /// would: the keypoints are too bunched for the threshold).
        needed: usize,
    },
}

impl PoseStatus {
    /// A short machine-readable name: `success`, `too_few_inliers`, `degenerate`,
    /// `unsupported`.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Success => "success",
            Self::TooFewInliers { .. } => "too_few_inliers",
            Self::Degenerate { .. } => "degenerate",
            Self::Unsupported { .. } => "unsupported",
        }
    }
}

impl std::fmt::Display for PoseStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Success => write!(f, "success"),
            Self::TooFewInliers { found, needed } => {
                write!(f, "too_few_inliers: {found} inliers, {needed} needed")
            }
            Self::Degenerate { reason } => write!(f, "degenerate: {reason}"),
            Self::Unsupported { landmarks, needed } => write!(
                f,
                "unsupported: the inliers hold {landmarks} distinct landmarks, {needed} needed to rule out chance"
            ),
        }
    }
}

/// The outcome of [`ransac_pnp`] (and of [`solve_pnp`], with every point an inlier).
#[derive(Debug, Clone, PartialEq)]
pub struct PnpResult {
    /// Whether a pose was found, and if not, why.
    pub status: PoseStatus,
    /// The pose; `None` on failure unless `zero_pose_on_failure` asked for OpenCV's zero pose.
    pub camera_from_model: Option<CameraFromModel>,
    /// One flag per correspondence.
    pub inliers: Vec<bool>,
    /// Inlier count per channel id (index = channel id).
    pub inliers_per_channel: Vec<usize>,
    /// Samples drawn.
    pub iterations: usize,
    /// RMS reprojection error over the inliers, px; `None` without a pose.
    pub rmse_px: Option<f64>,
    /// log₁₀ of the number of false alarms of the final model's inliers
    /// ([`Acceptance::AContrario`]; computed whatever the acceptance); `None` when no
    /// model was found.
    pub log10_nfa: Option<f64>,
}

impl PnpResult {
    /// True when `status` is [`PoseStatus::Success`].
    pub fn success(&self) -> bool {
        self.status == PoseStatus::Success
    }

    /// Number of inliers.
    pub fn num_inliers(&self) -> usize {
        self.inliers.iter().filter(|&&b| b).count()
    }
}

/// What is known of each correspondence besides its coordinates; every field is
/// optional and, when given, holds one entry per correspondence.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PointTags<'a> {
    /// Channel of each correspondence (0 = RGB, 1 = event, or any ids < 1024); `None`:
    /// all in channel 0.
    pub channels: Option<&'a [u32]>,
    /// Landmark id of each correspondence: rows with the same id are one landmark seen
    /// in several channels, never drawn twice into a sample. `None`: rows whose 3D
    /// points agree to within 10⁻⁶ of the largest coordinate are one landmark (so a
    /// float32 round trip of a copy still matches its original).
    pub landmarks: Option<&'a [u32]>,
    /// Per-correspondence confidence, higher first; orders PROSAC's sampling when
    /// [`RansacOptions::prosac`] is set.
    pub confidence: Option<&'a [f64]>,
}

/// Validated, normalised correspondences.
struct Problem {
    p3: Vec<Vector3<f64>>,
    p2: Vec<Vector2<f64>>,
    landmark: Vec<u32>,
    channel: Vec<u32>,
    n_landmarks: usize,
    /// Most correspondences of one landmark.
    max_per_landmark: usize,
    /// Area of the bounding box of the (undistorted) 2D points, px².
    area_px2: f64,
    scale: PixelScale,
}

/// Dense ids `0..L` of explicit landmark ids.
fn dense_ids(ids: &[u32]) -> Vec<u32> {
    let mut sorted: Vec<u32> = ids.to_vec();
    sorted.sort_unstable();
    sorted.dedup();
    ids.iter()
        .map(|id| sorted.partition_point(|s| s < id) as u32)
        .collect()
}

/// Dense landmark ids of 3D points: points within `tol` of each other (in every
/// coordinate, transitively) are one landmark. Sorted by x, each point is compared with
/// the following ones while their x is within `tol`.
fn ids_by_position(points_3d: &[[f64; 3]]) -> Vec<u32> {
    let n = points_3d.len();
    let scale = points_3d
        .iter()
        .flatten()
        .fold(0.0f64, |m, v| m.max(v.abs()));
    let tol = 1e-6 * scale.max(f64::MIN_POSITIVE);
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| points_3d[a][0].total_cmp(&points_3d[b][0]));
    // Union-find over the rows.
    let mut parent: Vec<usize> = (0..n).collect();
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    for (a, &i) in order.iter().enumerate() {
        for &j in &order[a + 1..] {
            if points_3d[j][0] - points_3d[i][0] > tol {
                break;
            }
            if (0..3).all(|c| (points_3d[j][c] - points_3d[i][c]).abs() <= tol) {
                let (ri, rj) = (root(&mut parent, i), root(&mut parent, j));
                parent[ri.max(rj)] = ri.min(rj);
            }
        }
    }
    let roots: Vec<u32> = (0..n).map(|i| root(&mut parent, i) as u32).collect();
    dense_ids(&roots)
}

fn prepare(
    points_2d: &[[f64; 2]],
    points_3d: &[[f64; 3]],
    camera: &PinholeCamera,
    tags: &PointTags<'_>,
) -> Result<Problem> {
    check_same_len("points_2d", points_2d.len(), "points_3d", points_3d.len())?;
    if let Some(c) = tags.channels {
        check_same_len("channels", c.len(), "points_2d", points_2d.len())?;
        if let Some(&bad) = c.iter().find(|&&c| c >= 1024) {
            return Err(invalid("channels", bad, "channel ids must be below 1024"));
        }
    }
    if let Some(l) = tags.landmarks {
        check_same_len("landmarks", l.len(), "points_2d", points_2d.len())?;
    }
    if let Some(c) = tags.confidence {
        check_same_len("confidence", c.len(), "points_2d", points_2d.len())?;
        check_finite("confidence", c.iter())?;
    }
    if points_2d.len() < 4 {
        return Err(crate::GeometryError::TooFewPoints {
            argument: "points_2d",
            got: points_2d.len(),
            needed: 4,
        });
    }
    check_finite("points_2d", points_2d.iter().flatten())?;
    check_finite("points_3d", points_3d.iter().flatten())?;
    let landmark = match tags.landmarks {
        Some(ids) => {
            // One id must name one 3D point: a mismatch is a labelling error.
            let dense = dense_ids(ids);
            let mut first: Vec<Option<usize>> = vec![None; points_3d.len()];
            for (i, &d) in dense.iter().enumerate() {
                match first[d as usize] {
                    None => first[d as usize] = Some(i),
                    Some(j) if points_3d[j] != points_3d[i] => {
                        let far = (0..3)
                            .map(|c| (points_3d[j][c] - points_3d[i][c]).abs())
                            .fold(0.0, f64::max);
                        let scale = points_3d[j].iter().fold(1.0f64, |m, v| m.max(v.abs()));
                        if far > 1e-6 * scale {
                            return Err(invalid(
                                "landmarks",
                                ids[i],
                                format!(
                                    "rows {j} and {i} share this landmark id but their 3D points differ by {far:.3e}"
                                ),
                            ));
                        }
                    }
                    Some(_) => {}
                }
            }
            dense
        }
        None => ids_by_position(points_3d),
    };
    let n_landmarks = landmark.iter().max().map_or(0, |&m| m as usize + 1);
    let mut counts = vec![0usize; n_landmarks];
    for &l in &landmark {
        counts[l as usize] += 1;
    }
    let max_per_landmark = counts.iter().copied().max().unwrap_or(1);
    let k = camera.k();
    let p2: Vec<Vector2<f64>> = points_2d
        .iter()
        .map(|p| camera.normalise(Vector2::new(p[0], p[1])))
        .collect();
    let (mut lo, mut hi) = (p2[0], p2[0]);
    for q in &p2 {
        lo = lo.inf(q);
        hi = hi.sup(q);
    }
    let scale = PixelScale {
        fx: k[(0, 0)],
        skew: k[(0, 1)],
        fy: k[(1, 1)],
    };
    let area_px2 = ((hi.x - lo.x) * scale.fx * (hi.y - lo.y) * scale.fy).abs();
    Ok(Problem {
        p3: points_3d
            .iter()
            .map(|p| Vector3::new(p[0], p[1], p[2]))
            .collect(),
        p2,
        landmark,
        channel: tags
            .channels
            .map_or_else(|| vec![0; points_2d.len()], <[u32]>::to_vec),
        n_landmarks,
        max_per_landmark,
        area_px2,
        scale,
    })
}

/// log₁₀ of the binomial coefficient `C(n, k)`.
fn log10_binomial(n: usize, k: usize) -> f64 {
    let k = k.min(n - k);
    (0..k)
        .map(|i| ((n - i) as f64 / (i + 1) as f64).log10())
        .sum()
}

impl Problem {
    fn inliers(&self, pose: &CameraFromModel, thr2: f64) -> Vec<bool> {
        let mut out = Vec::with_capacity(self.p3.len());
        self.inliers_into(pose, thr2, &mut out);
        out
    }

    /// The inlier mask of `pose` into `out` (reused, no allocation once sized); returns
    /// the inlier count.
    fn inliers_into(&self, pose: &CameraFromModel, thr2: f64, out: &mut Vec<bool>) -> usize {
        out.clear();
        out.extend(
            self.p3
                .iter()
                .zip(&self.p2)
                .map(|(p, m)| squared_error_px(pose, &self.scale, p, m).is_some_and(|e| e < thr2)),
        );
        out.iter().filter(|&&b| b).count()
    }

    /// MSAC cost, abandoned (∞) as soon as it exceeds `bail`.
    fn msac(&self, pose: &CameraFromModel, thr2: f64, bail: f64) -> f64 {
        let mut s = 0.0;
        for (p, m) in self.p3.iter().zip(&self.p2) {
            s += squared_error_px(pose, &self.scale, p, m).map_or(thr2, |e| e.min(thr2));
            if s >= bail {
                return f64::INFINITY;
            }
        }
        s
    }

    fn subset(&self, mask: &[bool]) -> (Vec<Vector3<f64>>, Vec<Vector2<f64>>) {
        let mut a = Vec::new();
        let mut b = Vec::new();
        self.subset_into(mask, &mut a, &mut b);
        (a, b)
    }

    /// The masked correspondences into reused buffers.
    fn subset_into(&self, mask: &[bool], a: &mut Vec<Vector3<f64>>, b: &mut Vec<Vector2<f64>>) {
        a.clear();
        b.clear();
        for ((p3, p2), &m) in self.p3.iter().zip(&self.p2).zip(mask) {
            if m {
                a.push(*p3);
                b.push(*p2);
            }
        }
    }

    /// log₁₀ of [`Acceptance::AContrario`]'s number of false alarms for a model whose
    /// inliers hold `k` distinct landmarks at threshold `threshold_px`.
    fn log10_nfa(&self, k: usize, threshold_px: f64) -> f64 {
        const M: usize = 3;
        let l = self.n_landmarks;
        if k <= M || l <= M {
            return f64::INFINITY;
        }
        let p = (std::f64::consts::PI * threshold_px * threshold_px / self.area_px2).min(1.0);
        let q = 1.0 - (1.0 - p).powi(self.max_per_landmark as i32);
        ((l - M) as f64).log10()
            + log10_binomial(l, k)
            + log10_binomial(k, M)
            + (k - M) as f64 * q.log10()
    }

    /// The fewest distinct inlier landmarks whose NFA is at most `max_nfa` (`L + 1`
    /// when none is).
    fn landmarks_needed(&self, threshold_px: f64, max_nfa: f64) -> usize {
        let bound = max_nfa.log10();
        (4..=self.n_landmarks)
            .find(|&k| self.log10_nfa(k, threshold_px) <= bound)
            .unwrap_or(self.n_landmarks + 1)
    }

    fn distinct_landmarks(&self, mask: &[bool]) -> usize {
        let mut seen = vec![false; self.n_landmarks];
        let mut n = 0;
        for (i, &m) in mask.iter().enumerate() {
            if m && !seen[self.landmark[i] as usize] {
                seen[self.landmark[i] as usize] = true;
                n += 1;
            }
        }
        n
    }

    #[allow(clippy::too_many_arguments)]
    fn finish(
        &self,
        status: PoseStatus,
        pose: Option<CameraFromModel>,
        inliers: Vec<bool>,
        iterations: usize,
        zero_pose_on_failure: bool,
        log10_nfa: Option<f64>,
    ) -> PnpResult {
        let n_channels = self
            .channel
            .iter()
            .copied()
            .max()
            .map_or(1, |c| c as usize + 1);
        let mut per = vec![0usize; n_channels];
        for (i, &m) in inliers.iter().enumerate() {
            if m {
                per[self.channel[i] as usize] += 1;
            }
        }
        let ok = status == PoseStatus::Success;
        let rmse = if ok {
            pose.and_then(|p| {
                let (a, b) = self.subset(&inliers);
                rmse_px(&p, &self.scale, &a, &b)
            })
        } else {
            None
        };
        let pose = if ok {
            pose
        } else if zero_pose_on_failure {
            Some(CameraFromModel::zero())
        } else {
            None
        };
        PnpResult {
            status,
            camera_from_model: pose,
            inliers,
            inliers_per_channel: per,
            iterations,
            rmse_px: rmse,
            log10_nfa,
        }
    }
}

/// Options of [`solve_pnp`].
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub struct PnpOptions {
    /// Levenberg-Marquardt refinement after EPnP (on by default).
    pub refine: bool,
    /// Most LM iterations.
    pub max_lm_iterations: usize,
}

impl Default for PnpOptions {
    fn default() -> Self {
        Self {
            refine: true,
            max_lm_iterations: 30,
        }
    }
}

/// EPnP on all correspondences (no outlier rejection), then LM refinement.
///
/// `points_2d` are pixels (distorted if the camera has distortion), `points_3d` model
/// coordinates. Errors on bad input; a degenerate configuration is a status, not an error.
pub fn solve_pnp(
    points_2d: &[[f64; 2]],
    points_3d: &[[f64; 3]],
    camera: &PinholeCamera,
    options: &PnpOptions,
) -> Result<PnpResult> {
    let pb = prepare(points_2d, points_3d, camera, &PointTags::default())?;
    let all = vec![true; pb.p3.len()];
    if pb.n_landmarks < 4 {
        let st = PoseStatus::Degenerate {
            reason: "fewer than 4 distinct 3D points",
        };
        return Ok(pb.finish(st, None, all, 0, false, None));
    }
    // EPnP, plus P3P on a well-spread triple scored on all points: EPnP's linearised
    // β cases can miss the solution for very few points (n = 4, 5).
    let mut candidates: Vec<CameraFromModel> = epnp(&pb.p3, &pb.p2).into_iter().collect();
    let [a, b, c] = spread_triple(&pb.p3);
    candidates.extend(p3p(
        &[pb.p3[a], pb.p3[b], pb.p3[c]],
        &[pb.p2[a], pb.p2[b], pb.p2[c]],
    ));
    let Some(mut pose) = candidates
        .into_iter()
        .map(|p| (crate::epnp::reprojection_sq_sum(&p, &pb.p3, &pb.p2), p))
        .filter(|(e, _)| e.is_finite())
        .min_by(|x, y| x.0.total_cmp(&y.0))
        .map(|(_, p)| p)
    else {
        let st = PoseStatus::Degenerate {
            reason: "no solution (collinear or coincident points)",
        };
        return Ok(pb.finish(st, None, all, 0, false, None));
    };
    if options.refine {
        pose = refine_lm(&pose, &pb.scale, &pb.p3, &pb.p2, options.max_lm_iterations);
    }
    Ok(pb.finish(PoseStatus::Success, Some(pose), all, 1, false, None))
}

/// Three well-spread points: the first, the farthest from it, and the one spanning the
/// largest triangle with those two.
fn spread_triple(p: &[Vector3<f64>]) -> [usize; 3] {
    let far = (0..p.len()).max_by(|&i, &j| {
        (p[i] - p[0])
            .norm_squared()
            .total_cmp(&(p[j] - p[0]).norm_squared())
    });
    let b = far.unwrap_or(1);
    let area = |k: usize| (p[b] - p[0]).cross(&(p[k] - p[0])).norm_squared();
    let c = (0..p.len())
        .max_by(|&i, &j| area(i).total_cmp(&area(j)))
        .unwrap_or(2);
    [0, b, c]
}

/// Draws `k` correspondences with distinct landmarks from `pool` (indices), or `None`
/// after too many collisions. With PROSAC, `forced` is drawn first.
fn sample_distinct(
    rng: &mut ChaCha8Rng,
    pool: &[usize],
    landmark: &[u32],
    k: usize,
    forced: Option<usize>,
    out: &mut Vec<usize>,
) -> bool {
    out.clear();
    if let Some(f) = forced {
        out.push(f);
    }
    let mut tries = 0;
    while out.len() < k {
        tries += 1;
        if tries > 100 * k || pool.is_empty() {
            return false;
        }
        let c = pool[rng.random_range(0..pool.len())];
        if out.iter().all(|&o| landmark[o] != landmark[c]) {
            out.push(c);
        }
    }
    true
}

/// RANSAC PnP over concatenated correspondences.
///
/// `tags` say which channel and which landmark each correspondence is, and how
/// confident it is (all optional, [`PointTags`]); samples never hold one landmark twice.
/// The status is a success only when `options.acceptance` holds.
pub fn ransac_pnp(
    points_2d: &[[f64; 2]],
    points_3d: &[[f64; 3]],
    camera: &PinholeCamera,
    tags: &PointTags<'_>,
    options: &RansacOptions,
) -> Result<PnpResult> {
    options.validate()?;
    let pb = prepare(points_2d, points_3d, camera, tags)?;
    let confidence = tags.confidence;
    let n = pb.p3.len();
    let m = options.minimal_solver.sample_size();
    let thr2 = options.threshold_px * options.threshold_px;
    let zero = options.zero_pose_on_failure;
    if pb.n_landmarks < m.max(4) {
        let st = PoseStatus::Degenerate {
            reason: "fewer distinct 3D landmarks than the minimal sample needs",
        };
        return Ok(pb.finish(st, None, vec![false; n], 0, zero, None));
    }

    // PROSAC order (highest confidence first) or plain uniform sampling.
    let mut order: Vec<usize> = (0..n).collect();
    let prosac = options.prosac && confidence.is_some();
    if let (true, Some(c)) = (prosac, confidence) {
        order.sort_by(|&a, &b| c[b].total_cmp(&c[a]));
    }
    let (max_iter, adaptive) = match options.iterations {
        Iterations::Fixed(k) => (k, None),
        Iterations::Adaptive {
            confidence,
            min_iterations,
            max_iterations,
        } => (max_iterations, Some((confidence, min_iterations))),
    };
    // PROSAC growth schedule (Chum and Matas 2005, Sec. 2.3) with T_N = max_iter.
    let mut prosac_n = if prosac { m.min(n) } else { n };
    let mut t_n = {
        let mut t = max_iter as f64;
        for i in 0..m {
            t *= (prosac_n - i) as f64 / (n - i) as f64;
        }
        t
    };
    let mut t_n_prime = 1usize;

    let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
    let mut best_cost = f64::INFINITY;
    let mut best: Option<CameraFromModel> = None;
    let mut needed = max_iter;
    let mut sample = Vec::with_capacity(m);
    let mut hyps = Vec::with_capacity(4);
    let mut iterations = 0;
    let mut s3 = Vec::with_capacity(m);
    let mut s2 = Vec::with_capacity(m);
    // Scratch of the local optimisation and the adaptive stopping rule (sized once).
    let mut scratch = Scratch {
        mask: Vec::with_capacity(n),
        p3: Vec::with_capacity(n),
        p2: Vec::with_capacity(n),
    };
    while iterations < max_iter.min(needed.max(adaptive.map_or(0, |a| a.1))) {
        iterations += 1;
        // Sample.
        let ok = if prosac && prosac_n < n {
            if iterations >= t_n_prime {
                prosac_n += 1;
                let next = t_n * prosac_n as f64 / (prosac_n - m) as f64;
                t_n_prime += (next - t_n).ceil().max(1.0) as usize;
                t_n = next;
            }
            let forced = order[prosac_n - 1];
            sample_distinct(
                &mut rng,
                &order[..prosac_n - 1],
                &pb.landmark,
                m,
                Some(forced),
                &mut sample,
            )
        } else {
            sample_distinct(
                &mut rng,
                &order[..prosac_n],
                &pb.landmark,
                m,
                None,
                &mut sample,
            )
        };
        if !ok {
            continue;
        }
        // Hypotheses.
        hyps.clear();
        match options.minimal_solver {
            MinimalSolver::P3p => {
                let x = [pb.p3[sample[0]], pb.p3[sample[1]], pb.p3[sample[2]]];
                let y = [pb.p2[sample[0]], pb.p2[sample[1]], pb.p2[sample[2]]];
                let (sols, k) = p3p_fixed(&x, &y);
                hyps.extend_from_slice(&sols[..k]);
            }
            MinimalSolver::Epnp { .. } => {
                s3.clear();
                s2.clear();
                s3.extend(sample.iter().map(|&i| pb.p3[i]));
                s2.extend(sample.iter().map(|&i| pb.p2[i]));
                hyps.extend(epnp(&s3, &s2));
            }
        }
        // Score.
        let mut improved = false;
        for h in &hyps {
            let c = pb.msac(h, thr2, best_cost);
            if c < best_cost {
                best_cost = c;
                best = Some(*h);
                improved = true;
            }
        }
        if !improved {
            continue;
        }
        if options.local_optimisation
            && let Some(b) = best
        {
            let (pose, cost) = local_optimisation(&pb, b, best_cost, thr2, &mut scratch);
            best = Some(pose);
            best_cost = cost;
        }
        if let (Some((conf, _)), Some(b)) = (adaptive, best) {
            let w = pb.inliers_into(&b, thr2, &mut scratch.mask) as f64 / n as f64;
            let denom = (1.0 - w.powi(m as i32)).ln();
            needed = if w >= 1.0 {
                0
            } else if denom < 0.0 {
                ((1.0 - conf).ln() / denom).ceil().min(max_iter as f64) as usize
            } else {
                max_iter
            };
        }
    }

    let Some(best) = best else {
        let st = PoseStatus::Degenerate {
            reason: "no sample gave a hypothesis",
        };
        return Ok(pb.finish(st, None, vec![false; n], iterations, zero, None));
    };
    let mut inl = pb.inliers(&best, thr2);
    let mut pose = best;
    if inl.iter().filter(|&&b| b).count() >= options.min_inliers && pb.distinct_landmarks(&inl) >= 4
    {
        for round in 0..3 {
            let (a, b) = pb.subset(&inl);
            let refit = match options.final_refit {
                // After the first round only the inlier set moves a little: LM suffices.
                FinalRefit::EpnpLm if round > 0 => refine_lm(&pose, &pb.scale, &a, &b, 30),
                FinalRefit::Lm => refine_lm(&pose, &pb.scale, &a, &b, 30),
                FinalRefit::None => pose,
                // Checked like every hypothesis: kept only when it scores no worse.
                FinalRefit::Epnp => match epnp(&a, &b) {
                    Some(e)
                        if pb.msac(&e, thr2, f64::INFINITY)
                            <= pb.msac(&pose, thr2, f64::INFINITY) =>
                    {
                        e
                    }
                    _ => pose,
                },
                FinalRefit::EpnpLm => {
                    let from_best = refine_lm(&pose, &pb.scale, &a, &b, 30);
                    let from_epnp = epnp(&a, &b).map(|p| refine_lm(&p, &pb.scale, &a, &b, 30));
                    match from_epnp {
                        Some(e)
                            if pb.msac(&e, thr2, f64::INFINITY)
                                < pb.msac(&from_best, thr2, f64::INFINITY) =>
                        {
                            e
                        }
                        _ => from_best,
                    }
                }
            };
            let new_inl = pb.inliers(&refit, thr2);
            pose = refit;
            if new_inl == inl || options.final_refit == FinalRefit::None {
                inl = new_inl;
                break;
            }
            inl = new_inl;
        }
    }
    let found = inl.iter().filter(|&&b| b).count();
    let landmarks = pb.distinct_landmarks(&inl);
    let nfa = Some(pb.log10_nfa(landmarks, options.threshold_px));
    let status = if found < options.min_inliers {
        PoseStatus::TooFewInliers {
            found,
            needed: options.min_inliers,
        }
    } else if landmarks < 4 {
        PoseStatus::Degenerate {
            reason: "the inliers hold fewer than 4 distinct landmarks",
        }
    } else {
        match options.acceptance {
            Acceptance::MinInliers => PoseStatus::Success,
            Acceptance::AContrario { max_nfa } => {
                if nfa.is_some_and(|v| v <= max_nfa.log10()) {
                    PoseStatus::Success
                } else {
                    PoseStatus::Unsupported {
                        landmarks,
                        needed: pb.landmarks_needed(options.threshold_px, max_nfa),
                    }
                }
            }
        }
    };
    Ok(pb.finish(status, Some(pose), inl, iterations, zero, nfa))
}

/// Reused buffers of [`local_optimisation`] and the stopping rule.
struct Scratch {
    mask: Vec<bool>,
    p3: Vec<Vector3<f64>>,
    p2: Vec<Vector2<f64>>,
}

/// LO step: LM on the inliers of `pose`, re-scored, repeated while the MSAC cost drops.
fn local_optimisation(
    pb: &Problem,
    mut pose: CameraFromModel,
    mut cost: f64,
    thr2: f64,
    scratch: &mut Scratch,
) -> (CameraFromModel, f64) {
    for _ in 0..4 {
        if pb.inliers_into(&pose, thr2, &mut scratch.mask) < 4 {
            break;
        }
        pb.subset_into(&scratch.mask, &mut scratch.p3, &mut scratch.p2);
        let cand = refine_lm(&pose, &pb.scale, &scratch.p3, &scratch.p2, 10);
        let c = pb.msac(&cand, thr2, f64::INFINITY);
        if c < cost {
            pose = cand;
            cost = c;
        } else {
            break;
        }
    }
    (pose, cost)
}

/// One frame of a batch.
#[derive(Debug, Clone, PartialEq)]
pub struct BatchProblem {
    /// Pixels.
    pub points_2d: Vec<[f64; 2]>,
    /// Model points.
    pub points_3d: Vec<[f64; 3]>,
    /// Channel tags (optional).
    pub channels: Option<Vec<u32>>,
    /// Landmark ids (optional, [`PointTags::landmarks`]).
    pub landmarks: Option<Vec<u32>>,
}

/// [`ransac_pnp`] on many frames in parallel (rayon, all cores). Frame `i` is seeded
/// with `options.seed + i`, so results do not depend on the thread count.
pub fn ransac_pnp_batch(
    problems: &[BatchProblem],
    camera: &PinholeCamera,
    options: &RansacOptions,
) -> Vec<Result<PnpResult>> {
    problems
        .par_iter()
        .enumerate()
        .map(|(i, p)| {
            let mut o = options.clone();
            o.seed = options.seed.wrapping_add(i as u64);
            let tags = PointTags {
                channels: p.channels.as_deref(),
                landmarks: p.landmarks.as_deref(),
                confidence: None,
            };
            ransac_pnp(&p.points_2d, &p.points_3d, camera, &tags, &o)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix3;

    fn camera() -> PinholeCamera {
        PinholeCamera::new(Matrix3::new(
            1500.0, 0.0, 400.0, 0.0, 1500.0, 360.0, 0.0, 0.0, 1.0,
        ))
        .expect("valid K")
    }

    fn landmarks() -> Vec<[f64; 3]> {
        (0..18)
            .map(|i| {
                let a = f64::from(i) * 0.7;
                [
                    200.0 * a.cos() + 0.1,
                    150.0 * a.sin(),
                    30.0 * (3.0 * a).sin(),
                ]
            })
            .collect()
    }

    #[test]
    fn float32_copies_are_the_same_landmark() {
        let l3 = landmarks();
        let rounded: Vec<[f64; 3]> = l3.iter().map(|p| p.map(|v| f64::from(v as f32))).collect();
        assert!(l3.iter().zip(&rounded).any(|(a, b)| a != b));
        let p3: Vec<[f64; 3]> = l3.iter().chain(&rounded).copied().collect();
        let p2 = vec![[400.0, 360.0]; 36];
        let pb = prepare(&p2, &p3, &camera(), &PointTags::default()).expect("valid");
        assert_eq!(pb.n_landmarks, 18);
        assert_eq!(pb.max_per_landmark, 2);
        for i in 0..18 {
            assert_eq!(pb.landmark[i], pb.landmark[i + 18]);
        }
        // Explicit ids say the same, and take precedence.
        let ids: Vec<u32> = (0..36).map(|i| 100 + i % 18).collect();
        let tags = PointTags {
            landmarks: Some(&ids),
            ..PointTags::default()
        };
        let pb = prepare(&p2, &p3, &camera(), &tags).expect("valid");
        assert_eq!(pb.n_landmarks, 18);
        // A sample never holds one landmark twice.
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let pool: Vec<usize> = (0..36).collect();
        let mut out = Vec::new();
        for _ in 0..1000 {
            assert!(sample_distinct(
                &mut rng,
                &pool,
                &pb.landmark,
                5,
                None,
                &mut out
            ));
            let mut l: Vec<u32> = out.iter().map(|&i| pb.landmark[i]).collect();
            l.sort_unstable();
            l.dedup();
            assert_eq!(l.len(), 5);
        }
    }

    #[test]
    fn an_id_naming_two_points_is_an_error() {
        let l3 = landmarks();
        let p3: Vec<[f64; 3]> = l3.iter().chain(&l3).copied().collect();
        let p2 = vec![[400.0, 360.0]; 36];
        let mut ids: Vec<u32> = (0..36).map(|i| i % 18).collect();
        ids[20] = 7;
        let tags = PointTags {
            landmarks: Some(&ids),
            ..PointTags::default()
        };
        let e = prepare(&p2, &p3, &camera(), &tags)
            .err()
            .expect("rows 7 and 20 differ");
        assert!(e.to_string().contains("rows 7 and 20"), "{e}");
    }

    #[test]
    fn nfa_follows_its_formula() {
        let l3 = landmarks();
        // 2D points over a 400 × (300 · 16/17) px box, one channel.
        let p2: Vec<[f64; 2]> = (0..18)
            .map(|i| {
                let a = f64::from(i);
                [
                    200.0 + 400.0 * (a / 17.0),
                    200.0 + 300.0 * ((a * 7.0) % 17.0) / 17.0,
                ]
            })
            .collect();
        let pb = prepare(&p2, &l3, &camera(), &PointTags::default()).expect("valid");
        let area = 400.0 * 300.0 * 16.0 / 17.0;
        assert!((pb.area_px2 - area).abs() < 1e-6, "{}", pb.area_px2);
        let q: f64 = std::f64::consts::PI * 400.0 / area;
        // k = 8: (18 − 3) · C(18, 8) · C(8, 3) · q⁵
        let want = (15.0 * 43_758.0 * 56.0 * q.powi(5)).log10();
        assert!((pb.log10_nfa(8, 20.0) - want).abs() < 1e-9);
        assert_eq!(pb.log10_nfa(3, 20.0), f64::INFINITY);
        let need = pb.landmarks_needed(20.0, 1.0);
        assert!(pb.log10_nfa(need, 20.0) <= 0.0 && pb.log10_nfa(need - 1, 20.0) > 0.0);
        // A threshold as large as the box: nothing can rule chance out.
        assert_eq!(pb.landmarks_needed(400.0, 1.0), 19);
    }
}
