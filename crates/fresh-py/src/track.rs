//! Bindings of `fresh_geometry::track`: the pose tracker, the covariance of a PnP pose
//! and projections with their covariance. Arrays in and out; the user-facing API
//! (dataclasses, docstrings) is `python/fresh/track.py`.

use fresh_geometry::nalgebra::{Matrix3, Matrix6, SMatrix, Vector3};
use fresh_geometry::{
    CameraFromModel, GeometryError, PoseMeasurement, PoseTracker as CoreTracker, TrackState,
    TrackStep, TrackerOptions, pose_covariance, project_with_covariance, smooth,
};
use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{
    IntoPyArray, PyArray2, PyArray3, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3,
};
use pyo3::prelude::*;
use pyo3::types::PyTuple;

use crate::errors::{PyFreshResult, detach};
use crate::geometry::{bad, camera, rows};

/// A fixed-size `R×C` matrix from a 2-D array, checking the shape.
fn matrix<const R: usize, const C: usize>(
    name: &'static str,
    a: &PyReadonlyArray2<'_, f64>,
) -> Result<SMatrix<f64, R, C>, GeometryError> {
    let v = a.as_array();
    if v.shape() != [R, C] {
        return Err(bad(
            name,
            format!("shape {:?}", v.shape()),
            &format!("must have shape ({R}, {C})"),
        ));
    }
    Ok(SMatrix::from_fn(|r, c| v[(r, c)]))
}

fn vector3(
    name: &'static str,
    a: &PyReadonlyArray1<'_, f64>,
) -> Result<Vector3<f64>, GeometryError> {
    let v = a.as_array();
    if v.len() != 3 {
        return Err(bad(
            name,
            format!("shape {:?}", v.shape()),
            "must have shape (3,)",
        ));
    }
    Ok(Vector3::new(v[0], v[1], v[2]))
}

fn points3(a: &PyReadonlyArray2<'_, f64>) -> Result<Vec<Vector3<f64>>, GeometryError> {
    Ok(rows::<3>("points_3d", a)?
        .into_iter()
        .map(Vector3::from)
        .collect())
}

/// A state as `(t_us, rotation 3×3, translation 3, angular velocity 3, linear velocity
/// 3, covariance 12×12)`.
fn state_to_py<'py>(py: Python<'py>, s: &TrackState) -> PyResult<Bound<'py, PyTuple>> {
    let r = Array2::from_shape_fn((3, 3), |(i, j)| s.pose.rotation[(i, j)]);
    let t = Array1::from_iter(s.pose.translation.iter().copied());
    let w = Array1::from_iter(s.angular_velocity_rad_s.iter().copied());
    let v = Array1::from_iter(s.linear_velocity_mm_s.iter().copied());
    let c = Array2::from_shape_fn((12, 12), |(i, j)| s.covariance[(i, j)]);
    PyTuple::new(
        py,
        [
            s.t_us.into_pyobject(py)?.into_any(),
            r.into_pyarray(py).into_any(),
            t.into_pyarray(py).into_any(),
            w.into_pyarray(py).into_any(),
            v.into_pyarray(py).into_any(),
            c.into_pyarray(py).into_any(),
        ],
    )
}

/// The tracker (`fresh_geometry::PoseTracker`).
#[pyclass(name = "PoseTracker", module = "fresh._fresh")]
struct PyPoseTracker {
    inner: CoreTracker,
}

#[pymethods]
impl PyPoseTracker {
    #[new]
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (
        angular_noise_rad2_s3, linear_noise_mm2_s3, initial_angular_speed_sigma_rad_s,
        initial_linear_speed_sigma_mm_s, gate_chi2, max_coast_s, reinit_after_rejections,
        confirm_after
    ))]
    fn new(
        angular_noise_rad2_s3: f64,
        linear_noise_mm2_s3: f64,
        initial_angular_speed_sigma_rad_s: f64,
        initial_linear_speed_sigma_mm_s: f64,
        gate_chi2: f64,
        max_coast_s: f64,
        reinit_after_rejections: usize,
        confirm_after: usize,
    ) -> PyFreshResult<Self> {
        let o = TrackerOptions {
            angular_noise_rad2_s3,
            linear_noise_mm2_s3,
            initial_angular_speed_sigma_rad_s,
            initial_linear_speed_sigma_mm_s,
            gate_chi2,
            max_coast_s,
            reinit_after_rejections,
            confirm_after,
        };
        Ok(Self {
            inner: CoreTracker::new(o)?,
        })
    }

    /// One frame: candidates as `rotations` (C×3×3), `translations` (C×3, mm) and
    /// `covariances` (C×6×6); returns `(event, state or None, mahalanobis2 or None,
    /// candidate or None, confirmed)`.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        t_us: i64,
        rotations: PyReadonlyArray3<'py, f64>,
        translations: PyReadonlyArray2<'py, f64>,
        covariances: PyReadonlyArray3<'py, f64>,
    ) -> PyFreshResult<Bound<'py, PyTuple>> {
        let cands = candidates(&rotations, &translations, &covariances)?;
        let inner = &mut self.inner;
        let step = detach(py, || inner.step(t_us, &cands))??;
        Ok(step_to_py(py, &step)?)
    }

    /// The state predicted at `t_us` (the prior of that frame), or `None` without a live
    /// track.
    fn predict<'py>(
        &self,
        py: Python<'py>,
        t_us: i64,
    ) -> PyFreshResult<Option<Bound<'py, PyTuple>>> {
        let inner = &self.inner;
        match detach(py, || inner.predict(t_us))?? {
            Some(s) => Ok(Some(state_to_py(py, &s)?)),
            None => Ok(None),
        }
    }

    /// Forgets the track.
    fn reset(&mut self) {
        self.inner.reset();
    }

    /// Whether the track is confirmed (`confirm_after` measurements passed its gate
    /// since it started): only then is its prediction fed back.
    #[getter]
    fn confirmed(&self) -> bool {
        self.inner.confirmed()
    }
}

/// Candidates of one frame as core measurements, checking the shapes.
fn candidates(
    rotations: &PyReadonlyArray3<'_, f64>,
    translations: &PyReadonlyArray2<'_, f64>,
    covariances: &PyReadonlyArray3<'_, f64>,
) -> Result<Vec<PoseMeasurement>, GeometryError> {
    let (r, t, c) = (
        rotations.as_array(),
        translations.as_array(),
        covariances.as_array(),
    );
    let n = r.shape()[0];
    if r.shape()[1..] != [3, 3] || t.shape() != [n, 3] || c.shape() != [n, 6, 6] {
        return Err(bad(
            "candidates",
            format!(
                "rotations {:?}, translations {:?}, covariances {:?}",
                r.shape(),
                t.shape(),
                c.shape()
            ),
            "must have shapes (C, 3, 3), (C, 3) and (C, 6, 6)",
        ));
    }
    Ok((0..n)
        .map(|i| PoseMeasurement {
            pose: CameraFromModel::new(
                Matrix3::from_fn(|a, b| r[(i, a, b)]),
                Vector3::from_fn(|a, _| t[(i, a)]),
            ),
            covariance: Matrix6::from_fn(|a, b| c[(i, a, b)]),
        })
        .collect())
}

/// A step as `(event, state or None, mahalanobis2 or None, candidate or None,
/// confirmed)`.
fn step_to_py<'py>(py: Python<'py>, step: &TrackStep) -> PyResult<Bound<'py, PyTuple>> {
    let state = match &step.state {
        Some(s) => state_to_py(py, s)?.into_any(),
        None => py.None().into_bound(py),
    };
    PyTuple::new(
        py,
        [
            step.event.name().into_pyobject(py)?.into_any(),
            state,
            step.mahalanobis2.into_pyobject(py)?.into_any(),
            step.candidate.into_pyobject(py)?.into_any(),
            step.confirmed.into_pyobject(py)?.to_owned().into_any(),
        ],
    )
}

/// One frame for the smoother: `(t_us, rotations, translations, covariances)`.
type FrameCandidates<'py> = (
    i64,
    PyReadonlyArray3<'py, f64>,
    PyReadonlyArray2<'py, f64>,
    PyReadonlyArray3<'py, f64>,
);

/// The fixed-interval smoother (`fresh_geometry::smooth`): `frames` a list of `(t_us,
/// rotations, translations, covariances)`; returns one step tuple per frame.
#[pyfunction]
#[allow(clippy::too_many_arguments)]
fn geometry_track_smooth<'py>(
    py: Python<'py>,
    angular_noise_rad2_s3: f64,
    linear_noise_mm2_s3: f64,
    initial_angular_speed_sigma_rad_s: f64,
    initial_linear_speed_sigma_mm_s: f64,
    gate_chi2: f64,
    max_coast_s: f64,
    reinit_after_rejections: usize,
    confirm_after: usize,
    frames: Vec<FrameCandidates<'py>>,
) -> PyFreshResult<Vec<Bound<'py, PyTuple>>> {
    let o = TrackerOptions {
        angular_noise_rad2_s3,
        linear_noise_mm2_s3,
        initial_angular_speed_sigma_rad_s,
        initial_linear_speed_sigma_mm_s,
        gate_chi2,
        max_coast_s,
        reinit_after_rejections,
        confirm_after,
    };
    let frames = frames
        .iter()
        .map(|(t, r, tr, c)| Ok((*t, candidates(r, tr, c)?)))
        .collect::<Result<Vec<_>, GeometryError>>()?;
    let steps = detach(py, || smooth(o, &frames))??;
    Ok(steps
        .iter()
        .map(|s| step_to_py(py, s))
        .collect::<PyResult<Vec<_>>>()?)
}

/// `σ² (JᵀJ)⁻¹` of a pose from its inliers' model points (6×6, `[δθ rad, δt mm]`).
#[pyfunction]
#[pyo3(signature = (rotation, translation, k, points_3d, sigma_px, distortion=None))]
fn geometry_pose_covariance<'py>(
    py: Python<'py>,
    rotation: PyReadonlyArray2<'py, f64>,
    translation: PyReadonlyArray1<'py, f64>,
    k: PyReadonlyArray2<'py, f64>,
    points_3d: PyReadonlyArray2<'py, f64>,
    sigma_px: f64,
    distortion: Option<PyReadonlyArray1<'py, f64>>,
) -> PyFreshResult<Bound<'py, PyArray2<f64>>> {
    let pose = CameraFromModel::new(
        matrix::<3, 3>("rotation", &rotation)?,
        vector3("translation", &translation)?,
    );
    let cam = camera(&k, distortion.as_ref())?;
    let p = points3(&points_3d)?;
    let c = detach(py, || pose_covariance(&pose, &cam, &p, sigma_px))??;
    Ok(Array2::from_shape_fn((6, 6), |(i, j)| c[(i, j)]).into_pyarray(py))
}

/// Projections (N×2) and their covariances (N×2×2).
type Projections<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray3<f64>>);

/// Undistorted pixel projections (N×2) of model points under an uncertain pose and
/// their covariances (N×2×2, px²).
#[pyfunction]
#[pyo3(signature = (rotation, translation, pose_covariance, k, points_3d, distortion=None))]
fn geometry_project_with_covariance<'py>(
    py: Python<'py>,
    rotation: PyReadonlyArray2<'py, f64>,
    translation: PyReadonlyArray1<'py, f64>,
    pose_covariance: PyReadonlyArray2<'py, f64>,
    k: PyReadonlyArray2<'py, f64>,
    points_3d: PyReadonlyArray2<'py, f64>,
    distortion: Option<PyReadonlyArray1<'py, f64>>,
) -> PyFreshResult<Projections<'py>> {
    let pose = CameraFromModel::new(
        matrix::<3, 3>("rotation", &rotation)?,
        vector3("translation", &translation)?,
    );
    let cov = matrix::<6, 6>("pose_covariance", &pose_covariance)?;
    let cam = camera(&k, distortion.as_ref())?;
    let p = points3(&points_3d)?;
    let out = detach(py, || project_with_covariance(&pose, &cov, &cam, &p))??;
    let uv = Array2::from_shape_fn((out.len(), 2), |(i, j)| out[i].0[j]);
    let c = Array3::from_shape_fn((out.len(), 2, 2), |(i, a, b)| out[i].1[(a, b)]);
    Ok((uv.into_pyarray(py), c.into_pyarray(py)))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(geometry_pose_covariance, m)?)?;
    m.add_function(wrap_pyfunction!(geometry_project_with_covariance, m)?)?;
    m.add_function(wrap_pyfunction!(geometry_track_smooth, m)?)?;
    m.add_class::<PyPoseTracker>()?;
    Ok(())
}
