//! The prepared bench dataset as a [`TrainingSet`]: the normalised coarse volumes for the
//! diffusion, and for the detail decoder the coarse reconstruction one level up (its input)
//! with the normalised detail bands of that level (its target). The statistics are the
//! split's own unless the model being trained brings its own ([`SplitTrainingSet::normalized_by`]:
//! networks that start trained keep seeing their inputs as they were trained on them).

use candle_core::{Device, Tensor};

use super::{TrainBatch, TrainingSet};
use crate::data::dataset::ShapeSplit;
use crate::data::representation::{DETAIL_BANDS, Normalization, coarse_reconstruction};
use crate::model::weights::RepresentationConfig;
use crate::{Error, Result};

/// A split of a prepared dataset, batched for training.
pub struct SplitTrainingSet<'a> {
    split: &'a ShapeSplit,
    representation: RepresentationConfig,
    train_detail: bool,
    coarse_norm: Option<Normalization>,
    fine_norm: Option<Normalization>,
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
            coarse_norm: None,
            fine_norm: None,
        }
    }

    /// Normalises the coarse volumes with `coarse` and the detail targets with `fine` (a
    /// model's statistics) instead of the split's; `None` keeps the split's.
    pub fn normalized_by(
        mut self,
        coarse: Option<Normalization>,
        fine: Option<Normalization>,
    ) -> Self {
        self.coarse_norm = coarse;
        self.fine_norm = fine;
        self
    }
}

impl TrainingSet for SplitTrainingSet<'_> {
    fn len(&self) -> usize {
        self.split.len()
    }

    fn batch(&self, indices: &[usize], device: &Device) -> Result<TrainBatch> {
        let coarse = self.split.coarse_batch_by(
            indices,
            Some(
                self.coarse_norm
                    .as_ref()
                    .unwrap_or(self.split.coarse_norm()),
            ),
            device,
        )?;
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
            let cerr = |e: candle_core::Error| Error::from_candle("training batch", e);
            let input = Tensor::from_vec(input, (indices.len(), 1, 2 * s, 2 * s, 2 * s), device)
                .map_err(cerr)?;
            let fine_norm = match &self.fine_norm {
                Some(norm) => norm,
                None => self.split.fine_norm().first().ok_or_else(|| {
                    Error::Invalid("the split has no detail-band statistics".into())
                })?,
            };
            let target = self
                .split
                .fine_level_batch_by(indices, 0, Some(fine_norm), device)?;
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
