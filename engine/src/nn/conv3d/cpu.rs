//! CPU kernels of [`super::Conv3dOp`]: forward, weight gradient and input gradient.
//!
//! The gemm shapes are chosen for the `gemm` crate behind candle's CPU matmul, which is fast
//! when the row-major result has many rows and few columns (`[voxels, channels]`) and slow the
//! other way round (measured on AVX-512: `[4096, 864] x [864, 32]` about 5x faster than
//! `[32, 864] x [864, 4096]`). So the forward pass and the stride-1 input gradient work
//! channels-last: `y^T [voxels, out] = cols [voxels, k^3 in] x W^T [k^3 in, out]`, and the weight
//! gradient is `dW^T [in k^3, out] = cols [in k^3, voxels] x dY^T [voxels, out]`.

use std::cell::RefCell;

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, Layout, Result, WithDType};

use super::super::im2col::{ConvGeom, col2im_cl, im2col, im2col_cl, padded_stride, transpose_into};

/// Element types of the CPU kernels, each with a per-thread pool of scratch buffers so that
/// repeated convolutions do not page-fault fresh multi-megabyte column buffers every call.
pub(crate) trait Elem: WithDType + Default {
    /// Runs `f` on this thread's pool of buffers.
    fn with_pool<R>(f: impl FnOnce(&mut Vec<Vec<Self>>) -> R) -> R;
}

thread_local! {
    static POOL_F32: RefCell<Vec<Vec<f32>>> = const { RefCell::new(Vec::new()) };
    static POOL_F64: RefCell<Vec<Vec<f64>>> = const { RefCell::new(Vec::new()) };
}

impl Elem for f32 {
    fn with_pool<R>(f: impl FnOnce(&mut Vec<Vec<Self>>) -> R) -> R {
        POOL_F32.with(|p| f(&mut p.borrow_mut()))
    }
}

impl Elem for f64 {
    fn with_pool<R>(f: impl FnOnce(&mut Vec<Vec<Self>>) -> R) -> R {
        POOL_F64.with(|p| f(&mut p.borrow_mut()))
    }
}

/// Buffers kept per thread and type (the largest ones are kept).
const POOL_SIZE: usize = 3;

/// Larger buffers are freed rather than kept (2 x [`super::CHUNK_ELEMS`]: 32 MiB of f32).
const POOL_MAX_ELEMS: usize = 2 * super::CHUNK_ELEMS;

/// A scratch buffer of exactly `len` elements (contents unspecified) from the pool.
pub(crate) fn take<T: Elem>(len: usize) -> Vec<T> {
    let mut v = T::with_pool(|p| {
        // The smallest buffer that is large enough, else the largest one.
        let best = p
            .iter()
            .enumerate()
            .filter(|(_, b)| b.capacity() >= len)
            .min_by_key(|(_, b)| b.capacity())
            .or_else(|| p.iter().enumerate().max_by_key(|(_, b)| b.capacity()))
            .map(|(i, _)| i);
        best.map(|i| p.swap_remove(i)).unwrap_or_default()
    });
    v.resize(len, T::zero());
    v
}

/// Returns a scratch buffer to the pool.
pub(crate) fn give<T: Elem>(v: Vec<T>) {
    if v.capacity() > POOL_MAX_ELEMS || v.capacity() == 0 {
        return;
    }
    T::with_pool(|p| {
        p.push(v);
        if p.len() > POOL_SIZE
            && let Some((i, _)) = p.iter().enumerate().min_by_key(|(_, b)| b.capacity())
        {
            p.swap_remove(i);
        }
    });
}

/// The contiguous data of a storage, from its layout's start.
pub(crate) fn contiguous<'a, T: Elem>(
    s: &'a CpuStorage,
    l: &Layout,
    what: &str,
) -> Result<&'a [T]> {
    crate::nn::contiguous_slice(s, l, "conv3d", what)
}

/// Whether the column matrix is the input itself (1x1x1 kernel, stride 1, no padding).
pub(crate) fn is_pointwise(g: &ConvGeom) -> bool {
    g.kd == 1 && g.kh == 1 && g.kw == 1 && g.stride == 1 && g.pad == 0
}

/// The per-batch pieces of a chunk: `(b, z_lo, z_hi, first voxel in the chunk)`.
fn segments(g: &ConvGeom, (p0, p1): (usize, usize)) -> impl Iterator<Item = [usize; 4]> + '_ {
    let (b0, b1) = (p0 / g.od, p1.saturating_sub(1) / g.od + 1);
    (b0..b1).map(move |b| {
        let z_lo = p0.max(b * g.od) - b * g.od;
        let z_hi = p1.min((b + 1) * g.od) - b * g.od;
        [b, z_lo, z_hi, (b * g.od + z_lo - p0) * g.plane()]
    })
}

/// Writes into `m` (`[ncols, rows]`) the chunk's voxels of a `[b, rows, od * plane]` tensor,
/// channels last.
fn gather_channels_last<T: Elem>(
    src: &[T],
    rows: usize,
    g: &ConvGeom,
    chunk: (usize, usize),
    m: &mut [T],
) {
    let vol = g.out_volume();
    for [b, z_lo, z_hi, col] in segments(g, chunk) {
        let n = (z_hi - z_lo) * g.plane();
        let from = &src[b * rows * vol + z_lo * g.plane()..];
        transpose_into(from, vol, rows, n, &mut m[col * rows..], rows);
    }
}

/// Copies a chunk's channels-last `[ncols, rows]` result into the `[b, rows, od * plane]`
/// output.
fn scatter_channels_first<T: Elem>(
    m: &[T],
    rows: usize,
    g: &ConvGeom,
    chunk: (usize, usize),
    out: &mut [T],
) {
    let vol = g.out_volume();
    for [b, z_lo, z_hi, col] in segments(g, chunk) {
        let n = (z_hi - z_lo) * g.plane();
        let to = &mut out[b * rows * vol + z_lo * g.plane()..];
        transpose_into(&m[col * rows..], rows, n, rows, to, vol);
    }
}

/// `[b, c, v] -> [b, v, c]` into `out`.
fn to_channels_last<T: Elem>(x: &[T], b: usize, c: usize, v: usize, out: &mut [T]) {
    for i in 0..b {
        transpose_into(&x[i * c * v..], v, c, v, &mut out[i * c * v..], c);
    }
}

/// `[b, v, c] -> [b, c, v]` into `out`.
fn to_channels_first<T: Elem>(xt: &[T], b: usize, c: usize, v: usize, out: &mut [T]) {
    for i in 0..b {
        transpose_into(&xt[i * c * v..], c, v, c, &mut out[i * c * v..], v);
    }
}

/// The weight `[o, c, kvol]` as the forward gemm's right-hand side `[kvol, c, o]`.
fn weight_forward<T: Elem>(w: &[T], g: &ConvGeom) -> Vec<T> {
    let kvol = g.kd * g.kh * g.kw;
    let k = g.k_rows();
    // [o, (c, kk)] -> [(c, kk), o], then the rows reordered to (kk, c).
    let mut by_channel = vec![T::zero(); w.len()];
    transpose_into(w, k, g.o, k, &mut by_channel, g.o);
    let mut out = vec![T::zero(); w.len()];
    for (row, dst) in out.chunks_exact_mut(g.o).enumerate() {
        let (kk, c) = (row / g.c, row % g.c);
        dst.copy_from_slice(&by_channel[(c * kvol + kk) * g.o..][..g.o]);
    }
    out
}

/// The weight `[o, c, kvol]` as `[o, kvol, c]`: `W [o, k]` in the channels-last column order.
fn weight_channels_last<T: Elem>(w: &[T], g: &ConvGeom) -> Vec<T> {
    let kvol = g.kd * g.kh * g.kw;
    let mut out = vec![T::zero(); w.len()];
    for o in 0..g.o {
        let n = g.c * kvol;
        transpose_into(&w[o * n..], kvol, g.c, kvol, &mut out[o * n..], g.c);
    }
    out
}

/// The right-hand side `[kvol, o, c]` of the convolution that computes the input gradient of a
/// stride-1 convolution: the kernel flipped along all three axes (the offsets reversed) and
/// its channel axes swapped.
fn weight_flipped<T: Elem>(w: &[T], g: &ConvGeom) -> Vec<T> {
    let kvol = g.kd * g.kh * g.kw;
    let cl = weight_channels_last(w, g); // [o, kvol, c]
    let mut out = vec![T::zero(); w.len()];
    for kk in 0..kvol {
        for o in 0..g.o {
            let src = &cl[(o * kvol + (kvol - 1 - kk)) * g.c..][..g.c];
            out[(kk * g.o + o) * g.c..][..g.c].copy_from_slice(src);
        }
    }
    out
}

/// Convolution of the NCDHW input `x` (`g.b, g.c, ...`) with the right-hand side `wt`
/// (`[k_rows, g.o]`, rows in channels-last column order): per chunk, `cols [ncols, k] x wt`
/// gives the output channels last, transposed back into NCDHW.
fn forward_with<T: Elem>(x: &[T], wt: Vec<T>, g: &ConvGeom, budget: usize) -> Result<CpuStorage> {
    let k = g.k_rows();
    let mut xt = take::<T>(x.len());
    to_channels_last(x, g.b, g.c, g.in_volume(), &mut xt);
    let xt = T::to_cpu_storage_owned(xt);
    let wt = T::to_cpu_storage_owned(wt);
    let wt_layout = Layout::contiguous((k, g.o));
    let mut y = vec![T::zero(); g.b * g.o * g.out_volume()];
    let chunks = g.chunks(budget);
    let mut buf = Vec::new();
    for &chunk in &chunks {
        let ncols = (chunk.1 - chunk.0) * g.plane();
        let out = if is_pointwise(g) {
            let layout = Layout::contiguous_with_offset((ncols, k), chunk.0 * g.plane() * k);
            xt.matmul(&wt, (1, ncols, g.o, k), &layout, &wt_layout)?
        } else {
            if buf.is_empty() {
                buf = take::<T>(k * ncols);
            }
            buf.resize(k * ncols, T::zero());
            im2col_cl(T::cpu_storage_as_slice(&xt)?, g, chunk, &mut buf);
            let cols = T::to_cpu_storage_owned(std::mem::take(&mut buf));
            let out = cols.matmul(
                &wt,
                (1, ncols, g.o, k),
                &Layout::contiguous((ncols, k)),
                &wt_layout,
            );
            buf = T::cpu_storage_data(cols)?;
            out?
        };
        scatter_channels_first(T::cpu_storage_as_slice(&out)?, g.o, g, chunk, &mut y);
    }
    give(buf);
    give(T::cpu_storage_data(xt)?);
    Ok(T::to_cpu_storage_owned(y))
}

/// A pointwise convolution straight on NCDHW data: `y[b] = W [o, c] x x[b] [c, v]`, one gemm
/// per batch item with the weight shared (batch stride 0), written directly into the output.
fn pointwise(
    x: &CpuStorage,
    xl: &Layout,
    w: &CpuStorage,
    wl: &Layout,
    g: &ConvGeom,
) -> Result<CpuStorage> {
    let v = g.in_volume();
    let lhs = Layout::new((g.b, g.o, g.c).into(), vec![0, g.c, 1], wl.start_offset());
    let rhs = Layout::contiguous_with_offset((g.b, g.c, v), xl.start_offset());
    w.matmul(x, (g.b, g.o, v, g.c), &lhs, &rhs)
}

/// Forward pass: `y = conv(x, w)`.
pub(crate) fn forward<T: Elem>(
    x: &CpuStorage,
    xl: &Layout,
    w: &CpuStorage,
    wl: &Layout,
    g: &ConvGeom,
    budget: usize,
) -> Result<CpuStorage> {
    if is_pointwise(g) {
        contiguous::<T>(x, xl, "input")?;
        contiguous::<T>(w, wl, "weight")?;
        return pointwise(x, xl, w, wl, g);
    }
    let x = contiguous::<T>(x, xl, "input")?;
    let w = contiguous::<T>(w, wl, "weight")?;
    forward_with(x, weight_forward(w, g), g, budget)
}

/// The geometry of the stride-1 convolution that maps `dY` to `dX`, if `g` has one: same
/// cubic kernel flipped, channels swapped, padding `k - 1 - p`.
pub(crate) fn flipped_geometry(g: &ConvGeom) -> Option<ConvGeom> {
    let cubic = g.kd == g.kh && g.kh == g.kw;
    if g.stride != 1 || !cubic || g.pad >= g.kd {
        return None;
    }
    Some(ConvGeom {
        b: g.b,
        c: g.o,
        d: g.od,
        h: g.oh,
        w: g.ow,
        o: g.c,
        kd: g.kd,
        kh: g.kh,
        kw: g.kw,
        stride: 1,
        pad: g.kd - 1 - g.pad,
        od: g.d,
        oh: g.h,
        ow: g.w,
    })
}

/// Input gradient of a stride-1 convolution as the convolution of `dy` with the flipped,
/// transposed kernel (`gt` from [`flipped_geometry`]).
pub(crate) fn backward_input_flipped<T: Elem>(
    dy: &CpuStorage,
    dyl: &Layout,
    w: &CpuStorage,
    wl: &Layout,
    g: &ConvGeom,
    gt: &ConvGeom,
    budget: usize,
) -> Result<CpuStorage> {
    let dy = contiguous::<T>(dy, dyl, "output gradient")?;
    let w = contiguous::<T>(w, wl, "weight")?;
    forward_with(dy, weight_flipped(w, g), gt, budget)
}

/// Weight gradient: `dW^T = sum over chunks of cols [k, ncols] x dY^T [ncols, o]`, with the
/// channels-first column matrix (row stride padded, see [`padded_stride`]).
pub(crate) fn backward_weight<T: Elem>(
    x: &CpuStorage,
    xl: &Layout,
    dy: &CpuStorage,
    dyl: &Layout,
    g: &ConvGeom,
    budget: usize,
) -> Result<CpuStorage> {
    let k = g.k_rows();
    let xs = contiguous::<T>(x, xl, "input")?;
    let dy = contiguous::<T>(dy, dyl, "output gradient")?;
    let mut dwt = vec![T::zero(); k * g.o];
    let mut buf: Vec<T> = Vec::new();
    let mut dyt_buf: Vec<T> = Vec::new();
    for chunk in g.chunks(budget) {
        let ncols = (chunk.1 - chunk.0) * g.plane();
        if dyt_buf.is_empty() {
            dyt_buf = take::<T>(ncols * g.o);
        }
        dyt_buf.resize(ncols * g.o, T::zero());
        gather_channels_last(dy, g.o, g, chunk, &mut dyt_buf);
        let dyt = T::to_cpu_storage_owned(std::mem::take(&mut dyt_buf));
        let dyt_layout = Layout::contiguous((ncols, g.o));
        let stride = padded_stride(ncols);
        if buf.is_empty() {
            buf = take::<T>(k * stride);
        }
        buf.resize(k * stride, T::zero());
        im2col(xs, g, chunk, &mut buf, stride);
        let cols = T::to_cpu_storage_owned(std::mem::take(&mut buf));
        let cols_layout = Layout::new((k, ncols).into(), vec![stride, 1], 0);
        let part = cols.matmul(&dyt, (1, k, g.o, ncols), &cols_layout, &dyt_layout);
        buf = T::cpu_storage_data(cols)?;
        dyt_buf = T::cpu_storage_data(dyt)?;
        for (acc, v) in dwt.iter_mut().zip(T::cpu_storage_as_slice(&part?)?) {
            *acc += *v;
        }
    }
    give(buf);
    give(dyt_buf);
    let mut dw = vec![T::zero(); g.o * k];
    transpose_into(&dwt, g.o, k, g.o, &mut dw, k);
    Ok(T::to_cpu_storage_owned(dw))
}

/// Input gradient through col2im: `dcols = dY^T [ncols, o] x W [o, k]` per chunk, gathered
/// back into a channels-last input gradient (any stride and padding).
pub(crate) fn backward_input_col2im<T: Elem>(
    dy: &CpuStorage,
    dyl: &Layout,
    w: &CpuStorage,
    wl: &Layout,
    g: &ConvGeom,
    budget: usize,
) -> Result<CpuStorage> {
    let k = g.k_rows();
    let dy = contiguous::<T>(dy, dyl, "output gradient")?;
    let w = contiguous::<T>(w, wl, "weight")?;
    let w2 = T::to_cpu_storage_owned(weight_channels_last(w, g));
    let w2_layout = Layout::contiguous((g.o, k));
    let mut dxt = vec![T::zero(); g.b * g.c * g.in_volume()];
    for chunk in g.chunks(budget) {
        let ncols = (chunk.1 - chunk.0) * g.plane();
        let mut dyt = take::<T>(ncols * g.o);
        gather_channels_last(dy, g.o, g, chunk, &mut dyt);
        let dyt = T::to_cpu_storage_owned(dyt);
        let dcols = dyt.matmul(
            &w2,
            (1, ncols, k, g.o),
            &Layout::contiguous((ncols, g.o)),
            &w2_layout,
        )?;
        give(T::cpu_storage_data(dyt)?);
        col2im_cl(T::cpu_storage_as_slice(&dcols)?, g, chunk, &mut dxt);
    }
    let mut dx = vec![T::zero(); dxt.len()];
    to_channels_first(&dxt, g.b, g.c, g.in_volume(), &mut dx);
    Ok(T::to_cpu_storage_owned(dx))
}
