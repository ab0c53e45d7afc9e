//! Event file decoders and encoders, one module per format.
//!
//! Every decoder streams: it holds at most one read buffer and the events of the chunk
//! being built, so a file of any length is read in bounded memory. The format is
//! detected from the first bytes of the file, not from its extension (the extension only
//! breaks ties between text formats).

mod aedat4;
mod csv;
mod dat;
mod evt2;
mod evt3;
mod npy;
mod reader;
#[cfg(target_arch = "x86_64")]
mod simd;

use std::fs::File;
use std::io::{BufWriter, Read};
use std::path::{Path, PathBuf};

use crate::error::{EventError, Result};
use crate::event::{Event, SensorSize, Trigger};
use crate::mem::{Pages, Progress, prefault_while, reserve_geometric, shrink_spare};

pub use evt3::EVT3_MAX_T_US;
pub use reader::ByteReader;

/// The event file formats fresh reads and writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Format {
    /// Prophesee EVT 3.0 `.raw` (EVK4, Gen4.1 sensors).
    Evt3,
    /// Prophesee EVT 2.0 `.raw` (Gen3/Gen4 sensors).
    Evt2,
    /// Prophesee DAT with `Event2d` CD events.
    Dat,
    /// iniVation AEDAT 4.0 (events stream of a DV recording).
    Aedat4,
    /// Text, one `t,x,y,p` event per line (the FRESH dataset's `events/events.txt`).
    Csv,
    /// NumPy `.npy` holding a structured array with fields `t`, `x`, `y`, `p`.
    Npy,
    /// NumPy `.npz` holding such an array (or the four columns) by name.
    Npz,
}

impl Format {
    /// The short name users see (`evt3`, `csv`, ...).
    pub const fn name(self) -> &'static str {
        match self {
            Format::Evt3 => "evt3",
            Format::Evt2 => "evt2",
            Format::Dat => "dat",
            Format::Aedat4 => "aedat4",
            Format::Csv => "csv",
            Format::Npy => "npy",
            Format::Npz => "npz",
        }
    }

    /// Parses a short name as [`Format::name`] prints it.
    pub fn from_name(name: &str) -> Option<Self> {
        Some(match name.to_ascii_lowercase().as_str() {
            "evt3" | "evt3.0" => Format::Evt3,
            "evt2" | "evt2.0" => Format::Evt2,
            "dat" => Format::Dat,
            "aedat4" | "aedat" => Format::Aedat4,
            "csv" | "txt" | "text" => Format::Csv,
            "npy" => Format::Npy,
            "npz" => Format::Npz,
            _ => return None,
        })
    }

    /// Whether fresh can write this format.
    pub const fn writable(self) -> bool {
        matches!(
            self,
            Format::Evt3 | Format::Evt2 | Format::Csv | Format::Npy
        )
    }
}

impl std::fmt::Display for Format {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Options shared by every decoder.
#[derive(Clone, Debug, Default)]
#[non_exhaustive]
pub struct ReadOptions {
    /// Sensor size to use when the file does not declare one (CSV, NPY), or to override
    /// the declared one. Events outside it are an error.
    pub sensor: Option<SensorSize>,
}

impl ReadOptions {
    /// Options with a sensor size.
    pub fn with_sensor(sensor: Option<SensorSize>) -> Self {
        Self { sensor }
    }
}

/// Events and triggers decoded from a stretch of a file.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Chunk {
    /// Change-detection events in file order.
    pub events: Vec<Event>,
    /// External trigger edges in file order.
    pub triggers: Vec<Trigger>,
}

impl Chunk {
    /// Removes everything, keeping the allocations.
    pub fn clear(&mut self) {
        self.events.clear();
        self.triggers.clear();
    }
}

/// A streaming decoder of one event file.
pub trait Decoder: Send {
    /// The file's format.
    fn format(&self) -> Format;

    /// The sensor size, from the header or the options; `None` if neither gives one.
    fn sensor(&self) -> Option<SensorSize>;

    /// Decodes and appends up to `max_events` further CD events (and any triggers met on
    /// the way) to `out`. Returns `Ok(false)` once the end of the file is reached and
    /// nothing more was appended.
    fn decode(&mut self, max_events: usize, out: &mut Chunk) -> Result<bool>;
}

/// Detects the format of a file from its first bytes (and, for text, its extension).
pub fn detect_format(path: &Path) -> Result<Format> {
    let mut file = File::open(path).map_err(|e| EventError::io(path, e))?;
    let mut head = vec![0u8; 4096];
    let mut filled = 0;
    while filled < head.len() {
        let n = file
            .read(&mut head[filled..])
            .map_err(|e| EventError::io(path, e))?;
        if n == 0 {
            break;
        }
        filled += n;
    }
    head.truncate(filled);
    detect_format_from_bytes(&head, path)
}

/// Detects the format from the first bytes of a file; `path` names it in errors and its
/// extension breaks ties between text formats.
pub fn detect_format_from_bytes(head: &[u8], path: &Path) -> Result<Format> {
    if head.is_empty() {
        return Err(EventError::Empty { path: path.into() });
    }
    if head.starts_with(b"\x93NUMPY") {
        return Ok(Format::Npy);
    }
    if head.starts_with(b"PK\x03\x04") || head.starts_with(b"PK\x05\x06") {
        return Ok(Format::Npz);
    }
    if head.starts_with(b"#!AER-DAT4") {
        return Ok(Format::Aedat4);
    }
    if head.starts_with(b"% ") || head.starts_with(b"%\n") {
        // Prophesee header: `% evt 3.0` / `% evt 2.0` name RAW files, `% Data file` and
        // `% Version 2` name DAT files; `% format EVT3;...` is the newer spelling.
        let text = header_text(head);
        let lower = text.to_ascii_lowercase();
        if lower.contains("% evt 3.0") || lower.contains("format evt3") {
            return Ok(Format::Evt3);
        }
        if lower.contains("% evt 2.0") || lower.contains("format evt2") {
            return Ok(Format::Evt2);
        }
        if lower.contains("% data file") || lower.contains("% version") {
            return Ok(Format::Dat);
        }
        let ext = extension(path);
        return match ext.as_str() {
            "dat" => Ok(Format::Dat),
            _ => Err(EventError::UnknownFormat {
                path: path.into(),
                reason:
                    "a Prophesee-style `%` header names neither EVT 2.0, EVT 3.0 nor a DAT file"
                        .into(),
            }),
        };
    }
    if looks_like_csv(head) {
        return Ok(Format::Csv);
    }
    let shown: String = head
        .iter()
        .take(16)
        .map(|b| format!("{b:02x}"))
        .collect::<Vec<_>>()
        .join(" ");
    Err(EventError::UnknownFormat {
        path: path.into(),
        reason: format!("first bytes are {shown}"),
    })
}

fn extension(path: &Path) -> String {
    path.extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase())
        .unwrap_or_default()
}

/// The `%`-prefixed header lines at the start of a Prophesee file, as text.
fn header_text(head: &[u8]) -> String {
    let mut out = String::new();
    let mut rest = head;
    while rest.first() == Some(&b'%') {
        let end = rest.iter().position(|&b| b == b'\n').unwrap_or(rest.len());
        out.push_str(&String::from_utf8_lossy(&rest[..end]));
        out.push('\n');
        rest = &rest[(end + 1).min(rest.len())..];
    }
    out
}

fn looks_like_csv(head: &[u8]) -> bool {
    // Every complete line is printable ASCII (a partial last line may be cut anywhere).
    let text = match std::str::from_utf8(head) {
        Ok(t) => t,
        Err(e) => match std::str::from_utf8(&head[..e.valid_up_to()]) {
            Ok(t) if head.len() - e.valid_up_to() < 4 => t,
            _ => return false,
        },
    };
    if !text
        .bytes()
        .all(|b| b == b'\n' || b == b'\r' || b == b'\t' || (0x20..0x7f).contains(&b))
    {
        return false;
    }
    // At least one line of four numeric fields.
    text.lines().take(50).any(|line| {
        let fields: Vec<&str> = line
            .split([',', ' ', '\t', ';'])
            .filter(|f| !f.is_empty())
            .collect();
        fields.len() == 4 && fields.iter().all(|f| f.trim().parse::<f64>().is_ok())
    })
}

/// Opens a decoder for a file of any supported format.
pub fn open(path: &Path, options: &ReadOptions) -> Result<Box<dyn Decoder>> {
    let format = detect_format(path)?;
    open_as(path, format, options)
}

/// Opens a decoder for a file of a known format.
pub fn open_as(path: &Path, format: Format, options: &ReadOptions) -> Result<Box<dyn Decoder>> {
    let file = File::open(path).map_err(|e| EventError::io(path, e))?;
    let reader = ByteReader::new(Box::new(file), path.to_path_buf());
    Ok(match format {
        Format::Evt3 => Box::new(evt3::Evt3Decoder::new(reader, options)?),
        Format::Evt2 => Box::new(evt2::Evt2Decoder::new(reader, options)?),
        Format::Dat => Box::new(dat::DatDecoder::new(reader, options)?),
        Format::Aedat4 => Box::new(aedat4::Aedat4Decoder::new(reader, options)?),
        Format::Csv => Box::new(csv::CsvDecoder::new(reader, options)?),
        Format::Npy => Box::new(npy::NpyDecoder::new(reader, options)?),
        Format::Npz => Box::new(npy::NpzDecoder::open(path, options)?),
    })
}

/// Opens a decoder over bytes in memory (used by the fuzz targets and tests).
pub fn open_bytes(
    bytes: Vec<u8>,
    format: Format,
    options: &ReadOptions,
) -> Result<Box<dyn Decoder>> {
    let label = PathBuf::from("<memory>");
    if format == Format::Npz {
        return Ok(Box::new(npy::NpzDecoder::from_bytes(
            bytes, label, options,
        )?));
    }
    // The bytes are the reader's buffer: decoders run over them in place.
    let reader = ByteReader::from_vec(bytes, label);
    Ok(match format {
        Format::Evt3 => Box::new(evt3::Evt3Decoder::new(reader, options)?),
        Format::Evt2 => Box::new(evt2::Evt2Decoder::new(reader, options)?),
        Format::Dat => Box::new(dat::DatDecoder::new(reader, options)?),
        Format::Aedat4 => Box::new(aedat4::Aedat4Decoder::new(reader, options)?),
        Format::Csv => Box::new(csv::CsvDecoder::new(reader, options)?),
        Format::Npy => Box::new(npy::NpyDecoder::new(reader, options)?),
        Format::Npz => unreachable!("handled above"),
    })
}

/// Reads a whole file into memory.
pub fn read(path: &Path, options: &ReadOptions) -> Result<(Option<SensorSize>, Format, Chunk)> {
    let mut decoder = open(path, options)?;
    let mut chunk = Chunk::default();
    // The binary formats give an estimate of the event count from the file size: at
    // most one event per 4 bytes in EVT2 and per 8 in DAT; in EVT3 2 bytes or more
    // without vectors (an ADDR_X word of 2 bytes where y and time repeat) and fewer with
    // them, so 3 (faery's encoder writes a uniform random stream in 4.0). The first
    // reservation, so that the array is usually allocated once (a growth copies it),
    // and it still grows geometrically when EVT3 vectors pack events more densely.
    // Another thread maps the array's pages a bounded distance ahead of the decoder
    // (`crate::mem`), so an over-estimate is never faulted in.
    let bytes_per_event = match decoder.format() {
        Format::Evt2 => Some(4),
        Format::Evt3 => Some(3),
        Format::Dat => Some(8),
        _ => None,
    };
    if let (Some(b), Ok(meta)) = (bytes_per_event, std::fs::metadata(path)) {
        let estimate = usize::try_from(meta.len() / b).unwrap_or(usize::MAX);
        reserve_geometric(&mut chunk.events, estimate);
    }
    let spare = Pages::spare(&mut chunk.events);
    prefault_while(spare, |progress| {
        decode_all(decoder.as_mut(), &mut chunk, progress)
    })?;
    // An over-estimate was mapped up to the prefault thread's lead past the last event:
    // hand it back (shrinking a large block unmaps its tail in place, without a copy).
    shrink_spare(&mut chunk.events);
    Ok((decoder.sensor(), decoder.format(), chunk))
}

/// Decodes the rest of a stream into `chunk`, growing its event array only when full so
/// that a good first reservation means one allocation and no copy.
fn decode_all(decoder: &mut dyn Decoder, chunk: &mut Chunk, progress: &Progress) -> Result<()> {
    const BATCH: usize = 1 << 20;
    let start = chunk.events.len();
    loop {
        if chunk.events.len() == chunk.events.capacity() {
            // The array moves: the prefaulted range is no longer ours.
            progress.stop();
            reserve_geometric(&mut chunk.events, BATCH);
        }
        let room = chunk.events.capacity() - chunk.events.len();
        let more = decoder.decode(room.min(BATCH), chunk)?;
        progress.wrote((chunk.events.len() - start) * std::mem::size_of::<Event>());
        if !more {
            return Ok(());
        }
    }
}

/// How [`ChunkIter`] cuts a stream.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ChunkBy {
    /// At most this many events per chunk.
    Count(usize),
    /// One chunk per window `[t0_us + n·window_us, t0_us + (n+1)·window_us)`, anchored to
    /// an external clock; empty windows yield empty chunks, events before `t0_us` are
    /// gathered in a first chunk of their own.
    Time {
        /// Start of window 0 in microseconds.
        t0_us: i64,
        /// Window length in microseconds (> 0).
        window_us: i64,
    },
}

/// A chunk cut by [`ChunkIter`], with the time span it covers when cut by time.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TimedChunk {
    /// Start of the window in microseconds (inclusive), or the first event's time.
    pub t_start_us: i64,
    /// End of the window in microseconds (exclusive), or the last event's time + 1.
    pub t_end_us: i64,
    /// The events and triggers.
    pub chunk: Chunk,
}

/// Iterates over a file in chunks of bounded size.
pub struct ChunkIter {
    decoder: Box<dyn Decoder>,
    by: ChunkBy,
    pending: Chunk,
    pending_pos: usize,
    pending_trig_pos: usize,
    exhausted: bool,
    next_window: Option<i64>,
    failed: bool,
}

impl std::fmt::Debug for ChunkIter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ChunkIter")
            .field("format", &self.decoder.format())
            .field("by", &self.by)
            .finish_non_exhaustive()
    }
}

/// The decode batch used when cutting by time.
const TIME_BATCH: usize = 1 << 16;

impl ChunkIter {
    /// Wraps a decoder.
    pub fn new(decoder: Box<dyn Decoder>, by: ChunkBy) -> Result<Self> {
        match by {
            ChunkBy::Count(0) => {
                return Err(EventError::invalid("chunk_size", "must be at least 1"));
            }
            ChunkBy::Time { window_us, .. } if window_us <= 0 => {
                return Err(EventError::invalid(
                    "window_us",
                    format!("must be positive, got {window_us}"),
                ));
            }
            _ => {}
        }
        Ok(Self {
            decoder,
            by,
            pending: Chunk::default(),
            pending_pos: 0,
            pending_trig_pos: 0,
            exhausted: false,
            next_window: None,
            failed: false,
        })
    }

    /// The decoder's sensor size.
    pub fn sensor(&self) -> Option<SensorSize> {
        self.decoder.sensor()
    }

    /// The decoder's format.
    pub fn format(&self) -> Format {
        self.decoder.format()
    }

    /// Decodes further batches until an unconsumed event is pending or the file ends;
    /// triggers not yet handed out are kept.
    fn refill(&mut self) -> Result<()> {
        while self.pending_pos >= self.pending.events.len() && !self.exhausted {
            let rest_triggers = self
                .pending
                .triggers
                .split_off(self.pending_trig_pos.min(self.pending.triggers.len()));
            self.pending.clear();
            self.pending.triggers = rest_triggers;
            self.pending_pos = 0;
            self.pending_trig_pos = 0;
            if !self.decoder.decode(TIME_BATCH, &mut self.pending)? {
                self.exhausted = true;
            }
        }
        Ok(())
    }

    fn next_by_count(&mut self, n: usize) -> Result<Option<TimedChunk>> {
        let mut chunk = Chunk::default();
        let more = self.decoder.decode(n, &mut chunk)?;
        if !more && chunk.events.is_empty() && chunk.triggers.is_empty() {
            return Ok(None);
        }
        let t_start_us = chunk.events.first().map_or(0, |e| e.t_us);
        let t_end_us = chunk.events.last().map_or(0, |e| e.t_us + 1);
        Ok(Some(TimedChunk {
            t_start_us,
            t_end_us,
            chunk,
        }))
    }

    fn next_by_time(&mut self, t0_us: i64, window_us: i64) -> Result<Option<TimedChunk>> {
        self.refill()?;
        // The time of the first item not yet handed out: an event, else a trigger.
        let first_t = match (
            self.pending.events.get(self.pending_pos),
            self.pending.triggers.get(self.pending_trig_pos),
        ) {
            (Some(e), _) => e.t_us,
            (None, Some(t)) => t.t_us,
            (None, None) => return Ok(None),
        };
        let (start, end) = match self.next_window {
            Some(start) => (start, start.saturating_add(window_us)),
            None if first_t < t0_us => (first_t, t0_us),
            None => {
                let n = (first_t - t0_us).div_euclid(window_us);
                let start = t0_us.saturating_add(n.saturating_mul(window_us));
                (start, start.saturating_add(window_us))
            }
        };
        let mut out = Chunk::default();
        loop {
            let events = &self.pending.events[self.pending_pos..];
            // Events out of order (t < start) go to the current window rather than being lost.
            let taken = events.partition_point(|e| e.t_us < end);
            out.events.extend_from_slice(&events[..taken]);
            self.pending_pos += taken;
            let trig = &self.pending.triggers[self.pending_trig_pos..];
            let ttaken = trig.partition_point(|t| t.t_us < end);
            out.triggers.extend_from_slice(&trig[..ttaken]);
            self.pending_trig_pos += ttaken;
            if self.pending_pos < self.pending.events.len() || self.exhausted {
                break;
            }
            // The batch ended inside the window: decode the next one.
            self.refill()?;
        }
        self.next_window = Some(end);
        Ok(Some(TimedChunk {
            t_start_us: start,
            t_end_us: end,
            chunk: out,
        }))
    }
}

impl Iterator for ChunkIter {
    type Item = Result<TimedChunk>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        let result = match self.by {
            ChunkBy::Count(n) => self.next_by_count(n),
            ChunkBy::Time { t0_us, window_us } => self.next_by_time(t0_us, window_us),
        };
        match result {
            Ok(Some(c)) => Some(Ok(c)),
            Ok(None) => None,
            Err(e) => {
                self.failed = true;
                Some(Err(e))
            }
        }
    }
}

/// What [`info`] reports about a file.
#[derive(Clone, Debug, PartialEq)]
pub struct FileInfo {
    /// Detected format.
    pub format: Format,
    /// Sensor size, if the file declares one.
    pub sensor: Option<SensorSize>,
    /// Number of CD events.
    pub event_count: u64,
    /// Number of trigger edges.
    pub trigger_count: u64,
    /// Number of positive events.
    pub positive_count: u64,
    /// First event's timestamp in microseconds.
    pub t_first_us: Option<i64>,
    /// Last event's timestamp in microseconds.
    pub t_last_us: Option<i64>,
    /// Size of the file in bytes.
    pub file_bytes: u64,
}

impl FileInfo {
    /// Time between the first and the last event, in microseconds.
    pub fn duration_us(&self) -> i64 {
        match (self.t_first_us, self.t_last_us) {
            (Some(a), Some(b)) => b - a,
            _ => 0,
        }
    }

    /// Mean event rate in events per second (0 for fewer than two distinct timestamps).
    pub fn rate_per_s(&self) -> f64 {
        let d = self.duration_us();
        if d > 0 {
            self.event_count as f64 / (d as f64 * 1e-6)
        } else {
            0.0
        }
    }
}

/// Scans a file in bounded memory and reports its format, size, counts and time span.
pub fn info(path: &Path, options: &ReadOptions) -> Result<FileInfo> {
    let file_bytes = std::fs::metadata(path)
        .map_err(|e| EventError::io(path, e))?
        .len();
    let mut decoder = open(path, options)?;
    let mut chunk = Chunk::default();
    let mut info = FileInfo {
        format: decoder.format(),
        sensor: decoder.sensor(),
        event_count: 0,
        trigger_count: 0,
        positive_count: 0,
        t_first_us: None,
        t_last_us: None,
        file_bytes,
    };
    loop {
        chunk.clear();
        let more = decoder.decode(1 << 20, &mut chunk)?;
        if let (None, Some(first)) = (info.t_first_us, chunk.events.first()) {
            info.t_first_us = Some(first.t_us);
        }
        if let Some(last) = chunk.events.last() {
            info.t_last_us = Some(last.t_us);
        }
        info.event_count += chunk.events.len() as u64;
        info.trigger_count += chunk.triggers.len() as u64;
        info.positive_count += chunk.events.iter().filter(|e| e.p != 0).count() as u64;
        if !more {
            break;
        }
    }
    info.sensor = decoder.sensor();
    Ok(info)
}

/// A streaming encoder of one event file.
pub trait Encoder {
    /// Appends events (in non-decreasing time order for the binary formats).
    fn write_events(&mut self, events: &[Event]) -> Result<()>;
    /// Appends trigger edges (formats without triggers ignore them and say so through
    /// [`Encoder::supports_triggers`]).
    fn write_triggers(&mut self, triggers: &[Trigger]) -> Result<()>;
    /// Whether triggers survive in this format.
    fn supports_triggers(&self) -> bool;
    /// Flushes and closes the file.
    fn finish(self: Box<Self>) -> Result<()>;
}

/// Options of the encoders.
#[derive(Clone, Debug)]
#[non_exhaustive]
pub struct WriteOptions {
    /// Sensor size written into the header (required for EVT2/EVT3).
    pub sensor: Option<SensorSize>,
    /// Text files: whether the first line is the `t,x,y,p` header (default true; the
    /// FRESH dataset's `events/events.txt` has none).
    pub csv_header: bool,
}

impl WriteOptions {
    /// Options with a sensor size (and a text header).
    pub fn with_sensor(sensor: Option<SensorSize>) -> Self {
        Self {
            sensor,
            csv_header: true,
        }
    }

    /// The same options with or without the text header line.
    pub fn with_csv_header(mut self, header: bool) -> Self {
        self.csv_header = header;
        self
    }
}

/// Creates an encoder for `format` at `path` (the file is created or truncated).
pub fn create(path: &Path, format: Format, options: &WriteOptions) -> Result<Box<dyn Encoder>> {
    let file = File::create(path).map_err(|e| EventError::io(path, e))?;
    let w = BufWriter::with_capacity(1 << 20, file);
    let path = path.to_path_buf();
    Ok(match format {
        Format::Evt3 => Box::new(evt3::Evt3Encoder::new(w, path, options)?),
        Format::Evt2 => Box::new(evt2::Evt2Encoder::new(w, path, options)?),
        Format::Csv => Box::new(csv::CsvEncoder::new(w, path, options)?),
        Format::Npy => Box::new(npy::NpyEncoder::new(w, path, options)?),
        other => {
            return Err(EventError::invalid(
                "format",
                format!("fresh does not write {other} files (it writes evt3, evt2, csv and npy)"),
            ));
        }
    })
}

/// Writes a whole stream to a file.
pub fn write(
    path: &Path,
    format: Format,
    events: &[Event],
    triggers: &[Trigger],
    options: &WriteOptions,
) -> Result<()> {
    let mut enc = create(path, format, options)?;
    // Triggers first: the EVT encoders queue them and interleave them with the events in
    // time order (a trigger written after later events could not be placed in time).
    if !triggers.is_empty() && enc.supports_triggers() {
        enc.write_triggers(triggers)?;
    }
    enc.write_events(events)?;
    enc.finish()
}

/// Encodes a whole stream into memory (benchmarks, tests, Python bindings). Triggers are
/// kept where the format has them.
pub fn encode_to_vec(
    format: Format,
    events: &[Event],
    triggers: &[Trigger],
    options: &WriteOptions,
) -> Result<Vec<u8>> {
    let path = PathBuf::from("<memory>");
    let mut buf = std::io::Cursor::new(Vec::with_capacity(events.len() * 4 + 256));
    match format {
        Format::Evt3 => {
            let mut e = evt3::Evt3Encoder::new(&mut buf, path, options)?;
            e.write_triggers(triggers)?;
            e.write_events(events)?;
            e.finish_inner()?;
        }
        Format::Evt2 => {
            let mut e = evt2::Evt2Encoder::new(&mut buf, path, options)?;
            e.write_triggers(triggers)?;
            e.write_events(events)?;
            e.finish_inner()?;
        }
        Format::Csv => {
            let mut e = csv::CsvEncoder::new(&mut buf, path, options)?;
            e.write_events(events)?;
            e.finish_inner()?;
        }
        Format::Npy => {
            let mut e = npy::NpyEncoder::new(&mut buf, path, options)?;
            e.write_events(events)?;
            e.finish_inner()?;
        }
        other => {
            return Err(EventError::invalid(
                "format",
                format!("fresh does not write {other} files (it writes evt3, evt2, csv and npy)"),
            ));
        }
    }
    Ok(buf.into_inner())
}

/// Checks that an event lies inside the sensor, with a location for the error.
#[inline]
pub(crate) fn check_bounds(
    e: &Event,
    sensor: Option<SensorSize>,
    index: u64,
    location: impl FnOnce() -> String,
) -> Result<()> {
    if let Some(s) = sensor
        && !s.contains(e.x, e.y)
    {
        return Err(EventError::OutOfBounds {
            index,
            x: e.x,
            y: e.y,
            width: s.width,
            height: s.height,
            location: Some(location()),
        });
    }
    Ok(())
}
