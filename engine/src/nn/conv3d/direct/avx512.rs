//! The AVX-512 register-tiled inner loops of the direct convolution (f32); the bounds-checked
//! safe wrappers that call them are in `kernels.rs`.
//!
//! The kernels keep a tile of accumulators in the 32 zmm registers, with the output channels
//! (or, for the weight gradient, the output-gradient channels) in the 16 lanes:
//!
//! - [`forward_tile`]: `R` rows of `V` output voxels along x times `NB` registers of 16 output
//!   channels. For each tap and input channel it loads `NB` weight vectors and broadcasts the
//!   input value of each of the `R V` voxels (one fused broadcast-load per FMA), like a gemm
//!   microkernel whose left matrix is read straight from the padded channels-last input (voxel
//!   stride `XS`, a compile-time constant so that every broadcast is one base register plus a
//!   displacement);
//! - [`pointwise_tile`]: 16 voxels in the lanes times 16 output channels, on channels-first data (a
//!   1x1x1 convolution);
//! - [`weight_tile`]: `CB` consecutive input channels of one tap times `NB` registers of
//!   output-gradient channels, accumulated over every output voxel;
//! - [`planar_tile`] and [`planar_weight_tile`]: the same two products on channels-first
//!   (planar) data with 16 voxels along x in the lanes (the `planar` module's layout): `NV`
//!   vectors of voxels times `OB` output channels, each input value a vector load and each
//!   weight a broadcast; and `TB` taps times `OB` output-gradient channels, summed over
//!   segments of 16 voxels (the lanes past a row's end masked off).
//!
//! This file, its AVX2 counterpart `avx2.rs` (the same kernels for CPUs without AVX-512) and
//! the wrappers of `kernels.rs` are the engine's only `unsafe` pointer code (`nn/simd.rs`,
//! `allocator.rs` and `threads.rs` hold the only other `unsafe`: calls into target-feature
//! functions, into `mallopt` and one `set_var`): `core::arch` intrinsics on raw pointers inside
//! `#[target_feature(enable = "avx512f")]` functions. It is confined
//! here because the safe alternatives do not reach gemm speed: the default x86-64 target has no
//! FMA or AVX, so plain code autovectorises to 4-lane SSE2, and safe SIMD dispatch needs a
//! crate the engine does not depend on. Safety rests on two checks: the CPU supports AVX-512F
//! (checked by `forward_kernel`, `weight_kernel` and `pointwise_kernel` before they hand out a
//! kernel), and every pointer offset a kernel reads or writes lies inside its slice (asserted
//! per call by the wrappers, from the same bounds the loops use).
#![allow(unsafe_code)]

#[cfg(target_arch = "x86_64")]
use core::arch::x86_64::{
    __m512, _mm512_fmadd_ps, _mm512_loadu_ps, _mm512_maskz_loadu_ps, _mm512_set1_ps,
    _mm512_setzero_ps, _mm512_storeu_ps,
};

// Lanes of one zmm register of f32: one block of the packed layouts.
use super::LANES;
use super::{ForwardFn, PlanarFn, PlanarWeightFn, PointwiseFn, WeightFn};

/// Whether this CPU runs the kernels.
pub(super) fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// `out[r V + v][j * 16 + l] = sum over taps t and channels ci < c of
/// x[r * row_step + taps[t] + v * XS + ci] * w[(t * c + ci) * NB * 16 + j * 16 + l]` for
/// `r < R`, `v < V`: `R` rows of `V` voxels.
///
/// # Safety
/// AVX-512F is available; `x + (R - 1) * row_step + taps[t] + (V - 1) * XS + c` is in bounds
/// for every tap, `w` holds `taps.len() * c * NB * 16` elements and `out` has room for
/// `R * V * NB * 16`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn forward_tile<const XS: usize, const NB: usize, const V: usize, const R: usize>(
    x: *const f32,
    row_step: usize,
    taps: &[usize],
    c: usize,
    w: *const f32,
    out: *mut f32,
) {
    let mut acc = [[[_mm512_setzero_ps(); NB]; V]; R];
    let mut wp = w;
    for &t in taps {
        // SAFETY: in bounds by the caller's contract.
        let xt: [*const f32; R] = core::array::from_fn(|r| unsafe { x.add(r * row_step + t) });
        for ci in 0..c {
            let mut wv = [_mm512_setzero_ps(); NB];
            for (j, r) in wv.iter_mut().enumerate() {
                // SAFETY: row (t, ci) of the weights has NB * 16 elements.
                *r = unsafe { _mm512_loadu_ps(wp.add(j * LANES)) };
            }
            for (acc_r, xr) in acc.iter_mut().zip(&xt) {
                for (v, acc_v) in acc_r.iter_mut().enumerate() {
                    // SAFETY: see the contract.
                    let a = _mm512_set1_ps(unsafe { *xr.add(v * XS + ci) });
                    for (s, wj) in acc_v.iter_mut().zip(&wv) {
                        *s = _mm512_fmadd_ps(a, *wj, *s);
                    }
                }
            }
            // SAFETY: at most one past the end of the weights.
            wp = unsafe { wp.add(NB * LANES) };
        }
    }
    for (r, acc_r) in acc.iter().enumerate() {
        // SAFETY: `out` has room for R * V * NB * 16 elements.
        unsafe { store(acc_r, out.add(r * V * NB * LANES)) };
    }
}

/// Writes a `[R][NB]` register tile to `out`, row-major.
///
/// # Safety
/// AVX-512F is available and `out` has room for `R * NB * 16` elements.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn store<const NB: usize, const R: usize>(acc: &[[__m512; NB]; R], out: *mut f32) {
    for (r, row) in acc.iter().enumerate() {
        for (j, s) in row.iter().enumerate() {
            // SAFETY: the contract gives `out` room for R * NB * 16 elements.
            unsafe { _mm512_storeu_ps(out.add((r * NB + j) * LANES), *s) };
        }
    }
}

/// `out[r][j * 16 + l] = sum over rows i and voxels v < n of x[rows[i] + v * xs + r] *
/// dy[(i * n + v) * NB * 16 + j * 16 + l]` for `r < CB`.
///
/// # Safety
/// AVX-512F is available; `x + rows[i] + (n - 1) * xs + CB` is in bounds for every row, `dy`
/// holds `rows.len() * n * NB * 16` elements and `out` has room for `CB * NB * 16`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn weight_tile<const NB: usize, const CB: usize>(
    x: *const f32,
    rows: &[usize],
    n: usize,
    xs: usize,
    dy: *const f32,
    out: *mut f32,
) {
    let mut acc = [[_mm512_setzero_ps(); NB]; CB];
    let mut dp = dy;
    for &row in rows {
        // SAFETY: in bounds by the caller's contract.
        let mut xp = unsafe { x.add(row) };
        for _ in 0..n {
            let mut g = [_mm512_setzero_ps(); NB];
            for (j, r) in g.iter_mut().enumerate() {
                // SAFETY: voxel (row, v) of dy has NB * 16 elements.
                *r = unsafe { _mm512_loadu_ps(dp.add(j * LANES)) };
            }
            for (ci, acc_c) in acc.iter_mut().enumerate() {
                // SAFETY: see the contract.
                let a = _mm512_set1_ps(unsafe { *xp.add(ci) });
                for (s, gj) in acc_c.iter_mut().zip(&g) {
                    *s = _mm512_fmadd_ps(a, *gj, *s);
                }
            }
            xp = xp.wrapping_add(xs);
            // SAFETY: at most one past the end of dy.
            dp = unsafe { dp.add(NB * LANES) };
        }
    }
    // SAFETY: `out` has room for CB * NB * 16 elements.
    unsafe { store(&acc, out) };
}

/// `out[o][l] = sum over kk < k of w[kk * w_stride + o] * a[kk * a_stride + l]` for
/// `o < 16`, `l < 16`: 16 voxels (the lanes) of 16 output channels of a pointwise convolution on
/// channels-first data.
///
/// # Safety
/// AVX-512F is available; `a + (k - 1) * a_stride + 16` and `w + (k - 1) * w_stride + 16` are
/// in bounds and `out` has room for 256 elements.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn pointwise_tile(
    a: *const f32,
    a_stride: usize,
    k: usize,
    w: *const f32,
    w_stride: usize,
    out: *mut f32,
) {
    let mut acc = [[_mm512_setzero_ps(); 1]; LANES];
    for kk in 0..k {
        // SAFETY: in bounds by the contract.
        let av = unsafe { _mm512_loadu_ps(a.add(kk * a_stride)) };
        let wk = unsafe { w.add(kk * w_stride) };
        for (o, s) in acc.iter_mut().enumerate() {
            // SAFETY: in bounds by the contract.
            let wo = _mm512_set1_ps(unsafe { *wk.add(o) });
            s[0] = _mm512_fmadd_ps(wo, av, s[0]);
        }
    }
    // SAFETY: `out` has room for 16 * 16 elements.
    unsafe { store(&acc, out) };
}

/// The pointwise kernel ([`pointwise_tile`]), or `None` if the CPU lacks AVX-512F.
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
    ($xs:expr, $nb:literal, $v:literal, $r:literal) => {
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

/// `(nb, v, r)` forward tiles compiled: `nb` registers of output channels for `r` rows of `v`
/// voxels, about 16 to 24 accumulators. Each `(nb, v)` also has a one-row variant.
pub(super) const FORWARD_TILES: [(usize, usize, usize); 8] = [
    (1, 16, 1),
    (1, 8, 2),
    (1, 4, 4),
    (2, 8, 1),
    (2, 4, 2),
    (3, 8, 1),
    (3, 4, 2),
    (4, 4, 1),
];

/// The forward kernel ([`forward_tile`]), or `None` if the CPU lacks AVX-512F or the
/// combination is not compiled (voxel strides `xs`: `stride * channels` with the channels a
/// multiple of 8 up to 64 and the stride 1 or 2; `(nb, v, r)`: [`FORWARD_TILES`] and
/// `(nb, v, 1)`).
pub(super) fn forward_kernel(xs: usize, nb: usize, v: usize, r: usize) -> Option<ForwardFn> {
    if !available() {
        return None;
    }
    #[cfg(target_arch = "x86_64")]
    {
        match (nb, v, r) {
            (1, 16, 1) => forward_for_xs!(xs, 1, 16, 1),
            (1, 8, 2) => forward_for_xs!(xs, 1, 8, 2),
            (1, 8, 1) => forward_for_xs!(xs, 1, 8, 1),
            (1, 4, 4) => forward_for_xs!(xs, 1, 4, 4),
            (1, 4, 1) => forward_for_xs!(xs, 1, 4, 1),
            (2, 8, 1) => forward_for_xs!(xs, 2, 8, 1),
            (2, 4, 2) => forward_for_xs!(xs, 2, 4, 2),
            (2, 4, 1) => forward_for_xs!(xs, 2, 4, 1),
            (3, 8, 1) => forward_for_xs!(xs, 3, 8, 1),
            (3, 4, 2) => forward_for_xs!(xs, 3, 4, 2),
            (3, 4, 1) => forward_for_xs!(xs, 3, 4, 1),
            (4, 4, 1) => forward_for_xs!(xs, 4, 4, 1),
            _ => None,
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (xs, nb, v, r);
        None
    }
}

/// The weight-gradient kernel ([`weight_tile`]) for `nb` registers of output-gradient
/// channels and `cb` input channels, or `None` if the CPU lacks AVX-512F or `(nb, cb)` is not
/// one of `(1, 16)`, `(1, 8)`, `(2, 8)`, `(3, 8)`, `(4, 4)`.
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

/// `out[(oi * NV + j) * 16 + l] = sum over kk of x[bases[j] + offs[kk] + l] * w[kk * OB + oi]`
/// for `oi < OB`, `j < NV`, `l < 16`: `NV` vectors of 16 voxels (planar data) times `OB`
/// output channels.
///
/// # Safety
/// AVX-512F is available; `bases` has `NV` entries; `x + bases[j] + offs[kk] + 16` is in bounds
/// for every `j` and `kk`, `w` holds `offs.len() * OB` elements and `out` has room for
/// `OB * NV * 16`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn planar_tile<const NV: usize, const OB: usize>(
    x: *const f32,
    bases: &[usize],
    offs: &[usize],
    w: *const f32,
    out: *mut f32,
) {
    let mut acc = [[_mm512_setzero_ps(); OB]; NV];
    // SAFETY: in bounds by the caller's contract.
    let xb: [*const f32; NV] = core::array::from_fn(|j| unsafe { x.add(bases[j]) });
    let mut wp = w;
    for &off in offs {
        // SAFETY: in bounds by the contract.
        let xv: [__m512; NV] = core::array::from_fn(|j| unsafe { _mm512_loadu_ps(xb[j].add(off)) });
        for oi in 0..OB {
            // SAFETY: row kk of the weights has OB elements.
            let wv = _mm512_set1_ps(unsafe { *wp.add(oi) });
            for (acc_j, xj) in acc.iter_mut().zip(&xv) {
                acc_j[oi] = _mm512_fmadd_ps(*xj, wv, acc_j[oi]);
            }
        }
        // SAFETY: at most one past the end of the weights.
        wp = unsafe { wp.add(OB) };
    }
    for oi in 0..OB {
        for (j, acc_j) in acc.iter().enumerate() {
            // SAFETY: `out` has room for OB * NV * 16 elements.
            unsafe { _mm512_storeu_ps(out.add((oi * NV + j) * LANES), acc_j[oi]) };
        }
    }
}

/// `out[(t * OB + oi) * 16 + l] += sum over segments [xs, ds, n] with l < n of
/// x[xs + taps[t] + l] * dy[ds + ochan[oi] + l]` for `t < TB`, `oi < OB`: `TB` taps times `OB`
/// output-gradient channels of a planar weight gradient, over segments of at most 16 voxels,
/// added to the lane-wise partial sums in `out` (the caller adds the lanes up).
///
/// # Safety
/// AVX-512F is available; `taps` has `TB` and `ochan` `OB` entries; for every segment
/// `n <= 16`, `x + xs + taps[t] + 16` and `dy + ds + ochan[oi] + n` are in bounds, and `out` holds
/// `TB * OB * 16` elements.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn planar_weight_tile<const TB: usize, const OB: usize>(
    x: *const f32,
    dy: *const f32,
    segs: &[[usize; 3]],
    taps: &[usize],
    ochan: &[usize],
    out: *mut f32,
) {
    // SAFETY: `out` holds TB * OB * 16 elements.
    let mut acc: [[__m512; OB]; TB] = core::array::from_fn(|t| {
        core::array::from_fn(|oi| unsafe { _mm512_loadu_ps(out.add((t * OB + oi) * LANES)) })
    });
    for &[xs, ds, n] in segs {
        let mask = ((1u32 << n) - 1) as u16;
        // SAFETY: lanes below n are in bounds by the contract; the others are not read.
        let g: [__m512; OB] = core::array::from_fn(|oi| unsafe {
            _mm512_maskz_loadu_ps(mask, dy.add(ds + ochan[oi]))
        });
        for (t, acc_t) in acc.iter_mut().enumerate() {
            // SAFETY: in bounds by the contract.
            let xv = unsafe { _mm512_loadu_ps(x.add(xs + taps[t])) };
            for (s, gj) in acc_t.iter_mut().zip(&g) {
                *s = _mm512_fmadd_ps(xv, *gj, *s);
            }
        }
    }
    for (t, acc_t) in acc.iter().enumerate() {
        for (oi, s) in acc_t.iter().enumerate() {
            // SAFETY: `out` holds TB * OB * 16 elements.
            unsafe { _mm512_storeu_ps(out.add((t * OB + oi) * LANES), *s) };
        }
    }
}

/// Voxel vectors and output channels `(nv, ob)` of the planar forward tiles compiled (each
/// also with one vector, `(1, ob)`).
pub(super) const PLANAR_TILE: (usize, usize) = (3, 8);

/// Taps and output-gradient channels `(tb, ob)` of the planar weight-gradient tiles compiled:
/// three taps (a kernel row) by 6 or 7 channels (7: the detail decoder's seven bands), or one
/// tap by 12.
pub(super) const PLANAR_WEIGHT_TILES: [(usize, usize); 3] = [(3, 6), (3, 7), (1, 12)];

/// The planar forward kernel ([`planar_tile`]) of `nv` vectors by `ob` channels, or `None` if
/// the CPU lacks AVX-512F or the tile is not compiled.
pub(super) fn planar_kernel(nv: usize, ob: usize) -> Option<PlanarFn> {
    if !available() {
        return None;
    }
    #[cfg(target_arch = "x86_64")]
    {
        match (nv, ob) {
            (3, 8) => Some(planar_tile::<3, 8> as PlanarFn),
            (1, 8) => Some(planar_tile::<1, 8> as PlanarFn),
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
/// or `None` if the CPU lacks AVX-512F or the tile is not compiled.
pub(super) fn planar_weight_kernel(tb: usize, ob: usize) -> Option<PlanarWeightFn> {
    if !available() {
        return None;
    }
    #[cfg(target_arch = "x86_64")]
    {
        match (tb, ob) {
            (3, 6) => Some(planar_weight_tile::<3, 6> as PlanarWeightFn),
            (3, 7) => Some(planar_weight_tile::<3, 7> as PlanarWeightFn),
            (1, 12) => Some(planar_weight_tile::<1, 12> as PlanarWeightFn),
            _ => None,
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (tb, ob);
        None
    }
}
