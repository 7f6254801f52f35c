//! A shape model's decode as candle tensor operations, differentiable in the coarse volume:
//! [`TensorDecoder`] (the coarse level's inverse DWT, the detail decoder, the finest level's
//! inverse DWT: [`ShapeModel::decode`] without leaving the tensors), and the surface weighting
//! of a TSDF error that the detail decoder trains on and the coarse fit minimises.

use candle_core::{DType, Device, Module, Tensor};

use super::weights::ShapeModel;
use crate::data::representation::{DETAIL_BANDS, ShapeLayout, detail_input_scale};
use crate::wavelet::TensorIdwt;
use crate::{Error, Result};

fn cerr(e: candle_core::Error) -> Error {
    Error::from_candle("tensor decode", e)
}

/// How much more a cell within one cell of the true surface counts in a TSDF error.
pub const SURFACE_WEIGHT: f64 = 10.0;

/// The weight of each cell of a true TSDF `truth` (any shape): [`SURFACE_WEIGHT`] where the
/// surface is within `cell` (the cells that decide the occupancy), 1 elsewhere.
pub fn surface_weights(truth: &Tensor, cell: f64) -> candle_core::Result<Tensor> {
    let near = truth.abs()?.lt(cell)?.to_dtype(DType::F32)?;
    (near * (SURFACE_WEIGHT - 1.0))? + 1.0
}

/// The decode x0 -> TSDF as tensor operations (differentiable in x0), for models with one
/// predicted detail level (two wavelet levels: the diffused volume and the decoder's bands).
pub struct TensorDecoder {
    coarse_idwt: TensorIdwt,
    fine_idwt: TensorIdwt,
    coarse_mean: Tensor,
    coarse_std: Tensor,
    fine_mean: Tensor,
    fine_std: Tensor,
    input_scale: f64,
}

impl TensorDecoder {
    /// The decode of `model`'s representation on `device`.
    pub fn new(model: &ShapeModel, device: &Device) -> Result<Self> {
        let rep = &model.config.representation;
        let layout = ShapeLayout::new(rep)?;
        if rep.levels != 2 || layout.fine_levels() != 1 {
            return Err(Error::Invalid(format!(
                "fitting the coarse volume needs a two-level representation (the model has {} levels)",
                rep.levels
            )));
        }
        let coarse_norm =
            model.config.coarse_norm.as_ref().ok_or_else(|| {
                Error::Invalid("the model config has no coarse normalisation".into())
            })?;
        let fine_norm = model.config.fine_norm.first().ok_or_else(|| {
            Error::Invalid("the model config has no detail-band normalisation".into())
        })?;
        if fine_norm.channels() != DETAIL_BANDS {
            return Err(Error::Invalid(format!(
                "the detail bands' normalisation has {} channels, the decode needs {DETAIL_BANDS}",
                fine_norm.channels()
            )));
        }
        let per_channel =
            |v: &[f32]| Tensor::from_slice(v, (1, v.len(), 1, 1, 1), device).map_err(cerr);
        let n = rep.resolution;
        Ok(Self {
            coarse_idwt: TensorIdwt::new(2 * layout.coarse_size, rep.wavelet, rep.mode, device)
                .map_err(cerr)?,
            fine_idwt: TensorIdwt::new(n, rep.wavelet, rep.mode, device).map_err(cerr)?,
            coarse_mean: per_channel(&coarse_norm.mean)?,
            coarse_std: per_channel(&coarse_norm.std)?,
            fine_mean: per_channel(&fine_norm.mean)?,
            fine_std: per_channel(&fine_norm.std)?,
            input_scale: f64::from(detail_input_scale(rep)),
        })
    }

    /// The TSDF `[b, n, n, n]` of normalised coarse volumes `x0` (`[b, 8, s, s, s]`) through
    /// `model`'s detail decoder: [`ShapeModel::decode`] as tensors.
    pub fn decode(&self, model: &ShapeModel, x0: &Tensor) -> candle_core::Result<Tensor> {
        let raw = x0
            .broadcast_mul(&self.coarse_std)?
            .broadcast_add(&self.coarse_mean)?;
        let approx = self.coarse_idwt.forward(&raw)?.unsqueeze(1)?; // [b, 1, 2s, 2s, 2s]
        let bands = model.detail.forward(&(&approx * self.input_scale)?)?;
        let bands = bands
            .broadcast_mul(&self.fine_std)?
            .broadcast_add(&self.fine_mean)?;
        self.fine_idwt.forward(&Tensor::cat(&[&approx, &bands], 1)?)
    }
}
