//! Prophesee DAT files with `Event2d` CD events (the OpenEB / expelliarmus reading).
//!
//! Layout: `%` header lines (`% Data file containing ... Event2d ...`, `% Version 2`,
//! optional `% Height H` / `% Width W`), then one byte of event type and one byte of
//! event size (8), then 8-byte little-endian records: `u32` timestamp in µs, then `u32`
//! with x in bits 13..0, y in bits 27..14 and polarity in bits 31..28 (non-zero = ON).

use super::reader::{ByteReader, read_percent_header};
use super::{Chunk, Decoder, Format, ReadOptions, check_bounds};
use crate::error::{EventError, Result};
use crate::event::{Event, SensorSize};

const FORMAT: &str = "DAT";
const RECORD: usize = 8;

/// Streaming DAT decoder.
pub struct DatDecoder {
    reader: ByteReader,
    sensor: Option<SensorSize>,
    emitted: u64,
    done: bool,
}

impl std::fmt::Debug for DatDecoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DatDecoder")
            .field("reader", &self.reader)
            .field("sensor", &self.sensor)
            .finish_non_exhaustive()
    }
}

impl DatDecoder {
    /// Reads the header and the event type/size bytes.
    pub fn new(mut reader: ByteReader, options: &ReadOptions) -> Result<Self> {
        reader.ensure_not_empty()?;
        let lines = read_percent_header(&mut reader, FORMAT)?;
        if lines.is_empty() {
            return Err(EventError::UnknownFormat {
                path: reader.path().into(),
                reason: "no `%` header: not a Prophesee DAT file".into(),
            });
        }
        let mut width = None;
        let mut height = None;
        let mut version = None;
        for line in &lines {
            let body = line.trim_start_matches('%').trim();
            let lower = body.to_ascii_lowercase();
            if let Some(v) = lower.strip_prefix("height") {
                height = v.trim().parse::<u16>().ok();
            } else if let Some(v) = lower.strip_prefix("width") {
                width = v.trim().parse::<u16>().ok();
            } else if let Some(v) = lower.strip_prefix("version") {
                version = v.trim().parse::<u32>().ok();
            } else if lower.starts_with("data file containing") && !lower.contains("event2d") {
                return Err(EventError::UnknownFormat {
                    path: reader.path().into(),
                    reason: format!("`{line}`: fresh reads DAT files of Event2d (CD) events only"),
                });
            }
        }
        if version.is_none_or(|v| v >= 2) {
            // Version 2 files carry the event type and size bytes.
            let at = reader.offset();
            if reader.fill_at_least(2)? < 2 {
                if reader.buffer().is_empty() {
                    // A header with no events at all.
                    return Ok(Self {
                        sensor: options.sensor.or_else(|| sensor_of(width, height)),
                        reader,
                        emitted: 0,
                        done: true,
                    });
                }
                return Err(EventError::malformed(
                    FORMAT,
                    at,
                    "truncated after the header",
                    reader.path(),
                ));
            }
            let size = reader.buffer()[1];
            if size as usize != RECORD {
                return Err(EventError::malformed(
                    FORMAT,
                    at + 1,
                    format!("event size byte is {size}, expected 8 for Event2d"),
                    reader.path(),
                ));
            }
            reader.consume(2);
        }
        Ok(Self {
            sensor: options.sensor.or_else(|| sensor_of(width, height)),
            reader,
            emitted: 0,
            done: false,
        })
    }
}

fn sensor_of(w: Option<u16>, h: Option<u16>) -> Option<SensorSize> {
    match (w, h) {
        (Some(w), Some(h)) if w > 0 && h > 0 => Some(SensorSize::new(w, h)),
        _ => None,
    }
}

impl Decoder for DatDecoder {
    fn format(&self) -> Format {
        Format::Dat
    }

    fn sensor(&self) -> Option<SensorSize> {
        self.sensor
    }

    fn decode(&mut self, max_events: usize, out: &mut Chunk) -> Result<bool> {
        if self.done {
            return Ok(false);
        }
        let start = out.events.len();
        let limit = start.saturating_add(max_events);
        out.events.reserve(max_events.min(1 << 20));
        let (w_lim, h_lim) = self
            .sensor
            .map_or((u16::MAX, u16::MAX), |s| (s.width, s.height));
        loop {
            if out.events.len() >= limit {
                return Ok(true);
            }
            let avail = self.reader.fill_at_least(RECORD)?;
            if avail == 0 {
                self.done = true;
                return Ok(out.events.len() > start);
            }
            if avail < RECORD {
                return Err(EventError::malformed(
                    FORMAT,
                    self.reader.offset(),
                    format!("the file ends {avail} bytes into an 8-byte event (truncated file)"),
                    self.reader.path(),
                ));
            }
            let offset = self.reader.offset();
            let buf = self.reader.buffer();
            let room = limit - out.events.len();
            let n = (buf.len() / RECORD).min(room);
            for (k, r) in buf[..n * RECORD].chunks_exact(RECORD).enumerate() {
                let t = u32::from_le_bytes([r[0], r[1], r[2], r[3]]);
                let d = u32::from_le_bytes([r[4], r[5], r[6], r[7]]);
                let x = (d & 0x3FFF) as u16;
                let y = ((d >> 14) & 0x3FFF) as u16;
                let e = Event::new(t as i64, x, y, (d >> 28) as u8);
                if x >= w_lim || y >= h_lim {
                    let at = offset + (k * RECORD) as u64;
                    let path = self.reader.path();
                    check_bounds(&e, self.sensor, self.emitted + k as u64, || {
                        format!("byte {at} of {}", path.display())
                    })?;
                }
                out.events.push(e);
            }
            self.emitted += n as u64;
            self.reader.consume(n * RECORD);
        }
    }
}
