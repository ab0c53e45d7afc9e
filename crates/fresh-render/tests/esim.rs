//! Physics of the event simulator.

use fresh_render::{EventSimulator, SimConfig, SimEvent};

const C: f32 = 0.25;

fn frame(w: usize, h: usize, v: f32) -> Vec<f32> {
    vec![v; w * h]
}

/// Intensity whose log (with the simulator's offset) is `ln(base + eps) + dl`.
fn shifted(base: f32, dl: f32, eps: f32) -> f32 {
    ((base + eps).ln() + dl).exp() - eps
}

#[test]
fn step_of_k_thresholds_gives_k_events_at_interpolated_times() {
    let cfg = SimConfig::ideal(C);
    for k in 1..=5i64 {
        for sign in [1.0f32, -1.0] {
            let mut sim = EventSimulator::new(4, 3, cfg).expect("sim");
            let mut out = Vec::new();
            let base = 0.5;
            sim.step(&frame(4, 3, base), 1_000, &mut out)
                .expect("first");
            let mut f = frame(4, 3, base);
            f[4 + 2] = shifted(base, sign * k as f32 * C, cfg.log_eps);
            sim.step(&f, 31_000, &mut out).expect("second");
            assert_eq!(out.len(), k as usize, "k = {k}, sign = {sign}");
            let p = if sign > 0.0 { 1 } else { 0 };
            for (j, e) in out.iter().enumerate() {
                let expect_t = 1_000 + (30_000 * (j as i64 + 1) + k / 2) / k;
                assert_eq!((e.x, e.y, e.p), (2, 1, p));
                assert!(
                    (e.t_us - expect_t).abs() <= 1,
                    "event {j}: t {} vs {expect_t}",
                    e.t_us
                );
            }
        }
    }
}

#[test]
fn half_threshold_changes_accumulate_across_frames() {
    let cfg = SimConfig::ideal(C);
    let mut sim = EventSimulator::new(1, 1, cfg).expect("sim");
    let mut out = Vec::new();
    let eps = cfg.log_eps;
    sim.step(&[1.0], 0, &mut out).expect("f0");
    sim.step(&[shifted(1.0, 0.6 * C, eps)], 10_000, &mut out)
        .expect("f1");
    assert!(out.is_empty());
    sim.step(&[shifted(1.0, 1.2 * C, eps)], 20_000, &mut out)
        .expect("f2");
    assert_eq!(out.len(), 1);
    // Crossing at 1.0 C, interpolated between 0.6 C (t = 10 ms) and 1.2 C (t = 20 ms).
    assert!((out[0].t_us - 16_667).abs() <= 1, "t = {}", out[0].t_us);
}

#[test]
fn static_scene_without_noise_gives_no_events() {
    let cfg = SimConfig {
        threshold_sigma_log: 0.05,
        ..SimConfig::ideal(0.2)
    };
    let (w, h) = (64, 48);
    let mut sim = EventSimulator::new(w, h, cfg).expect("sim");
    let img: Vec<f32> = (0..w * h).map(|i| (i % 17) as f32 * 0.1).collect();
    let mut out = Vec::new();
    for n in 0..10 {
        sim.step(&img, n * 33_333, &mut out).expect("step");
    }
    assert!(out.is_empty(), "{} events", out.len());
}

#[test]
fn refractory_period_drops_close_events() {
    let cfg = SimConfig {
        refractory_us: 8_000,
        ..SimConfig::ideal(C)
    };
    let mut sim = EventSimulator::new(1, 1, cfg).expect("sim");
    let mut out = Vec::new();
    sim.step(&[0.5], 0, &mut out).expect("f0");
    // 6 crossings 5 ms apart: with an 8 ms refractory period every second one survives.
    sim.step(&[shifted(0.5, 6.0 * C, cfg.log_eps)], 30_000, &mut out)
        .expect("f1");
    let t: Vec<i64> = out.iter().map(|e| e.t_us).collect();
    assert_eq!(t, vec![5_000, 15_000, 25_000]);
}

fn rate_of(events: &[SimEvent], pixels: usize, duration_s: f64) -> f64 {
    events.len() as f64 / (pixels as f64 * duration_s)
}

#[test]
fn background_activity_matches_its_rate() {
    let cfg = SimConfig {
        background_rate_hz: 2.0,
        seed: 11,
        ..SimConfig::ideal(0.2)
    };
    let (w, h) = (200, 100);
    let mut sim = EventSimulator::new(w, h, cfg).expect("sim");
    let img = frame(w, h, 0.3);
    let mut out = Vec::new();
    let frames = 31;
    for n in 0..frames {
        sim.step(&img, n * 33_333, &mut out).expect("step");
    }
    let duration_s = (frames - 1) as f64 * 0.033_333;
    let expected = 2.0 * (w * h) as f64 * duration_s; // ≈ 40 000
    let got = out.len() as f64;
    assert!(
        (got - expected).abs() < 5.0 * expected.sqrt(),
        "{got} vs {expected}"
    );
    assert!((rate_of(&out, w * h, duration_s) - 2.0).abs() < 0.05);
    let on = out.iter().filter(|e| e.p == 1).count() as f64;
    assert!(
        (on - got / 2.0).abs() < 5.0 * (got / 4.0).sqrt(),
        "ON {on} of {got}"
    );
    assert!(out.windows(2).all(|p| p[0].t_us <= p[1].t_us));
}

#[test]
fn hot_pixels_match_their_count_and_rate() {
    let cfg = SimConfig {
        hot_pixel_fraction: 0.001,
        hot_pixel_rate_hz: 200.0,
        seed: 5,
        ..SimConfig::ideal(0.2)
    };
    let (w, h) = (200, 100);
    let mut sim = EventSimulator::new(w, h, cfg).expect("sim");
    let hot = sim.hot_pixels();
    assert_eq!(hot.len(), 20);
    let img = frame(w, h, 0.3);
    let mut out = Vec::new();
    for n in 0..31 {
        sim.step(&img, n * 33_333, &mut out).expect("step");
    }
    let expected = 200.0 * 20.0 * 30.0 * 0.033_333; // ≈ 4000
    let got = out.len() as f64;
    assert!(
        (got - expected).abs() < 5.0 * expected.sqrt(),
        "{got} vs {expected}"
    );
    for e in &out {
        assert!(hot.contains(&(e.y as u32 * w as u32 + e.x as u32)));
    }
}

#[test]
fn threshold_mismatch_spreads_event_counts() {
    let cfg = SimConfig {
        threshold_sigma_log: 0.05,
        seed: 3,
        ..SimConfig::ideal(0.2)
    };
    let (w, h) = (100, 100);
    let mut sim = EventSimulator::new(w, h, cfg).expect("sim");
    let mut out = Vec::new();
    sim.step(&frame(w, h, 0.1), 0, &mut out).expect("f0");
    sim.step(
        &frame(w, h, shifted(0.1, 2.0, cfg.log_eps)),
        33_333,
        &mut out,
    )
    .expect("f1");
    let mut counts = vec![0u32; w * h];
    for e in &out {
        counts[e.y as usize * w + e.x as usize] += 1;
    }
    let min = counts.iter().min().copied().unwrap_or(0);
    let max = counts.iter().max().copied().unwrap_or(0);
    // 2.0 / 0.2 = 10 events for a nominal pixel; thresholds of 0.15..0.25 give 8..13.
    assert!(min < 10 && max > 10, "min {min} max {max}");
    let mean = out.len() as f64 / (w * h) as f64;
    assert!((mean - 10.0).abs() < 0.5, "mean {mean}");
}

#[test]
fn seeded_runs_are_identical_and_errors_are_reported() {
    let cfg = SimConfig {
        seed: 9,
        ..SimConfig::default()
    };
    let run = || {
        let mut sim = EventSimulator::new(50, 40, cfg).expect("sim");
        let mut out = Vec::new();
        for n in 0..5i64 {
            let img: Vec<f32> = (0..2000)
                .map(|i| ((i as i64 + n * 7) % 13) as f32 * 0.1)
                .collect();
            sim.step(&img, n * 10_000, &mut out).expect("step");
        }
        out
    };
    assert_eq!(run(), run());
    let mut sim = EventSimulator::new(2, 2, cfg).expect("sim");
    let mut out = Vec::new();
    assert!(sim.step(&[0.0; 3], 0, &mut out).is_err());
    sim.step(&[0.0; 4], 10, &mut out).expect("first");
    assert!(sim.step(&[0.0; 4], 10, &mut out).is_err());
    assert!(EventSimulator::new(0, 2, cfg).is_err());
    let bad = SimConfig {
        threshold_pos_log: -1.0,
        ..cfg
    };
    assert!(EventSimulator::new(2, 2, bad).is_err());
}
