//! Procedural targets: Satty-, Cassini- and SOHO-like spacecraft built from boxes,
//! cylinders, cones and a parabolic dish, in millimetres, centred on the centre of
//! their bounding box. Each comes with its landmarks (vertices of distinct features:
//! corners, tips, rim points) and a coarse wireframe (points + closed polygons) for
//! overlays. They resemble the FRESH mock-ups in size and materials, not in detail.

use std::str::FromStr;

use crate::error::RenderError;
use crate::raster::{Material, Mesh, cross, normalize};

/// Which target.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TargetKind {
    /// Box bus ≈ 170×160×60 mm with angled glossy solar panels and chrome parts; 18 landmarks.
    Satty,
    /// Cylindrical body with a high-gain dish and a long boom, ≈ 445×230×230 mm; 18 landmarks.
    Cassini,
    /// Two-fold symmetric body with two solar wings, ≈ 440×150×130 mm; 26 landmarks.
    Soho,
}

impl TargetKind {
    /// All targets.
    pub const ALL: [TargetKind; 3] = [TargetKind::Satty, TargetKind::Cassini, TargetKind::Soho];

    /// Lower-case name (satty, cassini, soho).
    pub fn name(self) -> &'static str {
        match self {
            TargetKind::Satty => "satty",
            TargetKind::Cassini => "cassini",
            TargetKind::Soho => "soho",
        }
    }
}

impl FromStr for TargetKind {
    type Err = RenderError;
    fn from_str(s: &str) -> Result<TargetKind, RenderError> {
        match s.to_ascii_lowercase().as_str() {
            "satty" => Ok(TargetKind::Satty),
            "cassini" => Ok(TargetKind::Cassini),
            "soho" => Ok(TargetKind::Soho),
            _ => Err(RenderError::UnknownTarget(s.to_string())),
        }
    }
}

/// A target: one of the procedural ones ([`Target::new`]) or a user mesh
/// ([`Target::from_parts`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Target {
    /// Which procedural target; `None` for a user mesh.
    pub kind: Option<TargetKind>,
    /// Its name: the kind's name, or the user's.
    pub name: String,
    /// The render mesh, model frame, millimetres.
    pub mesh: Mesh,
    /// Landmarks, model frame, millimetres.
    pub landmarks_mm: Vec<[f64; 3]>,
    /// Wireframe vertices, model frame, millimetres.
    pub wireframe_points_mm: Vec<[f64; 3]>,
    /// Wireframe faces: closed polygons of indices into `wireframe_points_mm`.
    pub wireframe_faces: Vec<Vec<u32>>,
}

/// Materials shared by the targets.
pub mod materials {
    use super::Material;
    /// Matte white/grey printed plastic.
    pub const PLASTIC: Material = Material {
        albedo: [0.55, 0.55, 0.55],
        specular: 0.05,
        shininess: 10.0,
    };
    /// Solar cells under a glossy film: dark blue, a sharp strong highlight.
    pub const SOLAR_PANEL: Material = Material {
        albedo: [0.04, 0.06, 0.18],
        specular: 0.9,
        shininess: 400.0,
    };
    /// Liquid-chrome paint: little diffuse, a mirror-like highlight.
    pub const CHROME: Material = Material {
        albedo: [0.12, 0.12, 0.13],
        specular: 1.0,
        shininess: 800.0,
    };
    /// Metallic gold foil/paint.
    pub const GOLD: Material = Material {
        albedo: [0.55, 0.40, 0.12],
        specular: 0.5,
        shininess: 60.0,
    };
}

type V3 = [f64; 3];

fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
fn scale(a: V3, s: f64) -> V3 {
    [a[0] * s, a[1] * s, a[2] * s]
}

#[derive(Debug, Default)]
struct Builder {
    mesh: Mesh,
    wire_points: Vec<V3>,
    wire_faces: Vec<Vec<u32>>,
}

impl Builder {
    fn material(&mut self, m: Material) -> u16 {
        if let Some(i) = self.mesh.materials.iter().position(|x| *x == m) {
            return i as u16;
        }
        self.mesh.materials.push(m);
        (self.mesh.materials.len() - 1) as u16
    }

    fn vertex(&mut self, p: V3) -> u32 {
        self.mesh
            .vertices_mm
            .push([p[0] as f32, p[1] as f32, p[2] as f32]);
        (self.mesh.vertices_mm.len() - 1) as u32
    }

    fn tri(&mut self, a: u32, b: u32, c: u32, m: u16) {
        self.mesh.triangles.push([a, b, c]);
        self.mesh.triangle_material.push(m);
    }

    fn wire(&mut self, pts: &[V3]) {
        let i0 = self.wire_points.len() as u32;
        self.wire_points.extend_from_slice(pts);
        self.wire_faces.push((i0..i0 + pts.len() as u32).collect());
    }

    /// A box centred at `c` with half-axes `a`, `b`, `d` (vectors); returns its 8 corners
    /// in the order (−−−, +−−, ++−, −+−, −−+, +−+, +++, −++) of (a, b, d).
    fn cuboid(&mut self, c: V3, a: V3, b: V3, d: V3, mat: Material) -> [V3; 8] {
        let m = self.material(mat);
        let signs = [
            (-1., -1., -1.),
            (1., -1., -1.),
            (1., 1., -1.),
            (-1., 1., -1.),
            (-1., -1., 1.),
            (1., -1., 1.),
            (1., 1., 1.),
            (-1., 1., 1.),
        ];
        let corners =
            signs.map(|(sa, sb, sd)| add(add(add(c, scale(a, sa)), scale(b, sb)), scale(d, sd)));
        let faces: [[usize; 4]; 6] = [
            [0, 1, 2, 3],
            [4, 5, 6, 7],
            [0, 1, 5, 4],
            [1, 2, 6, 5],
            [2, 3, 7, 6],
            [3, 0, 4, 7],
        ];
        for f in faces {
            // Separate vertices per face: flat shading needs no shared normals anyway.
            let q = f.map(|i| self.vertex(corners[i]));
            self.tri(q[0], q[1], q[2], m);
            self.tri(q[0], q[2], q[3], m);
            self.wire(&f.map(|i| corners[i]));
        }
        corners
    }

    /// Axis-aligned box from its min and max corners.
    fn aabb(&mut self, lo: V3, hi: V3, mat: Material) -> [V3; 8] {
        let c = scale(add(lo, hi), 0.5);
        let h = [
            (hi[0] - lo[0]) * 0.5,
            (hi[1] - lo[1]) * 0.5,
            (hi[2] - lo[2]) * 0.5,
        ];
        self.cuboid(c, [h[0], 0., 0.], [0., h[1], 0.], [0., 0., h[2]], mat)
    }

    /// Frame (u, v) orthogonal to unit `axis`.
    fn basis(axis: V3) -> (V3, V3) {
        let a = normalize(axis);
        let helper = if a[0].abs() < 0.9 {
            [1., 0., 0.]
        } else {
            [0., 1., 0.]
        };
        let u = normalize(cross(a, helper));
        let v = cross(a, u);
        (u, v)
    }

    #[allow(clippy::too_many_arguments)]
    /// A truncated cone (cylinder when `r0 == r1`) from `base` along `axis` for
    /// `length` mm, with caps; returns the tip (end centre).
    fn frustum(
        &mut self,
        base: V3,
        axis: V3,
        r0: f64,
        r1: f64,
        length: f64,
        segments: usize,
        mat: Material,
    ) -> V3 {
        let m = self.material(mat);
        let a = normalize(axis);
        let (u, v) = Self::basis(a);
        let tip = add(base, scale(a, length));
        let ring = |c: V3, r: f64, k: usize| {
            let ang = std::f64::consts::TAU * k as f64 / segments as f64;
            add(c, add(scale(u, r * ang.cos()), scale(v, r * ang.sin())))
        };
        let cb = self.vertex(base);
        let ct = self.vertex(tip);
        let mut bot = Vec::with_capacity(segments);
        let mut top = Vec::with_capacity(segments);
        for k in 0..segments {
            bot.push(self.vertex(ring(base, r0, k)));
            top.push(self.vertex(ring(tip, r1, k)));
        }
        for k in 0..segments {
            let k1 = (k + 1) % segments;
            self.tri(bot[k], bot[k1], top[k1], m);
            self.tri(bot[k], top[k1], top[k], m);
            self.tri(cb, bot[k1], bot[k], m);
            if r1 > 0.0 {
                self.tri(ct, top[k], top[k1], m);
            }
        }
        let coarse = 12.min(segments);
        let wb: Vec<V3> = (0..coarse)
            .map(|k| ring(base, r0, k * segments / coarse))
            .collect();
        self.wire(&wb);
        if r1 > 0.0 {
            let wt: Vec<V3> = (0..coarse)
                .map(|k| ring(tip, r1, k * segments / coarse))
                .collect();
            self.wire(&wt);
        } else {
            self.wire(&[base, tip]);
        }
        tip
    }

    /// A paraboloid dish with apex `apex`, opening along `axis`, rim radius `radius`
    /// at height `depth`; returns `k_rim` rim points evenly spaced.
    #[allow(clippy::too_many_arguments)]
    fn dish(
        &mut self,
        apex: V3,
        axis: V3,
        radius: f64,
        depth: f64,
        segments: usize,
        rings: usize,
        mat: Material,
        k_rim: usize,
    ) -> Vec<V3> {
        let m = self.material(mat);
        let a = normalize(axis);
        let (u, v) = Self::basis(a);
        let point = |ri: usize, k: usize| {
            let r = radius * ri as f64 / rings as f64;
            let h = depth * (r / radius).powi(2);
            let ang = std::f64::consts::TAU * k as f64 / segments as f64;
            add(
                add(apex, scale(a, h)),
                add(scale(u, r * ang.cos()), scale(v, r * ang.sin())),
            )
        };
        let c = self.vertex(apex);
        let mut prev: Vec<u32> = vec![c; segments];
        for ri in 1..=rings {
            let cur: Vec<u32> = (0..segments).map(|k| self.vertex(point(ri, k))).collect();
            for k in 0..segments {
                let k1 = (k + 1) % segments;
                if ri == 1 {
                    self.tri(c, cur[k], cur[k1], m);
                } else {
                    self.tri(prev[k], cur[k], cur[k1], m);
                    self.tri(prev[k], cur[k1], prev[k1], m);
                }
            }
            prev = cur;
        }
        let wr: Vec<V3> = (0..16).map(|k| point(rings, k * segments / 16)).collect();
        self.wire(&wr);
        (0..k_rim)
            .map(|k| point(rings, k * segments / k_rim))
            .collect()
    }

    fn finish(mut self, kind: TargetKind, mut landmarks: Vec<V3>) -> Target {
        // Centre on the bounding box of the mesh.
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for v in &self.mesh.vertices_mm {
            for j in 0..3 {
                lo[j] = lo[j].min(v[j] as f64);
                hi[j] = hi[j].max(v[j] as f64);
            }
        }
        let c = scale(add(lo, hi), 0.5);
        let shift = |p: &mut V3| {
            for j in 0..3 {
                p[j] -= c[j];
            }
        };
        for v in &mut self.mesh.vertices_mm {
            for j in 0..3 {
                v[j] = (v[j] as f64 - c[j]) as f32;
            }
        }
        landmarks.iter_mut().for_each(shift);
        self.wire_points.iter_mut().for_each(shift);
        Target {
            kind: Some(kind),
            name: kind.name().to_string(),
            mesh: self.mesh,
            landmarks_mm: landmarks,
            wireframe_points_mm: self.wire_points,
            wireframe_faces: self.wire_faces,
        }
    }
}

impl Target {
    /// Builds the target `kind`.
    pub fn new(kind: TargetKind) -> Target {
        match kind {
            TargetKind::Satty => satty(),
            TargetKind::Cassini => cassini(),
            TargetKind::Soho => soho(),
        }
    }

    /// A user target from its parts, in the user's model frame (millimetres, not
    /// re-centred). Checks that the mesh has triangles, that every vertex, material and
    /// wireframe index is in range, that every coordinate is finite and that there are
    /// at least 4 landmarks (the fewest PnP needs).
    pub fn from_parts(
        name: String,
        mesh: Mesh,
        landmarks_mm: Vec<[f64; 3]>,
        wireframe_points_mm: Vec<[f64; 3]>,
        wireframe_faces: Vec<Vec<u32>>,
    ) -> Result<Target, RenderError> {
        let bad = |reason: String| RenderError::BadTarget {
            name: name.clone(),
            reason,
        };
        if name.trim().is_empty() {
            return Err(bad("the name is empty".into()));
        }
        if mesh.triangles.is_empty() {
            return Err(bad("the mesh has no triangles".into()));
        }
        if mesh.materials.is_empty() {
            return Err(bad("the mesh has no materials".into()));
        }
        if let Some(i) = mesh
            .vertices_mm
            .iter()
            .position(|v| v.iter().any(|c| !c.is_finite()))
        {
            return Err(bad(format!(
                "vertex {i} has a non-finite coordinate {:?}",
                mesh.vertices_mm[i]
            )));
        }
        for (i, m) in mesh.materials.iter().enumerate() {
            let finite = m.albedo.iter().all(|c| c.is_finite() && *c >= 0.0)
                && m.specular.is_finite()
                && m.specular >= 0.0
                && m.shininess.is_finite()
                && m.shininess >= 0.0;
            if !finite {
                return Err(bad(format!(
                    "material {i} ({m:?}) must have finite, non-negative values"
                )));
            }
        }
        mesh.validate()?;
        if landmarks_mm.len() < 4 {
            return Err(bad(format!(
                "expected at least 4 landmarks, got {}",
                landmarks_mm.len()
            )));
        }
        for (what, pts) in [
            ("landmark", &landmarks_mm),
            ("wireframe point", &wireframe_points_mm),
        ] {
            if let Some(i) = pts.iter().position(|p| p.iter().any(|c| !c.is_finite())) {
                return Err(bad(format!(
                    "{what} {i} has a non-finite coordinate {:?}",
                    pts[i]
                )));
            }
        }
        for (f, face) in wireframe_faces.iter().enumerate() {
            if let Some(&i) = face
                .iter()
                .find(|&&i| i as usize >= wireframe_points_mm.len())
            {
                return Err(bad(format!(
                    "wireframe face {f}: point index {i} out of range (have {})",
                    wireframe_points_mm.len()
                )));
            }
        }
        Ok(Target {
            kind: None,
            name,
            mesh,
            landmarks_mm,
            wireframe_points_mm,
            wireframe_faces,
        })
    }

    /// The target's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Extent of the mesh along x, y, z, millimetres.
    pub fn extent_mm(&self) -> [f64; 3] {
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for v in &self.mesh.vertices_mm {
            for j in 0..3 {
                lo[j] = lo[j].min(v[j] as f64);
                hi[j] = hi[j].max(v[j] as f64);
            }
        }
        [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]]
    }
}

fn satty() -> Target {
    use materials::*;
    let mut b = Builder::default();
    let body = b.aabb([-55., -80., -25.], [55., 80., 25.], PLASTIC);
    let mut lm: Vec<V3> = body.to_vec();
    // Two glossy solar panels hinged on the top side edges, tilted 30° down outward.
    let tilt = 30f64.to_radians();
    for side in [-1.0f64, 1.0] {
        let out = [side * tilt.cos(), 0., -tilt.sin()];
        let hinge = [side * 55., 0., 25.];
        let c = add(hinge, scale(out, 20.));
        let normal = normalize(cross(out, [0., 1., 0.]));
        let corners = b.cuboid(
            c,
            scale(out, 20.),
            [0., 75., 0.],
            scale(normal, 1.0),
            SOLAR_PANEL,
        );
        // Outer edge corners (+a side): indices 1, 2 (and 5, 6 on the other face).
        lm.push(corners[1]);
        lm.push(corners[2]);
    }
    // Chrome plate on the top face.
    let plate = b.aabb([-25., -45., 25.], [25., 45., 27.], CHROME);
    lm.extend_from_slice(&[plate[4], plate[5], plate[6], plate[7]]);
    // Chrome antenna mast on top, chrome nozzle below.
    lm.push(b.frustum([0., 60., 25.], [0., 0., 1.], 4., 4., 12., 16, CHROME));
    lm.push(b.frustum([0., -30., -25.], [0., 0., -1.], 14., 6., 10., 24, CHROME));
    b.finish(TargetKind::Satty, lm)
}

fn cassini() -> Target {
    use materials::*;
    let mut b = Builder::default();
    let mut lm = Vec::new();
    // Body: cylinder along z, gold foil.
    b.frustum([0., 0., -100.], [0., 0., 1.], 55., 55., 160., 40, GOLD);
    for k in 0..4 {
        let ang = std::f64::consts::FRAC_PI_4 + std::f64::consts::FRAC_PI_2 * k as f64;
        lm.push([55. * ang.cos(), 55. * ang.sin(), -100.]);
    }
    // High-gain dish on top, chrome, opening toward +z; 8 rim landmarks.
    lm.extend(b.dish([0., 0., 62.], [0., 0., 1.], 115., 35., 64, 12, CHROME, 8));
    // Feed horn.
    lm.push(b.frustum([0., 0., 62.], [0., 0., 1.], 6., 4., 45., 16, CHROME));
    // Long boom along +x.
    let root = [55., 0., -20.];
    lm.push(root);
    lm.push(b.frustum(root, [1., 0., 0.], 3., 3., 275., 12, PLASTIC));
    // Two RTGs pointing down and out, main engine below.
    for side in [-1.0f64, 1.0] {
        let dir = normalize([-0.6, side * 0.6, -0.5]);
        lm.push(b.frustum([-30., side * 30., -95.], dir, 12., 12., 70., 20, GOLD));
    }
    lm.push(b.frustum([0., 0., -100.], [0., 0., -1.], 25., 10., 30., 32, CHROME));
    b.finish(TargetKind::Cassini, lm)
}

fn soho() -> Target {
    use materials::*;
    let mut b = Builder::default();
    let service = b.aabb([-70., -70., -60.], [70., 70., 20.], GOLD);
    let payload = b.aabb([-60., -60., 20.], [60., 60., 70.], CHROME);
    let mut lm: Vec<V3> = service.to_vec();
    lm.extend_from_slice(&payload);
    for side in [-1.0f64, 1.0] {
        let x0 = side * 70.;
        let x1 = side * 220.;
        let wing = b.aabb(
            [x0.min(x1), -55., -22.],
            [x0.max(x1), 55., -18.],
            SOLAR_PANEL,
        );
        // Top-face corners of the wing: inner and outer, both sides.
        lm.extend_from_slice(&[wing[4], wing[5], wing[6], wing[7]]);
    }
    // Two antennas, symmetric under the 180° turn about z.
    lm.push(b.frustum([50., 70., 0.], [0., 1., 0.], 4., 2., 40., 12, CHROME));
    lm.push(b.frustum([-50., -70., 0.], [0., -1., 0.], 4., 2., 40., 12, CHROME));
    b.finish(TargetKind::Soho, lm)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cube() -> (Mesh, Vec<[f64; 3]>) {
        let mut b = Builder::default();
        let c = b.aabb([-1., -1., -1.], [1., 1., 1.], materials::PLASTIC);
        (b.mesh, c.to_vec())
    }

    fn err(r: Result<Target, RenderError>) -> String {
        match r {
            Ok(_) => panic!("expected an error"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn from_parts_accepts_a_cube() {
        let (mesh, lm) = cube();
        let t = Target::from_parts("cube".into(), mesh, lm.clone(), lm, vec![vec![0, 1, 2, 3]])
            .expect("valid");
        assert_eq!(t.name(), "cube");
        assert_eq!(t.kind, None);
        assert_eq!(t.extent_mm(), [2.0, 2.0, 2.0]);
    }

    #[test]
    fn from_parts_rejects_bad_parts() {
        let (mesh, lm) = cube();
        let mut empty = mesh.clone();
        empty.triangles.clear();
        empty.triangle_material.clear();
        let e = err(Target::from_parts(
            "c".into(),
            empty,
            lm.clone(),
            vec![],
            vec![],
        ));
        assert!(e.contains("no triangles"), "{e}");

        let mut oob = mesh.clone();
        oob.triangles[3] = [0, 1, 99];
        let e = err(Target::from_parts(
            "c".into(),
            oob,
            lm.clone(),
            vec![],
            vec![],
        ));
        assert!(e.contains("triangle 3") && e.contains("99"), "{e}");

        let mut nan = mesh.clone();
        nan.vertices_mm[2][1] = f32::NAN;
        let e = err(Target::from_parts(
            "c".into(),
            nan,
            lm.clone(),
            vec![],
            vec![],
        ));
        assert!(e.contains("vertex 2"), "{e}");

        let e = err(Target::from_parts(
            "c".into(),
            mesh.clone(),
            lm[..3].to_vec(),
            vec![],
            vec![],
        ));
        assert!(e.contains("at least 4 landmarks"), "{e}");

        let mut lm_inf = lm.clone();
        lm_inf[1][0] = f64::INFINITY;
        let e = err(Target::from_parts(
            "c".into(),
            mesh.clone(),
            lm_inf,
            vec![],
            vec![],
        ));
        assert!(e.contains("landmark 1"), "{e}");

        let e = err(Target::from_parts(
            "c".into(),
            mesh.clone(),
            lm.clone(),
            lm.clone(),
            vec![vec![0, 1, 8]],
        ));
        assert!(
            e.contains("wireframe face 0") && e.contains("index 8"),
            "{e}"
        );

        let e = err(Target::from_parts(" ".into(), mesh, lm, vec![], vec![]));
        assert!(e.contains("name is empty"), "{e}");
    }
}
