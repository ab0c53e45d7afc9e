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

#[test]
fn the_photoreceptor_low_pass_delays_dark_pixels_more_than_bright_ones() {
    // a step of 4 C at t = 0 on a bright (intensity 1) and a dark (0.02) pixel, a
    // 20 Hz bandwidth at intensity 1: the bright pixel's events come first and all
    // four arrive; the dark one's bandwidth is 50× lower, so within the same 0.5 s it
    // fires later and fewer
    let cfg = SimConfig {
        cutoff_hz: 20.0,
        ..SimConfig::ideal(C)
    };
    let eps = cfg.log_eps;
    let mut sim = EventSimulator::new(2, 1, cfg).expect("sim");
    let mut out = Vec::new();
    sim.step(&[1.0, 0.02], 0, &mut out).expect("f0");
    let stepped = [shifted(1.0, 4.0 * C, eps), shifted(0.02, 4.0 * C, eps)];
    for n in 1..=500 {
        sim.step(&stepped, n * 1_000, &mut out).expect("step");
    }
    let bright: Vec<i64> = out.iter().filter(|e| e.x == 0).map(|e| e.t_us).collect();
    let dark: Vec<i64> = out.iter().filter(|e| e.x == 1).map(|e| e.t_us).collect();
    assert_eq!(bright.len(), 4, "{bright:?}");
    // first-order response: the first C of 4 C is reached at τ·ln(4/3), τ = 1/(2π·20 Hz)
    let tau_us = 1e6 / (std::f64::consts::TAU * 20.0);
    let first = tau_us * (4.0f64 / 3.0).ln();
    assert!(
        (bright[0] as f64 - first).abs() < 1_500.0,
        "{} vs {first}",
        bright[0]
    );
    assert!(dark.len() < 4 && !dark.is_empty(), "{dark:?}");
    assert!(dark[0] > 10 * bright[0], "{} vs {}", dark[0], bright[0]);
    // without the low-pass both fire at once, in the first step
    let mut sim = EventSimulator::new(2, 1, SimConfig::ideal(C)).expect("sim");
    let mut out = Vec::new();
    sim.step(&[1.0, 0.02], 0, &mut out).expect("f0");
    sim.step(&stepped, 1_000, &mut out).expect("f1");
    assert_eq!(out.len(), 8);
}

#[test]
fn leak_events_fire_on_a_static_scene_at_their_rate() {
    let cfg = SimConfig {
        leak_rate_hz: 0.5,
        seed: 3,
        ..SimConfig::ideal(0.2)
    };
    let (w, h) = (100, 100);
    let mut sim = EventSimulator::new(w, h, cfg).expect("sim");
    let img = frame(w, h, 0.3);
    let mut out = Vec::new();
    for n in 0..=300 {
        sim.step(&img, n * 33_333, &mut out).expect("step");
    }
    let duration_s = 300.0 * 0.033_333;
    // every pixel drifts one threshold per 2 s, from a random phase: 0.5 events/s each
    let rate = rate_of(&out, w * h, duration_s);
    assert!((rate - 0.5).abs() < 0.05, "rate {rate}");
    assert!(out.iter().all(|e| e.p == 1), "leak events are ON events");
    // the random phases spread them over time (no burst of every pixel at once)
    let per_frame_max = out
        .chunk_by(|a, b| a.t_us == b.t_us)
        .map(<[SimEvent]>::len)
        .max()
        .unwrap_or(0);
    assert!(
        per_frame_max < w * h / 10,
        "{per_frame_max} events at one time"
    );
}

#[test]
fn shot_noise_is_densest_in_the_dark() {
    let cfg = SimConfig {
        shot_noise_rate_hz: 1.0,
        seed: 5,
        ..SimConfig::ideal(0.2)
    };
    let (w, h) = (200, 100);
    let mut sim = EventSimulator::new(w, h, cfg).expect("sim");
    // left half black, right half at 0.99: √(0.01 / 1.0) = a tenth of the dark rate
    let img: Vec<f32> = (0..w * h)
        .map(|i| if i % w < w / 2 { 0.0 } else { 0.99 })
        .collect();
    let mut out = Vec::new();
    for n in 0..=60 {
        sim.step(&img, n * 33_333, &mut out).expect("step");
    }
    let duration_s = 60.0 * 0.033_333;
    let dark = out.iter().filter(|e| (e.x as usize) < w / 2).count() as f64;
    let bright = out.len() as f64 - dark;
    let expect_dark = 1.0 * (w * h / 2) as f64 * duration_s; // ≈ 20 000
    assert!(
        (dark - expect_dark).abs() < 5.0 * expect_dark.sqrt(),
        "{dark} vs {expect_dark}"
    );
    let ratio = bright / dark;
    assert!((ratio - 0.1).abs() < 0.02, "bright / dark = {ratio}");
    let on = out.iter().filter(|e| e.p == 1).count() as f64;
    let n = out.len() as f64;
    assert!((on - n / 2.0).abs() < 5.0 * (n / 4.0).sqrt());
}

#[test]
fn per_event_threshold_noise_spreads_the_count_of_a_fixed_step() {
    // a ramp of 20 C on 2,000 identical pixels: without noise exactly 20 events each;
    // with per-event noise each event's threshold is drawn after the one before, a
    // renewal process whose count over a length L has the mean L/μ + (σ² − μ²)/(2μ²)
    // (19.52 here: the last threshold is on average only half used)
    let (w, h) = (2_000, 1);
    let ramp = |sim: &mut EventSimulator| -> Vec<usize> {
        let mut out = Vec::new();
        let eps = sim.config().log_eps;
        for n in 0..=40 {
            let v = shifted(0.5, n as f32 * 0.5 * C, eps);
            sim.step(&frame(w, h, v), n * 10_000, &mut out)
                .expect("step");
        }
        let mut count = vec![0usize; w];
        for e in &out {
            count[e.x as usize] += 1;
        }
        count
    };
    let mut plain = EventSimulator::new(w, h, SimConfig::ideal(C)).expect("sim");
    assert!(ramp(&mut plain).iter().all(|&c| c == 20));
    let cfg = SimConfig {
        threshold_noise_log: 0.05,
        seed: 9,
        ..SimConfig::ideal(C)
    };
    let counts = ramp(&mut EventSimulator::new(w, h, cfg).expect("sim"));
    let mean = counts.iter().sum::<usize>() as f64 / w as f64;
    let spread = counts.iter().filter(|&&c| c != 20).count();
    let (mu, sigma) = (C as f64, 0.05f64);
    let renewal = 20.0 + (sigma * sigma - mu * mu) / (2.0 * mu * mu);
    assert!(
        (mean - renewal).abs() < 0.1,
        "mean count {mean} vs {renewal}"
    );
    assert!(spread > w / 4, "only {spread} pixels off 20");
    // a single change of 0.95 C: without noise no pixel fires; with σ = 0.1 C a
    // pixel fires when its draw falls below 0.95 C, P = Φ(−0.5) ≈ 0.31
    let step = |sigma: f32| -> f64 {
        let cfg = SimConfig {
            threshold_noise_log: sigma,
            seed: 4,
            ..SimConfig::ideal(C)
        };
        let mut sim = EventSimulator::new(w, h, cfg).expect("sim");
        let mut out = Vec::new();
        sim.step(&frame(w, h, 0.5), 0, &mut out).expect("f0");
        let v = shifted(0.5, 0.95 * C, cfg.log_eps);
        sim.step(&frame(w, h, v), 10_000, &mut out).expect("f1");
        out.len() as f64 / w as f64
    };
    assert_eq!(step(0.0), 0.0);
    let fired = step(0.1 * C);
    assert!((fired - 0.31).abs() < 0.05, "{fired} of the pixels fired");
}

#[test]
fn the_v2e_options_are_checked() {
    for cfg in [
        SimConfig {
            cutoff_hz: -1.0,
            ..SimConfig::default()
        },
        SimConfig {
            leak_rate_hz: f64::NAN,
            ..SimConfig::default()
        },
        SimConfig {
            shot_noise_rate_hz: f64::INFINITY,
            ..SimConfig::default()
        },
        SimConfig {
            threshold_noise_log: -0.1,
            ..SimConfig::default()
        },
    ] {
        let e = EventSimulator::new(4, 4, cfg).expect_err("refused");
        assert!(e.to_string().contains("must be finite and >= 0"), "{e}");
    }
}
