//! Monte-Carlo-dropout masks for landmark models whose mask is a graph input (the
//! `head` MC twins of `fresh.mc_head`): Q masks of 0 or 1/(1 − p) per frame and
//! channel, the inverted-dropout scaling of PyTorch's `nn.Dropout`.
//!
//! A frame of the paper's method draws 2 × 32 masks of C × h × w values (4 M values at
//! fresh's 32 × 64 × 64 head inputs): drawn with NumPy that took 11–16 ms a channel,
//! more than the Q heads it feeds. Here each value is one 16-bit lane of a
//! xoshiro256++ stream seeded by SplitMix64 (Blackman and Vigna's reference seeding;
//! portable and reproducible: the same seed gives the same masks on any machine),
//! compared with round((1 − p)·2¹⁶), so p holds to within 2⁻¹⁶, and written straight
//! into the output: about 1 ns a value on one core.

use rand::{RngCore, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

use crate::error::{Result, invalid};

/// Fills `out` with dropout values: each 0 with probability `rate` (to within 2⁻¹⁶),
/// else `1 / (1 − rate)`, drawn from the xoshiro256++ stream of `seed` (`out[4k + j]`
/// from bits `16j..16j + 16` of the stream's `k`-th 64-bit output).
///
/// Errors when `rate` is not in (0, 1).
pub fn fill_dropout_masks(out: &mut [f32], rate: f64, seed: u64) -> Result<()> {
    if !(rate > 0.0 && rate < 1.0) {
        return Err(invalid("rate", rate, "must be in (0, 1)"));
    }
    let keep = 1.0 - rate;
    // kept when the lane falls below this (≤ 65536, so a u32 comparison)
    let below = (keep * 65536.0).round() as u32;
    let scale = (1.0 / keep) as f32;
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    // branchless: the scale's bits where the lane is kept, else 0.0's
    let scale_bits = scale.to_bits();
    let value = |bits: u64, j: u32| {
        let lane = ((bits >> (16 * j)) & 0xFFFF) as u32;
        f32::from_bits(scale_bits & 0u32.wrapping_sub((lane < below) as u32))
    };
    let mut quads = out.chunks_exact_mut(4);
    for q in &mut quads {
        let bits = rng.next_u64();
        q[0] = value(bits, 0);
        q[1] = value(bits, 1);
        q[2] = value(bits, 2);
        q[3] = value(bits, 3);
    }
    let rest = quads.into_remainder();
    if !rest.is_empty() {
        let bits = rng.next_u64();
        for (j, o) in rest.iter_mut().enumerate() {
            *o = value(bits, j as u32);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_are_zero_or_the_inverse_keep_rate_at_the_asked_rate() {
        let mut m = vec![0f32; 1 << 20];
        fill_dropout_masks(&mut m, 0.1, 7).unwrap();
        let scale = (1.0 / 0.9f64) as f32;
        assert!(m.iter().all(|&v| v == 0.0 || v == scale));
        let dropped = m.iter().filter(|&&v| v == 0.0).count() as f64 / m.len() as f64;
        // binomial standard deviation at n = 2^20: 0.0003
        assert!((dropped - 0.1).abs() < 0.0015, "dropped share {dropped}");
        // the mean of inverted dropout is 1
        let mean = m.iter().map(|&v| v as f64).sum::<f64>() / m.len() as f64;
        assert!((mean - 1.0).abs() < 0.002, "mean {mean}");
    }

    #[test]
    fn the_same_seed_gives_the_same_masks_and_another_seed_others() {
        let draw = |seed, n| {
            let mut m = vec![0f32; n];
            fill_dropout_masks(&mut m, 0.25, seed).unwrap();
            m
        };
        let a = draw(3, 10_000);
        assert_eq!(a, draw(3, 10_000));
        assert_ne!(a, draw(4, 10_000));
        // a shorter draw is a prefix of a longer one (lanes are consumed in order,
        // the last output's unused lanes dropped)
        assert_eq!(&draw(3, 50_000)[..10_000], &a[..]);
        assert_eq!(&draw(3, 5_001)[..], &a[..5_001]);
    }

    #[test]
    fn values_are_independent_of_their_neighbours() {
        // consecutive values are as often both dropped as independence says (p²)
        let mut m = vec![0f32; 1 << 20];
        fill_dropout_masks(&mut m, 0.5, 11).unwrap();
        let both = m.windows(2).filter(|w| w[0] == 0.0 && w[1] == 0.0).count() as f64
            / (m.len() - 1) as f64;
        assert!((both - 0.25).abs() < 0.003, "both dropped: {both}");
    }

    #[test]
    fn rates_outside_the_open_unit_interval_are_refused() {
        let mut m = vec![0f32; 4];
        for rate in [0.0, 1.0, -0.1, 1.5, f64::NAN] {
            let e = fill_dropout_masks(&mut m, rate, 0).unwrap_err();
            assert!(e.to_string().contains("rate"), "{e}");
        }
    }
}
