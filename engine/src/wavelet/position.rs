//! Where coefficients sit in space: the map between coarse indices and fine samples.
//!
//! Positions are in units of input samples along one axis (the transform is separable, so
//! apply these per axis): input sample `p` is at position `p`. For a
//! [`Volume`](crate::geometry::Volume) of `n` cells over [-1, 1] that is the world coordinate
//! `-1 + (p + 0.5) * 2 / n` ([`Volume::cell_center`](crate::geometry::Volume::cell_center)).
//!
//! Both wavelets have symmetric (or antisymmetric) filters, so every coefficient is centred
//! on a definite position and depends only on samples within a fixed radius of it:
//!
//! | wavelet, mode | level-1 approx `o` | level-`L` approx `o` | level-1 detail `o` |
//! |---|---|---|---|
//! | bior6.8, periodization | `2 o` | `2^L o` | `2 o + 1` |
//! | bior6.8, zero / periodic | `2 o - 8` | `2^L o - 8 (2^L - 1)` | `2 o - 7` |
//! | Haar, any mode | `2 o + 0.5` | `2^L o + 0.5 (2^L - 1)` | `2 o + 0.5` |
//!
//! So with bior6.8 periodization the coarse 16^3 grid of a 64^3 volume (two levels) has its
//! sample `o` on fine cell `4 o`; in zero mode the coarse grid overhangs the volume by 8 cells
//! per level and side (coarse `o` on fine `4 o - 24` after two levels).
//!
//! Borders: in periodization positions are modulo the (padded) period and stay consistent
//! over levels (64 -> 32 -> 16 wrap together). pywt's `'periodic'` mode wraps each level
//! with that level's own coefficient count (40 at the first level of 64 with bior6.8), so
//! from the second level on, coefficients whose window crosses the border mix samples from
//! both ends that are not physical neighbours; interior coefficients are unaffected.

use super::filters::filter_extent;
use super::{Mode, Wavelet};

/// Offset `c` of one level: approximation `o` of a level sits at `2 o + c` on the level's
/// input grid.
fn approx_shift(w: Wavelet, m: Mode) -> f32 {
    let (centre, _) = filter_extent(w.filter_bank().dec_lo);
    m.analysis_offset(w) as f32 - centre
}

/// Position on the input grid of approximation coefficient `index` after `levels` levels
/// (fractional indices interpolate linearly). `levels == 0` is the identity.
pub fn approx_center(w: Wavelet, m: Mode, levels: usize, index: f32) -> f32 {
    let scale = (1_u64 << levels.min(63)) as f32;
    scale * index + (scale - 1.0) * approx_shift(w, m)
}

/// Inverse of [`approx_center`]: the (fractional) approximation index after `levels` levels
/// centred on input position `position`.
pub fn approx_index(w: Wavelet, m: Mode, levels: usize, position: f32) -> f32 {
    let scale = (1_u64 << levels.min(63)) as f32;
    (position - (scale - 1.0) * approx_shift(w, m)) / scale
}

/// Position on the input grid of detail coefficient `index` of level `level` counted from the
/// fine end (`level == 1` is the finest, pywt's `coeffs[-1]`; [`WaveletCoeffs::details`]
/// index `levels - level`). Same for all seven subbands along an axis whose key letter is
/// `'d'`; along an `'a'` axis use [`approx_center`] with `level` levels.
///
/// [`WaveletCoeffs::details`]: super::WaveletCoeffs::details
pub fn detail_center(w: Wavelet, m: Mode, level: usize, index: f32) -> f32 {
    let (centre, _) = filter_extent(w.filter_bank().dec_hi);
    let on_parent = 2.0 * index + m.analysis_offset(w) as f32 - centre;
    approx_center(w, m, level.saturating_sub(1), on_parent)
}

/// How far, in input samples along one axis, a level-`L` approximation coefficient reaches.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Support {
    /// The coefficient depends only on input samples within this distance of its centre.
    pub analysis_radius: f32,
    /// Reconstruction spreads the coefficient only over samples within this distance.
    pub synthesis_radius: f32,
}

/// [`Support`] of approximation coefficients after `levels` levels: `(2^L - 1)` times the
/// half-width of the lowpass filter (bior6.8: 8 for analysis and 5 for synthesis, so 24 and
/// 15 input samples at two levels; Haar: 0.5, i.e. the `2^L` block of samples).
pub fn approx_support(w: Wavelet, levels: usize) -> Support {
    let bank = w.filter_bank();
    let growth = (1_u64 << levels.min(63)) as f32 - 1.0;
    Support {
        analysis_radius: growth * filter_extent(bank.dec_lo).1,
        synthesis_radius: growth * filter_extent(bank.rec_lo).1,
    }
}
