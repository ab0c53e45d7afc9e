//! Bindings of `fresh-events`: event arrays, files, frames, the converter CLI.
//!
//! Events cross the boundary as NumPy structured arrays of [`EVENT_DTYPE`]-compatible
//! records (`t` int64 µs, `x` uint16, `y` uint16, `p` uint8; aligned, 16 bytes), which
//! is exactly the layout of [`fresh_events::Event`]: arrays are borrowed, and results are
//! handed over without copying. Event frames also take four 1-D integer columns of any
//! width and stride (a field of a structured array of any layout is one), read in place
//! through [`fresh_events::source::Columns`].

use std::path::PathBuf;
use std::sync::Mutex;

use fresh_events::frames::{self, Affine2, FrameData, FrameMode, FrameSpec, Frames, Windows};
use fresh_events::io::{self, ChunkBy, ChunkIter, Format, ReadOptions, WriteOptions};
use fresh_events::source::{Column, ColumnType, Columns};
use fresh_events::{Event, SensorSize, Trigger};
use numpy::{
    Element, IntoPyArray, PyArray1, PyArray2, PyArrayDescr, PyArrayDescrMethods, PyArrayDyn,
    PyArrayMethods, PyReadonlyArray1, PyUntypedArray, PyUntypedArrayMethods,
};
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyDict, PyTuple};

use crate::errors::{FreshValueError, PyFreshResult, detach};

/// An [`Event`] as a NumPy element (a local type: the orphan rule forbids implementing
/// numpy's trait on the core's type).
#[repr(transparent)]
#[derive(Clone, Copy, Debug)]
pub struct PyEvent(pub Event);

/// A [`Trigger`] as a NumPy element.
#[repr(transparent)]
#[derive(Clone, Copy, Debug)]
pub struct PyTrigger(pub Trigger);

static EVENT_DTYPE: PyOnceLock<Py<PyArrayDescr>> = PyOnceLock::new();
static TRIGGER_DTYPE: PyOnceLock<Py<PyArrayDescr>> = PyOnceLock::new();

fn make_dtype<'py>(
    py: Python<'py>,
    names: &[&str],
    formats: &[&str],
    offsets: &[usize],
    itemsize: usize,
) -> PyResult<Bound<'py, PyArrayDescr>> {
    let spec = PyDict::new(py);
    spec.set_item("names", names.to_vec())?;
    spec.set_item("formats", formats.to_vec())?;
    spec.set_item("offsets", offsets.to_vec())?;
    spec.set_item("itemsize", itemsize)?;
    let np = py.import("numpy")?;
    Ok(np
        .getattr("dtype")?
        .call1((spec,))?
        .cast_into::<PyArrayDescr>()?)
}

fn event_dtype(py: Python<'_>) -> PyResult<Bound<'_, PyArrayDescr>> {
    EVENT_DTYPE
        .get_or_try_init(py, || {
            make_dtype(
                py,
                &["t", "x", "y", "p"],
                &["<i8", "<u2", "<u2", "u1"],
                &[0, 8, 10, 12],
                16,
            )
            .map(Bound::unbind)
        })
        .map(|d| d.bind(py).clone())
}

fn trigger_dtype(py: Python<'_>) -> PyResult<Bound<'_, PyArrayDescr>> {
    TRIGGER_DTYPE
        .get_or_try_init(py, || {
            make_dtype(
                py,
                &["t", "id", "value"],
                &["<i8", "u1", "u1"],
                &[0, 8, 9],
                16,
            )
            .map(Bound::unbind)
        })
        .map(|d| d.bind(py).clone())
}

// SAFETY: `PyEvent` is `repr(transparent)` over the `repr(C)` `Event`, whose layout
// (t i64 @0, x u16 @8, y u16 @10, p u8 @12, 3 padding bytes, size 16) is exactly the
// dtype built by `event_dtype`; it is `Copy` and holds no Python references.
unsafe impl Element for PyEvent {
    const IS_COPY: bool = true;

    fn get_dtype(py: Python<'_>) -> Bound<'_, PyArrayDescr> {
        match event_dtype(py) {
            Ok(d) => d,
            // numpy is importable whenever an array exists; fall back to raw bytes.
            Err(_) => numpy::dtype::<u8>(py),
        }
    }

    fn clone_ref(&self, _py: Python<'_>) -> Self {
        *self
    }
}

// SAFETY: as for `PyEvent`: `Trigger` is `repr(C)` (t i64 @0, id u8 @8, value u8 @9,
// 6 padding bytes) and matches `trigger_dtype`.
unsafe impl Element for PyTrigger {
    const IS_COPY: bool = true;

    fn get_dtype(py: Python<'_>) -> Bound<'_, PyArrayDescr> {
        match trigger_dtype(py) {
            Ok(d) => d,
            Err(_) => numpy::dtype::<u8>(py),
        }
    }

    fn clone_ref(&self, _py: Python<'_>) -> Self {
        *self
    }
}

/// Reinterprets borrowed NumPy events as core events.
pub(crate) fn as_events(slice: &[PyEvent]) -> &[Event] {
    // SAFETY: `PyEvent` is `repr(transparent)` over `Event`.
    unsafe { std::slice::from_raw_parts(slice.as_ptr().cast::<Event>(), slice.len()) }
}

/// Moves core events into a NumPy array without copying.
pub(crate) fn events_to_py(py: Python<'_>, events: Vec<Event>) -> Bound<'_, PyArray1<PyEvent>> {
    let mut events = std::mem::ManuallyDrop::new(events);
    // SAFETY: same layout (`repr(transparent)`), same allocation, length and capacity.
    let v = unsafe {
        Vec::from_raw_parts(
            events.as_mut_ptr().cast::<PyEvent>(),
            events.len(),
            events.capacity(),
        )
    };
    v.into_pyarray(py)
}

fn triggers_to_py(py: Python<'_>, triggers: Vec<Trigger>) -> Bound<'_, PyArray1<PyTrigger>> {
    triggers
        .into_iter()
        .map(PyTrigger)
        .collect::<Vec<_>>()
        .into_pyarray(py)
}

/// Borrows an event array, with a clear error for a wrong dtype or layout.
pub(crate) fn borrow_events<'py>(
    arr: &Bound<'py, PyAny>,
) -> PyResult<PyReadonlyArray1<'py, PyEvent>> {
    match arr.extract::<PyReadonlyArray1<'py, PyEvent>>() {
        Ok(a) if a.is_c_contiguous() => Ok(a),
        Ok(_) => Err(FreshValueError::new_err(
            "events must be C-contiguous (use np.ascontiguousarray)",
        )),
        Err(_) => {
            let got = arr
                .cast::<PyUntypedArray>()
                .map(|a| format!("an array of dtype {} and shape {:?}", a.dtype(), a.shape()))
                .unwrap_or_else(|_| format!("a {}", arr.get_type()));
            Err(FreshValueError::new_err(format!(
                "events must be a 1-D structured array of fresh.events.EVENT_DTYPE, got {got}"
            )))
        }
    }
}

fn sensor_of(width: Option<u16>, height: Option<u16>) -> PyResult<Option<SensorSize>> {
    match (width, height) {
        (Some(w), Some(h)) if w > 0 && h > 0 => Ok(Some(SensorSize::new(w, h))),
        (None, None) => Ok(None),
        (w, h) => Err(FreshValueError::new_err(format!(
            "width and height must be given together and be positive, got width={w:?}, height={h:?}"
        ))),
    }
}

fn format_of(name: &str) -> PyResult<Format> {
    Format::from_name(name).ok_or_else(|| {
        FreshValueError::new_err(format!(
            "unknown event format {name:?}; expected evt3, evt2, dat, aedat4, csv, npy or npz"
        ))
    })
}

/// Reads a whole event file: `(events, triggers, width, height, format)`.
#[pyfunction]
#[pyo3(signature = (path, *, width=None, height=None))]
fn read_events(
    py: Python<'_>,
    path: PathBuf,
    width: Option<u16>,
    height: Option<u16>,
) -> PyFreshResult<Py<PyTuple>> {
    let options = ReadOptions::with_sensor(sensor_of(width, height)?);
    let (sensor, format, chunk) = detach(py, || io::read(&path, &options))??;
    let events = events_to_py(py, chunk.events);
    let triggers = triggers_to_py(py, chunk.triggers);
    let t = PyTuple::new(
        py,
        [
            events.into_any(),
            triggers.into_any(),
            sensor.map(|s| s.width).into_pyobject(py)?.into_any(),
            sensor.map(|s| s.height).into_pyobject(py)?.into_any(),
            format.name().into_pyobject(py)?.into_any(),
        ],
    )?;
    Ok(t.unbind())
}

/// Streams a file in chunks: iterate to get `(events, triggers, t_start_us, t_end_us)`.
#[pyclass(module = "fresh._fresh")]
#[derive(Debug)]
pub struct ChunkReader {
    inner: Mutex<Option<ChunkIter>>,
    sensor: Option<SensorSize>,
    format: Format,
}

#[pymethods]
impl ChunkReader {
    #[new]
    #[pyo3(signature = (path, *, chunk_size=None, window_us=None, t0_us=0, width=None, height=None))]
    fn new(
        py: Python<'_>,
        path: PathBuf,
        chunk_size: Option<usize>,
        window_us: Option<i64>,
        t0_us: i64,
        width: Option<u16>,
        height: Option<u16>,
    ) -> PyFreshResult<Self> {
        let options = ReadOptions::with_sensor(sensor_of(width, height)?);
        let by = match (chunk_size, window_us) {
            (Some(_), Some(_)) => {
                return Err(FreshValueError::new_err(
                    "give either chunk_size (events per chunk) or window_us (time per chunk), not both",
                )
                .into());
            }
            (None, Some(w)) => ChunkBy::Time {
                t0_us,
                window_us: w,
            },
            (Some(n), None) => ChunkBy::Count(n),
            (None, None) => ChunkBy::Count(1 << 20),
        };
        let iter = detach(py, || -> fresh_events::Result<ChunkIter> {
            let decoder = io::open(&path, &options)?;
            ChunkIter::new(decoder, by)
        })??;
        Ok(Self {
            sensor: iter.sensor(),
            format: iter.format(),
            inner: Mutex::new(Some(iter)),
        })
    }

    /// Sensor width, or None.
    #[getter]
    fn width(&self) -> Option<u16> {
        self.sensor.map(|s| s.width)
    }

    /// Sensor height, or None.
    #[getter]
    fn height(&self) -> Option<u16> {
        self.sensor.map(|s| s.height)
    }

    /// Format name.
    #[getter]
    fn format(&self) -> &'static str {
        self.format.name()
    }

    fn __iter__(slf: PyRef<'_, Self>) -> PyRef<'_, Self> {
        slf
    }

    fn __next__(&self, py: Python<'_>) -> PyFreshResult<Option<Py<PyTuple>>> {
        let next = detach(py, || {
            let mut guard = self.inner.lock().map_err(|_| "poisoned")?;
            let item = guard.as_mut().and_then(|it| it.next());
            if item.is_none() {
                *guard = None;
            }
            Ok::<_, &str>(item)
        })?;
        let item = next.map_err(|e| FreshValueError::new_err(format!("chunk reader {e}")))?;
        match item {
            None => Ok(None),
            Some(Err(e)) => Err(e.into()),
            Some(Ok(c)) => {
                let t = PyTuple::new(
                    py,
                    [
                        events_to_py(py, c.chunk.events).into_any(),
                        triggers_to_py(py, c.chunk.triggers).into_any(),
                        c.t_start_us.into_pyobject(py)?.into_any(),
                        c.t_end_us.into_pyobject(py)?.into_any(),
                    ],
                )?;
                Ok(Some(t.unbind()))
            }
        }
    }
}

/// Scans a file: a dict of format, width, height, event_count, trigger_count,
/// positive_count, t_first_us, t_last_us, duration_us, rate_per_s, file_bytes.
#[pyfunction]
#[pyo3(signature = (path, *, width=None, height=None))]
fn file_info(
    py: Python<'_>,
    path: PathBuf,
    width: Option<u16>,
    height: Option<u16>,
) -> PyFreshResult<Py<PyDict>> {
    let options = ReadOptions::with_sensor(sensor_of(width, height)?);
    let info = detach(py, || io::info(&path, &options))??;
    let d = PyDict::new(py);
    d.set_item("format", info.format.name())?;
    d.set_item("width", info.sensor.map(|s| s.width))?;
    d.set_item("height", info.sensor.map(|s| s.height))?;
    d.set_item("event_count", info.event_count)?;
    d.set_item("trigger_count", info.trigger_count)?;
    d.set_item("positive_count", info.positive_count)?;
    d.set_item("t_first_us", info.t_first_us)?;
    d.set_item("t_last_us", info.t_last_us)?;
    d.set_item("duration_us", info.duration_us())?;
    d.set_item("rate_per_s", info.rate_per_s())?;
    d.set_item("file_bytes", info.file_bytes)?;
    Ok(d.unbind())
}

/// Writes events (and triggers) to a file in `format`.
#[pyfunction]
#[pyo3(signature = (path, events, *, format, triggers=None, width=None, height=None, header=true))]
#[allow(clippy::too_many_arguments)]
fn write_events(
    py: Python<'_>,
    path: PathBuf,
    events: &Bound<'_, PyAny>,
    format: &str,
    triggers: Option<PyReadonlyArray1<'_, PyTrigger>>,
    width: Option<u16>,
    height: Option<u16>,
    header: bool,
) -> PyFreshResult<()> {
    let format = format_of(format)?;
    let events = borrow_events(events)?;
    let events = as_events(events.as_slice()?);
    let triggers: Vec<Trigger> = match &triggers {
        Some(t) => t.as_slice()?.iter().map(|t| t.0).collect(),
        None => Vec::new(),
    };
    let options = WriteOptions::with_sensor(sensor_of(width, height)?).with_csv_header(header);
    detach(py, || io::write(&path, format, events, &triggers, &options))??;
    Ok(())
}

pub(crate) fn frames_to_py(py: Python<'_>, f: Frames) -> PyResult<Bound<'_, PyAny>> {
    let mut shape = vec![f.count];
    if f.channels != 1 {
        shape.push(f.channels);
    }
    shape.push(f.height);
    shape.push(f.width);
    Ok(match f.data {
        FrameData::U8(v) => v.into_pyarray(py).reshape(shape)?.into_any(),
        FrameData::U16(v) => v.into_pyarray(py).reshape(shape)?.into_any(),
        FrameData::U32(v) => v.into_pyarray(py).reshape(shape)?.into_any(),
        FrameData::F32(v) => v.into_pyarray(py).reshape(shape)?.into_any(),
    })
}

/// A borrowed 1-D NumPy array of integers (or bool) as a [`Column`], any stride.
fn column<'a>(name: &str, arr: &'a Bound<'_, PyAny>) -> PyFreshResult<Column<'a>> {
    let a = arr.cast::<PyUntypedArray>().map_err(|_| {
        FreshValueError::new_err(format!(
            "{name} must be a NumPy array, got a {}",
            arr.get_type()
        ))
    })?;
    if a.ndim() != 1 {
        return Err(FreshValueError::new_err(format!(
            "{name} must be 1-D, got shape {:?}",
            a.shape()
        ))
        .into());
    }
    let dtype = a.dtype();
    let ty = ColumnType::from_numpy(dtype.kind(), dtype.itemsize())
        .filter(|_| dtype.is_native_byteorder() != Some(false))
        .ok_or_else(|| {
            FreshValueError::new_err(format!(
                "{name} must be a 1-D array of native-endian integers (or bool for p), got {dtype}"
            ))
        })?;
    let len = a.len();
    let stride = a.strides()[0];
    let size = ty.size() as isize;
    // The bytes the array addresses: from its lowest to its highest element.
    let (lo, span) = match len {
        0 => (0, 0),
        n => {
            let last = (n as isize - 1)
                .checked_mul(stride)
                .ok_or_else(|| FreshValueError::new_err(format!("{name}: stride overflow")))?;
            (last.min(0), last.unsigned_abs() + size as usize)
        }
    };
    // SAFETY: `a` is a live NumPy array of `len` elements of `size` bytes, element `i` at
    // `data + i·stride`: NumPy guarantees that this addresses memory of its buffer, so the
    // `span` bytes from its lowest element (`data + lo`) are allocated and initialised,
    // and `a`, borrowed for `'a`, keeps them alive. The frames are built with the GIL
    // released: as for every NumPy consumer that releases it, another Python thread must
    // not write into the array meanwhile. Elements are read unaligned.
    let bytes: &'a [u8] = unsafe {
        let data = (*a.as_array_ptr()).data.cast::<u8>().cast_const();
        if span == 0 {
            &[]
        } else {
            std::slice::from_raw_parts(data.offset(lo), span)
        }
    };
    Ok(Column::new(bytes, lo.unsigned_abs(), stride, len, ty)?)
}

/// Builds event frames from an event array or from four columns; returns `(frames,
/// windows_us (n, 2), events_per_frame, dropped)`.
#[pyfunction]
#[pyo3(signature = (events=None, *, t=None, x=None, y=None, p=None, width, height, mode="fresh", t0_us=0, window_us=33_333, count=None, ends_us=None, contrast=127, percentile=None, warp=None))]
#[allow(clippy::too_many_arguments)]
fn event_frames<'py>(
    py: Python<'py>,
    events: Option<&Bound<'py, PyAny>>,
    t: Option<&Bound<'py, PyAny>>,
    x: Option<&Bound<'py, PyAny>>,
    y: Option<&Bound<'py, PyAny>>,
    p: Option<&Bound<'py, PyAny>>,
    width: u16,
    height: u16,
    mode: &str,
    t0_us: i64,
    window_us: i64,
    count: Option<usize>,
    ends_us: Option<PyReadonlyArray1<'py, i64>>,
    contrast: u8,
    percentile: Option<f64>,
    warp: Option<[f64; 6]>,
) -> PyFreshResult<Bound<'py, PyTuple>> {
    let windows = match ends_us {
        Some(ends) => Windows::EndTimes {
            ends_us: ends.as_slice()?.to_vec(),
            window_us,
        },
        None => Windows::Regular {
            t0_us,
            window_us,
            count,
        },
    };
    let spec = FrameSpec {
        width,
        height,
        windows,
        mode: FrameMode::from_name(mode, contrast, percentile)?,
        warp: warp.map(Affine2::new).transpose()?,
    };
    let f = match (events, t, x, y, p) {
        (Some(events), None, None, None, None) => {
            let events = borrow_events(events)?;
            let events = as_events(events.as_slice()?);
            detach(py, || frames::build(events, &spec))??
        }
        (None, Some(t), Some(x), Some(y), Some(p)) => {
            let src = Columns::new(
                column("t", t)?,
                column("x", x)?,
                column("y", y)?,
                column("p", p)?,
            )?;
            detach(py, || frames::build_from(&src, &spec))??
        }
        _ => {
            return Err(FreshValueError::new_err(
                "pass either events or all four columns t=, x=, y=, p=",
            )
            .into());
        }
    };
    let windows: Vec<i64> = f.windows_us.iter().flat_map(|&(a, b)| [a, b]).collect();
    let n = f.count;
    let windows = windows.into_pyarray(py).reshape([n, 2])?;
    let per_frame = f.events_per_frame.clone().into_pyarray(py);
    let dropped = f.dropped_outside;
    let arr = frames_to_py(py, f)?;
    Ok(PyTuple::new(
        py,
        [
            arr,
            windows.into_any(),
            per_frame.into_any(),
            dropped.into_pyobject(py)?.into_any(),
        ],
    )?)
}

/// Writes a frame stack (uint8/uint16 `(n, h, w)`, or float32/uint32/2-channel for
/// npy/mcap) to a PNG folder, `.npy` or `.mcap`, with window bounds `(n, 2)` in µs.
#[pyfunction]
#[pyo3(signature = (out, frames, windows_us, events_per_frame=None, first_index=0))]
fn save_frames(
    py: Python<'_>,
    out: PathBuf,
    frames: &Bound<'_, PyAny>,
    windows_us: &Bound<'_, PyArray2<i64>>,
    events_per_frame: Option<PyReadonlyArray1<'_, u64>>,
    first_index: usize,
) -> PyFreshResult<()> {
    let arr = frames.cast::<PyUntypedArray>().map_err(PyErr::from)?;
    let shape = arr.shape().to_vec();
    let (count, channels, height, width) = match shape.as_slice() {
        [n, h, w] => (*n, 1, *h, *w),
        [n, c, h, w] if *c == 2 => (*n, 2, *h, *w),
        other => {
            return Err(FreshValueError::new_err(format!(
                "frames must have shape (n, h, w) or (n, 2, h, w), got {other:?}"
            ))
            .into());
        }
    };
    let data = if let Ok(a) = frames.cast::<PyArrayDyn<u8>>() {
        FrameData::U8(a.to_vec()?)
    } else if let Ok(a) = frames.cast::<PyArrayDyn<u16>>() {
        FrameData::U16(a.to_vec()?)
    } else if let Ok(a) = frames.cast::<PyArrayDyn<u32>>() {
        FrameData::U32(a.to_vec()?)
    } else if let Ok(a) = frames.cast::<PyArrayDyn<f32>>() {
        FrameData::F32(a.to_vec()?)
    } else {
        return Err(FreshValueError::new_err(format!(
            "frames must be uint8, uint16, uint32 or float32, got {}",
            arr.dtype()
        ))
        .into());
    };
    let w = windows_us.readonly();
    let w = w.as_array();
    if w.shape() != [count, 2] {
        return Err(FreshValueError::new_err(format!(
            "windows_us must have shape ({count}, 2), got {:?}",
            w.shape()
        ))
        .into());
    }
    let windows_us: Vec<(i64, i64)> = (0..count).map(|i| (w[[i, 0]], w[[i, 1]])).collect();
    let events_per_frame = match events_per_frame {
        Some(e) => e.as_slice()?.to_vec(),
        None => vec![0; count],
    };
    let f = Frames {
        data,
        count,
        channels,
        height,
        width,
        windows_us,
        events_per_frame,
        dropped_outside: 0,
    };
    detach(py, || -> fresh_events::Result<()> {
        use fresh_events::output::{self, OutputKind};
        match OutputKind::from_path(&out)? {
            OutputKind::PngDir => output::write_png_dir(&out, &f, first_index).map(|_| ()),
            OutputKind::Npy => output::write_npy(&out, &f),
            OutputKind::Mcap => {
                let mut w = output::McapFrameWriter::create(&out, f.channels)?;
                w.append(&f)?;
                w.finish()
            }
        }
    })??;
    Ok(())
}

/// Detects the format of a file from its first bytes.
#[pyfunction]
fn detect_format(py: Python<'_>, path: PathBuf) -> PyFreshResult<&'static str> {
    Ok(detach(py, || io::detect_format(&path))??.name())
}

/// Runs the `fresh-events` command line with `argv` (argv[0] is the program name).
#[pyfunction]
fn fresh_events_cli(py: Python<'_>, argv: Vec<String>) -> PyFreshResult<i32> {
    detach(py, || fresh_events::cli::run(argv))
}

/// Adds the event functions to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("EVENT_DTYPE", event_dtype(py)?)?;
    m.add("TRIGGER_DTYPE", trigger_dtype(py)?)?;
    m.add_function(wrap_pyfunction!(read_events, m)?)?;
    m.add_function(wrap_pyfunction!(file_info, m)?)?;
    m.add_function(wrap_pyfunction!(write_events, m)?)?;
    m.add_function(wrap_pyfunction!(event_frames, m)?)?;
    m.add_function(wrap_pyfunction!(save_frames, m)?)?;
    m.add_function(wrap_pyfunction!(detect_format, m)?)?;
    m.add_function(wrap_pyfunction!(fresh_events_cli, m)?)?;
    m.add_class::<ChunkReader>()?;
    Ok(())
}
