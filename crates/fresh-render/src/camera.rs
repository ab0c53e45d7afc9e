//! Pinhole camera and rigid pose.

/// Pinhole intrinsics in pixels, zero distortion. Pixel centres are at integer
/// coordinates + 0.5 (the projection of a point is compared with `x + 0.5`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
}

impl Intrinsics {
    /// The FRESH aligned camera: 800×720, fx = fy = 1289.07, cx = 400, cy = 360.
    pub const FRESH: Intrinsics = Intrinsics {
        width: 800,
        height: 720,
        fx: 1289.07,
        fy: 1289.07,
        cx: 400.0,
        cy: 360.0,
    };

    /// Projects a camera-frame point (mm) to pixels; `None` behind the camera.
    pub fn project(&self, p_cam: [f64; 3]) -> Option<[f64; 2]> {
        if p_cam[2] <= 0.0 {
            return None;
        }
        Some([
            self.fx * p_cam[0] / p_cam[2] + self.cx,
            self.fy * p_cam[1] / p_cam[2] + self.cy,
        ])
    }

    /// Row-major 3×3 K.
    pub fn matrix(&self) -> [[f64; 3]; 3] {
        [
            [self.fx, 0.0, self.cx],
            [0.0, self.fy, self.cy],
            [0.0, 0.0, 1.0],
        ]
    }
}

/// `camera_from_model`: x_cam = R · x_model + t, t in millimetres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Row-major rotation.
    pub rotation: [[f64; 3]; 3],
    /// Translation, millimetres.
    pub translation_mm: [f64; 3],
}

impl Pose {
    /// Identity rotation at translation `t_mm`.
    pub fn from_translation(translation_mm: [f64; 3]) -> Pose {
        Pose {
            rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            translation_mm,
        }
    }

    /// Rotation about a unit axis by `angle_rad` (Rodrigues), then translation.
    pub fn from_axis_angle(axis: [f64; 3], angle_rad: f64, translation_mm: [f64; 3]) -> Pose {
        let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
        let (x, y, z) = if n > 0.0 {
            (axis[0] / n, axis[1] / n, axis[2] / n)
        } else {
            (1.0, 0.0, 0.0)
        };
        let (s, c) = angle_rad.sin_cos();
        let v = 1.0 - c;
        Pose {
            rotation: [
                [c + x * x * v, x * y * v - z * s, x * z * v + y * s],
                [y * x * v + z * s, c + y * y * v, y * z * v - x * s],
                [z * x * v - y * s, z * y * v + x * s, c + z * z * v],
            ],
            translation_mm,
        }
    }

    /// Applies the pose to a model point (mm).
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let r = &self.rotation;
        let t = &self.translation_mm;
        [
            r[0][0] * p[0] + r[0][1] * p[1] + r[0][2] * p[2] + t[0],
            r[1][0] * p[0] + r[1][1] * p[1] + r[1][2] * p[2] + t[1],
            r[2][0] * p[0] + r[2][1] * p[1] + r[2][2] * p[2] + t[2],
        ]
    }

    /// Rotates a model-frame direction into the camera frame.
    pub fn rotate(&self, d: [f64; 3]) -> [f64; 3] {
        let r = &self.rotation;
        [
            r[0][0] * d[0] + r[0][1] * d[1] + r[0][2] * d[2],
            r[1][0] * d[0] + r[1][1] * d[1] + r[1][2] * d[2],
            r[2][0] * d[0] + r[2][1] * d[1] + r[2][2] * d[2],
        ]
    }
}
