//! Filter banks of the supported wavelets, copied digit for digit from PyWavelets.
//!
//! The constants are `pywt.Wavelet(name).filter_bank` (PyWavelets 1.8.0) printed with
//! `repr(float(v))`, i.e. the shortest decimal that round-trips the float64 value.

use std::f64::consts::FRAC_1_SQRT_2;

/// A wavelet with a fixed two-channel filter bank.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum Wavelet {
    /// Haar (pywt `'haar'`): 2 taps, orthogonal; each coefficient covers 2 samples per axis.
    Haar,
    /// Biorthogonal 6.8 (pywt `'bior6.8'`, used by NWD): 18 taps (17 non-zero in the analysis
    /// lowpass, 11 in the analysis highpass), symmetric, so coefficients stay centred on cells.
    Bior68,
}

/// The four filters of a two-channel filter bank, in pywt's order and convention
/// (`pywt.Wavelet(name).filter_bank == (dec_lo, dec_hi, rec_lo, rec_hi)`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FilterBank {
    /// Analysis lowpass (`dec_lo`).
    pub dec_lo: &'static [f64],
    /// Analysis highpass (`dec_hi`).
    pub dec_hi: &'static [f64],
    /// Synthesis lowpass (`rec_lo`).
    pub rec_lo: &'static [f64],
    /// Synthesis highpass (`rec_hi`).
    pub rec_hi: &'static [f64],
}

const HAAR_DEC_LO: [f64; 2] = [FRAC_1_SQRT_2, FRAC_1_SQRT_2];
const HAAR_DEC_HI: [f64; 2] = [-FRAC_1_SQRT_2, FRAC_1_SQRT_2];
const HAAR_REC_LO: [f64; 2] = [FRAC_1_SQRT_2, FRAC_1_SQRT_2];
const HAAR_REC_HI: [f64; 2] = [FRAC_1_SQRT_2, -FRAC_1_SQRT_2];

const BIOR68_DEC_LO: [f64; 18] = [
    0.0,
    0.0019088317364812906,
    -0.0019142861290887667,
    -0.016990639867602342,
    0.01193456527972926,
    0.04973290349094079,
    -0.07726317316720414,
    -0.09405920349573646,
    0.4207962846098268,
    0.8259229974584023,
    0.4207962846098268,
    -0.09405920349573646,
    -0.07726317316720414,
    0.04973290349094079,
    0.01193456527972926,
    -0.016990639867602342,
    -0.0019142861290887667,
    0.0019088317364812906,
];
const BIOR68_DEC_HI: [f64; 18] = [
    -0.0,
    0.0,
    -0.0,
    0.014426282505624435,
    -0.014467504896790148,
    -0.07872200106262882,
    0.04036797903033992,
    0.41784910915027457,
    -0.7589077294536541,
    0.41784910915027457,
    0.04036797903033992,
    -0.07872200106262882,
    -0.014467504896790148,
    0.014426282505624435,
    -0.0,
    0.0,
    -0.0,
    0.0,
];
const BIOR68_REC_LO: [f64; 18] = [
    0.0,
    0.0,
    0.0,
    0.014426282505624435,
    0.014467504896790148,
    -0.07872200106262882,
    -0.04036797903033992,
    0.41784910915027457,
    0.7589077294536541,
    0.41784910915027457,
    -0.04036797903033992,
    -0.07872200106262882,
    0.014467504896790148,
    0.014426282505624435,
    0.0,
    0.0,
    0.0,
    0.0,
];
const BIOR68_REC_HI: [f64; 18] = [
    0.0,
    -0.0019088317364812906,
    -0.0019142861290887667,
    0.016990639867602342,
    0.01193456527972926,
    -0.04973290349094079,
    -0.07726317316720414,
    0.09405920349573646,
    0.4207962846098268,
    -0.8259229974584023,
    0.4207962846098268,
    0.09405920349573646,
    -0.07726317316720414,
    -0.04973290349094079,
    0.01193456527972926,
    0.016990639867602342,
    -0.0019142861290887667,
    -0.0019088317364812906,
];

impl Wavelet {
    /// Every supported wavelet.
    pub const ALL: [Wavelet; 2] = [Wavelet::Haar, Wavelet::Bior68];

    /// The name PyWavelets uses for this wavelet.
    pub fn pywt_name(self) -> &'static str {
        match self {
            Wavelet::Haar => "haar",
            Wavelet::Bior68 => "bior6.8",
        }
    }

    /// The filter bank, exactly as PyWavelets stores it.
    pub fn filter_bank(self) -> FilterBank {
        match self {
            Wavelet::Haar => FilterBank {
                dec_lo: &HAAR_DEC_LO,
                dec_hi: &HAAR_DEC_HI,
                rec_lo: &HAAR_REC_LO,
                rec_hi: &HAAR_REC_HI,
            },
            Wavelet::Bior68 => FilterBank {
                dec_lo: &BIOR68_DEC_LO,
                dec_hi: &BIOR68_DEC_HI,
                rec_lo: &BIOR68_REC_LO,
                rec_hi: &BIOR68_REC_HI,
            },
        }
    }

    /// Filter length `F` including pywt's zero padding taps (`pywt.Wavelet(name).dec_len`):
    /// 2 for Haar, 18 for bior6.8. All four filters have this length.
    pub fn filter_len(self) -> usize {
        self.filter_bank().dec_lo.len()
    }
}

/// Centre and half-width (in taps) of the non-zero part of a filter: for a symmetric or
/// antisymmetric filter the centre is its axis of symmetry.
pub(crate) fn filter_extent(filter: &[f64]) -> (f32, f32) {
    let first = filter.iter().position(|&v| v != 0.0).unwrap_or(0);
    let last = filter.iter().rposition(|&v| v != 0.0).unwrap_or(0);
    (
        (first + last) as f32 / 2.0,
        (last.saturating_sub(first)) as f32 / 2.0,
    )
}
