//! The AVX2 + FMA register-tiled inner loops of the direct convolution (f32), called through
//! the bounds-checked safe wrappers of `kernels.rs`: the same three kernels, data layouts and
//! contracts as `avx512.rs`, for the x86-64 CPUs without AVX-512 (most laptops).
//!
//! The layouts keep 16-lane blocks of output channels (`LANES`); here each block is two ymm
//! registers of 8 lanes. With 16 ymm registers a tile holds at most 12 accumulators (6 blocks),
//! plus the two weight (or output-gradient) vectors and one broadcast, like the 6x16 gemm
//! microkernel of AVX2 BLAS libraries:
//!
//! - [`forward_tile`]: `R` rows of `V` output voxels along x (`R V <= 6`) times one block of 16
//!   output channels at a time: for `NB` blocks the tile is computed in `NB` passes over the
//!   taps and channels (the input values re-read from cache, the accumulators never spilled).
//!   The voxel stride `XS` is a compile-time constant, as in `avx512.rs`;
//! - [`pointwise_tile`]: 16 voxels (two ymm) times 6, 6 and 4 output channels in three passes, on
//!   channels-first data (a 1x1x1 convolution);
//! - [`weight_tile`]: `CB` consecutive input channels of one tap times `NB` blocks of
//!   output-gradient channels, accumulated over every output voxel, in passes of one block by 4
//!   or 6 channels (8 or 12 accumulators), each streaming the block's voxels;
//! - [`planar_tile`] and [`planar_weight_tile`]: the planar kernels of `avx512.rs` with 8
//!   voxels (one ymm) per vector: 2 vectors by 4 output channels, and 3 taps by 3
//!   output-gradient channels (or 1 by 6).
//!
//! Like `avx512.rs`, this file is `unsafe`: `core::arch` intrinsics on raw pointers inside
//! `#[target_feature(enable = "avx2,fma")]` functions (with `kernels.rs`, the engine's only
//! `unsafe` pointer code; `nn/simd.rs`, `allocator.rs` and `threads.rs` hold the only other
//! `unsafe`: calls into target-feature functions, into `mallopt` and one `set_var`). Safety rests on the same two checks: the CPU supports AVX2 and FMA
//! (`is_x86_feature_detected!`, checked by `forward_kernel`, `weight_kernel` and
//! `pointwise_kernel` before they hand out a kernel), and every pointer offset a kernel reads
//! or writes lies inside its slice (asserted per call from the same bounds the
//! loops use).
#![allow(unsafe_code)]

#[cfg(target_arch = "x86_64")]
use core::arch::x86_64::{
    __m256, _mm256_broadcast_ss, _mm256_cmpgt_epi32, _mm256_fmadd_ps, _mm256_loadu_ps,
    _mm256_maskload_ps, _mm256_set1_epi32, _mm256_setr_epi32, _mm256_setzero_ps, _mm256_storeu_ps,
};

use super::LANES;
use super::{ForwardFn, PlanarFn, PlanarWeightFn, PointwiseFn, WeightFn};

/// Lanes of one ymm register of f32 (half a 16-lane block; the planar kernels' vector).
pub(super) const HALF: usize = 8;

/// Whether this CPU runs the kernels (AVX2 and FMA).
pub(super) fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// `out[(r V + v) NB 16 + j 16 + l] = sum over taps t and channels ci < c of
/// x[r * row_step + taps[t] + v * XS + ci] * w[(t * c + ci) * NB * 16 + j * 16 + l]` for
/// `r < R`, `v < V`, `j < NB`, `l < 16`: `R` rows of `V` voxels, one 16-channel block `j` per
/// pass.
///
/// # Safety
/// AVX2 and FMA are available; `x + (R - 1) * row_step + taps[t] + (V - 1) * XS + c` is in
/// bounds for every tap, `w` holds `taps.len() * c * NB * 16` elements and `out` has room for
/// `R * V * NB * 16`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn forward_tile<const XS: usize, const NB: usize, const V: usize, const R: usize>(
    x: *const f32,
    row_step: usize,
    taps: &[usize],
    c: usize,
    w: *const f32,
    out: *mut f32,
) {
    for j in 0..NB {
        let mut acc = [[[_mm256_setzero_ps(); 2]; V]; R];
        // Block j of weight row (t, ci) is at (t c + ci) NB 16 + j 16; stepping past the last
        // row leaves the slice, so the pointer only wraps (it is not read there).
        let mut wp = w.wrapping_add(j * LANES);
        for &t in taps {
            // SAFETY: in bounds by the caller's contract.
            let xt: [*const f32; R] = core::array::from_fn(|r| unsafe { x.add(r * row_step + t) });
            for ci in 0..c {
                // SAFETY: weight row (t, ci) has NB * 16 elements, block j among them.
                let (w0, w1) = unsafe { (_mm256_loadu_ps(wp), _mm256_loadu_ps(wp.add(HALF))) };
                for (acc_r, xr) in acc.iter_mut().zip(&xt) {
                    for (v, acc_v) in acc_r.iter_mut().enumerate() {
                        // SAFETY: see the contract.
                        let a = _mm256_broadcast_ss(unsafe { &*xr.add(v * XS + ci) });
                        acc_v[0] = _mm256_fmadd_ps(a, w0, acc_v[0]);
                        acc_v[1] = _mm256_fmadd_ps(a, w1, acc_v[1]);
                    }
                }
                wp = wp.wrapping_add(NB * LANES);
            }
        }
        for (r, acc_r) in acc.iter().enumerate() {
            for (v, s) in acc_r.iter().enumerate() {
                // SAFETY: `out` has room for R * V * NB * 16 elements.
                unsafe {
                    let o = out.add(((r * V + v) * NB + j) * LANES);
                    _mm256_storeu_ps(o, s[0]);
                    _mm256_storeu_ps(o.add(HALF), s[1]);
                }
            }
        }
    }
}

/// `out[ci * NB * 16 + l] = sum over rows i and voxels v < n of x[rows[i] + v * xs + ci] *
/// dy[(i * n + v) * NB * 16 + l]` for `ci < CS`, `l < 16`: one pass of [`weight_tile`] (`x`,
/// `dy` and `out` already offset to its channels and block).
///
/// # Safety
/// AVX2 and FMA are available; `x + rows[i] + (n - 1) * xs + CS` is in bounds for every row,
/// `dy + (rows.len() * n - 1) * NB * 16 + 16` is in bounds and `out + (CS - 1) * NB * 16 + 16`
/// has room.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn weight_pass<const NB: usize, const CS: usize>(
    x: *const f32,
    rows: &[usize],
    n: usize,
    xs: usize,
    dy: *const f32,
    out: *mut f32,
) {
    let mut acc = [[_mm256_setzero_ps(); 2]; CS];
    let mut dp = dy;
    for &row in rows {
        let mut xp = x.wrapping_add(row);
        for _ in 0..n {
            // SAFETY: voxel (row, v) of dy has this block's 16 elements.
            let (g0, g1) = unsafe { (_mm256_loadu_ps(dp), _mm256_loadu_ps(dp.add(HALF))) };
            for (ci, s) in acc.iter_mut().enumerate() {
                // SAFETY: see the contract.
                let a = _mm256_broadcast_ss(unsafe { &*xp.add(ci) });
                s[0] = _mm256_fmadd_ps(a, g0, s[0]);
                s[1] = _mm256_fmadd_ps(a, g1, s[1]);
            }
            xp = xp.wrapping_add(xs);
            dp = dp.wrapping_add(NB * LANES);
        }
    }
    for (ci, s) in acc.iter().enumerate() {
        // SAFETY: by the contract on `out`.
        unsafe {
            let o = out.add(ci * NB * LANES);
            _mm256_storeu_ps(o, s[0]);
            _mm256_storeu_ps(o.add(HALF), s[1]);
        }
    }
}

/// `out[r][j * 16 + l] = sum over rows i and voxels v < n of x[rows[i] + v * xs + r] *
/// dy[(i * n + v) * NB * 16 + j * 16 + l]` for `r < CB`, in passes of one block `j` by 6 or 4
/// channels.
///
/// # Safety
/// AVX2 and FMA are available; `x + rows[i] + (n - 1) * xs + CB` is in bounds for every row,
/// `dy` holds `rows.len() * n * NB * 16` elements and `out` has room for `CB * NB * 16`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn weight_tile<const NB: usize, const CB: usize>(
    x: *const f32,
    rows: &[usize],
    n: usize,
    xs: usize,
    dy: *const f32,
    out: *mut f32,
) {
    for j in 0..NB {
        // SAFETY (all passes): channels c0 .. c0 + CS < CB of block j, inside the contract.
        unsafe {
            let (dy, out) = (dy.add(j * LANES), out.add(j * LANES));
            if CB == 16 {
                for c0 in [0, 6] {
                    weight_pass::<NB, 6>(x.add(c0), rows, n, xs, dy, out.add(c0 * NB * LANES));
                }
                weight_pass::<NB, 4>(x.add(12), rows, n, xs, dy, out.add(12 * NB * LANES));
            } else {
                for c0 in (0..CB).step_by(4) {
                    weight_pass::<NB, 4>(x.add(c0), rows, n, xs, dy, out.add(c0 * NB * LANES));
                }
            }
        }
    }
}

/// `out[(o0 + o) * 16 + l] = sum over kk < k of w[kk * w_stride + o0 + o] * a[kk * a_stride + l]`
/// for `o < O`, `l < 16`, with `w` and `out` already offset by `o0`: one pass of
/// [`pointwise_tile`].
///
/// # Safety
/// AVX2 and FMA are available; `a + (k - 1) * a_stride + 16` and `w + (k - 1) * w_stride + O`
/// are in bounds and `out` has room for `O * 16` elements.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn pointwise_pass<const O: usize>(
    a: *const f32,
    a_stride: usize,
    k: usize,
    w: *const f32,
    w_stride: usize,
    out: *mut f32,
) {
    let mut acc = [[_mm256_setzero_ps(); 2]; O];
    for kk in 0..k {
        // SAFETY: in bounds by the contract.
        let (a0, a1, wk) = unsafe {
            let ak = a.add(kk * a_stride);
            (
                _mm256_loadu_ps(ak),
                _mm256_loadu_ps(ak.add(HALF)),
                w.add(kk * w_stride),
            )
        };
        for (o, s) in acc.iter_mut().enumerate() {
            // SAFETY: in bounds by the contract.
            let wo = _mm256_broadcast_ss(unsafe { &*wk.add(o) });
            s[0] = _mm256_fmadd_ps(wo, a0, s[0]);
            s[1] = _mm256_fmadd_ps(wo, a1, s[1]);
        }
    }
    for (o, s) in acc.iter().enumerate() {
        // SAFETY: `out` has room for O * 16 elements.
        unsafe {
            _mm256_storeu_ps(out.add(o * LANES), s[0]);
            _mm256_storeu_ps(out.add(o * LANES + HALF), s[1]);
        }
    }
}

/// `out[o][l] = sum over kk < k of w[kk * w_stride + o] * a[kk * a_stride + l]` for
/// `o < 16`, `l < 16`: 16 voxels (the lanes of two ymm) of 16 output channels of a pointwise
/// convolution on channels-first data, in passes of 6, 6 and 4 outputs.
///
/// # Safety
/// AVX2 and FMA are available; `a + (k - 1) * a_stride + 16` and `w + (k - 1) * w_stride + 16`
/// are in bounds and `out` has room for 256 elements.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn pointwise_tile(
    a: *const f32,
    a_stride: usize,
    k: usize,
    w: *const f32,
    w_stride: usize,
    out: *mut f32,
) {
    // SAFETY: outputs 0..6, 6..12 and 12..16, inside the contract.
    unsafe {
        pointwise_pass::<6>(a, a_stride, k, w, w_stride, out);
        pointwise_pass::<6>(a, a_stride, k, w.add(6), w_stride, out.add(6 * LANES));
        pointwise_pass::<4>(a, a_stride, k, w.add(12), w_stride, out.add(12 * LANES));
    }
}

/// The pointwise kernel ([`pointwise_tile`]), or `None` if the CPU lacks AVX2 or FMA.
pub(super) fn pointwise_kernel() -> Option<PointwiseFn> {
    if !available() {
        return None;
    }
    #[cfg(target_arch = "x86_64")]
    {
        Some(pointwise_tile as PointwiseFn)
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        None
    }
}

/// Picks `forward_tile::<XS, NB, V, R>` for the runtime `xs`.
#[cfg(target_arch = "x86_64")]
macro_rules! forward_for_xs {
    ($xs:expr, $nb:expr, $v:literal, $r:literal) => {
        match $nb {
            1 => forward_for_xs!(@xs $xs, 1, $v, $r),
            2 => forward_for_xs!(@xs $xs, 2, $v, $r),
            3 => forward_for_xs!(@xs $xs, 3, $v, $r),
            4 => forward_for_xs!(@xs $xs, 4, $v, $r),
            _ => None,
        }
    };
    (@xs $xs:expr, $nb:literal, $v:literal, $r:literal) => {
        match $xs {
            8 => Some(forward_tile::<8, $nb, $v, $r> as ForwardFn),
            16 => Some(forward_tile::<16, $nb, $v, $r> as ForwardFn),
            24 => Some(forward_tile::<24, $nb, $v, $r> as ForwardFn),
            32 => Some(forward_tile::<32, $nb, $v, $r> as ForwardFn),
            40 => Some(forward_tile::<40, $nb, $v, $r> as ForwardFn),
            48 => Some(forward_tile::<48, $nb, $v, $r> as ForwardFn),
            56 => Some(forward_tile::<56, $nb, $v, $r> as ForwardFn),
            64 => Some(forward_tile::<64, $nb, $v, $r> as ForwardFn),
            80 => Some(forward_tile::<80, $nb, $v, $r> as ForwardFn),
            96 => Some(forward_tile::<96, $nb, $v, $r> as ForwardFn),
            112 => Some(forward_tile::<112, $nb, $v, $r> as ForwardFn),
            128 => Some(forward_tile::<128, $nb, $v, $r> as ForwardFn),
            _ => None,
        }
    };
}

/// `(nb, v, r)` tiles compiled: `nb` blocks of 16 output channels (one at a time) for `r`
/// rows of `v` voxels, 12 accumulators. Each `(nb, v)` also has a one-row variant.
///
/// Of the tiles tried on the U-Net shapes of the `nn` bench (rows of 16, 8 and 4 voxels):
/// one row of 6 voxels (with this tile for rows of 4), one row of 4, 3 rows of 2 and this
/// one, 3 voxels by 2 rows had the highest total forward and backward rate, the fastest on
/// most shapes and about 10% behind the best on a few.
pub(super) const FORWARD_TILES: [(usize, usize, usize); 4] =
    [(1, 3, 2), (2, 3, 2), (3, 3, 2), (4, 3, 2)];

/// The forward kernel ([`forward_tile`]), or `None` if the CPU lacks AVX2 or FMA or the
/// combination is not compiled (voxel strides `xs` as in `avx512.rs`; `nb` 1 to 4; `(v, r)`:
/// those of [`FORWARD_TILES`] and `(v, 1)`).
pub(super) fn forward_kernel(xs: usize, nb: usize, v: usize, r: usize) -> Option<ForwardFn> {
    if !available() {
        return None;
    }
    #[cfg(target_arch = "x86_64")]
    {
        match (v, r) {
            (3, 2) => forward_for_xs!(xs, nb, 3, 2),
            (3, 1) => forward_for_xs!(xs, nb, 3, 1),
            _ => None,
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (xs, nb, v, r);
        None
    }
}

/// The weight-gradient kernel ([`weight_tile`]) for `nb` blocks of output-gradient channels
/// and `cb` input channels, or `None` if the CPU lacks AVX2 or FMA or `(nb, cb)` is not one of
/// `(1, 16)`, `(1, 8)`, `(2, 8)`, `(3, 8)`, `(4, 4)`.
pub(super) fn weight_kernel(nb: usize, cb: usize) -> Option<WeightFn> {
    if !available() {
        return None;
    }
    #[cfg(target_arch = "x86_64")]
    {
        match (nb, cb) {
            (1, 16) => Some(weight_tile::<1, 16> as WeightFn),
            (1, 8) => Some(weight_tile::<1, 8> as WeightFn),
            (2, 8) => Some(weight_tile::<2, 8> as WeightFn),
            (3, 8) => Some(weight_tile::<3, 8> as WeightFn),
            (4, 4) => Some(weight_tile::<4, 4> as WeightFn),
            _ => None,
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (nb, cb);
        None
    }
}

/// `out[(oi * NV + j) * 8 + l] = sum over kk of x[bases[j] + offs[kk] + l] * w[kk * OB + oi]`
/// for `oi < OB`, `j < NV`, `l < 8`: `NV` vectors of 8 voxels (planar data) times `OB` output
/// channels.
///
/// # Safety
/// AVX2 and FMA are available; `bases` has `NV` entries; `x + bases[j] + offs[kk] + 8` is in
/// bounds for every `j` and `kk`, `w` holds `offs.len() * OB` elements and `out` has room for
/// `OB * NV * 8`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn planar_tile<const NV: usize, const OB: usize>(
    x: *const f32,
    bases: &[usize],
    offs: &[usize],
    w: *const f32,
    out: *mut f32,
) {
    let mut acc = [[_mm256_setzero_ps(); OB]; NV];
    // SAFETY: in bounds by the caller's contract.
    let xb: [*const f32; NV] = core::array::from_fn(|j| unsafe { x.add(bases[j]) });
    let mut wp = w;
    for &off in offs {
        // SAFETY: in bounds by the contract.
        let xv: [__m256; NV] = core::array::from_fn(|j| unsafe { _mm256_loadu_ps(xb[j].add(off)) });
        for oi in 0..OB {
            // SAFETY: row kk of the weights has OB elements.
            let wv = _mm256_broadcast_ss(unsafe { &*wp.add(oi) });
            for (acc_j, xj) in acc.iter_mut().zip(&xv) {
                acc_j[oi] = _mm256_fmadd_ps(*xj, wv, acc_j[oi]);
            }
        }
        // SAFETY: at most one past the end of the weights.
        wp = unsafe { wp.add(OB) };
    }
    for oi in 0..OB {
        for (j, acc_j) in acc.iter().enumerate() {
            // SAFETY: `out` has room for OB * NV * 8 elements.
            unsafe { _mm256_storeu_ps(out.add((oi * NV + j) * HALF), acc_j[oi]) };
        }
    }
}

/// `out[(t * OB + oi) * 8 + l] += sum over segments [xs, ds, n] with l < n of
/// x[xs + taps[t] + l] * dy[ds + ochan[oi] + l]` for `t < TB`, `oi < OB`: `TB` taps times `OB`
/// output-gradient channels of a planar weight gradient, over segments of at most 8 voxels,
/// added to the lane-wise partial sums in `out` (the caller adds the lanes up).
///
/// # Safety
/// AVX2 and FMA are available; `taps` has `TB` and `ochan` `OB` entries; for every segment
/// `n <= 8`, `x + xs + taps[t] + 8` and `dy + ds + ochan[oi] + n` are in bounds, and `out` holds
/// `TB * OB * 8` elements.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn planar_weight_tile<const TB: usize, const OB: usize>(
    x: *const f32,
    dy: *const f32,
    segs: &[[usize; 3]],
    taps: &[usize],
    ochan: &[usize],
    out: *mut f32,
) {
    // SAFETY: `out` holds TB * OB * 8 elements.
    let mut acc: [[__m256; OB]; TB] = core::array::from_fn(|t| {
        core::array::from_fn(|oi| unsafe { _mm256_loadu_ps(out.add((t * OB + oi) * HALF)) })
    });
    let iota = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    for &[xs, ds, n] in segs {
        let mask = _mm256_cmpgt_epi32(_mm256_set1_epi32(n as i32), iota);
        // SAFETY: lanes below n are in bounds by the contract; the others are not read.
        let g: [__m256; OB] =
            core::array::from_fn(|oi| unsafe { _mm256_maskload_ps(dy.add(ds + ochan[oi]), mask) });
        for (t, acc_t) in acc.iter_mut().enumerate() {
            // SAFETY: in bounds by the contract.
            let xv = unsafe { _mm256_loadu_ps(x.add(xs + taps[t])) };
            for (s, gj) in acc_t.iter_mut().zip(&g) {
                *s = _mm256_fmadd_ps(xv, *gj, *s);
            }
        }
    }
    for (t, acc_t) in acc.iter().enumerate() {
        for (oi, s) in acc_t.iter().enumerate() {
            // SAFETY: `out` holds TB * OB * 8 elements.
            unsafe { _mm256_storeu_ps(out.add((t * OB + oi) * HALF), *s) };
        }
    }
}

/// Voxel vectors and output channels `(nv, ob)` of the planar forward tiles compiled (each
/// also with one vector, `(1, ob)`). Four channels divide the model's 8, 16, 32 and 48, where
/// six computed 12, 18 and 36 of them (50% and 12.5% more multiplies than needed); its 8
/// accumulators still cover the FMA latency. `cargo bench --bench nn -- --filter U-Net`,
/// interleaved builds on the 2-core AMD EPYC machine: forward at batch 1, 16 -> 16 at 16^3,
/// 94-113 -> 117-126 GFLOP/s, 48 -> 16 114-124 -> 128-131, 32 -> 32 at 8^3 56-91 -> 90-95.
/// Three vectors by four (12 accumulators, 3 loads and a broadcast: all 16 ymm registers) ran
/// the forward at about half the rate (same bench, session 20: 16 -> 16 at 16^3, batch 1,
/// 72-79 -> 41-42 GFLOP/s).
pub(super) const PLANAR_TILE: (usize, usize) = (2, 4);

/// Taps and output-gradient channels `(tb, ob)` of the planar weight-gradient tiles compiled:
/// three taps (a kernel row), or one.
pub(super) const PLANAR_WEIGHT_TILES: [(usize, usize); 2] = [(3, 3), (1, 6)];

/// The planar forward kernel ([`planar_tile`]) of `nv` vectors by `ob` channels, or `None` if
/// the CPU lacks AVX2 or FMA or the tile is not compiled.
pub(super) fn planar_kernel(nv: usize, ob: usize) -> Option<PlanarFn> {
    if !available() {
        return None;
    }
    #[cfg(target_arch = "x86_64")]
    {
        match (nv, ob) {
            (2, 4) => Some(planar_tile::<2, 4> as PlanarFn),
            (1, 4) => Some(planar_tile::<1, 4> as PlanarFn),
            _ => None,
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (nv, ob);
        None
    }
}

/// The planar weight-gradient kernel ([`planar_weight_tile`]) of `tb` taps by `ob` channels,
/// or `None` if the CPU lacks AVX2 or FMA or the tile is not compiled.
pub(super) fn planar_weight_kernel(tb: usize, ob: usize) -> Option<PlanarWeightFn> {
    if !available() {
        return None;
    }
    #[cfg(target_arch = "x86_64")]
    {
        match (tb, ob) {
            (3, 3) => Some(planar_weight_tile::<3, 3> as PlanarWeightFn),
            (1, 6) => Some(planar_weight_tile::<1, 6> as PlanarWeightFn),
            _ => None,
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (tb, ob);
        None
    }
}
