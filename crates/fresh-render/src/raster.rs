//! A plain z-buffer triangle rasteriser: one thread, CPU, headless.
//!
//! Two passes: a visibility pass writes the nearest triangle and its inverse depth per
//! pixel (edge functions, perspective-correct depth), then a shading pass lights each
//! visible pixel once with the sun (a directional light), Lambertian diffuse plus
//! normalised Blinn-Phong specular, flat normals, no shadows. The output is linear
//! radiance in f32 (HDR: a mirror-like highlight is hundreds of times brighter than a
//! diffuse surface), the camera-frame depth and the visible triangle per pixel.

use crate::camera::{Intrinsics, Pose};
use crate::error::{RenderError, Result, check_size};

/// Surface material of a triangle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Material {
    /// Diffuse albedo per channel, in [0, 1].
    pub albedo: [f32; 3],
    /// Specular strength (Blinn-Phong coefficient, 0 = matte; chrome ≈ 1).
    pub specular: f32,
    /// Blinn-Phong exponent (higher = smaller, sharper highlight).
    pub shininess: f32,
}

impl Material {
    /// A matte material of albedo `albedo`.
    pub const fn matte(albedo: [f32; 3]) -> Material {
        Material {
            albedo,
            specular: 0.0,
            shininess: 1.0,
        }
    }
}

/// A triangle mesh in the model frame (millimetres) with one material per triangle.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    /// Vertices, model frame, millimetres.
    pub vertices_mm: Vec<[f32; 3]>,
    /// Triangles as vertex indices.
    pub triangles: Vec<[u32; 3]>,
    /// Material index of each triangle.
    pub triangle_material: Vec<u16>,
    /// The materials.
    pub materials: Vec<Material>,
}

impl Mesh {
    /// Checks that every index is in range.
    pub fn validate(&self) -> Result<()> {
        if self.triangle_material.len() != self.triangles.len() {
            return Err(RenderError::BufferLength {
                what: "triangle_material",
                expected: self.triangles.len(),
                got: self.triangle_material.len(),
            });
        }
        for (i, (tri, &m)) in self
            .triangles
            .iter()
            .zip(&self.triangle_material)
            .enumerate()
        {
            for &v in tri {
                if v as usize >= self.vertices_mm.len() {
                    return Err(RenderError::BadIndex {
                        triangle: i,
                        what: "vertex",
                        index: v as usize,
                        len: self.vertices_mm.len(),
                    });
                }
            }
            if m as usize >= self.materials.len() {
                return Err(RenderError::BadIndex {
                    triangle: i,
                    what: "material",
                    index: m as usize,
                    len: self.materials.len(),
                });
            }
        }
        Ok(())
    }

    /// Appends `other`, re-indexing its vertices and materials.
    pub fn append(&mut self, other: &Mesh) {
        let v0 = self.vertices_mm.len() as u32;
        let m0 = self.materials.len() as u16;
        self.vertices_mm.extend_from_slice(&other.vertices_mm);
        self.triangles.extend(
            other
                .triangles
                .iter()
                .map(|t| [t[0] + v0, t[1] + v0, t[2] + v0]),
        );
        self.triangle_material
            .extend(other.triangle_material.iter().map(|&m| m + m0));
        self.materials.extend_from_slice(&other.materials);
    }
}

/// The scene's light, in the camera frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Light {
    /// Unit vector from the scene toward the sun, camera frame (+z is the optical axis,
    /// so a sun behind the target, facing the camera, has a positive z).
    pub sun_direction_cam: [f64; 3],
    /// Sun irradiance on a surface facing it (radiance units: a white matte surface
    /// facing the sun has radiance `sun_irradiance / π`).
    pub sun_irradiance: f32,
    /// Uniform ambient irradiance (diffuse fill light; 0 in space).
    pub ambient_irradiance: f32,
}

impl Default for Light {
    fn default() -> Light {
        Light {
            sun_direction_cam: [0.0, 0.0, -1.0],
            sun_irradiance: std::f32::consts::PI,
            ambient_irradiance: 0.0,
        }
    }
}

/// One rendered frame, row-major, `width * height` pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Linear radiance per pixel, RGB (0 on the black background).
    pub radiance: Vec<[f32; 3]>,
    /// Camera-frame depth z in millimetres (`f32::INFINITY` on the background).
    pub depth_mm: Vec<f32>,
    /// Index of the visible triangle (`u32::MAX` on the background).
    pub triangle: Vec<u32>,
}

impl Frame {
    /// `true` where the target is visible.
    pub fn mask(&self) -> Vec<bool> {
        self.triangle.iter().map(|&t| t != u32::MAX).collect()
    }

    /// Linear luminance (Rec. 709 weights) of the radiance.
    pub fn luminance(&self) -> Vec<f32> {
        self.radiance
            .iter()
            .map(|c| 0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2])
            .collect()
    }
}

/// Nearest depth rendered, millimetres: triangles with a vertex closer are skipped.
pub const NEAR_MM: f64 = 1.0;

/// Renders `mesh` seen by a camera `camera_from_model` with intrinsics `k`.
pub fn render(
    mesh: &Mesh,
    k: &Intrinsics,
    camera_from_model: &Pose,
    light: &Light,
) -> Result<Frame> {
    check_size(k.width, k.height)?;
    mesh.validate()?;
    let (w, h) = (k.width, k.height);
    let n = w * h;
    // Visibility pass.
    let cam: Vec<[f64; 3]> = mesh
        .vertices_mm
        .iter()
        .map(|v| camera_from_model.apply([v[0] as f64, v[1] as f64, v[2] as f64]))
        .collect();
    let screen: Vec<[f32; 3]> = cam
        .iter()
        .map(|p| {
            let iz = 1.0 / p[2];
            [
                (k.fx * p[0] * iz + k.cx) as f32,
                (k.fy * p[1] * iz + k.cy) as f32,
                iz as f32,
            ]
        })
        .collect();
    let mut inv_z = vec![0.0f32; n];
    let mut tri_id = vec![u32::MAX; n];
    for (ti, tri) in mesh.triangles.iter().enumerate() {
        let [a, b, c] = tri.map(|i| i as usize);
        if cam[a][2] < NEAR_MM || cam[b][2] < NEAR_MM || cam[c][2] < NEAR_MM {
            continue;
        }
        raster_triangle(
            screen[a],
            screen[b],
            screen[c],
            ti as u32,
            w,
            h,
            &mut inv_z,
            &mut tri_id,
        );
    }
    // Per-triangle camera-frame normals, turned toward the camera (two-sided surfaces).
    let normals: Vec<[f32; 3]> = mesh
        .triangles
        .iter()
        .map(|tri| {
            let [a, b, c] = tri.map(|i| cam[i as usize]);
            let e1 = sub(b, a);
            let e2 = sub(c, a);
            let mut nrm = normalize(cross(e1, e2));
            if dot(nrm, a) > 0.0 {
                nrm = [-nrm[0], -nrm[1], -nrm[2]];
            }
            nrm.map(|x| x as f32)
        })
        .collect();
    // Shading pass.
    let l = normalize(light.sun_direction_cam).map(|x| x as f32);
    let mut radiance = vec![[0.0f32; 3]; n];
    let mut depth_mm = vec![f32::INFINITY; n];
    let inv_pi = std::f32::consts::FRAC_1_PI;
    let (ifx, ify) = (1.0 / k.fx as f32, 1.0 / k.fy as f32);
    for y in 0..h {
        let dy = (y as f32 + 0.5 - k.cy as f32) * ify;
        for x in 0..w {
            let i = y * w + x;
            let t = tri_id[i];
            if t == u32::MAX {
                continue;
            }
            depth_mm[i] = 1.0 / inv_z[i];
            let nrm = normals[t as usize];
            let mat = &mesh.materials[mesh.triangle_material[t as usize] as usize];
            let dx = (x as f32 + 0.5 - k.cx as f32) * ifx;
            let ndl = (nrm[0] * l[0] + nrm[1] * l[1] + nrm[2] * l[2]).max(0.0);
            let e_diffuse = light.sun_irradiance * ndl + light.ambient_irradiance;
            let mut spec = 0.0f32;
            if mat.specular > 0.0 && ndl > 0.0 {
                let inv_len = 1.0 / (dx * dx + dy * dy + 1.0).sqrt();
                let v = [-dx * inv_len, -dy * inv_len, -inv_len];
                let hv = [l[0] + v[0], l[1] + v[1], l[2] + v[2]];
                let hn = (hv[0] * hv[0] + hv[1] * hv[1] + hv[2] * hv[2]).sqrt();
                if hn > 1e-6 {
                    let ndh = ((nrm[0] * hv[0] + nrm[1] * hv[1] + nrm[2] * hv[2]) / hn).max(0.0);
                    let norm = (mat.shininess + 8.0) * 0.125 * inv_pi;
                    spec =
                        mat.specular * norm * ndh.powf(mat.shininess) * light.sun_irradiance * ndl;
                }
            }
            radiance[i] = mat.albedo.map(|a| a * inv_pi * e_diffuse + spec);
        }
    }
    Ok(Frame {
        width: w,
        height: h,
        radiance,
        depth_mm,
        triangle: tri_id,
    })
}

#[allow(clippy::too_many_arguments)]
fn raster_triangle(
    p0: [f32; 3],
    p1: [f32; 3],
    p2: [f32; 3],
    id: u32,
    w: usize,
    h: usize,
    inv_z: &mut [f32],
    tri_id: &mut [u32],
) {
    let area = (p1[0] - p0[0]) * (p2[1] - p0[1]) - (p1[1] - p0[1]) * (p2[0] - p0[0]);
    if !area.is_finite() || area.abs() < 1e-12 {
        return;
    }
    // Orient counter-clockwise in pixel coordinates so that inside means all >= 0.
    let (p1, p2, area) = if area < 0.0 {
        (p2, p1, -area)
    } else {
        (p1, p2, area)
    };
    let min_x = p0[0].min(p1[0]).min(p2[0]).floor().max(0.0);
    let max_x = p0[0].max(p1[0]).max(p2[0]).ceil().min(w as f32);
    let min_y = p0[1].min(p1[1]).min(p2[1]).floor().max(0.0);
    let max_y = p0[1].max(p1[1]).max(p2[1]).ceil().min(h as f32);
    if min_x >= max_x || min_y >= max_y {
        return;
    }
    let (x0, x1, y0, y1) = (
        min_x as usize,
        max_x as usize,
        min_y as usize,
        max_y as usize,
    );
    let inv_area = 1.0 / area;
    // Edge function e_ab(p) = (b - a) x (p - a); linear in p.
    let edge = |a: [f32; 3], b: [f32; 3], px: f32, py: f32| {
        (b[0] - a[0]) * (py - a[1]) - (b[1] - a[1]) * (px - a[0])
    };
    let sx = x0 as f32 + 0.5;
    for y in y0..y1 {
        let py = y as f32 + 0.5;
        let mut w0 = edge(p1, p2, sx, py);
        let mut w1 = edge(p2, p0, sx, py);
        let mut w2 = edge(p0, p1, sx, py);
        let d0 = -(p2[1] - p1[1]);
        let d1 = -(p0[1] - p2[1]);
        let d2 = -(p1[1] - p0[1]);
        let row = y * w;
        for x in x0..x1 {
            if w0 >= 0.0 && w1 >= 0.0 && w2 >= 0.0 {
                let iz = (w0 * p0[2] + w1 * p1[2] + w2 * p2[2]) * inv_area;
                let i = row + x;
                if iz > inv_z[i] {
                    inv_z[i] = iz;
                    tri_id[i] = id;
                }
            }
            w0 += d0;
            w1 += d1;
            w2 += d2;
        }
    }
}

pub(crate) fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

pub(crate) fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

pub(crate) fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

pub(crate) fn normalize(a: [f64; 3]) -> [f64; 3] {
    let n = dot(a, a).sqrt();
    if n > 0.0 {
        [a[0] / n, a[1] / n, a[2] / n]
    } else {
        a
    }
}
