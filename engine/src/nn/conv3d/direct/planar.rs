//! Direct stride-1 convolution on channels-first (planar) data: no transposes at all.
//!
//! The channels-last kernels of `direct.rs` put the output channels in the vector lanes, so
//! every pass first transposes its NCDHW input into a padded channels-last copy and its
//! result back: on the training step those transposes (and the strided copy of the output
//! gradient) cost about as much as the multiplies. Here the lanes hold consecutive voxels
//! along x instead, which NCDHW already stores contiguously:
//!
//! - the input is copied once into a zero-padded planar volume `[b, c, d + 2p, h + 2p, w + 2p]`
//!   (row copies, no transpose), so that the value a tap reads for a vector of voxels is one
//!   unaligned vector load at `base + c * channel volume + (kz hp + ky) wp + kx`;
//! - forward ([`conv`]): per output plane `(b, z)`, its rows cut into segments of one vector
//!   (the last one of a row partial), groups of `nv` segments times `ob` output channels are
//!   computed by `Planar` (`planar_tile`: a vector load per input value, a broadcast per
//!   weight) and written straight into the NCDHW output rows, the bias added on the way;
//! - input gradient: the same forward on `dY` with the flipped, channel-swapped kernel and
//!   padding `k - 1 - p` (the caller passes that geometry and weight order);
//! - weight gradient ([`weight_grad`], taken only for fewer than 8 input or output channels or
//!   more than the channels-last kernels take: streaming both operands, it runs at about half
//!   the rate of the channels-last kernel, which broadcasts one): `dW[o][c][t] = sum over voxels of xp[c][v + t] dY[o][v]`
//!   by `PlanarWeight` (`planar_weight_tile`: `tb` taps of one input channel times `ob`
//!   output-gradient channels, lanes past a row's end masked), over slices of output rows
//!   small enough to stay in the L2 cache, the slices in parallel and their sums added after.
//!
//! The path applies to stride 1 with output rows at least one vector long (16 voxels with
//! AVX-512, 8 with AVX2), any channel counts; narrower rows, where most lanes would idle, and
//! stride 2 stay on the channels-last kernels. The environment variable `CNS_CONV_PLANAR=off`
//! (read once) turns the path off, to compare the two on one machine.

use std::sync::OnceLock;

use rayon::prelude::*;

use super::super::super::im2col::ConvGeom;
use super::super::cpu::{give, take};
use super::kernels::{Isa, Offsets, Planar, PlanarWeight, Segments};

/// Voxels per vector of `isa`.
fn lanes(isa: Isa) -> usize {
    match isa {
        Isa::Avx512 => 16,
        Isa::Avx2 => 8,
    }
}

/// Whether the planar path runs geometry `g` with `isa`: stride 1 and output rows at least
/// one vector long.
pub(super) fn applies(isa: Isa, g: &ConvGeom) -> bool {
    static ON: OnceLock<bool> = OnceLock::new();
    let on = *ON.get_or_init(|| std::env::var("CNS_CONV_PLANAR").as_deref() != Ok("off"));
    on && g.stride == 1 && g.ow >= lanes(isa) && g.c > 0 && g.o > 0 && g.b > 0
}

/// A zero-padded planar copy `[b, c, d + 2p, h + 2p, w + 2p]` of an NCDHW volume, with `slack`
/// zeros after it for the vector loads that run past the last row.
struct PaddedPlanar {
    data: Vec<f32>,
    /// Padded depth, height and width.
    dims: [usize; 3],
}

impl PaddedPlanar {
    fn new(
        x: &[f32],
        (b, c): (usize, usize),
        [d, h, w]: [usize; 3],
        p: usize,
        slack: usize,
    ) -> Self {
        let (dp, hp, wp) = (d + 2 * p, h + 2 * p, w + 2 * p);
        let body = b * c * dp * hp * wp;
        let mut data = take::<f32>(body + slack);
        let (planes, tail) = data.split_at_mut(body);
        tail.fill(0.0);
        planes
            .par_chunks_mut(hp * wp)
            .enumerate()
            .for_each(|(i, dst)| {
                let (bc, zp) = (i / dp, i % dp);
                let Some(z) = zp.checked_sub(p).filter(|&z| z < d) else {
                    dst.fill(0.0);
                    return;
                };
                dst[..p * wp].fill(0.0);
                dst[(p + h) * wp..].fill(0.0);
                let src = &x[(bc * d + z) * h * w..][..h * w];
                for (row, s) in dst[p * wp..(p + h) * wp]
                    .chunks_exact_mut(wp)
                    .zip(src.chunks_exact(w))
                {
                    row[..p].fill(0.0);
                    row[p..p + w].copy_from_slice(s);
                    row[p + w..].fill(0.0);
                }
            });
        Self {
            data,
            dims: [dp, hp, wp],
        }
    }

    /// Elements of one channel's padded volume.
    fn channel_len(&self) -> usize {
        self.dims.iter().product()
    }

    /// Offsets of the kernel taps `(kz, ky, kx)` within a channel, in weight order.
    fn taps(&self, g: &ConvGeom) -> Vec<usize> {
        let [_, hp, wp] = self.dims;
        let mut taps = Vec::with_capacity(g.kd * g.kh * g.kw);
        for kz in 0..g.kd {
            for ky in 0..g.kh {
                for kx in 0..g.kw {
                    taps.push((kz * hp + ky) * wp + kx);
                }
            }
        }
        taps
    }

    /// Offset of channel 0 of output row `(b, z, y)` (stride 1: the row's first tap).
    fn row_base(&self, g: &ConvGeom, (b, z, y): (usize, usize, usize)) -> usize {
        let [dp, hp, wp] = self.dims;
        ((b * g.c * dp + z) * hp + y) * wp
    }
}

/// `y = conv(x, W) + bias`, NCDHW in and out, for a stride-1 geometry `g` with the weights
/// given by `weight(o, c, tap)` (taps in `(kz, ky, kx)` order), or `None` where the planar path
/// does not apply.
pub(super) fn conv(
    isa: Isa,
    x: &[f32],
    g: &ConvGeom,
    weight: impl Fn(usize, usize, usize) -> f32,
    bias: Option<&[f32]>,
) -> Option<Vec<f32>> {
    if !applies(isa, g) {
        return None;
    }
    let (multi, single) = Planar::new(isa)?;
    let (l, ob) = (multi.lanes(), multi.outputs());
    let kvol = g.kd * g.kh * g.kw;
    let k_all = g.c * kvol;
    let blocks = g.o.div_ceil(ob);
    // Weights [block][c][tap][ob], the outputs past `o` zero.
    let mut wpk = vec![0.0; blocks * k_all * ob];
    for (row, dst) in wpk.chunks_exact_mut(ob).enumerate() {
        let (blk, kk) = (row / k_all, row % k_all);
        let (ci, t) = (kk / kvol, kk % kvol);
        for (oi, d) in dst.iter_mut().enumerate() {
            let o = blk * ob + oi;
            if o < g.o {
                *d = weight(o, ci, t);
            }
        }
    }
    let xp = PaddedPlanar::new(x, (g.b, g.c), [g.d, g.h, g.w], g.pad, l);
    let cvol = xp.channel_len();
    let taps = xp.taps(g);
    let offs = Offsets::new(
        (0..g.c)
            .flat_map(|ci| taps.iter().map(move |&t| ci * cvol + t))
            .collect(),
    );
    // The segments of an output plane: (row, first voxel, voxels).
    let segs: Vec<(usize, usize, usize)> = (0..g.oh)
        .flat_map(|y| {
            (0..g.ow)
                .step_by(l)
                .map(move |x0| (y, x0, l.min(g.ow - x0)))
        })
        .collect();
    let plane = g.oh * g.ow;
    let mut y = vec![0.0; g.b * g.o * g.od * plane];
    // One job per output plane (b, z), holding that plane of every output channel.
    let mut jobs: Vec<Vec<&mut [f32]>> = (0..g.b * g.od).map(|_| Vec::with_capacity(g.o)).collect();
    for (i, dst) in y.chunks_mut(plane).enumerate() {
        let (bo, z) = (i / g.od, i % g.od);
        jobs[(bo / g.o) * g.od + z].push(dst);
    }
    jobs.into_par_iter()
        .enumerate()
        .for_each(|(job, mut rows)| {
            let (b, z) = (job / g.od, job % g.od);
            let mut tile = vec![0.0; ob * multi.vectors() * l];
            let mut bases = [0usize; 8];
            let mut i = 0;
            while i < segs.len() {
                let kernel = if i + multi.vectors() <= segs.len() {
                    multi
                } else {
                    single
                };
                let nv = kernel.vectors();
                let group = &segs[i..i + nv];
                for (base, &(yy, x0, _)) in bases.iter_mut().zip(group) {
                    *base = xp.row_base(g, (b, z, yy)) + x0;
                }
                for blk in 0..blocks {
                    kernel.run(
                        &xp.data,
                        &bases[..nv],
                        &offs,
                        &wpk[blk * k_all * ob..][..k_all * ob],
                        &mut tile,
                    );
                    for oi in 0..ob.min(g.o - blk * ob) {
                        let o = blk * ob + oi;
                        let row = &mut rows[o];
                        for (j, &(yy, x0, n)) in group.iter().enumerate() {
                            let src = &tile[(oi * nv + j) * l..][..n];
                            let dst = &mut row[yy * g.ow + x0..][..n];
                            match bias {
                                Some(bias) => {
                                    for (d, s) in dst.iter_mut().zip(src) {
                                        *d = s + bias[o];
                                    }
                                }
                                None => dst.copy_from_slice(src),
                            }
                        }
                    }
                }
                i += nv;
            }
        });
    give(xp.data);
    Some(y)
}

/// Bytes of input and output gradient a task's slice of output rows aims at (inside a core's
/// L2 cache).
const SLICE_BYTES: usize = 1 << 19;

/// Bytes of output gradient a kernel call streams (its `ob` channels of a run of rows), small
/// enough to stay in the L1 cache while every input channel and tap reads it.
const RUN_BYTES: usize = 1 << 14;

/// `dW [o, c, kvol]` of a stride-1 convolution from the NCDHW input `x` and output gradient
/// `dy`, or `None` where the planar path does not apply.
///
/// Tasks are slices of output rows (about [`SLICE_BYTES`] of data, at least two per thread),
/// each adding every weight's partial sum over its rows; within a slice, for each block of `ob`
/// output channels, runs of rows whose gradient fits the L1 cache ([`RUN_BYTES`]) go through
/// every input channel and tap block in turn, the kernel keeping lane-wise sums that are added
/// up once per slice.
pub(super) fn weight_grad(isa: Isa, x: &[f32], dy: &[f32], g: &ConvGeom) -> Option<Vec<f32>> {
    if !applies(isa, g) {
        return None;
    }
    let kvol = g.kd * g.kh * g.kw;
    let tb = if kvol.is_multiple_of(3) { 3 } else { 1 };
    let kernel = PlanarWeight::new(isa, tb, g.o)?;
    let (l, ob) = (kernel.lanes(), kernel.outputs());
    let xp = PaddedPlanar::new(x, (g.b, g.c), [g.d, g.h, g.w], g.pad, l);
    let cvol = xp.channel_len();
    let taps = xp.taps(g);
    let vol = g.out_volume();
    // Every output row's segments: [input offset (channel 0), dY offset (channel 0), voxels].
    let n_rows = g.b * g.od * g.oh;
    let per_row = g.ow.div_ceil(l);
    let mut list = Vec::with_capacity(n_rows * per_row);
    for r in 0..n_rows {
        let (bz, y) = (r / g.oh, r % g.oh);
        let (b, z) = (bz / g.od, bz % g.od);
        for x0 in (0..g.ow).step_by(l) {
            list.push([
                xp.row_base(g, (b, z, y)) + x0,
                b * g.o * vol + (z * g.oh + y) * g.ow + x0,
                l.min(g.ow - x0),
            ]);
        }
    }
    let segs = Segments::new(list);
    let (tap_blocks, o_blocks) = (kvol / tb, g.o.div_ceil(ob));
    // Blocks ordered [o block][c][tap block], each `tb * ob` sums.
    let blocks = o_blocks * g.c * tap_blocks;
    let block_len = tb * ob;
    let row_bytes = (g.c * xp.dims[2] * g.kh + g.o * g.ow) * size_of::<f32>();
    let slices = n_rows
        .div_ceil((SLICE_BYTES / row_bytes.max(1)).max(1))
        .max(2 * rayon::current_num_threads())
        .min(n_rows);
    let per_slice = n_rows.div_ceil(slices);
    let run_rows = (RUN_BYTES / (ob * g.ow * size_of::<f32>()).max(1)).max(1);
    let mut parts = vec![0.0; slices * blocks * block_len];
    parts
        .par_chunks_mut(blocks * block_len)
        .enumerate()
        .for_each(|(s, part)| {
            let r0 = (s * per_slice).min(n_rows);
            let r1 = ((s + 1) * per_slice).min(n_rows);
            if r0 == r1 {
                return;
            }
            let per_o_block = g.c * tap_blocks * block_len;
            let mut lanes = vec![0.0; per_o_block * l];
            let mut tap_offs = [0usize; 3];
            let mut ochan = [0usize; 16];
            for (obk, sums) in part.chunks_exact_mut(per_o_block).enumerate() {
                // Channels past `o` repeat the last one; their sums are dropped below.
                for (oi, off) in ochan[..ob].iter_mut().enumerate() {
                    *off = (obk * ob + oi).min(g.o - 1) * vol;
                }
                lanes.fill(0.0);
                for run in (r0..r1).step_by(run_rows) {
                    let run = run * per_row..(run + run_rows).min(r1) * per_row;
                    for (blk, acc) in lanes.chunks_exact_mut(block_len * l).enumerate() {
                        let (ci, tbi) = (blk / tap_blocks, blk % tap_blocks);
                        for (ti, off) in tap_offs[..tb].iter_mut().enumerate() {
                            *off = ci * cvol + taps[tbi * tb + ti];
                        }
                        let segs = (&segs, run.clone());
                        kernel.run((&xp.data, dy), segs, &tap_offs[..tb], &ochan[..ob], acc);
                    }
                }
                for (sum, v) in sums.iter_mut().zip(lanes.chunks_exact(l)) {
                    *sum = v.iter().sum();
                }
            }
        });
    let (first, rest) = parts.split_at_mut(blocks * block_len);
    for part in rest.chunks_exact(blocks * block_len) {
        for (a, b) in first.iter_mut().zip(part) {
            *a += *b;
        }
    }
    // [o block][c][tap block][tb][ob] -> [o][c][kvol].
    let mut dw = vec![0.0; g.o * g.c * kvol];
    for (blk, sums) in first.chunks_exact(block_len).enumerate() {
        let (obk, rest) = (blk / (g.c * tap_blocks), blk % (g.c * tap_blocks));
        let (ci, tbi) = (rest / tap_blocks, rest % tap_blocks);
        for ti in 0..tb {
            for oi in 0..ob {
                let o = obk * ob + oi;
                if o < g.o {
                    dw[(o * g.c + ci) * kvol + tbi * tb + ti] = sums[ti * ob + oi];
                }
            }
        }
    }
    give(xp.data);
    Some(dw)
}
