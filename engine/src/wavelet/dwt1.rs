//! One-axis analysis and synthesis, the building block of the separable 3D transform.
//!
//! A single-level 1D DWT (and its inverse) along one axis is a sparse linear map between
//! lines. `AxisOp` stores it as a tap table (for every output sample: which input samples,
//! with which weights), built once per pass from the filter bank and the border [`Mode`];
//! `apply_along_axis` applies it to every line of a 3D array in parallel.
//!
//! The formulas below reproduce PyWavelets' C kernels (`downsampling_convolution`,
//! `upsampling_convolution_valid_sf` and their `_periodization` variants) exactly, with
//! `F` the filter length, `n` the line length and `nc` the coefficient count:
//!
//! - analysis: `c[o] = sum_j f[j] * X(2 o + off - j)` for `o < nc`, with `off = 1` in
//!   [`Mode::Zero`] / [`Mode::Periodic`] and `off = F / 2` in [`Mode::Periodization`];
//!   `X` is the input extended by zeros, periodically (`x[t mod n]`), or (periodization)
//!   periodically after padding odd lines with a copy of their last sample;
//! - synthesis: `y[t] = sum_s g_lo[s] a[m] + g_hi[s] d[m]` over the `s` for which
//!   `m = (t + off2 - s) / 2` is an integer, with `off2 = F - 2` (zero, periodic: only
//!   `0 <= m < nc` ever occurs) or `off2 = F / 2 - 1` and `m` taken modulo `nc`
//!   (periodization).

use rayon::prelude::*;

use super::Wavelet;

/// How a signal is extended past its ends, with PyWavelets' names and size rules.
///
/// | mode | pywt | coefficients per axis (`pywt.dwt_coeff_len`) | 64 -> 1, 2, 3 levels (bior6.8) |
/// |---|---|---|---|
/// | [`Zero`](Mode::Zero) | `'zero'` | `floor((n + F - 1) / 2)` | 40, 28, 22 |
/// | [`Periodic`](Mode::Periodic) | `'periodic'` | `floor((n + F - 1) / 2)` | 40, 28, 22 |
/// | [`Periodization`](Mode::Periodization) | `'periodization'` | `ceil(n / 2)` | 32, 16, 8 |
///
/// `F` is [`Wavelet::filter_len`] (2 for Haar, 18 for bior6.8). Zero and periodic are
/// redundant (coefficients overhang the border by `F / 2 - 1` samples per side and level);
/// periodization is critically sampled, halving every axis exactly (odd lengths are padded
/// by repeating their last sample first), which is what "16^3 from 64^3 in two levels"
/// means in DESIGN §5.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum Mode {
    /// pywt `'zero'`: the signal is zero outside its support.
    Zero,
    /// pywt `'periodic'`: the signal repeats with period `n`; output is not halved.
    Periodic,
    /// pywt `'periodization'`: periodic with period `2 ceil(n / 2)`; output is halved.
    Periodization,
}

impl Mode {
    /// Every supported mode.
    pub const ALL: [Mode; 3] = [Mode::Zero, Mode::Periodic, Mode::Periodization];

    /// The name PyWavelets uses for this mode.
    pub fn pywt_name(self) -> &'static str {
        match self {
            Mode::Zero => "zero",
            Mode::Periodic => "periodic",
            Mode::Periodization => "periodization",
        }
    }

    /// Offset `off` of the analysis kernel: coefficient `o` starts at input index `2 o + off`.
    pub(crate) fn analysis_offset(self, w: Wavelet) -> usize {
        match self {
            Mode::Zero | Mode::Periodic => 1,
            Mode::Periodization => w.filter_len() / 2,
        }
    }
}

/// Number of coefficients (approximation or detail) one level produces from `n` samples,
/// as `pywt.dwt_coeff_len(n, wavelet, mode)`. At least 1 for every `n >= 1`.
pub fn dwt_coeff_len(n: usize, w: Wavelet, m: Mode) -> usize {
    match m {
        Mode::Zero | Mode::Periodic => (n + w.filter_len() - 1) / 2,
        Mode::Periodization => n.div_ceil(2),
    }
}

/// Number of samples pywt's `idwt` returns from `nc` coefficients (`2 nc - F + 2`, or `2 nc`
/// in periodization). It is `n` or `n + 1` for coefficients of an `n`-sample signal.
pub fn idwt_len(nc: usize, w: Wavelet, m: Mode) -> usize {
    match m {
        Mode::Zero | Mode::Periodic => (2 * nc + 2).saturating_sub(w.filter_len()),
        Mode::Periodization => 2 * nc,
    }
}

/// The single-level synthesis along one axis as a dense matrix, row-major `[n_out][2 nc]`:
/// column `j < nc` is approximation coefficient `j`, column `nc + j` detail coefficient `j`,
/// so `line = M [approx; detail]` reconstructs the first `n_out <= idwt_len(nc)` samples as
/// [`idwt3`](super::idwt3) does along each axis. For transforms written as tensor products
/// (e.g. a differentiable inverse DWT in a training loss).
pub fn synthesis_matrix(nc: usize, n_out: usize, w: Wavelet, m: Mode) -> Vec<f32> {
    let op = AxisOp::synthesis(nc, n_out, w, m);
    let mut out = vec![0.0_f32; n_out * 2 * nc];
    for r in 0..n_out {
        let (src, coeff) = op.taps(r);
        for (&s, &c) in src.iter().zip(coeff) {
            out[r * 2 * nc + s] += c;
        }
    }
    out
}

/// `pywt.dwt_max_level(n, wavelet)`: the deepest level at which some coefficients are still
/// free of boundary effects (`floor(log2(n / (F - 1)))`, 0 when `n < F - 1`).
pub fn dwt_max_level(n: usize, w: Wavelet) -> usize {
    let q = n / (w.filter_len() - 1);
    if q == 0 { 0 } else { q.ilog2() as usize }
}

/// `pywt.dwtn_max_level(shape, wavelet)`: the smallest [`dwt_max_level`] over the axes.
pub fn dwtn_max_level(shape: [usize; 3], w: Wavelet) -> usize {
    shape
        .iter()
        .map(|&n| dwt_max_level(n, w))
        .min()
        .unwrap_or(0)
}

/// A linear map from lines of `n_in` samples to lines of `n_out` samples, as a tap table.
#[derive(Clone, Debug)]
pub(crate) struct AxisOp {
    pub(crate) n_in: usize,
    pub(crate) n_out: usize,
    /// Taps of output `r` are `src[start[r]..start[r + 1]]` with weights `coeff[..]`.
    start: Vec<usize>,
    src: Vec<usize>,
    coeff: Vec<f32>,
}

impl AxisOp {
    fn with_capacity(n_in: usize, n_out: usize, taps: usize) -> Self {
        let mut start = Vec::with_capacity(n_out + 1);
        start.push(0);
        Self {
            n_in,
            n_out,
            start,
            src: Vec::with_capacity(taps),
            coeff: Vec::with_capacity(taps),
        }
    }

    fn push(&mut self, src: usize, coeff: f64) {
        if coeff != 0.0 {
            self.src.push(src);
            self.coeff.push(coeff as f32);
        }
    }

    fn end_row(&mut self) {
        self.start.push(self.src.len());
    }

    #[inline]
    fn taps(&self, r: usize) -> (&[usize], &[f32]) {
        let range = self.start[r]..self.start[r + 1];
        (&self.src[range.clone()], &self.coeff[range])
    }

    /// Single-level analysis of `n >= 1` samples: outputs `0..nc` are the approximation,
    /// `nc..2 nc` the detail, `nc = dwt_coeff_len(n)`.
    pub(crate) fn analysis(n: usize, w: Wavelet, m: Mode) -> Self {
        let bank = w.filter_bank();
        let f = w.filter_len();
        let nc = dwt_coeff_len(n, w, m);
        let off = m.analysis_offset(w) as isize;
        let period = match m {
            Mode::Periodization => 2 * nc,
            _ => n,
        } as isize;
        let mut op = Self::with_capacity(n, 2 * nc, 2 * nc * f);
        for filter in [bank.dec_lo, bank.dec_hi] {
            for o in 0..nc as isize {
                for (j, &c) in filter.iter().enumerate() {
                    let t = 2 * o + off - j as isize;
                    let src = match m {
                        Mode::Zero if t < 0 || t >= n as isize => continue,
                        Mode::Zero => t as usize,
                        Mode::Periodic => t.rem_euclid(period) as usize,
                        // Odd lines are padded with a copy of their last sample.
                        Mode::Periodization => (t.rem_euclid(period) as usize).min(n - 1),
                    };
                    op.push(src, c);
                }
                op.end_row();
            }
        }
        op
    }

    /// Single-level synthesis of `nc` approximation (inputs `0..nc`) and `nc` detail
    /// (inputs `nc..2 nc`) coefficients into the first `n_out <= idwt_len(nc)` samples.
    pub(crate) fn synthesis(nc: usize, n_out: usize, w: Wavelet, m: Mode) -> Self {
        let bank = w.filter_bank();
        let f = w.filter_len();
        let off2 = match m {
            Mode::Zero | Mode::Periodic => f - 2,
            Mode::Periodization => f / 2 - 1,
        } as isize;
        let mut op = Self::with_capacity(2 * nc, n_out, n_out * f);
        for t in 0..n_out as isize {
            for (half, filter) in [bank.rec_lo, bank.rec_hi].into_iter().enumerate() {
                for (s, &c) in filter.iter().enumerate() {
                    let u = t + off2 - s as isize;
                    if u.rem_euclid(2) != 0 {
                        continue;
                    }
                    let m_idx = u.div_euclid(2);
                    let m_idx = match m {
                        Mode::Periodization => m_idx.rem_euclid(nc as isize) as usize,
                        _ if m_idx < 0 || m_idx >= nc as isize => continue,
                        _ => m_idx as usize,
                    };
                    op.push(half * nc + m_idx, c);
                }
            }
            op.end_row();
        }
        op
    }
}

/// Lines transformed together by the strided kernel (one SIMD-friendly block).
const LANES: usize = 16;

/// Applies `op` along `axis` of the C-ordered array `input` of shape `shape`; returns the
/// result, whose shape is `shape` with `shape[axis]` replaced by `op.n_out`.
///
/// Lines along the last axis are contiguous: blocks of [`LANES`] of them are transposed into
/// a scratch buffer so the taps run over contiguous lanes. Along the other axes whole rows
/// (all `inner` values at one position on the axis) are contiguous and combined directly.
pub(crate) fn apply_along_axis(
    input: &[f32],
    shape: [usize; 3],
    axis: usize,
    op: &AxisOp,
) -> Vec<f32> {
    let outer: usize = shape[..axis].iter().product();
    let inner: usize = shape[axis + 1..].iter().product();
    let n = shape[axis];
    debug_assert_eq!(n, op.n_in);
    debug_assert_eq!(input.len(), outer * n * inner);
    let n_out = op.n_out;
    let mut out = vec![0.0_f32; outer * n_out * inner];
    if out.is_empty() {
        return out;
    }
    if inner == 1 {
        out.par_chunks_mut(LANES * n_out)
            .zip(input.par_chunks(LANES * n))
            .for_each_init(
                || (vec![[0.0_f32; LANES]; n], vec![[0.0_f32; LANES]; n_out]),
                |(tile_in, tile_out), (out_lines, in_lines)| {
                    for (lane, line) in in_lines.chunks_exact(n).enumerate() {
                        for (row, &v) in tile_in.iter_mut().zip(line) {
                            row[lane] = v;
                        }
                    }
                    for (r, acc) in tile_out.iter_mut().enumerate() {
                        let (src, coeff) = op.taps(r);
                        let mut sum = [0.0_f32; LANES];
                        for (&s, &c) in src.iter().zip(coeff) {
                            let x = &tile_in[s];
                            for (y, &v) in sum.iter_mut().zip(x) {
                                *y += c * v;
                            }
                        }
                        *acc = sum;
                    }
                    for (lane, line) in out_lines.chunks_exact_mut(n_out).enumerate() {
                        for (v, row) in line.iter_mut().zip(tile_out.iter()) {
                            *v = row[lane];
                        }
                    }
                },
            );
    } else {
        out.par_chunks_mut(inner).enumerate().for_each(|(r, row)| {
            let (q, o) = (r / n_out, r % n_out);
            let slab = &input[q * n * inner..(q + 1) * n * inner];
            let line = |s: usize| &slab[s * inner..(s + 1) * inner];
            let (src, coeff) = op.taps(o);
            let mut src4 = src.chunks_exact(4);
            let mut coeff4 = coeff.chunks_exact(4);
            for (s, c) in (&mut src4).zip(&mut coeff4) {
                let (x0, x1, x2, x3) = (line(s[0]), line(s[1]), line(s[2]), line(s[3]));
                for ((((y, &a), &b), &d), &e) in row.iter_mut().zip(x0).zip(x1).zip(x2).zip(x3) {
                    *y += c[0] * a + c[1] * b + c[2] * d + c[3] * e;
                }
            }
            for (&s, &c) in src4.remainder().iter().zip(coeff4.remainder()) {
                for (y, &a) in row.iter_mut().zip(line(s)) {
                    *y += c * a;
                }
            }
        });
    }
    out
}
