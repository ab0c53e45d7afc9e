//! Bindings of `fresh-render`: procedural targets, the rasteriser, the RGB camera
//! model and the event simulator (documented in `python/fresh/_fresh_synth.pyi`).
//!
//! Python names: `SynthTarget(name)` (`.name`, `.vertices_mm`, `.triangles`,
//! `.triangle_material`, `.materials`, `.landmarks_mm`, `.wireframe_points_mm`,
//! `.wireframe_faces`, `.render(...)`), `synth_expose(...)`, `EventSimulator(...)`
//! (`.step(intensity, t_us)`, `.hot_pixels`).

use fresh_render::{
    EventSimulator, Intrinsics, Light, Material, Mesh, Pose, RenderError, RgbCamera, SimConfig,
    Target, TargetKind, targets::materials as mats,
};
use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArray3, PyArrayMethods, PyReadonlyArray2, PyReadonlyArray3,
    PyUntypedArrayMethods,
};
use pyo3::prelude::*;

use crate::errors::{FreshValueError, PyFreshError, PyFreshResult, detach};

impl From<RenderError> for PyFreshError {
    fn from(e: RenderError) -> Self {
        // Every RenderError is about an argument (size, index, parameter, time order).
        Self(FreshValueError::new_err(e.to_string()))
    }
}

fn value_error(msg: String) -> PyFreshError {
    PyFreshError(FreshValueError::new_err(msg))
}

fn intrinsics(
    k: &PyReadonlyArray2<'_, f64>,
    width: usize,
    height: usize,
) -> PyFreshResult<Intrinsics> {
    let k = k.as_array();
    if k.shape() != [3, 3] {
        return Err(value_error(format!(
            "K: expected shape (3, 3), got {:?}",
            k.shape()
        )));
    }
    Ok(Intrinsics {
        width,
        height,
        fx: k[[0, 0]],
        fy: k[[1, 1]],
        cx: k[[0, 2]],
        cy: k[[1, 2]],
    })
}

fn pose(m: &PyReadonlyArray2<'_, f64>) -> PyFreshResult<Pose> {
    let m = m.as_array();
    if m.shape() != [4, 4] && m.shape() != [3, 4] {
        return Err(value_error(format!(
            "camera_from_model: expected shape (4, 4) or (3, 4), got {:?}",
            m.shape()
        )));
    }
    let mut rotation = [[0.0; 3]; 3];
    let mut translation_mm = [0.0; 3];
    for i in 0..3 {
        for j in 0..3 {
            rotation[i][j] = m[[i, j]];
        }
        translation_mm[i] = m[[i, 3]];
    }
    Ok(Pose {
        rotation,
        translation_mm,
    })
}

fn vec3(name: &str, v: Vec<f64>) -> PyFreshResult<[f64; 3]> {
    <[f64; 3]>::try_from(v.as_slice())
        .map_err(|_| value_error(format!("{name}: expected 3 values, got {}", v.len())))
}

/// Radiance (H, W, 3) and depth (H, W) of one render.
type Rendered<'py> = (Bound<'py, PyArray3<f32>>, Bound<'py, PyArray2<f32>>);

/// A procedural target (satty, cassini, soho) with its mesh, landmarks and wireframe.
#[derive(Debug)]
#[pyclass(name = "SynthTarget", module = "fresh._fresh", frozen)]
pub struct PySynthTarget {
    target: Target,
}

#[pymethods]
impl PySynthTarget {
    #[new]
    fn new(name: &str) -> PyFreshResult<Self> {
        let kind: TargetKind = name.parse()?;
        Ok(Self {
            target: Target::new(kind),
        })
    }

    /// A user target from a triangle mesh, its landmarks and (optionally) a
    /// wireframe; model frame, millimetres. `material` is a name (plastic, chrome,
    /// solar_panel, gold) or (r, g, b, specular, shininess); `materials` (a list of
    /// such) with `triangle_material` (T,) indices give one material per triangle.
    #[staticmethod]
    #[pyo3(signature = (name, vertices_mm, triangles, landmarks_mm, *, wireframe_points_mm=None, wireframe_faces=None, material=None, triangle_material=None, materials=None))]
    #[allow(clippy::too_many_arguments)]
    fn from_mesh(
        py: Python<'_>,
        name: String,
        vertices_mm: &Bound<'_, PyAny>,
        triangles: &Bound<'_, PyAny>,
        landmarks_mm: &Bound<'_, PyAny>,
        wireframe_points_mm: Option<&Bound<'_, PyAny>>,
        wireframe_faces: Option<Vec<Vec<i64>>>,
        material: Option<&Bound<'_, PyAny>>,
        triangle_material: Option<&Bound<'_, PyAny>>,
        materials: Option<Vec<Bound<'_, PyAny>>>,
    ) -> PyFreshResult<Self> {
        let vertices = rows3_f64(py, "vertices_mm", vertices_mm)?;
        let tris = rows3_index(py, "triangles", triangles, u32::MAX as i64)?;
        let landmarks = rows3_f64(py, "landmarks_mm", landmarks_mm)?;
        let wire_points = match wireframe_points_mm {
            Some(w) => rows3_f64(py, "wireframe_points_mm", w)?,
            None => Vec::new(),
        };
        let mut wire_faces = Vec::new();
        for (f, face) in wireframe_faces.unwrap_or_default().into_iter().enumerate() {
            let mut out = Vec::with_capacity(face.len());
            for i in face {
                out.push(u32::try_from(i).map_err(|_| {
                    value_error(format!(
                        "wireframe_faces[{f}]: point index {i} is not a valid index"
                    ))
                })?);
            }
            wire_faces.push(out);
        }
        let palette: Vec<Material> = match (materials, material) {
            (Some(_), Some(_)) => {
                return Err(value_error(
                    "give either material or materials, not both".into(),
                ));
            }
            (Some(list), None) => list
                .iter()
                .enumerate()
                .map(|(i, m)| parse_material(&format!("materials[{i}]"), m))
                .collect::<PyFreshResult<_>>()?,
            (None, Some(m)) => vec![parse_material("material", m)?],
            (None, None) => vec![mats::PLASTIC],
        };
        let triangle_material: Vec<u16> = match triangle_material {
            Some(tm) => {
                let np = py.import("numpy")?;
                let arr = np
                    .call_method1("ascontiguousarray", (tm, "int64"))
                    .map_err(|e| value_error(format!("triangle_material: {e}")))?;
                let arr = arr.downcast::<PyArray1<i64>>().map_err(|_| {
                    value_error("triangle_material: expected a 1-D integer array".into())
                })?;
                let ro = arr.readonly();
                ro.as_slice()?
                    .iter()
                    .enumerate()
                    .map(|(t, &m)| {
                        u16::try_from(m).map_err(|_| {
                            value_error(format!(
                                "triangle_material[{t}] = {m} is not a valid material index"
                            ))
                        })
                    })
                    .collect::<PyFreshResult<_>>()?
            }
            None => vec![0; tris.len()],
        };
        let mesh = Mesh {
            vertices_mm: vertices
                .iter()
                .map(|v| [v[0] as f32, v[1] as f32, v[2] as f32])
                .collect(),
            triangles: tris,
            triangle_material,
            materials: palette,
        };
        let target = Target::from_parts(name, mesh, landmarks, wire_points, wire_faces)?;
        Ok(Self { target })
    }

    #[getter]
    fn name(&self) -> &str {
        self.target.name()
    }

    /// (V, 3) float32 vertices, model frame, millimetres.
    #[getter]
    fn vertices_mm<'py>(&self, py: Python<'py>) -> PyFreshResult<Bound<'py, PyArray2<f32>>> {
        let v = &self.target.mesh.vertices_mm;
        let flat: Vec<f32> = v.iter().flatten().copied().collect();
        Ok(Array2::from_shape_vec((v.len(), 3), flat)
            .map_err(|e| value_error(e.to_string()))?
            .into_pyarray(py))
    }

    /// (T, 3) uint32 vertex indices.
    #[getter]
    fn triangles<'py>(&self, py: Python<'py>) -> PyFreshResult<Bound<'py, PyArray2<u32>>> {
        let t = &self.target.mesh.triangles;
        let flat: Vec<u32> = t.iter().flatten().copied().collect();
        Ok(Array2::from_shape_vec((t.len(), 3), flat)
            .map_err(|e| value_error(e.to_string()))?
            .into_pyarray(py))
    }

    /// (T,) uint16 material index per triangle.
    #[getter]
    fn triangle_material<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<u16>> {
        Array1::from_vec(self.target.mesh.triangle_material.clone()).into_pyarray(py)
    }

    /// (M, 5) float32 materials: albedo R, G, B, specular strength, shininess.
    #[getter]
    fn materials<'py>(&self, py: Python<'py>) -> PyFreshResult<Bound<'py, PyArray2<f32>>> {
        let m = &self.target.mesh.materials;
        let flat: Vec<f32> = m
            .iter()
            .flat_map(|m| {
                [
                    m.albedo[0],
                    m.albedo[1],
                    m.albedo[2],
                    m.specular,
                    m.shininess,
                ]
            })
            .collect();
        Ok(Array2::from_shape_vec((m.len(), 5), flat)
            .map_err(|e| value_error(e.to_string()))?
            .into_pyarray(py))
    }

    /// (N, 3) float64 landmarks, model frame, millimetres.
    #[getter]
    fn landmarks_mm<'py>(&self, py: Python<'py>) -> PyFreshResult<Bound<'py, PyArray2<f64>>> {
        points(py, &self.target.landmarks_mm)
    }

    /// (M, 3) float64 wireframe vertices, millimetres.
    #[getter]
    fn wireframe_points_mm<'py>(
        &self,
        py: Python<'py>,
    ) -> PyFreshResult<Bound<'py, PyArray2<f64>>> {
        points(py, &self.target.wireframe_points_mm)
    }

    /// Wireframe faces: closed polygons, lists of point indices.
    #[getter]
    fn wireframe_faces(&self) -> Vec<Vec<u32>> {
        self.target.wireframe_faces.clone()
    }

    /// Renders the target: returns (radiance (H, W, 3) float32 linear HDR,
    /// depth_mm (H, W) float32 with inf on the background).
    #[pyo3(signature = (camera_from_model, *, K, width, height, sun_direction_cam, sun_irradiance=std::f32::consts::PI, ambient_irradiance=0.0))]
    #[allow(clippy::too_many_arguments, non_snake_case)]
    fn render<'py>(
        &self,
        py: Python<'py>,
        camera_from_model: PyReadonlyArray2<'py, f64>,
        K: PyReadonlyArray2<'py, f64>,
        width: usize,
        height: usize,
        sun_direction_cam: Vec<f64>,
        sun_irradiance: f32,
        ambient_irradiance: f32,
    ) -> PyFreshResult<Rendered<'py>> {
        let k = intrinsics(&K, width, height)?;
        let pose = pose(&camera_from_model)?;
        let light = Light {
            sun_direction_cam: vec3("sun_direction_cam", sun_direction_cam)?,
            sun_irradiance,
            ambient_irradiance,
        };
        let mesh = &self.target.mesh;
        let frame = detach(py, || fresh_render::render(mesh, &k, &pose, &light))??;
        let flat: Vec<f32> = frame.radiance.iter().flatten().copied().collect();
        let radiance = Array3::from_shape_vec((height, width, 3), flat)
            .map_err(|e| value_error(e.to_string()))?;
        let depth = Array2::from_shape_vec((height, width), frame.depth_mm)
            .map_err(|e| value_error(e.to_string()))?;
        Ok((radiance.into_pyarray(py), depth.into_pyarray(py)))
    }
}

/// `obj` as rows of 3 float64 (an (N, 3) array-like).
fn rows3_f64(py: Python<'_>, name: &str, obj: &Bound<'_, PyAny>) -> PyFreshResult<Vec<[f64; 3]>> {
    let np = py.import("numpy")?;
    let arr = np
        .call_method1("ascontiguousarray", (obj, "float64"))
        .map_err(|e| value_error(format!("{name}: {e}")))?;
    let arr = arr
        .downcast::<PyArray2<f64>>()
        .map_err(|_| value_error(format!("{name}: expected a 2-D (N, 3) array")))?;
    let ro = arr.readonly();
    let shape = ro.shape().to_vec();
    if shape.len() != 2 || shape[1] != 3 {
        return Err(value_error(format!(
            "{name}: expected shape (N, 3), got {shape:?}"
        )));
    }
    Ok(ro
        .as_slice()?
        .chunks_exact(3)
        .map(|c| [c[0], c[1], c[2]])
        .collect())
}

/// `obj` as rows of 3 indices in `0..=max`.
fn rows3_index(
    py: Python<'_>,
    name: &str,
    obj: &Bound<'_, PyAny>,
    max: i64,
) -> PyFreshResult<Vec<[u32; 3]>> {
    let np = py.import("numpy")?;
    let arr = np
        .call_method1("ascontiguousarray", (obj, "int64"))
        .map_err(|e| value_error(format!("{name}: {e}")))?;
    let arr = arr
        .downcast::<PyArray2<i64>>()
        .map_err(|_| value_error(format!("{name}: expected a 2-D (T, 3) integer array")))?;
    let ro = arr.readonly();
    let shape = ro.shape().to_vec();
    if shape.len() != 2 || shape[1] != 3 {
        return Err(value_error(format!(
            "{name}: expected shape (T, 3), got {shape:?}"
        )));
    }
    let mut out = Vec::with_capacity(shape[0]);
    for (t, c) in ro.as_slice()?.chunks_exact(3).enumerate() {
        let mut tri = [0u32; 3];
        for (k, &i) in c.iter().enumerate() {
            if !(0..=max).contains(&i) {
                return Err(value_error(format!(
                    "{name}[{t}]: vertex index {i} is negative or too large"
                )));
            }
            tri[k] = i as u32;
        }
        out.push(tri);
    }
    Ok(out)
}

/// A material from a name or an (r, g, b, specular, shininess) sequence.
fn parse_material(what: &str, m: &Bound<'_, PyAny>) -> PyFreshResult<Material> {
    if let Ok(s) = m.extract::<String>() {
        return match s.to_ascii_lowercase().as_str() {
            "plastic" => Ok(mats::PLASTIC),
            "chrome" => Ok(mats::CHROME),
            "solar_panel" => Ok(mats::SOLAR_PANEL),
            "gold" => Ok(mats::GOLD),
            _ => Err(value_error(format!(
                "{what}: unknown material {s:?} (expected plastic, chrome, solar_panel, gold or (r, g, b, specular, shininess))"
            ))),
        };
    }
    let v: Vec<f32> = m.extract().map_err(|_| {
        value_error(format!(
            "{what}: expected a material name or (r, g, b, specular, shininess)"
        ))
    })?;
    match v.as_slice() {
        &[r, g, b, specular, shininess] => Ok(Material {
            albedo: [r, g, b],
            specular,
            shininess,
        }),
        _ => Err(value_error(format!(
            "{what}: expected 5 values (r, g, b, specular, shininess), got {}",
            v.len()
        ))),
    }
}

fn points<'py>(py: Python<'py>, p: &[[f64; 3]]) -> PyFreshResult<Bound<'py, PyArray2<f64>>> {
    let flat: Vec<f64> = p.iter().flatten().copied().collect();
    Ok(Array2::from_shape_vec((p.len(), 3), flat)
        .map_err(|e| value_error(e.to_string()))?
        .into_pyarray(py))
}

/// The checked inputs of the camera functions: (height, width, the intrinsics, the sun
/// direction, the (H, W, 3) radiance as pixels).
type RadianceInput = (usize, usize, Intrinsics, [f64; 3], Vec<[f32; 3]>);

#[allow(non_snake_case)]
fn radiance_input(
    radiance: &PyReadonlyArray3<'_, f32>,
    K: &PyReadonlyArray2<'_, f64>,
    sun_direction_cam: Vec<f64>,
) -> PyFreshResult<RadianceInput> {
    let shape = radiance.shape().to_vec();
    if shape.len() != 3 || shape[2] != 3 {
        return Err(value_error(format!(
            "radiance: expected shape (H, W, 3), got {shape:?}"
        )));
    }
    let (height, width) = (shape[0], shape[1]);
    let k = intrinsics(K, width, height)?;
    let sun = vec3("sun_direction_cam", sun_direction_cam)?;
    let flat = radiance.as_slice()?;
    let pixels = flat.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    Ok((height, width, k, sun, pixels))
}

/// The RGB camera model: linear radiance (H, W, 3) float32 → uint8 RGB (H, W, 3).
#[pyfunction]
#[pyo3(signature = (radiance, *, K, sun_direction_cam, exposure=1.0, bloom_strength=0.5, bloom_radius_px=4, glare_strength=0.08, glare_threshold=0.9, glare_radius_px=40, flare_strength=2.0, flare_max_angle_deg=35.0, flare_streaks=3, gamma=2.2, full_well_e=0.0, read_noise_e=0.0, dark_current_e=0.0, noise_seed=0))]
#[allow(clippy::too_many_arguments, non_snake_case)]
fn synth_expose<'py>(
    py: Python<'py>,
    radiance: PyReadonlyArray3<'py, f32>,
    K: PyReadonlyArray2<'py, f64>,
    sun_direction_cam: Vec<f64>,
    exposure: f32,
    bloom_strength: f32,
    bloom_radius_px: usize,
    glare_strength: f32,
    glare_threshold: f32,
    glare_radius_px: usize,
    flare_strength: f32,
    flare_max_angle_deg: f64,
    flare_streaks: usize,
    gamma: f32,
    full_well_e: f32,
    read_noise_e: f32,
    dark_current_e: f32,
    noise_seed: u64,
) -> PyFreshResult<Bound<'py, PyArray3<u8>>> {
    let (height, width, k, sun, pixels) = radiance_input(&radiance, &K, sun_direction_cam)?;
    let cam = RgbCamera {
        exposure,
        bloom_strength,
        bloom_radius_px,
        glare_strength,
        glare_threshold,
        glare_radius_px,
        flare_strength,
        flare_max_angle_deg,
        flare_streaks,
        gamma,
        full_well_e,
        read_noise_e,
        dark_current_e,
        noise_seed,
    };
    let rgb = detach(py, || cam.expose(&pixels, &k, sun))??;
    Ok(Array3::from_shape_vec((height, width, 3), rgb)
        .map_err(|e| value_error(e.to_string()))?
        .into_pyarray(py))
}

/// What an event sensor behind the RGB camera's lens receives: (H, W) float32
/// luminance of `radiance · exposure` with the lens's glare veil and flare, without
/// blooming or clipping (`RgbCamera::lens_luminance`).
#[pyfunction]
#[pyo3(signature = (radiance, *, K, sun_direction_cam, exposure=1.0, glare_strength=0.08, glare_threshold=0.9, glare_radius_px=40, flare_strength=2.0, flare_max_angle_deg=35.0, flare_streaks=3))]
#[allow(clippy::too_many_arguments, non_snake_case)]
fn synth_lens_luminance<'py>(
    py: Python<'py>,
    radiance: PyReadonlyArray3<'py, f32>,
    K: PyReadonlyArray2<'py, f64>,
    sun_direction_cam: Vec<f64>,
    exposure: f32,
    glare_strength: f32,
    glare_threshold: f32,
    glare_radius_px: usize,
    flare_strength: f32,
    flare_max_angle_deg: f64,
    flare_streaks: usize,
) -> PyFreshResult<Bound<'py, PyArray2<f32>>> {
    let (height, width, k, sun, pixels) = radiance_input(&radiance, &K, sun_direction_cam)?;
    let cam = RgbCamera {
        exposure,
        glare_strength,
        glare_threshold,
        glare_radius_px,
        flare_strength,
        flare_max_angle_deg,
        flare_streaks,
        ..RgbCamera::default()
    };
    let lum = detach(py, || cam.lens_luminance(&pixels, &k, sun))??;
    Ok(Array2::from_shape_vec((height, width), lum)
        .map_err(|e| value_error(e.to_string()))?
        .into_pyarray(py))
}

/// The event simulator; `step(intensity, t_us)` returns the events of the interval
/// since the previous frame as columns (t int64 µs, x uint16, y uint16, p uint8).
#[derive(Debug)]
#[pyclass(name = "EventSimulator", module = "fresh._fresh")]
pub struct PyEventSimulator {
    sim: EventSimulator,
    width: usize,
    height: usize,
}

type Columns<'py> = (
    Bound<'py, PyArray1<i64>>,
    Bound<'py, PyArray1<u16>>,
    Bound<'py, PyArray1<u16>>,
    Bound<'py, PyArray1<u8>>,
);

#[pymethods]
impl PyEventSimulator {
    #[new]
    #[pyo3(signature = (width, height, *, threshold_pos_log=0.2, threshold_neg_log=0.2, threshold_sigma_log=0.03, refractory_us=100, log_eps=0.01, background_rate_hz=0.1, hot_pixel_fraction=1e-4, hot_pixel_rate_hz=50.0, cutoff_hz=0.0, leak_rate_hz=0.0, shot_noise_rate_hz=0.0, threshold_noise_log=0.0, seed=0))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        width: usize,
        height: usize,
        threshold_pos_log: f32,
        threshold_neg_log: f32,
        threshold_sigma_log: f32,
        refractory_us: i64,
        log_eps: f32,
        background_rate_hz: f64,
        hot_pixel_fraction: f64,
        hot_pixel_rate_hz: f64,
        cutoff_hz: f64,
        leak_rate_hz: f64,
        shot_noise_rate_hz: f64,
        threshold_noise_log: f32,
        seed: u64,
    ) -> PyFreshResult<Self> {
        let config = SimConfig {
            threshold_pos_log,
            threshold_neg_log,
            threshold_sigma_log,
            refractory_us,
            log_eps,
            background_rate_hz,
            hot_pixel_fraction,
            hot_pixel_rate_hz,
            cutoff_hz,
            leak_rate_hz,
            shot_noise_rate_hz,
            threshold_noise_log,
            seed,
            ..SimConfig::default()
        };
        Ok(Self {
            sim: EventSimulator::new(width, height, config)?,
            width,
            height,
        })
    }

    /// Feeds a (H, W) float32 linear-intensity frame taken at `t_us`.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        intensity: PyReadonlyArray2<'py, f32>,
        t_us: i64,
    ) -> PyFreshResult<Columns<'py>> {
        let shape = intensity.shape().to_vec();
        if shape != [self.height, self.width] {
            return Err(value_error(format!(
                "intensity: expected shape ({}, {}), got {shape:?}",
                self.height, self.width
            )));
        }
        let data = intensity.as_slice()?;
        let sim = &mut self.sim;
        let mut out = Vec::new();
        detach(py, || sim.step(data, t_us, &mut out))??;
        let t: Vec<i64> = out.iter().map(|e| e.t_us).collect();
        let x: Vec<u16> = out.iter().map(|e| e.x).collect();
        let y: Vec<u16> = out.iter().map(|e| e.y).collect();
        let p: Vec<u8> = out.iter().map(|e| e.p).collect();
        Ok((
            t.into_pyarray(py),
            x.into_pyarray(py),
            y.into_pyarray(py),
            p.into_pyarray(py),
        ))
    }

    /// Indices (y * width + x) of the hot pixels.
    #[getter]
    fn hot_pixels<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<u32>> {
        self.sim.hot_pixels().into_pyarray(py)
    }
}

/// Adds the synth classes and functions to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PySynthTarget>()?;
    m.add_class::<PyEventSimulator>()?;
    m.add_function(wrap_pyfunction!(synth_expose, m)?)?;
    m.add_function(wrap_pyfunction!(synth_lens_luminance, m)?)?;
    Ok(())
}
