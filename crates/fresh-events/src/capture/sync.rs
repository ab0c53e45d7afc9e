//! Synchronisation primitives of the capture path, swapped for `loom`'s model-checked
//! versions under `--cfg loom` so that the hand-written atomics of [`super::ring`] and
//! [`super::slot`] are checked exhaustively.

#[cfg(loom)]
pub(crate) use loom::sync::Arc;
#[cfg(loom)]
pub(crate) use loom::sync::atomic::{AtomicBool, AtomicU8, AtomicU64, AtomicUsize, Ordering};

#[cfg(not(loom))]
pub(crate) use std::sync::Arc;
#[cfg(not(loom))]
pub(crate) use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU64, AtomicUsize, Ordering};

/// An `UnsafeCell` with loom's closure API (`with`, `with_mut`) in both builds.
#[derive(Debug)]
#[repr(transparent)]
pub(crate) struct Cell<T>(
    #[cfg(loom)] loom::cell::UnsafeCell<T>,
    #[cfg(not(loom))] std::cell::UnsafeCell<T>,
);

impl<T> Cell<T> {
    pub(crate) fn new(value: T) -> Self {
        #[cfg(loom)]
        {
            Self(loom::cell::UnsafeCell::new(value))
        }
        #[cfg(not(loom))]
        {
            Self(std::cell::UnsafeCell::new(value))
        }
    }

    /// Reads through a shared pointer.
    ///
    /// # Safety
    /// No other thread may write the cell during the call.
    #[inline]
    pub(crate) unsafe fn with<R>(&self, f: impl FnOnce(*const T) -> R) -> R {
        #[cfg(loom)]
        {
            self.0.with(f)
        }
        #[cfg(not(loom))]
        {
            f(self.0.get())
        }
    }

    /// Writes through an exclusive pointer.
    ///
    /// # Safety
    /// No other thread may read or write the cell during the call.
    #[inline]
    pub(crate) unsafe fn with_mut<R>(&self, f: impl FnOnce(*mut T) -> R) -> R {
        #[cfg(loom)]
        {
            self.0.with_mut(f)
        }
        #[cfg(not(loom))]
        {
            f(self.0.get())
        }
    }
}

/// Pads (and aligns) a value to 128 bytes so that the producer's and the consumer's
/// indices never share a cache line (128 covers the adjacent-line prefetcher of x86).
#[derive(Debug, Default)]
#[repr(align(128))]
pub(crate) struct Padded<T>(pub(crate) T);

impl<T> std::ops::Deref for Padded<T> {
    type Target = T;
    #[inline]
    fn deref(&self) -> &T {
        &self.0
    }
}

/// Waiting without a lock: spin briefly, then yield, then sleep in growing steps up to
/// `MAX_PARK_US`. Used where one side of a lock-free structure waits for the other; the
/// cap bounds the extra latency a sleeping side adds.
#[derive(Debug, Default)]
pub(crate) struct Backoff {
    step: u32,
}

/// The longest single sleep of a [`Backoff`], in microseconds.
#[cfg(not(loom))]
const MAX_PARK_US: u64 = 500;

impl Backoff {
    pub(crate) fn reset(&mut self) {
        self.step = 0;
    }

    /// Waits a little longer than last time.
    pub(crate) fn wait(&mut self) {
        #[cfg(loom)]
        {
            loom::thread::yield_now();
        }
        #[cfg(not(loom))]
        {
            match self.step {
                0..=5 => {
                    for _ in 0..(1u32 << self.step) {
                        std::hint::spin_loop();
                    }
                }
                6..=9 => std::thread::yield_now(),
                s => {
                    let us = (10u64 << (s - 10).min(6)).min(MAX_PARK_US);
                    std::thread::sleep(std::time::Duration::from_micros(us));
                }
            }
            self.step = self.step.saturating_add(1);
        }
    }
}
