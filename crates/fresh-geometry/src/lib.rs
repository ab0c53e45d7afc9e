//! `fresh-geometry`: the fusion half of the FRESH pipeline (Jawaid et al., event-RGB
//! fusion for spacecraft pose estimation under harsh lighting).
//!
//! - [`camera`]: pinhole camera with Brown-Conrady point distortion; [`CameraFromModel`]
//!   poses (`x_cam = R x_model + t`), scalar-first quaternions;
//! - [`epnp`]: EPnP (Lepetit, Moreno-Noguer, Fua 2009), planar sets included;
//! - [`p3p`]: a three-point solver after Persson and Nordberg's Lambda Twist (2018);
//! - [`refine`]: Levenberg-Marquardt refinement of the pixel reprojection error;
//! - [`ransac`]: channel-aware RANSAC (MSAC, LO, PROSAC, adaptive or fixed), [`solve_pnp`],
//!   the rayon batch entry point;
//! - [`gating`]: IoU and the paper's Alg. 1 box gate;
//! - [`fusion`]: CMKD, α calibration, channel uncertainty and the fusion decision;
//! - [`dropout`]: seeded MC-dropout masks for models whose mask is a graph input;
//! - [`metrics`]: ω, θ, Ω, Θ, IoU success and the Kelvins score;
//! - [`track`]: a pose tracker over the per-frame measurements (error-state Kalman
//!   filter on SO(3) × R³, constant velocity, Mahalanobis gating) and the covariance of
//!   a PnP pose from its inliers;
//! - [`visibility`]: which model points a camera sees past the target's own surface.
//!
//! Pure Rust, no Python: the bindings live in `fresh-py`.

pub use nalgebra;

pub mod camera;
pub mod dropout;
pub mod epnp;
pub mod error;
pub mod fusion;
pub mod gating;
pub mod metrics;
pub mod p3p;
pub mod ransac;
pub mod refine;
pub mod track;
pub mod visibility;

pub use camera::{BrownConrady, CameraFromModel, PinholeCamera};
pub use dropout::fill_dropout_masks;
pub use error::{GeometryError, Result};
pub use fusion::{
    Aggregation, FusionBranch, FusionOptions, FusionResult, UncertaintyOptions, fuse,
};
pub use gating::{BoxGate, BoxGateOptions, GateSource, GatedBox, iou};
pub use ransac::{
    Acceptance, BatchProblem, FinalRefit, Iterations, MinimalSolver, PnpOptions, PnpResult,
    PointTags, PoseStatus, RansacOptions, ransac_pnp, ransac_pnp_batch, solve_pnp,
};
pub use track::{
    PoseMeasurement, PoseTracker, TrackEvent, TrackState, TrackStep, TrackerOptions,
    pose_covariance, project_with_covariance, smooth,
};
pub use visibility::{Surface, points_in_view};
