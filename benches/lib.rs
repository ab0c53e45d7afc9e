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

/// A PnP problem: camera, 2D points (px), 3D points (mm), channel ids.
pub type PnpProblem = (
    fresh_geometry::PinholeCamera,
    Vec<[f64; 2]>,
    Vec<[f64; 3]>,
    Vec<u32>,
);

/// A FRESH-like PnP problem (K for 800×720, 18 landmarks of a ≈0.45 m object at ≈1 m in
/// millimetres, 2 px noise, duplicated into two channels), with a fraction of the 36
/// correspondences replaced by random points of the object's image box.
pub fn pnp_problem(seed: u64, outliers: f64) -> PnpProblem {
    use fresh_geometry::camera::rotation_from_vector;
    use fresh_geometry::nalgebra::{Matrix3, Vector3};
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let f = 1800.0;
    let camera = fresh_geometry::PinholeCamera::new(Matrix3::new(
        f, 0.0, 400.0, 0.0, f, 360.0, 0.0, 0.0, 1.0,
    ))
    .expect("valid K");
    let r = rotation_from_vector(&Vector3::new(0.4, -1.1, 0.7));
    let t = Vector3::new(20.0, -15.0, 1000.0);
    let lm: Vec<[f64; 3]> = (0..18)
        .map(|_| {
            [
                rng.random_range(-225.0..225.0),
                rng.random_range(-225.0..225.0),
                rng.random_range(-80.0..80.0),
            ]
        })
        .collect();
    let mut p2 = Vec::new();
    let mut p3 = Vec::new();
    let mut ch = Vec::new();
    for c in 0..2u32 {
        for p in &lm {
            let x = r * Vector3::new(p[0], p[1], p[2]) + t;
            p2.push([
                f * x.x / x.z + 400.0 + rng.random_range(-2.0..2.0),
                f * x.y / x.z + 360.0 + rng.random_range(-2.0..2.0),
            ]);
            p3.push(*p);
            ch.push(c);
        }
    }
    let n_out = (outliers * p2.len() as f64).round() as usize;
    for p in p2.iter_mut().take(n_out) {
        *p = [
            rng.random_range(100.0..700.0),
            rng.random_range(60.0..660.0),
        ];
    }
    (camera, p2, p3, ch)
}
