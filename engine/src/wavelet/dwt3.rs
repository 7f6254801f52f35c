//! Separable 3D transforms: one level ([`dwt3`], [`idwt3`]) and several ([`wavedec3`],
//! [`waverec3`]), matching `pywt.dwtn` / `idwtn` / `wavedecn` / `waverecn` with `axes=None`.

use super::dwt1::{AxisOp, apply_along_axis, dwt_coeff_len, idwt_len};
use super::{Array3, Mode, Wavelet};
use crate::{Error, Result};

/// pywt's subband keys in pywt's order: character `a` of the key says whether axis `a` was
/// lowpassed (`'a'`) or highpassed (`'d'`). Subband `b` has axis 0 highpassed iff bit 2 of
/// `b` is set, axis 1 iff bit 1, axis 2 iff bit 0.
pub const SUBBAND_KEYS: [&str; 8] = ["aaa", "aad", "ada", "add", "daa", "dad", "dda", "ddd"];

/// Keys of the seven detail subbands, in the order of [`Coeffs1::details`]
/// (`DETAIL_KEYS[i] == SUBBAND_KEYS[i + 1]`).
pub const DETAIL_KEYS: [&str; 7] = ["aad", "ada", "add", "daa", "dad", "dda", "ddd"];

/// Deepest decomposition [`wavedec3`] accepts. Sizes never reach zero (every mode maps
/// `n >= 1` samples to `>= 1` coefficients), so this only guards against runaway loops;
/// levels past [`dwtn_max_level`](super::dwtn_max_level) are allowed, as in pywt (which warns).
pub const MAX_LEVELS: usize = 32;

/// One level of a 3D DWT, as the dict `pywt.dwtn` returns.
#[derive(Clone, Debug, PartialEq)]
pub struct Coeffs1 {
    /// The `'aaa'` subband (lowpassed along every axis).
    pub approx: Array3,
    /// The detail subbands keyed [`DETAIL_KEYS`] (`'aad'` first, `'ddd'` last).
    pub details: [Array3; 7],
    /// Shape of the array the coefficients were computed from; [`idwt3`] reconstructs this
    /// shape. Any shape with the same [`dwt_coeff_len`] per axis is accepted, in particular
    /// [`idwt_len`] per axis, which is what `pywt.idwtn` returns.
    pub shape: [usize; 3],
}

/// A multi-level 3D DWT, as the list `pywt.wavedecn` returns, plus what reconstruction needs.
#[derive(Clone, Debug, PartialEq)]
pub struct WaveletCoeffs {
    /// The wavelet used.
    pub wavelet: Wavelet,
    /// The border mode used.
    pub mode: Mode,
    /// Coarsest approximation (pywt's `coeffs[0]`).
    pub approx: Array3,
    /// Detail subbands per level, coarsest first (pywt's `coeffs[1..]`), keyed [`DETAIL_KEYS`].
    pub details: Vec<[Array3; 7]>,
    /// Shape reconstructed at each level, coarsest first: `shapes[l]` comes from the level-`l`
    /// approximation and `details[l]`; the last entry is the original input shape.
    pub shapes: Vec<[usize; 3]>,
}

impl WaveletCoeffs {
    /// Number of decomposition levels.
    pub fn levels(&self) -> usize {
        self.details.len()
    }

    /// Shape of the transformed input (that [`waverec3`] returns).
    pub fn original_shape(&self) -> [usize; 3] {
        self.shapes.last().copied().unwrap_or(self.approx.shape)
    }

    /// Sets every detail coefficient to zero (reconstruction from the approximation alone).
    pub fn zero_details(&mut self) {
        for level in &mut self.details {
            for band in level.iter_mut() {
                band.data.fill(0.0);
            }
        }
    }
}

/// One level of the separable 3D DWT (`pywt.dwtn(x, wavelet, mode)`).
///
/// Each subband has `dwt_coeff_len(shape[a])` samples along axis `a`. Fails with
/// [`Error::Invalid`] if `x` is empty or its data does not match its shape.
pub fn dwt3(x: &Array3, w: Wavelet, m: Mode) -> Result<Coeffs1> {
    x.validate()?;
    let nc = x.shape.map(|n| dwt_coeff_len(n, w, m));
    // Transform axis 0, then 1, then 2 (pywt's order); after the three passes the buffer is
    // `2 nc[0] x 2 nc[1] x 2 nc[2]` with the lowpass half first along every axis.
    let mut shape = x.shape;
    let mut buf = Vec::new();
    for axis in 0..3 {
        let op = AxisOp::analysis(shape[axis], w, m);
        let src = if axis == 0 { &x.data } else { &buf };
        buf = apply_along_axis(src, shape, axis, &op);
        shape[axis] = op.n_out;
    }
    Ok(Coeffs1 {
        approx: extract_octant(&buf, shape, nc, 0),
        details: std::array::from_fn(|i| extract_octant(&buf, shape, nc, i + 1)),
        shape: x.shape,
    })
}

/// Inverse of [`dwt3`]: reconstructs an array of shape `c.shape`.
///
/// Equals `pywt.idwtn(c, wavelet, mode)` cropped to `c.shape` (pywt returns [`idwt_len`]
/// samples per axis, one more than the input on odd axes in every mode). Fails with
/// [`Error::Invalid`] if the subbands differ in shape or do not fit `c.shape`.
pub fn idwt3(c: &Coeffs1, w: Wavelet, m: Mode) -> Result<Array3> {
    idwt3_parts(&c.approx, &c.details, c.shape, w, m)
}

/// [`idwt3`] on borrowed parts.
fn idwt3_parts(
    approx: &Array3,
    details: &[Array3; 7],
    out_shape: [usize; 3],
    w: Wavelet,
    m: Mode,
) -> Result<Array3> {
    let nc = approx.shape;
    for band in std::iter::once(approx).chain(details) {
        band.validate()?;
        if band.shape != nc {
            return Err(Error::Invalid(format!(
                "subband shapes differ: {:?} and {:?}",
                nc, band.shape
            )));
        }
    }
    for a in 0..3 {
        let n = out_shape[a];
        if n == 0 || dwt_coeff_len(n, w, m) != nc[a] || n > idwt_len(nc[a], w, m) {
            return Err(Error::Invalid(format!(
                "{} coefficients along axis {a} cannot reconstruct {n} samples ({} {})",
                nc[a],
                w.pywt_name(),
                m.pywt_name()
            )));
        }
    }
    let mut shape = nc.map(|n| 2 * n);
    let mut buf = vec![0.0_f32; shape.iter().product()];
    for (b, band) in std::iter::once(approx).chain(details).enumerate() {
        insert_octant(&mut buf, shape, band, b);
    }
    // Last axis first, as pywt.idwtn.
    for axis in (0..3).rev() {
        let op = AxisOp::synthesis(nc[axis], out_shape[axis], w, m);
        buf = apply_along_axis(&buf, shape, axis, &op);
        shape[axis] = op.n_out;
    }
    Ok(Array3 { shape, data: buf })
}

/// Multi-level 3D DWT (`pywt.wavedecn(x, wavelet, mode, level=levels)`).
///
/// `levels` may be anything from 0 (no transform) to [`MAX_LEVELS`]; levels past
/// [`dwtn_max_level`](super::dwtn_max_level) are allowed (pywt warns that every coefficient then
/// feels the border). Fails with [`Error::Invalid`] for an empty or inconsistent `x` or too
/// many levels.
pub fn wavedec3(x: &Array3, w: Wavelet, m: Mode, levels: usize) -> Result<WaveletCoeffs> {
    x.validate()?;
    if levels > MAX_LEVELS {
        return Err(Error::Invalid(format!(
            "{levels} wavelet levels requested, at most {MAX_LEVELS} supported"
        )));
    }
    let mut details = Vec::with_capacity(levels);
    let mut shapes = Vec::with_capacity(levels);
    let mut approx: Option<Array3> = None;
    for _ in 0..levels {
        let c = dwt3(approx.as_ref().unwrap_or(x), w, m)?;
        shapes.push(c.shape);
        details.push(c.details);
        approx = Some(c.approx);
    }
    let approx = approx.unwrap_or_else(|| x.clone());
    details.reverse();
    shapes.reverse();
    Ok(WaveletCoeffs {
        wavelet: w,
        mode: m,
        approx,
        details,
        shapes,
    })
}

/// Inverse of [`wavedec3`] (`pywt.waverecn`), returning [`WaveletCoeffs::original_shape`].
///
/// pywt crops each intermediate reconstruction to the next level's detail shape
/// (`_match_coeff_dims`) but returns the last one uncropped, so on odd axes its output has one
/// extra sample; this function equals that output cropped to the original shape. Fails with
/// [`Error::Invalid`] if the arrays do not fit together.
pub fn waverec3(c: &WaveletCoeffs) -> Result<Array3> {
    if c.details.len() != c.shapes.len() {
        return Err(Error::Invalid(format!(
            "{} detail levels but {} level shapes",
            c.details.len(),
            c.shapes.len()
        )));
    }
    let mut approx: Option<Array3> = None;
    for (details, &shape) in c.details.iter().zip(&c.shapes) {
        let coarse = approx.as_ref().unwrap_or(&c.approx);
        approx = Some(idwt3_parts(coarse, details, shape, c.wavelet, c.mode)?);
    }
    Ok(approx.unwrap_or_else(|| c.approx.clone()))
}

/// Copies subband `b` (see [`SUBBAND_KEYS`]) out of the octant layout of `buf`.
fn extract_octant(buf: &[f32], shape: [usize; 3], nc: [usize; 3], b: usize) -> Array3 {
    let origin = octant_origin(nc, b);
    let mut out = Array3::zeros(nc);
    for i in 0..nc[0] {
        for j in 0..nc[1] {
            let from = ((origin[0] + i) * shape[1] + origin[1] + j) * shape[2] + origin[2];
            let to = (i * nc[1] + j) * nc[2];
            out.data[to..to + nc[2]].copy_from_slice(&buf[from..from + nc[2]]);
        }
    }
    out
}

/// Copies subband `band` into octant `b` of `buf`.
fn insert_octant(buf: &mut [f32], shape: [usize; 3], band: &Array3, b: usize) {
    let nc = band.shape;
    let origin = octant_origin(nc, b);
    for i in 0..nc[0] {
        for j in 0..nc[1] {
            let to = ((origin[0] + i) * shape[1] + origin[1] + j) * shape[2] + origin[2];
            let from = (i * nc[1] + j) * nc[2];
            buf[to..to + nc[2]].copy_from_slice(&band.data[from..from + nc[2]]);
        }
    }
}

fn octant_origin(nc: [usize; 3], b: usize) -> [usize; 3] {
    [
        ((b >> 2) & 1) * nc[0],
        ((b >> 1) & 1) * nc[1],
        (b & 1) * nc[2],
    ]
}
