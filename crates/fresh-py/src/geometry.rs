//! Bindings of `fresh-geometry`: thin wrappers that copy the borrowed NumPy rows into
//! the core's slices, release the GIL around the core call and return plain Python
//! objects and NumPy arrays. The user-facing API (validation of Python types, result
//! dataclasses, docstrings) is `python/fresh/geometry.py`.

use fresh_geometry::fusion::{self, Aggregation, FusionOptions, UncertaintyOptions};
use fresh_geometry::gating::{BoxGate as CoreGate, BoxGateOptions};
use fresh_geometry::nalgebra::{Matrix3, Vector3};
use fresh_geometry::{
    Acceptance, BatchProblem, BrownConrady, FinalRefit, GeometryError, Iterations, MinimalSolver,
    PinholeCamera, PnpOptions, PnpResult, PointTags, RansacOptions, metrics,
};
use fresh_geometry::{CameraFromModel, Surface, fill_dropout_masks, points_in_view};
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::errors::{PyFreshResult, detach};

pub(crate) fn bad(argument: &'static str, value: String, reason: &str) -> GeometryError {
    GeometryError::InvalidArgument {
        argument,
        value,
        reason: reason.to_string(),
    }
}

/// Rows of an `N×C` array as fixed-size arrays, checking the column count.
pub(crate) fn rows<const C: usize>(
    name: &'static str,
    a: &PyReadonlyArray2<'_, f64>,
) -> Result<Vec<[f64; C]>, GeometryError> {
    let v = a.as_array();
    if v.ncols() != C {
        return Err(bad(
            name,
            format!("shape {:?}", v.shape()),
            &format!("must have shape (N, {C})"),
        ));
    }
    Ok(v.rows()
        .into_iter()
        .map(|r| std::array::from_fn(|j| r[j]))
        .collect())
}

/// The camera of `K` (3×3) and OpenCV's distortion coefficients, checking the shape.
pub(crate) fn camera(
    k: &PyReadonlyArray2<'_, f64>,
    distortion: Option<&PyReadonlyArray1<'_, f64>>,
) -> Result<PinholeCamera, GeometryError> {
    let v = k.as_array();
    if v.shape() != [3, 3] {
        return Err(bad(
            "K",
            format!("shape {:?}", v.shape()),
            "must have shape (3, 3)",
        ));
    }
    let m = Matrix3::from_fn(|r, c| v[(r, c)]);
    let d = match distortion {
        Some(d) => BrownConrady::from_opencv(&d.as_array().to_vec())?,
        None => BrownConrady::default(),
    };
    PinholeCamera::with_distortion(m, d)
}

/// The RANSAC settings as `fresh.geometry` passes them: one dict whose keys are the
/// fields (one place for the option list of `ransac_pnp`, its batch and `fuse`).
#[derive(Debug, FromPyObject)]
#[pyo3(from_item_all)]
struct RansacArgs {
    threshold_px: f64,
    iterations: usize,
    adaptive: bool,
    confidence: f64,
    min_iterations: usize,
    solver: String,
    sample_size: usize,
    local_optimisation: bool,
    final_refit: String,
    min_inliers: usize,
    acceptance: String,
    max_nfa: f64,
    seed: u64,
    prosac: bool,
    zero_pose_on_failure: bool,
}

impl RansacArgs {
    fn options(&self) -> Result<RansacOptions, GeometryError> {
        let mut o = RansacOptions::default();
        o.threshold_px = self.threshold_px;
        o.iterations = if self.adaptive {
            Iterations::Adaptive {
                confidence: self.confidence,
                min_iterations: self.min_iterations,
                max_iterations: self.iterations,
            }
        } else {
            Iterations::Fixed(self.iterations)
        };
        o.minimal_solver = match self.solver.as_str() {
            "p3p" => MinimalSolver::P3p,
            "epnp" => MinimalSolver::Epnp {
                sample_size: self.sample_size,
            },
            other => {
                return Err(bad(
                    "solver",
                    format!("{other:?}"),
                    "must be 'p3p' or 'epnp'",
                ));
            }
        };
        o.final_refit = match self.final_refit.as_str() {
            "none" => FinalRefit::None,
            "epnp" => FinalRefit::Epnp,
            "epnp_lm" => FinalRefit::EpnpLm,
            "lm" => FinalRefit::Lm,
            other => {
                return Err(bad(
                    "final_refit",
                    format!("{other:?}"),
                    "must be 'none', 'epnp', 'epnp_lm' or 'lm'",
                ));
            }
        };
        o.local_optimisation = self.local_optimisation;
        o.min_inliers = self.min_inliers;
        o.acceptance = match self.acceptance.as_str() {
            "a_contrario" => Acceptance::AContrario {
                max_nfa: self.max_nfa,
            },
            "min_inliers" => Acceptance::MinInliers,
            other => {
                return Err(bad(
                    "acceptance",
                    format!("{other:?}"),
                    "must be 'a_contrario' or 'min_inliers'",
                ));
            }
        };
        o.seed = self.seed;
        o.prosac = self.prosac;
        o.zero_pose_on_failure = self.zero_pose_on_failure;
        Ok(o)
    }
}

fn result_dict<'py>(py: Python<'py>, r: &PnpResult) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("status", r.status.name())?;
    d.set_item("status_detail", r.status.to_string())?;
    match &r.camera_from_model {
        Some(p) => {
            let rot = Array2::from_shape_fn((3, 3), |(i, j)| p.rotation[(i, j)]);
            d.set_item("rotation", rot.into_pyarray(py))?;
            d.set_item(
                "translation",
                PyArray1::from_vec(py, p.translation.iter().copied().collect()),
            )?;
        }
        None => {
            d.set_item("rotation", py.None())?;
            d.set_item("translation", py.None())?;
        }
    }
    d.set_item("inliers", PyArray1::from_vec(py, r.inliers.clone()))?;
    let per: Vec<i64> = r.inliers_per_channel.iter().map(|&c| c as i64).collect();
    d.set_item("inliers_per_channel", PyArray1::from_vec(py, per))?;
    d.set_item("iterations", r.iterations)?;
    d.set_item("rmse_px", r.rmse_px)?;
    d.set_item("log10_nfa", r.log10_nfa)?;
    Ok(d)
}

/// EPnP (+ LM) on all points.
#[pyfunction]
#[pyo3(signature = (points_2d, points_3d, k, distortion=None, refine=true))]
fn geometry_solve_pnp<'py>(
    py: Python<'py>,
    points_2d: PyReadonlyArray2<'py, f64>,
    points_3d: PyReadonlyArray2<'py, f64>,
    k: PyReadonlyArray2<'py, f64>,
    distortion: Option<PyReadonlyArray1<'py, f64>>,
    refine: bool,
) -> PyFreshResult<Bound<'py, PyDict>> {
    let p2 = rows::<2>("points_2d", &points_2d)?;
    let p3 = rows::<3>("points_3d", &points_3d)?;
    let cam = camera(&k, distortion.as_ref())?;
    let mut o = PnpOptions::default();
    o.refine = refine;
    let r = detach(py, || fresh_geometry::solve_pnp(&p2, &p3, &cam, &o))??;
    Ok(result_dict(py, &r)?)
}

/// Per-row ids (channels, landmark ids) as `u32`: `name`'s length must be `n`; the core
/// checks what the ids mean (e.g. channel ids below 1024).
fn ids_vec(
    name: &'static str,
    ids: Option<&PyReadonlyArray1<'_, i64>>,
    n: usize,
) -> Result<Option<Vec<u32>>, GeometryError> {
    let Some(a) = ids else { return Ok(None) };
    let v = a.as_array();
    if v.len() != n {
        return Err(GeometryError::LengthMismatch {
            left: name,
            left_len: v.len(),
            right: "points_2d",
            right_len: n,
        });
    }
    v.iter()
        .enumerate()
        .map(|(i, &x)| {
            u32::try_from(x).map_err(|_| {
                bad(
                    name,
                    format!("{x} at index {i}"),
                    "ids must lie in [0, 2³²)",
                )
            })
        })
        .collect::<Result<Vec<_>, _>>()
        .map(Some)
}

/// RANSAC PnP over correspondences tagged by channel and landmark.
#[pyfunction]
#[pyo3(signature = (points_2d, points_3d, k, distortion, channels, landmarks, point_confidence, ransac))]
#[allow(clippy::too_many_arguments)]
fn geometry_ransac_pnp<'py>(
    py: Python<'py>,
    points_2d: PyReadonlyArray2<'py, f64>,
    points_3d: PyReadonlyArray2<'py, f64>,
    k: PyReadonlyArray2<'py, f64>,
    distortion: Option<PyReadonlyArray1<'py, f64>>,
    channels: Option<PyReadonlyArray1<'py, i64>>,
    landmarks: Option<PyReadonlyArray1<'py, i64>>,
    point_confidence: Option<PyReadonlyArray1<'py, f64>>,
    ransac: RansacArgs,
) -> PyFreshResult<Bound<'py, PyDict>> {
    let p2 = rows::<2>("points_2d", &points_2d)?;
    let p3 = rows::<3>("points_3d", &points_3d)?;
    let cam = camera(&k, distortion.as_ref())?;
    let ch = ids_vec("channels", channels.as_ref(), p2.len())?;
    let ids = ids_vec("landmark_ids", landmarks.as_ref(), p2.len())?;
    let pc: Option<Vec<f64>> = point_confidence.map(|c| c.as_array().to_vec());
    let o = ransac.options()?;
    let tags = PointTags {
        channels: ch.as_deref(),
        landmarks: ids.as_deref(),
        confidence: pc.as_deref(),
    };
    let r = detach(py, || fresh_geometry::ransac_pnp(&p2, &p3, &cam, &tags, &o))??;
    Ok(result_dict(py, &r)?)
}

/// RANSAC PnP on `F` frames (`points_2d` F×N×2, `points_3d` F×N×3) in parallel.
#[pyfunction]
#[pyo3(signature = (points_2d, points_3d, k, distortion, channels, landmarks, ransac))]
#[allow(clippy::too_many_arguments)]
fn geometry_ransac_pnp_batch<'py>(
    py: Python<'py>,
    points_2d: PyReadonlyArray3<'py, f64>,
    points_3d: PyReadonlyArray3<'py, f64>,
    k: PyReadonlyArray2<'py, f64>,
    distortion: Option<PyReadonlyArray1<'py, f64>>,
    channels: Option<PyReadonlyArray1<'py, i64>>,
    landmarks: Option<PyReadonlyArray1<'py, i64>>,
    ransac: RansacArgs,
) -> PyFreshResult<Vec<Bound<'py, PyDict>>> {
    let a2 = points_2d.as_array();
    let a3 = points_3d.as_array();
    if a2.shape()[2] != 2 {
        return Err(bad(
            "points_2d",
            format!("shape {:?}", a2.shape()),
            "must have shape (F, N, 2)",
        )
        .into());
    }
    if a3.shape()[2] != 3 {
        return Err(bad(
            "points_3d",
            format!("shape {:?}", a3.shape()),
            "must have shape (F, N, 3)",
        )
        .into());
    }
    if a2.shape()[0] != a3.shape()[0] {
        return Err(GeometryError::LengthMismatch {
            left: "points_2d (frames)",
            left_len: a2.shape()[0],
            right: "points_3d (frames)",
            right_len: a3.shape()[0],
        }
        .into());
    }
    let cam = camera(&k, distortion.as_ref())?;
    let ch = ids_vec("channels", channels.as_ref(), a2.shape()[1])?;
    let ids = ids_vec("landmark_ids", landmarks.as_ref(), a2.shape()[1])?;
    let problems: Vec<BatchProblem> = (0..a2.shape()[0])
        .map(|f| BatchProblem {
            points_2d: (0..a2.shape()[1])
                .map(|i| [a2[(f, i, 0)], a2[(f, i, 1)]])
                .collect(),
            points_3d: (0..a3.shape()[1])
                .map(|i| [a3[(f, i, 0)], a3[(f, i, 1)], a3[(f, i, 2)]])
                .collect(),
            channels: ch.clone(),
            landmarks: ids.clone(),
        })
        .collect();
    let o = ransac.options()?;
    let results = detach(py, || fresh_geometry::ransac_pnp_batch(&problems, &cam, &o))?;
    let mut out = Vec::with_capacity(results.len());
    for r in results {
        out.push(result_dict(py, &r?)?);
    }
    Ok(out)
}

/// Which of `points` (N×3, model) each camera (`camera_from_model`, F×4×4) sees past the
/// surface (`vertices` M×3, `faces` index lists): F×N booleans.
#[pyfunction]
fn geometry_points_in_view<'py>(
    py: Python<'py>,
    points: PyReadonlyArray2<'py, f64>,
    vertices: PyReadonlyArray2<'py, f64>,
    faces: Vec<Vec<usize>>,
    camera_from_model: PyReadonlyArray3<'py, f64>,
    tolerance: f64,
) -> PyFreshResult<Bound<'py, numpy::PyArray2<bool>>> {
    let p = rows::<3>("points", &points)?;
    let v = rows::<3>("vertices", &vertices)?;
    let t = camera_from_model.as_array();
    if t.shape()[1..] != [4, 4] {
        return Err(bad(
            "camera_from_model",
            format!("shape {:?}", t.shape()),
            "must have shape (F, 4, 4)",
        )
        .into());
    }
    let poses: Vec<CameraFromModel> = (0..t.shape()[0])
        .map(|f| {
            CameraFromModel::new(
                Matrix3::from_fn(|r, c| t[(f, r, c)]),
                Vector3::from_fn(|r, _| t[(f, r, 3)]),
            )
        })
        .collect();
    let surface = Surface::new(&v, &faces)?;
    let seen = detach(py, || {
        poses
            .iter()
            .map(|pose| points_in_view(&p, &surface, pose, tolerance))
            .collect::<Result<Vec<_>, _>>()
    })??;
    let flat: Vec<bool> = seen.concat();
    let out = Array2::from_shape_vec((poses.len(), p.len()), flat)
        .map_err(|e| bad("points_in_view", e.to_string(), "internal shape error"))?;
    Ok(out.into_pyarray(py))
}

/// CMKD, px.
#[pyfunction]
fn geometry_cmkd(
    keypoints_rgb: PyReadonlyArray2<'_, f64>,
    keypoints_event: PyReadonlyArray2<'_, f64>,
) -> PyFreshResult<f64> {
    let a = rows::<2>("keypoints_rgb", &keypoints_rgb)?;
    let b = rows::<2>("keypoints_event", &keypoints_event)?;
    Ok(fusion::cmkd_px(&a, &b)?)
}

fn box4(name: &'static str, b: &PyReadonlyArray1<'_, f64>) -> Result<[f64; 4], GeometryError> {
    let v = b.as_array();
    if v.len() != 4 {
        return Err(bad(
            name,
            format!("{} values", v.len()),
            "must be [x1, y1, x2, y2]",
        ));
    }
    Ok([v[0], v[1], v[2], v[3]])
}

/// α · diagonal(bbox), px.
#[pyfunction]
fn geometry_cmkd_threshold(bbox: PyReadonlyArray1<'_, f64>, alpha: f64) -> PyFreshResult<f64> {
    Ok(fusion::cmkd_threshold_px(&box4("bbox", &bbox)?, alpha)?)
}

/// The paper's α calibration from `F×Z×2` keypoint labels and `F×4` boxes.
#[pyfunction]
fn geometry_calibrate_alpha(
    keypoints: PyReadonlyArray3<'_, f64>,
    boxes: PyReadonlyArray2<'_, f64>,
) -> PyFreshResult<f64> {
    let kp = keypoints.as_array();
    if kp.shape()[2] != 2 {
        return Err(bad(
            "keypoints",
            format!("shape {:?}", kp.shape()),
            "must have shape (F, Z, 2)",
        )
        .into());
    }
    let frames: Vec<Vec<[f64; 2]>> = (0..kp.shape()[0])
        .map(|f| {
            (0..kp.shape()[1])
                .map(|z| [kp[(f, z, 0)], kp[(f, z, 1)]])
                .collect()
        })
        .collect();
    let b = rows::<4>("boxes", &boxes)?;
    Ok(fusion::calibrate_alpha(&frames, &b)?)
}

fn uncertainty_options(
    k_sigma: f64,
    aggregation: &str,
    ddof: usize,
) -> Result<UncertaintyOptions, GeometryError> {
    let mut o = UncertaintyOptions::default();
    o.k_sigma = k_sigma;
    o.ddof = ddof;
    o.aggregation = match aggregation {
        "mean" => Aggregation::Mean,
        "median" => Aggregation::Median,
        other => {
            return Err(bad(
                "aggregation",
                format!("{other:?}"),
                "must be 'mean' or 'median'",
            ));
        }
    };
    Ok(o)
}

/// Channel uncertainty, px, from `Q×Z×2` samples.
#[pyfunction]
fn geometry_channel_uncertainty(
    samples: PyReadonlyArray3<'_, f64>,
    k_sigma: f64,
    aggregation: &str,
    ddof: usize,
) -> PyFreshResult<f64> {
    let s = samples.as_array();
    let (q, z, c) = (s.shape()[0], s.shape()[1], s.shape()[2]);
    if c != 2 {
        return Err(bad(
            "samples",
            format!("shape {:?}", s.shape()),
            "must have shape (Q, Z, 2)",
        )
        .into());
    }
    let flat: Vec<f64> = s.iter().copied().collect();
    Ok(fusion::channel_uncertainty_px(
        &flat,
        q,
        z,
        &uncertainty_options(k_sigma, aggregation, ddof)?,
    )?)
}

/// The fusion decision for one frame.
#[pyfunction]
#[pyo3(signature = (landmarks_3d, keypoints_rgb, keypoints_event, bbox, uncertainty_rgb, uncertainty_event, k,
    distortion, alpha, ransac))]
#[allow(clippy::too_many_arguments)]
fn geometry_fuse<'py>(
    py: Python<'py>,
    landmarks_3d: PyReadonlyArray2<'py, f64>,
    keypoints_rgb: PyReadonlyArray2<'py, f64>,
    keypoints_event: PyReadonlyArray2<'py, f64>,
    bbox: PyReadonlyArray1<'py, f64>,
    uncertainty_rgb: Option<f64>,
    uncertainty_event: Option<f64>,
    k: PyReadonlyArray2<'py, f64>,
    distortion: Option<PyReadonlyArray1<'py, f64>>,
    alpha: f64,
    ransac: RansacArgs,
) -> PyFreshResult<Bound<'py, PyDict>> {
    let l3 = rows::<3>("landmarks_3d", &landmarks_3d)?;
    let kr = rows::<2>("keypoints_rgb", &keypoints_rgb)?;
    let ke = rows::<2>("keypoints_event", &keypoints_event)?;
    let b = box4("bbox", &bbox)?;
    let cam = camera(&k, distortion.as_ref())?;
    let mut o = FusionOptions::default();
    o.alpha = alpha;
    o.ransac = ransac.options()?;
    let r = detach(py, || {
        fusion::fuse(
            &l3,
            &kr,
            &ke,
            &b,
            uncertainty_rgb,
            uncertainty_event,
            &cam,
            &o,
        )
    })??;
    let d = PyDict::new(py);
    d.set_item("branch", r.branch.name())?;
    d.set_item("reason", &r.reason)?;
    d.set_item("cmkd_px", r.cmkd_px)?;
    d.set_item("threshold_px", r.threshold_px)?;
    d.set_item("uncertainty_rgb_px", r.uncertainty_rgb_px)?;
    d.set_item("uncertainty_event_px", r.uncertainty_event_px)?;
    d.set_item("pnp", result_dict(py, &r.pnp)?)?;
    Ok(d)
}

/// IoU per row of two `N×4` box arrays.
#[pyfunction]
fn geometry_iou<'py>(
    py: Python<'py>,
    boxes_a: PyReadonlyArray2<'py, f64>,
    boxes_b: PyReadonlyArray2<'py, f64>,
) -> PyFreshResult<Bound<'py, PyArray1<f64>>> {
    let a = rows::<4>("boxes_a", &boxes_a)?;
    let b = rows::<4>("boxes_b", &boxes_b)?;
    Ok(PyArray1::from_vec(py, metrics::ious(&a, &b)?))
}

/// Alg. 1 of the FRESH paper as a state machine.
#[pyclass(name = "BoxGate", module = "fresh._fresh")]
#[derive(Debug)]
struct PyBoxGate {
    inner: CoreGate,
}

#[pymethods]
impl PyBoxGate {
    #[new]
    #[pyo3(signature = (score_threshold=0.98, iou_threshold=0.6))]
    fn new(score_threshold: f64, iou_threshold: f64) -> PyFreshResult<Self> {
        let mut o = BoxGateOptions::default();
        o.score_threshold = score_threshold;
        o.iou_threshold = iou_threshold;
        Ok(Self {
            inner: CoreGate::new(o)?,
        })
    }

    /// Gates one frame; returns `(bbox, score, source)`.
    #[pyo3(signature = (bbox, score, fallback_bbox=None, fallback_score=None))]
    fn update<'py>(
        &mut self,
        py: Python<'py>,
        bbox: PyReadonlyArray1<'py, f64>,
        score: f64,
        fallback_bbox: Option<PyReadonlyArray1<'py, f64>>,
        fallback_score: Option<f64>,
    ) -> PyFreshResult<(Bound<'py, PyArray1<f64>>, f64, &'static str)> {
        let b = box4("bbox", &bbox)?;
        let fb = match (fallback_bbox, fallback_score) {
            (Some(fb), Some(fs)) => Some((box4("fallback_bbox", &fb)?, fs)),
            (None, None) => None,
            _ => {
                return Err(bad(
                    "fallback_bbox",
                    "one of two".into(),
                    "fallback_bbox and fallback_score go together",
                )
                .into());
            }
        };
        let g = self.inner.update(b, score, fb)?;
        Ok((
            PyArray1::from_vec(py, g.bbox.to_vec()),
            g.score,
            g.source.name(),
        ))
    }

    /// Forgets the history.
    fn reset(&mut self) {
        self.inner.reset();
    }

    /// `(bbox, score)` of the last good detection, or `None`.
    #[getter]
    fn last_good<'py>(&self, py: Python<'py>) -> Option<(Bound<'py, PyArray1<f64>>, f64)> {
        self.inner
            .last_good()
            .map(|(b, s)| (PyArray1::from_vec(py, b.to_vec()), s))
    }
}

fn opt_rows<const C: usize>(
    name: &'static str,
    a: &PyReadonlyArray2<'_, f64>,
    valid: Option<&PyReadonlyArray1<'_, bool>>,
) -> Result<Vec<Option<[f64; C]>>, GeometryError> {
    let r = rows::<C>(name, a)?;
    let Some(v) = valid else {
        return Ok(r.into_iter().map(Some).collect());
    };
    let v = v.as_array();
    if v.len() != r.len() {
        return Err(GeometryError::LengthMismatch {
            left: "valid",
            left_len: v.len(),
            right: name,
            right_len: r.len(),
        });
    }
    Ok(r.into_iter()
        .zip(v.iter())
        .map(|(x, &ok)| ok.then_some(x))
        .collect())
}

/// `ones + samples` rows of `values` MC-dropout values each: the first `ones` rows all
/// ones (the deterministic pass of a mask-input model), then `samples` masks of 0 or
/// `1 / (1 − rate)` from the xoshiro256++ stream of `seed` ([`fill_dropout_masks`]).
#[pyfunction]
#[pyo3(signature = (samples, values, rate, seed, ones=0))]
fn geometry_dropout_masks<'py>(
    py: Python<'py>,
    samples: usize,
    values: usize,
    rate: f64,
    seed: u64,
    ones: usize,
) -> PyFreshResult<Bound<'py, numpy::PyArray2<f32>>> {
    let rows = samples.checked_add(ones);
    let n = rows.and_then(|r| r.checked_mul(values));
    let (Some(rows), Some(n)) = (rows, n.filter(|&n| n <= (1usize << 34))) else {
        return Err(bad(
            "samples",
            format!("{samples} (+{ones}) × {values} values"),
            "the masks would exceed 2^34 values",
        )
        .into());
    };
    let data = detach(py, || {
        // zeroed pages come from the allocator untouched: each value is written once
        let mut v = vec![0f32; n];
        let (first, masks) = v.split_at_mut(ones * values);
        first.fill(1.0);
        fill_dropout_masks(masks, rate, seed).map(|()| v)
    })??;
    let arr = Array2::from_shape_vec((rows, values), data)
        .map_err(|e| bad("values", values.to_string(), &e.to_string()))?;
    Ok(arr.into_pyarray(py))
}

/// ω per frame.
#[pyfunction]
#[pyo3(signature = (t_true, t_est, valid=None))]
fn geometry_translation_errors<'py>(
    py: Python<'py>,
    t_true: PyReadonlyArray2<'py, f64>,
    t_est: PyReadonlyArray2<'py, f64>,
    valid: Option<PyReadonlyArray1<'py, bool>>,
) -> PyFreshResult<Bound<'py, PyArray1<f64>>> {
    let t = rows::<3>("t_true", &t_true)?;
    let e = opt_rows::<3>("t_est", &t_est, valid.as_ref())?;
    Ok(PyArray1::from_vec(py, metrics::translation_errors(&t, &e)?))
}

/// θ per frame, degrees, from scalar-first quaternions.
#[pyfunction]
#[pyo3(signature = (q_true, q_est, valid=None))]
fn geometry_rotation_errors_deg<'py>(
    py: Python<'py>,
    q_true: PyReadonlyArray2<'py, f64>,
    q_est: PyReadonlyArray2<'py, f64>,
    valid: Option<PyReadonlyArray1<'py, bool>>,
) -> PyFreshResult<Bound<'py, PyArray1<f64>>> {
    let t = rows::<4>("q_true", &q_true)?;
    let e = opt_rows::<4>("q_est", &q_est, valid.as_ref())?;
    Ok(PyArray1::from_vec(
        py,
        metrics::rotation_errors_deg(&t, &e)?,
    ))
}

/// Rotation matrices (`F×3×3`) → scalar-first quaternions (`F×4`).
#[pyfunction]
fn geometry_quaternions_from_rotations<'py>(
    py: Python<'py>,
    rotations: PyReadonlyArray3<'py, f64>,
) -> PyFreshResult<Bound<'py, numpy::PyArray2<f64>>> {
    let r = rotations.as_array();
    if r.shape()[1..] != [3, 3] {
        return Err(bad(
            "rotations",
            format!("shape {:?}", r.shape()),
            "must have shape (F, 3, 3)",
        )
        .into());
    }
    let f = r.shape()[0];
    let mut out = Array2::<f64>::zeros((f, 4));
    for i in 0..f {
        let m = Matrix3::from_fn(|a, b| r[(i, a, b)]);
        if !m.iter().all(|v| v.is_finite()) {
            return Err(GeometryError::NonFinite {
                argument: "rotations",
                index: i,
                value: f64::NAN,
            }
            .into());
        }
        let q = fresh_geometry::camera::rotation_to_quaternion_wxyz(&m);
        for j in 0..4 {
            out[(i, j)] = q[j];
        }
    }
    Ok(out.into_pyarray(py))
}

/// Fraction of `errors` strictly below `threshold` (optionally over frame indices).
#[pyfunction]
#[pyo3(signature = (errors, threshold, subset=None))]
fn geometry_success_rate(
    errors: PyReadonlyArray1<'_, f64>,
    threshold: f64,
    subset: Option<PyReadonlyArray1<'_, i64>>,
) -> PyFreshResult<f64> {
    let e = errors.as_array().to_vec();
    let s: Option<Vec<usize>> = match subset {
        Some(s) => Some(
            s.as_array()
                .iter()
                .map(|&i| {
                    usize::try_from(i)
                        .map_err(|_| bad("subset", i.to_string(), "frame indices must be ≥ 0"))
                })
                .collect::<Result<_, _>>()?,
        ),
        None => None,
    };
    Ok(metrics::success_rate(&e, threshold, s.as_deref())?)
}

/// Kelvins score per frame.
#[pyfunction]
#[pyo3(signature = (q_true, t_true, q_est, t_est, valid=None, spec2021=false))]
fn geometry_kelvins_scores<'py>(
    py: Python<'py>,
    q_true: PyReadonlyArray2<'py, f64>,
    t_true: PyReadonlyArray2<'py, f64>,
    q_est: PyReadonlyArray2<'py, f64>,
    t_est: PyReadonlyArray2<'py, f64>,
    valid: Option<PyReadonlyArray1<'py, bool>>,
    spec2021: bool,
) -> PyFreshResult<Bound<'py, PyArray1<f64>>> {
    let qt = rows::<4>("q_true", &q_true)?;
    let tt = rows::<3>("t_true", &t_true)?;
    let qe = opt_rows::<4>("q_est", &q_est, valid.as_ref())?;
    let te = opt_rows::<3>("t_est", &t_est, valid.as_ref())?;
    if qe.len() != te.len() {
        return Err(GeometryError::LengthMismatch {
            left: "q_est",
            left_len: qe.len(),
            right: "t_est",
            right_len: te.len(),
        }
        .into());
    }
    let est: Vec<Option<([f64; 4], [f64; 3])>> =
        qe.into_iter().zip(te).map(|(q, t)| q.zip(t)).collect();
    Ok(PyArray1::from_vec(
        py,
        metrics::kelvins_scores(&qt, &tt, &est, spec2021)?,
    ))
}

/// Adds the geometry functions to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(geometry_solve_pnp, m)?)?;
    m.add_function(wrap_pyfunction!(geometry_ransac_pnp, m)?)?;
    m.add_function(wrap_pyfunction!(geometry_ransac_pnp_batch, m)?)?;
    m.add_function(wrap_pyfunction!(geometry_cmkd, m)?)?;
    m.add_function(wrap_pyfunction!(geometry_cmkd_threshold, m)?)?;
    m.add_function(wrap_pyfunction!(geometry_calibrate_alpha, m)?)?;
    m.add_function(wrap_pyfunction!(geometry_channel_uncertainty, m)?)?;
    m.add_function(wrap_pyfunction!(geometry_fuse, m)?)?;
    m.add_function(wrap_pyfunction!(geometry_iou, m)?)?;
    m.add_function(wrap_pyfunction!(geometry_translation_errors, m)?)?;
    m.add_function(wrap_pyfunction!(geometry_rotation_errors_deg, m)?)?;
    m.add_function(wrap_pyfunction!(geometry_quaternions_from_rotations, m)?)?;
    m.add_function(wrap_pyfunction!(geometry_success_rate, m)?)?;
    m.add_function(wrap_pyfunction!(geometry_kelvins_scores, m)?)?;
    m.add_function(wrap_pyfunction!(geometry_points_in_view, m)?)?;
    m.add_function(wrap_pyfunction!(geometry_dropout_masks, m)?)?;
    m.add_class::<PyBoxGate>()?;
    Ok(())
}
