//! `fresh-render`: synthetic FRESH-like sequences on the CPU, headless.
//!
//! - [`raster`]: a plain z-buffer triangle rasteriser producing linear HDR radiance
//!   (f32 RGB) plus a depth / mask buffer, lit by one directional light (the sun) with
//!   Lambertian + Blinn-Phong shading and a material per triangle.
//! - [`sensor`]: the RGB camera model: exposure, saturation, blooming, glare veiling and
//!   a lens-flare streak pattern, down to 8-bit RGB.
//! - [`esim`]: an ESIM / v2e-style event simulator (log intensity, per-pixel threshold
//!   mismatch, linear interpolation in log space between frames, refractory period,
//!   background activity and hot pixels). Dependency-free apart from the seeded RNG, so
//!   that it can move into `fresh-events` unchanged.
//! - [`targets`]: procedural Satty-, Cassini- and SOHO-like meshes with landmarks and
//!   wireframes.
//!
//! Units: millimetres for geometry, pixels for images, microseconds for time (`t_us`).
//! Poses are `camera_from_model` (x_cam = R · x_model + t).

pub mod camera;
pub mod error;
pub mod esim;
pub mod raster;
pub mod sensor;
pub mod targets;

pub use camera::{Intrinsics, Pose};
pub use error::RenderError;
pub use esim::{EventSimulator, SimConfig, SimEvent};
pub use raster::{Frame, Light, Material, Mesh, render};
pub use sensor::{RgbCamera, sun_angle_deg};
pub use targets::{Target, TargetKind};
