//! AVX2 pieces shared by the decoders' block paths: events are built four at a time in
//! 64-bit lanes and stored in the layout of [`Event`].

use std::arch::x86_64::*;
use std::mem::MaybeUninit;

use crate::event::Event;

const _: () = assert!(std::mem::size_of::<Event>() == 16);

/// Bytes 8..16 of four events from 64-bit lanes of x, y and p (each below 2^16, p 0/1):
/// `x | y << 16 | p << 32`, the padding zero.
#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn pack_xyp(x: __m256i, y: __m256i, p: __m256i) -> __m256i {
    _mm256_or_si256(
        _mm256_or_si256(x, _mm256_slli_epi64::<16>(y)),
        _mm256_slli_epi64::<32>(p),
    )
}

/// Stores four events: lane i of `t_us` is event i's time, lane i of `xyp` its bytes
/// 8..16 (see [`pack_xyp`]). Two 32-byte unaligned writes; every byte is written.
#[inline]
#[target_feature(enable = "avx2")]
pub(super) fn store_events4(dst: &mut [MaybeUninit<Event>; 4], t_us: __m256i, xyp: __m256i) {
    // Lanes (0, 2) and (1, 3) of each 128-bit half, then the halves in event order.
    let e02 = _mm256_unpacklo_epi64(t_us, xyp);
    let e13 = _mm256_unpackhi_epi64(t_us, xyp);
    let out: *mut __m256i = dst.as_mut_ptr().cast();
    // SAFETY: `dst` is 4 slots of 16 bytes, i.e. two 32-byte unaligned stores.
    unsafe {
        _mm256_storeu_si256(out, _mm256_permute2x128_si256::<0x20>(e02, e13));
        _mm256_storeu_si256(out.add(1), _mm256_permute2x128_si256::<0x31>(e02, e13));
    }
}
