//! The prepared bench dataset as a [`TrainingSet`]: the normalised coarse volumes for the
//! diffusion, and for the detail decoder the coarse reconstruction one level up (its input)
//! with the normalised detail bands of that level (its target).

use candle_core::{Device, Tensor};

use super::{TrainBatch, TrainingSet};
use crate::data::dataset::ShapeSplit;
use crate::data::representation::{COARSE_CHANNELS, DETAIL_BANDS};
use crate::model::weights::RepresentationConfig;
use crate::wavelet::{Array3, Coeffs1, idwt3};
use crate::{Error, Result};

/// A split of a prepared dataset, batched for training.
pub struct SplitTrainingSet<'a> {
    split: &'a ShapeSplit,
    representation: RepresentationConfig,
    train_detail: bool,
}

impl<'a> SplitTrainingSet<'a> {
    /// Batches of `split`; `train_detail` adds the detail decoder's input and target.
    pub fn new(
        split: &'a ShapeSplit,
        representation: RepresentationConfig,
        train_detail: bool,
    ) -> Self {
        Self {
            split,
            representation,
            train_detail,
        }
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
    let band = |k: usize| Array3 {
        shape: [s; 3],
        data: raw[k * cl..(k + 1) * cl].to_vec(),
    };
    let coeffs = Coeffs1 {
        approx: band(0),
        details: std::array::from_fn(|k| band(k + 1)),
        shape: [2 * s; 3],
    };
    let rec = idwt3(&coeffs, cfg.wavelet, cfg.mode)?;
    let scale = detail_input_scale(cfg);
    Ok(rec.data.into_iter().map(|v| v * scale).collect())
}

impl TrainingSet for SplitTrainingSet<'_> {
    fn len(&self) -> usize {
        self.split.len()
    }

    fn batch(&self, indices: &[usize], device: &Device) -> Result<TrainBatch> {
        let coarse = self.split.batch(indices, device)?;
        let detail = if self.train_detail {
            let s = self.split.layout().coarse_size;
            let mut input = Vec::with_capacity(indices.len() * 8 * s * s * s);
            for &i in indices {
                input.extend(coarse_reconstruction(
                    self.split.coarse(i),
                    s,
                    &self.representation,
                )?);
            }
            let cerr = |e: candle_core::Error| Error::Invalid(format!("training batch: {e}"));
            let input = Tensor::from_vec(input, (indices.len(), 1, 2 * s, 2 * s, 2 * s), device)
                .map_err(cerr)?;
            let target = self.split.fine_batch(indices, device)?;
            if target.dims()[1] != DETAIL_BANDS || target.dims()[2] != 2 * s {
                return Err(Error::Invalid(format!(
                    "detail target has shape {:?}, expected [b, 7, {}, ..]",
                    target.dims(),
                    2 * s
                )));
            }
            Some((input, target))
        } else {
            None
        };
        Ok(TrainBatch { coarse, detail })
    }
}
