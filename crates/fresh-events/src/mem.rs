//! Large output buffers: event arrays and frame stacks of hundreds of megabytes.
//!
//! Fresh anonymous memory costs one page fault per page on first write. With 4 KiB pages
//! a 500 MB event array takes 120,000 faults, and on these VMs that costs more than the
//! work that fills it (measured: 55 % of an EVT2 read was the kernel's fault path). Both
//! kinds of buffer are marked for transparent huge pages ([`zeroed`],
//! [`reserve_geometric`]), so that each 2 MiB costs one fault instead of 512, and a
//! decoded event array (written front to back by one thread) also gets its pages mapped
//! by a second thread ahead of the decoder ([`prefault_while`]), so that what faults
//! remain overlap the decoding.
//!
//! Measured on a 2-core AMD EPYC VM (20 M events, a new process per read, the first and
//! the best of three reads in it): EVT2 100–307 / 345–520 M events/s with huge pages
//! against 113–141 / 143–160 with 4 KiB pages and the prefault thread alone. The first
//! huge pages a process touches can be slow (the VM backs freshly reported 2 MiB blocks
//! lazily: 105–450 ms for the first 320 MB, then 30 ms against 190–250 ms with 4 KiB
//! pages every time). An Intel Xeon VM measured before showed the slow first use
//! without the gain after it (4 KiB pages with the prefault thread were faster there),
//! and benches/README keeps a table per machine.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

/// Buffers below this size are left to the allocator as they are.
const HUGE_MIN_BYTES: usize = 4 << 20;

/// A zeroed buffer of `n` elements. Large buffers come from `calloc` (untouched, lazily
/// zeroed pages) and are marked for huge pages before anything touches them.
pub(crate) fn zeroed<T: Clone + Default>(n: usize) -> Vec<T> {
    let v = vec![T::default(); n];
    advise_huge(v.as_ptr().cast(), std::mem::size_of_val(v.as_slice()));
    v
}

/// Makes room for at least `additional` more elements, growing geometrically. A buffer
/// of at least [`HUGE_MIN_BYTES`] is marked for huge pages, and grows into a new buffer
/// (the elements copied) instead of by `realloc`: glibc moves a large block with
/// `mremap`, which splits its huge pages into 4 KiB ones (measured: an EVT3 read whose
/// size estimate fell short ran at 34–54 M events/s instead of 111–174).
pub(crate) fn reserve_geometric<T: Copy>(v: &mut Vec<T>, additional: usize) {
    if v.capacity() - v.len() >= additional {
        return;
    }
    let wanted = v.len().saturating_add(additional).max(v.capacity() * 2);
    let bytes = wanted.saturating_mul(std::mem::size_of::<T>());
    if bytes < HUGE_MIN_BYTES {
        v.reserve_exact(wanted - v.len());
        return;
    }
    let mut grown: Vec<T> = Vec::new();
    if grown.try_reserve_exact(wanted).is_err() {
        // no room for a second buffer: grow in place (and abort, as any allocation,
        // when even that fails)
        v.reserve_exact(wanted - v.len());
        return;
    }
    advise_huge(grown.as_ptr().cast(), bytes);
    grown.extend_from_slice(v);
    *v = grown;
}

/// Gives back the spare capacity of `v` when it is large (at least [`HUGE_MIN_BYTES`]
/// and a sixteenth of the buffer): what a generous first reservation left unused.
pub(crate) fn shrink_spare<T>(v: &mut Vec<T>) {
    let spare = (v.capacity() - v.len()).saturating_mul(std::mem::size_of::<T>());
    let whole = v.capacity().saturating_mul(std::mem::size_of::<T>());
    if spare >= HUGE_MIN_BYTES && spare >= whole / 16 {
        v.shrink_to_fit();
    }
}

/// Part of a buffer as an address range. It borrows nothing, so that the buffer's owner
/// can go on filling the buffer while another thread prefaults the range.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Pages {
    start: usize,
    bytes: usize,
}

impl Pages {
    /// The spare capacity of `v` (where its next elements will be written).
    pub(crate) fn spare<T>(v: &mut Vec<T>) -> Self {
        let spare = v.spare_capacity_mut();
        Self {
            start: spare.as_ptr() as usize,
            bytes: std::mem::size_of_val(spare),
        }
    }
}

/// How far the producer of [`prefault_while`] has written into its pages, so that the
/// prefault thread stays a bounded distance ahead: a reservation larger than what gets
/// written is then never faulted in beyond that distance.
#[derive(Debug, Default)]
pub(crate) struct Progress {
    written_bytes: AtomicUsize,
    stop: AtomicBool,
}

impl Progress {
    /// The producer has written `bytes` from the start of the pages.
    pub(crate) fn wrote(&self, bytes: usize) {
        self.written_bytes.store(bytes, Ordering::Relaxed);
    }

    /// The producer no longer writes into these pages (it finished, or its buffer moved).
    pub(crate) fn stop(&self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

/// How far ahead of the producer the prefault thread maps pages: it must start well
/// ahead, because decoding outruns page faulting (measured on EVT2: 64 MB gave 130–155
/// M events/s, 256 MB 180–200); what an over-estimated reservation can waste is bounded
/// by this.
const PREFAULT_LEAD_BYTES: usize = 256 << 20;

/// Runs `fill` while another thread faults in `pages` ahead of it
/// (`MADV_POPULATE_WRITE`, which maps zeroed pages and never changes the contents of a
/// mapped one), so that the kernel's page-fault work overlaps the producer's instead of
/// adding to it. `fill` reports its progress (and a move of its buffer) through the
/// [`Progress`] it gets. Small regions, one-core machines and systems without the advice
/// just run `fill`.
pub(crate) fn prefault_while<R>(pages: Pages, fill: impl FnOnce(&Progress) -> R) -> R {
    let progress = Progress::default();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    if pages.bytes < PREFAULT_MIN_BYTES || cores < 2 || !cfg!(target_os = "linux") {
        return fill(&progress);
    }
    std::thread::scope(|s| {
        s.spawn(|| populate(pages, &progress));
        let r = fill(&progress);
        progress.stop();
        r
    })
}

/// Buffers below this size are not worth a prefault thread.
const PREFAULT_MIN_BYTES: usize = 16 << 20;

#[cfg(target_os = "linux")]
fn populate(pages: Pages, progress: &Progress) {
    const PAGE: usize = 4096;
    const STEP: usize = 2 << 20;
    let mut at = pages.start.next_multiple_of(PAGE);
    let end = (pages.start + pages.bytes) & !(PAGE - 1);
    while at < end && !progress.stop.load(Ordering::Relaxed) {
        let limit = pages.start
            + progress
                .written_bytes
                .load(Ordering::Relaxed)
                .saturating_add(PREFAULT_LEAD_BYTES);
        if at >= limit {
            std::thread::sleep(std::time::Duration::from_micros(50));
            continue;
        }
        let len = STEP.min(end - at).min(limit - at).next_multiple_of(PAGE);
        let len = len.min(end - at);
        // SAFETY: the range is page-aligned and lies in the spare capacity of a live
        // allocation (the producer stops us before its buffer moves).
        // MADV_POPULATE_WRITE only maps pages (zero pages where none were present) and
        // never changes the contents of a mapped page, so it cannot disturb what the
        // producer writes; on failure (an old kernel) the loop ends.
        let rc = unsafe { libc::madvise(at as *mut libc::c_void, len, libc::MADV_POPULATE_WRITE) };
        if rc != 0 {
            return;
        }
        at += len;
    }
}

#[cfg(not(target_os = "linux"))]
fn populate(_pages: Pages, _progress: &Progress) {}

#[cfg(target_os = "linux")]
fn advise_huge(ptr: *const u8, bytes: usize) {
    const PAGE: usize = 4096;
    if bytes < HUGE_MIN_BYTES {
        return;
    }
    let start = ptr as usize;
    let aligned = start.next_multiple_of(PAGE);
    let end = (start + bytes) & !(PAGE - 1);
    if end > aligned {
        // SAFETY: the range lies inside one live allocation and is page-aligned;
        // MADV_HUGEPAGE is a hint that changes no contents, and its failure (a kernel
        // without THP) is harmless and ignored.
        unsafe {
            libc::madvise(
                aligned as *mut libc::c_void,
                end - aligned,
                libc::MADV_HUGEPAGE,
            );
        }
    }
}

#[cfg(not(target_os = "linux"))]
fn advise_huge(_ptr: *const u8, _bytes: usize) {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zeroed_is_zero_and_sized() {
        let v: Vec<u16> = zeroed(5 << 20);
        assert_eq!(v.len(), 5 << 20);
        assert!(v.iter().all(|&x| x == 0));
    }

    #[test]
    fn reserve_grows_geometrically_and_keeps_contents() {
        let mut v: Vec<u64> = (0..1000).collect();
        reserve_geometric(&mut v, 1 << 20);
        assert!(v.capacity() >= 1000 + (1 << 20));
        let cap = v.capacity();
        reserve_geometric(&mut v, 10);
        assert_eq!(v.capacity(), cap, "enough room: no reallocation");
        v.resize(cap, 7);
        reserve_geometric(&mut v, 1);
        assert!(v.capacity() >= 2 * cap);
        assert!(v[..1000].iter().copied().eq(0..1000));
    }

    #[test]
    fn shrink_gives_back_a_large_spare_and_keeps_contents() {
        let mut v: Vec<u64> = Vec::with_capacity(4 << 20);
        v.extend(0..(1 << 20));
        shrink_spare(&mut v);
        assert_eq!(v.capacity(), 1 << 20);
        assert!(v.iter().copied().eq(0..(1 << 20)));
        // a small spare stays
        let mut w: Vec<u64> = Vec::with_capacity(1000);
        w.push(1);
        shrink_spare(&mut w);
        assert_eq!(w.capacity(), 1000);
    }

    #[test]
    fn prefault_never_disturbs_what_the_filler_writes() {
        let n = 12 << 20; // 96 MB of u64: well above the prefault threshold
        let mut v: Vec<u64> = Vec::with_capacity(n);
        let pages = Pages::spare(&mut v);
        let filled = prefault_while(pages, |progress| {
            for part in 0..12u64 {
                v.extend(
                    (part << 20..(part + 1) << 20).map(|i| i.wrapping_mul(0x9E37_79B9_7F4A_7C15)),
                );
                progress.wrote(v.len() * 8);
            }
            v.len()
        });
        assert_eq!(filled, n);
        assert!(
            v.iter()
                .enumerate()
                .all(|(i, &x)| x == (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15))
        );
    }
}
