//! Writers of event-frame stacks: PNG sequences in the FRESH layout, one `.npy` stack,
//! or an MCAP file that opens in Foxglove.
//!
//! - PNG: `<dir>/frames/NNNNN_event.png` (5 digits from `first_index`, the FRESH names),
//!   8-bit grey for the `fresh`/`folded` modes, 16-bit grey for `count`; plus
//!   `<dir>/event_windows.csv` (`index,name,t_start_us,t_end_us,events`).
//! - NPY: one array `(frames, height, width)` or `(frames, 2, height, width)` in the
//!   frames' dtype; NumPy loads it with `np.load`.
//! - MCAP: one `foxglove.RawImage` message per frame (JSON encoding, `data` in base64 as
//!   Foxglove's JSON schemas specify) on topic `/events/frame`, log time = window end.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use base64::Engine;
use rayon::prelude::*;

use crate::error::{EventError, Result};
use crate::frames::{FrameData, Frames};

/// Where and how frames are written.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OutputKind {
    /// A folder of FRESH-named PNGs.
    PngDir,
    /// One `.npy` file.
    Npy,
    /// One `.mcap` file.
    Mcap,
}

impl OutputKind {
    /// Chooses the kind from a destination path: `.npy`, `.mcap`, a folder (no
    /// extension, or an existing directory); any other extension is an error that lists
    /// the supported ones (it is not silently a folder of PNGs).
    pub fn from_path(path: &Path) -> Result<Self> {
        match path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase)
        {
            Some(e) if e == "npy" => Ok(OutputKind::Npy),
            Some(e) if e == "mcap" => Ok(OutputKind::Mcap),
            None => Ok(OutputKind::PngDir),
            Some(_) if path.is_dir() => Ok(OutputKind::PngDir),
            Some(e) => Err(EventError::invalid(
                "out",
                format!(
                    "{}: unsupported output extension .{e}; write a folder (PNG frames in \
                     the FRESH layout), FILE.npy or FILE.mcap",
                    path.display()
                ),
            )),
        }
    }
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> EventError + '_ {
    move |e| EventError::io(path, e)
}

/// The file name of frame `index` in the FRESH layout.
pub fn fresh_event_name(index: usize) -> String {
    format!("{index:05}_event.png")
}

/// Writes frames as PNGs into `<dir>/frames/` and the window index
/// `<dir>/event_windows.csv`, numbered from `first_index`.
pub fn write_png_dir(dir: &Path, frames: &Frames, first_index: usize) -> Result<Vec<PathBuf>> {
    let paths = write_png_frames(dir, frames, first_index)?;
    let mut index = WindowIndexWriter::create(dir)?;
    index.append(frames, first_index)?;
    index.finish()?;
    Ok(paths)
}

/// Writes frames as PNGs into `<dir>/frames/`, numbered from `first_index`, in parallel.
pub fn write_png_frames(dir: &Path, frames: &Frames, first_index: usize) -> Result<Vec<PathBuf>> {
    if frames.channels != 1 {
        return Err(EventError::invalid(
            "mode",
            "PNG output holds one channel per frame; write the polarity mode to .npy or .mcap",
        ));
    }
    let frames_dir = dir.join("frames");
    std::fs::create_dir_all(&frames_dir).map_err(io_err(&frames_dir))?;
    let plane = frames.width * frames.height;
    let paths: Vec<PathBuf> = (0..frames.count)
        .map(|i| frames_dir.join(fresh_event_name(first_index + i)))
        .collect();
    let (w, h) = (frames.width as u32, frames.height as u32);
    match &frames.data {
        FrameData::U8(d) => paths
            .par_iter()
            .zip(d.par_chunks(plane.max(1)))
            .try_for_each(|(p, px)| write_png(p, w, h, png::BitDepth::Eight, px))?,
        FrameData::U16(d) => paths
            .par_iter()
            .zip(d.par_chunks(plane.max(1)))
            .try_for_each(|(p, px)| {
                let bytes: Vec<u8> = px.iter().flat_map(|v| v.to_be_bytes()).collect();
                write_png(p, w, h, png::BitDepth::Sixteen, &bytes)
            })?,
        FrameData::U32(_) | FrameData::F32(_) => {
            return Err(EventError::invalid(
                "mode",
                "PNG output takes the fresh, folded or count (16-bit) modes; write count32 and normalized frames to .npy or .mcap",
            ));
        }
    }
    Ok(paths)
}

/// Writes `<dir>/event_windows.csv`: `index,name,t_start_us,t_end_us,events` per frame.
#[derive(Debug)]
pub struct WindowIndexWriter {
    path: PathBuf,
    file: BufWriter<File>,
}

impl WindowIndexWriter {
    /// Creates the index file with its header line.
    pub fn create(dir: &Path) -> Result<Self> {
        std::fs::create_dir_all(dir).map_err(io_err(dir))?;
        let path = dir.join("event_windows.csv");
        let mut file = BufWriter::new(File::create(&path).map_err(io_err(&path))?);
        writeln!(file, "index,name,t_start_us,t_end_us,events").map_err(io_err(&path))?;
        Ok(Self { path, file })
    }

    /// Appends one line per frame.
    pub fn append(&mut self, frames: &Frames, first_index: usize) -> Result<()> {
        for i in 0..frames.count {
            let (s, e) = frames.windows_us[i];
            writeln!(
                self.file,
                "{},{},{},{},{}",
                first_index + i,
                fresh_event_name(first_index + i),
                s,
                e,
                frames.events_per_frame[i]
            )
            .map_err(io_err(&self.path))?;
        }
        Ok(())
    }

    /// Flushes the file.
    pub fn finish(mut self) -> Result<()> {
        self.file.flush().map_err(io_err(&self.path))
    }
}

fn write_png(path: &Path, w: u32, h: u32, depth: png::BitDepth, data: &[u8]) -> Result<()> {
    let file = File::create(path).map_err(io_err(path))?;
    let mut enc = png::Encoder::new(BufWriter::new(file), w, h);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(depth);
    enc.set_compression(png::Compression::Fast);
    let png_err =
        |e: png::EncodingError| EventError::io(path, std::io::Error::other(e.to_string()));
    let mut writer = enc.write_header().map_err(png_err)?;
    writer.write_image_data(data).map_err(png_err)?;
    writer.finish().map_err(png_err)?;
    Ok(())
}

/// NumPy dtype string of a frame stack's pixels.
fn npy_descr(data: &FrameData) -> &'static str {
    match data {
        FrameData::U8(_) => "|u1",
        FrameData::U16(_) => "<u2",
        FrameData::U32(_) => "<u4",
        FrameData::F32(_) => "<f4",
    }
}

/// NumPy dtype string and raw little-endian bytes of a frame stack.
fn npy_parts(frames: &Frames) -> (&'static str, Vec<u8>) {
    let descr = npy_descr(&frames.data);
    let bytes = match &frames.data {
        FrameData::U8(d) => d.clone(),
        FrameData::U16(d) => d.iter().flat_map(|v| v.to_le_bytes()).collect(),
        FrameData::U32(d) => d.iter().flat_map(|v| v.to_le_bytes()).collect(),
        FrameData::F32(d) => d.iter().flat_map(|v| v.to_le_bytes()).collect(),
    };
    (descr, bytes)
}

/// Writes the whole stack as one `.npy` array.
pub fn write_npy(path: &Path, frames: &Frames) -> Result<()> {
    let mut out = NpyStackWriter::create(path, frames)?;
    out.append(frames)?;
    out.finish()
}

/// Streams frame batches into one `.npy` file; the header's frame count is patched at the
/// end.
#[derive(Debug)]
pub struct NpyStackWriter {
    path: PathBuf,
    file: BufWriter<File>,
    descr: &'static str,
    shape_tail: Vec<usize>,
    count: usize,
}

/// Header length reserved so that the final shape always fits (a multiple of 64).
const NPY_HEADER_LEN: usize = 128;

impl NpyStackWriter {
    /// Creates the file for frames shaped like `like`.
    pub fn create(path: &Path, like: &Frames) -> Result<Self> {
        let file = File::create(path).map_err(io_err(path))?;
        let descr = npy_descr(&like.data);
        let mut shape_tail = vec![];
        if like.channels != 1 {
            shape_tail.push(like.channels);
        }
        shape_tail.push(like.height);
        shape_tail.push(like.width);
        let mut w = Self {
            path: path.to_path_buf(),
            file: BufWriter::with_capacity(1 << 20, file),
            descr,
            shape_tail,
            count: 0,
        };
        let header = w.header();
        w.file.write_all(&header).map_err(io_err(path))?;
        Ok(w)
    }

    fn header(&self) -> Vec<u8> {
        let mut shape = format!("({}", self.count);
        for s in &self.shape_tail {
            shape.push_str(&format!(", {s}"));
        }
        shape.push(')');
        let dict = format!(
            "{{'descr': '{}', 'fortran_order': False, 'shape': {}, }}",
            self.descr, shape
        );
        let mut h = b"\x93NUMPY\x01\x00".to_vec();
        let body_len = NPY_HEADER_LEN - 10;
        h.extend_from_slice(&(body_len as u16).to_le_bytes());
        let mut body = dict.into_bytes();
        body.resize(body_len - 1, b' ');
        body.push(b'\n');
        h.extend_from_slice(&body);
        h
    }

    /// Appends frames (same shape and dtype as at creation).
    pub fn append(&mut self, frames: &Frames) -> Result<()> {
        let (descr, bytes) = npy_parts(frames);
        if descr != self.descr {
            return Err(EventError::invalid(
                "frames",
                "dtype changed between batches",
            ));
        }
        self.file.write_all(&bytes).map_err(io_err(&self.path))?;
        self.count += frames.count;
        Ok(())
    }

    /// Patches the header with the final count and closes the file.
    pub fn finish(mut self) -> Result<()> {
        use std::io::{Seek, SeekFrom};
        let header = self.header();
        let path = self.path.clone();
        self.file.flush().map_err(io_err(&path))?;
        let mut file = self
            .file
            .into_inner()
            .map_err(|e| EventError::io(&path, e.into_error()))?;
        file.seek(SeekFrom::Start(0)).map_err(io_err(&path))?;
        file.write_all(&header).map_err(io_err(&path))?;
        file.flush().map_err(io_err(&path))?;
        Ok(())
    }
}

/// The JSON schema of `foxglove.RawImage` (Foxglove's published schema, JSON encoding).
pub(crate) const RAW_IMAGE_SCHEMA: &str = r#"{"title":"foxglove.RawImage","description":"A raw image","$comment":"Generated by https://github.com/foxglove/schemas","type":"object","properties":{"timestamp":{"type":"object","title":"time","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0,"maximum":999999999}},"description":"Timestamp of image"},"frame_id":{"type":"string","description":"Frame of reference for the image. The origin of the frame is the optical center of the camera. +x points to the right in the image, +y points down, and +z points into the plane of the image."},"width":{"type":"integer","minimum":0,"description":"Image width"},"height":{"type":"integer","minimum":0,"description":"Image height"},"encoding":{"type":"string","description":"Encoding of the raw image data"},"step":{"type":"integer","minimum":0,"description":"Byte length of a single row"},"data":{"type":"string","contentEncoding":"base64","description":"Raw image data"}}}"#;

/// Streams frames into an MCAP file, one `foxglove.RawImage` per frame and channel.
pub struct McapFrameWriter {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    channels: Vec<u16>,
    sequence: u32,
}

impl std::fmt::Debug for McapFrameWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("McapFrameWriter")
            .field("path", &self.path)
            .field("sequence", &self.sequence)
            .finish_non_exhaustive()
    }
}

fn mcap_err(path: &Path) -> impl Fn(mcap::McapError) -> EventError + '_ {
    move |e| EventError::io(path, std::io::Error::other(e.to_string()))
}

impl McapFrameWriter {
    /// Creates the file; `channels` is 1, or 2 for polarity frames (topics
    /// `/events/frame`, or `/events/off` and `/events/on`).
    pub fn create(path: &Path, channels: usize) -> Result<Self> {
        let file = File::create(path).map_err(io_err(path))?;
        let mut writer = mcap::Writer::with_options(
            BufWriter::with_capacity(1 << 20, file),
            mcap::WriteOptions::new()
                .profile("")
                .library(concat!("fresh-events ", env!("CARGO_PKG_VERSION"))),
        )
        .map_err(mcap_err(path))?;
        let schema = writer
            .add_schema(
                "foxglove.RawImage",
                "jsonschema",
                RAW_IMAGE_SCHEMA.as_bytes(),
            )
            .map_err(mcap_err(path))?;
        let topics: &[&str] = if channels == 2 {
            &["/events/off", "/events/on"]
        } else {
            &["/events/frame"]
        };
        let meta = BTreeMap::new();
        let mut ids = vec![];
        for t in topics {
            ids.push(
                writer
                    .add_channel(schema, t, "json", &meta)
                    .map_err(mcap_err(path))?,
            );
        }
        Ok(Self {
            path: path.to_path_buf(),
            writer,
            channels: ids,
            sequence: 0,
        })
    }

    /// Appends every frame of `frames`.
    pub fn append(&mut self, frames: &Frames) -> Result<()> {
        if frames.channels != self.channels.len() {
            return Err(EventError::invalid(
                "frames",
                "channel count changed between batches",
            ));
        }
        let plane = frames.width * frames.height;
        let (encoding, bpp) = match frames.data {
            FrameData::U8(_) => ("mono8", 1),
            FrameData::U16(_) => ("mono16", 2),
            FrameData::F32(_) => ("32FC1", 4),
            FrameData::U32(_) => {
                return Err(EventError::invalid(
                    "mode",
                    "Foxglove images have no 32-bit integer encoding; use count (16-bit) or normalized for MCAP",
                ));
            }
        };
        for i in 0..frames.count {
            let end_us = frames.windows_us[i].1;
            if end_us < 0 {
                return Err(EventError::invalid(
                    "windows",
                    format!("MCAP log times cannot be negative (window end {end_us} us)"),
                ));
            }
            let log_time_ns = end_us as u64 * 1000;
            for (c, &channel_id) in self.channels.iter().enumerate() {
                let start = (i * frames.channels + c) * plane;
                let bytes: Vec<u8> = match &frames.data {
                    FrameData::U8(d) => d[start..start + plane].to_vec(),
                    FrameData::U16(d) => d[start..start + plane]
                        .iter()
                        .flat_map(|v| v.to_le_bytes())
                        .collect(),
                    FrameData::F32(d) => d[start..start + plane]
                        .iter()
                        .flat_map(|v| v.to_le_bytes())
                        .collect(),
                    FrameData::U32(_) => unreachable!("rejected above"),
                };
                let msg = format!(
                    r#"{{"timestamp":{{"sec":{},"nsec":{}}},"frame_id":"event_camera","width":{},"height":{},"encoding":"{}","step":{},"data":"{}"}}"#,
                    log_time_ns / 1_000_000_000,
                    log_time_ns % 1_000_000_000,
                    frames.width,
                    frames.height,
                    encoding,
                    frames.width * bpp,
                    base64::engine::general_purpose::STANDARD.encode(&bytes)
                );
                self.writer
                    .write_to_known_channel(
                        &mcap::records::MessageHeader {
                            channel_id,
                            sequence: self.sequence,
                            log_time: log_time_ns,
                            publish_time: log_time_ns,
                        },
                        msg.as_bytes(),
                    )
                    .map_err(mcap_err(&self.path))?;
            }
            self.sequence += 1;
        }
        Ok(())
    }

    /// Writes the summary and closes the file.
    pub fn finish(mut self) -> Result<()> {
        self.writer.finish().map_err(mcap_err(&self.path))?;
        Ok(())
    }
}
