//! Synthetic inputs shared by the criterion benchmarks of fresh.

use fresh_events::Event;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// `n` uniform random events on a `width`×`height` sensor over `duration_us`, sorted by
/// time, from a fixed seed.
pub fn uniform_events(
    n: usize,
    width: u16,
    height: u16,
    duration_us: i64,
    seed: u64,
) -> Vec<Event> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut t: Vec<i64> = (0..n).map(|_| rng.random_range(0..duration_us)).collect();
    t.sort_unstable();
    t.into_iter()
        .map(|t_us| {
            Event::new(
                t_us,
                rng.random_range(0..width),
                rng.random_range(0..height),
                rng.random_range(0..2u8),
            )
        })
        .collect()
}
