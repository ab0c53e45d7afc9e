//! Event sources: what the frame builder reads events from.
//!
//! The builder works on blocks of at most [`BLOCK`] events. A slice of [`Event`]s hands
//! out its own memory (no copy). [`Columns`] reads four typed, strided columns (time,
//! x, y, polarity) of any integer width: separate arrays, or the fields of a structured
//! array of any layout (packed, padded, other field orders), converting each block into
//! a stack buffer of [`Event`]s that stays in L1 while it is binned.

use crate::error::{EventError, Result};
use crate::event::Event;

/// Events per block of [`EventSource::for_blocks`]: a block's events and pixel indices
/// stay in L1 between the indexing pass and the binning pass.
pub const BLOCK: usize = 512;

/// Something the frame builder can read events from by index, in blocks.
pub trait EventSource: Sync {
    /// Number of events.
    fn len(&self) -> usize;

    /// Whether there are no events.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Timestamp of event `i < len()` in microseconds, as the blocks hold it (a value
    /// that does not fit is flagged by [`EventSource::for_blocks`] and named by
    /// [`EventSource::check`]).
    fn t_us(&self, i: usize) -> i64;

    /// Calls `f(block, unfit)` on consecutive non-empty blocks of at most [`BLOCK`]
    /// events that together are the events `a..b` (`b <= len()`). `unfit` is true when a
    /// value of the block does not fit its [`Event`] field (a negative or too large
    /// coordinate, a time beyond `i64`): the block then holds a wrapped value, and the
    /// caller must not use its result. Without `polarity` the caller does not read `p`,
    /// which a source may then leave at 0.
    fn for_blocks(&self, range: (usize, usize), polarity: bool, f: impl FnMut(&[Event], bool));

    /// Whether every value of event `i < len()` fits its [`Event`] field; the error
    /// names the event and the value.
    fn check(&self, i: usize) -> Result<()>;

    /// Whether [`EventSource::index_block`] is faster than converting a block and
    /// indexing the events.
    fn indexes_directly(&self) -> bool {
        false
    }

    /// For frames without a warp: the pixel index `y·w + x` (at most `w·h − 1`) of the
    /// events `i0..i0 + n` (`n` = the length of `out.idx` and `out.block`, at most
    /// [`BLOCK`], within `len()`) into `out.idx`, and with `polarity` their polarity into
    /// `out.block[k].p` (the rest of `out.block` is unspecified), with the checks of the
    /// block: the time of its last event, an event earlier than the one before it (the
    /// first against `prev`), one outside `size` = `(w, h)`, a value that does not fit.
    fn index_block(
        &self,
        i0: usize,
        prev: i64,
        size: (u32, u32),
        out: IndexOut<'_>,
        polarity: bool,
    ) -> Checks {
        index_converted(self, i0, prev, size, out, polarity)
    }
}

/// [`EventSource::index_block`] by converting the block and indexing its events.
fn index_converted<S: EventSource + ?Sized>(
    src: &S,
    i0: usize,
    prev: i64,
    (w, h): (u32, u32),
    out: IndexOut<'_>,
    polarity: bool,
) -> Checks {
    let n = out.idx.len().min(out.block.len());
    let mut unfit = false;
    src.for_blocks((i0, i0 + n), polarity, |b, u| {
        if let Some(dst) = out.block.get_mut(..b.len()) {
            dst.copy_from_slice(b);
        }
        unfit |= u;
    });
    let mut c = Checks {
        last_t: prev,
        unsorted: false,
        outside: false,
        unfit,
    };
    let last = (w * h).saturating_sub(1);
    for (o, e) in out.idx.iter_mut().zip(out.block.iter()) {
        c.unsorted |= e.t_us < c.last_t;
        c.last_t = e.t_us;
        let (x, y) = (e.x as u32, e.y as u32);
        c.outside |= x >= w || y >= h;
        *o = (y * w + x).min(last);
    }
    c
}

/// Where [`EventSource::index_block`] writes: pixel indices and events (their polarity).
#[derive(Debug)]
pub struct IndexOut<'a> {
    /// One pixel index per event.
    pub idx: &'a mut [u32],
    /// As long as `idx`; only `p` is written.
    pub block: &'a mut [Event],
}

/// The checks of a block of [`EventSource::index_block`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Checks {
    /// Time of the block's last event (`prev` for an empty block).
    pub last_t: i64,
    /// An event is earlier than the one before it.
    pub unsorted: bool,
    /// An event lies outside the frame.
    pub outside: bool,
    /// A value does not fit its [`Event`] field.
    pub unfit: bool,
}

impl EventSource for [Event] {
    #[inline]
    fn len(&self) -> usize {
        <[Event]>::len(self)
    }

    #[inline]
    fn t_us(&self, i: usize) -> i64 {
        self[i].t_us
    }

    #[inline]
    fn for_blocks(&self, (a, b): (usize, usize), _: bool, mut f: impl FnMut(&[Event], bool)) {
        for block in self[a..b].chunks(BLOCK) {
            f(block, false);
        }
    }

    fn check(&self, _i: usize) -> Result<()> {
        Ok(())
    }
}

/// The element type of a [`Column`] (little- or native-endian integers, or NumPy's
/// one-byte bool).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ColumnType {
    /// One byte, 0 = false, anything else true.
    Bool,
    /// `i8`.
    I8,
    /// `u8`.
    U8,
    /// `i16`.
    I16,
    /// `u16`.
    U16,
    /// `i32`.
    I32,
    /// `u32`.
    U32,
    /// `i64`.
    I64,
    /// `u64`.
    U64,
}

impl ColumnType {
    /// Bytes per element.
    pub const fn size(self) -> usize {
        match self {
            ColumnType::Bool | ColumnType::I8 | ColumnType::U8 => 1,
            ColumnType::I16 | ColumnType::U16 => 2,
            ColumnType::I32 | ColumnType::U32 => 4,
            ColumnType::I64 | ColumnType::U64 => 8,
        }
    }

    /// The type of a NumPy dtype `kind` (`b'i'`, `b'u'`, `b'b'`) and item size, or `None`.
    pub fn from_numpy(kind: u8, itemsize: usize) -> Option<Self> {
        Some(match (kind, itemsize) {
            (b'b', 1) => ColumnType::Bool,
            (b'i', 1) => ColumnType::I8,
            (b'u', 1) => ColumnType::U8,
            (b'i', 2) => ColumnType::I16,
            (b'u', 2) => ColumnType::U16,
            (b'i', 4) => ColumnType::I32,
            (b'u', 4) => ColumnType::U32,
            (b'i', 8) => ColumnType::I64,
            (b'u', 8) => ColumnType::U64,
            _ => return None,
        })
    }
}

/// One field of every event: `len` elements of `ty`, element `i` at byte
/// `start + i·stride` of `bytes` (the stride may be negative, zero, or not a multiple
/// of the element size: a field of a packed structured array).
#[derive(Clone, Copy, Debug)]
pub struct Column<'a> {
    bytes: &'a [u8],
    start: usize,
    stride: isize,
    len: usize,
    ty: ColumnType,
}

impl<'a> Column<'a> {
    /// A column over `bytes`; every element must lie inside `bytes`.
    pub fn new(
        bytes: &'a [u8],
        start: usize,
        stride: isize,
        len: usize,
        ty: ColumnType,
    ) -> Result<Self> {
        let fits = |i: usize| -> bool {
            let off = (i as isize)
                .checked_mul(stride)
                .and_then(|o| o.checked_add(start as isize));
            match off {
                Some(o) => o >= 0 && (o as usize).saturating_add(ty.size()) <= bytes.len(),
                None => false,
            }
        };
        // The offsets are affine in `i`: the first and the last element bound them all.
        if len > 0 && !(fits(0) && fits(len - 1)) {
            return Err(EventError::invalid(
                "columns",
                format!(
                    "a column of {len} elements of {ty:?} from byte {start} with stride {stride} \
                     does not fit its {} bytes",
                    bytes.len()
                ),
            ));
        }
        Ok(Self {
            bytes,
            start,
            stride,
            len,
            ty,
        })
    }

    /// A contiguous column of a slice of `u16`, `i64`, … (for tests and Rust callers).
    pub fn from_slice<T: ColumnElement>(values: &'a [T]) -> Self {
        // SAFETY: `T` is one of the plain integer types of `ColumnElement` (no padding,
        // every byte initialised); the byte view covers exactly the slice's memory.
        let bytes = unsafe {
            std::slice::from_raw_parts(values.as_ptr().cast::<u8>(), std::mem::size_of_val(values))
        };
        Self {
            bytes,
            start: 0,
            stride: T::TYPE.size() as isize,
            len: values.len(),
            ty: T::TYPE,
        }
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the column has no elements.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The element type.
    pub fn ty(&self) -> ColumnType {
        self.ty
    }

    /// Element `i` as a `T` whose size is that of the column's type.
    ///
    /// # Safety
    /// `i < self.len` and `size_of::<T>() == self.ty.size()`.
    #[inline(always)]
    unsafe fn read<T: Copy>(&self, i: usize) -> T {
        debug_assert!(i < self.len && std::mem::size_of::<T>() == self.ty.size());
        let off = self.start as isize + i as isize * self.stride;
        // SAFETY: `new` checked that elements 0 and len − 1, and so every element in
        // between, lie inside `bytes`; the caller passes `i < len` and a `T` of the
        // element's size. The read is unaligned: a packed field need not be aligned.
        unsafe { self.bytes.as_ptr().offset(off).cast::<T>().read_unaligned() }
    }

    /// Element `i < len` as an `i128` (every type fits).
    fn value(&self, i: usize) -> i128 {
        // SAFETY: each arm reads the type of the column's size; `i < len` by the callers.
        unsafe {
            match self.ty {
                ColumnType::Bool | ColumnType::U8 => self.read::<u8>(i) as i128,
                ColumnType::I8 => self.read::<i8>(i) as i128,
                ColumnType::I16 => self.read::<i16>(i) as i128,
                ColumnType::U16 => self.read::<u16>(i) as i128,
                ColumnType::I32 => self.read::<i32>(i) as i128,
                ColumnType::U32 => self.read::<u32>(i) as i128,
                ColumnType::I64 => self.read::<i64>(i) as i128,
                ColumnType::U64 => self.read::<u64>(i) as i128,
            }
        }
    }

    /// Writes elements `i0..i0 + out.len()` (`<= len`) into `out` through `put`, which
    /// returns whether a value did not fit; returns whether any did not.
    #[inline(always)]
    fn fill<T: Copy>(
        &self,
        i0: usize,
        out: &mut [Event],
        put: impl Fn(&mut Event, T) -> bool,
    ) -> bool {
        let mut unfit = false;
        for (k, e) in out.iter_mut().enumerate() {
            // SAFETY: `i0 + k < len` (the callers), and `T` has the size of the column's
            // type (the dispatch of `Columns::fill`).
            let v = unsafe { self.read::<T>(i0 + k) };
            unfit |= put(e, v);
        }
        unfit
    }
}

/// A plain integer type that a [`Column`] can view a slice of.
pub trait ColumnElement: Copy + sealed::Sealed {
    /// Its column type.
    const TYPE: ColumnType;
}

mod sealed {
    pub trait Sealed {}
}

macro_rules! column_element {
    ($($t:ty => $v:ident),*) => {$(
        impl sealed::Sealed for $t {}
        impl ColumnElement for $t {
            const TYPE: ColumnType = ColumnType::$v;
        }
    )*};
}
column_element!(i8 => I8, u8 => U8, i16 => I16, u16 => U16, i32 => I32, u32 => U32, i64 => I64, u64 => U64);

/// A value read from a column, converted to the fields of an [`Event`]. Each
/// conversion is a few integer operations without a branch; the range tests vanish
/// where the type cannot leave the range.
trait Convert: Copy {
    /// As a coordinate, and whether it lies outside `0..=65535`.
    fn coord(self) -> (u16, bool);
    /// As microseconds, and whether it lies outside `i64`.
    fn time(self) -> (i64, bool);
    /// As a polarity: 1 (ON) for a value `> 0`, else 0 (OFF), as `make_events`.
    fn on(self) -> u8;
}

macro_rules! convert {
    ($($t:ty),*) => {$(
        impl Convert for $t {
            #[inline(always)]
            #[allow(unused_comparisons)]
            fn coord(self) -> (u16, bool) {
                // `as i128` is exact for every type; the comparisons fold to constants
                // where the type cannot leave the range.
                (self as u16, (self as i128) < 0 || (self as i128) > u16::MAX as i128)
            }
            #[inline(always)]
            fn time(self) -> (i64, bool) {
                (self as i64, (self as i128) > i64::MAX as i128)
            }
            #[inline(always)]
            #[allow(unused_comparisons)]
            fn on(self) -> u8 {
                (self > 0) as u8
            }
        }
    )*};
}
convert!(i8, u8, i16, u16, i32, u32, i64, u64);

/// Runs `$body` with `$T` the Rust type of the column's element type (bool as `u8`).
macro_rules! with_type {
    ($ty:expr, $T:ident => $body:expr) => {
        match $ty {
            ColumnType::Bool | ColumnType::U8 => {
                type $T = u8;
                $body
            }
            ColumnType::I8 => {
                type $T = i8;
                $body
            }
            ColumnType::I16 => {
                type $T = i16;
                $body
            }
            ColumnType::U16 => {
                type $T = u16;
                $body
            }
            ColumnType::I32 => {
                type $T = i32;
                $body
            }
            ColumnType::U32 => {
                type $T = u32;
                $body
            }
            ColumnType::I64 => {
                type $T = i64;
                $body
            }
            ColumnType::U64 => {
                type $T = u64;
                $body
            }
        }
    };
}

// The fused store of `Columns::fill_txy` writes x and y as one 4-byte word.
const _: () = assert!(
    std::mem::offset_of!(Event, x) == 8
        && std::mem::offset_of!(Event, y) == 10
        && std::mem::size_of::<Event>() == 16
);

/// Events as four columns of one length: time (µs), x, y (pixels) and polarity
/// (`> 0` is ON: 0/1, -1/1 or bool).
#[derive(Clone, Copy, Debug)]
pub struct Columns<'a> {
    t: Column<'a>,
    x: Column<'a>,
    y: Column<'a>,
    p: Column<'a>,
}

impl<'a> Columns<'a> {
    /// The events of four columns; they must have one length, and only `p` may be bool.
    pub fn new(t: Column<'a>, x: Column<'a>, y: Column<'a>, p: Column<'a>) -> Result<Self> {
        if t.len != x.len || t.len != y.len || t.len != p.len {
            return Err(EventError::invalid(
                "columns",
                format!(
                    "t, x, y and p must have one length, got {}, {}, {} and {}",
                    t.len, x.len, y.len, p.len
                ),
            ));
        }
        for (name, c) in [("t", &t), ("x", &x), ("y", &y)] {
            if c.ty == ColumnType::Bool {
                return Err(EventError::invalid(
                    "columns",
                    format!("{name} must be integers, got bool"),
                ));
            }
        }
        Ok(Self { t, x, y, p })
    }

    /// Converts events `i0..i0 + out.len()` (`<= len`) into `out` (`p` only with
    /// `polarity`); whether a value did not fit. Loops over the columns' own types: t, x
    /// and y in one pass when x and y have one type (as in every library's layout), else
    /// one pass per column; then p. Not inlined: one copy serves every binning mode.
    #[inline(never)]
    fn fill(&self, i0: usize, out: &mut [Event], polarity: bool) -> bool {
        let mut unfit;
        if self.x.ty == self.y.ty {
            unfit = with_type!(self.t.ty, T => with_type!(self.x.ty, C => {
                self.fill_txy::<T, C>(i0, out)
            }));
        } else {
            unfit = with_type!(self.t.ty, T => self.t.fill(i0, out, |e, v: T| {
                let (t, bad) = v.time();
                e.t_us = t;
                bad
            }));
            unfit |= with_type!(self.x.ty, T => self.x.fill(i0, out, |e, v: T| {
                let (x, bad) = v.coord();
                e.x = x;
                bad
            }));
            unfit |= with_type!(self.y.ty, T => self.y.fill(i0, out, |e, v: T| {
                let (y, bad) = v.coord();
                e.y = y;
                bad
            }));
        }
        if polarity {
            with_type!(self.p.ty, T => self.p.fill(i0, out, |e, v: T| {
                e.p = v.on();
                false
            }));
        }
        unfit
    }

    /// t, and x and y of one type, in one pass; x and y stored together.
    #[inline(always)]
    fn fill_txy<T: Convert, C: Convert>(&self, i0: usize, out: &mut [Event]) -> bool {
        let mut unfit = false;
        for (k, e) in out.iter_mut().enumerate() {
            // SAFETY: `i0 + k < i0 + out.len() <= len`; `T` is the type of the t column
            // and `C` that of both x and y (the caller's dispatch).
            let (t, x, y) = unsafe {
                (
                    self.t.read::<T>(i0 + k),
                    self.x.read::<C>(i0 + k),
                    self.y.read::<C>(i0 + k),
                )
            };
            let ((t, bt), (x, bx), (y, by)) = (t.time(), x.coord(), y.coord());
            unfit |= bt | bx | by;
            e.t_us = t;
            let [x0, x1] = x.to_ne_bytes();
            let [y0, y1] = y.to_ne_bytes();
            let word = u32::from_ne_bytes([x0, x1, y0, y1]);
            // SAFETY: bytes 8..12 of an `Event` are x and y (the assertion above), plain
            // integers that `word` holds in memory order; the pointer comes from
            // `&mut Event`, so it may write any of its 16 bytes.
            unsafe {
                (e as *mut Event)
                    .cast::<u8>()
                    .add(8)
                    .cast::<u32>()
                    .write_unaligned(word);
            }
        }
        unfit
    }
}

impl Columns<'_> {
    /// [`EventSource::index_block`] of columns with x and y of one type `C` and t of
    /// type `T`: one pass that reads the three columns and writes the indices, as the
    /// slice's indexing does after reading the events.
    #[inline(always)]
    fn index_txy<T: Convert, C: Convert>(
        &self,
        i0: usize,
        prev: i64,
        (w, h): (u32, u32),
        idx: &mut [u32],
    ) -> Checks {
        let last = (w * h).saturating_sub(1);
        let (mut prev, mut unsorted, mut outside, mut unfit) = (prev, 0u8, 0u8, 0u8);
        for (k, o) in idx.iter_mut().enumerate() {
            // SAFETY: `i0 + k < i0 + idx.len() <= len` (the callers); `T` is the type of
            // the t column and `C` that of both x and y (the dispatch of `index_block`).
            let (t, x, y) = unsafe {
                (
                    self.t.read::<T>(i0 + k),
                    self.x.read::<C>(i0 + k),
                    self.y.read::<C>(i0 + k),
                )
            };
            let ((t, bt), (x, bx), (y, by)) = (t.time(), x.coord(), y.coord());
            unfit |= (bt | bx | by) as u8;
            unsorted |= (t < prev) as u8;
            prev = t;
            let (x, y) = (x as u32, y as u32);
            outside |= ((x >= w) | (y >= h)) as u8;
            *o = (y * w + x).min(last);
        }
        Checks {
            last_t: prev,
            unsorted: unsorted != 0,
            outside: outside != 0,
            unfit: unfit != 0,
        }
    }

    /// [`EventSource::index_block`] of columns with x and y of one type.
    #[inline(never)]
    fn index_same_xy(
        &self,
        i0: usize,
        prev: i64,
        size: (u32, u32),
        out: IndexOut<'_>,
        polarity: bool,
    ) -> Checks {
        let n = out
            .idx
            .len()
            .min(out.block.len())
            .min(self.t.len - i0.min(self.t.len));
        let c = with_type!(self.t.ty, T => with_type!(self.x.ty, C => {
            self.index_txy::<T, C>(i0, prev, size, &mut out.idx[..n])
        }));
        if polarity {
            with_type!(self.p.ty, T => self.p.fill(i0, &mut out.block[..n], |e, v: T| {
                e.p = v.on();
                false
            }));
        }
        c
    }
}

impl EventSource for Columns<'_> {
    fn len(&self) -> usize {
        self.t.len
    }

    fn indexes_directly(&self) -> bool {
        self.x.ty == self.y.ty
    }

    fn index_block(
        &self,
        i0: usize,
        prev: i64,
        size: (u32, u32),
        out: IndexOut<'_>,
        polarity: bool,
    ) -> Checks {
        if self.x.ty == self.y.ty {
            self.index_same_xy(i0, prev, size, out, polarity)
        } else {
            index_converted(self, i0, prev, size, out, polarity)
        }
    }

    fn t_us(&self, i: usize) -> i64 {
        self.t.value(i) as i64
    }

    fn for_blocks(
        &self,
        (a, b): (usize, usize),
        polarity: bool,
        mut f: impl FnMut(&[Event], bool),
    ) {
        let b = b.min(self.len());
        let mut buf = [Event::default(); BLOCK];
        let mut i = a;
        while i < b {
            let n = (b - i).min(BLOCK);
            let block = &mut buf[..n];
            let unfit = self.fill(i, block, polarity);
            f(block, unfit);
            i += n;
        }
    }

    fn check(&self, i: usize) -> Result<()> {
        let t = self.t.value(i);
        if i64::try_from(t).is_err() {
            return Err(EventError::invalid(
                "t",
                format!("must fit int64 microseconds: event {i} has t = {t}"),
            ));
        }
        for (name, c) in [("x", &self.x), ("y", &self.y)] {
            let v = c.value(i);
            if u16::try_from(v).is_err() {
                return Err(EventError::invalid(
                    if name == "x" { "x" } else { "y" },
                    format!("must lie in [0, 65535]: event {i} has {name} = {v}"),
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn collect<S: EventSource + ?Sized>(s: &S) -> (Vec<Event>, bool) {
        let mut out = Vec::new();
        let mut unfit = false;
        s.for_blocks((0, s.len()), true, |b, u| {
            assert!(!b.is_empty() && b.len() <= BLOCK);
            out.extend_from_slice(b);
            unfit |= u;
        });
        (out, unfit)
    }

    #[test]
    fn columns_convert_like_make_events() {
        let t = [0i32, 5, 9];
        let x = [0u8, 7, 255];
        let y = [3i64, 65535, 0];
        let p = [-1i8, 1, 0];
        let c = Columns::new(
            Column::from_slice(&t),
            Column::from_slice(&x),
            Column::from_slice(&y),
            Column::from_slice(&p),
        )
        .unwrap();
        let (ev, unfit) = collect(&c);
        assert!(!unfit);
        assert_eq!(
            ev,
            vec![
                Event::new(0, 0, 3, 0),
                Event::new(5, 7, 65535, 1),
                Event::new(9, 255, 0, 0)
            ]
        );
        assert_eq!(c.t_us(2), 9);
    }

    #[test]
    fn unfit_values_are_flagged_and_named() {
        let t = [0u64, u64::MAX];
        let x = [-1i32, 70000];
        let y = [0u16, 0];
        let p = [1u8, 0];
        let c = Columns::new(
            Column::from_slice(&t),
            Column::from_slice(&x),
            Column::from_slice(&y),
            Column::from_slice(&p),
        )
        .unwrap();
        assert!(collect(&c).1);
        let e = c.check(0).unwrap_err().to_string();
        assert!(e.contains("event 0 has x = -1"), "{e}");
        let e = c.check(1).unwrap_err().to_string();
        assert!(e.contains("event 1 has t = 18446744073709551615"), "{e}");
    }

    #[test]
    fn strided_packed_and_negative_strides_read_the_right_bytes() {
        // A packed 13-byte record: t i64 @0, x u16 @8, y u16 @10, p u8 @12.
        let n = 1300usize;
        let mut bytes = vec![0u8; n * 13];
        for i in 0..n {
            let r = &mut bytes[i * 13..(i + 1) * 13];
            r[..8].copy_from_slice(&(i as i64 * 3).to_le_bytes());
            r[8..10].copy_from_slice(&((i % 800) as u16).to_le_bytes());
            r[10..12].copy_from_slice(&((i % 720) as u16).to_le_bytes());
            r[12] = (i % 2) as u8;
        }
        let col = |start, ty| Column::new(&bytes, start, 13, n, ty).unwrap();
        let c = Columns::new(
            col(0, ColumnType::I64),
            col(8, ColumnType::U16),
            col(10, ColumnType::U16),
            col(12, ColumnType::Bool),
        )
        .unwrap();
        let (ev, unfit) = collect(&c);
        assert!(!unfit);
        for (i, e) in ev.iter().enumerate() {
            assert_eq!(
                *e,
                Event::new(
                    i as i64 * 3,
                    (i % 800) as u16,
                    (i % 720) as u16,
                    (i % 2) as u8
                )
            );
        }
        // Reversed x: element i is the record n - 1 - i.
        let rev = Column::new(&bytes, (n - 1) * 13 + 8, -13, n, ColumnType::U16).unwrap();
        assert_eq!(rev.value(0), ((n - 1) % 800) as i128);
        // A column that leaves its bytes is refused.
        assert!(Column::new(&bytes, 8, 13, n + 1, ColumnType::U16).is_err());
        assert!(Column::new(&bytes, 0, -13, 2, ColumnType::U16).is_err());
        assert!(Column::new(&bytes, 12 + 13 * (n - 1), 13, 1, ColumnType::U16).is_err());
    }

    #[test]
    fn lengths_and_types_are_checked() {
        let a = [0i64, 1];
        let b = [0u16];
        let e = Columns::new(
            Column::from_slice(&a),
            Column::from_slice(&b),
            Column::from_slice(&b),
            Column::from_slice(&b),
        )
        .unwrap_err();
        assert!(e.to_string().contains("one length"), "{e}");
        let f = [1u8, 0];
        let bool_x = Column::new(&f, 0, 1, 2, ColumnType::Bool).unwrap();
        let e = Columns::new(
            Column::from_slice(&a),
            bool_x,
            Column::from_slice(&a),
            Column::from_slice(&a),
        )
        .unwrap_err();
        assert!(e.to_string().contains("x must be integers"), "{e}");
    }
}
