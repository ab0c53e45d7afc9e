//! Synthetic-data throughput at 800×720 on one thread: frames/s of the rasteriser, of
//! the RGB camera model and of the event simulator (30 fps rendering of a rotating
//! Cassini-like target, ≈ 2000 triangles).

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use fresh_render::{
    EventSimulator, Intrinsics, Light, Pose, RgbCamera, SimConfig, Target, TargetKind, render,
};

fn poses(n: usize) -> Vec<Pose> {
    (0..n)
        .map(|i| Pose::from_axis_angle([0.2, 1.0, 0.1], i as f64 * 0.026, [0.0, 0.0, 1000.0]))
        .collect()
}

fn bench_render(c: &mut Criterion) {
    let k = Intrinsics::FRESH;
    let light = Light {
        sun_direction_cam: [0.3, -0.4, -0.87],
        ..Light::default()
    };
    let mut group = c.benchmark_group("synth_800x720");
    group.sample_size(10);
    group.throughput(Throughput::Elements(1));
    for kind in TargetKind::ALL {
        let target = Target::new(kind);
        let ps = poses(30);
        let mut i = 0;
        group.bench_function(format!("render_{}", kind.name()), |b| {
            b.iter(|| {
                i = (i + 1) % ps.len();
                render(&target.mesh, &k, &ps[i], &light).expect("render")
            })
        });
    }
    let target = Target::new(TargetKind::Cassini);
    let frames: Vec<_> = poses(30)
        .iter()
        .map(|p| render(&target.mesh, &k, p, &light).expect("render"))
        .collect();
    let cam = RgbCamera::default();
    let mut i = 0;
    group.bench_function("camera_model_cassini", |b| {
        b.iter(|| {
            i = (i + 1) % frames.len();
            cam.expose(&frames[i].radiance, &k, light.sun_direction_cam)
                .expect("expose")
        })
    });
    let lum: Vec<Vec<f32>> = frames.iter().map(|f| f.luminance()).collect();
    let mut sim = EventSimulator::new(k.width, k.height, SimConfig::default()).expect("sim");
    let mut t_us = 0i64;
    let mut out = Vec::new();
    let mut i = 0;
    // One iteration = one 1/30 s frame interval: faster than real time above 30/s.
    group.bench_function("esim_cassini_30fps", |b| {
        b.iter(|| {
            i = (i + 1) % lum.len();
            t_us += 33_333;
            out.clear();
            sim.step(&lum[i], t_us, &mut out).expect("step")
        })
    });
    group.finish();
}

criterion_group!(benches, bench_render);
criterion_main!(benches);
