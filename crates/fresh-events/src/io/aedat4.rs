//! iniVation AEDAT 4.0 files (DV recordings): the events stream, and the triggers stream.
//!
//! Layout: `#!AER-DAT4.0\r\n`, then a size-prefixed `IOHeader` flatbuffer (field 0
//! `compression`: NONE 0, LZ4 1, LZ4_HIGH 2, ZSTD 3, ZSTD_HIGH 4; field 1
//! `dataTablePosition`, i64, -1 when absent; field 2 `infoNode`, the XML that names the
//! streams with `typeIdentifier` and `sizeX`/`sizeY`), then packets: `i32` stream id,
//! `i32` byte size, the payload (an LZ4 frame / zstd frame / raw bytes) which holds a
//! size-prefixed flatbuffer. `EVTS` packets are `EventPacket { elements: [Event] }` with
//! the 16-byte struct `Event { t: i64, x: i16, y: i16, on: bool }`; `TRIG` packets are
//! `TriggerPacket { elements: [Trigger] }` with the table `Trigger { timestamp: i64,
//! type: i8 }`: external signal rising / falling edges and pulses become [`Trigger`]s
//! with id 0, external generator edges id 1; the other trigger types are dropped. Other
//! streams are skipped, and so is the data table at `dataTablePosition`.
//!
//! All flatbuffer offsets are bounds-checked; payloads are limited to 1 GiB
//! decompressed, so a corrupt file gives an error, never a panic or a huge allocation.

use std::io::Read;

use super::reader::ByteReader;
use super::{Chunk, Decoder, Format, ReadOptions, check_bounds};
use crate::error::{EventError, Result};
use crate::event::{Event, SensorSize, Trigger};

const FORMAT: &str = "AEDAT4";
const MAGIC: &[u8] = b"#!AER-DAT4.0\r\n";
const MAX_PACKET: u64 = 1 << 30;
const MAX_HEADER: usize = 64 << 20;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Compression {
    None,
    Lz4,
    Zstd,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum StreamKind {
    Events,
    Triggers,
    Other,
}

/// A view of a flatbuffer with bounds-checked reads.
struct Fb<'a> {
    b: &'a [u8],
}

impl<'a> Fb<'a> {
    fn u32(&self, at: usize) -> Option<u32> {
        let s = self.b.get(at..at.checked_add(4)?)?;
        Some(u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
    }
    fn u16(&self, at: usize) -> Option<u16> {
        let s = self.b.get(at..at.checked_add(2)?)?;
        Some(u16::from_le_bytes([s[0], s[1]]))
    }
    fn i64(&self, at: usize) -> Option<i64> {
        let s = self.b.get(at..at.checked_add(8)?)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(s);
        Some(i64::from_le_bytes(a))
    }
    /// The root table of a (non-size-prefixed) buffer.
    fn root(&self) -> Option<usize> {
        Some(self.u32(0)? as usize)
    }
    /// Absolute position of field `index` of the table at `table`, if present.
    fn field(&self, table: usize, index: usize) -> Option<usize> {
        let soff = self.u32(table)? as i32 as i64;
        let vt = (table as i64).checked_sub(soff)?;
        if vt < 0 {
            return None;
        }
        let vt = vt as usize;
        let vt_len = self.u16(vt)? as usize;
        let slot = 4 + 2 * index;
        if slot + 2 > vt_len {
            return None;
        }
        let off = self.u16(vt + slot)? as usize;
        if off == 0 {
            return None;
        }
        let at = table.checked_add(off)?;
        (at < self.b.len()).then_some(at)
    }
    /// Follows an offset field (vector, string or table).
    fn deref(&self, at: usize) -> Option<usize> {
        at.checked_add(self.u32(at)? as usize)
    }
    /// A vector at `at` (after deref): (start of elements, length), with `elem` bytes each
    /// lying inside the buffer.
    fn vector(&self, at: usize, elem: usize) -> Option<(usize, usize)> {
        let n = self.u32(at)? as usize;
        let start = at.checked_add(4)?;
        let end = start.checked_add(n.checked_mul(elem)?)?;
        (end <= self.b.len()).then_some((start, n))
    }
}

/// Stream descriptions from the infoNode XML: (id, kind, sizeX, sizeY).
fn parse_streams(xml: &str) -> Vec<(i32, StreamKind, Option<u16>, Option<u16>)> {
    // Stream nodes are `<node name="N" path=".../outInfo/N/">`.
    let mut starts = Vec::new();
    let mut rest = 0;
    while let Some(i) = xml[rest..].find("<node name=\"") {
        let at = rest + i;
        let name_start = at + "<node name=\"".len();
        let Some(name_len) = xml[name_start..].find('"') else {
            break;
        };
        let name = &xml[name_start..name_start + name_len];
        let tag_end = xml[at..].find('>').map_or(xml.len(), |e| at + e);
        let tag = &xml[at..tag_end];
        if let Ok(id) = name.parse::<i32>()
            && tag.contains(&format!("outInfo/{name}/"))
        {
            starts.push((at, id));
        }
        rest = name_start;
    }
    let attr = |seg: &str, key: &str| -> Option<String> {
        let k = format!("key=\"{key}\"");
        let i = seg.find(&k)?;
        let after = &seg[i..];
        let gt = after.find('>')?;
        let lt = after[gt..].find('<')?;
        Some(after[gt + 1..gt + lt].trim().to_string())
    };
    let mut out = Vec::new();
    for (k, &(at, id)) in starts.iter().enumerate() {
        let end = starts.get(k + 1).map_or(xml.len(), |s| s.0);
        let seg = &xml[at..end];
        let kind = match attr(seg, "typeIdentifier").as_deref() {
            Some("EVTS") => StreamKind::Events,
            Some("TRIG") => StreamKind::Triggers,
            _ => StreamKind::Other,
        };
        let sx = attr(seg, "sizeX").and_then(|v| v.parse().ok());
        let sy = attr(seg, "sizeY").and_then(|v| v.parse().ok());
        out.push((id, kind, sx, sy));
    }
    out
}

/// Streaming AEDAT 4.0 decoder.
pub struct Aedat4Decoder {
    reader: ByteReader,
    sensor: Option<SensorSize>,
    compression: Compression,
    data_table: Option<u64>,
    events_stream: Option<i32>,
    trigger_stream: Option<i32>,
    packet: Vec<u8>,
    plain: Vec<u8>,
    /// Events of the current packet: (position of element 0 in `plain`, count, next).
    cur: Option<(usize, usize, usize)>,
    cur_offset: u64,
    emitted: u64,
    done: bool,
}

impl std::fmt::Debug for Aedat4Decoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Aedat4Decoder")
            .field("reader", &self.reader)
            .field("sensor", &self.sensor)
            .field("compression", &self.compression)
            .finish_non_exhaustive()
    }
}

impl Aedat4Decoder {
    /// Reads and checks the header.
    pub fn new(mut reader: ByteReader, options: &ReadOptions) -> Result<Self> {
        reader.ensure_not_empty()?;
        let mut head = Vec::new();
        let complete = reader.read_exact_into(&mut head, MAGIC.len())?;
        if !head.starts_with(b"#!AER-DAT") && !MAGIC.starts_with(&head) {
            return Err(EventError::UnknownFormat {
                path: reader.path().into(),
                reason: "no `#!AER-DAT4.0` magic".into(),
            });
        }
        if !complete || head != MAGIC {
            if complete && head.starts_with(b"#!AER-DAT") {
                return Err(EventError::UnknownFormat {
                    path: reader.path().into(),
                    reason: format!(
                        "`{}`: only AEDAT 4.0 is supported",
                        String::from_utf8_lossy(&head).trim()
                    ),
                });
            }
            return Err(EventError::malformed(
                FORMAT,
                0,
                "truncated file magic",
                reader.path(),
            ));
        }
        let mut len = Vec::new();
        if !reader.read_exact_into(&mut len, 4)? {
            return Err(EventError::malformed(
                FORMAT,
                14,
                "truncated header size",
                reader.path(),
            ));
        }
        let size = u32::from_le_bytes([len[0], len[1], len[2], len[3]]) as usize;
        if size > MAX_HEADER {
            return Err(EventError::malformed(
                FORMAT,
                14,
                format!("header size {size} is implausible"),
                reader.path(),
            ));
        }
        let mut hdr = Vec::new();
        if !reader.read_exact_into(&mut hdr, size)? {
            return Err(EventError::malformed(
                FORMAT,
                18,
                "truncated IOHeader",
                reader.path(),
            ));
        }
        let bad = |r: &ByteReader, why: &str| {
            EventError::malformed(FORMAT, 18, format!("IOHeader: {why}"), r.path())
        };
        let fb = Fb { b: &hdr };
        let root = fb.root().ok_or_else(|| bad(&reader, "no root table"))?;
        let compression = match fb.field(root, 0) {
            None => Compression::None,
            Some(at) => match fb
                .u32(at)
                .ok_or_else(|| bad(&reader, "bad compression field"))?
            {
                0 => Compression::None,
                1 | 2 => Compression::Lz4,
                3 | 4 => Compression::Zstd,
                v => return Err(bad(&reader, &format!("unknown compression type {v}"))),
            },
        };
        let data_table = match fb.field(root, 1) {
            None => None,
            Some(at) => {
                let v = fb
                    .i64(at)
                    .ok_or_else(|| bad(&reader, "bad dataTablePosition"))?;
                (v >= 0).then_some(v as u64)
            }
        };
        let xml = match fb.field(root, 2) {
            None => String::new(),
            Some(at) => {
                let s = fb
                    .deref(at)
                    .ok_or_else(|| bad(&reader, "bad infoNode offset"))?;
                let (start, n) = fb
                    .vector(s, 1)
                    .ok_or_else(|| bad(&reader, "infoNode outside the header"))?;
                String::from_utf8_lossy(&hdr[start..start + n]).into_owned()
            }
        };
        let streams = parse_streams(&xml);
        let events = streams.iter().find(|s| s.1 == StreamKind::Events);
        let triggers = streams.iter().find(|s| s.1 == StreamKind::Triggers);
        let header_sensor = events.and_then(|s| match (s.2, s.3) {
            (Some(w), Some(h)) if w > 0 && h > 0 => Some(SensorSize::new(w, h)),
            _ => None,
        });
        Ok(Self {
            reader,
            sensor: options.sensor.or(header_sensor),
            compression,
            data_table,
            // Without an infoNode, stream 0 is taken to be the events (as aestream does).
            events_stream: events
                .map(|s| s.0)
                .or(if streams.is_empty() { Some(0) } else { None }),
            trigger_stream: triggers.map(|s| s.0),
            packet: Vec::new(),
            plain: Vec::new(),
            cur: None,
            cur_offset: 0,
            emitted: 0,
            done: false,
        })
    }

    /// Decompresses `self.packet` into `self.plain` and returns the flatbuffer (after the
    /// size prefix) as a range of `self.plain`.
    fn unpack(&mut self, at: u64) -> Result<(usize, usize)> {
        let path = self.reader.path().to_path_buf();
        let bad = |why: String| EventError::malformed(FORMAT, at, why, &path);
        self.plain.clear();
        match self.compression {
            Compression::None => std::mem::swap(&mut self.plain, &mut self.packet),
            Compression::Lz4 => {
                let mut d =
                    lz4_flex::frame::FrameDecoder::new(&self.packet[..]).take(MAX_PACKET + 1);
                d.read_to_end(&mut self.plain)
                    .map_err(|e| bad(format!("LZ4 packet does not decompress: {e}")))?;
            }
            Compression::Zstd => {
                let d = zstd::stream::read::Decoder::new(&self.packet[..])
                    .map_err(|e| bad(format!("zstd packet does not decompress: {e}")))?;
                d.take(MAX_PACKET + 1)
                    .read_to_end(&mut self.plain)
                    .map_err(|e| bad(format!("zstd packet does not decompress: {e}")))?;
            }
        }
        if self.plain.len() as u64 > MAX_PACKET {
            return Err(bad("packet decompresses to more than 1 GiB".into()));
        }
        let p = &self.plain;
        if p.len() < 4 {
            return Err(bad("packet shorter than its size prefix".into()));
        }
        let size = u32::from_le_bytes([p[0], p[1], p[2], p[3]]) as usize;
        if size > p.len() - 4 {
            return Err(bad(format!(
                "packet size prefix {size} exceeds its {} bytes",
                p.len() - 4
            )));
        }
        Ok((4, 4 + size))
    }

    /// Reads the next events packet (collecting triggers met on the way); `false` at the end.
    fn next_events_packet(&mut self, out: &mut Chunk) -> Result<bool> {
        loop {
            let at = self.reader.offset();
            if self.data_table.is_some_and(|d| at >= d) || self.reader.at_end()? {
                return Ok(false);
            }
            let mut h = Vec::new();
            if !self.reader.read_exact_into(&mut h, 8)? {
                return Err(EventError::malformed(
                    FORMAT,
                    at,
                    "truncated packet header",
                    self.reader.path(),
                ));
            }
            let id = i32::from_le_bytes([h[0], h[1], h[2], h[3]]);
            let size = i32::from_le_bytes([h[4], h[5], h[6], h[7]]);
            if size < 0 || size as u64 > MAX_PACKET {
                return Err(EventError::malformed(
                    FORMAT,
                    at + 4,
                    format!("packet size {size} is invalid"),
                    self.reader.path(),
                ));
            }
            if Some(id) != self.events_stream && Some(id) != self.trigger_stream {
                if !self.reader.skip(size as u64)? {
                    return Err(EventError::malformed(
                        FORMAT,
                        at,
                        "truncated packet",
                        self.reader.path(),
                    ));
                }
                continue;
            }
            let mut packet = std::mem::take(&mut self.packet);
            let complete = self.reader.read_exact_into(&mut packet, size as usize)?;
            self.packet = packet;
            if !complete {
                return Err(EventError::malformed(
                    FORMAT,
                    at,
                    "truncated packet",
                    self.reader.path(),
                ));
            }
            let (s, e) = self.unpack(at + 8)?;
            let path = self.reader.path().to_path_buf();
            let bad = |why: &str| {
                EventError::malformed(
                    FORMAT,
                    at + 8,
                    format!("packet of stream {id}: {why}"),
                    &path,
                )
            };
            let fb = Fb {
                b: &self.plain[s..e],
            };
            let root = fb.root().ok_or_else(|| bad("no root table"))?;
            let Some(field) = fb.field(root, 0) else {
                continue; // no elements
            };
            let vec = fb.deref(field).ok_or_else(|| bad("bad elements offset"))?;
            if Some(id) == self.events_stream {
                let (start, n) = fb
                    .vector(vec, 16)
                    .ok_or_else(|| bad("elements outside the packet"))?;
                self.cur = Some((s + start, n, 0));
                self.cur_offset = at;
                return Ok(true);
            }
            // Triggers: a vector of tables.
            let (start, n) = fb
                .vector(vec, 4)
                .ok_or_else(|| bad("elements outside the packet"))?;
            for k in 0..n {
                let t = fb
                    .deref(start + 4 * k)
                    .ok_or_else(|| bad("bad trigger offset"))?;
                let ts = match fb.field(t, 0) {
                    Some(a) => fb.i64(a).ok_or_else(|| bad("bad trigger timestamp"))?,
                    None => 0,
                };
                let ty = fb
                    .field(t, 1)
                    .and_then(|a| fb.b.get(a).copied())
                    .unwrap_or(0);
                let trig = match ty {
                    1 => Some(Trigger::new(ts, 0, 1)),
                    2 => Some(Trigger::new(ts, 0, 0)),
                    3 => Some(Trigger::new(ts, 0, 1)),
                    4 => Some(Trigger::new(ts, 1, 1)),
                    5 => Some(Trigger::new(ts, 1, 0)),
                    _ => None,
                };
                out.triggers.extend(trig);
            }
        }
    }
}

impl Decoder for Aedat4Decoder {
    fn format(&self) -> Format {
        Format::Aedat4
    }

    fn sensor(&self) -> Option<SensorSize> {
        self.sensor
    }

    fn decode(&mut self, max_events: usize, out: &mut Chunk) -> Result<bool> {
        if self.done {
            return Ok(false);
        }
        let start = out.events.len();
        let trig_start = out.triggers.len();
        let limit = start.saturating_add(max_events);
        while out.events.len() < limit {
            let Some((pos, n, next)) = self.cur else {
                if !self.next_events_packet(out)? {
                    self.done = true;
                    return Ok(out.events.len() > start || out.triggers.len() > trig_start);
                }
                continue;
            };
            let take = (n - next).min(limit - out.events.len());
            out.events.reserve(take);
            let (w_lim, h_lim) = self
                .sensor
                .map_or((u16::MAX, u16::MAX), |s| (s.width, s.height));
            let body = &self.plain[pos + 16 * next..pos + 16 * (next + take)];
            for (k, r) in body.chunks_exact(16).enumerate() {
                let mut tb = [0u8; 8];
                tb.copy_from_slice(&r[..8]);
                let t = i64::from_le_bytes(tb);
                let x = i16::from_le_bytes([r[8], r[9]]);
                let y = i16::from_le_bytes([r[10], r[11]]);
                let index = self.emitted + k as u64;
                if x < 0 || y < 0 {
                    return Err(EventError::malformed(
                        FORMAT,
                        self.cur_offset,
                        format!(
                            "event {index} has negative coordinates ({x}, {y}) in the packet at this byte"
                        ),
                        self.reader.path(),
                    ));
                }
                let e = Event::new(t, x as u16, y as u16, r[12]);
                if e.x >= w_lim || e.y >= h_lim {
                    let at = self.cur_offset;
                    let path = self.reader.path();
                    check_bounds(&e, self.sensor, index, || {
                        format!("packet at byte {at} of {}", path.display())
                    })?;
                }
                out.events.push(e);
            }
            self.emitted += take as u64;
            self.cur = if next + take == n {
                None
            } else {
                Some((pos, n, next + take))
            };
        }
        Ok(true)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn streams_from_xml() {
        let xml = r#"<dv version="2.0"><node name="outInfo" path="/m/outInfo/">
            <node name="0" path="/m/outInfo/0/"><attr key="typeIdentifier" type="string">EVTS</attr>
            <node name="info" path="/m/outInfo/0/info/"><attr key="sizeX" type="int">320</attr>
            <attr key="sizeY" type="int">240</attr></node></node>
            <node name="3" path="/m/outInfo/3/"><attr key="typeIdentifier" type="string">TRIG</attr></node>
            </node></dv>"#;
        let s = parse_streams(xml);
        assert_eq!(
            s,
            vec![
                (0, StreamKind::Events, Some(320), Some(240)),
                (3, StreamKind::Triggers, None, None)
            ]
        );
    }

    #[test]
    fn flatbuffer_reads_are_bounds_checked() {
        let fb = Fb {
            b: &[0xFF, 0xFF, 0xFF, 0x7F, 0, 0],
        };
        assert_eq!(fb.field(0, 0), None);
        assert_eq!(fb.vector(2, 16), None);
        assert_eq!(fb.u32(usize::MAX - 1), None);
    }
}
