//! Prophesee EVT 2.0 `.raw` files: decoder and encoder.
//!
//! EVT 2.0 is a stream of 32-bit little-endian words after a `%` header; the top 4 bits
//! give the type. Decoding follows OpenEB's HAL `EVT2Decoder`:
//!
//! - words before the first `EVT_TIME_HIGH` are skipped;
//! - `EVT_TIME_HIGH` (0x8): bits 27..0 are bits 33..6 of the time. A value lower than the
//!   previous one by at least `MaxTimestamp − 10000 µs` is a wrap of the 34-bit counter
//!   (one loop = 2^34 µs); nothing is clamped;
//! - `CD_OFF` (0x0) / `CD_ON` (0x1): y bits 10..0, x bits 21..11, time low bits 27..22;
//! - `EXT_TRIGGER` (0xA): value bit 0, id bits 12..8, time low bits 27..22;
//! - `OTHERS` (0xE), `CONTINUED` (0xF), IMU (0xD) and the unused types are consumed.

use std::io::Write;
use std::path::PathBuf;

use super::evt3::{TriggerQueue, check_header_names, raw_header, require_sensor};
use super::reader::{ByteReader, prophesee_geometry, read_percent_header};
use super::{Chunk, Decoder, Encoder, Format, ReadOptions, WriteOptions, check_bounds};
use crate::error::{EventError, Result};
use crate::event::{Event, SensorSize, Trigger};

const FORMAT: &str = "EVT2";

pub(crate) const CD_OFF: u32 = 0x0;
pub(crate) const CD_ON: u32 = 0x1;
pub(crate) const EVT_TIME_HIGH: u32 = 0x8;
pub(crate) const EXT_TRIGGER: u32 = 0xA;

const MAX_TIMESTAMP: u64 = ((1 << 28) - 1) << 6;
const LOOP_THRESHOLD: u64 = 10_000;
const TIME_LOOP: u64 = MAX_TIMESTAMP + (1 << 6);

#[derive(Debug, Default)]
struct State {
    started: bool,
    /// Time high bits of the last TIME_HIGH (without loops), in µs.
    raw_base: u64,
    /// Full time base in µs: loops · 2^34 + raw_base.
    base: u64,
    loops: u64,
    emitted: u64,
}

/// Streaming EVT 2.0 decoder.
pub struct Evt2Decoder {
    reader: ByteReader,
    sensor: Option<SensorSize>,
    state: State,
    done: bool,
}

impl std::fmt::Debug for Evt2Decoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Evt2Decoder")
            .field("reader", &self.reader)
            .field("sensor", &self.sensor)
            .finish_non_exhaustive()
    }
}

impl Evt2Decoder {
    /// Reads the header and prepares to decode.
    pub fn new(mut reader: ByteReader, options: &ReadOptions) -> Result<Self> {
        reader.ensure_not_empty()?;
        let lines = read_percent_header(&mut reader, FORMAT)?;
        check_header_names(&lines, "2.0", "EVT2", &reader)?;
        let sensor = options.sensor.or_else(|| prophesee_geometry(&lines));
        Ok(Self {
            reader,
            sensor,
            state: State::default(),
            done: false,
        })
    }
}

impl State {
    #[inline(never)]
    fn decode_words(
        &mut self,
        bytes: &[u8],
        offset: u64,
        limit: usize,
        out: &mut Chunk,
        sensor: Option<SensorSize>,
        path: &std::path::Path,
    ) -> Result<usize> {
        let (w_lim, h_lim) = sensor.map_or((u16::MAX, u16::MAX), |s| (s.width, s.height));
        let start_len = out.events.len();
        let mut consumed = 0usize;
        let mut words = bytes.chunks_exact(4);
        if !self.started {
            for w in words.by_ref() {
                let word = u32::from_le_bytes([w[0], w[1], w[2], w[3]]);
                consumed += 4;
                if word >> 28 == EVT_TIME_HIGH {
                    self.started = true;
                    self.raw_base = ((word & 0x0FFF_FFFF) as u64) << 6;
                    self.base = self.raw_base;
                    break;
                }
            }
            if !self.started {
                return Ok(consumed);
            }
        }
        let mut base = self.base;
        let events = &mut out.events;
        let triggers = &mut out.triggers;
        // Events are written into the spare capacity, `k` of them so far: at most one per
        // word, and no more than the room left before `limit`.
        let nwords = bytes.len() / 4 - consumed / 4;
        let cap = limit.saturating_sub(start_len).min(nwords).min(1 << 20);
        events.reserve(cap);
        let spare = &mut events.spare_capacity_mut()[..cap];
        let mut k = 0usize;
        let n_bytes = bytes.len() & !3;
        #[cfg(target_arch = "x86_64")]
        let avx2 = std::is_x86_feature_detected!("avx2");
        'words: while consumed < n_bytes {
            // Eight CD words at once where the CPU has AVX2: the common case of a stream,
            // between two TIME_HIGH words. A block with any other word, or an event
            // outside the sensor, falls through to the word-by-word loop below.
            #[cfg(target_arch = "x86_64")]
            if avx2 && consumed + 32 <= n_bytes && k + 8 <= cap {
                let src = &bytes[consumed..consumed + 32];
                let dst = &mut spare[k..k + 8];
                // SAFETY: the CPU has AVX2; `src` holds 32 bytes and `dst` 8 slots.
                if unsafe { cd_block_avx2(src, base, w_lim, h_lim, dst) } {
                    k += 8;
                    consumed += 32;
                    continue;
                }
            }
            let block_end = (consumed + 32).min(n_bytes);
            while consumed < block_end {
                let Some(word) = bytes
                    .get(consumed..consumed + 4)
                    .and_then(|w| <[u8; 4]>::try_from(w).ok())
                    .map(u32::from_le_bytes)
                else {
                    break 'words;
                };
                let ty = word >> 28;
                if ty <= CD_ON {
                    if k >= cap {
                        // SAFETY: as below, the first `k` slots of `spare` were written.
                        unsafe { events.set_len(start_len + k) };
                        self.base = base;
                        self.emitted += k as u64;
                        return Ok(consumed);
                    }
                    let y = (word & 0x7FF) as u16;
                    let x = ((word >> 11) & 0x7FF) as u16;
                    let t = base + ((word >> 22) & 0x3F) as u64;
                    if (x >= w_lim) | (y >= h_lim) {
                        // SAFETY: `spare` is the spare capacity of `events` from
                        // `start_len` and its first `k` slots were written.
                        unsafe { events.set_len(start_len + k) };
                        let index = self.emitted + k as u64;
                        let e = Event::new(t as i64, x, y, 0);
                        let at = offset + consumed as u64;
                        return Err(check_bounds(&e, sensor, index, || {
                            format!("byte {at} of {}", path.display())
                        })
                        .err()
                        .unwrap_or_else(|| {
                            EventError::malformed(FORMAT, at, "event outside the sensor", path)
                        }));
                    }
                    spare[k].write(Event::new(t as i64, x, y, ty as u8));
                    k += 1;
                } else {
                    match ty {
                        EVT_TIME_HIGH => {
                            let new_raw = ((word & 0x0FFF_FFFF) as u64) << 6;
                            if new_raw < self.raw_base
                                && self.raw_base - new_raw >= MAX_TIMESTAMP - LOOP_THRESHOLD
                            {
                                self.loops += 1;
                            }
                            self.raw_base = new_raw;
                            base = self.loops * TIME_LOOP + new_raw;
                        }
                        EXT_TRIGGER => {
                            let t = base + ((word >> 22) & 0x3F) as u64;
                            triggers.push(Trigger::new(
                                t as i64,
                                ((word >> 8) & 0x1F) as u8,
                                (word & 1) as u8,
                            ));
                        }
                        _ => {}
                    }
                }
                consumed += 4;
            }
        }
        // SAFETY: as above, the first `k` slots of `spare` were written.
        unsafe { events.set_len(start_len + k) };
        self.base = base;
        self.emitted += k as u64;
        Ok(consumed)
    }
}

/// Decodes eight EVT 2.0 words into `dst` if all eight are CD events inside
/// `w_lim` × `h_lim` (the caller's time base `base_us` holds for all of them, as no
/// TIME_HIGH is among them); otherwise writes nothing and returns false.
///
/// The checks run on the eight words at once; the events are built four at a time in
/// 64-bit lanes and stored with [`super::simd::store_events4`].
///
/// # Safety
/// The CPU must have AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn cd_block_avx2(
    src: &[u8],
    base_us: u64,
    w_lim: u16,
    h_lim: u16,
    dst: &mut [std::mem::MaybeUninit<Event>],
) -> bool {
    use std::arch::x86_64::*;
    let Some((lo, tail)) = dst.split_first_chunk_mut::<4>() else {
        return false;
    };
    let Some(hi) = tail.first_chunk_mut::<4>() else {
        return false;
    };
    if src.len() < 32 {
        return false;
    }
    // SAFETY: `src` holds at least 32 bytes (checked above); an unaligned load.
    let w = unsafe { _mm256_loadu_si256(src.as_ptr().cast()) };
    // Types 0 (CD_OFF) and 1 (CD_ON) only: the top three bits clear in every word.
    if _mm256_testz_si256(w, _mm256_set1_epi32(0xE000_0000_u32 as i32)) == 0 {
        return false;
    }
    let mask11 = _mm256_set1_epi32(0x7FF);
    let y = _mm256_and_si256(w, mask11);
    let x = _mm256_and_si256(_mm256_srli_epi32::<11>(w), mask11);
    let inside = _mm256_and_si256(
        _mm256_cmpgt_epi32(_mm256_set1_epi32(i32::from(w_lim)), x),
        _mm256_cmpgt_epi32(_mm256_set1_epi32(i32::from(h_lim)), y),
    );
    if _mm256_movemask_epi8(inside) != -1 {
        return false;
    }
    // Four events per 128-bit half of the words, widened to 64-bit lanes. `base_us` has
    // its low six bits clear, so adding the word's six time bits is an OR.
    let base = _mm256_set1_epi64x(base_us as i64);
    let halves = [_mm256_castsi256_si128(w), _mm256_extracti128_si256::<1>(w)];
    for (half, slots) in halves.into_iter().zip([lo, hi]) {
        let w64 = _mm256_cvtepu32_epi64(half);
        let mask11 = _mm256_set1_epi64x(0x7FF);
        let y = _mm256_and_si256(w64, mask11);
        let x = _mm256_and_si256(_mm256_srli_epi64::<11>(w64), mask11);
        let p = _mm256_srli_epi64::<28>(w64);
        let t = _mm256_or_si256(
            base,
            _mm256_and_si256(_mm256_srli_epi64::<22>(w64), _mm256_set1_epi64x(0x3F)),
        );
        super::simd::store_events4(slots, t, super::simd::pack_xyp(x, y, p));
    }
    true
}

impl Decoder for Evt2Decoder {
    fn format(&self) -> Format {
        Format::Evt2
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
        out.events.reserve(max_events.min(1 << 20));
        loop {
            if out.events.len() >= limit {
                return Ok(true);
            }
            let avail = self.reader.fill_at_least(4)?;
            if avail == 0 {
                self.done = true;
                return Ok(out.events.len() > start || out.triggers.len() > trig_start);
            }
            if avail < 4 {
                return Err(EventError::malformed(
                    FORMAT,
                    self.reader.offset(),
                    format!("the file ends {avail} bytes into a 32-bit word (truncated file)"),
                    self.reader.path(),
                ));
            }
            let offset = self.reader.offset();
            let buf = self.reader.buffer();
            let whole = buf.len() & !3;
            let consumed = self.state.decode_words(
                &buf[..whole],
                offset,
                limit,
                out,
                self.sensor,
                self.reader.path(),
            )?;
            self.reader.consume(consumed);
        }
    }
}

/// EVT 2.0 encoder: `EVT_TIME_HIGH` whenever bits 33..6 of the time change (a wrap of
/// the 34-bit counter is written as `TIME_HIGH 2^28−1`, `TIME_HIGH 0`), then one
/// `CD_ON`/`CD_OFF` word per event and one `EXT_TRIGGER` word per trigger.
pub struct Evt2Encoder<W: Write> {
    w: W,
    path: PathBuf,
    sensor: SensorSize,
    words: Vec<u32>,
    started: bool,
    loops: u64,
    high: u32,
    last_t: Option<i64>,
    written: u64,
    triggers: TriggerQueue,
}

impl<W: Write> std::fmt::Debug for Evt2Encoder<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Evt2Encoder")
            .field("path", &self.path)
            .field("sensor", &self.sensor)
            .finish_non_exhaustive()
    }
}

impl<W: Write> Evt2Encoder<W> {
    /// Writes the header.
    pub fn new(mut w: W, path: PathBuf, options: &WriteOptions) -> Result<Self> {
        let sensor = require_sensor(options, "EVT2")?;
        w.write_all(raw_header("2.0", "EVT2", sensor).as_bytes())
            .map_err(|e| EventError::io(&path, e))?;
        Ok(Self {
            w,
            path,
            sensor,
            words: Vec::with_capacity(1 << 16),
            started: false,
            loops: 0,
            high: 0,
            last_t: None,
            written: 0,
            triggers: TriggerQueue::default(),
        })
    }

    #[inline]
    fn set_time(&mut self, t: u64) {
        let loops = t / TIME_LOOP;
        let high = ((t % TIME_LOOP) >> 6) as u32;
        if !self.started {
            self.words.push(EVT_TIME_HIGH << 28);
            self.started = true;
        }
        if loops == self.loops && high == self.high {
            return;
        }
        while self.loops < loops {
            if self.high != 0x0FFF_FFFF {
                self.words.push((EVT_TIME_HIGH << 28) | 0x0FFF_FFFF);
            }
            self.words.push(EVT_TIME_HIGH << 28);
            self.loops += 1;
            self.high = 0;
        }
        if self.high != high {
            self.words.push((EVT_TIME_HIGH << 28) | high);
            self.high = high;
        }
    }

    fn flush_words(&mut self) -> Result<()> {
        let mut bytes = Vec::with_capacity(self.words.len() * 4);
        for w in &self.words {
            bytes.extend_from_slice(&w.to_le_bytes());
        }
        self.words.clear();
        self.w
            .write_all(&bytes)
            .map_err(|e| EventError::io(&self.path, e))
    }

    fn put_trigger(&mut self, tr: Trigger) -> Result<()> {
        if tr.id > 31 {
            return Err(EventError::invalid(
                "triggers",
                format!("EVT2 trigger ids are 5 bits, got {}", tr.id),
            ));
        }
        let t = tr.t_us as u64;
        self.set_time(t);
        self.words.push(
            (EXT_TRIGGER << 28)
                | (((t & 0x3F) as u32) << 22)
                | ((tr.id as u32) << 8)
                | tr.value as u32,
        );
        Ok(())
    }

    /// Flushes and returns the writer.
    pub fn finish_inner(mut self) -> Result<W> {
        let rest: Vec<Trigger> = self.triggers.drain().collect();
        for tr in rest {
            self.put_trigger(tr)?;
        }
        self.flush_words()?;
        self.w.flush().map_err(|e| EventError::io(&self.path, e))?;
        Ok(self.w)
    }
}

impl<W: Write> Encoder for Evt2Encoder<W> {
    fn write_events(&mut self, events: &[Event]) -> Result<()> {
        for (i, e) in events.iter().enumerate() {
            let index = self.written + i as u64;
            if e.t_us < 0 {
                return Err(EventError::invalid(
                    "events",
                    format!("event {index} has negative t = {} us", e.t_us),
                ));
            }
            if let Some(l) = self.last_t
                && e.t_us < l
            {
                return Err(EventError::Unsorted {
                    index,
                    t_us: e.t_us,
                    previous_t_us: l,
                    location: None,
                });
            }
            check_bounds(e, Some(self.sensor), index, || {
                format!("writing {}", self.path.display())
            })?;
            while let Some(tr) = self.triggers.next_before(e.t_us) {
                self.put_trigger(tr)?;
            }
            let t = e.t_us as u64;
            self.set_time(t);
            let ty = if e.p != 0 { CD_ON } else { CD_OFF };
            self.words
                .push((ty << 28) | (((t & 0x3F) as u32) << 22) | ((e.x as u32) << 11) | e.y as u32);
            self.last_t = Some(e.t_us);
            if self.words.len() >= 1 << 16 {
                self.flush_words()?;
            }
        }
        self.written += events.len() as u64;
        Ok(())
    }

    fn write_triggers(&mut self, triggers: &[Trigger]) -> Result<()> {
        self.triggers.push(triggers, self.last_t)
    }

    fn supports_triggers(&self) -> bool {
        true
    }

    fn finish(self: Box<Self>) -> Result<()> {
        (*self).finish_inner().map(|_| ())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn decode_words(words: &[u32], sensor: Option<SensorSize>) -> Result<Chunk> {
        decode_in(words, sensor, 2)
    }

    /// Decodes `words` in chunks of at most `chunk` events: 2 keeps every word on the
    /// word-by-word path, a large chunk lets eight-word blocks take the AVX2 path.
    fn decode_in(words: &[u32], sensor: Option<SensorSize>, chunk: usize) -> Result<Chunk> {
        let mut bytes = b"% evt 2.0\n".to_vec();
        for w in words {
            bytes.extend_from_slice(&w.to_le_bytes());
        }
        let mut d =
            super::super::open_bytes(bytes, Format::Evt2, &ReadOptions::with_sensor(sensor))?;
        let mut c = Chunk::default();
        while d.decode(chunk, &mut c)? {}
        Ok(c)
    }

    /// Random streams: runs of CD words (some outside a 640×480 sensor when `outside`)
    /// broken by TIME_HIGH (with wraps), triggers and ignored words at random places, so
    /// that blocks of eight start at every offset relative to them.
    fn random_words(seed: u64, n: usize, outside: bool) -> Vec<u32> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut words = vec![0x8000_0000 | rng.random_range(0..1000u32)];
        while words.len() < n {
            let w = match rng.random_range(0..100u32) {
                0..=2 => 0x8000_0000 | rng.random_range(0..0x0FFF_FFFF_u32),
                3 => (0xA << 28) | (rng.random_range(0..64u32) << 22) | (3 << 8) | 1,
                4 => 0xE000_0000 | rng.random_range(0..1 << 20),
                5 => 0xF000_0000,
                6 if outside => cd(1, 0, 640 + rng.random_range(0..1400u32), 0),
                _ => cd(
                    rng.random_range(0..2),
                    rng.random_range(0..64),
                    rng.random_range(0..640),
                    rng.random_range(0..480),
                ),
            };
            words.push(w);
        }
        words
    }

    #[test]
    fn blocks_of_eight_decode_as_word_by_word() {
        for seed in 0..20 {
            let words = random_words(seed, 5000, false);
            let sensor = Some(SensorSize::new(640, 480));
            let slow = decode_in(&words, sensor, 2).unwrap();
            for chunk in [8, 13, 1000, 1 << 20] {
                let fast = decode_in(&words, sensor, chunk).unwrap();
                assert_eq!(fast.events, slow.events, "seed {seed}, chunk {chunk}");
                assert_eq!(fast.triggers, slow.triggers, "seed {seed}, chunk {chunk}");
            }
            assert!(slow.events.len() > 4000);
        }
    }

    #[test]
    fn an_event_outside_the_sensor_in_a_block_is_named_as_word_by_word() {
        for seed in 0..20 {
            let words = random_words(100 + seed, 3000, true);
            let sensor = Some(SensorSize::new(640, 480));
            let slow = decode_in(&words, sensor, 2).unwrap_err().to_string();
            let fast = decode_in(&words, sensor, 1 << 20).unwrap_err().to_string();
            assert_eq!(fast, slow, "seed {seed}");
            let e = decode_in(&words, sensor, 1 << 20).unwrap_err();
            assert!(
                matches!(e, EventError::OutOfBounds { x: 640.., y: 0, .. }),
                "seed {seed}: {e}"
            );
            assert!(
                slow.contains("lies outside the 640x480 sensor (byte "),
                "{slow}"
            );
        }
    }

    fn cd(p: u32, ts: u32, x: u32, y: u32) -> u32 {
        (p << 28) | (ts << 22) | (x << 11) | y
    }

    #[test]
    fn cd_words_and_time_high() {
        let c = decode_words(
            &[
                cd(1, 1, 2, 3),
                0x8000_0002,
                cd(1, 5, 640, 7),
                cd(0, 63, 0, 0),
            ],
            None,
        )
        .unwrap();
        assert_eq!(
            c.events,
            vec![
                Event::new(128 + 5, 640, 7, 1),
                Event::new(128 + 63, 0, 0, 0)
            ]
        );
    }

    #[test]
    fn wrap_and_triggers() {
        let c = decode_words(
            &[
                0x8FFF_FFFF,
                cd(0, 1, 0, 0),
                0x8000_0000,
                (0xA << 28) | (3 << 22) | (7 << 8) | 1,
                0xE000_0000,
                0xF000_0000,
            ],
            None,
        )
        .unwrap();
        assert_eq!(c.events[0].t_us, (MAX_TIMESTAMP + 1) as i64);
        assert_eq!(c.triggers, vec![Trigger::new((TIME_LOOP + 3) as i64, 7, 1)]);
    }

    #[test]
    fn out_of_sensor_is_an_error() {
        let e = decode_words(
            &[0x8000_0000, cd(0, 0, 700, 1)],
            Some(SensorSize::new(640, 480)),
        )
        .unwrap_err();
        assert!(matches!(e, EventError::OutOfBounds { x: 700, .. }), "{e}");
    }
}
