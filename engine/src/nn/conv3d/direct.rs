//! Direct (implicit-GEMM) f32 convolution for small channel counts: no column matrix.
//!
//! For up to [`MAX_CHANNELS`] input and output channels, im2col + gemm spends most of its time
//! outside the multiply (writing and re-reading a column matrix 27 times the input, transposes,
//! thread dispatch per gemm). This path instead:
//!
//! 1. copies the NCDHW input once into a zero-padded channels-last volume
//!    `xp [b, d + 2p, h + 2p, w + 2p, cp]` (`cp`: the channels rounded up to 8), so every tap of
//!    every output voxel reads in bounds without a branch, at offset
//!    `voxel base + ((kz hp + ky) wp + kx) cp`;
//! 2. forward: for each output plane (parallel over `(b, z)`), tiles of `R` rows of `V` voxels
//!    along x are computed by a register-tiled kernel (`kernels::Forward`: `forward_tile` of
//!    `avx512.rs`, or of `avx2.rs` without AVX-512; several rows when the rows are short, so
//!    that a tile keeps 16 to 24 accumulators on AVX-512, 12 on AVX2): the output channels in
//!    the lanes, the weights packed `[tap][c][o padded to 16]`, the input values broadcast
//!    straight from `xp` (the implicit left matrix of the gemm). The channels-last result is
//!    transposed back to NCDHW;
//! 3. input gradient: for stride 1 the same forward on `dY` with the flipped, channel-swapped
//!    kernel and padding `k - 1 - p`; otherwise (stride 2) the input voxels split into
//!    `stride^3` classes by index modulo the stride, each a stride-1 convolution of the padded
//!    `dY` with the sub-kernel of the taps that reach it, on the same kernel (see
//!    `input_grad_by_residue`);
//! 4. weight gradient: `dW[tap][c][o] = sum over voxels v of xp[v + tap][c] dY[v][o]`, one
//!    register block per (tap, 8 or 16 input channels) streaming every voxel
//!    (`kernels::WeightGrad`: `weight_tile` of either set), with `dY` channels-last; blocks
//!    (and, when there are few of them, slices of the output rows, summed afterwards) run in
//!    parallel.
//!
//! Pointwise convolutions (1x1x1, stride 1, no padding) skip the channels-last copies: the
//! forward and the input gradient are one product on the NCDHW data with 16 voxels in the
//! lanes (`pointwise`); their weight gradient takes step 4.
//!
//! The instruction set is chosen once per pass (`kernels::selected`): AVX-512F where the CPU
//! has it, else AVX2 + FMA; the environment variable `CNS_CONV_ISA` (`avx512`, `avx2` or
//! `none`, read once) overrides it, e.g. to run the AVX2 kernels or the im2col path on an
//! AVX-512 machine. Every function returns `None` where the path does not apply (neither set,
//! too many channels, stride other than 1 or 2, a kernel tile that is not compiled) and the
//! caller falls back to im2col + gemm. Scratch buffers come from the per-thread pool of the
//! `cpu` module. Memory is not chunked like the im2col path's: the copies are about the size of
//! the input and output (the padded input grows by `(1 + 2p / n)^3`).

use candle_core::{CpuStorage, Layout, Result};
use rayon::prelude::*;

use super::super::im2col::{ConvGeom, transpose_into};
use super::cpu::{contiguous, flipped_geometry, give, is_pointwise, take};

mod avx2;
mod avx512;
mod kernels;
mod planar;

pub(crate) use kernels::Isa;
#[cfg(test)]
pub(crate) use kernels::with_isa;
use kernels::{Forward, LANES, WeightGrad, record, selected};

/// The signature of the forward kernels (`forward_tile` of `avx512.rs` and `avx2.rs`).
type ForwardFn = unsafe fn(*const f32, usize, &[usize], usize, *const f32, *mut f32);

/// The signature of the weight-gradient kernels (`weight_tile`).
type WeightFn = unsafe fn(*const f32, &[usize], usize, usize, *const f32, *mut f32);

/// The signature of the pointwise kernels (`pointwise_tile`).
type PointwiseFn = unsafe fn(*const f32, usize, usize, *const f32, usize, *mut f32);

/// The signature of the planar forward kernels (`planar_tile`).
type PlanarFn = unsafe fn(*const f32, &[usize], &[usize], *const f32, *mut f32);

/// The signature of the planar weight-gradient kernels (`planar_weight_tile`).
type PlanarWeightFn =
    unsafe fn(*const f32, *const f32, &[[usize; 3]], &[usize], &[usize], *mut f32);

/// Most input and output channels of the channels-last kernels (4 registers of output
/// channels).
pub(crate) const MAX_CHANNELS: usize = 64;

/// Whether the direct path handles convolutions of geometry `g` (given an instruction set).
pub(crate) fn supports(g: &ConvGeom) -> bool {
    (1..=MAX_CHANNELS).contains(&g.c)
        && (1..=MAX_CHANNELS).contains(&g.o)
        && matches!(g.stride, 1 | 2)
        && g.ow > 0
}

/// Whether an instruction set is selected on this thread, [`supports`] holds and every kernel
/// the three passes of `g` need is compiled (for the tests: a case for which this holds
/// exercises the direct path).
#[cfg(test)]
pub(crate) fn runs(g: &ConvGeom) -> bool {
    let nb = registers(g.o);
    let Some(isa) = selected() else {
        return false;
    };
    let channels_last = supports(g) && forward_kernels(isa, g).is_some();
    let planar = |g: &ConvGeom| !is_pointwise(g) && planar::applies(isa, g);
    let forward = planar(g) || channels_last;
    let input = match flipped_geometry(g) {
        Some(gt) => planar(&gt) || (supports(&gt) && forward_kernels(isa, &gt).is_some()),
        None => channels_last,
    };
    let weight = (planar::applies(isa, g) && planar_weight_grad(g))
        || (supports(g)
            && WeightGrad::new(isa, nb, block_channels(nb, padded_channels(g.c))).is_some());
    forward && input && weight
}

/// Whether the weight gradient of `g` (where the planar path applies) is the planar one: fewer
/// than 8 input or output channels, or more than the channels-last kernels take.
fn planar_weight_grad(g: &ConvGeom) -> bool {
    g.c < 8 || g.o < 8 || !supports(g)
}

/// The padded channel count (a multiple of 8) that is the voxel stride of [`Padded`].
fn padded_channels(c: usize) -> usize {
    c.next_multiple_of(8)
}

/// Input channels per weight-gradient block for `nb` registers and `cp` padded channels.
fn block_channels(nb: usize, cp: usize) -> usize {
    match nb {
        1 if cp.is_multiple_of(16) => 16,
        4 => 4,
        _ => 8,
    }
}

/// Output-channel registers per voxel.
fn registers(o: usize) -> usize {
    o.div_ceil(LANES)
}

/// A zero-padded channels-last copy of an NCDHW volume.
struct Padded {
    data: Vec<f32>,
    /// Padded depth, height, width and channels.
    dims: [usize; 4],
}

impl Padded {
    /// `x` (`[g.b, g.c, g.d, g.h, g.w]`) padded by `g.pad` on every side, channels rounded up
    /// to 8, with slack at the end for the tiles' unused voxels.
    fn new(x: &[f32], g: &ConvGeom) -> Self {
        let p = [g.pad; 3];
        Self::with_padding(x, (g.b, g.c), [g.d, g.h, g.w], p, p, g.stride)
    }

    /// `x` (`[b, c, d, h, w]`) padded by `lo` zeros before and `hi` after each spatial axis,
    /// with slack for tiles of voxels `stride` apart.
    fn with_padding(
        x: &[f32],
        (b, c): (usize, usize),
        [d, h, w]: [usize; 3],
        lo: [usize; 3],
        hi: [usize; 3],
        stride: usize,
    ) -> Self {
        let (dp, hp, wp) = (d + lo[0] + hi[0], h + lo[1] + hi[1], w + lo[2] + hi[2]);
        let cp = padded_channels(c);
        let plane = hp * wp * cp;
        let slack = 16 * stride * cp + cp;
        let mut data = take::<f32>(b * dp * plane + slack);
        data[b * dp * plane..].fill(0.0);
        let hw = h * w;
        data[..b * dp * plane]
            .par_chunks_mut(plane)
            .enumerate()
            .for_each(|(i, dst)| {
                let (bi, zp) = (i / dp, i % dp);
                let Some(z) = zp.checked_sub(lo[0]).filter(|&z| z < d) else {
                    dst.fill(0.0);
                    return;
                };
                if cp == c {
                    // Zero only the halo: the rows above and below, then each row's ends.
                    let row = wp * cp;
                    dst[..lo[1] * row].fill(0.0);
                    dst[(lo[1] + h) * row..].fill(0.0);
                    for r in dst[lo[1] * row..(lo[1] + h) * row].chunks_exact_mut(row) {
                        r[..lo[2] * cp].fill(0.0);
                        r[(lo[2] + w) * cp..].fill(0.0);
                    }
                } else {
                    dst.fill(0.0);
                }
                // Row y of every channel (d h w apart) into the voxels of padded row y.
                for y in 0..h {
                    let src = &x[(bi * c * d + z) * hw + y * w..];
                    let dst_row = &mut dst[((y + lo[1]) * wp + lo[2]) * cp..];
                    transpose_into(src, d * hw, c, w, dst_row, cp);
                }
            });
        Self {
            data,
            dims: [dp, hp, wp, cp],
        }
    }

    /// Element offsets of the kernel taps `(kz, ky, kx)`, in weight order.
    fn taps(&self, g: &ConvGeom) -> Vec<usize> {
        let [_, hp, wp, cp] = self.dims;
        let mut taps = Vec::with_capacity(g.kd * g.kh * g.kw);
        for kz in 0..g.kd {
            for ky in 0..g.kh {
                for kx in 0..g.kw {
                    taps.push(((kz * hp + ky) * wp + kx) * cp);
                }
            }
        }
        taps
    }

    /// Offset of the first tap of output row `(b, z, y)`, for rows numbered `(b od + z) oh + y`.
    fn row_base(&self, g: &ConvGeom, row: usize) -> usize {
        let [dp, hp, wp, cp] = self.dims;
        let (bz, y) = (row / g.oh, row % g.oh);
        let (b, z) = (bz / g.od, bz % g.od);
        ((b * dp + z * g.stride) * hp + y * g.stride) * wp * cp
    }
}

/// The weight `[o, c, kvol]` packed for the forward kernel: `[kvol][c][o rounded up to 16]`.
fn pack_forward(w: &[f32], g: &ConvGeom) -> Vec<f32> {
    let kvol = g.kd * g.kh * g.kw;
    let op = registers(g.o) * LANES;
    let mut out = vec![0.0; kvol * g.c * op];
    for (row, dst) in out.chunks_exact_mut(op).enumerate() {
        let (t, ch) = (row / g.c, row % g.c);
        for (o, d) in dst[..g.o].iter_mut().enumerate() {
            *d = w[(o * g.c + ch) * kvol + t];
        }
    }
    out
}

/// The weight `[o, c, kvol]` packed for the input gradient's forward kernel: flipped along the
/// taps, channels swapped, `[kvol][o][c rounded up to 16]`.
fn pack_flipped(w: &[f32], g: &ConvGeom) -> Vec<f32> {
    let kvol = g.kd * g.kh * g.kw;
    let cp = registers(g.c) * LANES;
    let mut out = vec![0.0; kvol * g.o * cp];
    for (row, dst) in out.chunks_exact_mut(cp).enumerate() {
        let (t, o) = (row / g.o, row % g.o);
        for (ch, d) in dst[..g.c].iter_mut().enumerate() {
            *d = w[(o * g.c + ch) * kvol + (kvol - 1 - t)];
        }
    }
    out
}

/// The widest compiled tile of `isa` of `nb` registers for rows of `len` voxels (at least 4
/// voxels; the excess of a row's last tile is computed and discarded): `(v, rows)`.
fn tile_for(isa: Isa, nb: usize, len: usize) -> Option<(usize, usize)> {
    Forward::tiles(isa)
        .iter()
        .filter(|&&(n, v, _)| n == nb && v <= len.max(4))
        .max_by_key(|&&(_, v, _)| v)
        .map(|&(_, v, r)| (v, r))
}

/// The forward kernels for `g`: tiles of several rows, and of one row for the rest.
fn forward_kernels(isa: Isa, g: &ConvGeom) -> Option<(Forward, Forward)> {
    let nb = registers(g.o);
    let xs = g.stride * padded_channels(g.c);
    let (v, r) = tile_for(isa, nb, g.ow)?;
    Some((
        Forward::new(isa, xs, nb, v, r)?,
        Forward::new(isa, xs, nb, v, 1)?,
    ))
}

/// `y = conv(x, w) + bias` (NCDHW in and out; no bias if `None`) with the packed weights `wpk`
/// of [`pack_forward`]. The bias is added as each tile is copied out.
fn conv(isa: Isa, x: &[f32], wpk: &[f32], g: &ConvGeom, bias: Option<&[f32]>) -> Option<Vec<f32>> {
    if !supports(g) {
        return None;
    }
    let (multi, single) = forward_kernels(isa, g)?;
    let xp = Padded::new(x, g);
    let taps = xp.taps(g);
    let (o, ow, v) = (g.o, g.ow, multi.voxels());
    let op = registers(o) * LANES;
    let xs = g.stride * xp.dims[3];
    let row_step = g.stride * xp.dims[2] * xp.dims[3];
    let mut ycl = take::<f32>(g.b * g.out_volume() * o);
    // One task per output plane (b, z), in tiles of `multi.rows()` rows and `v` voxels.
    ycl.par_chunks_mut(g.oh * ow * o)
        .enumerate()
        .for_each(|(plane, dst)| {
            let mut tile = [0.0; 3 * 8 * LANES];
            let mut y = 0;
            while y < g.oh {
                let kernel = if y + multi.rows() <= g.oh {
                    multi
                } else {
                    single
                };
                let base = xp.row_base(g, plane * g.oh + y);
                for x0 in (0..ow).step_by(v) {
                    kernel.run(
                        &xp.data,
                        (base + x0 * xs, row_step),
                        &taps,
                        g.c,
                        wpk,
                        &mut tile,
                    );
                    for r in 0..kernel.rows() {
                        let row = &mut dst[(y + r) * ow * o..][..ow * o];
                        for (dv, tv) in row[x0 * o..]
                            .chunks_exact_mut(o)
                            .zip(tile[r * v * op..].chunks_exact(op))
                            .take(v)
                        {
                            match bias {
                                Some(bias) => {
                                    for ((d, &t), &b) in dv.iter_mut().zip(tv).zip(bias) {
                                        *d = t + b;
                                    }
                                }
                                None => dv.copy_from_slice(&tv[..o]),
                            }
                        }
                    }
                }
                y += kernel.rows();
            }
        });
    let vol = g.out_volume();
    let mut y = vec![0.0; ycl.len()];
    for b in 0..g.b {
        transpose_into(&ycl[b * vol * o..], o, vol, o, &mut y[b * o * vol..], vol);
    }
    give(ycl);
    give(xp.data);
    Some(y)
}

/// Voxels per task of [`pointwise`] (a multiple of 16).
const POINTWISE_CHUNK: usize = 512;

/// A pointwise product on channels-first data: `out[b][n][v] = sum over kk < k of
/// wpk[kk][n] a[b][kk][v]` (`wpk` is `[k][n rounded up to 16]`), in tiles of 16 voxels (the
/// lanes) by 16 of the `n` outputs; tasks are runs of [`POINTWISE_CHUNK`] voxels, each given
/// its pieces of the `n` output rows.
fn pointwise(
    isa: Isa,
    a: &[f32],
    (b, k, vol): (usize, usize, usize),
    wpk: &[f32],
    n: usize,
) -> Option<Vec<f32>> {
    let kernel = kernels::pointwise(isa)?;
    let np = registers(n) * LANES;
    let mut out = vec![0.0; b * n * vol];
    let per_batch = vol.div_ceil(POINTWISE_CHUNK);
    let mut jobs: Vec<Vec<&mut [f32]>> =
        (0..b * per_batch).map(|_| Vec::with_capacity(n)).collect();
    for (row, dst) in out.chunks_mut(vol).enumerate() {
        for (i, piece) in dst.chunks_mut(POINTWISE_CHUNK).enumerate() {
            jobs[(row / n) * per_batch + i].push(piece);
        }
    }
    jobs.into_par_iter()
        .enumerate()
        .for_each(|(job, mut rows)| {
            let (bi, v0) = (job / per_batch, (job % per_batch) * POINTWISE_CHUNK);
            let a_b = &a[bi * k * vol..][..k * vol];
            let mut tile = [0.0; LANES * LANES];
            let mut tail = Vec::new();
            let len = rows.first().map_or(0, |r| r.len());
            for v in (0..len).step_by(LANES) {
                let lanes = LANES.min(len - v);
                // The last columns of the last channel may end before 16 lanes: copy them out.
                let (src, stride) = if v0 + v + LANES <= vol {
                    (&a_b[v0 + v..], vol)
                } else {
                    tail.clear();
                    tail.resize(k * LANES, 0.0);
                    for (kk, t) in tail.chunks_exact_mut(LANES).enumerate() {
                        t[..lanes].copy_from_slice(&a_b[kk * vol + v0 + v..][..lanes]);
                    }
                    (&tail[..], LANES)
                };
                for ob in (0..n).step_by(LANES) {
                    kernel.run((src, stride), k, (&wpk[ob..], np), &mut tile);
                    for (o, dst) in rows[ob..].iter_mut().take(LANES).enumerate() {
                        dst[v..v + lanes].copy_from_slice(&tile[o * LANES..][..lanes]);
                    }
                }
            }
        });
    Some(out)
}

/// The instruction set a pass on `storage` (the first operand) with geometry `g` runs with,
/// or `None` where the direct path does not apply (not f32, a geometry it does not handle, no
/// set with kernels on this CPU).
fn applies(storage: &CpuStorage, g: &ConvGeom) -> Option<Isa> {
    let isa = selected()?;
    (matches!(storage, CpuStorage::F32(_)) && supports(g)).then_some(isa)
}

/// The instruction set for the planar path (`planar.rs`) on `storage` with geometry `g`, or
/// `None` where it does not apply (the callers narrow it further: pointwise convolutions keep
/// their own forward, the weight gradient is planar only where [`planar_weight_grad`] says).
fn applies_planar(storage: &CpuStorage, g: &ConvGeom) -> Option<Isa> {
    let isa = selected()?;
    (matches!(storage, CpuStorage::F32(_)) && planar::applies(isa, g)).then_some(isa)
}

/// A direct pass's result as a storage, counted for the tests.
fn counted(isa: Isa, v: Vec<f32>) -> CpuStorage {
    record(isa);
    CpuStorage::F32(v)
}

/// Forward pass on f32 storages, `None` where the direct path does not apply.
pub(crate) fn forward(
    x: &CpuStorage,
    xl: &Layout,
    w: &CpuStorage,
    wl: &Layout,
    g: &ConvGeom,
    bias: Option<&[f32]>,
) -> Result<Option<CpuStorage>> {
    if let Some(isa) = applies_planar(x, g).filter(|_| !is_pointwise(g)) {
        let x = contiguous::<f32>(x, xl, "input")?;
        let w = contiguous::<f32>(w, wl, "weight")?;
        let kvol = g.kd * g.kh * g.kw;
        let weight = |o: usize, ci: usize, t: usize| w[(o * g.c + ci) * kvol + t];
        return Ok(planar::conv(isa, x, g, weight, bias).map(|v| counted(isa, v)));
    }
    let Some(isa) = applies(x, g) else {
        return Ok(None);
    };
    let x = contiguous::<f32>(x, xl, "input")?;
    let w = contiguous::<f32>(w, wl, "weight")?;
    let y = if is_pointwise(g) {
        pointwise(isa, x, (g.b, g.c, g.in_volume()), &pack_forward(w, g), g.o).map(|mut y| {
            if let Some(bias) = bias {
                super::super::bias::add_bias_in_place(&mut y, bias, g.in_volume());
            }
            y
        })
    } else {
        conv(isa, x, &pack_forward(w, g), g, bias)
    };
    Ok(y.map(|v| counted(isa, v)))
}

/// Input gradient on f32 storages for stride 1 (the flipped-kernel forward), `None` where the
/// direct path does not apply.
pub(crate) fn backward_input(
    dy: &CpuStorage,
    dyl: &Layout,
    w: &CpuStorage,
    wl: &Layout,
    g: &ConvGeom,
) -> Result<Option<CpuStorage>> {
    if let Some(gt) = flipped_geometry(g)
        && let Some(isa) = applies_planar(dy, &gt).filter(|_| !is_pointwise(g))
    {
        let dy = contiguous::<f32>(dy, dyl, "output gradient")?;
        let w = contiguous::<f32>(w, wl, "weight")?;
        let kvol = g.kd * g.kh * g.kw;
        // Flipped and channel-swapped: W'[o'][c'][t] = W[c'][o'][kvol - 1 - t].
        let weight = |o: usize, ci: usize, t: usize| w[(ci * g.c + o) * kvol + (kvol - 1 - t)];
        return Ok(planar::conv(isa, dy, &gt, weight, None).map(|v| counted(isa, v)));
    }
    let Some(isa) = applies(dy, g) else {
        return Ok(None);
    };
    let dy = contiguous::<f32>(dy, dyl, "output gradient")?;
    let w = contiguous::<f32>(w, wl, "weight")?;
    let dx = match flipped_geometry(g) {
        Some(_) if is_pointwise(g) => pointwise(
            isa,
            dy,
            (g.b, g.o, g.out_volume()),
            &pack_flipped(w, g),
            g.c,
        ),
        Some(gt) => conv(isa, dy, &pack_flipped(w, g), &gt, None),
        None => input_grad_by_residue(isa, dy, w, g),
    };
    Ok(dx.map(|v| counted(isa, v)))
}

/// Along one axis (kernel `k`, stride `s`, padding `p`), for each residue `r < s` of the input
/// index: the kernel offsets `kk` that reach input `i = s m + r` and the output offset `q`
/// (`dY[m + q]`) each reads, `q = (r + p - kk) / s`.
fn residue_taps(k: usize, s: usize, p: usize) -> Vec<Vec<(usize, isize)>> {
    (0..s)
        .map(|r| {
            (0..k)
                .filter(|&kk| (r + p + s * k - kk).is_multiple_of(s))
                .map(|kk| (kk, (r as isize + p as isize - kk as isize) / s as isize))
                .collect()
        })
        .collect()
}

/// Input gradient for any stride through the forward kernel: input voxels split into
/// `stride^3` classes by their index modulo the stride. All voxels `i = s m + r` of a class
/// receive the same kernel taps `kk`, each from `dY[m + q(kk)]`, so a class is a stride-1
/// convolution of the (asymmetrically) padded, channels-last `dY` with a sub-kernel of those
/// taps (unflipped, channels swapped). Input planes `(b, z)` run in parallel, each computing
/// its `stride^2` classes in tiles of rows.
fn input_grad_by_residue(isa: Isa, dy: &[f32], w: &[f32], g: &ConvGeom) -> Option<Vec<f32>> {
    let s = g.stride;
    let axes = [(g.d, g.od, g.kd), (g.h, g.oh, g.kh), (g.w, g.ow, g.kw)];
    let taps: Vec<Vec<Vec<(usize, isize)>>> = axes
        .iter()
        .map(|&(_, _, k)| residue_taps(k, s, g.pad))
        .collect();
    // Padding of dY so that every read m + q (m < the class length) lands inside.
    let mut lo = [0usize; 3];
    let mut hi = [0usize; 3];
    for (a, &(len, n, _)) in axes.iter().enumerate() {
        for (r, list) in taps[a].iter().enumerate() {
            let m = len.saturating_sub(r).div_ceil(s) as isize;
            for &(_, q) in list {
                lo[a] = lo[a].max((-q).max(0) as usize);
                hi[a] = hi[a].max((m + q - n as isize).max(0) as usize);
            }
        }
    }
    let dyp = Padded::with_padding(dy, (g.b, g.o), [g.od, g.oh, g.ow], lo, hi, 1);
    let [dp, hp, wp, cp] = dyp.dims;
    let nb = registers(g.c);
    let lanes = nb * LANES;
    let kvol = g.kd * g.kh * g.kw;
    // Per class (rz, ry, rx): tap offsets into dyp, packed weights [taps][o][c lanes], kernel.
    struct Class {
        taps: Vec<usize>,
        w: Vec<f32>,
        /// Tiles of several rows, and of one row for the rest.
        kernels: (Forward, Forward),
        len: usize,
    }
    let mut classes: Vec<Option<Class>> = Vec::with_capacity(s * s * s);
    for rz in 0..s {
        for ry in 0..s {
            for rx in 0..s {
                let mut offs = Vec::new();
                let mut wpk = Vec::new();
                for &(kz, qz) in &taps[0][rz] {
                    for &(ky, qy) in &taps[1][ry] {
                        for &(kx, qx) in &taps[2][rx] {
                            let at = |q: isize, l: usize| (q + l as isize) as usize;
                            offs.push(
                                ((at(qz, lo[0]) * hp + at(qy, lo[1])) * wp + at(qx, lo[2])) * cp,
                            );
                            let t = (kz * g.kh + ky) * g.kw + kx;
                            for o in 0..g.o {
                                let start = wpk.len();
                                wpk.resize(start + lanes, 0.0);
                                for (ch, d) in wpk[start..][..g.c].iter_mut().enumerate() {
                                    *d = w[(o * g.c + ch) * kvol + t];
                                }
                            }
                        }
                    }
                }
                let len = g.w.saturating_sub(rx).div_ceil(s);
                if offs.is_empty() || len == 0 {
                    classes.push(None);
                    continue;
                }
                let (v, r) = tile_for(isa, nb, len)?;
                classes.push(Some(Class {
                    taps: offs,
                    w: wpk,
                    kernels: (
                        Forward::new(isa, cp, nb, v, r)?,
                        Forward::new(isa, cp, nb, v, 1)?,
                    ),
                    len,
                }));
            }
        }
    }
    let c = g.c;
    let mut dxcl = take::<f32>(g.b * g.in_volume() * c);
    // One task per input plane (b, iz); rows iy = ry + s j of one residue ry read dY rows
    // j, j + 1, ... (one dyp row apart), so they tile several at a time.
    let row_step = wp * cp;
    let has_empty_class = classes.iter().any(Option::is_none);
    dxcl.par_chunks_mut(g.h * g.w * c)
        .enumerate()
        .for_each(|(plane, dst)| {
            // Every voxel of a class with taps is written below; the others get no gradient.
            if has_empty_class {
                dst.fill(0.0);
            }
            let (b, iz) = (plane / g.d, plane % g.d);
            let mut tile = [0.0; 3 * 8 * LANES];
            for ry in 0..s.min(g.h) {
                let n_rows = (g.h - ry).div_ceil(s);
                for rx in 0..s {
                    let Some(cl) = &classes[((iz % s) * s + ry) * s + rx] else {
                        continue;
                    };
                    let (multi, single) = cl.kernels;
                    let v = multi.voxels();
                    let mut j = 0;
                    while j < n_rows {
                        let kernel = if j + multi.rows() <= n_rows {
                            multi
                        } else {
                            single
                        };
                        let base = ((b * dp + iz / s) * hp + j) * wp * cp;
                        for m0 in (0..cl.len).step_by(v) {
                            kernel.run(
                                &dyp.data,
                                (base + m0 * cp, row_step),
                                &cl.taps,
                                g.o,
                                &cl.w,
                                &mut tile,
                            );
                            for r in 0..kernel.rows() {
                                let iy = ry + s * (j + r);
                                let row = &mut dst[iy * g.w * c..][..g.w * c];
                                for (k, tv) in tile[r * v * lanes..]
                                    .chunks_exact(lanes)
                                    .take(v.min(cl.len - m0))
                                    .enumerate()
                                {
                                    let ix = s * (m0 + k) + rx;
                                    row[ix * c..][..c].copy_from_slice(&tv[..c]);
                                }
                            }
                        }
                        j += kernel.rows();
                    }
                }
            }
        });
    give(dyp.data);
    let vol = g.in_volume();
    let mut dx = vec![0.0; dxcl.len()];
    for b in 0..g.b {
        transpose_into(&dxcl[b * vol * c..], c, vol, c, &mut dx[b * c * vol..], vol);
    }
    give(dxcl);
    Some(dx)
}

/// Weight gradient on f32 storages, `None` where the direct path does not apply.
pub(crate) fn backward_weight(
    x: &CpuStorage,
    xl: &Layout,
    dy: &CpuStorage,
    dyl: &Layout,
    g: &ConvGeom,
) -> Result<Option<CpuStorage>> {
    // The planar weight gradient streams two operands per product where the channels-last
    // one broadcasts one, so it runs at about half the rate (`cargo bench --bench nn`, dW);
    // it is taken where the channels-last kernel would idle half its lanes or more (fewer than
    // 8 input or output channels: the detail decoder's first and last convolutions) or does
    // not apply.
    if let Some(isa) = applies_planar(x, g).filter(|_| planar_weight_grad(g)) {
        let x = contiguous::<f32>(x, xl, "input")?;
        let dy = contiguous::<f32>(dy, dyl, "output gradient")?;
        return Ok(planar::weight_grad(isa, x, dy, g).map(|v| counted(isa, v)));
    }
    let Some(isa) = applies(x, g) else {
        return Ok(None);
    };
    let x = contiguous::<f32>(x, xl, "input")?;
    let dy = contiguous::<f32>(dy, dyl, "output gradient")?;
    Ok(weight_grad(isa, x, dy, g).map(|v| counted(isa, v)))
}

/// `dW [o, c, kvol]` from the NCDHW input `x` and output gradient `dy`.
fn weight_grad(isa: Isa, x: &[f32], dy: &[f32], g: &ConvGeom) -> Option<Vec<f32>> {
    let nb = registers(g.o);
    let op = nb * LANES;
    let cp = padded_channels(g.c);
    let cb = block_channels(nb, cp);
    let kernel = WeightGrad::new(isa, nb, cb)?;
    let xp = Padded::new(x, g);
    let taps = xp.taps(g);
    let kvol = taps.len();
    // dY channels last, the lanes past `o` zero.
    let vol = g.out_volume();
    let mut dycl = take::<f32>(g.b * vol * op);
    if g.o < op {
        dycl.fill(0.0);
    }
    for (b, dst) in dycl.chunks_exact_mut(vol * op).enumerate() {
        transpose_into(&dy[b * g.o * vol..], vol, g.o, vol, dst, op);
    }
    let n_rows = g.b * g.od * g.oh;
    let rows: Vec<usize> = (0..n_rows).map(|r| xp.row_base(g, r)).collect();
    // Split the rows into slices whose input and output gradient fit in the L2 cache (about
    // 1 MiB), every block of a slice in turn, and into at least 8 tasks so that the threads
    // share the work when there are few blocks; the slices' partial sums are added after.
    let blocks = kvol * (cp / cb);
    let bytes = (xp.data.len() + dycl.len()) * size_of::<f32>();
    let slices = 8usize
        .div_ceil(blocks)
        .max(bytes.div_ceil(1 << 20))
        .min(n_rows)
        .max(1);
    let per_slice = n_rows.div_ceil(slices);
    let block_len = cb * op;
    let mut parts = take::<f32>(slices * blocks * block_len);
    parts
        .par_chunks_mut(block_len)
        .enumerate()
        .for_each(|(i, dst)| {
            let (slice, blk) = (i / blocks, i % blocks);
            let (t, c0) = (blk / (cp / cb), (blk % (cp / cb)) * cb);
            let r0 = (slice * per_slice).min(n_rows);
            let r1 = ((slice + 1) * per_slice).min(n_rows);
            if r0 == r1 {
                dst.fill(0.0);
                return;
            }
            kernel.run(
                &xp.data,
                taps[t] + c0,
                &rows[r0..r1],
                (g.ow, g.stride * cp),
                &dycl[r0 * g.ow * op..],
                dst,
            );
        });
    let (first, rest) = parts.split_at_mut(blocks * block_len);
    for part in rest.chunks_exact(blocks * block_len) {
        for (a, b) in first.iter_mut().zip(part) {
            *a += *b;
        }
    }
    // [kvol][cp][op] -> [o][c][kvol].
    let mut dw = vec![0.0; g.o * g.c * kvol];
    for (i, d) in dw.iter_mut().enumerate() {
        let (o, ch, t) = (i / (g.c * kvol), (i / kvol) % g.c, i % kvol);
        *d = first[(t * cp + ch) * op + o];
    }
    give(parts);
    give(dycl);
    give(xp.data);
    Some(dw)
}
