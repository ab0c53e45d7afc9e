//! Bindings of `fresh_events::capture` (documented in `python/fresh/capture.py`).
//!
//! Python names: `CaptureSettings(...)`, `CaptureSession(settings)` (push source),
//! `CaptureSession.replay(...)`, `CaptureSession.synthetic(...)`, `.push_events`,
//! `.push_rgb`, `.close`, `.stop`, `.next_pair`, `.stats`, and
//! `read_capture_recording(path)`. Pairs cross as plain tuples; `fresh.capture` wraps
//! them.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use fresh_events::SensorSize;
use fresh_events::capture::record::read_recording;
use fresh_events::capture::{
    CaptureConfig, CaptureError, FullPolicy, LatePolicy, Pace, Pair, RgbFrame, Session,
    SyntheticSensor,
};
use fresh_events::frames::{Affine2, FrameMode};
use numpy::ndarray::Array3;
use numpy::{IntoPyArray, PyReadonlyArray2, PyReadonlyArray3, PyUntypedArrayMethods};
use pyo3::exceptions::PyTimeoutError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};

use crate::errors::{FreshError, FreshValueError, PyFreshError, PyFreshResult, detach};
use crate::events::{as_events, borrow_events, events_to_py, frames_to_py};

/// How long one wait without the GIL lasts before Ctrl-C is checked.
const WAIT_SLICE: Duration = Duration::from_millis(50);

pyo3::import_exception!(fresh.exceptions, CaptureWouldBlockError);

impl From<CaptureError> for PyFreshError {
    fn from(e: CaptureError) -> Self {
        use CaptureError as E;
        let msg = e.to_string();
        match e {
            E::Event(inner) => inner.into(),
            E::InvalidConfig { .. } | E::OutOfBounds { .. } | E::InvalidRgb { .. } => {
                Self(FreshValueError::new_err(msg))
            }
            E::Timeout { .. } => Self(PyTimeoutError::new_err(msg)),
            E::WouldDeadlock { accepted, .. } => {
                Self(CaptureWouldBlockError::new_err((msg, accepted)))
            }
            _ => Self(FreshError::new_err(msg)),
        }
    }
}

fn value_error(msg: String) -> PyFreshError {
    PyFreshError(FreshValueError::new_err(msg))
}

/// Settings of a capture session (`fresh_events::capture::CaptureConfig`).
#[derive(Debug)]
#[pyclass(name = "CaptureSettings", module = "fresh._fresh", frozen)]
pub struct PyCaptureSettings {
    config: CaptureConfig,
}

#[pymethods]
impl PyCaptureSettings {
    #[new]
    #[pyo3(signature = (*, width, height, window_us=33_333, t0_us=0, mode="fresh", contrast=127, percentile=None, frame_width=None, frame_height=None, warp=None, full_policy="block", late_policy="fold", capacity=1 << 22, pair_queue=4, max_gap_windows=1_000_000, record=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        width: u16,
        height: u16,
        window_us: i64,
        t0_us: i64,
        mode: &str,
        contrast: u8,
        percentile: Option<f64>,
        frame_width: Option<u16>,
        frame_height: Option<u16>,
        warp: Option<[f64; 6]>,
        full_policy: &str,
        late_policy: &str,
        capacity: usize,
        pair_queue: usize,
        max_gap_windows: u64,
        record: Option<PathBuf>,
    ) -> PyFreshResult<Self> {
        let mut c = CaptureConfig::new(SensorSize::new(width, height));
        c.window_us = window_us;
        c.t0_us = t0_us;
        c.mode = FrameMode::from_name(mode, contrast, percentile)?;
        c.frame_size = match (frame_width, frame_height) {
            (Some(w), Some(h)) => Some(SensorSize::new(w, h)),
            (None, None) => None,
            _ => {
                return Err(value_error(
                    "frame_width and frame_height must be given together".into(),
                ));
            }
        };
        c.warp = warp.map(Affine2::new).transpose()?;
        c.full_policy = match full_policy {
            "block" => FullPolicy::Block,
            "drop" => FullPolicy::DropNewest,
            other => {
                return Err(value_error(format!(
                    "full_policy: expected \"block\" or \"drop\", got {other:?}"
                )));
            }
        };
        c.late_policy = match late_policy {
            "fold" => LatePolicy::FoldIntoNext,
            "drop" => LatePolicy::Drop,
            other => {
                return Err(value_error(format!(
                    "late_policy: expected \"fold\" or \"drop\", got {other:?}"
                )));
            }
        };
        c.ring_capacity = capacity;
        c.pair_queue = pair_queue;
        c.max_gap_windows = max_gap_windows;
        c.record = record;
        c.validate()?;
        Ok(Self { config: c })
    }
}

fn pace(speed: Option<f64>) -> Pace {
    match speed {
        Some(speed) => Pace::RealTime { speed },
        None => Pace::AsFastAsPossible,
    }
}

fn rgb_frame(frame: &Bound<'_, PyAny>, t_us: i64) -> PyFreshResult<RgbFrame> {
    let (h, w, c, data) = if let Ok(a) = frame.extract::<PyReadonlyArray3<'_, u8>>() {
        let s = a.shape();
        (s[0], s[1], s[2], a.as_array().iter().copied().collect())
    } else if let Ok(a) = frame.extract::<PyReadonlyArray2<'_, u8>>() {
        let s = a.shape();
        (s[0], s[1], 1, a.as_array().iter().copied().collect())
    } else {
        return Err(value_error(format!(
            "rgb frame must be a uint8 array of shape (H, W, 3), (H, W, C) or (H, W), got {}",
            frame.get_type()
        )));
    };
    Ok(RgbFrame {
        t_us,
        width: w as u32,
        height: h as u32,
        channels: c as u32,
        data,
    })
}

fn pair_to_py(py: Python<'_>, p: Pair) -> PyResult<Py<PyTuple>> {
    let rgb_t = p.rgb.as_ref().map(|f| f.t_us);
    let rgb = match &p.rgb {
        Some(f) => Some(
            Array3::from_shape_vec(
                (f.height as usize, f.width as usize, f.channels as usize),
                f.data.clone(),
            )
            .map_err(|e| FreshValueError::new_err(e.to_string()))?
            .into_pyarray(py),
        ),
        None => None,
    };
    let s = p.stats;
    let frame = frames_to_py(py, p.event_frame)?;
    let items: [Bound<'_, PyAny>; 13] = [
        s.index.into_pyobject(py)?.into_any(),
        p.t_us.into_pyobject(py)?.into_any(),
        p.window.0.into_pyobject(py)?.into_any(),
        p.window.1.into_pyobject(py)?.into_any(),
        rgb.into_pyobject(py)?.into_any(),
        rgb_t.into_pyobject(py)?.into_any(),
        frame,
        p.event_count.into_pyobject(py)?.into_any(),
        p.dropped.into_pyobject(py)?.into_any(),
        p.late.into_pyobject(py)?.into_any(),
        s.late_dropped.into_pyobject(py)?.into_any(),
        s.latency_us.into_pyobject(py)?.into_any(),
        pyo3::types::PyBool::new(py, s.latency_from_window_end)
            .to_owned()
            .into_any(),
    ];
    Ok(PyTuple::new(py, items)?.unbind())
}

/// One capture session: its threads run in Rust, pairs are collected with `next_pair`.
#[derive(Debug)]
#[pyclass(name = "CaptureSession", module = "fresh._fresh", frozen)]
pub struct PyCaptureSession {
    inner: Session,
}

#[pymethods]
impl PyCaptureSession {
    /// A push session (`push_events`, `push_rgb`).
    #[new]
    fn new(settings: &PyCaptureSettings) -> PyFreshResult<Self> {
        Ok(Self {
            inner: Session::push(settings.config.clone())?,
        })
    }

    /// Replays events (copied) and RGB frames; `speed` None = as fast as possible.
    #[staticmethod]
    #[pyo3(signature = (settings, events, rgb_frames, rgb_t_us, speed=None))]
    fn replay(
        py: Python<'_>,
        settings: &PyCaptureSettings,
        events: &Bound<'_, PyAny>,
        rgb_frames: Vec<Bound<'_, PyAny>>,
        rgb_t_us: Vec<i64>,
        speed: Option<f64>,
    ) -> PyFreshResult<Self> {
        if rgb_frames.len() != rgb_t_us.len() {
            return Err(value_error(format!(
                "{} RGB frames but {} timestamps",
                rgb_frames.len(),
                rgb_t_us.len()
            )));
        }
        let events = borrow_events(events)?;
        let events = as_events(events.as_slice()?).to_vec();
        let rgb = rgb_frames
            .iter()
            .zip(&rgb_t_us)
            .map(|(f, &t)| rgb_frame(f, t))
            .collect::<PyFreshResult<Vec<_>>>()?;
        let config = settings.config.clone();
        let inner = detach(py, || Session::replay(config, events, rgb, pace(speed)))??;
        Ok(Self { inner })
    }

    /// A session fed by the seeded synthetic sensor (a bar sweeping the sensor).
    #[staticmethod]
    #[pyo3(signature = (settings, *, rate_hz, duration_us, seed=0, t_start_us=0, bar_speed_px_per_s=None, bar_width_px=None, rgb_period_us=None, rgb_channels=3, speed=None))]
    #[allow(clippy::too_many_arguments)]
    fn synthetic(
        settings: &PyCaptureSettings,
        rate_hz: u64,
        duration_us: i64,
        seed: u64,
        t_start_us: i64,
        bar_speed_px_per_s: Option<f64>,
        bar_width_px: Option<u16>,
        rgb_period_us: Option<i64>,
        rgb_channels: u32,
        speed: Option<f64>,
    ) -> PyFreshResult<Self> {
        let c = &settings.config;
        let mut s =
            SyntheticSensor::new(c.sensor.width, c.sensor.height, rate_hz, duration_us, seed);
        s.t_start_us = t_start_us;
        if let Some(v) = bar_speed_px_per_s {
            s.bar_speed_px_per_s = v;
        }
        if let Some(v) = bar_width_px {
            s.bar_width_px = v;
        }
        s.rgb_period_us = rgb_period_us;
        s.rgb_channels = rgb_channels;
        Ok(Self {
            inner: Session::synthetic(c.clone(), s, pace(speed))?,
        })
    }

    /// Pushes a borrowed event array; returns `(accepted, dropped)`.
    fn push_events(
        &self,
        py: Python<'_>,
        events: &Bound<'_, PyAny>,
    ) -> PyFreshResult<(usize, usize)> {
        let arr = borrow_events(events)?;
        let ev = as_events(arr.as_slice()?);
        let out = detach(py, || self.inner.push_events(ev))??;
        Ok((out.accepted, out.dropped))
    }

    /// Publishes an RGB frame (copied) with its exposure time in µs.
    fn push_rgb(&self, frame: &Bound<'_, PyAny>, t_us: i64) -> PyFreshResult<()> {
        Ok(self.inner.push_rgb(rgb_frame(frame, t_us)?)?)
    }

    /// The source is finished: remaining windows are delivered, then `next_pair` → None.
    fn close(&self) {
        self.inner.close();
    }

    /// Stops at once and joins the threads.
    fn stop(&self, py: Python<'_>) -> PyFreshResult<()> {
        detach(py, || self.inner.stop())
    }

    /// The next pair as a tuple, or None when the session has ended. Waits without the
    /// GIL in slices of 50 ms, checking for signals between them (a KeyboardInterrupt
    /// stops the session); `timeout_s` None waits as long as needed, else raises
    /// TimeoutError.
    #[pyo3(signature = (timeout_s=None))]
    fn next_pair(
        &self,
        py: Python<'_>,
        timeout_s: Option<f64>,
    ) -> PyFreshResult<Option<Py<PyTuple>>> {
        let deadline = match timeout_s {
            Some(t) if t.is_finite() && t >= 0.0 => {
                Some(Instant::now() + Duration::from_secs_f64(t))
            }
            Some(t) => return Err(value_error(format!("timeout_s must be ≥ 0, got {t}"))),
            None => None,
        };
        loop {
            let slice = match deadline {
                Some(d) => d.saturating_duration_since(Instant::now()).min(WAIT_SLICE),
                None => WAIT_SLICE,
            };
            match detach(py, || self.inner.next_pair(slice))? {
                Ok(Some(p)) => return Ok(Some(pair_to_py(py, p)?)),
                Ok(None) => return Ok(None),
                Err(e) if e.is_timeout() => {
                    if let Err(err) = py.check_signals() {
                        detach(py, || self.inner.stop())?;
                        return Err(err.into());
                    }
                    if deadline.is_some_and(|d| Instant::now() >= d) {
                        return Err(e.into());
                    }
                }
                Err(e) => return Err(e.into()),
            }
        }
    }

    /// Totals: produced, consumed, dropped, queued, late, late_dropped, windows, ring_capacity.
    fn stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = self.inner.stats();
        let d = PyDict::new(py);
        d.set_item("produced", s.produced)?;
        d.set_item("consumed", s.consumed)?;
        d.set_item("dropped", s.dropped)?;
        d.set_item("queued", s.queued)?;
        d.set_item("late", s.late)?;
        d.set_item("late_dropped", s.late_dropped)?;
        d.set_item("windows", s.windows)?;
        d.set_item("ring_capacity", s.ring_capacity)?;
        Ok(d)
    }
}

/// Reads a capture recording: `(config_json | None, events, pairs)`, pairs as
/// `next_pair` tuples.
#[pyfunction]
fn read_capture_recording(py: Python<'_>, path: PathBuf) -> PyFreshResult<Py<PyTuple>> {
    let rec = detach(py, || read_recording(&path))??;
    let pairs = rec
        .pairs
        .into_iter()
        .map(|p| pair_to_py(py, p))
        .collect::<PyResult<Vec<_>>>()?;
    let items: [Bound<'_, PyAny>; 3] = [
        rec.config_json.into_pyobject(py)?.into_any(),
        events_to_py(py, rec.events).into_any(),
        pyo3::types::PyList::new(py, pairs)?.into_any(),
    ];
    Ok(PyTuple::new(py, items)?.unbind())
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyCaptureSettings>()?;
    m.add_class::<PyCaptureSession>()?;
    m.add_function(wrap_pyfunction!(read_capture_recording, m)?)?;
    Ok(())
}
