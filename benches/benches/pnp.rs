//! Criterion benchmarks of fresh-geometry on FRESH-like problems (see
//! benches/compare_pnp.py for the comparison with OpenCV and PoseLib).

use criterion::{Criterion, criterion_group, criterion_main};
use fresh_benches::pnp_problem;
use fresh_geometry::{Iterations, RansacOptions, ransac_pnp, solve_pnp};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("pnp");
    let (camera, p2, p3, channels) = pnp_problem(7, 0.0);
    g.bench_function("epnp_lm_36_points", |b| {
        b.iter(|| solve_pnp(black_box(&p2), black_box(&p3), &camera, &Default::default()))
    });
    let p3_5: Vec<[f64; 3]> = p3[..5].to_vec();
    let p2_5: Vec<[f64; 2]> = p2[..5].to_vec();
    g.bench_function("epnp_lm_5_points", |b| {
        b.iter(|| {
            solve_pnp(
                black_box(&p2_5),
                black_box(&p3_5),
                &camera,
                &Default::default(),
            )
        })
    });
    for outliers in [0.0, 0.5, 0.7] {
        let (camera, p2, p3, channels) = pnp_problem(11, outliers);
        let fast = RansacOptions::fast();
        g.bench_function(
            format!("ransac_fast_{}pct", (outliers * 100.0) as u32),
            |b| b.iter(|| ransac_pnp(black_box(&p2), &p3, &camera, Some(&channels), None, &fast)),
        );
    }
    let (camera, p2, p3, _) = pnp_problem(11, 0.5);
    let mut fixed = RansacOptions::fast();
    fixed.iterations = Iterations::Fixed(10_000);
    g.sample_size(10);
    g.bench_function("ransac_p3p_fixed_10k_50pct", |b| {
        b.iter(|| ransac_pnp(black_box(&p2), &p3, &camera, Some(&channels), None, &fixed))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
