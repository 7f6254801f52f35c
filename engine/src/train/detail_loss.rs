//! The detail decoder's training loss, one of two ([`DetailLoss`]):
//!
//! - `bands`: the mean squared error of the normalised detail bands (every band counts alike,
//!   however little it adds to the TSDF); what the shipped decoders were first trained on.
//! - `surface`: the error of the TSDF the bands give, weighted towards the surface. The
//!   decoder's bands and the true ones go through the same inverse DWT, written as a tensor
//!   product of one synthesis matrix per axis ([`TensorIdwt`]: differentiable, and equal to
//!   [`idwt3`](crate::wavelet::idwt3)), and the cells where the true TSDF is within one cell of
//!   the surface, which decide the occupancy and so the IoU, weigh [`SURFACE_WEIGHT`] times as
//!   much as the others. In units of the truncation, squared.

use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::data::representation::{Normalization, RepresentationConfig, detail_input_scale};
use crate::model::tensor_decode::surface_weights;
use crate::wavelet::TensorIdwt;
use crate::{Error, Result};

/// Which loss trains the detail decoder.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DetailLoss {
    /// Mean squared error of the normalised bands.
    #[default]
    Bands,
    /// Squared TSDF error, near-surface cells weighted [`SURFACE_WEIGHT`] times.
    Surface,
}

pub use crate::model::tensor_decode::SURFACE_WEIGHT;

/// The `surface` loss of one representation: the synthesis matrix and the band statistics.
pub struct SurfaceLoss {
    /// The inverse DWT of the finest level.
    idwt: TensorIdwt,
    /// `[1, 7, 1, 1, 1]`: the bands' standard deviations and means (normalised -> raw).
    std: Tensor,
    mean: Tensor,
    input_scale: f64,
    truncation: f64,
    cell: f64,
}

impl SurfaceLoss {
    /// The loss for the finest detail level of `rep`, whose bands are normalised by `norm`.
    pub fn new(rep: &RepresentationConfig, norm: &Normalization, device: &Device) -> Result<Self> {
        let n = rep.resolution;
        if norm.channels() != 7 || norm.std.len() != 7 {
            return Err(Error::Invalid(format!(
                "the detail bands' normalisation has {} channels, the surface loss needs 7",
                norm.channels()
            )));
        }
        let cerr = |e| Error::from_candle("surface loss", e);
        let idwt = TensorIdwt::new(n, rep.wavelet, rep.mode, device).map_err(cerr)?;
        let bands = |v: &[f32]| Tensor::from_vec(v.to_vec(), (1, 7, 1, 1, 1), device);
        Ok(Self {
            idwt,
            std: bands(&norm.std).map_err(cerr)?,
            mean: bands(&norm.mean).map_err(cerr)?,
            input_scale: f64::from(detail_input_scale(rep)),
            truncation: f64::from(rep.truncation),
            cell: 2.0 / n as f64,
        })
    }

    /// The inverse DWT of one level: `[b, 8, nc, nc, nc]` (approximation, then the bands in
    /// [`DETAIL_KEYS`](crate::wavelet::DETAIL_KEYS) order) -> `[b, n, n, n]`.
    pub fn idwt(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        self.idwt.forward(x)
    }

    /// The loss of the decoder's normalised bands `pred` against `target` (`[b, 7, nc^3]`),
    /// for the decoder's input `input` (`[b, 1, nc^3]`, the scaled coarse reconstruction).
    pub fn loss(
        &self,
        input: &Tensor,
        pred: &Tensor,
        target: &Tensor,
    ) -> candle_core::Result<Tensor> {
        let raw_target = target.broadcast_mul(&self.std)?.broadcast_add(&self.mean)?;
        let approx = (input / self.input_scale)?;
        let truth = self
            .idwt(&Tensor::cat(&[&approx, &raw_target], 1)?)?
            .detach();
        let weight = surface_weights(&truth, self.cell)?;
        // The inverse DWT is linear: the TSDF error is the transform of the band error.
        let band_error = (pred - target)?.broadcast_mul(&self.std)?;
        let error = self.idwt(&Tensor::cat(&[&input.zeros_like()?, &band_error], 1)?)?;
        let weighted = (error.sqr()? * &weight)?.sum_all()?;
        let total = weight.sum_all()?;
        (weighted / total)? / (self.truncation * self.truncation)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wavelet::{Mode, Wavelet};
    use candle_core::DType;
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    fn rep(n: usize) -> RepresentationConfig {
        RepresentationConfig {
            resolution: n,
            truncation: 0.1,
            wavelet: Wavelet::Bior68,
            mode: Mode::Periodization,
            levels: 2,
        }
    }

    fn norm(rng: &mut StdRng) -> Normalization {
        Normalization {
            mean: (0..7).map(|_| rng.random_range(-0.01..0.01)).collect(),
            std: (0..7).map(|_| rng.random_range(0.001..0.05)).collect(),
        }
    }

    #[test]
    fn the_loss_is_zero_at_the_truth_and_has_a_gradient_off_it() {
        let mut rng = StdRng::seed_from_u64(4);
        let n = 16;
        let nc = n / 2;
        let r = rep(n);
        let loss = SurfaceLoss::new(&r, &norm(&mut rng), &Device::Cpu).expect("loss");
        let dev = Device::Cpu;
        let input = Tensor::randn(0f32, 1.0, (2, 1, nc, nc, nc), &dev).expect("input");
        let target = Tensor::randn(0f32, 1.0, (2, 7, nc, nc, nc), &dev).expect("target");
        let at_truth = loss.loss(&input, &target, &target).expect("loss");
        assert_eq!(at_truth.to_scalar::<f32>().expect("scalar"), 0.0);
        // Off the truth it is positive, and it has a gradient with respect to the prediction.
        let pred = candle_core::Var::from_tensor(&(&target + 0.5).expect("pred")).expect("var");
        let l = loss.loss(&input, pred.as_tensor(), &target).expect("loss");
        assert!(l.to_scalar::<f32>().expect("scalar") > 0.0);
        let grads = l.backward().expect("backward");
        let g = grads.get(pred.as_tensor()).expect("gradient");
        let g_norm = g.sqr().and_then(|t| t.sum_all()).expect("norm");
        assert!(g_norm.to_scalar::<f32>().expect("scalar") > 0.0);
    }

    #[test]
    fn an_error_at_the_surface_costs_more_than_the_same_error_inside() {
        let n = 32;
        let nc = n / 2;
        let r = rep(n);
        let zero_mean = Normalization {
            mean: vec![0.0; 7],
            std: vec![0.02; 7],
        };
        let dev = Device::Cpu;
        let loss = SurfaceLoss::new(&r, &zero_mean, &dev).expect("loss");
        // A slab along axis 0: the TSDF is a V around the middle, its surface 4 coefficients
        // (8 cells) either side, deep inside (-0.25, far beyond a cell) at the middle.
        let c = nc as f32 / 2.0;
        let scale = detail_input_scale(&r);
        let input: Vec<f32> = (0..nc * nc * nc)
            .map(|idx| {
                let i0 = (idx / (nc * nc)) as f32 + 0.5;
                let tsdf = ((i0 - c).abs() - 4.0) * 0.0625;
                tsdf * 2f32.powf(1.5) * scale
            })
            .collect();
        let input = Tensor::from_vec(input, (1, 1, nc, nc, nc), &dev).expect("input");
        let target = Tensor::zeros((1, 7, nc, nc, nc), DType::F32, &dev).expect("target");
        let error_at = |i0: usize| {
            let mut v = vec![0.0f32; 7 * nc * nc * nc];
            // Band 'daa' (index 3 of the details), coefficient (i0, nc / 2, nc / 2).
            v[3 * nc * nc * nc + i0 * nc * nc + (nc / 2) * nc + nc / 2] = 1.0;
            let pred = Tensor::from_vec(v, (1, 7, nc, nc, nc), &dev).expect("pred");
            loss.loss(&input, &pred, &target)
                .and_then(|t| t.to_scalar::<f32>())
                .expect("loss")
        };
        // The two errors are translates of one another (periodic borders): the same energy,
        // so without the weights the two losses would be equal.
        let at_surface = error_at(nc / 2 + 4);
        let inside = error_at(nc / 2);
        assert!(
            at_surface > 2.0 * inside && inside > 0.0,
            "surface {at_surface}, inside {inside}"
        );
    }

    #[test]
    fn a_wrong_band_count_is_refused() {
        let bad = Normalization::identity(3);
        let err = SurfaceLoss::new(&rep(16), &bad, &Device::Cpu)
            .err()
            .expect("refused");
        assert!(err.to_string().contains("7"), "{err}");
    }
}
