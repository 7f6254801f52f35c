//! The model's representation of one TSDF (DESIGN §3, §5): a multi-level wavelet
//! decomposition split into the volume the diffusion works on and the detail decoder's target.
//!
//! With `L` levels ([`RepresentationConfig::levels`]) of the 3D DWT of an `n^3` TSDF, the
//! level-`l` subbands have edge `s_l` (`s_0 = n`, `s_l = dwt_coeff_len(s_{l-1})`; with
//! periodization `s_l = n / 2^l`):
//!
//! - **coarse** (`[8, s_L, s_L, s_L]`, diffused): channel 0 is the approximation (`'aaa'`),
//!   channels 1..8 the seven level-`L` detail bands in pywt's key order
//!   [`DETAIL_KEYS`](crate::wavelet::DETAIL_KEYS) = `aad, ada, add, daa, dad, dda, ddd`
//!   (character `a` of the key tells whether axis `a`, x/y/z, was low- or highpassed). This is
//!   exactly the information of the level-`L-1` approximation: one inverse step of it gives
//!   the `s_{L-1}^3` coarse reconstruction. For the shipped setting (64^3, bior6.8,
//!   periodization, `L = 2`): `[8, 16, 16, 16]`, the information of the 32^3 reconstruction.
//! - **fine details** (the detail decoder's target): the detail bands of every finer level,
//!   coarsest first (levels `L-1, ..., 1`), each as seven channels in the same key order,
//!   `[7, s_l, s_l, s_l]`, concatenated. For `L = 2` only level 1: `[7, 32, 32, 32]`.
//!
//! [`decode`] inverts [`encode`] exactly (to f32 rounding) when the fine details are given and
//! sets them to zero when they are not. [`Normalization`] holds per-channel mean and standard
//! deviation (over a training split) so that the diffusion works on unit-variance channels.

use candle_core::Tensor;
use serde::{Deserialize, Serialize};

use crate::geometry::Volume;
use crate::wavelet::{self, Array3, Mode, Wavelet, WaveletCoeffs, dwt_coeff_len};
use crate::{Error, Result};

/// How shapes are represented for the model (DESIGN §3).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RepresentationConfig {
    /// TSDF resolution the model works at.
    pub resolution: usize,
    /// TSDF truncation distance.
    pub truncation: f32,
    /// Wavelet of the decomposition.
    pub wavelet: Wavelet,
    /// Boundary mode of the decomposition.
    pub mode: Mode,
    /// Decomposition levels.
    pub levels: usize,
}

impl RepresentationConfig {
    /// The TSDF parameters of this representation at `resolution` (its own, or a document's
    /// exact resolution R): its truncation, the default solid voxelisation.
    pub fn tsdf_params(&self, resolution: usize) -> crate::geometry::tsdf::TsdfParams {
        crate::geometry::tsdf::TsdfParams {
            truncation: self.truncation,
            ..crate::geometry::tsdf::TsdfParams::with_resolution(resolution)
        }
    }
}

impl Default for RepresentationConfig {
    fn default() -> Self {
        Self {
            resolution: 64,
            truncation: 0.1,
            wavelet: Wavelet::Bior68,
            mode: Mode::Periodization,
            levels: 2,
        }
    }
}

/// Channels of the coarse volume: the approximation and the seven coarsest detail bands.
pub const COARSE_CHANNELS: usize = 8;

/// Detail bands per level of a 3D DWT.
pub const DETAIL_BANDS: usize = 7;

/// Sizes of the tensors of a [`RepresentationConfig`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ShapeLayout {
    /// TSDF edge (`s_0`).
    pub resolution: usize,
    /// Edge of the coarse volume (`s_L`).
    pub coarse_size: usize,
    /// Edge of each finer level's detail bands, coarsest first (`s_{L-1}, ..., s_1`).
    pub fine_sizes: Vec<usize>,
}

impl ShapeLayout {
    /// The layout of `cfg`; fails for zero levels or a resolution under 2.
    pub fn new(cfg: &RepresentationConfig) -> Result<Self> {
        if cfg.levels == 0 || cfg.levels > wavelet::MAX_LEVELS {
            return Err(Error::Invalid(format!(
                "the representation needs 1 to {} wavelet levels, got {}",
                wavelet::MAX_LEVELS,
                cfg.levels
            )));
        }
        if cfg.resolution < 2 {
            return Err(Error::Invalid(format!(
                "representation resolution {} is too small",
                cfg.resolution
            )));
        }
        // sizes[l] = s_l.
        let mut sizes = vec![cfg.resolution];
        for l in 0..cfg.levels {
            sizes.push(dwt_coeff_len(sizes[l], cfg.wavelet, cfg.mode));
        }
        let coarse_size = sizes[cfg.levels];
        let fine_sizes = (1..cfg.levels).rev().map(|l| sizes[l]).collect();
        Ok(Self {
            resolution: cfg.resolution,
            coarse_size,
            fine_sizes,
        })
    }

    /// Values per coarse channel (`s_L^3`).
    pub fn coarse_channel_len(&self) -> usize {
        self.coarse_size.pow(3)
    }

    /// Values of the coarse volume (`8 s_L^3`).
    pub fn coarse_len(&self) -> usize {
        COARSE_CHANNELS * self.coarse_channel_len()
    }

    /// Shape of the coarse volume, `[8, s_L, s_L, s_L]`.
    pub fn coarse_shape(&self) -> [usize; 4] {
        let s = self.coarse_size;
        [COARSE_CHANNELS, s, s, s]
    }

    /// Number of finer levels (`L - 1`).
    pub fn fine_levels(&self) -> usize {
        self.fine_sizes.len()
    }

    /// Shape of finer level `k` (0 = level `L-1`), `[7, s, s, s]`.
    pub fn fine_shape(&self, k: usize) -> Option<[usize; 4]> {
        self.fine_sizes.get(k).map(|&s| [DETAIL_BANDS, s, s, s])
    }

    /// Range of finer level `k` (0 = level `L-1`) inside the fine-detail vector.
    pub fn fine_range(&self, k: usize) -> Option<std::ops::Range<usize>> {
        let start: usize = self.fine_sizes[..k.min(self.fine_sizes.len())]
            .iter()
            .map(|s| DETAIL_BANDS * s.pow(3))
            .sum();
        let s = self.fine_sizes.get(k)?;
        Some(start..start + DETAIL_BANDS * s.pow(3))
    }

    /// Values of all fine details together.
    pub fn fine_len(&self) -> usize {
        self.fine_sizes
            .iter()
            .map(|s| DETAIL_BANDS * s.pow(3))
            .sum()
    }

    /// Shapes the inverse transform reconstructs per level, coarsest first (`s_{L-1}, ..., s_0`),
    /// as [`WaveletCoeffs::shapes`] records them.
    fn level_shapes(&self) -> Vec<[usize; 3]> {
        self.fine_sizes
            .iter()
            .copied()
            .chain(std::iter::once(self.resolution))
            .map(|s| [s; 3])
            .collect()
    }
}

/// One shape in the model's representation (see the module docs for the layouts).
#[derive(Clone, Debug, PartialEq)]
pub struct ShapeTensors {
    /// The diffused volume, `[8, s_L, s_L, s_L]` flattened channel-major.
    pub coarse: Vec<f32>,
    /// The finer levels' detail bands, coarsest level first, each `[7, s, s, s]`
    /// (`[7, 32, 32, 32]` for the default config).
    pub fine_details: Vec<f32>,
}

/// Splits a TSDF into its coarse volume and fine details.
///
/// Fails with [`Error::Invalid`] if `volume` is not `cfg.resolution^3` or `cfg` is unusable.
pub fn encode(volume: &Volume, cfg: &RepresentationConfig) -> Result<ShapeTensors> {
    let layout = ShapeLayout::new(cfg)?;
    if volume.n != cfg.resolution || volume.data.len() != volume.n.pow(3) {
        return Err(Error::Invalid(format!(
            "cannot encode a {}^3 volume ({} values) with a {}^3 representation",
            volume.n,
            volume.data.len(),
            cfg.resolution
        )));
    }
    let c = wavelet::wavedec3(&Array3::from(volume), cfg.wavelet, cfg.mode, cfg.levels)?;
    let mut coarse = Vec::with_capacity(layout.coarse_len());
    coarse.extend_from_slice(&c.approx.data);
    for band in &c.details[0] {
        coarse.extend_from_slice(&band.data);
    }
    let mut fine_details = Vec::with_capacity(layout.fine_len());
    for level in &c.details[1..] {
        for band in level {
            fine_details.extend_from_slice(&band.data);
        }
    }
    debug_assert_eq!(coarse.len(), layout.coarse_len());
    debug_assert_eq!(fine_details.len(), layout.fine_len());
    Ok(ShapeTensors {
        coarse,
        fine_details,
    })
}

/// Rebuilds the TSDF from a coarse volume and, if given, the fine details (`None` sets every
/// finer detail coefficient to zero).
///
/// Fails with [`Error::Invalid`] if a slice does not have the layout's length.
pub fn decode(
    coarse: &[f32],
    fine_details: Option<&[f32]>,
    cfg: &RepresentationConfig,
) -> Result<Volume> {
    let layout = ShapeLayout::new(cfg)?;
    if coarse.len() != layout.coarse_len() {
        return Err(Error::Invalid(format!(
            "coarse volume has {} values, the representation needs {} ({:?})",
            coarse.len(),
            layout.coarse_len(),
            layout.coarse_shape()
        )));
    }
    if let Some(fine) = fine_details
        && fine.len() != layout.fine_len()
    {
        return Err(Error::Invalid(format!(
            "fine details have {} values, the representation needs {}",
            fine.len(),
            layout.fine_len()
        )));
    }
    let cs = layout.coarse_size;
    let channel = layout.coarse_channel_len();
    let band = |data: &[f32], s: usize| Array3 {
        shape: [s; 3],
        data: data.to_vec(),
    };
    let approx = band(&coarse[..channel], cs);
    let mut details = Vec::with_capacity(cfg.levels);
    details.push(std::array::from_fn(|b| {
        band(&coarse[(b + 1) * channel..(b + 2) * channel], cs)
    }));
    for (k, &s) in layout.fine_sizes.iter().enumerate() {
        let level: [Array3; DETAIL_BANDS] = match fine_details {
            Some(fine) => {
                let range = layout.fine_range(k).unwrap_or_default();
                let data = &fine[range];
                let n = s.pow(3);
                std::array::from_fn(|b| band(&data[b * n..(b + 1) * n], s))
            }
            None => std::array::from_fn(|_| Array3::zeros([s; 3])),
        };
        details.push(level);
    }
    let coeffs = WaveletCoeffs {
        wavelet: cfg.wavelet,
        mode: cfg.mode,
        approx,
        details,
        shapes: layout.level_shapes(),
    };
    Volume::try_from(wavelet::waverec3(&coeffs)?)
}

impl ShapeTensors {
    /// [`decode`] of these tensors, with or without the fine details.
    pub fn decode(&self, keep_fine: bool, cfg: &RepresentationConfig) -> Result<Volume> {
        decode(
            &self.coarse,
            keep_fine.then_some(self.fine_details.as_slice()),
            cfg,
        )
    }
}

/// The volume mirrored along x (cell `(i, j, k)` takes the value of `(n - 1 - i, j, k)`), i.e.
/// the shape reflected through the plane `x = 0` of the canonical frame.
pub fn mirror_x(volume: &Volume) -> Volume {
    volume.mirrored(0)
}

/// Per-channel mean and standard deviation: `normalized = (raw - mean) / std`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Normalization {
    /// Mean of each channel.
    pub mean: Vec<f32>,
    /// Standard deviation of each channel (never zero: constant channels get 1).
    pub std: Vec<f32>,
}

impl Normalization {
    /// The identity transform on `channels` channels (mean 0, std 1).
    pub fn identity(channels: usize) -> Self {
        Self {
            mean: vec![0.0; channels],
            std: vec![1.0; channels],
        }
    }

    /// Number of channels.
    pub fn channels(&self) -> usize {
        self.mean.len()
    }

    fn check(&self, len: usize, channel_len: usize) -> Result<()> {
        let c = self.channels();
        if c == 0 || self.std.len() != c || channel_len == 0 || !len.is_multiple_of(c * channel_len)
        {
            return Err(Error::Invalid(format!(
                "cannot apply a {c}-channel normalisation ({} std values) to {len} values \
                 with {channel_len} values per channel",
                self.std.len()
            )));
        }
        Ok(())
    }

    /// Normalises `data` in place: samples `[.., C, channel_len]` flattened (any number of
    /// whole samples). Fails with [`Error::Invalid`] if the length does not fit.
    pub fn normalize(&self, data: &mut [f32], channel_len: usize) -> Result<()> {
        self.check(data.len(), channel_len)?;
        let c = self.channels();
        for (k, chunk) in data.chunks_mut(channel_len).enumerate() {
            let (m, s) = (self.mean[k % c], self.std[k % c]);
            chunk.iter_mut().for_each(|v| *v = (*v - m) / s);
        }
        Ok(())
    }

    /// Inverse of [`Normalization::normalize`].
    pub fn denormalize(&self, data: &mut [f32], channel_len: usize) -> Result<()> {
        self.check(data.len(), channel_len)?;
        let c = self.channels();
        for (k, chunk) in data.chunks_mut(channel_len).enumerate() {
            let (m, s) = (self.mean[k % c], self.std[k % c]);
            chunk.iter_mut().for_each(|v| *v = *v * s + m);
        }
        Ok(())
    }

    /// Mean and std as tensors of shape `[1, C, 1, ..]` matching a rank-`rank` batch.
    fn tensors(&self, rank: usize, x: &Tensor) -> candle_core::Result<(Tensor, Tensor)> {
        let mut shape = vec![1usize; rank];
        if rank < 2 {
            return Err(candle_core::Error::Msg(format!(
                "normalisation needs a [batch, channels, ..] tensor, got rank {rank}"
            )));
        }
        shape[1] = self.channels();
        let mean =
            Tensor::from_slice(&self.mean, shape.as_slice(), x.device())?.to_dtype(x.dtype())?;
        let std =
            Tensor::from_slice(&self.std, shape.as_slice(), x.device())?.to_dtype(x.dtype())?;
        Ok((mean, std))
    }

    /// Normalises a `[batch, C, ..]` tensor.
    pub fn normalize_tensor(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let (mean, std) = self.tensors(x.rank(), x)?;
        x.broadcast_sub(&mean)?.broadcast_div(&std)
    }

    /// Inverse of [`Normalization::normalize_tensor`].
    pub fn denormalize_tensor(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let (mean, std) = self.tensors(x.rank(), x)?;
        x.broadcast_mul(&std)?.broadcast_add(&mean)
    }
}

/// Running per-channel statistics (count, mean, sum of squared deviations), mergeable across
/// threads (Chan et al.'s parallel variance), accumulated in f64.
#[derive(Clone, Debug, PartialEq)]
pub struct ChannelStats {
    count: Vec<f64>,
    mean: Vec<f64>,
    m2: Vec<f64>,
}

impl ChannelStats {
    /// Empty statistics over `channels` channels.
    pub fn new(channels: usize) -> Self {
        Self {
            count: vec![0.0; channels],
            mean: vec![0.0; channels],
            m2: vec![0.0; channels],
        }
    }

    /// Adds one sample `[C, channel_len]` (its length must be a multiple of the channel count).
    pub fn add_sample(&mut self, sample: &[f32]) {
        let c = self.count.len();
        if c == 0 || sample.is_empty() || !sample.len().is_multiple_of(c) {
            return;
        }
        let channel_len = sample.len() / c;
        for (k, chunk) in sample.chunks(channel_len).enumerate() {
            let n = chunk.len() as f64;
            let mean = chunk.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
            let m2 = chunk
                .iter()
                .map(|&v| (f64::from(v) - mean).powi(2))
                .sum::<f64>();
            self.merge_channel(k, n, mean, m2);
        }
    }

    fn merge_channel(&mut self, k: usize, n: f64, mean: f64, m2: f64) {
        let na = self.count[k];
        let total = na + n;
        if total == 0.0 {
            return;
        }
        let delta = mean - self.mean[k];
        self.mean[k] += delta * n / total;
        self.m2[k] += m2 + delta * delta * na * n / total;
        self.count[k] = total;
    }

    /// Adds everything `other` has seen (same channel count).
    pub fn merge(mut self, other: &ChannelStats) -> Self {
        for k in 0..self.count.len().min(other.count.len()) {
            self.merge_channel(k, other.count[k], other.mean[k], other.m2[k]);
        }
        self
    }

    /// Mean and (population) standard deviation per channel; a channel with no spread (or no
    /// data) gets std 1 so normalising never divides by zero.
    pub fn finish(&self) -> Normalization {
        let mean = self.mean.iter().map(|&m| m as f32).collect();
        let std = self
            .m2
            .iter()
            .zip(&self.count)
            .map(|(&m2, &n)| {
                let s = if n > 0.0 { (m2 / n).sqrt() } else { 0.0 };
                if s > 1e-8 { s as f32 } else { 1.0 }
            })
            .collect();
        Normalization { mean, std }
    }
}

/// Scale of the detail decoder's input: the coarse reconstruction one level up carries the
/// TSDF times `2^(3/2)` per level of the orthogonal-ish transform, clamped at the truncation.
pub fn detail_input_scale(cfg: &RepresentationConfig) -> f32 {
    let gain = 2f32.powf(1.5 * (cfg.levels.saturating_sub(1)) as f32);
    1.0 / (cfg.truncation * gain)
}

/// The coarse reconstruction one level finer than the diffused volume, from the raw (not
/// normalised) coarse channels of one shape (`[8, s, s, s]`): `[2s]^3` values, scaled by
/// [`detail_input_scale`].
pub fn coarse_reconstruction(
    raw: &[f32],
    s: usize,
    cfg: &RepresentationConfig,
) -> Result<Vec<f32>> {
    let cl = s * s * s;
    if raw.len() != COARSE_CHANNELS * cl {
        return Err(Error::Invalid(format!(
            "coarse volume has {} values, expected {}",
            raw.len(),
            COARSE_CHANNELS * cl
        )));
    }
    let band = |k: usize| crate::wavelet::Array3 {
        shape: [s; 3],
        data: raw[k * cl..(k + 1) * cl].to_vec(),
    };
    let coeffs = crate::wavelet::Coeffs1 {
        approx: band(0),
        details: std::array::from_fn(|k| band(k + 1)),
        shape: [2 * s; 3],
    };
    let rec = crate::wavelet::idwt3(&coeffs, cfg.wavelet, cfg.mode)?;
    let scale = detail_input_scale(cfg);
    Ok(rec.data.into_iter().map(|v| v * scale).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::test_data_dir;
    use crate::geometry::{binvox, tsdf};
    use crate::wavelet::{Mode, Wavelet};

    fn smooth_volume(n: usize) -> Volume {
        let proto = Volume::filled(n, 0.0);
        Volume::from_fn(n, |i, j, k| {
            let p = proto.cell_center(i, j, k);
            let d = (p - glam::Vec3::new(0.1, -0.05, 0.2)).length() - 0.5
                + 0.05 * (7.0 * p.x).sin() * (5.0 * p.z).cos();
            d.clamp(-0.1, 0.1)
        })
    }

    #[test]
    fn layout_of_the_default_config() {
        let l = ShapeLayout::new(&RepresentationConfig::default()).unwrap();
        assert_eq!(l.coarse_shape(), [8, 16, 16, 16]);
        assert_eq!(l.fine_shape(0), Some([7, 32, 32, 32]));
        assert_eq!(l.fine_shape(1), None);
        assert_eq!(l.fine_len(), 7 * 32 * 32 * 32);
        assert_eq!(l.level_shapes(), vec![[32; 3], [64; 3]]);
        let l3 = ShapeLayout::new(&RepresentationConfig {
            levels: 3,
            ..RepresentationConfig::default()
        })
        .unwrap();
        assert_eq!(l3.coarse_shape(), [8, 8, 8, 8]);
        assert_eq!(l3.fine_sizes, vec![16, 32]);
        assert_eq!(l3.fine_range(1), Some(7 * 16usize.pow(3)..l3.fine_len()));
        let bad = RepresentationConfig {
            levels: 0,
            ..RepresentationConfig::default()
        };
        assert!(ShapeLayout::new(&bad).is_err());
    }

    #[test]
    fn encode_decode_round_trip_and_dropped_details() {
        for cfg in [
            RepresentationConfig::default(),
            RepresentationConfig {
                resolution: 32,
                levels: 3,
                ..RepresentationConfig::default()
            },
            RepresentationConfig {
                resolution: 32,
                levels: 1,
                wavelet: Wavelet::Haar,
                ..RepresentationConfig::default()
            },
            RepresentationConfig {
                resolution: 32,
                mode: Mode::Zero,
                ..RepresentationConfig::default()
            },
        ] {
            let v = smooth_volume(cfg.resolution);
            let t = encode(&v, &cfg).unwrap();
            let layout = ShapeLayout::new(&cfg).unwrap();
            assert_eq!(t.coarse.len(), layout.coarse_len());
            assert_eq!(t.fine_details.len(), layout.fine_len());
            let full = t.decode(true, &cfg).unwrap();
            let err = Array3::from(&full).max_abs_diff(&Array3::from(&v));
            assert!(err < 1e-4, "{cfg:?}: round trip error {err}");

            // Dropped details equal a manual wavedec3 / zero finer levels / waverec3.
            let mut c =
                wavelet::wavedec3(&Array3::from(&v), cfg.wavelet, cfg.mode, cfg.levels).unwrap();
            for level in &mut c.details[1..] {
                for band in level.iter_mut() {
                    band.data.fill(0.0);
                }
            }
            let manual = wavelet::waverec3(&c).unwrap();
            let coarse_only = t.decode(false, &cfg).unwrap();
            let err = Array3::from(&coarse_only).max_abs_diff(&manual);
            assert!(err < 1e-6, "{cfg:?}: dropped-detail error {err}");

            // And equal the one-level-shallower approximation's reconstruction.
            if cfg.levels >= 2 && cfg.mode == Mode::Periodization {
                let mut c1 =
                    wavelet::wavedec3(&Array3::from(&v), cfg.wavelet, cfg.mode, cfg.levels - 1)
                        .unwrap();
                c1.zero_details();
                let err = Array3::from(&coarse_only).max_abs_diff(&wavelet::waverec3(&c1).unwrap());
                assert!(err < 1e-4, "{cfg:?}: vs shallower approximation {err}");
            }
        }
        let cfg = RepresentationConfig::default();
        assert!(encode(&Volume::filled(32, 0.1), &cfg).is_err());
        assert!(decode(&[0.0; 10], None, &cfg).is_err());
        let t = encode(&smooth_volume(64), &cfg).unwrap();
        assert!(decode(&t.coarse, Some(&t.fine_details[1..]), &cfg).is_err());
    }

    #[test]
    fn mirror_commutes_with_voxel_tsdf() {
        // An asymmetric solid: mirroring the TSDF equals the TSDF of the mirrored voxels.
        let dim = 24;
        let mut grid = binvox::VoxelGrid::new([dim; 3], glam::Vec3::new(0.3, -1.0, 2.0), 1.7);
        for x in 2..20 {
            for y in 1..(3 + x / 2) {
                for z in 4..(8 + x % 5) {
                    grid.set(x, y, z, true);
                }
            }
        }
        let mut mirrored = grid.clone();
        for x in 0..dim {
            for y in 0..dim {
                for z in 0..dim {
                    mirrored.set(dim - 1 - x, y, z, grid.get(x, y, z));
                }
            }
        }
        let params = tsdf::TsdfParams::with_resolution(32);
        let tsdf_of = |g: &binvox::VoxelGrid| {
            let frame = tsdf::voxel_frame(g).unwrap();
            tsdf::tsdf_from_voxels(g, &frame, &params).unwrap()
        };
        let a = mirror_x(&tsdf_of(&grid));
        let b = tsdf_of(&mirrored);
        let err = Array3::from(&a).max_abs_diff(&Array3::from(&b));
        assert!(err < 1e-5, "mirror error {err}");
        assert_eq!(mirror_x(&a), tsdf_of(&grid));
    }

    #[test]
    fn normalization_round_trip_and_stats() {
        let mut stats = ChannelStats::new(2);
        let a = [1.0f32, 3.0, 10.0, 10.0];
        let b = [5.0f32, 7.0, 10.0, 10.0];
        stats.add_sample(&a);
        let mut other = ChannelStats::new(2);
        other.add_sample(&b);
        let norm = stats.merge(&other).finish();
        assert!((norm.mean[0] - 4.0).abs() < 1e-6 && (norm.mean[1] - 10.0).abs() < 1e-6);
        assert!((norm.std[0] - 5f32.sqrt()).abs() < 1e-6, "{norm:?}");
        assert_eq!(norm.std[1], 1.0);
        let mut data = [a, b].concat();
        norm.normalize(&mut data, 2).unwrap();
        assert!((data[0] + 3.0 / 5f32.sqrt()).abs() < 1e-6);
        norm.denormalize(&mut data, 2).unwrap();
        assert!(
            data.iter()
                .zip([a, b].concat())
                .all(|(x, y)| (x - y).abs() < 1e-5)
        );
        assert!(norm.normalize(&mut data[..3], 2).is_err());

        let dev = candle_core::Device::Cpu;
        let x = Tensor::from_slice(&[a, b].concat(), (2, 2, 2), &dev).unwrap();
        let y = norm.normalize_tensor(&x).unwrap();
        let mut expect = [a, b].concat();
        norm.normalize(&mut expect, 2).unwrap();
        let got: Vec<f32> = y.flatten_all().unwrap().to_vec1().unwrap();
        assert!(got.iter().zip(&expect).all(|(x, y)| (x - y).abs() < 1e-6));
        let back: Vec<f32> = norm
            .denormalize_tensor(&y)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        assert!(
            back.iter()
                .zip([a, b].concat())
                .all(|(x, y)| (x - y).abs() < 1e-5)
        );
    }

    #[test]
    #[cfg_attr(not(shared_data), ignore = "needs ../shared/data")]
    fn coarse_only_iou_on_real_benches() {
        let Some(dir) = test_data_dir("shapenet-bench") else {
            return;
        };
        let mut files: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|e| e == "binvox"))
            .collect();
        files.sort();
        let cfg = RepresentationConfig::default();
        let params = tsdf::TsdfParams {
            resolution: cfg.resolution,
            truncation: cfg.truncation,
            solid_resolution: None,
        };
        // What the plain `v < 0` test would give: exact surface zeros decoded as +-1e-7 flip.
        let plain_iou = |a: &Volume, b: &Volume| {
            let shift = |v: &Volume| Volume {
                n: v.n,
                data: v
                    .data
                    .iter()
                    .map(|x| x - crate::measure::SURFACE_TOLERANCE)
                    .collect(),
            };
            crate::measure::iou(&shift(a), &shift(b))
        };
        let (mut iou_coarse, mut iou_full, mut iou_full_plain) = (0.0, 0.0, 0.0);
        let (mut zeros, mut worst) = (0usize, 0.0f32);
        let count = 20.min(files.len());
        for path in &files[..count] {
            let grid = binvox::read_binvox(path).unwrap();
            let frame = tsdf::voxel_frame(&grid).unwrap();
            let v = tsdf::tsdf_from_voxels(&grid, &frame, &params).unwrap();
            zeros += v.data.iter().filter(|&&x| x == 0.0).count();
            let t = encode(&v, &cfg).unwrap();
            let full = t.decode(true, &cfg).unwrap();
            worst = worst.max(Array3::from(&full).max_abs_diff(&Array3::from(&v)));
            iou_coarse += crate::measure::iou(&v, &t.decode(false, &cfg).unwrap());
            iou_full += crate::measure::iou(&v, &full);
            iou_full_plain += plain_iou(&v, &full);
        }
        let n = count as f64;
        let (iou_coarse, iou_full, iou_full_plain) =
            (iou_coarse / n, iou_full / n, iou_full_plain / n);
        println!(
            "{count} benches: occupancy IoU of decode(coarse, None) {iou_coarse:.3}, \
             decode(coarse, fine) {iou_full:.4} (plain v < 0: {iou_full_plain:.4}; {:.0} exact \
             zeros per TSDF; max round-trip error {worst:.2e})",
            zeros as f64 / n
        );
        assert!(worst < 1e-4, "{worst}");
        assert!(iou_full > 0.999, "{iou_full}");
        assert!(
            iou_full_plain <= iou_full,
            "the tolerance only removes near-zero noise"
        );
        assert!((0.6..0.85).contains(&iou_coarse), "{iou_coarse}");
    }
}
