//! A buffered byte reader that knows where it is in its file.
//!
//! Every decoder reads through a [`ByteReader`]: it reads the underlying stream in large
//! blocks (1 MiB), hands out slices of its buffer so that decoders loop over words
//! without per-byte calls, and tracks the absolute byte offset so that errors can name
//! the byte where a problem starts.

use std::io::{ErrorKind, Read};
use std::path::{Path, PathBuf};

use crate::error::{EventError, Result};

/// Size of the read buffer.
const BUFFER_BYTES: usize = 1 << 20;

/// A buffered reader over any byte stream, with the absolute offset and the path.
pub struct ByteReader {
    inner: Box<dyn Read + Send>,
    path: PathBuf,
    buf: Vec<u8>,
    pos: usize,
    end: usize,
    /// Absolute offset of `buf[pos]`.
    offset: u64,
    eof: bool,
}

impl std::fmt::Debug for ByteReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ByteReader")
            .field("path", &self.path)
            .field("offset", &self.offset)
            .field("buffered", &(self.end - self.pos))
            .field("eof", &self.eof)
            .finish()
    }
}

impl ByteReader {
    /// Wraps a stream; `path` names it in error messages.
    pub fn new(inner: Box<dyn Read + Send>, path: PathBuf) -> Self {
        Self::with_capacity(inner, path, BUFFER_BYTES)
    }

    /// Wraps a stream with a read buffer of `capacity` bytes (at least 16).
    pub fn with_capacity(inner: Box<dyn Read + Send>, path: PathBuf, capacity: usize) -> Self {
        Self {
            inner,
            path,
            buf: vec![0; capacity.max(16)],
            pos: 0,
            end: 0,
            offset: 0,
            eof: false,
        }
    }

    /// A reader over bytes already in memory: the bytes become the buffer itself, so
    /// decoders loop over them in place without copying them block by block.
    pub fn from_vec(bytes: Vec<u8>, path: PathBuf) -> Self {
        let end = bytes.len();
        Self {
            inner: Box::new(std::io::empty()),
            path,
            buf: bytes,
            pos: 0,
            end,
            offset: 0,
            eof: true,
        }
    }

    /// The file this reader reads.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Absolute offset of the next unread byte.
    pub fn offset(&self) -> u64 {
        self.offset
    }

    /// The buffered, not yet consumed bytes.
    #[inline]
    pub fn buffer(&self) -> &[u8] {
        &self.buf[self.pos..self.end]
    }

    /// Marks `n` buffered bytes as read (`n` is clamped to what is buffered).
    #[inline]
    pub fn consume(&mut self, n: usize) {
        let n = n.min(self.end - self.pos);
        self.pos += n;
        self.offset += n as u64;
    }

    fn read_more(&mut self) -> Result<usize> {
        loop {
            match self.inner.read(&mut self.buf[self.end..]) {
                Ok(0) => {
                    self.eof = true;
                    return Ok(0);
                }
                Ok(n) => {
                    self.end += n;
                    return Ok(n);
                }
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(e) => return Err(EventError::io(&self.path, e)),
            }
        }
    }

    /// Makes at least `n` bytes available unless the stream ends first (`n` is clamped
    /// to the buffer capacity); returns how many bytes are buffered.
    pub fn fill_at_least(&mut self, n: usize) -> Result<usize> {
        let n = n.min(self.buf.len());
        if self.end - self.pos >= n {
            return Ok(self.end - self.pos);
        }
        if self.pos > 0 {
            self.buf.copy_within(self.pos..self.end, 0);
            self.end -= self.pos;
            self.pos = 0;
        }
        while self.end < n && !self.eof {
            self.read_more()?;
        }
        Ok(self.end - self.pos)
    }

    /// Refills the buffer if it is empty; returns the buffered bytes (empty at the end).
    pub fn fill(&mut self) -> Result<&[u8]> {
        if self.pos == self.end && !self.eof {
            self.pos = 0;
            self.end = 0;
            while self.end == 0 && !self.eof {
                self.read_more()?;
            }
        }
        Ok(self.buffer())
    }

    /// The next byte without consuming it, `None` at the end.
    pub fn peek_byte(&mut self) -> Result<Option<u8>> {
        Ok(self.fill()?.first().copied())
    }

    /// Whether the stream has no more bytes.
    pub fn at_end(&mut self) -> Result<bool> {
        Ok(self.fill()?.is_empty())
    }

    /// Fails with [`crate::error::EventError::Empty`] when the input has no bytes at all (every
    /// decoder's first check).
    pub fn ensure_not_empty(&mut self) -> Result<()> {
        if self.at_end()? {
            return Err(crate::error::EventError::Empty {
                path: self.path().into(),
            });
        }
        Ok(())
    }

    /// Reads one line (without its `\n`, and without a trailing `\r`). Returns `None` at
    /// the end of the stream; a line longer than `max_len` bytes is an error.
    pub fn read_line(&mut self, max_len: usize, format: &'static str) -> Result<Option<Vec<u8>>> {
        let start = self.offset;
        let mut line = Vec::new();
        loop {
            let buf = self.fill()?;
            if buf.is_empty() {
                if line.is_empty() {
                    return Ok(None);
                }
                break;
            }
            if let Some(i) = buf.iter().position(|&b| b == b'\n') {
                line.extend_from_slice(&buf[..i]);
                self.consume(i + 1);
                break;
            }
            let n = buf.len();
            line.extend_from_slice(buf);
            self.consume(n);
            if line.len() > max_len {
                return Err(EventError::malformed(
                    format,
                    start,
                    format!("header line longer than {max_len} bytes"),
                    &self.path,
                ));
            }
        }
        if line.len() > max_len {
            return Err(EventError::malformed(
                format,
                start,
                format!("header line longer than {max_len} bytes"),
                &self.path,
            ));
        }
        if line.last() == Some(&b'\r') {
            line.pop();
        }
        Ok(Some(line))
    }

    /// Reads exactly `n` bytes into `out` (replacing its contents). Memory grows only as
    /// bytes actually arrive, so a corrupt length cannot trigger a huge allocation.
    /// Returns `false` (with `out` holding what was there) if the stream ends first.
    pub fn read_exact_into(&mut self, out: &mut Vec<u8>, n: usize) -> Result<bool> {
        out.clear();
        out.reserve(n.min(self.buf.len()));
        while out.len() < n {
            let buf = self.fill()?;
            if buf.is_empty() {
                return Ok(false);
            }
            let take = buf.len().min(n - out.len());
            out.extend_from_slice(&buf[..take]);
            self.consume(take);
        }
        Ok(true)
    }

    /// Skips `n` bytes; returns `false` if the stream ends first.
    pub fn skip(&mut self, mut n: u64) -> Result<bool> {
        while n > 0 {
            let avail = self.fill()?.len();
            if avail == 0 {
                return Ok(false);
            }
            let take = (avail as u64).min(n) as usize;
            self.consume(take);
            n -= take as u64;
        }
        Ok(true)
    }
}

/// Reads the `%`-prefixed header of a Prophesee file (RAW or DAT): lines are read while
/// the next byte is `%`; a `% end` line ends the header. Returns the lines without `%`
/// prefix trimming (as text).
pub(crate) fn read_percent_header(
    reader: &mut ByteReader,
    format: &'static str,
) -> Result<Vec<String>> {
    const MAX_LINE: usize = 64 * 1024;
    const MAX_LINES: usize = 10_000;
    let mut lines = Vec::new();
    while reader.peek_byte()? == Some(b'%') {
        if lines.len() >= MAX_LINES {
            return Err(EventError::malformed(
                format,
                reader.offset(),
                format!("more than {MAX_LINES} header lines"),
                reader.path(),
            ));
        }
        let Some(line) = reader.read_line(MAX_LINE, format)? else {
            break;
        };
        let text = String::from_utf8_lossy(&line).into_owned();
        let end = text.trim_end() == "% end";
        lines.push(text);
        if end {
            break;
        }
    }
    Ok(lines)
}

/// The sensor size a Prophesee RAW header declares: `% geometry WxH`, `% format
/// NAME;height=H;width=W`, or, for older files without either, the sensor generation
/// named by the plugin (`gen3` 640×480, `gen4`/`gen41`/`imx636` 1280×720, `imx8` /
/// `genx320` 320×320).
pub(crate) fn prophesee_geometry(lines: &[String]) -> Option<crate::SensorSize> {
    let mut width = None;
    let mut height = None;
    let mut plugin = None;
    for line in lines {
        let body = line.trim_start_matches('%').trim();
        if let Some(g) = body.strip_prefix("geometry ") {
            if let Some((w, h)) = g.trim().split_once('x') {
                width = w.trim().parse::<u16>().ok();
                height = h.trim().parse::<u16>().ok();
            }
        } else if let Some(f) = body.strip_prefix("format ") {
            for opt in f.split(';').skip(1) {
                if let Some((k, v)) = opt.split_once('=') {
                    match k.trim() {
                        "width" => width = v.trim().parse().ok(),
                        "height" => height = v.trim().parse().ok(),
                        _ => {}
                    }
                }
            }
        } else if let Some(p) = body.strip_prefix("plugin_name ") {
            plugin = Some(p.trim().to_ascii_lowercase());
        }
    }
    if let (Some(w), Some(h)) = (width, height)
        && w > 0
        && h > 0
    {
        return Some(crate::SensorSize::new(w, h));
    }
    let p = plugin?;
    if p.contains("gen41") || p.contains("imx636") || p.contains("gen4") {
        Some(crate::SensorSize::new(1280, 720))
    } else if p.contains("gen31") || p.contains("gen3") {
        Some(crate::SensorSize::new(640, 480))
    } else if p.contains("imx8") || p.contains("genx320") {
        Some(crate::SensorSize::new(320, 320))
    } else {
        None
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn reader(bytes: &[u8], cap: usize) -> ByteReader {
        ByteReader::with_capacity(
            Box::new(std::io::Cursor::new(bytes.to_vec())),
            "<t>".into(),
            cap,
        )
    }

    #[test]
    fn lines_offsets_and_refills() {
        let mut r = reader(b"% a\r\n% end\nrest", 16);
        assert_eq!(
            read_percent_header(&mut r, "X").unwrap(),
            vec!["% a", "% end"]
        );
        assert_eq!(r.offset(), 11);
        assert_eq!(r.fill_at_least(4).unwrap(), 4);
        assert_eq!(r.buffer(), b"rest");
        r.consume(4);
        assert!(r.at_end().unwrap());
        assert_eq!(r.offset(), 15);
    }

    #[test]
    fn read_exact_reports_short_streams() {
        let mut r = reader(&[1, 2, 3], 16);
        let mut v = Vec::new();
        assert!(!r.read_exact_into(&mut v, 1 << 40).unwrap());
        assert_eq!(v, vec![1, 2, 3]);
    }

    #[test]
    fn geometry_from_headers() {
        let l = |s: &[&str]| s.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        assert_eq!(
            prophesee_geometry(&l(&["% format EVT3;height=720;width=1280"])),
            Some(crate::SensorSize::new(1280, 720))
        );
        assert_eq!(
            prophesee_geometry(&l(&["% geometry 640x480"])),
            Some(crate::SensorSize::new(640, 480))
        );
        assert_eq!(
            prophesee_geometry(&l(&["% plugin_name hal_plugin_gen3_fx3"])),
            Some(crate::SensorSize::new(640, 480))
        );
        assert_eq!(prophesee_geometry(&l(&["% evt 3.0"])), None);
    }
}
