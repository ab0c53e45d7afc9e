//! A pose tracker over the per-frame PnP measurements: an error-state Kalman filter on
//! SO(3) × R³ with a constant-velocity model.
//!
//! Why a causal filter and not a sliding-window smoother: the measurements are whole
//! poses (each frame's RANSAC result with its covariance), not raw keypoints, so the
//! problem is linear-Gaussian up to the rotation's manifold, which an error-state filter
//! handles exactly to first order at a fixed cost of a few 12 × 12 products per frame
//! (microseconds); its prediction is available before the next frame's RANSAC runs,
//! which is what the feedback (a prior for RANSAC, the tie-breaker between symmetric
//! relabellings) needs, and its latency is zero frames. A fixed-lag smoother would
//! refine past poses at the cost of latency; offline evaluation can run the filter
//! backwards as well (not done here).
//!
//! State: the pose `camera_from_model` (`R`, `t` in mm), the angular velocity `ω` (rad/s,
//! camera frame, `R(t + Δt) = exp([ω Δt]×) R(t)`) and the linear velocity `v` (mm/s,
//! camera frame). The error state is `[δθ, δt, δω, δv]` (12), with the rotation error
//! left-multiplied, `R = exp([δθ]×) R̂`, the convention of [`crate::refine`]. Process
//! noise is white acceleration (angular and linear spectral densities). A measurement
//! is a pose with a 6 × 6 covariance in `[δθ (rad), δt (mm)]`; [`pose_covariance`]
//! derives one from the inliers of a PnP solution.
//!
//! Gating: a measurement whose squared Mahalanobis distance to the prediction exceeds
//! [`TrackerOptions::gate_chi2`] (χ² with 6 degrees of freedom) is rejected; several
//! candidate poses (for example the poses of a symmetric target's relabellings) can be
//! offered for one frame and the closest to the prediction is used. Re-initialisation:
//! after [`TrackerOptions::max_coast_s`] without an accepted measurement the track is
//! lost and the next measurement starts it anew; after
//! [`TrackerOptions::reinit_after_rejections`] consecutive rejected measurements the
//! filter, not the measurements, is taken to be wrong and restarts from the latest.
//! Confirmation: a track started from one measurement is tentative until
//! [`TrackerOptions::confirm_after`] measurements have passed its gate; a tentative
//! track restarts from the first measurement it rejects, so one wrong first pose does
//! not hold the right ones off for several frames, and [`PoseTracker::confirmed`] tells
//! the caller whether the prediction is yet worth feeding back (the RANSAC prior).

use nalgebra::{Matrix3, Matrix6, SMatrix, SVector, Vector2, Vector3, Vector6};

use crate::camera::{
    CameraFromModel, PinholeCamera, rotation_from_vector, rotation_to_quaternion_wxyz, skew,
};
use crate::error::{Result, check_finite, invalid};

/// 12 × 12 matrices of the error state.
pub type Matrix12 = SMatrix<f64, 12, 12>;
type Vector12 = SVector<f64, 12>;

/// Settings of a [`PoseTracker`]. The default noise densities fit a chaser's view of a
/// tumbling target whose rates change over about a second (the FRESH trajectories slow
/// to a pause): an angular acceleration of about 0.7 rad/s² and a linear one of about
/// 45 mm/s² sustained for a second, `q ≈ a² · 1 s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackerOptions {
    /// Spectral density of the white angular acceleration, rad²/s³: how fast the
    /// angular velocity may change (its standard deviation grows as `√(q Δt)`).
    pub angular_noise_rad2_s3: f64,
    /// Spectral density of the white linear acceleration, mm²/s³.
    pub linear_noise_mm2_s3: f64,
    /// Standard deviation of the angular velocity at initialisation, rad/s.
    pub initial_angular_speed_sigma_rad_s: f64,
    /// Standard deviation of the linear velocity at initialisation, mm/s.
    pub initial_linear_speed_sigma_mm_s: f64,
    /// Gate on the squared Mahalanobis distance of a measurement to the prediction
    /// (6 degrees of freedom; the default 22.46 is χ²₆ at 0.999).
    pub gate_chi2: f64,
    /// Time without an accepted measurement after which the track is lost, s.
    pub max_coast_s: f64,
    /// Consecutive rejected measurements after which the filter restarts from the
    /// latest one (0: never).
    pub reinit_after_rejections: usize,
    /// Measurements that must pass the gate after a (re)start before the track is
    /// confirmed (0: confirmed at once); a tentative track restarts from the first
    /// measurement it rejects.
    pub confirm_after: usize,
}

impl Default for TrackerOptions {
    fn default() -> Self {
        Self {
            angular_noise_rad2_s3: 0.5,
            linear_noise_mm2_s3: 2.0e3,
            initial_angular_speed_sigma_rad_s: 0.5,
            initial_linear_speed_sigma_mm_s: 100.0,
            gate_chi2: 22.46,
            max_coast_s: 2.0,
            reinit_after_rejections: 5,
            confirm_after: 2,
        }
    }
}

impl TrackerOptions {
    fn check(&self) -> Result<()> {
        let positive = [
            ("angular_noise_rad2_s3", self.angular_noise_rad2_s3),
            ("linear_noise_mm2_s3", self.linear_noise_mm2_s3),
            (
                "initial_angular_speed_sigma_rad_s",
                self.initial_angular_speed_sigma_rad_s,
            ),
            (
                "initial_linear_speed_sigma_mm_s",
                self.initial_linear_speed_sigma_mm_s,
            ),
            ("gate_chi2", self.gate_chi2),
            ("max_coast_s", self.max_coast_s),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(invalid(name, v, "must be a positive finite number"));
            }
        }
        Ok(())
    }
}

/// One measured pose and its covariance in `[δθ (rad), δt (mm)]` (left-multiplied
/// rotation error, camera frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseMeasurement {
    /// The measured `camera_from_model`.
    pub pose: CameraFromModel,
    /// Its 6 × 6 covariance.
    pub covariance: Matrix6<f64>,
}

/// What a [`PoseTracker::step`] did with the frame's measurement.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrackEvent {
    /// No track yet and no measurement: nothing to report.
    Uninitialised,
    /// The track started from this measurement.
    Initialised,
    /// The measurement passed the gate and updated the state.
    Updated,
    /// The measurement failed the gate: the state is the prediction.
    Rejected,
    /// No measurement: the state is the prediction.
    Coasted,
    /// The filter restarted from this measurement (after losing the track, after
    /// [`TrackerOptions::reinit_after_rejections`] rejections in a row, or at a
    /// tentative track's first rejection).
    Reinitialised,
}

impl TrackEvent {
    /// The name used in records: `uninitialised`, `initialised`, `updated`, `rejected`,
    /// `coasted`, `reinitialised`.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Uninitialised => "uninitialised",
            Self::Initialised => "initialised",
            Self::Updated => "updated",
            Self::Rejected => "rejected",
            Self::Coasted => "coasted",
            Self::Reinitialised => "reinitialised",
        }
    }
}

/// The filter's state at one time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackState {
    /// Time of the state, µs.
    pub t_us: i64,
    /// The pose `camera_from_model`.
    pub pose: CameraFromModel,
    /// Angular velocity, rad/s, camera frame.
    pub angular_velocity_rad_s: Vector3<f64>,
    /// Linear velocity, mm/s, camera frame.
    pub linear_velocity_mm_s: Vector3<f64>,
    /// Covariance of the error state `[δθ, δt, δω, δv]`.
    pub covariance: Matrix12,
}

impl TrackState {
    /// The 6 × 6 covariance of the pose, `[δθ (rad), δt (mm)]`.
    pub fn pose_covariance(&self) -> Matrix6<f64> {
        self.covariance.fixed_view::<6, 6>(0, 0).into_owned()
    }

    /// This state carried forward to `t_us` by the motion model, without measurement.
    fn predicted(&self, t_us: i64, opts: &TrackerOptions) -> TrackState {
        self.predicted_with_jacobian(t_us, opts).0
    }

    /// [`Self::predicted`] and the error-state transition `F` it used.
    fn predicted_with_jacobian(&self, t_us: i64, opts: &TrackerOptions) -> (TrackState, Matrix12) {
        let dt = (t_us - self.t_us) as f64 * 1e-6;
        if dt <= 0.0 {
            return (*self, Matrix12::identity());
        }
        let step = self.angular_velocity_rad_s * dt;
        let rot = rotation_from_vector(&step);
        let pose = CameraFromModel::new(
            rot * self.pose.rotation,
            self.pose.translation + self.linear_velocity_mm_s * dt,
        );
        let mut f = Matrix12::identity();
        f.fixed_view_mut::<3, 3>(0, 0).copy_from(&rot);
        f.fixed_view_mut::<3, 3>(0, 6)
            .copy_from(&(left_jacobian(&step) * dt));
        f.fixed_view_mut::<3, 3>(3, 9)
            .copy_from(&(Matrix3::identity() * dt));
        let mut q = Matrix12::zeros();
        let (d3, d2) = (dt * dt * dt / 3.0, dt * dt / 2.0);
        for (pos, vel, density) in [
            (0, 6, opts.angular_noise_rad2_s3),
            (3, 9, opts.linear_noise_mm2_s3),
        ] {
            for k in 0..3 {
                q[(pos + k, pos + k)] = density * d3;
                q[(pos + k, vel + k)] = density * d2;
                q[(vel + k, pos + k)] = density * d2;
                q[(vel + k, vel + k)] = density * dt;
            }
        }
        let covariance = symmetric(f * self.covariance * f.transpose() + q);
        let state = TrackState {
            t_us,
            pose,
            angular_velocity_rad_s: self.angular_velocity_rad_s,
            linear_velocity_mm_s: self.linear_velocity_mm_s,
            covariance,
        };
        (state, f)
    }

    /// The error-state difference `self ⊖ other`: `[log(R Rₒᵀ), t − tₒ, ω − ωₒ, v − vₒ]`.
    fn minus(&self, other: &TrackState) -> Vector12 {
        let w = rotation_log(&(self.pose.rotation * other.pose.rotation.transpose()));
        let dt = self.pose.translation - other.pose.translation;
        let dw = self.angular_velocity_rad_s - other.angular_velocity_rad_s;
        let dv = self.linear_velocity_mm_s - other.linear_velocity_mm_s;
        Vector12::from_iterator([
            w.x, w.y, w.z, dt.x, dt.y, dt.z, dw.x, dw.y, dw.z, dv.x, dv.y, dv.z,
        ])
    }

    /// `self ⊕ δ` for an error-state increment (the covariance kept).
    fn plus(&self, d: &Vector12) -> TrackState {
        let rot = rotation_from_vector(&Vector3::new(d[0], d[1], d[2]));
        TrackState {
            t_us: self.t_us,
            pose: CameraFromModel::new(
                orthonormal(rot * self.pose.rotation),
                self.pose.translation + Vector3::new(d[3], d[4], d[5]),
            ),
            angular_velocity_rad_s: self.angular_velocity_rad_s + Vector3::new(d[6], d[7], d[8]),
            linear_velocity_mm_s: self.linear_velocity_mm_s + Vector3::new(d[9], d[10], d[11]),
            covariance: self.covariance,
        }
    }

    /// The residual `[log(R_m R̂ᵀ), t_m − t̂]` of a measurement against this state.
    fn residual(&self, m: &PoseMeasurement) -> Vector6<f64> {
        let w = rotation_log(&(m.pose.rotation * self.pose.rotation.transpose()));
        let dt = m.pose.translation - self.pose.translation;
        Vector6::new(w.x, w.y, w.z, dt.x, dt.y, dt.z)
    }

    /// The innovation covariance `S = P_pose + Σ_m` and the squared Mahalanobis
    /// distance of `m`, or `None` when `S` is not positive definite.
    fn mahalanobis2(&self, m: &PoseMeasurement) -> Option<(f64, Matrix6<f64>, Vector6<f64>)> {
        let r = self.residual(m);
        let s = symmetric6(self.pose_covariance() + m.covariance);
        let chol = s.cholesky()?;
        let d2 = r.dot(&chol.solve(&r));
        d2.is_finite().then_some((d2, s, r))
    }

    /// The Kalman update with measurement `m` (Joseph form, then the reset of the
    /// rotation error's frame).
    fn updated(&self, m: &PoseMeasurement, s: &Matrix6<f64>, r: &Vector6<f64>) -> TrackState {
        let p = &self.covariance;
        // H = [I₆ 0]: P Hᵀ is the first 6 columns of P
        let pht = p.fixed_view::<12, 6>(0, 0).into_owned();
        let s_inv = s
            .cholesky()
            .map(|c| c.inverse())
            .unwrap_or_else(Matrix6::zeros);
        let gain = pht * s_inv;
        let dx: Vector12 = gain * r;
        let mut ikh = Matrix12::identity();
        ikh.fixed_view_mut::<12, 6>(0, 0)
            .copy_from(&(SMatrix::<f64, 12, 6>::identity() - gain));
        let mut cov = ikh * p * ikh.transpose() + gain * m.covariance * gain.transpose();
        let dtheta = Vector3::new(dx[0], dx[1], dx[2]);
        // reset: the error is re-expressed about the corrected rotation
        let mut g = Matrix12::identity();
        g.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(Matrix3::identity() - 0.5 * skew(&dtheta)));
        cov = symmetric(g * cov * g.transpose());
        TrackState {
            t_us: self.t_us,
            pose: CameraFromModel::new(
                orthonormal(rotation_from_vector(&dtheta) * self.pose.rotation),
                self.pose.translation + Vector3::new(dx[3], dx[4], dx[5]),
            ),
            angular_velocity_rad_s: self.angular_velocity_rad_s + Vector3::new(dx[6], dx[7], dx[8]),
            linear_velocity_mm_s: self.linear_velocity_mm_s + Vector3::new(dx[9], dx[10], dx[11]),
            covariance: cov,
        }
    }
}

/// What [`PoseTracker::step`] returns for one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackStep {
    /// What happened to the measurement.
    pub event: TrackEvent,
    /// The state after the step (`None` before the first measurement, or after the
    /// track was lost and not yet restarted).
    pub state: Option<TrackState>,
    /// Squared Mahalanobis distance of the measurement used (or of the closest
    /// candidate, when rejected) to the prediction.
    pub mahalanobis2: Option<f64>,
    /// Index of the candidate measurement used (or of the closest, when rejected).
    pub candidate: Option<usize>,
    /// Whether the track is confirmed after the step ([`TrackerOptions::confirm_after`]).
    pub confirmed: bool,
}

/// The tracker: call [`PoseTracker::step`] once per frame, in time order.
#[derive(Debug, Clone)]
pub struct PoseTracker {
    options: TrackerOptions,
    state: Option<TrackState>,
    last_accepted_us: i64,
    rejections: usize,
    /// Measurements accepted since the track's last (re)start.
    accepted: usize,
    /// A track was started since the last reset (a new start is a re-initialisation).
    started: bool,
}

impl PoseTracker {
    /// A tracker without a track yet.
    pub fn new(options: TrackerOptions) -> Result<Self> {
        options.check()?;
        Ok(Self {
            options,
            state: None,
            last_accepted_us: 0,
            rejections: 0,
            accepted: 0,
            started: false,
        })
    }

    /// The settings.
    pub fn options(&self) -> &TrackerOptions {
        &self.options
    }

    /// The state after the last step.
    pub fn state(&self) -> Option<&TrackState> {
        self.state.as_ref()
    }

    /// Forgets the track (a new sequence).
    pub fn reset(&mut self) {
        self.state = None;
        self.rejections = 0;
        self.accepted = 0;
        self.started = false;
    }

    /// Whether there is a track and [`TrackerOptions::confirm_after`] measurements have
    /// passed its gate since it (re)started: a tentative track's prediction rests on one
    /// pose, which may be wrong, and is no prior to feed back yet.
    pub fn confirmed(&self) -> bool {
        self.state.is_some() && self.accepted >= self.options.confirm_after
    }

    /// The state predicted at `t_us` from the last step, without changing the tracker:
    /// the prior for the frame at `t_us` (`None` without a live track). `t_us` earlier
    /// than the last step is an error.
    pub fn predict(&self, t_us: i64) -> Result<Option<TrackState>> {
        let Some(s) = self.state.as_ref() else {
            return Ok(None);
        };
        if t_us < s.t_us {
            return Err(invalid(
                "t_us",
                t_us,
                format!("is earlier than the last step's {} µs", s.t_us),
            ));
        }
        if self.lost_at(t_us) {
            return Ok(None);
        }
        Ok(Some(s.predicted(t_us, &self.options)))
    }

    fn lost_at(&self, t_us: i64) -> bool {
        (t_us - self.last_accepted_us) as f64 * 1e-6 > self.options.max_coast_s
    }

    fn start(&mut self, t_us: i64, m: &PoseMeasurement) -> TrackState {
        let o = &self.options;
        let mut cov = Matrix12::zeros();
        cov.fixed_view_mut::<6, 6>(0, 0)
            .copy_from(&symmetric6(m.covariance));
        for k in 0..3 {
            cov[(6 + k, 6 + k)] = o.initial_angular_speed_sigma_rad_s.powi(2);
            cov[(9 + k, 9 + k)] = o.initial_linear_speed_sigma_mm_s.powi(2);
        }
        self.last_accepted_us = t_us;
        self.rejections = 0;
        self.accepted = 0;
        self.started = true;
        TrackState {
            t_us,
            pose: CameraFromModel::new(orthonormal(m.pose.rotation), m.pose.translation),
            angular_velocity_rad_s: Vector3::zeros(),
            linear_velocity_mm_s: Vector3::zeros(),
            covariance: cov,
        }
    }

    /// One frame at `t_us` (non-decreasing) with its candidate measurements (none: the
    /// frame gave no pose; several: alternatives of which at most one is used, the one
    /// closest to the prediction, e.g. a symmetric target's relabellings).
    pub fn step(&mut self, t_us: i64, candidates: &[PoseMeasurement]) -> Result<TrackStep> {
        for m in candidates {
            check_finite("measurement pose", m.pose.rotation.iter())?;
            check_finite("measurement pose", m.pose.translation.iter())?;
            check_finite("measurement covariance", m.covariance.iter())?;
            if m.covariance.cholesky().is_none() {
                return Err(invalid(
                    "measurement covariance",
                    format!("{:?}", m.covariance.diagonal().as_slice()),
                    "must be symmetric positive definite",
                ));
            }
        }
        if let Some(s) = &self.state
            && t_us < s.t_us
        {
            return Err(invalid(
                "t_us",
                t_us,
                format!(
                    "frames must come in time order: the last was at {} µs",
                    s.t_us
                ),
            ));
        }
        let lost = self.state.is_some() && self.lost_at(t_us);
        let prior = if lost {
            None
        } else {
            self.state.map(|s| s.predicted(t_us, &self.options))
        };
        let Some(prior) = prior else {
            // no live track: start from the first candidate, if any
            let Some(m) = candidates.first() else {
                self.state = None;
                return Ok(TrackStep {
                    event: TrackEvent::Uninitialised,
                    state: None,
                    mahalanobis2: None,
                    candidate: None,
                    confirmed: false,
                });
            };
            let event = if self.started {
                TrackEvent::Reinitialised
            } else {
                TrackEvent::Initialised
            };
            let s = self.start(t_us, m);
            self.state = Some(s);
            return Ok(TrackStep {
                event,
                state: Some(s),
                mahalanobis2: None,
                candidate: Some(0),
                confirmed: self.confirmed(),
            });
        };
        let best = candidates
            .iter()
            .enumerate()
            .filter_map(|(i, m)| prior.mahalanobis2(m).map(|(d2, s, r)| (i, d2, s, r)))
            .min_by(|a, b| a.1.total_cmp(&b.1));
        let Some((i, d2, s, r)) = best else {
            self.state = Some(prior);
            return Ok(TrackStep {
                event: TrackEvent::Coasted,
                state: Some(prior),
                mahalanobis2: None,
                candidate: None,
                confirmed: self.confirmed(),
            });
        };
        if d2 <= self.options.gate_chi2 {
            let post = prior.updated(&candidates[i], &s, &r);
            self.state = Some(post);
            self.last_accepted_us = t_us;
            self.rejections = 0;
            self.accepted += 1;
            return Ok(TrackStep {
                event: TrackEvent::Updated,
                state: Some(post),
                mahalanobis2: Some(d2),
                candidate: Some(i),
                confirmed: self.confirmed(),
            });
        }
        self.rejections += 1;
        let n = self.options.reinit_after_rejections;
        // a tentative track rests on one pose: the disagreeing measurement is as
        // likely the right one, and the newer
        if !self.confirmed() || (n > 0 && self.rejections >= n) {
            let s = self.start(t_us, &candidates[i]);
            self.state = Some(s);
            return Ok(TrackStep {
                event: TrackEvent::Reinitialised,
                state: Some(s),
                mahalanobis2: Some(d2),
                candidate: Some(i),
                confirmed: self.confirmed(),
            });
        }
        self.state = Some(prior);
        Ok(TrackStep {
            event: TrackEvent::Rejected,
            state: Some(prior),
            mahalanobis2: Some(d2),
            candidate: Some(i),
            confirmed: self.confirmed(),
        })
    }
}

/// The fixed-interval smoother for offline use: [`PoseTracker`] run forward over the
/// frames (`(t_us, candidates)` in time order, as for [`PoseTracker::step`]), then the
/// Rauch-Tung-Striebel pass backward over each stretch of the track (from a start or
/// re-initialisation to the frame before the next), so every state uses the frames after
/// it as well. Returns the forward steps with their states replaced by the smoothed
/// ones (`None` where the filter had none). Its latency is the whole sequence: for
/// evaluation, not for live use.
pub fn smooth(
    options: TrackerOptions,
    frames: &[(i64, Vec<PoseMeasurement>)],
) -> Result<Vec<TrackStep>> {
    let mut tracker = PoseTracker::new(options)?;
    let mut steps = Vec::with_capacity(frames.len());
    for (t_us, cands) in frames {
        steps.push(tracker.step(*t_us, cands)?);
    }
    let starts = |e: TrackEvent| matches!(e, TrackEvent::Initialised | TrackEvent::Reinitialised);
    // backward, within each stretch of consecutive states
    let mut k = steps.len();
    while k > 0 {
        k -= 1;
        let Some(last) = steps[k].state else {
            continue;
        };
        let mut smoothed = last;
        let mut j = k;
        while j > 0 && !starts(steps[j].event) {
            let Some(filtered) = steps[j - 1].state else {
                break;
            };
            let (pred, f) = filtered.predicted_with_jacobian(smoothed.t_us, &options);
            let Some(pp_inv) = symmetric(pred.covariance).cholesky().map(|c| c.inverse()) else {
                break;
            };
            let gain = filtered.covariance * f.transpose() * pp_inv;
            let d = gain * smoothed.minus(&pred);
            let mut s = filtered.plus(&d);
            s.covariance = symmetric(
                filtered.covariance
                    + gain * (smoothed.covariance - pred.covariance) * gain.transpose(),
            );
            steps[j - 1].state = Some(s);
            smoothed = s;
            j -= 1;
        }
        k = j;
    }
    Ok(steps)
}

/// The covariance of a PnP pose from its inlier correspondences: `σ² (JᵀJ)⁻¹`, with `J`
/// the Jacobian of the pixel reprojections with respect to `[δθ, δt]` (the rotation
/// error left-multiplied, as in [`crate::refine`]) and `σ` the keypoints' pixel noise
/// (per coordinate, in undistorted pixels). `points_3d` are the inliers' model points;
/// the Jacobian is taken at the pose, so their measured pixels are not needed. Fails
/// when the inliers do not constrain all six degrees of freedom.
pub fn pose_covariance(
    pose: &CameraFromModel,
    camera: &PinholeCamera,
    points_3d: &[Vector3<f64>],
    sigma_px: f64,
) -> Result<Matrix6<f64>> {
    check_finite("points_3d", points_3d.iter().flat_map(|p| p.iter()))?;
    if !(sigma_px.is_finite() && sigma_px > 0.0) {
        return Err(invalid(
            "sigma_px",
            sigma_px,
            "must be a positive finite number",
        ));
    }
    if points_3d.len() < 3 {
        return Err(crate::error::GeometryError::TooFewPoints {
            argument: "points_3d",
            got: points_3d.len(),
            needed: 3,
        });
    }
    let mut jtj = Matrix6::<f64>::zeros();
    for p in points_3d {
        let Some((_, rows)) = pixel_jacobian(pose, camera, p) else {
            return Err(invalid(
                "points_3d",
                format!("{:?}", p.as_slice()),
                "lies behind the camera under the pose",
            ));
        };
        for j in rows {
            jtj += j * j.transpose();
        }
    }
    let inv = jtj
        .try_inverse()
        .filter(|m| m.iter().all(|v| v.is_finite()));
    let Some(inv) = inv.filter(|m| symmetric6(*m).cholesky().is_some()) else {
        return Err(invalid(
            "points_3d",
            format!("{} points", points_3d.len()),
            "do not constrain the pose (degenerate configuration)",
        ));
    };
    Ok(symmetric6(inv * sigma_px * sigma_px))
}

/// The undistorted pixel projection of a model point and the two rows of its Jacobian
/// with respect to `[δθ, δt]` (left-multiplied rotation error); `None` behind the camera.
fn pixel_jacobian(
    pose: &CameraFromModel,
    camera: &PinholeCamera,
    p: &Vector3<f64>,
) -> Option<(Vector2<f64>, [Vector6<f64>; 2])> {
    let k = camera.k();
    let (fx, s, fy) = (k[(0, 0)], k[(0, 1)], k[(1, 1)]);
    let rp = pose.rotation * p;
    let x = rp + pose.translation;
    if x.z <= 1e-12 {
        return None;
    }
    let iz = 1.0 / x.z;
    let (u, v) = (x.x * iz, x.y * iz);
    let du = Vector3::new(iz, 0.0, -u * iz);
    let dv = Vector3::new(0.0, iz, -v * iz);
    // dX/dθ = -[R p]×, dX/dt = I
    let minus_skew = -skew(&rp);
    let row = |g: Vector3<f64>| {
        let jw = minus_skew.transpose() * g;
        Vector6::new(jw.x, jw.y, jw.z, g.x, g.y, g.z)
    };
    let uv = camera.apply_k(Vector2::new(u, v));
    Some((uv, [row(du * fx + dv * s), row(dv * fy)]))
}

/// The undistorted pixel projections of model points under a pose known up to the 6 × 6
/// covariance `pose_covariance` (`[δθ (rad), δt (mm)]`), and each projection's 2 × 2
/// covariance (px², first order): where a tracker's prediction expects each landmark.
/// A point behind the camera is an error.
pub fn project_with_covariance(
    pose: &CameraFromModel,
    pose_covariance: &Matrix6<f64>,
    camera: &PinholeCamera,
    points_3d: &[Vector3<f64>],
) -> Result<Vec<(Vector2<f64>, nalgebra::Matrix2<f64>)>> {
    check_finite("points_3d", points_3d.iter().flat_map(|p| p.iter()))?;
    check_finite("pose_covariance", pose_covariance.iter())?;
    points_3d
        .iter()
        .map(|p| {
            let (uv, [a, b]) = pixel_jacobian(pose, camera, p).ok_or_else(|| {
                invalid(
                    "points_3d",
                    format!("{:?}", p.as_slice()),
                    "lies behind the camera under the pose",
                )
            })?;
            let (pa, pb) = (pose_covariance * a, pose_covariance * b);
            let c = nalgebra::Matrix2::new(a.dot(&pa), a.dot(&pb), b.dot(&pa), b.dot(&pb));
            Ok((uv, c))
        })
        .collect()
}

/// The rotation vector `φ` with `exp([φ]×) = r`, through the unit quaternion (Shepperd's
/// method), so that rotations a rounding error away from the identity give a tiny `φ`
/// rather than the NaN of an arccos of a trace just above 3.
fn rotation_log(r: &Matrix3<f64>) -> Vector3<f64> {
    let [w, x, y, z] = rotation_to_quaternion_wxyz(r);
    let v = Vector3::new(x, y, z);
    let s = v.norm();
    if s < 1e-12 {
        return v * (2.0 / w.max(1e-300));
    }
    // w >= 0: the angle 2·atan2(s, w) lies in [0, π]
    v * (2.0 * s.atan2(w) / s)
}

/// The left Jacobian of SO(3) at `φ`: `exp([φ + δ]×) ≈ exp([J_l(φ) δ]×) exp([φ]×)`.
fn left_jacobian(phi: &Vector3<f64>) -> Matrix3<f64> {
    let theta = phi.norm();
    let w = skew(phi);
    if theta < 1e-6 {
        return Matrix3::identity() + 0.5 * w;
    }
    let t2 = theta * theta;
    Matrix3::identity()
        + w * ((1.0 - theta.cos()) / t2)
        + w * w * ((theta - theta.sin()) / (t2 * theta))
}

fn orthonormal(r: Matrix3<f64>) -> Matrix3<f64> {
    let svd = r.svd(true, true);
    match (svd.u, svd.v_t) {
        (Some(u), Some(vt)) if (u * vt).determinant() > 0.0 => u * vt,
        _ => r,
    }
}

fn symmetric(m: Matrix12) -> Matrix12 {
    (m + m.transpose()) * 0.5
}

fn symmetric6(m: Matrix6<f64>) -> Matrix6<f64> {
    (m + m.transpose()) * 0.5
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A standard normal draw (Box-Muller).
    fn normal(rng: &mut ChaCha8Rng) -> f64 {
        let u1: f64 = rng.random::<f64>().max(1e-300);
        let u2: f64 = rng.random();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// A draw of N(0, Σ).
    fn draw(rng: &mut ChaCha8Rng, cov: &Matrix6<f64>) -> Vector6<f64> {
        let l = cov.cholesky().expect("positive definite").l();
        l * Vector6::from_fn(|_, _| normal(rng))
    }

    fn measurement(
        truth: &CameraFromModel,
        cov: &Matrix6<f64>,
        rng: &mut ChaCha8Rng,
    ) -> PoseMeasurement {
        let e = draw(rng, cov);
        PoseMeasurement {
            pose: CameraFromModel::new(
                rotation_from_vector(&Vector3::new(e[0], e[1], e[2])) * truth.rotation,
                truth.translation + Vector3::new(e[3], e[4], e[5]),
            ),
            covariance: *cov,
        }
    }

    fn error(est: &TrackState, truth: &CameraFromModel) -> Vector6<f64> {
        let m = PoseMeasurement {
            pose: *truth,
            covariance: Matrix6::identity(),
        };
        est.residual(&m)
    }

    fn meas_cov() -> Matrix6<f64> {
        Matrix6::from_diagonal(&Vector6::new(
            0.02f64.powi(2),
            0.02f64.powi(2),
            0.01f64.powi(2),
            2.0f64.powi(2),
            2.0f64.powi(2),
            8.0f64.powi(2),
        ))
    }

    /// A trajectory that follows the filter's own model: constant velocities changed
    /// by white acceleration of the given densities.
    struct Truth {
        pose: CameraFromModel,
        w: Vector3<f64>,
        v: Vector3<f64>,
    }

    impl Truth {
        fn advance(&mut self, dt: f64, o: &TrackerOptions, rng: &mut ChaCha8Rng) {
            // exact discretisation of white acceleration is correlated; sampling the
            // velocity change at the step's end and integrating with the mean velocity
            // keeps the truth inside the model's statistics to first order
            let dw = Vector3::from_fn(|_, _| normal(rng)) * (o.angular_noise_rad2_s3 * dt).sqrt();
            let dv = Vector3::from_fn(|_, _| normal(rng)) * (o.linear_noise_mm2_s3 * dt).sqrt();
            let w_mid = self.w + 0.5 * dw;
            let v_mid = self.v + 0.5 * dv;
            self.pose = CameraFromModel::new(
                rotation_from_vector(&(w_mid * dt)) * self.pose.rotation,
                self.pose.translation + v_mid * dt,
            );
            self.w += dw;
            self.v += dv;
        }
    }

    fn start_truth() -> Truth {
        Truth {
            pose: CameraFromModel::new(
                rotation_from_vector(&Vector3::new(0.3, -0.2, 1.0)),
                Vector3::new(10.0, -20.0, 700.0),
            ),
            w: Vector3::new(0.05, 0.2, -0.1),
            v: Vector3::new(5.0, 0.0, -10.0),
        }
    }

    #[test]
    fn the_normalised_estimation_error_is_within_its_chi2_bounds() {
        let o = TrackerOptions::default();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let dt_us = 33_333;
        let (runs, frames) = (40, 150);
        let mut nees_sum = 0.0;
        let mut count = 0usize;
        for _ in 0..runs {
            let mut truth = start_truth();
            let mut tr = PoseTracker::new(o).expect("options");
            for k in 0..frames {
                if k > 0 {
                    truth.advance(dt_us as f64 * 1e-6, &o, &mut rng);
                }
                let m = measurement(&truth.pose, &meas_cov(), &mut rng);
                let step = tr.step(k as i64 * dt_us, &[m]).expect("step");
                let s = step.state.expect("tracked");
                if k >= 30 {
                    let e = error(&s, &truth.pose);
                    let p = s.pose_covariance();
                    nees_sum += e.dot(&p.cholesky().expect("pd").solve(&e));
                    count += 1;
                }
            }
        }
        let nees = nees_sum / count as f64;
        // the mean of `count` χ²₆ draws (correlated in time): 6 within a generous band
        assert!(
            (4.5..7.5).contains(&nees),
            "average NEES {nees} (6 expected)"
        );
    }

    #[test]
    fn ten_thousand_frames_do_not_diverge() {
        let o = TrackerOptions::default();
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut truth = start_truth();
        let mut tr = PoseTracker::new(o).expect("options");
        let (mut outliers_rejected, mut good_rejected, mut good) = (0, 0, 0);
        for k in 0..10_000i64 {
            if k > 0 {
                truth.advance(0.033_333, &o, &mut rng);
            }
            // every tenth frame gives nothing, one in fifty an outlier
            let cands = if k % 10 == 5 {
                vec![]
            } else if k % 50 == 7 {
                let mut m = measurement(&truth.pose, &meas_cov(), &mut rng);
                m.pose.translation += Vector3::new(200.0, 0.0, 0.0);
                vec![m]
            } else {
                vec![measurement(&truth.pose, &meas_cov(), &mut rng)]
            };
            let step = tr.step(k * 33_333, &cands).expect("step");
            let outlier = k % 50 == 7;
            let rejected = step.event == TrackEvent::Rejected;
            if outlier {
                outliers_rejected += rejected as usize;
            } else if !cands.is_empty() && k > 0 {
                good += 1;
                good_rejected += rejected as usize;
            }
            let s = step.state.expect("tracked");
            let e = error(&s, &truth.pose);
            assert!(
                e.fixed_rows::<3>(0).norm() < 0.1 && e.fixed_rows::<3>(3).norm() < 30.0,
                "frame {k}: error {e}"
            );
            assert!(s.covariance.iter().all(|v| v.is_finite()));
        }
        assert_eq!(outliers_rejected, 200, "every outlier is rejected");
        // the gate is χ²₆ at 0.999: about 0.1 % of the good measurements fail it
        let share = good_rejected as f64 / good as f64;
        assert!(
            share < 0.003,
            "{good_rejected} of {good} good measurements rejected"
        );
    }

    #[test]
    fn a_gap_is_bridged_with_growing_covariance_then_the_track_is_lost() {
        let o = TrackerOptions::default();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut truth = start_truth();
        let mut tr = PoseTracker::new(o).expect("options");
        for k in 0..30i64 {
            if k > 0 {
                truth.advance(0.033_333, &o, &mut rng);
            }
            tr.step(
                k * 33_333,
                &[measurement(&truth.pose, &meas_cov(), &mut rng)],
            )
            .expect("step");
        }
        let mut last_trace = tr.state().expect("tracked").pose_covariance().trace();
        // a gap shorter than max_coast_s: predicted poses, covariance growing
        for k in 30..60i64 {
            truth.advance(0.033_333, &o, &mut rng);
            let step = tr.step(k * 33_333, &[]).expect("step");
            assert_eq!(step.event, TrackEvent::Coasted);
            let s = step.state.expect("predicted");
            let trace = s.pose_covariance().trace();
            assert!(
                trace > last_trace,
                "frame {k}: covariance trace {trace} <= {last_trace}"
            );
            last_trace = trace;
            let e = error(&s, &truth.pose);
            // within 4σ of its own covariance on every axis
            let p = s.pose_covariance();
            for i in 0..6 {
                assert!(
                    e[i].abs() < 4.0 * p[(i, i)].sqrt(),
                    "frame {k} axis {i}: {e}"
                );
            }
        }
        // the measurement after the gap is accepted
        truth.advance(0.033_333, &o, &mut rng);
        let step = tr
            .step(
                60 * 33_333,
                &[measurement(&truth.pose, &meas_cov(), &mut rng)],
            )
            .expect("step");
        assert_eq!(step.event, TrackEvent::Updated);
        // beyond max_coast_s without measurements the track is lost, then restarts
        let t_lost = 60 * 33_333 + (o.max_coast_s * 1e6) as i64 + 1;
        assert!(tr.predict(t_lost).expect("time order").is_none());
        let step = tr
            .step(t_lost, &[measurement(&truth.pose, &meas_cov(), &mut rng)])
            .expect("step");
        assert_eq!(step.event, TrackEvent::Reinitialised);
    }

    #[test]
    fn the_candidate_closest_to_the_prediction_is_used() {
        let o = TrackerOptions::default();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let truth = start_truth();
        let mut tr = PoseTracker::new(o).expect("options");
        for k in 0..10i64 {
            tr.step(
                k * 33_333,
                &[measurement(&truth.pose, &meas_cov(), &mut rng)],
            )
            .expect("step");
        }
        // a half-turn about the model's z axis: a symmetric target's other relabelling
        let flip = CameraFromModel::new(
            truth.pose.rotation
                * rotation_from_vector(&Vector3::new(0.0, 0.0, std::f64::consts::PI)),
            truth.pose.translation,
        );
        let right = measurement(&truth.pose, &meas_cov(), &mut rng);
        let wrong = PoseMeasurement {
            pose: flip,
            covariance: meas_cov(),
        };
        let step = tr.step(10 * 33_333, &[wrong, right]).expect("step");
        assert_eq!((step.event, step.candidate), (TrackEvent::Updated, Some(1)));
    }

    #[test]
    fn repeated_rejections_restart_the_filter() {
        let o = TrackerOptions::default();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let truth = start_truth();
        let mut tr = PoseTracker::new(o).expect("options");
        for k in 0..10i64 {
            tr.step(
                k * 33_333,
                &[measurement(&truth.pose, &meas_cov(), &mut rng)],
            )
            .expect("step");
        }
        let mut moved = truth.pose;
        moved.translation += Vector3::new(0.0, 300.0, 0.0);
        let mut events = vec![];
        for k in 10..10 + o.reinit_after_rejections as i64 {
            let m = measurement(&moved, &meas_cov(), &mut rng);
            events.push(tr.step(k * 33_333, &[m]).expect("step").event);
        }
        let mut want = vec![TrackEvent::Rejected; o.reinit_after_rejections - 1];
        want.push(TrackEvent::Reinitialised);
        assert_eq!(events, want);
    }

    #[test]
    fn a_wrong_first_pose_gives_way_to_the_right_ones_at_once() {
        let o = TrackerOptions::default();
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let truth = start_truth();
        let mut wrong = truth.pose;
        wrong.translation += Vector3::new(0.0, 300.0, 0.0);
        let mut tr = PoseTracker::new(o).expect("options");
        let first = tr
            .step(0, &[measurement(&wrong, &meas_cov(), &mut rng)])
            .expect("step");
        assert_eq!(
            (first.event, first.confirmed),
            (TrackEvent::Initialised, false)
        );
        assert!(!tr.confirmed());
        let mut events = vec![];
        for k in 1..6i64 {
            let m = measurement(&truth.pose, &meas_cov(), &mut rng);
            let s = tr.step(k * 33_333, &[m]).expect("step");
            events.push((s.event, s.confirmed));
        }
        use TrackEvent::{Reinitialised, Updated};
        assert_eq!(
            events,
            [
                (Reinitialised, false),
                (Updated, false),
                (Updated, true),
                (Updated, true),
                (Updated, true)
            ]
        );
        let err = (tr.state().expect("state").pose.translation - truth.pose.translation).norm();
        assert!(err < 20.0, "{err} mm from the truth");
        // a confirmed track holds against a single outlier
        let s = tr
            .step(6 * 33_333, &[measurement(&wrong, &meas_cov(), &mut rng)])
            .expect("step");
        assert_eq!((s.event, s.confirmed), (TrackEvent::Rejected, true));
        // confirm_after 0: confirmed at the start, the first rejection is a rejection
        let mut at_once = PoseTracker::new(TrackerOptions {
            confirm_after: 0,
            ..o
        })
        .expect("options");
        at_once
            .step(0, &[measurement(&wrong, &meas_cov(), &mut rng)])
            .expect("step");
        assert!(at_once.confirmed());
        let s = at_once
            .step(33_333, &[measurement(&truth.pose, &meas_cov(), &mut rng)])
            .expect("step");
        assert_eq!(s.event, TrackEvent::Rejected);
    }

    #[test]
    fn bad_inputs_are_refused() {
        let mut tr = PoseTracker::new(TrackerOptions::default()).expect("options");
        let m = PoseMeasurement {
            pose: start_truth().pose,
            covariance: meas_cov(),
        };
        tr.step(1_000, &[m]).expect("step");
        assert!(tr.step(500, &[m]).is_err(), "time going backwards");
        let bad = PoseMeasurement {
            covariance: -meas_cov(),
            ..m
        };
        assert!(
            tr.step(2_000, &[bad]).is_err(),
            "covariance not positive definite"
        );
        let mut nan = m;
        nan.pose.translation.x = f64::NAN;
        assert!(tr.step(2_000, &[nan]).is_err(), "NaN pose");
        let o = TrackerOptions {
            gate_chi2: 0.0,
            ..TrackerOptions::default()
        };
        assert!(PoseTracker::new(o).is_err());
    }

    #[test]
    fn the_pose_covariance_matches_the_spread_of_noisy_pnp_solutions() {
        // independent oracle: Monte-Carlo over LM refinements of noisy keypoints
        use crate::refine::{PixelScale, refine_lm};
        let k = Matrix3::new(800.0, 0.0, 320.0, 0.0, 800.0, 240.0, 0.0, 0.0, 1.0);
        let cam = PinholeCamera::new(k).expect("camera");
        let truth = start_truth().pose;
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let pts: Vec<Vector3<f64>> = (0..18)
            .map(|_| Vector3::from_fn(|_, _| rng.random_range(-60.0..60.0)))
            .collect();
        let px: Vec<Vector2<f64>> = pts
            .iter()
            .map(|p| cam.project(truth.transform(p)).expect("in front"))
            .collect();
        let sigma = 1.5;
        let cov = pose_covariance(&truth, &cam, &pts, sigma).expect("covariance");
        let scale = PixelScale {
            fx: 800.0,
            skew: 0.0,
            fy: 800.0,
        };
        let n = 2000;
        let mut emp = Matrix6::<f64>::zeros();
        for _ in 0..n {
            let noisy: Vec<Vector2<f64>> = px
                .iter()
                .map(|p| {
                    let q = p + Vector2::new(normal(&mut rng), normal(&mut rng)) * sigma;
                    cam.normalise(q)
                })
                .collect();
            let est = refine_lm(&truth, &scale, &pts, &noisy, 20);
            let m = PoseMeasurement {
                pose: truth,
                covariance: Matrix6::identity(),
            };
            let s = TrackState {
                t_us: 0,
                pose: est,
                angular_velocity_rad_s: Vector3::zeros(),
                linear_velocity_mm_s: Vector3::zeros(),
                covariance: Matrix12::identity(),
            };
            let e = -s.residual(&m);
            emp += e * e.transpose();
        }
        emp /= n as f64;
        for i in 0..6 {
            let ratio = emp[(i, i)] / cov[(i, i)];
            assert!(
                (0.85..1.15).contains(&ratio),
                "axis {i}: empirical / predicted {ratio}"
            );
        }
    }

    #[test]
    fn projected_covariances_match_sampled_poses() {
        // oracle: project poses drawn from the covariance and measure the spread
        let k = Matrix3::new(700.0, 0.0, 400.0, 0.0, 700.0, 360.0, 0.0, 0.0, 1.0);
        let cam = PinholeCamera::new(k).expect("camera");
        let pose = start_truth().pose;
        let cov = meas_cov() * 0.25;
        let pts = [
            Vector3::new(40.0, -30.0, 10.0),
            Vector3::new(-50.0, 20.0, -15.0),
        ];
        let got = project_with_covariance(&pose, &cov, &cam, &pts).expect("in front");
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let n = 4000;
        for (p, (uv, c)) in pts.iter().zip(&got) {
            let exact = cam.project(pose.transform(p)).expect("in front");
            assert!((uv - exact).norm() < 1e-9);
            let mut emp = nalgebra::Matrix2::<f64>::zeros();
            for _ in 0..n {
                let e = draw(&mut rng, &cov);
                let q = CameraFromModel::new(
                    rotation_from_vector(&Vector3::new(e[0], e[1], e[2])) * pose.rotation,
                    pose.translation + Vector3::new(e[3], e[4], e[5]),
                );
                let d = cam.project(q.transform(p)).expect("in front") - exact;
                emp += d * d.transpose();
            }
            emp /= n as f64;
            for i in 0..2 {
                let ratio = emp[(i, i)] / c[(i, i)];
                assert!((0.9..1.1).contains(&ratio), "axis {i}: {ratio}");
            }
        }
    }

    #[test]
    fn the_smoother_beats_the_filter_and_stays_consistent() {
        let o = TrackerOptions::default();
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let (mut f_err, mut s_err, mut nees, mut n) = (0.0, 0.0, 0.0, 0usize);
        for _ in 0..20 {
            let mut truth = start_truth();
            let mut poses = vec![];
            let mut frames = vec![];
            for k in 0..120i64 {
                if k > 0 {
                    truth.advance(0.033_333, &o, &mut rng);
                }
                poses.push(truth.pose);
                // a gap in the middle: the smoother bridges it from both sides
                let cands = if (50..70).contains(&k) {
                    vec![]
                } else {
                    vec![measurement(&truth.pose, &meas_cov(), &mut rng)]
                };
                frames.push((k * 33_333, cands));
            }
            let mut tr = PoseTracker::new(o).expect("options");
            let filtered: Vec<TrackState> = frames
                .iter()
                .map(|(t, c)| tr.step(*t, c).expect("step").state.expect("tracked"))
                .collect();
            let smoothed = smooth(o, &frames).expect("smooth");
            for k in 20..120 {
                let s = smoothed[k].state.expect("smoothed");
                let ef = error(&filtered[k], &poses[k]);
                let es = error(&s, &poses[k]);
                f_err += ef.fixed_rows::<3>(3).norm_squared();
                s_err += es.fixed_rows::<3>(3).norm_squared();
                nees += es.dot(&s.pose_covariance().cholesky().expect("pd").solve(&es));
                n += 1;
            }
        }
        let (f_rms, s_rms) = ((f_err / n as f64).sqrt(), (s_err / n as f64).sqrt());
        assert!(
            s_rms < 0.8 * f_rms,
            "smoothed {s_rms} mm vs filtered {f_rms} mm"
        );
        let nees = nees / n as f64;
        assert!(
            (4.0..8.0).contains(&nees),
            "smoothed NEES {nees} (6 expected)"
        );
    }

    #[test]
    fn the_smoother_does_not_cross_a_reinitialisation() {
        let o = TrackerOptions::default();
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let truth = start_truth();
        let mut moved = truth.pose;
        moved.translation += Vector3::new(0.0, 400.0, 0.0);
        let mut frames = vec![];
        for k in 0..40i64 {
            let pose = if k < 20 { truth.pose } else { moved };
            frames.push((k * 33_333, vec![measurement(&pose, &meas_cov(), &mut rng)]));
        }
        let steps = smooth(o, &frames).expect("smooth");
        let re = steps
            .iter()
            .position(|s| s.event == TrackEvent::Reinitialised)
            .expect("the jump restarts the filter");
        // before the restart the states stay on the first pose, not pulled to the second
        for s in &steps[..20] {
            let y = s.state.expect("tracked").pose.translation.y;
            assert!((y - truth.pose.translation.y).abs() < 20.0, "y = {y}");
        }
        assert!(re > 20);
    }

    #[test]
    fn the_rotation_log_inverts_exp_and_stays_finite_at_the_identity() {
        for v in [
            Vector3::new(0.3, -0.2, 0.1),
            Vector3::new(0.0, 3.0, 0.0),
            Vector3::new(1e-9, 0.0, -2e-9),
            Vector3::zeros(),
        ] {
            let got = rotation_log(&rotation_from_vector(&v));
            assert!((got - v).norm() < 1e-9, "{v} -> {got}");
        }
        // a product of a rotation and its transpose: the identity up to rounding
        let r = rotation_from_vector(&Vector3::new(0.7, 0.2, -1.1));
        let near = r * r.transpose();
        assert!(
            rotation_log(&near)
                .iter()
                .all(|x| x.is_finite() && x.abs() < 1e-12)
        );
    }
}
