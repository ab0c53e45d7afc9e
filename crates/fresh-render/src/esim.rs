//! An ESIM / v2e-style event simulator.
//!
//! Each pixel keeps a memorised log-intensity level `ref`. Between two rendered frames
//! at `t0_us` and `t1_us` the log intensity `L = ln(I + log_eps)` of the pixel is
//! assumed to change linearly from `L0` to `L1`; every time it crosses
//! `ref + C+` (ON, p = 1) or `ref − C−` (OFF, p = 0) an event is emitted at the
//! interpolated crossing time and `ref` moves to the crossed level, so a change of
//! k·C gives exactly k events, spread over the interval. Contrast thresholds carry a
//! per-pixel mismatch (Gaussian, σ = `threshold_sigma_log`, drawn once). A crossing
//! within `refractory_us` of the pixel's previous event is dropped (its level is still
//! consumed, as in ESIM/v2e). Background activity (a Poisson process of
//! `background_rate_hz` per pixel, random polarity) and hot pixels (a fixed random set
//! of `hot_pixel_fraction` of the pixels, each firing `hot_pixel_rate_hz` with a fixed
//! polarity) are added; noise events do not change `ref`. Everything is seeded
//! (ChaCha8), so the output is reproducible bit for bit.
//!
//! What v2e models beyond ESIM, each off by default (0) so that the defaults keep the
//! simulator above:
//! - `cutoff_hz`: the photoreceptor's bandwidth, a first-order low-pass on the log
//!   intensity whose 3 dB cutoff scales with the intensity (`cutoff_hz` at intensity
//!   1, the RGB camera's saturation level, and proportionally less below it, down to a
//!   hundredth), so dark pixels respond late and fast edges are smeared;
//! - `leak_rate_hz`: leak events, the reference level drifting down by
//!   `leak_rate_hz · C+` per second (each pixel with a random phase), so that a
//!   static scene still makes ON events at about that rate per pixel;
//! - `shot_noise_rate_hz`: shot-noise events of random polarity, a Poisson process per
//!   pixel of rate `shot_noise_rate_hz · √(log_eps / (I + log_eps))`: the full rate in
//!   the dark, falling as photons grow (photon noise's relative size); they do not
//!   change `ref`;
//! - `threshold_noise_log`: per-event threshold noise, the threshold of a pixel's next
//!   event of each polarity drawn around the pixel's own after its last one and kept
//!   until it fires (σ in log units, at least `threshold_min_log`).
//!
//! Kept free of other crate modules so that it can move into `fresh-events` as is.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::error::{RenderError, Result, check_param, check_size};

/// One simulated event: `t_us` in microseconds, pixel `x`, `y`, polarity `p` (1 = ON,
/// brighter; 0 = OFF). `repr(C)`: 16 bytes, the layout of `fresh.events.EVENT_DTYPE`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct SimEvent {
    /// Timestamp, microseconds.
    pub t_us: i64,
    /// Column, pixels.
    pub x: u16,
    /// Row, pixels.
    pub y: u16,
    /// Polarity: 1 = ON, 0 = OFF.
    pub p: u8,
}

/// Tolerance on a level crossing, log units: a change that falls short of a threshold
/// by less than this (float rounding of `ln`) still fires.
pub const LEVEL_TOLERANCE_LOG: f64 = 1e-4;

/// Parameters of the simulator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimConfig {
    /// Mean ON contrast threshold C+, log-intensity units.
    pub threshold_pos_log: f32,
    /// Mean OFF contrast threshold C−, log-intensity units.
    pub threshold_neg_log: f32,
    /// Per-pixel threshold mismatch σ, log-intensity units (0 = identical pixels).
    pub threshold_sigma_log: f32,
    /// Smallest threshold after mismatch, log units (guards against σ draws ≤ 0).
    pub threshold_min_log: f32,
    /// Refractory period after an event, microseconds.
    pub refractory_us: i64,
    /// Offset added to the linear intensity before the log (dark floor).
    pub log_eps: f32,
    /// Background activity per pixel, events per second (Poisson).
    pub background_rate_hz: f64,
    /// Fraction of the pixels that are hot.
    pub hot_pixel_fraction: f64,
    /// Rate of each hot pixel, events per second (Poisson).
    pub hot_pixel_rate_hz: f64,
    /// Photoreceptor 3 dB bandwidth at intensity 1, hertz (0 = unlimited).
    pub cutoff_hz: f64,
    /// Leak events per pixel and second (0 = none).
    pub leak_rate_hz: f64,
    /// Shot-noise events per pixel and second in the dark (0 = none).
    pub shot_noise_rate_hz: f64,
    /// Per-event threshold noise σ, log-intensity units (0 = none).
    pub threshold_noise_log: f32,
    /// RNG seed.
    pub seed: u64,
}

impl Default for SimConfig {
    fn default() -> SimConfig {
        SimConfig {
            threshold_pos_log: 0.2,
            threshold_neg_log: 0.2,
            threshold_sigma_log: 0.03,
            threshold_min_log: 0.01,
            refractory_us: 100,
            log_eps: 1e-2,
            background_rate_hz: 0.1,
            hot_pixel_fraction: 1e-4,
            hot_pixel_rate_hz: 50.0,
            cutoff_hz: 0.0,
            leak_rate_hz: 0.0,
            shot_noise_rate_hz: 0.0,
            threshold_noise_log: 0.0,
            seed: 0,
        }
    }
}

impl SimConfig {
    /// An ideal sensor: thresholds `c_log` for both polarities, no mismatch, no
    /// refractory period, no noise.
    pub fn ideal(c_log: f32) -> SimConfig {
        SimConfig {
            threshold_pos_log: c_log,
            threshold_neg_log: c_log,
            threshold_sigma_log: 0.0,
            refractory_us: 0,
            background_rate_hz: 0.0,
            hot_pixel_fraction: 0.0,
            hot_pixel_rate_hz: 0.0,
            ..SimConfig::default()
        }
    }

    fn validate(&self) -> Result<()> {
        let c = self;
        check_param(
            "threshold_pos_log",
            c.threshold_pos_log as f64,
            c.threshold_pos_log > 0.0,
            "must be > 0",
        )?;
        check_param(
            "threshold_neg_log",
            c.threshold_neg_log as f64,
            c.threshold_neg_log > 0.0,
            "must be > 0",
        )?;
        check_param(
            "threshold_sigma_log",
            c.threshold_sigma_log as f64,
            c.threshold_sigma_log >= 0.0,
            "must be >= 0",
        )?;
        check_param(
            "threshold_min_log",
            c.threshold_min_log as f64,
            c.threshold_min_log > 0.0,
            "must be > 0",
        )?;
        check_param(
            "refractory_us",
            c.refractory_us as f64,
            c.refractory_us >= 0,
            "must be >= 0",
        )?;
        check_param("log_eps", c.log_eps as f64, c.log_eps > 0.0, "must be > 0")?;
        check_param(
            "background_rate_hz",
            c.background_rate_hz,
            c.background_rate_hz >= 0.0,
            "must be >= 0",
        )?;
        check_param(
            "hot_pixel_fraction",
            c.hot_pixel_fraction,
            (0.0..=1.0).contains(&c.hot_pixel_fraction),
            "must be in [0, 1]",
        )?;
        check_param(
            "hot_pixel_rate_hz",
            c.hot_pixel_rate_hz,
            c.hot_pixel_rate_hz >= 0.0,
            "must be >= 0",
        )?;
        for (name, v) in [
            ("cutoff_hz", c.cutoff_hz),
            ("leak_rate_hz", c.leak_rate_hz),
            ("shot_noise_rate_hz", c.shot_noise_rate_hz),
            ("threshold_noise_log", c.threshold_noise_log as f64),
        ] {
            check_param(
                name,
                v,
                v.is_finite() && v >= 0.0,
                "must be finite and >= 0",
            )?;
        }
        Ok(())
    }
}

/// The simulator's state: feed it frames of linear intensity in time order.
#[derive(Debug, Clone)]
pub struct EventSimulator {
    width: usize,
    height: usize,
    config: SimConfig,
    threshold_pos_log: Vec<f32>,
    threshold_neg_log: Vec<f32>,
    ref_log: Vec<f32>,
    /// With leak events: each pixel's starting phase, a fraction of C+ below its level.
    leak_phase: Vec<f32>,
    /// With per-event threshold noise: the thresholds of each pixel's next ON and OFF
    /// event, drawn after its last event of that polarity.
    pending_pos_log: Vec<f32>,
    pending_neg_log: Vec<f32>,
    /// The log intensity the pixel's photoreceptor holds (low-pass filtered with
    /// `cutoff_hz`, else the frame's).
    prev_log: Vec<f32>,
    prev_intensity: Vec<f32>,
    last_event_us: Vec<i64>,
    hot_pixels: Vec<(u32, u8)>,
    prev_t_us: Option<i64>,
    rng: ChaCha8Rng,
    scratch: Vec<SimEvent>,
}

/// A standard normal draw (Box-Muller) from two uniforms of `rng`: the renderer's one
/// Gaussian, for the simulator's thresholds and the RGB sensor's noise.
pub(crate) fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    // Box-Muller; 1 - u in (0, 1] keeps the log finite.
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Calls `f(rng, t_e)` at each time of a Poisson process of `rate_per_us` in
/// `(t0_us, t1_us)`, `t_e` the time shifted into `(t0_us, t1_us]` like the signal
/// events; nothing (and no draw) for a rate of 0.
fn poisson_times(
    rng: &mut ChaCha8Rng,
    t0_us: i64,
    t1_us: i64,
    rate_per_us: f64,
    mut f: impl FnMut(&mut ChaCha8Rng, i64),
) {
    if rate_per_us <= 0.0 {
        return;
    }
    let mut t = t0_us as f64;
    loop {
        t += exponential_us(rng, rate_per_us);
        if t >= t1_us as f64 {
            return;
        }
        f(rng, (t.floor() as i64 + 1).min(t1_us));
    }
}

fn exponential_us(rng: &mut ChaCha8Rng, rate_per_us: f64) -> f64 {
    let u: f64 = 1.0 - rng.random::<f64>();
    -u.ln() / rate_per_us
}

impl EventSimulator {
    /// A simulator for a `width × height` sensor.
    pub fn new(width: usize, height: usize, config: SimConfig) -> Result<EventSimulator> {
        check_size(width, height)?;
        config.validate()?;
        let n = width * height;
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        let mut draw = |mean: f32| -> Vec<f32> {
            (0..n)
                .map(|_| {
                    if config.threshold_sigma_log > 0.0 {
                        let v =
                            mean as f64 + config.threshold_sigma_log as f64 * gaussian(&mut rng);
                        (v as f32).max(config.threshold_min_log)
                    } else {
                        mean
                    }
                })
                .collect()
        };
        let threshold_pos_log = draw(config.threshold_pos_log);
        let threshold_neg_log = draw(config.threshold_neg_log);
        // the first events' thresholds, with per-event noise (none drawn without it)
        let pending = |base: &[f32], rng: &mut ChaCha8Rng| -> Vec<f32> {
            if config.threshold_noise_log > 0.0 {
                let sigma = config.threshold_noise_log as f64;
                base.iter()
                    .map(|&c| {
                        ((c as f64 + sigma * gaussian(rng)) as f32).max(config.threshold_min_log)
                    })
                    .collect()
            } else {
                Vec::new()
            }
        };
        let n_hot = (config.hot_pixel_fraction * n as f64).round() as usize;
        let hot_pixels = rand::seq::index::sample(&mut rng, n, n_hot.min(n))
            .into_iter()
            .map(|i| (i as u32, u8::from(rng.random::<bool>())))
            .collect();
        let leak_phase = if config.leak_rate_hz > 0.0 {
            (0..n).map(|_| rng.random::<f32>()).collect()
        } else {
            Vec::new()
        };
        let pending_pos_log = pending(&threshold_pos_log, &mut rng);
        let pending_neg_log = pending(&threshold_neg_log, &mut rng);
        Ok(EventSimulator {
            width,
            height,
            config,
            threshold_pos_log,
            threshold_neg_log,
            ref_log: vec![0.0; n],
            leak_phase,
            pending_pos_log,
            pending_neg_log,
            prev_log: vec![0.0; n],
            prev_intensity: vec![0.0; n],
            last_event_us: vec![i64::MIN / 2; n],
            hot_pixels,
            prev_t_us: None,
            rng,
            scratch: Vec::new(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    /// Indices (y · width + x) of the hot pixels.
    pub fn hot_pixels(&self) -> Vec<u32> {
        self.hot_pixels.iter().map(|&(i, _)| i).collect()
    }

    /// Time of the last frame fed, microseconds.
    pub fn last_t_us(&self) -> Option<i64> {
        self.prev_t_us
    }

    /// Feeds a frame of linear intensity (row-major, `width * height`, ≥ 0; NaN and
    /// negative values count as 0) taken at `t_us`, and appends the events of the
    /// interval `(previous t_us, t_us]` to `out`, sorted by time. The first frame only
    /// sets the reference levels. Returns the number of events appended.
    pub fn step(&mut self, intensity: &[f32], t_us: i64, out: &mut Vec<SimEvent>) -> Result<usize> {
        let n = self.width * self.height;
        if intensity.len() != n {
            return Err(RenderError::BufferLength {
                what: "intensity",
                expected: n,
                got: intensity.len(),
            });
        }
        let eps = self.config.log_eps;
        let log_of = |v: f32| -> f32 {
            let v = if v.is_finite() && v > 0.0 { v } else { 0.0 };
            (v + eps).ln()
        };
        let Some(t0_us) = self.prev_t_us else {
            for (i, &v) in intensity.iter().enumerate() {
                let l = log_of(v);
                self.prev_log[i] = l;
                // with leak events, each pixel starts a random fraction of C+ below
                // its level, so that the leak's ON events do not fire in step
                let phase = self.leak_phase.get(i).copied().unwrap_or(0.0);
                self.ref_log[i] = l - phase * self.threshold_pos_log[i];
                self.prev_intensity[i] = v;
            }
            self.prev_t_us = Some(t_us);
            return Ok(0);
        };
        if t_us <= t0_us {
            return Err(RenderError::TimeOrder {
                t_us,
                prev_t_us: t0_us,
            });
        }
        let dt = (t_us - t0_us) as f64;
        let dt_s = dt * 1e-6;
        let refractory = self.config.refractory_us;
        let cfg = self.config;
        let lowpass = cfg.cutoff_hz > 0.0;
        let leak = cfg.leak_rate_hz > 0.0;
        let sigma_e = cfg.threshold_noise_log as f64;
        let noisy = sigma_e > 0.0;
        let min_c = cfg.threshold_min_log as f64;
        let w = self.width;
        let events = &mut self.scratch;
        let rng = &mut self.rng;
        events.clear();
        for (i, &v) in intensity.iter().enumerate() {
            let unchanged = v.to_bits() == self.prev_intensity[i].to_bits();
            // Unchanged intensity: the level is inside its band (an invariant after
            // every step), so no event and no log to take (most of a black sky) —
            // unless the photoreceptor is still settling or the reference leaks.
            if unchanged && !lowpass && !leak {
                continue;
            }
            let target = log_of(v);
            let l0 = self.prev_log[i];
            if unchanged && !leak && (target - l0).abs() < 1e-6 {
                continue;
            }
            self.prev_intensity[i] = v;
            let l1 = if lowpass {
                // first-order low-pass toward the frame's level, its cutoff scaled
                // with the intensity (held over the step)
                let vi = if v.is_finite() { v as f64 } else { 0.0 };
                let fc = cfg.cutoff_hz * vi.clamp(0.01, 1.0);
                let alpha = 1.0 - (-std::f64::consts::TAU * fc * dt_s).exp();
                (l0 as f64 + alpha * (target as f64 - l0 as f64)) as f32
            } else {
                target
            };
            self.prev_log[i] = l1;
            let (cp, cn) = (self.threshold_pos_log[i], self.threshold_neg_log[i]);
            // with per-event noise, the thresholds of the pixel's next ON and OFF events
            // (drawn after its last event of that polarity, kept until one fires)
            let (cp_next, cn_next) = if noisy {
                (self.pending_pos_log[i], self.pending_neg_log[i])
            } else {
                (cp, cn)
            };
            // the leak lowers the reference by `drift` over the step: as the signal
            // rising by `drift` more against a fixed reference (both linear in time)
            let drift = if leak {
                (cfg.leak_rate_hz * cp as f64 * dt_s) as f32
            } else {
                0.0
            };
            let l1 = l1 + drift;
            let r0 = self.ref_log[i];
            // Fast reject: still inside the band (r0 - C-, r0 + C+).
            if l1 < r0 + cp_next - LEVEL_TOLERANCE_LOG as f32
                && l1 > r0 - cn_next + LEVEL_TOLERANCE_LOG as f32
            {
                self.ref_log[i] = r0 - drift;
                continue;
            }
            let (l0, l1d) = (l0 as f64, l1 as f64);
            let mut r = r0 as f64;
            let span = l1d - l0;
            let (x, y) = ((i % w) as u16, (i / w) as u16);
            let mut emit = |level: f64, p: u8, last: &mut i64| {
                let frac = if span != 0.0 {
                    ((level - l0) / span).clamp(0.0, 1.0)
                } else {
                    1.0
                };
                let t_e = t0_us + (frac * dt).round() as i64;
                if t_e - *last >= refractory {
                    *last = t_e;
                    events.push(SimEvent { t_us: t_e, x, y, p });
                }
            };
            let mut draw = |c: f32| -> f64 {
                if sigma_e > 0.0 {
                    (c as f64 + sigma_e * gaussian(rng)).max(min_c)
                } else {
                    c as f64
                }
            };
            let last = &mut self.last_event_us[i];
            let (mut up, mut down) = (cp_next as f64, cn_next as f64);
            if l1d >= r + up - LEVEL_TOLERANCE_LOG {
                while r + up <= l1d + LEVEL_TOLERANCE_LOG {
                    r += up;
                    emit(r, 1, last);
                    up = draw(cp);
                }
            } else {
                while r - down >= l1d - LEVEL_TOLERANCE_LOG {
                    r -= down;
                    emit(r, 0, last);
                    down = draw(cn);
                }
            }
            if noisy {
                self.pending_pos_log[i] = up as f32;
                self.pending_neg_log[i] = down as f32;
            }
            self.ref_log[i] = (r - drift as f64) as f32;
        }
        let at = |i: usize, t_e: i64, p: u8| SimEvent {
            t_us: t_e,
            x: (i % w) as u16,
            y: (i / w) as u16,
            p,
        };
        // Background activity: one Poisson process over all pixels.
        let bg_rate_per_us = self.config.background_rate_hz * n as f64 * 1e-6;
        poisson_times(&mut self.rng, t0_us, t_us, bg_rate_per_us, |rng, t_e| {
            let i = rng.random_range(0..n);
            let p = u8::from(rng.random::<bool>());
            events.push(at(i, t_e, p));
        });
        let hot = &self.hot_pixels;
        let hot_rate_per_us = self.config.hot_pixel_rate_hz * hot.len() as f64 * 1e-6;
        poisson_times(&mut self.rng, t0_us, t_us, hot_rate_per_us, |rng, t_e| {
            let (i, p) = hot[rng.random_range(0..hot.len())];
            events.push(at(i as usize, t_e, p));
        });
        // Shot noise: a Poisson process at the dark rate over all pixels, each candidate
        // kept with probability √(log_eps / (I + log_eps)) of its pixel (thinning).
        let shot_rate_per_us = cfg.shot_noise_rate_hz * n as f64 * 1e-6;
        poisson_times(&mut self.rng, t0_us, t_us, shot_rate_per_us, |rng, t_e| {
            let i = rng.random_range(0..n);
            let v = intensity[i];
            let v = if v.is_finite() && v > 0.0 {
                v as f64
            } else {
                0.0
            };
            let keep = (eps as f64 / (v + eps as f64)).sqrt();
            let accept = rng.random::<f64>() < keep;
            let p = u8::from(rng.random::<bool>());
            if accept {
                events.push(at(i, t_e, p));
            }
        });
        events.sort_by_key(|e| e.t_us);
        out.extend_from_slice(events);
        self.prev_t_us = Some(t_us);
        Ok(events.len())
    }
}
