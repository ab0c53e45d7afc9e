//! Single-thread throughput at 800×720: render, camera model and event simulation of
//! a rotating Cassini-like target (the criterion bench in `benches/` is the reference;
//! this runs without the other crates). `cargo run --release -p fresh-render --example throughput`

use std::time::Instant;

use fresh_render::{
    EventSimulator, Intrinsics, Light, Pose, RgbCamera, SimConfig, Target, TargetKind, render,
};

fn main() -> Result<(), fresh_render::RenderError> {
    let k = Intrinsics::FRESH;
    let light = Light {
        sun_direction_cam: [0.3, -0.4, -0.87],
        ..Light::default()
    };
    let cam = RgbCamera::default();
    for kind in TargetKind::ALL {
        let t = Target::new(kind);
        let n = 60;
        let poses: Vec<Pose> = (0..n)
            .map(|i| Pose::from_axis_angle([0.2, 1.0, 0.1], i as f64 * 0.02, [0.0, 0.0, 900.0]))
            .collect();
        let start = Instant::now();
        let frames: Vec<_> = poses
            .iter()
            .map(|p| render(&t.mesh, &k, p, &light))
            .collect::<Result<_, _>>()?;
        let render_s = start.elapsed().as_secs_f64();
        let start = Instant::now();
        for f in &frames {
            std::hint::black_box(cam.expose(&f.radiance, &k, light.sun_direction_cam)?);
        }
        let expose_s = start.elapsed().as_secs_f64();
        let lum: Vec<Vec<f32>> = frames.iter().map(|f| f.luminance()).collect();
        let mut sim = EventSimulator::new(k.width, k.height, SimConfig::default())?;
        let mut events = Vec::new();
        let start = Instant::now();
        for (i, l) in lum.iter().enumerate() {
            sim.step(l, i as i64 * 33_333, &mut events)?;
        }
        let sim_s = start.elapsed().as_secs_f64();
        let covered = frames[0]
            .triangle
            .iter()
            .filter(|&&x| x != u32::MAX)
            .count();
        println!(
            "{:8} {:5} tris, {:6} px covered: render {:6.1} fps, camera model {:6.1} fps, esim {:6.1} fps ({:.2}x real time at 30 fps, {:.2} Mev/s of sim)",
            kind.name(),
            t.mesh.triangles.len(),
            covered,
            n as f64 / render_s,
            n as f64 / expose_s,
            n as f64 / sim_s,
            (n as f64 / 30.0) / sim_s,
            events.len() as f64 / 1e6 / (n as f64 / 30.0),
        );
    }
    Ok(())
}
