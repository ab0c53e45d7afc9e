//! Criterion benchmarks of fresh-geometry on FRESH-like problems (see
//! benches/compare_pnp.py for the comparison with OpenCV and PoseLib).
//!
//! `PNP_CALLGRIND=<name>[:<reps>]` skips criterion and runs one case `reps` times (for
//! load-independent instruction counts under `valgrind --tool=callgrind`).

use criterion::{Criterion, criterion_group, criterion_main};
use fresh_benches::pnp_problem;
use fresh_geometry::nalgebra::{Vector2, Vector3};
use fresh_geometry::{
    Iterations, PointTags, RansacOptions, epnp::epnp, p3p::p3p, ransac_pnp, solve_pnp,
};
use std::hint::black_box;

/// Normalised 5- and 3-point samples of a noise-free problem (the minimal solvers' input).
fn minimal_inputs() -> (Vec<Vector3<f64>>, Vec<Vector2<f64>>) {
    let (camera, p2, p3, _) = pnp_problem(7, 0.0);
    let x: Vec<Vector3<f64>> = p3[..5]
        .iter()
        .map(|p| Vector3::new(p[0], p[1], p[2]))
        .collect();
    let m: Vec<Vector2<f64>> = p2[..5]
        .iter()
        .map(|p| camera.normalise(Vector2::new(p[0], p[1])))
        .collect();
    (x, m)
}

fn cases() -> Vec<(String, Box<dyn FnMut()>)> {
    let mut v: Vec<(String, Box<dyn FnMut()>)> = Vec::new();
    let (x, m) = minimal_inputs();
    {
        let (x, m) = (x.clone(), m.clone());
        v.push((
            "epnp_5_points".into(),
            Box::new(move || {
                black_box(epnp(black_box(&x), black_box(&m)));
            }),
        ));
    }
    {
        let x3 = [x[0], x[1], x[2]];
        let m3 = [m[0], m[1], m[2]];
        v.push((
            "p3p".into(),
            Box::new(move || {
                black_box(p3p(black_box(&x3), black_box(&m3)));
            }),
        ));
    }
    for outliers in [0.0, 0.5, 0.7] {
        let (camera, p2, p3, channels) = pnp_problem(11, outliers);
        let fast = RansacOptions::fast();
        v.push((
            format!("ransac_fast_{}pct", (outliers * 100.0) as u32),
            Box::new(move || {
                black_box(ransac_pnp(
                    black_box(&p2),
                    &p3,
                    &camera,
                    &PointTags {
                        channels: Some(&channels),
                        ..PointTags::default()
                    },
                    &fast,
                ))
                .ok();
            }),
        ));
    }
    {
        let (camera, p2, p3, channels) = pnp_problem(11, 0.5);
        let paper = RansacOptions::fixed_10k();
        v.push((
            "ransac_fixed_10k_epnp5_50pct".into(),
            Box::new(move || {
                black_box(ransac_pnp(
                    black_box(&p2),
                    &p3,
                    &camera,
                    &PointTags {
                        channels: Some(&channels),
                        ..PointTags::default()
                    },
                    &paper,
                ))
                .ok();
            }),
        ));
        let mut fixed = RansacOptions::fast();
        fixed.iterations = Iterations::Fixed(10_000);
        let (camera, p2, p3, channels) = pnp_problem(11, 0.5);
        v.push((
            "ransac_p3p_fixed_10k_50pct".into(),
            Box::new(move || {
                black_box(ransac_pnp(
                    black_box(&p2),
                    &p3,
                    &camera,
                    &PointTags {
                        channels: Some(&channels),
                        ..PointTags::default()
                    },
                    &fixed,
                ))
                .ok();
            }),
        ));
    }
    v
}

fn bench(c: &mut Criterion) {
    if let Ok(spec) = std::env::var("PNP_CALLGRIND") {
        let (name, reps) = spec.split_once(':').unwrap_or((&spec, "1"));
        let reps: usize = reps.parse().expect("PNP_CALLGRIND=<name>[:<reps>]");
        for (n, mut f) in cases() {
            if n == name {
                for _ in 0..reps {
                    f();
                }
                return;
            }
        }
        panic!("no case {name}");
    }
    let mut g = c.benchmark_group("pnp");
    let (camera, p2, p3, _) = pnp_problem(7, 0.0);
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
    for (name, mut f) in cases() {
        if name.contains("10k") {
            g.sample_size(10);
        }
        g.bench_function(name, |b| b.iter(&mut f));
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
