//! A latest-value slot (triple buffer): one writer that never waits, one reader that
//! always gets the newest complete value.
//!
//! Three cells; the writer owns one (`back`), the reader owns one (`front`) and the third
//! (`middle`) is shared through one atomic byte holding its index and a "fresh" bit. The
//! writer fills its own cell and swaps it into the middle (`AcqRel`); the reader, when the
//! fresh bit is set, swaps its cell for the middle one (`AcqRel`). Neither ever touches the
//! other's cell, so a value is never read while it is written: a torn frame is impossible
//! by construction, and the writer's cost is one swap, whatever the reader does.
//!
//! The capture path stores `Arc<RgbFrame>` values: the pixels are written once by the
//! camera callback, and readers share them without copying.

use super::sync::{Arc, AtomicU8, Cell, Ordering};

const INDEX: u8 = 0b11;
const FRESH: u8 = 0b100;

struct Shared<T> {
    cells: [Cell<Option<T>>; 3],
    middle: AtomicU8,
}

// SAFETY: each cell is accessed by at most one side at a time (module doc): the writer
// only touches `back`, the reader only `front`, and ownership of a cell moves between
// them only through the `AcqRel` swaps of `middle`.
unsafe impl<T: Send> Sync for Shared<T> {}
// SAFETY: the cells own plain `T: Send` values.
unsafe impl<T: Send> Send for Shared<T> {}

/// Creates an empty slot.
pub fn slot<T: Send>() -> (Writer<T>, Reader<T>) {
    let shared = Arc::new(Shared {
        cells: [Cell::new(None), Cell::new(None), Cell::new(None)],
        middle: AtomicU8::new(1),
    });
    (
        Writer {
            shared: shared.clone(),
            back: 0,
        },
        Reader { shared, front: 2 },
    )
}

/// The writing end. `publish` never waits.
pub struct Writer<T> {
    shared: Arc<Shared<T>>,
    back: u8,
}

impl<T> std::fmt::Debug for Writer<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("slot::Writer").finish_non_exhaustive()
    }
}

impl<T: Send> Writer<T> {
    /// Makes `value` the newest value. The value it replaces in the writer's cell (two
    /// publications old) is dropped here, on the writer's thread.
    pub fn publish(&mut self, value: T) {
        let cell = &self.shared.cells[self.back as usize];
        // SAFETY: `back` is owned by the writer: the reader never holds it.
        unsafe { cell.with_mut(|p| *p = Some(value)) };
        let old = self.shared.middle.swap(self.back | FRESH, Ordering::AcqRel);
        self.back = old & INDEX;
    }
}

/// The reading end.
pub struct Reader<T> {
    shared: Arc<Shared<T>>,
    front: u8,
}

impl<T> std::fmt::Debug for Reader<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("slot::Reader").finish_non_exhaustive()
    }
}

impl<T: Send + Clone> Reader<T> {
    /// The newest value, if anything was ever published, and whether it is new since the
    /// last call.
    pub fn latest(&mut self) -> (Option<T>, bool) {
        let fresh = self.shared.middle.load(Ordering::Relaxed) & FRESH != 0;
        if fresh {
            let old = self.shared.middle.swap(self.front, Ordering::AcqRel);
            self.front = old & INDEX;
        }
        let cell = &self.shared.cells[self.front as usize];
        // SAFETY: `front` is owned by the reader: the writer never holds it.
        (unsafe { cell.with(|p| (*p).clone()) }, fresh)
    }

    /// The newest value only if it is new since the last call.
    pub fn take_new(&mut self) -> Option<T> {
        match self.latest() {
            (v, true) => v,
            _ => None,
        }
    }
}

#[cfg(all(test, not(loom)))]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn newest_value_wins() {
        let (mut w, mut r) = slot::<u32>();
        assert_eq!(r.latest(), (None, false));
        w.publish(1);
        w.publish(2);
        w.publish(3);
        assert_eq!(r.latest(), (Some(3), true));
        assert_eq!(r.latest(), (Some(3), false));
        assert_eq!(r.take_new(), None);
        w.publish(4);
        assert_eq!(r.take_new(), Some(4));
    }

    /// A writer publishing frames whose every pixel equals the sequence number, as fast as
    /// it can; the reader asserts each frame it sees is uniform and that sequence numbers
    /// never go backwards.
    #[test]
    fn frames_are_never_torn() {
        let (mut w, mut r) = slot::<std::sync::Arc<Vec<u32>>>();
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let s2 = stop.clone();
        let h = std::thread::spawn(move || {
            let mut seq = 0u32;
            while !s2.load(std::sync::atomic::Ordering::Relaxed) {
                seq += 1;
                w.publish(std::sync::Arc::new(vec![seq; 4096]));
            }
            seq
        });
        let t = std::time::Instant::now();
        let (mut last, mut seen) = (0u32, 0u64);
        while t.elapsed() < std::time::Duration::from_millis(300) {
            if let (Some(f), _) = r.latest() {
                let v = f[0];
                assert!(f.iter().all(|&p| p == v), "torn frame at seq {v}");
                assert!(v >= last, "went backwards: {v} after {last}");
                last = v;
                seen += 1;
            }
        }
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        let written = h.join().unwrap();
        assert!(seen > 0 && written > 0);
    }
}

/// Model checks: `make loom` (`RUSTFLAGS="--cfg loom" LOOM_MAX_PREEMPTIONS=2 cargo test
/// -p fresh-events --release --lib capture::`, run by CI).
#[cfg(all(test, loom))]
#[allow(clippy::unwrap_used)]
mod loom_tests {
    use super::*;

    /// Values are pairs `(seq, seq)` written as two separate fields: a reader seeing a
    /// mismatched pair would mean a torn read (loom also reports the data race itself).
    #[test]
    fn no_torn_value_and_monotonic() {
        loom::model(|| {
            let (mut w, mut r) = slot::<(u32, u32)>();
            let h = loom::thread::spawn(move || {
                for s in 1..=3u32 {
                    w.publish((s, s));
                }
            });
            let mut last = 0;
            for _ in 0..3 {
                if let (Some((a, b)), _) = r.latest() {
                    assert_eq!(a, b);
                    assert!(a >= last);
                    last = a;
                }
            }
            h.join().unwrap();
            let (v, _) = r.latest();
            assert_eq!(
                v,
                Some((3, 3)),
                "after the writer is done the newest value is seen"
            );
        });
    }
}
