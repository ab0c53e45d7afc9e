//! A bounded lock-free single-producer/single-consumer ring of [`Event`]s with batch
//! push and pop.
//!
//! Why not `rtrb` or `crossbeam::ArrayQueue`: `ArrayQueue` is MPMC and moves one element
//! per CAS, far too slow for packets of thousands of events; `rtrb` has batch chunks and
//! is about as fast (see `benches/benches/capture.rs`), but the capture path also needs
//! the full-buffer policy (block or drop-newest with a counter), the produced/dropped
//! counters and the close/disconnect flags next to the indices, readable from both
//! sides. That is a few dozen lines on top of a Lamport ring, so the ring is written
//! here and model-checked with `loom` (tests at the end of this file).
//!
//! Protocol: `tail` (events accepted, written by the producer only) and `head` (events
//! consumed, written by the consumer only) grow without bound (`usize`, wrapping
//! arithmetic); slot `i & mask` holds event `i`. The producer writes slots
//! `tail..tail+n` (all free because `tail + n − head ≤ capacity`) and then publishes
//! them with a `Release` store of `tail`; the consumer `Acquire`-loads `tail`, copies
//! the slots out and frees them with a `Release` store of `head`, which the producer
//! `Acquire`-loads before reusing them. Each side caches the other's index and reloads
//! it only when the cached value says the ring is full (empty).

use super::error::CaptureError;
use super::sync::{Arc, AtomicBool, AtomicU64, AtomicUsize, Backoff, Cell, Ordering, Padded};
use crate::event::Event;

/// What the producer does when the ring has no room for a whole batch.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum FullPolicy {
    /// Wait until the consumer frees room: nothing is dropped, the producer (the camera
    /// callback) is slowed down instead.
    #[default]
    Block,
    /// Accept what fits and drop the rest of the batch (the newest events), counting
    /// every dropped event.
    DropNewest,
}

/// Counter snapshot of a ring.
///
/// Exact once the producer closed and the consumer drained the ring:
/// `produced == consumed + dropped`. While both run, the three are read one after the
/// other and may be a batch apart.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RingCounters {
    /// Events handed to `push` (accepted or dropped).
    pub produced: u64,
    /// Events the consumer has popped.
    pub consumed: u64,
    /// Events dropped because the ring was full (drop policy) or the consumer was gone.
    pub dropped: u64,
    /// Events in the ring now (accepted, not yet popped).
    pub queued: u64,
}

struct Ring {
    slots: Box<[Cell<Event>]>,
    mask: usize,
    /// Events accepted; written by the producer.
    tail: Padded<AtomicUsize>,
    /// Events consumed; written by the consumer.
    head: Padded<AtomicUsize>,
    /// Events offered to `push`; written by the producer.
    produced: Padded<AtomicU64>,
    /// Events dropped; written by the producer.
    dropped: AtomicU64,
    /// The producer is finished (closed or dropped).
    closed: AtomicBool,
    /// The consumer is gone (dropped).
    consumer_gone: AtomicBool,
}

// SAFETY: slots are only accessed under the head/tail protocol described in the module
// doc: a slot is written by the producer only while it is free and read by the consumer
// only after it was published, so no slot is accessed by both sides at once.
unsafe impl Sync for Ring {}
// SAFETY: `Event` is `Copy + Send`; the ring owns plain data.
unsafe impl Send for Ring {}

impl std::fmt::Debug for Ring {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ring")
            .field("capacity", &self.slots.len())
            .field("counters", &self.counters())
            .finish_non_exhaustive()
    }
}

impl Ring {
    fn counters(&self) -> RingCounters {
        // Consumer position first: then `consumed <= accepted` in the snapshot.
        let consumed = self.head.load(Ordering::Acquire) as u64;
        let accepted = self.tail.load(Ordering::Acquire) as u64;
        let dropped = self.dropped.load(Ordering::Acquire);
        let produced = self.produced.load(Ordering::Acquire);
        RingCounters {
            produced: produced.max(accepted + dropped),
            consumed,
            dropped,
            queued: accepted.saturating_sub(consumed),
        }
    }

    /// Copies `src` into the slots of events `start..start + src.len()`.
    ///
    /// # Safety
    /// Those slots must be free (not readable by the consumer) and `src.len()` at most
    /// the capacity.
    #[inline]
    unsafe fn write(&self, start: usize, src: &[Event]) {
        let cap = self.slots.len();
        let i = start & self.mask;
        let first = src.len().min(cap - i);
        #[cfg(not(loom))]
        {
            let base = self.slots.as_ptr() as *mut Event;
            // SAFETY: `Cell<Event>` is `repr(transparent)`-equivalent over
            // `UnsafeCell<Event>`, which has `Event`'s layout; the two ranges lie inside
            // the slot array and are free per the caller's contract.
            unsafe {
                std::ptr::copy_nonoverlapping(src.as_ptr(), base.add(i), first);
                std::ptr::copy_nonoverlapping(src.as_ptr().add(first), base, src.len() - first);
            }
        }
        #[cfg(loom)]
        for (k, e) in src.iter().enumerate() {
            let slot = &self.slots[(i + k) & self.mask];
            // SAFETY: the slot is free per the caller's contract.
            unsafe { slot.with_mut(|p| *p = *e) };
        }
        let _ = first;
    }

    /// Appends the events `start..start + n` to `out`.
    ///
    /// # Safety
    /// Those slots must be published and not yet freed.
    #[inline]
    unsafe fn read(&self, start: usize, n: usize, out: &mut Vec<Event>) {
        let cap = self.slots.len();
        let i = start & self.mask;
        let first = n.min(cap - i);
        #[cfg(not(loom))]
        {
            let base = self.slots.as_ptr() as *const Event;
            // SAFETY: as in `write`; the producer does not touch published slots.
            unsafe {
                out.extend_from_slice(std::slice::from_raw_parts(base.add(i), first));
                out.extend_from_slice(std::slice::from_raw_parts(base, n - first));
            }
        }
        #[cfg(loom)]
        for k in 0..n {
            let slot = &self.slots[(i + k) & self.mask];
            // SAFETY: the slot is published per the caller's contract.
            out.push(unsafe { slot.with(|p| *p) });
        }
        let _ = first;
    }
}

/// Creates a ring of at least `capacity` events (rounded up to a power of two, ≥ 2).
pub fn ring(capacity: usize, policy: FullPolicy) -> Result<(Producer, Consumer), CaptureError> {
    if capacity == 0 || capacity > (1 << 31) {
        return Err(CaptureError::config(
            "ring_capacity",
            format!("must be between 1 and 2^31 events, got {capacity}"),
        ));
    }
    let cap = capacity.next_power_of_two().max(2);
    let slots: Box<[Cell<Event>]> = (0..cap).map(|_| Cell::new(Event::default())).collect();
    let ring = Arc::new(Ring {
        slots,
        mask: cap - 1,
        tail: Padded(AtomicUsize::new(0)),
        head: Padded(AtomicUsize::new(0)),
        produced: Padded(AtomicU64::new(0)),
        dropped: AtomicU64::new(0),
        closed: AtomicBool::new(false),
        consumer_gone: AtomicBool::new(false),
    });
    Ok((
        Producer {
            ring: ring.clone(),
            tail: 0,
            cached_head: 0,
            produced: 0,
            dropped: 0,
            policy,
        },
        Consumer {
            ring,
            head: 0,
            cached_tail: 0,
        },
    ))
}

/// What one `push` did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PushOutcome {
    /// Events now in the ring.
    pub accepted: usize,
    /// Events dropped (drop policy, ring full).
    pub dropped: usize,
}

/// The writing end of a ring. Dropping it closes the ring.
#[derive(Debug)]
pub struct Producer {
    ring: Arc<Ring>,
    tail: usize,
    cached_head: usize,
    produced: u64,
    dropped: u64,
    policy: FullPolicy,
}

impl Producer {
    /// Ring capacity in events.
    pub fn capacity(&self) -> usize {
        self.ring.slots.len()
    }

    /// The full-buffer policy.
    pub fn policy(&self) -> FullPolicy {
        self.policy
    }

    /// Pushes a batch. With [`FullPolicy::Block`] it waits for room (returning
    /// [`CaptureError::Disconnected`] if the consumer goes away meanwhile, the rest of the
    /// batch counted as dropped); with [`FullPolicy::DropNewest`] it never waits.
    pub fn push(&mut self, events: &[Event]) -> Result<PushOutcome, CaptureError> {
        self.push_or_give_up(events, &mut || false)
    }

    /// [`Producer::push`], except that with [`FullPolicy::Block`] the wait for room ends
    /// as soon as `give_up()` says so, with [`CaptureError::WouldDeadlock`]: the events
    /// not yet written are not taken (not produced, not dropped).
    pub fn push_or_give_up(
        &mut self,
        events: &[Event],
        give_up: &mut dyn FnMut() -> bool,
    ) -> Result<PushOutcome, CaptureError> {
        let cap = self.ring.slots.len();
        let mut rest = events;
        let mut accepted = 0;
        let mut backoff = Backoff::default();
        let mut outcome = Ok(());
        while !rest.is_empty() {
            let mut free = cap - self.tail.wrapping_sub(self.cached_head);
            if free < rest.len() {
                self.cached_head = self.ring.head.load(Ordering::Acquire);
                free = cap - self.tail.wrapping_sub(self.cached_head);
            }
            let n = free.min(rest.len());
            if n > 0 {
                // SAFETY: slots `tail..tail+n` are free: `tail + n − head ≤ capacity`
                // with `head` acquired from the consumer.
                unsafe { self.ring.write(self.tail, &rest[..n]) };
                self.tail = self.tail.wrapping_add(n);
                self.ring.tail.store(self.tail, Ordering::Release);
                rest = &rest[n..];
                accepted += n;
                backoff.reset();
                continue;
            }
            match self.policy {
                FullPolicy::DropNewest => break,
                FullPolicy::Block => {
                    if self.ring.consumer_gone.load(Ordering::Acquire) {
                        outcome = Err(Some(rest.len() as u64));
                        break;
                    }
                    if give_up() {
                        outcome = Err(None);
                        break;
                    }
                    backoff.wait();
                }
            }
        }
        if let Err(None) = outcome {
            // Given up: the rest was not taken.
            self.produced += accepted as u64;
            self.ring.produced.store(self.produced, Ordering::Release);
            return Err(CaptureError::WouldDeadlock {
                accepted,
                len: events.len(),
            });
        }
        let dropped = rest.len();
        self.produced += events.len() as u64;
        if dropped > 0 {
            self.dropped += dropped as u64;
            self.ring.dropped.store(self.dropped, Ordering::Release);
        }
        self.ring.produced.store(self.produced, Ordering::Release);
        match outcome {
            Ok(()) => Ok(PushOutcome { accepted, dropped }),
            Err(lost) => Err(CaptureError::Disconnected {
                lost: lost.unwrap_or(0),
            }),
        }
    }

    /// Whether the consumer is gone.
    pub fn is_disconnected(&self) -> bool {
        self.ring.consumer_gone.load(Ordering::Acquire)
    }

    /// Counter snapshot.
    pub fn counters(&self) -> RingCounters {
        self.ring.counters()
    }

    /// Marks the stream finished; the consumer drains what is left and then sees
    /// [`Consumer::is_finished`]. Dropping the producer does the same.
    pub fn close(self) {}
}

impl Drop for Producer {
    fn drop(&mut self) {
        self.ring.closed.store(true, Ordering::Release);
    }
}

/// The reading end of a ring. Dropping it disconnects a blocked producer.
#[derive(Debug)]
pub struct Consumer {
    ring: Arc<Ring>,
    head: usize,
    cached_tail: usize,
}

impl Consumer {
    /// Ring capacity in events.
    pub fn capacity(&self) -> usize {
        self.ring.slots.len()
    }

    /// Appends up to `max` events to `out`; returns how many (0 if the ring is empty).
    pub fn pop_into(&mut self, out: &mut Vec<Event>, max: usize) -> usize {
        let mut avail = self.cached_tail.wrapping_sub(self.head);
        if avail == 0 {
            self.cached_tail = self.ring.tail.load(Ordering::Acquire);
            avail = self.cached_tail.wrapping_sub(self.head);
        }
        let n = avail.min(max);
        if n == 0 {
            return 0;
        }
        // SAFETY: events `head..head+n` were published by the `Acquire` load of `tail`
        // and are not freed until the store of `head` below.
        unsafe { self.ring.read(self.head, n, out) };
        self.head = self.head.wrapping_add(n);
        self.ring.head.store(self.head, Ordering::Release);
        n
    }

    /// Whether the producer closed the ring and every accepted event was popped.
    pub fn is_finished(&mut self) -> bool {
        if !self.ring.closed.load(Ordering::Acquire) {
            return false;
        }
        // `closed` was stored after the producer's last `tail` store.
        self.cached_tail = self.ring.tail.load(Ordering::Acquire);
        self.cached_tail == self.head
    }

    /// Counter snapshot.
    pub fn counters(&self) -> RingCounters {
        self.ring.counters()
    }

    /// A handle that reads the counters from anywhere.
    pub fn monitor(&self) -> Monitor {
        Monitor {
            ring: self.ring.clone(),
        }
    }
}

/// Reads a ring's counters from any thread, without being either end.
#[derive(Debug, Clone)]
pub struct Monitor {
    ring: Arc<Ring>,
}

impl Monitor {
    /// Counter snapshot.
    pub fn counters(&self) -> RingCounters {
        self.ring.counters()
    }

    /// Ring capacity in events.
    pub fn capacity(&self) -> usize {
        self.ring.slots.len()
    }
}

impl Drop for Consumer {
    fn drop(&mut self) {
        self.ring.consumer_gone.store(true, Ordering::Release);
    }
}

#[cfg(all(test, not(loom)))]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn evs(range: std::ops::Range<i64>) -> Vec<Event> {
        range.map(|t| Event::new(t, 0, 0, 1)).collect()
    }

    #[test]
    fn wraps_and_keeps_order() {
        let (mut p, mut c) = ring(8, FullPolicy::DropNewest).unwrap();
        let mut out = vec![];
        let mut next = 0;
        for round in 0..50 {
            let batch = evs(next..next + 5);
            assert_eq!(p.push(&batch).unwrap().accepted, 5, "round {round}");
            next += 5;
            assert_eq!(c.pop_into(&mut out, 3), 3);
            assert_eq!(c.pop_into(&mut out, 100), 2);
        }
        assert!(out.iter().enumerate().all(|(i, e)| e.t_us == i as i64));
    }

    #[test]
    fn drop_newest_counts_exactly() {
        let (mut p, mut c) = ring(8, FullPolicy::DropNewest).unwrap();
        let o = p.push(&evs(0..20)).unwrap();
        assert_eq!(
            o,
            PushOutcome {
                accepted: 8,
                dropped: 12
            }
        );
        let mut out = vec![];
        assert_eq!(c.pop_into(&mut out, 100), 8);
        assert_eq!(out.last().unwrap().t_us, 7, "the oldest events are kept");
        drop(p);
        assert!(c.is_finished());
        let k = c.counters();
        assert_eq!(
            (k.produced, k.consumed, k.dropped, k.queued),
            (20, 8, 12, 0)
        );
    }

    #[test]
    fn blocked_producer_sees_disconnect() {
        let (mut p, c) = ring(4, FullPolicy::Block).unwrap();
        p.push(&evs(0..4)).unwrap();
        let h = std::thread::spawn(move || p.push(&evs(4..10)));
        std::thread::sleep(std::time::Duration::from_millis(20));
        drop(c);
        let r = h.join().unwrap();
        assert!(
            matches!(r, Err(CaptureError::Disconnected { lost: 6 })),
            "{r:?}"
        );
    }

    #[test]
    fn blocking_transfers_everything_across_threads() {
        let (mut p, mut c) = ring(64, FullPolicy::Block).unwrap();
        let n = 200_000i64;
        let h = std::thread::spawn(move || {
            let mut t = 0;
            while t < n {
                let k = ((t % 97) + 1).min(n - t);
                p.push(&evs(t..t + k)).unwrap();
                t += k;
            }
        });
        let mut out = Vec::with_capacity(n as usize);
        let mut b = Backoff::default();
        while !c.is_finished() {
            if c.pop_into(&mut out, 50) == 0 {
                b.wait();
            } else {
                b.reset();
            }
        }
        h.join().unwrap();
        assert_eq!(out.len(), n as usize);
        assert!(out.iter().enumerate().all(|(i, e)| e.t_us == i as i64));
        let k = c.counters();
        assert_eq!((k.produced, k.consumed, k.dropped), (n as u64, n as u64, 0));
    }
}

/// Model checks: `make loom` (`RUSTFLAGS="--cfg loom" LOOM_MAX_PREEMPTIONS=2 cargo test
/// -p fresh-events --release --lib capture::`, run by CI).
#[cfg(all(test, loom))]
#[allow(clippy::unwrap_used)]
mod loom_tests {
    use super::*;

    fn evs(range: std::ops::Range<i64>) -> Vec<Event> {
        range.map(|t| Event::new(t, t as u16, 0, 1)).collect()
    }

    /// Blocking policy, capacity 2, batches of 3 that must wrap: every event arrives once,
    /// in order, and the counters balance.
    #[test]
    fn blocking_batches_wrap_in_order() {
        loom::model(|| {
            let (mut p, mut c) = ring(2, FullPolicy::Block).unwrap();
            let h = loom::thread::spawn(move || {
                p.push(&evs(0..3)).unwrap();
                p.push(&evs(3..4)).unwrap();
            });
            let mut out = vec![];
            while !c.is_finished() {
                if c.pop_into(&mut out, 2) == 0 {
                    loom::thread::yield_now();
                }
            }
            h.join().unwrap();
            assert_eq!(out, evs(0..4));
            let k = c.counters();
            assert_eq!((k.produced, k.consumed, k.dropped), (4, 4, 0));
        });
    }

    /// Drop policy: whatever interleaving, produced = consumed + dropped after the drain
    /// and the consumed events are a prefix-ordered subsequence.
    #[test]
    fn drop_policy_balances() {
        loom::model(|| {
            let (mut p, mut c) = ring(2, FullPolicy::DropNewest).unwrap();
            let h = loom::thread::spawn(move || {
                let a = p.push(&evs(0..1)).unwrap();
                let b = p.push(&evs(1..4)).unwrap();
                (a.dropped + b.dropped) as u64
            });
            let mut out = vec![];
            loop {
                let finished = c.is_finished();
                if c.pop_into(&mut out, 1) == 0 {
                    if finished {
                        break;
                    }
                    loom::thread::yield_now();
                }
            }
            let dropped = h.join().unwrap();
            let k = c.counters();
            assert_eq!(k.dropped, dropped);
            assert_eq!(k.produced, 4);
            assert_eq!(k.consumed + k.dropped, k.produced);
            assert_eq!(out.len() as u64, k.consumed);
            assert!(out.windows(2).all(|w| w[0].t_us < w[1].t_us));
        });
    }
}
