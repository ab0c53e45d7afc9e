//! Prophesee DAT files with `Event2d` CD events (the OpenEB / expelliarmus reading).
//!
//! Layout: `%` header lines (`% Data file containing ... Event2d ...` or `... CD events`,
//! `% Version 2`, optional `% Height H` / `% Width W`), then one byte of event type and
//! one byte of event size (8), then 8-byte little-endian records: `u32` timestamp in µs,
//! then `u32` with x in bits 13..0, y in bits 27..14 and polarity in bits 31..28
//! (non-zero = ON).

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
            } else if lower.starts_with("data file containing")
                && !lower.contains("event2d")
                && !lower.contains("cd events")
            {
                // `Event2d` (OpenEB) and `CD events` (expelliarmus' writer) are the same
                // 8-byte records; other types (IMU, triggers) are not.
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
            let start_len = out.events.len();
            let spare = &mut out.events.spare_capacity_mut()[..n];
            let records = &buf[..n * RECORD];
            let mut k = 0;
            #[cfg(target_arch = "x86_64")]
            if std::is_x86_feature_detected!("avx2") {
                while k + 4 <= n {
                    let src = &records[k * RECORD..(k + 4) * RECORD];
                    // SAFETY: the CPU has AVX2; `src` holds 4 records, the slice 4 slots.
                    if !unsafe { records_avx2(src, w_lim, h_lim, &mut spare[k..k + 4]) } {
                        break;
                    }
                    k += 4;
                }
            }
            for (slot, r) in spare[k..]
                .iter_mut()
                .zip(records[k * RECORD..].chunks_exact(RECORD))
            {
                let (t, x, y, p) = unpack(r);
                if x >= w_lim || y >= h_lim {
                    // SAFETY: the first `k` slots of the spare capacity were written.
                    unsafe { out.events.set_len(start_len + k) };
                    let at = offset + (k * RECORD) as u64;
                    let path = self.reader.path();
                    let e = Event::new(t as i64, x, y, p);
                    check_bounds(&e, self.sensor, self.emitted + k as u64, || {
                        format!("byte {at} of {}", path.display())
                    })?;
                    return Err(EventError::malformed(
                        FORMAT,
                        at,
                        "event outside the sensor",
                        path,
                    ));
                }
                slot.write(Event::new(t as i64, x, y, p));
                k += 1;
            }
            // SAFETY: all `n` slots were written (the loops above end at `n` or return).
            unsafe { out.events.set_len(start_len + n) };
            self.emitted += n as u64;
            self.reader.consume(n * RECORD);
        }
    }
}

/// One 8-byte record: (t in µs, x, y, polarity 0/1).
#[inline]
fn unpack(r: &[u8]) -> (u32, u16, u16, u8) {
    let v = <[u8; 8]>::try_from(r).map_or(0, u64::from_le_bytes);
    let d = (v >> 32) as u32;
    (
        v as u32,
        (d & 0x3FFF) as u16,
        ((d >> 14) & 0x3FFF) as u16,
        u8::from(d >> 28 != 0),
    )
}

/// Decodes four records into `dst` if all four lie inside `w_lim` × `h_lim`;
/// otherwise writes nothing and returns false. Each 64-bit lane holds one record
/// (t in the low half, the packed address in the high half) and becomes one event.
///
/// # Safety
/// The CPU must have AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn records_avx2(
    src: &[u8],
    w_lim: u16,
    h_lim: u16,
    dst: &mut [std::mem::MaybeUninit<Event>],
) -> bool {
    use std::arch::x86_64::*;
    let Some(dst) = dst.first_chunk_mut::<4>() else {
        return false;
    };
    if src.len() < 4 * RECORD {
        return false;
    }
    // SAFETY: `src` holds at least 32 bytes (checked above); an unaligned load.
    let v = unsafe { _mm256_loadu_si256(src.as_ptr().cast()) };
    let d = _mm256_srli_epi64::<32>(v);
    let mask14 = _mm256_set1_epi64x(0x3FFF);
    let x = _mm256_and_si256(d, mask14);
    let y = _mm256_and_si256(_mm256_srli_epi64::<14>(d), mask14);
    // Coordinates have 14 bits: a limit above 16384 checks nothing more. The high
    // halves of the lanes are zero and compare as inside.
    let (w_max, h_max) = (i32::from(w_lim.min(16384)), i32::from(h_lim.min(16384)));
    let inside = _mm256_and_si256(
        _mm256_cmpgt_epi32(_mm256_set1_epi32(w_max), x),
        _mm256_cmpgt_epi32(_mm256_set1_epi32(h_max), y),
    );
    if _mm256_movemask_epi8(inside) != -1 {
        return false;
    }
    // Polarity: any of the four top bits set is ON; (p4 + 15) >> 4 maps 0 to 0, 1..15 to 1.
    let p = _mm256_srli_epi64::<4>(_mm256_add_epi64(
        _mm256_srli_epi64::<28>(d),
        _mm256_set1_epi64x(15),
    ));
    let t = _mm256_and_si256(v, _mm256_set1_epi64x(0xFFFF_FFFF));
    super::simd::store_events4(dst, t, super::simd::pack_xyp(x, y, p));
    true
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn file(header: &str) -> Vec<u8> {
        let mut v = format!("{header}\n% Version 2\n% Height 24\n% Width 32\n").into_bytes();
        v.extend_from_slice(&[0, 8]);
        for (t, x, y, p) in [(1u32, 2u32, 3u32, 1u32), (5, 31, 23, 0)] {
            v.extend_from_slice(&t.to_le_bytes());
            v.extend_from_slice(&(x | (y << 14) | (p << 28)).to_le_bytes());
        }
        v
    }

    fn decode(bytes: Vec<u8>) -> Result<Chunk> {
        decode_in(bytes, 1 << 10)
    }

    /// Decodes in chunks of at most `chunk` events: 3 keeps every record on the
    /// one-by-one path, a large chunk lets blocks of four take the AVX2 path.
    fn decode_in(bytes: Vec<u8>, chunk: usize) -> Result<Chunk> {
        let mut d = super::super::open_bytes(bytes, Format::Dat, &ReadOptions::default())?;
        let mut c = Chunk::default();
        while d.decode(chunk, &mut c)? {}
        Ok(c)
    }

    /// A 32×24 DAT file of `n` random records (all four polarity bits in play), and with
    /// `outside`, one record in 500 beyond the sensor.
    fn random_file(seed: u64, n: usize, outside: bool) -> Vec<u8> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut v =
            b"% Data file containing Event2d events\n% Version 2\n% Height 24\n% Width 32\n"
                .to_vec();
        v.extend_from_slice(&[0, 8]);
        for i in 0..n {
            let (x, y) = if outside && rng.random_range(0..500) == 0 {
                (
                    32 + rng.random_range(0..16000u32),
                    rng.random_range(0..24u32),
                )
            } else {
                (rng.random_range(0..32u32), rng.random_range(0..24u32))
            };
            let p = rng.random_range(0..16u32);
            v.extend_from_slice(&(i as u32 * 3).to_le_bytes());
            v.extend_from_slice(&(x | (y << 14) | (p << 28)).to_le_bytes());
        }
        v
    }

    #[test]
    fn blocks_of_four_decode_as_one_by_one() {
        for seed in 0..10 {
            let file = random_file(seed, 3001, false);
            let slow = decode_in(file.clone(), 3).unwrap();
            for chunk in [4, 7, 1 << 20] {
                assert_eq!(decode_in(file.clone(), chunk).unwrap().events, slow.events);
            }
            assert_eq!(slow.events.len(), 3001);
            assert!(slow.events.iter().any(|e| e.p == 1) && slow.events.iter().any(|e| e.p == 0));
        }
    }

    #[test]
    fn an_event_outside_the_sensor_in_a_block_is_named_as_one_by_one() {
        for seed in 0..10 {
            let file = random_file(50 + seed, 3000, true);
            let slow = decode_in(file.clone(), 3).unwrap_err().to_string();
            let fast = decode_in(file, 1 << 20).unwrap_err().to_string();
            assert_eq!(fast, slow);
            assert!(
                slow.contains("lies outside the 32x24 sensor (byte "),
                "{slow}"
            );
        }
    }

    #[test]
    fn cd_events_header_reads_as_event2d() {
        let want = vec![Event::new(1, 2, 3, 1), Event::new(5, 31, 23, 0)];
        for header in [
            "% Data file containing Event2d events.",
            "% Data file containing CD events ",
        ] {
            assert_eq!(decode(file(header)).unwrap().events, want, "{header}");
        }
    }

    #[test]
    fn other_event_types_are_refused() {
        let e = decode(file("% Data file containing IMU events")).unwrap_err();
        assert!(e.to_string().contains("Event2d (CD) events only"), "{e}");
    }
}
