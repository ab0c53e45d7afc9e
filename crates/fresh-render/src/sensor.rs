//! The RGB camera model: linear radiance → 8-bit RGB.
//!
//! In order: `signal = radiance · exposure` (1.0 = full well); blooming (the charge
//! above full well spreads into neighbouring pixels, a box-filtered copy of the excess
//! is added); glare veiling (a wide blur of the part above `glare_threshold` is added:
//! scattering in the lens); a lens-flare pattern (streaks through the sun's image, a
//! halo and ghosts mirrored through the image centre) when the sun is within
//! `flare_max_angle_deg` of the optical axis; the sensor's noise (photon shot noise
//! on the electrons of the signal and of the dark current, and read noise; off while
//! `full_well_e` is 0); clipping at saturation; gamma encoding; rounding to uint8.
//!
//! [`RgbCamera::lens_luminance`] is what an event sensor behind the same optics
//! receives: the glare veil and the flare are the lens's and reach it too; blooming and
//! clipping are the frame sensor's and do not.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::camera::Intrinsics;
use crate::error::{RenderError, Result, check_param, check_size};
use crate::esim::gaussian;
use crate::raster::{dot, normalize};

/// Parameters of the RGB camera model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RgbCamera {
    /// Signal per unit radiance (exposure time × gain); 1.0 saturates.
    pub exposure: f32,
    /// Fraction of the excess charge above full well that spreads to neighbours.
    pub bloom_strength: f32,
    /// Radius of the blooming spread, pixels.
    pub bloom_radius_px: usize,
    /// Gain of the glare veil added from the bright part of the image.
    pub glare_strength: f32,
    /// Signal level above which light contributes to the glare veil.
    pub glare_threshold: f32,
    /// Radius of the (wide) glare veil, pixels.
    pub glare_radius_px: usize,
    /// Peak signal of the lens flare when the sun is on the optical axis.
    pub flare_strength: f32,
    /// Angle between the sun and the optical axis below which flare appears, degrees.
    pub flare_max_angle_deg: f64,
    /// Number of streaks (each a line through the sun's image, so 2 spokes).
    pub flare_streaks: usize,
    /// Display gamma of the 8-bit encoding (2.2; 1.0 = linear).
    pub gamma: f32,
    /// Electrons at full well, the scale of the noise (0 = no sensor noise).
    pub full_well_e: f32,
    /// Read noise σ, electrons.
    pub read_noise_e: f32,
    /// Mean dark-current electrons per exposure (an offset with its own shot noise).
    pub dark_current_e: f32,
    /// Seed of the noise (the same seed, the same noise).
    pub noise_seed: u64,
}

impl Default for RgbCamera {
    fn default() -> RgbCamera {
        RgbCamera {
            exposure: 1.0,
            bloom_strength: 0.5,
            bloom_radius_px: 4,
            glare_strength: 0.08,
            glare_threshold: 0.9,
            glare_radius_px: 40,
            flare_strength: 2.0,
            flare_max_angle_deg: 35.0,
            flare_streaks: 3,
            gamma: 2.2,
            full_well_e: 0.0,
            read_noise_e: 0.0,
            dark_current_e: 0.0,
            noise_seed: 0,
        }
    }
}

/// Angle between the direction toward the sun and the optical axis (+z), degrees.
pub fn sun_angle_deg(sun_direction_cam: [f64; 3]) -> f64 {
    let l = normalize(sun_direction_cam);
    dot(l, [0.0, 0.0, 1.0]).clamp(-1.0, 1.0).acos().to_degrees()
}

impl RgbCamera {
    /// A camera with default effects and the given exposure.
    pub fn with_exposure(exposure: f32) -> RgbCamera {
        RgbCamera {
            exposure,
            ..RgbCamera::default()
        }
    }

    /// A camera without blooming, glare or flare (the training sets' diffuse look).
    pub fn clean(exposure: f32) -> RgbCamera {
        RgbCamera {
            exposure,
            bloom_strength: 0.0,
            glare_strength: 0.0,
            flare_strength: 0.0,
            ..RgbCamera::default()
        }
    }

    fn validate(&self) -> Result<()> {
        check_param(
            "exposure",
            self.exposure as f64,
            self.exposure >= 0.0,
            "must be >= 0",
        )?;
        check_param(
            "bloom_strength",
            self.bloom_strength as f64,
            self.bloom_strength >= 0.0,
            "must be >= 0",
        )?;
        check_param(
            "glare_strength",
            self.glare_strength as f64,
            self.glare_strength >= 0.0,
            "must be >= 0",
        )?;
        check_param(
            "glare_threshold",
            self.glare_threshold as f64,
            self.glare_threshold >= 0.0,
            "must be >= 0",
        )?;
        check_param(
            "flare_strength",
            self.flare_strength as f64,
            self.flare_strength >= 0.0,
            "must be >= 0",
        )?;
        check_param("gamma", self.gamma as f64, self.gamma > 0.0, "must be > 0")?;
        for (name, v) in [
            ("full_well_e", self.full_well_e),
            ("read_noise_e", self.read_noise_e),
            ("dark_current_e", self.dark_current_e),
        ] {
            check_param(
                name,
                v as f64,
                v.is_finite() && v >= 0.0,
                "must be finite and >= 0",
            )?;
        }
        Ok(())
    }

    /// The sensor signal before clipping (1.0 = full well), three planes R, G, B, each
    /// `width * height` row-major, with blooming, glare and flare added.
    pub fn signal(
        &self,
        radiance: &[[f32; 3]],
        k: &Intrinsics,
        sun_direction_cam: [f64; 3],
    ) -> Result<[Vec<f32>; 3]> {
        self.validate()?;
        check_size(k.width, k.height)?;
        let (w, h) = (k.width, k.height);
        if radiance.len() != w * h {
            return Err(RenderError::BufferLength {
                what: "radiance",
                expected: w * h,
                got: radiance.len(),
            });
        }
        let mut planes: [Vec<f32>; 3] =
            std::array::from_fn(|c| radiance.iter().map(|r| r[c] * self.exposure).collect());
        for plane in planes.iter_mut() {
            let mut add = vec![0.0f32; w * h];
            if self.bloom_strength > 0.0 && self.bloom_radius_px > 0 {
                let excess: Vec<f32> = plane.iter().map(|&s| (s - 1.0).max(0.0)).collect();
                blur_into(
                    &excess,
                    &mut add,
                    w,
                    h,
                    self.bloom_radius_px,
                    self.bloom_strength,
                    false,
                );
            }
            if self.glare_strength > 0.0 && self.glare_radius_px > 0 {
                let bright: Vec<f32> = plane
                    .iter()
                    .map(|&s| (s - self.glare_threshold).max(0.0))
                    .collect();
                blur_into(
                    &bright,
                    &mut add,
                    w,
                    h,
                    self.glare_radius_px,
                    self.glare_strength,
                    true,
                );
            }
            plane.iter_mut().zip(&add).for_each(|(s, a)| *s += a);
        }
        self.add_flare(&mut planes, k, sun_direction_cam);
        Ok(planes)
    }

    /// The irradiance that an event sensor behind the same lens receives, as luminance
    /// (`0.2126 R + 0.7152 G + 0.0722 B` of the signal, 1.0 = the RGB camera's full
    /// well), `width * height` row-major: the signal with the lens's glare veil and
    /// flare, without blooming (a frame sensor's charge overflow) or clipping (an event
    /// pixel's log response has no full well).
    pub fn lens_luminance(
        &self,
        radiance: &[[f32; 3]],
        k: &Intrinsics,
        sun_direction_cam: [f64; 3],
    ) -> Result<Vec<f32>> {
        let lens = RgbCamera {
            bloom_strength: 0.0,
            ..*self
        };
        let [r, g, b] = lens.signal(radiance, k, sun_direction_cam)?;
        Ok(r.iter()
            .zip(&g)
            .zip(&b)
            .map(|((r, g), b)| 0.2126 * r + 0.7152 * g + 0.0722 * b)
            .collect())
    }

    /// The 8-bit RGB image, `height * width * 3` bytes, row-major, RGB interleaved.
    pub fn expose(
        &self,
        radiance: &[[f32; 3]],
        k: &Intrinsics,
        sun_direction_cam: [f64; 3],
    ) -> Result<Vec<u8>> {
        let mut planes = self.signal(radiance, k, sun_direction_cam)?;
        self.add_noise(&mut planes);
        // Code k is the rounding of 255 · s^(1/γ): s >= ((k − 0.5) / 255)^γ. The 255
        // thresholds are exact, so a binary search replaces a powf per pixel.
        let thresholds: Vec<f32> = (1..256)
            .map(|k| ((k as f32 - 0.5) / 255.0).powf(self.gamma))
            .collect();
        // A table of the code at each bin's lower edge, then a short exact walk up.
        const BINS: usize = 16384;
        let lut: Vec<u16> = (0..=BINS)
            .map(|b| thresholds.partition_point(|&t| t <= b as f32 / BINS as f32) as u16)
            .collect();
        let mut out = vec![0u8; k.width * k.height * 3];
        for (c, plane) in planes.iter().enumerate() {
            for (i, &s) in plane.iter().enumerate() {
                let code = if s >= 1.0 {
                    255
                } else if s > 0.0 {
                    let mut code = lut[(s * BINS as f32) as usize] as usize;
                    while code < 255 && thresholds[code] <= s {
                        code += 1;
                    }
                    code
                } else {
                    0
                };
                out[i * 3 + c] = code as u8;
            }
        }
        Ok(out)
    }

    /// The sensor's noise on the signal (1.0 = full well): each pixel's electrons,
    /// `s · full_well_e + dark_current_e`, get Gaussian shot noise of their own variance
    /// (Poisson's, at the counts of a few hundred electrons and up that matter here) and
    /// read noise; the dark current's mean is subtracted again (a black-level
    /// correction), so a dark pixel's noise is centred on 0. Seeded by `noise_seed`.
    fn add_noise(&self, planes: &mut [Vec<f32>; 3]) {
        if self.full_well_e <= 0.0 {
            return;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(self.noise_seed);
        let (fw, dark, read) = (
            self.full_well_e as f64,
            self.dark_current_e as f64,
            self.read_noise_e as f64,
        );
        let mut gauss = || gaussian(&mut rng);
        for plane in planes.iter_mut() {
            for s in plane.iter_mut() {
                let electrons = (*s as f64).max(0.0) * fw + dark;
                let noisy = electrons + electrons.sqrt() * gauss() + read * gauss() - dark;
                *s = (noisy / fw) as f32;
            }
        }
    }

    fn add_flare(&self, planes: &mut [Vec<f32>; 3], k: &Intrinsics, sun_direction_cam: [f64; 3]) {
        if self.flare_strength <= 0.0 || self.flare_max_angle_deg <= 0.0 {
            return;
        }
        let angle = sun_angle_deg(sun_direction_cam);
        if angle >= self.flare_max_angle_deg {
            return;
        }
        let l = normalize(sun_direction_cam);
        let fall = 1.0 - angle / self.flare_max_angle_deg;
        let gain = self.flare_strength * (fall * fall) as f32;
        // Image position of the sun (far outside the frame when it is far off-axis).
        let (sx, sy) = (
            (k.fx * l[0] / l[2] + k.cx) as f32,
            (k.fy * l[1] / l[2] + k.cy) as f32,
        );
        let (w, h) = (k.width, k.height);
        let diag = ((w * w + h * h) as f32).sqrt();
        let streak_len = 0.6 * diag;
        let streak_width = 1.5f32;
        let halo = 0.05 * diag;
        let dirs: Vec<(f32, f32)> = (0..self.flare_streaks)
            .map(|i| {
                let a = 0.35 + std::f32::consts::PI * i as f32 / self.flare_streaks.max(1) as f32;
                (a.cos(), a.sin())
            })
            .collect();
        // Ghosts: discs on the line from the sun through the image centre.
        let (ccx, ccy) = (k.cx as f32, k.cy as f32);
        let ghosts: [(f32, f32, [f32; 3]); 3] = [
            (0.5, 0.04 * diag, [0.3, 0.5, 1.0]),
            (1.4, 0.07 * diag, [1.0, 0.6, 0.3]),
            (2.1, 0.03 * diag, [0.5, 1.0, 0.5]),
        ];
        let ghost_pos: Vec<(f32, f32, f32, [f32; 3])> = ghosts
            .iter()
            .map(|&(f, r, col)| (sx + (ccx - sx) * f, sy + (ccy - sy) * f, r, col))
            .collect();
        for y in 0..h {
            let py = y as f32 + 0.5 - sy;
            for x in 0..w {
                let px = x as f32 + 0.5 - sx;
                let r = (px * px + py * py).sqrt();
                let mut v = (-r / halo).exp();
                for &(cx, cy) in &dirs {
                    let along = px * cx + py * cy;
                    let perp = (px * cy - py * cx).abs();
                    v += 0.5 * (-perp / streak_width).exp() * (-along.abs() / streak_len).exp();
                }
                let i = y * w + x;
                for (c, plane) in planes.iter_mut().enumerate() {
                    let mut g = 0.0;
                    for &(gx, gy, gr, col) in &ghost_pos {
                        let dx = x as f32 + 0.5 - gx;
                        let dy = y as f32 + 0.5 - gy;
                        if dx * dx + dy * dy < gr * gr {
                            g += 0.06 * col[c];
                        }
                    }
                    plane[i] += gain * (v + g);
                }
            }
        }
    }
}

/// Adds `gain ·` blur(`src`) to `dst`, blurring only the bounding box of the non-zero
/// pixels grown by the filter's support (3 r): the result is the same as blurring the
/// whole image, at the cost of the bright region only.
fn blur_into(src: &[f32], dst: &mut [f32], w: usize, h: usize, r: usize, gain: f32, wide: bool) {
    let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
    for y in 0..h {
        let row = &src[y * w..(y + 1) * w];
        if let Some(first) = row.iter().position(|&v| v > 0.0) {
            let last = row.iter().rposition(|&v| v > 0.0).unwrap_or(first);
            x0 = x0.min(first);
            x1 = x1.max(last + 1);
            y0 = y0.min(y);
            y1 = y1.max(y + 1);
        }
    }
    if x0 == usize::MAX {
        return;
    }
    let grow = 3 * r + 4;
    let (cx0, cy0) = (x0.saturating_sub(grow), y0.saturating_sub(grow));
    let (cx1, cy1) = ((x1 + grow).min(w), (y1 + grow).min(h));
    let (cw, ch) = (cx1 - cx0, cy1 - cy0);
    let mut crop = vec![0.0f32; cw * ch];
    for y in 0..ch {
        crop[y * cw..(y + 1) * cw].copy_from_slice(&src[(cy0 + y) * w + cx0..(cy0 + y) * w + cx1]);
    }
    if wide {
        wide_blur(&mut crop, cw, ch, r);
    } else {
        blur(&mut crop, cw, ch, r);
    }
    for y in 0..ch {
        let d = &mut dst[(cy0 + y) * w + cx0..(cy0 + y) * w + cx1];
        d.iter_mut()
            .zip(&crop[y * cw..(y + 1) * cw])
            .for_each(|(a, b)| *a += gain * b);
    }
}

/// [`blur`] of a wide radius at a quarter of the resolution (4×4 block means, then
/// bilinear upsampling): the veil is smooth, so this is 16× cheaper and looks the same.
pub(crate) fn wide_blur(plane: &mut [f32], w: usize, h: usize, r: usize) {
    const F: usize = 4;
    if r < 2 * F || w < 2 * F || h < 2 * F {
        blur(plane, w, h, r);
        return;
    }
    let (sw, sh) = (w.div_ceil(F), h.div_ceil(F));
    let mut small = vec![0.0f32; sw * sh];
    for y in 0..h {
        for x in 0..w {
            small[(y / F) * sw + x / F] += plane[y * w + x];
        }
    }
    let norm = 1.0 / (F * F) as f32;
    small.iter_mut().for_each(|v| *v *= norm);
    blur(&mut small, sw, sh, r / F);
    for y in 0..h {
        let fy = ((y as f32 + 0.5) / F as f32 - 0.5).clamp(0.0, (sh - 1) as f32);
        let y0 = fy as usize;
        let y1 = (y0 + 1).min(sh - 1);
        let ty = fy - y0 as f32;
        for x in 0..w {
            let fx = ((x as f32 + 0.5) / F as f32 - 0.5).clamp(0.0, (sw - 1) as f32);
            let x0 = fx as usize;
            let x1 = (x0 + 1).min(sw - 1);
            let tx = fx - x0 as f32;
            let top = small[y0 * sw + x0] * (1.0 - tx) + small[y0 * sw + x1] * tx;
            let bot = small[y1 * sw + x0] * (1.0 - tx) + small[y1 * sw + x1] * tx;
            plane[y * w + x] = top * (1.0 - ty) + bot * ty;
        }
    }
}

/// Three passes of a separable box filter of radius `r` (≈ a Gaussian of σ ≈ r),
/// zero outside the image; each pass preserves the sum away from the borders.
pub(crate) fn blur(plane: &mut [f32], w: usize, h: usize, r: usize) {
    let mut tmp = vec![0.0f32; w.max(h)];
    let mut rows = vec![0.0f32; w * h];
    for _ in 0..3 {
        for y in 0..h {
            box_row(&mut plane[y * w..(y + 1) * w], r, &mut tmp);
        }
        box_columns(plane, &mut rows, w, h, r);
    }
}

fn box_row(data: &mut [f32], r: usize, tmp: &mut [f32]) {
    let n = data.len();
    let norm = 1.0 / (2 * r + 1) as f32;
    let mut acc = 0.0f32;
    for &v in &data[..r.min(n)] {
        acc += v;
    }
    for i in 0..n {
        if i + r < n {
            acc += data[i + r];
        }
        if i > r {
            acc -= data[i - r - 1];
        }
        tmp[i] = acc * norm;
    }
    for (d, t) in data.iter_mut().zip(tmp.iter()) {
        *d = t.max(0.0);
    }
}

/// Vertical box filter over all columns at once, row by row (cache friendly).
fn box_columns(plane: &mut [f32], out: &mut [f32], w: usize, h: usize, r: usize) {
    let norm = 1.0 / (2 * r + 1) as f32;
    let mut acc = vec![0.0f32; w];
    for y in 0..r.min(h) {
        for (a, v) in acc.iter_mut().zip(&plane[y * w..(y + 1) * w]) {
            *a += v;
        }
    }
    for y in 0..h {
        if y + r < h {
            let add = &plane[(y + r) * w..(y + r + 1) * w];
            acc.iter_mut().zip(add).for_each(|(a, v)| *a += v);
        }
        if y > r {
            let sub = &plane[(y - r - 1) * w..(y - r) * w];
            acc.iter_mut().zip(sub).for_each(|(a, v)| *a -= v);
        }
        out[y * w..(y + 1) * w]
            .iter_mut()
            .zip(&acc)
            .for_each(|(o, a)| *o = (a * norm).max(0.0));
    }
    plane.copy_from_slice(out);
}
