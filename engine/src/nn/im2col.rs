//! im2col / col2im for 3D convolutions on contiguous NCDHW buffers.
//!
//! The column matrix of a chunk has one row per (input channel, kz, ky, kx), ordered like the
//! weight tensor `[out, in, kd, kh, kw]` flattened to `[out, in * kd * kh * kw]`, and one column
//! per output voxel of the chunk. A chunk is a contiguous range of output *planes*, numbered
//! `p = b * od + z` over the batch and the output depth, so batch items fold into the columns of
//! one gemm and a large volume splits into z-slabs. Both kernels are parallel over rows (im2col)
//! or over (batch, channel) planes (col2im) with rayon, and copy whole rows when the stride is 1.

use rayon::prelude::*;

/// The shapes of one 3D convolution: input `[b, c, d, h, w]`, weight `[o, c, kd, kh, kw]`,
/// output `[b, o, od, oh, ow]`, with a uniform stride and zero padding.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct ConvGeom {
    pub b: usize,
    pub c: usize,
    pub d: usize,
    pub h: usize,
    pub w: usize,
    pub o: usize,
    pub kd: usize,
    pub kh: usize,
    pub kw: usize,
    pub stride: usize,
    pub pad: usize,
    pub od: usize,
    pub oh: usize,
    pub ow: usize,
}

/// Output length of one axis, `None` when the (padded) input is smaller than the kernel.
pub(crate) fn out_len(len: usize, k: usize, stride: usize, pad: usize) -> Option<usize> {
    let padded = len + 2 * pad;
    if stride == 0 || padded < k {
        return None;
    }
    Some((padded - k) / stride + 1)
}

/// For kernel offset `k`, the output range `[lo, hi)` whose input index `x * stride + k - pad`
/// falls inside `[0, len)`.
fn valid_range(out: usize, len: usize, k: usize, stride: usize, pad: usize) -> (usize, usize) {
    let lo = if k >= pad {
        0
    } else {
        (pad - k).div_ceil(stride)
    };
    let hi = if len + pad > k {
        ((len + pad - k - 1) / stride + 1).min(out)
    } else {
        0
    };
    (lo.min(hi), hi)
}

impl ConvGeom {
    /// Rows of the column matrix: `c * kd * kh * kw`.
    pub fn k_rows(&self) -> usize {
        self.c * self.kd * self.kh * self.kw
    }

    /// Voxels of one output plane: `oh * ow`.
    pub fn plane(&self) -> usize {
        self.oh * self.ow
    }

    /// Voxels of one output volume: `od * oh * ow`.
    pub fn out_volume(&self) -> usize {
        self.od * self.plane()
    }

    /// Voxels of one input volume: `d * h * w`.
    pub fn in_volume(&self) -> usize {
        self.d * self.h * self.w
    }

    /// Total output planes over the batch: `b * od`.
    pub fn planes(&self) -> usize {
        self.b * self.od
    }

    /// Splits the output planes into chunks whose column matrix holds at most about
    /// `budget_elems` elements (at least one plane per chunk).
    pub fn chunks(&self, budget_elems: usize) -> Vec<(usize, usize)> {
        let per_plane = (self.k_rows() * self.plane()).max(1);
        let step = (budget_elems / per_plane).clamp(1, self.planes().max(1));
        let n = self.planes().div_ceil(step);
        // Spread the planes evenly over the chunks.
        let step = self.planes().div_ceil(n.max(1)).max(1);
        (0..self.planes())
            .step_by(step)
            .map(|p0| (p0, (p0 + step).min(self.planes())))
            .collect()
    }
}

/// A row stride of at least `n` elements that is not a multiple of 256: gemm reads the
/// column matrix unpacked along its columns, and strides of whole 4 KiB pages make those reads
/// collide in the same cache sets (measured: up to 3x slower weight gradients).
pub(crate) fn padded_stride(n: usize) -> usize {
    let s = n.next_multiple_of(16);
    if s.is_multiple_of(256) { s + 16 } else { s }
}

/// Fills `cols` (`[k_rows, (p1 - p0) * plane]` with row stride `row_stride`: one row per input
/// channel and kernel offset, one column per output voxel) from the NCDHW input `x`.
pub(crate) fn im2col<T: Copy + Default + Send + Sync>(
    x: &[T],
    g: &ConvGeom,
    (p0, p1): (usize, usize),
    cols: &mut [T],
    row_stride: usize,
) {
    let plane = g.plane();
    let hw = g.h * g.w;
    let kvol = g.kd * g.kh * g.kw;
    let zero = T::default();
    cols[..g.k_rows() * row_stride]
        .par_chunks_mut(row_stride.max(1))
        .enumerate()
        .for_each(|(row, dst)| {
            let c = row / kvol;
            let kz = (row / (g.kh * g.kw)) % g.kd;
            let ky = (row / g.kw) % g.kh;
            let kx = row % g.kw;
            let (x_lo, x_hi) = valid_range(g.ow, g.w, kx, g.stride, g.pad);
            for p in p0..p1 {
                let (b, z) = (p / g.od, p % g.od);
                let seg = &mut dst[(p - p0) * plane..][..plane];
                let iz = (z * g.stride + kz).wrapping_sub(g.pad);
                if iz >= g.d {
                    seg.fill(zero);
                    continue;
                }
                let src_plane = &x[((b * g.c + c) * g.d + iz) * hw..][..hw];
                for (y, out_row) in seg.chunks_exact_mut(g.ow).enumerate() {
                    let iy = (y * g.stride + ky).wrapping_sub(g.pad);
                    if iy >= g.h || x_lo >= x_hi {
                        out_row.fill(zero);
                        continue;
                    }
                    let src_row = &src_plane[iy * g.w..][..g.w];
                    out_row[..x_lo].fill(zero);
                    out_row[x_hi..].fill(zero);
                    let first = x_lo * g.stride + kx - g.pad;
                    if g.stride == 1 {
                        out_row[x_lo..x_hi].copy_from_slice(&src_row[first..][..x_hi - x_lo]);
                    } else {
                        for (o, s) in out_row[x_lo..x_hi]
                            .iter_mut()
                            .zip(src_row[first..].iter().step_by(g.stride))
                        {
                            *o = *s;
                        }
                    }
                }
            }
        });
}

/// Fills `cols` (`[(p1 - p0) * plane, kd * kh * kw * c]`, row-major: one row per output voxel,
/// the kernel offsets outermost and the channels innermost) from the channels-last input `xt`
/// (`[b, d, h, w, c]`). Runs of adjacent kernel offsets inside the volume are one copy.
pub(crate) fn im2col_cl<T: Copy + Default + Send + Sync>(
    xt: &[T],
    g: &ConvGeom,
    (p0, p1): (usize, usize),
    cols: &mut [T],
) {
    let k = g.k_rows();
    let c = g.c;
    let zero = T::default();
    let row_len = g.ow * k;
    cols[..(p1 - p0) * g.plane() * k]
        .par_chunks_mut(row_len.max(1))
        .enumerate()
        .for_each(|(i, dst)| {
            let p = p0 + i / g.oh;
            let y = i % g.oh;
            let (b, z) = (p / g.od, p % g.od);
            for (x, voxel) in dst.chunks_exact_mut(k).enumerate() {
                // Kernel offsets kx in [kx_lo, kx_hi) land inside the volume along x.
                let x0 = x * g.stride;
                let kx_lo = g.pad.saturating_sub(x0).min(g.kw);
                let kx_hi = (g.w + g.pad).saturating_sub(x0).min(g.kw).max(kx_lo);
                for (kz, slab) in voxel.chunks_exact_mut(g.kh * g.kw * c).enumerate() {
                    let iz = (z * g.stride + kz).wrapping_sub(g.pad);
                    if iz >= g.d {
                        slab.fill(zero);
                        continue;
                    }
                    for (ky, run) in slab.chunks_exact_mut(g.kw * c).enumerate() {
                        let iy = (y * g.stride + ky).wrapping_sub(g.pad);
                        if iy >= g.h || kx_lo >= kx_hi {
                            run.fill(zero);
                            continue;
                        }
                        run[..kx_lo * c].fill(zero);
                        run[kx_hi * c..].fill(zero);
                        let ix = x0 + kx_lo - g.pad;
                        let src = (((b * g.d + iz) * g.h + iy) * g.w + ix) * c;
                        run[kx_lo * c..kx_hi * c]
                            .copy_from_slice(&xt[src..][..(kx_hi - kx_lo) * c]);
                    }
                }
            }
        });
}

/// Adds the columns `cols` (the layout of [`im2col_cl`]) back into the channels-last input
/// gradient `dxt` (`[b, d, h, w, c]`): the adjoint of [`im2col_cl`]. Each input plane gathers
/// from the output voxels that read it, so planes run in parallel without conflicts.
pub(crate) fn col2im_cl<T: Copy + Send + Sync + std::ops::AddAssign>(
    cols: &[T],
    g: &ConvGeom,
    (p0, p1): (usize, usize),
    dxt: &mut [T],
) {
    if p0 >= p1 {
        return;
    }
    let k = g.k_rows();
    let c = g.c;
    let in_plane = g.h * g.w * c;
    let (b0, b1) = (p0 / g.od, (p1 - 1) / g.od + 1);
    // The output index o along an axis that reads input index i with kernel offset kk, if any.
    let source = |i: usize, kk: usize, n_out: usize| -> Option<usize> {
        let t = (i + g.pad).checked_sub(kk)?;
        (t % g.stride == 0 && t / g.stride < n_out).then_some(t / g.stride)
    };
    dxt[b0 * g.d * in_plane..b1 * g.d * in_plane]
        .par_chunks_mut(in_plane.max(1))
        .enumerate()
        .for_each(|(i, dst)| {
            let (b, iz) = (b0 + i / g.d, i % g.d);
            for kz in 0..g.kd {
                let Some(z) = source(iz, kz, g.od) else {
                    continue;
                };
                let p = b * g.od + z;
                if p < p0 || p >= p1 {
                    continue;
                }
                let plane_cols = &cols[(p - p0) * g.plane() * k..][..g.plane() * k];
                for (iy, dst_row) in dst.chunks_exact_mut(g.w * c).enumerate() {
                    for ky in 0..g.kh {
                        let Some(y) = source(iy, ky, g.oh) else {
                            continue;
                        };
                        for (ix, dst_voxel) in dst_row.chunks_exact_mut(c).enumerate() {
                            for kx in 0..g.kw {
                                let Some(x) = source(ix, kx, g.ow) else {
                                    continue;
                                };
                                let off = (y * g.ow + x) * k + ((kz * g.kh + ky) * g.kw + kx) * c;
                                for (d, s) in dst_voxel.iter_mut().zip(&plane_cols[off..][..c]) {
                                    *d += *s;
                                }
                            }
                        }
                    }
                }
            }
        });
}

/// `dst[j * dst_rs + i] = src[i * src_rs + j]` for `i < rows`, `j < cols`: a transpose in 8x8
/// register tiles, parallel over blocks of destination rows.
pub(crate) fn transpose_into<T: Copy + Default + Send + Sync>(
    src: &[T],
    src_rs: usize,
    rows: usize,
    cols: usize,
    dst: &mut [T],
    dst_rs: usize,
) {
    const TILE: usize = 8;
    if rows == 0 || cols == 0 {
        return;
    }
    // Enough blocks for the threads even when there are few destination rows.
    let block = (cols / 8).clamp(TILE, 64) / TILE * TILE;
    let needed = (cols - 1) * dst_rs + rows;
    let transpose_block = |(jb, dst_block): (usize, &mut [T])| {
        let j0 = jb * block;
        let j1 = (j0 + block).min(cols);
        let mut i0 = 0;
        while i0 + TILE <= rows {
            let mut j = j0;
            while j + TILE <= j1 {
                let mut t = [[T::default(); TILE]; TILE];
                for (a, row) in t.iter_mut().enumerate() {
                    row.copy_from_slice(&src[(i0 + a) * src_rs + j..][..TILE]);
                }
                for b in 0..TILE {
                    let d = &mut dst_block[(j + b - j0) * dst_rs + i0..][..TILE];
                    for (a, v) in d.iter_mut().enumerate() {
                        *v = t[a][b];
                    }
                }
                j += TILE;
            }
            for jj in j..j1 {
                let d = &mut dst_block[(jj - j0) * dst_rs + i0..][..TILE];
                for (a, v) in d.iter_mut().enumerate() {
                    *v = src[(i0 + a) * src_rs + jj];
                }
            }
            i0 += TILE;
        }
        for i in i0..rows {
            for jj in j0..j1 {
                dst_block[(jj - j0) * dst_rs + i] = src[i * src_rs + jj];
            }
        }
    };
    // Small transposes (weights, thin slabs) are not worth waking the thread pool.
    if rows * cols < 1 << 15 {
        dst[..needed]
            .chunks_mut(block * dst_rs)
            .enumerate()
            .for_each(transpose_block);
    } else {
        dst[..needed]
            .par_chunks_mut(block * dst_rs)
            .enumerate()
            .for_each(transpose_block);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn geom(b: usize, c: usize, n: usize, k: usize, stride: usize, pad: usize) -> ConvGeom {
        let on = out_len(n, k, stride, pad).unwrap_or(0);
        ConvGeom {
            b,
            c,
            d: n,
            h: n + 1,
            w: n + 2,
            o: 1,
            kd: k,
            kh: k,
            kw: k,
            stride,
            pad,
            od: on,
            oh: out_len(n + 1, k, stride, pad).unwrap_or(0),
            ow: out_len(n + 2, k, stride, pad).unwrap_or(0),
        }
    }

    /// Naive im2col straight from the definition.
    fn naive(x: &[f64], g: &ConvGeom) -> Vec<f64> {
        let ncols = g.planes() * g.plane();
        let mut cols = vec![0.0; g.k_rows() * ncols];
        for c in 0..g.c {
            for kz in 0..g.kd {
                for ky in 0..g.kh {
                    for kx in 0..g.kw {
                        let row = ((c * g.kd + kz) * g.kh + ky) * g.kw + kx;
                        for b in 0..g.b {
                            for z in 0..g.od {
                                for y in 0..g.oh {
                                    for xx in 0..g.ow {
                                        let iz = (z * g.stride + kz) as isize - g.pad as isize;
                                        let iy = (y * g.stride + ky) as isize - g.pad as isize;
                                        let ix = (xx * g.stride + kx) as isize - g.pad as isize;
                                        let inside = (0..g.d as isize).contains(&iz)
                                            && (0..g.h as isize).contains(&iy)
                                            && (0..g.w as isize).contains(&ix);
                                        let col = ((b * g.od + z) * g.oh + y) * g.ow + xx;
                                        if inside {
                                            let (iz, iy, ix) =
                                                (iz as usize, iy as usize, ix as usize);
                                            cols[row * ncols + col] =
                                                x[(((b * g.c + c) * g.d + iz) * g.h + iy) * g.w
                                                    + ix];
                                        }
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
        cols
    }

    const CASES: &[(usize, usize, usize, usize, usize, usize)] = &[
        (1, 1, 4, 3, 1, 1),
        (2, 3, 5, 3, 1, 1),
        (2, 2, 6, 3, 2, 1),
        (1, 2, 5, 1, 1, 0),
        (2, 2, 7, 2, 2, 0),
        (1, 2, 4, 3, 1, 0),
        (1, 1, 3, 3, 1, 2),
        (2, 3, 4, 1, 2, 0),
    ];

    fn input(g: &ConvGeom) -> Vec<f64> {
        (0..g.b * g.c * g.in_volume())
            .map(|i| ((i * 37 % 101) as f64) * 0.1 - 3.0)
            .collect()
    }

    /// NCDHW -> NDHWC.
    fn channels_last(x: &[f64], g: &ConvGeom) -> Vec<f64> {
        let v = g.in_volume();
        let mut xt = vec![0.0; x.len()];
        for b in 0..g.b {
            transpose_into(&x[b * g.c * v..], v, g.c, v, &mut xt[b * g.c * v..], g.c);
        }
        xt
    }

    /// Chunkings to test: everything at once, one plane per chunk, chunks of 3 planes.
    fn chunkings(g: &ConvGeom) -> Vec<Vec<(usize, usize)>> {
        let three = 3 * g.k_rows() * g.plane();
        vec![vec![(0, g.planes())], g.chunks(1), g.chunks(three)]
    }

    #[test]
    fn im2col_matches_naive() {
        for &(b, c, n, k, s, p) in CASES {
            let g = geom(b, c, n, k, s, p);
            let x = input(&g);
            let want = naive(&x, &g);
            let ncols_total = g.planes() * g.plane();
            for chunks in chunkings(&g) {
                let mut got = vec![0.0; want.len()];
                for &(p0, p1) in &chunks {
                    let ncols = (p1 - p0) * g.plane();
                    let mut cols = vec![f64::NAN; g.k_rows() * ncols];
                    im2col(&x, &g, (p0, p1), &mut cols, ncols);
                    for r in 0..g.k_rows() {
                        got[r * ncols_total + p0 * g.plane()..][..ncols]
                            .copy_from_slice(&cols[r * ncols..][..ncols]);
                    }
                }
                assert_eq!(got, want, "im2col {b} {c} {n} {k} {s} {p}");
            }
        }
    }

    #[test]
    fn channels_last_im2col_matches_naive_and_col2im_is_its_adjoint() {
        for &(b, c, n, k, s, p) in CASES {
            let g = geom(b, c, n, k, s, p);
            let x = input(&g);
            let xt = channels_last(&x, &g);
            let want = naive(&x, &g);
            let ncols_total = g.planes() * g.plane();
            let kvol = g.kd * g.kh * g.kw;
            // Row (c, kk) of the naive matrix is column (kk, c) of the channels-last one.
            let entry =
                |m: &[f64], col: usize, ch: usize, kk: usize| m[col * g.k_rows() + kk * g.c + ch];
            for chunks in chunkings(&g) {
                let mut got = vec![0.0; want.len()];
                for &(p0, p1) in &chunks {
                    let ncols = (p1 - p0) * g.plane();
                    let mut cols = vec![f64::NAN; g.k_rows() * ncols];
                    im2col_cl(&xt, &g, (p0, p1), &mut cols);
                    let mut full = vec![f64::NAN; g.k_rows() * ncols_total];
                    full[p0 * g.plane() * g.k_rows()..][..cols.len()].copy_from_slice(&cols);
                    for ch in 0..g.c {
                        for kk in 0..kvol {
                            for col in p0 * g.plane()..p1 * g.plane() {
                                got[(ch * kvol + kk) * ncols_total + col] =
                                    entry(&full, col, ch, kk);
                            }
                        }
                    }
                }
                assert_eq!(got, want, "im2col_cl {b} {c} {n} {k} {s} {p}");
            }
            // <im2col(x), y> == <x, col2im(y)> for a random-ish y.
            let y: Vec<f64> = (0..want.len())
                .map(|i| ((i * 53 % 97) as f64) * 0.01 - 0.4)
                .collect();
            let mut cols_x = vec![0.0; want.len()];
            im2col_cl(&xt, &g, (0, g.planes()), &mut cols_x);
            let lhs: f64 = cols_x.iter().zip(&y).map(|(a, b)| a * b).sum();
            for chunks in chunkings(&g) {
                let mut dxt = vec![0.0; x.len()];
                for &(p0, p1) in &chunks {
                    let n = (p1 - p0) * g.plane() * g.k_rows();
                    col2im_cl(
                        &y[p0 * g.plane() * g.k_rows()..][..n],
                        &g,
                        (p0, p1),
                        &mut dxt,
                    );
                }
                let rhs: f64 = xt.iter().zip(&dxt).map(|(a, b)| a * b).sum();
                assert!(
                    (lhs - rhs).abs() < 1e-9 * lhs.abs().max(1.0),
                    "{lhs} vs {rhs}"
                );
            }
        }
    }

    #[test]
    fn transpose_into_transposes() {
        for (rows, cols) in [(1, 1), (3, 70), (70, 3), (33, 65)] {
            let src: Vec<usize> = (0..rows * (cols + 2)).collect();
            let mut dst = vec![usize::MAX; cols * (rows + 1)];
            transpose_into(&src, cols + 2, rows, cols, &mut dst, rows + 1);
            for i in 0..rows {
                for j in 0..cols {
                    assert_eq!(dst[j * (rows + 1) + i], src[i * (cols + 2) + j]);
                }
            }
        }
    }

    #[test]
    fn chunks_cover_all_planes() {
        let g = geom(3, 2, 5, 3, 1, 1);
        for budget in [1, 100, 1000, 1 << 30] {
            let chunks = g.chunks(budget);
            assert_eq!(chunks.first().map(|c| c.0), Some(0));
            assert_eq!(chunks.last().map(|c| c.1), Some(g.planes()));
            for w in chunks.windows(2) {
                assert_eq!(w[0].1, w[1].0);
            }
        }
    }
}
