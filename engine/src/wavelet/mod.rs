//! Separable 3D discrete wavelet transforms that match PyWavelets exactly.
//!
//! The wavelet volume of DESIGN §3: [`wavedec3`] splits an [`Array3`] (a TSDF
//! [`Volume`](crate::geometry::Volume) converts with `Array3::from`) into a coarse
//! approximation and per-level detail subbands; [`waverec3`] inverts it exactly (to f32
//! rounding). The results equal `pywt.wavedecn` / `pywt.waverecn` with the same wavelet name
//! and mode (checked against a PyWavelets fixture in the tests, see
//! `tests/fixtures/wavelet/make_fixture.py`).
//!
//! - [`Wavelet`]: Haar or bior6.8, with pywt's filter banks ([`filters`]).
//! - [`Mode`]: pywt's `'zero'`, `'periodic'` and `'periodization'` borders and their size
//!   rules ([`dwt_coeff_len`], [`idwt_len`], [`dwtn_max_level`]); see the table on [`Mode`].
//! - [`dwt3`] / [`idwt3`]: one level ([`Coeffs1`], subbands keyed like pywt: [`DETAIL_KEYS`]).
//! - [`wavedec3`] / [`waverec3`]: several levels ([`WaveletCoeffs`], details coarsest first).
//! - [`TensorIdwt`]: one inverse level as candle tensor operations (differentiable).
//! - [`position`]: which spatial cells a coefficient is centred on and depends on (the
//!   transform keeps local support, so operators can address coefficients spatially).
//!
//! Differences from pywt, both deliberate: [`waverec3`] (and [`idwt3`]) return exactly the
//! original shape, where pywt returns one extra sample along odd axes; and everything is
//! computed in `f32` (pywt computes float64 input in float64), which keeps coefficients
//! within a few `1e-6` of pywt's at unit-scale inputs (1.4e-6 on the test fixture).
//!
//! Implementation: each level is three one-axis passes ([`dwt1`]), every pass a precomputed
//! tap table applied to all lines of the array in parallel (rayon), over contiguous memory.

mod array3;
pub mod dwt1;
mod dwt3;
pub mod filters;
pub mod position;
mod tensor_idwt;

#[cfg(test)]
mod tests;

pub use array3::Array3;
pub use dwt1::{Mode, dwt_coeff_len, dwt_max_level, dwtn_max_level, idwt_len, synthesis_matrix};
pub use dwt3::{
    Coeffs1, DETAIL_KEYS, MAX_LEVELS, SUBBAND_KEYS, WaveletCoeffs, dwt3, idwt3, wavedec3, waverec3,
};
pub use filters::{FilterBank, Wavelet};
pub use position::{Support, approx_center, approx_index, approx_support, detail_center};
pub use tensor_idwt::TensorIdwt;
