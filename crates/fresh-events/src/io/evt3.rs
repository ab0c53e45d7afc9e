//! Prophesee EVT 3.0 `.raw` files: decoder and encoder.
//!
//! EVT 3.0 is a stream of 16-bit little-endian words after a `%` header; the top 4 bits
//! give the word type. Decoding follows OpenEB (the HAL `EVT3Decoder` and the standalone
//! `metavision_evt3_raw_file_decoder`):
//!
//! - words before the first `EVT_TIME_HIGH` are skipped (the time base is unknown);
//! - `EVT_TIME_HIGH` (0x8) sets bits 23..12 of the time; a value that goes back by at
//!   least half the 12-bit range (HAL rule: `old >= new + 2048`) is a wrap of the 24-bit
//!   counter and increments the loop count (2^24 µs per loop); nothing is clamped. A
//!   TIME_HIGH that changes the high bits resets the low bits to 0;
//! - `EVT_TIME_LOW` (0x6) sets bits 11..0;
//! - `EVT_ADDR_Y` (0x0) sets the row (11 bits);
//! - `EVT_ADDR_X` (0x2) is one event at x (11 bits) with polarity bit 11;
//! - `VECT_BASE_X` (0x3) sets the base x (11 bits) and the polarity of vectors;
//! - `VECT_12` (0x4) / `VECT_8` (0x5) emit one event per set bit `i` of their 12 / 8-bit
//!   mask at `base + i`, then advance the base by 12 / 8;
//! - `EXT_TRIGGER` (0xA) is a trigger edge: value bit 0, channel id bits 11..8;
//! - `OTHERS` (0xE), `CONTINUED_4` (0x7), `CONTINUED_12` (0xF) and the unused types are
//!   consumed without effect.
//!
//! Events outside the sensor (header geometry or [`ReadOptions::sensor`]) are an error.

use std::io::Write;
use std::path::PathBuf;

use super::reader::{ByteReader, prophesee_geometry, read_percent_header};
use super::{Chunk, Decoder, Encoder, Format, ReadOptions, WriteOptions, check_bounds};
use crate::error::{EventError, Result};
use crate::event::{Event, SensorSize, Trigger};

const FORMAT: &str = "EVT3";

pub(crate) const EVT_ADDR_Y: u16 = 0x0;
pub(crate) const EVT_ADDR_X: u16 = 0x2;
pub(crate) const VECT_BASE_X: u16 = 0x3;
pub(crate) const VECT_12: u16 = 0x4;
pub(crate) const VECT_8: u16 = 0x5;
pub(crate) const EVT_TIME_LOW: u16 = 0x6;
pub(crate) const EVT_TIME_HIGH: u16 = 0x8;
pub(crate) const EXT_TRIGGER: u16 = 0xA;

/// Microseconds in one loop of the 24-bit EVT3 time counter.
const TIME_LOOP: u64 = 1 << 24;

/// Decoder state that survives across buffers.
#[derive(Debug, Default)]
struct State {
    started: bool,
    high: u16,
    loops: u64,
    /// `loops · 2^24 + high · 2^12`.
    time_base: u64,
    /// Current timestamp (time base + low bits).
    t: u64,
    y: u16,
    base_x: u16,
    vect_pol: u8,
    /// Set bits of a vector word not yet emitted because `max_events` was reached, with
    /// the base x they are relative to.
    pending_mask: u16,
    pending_base: u16,
    /// Events emitted before the current `decode` call.
    emitted: u64,
}

/// Streaming EVT 3.0 decoder.
pub struct Evt3Decoder {
    reader: ByteReader,
    sensor: Option<SensorSize>,
    state: State,
    done: bool,
}

impl std::fmt::Debug for Evt3Decoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Evt3Decoder")
            .field("reader", &self.reader)
            .field("sensor", &self.sensor)
            .finish_non_exhaustive()
    }
}

impl Evt3Decoder {
    /// Reads the header and prepares to decode.
    pub fn new(mut reader: ByteReader, options: &ReadOptions) -> Result<Self> {
        reader.ensure_not_empty()?;
        let lines = read_percent_header(&mut reader, FORMAT)?;
        check_header_names(&lines, "3.0", "EVT3", &reader)?;
        let sensor = options.sensor.or_else(|| prophesee_geometry(&lines));
        Ok(Self {
            reader,
            sensor,
            state: State::default(),
            done: false,
        })
    }
}

/// Rejects a `%` header that names another event format (`% evt 2.0`, `% format EVT2`).
pub(crate) fn check_header_names(
    lines: &[String],
    version: &str,
    name: &str,
    reader: &ByteReader,
) -> Result<()> {
    if lines.is_empty() {
        return Err(EventError::UnknownFormat {
            path: reader.path().into(),
            reason: format!("no `%` header: not a Prophesee {name} RAW file"),
        });
    }
    for line in lines {
        let body = line.trim_start_matches('%').trim();
        let bad = if let Some(v) = body.strip_prefix("evt ") {
            v.trim() != version
        } else if let Some(f) = body.strip_prefix("format ") {
            !f.split(';')
                .next()
                .unwrap_or("")
                .trim()
                .eq_ignore_ascii_case(name)
        } else {
            false
        };
        if bad {
            return Err(EventError::UnknownFormat {
                path: reader.path().into(),
                reason: format!("the header line `{line}` names another format than {name}"),
            });
        }
    }
    Ok(())
}

#[cold]
fn out_of_bounds(
    x: u16,
    y: u16,
    t: u64,
    sensor: Option<SensorSize>,
    index: u64,
    offset: u64,
    path: &std::path::Path,
) -> EventError {
    let e = Event::new(t as i64, x, y, 0);
    match check_bounds(&e, sensor, index, || {
        format!("byte {offset} of {}", path.display())
    }) {
        Err(err) => err,
        Ok(()) => EventError::malformed(FORMAT, offset, "event outside the sensor", path),
    }
}

impl State {
    /// Decodes the whole words of `bytes` (which starts at absolute `offset`), appending
    /// events until `out.events.len() == limit`. Returns the bytes consumed.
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
        let index0 = self.emitted;
        let mut words = bytes.chunks_exact(2);
        let mut consumed = 0usize;

        if !self.started {
            for w in words.by_ref() {
                let w = u16::from_le_bytes([w[0], w[1]]);
                if w >> 12 == EVT_TIME_HIGH {
                    self.started = true;
                    self.high = w & 0xFFF;
                    self.loops = 0;
                    self.time_base = (self.high as u64) << 12;
                    self.t = self.time_base;
                    consumed += 2;
                    break;
                }
                consumed += 2;
            }
            if !self.started {
                return Ok(consumed);
            }
        }

        // Local copies of the hot state.
        let mut t = self.t;
        let mut y = self.y;
        let mut base_x = self.base_x;
        let mut vpol = self.vect_pol;
        let events = &mut out.events;
        let triggers = &mut out.triggers;

        // Events are written into the spare capacity, `k` of them so far; `cap` is at
        // most the room left before `limit`, and at most what this buffer can produce
        // (12 events per word) so that a huge `limit` never reserves more than needed.
        let nwords = bytes.len() / 2 - consumed / 2;
        let cap = limit
            .saturating_sub(start_len)
            .min(nwords.saturating_mul(12).saturating_add(12))
            .min(1 << 20);
        events.reserve(cap);
        let spare = &mut events.spare_capacity_mut()[..cap];
        let mut k = 0usize;

        // Makes the `k` written events part of `events`.
        macro_rules! commit {
            () => {
                // SAFETY: `spare` is the spare capacity of `events` from `start_len`
                // (`events` is not touched while `spare` is alive), and its first `k`
                // slots were all written with `MaybeUninit::write`.
                unsafe { events.set_len(start_len + k) }
            };
        }

        macro_rules! emit_mask {
            ($mask:expr, $base:expr, $word_off:expr) => {{
                let mut m: u16 = $mask;
                while m != 0 {
                    if k >= cap {
                        break;
                    }
                    let x = $base.wrapping_add(m.trailing_zeros() as u16);
                    m &= m - 1;
                    if x >= w_lim || y >= h_lim {
                        let index = index0 + k as u64;
                        commit!();
                        return Err(out_of_bounds(x, y, t, sensor, index, $word_off, path));
                    }
                    spare[k].write(Event::new(t as i64, x, y, vpol));
                    k += 1;
                }
                m
            }};
        }

        if self.pending_mask != 0 {
            let pb = self.pending_base;
            let rest = emit_mask!(self.pending_mask, pb, offset);
            self.pending_mask = rest;
            if rest != 0 {
                commit!();
                self.t = t;
                self.emitted = index0 + k as u64;
                return Ok(consumed);
            }
        }

        let n_bytes = bytes.len() & !1;
        #[cfg(target_arch = "x86_64")]
        let avx2 = std::is_x86_feature_detected!("avx2");
        'words: while consumed < n_bytes {
            // Eight words at once where the CPU has AVX2 and all eight are ADDR_Y,
            // ADDR_X or TIME_LOW: the bulk of a stream of scattered events. Any other
            // word in the block, or an event outside the sensor, sends the block through
            // the word-by-word loop below.
            #[cfg(target_arch = "x86_64")]
            if avx2 && consumed + 16 <= n_bytes && k + 8 <= cap {
                let src = &bytes[consumed..consumed + 16];
                let dst = &mut spare[k..k + 8];
                debug_assert_eq!(t & !0xFFF, self.time_base);
                // SAFETY: the CPU has AVX2; `src` holds 16 bytes and `dst` 8 slots.
                let block = unsafe {
                    scattered_block_avx2(
                        src,
                        self.time_base,
                        y,
                        (t & 0xFFF) as u16,
                        w_lim,
                        h_lim,
                        dst,
                    )
                };
                if let Some((n, y_last, t_low)) = block {
                    k += n;
                    y = y_last;
                    t = self.time_base | t_low as u64;
                    consumed += 16;
                    continue;
                }
            }
            let block_end = (consumed + 16).min(n_bytes);
            while consumed < block_end {
                let Some(word) = bytes
                    .get(consumed..consumed + 2)
                    .and_then(|w| <[u8; 2]>::try_from(w).ok())
                    .map(u16::from_le_bytes)
                else {
                    break 'words;
                };
                let ty = word >> 12;
                match ty {
                    EVT_ADDR_X => {
                        if k >= cap {
                            break 'words;
                        }
                        let x = word & 0x7FF;
                        if (x >= w_lim) | (y >= h_lim) {
                            let index = index0 + k as u64;
                            commit!();
                            return Err(out_of_bounds(
                                x,
                                y,
                                t,
                                sensor,
                                index,
                                offset + consumed as u64,
                                path,
                            ));
                        }
                        spare[k].write(Event::new(t as i64, x, y, ((word >> 11) & 1) as u8));
                        k += 1;
                    }
                    EVT_ADDR_Y => y = word & 0x7FF,
                    VECT_12 | VECT_8 => {
                        if k >= cap {
                            break 'words;
                        }
                        let (mask, width) = if ty == VECT_12 {
                            (word & 0xFFF, 12)
                        } else {
                            (word & 0xFF, 8)
                        };
                        let b = base_x;
                        base_x = base_x.wrapping_add(width);
                        let rest = emit_mask!(mask, b, offset + consumed as u64);
                        consumed += 2;
                        if rest != 0 {
                            self.pending_mask = rest;
                            self.pending_base = b;
                            break 'words;
                        }
                        continue;
                    }
                    EVT_TIME_LOW => t = self.time_base | (word & 0xFFF) as u64,
                    VECT_BASE_X => {
                        base_x = word & 0x7FF;
                        vpol = ((word >> 11) & 1) as u8;
                    }
                    EVT_TIME_HIGH => {
                        let new_high = word & 0xFFF;
                        if self.high >= new_high + 2048 {
                            self.loops += 1;
                        }
                        if new_high != self.high {
                            self.high = new_high;
                            self.time_base = self.loops * TIME_LOOP + ((new_high as u64) << 12);
                            t = self.time_base;
                        }
                    }
                    EXT_TRIGGER => {
                        triggers.push(Trigger::new(
                            t as i64,
                            ((word >> 8) & 0xF) as u8,
                            (word & 1) as u8,
                        ));
                    }
                    _ => {}
                }
                consumed += 2;
            }
        }
        commit!();
        self.t = t;
        self.y = y;
        self.base_x = base_x;
        self.vect_pol = vpol;
        self.emitted = index0 + k as u64;
        Ok(consumed)
    }
}

/// For each mask of eight 16-bit lanes, the `pshufb` control that moves the selected
/// lanes to the front, in order (0x80: a zero lane).
#[cfg(target_arch = "x86_64")]
static COMPACT_LANES: [[u8; 16]; 256] = {
    let mut table = [[0x80u8; 16]; 256];
    let mut mask = 0;
    while mask < 256 {
        let (mut lane, mut to) = (0, 0);
        while lane < 8 {
            if mask & (1 << lane) != 0 {
                table[mask][2 * to] = 2 * lane as u8;
                table[mask][2 * to + 1] = 2 * lane as u8 + 1;
                to += 1;
            }
            lane += 1;
        }
        mask += 1;
    }
    table
};

/// Lane by lane, the value of the nearest lane at or before it where `valid` is set, or
/// `carry` where there is none: a forward fill in three shift-and-blend steps.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn fill_forward(
    valid: std::arch::x86_64::__m128i,
    values: std::arch::x86_64::__m128i,
    carry: u16,
) -> std::arch::x86_64::__m128i {
    use std::arch::x86_64::*;
    let mut v = _mm_and_si128(values, valid);
    let mut m = valid;
    let (sv, sm) = (_mm_slli_si128::<2>(v), _mm_slli_si128::<2>(m));
    v = _mm_blendv_epi8(sv, v, m);
    m = _mm_or_si128(m, sm);
    let (sv, sm) = (_mm_slli_si128::<4>(v), _mm_slli_si128::<4>(m));
    v = _mm_blendv_epi8(sv, v, m);
    m = _mm_or_si128(m, sm);
    let (sv, sm) = (_mm_slli_si128::<8>(v), _mm_slli_si128::<8>(m));
    v = _mm_blendv_epi8(sv, v, m);
    m = _mm_or_si128(m, sm);
    _mm_blendv_epi8(_mm_set1_epi16(carry as i16), v, m)
}

/// Decodes eight EVT 3.0 words if every one is ADDR_Y, ADDR_X or TIME_LOW and every
/// ADDR_X event lies inside `w_lim` × `h_lim`; otherwise writes nothing and returns
/// None. `y` and `t_low` are the row and the time's low 12 bits before the block (the
/// time base stays `time_base_us`: no TIME_HIGH is among the words).
///
/// Each ADDR_X takes the row of the last ADDR_Y and the time of the last TIME_LOW before
/// it (forward fills over the lanes), the ADDR_X lanes are moved to the front, and all
/// eight slots of `dst` are written with [`super::simd::store_events4`]; the first n of
/// them are the block's events. Returns (n, the row and the time's low bits after the block).
///
/// # Safety
/// The CPU must have AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn scattered_block_avx2(
    src: &[u8],
    time_base_us: u64,
    y: u16,
    t_low: u16,
    w_lim: u16,
    h_lim: u16,
    dst: &mut [std::mem::MaybeUninit<Event>],
) -> Option<(usize, u16, u16)> {
    use std::arch::x86_64::*;
    let (lo, tail) = dst.split_first_chunk_mut::<4>()?;
    let hi = tail.first_chunk_mut::<4>()?;
    if src.len() < 16 {
        return None;
    }
    // SAFETY: `src` holds at least 16 bytes (checked above); an unaligned load.
    let w = unsafe { _mm_loadu_si128(src.as_ptr().cast()) };
    let ty = _mm_srli_epi16::<12>(w);
    let is_y = _mm_cmpeq_epi16(ty, _mm_set1_epi16(EVT_ADDR_Y as i16));
    let is_x = _mm_cmpeq_epi16(ty, _mm_set1_epi16(EVT_ADDR_X as i16));
    let is_t = _mm_cmpeq_epi16(ty, _mm_set1_epi16(EVT_TIME_LOW as i16));
    if _mm_movemask_epi8(_mm_or_si128(_mm_or_si128(is_y, is_x), is_t)) != 0xFFFF {
        return None;
    }
    let v11 = _mm_and_si128(w, _mm_set1_epi16(0x7FF));
    let rows = fill_forward(is_y, v11, y);
    let times = fill_forward(is_t, _mm_and_si128(w, _mm_set1_epi16(0xFFF)), t_low);
    // Coordinates have 11 bits: a limit above 2048 checks nothing more.
    let (w_max, h_max) = (w_lim.min(2048) as i16, h_lim.min(2048) as i16);
    let inside = _mm_and_si128(
        _mm_cmpgt_epi16(_mm_set1_epi16(w_max), v11),
        _mm_cmpgt_epi16(_mm_set1_epi16(h_max), rows),
    );
    if _mm_movemask_epi8(_mm_andnot_si128(inside, is_x)) != 0 {
        return None;
    }
    let mask = (_mm_movemask_epi8(_mm_packs_epi16(is_x, _mm_setzero_si128())) & 0xFF) as usize;
    let order = COMPACT_LANES.get(mask)?;
    // SAFETY: `order` is 16 bytes; an unaligned load.
    let order = unsafe { _mm_loadu_si128(order.as_ptr().cast()) };
    let xs_p = _mm_shuffle_epi8(w, order);
    let xs = _mm_and_si128(xs_p, _mm_set1_epi16(0x7FF));
    let ps = _mm_and_si128(_mm_srli_epi16::<11>(xs_p), _mm_set1_epi16(1));
    let ys = _mm_shuffle_epi8(rows, order);
    let ts = _mm_shuffle_epi8(times, order);
    // Four events per half of the compacted lanes, widened to 64-bit lanes; the time
    // base has its low 12 bits clear, so adding the low bits is an OR.
    let base = _mm256_set1_epi64x(time_base_us as i64);
    for (half, slots) in [lo, hi].into_iter().enumerate() {
        let lanes = |v: __m128i| {
            let v = if half == 0 { v } else { _mm_srli_si128::<8>(v) };
            _mm256_cvtepu16_epi64(v)
        };
        let xyp = super::simd::pack_xyp(lanes(xs), lanes(ys), lanes(ps));
        super::simd::store_events4(slots, _mm256_or_si256(base, lanes(ts)), xyp);
    }
    let y_last = _mm_extract_epi16::<7>(rows) as u16;
    let t_last = _mm_extract_epi16::<7>(times) as u16;
    Some((mask.count_ones() as usize, y_last, t_last))
}

impl Decoder for Evt3Decoder {
    fn format(&self) -> Format {
        Format::Evt3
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
        if self.state.pending_mask != 0 {
            // The rest of a vector word cut by the previous call's `max_events`.
            let offset = self.reader.offset();
            self.state
                .decode_words(&[], offset, limit, out, self.sensor, self.reader.path())?;
        }
        loop {
            if out.events.len() >= limit {
                return Ok(true);
            }
            let avail = self.reader.fill_at_least(2)?;
            if avail == 0 {
                self.done = true;
                return Ok(out.events.len() > start || out.triggers.len() > trig_start);
            }
            if avail < 2 {
                return Err(EventError::malformed(
                    FORMAT,
                    self.reader.offset(),
                    "the file ends in the middle of a 16-bit word (truncated file)",
                    self.reader.path(),
                ));
            }
            let offset = self.reader.offset();
            let buf = self.reader.buffer();
            let whole = buf.len() & !1;
            let consumed = self.state.decode_words(
                &buf[..whole],
                offset,
                limit,
                out,
                self.sensor,
                self.reader.path(),
            )?;
            self.reader.consume(consumed);
            if consumed == 0 && out.events.len() < limit && self.state.pending_mask == 0 {
                // Cannot happen (a whole word is always consumed), but never spin.
                return Err(EventError::malformed(
                    FORMAT,
                    offset,
                    "decoder made no progress",
                    self.reader.path(),
                ));
            }
        }
    }
}

/// The Metavision-style header of a RAW file.
pub(crate) fn raw_header(evt: &str, name: &str, sensor: SensorSize) -> String {
    format!(
        "% evt {evt}\n% format {name};height={h};width={w}\n% geometry {w}x{h}\n% integrator_name fresh\n% end\n",
        w = sensor.width,
        h = sensor.height
    )
}

/// Queued triggers of the EVT encoders: triggers are emitted interleaved with events in
/// time order; those not yet reached by an event wait here until [`Encoder::finish`].
#[derive(Debug, Default)]
pub(crate) struct TriggerQueue {
    pending: std::collections::VecDeque<Trigger>,
}

impl TriggerQueue {
    pub(crate) fn push(&mut self, triggers: &[Trigger], written_t: Option<i64>) -> Result<()> {
        let mut last = self.pending.back().map(|t| t.t_us).or(written_t);
        for (i, tr) in triggers.iter().enumerate() {
            if tr.t_us < 0 {
                return Err(EventError::invalid(
                    "triggers",
                    format!("trigger {i} has negative t = {} us", tr.t_us),
                ));
            }
            if let Some(l) = last
                && tr.t_us < l
            {
                return Err(EventError::invalid(
                    "triggers",
                    format!(
                        "trigger {i} at t = {} us is earlier than {l} us, already written or queued; \
                         write triggers in time order, before the events that follow them",
                        tr.t_us
                    ),
                ));
            }
            last = Some(tr.t_us);
            self.pending.push_back(*tr);
        }
        Ok(())
    }

    #[inline]
    pub(crate) fn next_before(&mut self, t_us: i64) -> Option<Trigger> {
        if self.pending.front().is_some_and(|t| t.t_us <= t_us) {
            self.pending.pop_front()
        } else {
            None
        }
    }

    pub(crate) fn drain(&mut self) -> std::collections::vec_deque::Drain<'_, Trigger> {
        self.pending.drain(..)
    }
}

/// Largest timestamp the EVT3 encoder accepts: each 2^24 µs loop costs two words, so
/// absolute times beyond 2^40 µs (12.7 days) are refused rather than padded with
/// megabytes of wrap words. Shift such streams to start near 0 first.
pub const EVT3_MAX_T_US: i64 = 1 << 40;

/// EVT 3.0 encoder.
///
/// Encoding: `EVT_TIME_HIGH` when the high bits change (two words per 2^24 µs wrap:
/// `TIME_HIGH 4095`, `TIME_HIGH 0`, which every OpenEB decoder reads as a wrap),
/// `EVT_TIME_LOW` when the timestamp changes, `EVT_ADDR_Y` when the row changes, then
/// either `EVT_ADDR_X` for a lone event or `VECT_BASE_X` + `VECT_12` words for a run of
/// at least two events of the same time, row and polarity whose x increase within
/// contiguous 12-pixel windows. Events keep their order exactly.
pub struct Evt3Encoder<W: Write> {
    w: W,
    path: PathBuf,
    sensor: SensorSize,
    words: Vec<u16>,
    started: bool,
    loops: u64,
    high: u16,
    cur_t: Option<i64>,
    cur_y: Option<u16>,
    last_t: Option<i64>,
    written: u64,
    triggers: TriggerQueue,
}

impl<W: Write> std::fmt::Debug for Evt3Encoder<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Evt3Encoder")
            .field("path", &self.path)
            .field("sensor", &self.sensor)
            .finish_non_exhaustive()
    }
}

pub(crate) fn require_sensor(options: &WriteOptions, name: &str) -> Result<SensorSize> {
    let s = options.sensor.ok_or_else(|| {
        EventError::invalid(
            "sensor",
            format!("{name} files need a sensor size in their header"),
        )
    })?;
    if s.width == 0 || s.height == 0 || s.width > 2048 || s.height > 2048 {
        return Err(EventError::invalid(
            "sensor",
            format!(
                "{name} stores 11-bit coordinates: the sensor must be 1..=2048 pixels each way, got {}x{}",
                s.width, s.height
            ),
        ));
    }
    Ok(s)
}

impl<W: Write> Evt3Encoder<W> {
    /// Writes the header.
    pub fn new(mut w: W, path: PathBuf, options: &WriteOptions) -> Result<Self> {
        let sensor = require_sensor(options, "EVT3")?;
        w.write_all(raw_header("3.0", "EVT3", sensor).as_bytes())
            .map_err(|e| EventError::io(&path, e))?;
        Ok(Self {
            w,
            path,
            sensor,
            words: Vec::with_capacity(1 << 16),
            started: false,
            loops: 0,
            high: 0,
            cur_t: None,
            cur_y: None,
            last_t: None,
            written: 0,
            triggers: TriggerQueue::default(),
        })
    }

    fn set_time(&mut self, t: i64) {
        if self.cur_t == Some(t) {
            return;
        }
        let t = t as u64;
        let loops = t >> 24;
        let high = ((t >> 12) & 0xFFF) as u16;
        if !self.started {
            self.words.push(EVT_TIME_HIGH << 12);
            self.started = true;
            self.loops = 0;
            self.high = 0;
        }
        while self.loops < loops {
            if self.high != 0xFFF {
                self.words.push((EVT_TIME_HIGH << 12) | 0xFFF);
            }
            self.words.push(EVT_TIME_HIGH << 12);
            self.loops += 1;
            self.high = 0;
        }
        if self.high != high {
            self.words.push((EVT_TIME_HIGH << 12) | high);
            self.high = high;
        }
        self.words.push((EVT_TIME_LOW << 12) | (t & 0xFFF) as u16);
        self.cur_t = Some(t as i64);
    }

    fn flush_words(&mut self) -> Result<()> {
        let mut bytes = Vec::with_capacity(self.words.len() * 2);
        for w in &self.words {
            bytes.extend_from_slice(&w.to_le_bytes());
        }
        self.words.clear();
        self.w
            .write_all(&bytes)
            .map_err(|e| EventError::io(&self.path, e))
    }

    fn put_trigger(&mut self, tr: Trigger) -> Result<()> {
        if tr.id > 15 {
            return Err(EventError::invalid(
                "triggers",
                format!("EVT3 trigger ids are 4 bits, got {}", tr.id),
            ));
        }
        if tr.t_us >= EVT3_MAX_T_US {
            return Err(EventError::invalid(
                "triggers",
                format!(
                    "t = {} us is beyond the EVT3 writer's limit of 2^40 us",
                    tr.t_us
                ),
            ));
        }
        self.set_time(tr.t_us);
        self.words
            .push((EXT_TRIGGER << 12) | ((tr.id as u16) << 8) | tr.value as u16);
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

impl<W: Write> Encoder for Evt3Encoder<W> {
    fn write_events(&mut self, events: &[Event]) -> Result<()> {
        let mut i = 0;
        while i < events.len() {
            let e = events[i];
            let index = self.written + i as u64;
            if e.t_us < 0 || e.t_us >= EVT3_MAX_T_US {
                return Err(EventError::invalid(
                    "events",
                    format!(
                        "event {index} has t = {} us; the EVT3 writer takes 0 <= t < 2^40 us",
                        e.t_us
                    ),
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
            check_bounds(&e, Some(self.sensor), index, || {
                format!("writing {}", self.path.display())
            })?;
            while let Some(tr) = self.triggers.next_before(e.t_us) {
                self.put_trigger(tr)?;
            }
            self.set_time(e.t_us);
            if self.cur_y != Some(e.y) {
                self.words.push((EVT_ADDR_Y << 12) | e.y);
                self.cur_y = Some(e.y);
            }
            // A run of the same time, row and polarity with increasing x in contiguous
            // 12-pixel windows from e.x.
            let mut j = i + 1;
            let mut last_x = e.x;
            while j < events.len() {
                let n = events[j];
                if n.t_us != e.t_us || n.y != e.y || n.p != e.p || n.x <= last_x {
                    break;
                }
                // The window of n must be at most one past the window of the previous one.
                let win_prev = (last_x - e.x) / 12;
                let win_n = (n.x - e.x) / 12;
                if win_n > win_prev + 1 || n.x >= self.sensor.width {
                    break;
                }
                last_x = n.x;
                j += 1;
            }
            if j - i >= 2 {
                self.words
                    .push((VECT_BASE_X << 12) | ((e.p as u16) << 11) | e.x);
                let mut k = i;
                let mut base = e.x;
                while k < j {
                    let mut mask = 0u16;
                    while k < j && events[k].x < base + 12 {
                        // Out-of-sensor events are caught before they are emitted.
                        check_bounds(
                            &events[k],
                            Some(self.sensor),
                            self.written + k as u64,
                            || format!("writing {}", self.path.display()),
                        )?;
                        mask |= 1 << (events[k].x - base);
                        k += 1;
                    }
                    self.words.push((VECT_12 << 12) | mask);
                    base += 12;
                }
            } else {
                self.words
                    .push((EVT_ADDR_X << 12) | ((e.p as u16) << 11) | e.x);
            }
            self.last_t = Some(events[j - 1].t_us);
            i = j;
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

    fn decode_words(words: &[u16], sensor: Option<SensorSize>) -> Result<Chunk> {
        decode_in(words, sensor, 3)
    }

    /// Decodes `words` in chunks of at most `chunk` events: 3 keeps every word on the
    /// word-by-word path, a large chunk lets eight-word blocks take the AVX2 path.
    fn decode_in(words: &[u16], sensor: Option<SensorSize>, chunk: usize) -> Result<Chunk> {
        let mut bytes = b"% evt 3.0\n".to_vec();
        for w in words {
            bytes.extend_from_slice(&w.to_le_bytes());
        }
        let mut d =
            super::super::open_bytes(bytes, Format::Evt3, &ReadOptions::with_sensor(sensor))?;
        let mut c = Chunk::default();
        while d.decode(chunk, &mut c)? {}
        Ok(c)
    }

    /// Random streams of mostly ADDR_Y, ADDR_X and TIME_LOW words (the blocks the AVX2
    /// path takes), with TIME_HIGH (wraps included), vectors, triggers and ignored words
    /// at random places, and with `outside`, ADDR_X words beyond a 640×480 sensor.
    fn random_words(seed: u64, n: usize, outside: bool) -> Vec<u16> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut words = vec![w(EVT_TIME_HIGH, rng.random_range(0..4096))];
        while words.len() < n {
            let word = match rng.random_range(0..200u32) {
                0 => w(EVT_TIME_HIGH, rng.random_range(0..4096)),
                1..=3 => {
                    // A vector word right after its base, as the sensor writes them.
                    let pol = rng.random_range(0..2) << 11;
                    words.push(w(VECT_BASE_X, rng.random_range(0..600) | pol));
                    if rng.random_bool(0.5) {
                        w(VECT_12, rng.random_range(0..4096))
                    } else {
                        w(VECT_8, rng.random_range(0..256))
                    }
                }
                4 => w(EXT_TRIGGER, (rng.random_range(0..16) << 8) | 1),
                5 => w(0xE, rng.random_range(0..4096)),
                6 if outside => w(EVT_ADDR_X, 640 + rng.random_range(0..1400)),
                7..=40 => w(EVT_TIME_LOW, rng.random_range(0..4096)),
                41..=110 => w(EVT_ADDR_Y, rng.random_range(0..480)),
                _ => w(
                    EVT_ADDR_X,
                    rng.random_range(0..640) | (rng.random_range(0..2) << 11),
                ),
            };
            words.push(word);
        }
        words
    }

    #[test]
    fn blocks_of_eight_decode_as_word_by_word() {
        let sensor = Some(SensorSize::new(640, 480));
        for seed in 0..20 {
            let words = random_words(seed, 6000, false);
            let slow = decode_in(&words, sensor, 3).unwrap();
            for chunk in [8, 9, 100, 1 << 20] {
                let fast = decode_in(&words, sensor, chunk).unwrap();
                assert_eq!(fast.events, slow.events, "seed {seed}, chunk {chunk}");
                assert_eq!(fast.triggers, slow.triggers, "seed {seed}, chunk {chunk}");
            }
            assert!(slow.events.len() > 2000, "{}", slow.events.len());
        }
    }

    #[test]
    fn an_event_outside_the_sensor_in_a_block_is_named_as_word_by_word() {
        let sensor = Some(SensorSize::new(640, 480));
        for seed in 0..20 {
            let words = random_words(100 + seed, 4000, true);
            let slow = decode_in(&words, sensor, 3).unwrap_err().to_string();
            let e = decode_in(&words, sensor, 1 << 20).unwrap_err();
            assert_eq!(e.to_string(), slow, "seed {seed}");
            assert!(
                matches!(e, EventError::OutOfBounds { x: 640.., .. }),
                "seed {seed}: {e}"
            );
            assert!(
                slow.contains("lies outside the 640x480 sensor (byte "),
                "{slow}"
            );
        }
    }

    fn w(ty: u16, content: u16) -> u16 {
        (ty << 12) | content
    }

    #[test]
    fn words_before_time_high_are_skipped() {
        let c = decode_words(
            &[w(0, 5), w(2, 7), w(8, 1), w(6, 3), w(0, 2), w(2, 0x800 | 4)],
            None,
        )
        .unwrap();
        assert_eq!(c.events, vec![Event::new(4096 + 3, 4, 2, 1)]);
    }

    #[test]
    fn vectors_expand_from_the_base() {
        let c = decode_words(
            &[
                w(8, 0),
                w(6, 10),
                w(0, 1),
                w(3, 0x800 | 100),
                w(4, 0b1000_0000_0101),
                w(5, 0b1000_0001),
            ],
            None,
        )
        .unwrap();
        let xs: Vec<u16> = c.events.iter().map(|e| e.x).collect();
        assert_eq!(xs, vec![100, 102, 111, 112, 119]);
        assert!(
            c.events
                .iter()
                .all(|e| e.p == 1 && e.y == 1 && e.t_us == 10)
        );
    }

    #[test]
    fn time_high_wraps_and_small_steps_back_do_not() {
        let c = decode_words(
            &[
                w(8, 4000),
                w(2, 1),
                w(8, 3990),
                w(2, 2),
                w(8, 5),
                w(6, 7),
                w(2, 3),
                w(0xA, 0x301),
            ],
            None,
        )
        .unwrap();
        let t: Vec<i64> = c.events.iter().map(|e| e.t_us).collect();
        assert_eq!(t, vec![4000 << 12, 3990 << 12, (1 << 24) + (5 << 12) + 7]);
        assert_eq!(
            c.triggers,
            vec![Trigger::new((1 << 24) + (5 << 12) + 7, 3, 1)]
        );
    }

    #[test]
    fn time_high_repeated_keeps_low() {
        let c = decode_words(&[w(8, 1), w(6, 9), w(8, 1), w(2, 0)], None).unwrap();
        assert_eq!(c.events[0].t_us, 4096 + 9);
    }

    #[test]
    fn others_and_continued_are_consumed() {
        let c = decode_words(
            &[w(8, 0), w(0xE, 0x123), w(0xF, 0xFFF), w(7, 1), w(2, 1)],
            None,
        )
        .unwrap();
        assert_eq!(c.events.len(), 1);
    }

    #[test]
    fn out_of_sensor_is_an_error() {
        let err = decode_words(
            &[w(8, 0), w(0, 10), w(2, 50)],
            Some(SensorSize::new(40, 40)),
        )
        .unwrap_err();
        assert!(
            matches!(err, EventError::OutOfBounds { x: 50, y: 10, .. }),
            "{err}"
        );
    }

    #[test]
    fn max_events_splits_vectors() {
        let words = [w(8, 0), w(3, 0), w(4, 0xFFF)];
        let mut bytes = b"% evt 3.0\n".to_vec();
        for x in words {
            bytes.extend_from_slice(&x.to_le_bytes());
        }
        let mut d = super::super::open_bytes(bytes, Format::Evt3, &ReadOptions::default()).unwrap();
        let mut c = Chunk::default();
        assert!(d.decode(5, &mut c).unwrap());
        assert_eq!(c.events.len(), 5);
        assert!(d.decode(5, &mut c).unwrap());
        assert_eq!(c.events.len(), 10);
        assert!(d.decode(5, &mut c).unwrap());
        assert_eq!(c.events.len(), 12);
        assert!(!d.decode(5, &mut c).unwrap());
        let xs: Vec<u16> = c.events.iter().map(|e| e.x).collect();
        assert_eq!(xs, (0..12).collect::<Vec<_>>());
    }
}
