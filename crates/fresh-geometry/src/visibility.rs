//! Which model points a camera sees: the self-occlusion of a target by its own surface.
//!
//! A landmark regressor has to place every landmark, also those the target's body hides
//! from the camera (a back face's corners): it infers them from the visible rest, and
//! its errors there are of another kind than on the landmarks in view. Splitting an
//! evaluation by [`points_in_view`] tells the two apart.
//!
//! A point is in view when it lies in front of the camera (`z > 0`) and no face of the
//! surface crosses the segment from the camera centre to it, except within `tolerance`
//! of the point itself (so that points on the surface, on a face or an edge, are not
//! hidden by the faces they lie on). Faces are planar convex polygons (the FRESH
//! wireframe's quads), split into a fan of triangles; the segment test is Möller and
//! Trumbore's (1997).

use nalgebra::Vector3;

use crate::camera::CameraFromModel;
use crate::error::{Result, check_finite, invalid};

/// A target's surface in model coordinates: vertices and polygonal faces (each a list
/// of at least three vertex indices, convex and planar).
#[derive(Debug, Clone, Copy)]
pub struct Surface<'a> {
    vertices_model: &'a [[f64; 3]],
    faces: &'a [Vec<usize>],
}

impl<'a> Surface<'a> {
    /// Checks the vertices (finite) and the faces (three or more indices, each in range).
    pub fn new(vertices_model: &'a [[f64; 3]], faces: &'a [Vec<usize>]) -> Result<Self> {
        check_finite("vertices", vertices_model.iter().flatten())?;
        for (k, face) in faces.iter().enumerate() {
            if face.len() < 3 {
                return Err(invalid(
                    "faces",
                    format!("face {k} = {face:?}"),
                    "a face needs at least three vertices",
                ));
            }
            if let Some(&i) = face.iter().find(|&&i| i >= vertices_model.len()) {
                return Err(invalid(
                    "faces",
                    format!("face {k} = {face:?}"),
                    format!(
                        "vertex index {i} is out of range ({} vertices)",
                        vertices_model.len()
                    ),
                ));
            }
        }
        Ok(Self {
            vertices_model,
            faces,
        })
    }

    /// The diagonal of the vertices' bounding box (0 without vertices), in model units.
    pub fn extent(&self) -> f64 {
        let mut lo = Vector3::repeat(f64::INFINITY);
        let mut hi = Vector3::repeat(f64::NEG_INFINITY);
        for v in self.vertices_model {
            let v = Vector3::from(*v);
            lo = lo.inf(&v);
            hi = hi.sup(&v);
        }
        if self.vertices_model.is_empty() {
            0.0
        } else {
            (hi - lo).norm()
        }
    }
}

/// The ray parameter `t` at which the segment `origin + t · direction` crosses the
/// triangle `(a, b, c)`, if it does (any `t`; the caller bounds it).
fn crossing(
    origin: &Vector3<f64>,
    direction: &Vector3<f64>,
    a: &Vector3<f64>,
    b: &Vector3<f64>,
    c: &Vector3<f64>,
) -> Option<f64> {
    let e1 = b - a;
    let e2 = c - a;
    let h = direction.cross(&e2);
    let det = e1.dot(&h);
    // a segment in the triangle's plane does not pass through it
    if det.abs() <= 1e-12 * e1.norm() * e2.norm() * direction.norm() {
        return None;
    }
    let inv = 1.0 / det;
    let s = origin - a;
    let u = inv * s.dot(&h);
    if !(0.0..=1.0).contains(&u) {
        return None;
    }
    let q = s.cross(&e1);
    let v = inv * direction.dot(&q);
    if v < 0.0 || u + v > 1.0 {
        return None;
    }
    Some(inv * e2.dot(&q))
}

/// Whether each of `points_model` is in view of a camera at `camera_from_model` (see the
/// module's description), with `tolerance` in model units (FRESH: millimetres): a face
/// that crosses the line of sight less than `tolerance` before the point does not hide
/// it. Fails on non-finite points or poses, or a negative or non-finite tolerance.
pub fn points_in_view(
    points_model: &[[f64; 3]],
    surface: &Surface<'_>,
    camera_from_model: &CameraFromModel,
    tolerance: f64,
) -> Result<Vec<bool>> {
    check_finite("points", points_model.iter().flatten())?;
    check_finite(
        "camera_from_model",
        camera_from_model
            .rotation
            .iter()
            .chain(camera_from_model.translation.iter()),
    )?;
    if !(tolerance.is_finite() && tolerance >= 0.0) {
        return Err(invalid(
            "tolerance",
            tolerance,
            "must be finite and non-negative",
        ));
    }
    let vertices: Vec<Vector3<f64>> = surface
        .vertices_model
        .iter()
        .map(|v| camera_from_model.transform(&Vector3::from(*v)))
        .collect();
    let origin = Vector3::zeros();
    Ok(points_model
        .iter()
        .map(|p| {
            let p = camera_from_model.transform(&Vector3::from(*p));
            let distance = p.norm();
            if p.z <= 0.0 || distance == 0.0 {
                return false;
            }
            let t_max = 1.0 - tolerance / distance;
            !surface.faces.iter().any(|face| {
                let a = &vertices[face[0]];
                face[1..].windows(2).any(|bc| {
                    crossing(&origin, &p, a, &vertices[bc[0]], &vertices[bc[1]])
                        .is_some_and(|t| t > 0.0 && t < t_max)
                })
            })
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3, Rotation3};

    /// A cube of side 2 about the origin: 8 vertices, 6 quads.
    fn cube() -> (Vec<[f64; 3]>, Vec<Vec<usize>>) {
        let v = (0..8)
            .map(|i| {
                [
                    if i & 1 == 0 { -1.0 } else { 1.0 },
                    if i & 2 == 0 { -1.0 } else { 1.0 },
                    if i & 4 == 0 { -1.0 } else { 1.0 },
                ]
            })
            .collect();
        let f = vec![
            vec![0, 1, 3, 2],
            vec![4, 5, 7, 6],
            vec![0, 1, 5, 4],
            vec![2, 3, 7, 6],
            vec![0, 2, 6, 4],
            vec![1, 3, 7, 5],
        ];
        (v, f)
    }

    fn looking_at_cube_from_minus_z(distance: f64) -> CameraFromModel {
        CameraFromModel::new(Matrix3::identity(), Vector3::new(0.0, 0.0, distance))
    }

    #[test]
    fn near_face_corners_seen_far_face_corners_hidden() {
        let (v, f) = cube();
        let s = Surface::new(&v, &f).unwrap();
        let pose = looking_at_cube_from_minus_z(10.0);
        let seen = points_in_view(&v, &s, &pose, 1e-6).unwrap();
        // the camera at z = -10 in model coordinates sees the z = -1 face (vertices 0-3)
        assert_eq!(
            seen,
            vec![true, true, true, true, false, false, false, false]
        );
        // a point just outside the far face is hidden, one in front of the near face not
        let p = [[0.0, 0.0, 1.5], [0.0, 0.0, -1.5], [0.0, 0.0, 0.0]];
        assert_eq!(
            points_in_view(&p, &s, &pose, 1e-6).unwrap(),
            vec![false, true, false]
        );
    }

    #[test]
    fn turning_the_cube_shows_the_other_side() {
        let (v, f) = cube();
        let s = Surface::new(&v, &f).unwrap();
        let r = Rotation3::from_axis_angle(&Vector3::y_axis(), std::f64::consts::PI);
        let pose = CameraFromModel::new(*r.matrix(), Vector3::new(0.0, 0.0, 10.0));
        let seen = points_in_view(&v, &s, &pose, 1e-6).unwrap();
        assert_eq!(
            seen,
            vec![false, false, false, false, true, true, true, true]
        );
    }

    #[test]
    fn behind_the_camera_is_not_in_view() {
        let (v, f) = cube();
        let s = Surface::new(&v, &f).unwrap();
        let pose = looking_at_cube_from_minus_z(-10.0);
        assert!(
            points_in_view(&v, &s, &pose, 0.0)
                .unwrap()
                .iter()
                .all(|&x| !x)
        );
    }

    #[test]
    fn tolerance_lets_a_point_just_under_the_surface_through() {
        let (v, f) = cube();
        let s = Surface::new(&v, &f).unwrap();
        let pose = looking_at_cube_from_minus_z(10.0);
        let p = [[0.2, 0.1, -0.99]]; // 0.01 behind the near face
        assert_eq!(points_in_view(&p, &s, &pose, 1e-6).unwrap(), vec![false]);
        assert_eq!(points_in_view(&p, &s, &pose, 0.05).unwrap(), vec![true]);
    }

    #[test]
    fn bad_inputs_are_named() {
        let (v, f) = cube();
        let bad_face = vec![vec![0, 1]];
        let e = Surface::new(&v, &bad_face).unwrap_err().to_string();
        assert!(e.contains("faces") && e.contains("three"), "{e}");
        let out_of_range = vec![vec![0, 1, 9]];
        let e = Surface::new(&v, &out_of_range).unwrap_err().to_string();
        assert!(e.contains("index 9"), "{e}");
        let mut nan = v.clone();
        nan[3][1] = f64::NAN;
        assert!(
            Surface::new(&nan, &f)
                .unwrap_err()
                .to_string()
                .contains("vertices")
        );
        let s = Surface::new(&v, &f).unwrap();
        let pose = looking_at_cube_from_minus_z(10.0);
        let e = points_in_view(&v, &s, &pose, -1.0).unwrap_err().to_string();
        assert!(e.contains("tolerance"), "{e}");
        let e = points_in_view(&[[f64::INFINITY, 0.0, 0.0]], &s, &pose, 0.0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("points"), "{e}");
        let mut nan_pose = pose;
        nan_pose.translation.x = f64::NAN;
        let e = points_in_view(&v, &s, &nan_pose, 0.0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("camera_from_model"), "{e}");
    }

    #[test]
    fn extent_is_the_bounding_box_diagonal() {
        let (v, f) = cube();
        let s = Surface::new(&v, &f).unwrap();
        assert!((s.extent() - 12f64.sqrt()).abs() < 1e-12);
        assert_eq!(Surface::new(&[], &[]).unwrap().extent(), 0.0);
    }
}
