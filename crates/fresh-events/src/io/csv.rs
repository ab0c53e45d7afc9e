//! Text event files: one event per line.
//!
//! Reading: fields separated by commas, semicolons, spaces or tabs; the default column
//! order is `t,x,y,p`. A first line with non-numeric fields is a header naming the
//! columns (`t`/`ts`/`timestamp`/`time`, `x`, `y`, `p`/`pol`/`polarity`, any order).
//! Lines starting with `#` or `%` are comments (`%geometry:W,H`, as OpenEB's CSV tools
//! write it, gives the sensor); blank lines are skipped. Timestamps are integer µs; a
//! timestamp with a decimal point or exponent is in seconds (the `events.txt` convention)
//! and is rounded to the nearest µs. Polarity is 0/1 or -1/1. Timestamps that decrease,
//! bad numbers and wrong field counts are [`EventError::BadLine`] with the 1-based line.
//!
//! Writing: a header line `t,x,y,p` (left out with [`WriteOptions::csv_header`] false,
//! the layout of the FRESH dataset's `events/events.txt`), then one `t,x,y,p` line per
//! event with integer µs and polarity 0/1, which reads back exactly. Triggers are not
//! stored.

use std::io::Write;
use std::path::PathBuf;

use super::reader::ByteReader;
use super::{Chunk, Decoder, Encoder, Format, ReadOptions, WriteOptions, check_bounds};
use crate::error::{EventError, Result};
use crate::event::{Event, SensorSize, Trigger};

const MAX_LINE: usize = 4096;

/// Streaming text decoder.
pub struct CsvDecoder {
    reader: ByteReader,
    sensor: Option<SensorSize>,
    /// Column index of t, x, y, p.
    columns: [usize; 4],
    n_fields: Option<usize>,
    line: u64,
    seen_data: bool,
    last_t: Option<i64>,
    emitted: u64,
    done: bool,
}

impl std::fmt::Debug for CsvDecoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CsvDecoder")
            .field("reader", &self.reader)
            .field("sensor", &self.sensor)
            .field("line", &self.line)
            .finish_non_exhaustive()
    }
}

fn split_fields(line: &str) -> impl Iterator<Item = &str> {
    line.split([',', ';', ' ', '\t']).filter(|f| !f.is_empty())
}

fn column_of(name: &str) -> Option<usize> {
    Some(
        match name.trim().trim_matches('"').to_ascii_lowercase().as_str() {
            "t" | "ts" | "timestamp" | "time" | "t_us" | "timestamp_us" => 0,
            "x" => 1,
            "y" => 2,
            "p" | "pol" | "polarity" | "on" => 3,
            _ => return None,
        },
    )
}

impl CsvDecoder {
    /// Prepares to decode; the first lines are read lazily.
    pub fn new(mut reader: ByteReader, options: &ReadOptions) -> Result<Self> {
        reader.ensure_not_empty()?;
        let mut d = Self {
            reader,
            sensor: options.sensor,
            columns: [0, 1, 2, 3],
            n_fields: None,
            line: 0,
            seen_data: false,
            last_t: None,
            emitted: 0,
            done: false,
        };
        // Read leading comments (for `%geometry`) so that `sensor()` is known up front.
        d.read_preamble(options.sensor.is_some())?;
        Ok(d)
    }

    fn bad(&self, reason: impl Into<String>) -> EventError {
        EventError::BadLine {
            line: self.line,
            reason: reason.into(),
            path: self.reader.path().into(),
        }
    }

    fn read_preamble(&mut self, sensor_given: bool) -> Result<()> {
        while matches!(self.reader.peek_byte()?, Some(b'%' | b'#')) {
            let Some(raw) = self.next_line()? else { break };
            let text = raw.trim();
            let body = text.trim_start_matches(['%', '#']).trim();
            if let Some(g) = body
                .strip_prefix("geometry:")
                .or_else(|| body.strip_prefix("geometry "))
            {
                let mut it = g.split([',', 'x', ' ']).filter(|s| !s.is_empty());
                if let (Some(w), Some(h)) = (it.next(), it.next())
                    && let (Ok(w), Ok(h)) = (w.trim().parse::<u16>(), h.trim().parse::<u16>())
                    && !sensor_given
                    && w > 0
                    && h > 0
                {
                    self.sensor = Some(SensorSize::new(w, h));
                }
            }
        }
        Ok(())
    }

    fn next_line(&mut self) -> Result<Option<String>> {
        let start = self.reader.offset();
        let Some(bytes) = self
            .reader
            .read_line(MAX_LINE, "CSV")
            .map_err(|e| match e {
                EventError::Malformed { .. } => EventError::BadLine {
                    line: self.line + 1,
                    reason: format!("line longer than {MAX_LINE} bytes (starts at byte {start})"),
                    path: self.reader.path().into(),
                },
                other => other,
            })?
        else {
            return Ok(None);
        };
        self.line += 1;
        match String::from_utf8(bytes) {
            Ok(s) => Ok(Some(s)),
            Err(_) => Err(self.bad("not UTF-8 text")),
        }
    }

    fn parse_int(&self, field: &str, name: &str) -> Result<i64> {
        field
            .parse::<i64>()
            .map_err(|_| self.bad(format!("field `{name}` is `{field}`, not an integer")))
    }

    fn parse_line(&mut self, text: &str) -> Result<Option<Event>> {
        let mut fields: [&str; 8] = [""; 8];
        let mut n = 0;
        for f in split_fields(text) {
            if n < fields.len() {
                fields[n] = f;
            }
            n += 1;
        }
        if n == 0 {
            return Ok(None);
        }
        if !self.seen_data {
            self.seen_data = true;
            // A header names the columns.
            if fields[..n.min(8)].iter().any(|f| f.parse::<f64>().is_err()) {
                if n != 4 {
                    return Err(
                        self.bad(format!("header has {n} columns, expected 4 (t, x, y, p)"))
                    );
                }
                let mut cols = [usize::MAX; 4];
                for (i, f) in fields[..4].iter().enumerate() {
                    let c = column_of(f)
                        .ok_or_else(|| self.bad(format!("unknown column `{f}` in the header")))?;
                    if cols[c] != usize::MAX {
                        return Err(self.bad(format!("column `{f}` appears twice in the header")));
                    }
                    cols[c] = i;
                }
                self.columns = cols;
                self.n_fields = Some(4);
                return Ok(None);
            }
        }
        if n != 4 {
            return Err(self.bad(format!("{n} fields, expected 4 (t, x, y, p)")));
        }
        let [ct, cx, cy, cp] = self.columns;
        let tf = fields[ct];
        let t = if tf.contains(['.', 'e', 'E']) {
            let s: f64 = tf
                .parse()
                .map_err(|_| self.bad(format!("field `t` is `{tf}`, not a number")))?;
            let us = (s * 1e6).round();
            if !us.is_finite() || us.abs() > 9.0e18 {
                return Err(self.bad(format!("timestamp `{tf}` s is out of range")));
            }
            us as i64
        } else {
            self.parse_int(tf, "t")?
        };
        let x = self.parse_int(fields[cx], "x")?;
        let y = self.parse_int(fields[cy], "y")?;
        let p = self.parse_int(fields[cp], "p")?;
        let x: u16 = x
            .try_into()
            .map_err(|_| self.bad(format!("x = {x} is not a pixel column (0..=65535)")))?;
        let y: u16 = y
            .try_into()
            .map_err(|_| self.bad(format!("y = {y} is not a pixel row (0..=65535)")))?;
        let p = match p {
            1 => 1,
            0 | -1 => 0,
            other => return Err(self.bad(format!("polarity {other}, expected 0/1 or -1/1"))),
        };
        if let Some(l) = self.last_t
            && t < l
        {
            return Err(self.bad(format!(
                "timestamp {t} us is earlier than the previous line's {l} us"
            )));
        }
        self.last_t = Some(t);
        Ok(Some(Event::new(t, x, y, p)))
    }
}

impl Decoder for CsvDecoder {
    fn format(&self) -> Format {
        Format::Csv
    }

    fn sensor(&self) -> Option<SensorSize> {
        self.sensor
    }

    fn decode(&mut self, max_events: usize, out: &mut Chunk) -> Result<bool> {
        if self.done {
            return Ok(false);
        }
        let start = out.events.len();
        out.events.reserve(max_events.min(1 << 16));
        while out.events.len() - start < max_events {
            let Some(line) = self.next_line()? else {
                self.done = true;
                return Ok(out.events.len() > start);
            };
            let text = line.trim();
            if text.is_empty() || text.starts_with('#') || text.starts_with('%') {
                continue;
            }
            if let Some(e) = self.parse_line(text)? {
                let line = self.line;
                let path = self.reader.path();
                check_bounds(&e, self.sensor, self.emitted, || {
                    format!("line {line} of {}", path.display())
                })?;
                self.emitted += 1;
                out.events.push(e);
            }
        }
        Ok(true)
    }
}

/// Text encoder: a `t,x,y,p` header line, then `t,x,y,p` lines (µs, 0/1 polarity).
pub struct CsvEncoder<W: Write> {
    w: W,
    path: PathBuf,
    line: Vec<u8>,
}

impl<W: Write> std::fmt::Debug for CsvEncoder<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CsvEncoder")
            .field("path", &self.path)
            .finish_non_exhaustive()
    }
}

impl<W: Write> CsvEncoder<W> {
    /// Writes the header line (unless `options.csv_header` is false).
    pub fn new(mut w: W, path: PathBuf, options: &WriteOptions) -> Result<Self> {
        if options.csv_header {
            w.write_all(b"t,x,y,p\n")
                .map_err(|e| EventError::io(&path, e))?;
        }
        Ok(Self {
            w,
            path,
            line: Vec::with_capacity(1 << 16),
        })
    }

    /// Flushes and returns the writer.
    pub fn finish_inner(mut self) -> Result<W> {
        self.w.flush().map_err(|e| EventError::io(&self.path, e))?;
        Ok(self.w)
    }
}

impl<W: Write> Encoder for CsvEncoder<W> {
    fn write_events(&mut self, events: &[Event]) -> Result<()> {
        let mut num = itoa::Buffer::new();
        for chunk in events.chunks(4096) {
            self.line.clear();
            for e in chunk {
                // itoa: 4x the speed of `writeln!`'s formatting machinery
                self.line.extend_from_slice(num.format(e.t_us).as_bytes());
                self.line.push(b',');
                self.line.extend_from_slice(num.format(e.x).as_bytes());
                self.line.push(b',');
                self.line.extend_from_slice(num.format(e.y).as_bytes());
                self.line
                    .extend_from_slice(if e.p != 0 { b",1\n" } else { b",0\n" });
            }
            self.w
                .write_all(&self.line)
                .map_err(|e| EventError::io(&self.path, e))?;
        }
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

    fn decode(text: &str) -> Result<Vec<Event>> {
        let mut d = super::super::open_bytes(
            text.as_bytes().to_vec(),
            Format::Csv,
            &ReadOptions::default(),
        )?;
        let mut c = Chunk::default();
        while d.decode(2, &mut c)? {}
        Ok(c.events)
    }

    #[test]
    fn headers_separators_and_polarities() {
        let a = decode("t,x,y,p\n1,2,3,1\n2,3,4,0\n").unwrap();
        let b = decode("1 2 3 1\n\n2\t3\t4\t-1\n").unwrap();
        let c = decode("x,y,p,t\n2,3,1,1\n3,4,0,2\n").unwrap();
        assert_eq!(a, b);
        assert_eq!(a, c);
        assert_eq!(decode("0.000001 2 3 1\n").unwrap()[0].t_us, 1);
    }

    #[test]
    fn headerless_writing_is_the_fresh_layout_and_reads_back() {
        let events = decode("1,2,3,1\n2,3,4,0\n").unwrap();
        let opts = WriteOptions::with_sensor(None).with_csv_header(false);
        let text = super::super::encode_to_vec(Format::Csv, &events, &[], &opts).unwrap();
        assert_eq!(text, b"1,2,3,1\n2,3,4,0\n");
        assert_eq!(decode(std::str::from_utf8(&text).unwrap()).unwrap(), events);
        let with = WriteOptions::with_sensor(None);
        let text = super::super::encode_to_vec(Format::Csv, &events, &[], &with).unwrap();
        assert_eq!(text, b"t,x,y,p\n1,2,3,1\n2,3,4,0\n");
    }

    #[test]
    fn backwards_time_names_the_line() {
        let e = decode("t,x,y,p\n5,0,0,1\n4,0,0,1\n").unwrap_err();
        assert!(matches!(e, EventError::BadLine { line: 3, .. }), "{e}");
    }

    #[test]
    fn bad_fields_name_the_line() {
        assert!(matches!(
            decode("1,2,3,1\n1,2,3\n").unwrap_err(),
            EventError::BadLine { line: 2, .. }
        ));
        assert!(matches!(
            decode("1,2,3,1\n1,2,z,1\n").unwrap_err(),
            EventError::BadLine { line: 2, .. }
        ));
        assert!(matches!(
            decode("1,2,3,1\n1,2,3,7\n").unwrap_err(),
            EventError::BadLine { line: 2, .. }
        ));
        assert!(matches!(
            decode("1,-2,3,1\n").unwrap_err(),
            EventError::BadLine { line: 1, .. }
        ));
        assert!(matches!(decode("").unwrap_err(), EventError::Empty { .. }));
    }

    #[test]
    fn geometry_comment_gives_the_sensor() {
        let e = decode("%geometry:4,4\n1,2,3,1\n1,5,3,1\n").unwrap_err();
        assert!(matches!(e, EventError::OutOfBounds { x: 5, .. }), "{e}");
    }
}
