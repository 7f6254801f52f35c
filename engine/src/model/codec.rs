//! A shape model as a codec between TSDF volumes and its spaces: a volume -> its normalised
//! coarse wavelet volume x0 and its code z (encoder), and a (denoised) x0 -> a full-resolution
//! TSDF (the detail decoder adds the next finer level, the inverse DWT does the rest).

use candle_core::{Device, Module, Tensor};

use super::weights::ShapeModel;
use crate::data::representation::{
    self, DETAIL_BANDS, Normalization, ShapeLayout, coarse_reconstruction,
};
use crate::geometry::Volume;
use crate::{Error, Result};

fn cerr(e: candle_core::Error) -> Error {
    Error::from_candle("shape model", e)
}

impl ShapeModel {
    fn coarse_norm(&self) -> Result<&Normalization> {
        self.config
            .coarse_norm
            .as_ref()
            .ok_or_else(|| Error::Invalid("the model config has no coarse normalisation".into()))
    }

    /// The normalised coarse volume x0 (`[1, 8, s, s, s]`) of a TSDF at the model's resolution.
    pub fn coarse_of(&self, volume: &Volume, device: &Device) -> Result<Tensor> {
        let rep = &self.config.representation;
        let layout = ShapeLayout::new(rep)?;
        let mut coarse = representation::encode(volume, rep)?.coarse;
        self.coarse_norm()?
            .normalize(&mut coarse, layout.coarse_channel_len())?;
        let [c, s, _, _] = layout.coarse_shape();
        Tensor::from_vec(coarse, (1, c, s, s, s), device).map_err(cerr)
    }

    /// The normalised coarse volume x0 (`[1, 8, s, s, s]`) of a raw (unnormalised) coarse
    /// volume, e.g. a dataset record's, with the model's own normalisation.
    pub fn x0_from_raw(&self, raw_coarse: &[f32], device: &Device) -> Result<Tensor> {
        let layout = ShapeLayout::new(&self.config.representation)?;
        if raw_coarse.len() != layout.coarse_len() {
            return Err(Error::Invalid(format!(
                "coarse volume has {} values, the model needs {}",
                raw_coarse.len(),
                layout.coarse_len()
            )));
        }
        let mut coarse = raw_coarse.to_vec();
        self.coarse_norm()?
            .normalize(&mut coarse, layout.coarse_channel_len())?;
        let [c, s, _, _] = layout.coarse_shape();
        Tensor::from_vec(coarse, (1, c, s, s, s), device).map_err(cerr)
    }

    /// How much shape a normalised coarse volume `x0` holds: its mean squared distance from
    /// the coarse volume of an empty TSDF (every sample at the truncation, outside), in the
    /// model's normalised units. The scale the denoising error is judged in
    /// ([`crate::edit::model_fit::ModelFit::relative_error`]): a small, smooth shape is easy to
    /// denoise whatever the model knows.
    pub fn shape_energy(&self, x0: &Tensor) -> Result<f64> {
        let rep = &self.config.representation;
        let empty = Volume::filled(rep.resolution, rep.truncation);
        let empty = self.coarse_of(&empty, x0.device())?;
        let energy = (x0 - empty)
            .and_then(|d| d.sqr())
            .and_then(|d| d.mean_all())
            .and_then(|d| d.to_scalar::<f32>())
            .map_err(cerr)?;
        Ok(f64::from(energy))
    }

    /// The code z (`[1, z_dim]`) of a normalised coarse volume.
    pub fn encode(&self, x0: &Tensor) -> Result<Tensor> {
        self.encoder.forward(x0).map_err(cerr)
    }

    /// The full-resolution TSDF of a normalised coarse volume `[1, 8, s, s, s]`.
    pub fn decode(&self, x0: &Tensor) -> Result<Volume> {
        let rep = &self.config.representation;
        let layout = ShapeLayout::new(rep)?;
        let raw = self
            .coarse_norm()?
            .denormalize_tensor(x0)
            .and_then(|t| t.flatten_all())
            .and_then(|t| t.to_vec1::<f32>())
            .map_err(cerr)?;
        if raw.len() != layout.coarse_len() {
            return Err(Error::Invalid(format!(
                "coarse volume has {} values, the model needs {}",
                raw.len(),
                layout.coarse_len()
            )));
        }
        let s = layout.coarse_size;
        let mut fine = vec![0.0f32; layout.fine_len()];
        if let (Some(range), Some(norm)) = (layout.fine_range(0), self.config.fine_norm.first()) {
            let input = coarse_reconstruction(&raw, s, rep)?;
            let input =
                Tensor::from_vec(input, (1, 1, 2 * s, 2 * s, 2 * s), x0.device()).map_err(cerr)?;
            let predicted = self.detail.forward(&input).map_err(cerr)?;
            let mut bands = predicted
                .flatten_all()
                .and_then(|t| t.to_vec1::<f32>())
                .map_err(cerr)?;
            if bands.len() != range.len() || predicted.dims()[1] != DETAIL_BANDS {
                return Err(Error::Invalid(format!(
                    "detail decoder gave {:?}, the representation needs {} values",
                    predicted.dims(),
                    range.len()
                )));
            }
            norm.denormalize(&mut bands, (2 * s).pow(3))?;
            fine[range].copy_from_slice(&bands);
        }
        representation::decode(&raw, Some(&fine), rep)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::primitives;
    use crate::model::weights::ModelConfig;
    use candle_core::DType;
    use candle_nn::{VarBuilder, VarMap};

    #[test]
    fn coarse_round_trip_and_decode_shapes() {
        let dev = Device::Cpu;
        let cfg = ModelConfig {
            coarse_norm: Some(Normalization::identity(8)),
            fine_norm: vec![Normalization::identity(7)],
            ..ModelConfig::default()
        };
        let varmap = VarMap::new();
        let model =
            ShapeModel::from_var_builder(VarBuilder::from_varmap(&varmap, DType::F32, &dev), cfg)
                .expect("builds");
        let proto = Volume::filled(64, 0.0);
        let sphere = Volume::from_fn(64, |i, j, k| {
            primitives::sphere_sdf(proto.cell_center(i, j, k), glam::Vec3::ZERO, 0.5)
                .clamp(-0.1, 0.1)
        });
        let x0 = model.coarse_of(&sphere, &dev).expect("coarse");
        assert_eq!(x0.dims(), &[1, 8, 16, 16, 16]);
        assert_eq!(model.encode(&x0).expect("z").dims(), &[1, 256]);
        // A fresh detail decoder outputs zeros (zero-initialised last layer), so decoding
        // gives the coarse reconstruction: close to the sphere, IoU as the representation keeps.
        let decoded = model.decode(&x0).expect("decodes");
        assert_eq!(decoded.n, 64);
        let iou = crate::measure::iou(&decoded, &sphere);
        assert!(iou > 0.95, "coarse sphere IoU {iou}");
        // The shape energy: none for an empty volume, more for a larger shape.
        let truncation = model.config.representation.truncation;
        let empty = model
            .coarse_of(&Volume::filled(64, truncation), &dev)
            .expect("coarse");
        assert_eq!(model.shape_energy(&empty).expect("energy"), 0.0);
        let small = Volume::from_fn(64, |i, j, k| {
            primitives::sphere_sdf(proto.cell_center(i, j, k), glam::Vec3::ZERO, 0.25)
                .clamp(-truncation, truncation)
        });
        let small = model.coarse_of(&small, &dev).expect("coarse");
        let (e_small, e_large) = (
            model.shape_energy(&small).expect("energy"),
            model.shape_energy(&x0).expect("energy"),
        );
        assert!(0.0 < e_small && e_small < e_large, "{e_small} {e_large}");
        // Without statistics the model refuses clearly.
        let bare = ShapeModel::from_var_builder(
            VarBuilder::from_varmap(&VarMap::new(), DType::F32, &dev),
            ModelConfig::default(),
        )
        .expect("builds");
        assert!(bare.coarse_of(&sphere, &dev).is_err());
    }
}
