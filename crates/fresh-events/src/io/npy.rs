//! NumPy `.npy` and `.npz` event files.
//!
//! `.npy`: a 1-D C-order structured array with integer fields `t`, `x`, `y`, `p` (any
//! order, any of `i1..i8`/`u1..u8`/`b1`, little- or big-endian, packed or padded). The
//! header is parsed as the Python literal NumPy writes (the list form of `descr`, with
//! `''`/`V` padding fields, as `np.save` writes aligned dtypes; the dict form `{'names':
//! ..., 'formats': ..., 'offsets': ..., 'itemsize': ...}` is accepted too). Records are
//! streamed: the file is never read at once.
//!
//! `.npz`: a zip of `.npy` members, either `events.npy` (structured) or the four columns
//! `t.npy`, `x.npy`, `y.npy`, `p.npy`; scalar `width`/`height` members or a
//! `sensor_size` member (`[width, height, ...]`) give the sensor. Stored and deflated
//! members are streamed from the archive.
//!
//! Writing (`.npy` only): the aligned dtype of [`Event`], written as NumPy writes it,
//! `[('t', '<i8'), ('x', '<u2'), ('y', '<u2'), ('p', '|u1'), ('', '|V3')]`, which
//! `np.load` reads back as `{'names': ['t','x','y','p'], 'formats': ['<i8','<u2','<u2',
//! 'u1'], 'offsets': [0, 8, 10, 12], 'itemsize': 16}`. The element count in the header
//! is patched when the writer finishes, so the writer needs a seekable file.

use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use super::reader::ByteReader;
use super::{Chunk, Decoder, Encoder, Format, ReadOptions, WriteOptions, check_bounds};
use crate::error::{EventError, Result};
use crate::event::{Event, SensorSize, Trigger};

const FORMAT: &str = "NPY";
const MAX_HEADER: usize = 1 << 20;
/// Largest record read at once (the smallest reader buffer is 4 KiB).
const MAX_ITEMSIZE: usize = 4096;

// ---------------------------------------------------------------------------------------
// A small parser of the Python literals of NPY headers.

#[derive(Clone, Debug, PartialEq)]
enum Py {
    Str(String),
    Int(i64),
    Bool(bool),
    None,
    List(Vec<Py>),
    Dict(Vec<(Py, Py)>),
}

struct Lit<'a> {
    s: &'a [u8],
    i: usize,
}

impl Lit<'_> {
    fn ws(&mut self) {
        while self.i < self.s.len() && self.s[self.i].is_ascii_whitespace() {
            self.i += 1;
        }
    }

    fn value(&mut self, depth: u32) -> std::result::Result<Py, String> {
        if depth > 32 {
            return Err("header nested too deeply".into());
        }
        self.ws();
        let Some(&c) = self.s.get(self.i) else {
            return Err("header ends early".into());
        };
        match c {
            b'\'' | b'"' => {
                self.i += 1;
                let start = self.i;
                while self.i < self.s.len() && self.s[self.i] != c {
                    self.i += 1;
                }
                if self.i >= self.s.len() {
                    return Err("unterminated string in header".into());
                }
                let text = String::from_utf8_lossy(&self.s[start..self.i]).into_owned();
                self.i += 1;
                Ok(Py::Str(text))
            }
            b'(' | b'[' => {
                let close = if c == b'(' { b')' } else { b']' };
                self.i += 1;
                let mut items = Vec::new();
                loop {
                    self.ws();
                    if self.s.get(self.i) == Some(&close) {
                        self.i += 1;
                        return Ok(Py::List(items));
                    }
                    items.push(self.value(depth + 1)?);
                    self.ws();
                    match self.s.get(self.i) {
                        Some(b',') => self.i += 1,
                        Some(&x) if x == close => {}
                        _ => return Err("expected `,` or a closing bracket in header".into()),
                    }
                }
            }
            b'{' => {
                self.i += 1;
                let mut items = Vec::new();
                loop {
                    self.ws();
                    if self.s.get(self.i) == Some(&b'}') {
                        self.i += 1;
                        return Ok(Py::Dict(items));
                    }
                    let k = self.value(depth + 1)?;
                    self.ws();
                    if self.s.get(self.i) != Some(&b':') {
                        return Err("expected `:` in header dict".into());
                    }
                    self.i += 1;
                    let v = self.value(depth + 1)?;
                    items.push((k, v));
                    self.ws();
                    match self.s.get(self.i) {
                        Some(b',') => self.i += 1,
                        Some(b'}') => {}
                        _ => return Err("expected `,` or `}` in header dict".into()),
                    }
                }
            }
            _ => {
                let start = self.i;
                while self.i < self.s.len()
                    && (self.s[self.i].is_ascii_alphanumeric()
                        || matches!(self.s[self.i], b'-' | b'+' | b'_'))
                {
                    self.i += 1;
                }
                let word = std::str::from_utf8(&self.s[start..self.i]).unwrap_or("");
                match word {
                    "True" => Ok(Py::Bool(true)),
                    "False" => Ok(Py::Bool(false)),
                    "None" => Ok(Py::None),
                    "" => Err(format!("unexpected character `{}` in header", c as char)),
                    w => w
                        .trim_end_matches('L')
                        .parse::<i64>()
                        .map(Py::Int)
                        .map_err(|_| format!("unexpected `{w}` in header")),
                }
            }
        }
    }
}

fn dict_get<'a>(d: &'a [(Py, Py)], key: &str) -> Option<&'a Py> {
    d.iter()
        .find(|(k, _)| matches!(k, Py::Str(s) if s == key))
        .map(|(_, v)| v)
}

/// An integer field of a record.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Field {
    offset: usize,
    size: usize,
    signed: bool,
    big: bool,
}

impl Field {
    #[inline]
    fn read(&self, rec: &[u8]) -> i128 {
        let mut b = [0u8; 8];
        let src = &rec[self.offset..self.offset + self.size];
        if self.big {
            for (i, v) in src.iter().rev().enumerate() {
                b[i] = *v;
            }
        } else {
            b[..self.size].copy_from_slice(src);
        }
        let u = u64::from_le_bytes(b);
        if self.signed {
            let shift = 64 - 8 * self.size as u32;
            (((u << shift) as i64) >> shift) as i128
        } else {
            u as i128
        }
    }
}

/// Parses a dtype string such as `<i8`, `|u1`, `>u2`, `b1`; returns (size, field).
fn parse_type(s: &str) -> std::result::Result<(usize, Option<Field>), String> {
    let (big, rest) = match s.as_bytes().first() {
        Some(b'<' | b'=') => (false, &s[1..]),
        Some(b'|') => (false, &s[1..]),
        Some(b'>' | b'!') => (true, &s[1..]),
        _ => (false, s),
    };
    let (kind, digits) = rest.split_at(rest.len().min(1));
    let size: usize = digits
        .parse()
        .map_err(|_| format!("unsupported dtype `{s}`"))?;
    match kind {
        "i" | "u" | "b" if matches!(size, 1 | 2 | 4 | 8) => Ok((
            size,
            Some(Field {
                offset: 0,
                size,
                signed: kind == "i",
                big,
            }),
        )),
        "?" if size == 0 => Ok((
            1,
            Some(Field {
                offset: 0,
                size: 1,
                signed: false,
                big: false,
            }),
        )),
        "V" if size < 1 << 16 => Ok((size, None)),
        _ => Err(format!("unsupported dtype `{s}` (fields must be integers)")),
    }
}

/// What an NPY header describes.
#[derive(Clone, Debug)]
enum Layout {
    /// Structured records with the four fields.
    Records { itemsize: usize, fields: [Field; 4] },
    /// A plain integer array (an NPZ column or scalar).
    Column(Field),
}

#[derive(Clone, Debug)]
struct Header {
    layout: Layout,
    /// Number of elements (1 for a 0-d array).
    count: u64,
}

impl Header {
    fn itemsize(&self) -> usize {
        match &self.layout {
            Layout::Records { itemsize, .. } => *itemsize,
            Layout::Column(f) => f.size,
        }
    }
}

fn field_index(name: &str) -> Option<usize> {
    match name {
        "t" | "ts" | "timestamp" => Some(0),
        "x" => Some(1),
        "y" => Some(2),
        "p" | "pol" | "polarity" | "on" => Some(3),
        _ => None,
    }
}

fn parse_descr(descr: &Py) -> std::result::Result<Layout, String> {
    let mut found: [Option<Field>; 4] = [None; 4];
    let itemsize;
    match descr {
        Py::Str(s) => {
            let (_, f) = parse_type(s)?;
            return f
                .map(Layout::Column)
                .ok_or_else(|| format!("unsupported dtype `{s}`"));
        }
        Py::List(items) => {
            let mut offset = 0usize;
            for item in items {
                let Py::List(parts) = item else {
                    return Err("a field of `descr` is not a tuple".into());
                };
                let (Some(Py::Str(name)), Some(Py::Str(ty))) = (parts.first(), parts.get(1)) else {
                    return Err("a field of `descr` is not (name, type)".into());
                };
                if parts.len() > 2 {
                    return Err(format!("field `{name}` is a sub-array, not supported"));
                }
                let (size, f) = parse_type(ty)?;
                if let (Some(i), Some(mut f)) = (field_index(name), f) {
                    if found[i].is_some() {
                        return Err(format!("field `{name}` appears twice"));
                    }
                    f.offset = offset;
                    found[i] = Some(f);
                }
                offset = offset.checked_add(size).ok_or("record too large")?;
            }
            itemsize = offset;
        }
        Py::Dict(d) => {
            let (Some(Py::List(names)), Some(Py::List(formats))) =
                (dict_get(d, "names"), dict_get(d, "formats"))
            else {
                return Err("dict `descr` without `names` and `formats`".into());
            };
            if names.len() != formats.len() {
                return Err("`names` and `formats` differ in length".into());
            }
            let offsets: Option<Vec<usize>> = match dict_get(d, "offsets") {
                Some(Py::List(o)) => Some(
                    o.iter()
                        .map(|v| match v {
                            Py::Int(i) if *i >= 0 && *i < 1 << 20 => Ok(*i as usize),
                            _ => Err("bad offset".to_string()),
                        })
                        .collect::<std::result::Result<_, _>>()?,
                ),
                _ => None,
            };
            let mut offset = 0usize;
            for (k, (name, ty)) in names.iter().zip(formats).enumerate() {
                let (Py::Str(name), Py::Str(ty)) = (name, ty) else {
                    return Err("non-string name or format".into());
                };
                let (size, f) = parse_type(ty)?;
                let off = offsets
                    .as_ref()
                    .and_then(|o| o.get(k).copied())
                    .unwrap_or(offset);
                if let (Some(i), Some(mut f)) = (field_index(name), f) {
                    if found[i].is_some() {
                        return Err(format!("field `{name}` appears twice"));
                    }
                    f.offset = off;
                    found[i] = Some(f);
                }
                offset = offset.max(off + size);
            }
            itemsize = match dict_get(d, "itemsize") {
                Some(Py::Int(i)) if *i >= offset as i64 && *i < 1 << 20 => *i as usize,
                Some(_) => return Err("bad `itemsize`".into()),
                None => offset,
            };
        }
        _ => return Err("`descr` is neither a type string nor a field list".into()),
    }
    let names = ["t", "x", "y", "p"];
    let mut fields = [Field {
        offset: 0,
        size: 1,
        signed: false,
        big: false,
    }; 4];
    for ((field, found), name) in fields.iter_mut().zip(found).zip(names) {
        *field = found.ok_or_else(|| format!("the records have no field `{name}`"))?;
        if field.offset + field.size > itemsize {
            return Err(format!("field `{name}` lies outside the record"));
        }
    }
    if itemsize == 0 || itemsize > MAX_ITEMSIZE {
        return Err(format!(
            "records of {itemsize} bytes are not supported (1..={MAX_ITEMSIZE})"
        ));
    }
    Ok(Layout::Records { itemsize, fields })
}

fn malformed(reader: &ByteReader, offset: u64, reason: impl Into<String>) -> EventError {
    EventError::malformed(FORMAT, offset, reason, reader.path())
}

/// Reads and parses an NPY header from the reader.
fn read_header(reader: &mut ByteReader) -> Result<Header> {
    if reader.at_end()? {
        return Err(EventError::Empty {
            path: reader.path().into(),
        });
    }
    let mut pre = Vec::new();
    if !reader.read_exact_into(&mut pre, 8)? || !pre.starts_with(b"\x93NUMPY") {
        if pre.starts_with(b"\x93NUMPY") || b"\x93NUMPY".starts_with(&pre) {
            return Err(malformed(reader, 0, "truncated NPY preamble"));
        }
        return Err(EventError::UnknownFormat {
            path: reader.path().into(),
            reason: "no \\x93NUMPY magic: not an NPY file".into(),
        });
    }
    let major = pre[6];
    let len = match major {
        1 => {
            let mut b = Vec::new();
            if !reader.read_exact_into(&mut b, 2)? {
                return Err(malformed(reader, 8, "truncated header length"));
            }
            u16::from_le_bytes([b[0], b[1]]) as usize
        }
        2 | 3 => {
            let mut b = Vec::new();
            if !reader.read_exact_into(&mut b, 4)? {
                return Err(malformed(reader, 8, "truncated header length"));
            }
            u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize
        }
        v => return Err(malformed(reader, 6, format!("unsupported NPY version {v}"))),
    };
    if len > MAX_HEADER {
        return Err(malformed(
            reader,
            8,
            format!("header of {len} bytes is implausibly long"),
        ));
    }
    let at = reader.offset();
    let mut text = Vec::new();
    if !reader.read_exact_into(&mut text, len)? {
        return Err(malformed(reader, at, "truncated header"));
    }
    let bad = |r: &ByteReader, why: String| malformed(r, at, why);
    let mut lit = Lit { s: &text, i: 0 };
    let Py::Dict(d) = lit.value(0).map_err(|e| bad(reader, e))? else {
        return Err(bad(reader, "the header is not a dict".into()));
    };
    let descr =
        dict_get(&d, "descr").ok_or_else(|| bad(reader, "no `descr` in the header".into()))?;
    let layout = parse_descr(descr).map_err(|e| bad(reader, e))?;
    let fortran = matches!(dict_get(&d, "fortran_order"), Some(Py::Bool(true)));
    let count = match dict_get(&d, "shape") {
        Some(Py::List(dims)) => {
            let mut n: u64 = 1;
            for dim in dims {
                match dim {
                    Py::Int(v) if *v >= 0 => {
                        n = n
                            .checked_mul(*v as u64)
                            .ok_or_else(|| bad(reader, "shape overflows".into()))?
                    }
                    _ => return Err(bad(reader, "bad `shape`".into())),
                }
            }
            if dims.len() > 1 && fortran {
                return Err(bad(
                    reader,
                    "Fortran-order arrays of more than one dimension are not supported".into(),
                ));
            }
            if dims.len() > 1 && matches!(layout, Layout::Records { .. }) {
                return Err(bad(reader, "the event records must be a 1-D array".into()));
            }
            n
        }
        _ => return Err(bad(reader, "no `shape` in the header".into())),
    };
    Ok(Header { layout, count })
}

/// A stream of NPY elements after the header.
struct NpyStream {
    reader: ByteReader,
    header: Header,
    remaining: u64,
}

impl NpyStream {
    fn open(mut reader: ByteReader) -> Result<Self> {
        let header = read_header(&mut reader)?;
        Ok(Self {
            remaining: header.count,
            reader,
            header,
        })
    }

    /// Calls `f` on up to `max` whole elements, each with its absolute offset; returns
    /// how many.
    fn read_elements(
        &mut self,
        max: usize,
        mut f: impl FnMut(&[u8], u64) -> Result<()>,
    ) -> Result<usize> {
        let size = self.header.itemsize();
        self.read_runs(max, |run, offset| {
            for (k, rec) in run.chunks_exact(size).enumerate() {
                f(rec, offset + (k * size) as u64)?;
            }
            Ok(())
        })
    }
}

impl NpyStream {
    /// Calls `f` on runs of whole elements, each run one contiguous slice of the buffer
    /// with the absolute offset of its first byte; up to `max` elements in all. Returns
    /// how many.
    fn read_runs(
        &mut self,
        max: usize,
        mut f: impl FnMut(&[u8], u64) -> Result<()>,
    ) -> Result<usize> {
        let size = self.header.itemsize();
        let want = (max as u64).min(self.remaining) as usize;
        let mut done = 0;
        while done < want {
            let avail = self.reader.fill_at_least(size)?;
            if avail < size {
                return Err(malformed(
                    &self.reader,
                    self.reader.offset(),
                    format!(
                        "the file ends {} elements early (truncated file)",
                        self.remaining
                    ),
                ));
            }
            let offset = self.reader.offset();
            let buf = self.reader.buffer();
            let n = (buf.len() / size).min(want - done);
            f(&buf[..n * size], offset)?;
            self.reader.consume(n * size);
            self.remaining -= n as u64;
            done += n;
        }
        if self.remaining == 0 && !self.reader.at_end()? {
            return Err(malformed(
                &self.reader,
                self.reader.offset(),
                "bytes after the last element",
            ));
        }
        Ok(done)
    }
}

/// Whether the records are fresh's own aligned layout (`<i8` t at 0, `<u2` x at 8, `<u2`
/// y at 10, unsigned 1-byte p at 12, itemsize 16): the dtype [`NpyEncoder`]
/// writes and NumPy's `align=True` dtype of [`Event`].
fn is_native_layout(fields: &[Field; 4], itemsize: usize) -> bool {
    let f = |offset, size, signed| Field {
        offset,
        size,
        signed,
        big: false,
    };
    itemsize == 16
        && fields[0] == f(0, 8, true)
        && fields[1] == f(8, 2, false)
        && fields[2] == f(10, 2, false)
        && fields[3].offset == 12
        && fields[3].size == 1
        && !fields[3].signed
}

/// Appends the records of `run` (whole 16-byte records of the native layout) to
/// `events`. Polarity is normalised and the padding zeroed as [`Event::new`] does.
#[inline(never)]
fn decode_native(run: &[u8], events: &mut Vec<Event>) {
    events.extend(run.chunks_exact(16).map(|r| {
        let mut t = [0u8; 8];
        t.copy_from_slice(&r[..8]);
        Event::new(
            i64::from_le_bytes(t),
            u16::from_le_bytes([r[8], r[9]]),
            u16::from_le_bytes([r[10], r[11]]),
            r[12],
        )
    }));
}

fn to_event(t: i128, x: i128, y: i128, p: i128, reader_path: &Path, offset: u64) -> Result<Event> {
    let bad = |why: String| EventError::malformed(FORMAT, offset, why, reader_path);
    let t: i64 = t
        .try_into()
        .map_err(|_| bad(format!("t = {t} does not fit in i64")))?;
    let x: u16 = x
        .try_into()
        .map_err(|_| bad(format!("x = {x} is not a pixel column")))?;
    let y: u16 = y
        .try_into()
        .map_err(|_| bad(format!("y = {y} is not a pixel row")))?;
    Ok(Event::new(t, x, y, (p > 0) as u8))
}

/// Streaming `.npy` decoder.
pub struct NpyDecoder {
    stream: NpyStream,
    fields: [Field; 4],
    /// The records are fresh's aligned 16-byte layout: decode them on the fast path.
    native: bool,
    sensor: Option<SensorSize>,
    emitted: u64,
}

impl std::fmt::Debug for NpyDecoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NpyDecoder")
            .field("reader", &self.stream.reader)
            .field("count", &self.stream.header.count)
            .finish_non_exhaustive()
    }
}

impl NpyDecoder {
    /// Reads the header.
    pub fn new(reader: ByteReader, options: &ReadOptions) -> Result<Self> {
        let stream = NpyStream::open(reader)?;
        let Layout::Records { fields, .. } = stream.header.layout else {
            return Err(malformed(
                &stream.reader,
                0,
                "not a structured array with fields t, x, y, p",
            ));
        };
        let native = is_native_layout(&fields, stream.header.itemsize());
        Ok(Self {
            stream,
            fields,
            native,
            sensor: options.sensor,
            emitted: 0,
        })
    }

    /// The fast path of the native layout: whole runs of records decode in one loop, then
    /// one pass over the new events checks them against the sensor.
    fn decode_native(&mut self, max_events: usize, out: &mut Chunk) -> Result<bool> {
        let sensor = self.sensor;
        let emitted = &mut self.emitted;
        let path = self.stream.reader.path().to_path_buf();
        let events = &mut out.events;
        let n = self.stream.read_runs(max_events, |run, offset| {
            let start = events.len();
            decode_native(run, events);
            if let Some(s) = sensor
                && let Some(k) = events[start..]
                    .iter()
                    .position(|e| (e.x >= s.width) | (e.y >= s.height))
            {
                let e = events[start + k];
                let index = *emitted + k as u64;
                let at = offset + 16 * k as u64;
                events.truncate(start + k);
                return check_bounds(&e, sensor, index, || {
                    format!("byte {at} of {}", path.display())
                });
            }
            *emitted += (events.len() - start) as u64;
            Ok(())
        })?;
        Ok(n > 0)
    }
}

impl Decoder for NpyDecoder {
    fn format(&self) -> Format {
        Format::Npy
    }

    fn sensor(&self) -> Option<SensorSize> {
        self.sensor
    }

    fn decode(&mut self, max_events: usize, out: &mut Chunk) -> Result<bool> {
        out.events
            .reserve(max_events.min(1 << 20).min(self.stream.remaining as usize));
        if self.native {
            return self.decode_native(max_events, out);
        }
        let [ft, fx, fy, fp] = self.fields;
        let sensor = self.sensor;
        let path = self.stream.reader.path().to_path_buf();
        let mut index = self.emitted;
        let events = &mut out.events;
        let n = self.stream.read_elements(max_events, |rec, off| {
            let e = to_event(
                ft.read(rec),
                fx.read(rec),
                fy.read(rec),
                fp.read(rec),
                &path,
                off,
            )?;
            check_bounds(&e, sensor, index, || {
                format!("byte {off} of {}", path.display())
            })?;
            index += 1;
            events.push(e);
            Ok(())
        })?;
        self.emitted = index;
        Ok(n > 0)
    }
}

// ---------------------------------------------------------------------------------------
// NPZ

/// Bytes shared between the members of an in-memory archive.
#[derive(Clone, Debug)]
struct Shared(Arc<Vec<u8>>);

impl AsRef<[u8]> for Shared {
    fn as_ref(&self) -> &[u8] {
        &self.0
    }
}

/// Where an archive lives.
#[derive(Clone, Debug)]
enum Source {
    File(PathBuf),
    Memory(Shared),
}

impl Source {
    /// A reader of `len` bytes at `start` of the archive.
    fn range(&self, start: u64, len: u64, label: &Path) -> Result<Box<dyn Read + Send>> {
        match self {
            Source::File(p) => {
                let mut f = std::fs::File::open(p).map_err(|e| EventError::io(label, e))?;
                f.seek(SeekFrom::Start(start))
                    .map_err(|e| EventError::io(label, e))?;
                Ok(Box::new(f.take(len)))
            }
            Source::Memory(b) => {
                let mut c = std::io::Cursor::new(b.clone());
                c.set_position(start);
                Ok(Box::new(c.take(len)))
            }
        }
    }
}

/// One member of the archive, located.
#[derive(Clone, Debug)]
struct Member {
    name: String,
    data_start: u64,
    compressed: u64,
    deflated: bool,
}

fn open_member(src: &Source, m: &Member, label: &Path) -> Result<ByteReader> {
    let raw = src.range(m.data_start, m.compressed, label)?;
    let inner: Box<dyn Read + Send> = if m.deflated {
        Box::new(flate2::read::DeflateDecoder::new(raw))
    } else {
        raw
    };
    let path = PathBuf::from(format!("{}/{}", label.display(), m.name));
    Ok(ByteReader::with_capacity(inner, path, 1 << 18))
}

/// Reads a small integer member (a scalar or a short vector).
fn small_ints(src: &Source, m: &Member, label: &Path) -> Result<Vec<i64>> {
    let mut s = NpyStream::open(open_member(src, m, label)?)?;
    let Layout::Column(f) = s.header.layout else {
        return Err(EventError::malformed(
            "NPZ",
            0,
            format!("member `{}` is not an integer array", m.name),
            label,
        ));
    };
    if s.header.count > 16 {
        return Err(EventError::malformed(
            "NPZ",
            0,
            format!("member `{}` has too many values", m.name),
            label,
        ));
    }
    let mut v = Vec::new();
    s.read_elements(16, |rec, _| {
        v.push(f.read(rec).clamp(i64::MIN as i128, i64::MAX as i128) as i64);
        Ok(())
    })?;
    Ok(v)
}

enum NpzBody {
    Records(Box<NpyDecoder>),
    Columns {
        cols: Box<[NpyStream; 4]>,
        fields: [Field; 4],
        buf: [Vec<i128>; 4],
    },
}

/// Streaming `.npz` decoder.
pub struct NpzDecoder {
    body: NpzBody,
    sensor: Option<SensorSize>,
    label: PathBuf,
    emitted: u64,
}

impl std::fmt::Debug for NpzDecoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NpzDecoder")
            .field("path", &self.label)
            .field("sensor", &self.sensor)
            .finish_non_exhaustive()
    }
}

impl NpzDecoder {
    /// Opens an archive on disk.
    pub fn open(path: &Path, options: &ReadOptions) -> Result<Self> {
        let f = std::fs::File::open(path).map_err(|e| EventError::io(path, e))?;
        let len = f.metadata().map_err(|e| EventError::io(path, e))?.len();
        if len == 0 {
            return Err(EventError::Empty { path: path.into() });
        }
        let members = list_members(std::io::BufReader::new(f), path)?;
        Self::build(Source::File(path.into()), members, path.into(), options)
    }

    /// Opens an archive in memory; `label` names it in errors.
    pub fn from_bytes(bytes: Vec<u8>, label: PathBuf, options: &ReadOptions) -> Result<Self> {
        if bytes.is_empty() {
            return Err(EventError::Empty { path: label });
        }
        let shared = Shared(Arc::new(bytes));
        let members = list_members(std::io::Cursor::new(shared.clone()), &label)?;
        Self::build(Source::Memory(shared), members, label, options)
    }

    fn build(
        src: Source,
        members: Vec<Member>,
        label: PathBuf,
        options: &ReadOptions,
    ) -> Result<Self> {
        let find = |n: &str| {
            members
                .iter()
                .find(|m| m.name == n || m.name.strip_suffix(".npy") == Some(n))
        };
        let mut sensor = None;
        if let (Some(w), Some(h)) = (find("width"), find("height")) {
            let (w, h) = (small_ints(&src, w, &label)?, small_ints(&src, h, &label)?);
            if let (Some(&w), Some(&h)) = (w.first(), h.first()) {
                sensor = sensor_from(w, h);
            }
        } else if let Some(s) = find("sensor_size") {
            let v = small_ints(&src, s, &label)?;
            if let (Some(&w), Some(&h)) = (v.first(), v.get(1)) {
                sensor = sensor_from(w, h);
            }
        }
        let sensor = options.sensor.or(sensor);
        let opts = ReadOptions::with_sensor(sensor);
        let body = if let Some(m) = find("events") {
            NpzBody::Records(Box::new(NpyDecoder::new(
                open_member(&src, m, &label)?,
                &opts,
            )?))
        } else if let (Some(t), Some(x), Some(y), Some(p)) =
            (find("t"), find("x"), find("y"), find("p"))
        {
            let open = |m: &Member| -> Result<(NpyStream, Field)> {
                let s = NpyStream::open(open_member(&src, m, &label)?)?;
                match s.header.layout {
                    Layout::Column(f) => Ok((s, f)),
                    _ => Err(EventError::malformed(
                        "NPZ",
                        0,
                        format!("member `{}` is not an integer column", m.name),
                        &label,
                    )),
                }
            };
            let (t, ft) = open(t)?;
            let (x, fx) = open(x)?;
            let (y, fy) = open(y)?;
            let (p, fp) = open(p)?;
            let n = t.header.count;
            if [x.header.count, y.header.count, p.header.count]
                .iter()
                .any(|&c| c != n)
            {
                return Err(EventError::malformed(
                    "NPZ",
                    0,
                    "the columns t, x, y, p differ in length",
                    &label,
                ));
            }
            NpzBody::Columns {
                cols: Box::new([t, x, y, p]),
                fields: [ft, fx, fy, fp],
                buf: Default::default(),
            }
        } else {
            let names: Vec<&str> = members.iter().map(|m| m.name.as_str()).collect();
            return Err(EventError::UnknownFormat {
                path: label,
                reason: format!(
                    "the archive holds neither `events.npy` nor `t/x/y/p.npy` (members: {names:?})"
                ),
            });
        };
        Ok(Self {
            body,
            sensor,
            label,
            emitted: 0,
        })
    }
}

fn sensor_from(w: i64, h: i64) -> Option<SensorSize> {
    match (u16::try_from(w), u16::try_from(h)) {
        (Ok(w), Ok(h)) if w > 0 && h > 0 => Some(SensorSize::new(w, h)),
        _ => None,
    }
}

fn list_members<R: Read + Seek>(r: R, label: &Path) -> Result<Vec<Member>> {
    let bad = |why: String| EventError::malformed("NPZ", 0, why, label);
    let mut zip =
        zip::ZipArchive::new(r).map_err(|e| bad(format!("not a readable zip archive: {e}")))?;
    let mut out = Vec::new();
    for i in 0..zip.len().min(10_000) {
        let f = zip
            .by_index_raw(i)
            .map_err(|e| bad(format!("zip member {i}: {e}")))?;
        let deflated = match f.compression() {
            zip::CompressionMethod::Stored => false,
            zip::CompressionMethod::Deflated => true,
            other => {
                return Err(bad(format!(
                    "member `{}` uses unsupported compression {other:?}",
                    f.name()
                )));
            }
        };
        out.push(Member {
            name: f.name().to_string(),
            data_start: f.data_start(),
            compressed: f.compressed_size(),
            deflated,
        });
    }
    Ok(out)
}

impl Decoder for NpzDecoder {
    fn format(&self) -> Format {
        Format::Npz
    }

    fn sensor(&self) -> Option<SensorSize> {
        self.sensor
    }

    fn decode(&mut self, max_events: usize, out: &mut Chunk) -> Result<bool> {
        match &mut self.body {
            NpzBody::Records(d) => d.decode(max_events, out),
            NpzBody::Columns { cols, fields, buf } => {
                let want = max_events.min(1 << 16);
                for ((col, f), b) in cols.iter_mut().zip(fields.iter()).zip(buf.iter_mut()) {
                    b.clear();
                    col.read_elements(want, |rec, _| {
                        b.push(f.read(rec));
                        Ok(())
                    })?;
                }
                let [bt, bx, by, bp] = &*buf;
                let n = bt.len().min(bx.len()).min(by.len()).min(bp.len());
                let start = out.events.len();
                for i in 0..n {
                    let e = to_event(bt[i], bx[i], by[i], bp[i], &self.label, 0)?;
                    let index = self.emitted + i as u64;
                    check_bounds(&e, self.sensor, index, || {
                        format!("element {index} of {}", self.label.display())
                    })?;
                    out.events.push(e);
                }
                self.emitted += n as u64;
                Ok(out.events.len() > start)
            }
        }
    }
}

// ---------------------------------------------------------------------------------------
// Writing

/// The header dict of the aligned event dtype, for `count` events.
fn header_bytes(count: u64) -> Vec<u8> {
    // The count is written with a fixed width so the header can be patched in place.
    let dict = format!(
        "{{'descr': [('t', '<i8'), ('x', '<u2'), ('y', '<u2'), ('p', '|u1'), ('', '|V3')], 'fortran_order': False, 'shape': ({count:>20},), }}"
    );
    let mut h = b"\x93NUMPY\x01\x00".to_vec();
    let unpadded = 10 + dict.len() + 1;
    let total = unpadded.div_ceil(64) * 64;
    let len = (total - 10) as u16;
    h.extend_from_slice(&len.to_le_bytes());
    h.extend_from_slice(dict.as_bytes());
    h.resize(total - 1, b' ');
    h.push(b'\n');
    h
}

/// `.npy` encoder of the aligned event dtype (see the module docs).
pub struct NpyEncoder<W: Write + Seek> {
    w: W,
    path: PathBuf,
    count: u64,
    buf: Vec<u8>,
}

impl<W: Write + Seek> std::fmt::Debug for NpyEncoder<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NpyEncoder")
            .field("path", &self.path)
            .field("count", &self.count)
            .finish()
    }
}

impl<W: Write + Seek> NpyEncoder<W> {
    /// Writes a provisional header.
    pub fn new(mut w: W, path: PathBuf, _options: &WriteOptions) -> Result<Self> {
        w.write_all(&header_bytes(0))
            .map_err(|e| EventError::io(&path, e))?;
        Ok(Self {
            w,
            path,
            count: 0,
            buf: Vec::with_capacity(1 << 16),
        })
    }

    /// Patches the count, flushes and returns the writer.
    pub fn finish_inner(mut self) -> Result<W> {
        let io = |e| EventError::io(&self.path, e);
        let h = header_bytes(self.count);
        self.w.seek(SeekFrom::Start(0)).map_err(io)?;
        self.w.write_all(&h).map_err(io)?;
        self.w.seek(SeekFrom::End(0)).map_err(io)?;
        self.w.flush().map_err(io)?;
        Ok(self.w)
    }
}

impl<W: Write + Seek> Encoder for NpyEncoder<W> {
    fn write_events(&mut self, events: &[Event]) -> Result<()> {
        for chunk in events.chunks(4096) {
            self.buf.clear();
            for e in chunk {
                self.buf.extend_from_slice(&e.t_us.to_le_bytes());
                self.buf.extend_from_slice(&e.x.to_le_bytes());
                self.buf.extend_from_slice(&e.y.to_le_bytes());
                self.buf.extend_from_slice(&[(e.p != 0) as u8, 0, 0, 0]);
            }
            self.w
                .write_all(&self.buf)
                .map_err(|e| EventError::io(&self.path, e))?;
        }
        self.count += events.len() as u64;
        Ok(())
    }

    fn write_triggers(&mut self, _triggers: &[Trigger]) -> Result<()> {
        Ok(())
    }

    fn supports_triggers(&self) -> bool {
        false
    }

    fn finish(self: Box<Self>) -> Result<()> {
        (*self).finish_inner().map(|_| ())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn npy(descr: &str, count: usize, body: &[u8]) -> Vec<u8> {
        let dict = format!("{{'descr': {descr}, 'fortran_order': False, 'shape': ({count},), }}");
        let mut v = b"\x93NUMPY\x01\x00".to_vec();
        v.extend_from_slice(&(dict.len() as u16 + 1).to_le_bytes());
        v.extend_from_slice(dict.as_bytes());
        v.push(b'\n');
        v.extend_from_slice(body);
        v
    }

    fn decode(bytes: Vec<u8>) -> Result<Vec<Event>> {
        let mut d = super::super::open_bytes(bytes, Format::Npy, &ReadOptions::default())?;
        let mut c = Chunk::default();
        while d.decode(1, &mut c)? {}
        Ok(c.events)
    }

    #[test]
    fn native_layout_fast_path() {
        let descr = "[('t', '<i8'), ('x', '<u2'), ('y', '<u2'), ('p', '|u1'), ('', '|V3')]";
        let rec = |t: i64, x: u16, y: u16, p: u8| {
            let mut r = t.to_le_bytes().to_vec();
            r.extend_from_slice(&x.to_le_bytes());
            r.extend_from_slice(&y.to_le_bytes());
            r.extend_from_slice(&[p, 0xAA, 0xBB, 0xCC]);
            r
        };
        let mut body = rec(-5, 3, 4, 7);
        body.extend(rec(9, 39, 2, 0));
        body.extend(rec(10, 40, 2, 1));
        let bytes = npy(descr, 3, &body);
        let d = super::super::open_bytes(bytes.clone(), Format::Npy, &ReadOptions::default());
        let mut d = d.unwrap();
        let mut c = Chunk::default();
        while d.decode(2, &mut c).unwrap() {}
        assert_eq!(
            c.events,
            vec![
                Event::new(-5, 3, 4, 1),
                Event::new(9, 39, 2, 0),
                Event::new(10, 40, 2, 1)
            ]
        );
        let opts = ReadOptions::with_sensor(Some(SensorSize::new(40, 40)));
        let mut d = super::super::open_bytes(bytes, Format::Npy, &opts).unwrap();
        let mut c = Chunk::default();
        let err = d.decode(10, &mut c).unwrap_err();
        assert!(
            matches!(
                err,
                EventError::OutOfBounds {
                    index: 2,
                    x: 40,
                    ..
                }
            ),
            "{err}"
        );
        assert_eq!(c.events.len(), 2);
    }

    #[test]
    fn packed_big_endian_any_order() {
        // p (i1), y (>u2), x (>i4), t (>u8): 15 bytes.
        let mut body = vec![0xFFu8];
        body.extend_from_slice(&7u16.to_be_bytes());
        body.extend_from_slice(&9i32.to_be_bytes());
        body.extend_from_slice(&123u64.to_be_bytes());
        let bytes = npy(
            "[('p', 'i1'), ('y', '>u2'), ('x', '>i4'), ('t', '>u8')]",
            1,
            &body,
        );
        assert_eq!(decode(bytes).unwrap(), vec![Event::new(123, 9, 7, 0)]);
    }

    #[test]
    fn dict_descr_and_truncation() {
        let mut body = Vec::new();
        body.extend_from_slice(&5i64.to_le_bytes());
        body.extend_from_slice(&[1, 0, 2, 0, 1, 0, 0, 0]);
        let d = "{'names':['t','x','y','p'],'formats':['<i8','<u2','<u2','u1'],'offsets':[0,8,10,12],'itemsize':16}";
        assert_eq!(
            decode(npy(d, 1, &body)).unwrap(),
            vec![Event::new(5, 1, 2, 1)]
        );
        let e = decode(npy(d, 2, &body)).unwrap_err();
        assert!(matches!(e, EventError::Malformed { .. }), "{e}");
    }

    #[test]
    fn header_is_64_aligned() {
        assert_eq!(header_bytes(5).len() % 64, 0);
        assert_eq!(header_bytes(5).len(), header_bytes(u64::MAX).len());
    }
}
