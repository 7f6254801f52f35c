//! Fitting a shape's coarse volume to the detail decoder. The true coarse volume x0 of a shape
//! is its wavelet approximation, and the detail decoder guesses the finest bands from it, so a
//! decode of the true x0 loses what the guess misses (the decoder's bound in `eval-recon`).
//! [`ShapeModel::fit_coarse`] looks for the x0 whose decode matches the shape's own TSDF
//! instead: Adam on x0 through a differentiable decode ([`TensorDecoder`]: the coarse level's
//! inverse DWT, the decoder, the finest level's inverse DWT), on the TSDF error near the
//! surface (both TSDFs clamped to a narrow band, [`CoarseFitConfig::band`]; cells within one
//! cell of the true surface weighted [`SURFACE_WEIGHT`](super::tensor_decode::SURFACE_WEIGHT)
//! times, as in the decoder's own surface loss), with an optional pull back to the start.

use candle_core::{Tensor, Var};
use serde::{Deserialize, Serialize};

use super::tensor_decode::{TensorDecoder, surface_weights};
use super::weights::ShapeModel;
use crate::geometry::Volume;
use crate::nn::optim::{AdamW, AdamWConfig};
use crate::{Error, Result};

fn cerr(e: candle_core::Error) -> Error {
    Error::from_candle("coarse fit", e)
}

/// Settings of [`ShapeModel::fit_coarse`]. The defaults are the edit engine's (measured on the
/// bench model's validation split: TRAINING.md, session 29).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CoarseFitConfig {
    /// Adam steps on x0 (0: keep the true coarse volume).
    pub steps: usize,
    /// Adam learning rate, in the normalised units of x0.
    pub lr: f64,
    /// Both TSDFs are clamped to this many cells either side of the surface before they are
    /// compared (at most the truncation): the fit then spends itself on which side of the
    /// surface each cell near it lies, the occupancy, and on where between two cells the
    /// surface crosses, not on the far field that no surface is made of.
    pub band: f64,
    /// Weight of the mean squared distance from the starting x0 (0: none).
    pub anchor: f64,
}

impl Default for CoarseFitConfig {
    fn default() -> Self {
        Self {
            steps: 30,
            lr: 0.1,
            band: 0.5,
            anchor: 0.0,
        }
    }
}

impl ShapeModel {
    /// The normalised coarse volume (`[1, 8, s, s, s]`, from `x0`) whose decode matches
    /// `truth` (a TSDF at the model's resolution) best after `config.steps` Adam steps on the
    /// surface loss; `on_step(step, loss)` sees every step (the loss before it) and may stop
    /// the loop by returning an error. Returns `x0` itself for 0 steps.
    pub fn fit_coarse(
        &self,
        x0: &Tensor,
        truth: &Volume,
        config: &CoarseFitConfig,
        mut on_step: impl FnMut(usize, f32) -> Result<()>,
    ) -> Result<Tensor> {
        if config.steps == 0 {
            return Ok(x0.detach());
        }
        let rep = &self.config.representation;
        if truth.n != rep.resolution {
            return Err(Error::Invalid(format!(
                "the shape to fit is {}^3, the model works at {}^3",
                truth.n, rep.resolution
            )));
        }
        if !(config.band > 0.0 && config.band.is_finite()) {
            return Err(Error::Invalid(format!(
                "the coarse fit's band must be a positive number of cells, not {}",
                config.band
            )));
        }
        let device = x0.device();
        let decoder = TensorDecoder::new(self, device)?;
        let n = truth.n;
        let truncation = f64::from(rep.truncation);
        let target = Tensor::from_slice(&truth.data, (1, n, n, n), device).map_err(cerr)?;
        let weight = surface_weights(&target, 2.0 / n as f64).map_err(cerr)?;
        let total = weight
            .sum_all()
            .and_then(|t| t.to_scalar::<f32>())
            .map_err(cerr)?;
        let clip = (config.band * 2.0 / n as f64).min(truncation);
        let target = target.clamp(-clip, clip).map_err(cerr)?;
        let norm = f64::from(total) * clip * clip;
        let start = x0.detach();
        let var = Var::from_tensor(&start).map_err(cerr)?;
        let mut adam = AdamW::new(
            vec![("x0".into(), var.clone())],
            AdamWConfig {
                lr: config.lr,
                weight_decay: 0.0,
                ..AdamWConfig::default()
            },
        )
        .map_err(cerr)?;
        for step in 1..=config.steps {
            let loss = decoder
                .decode(self, var.as_tensor())
                .and_then(|tsdf| tsdf.clamp(-clip, clip))
                .and_then(|tsdf| (tsdf - &target)?.sqr()? * &weight)
                .and_then(|e| e.sum_all()? / norm)
                .and_then(|fit| {
                    if config.anchor > 0.0 {
                        let pull = (var.as_tensor() - &start)?.sqr()?.mean_all()?;
                        fit + (pull * config.anchor)?
                    } else {
                        Ok(fit)
                    }
                })
                .map_err(cerr)?;
            on_step(step, loss.to_scalar::<f32>().map_err(cerr)?)?;
            let grads = loss.backward().map_err(cerr)?;
            adam.step(&grads, config.lr, 1.0).map_err(cerr)?;
        }
        Ok(var.as_tensor().detach())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cns::test_support::tiny_model;
    use crate::geometry::primitives;
    use candle_core::Device;

    /// A box with a thin plate on top, as a TSDF at `n`^3: parts thinner than the coarse
    /// level keeps.
    fn plated_box(n: usize) -> Volume {
        let proto = Volume::filled(n, 0.0);
        Volume::from_fn(n, |i, j, k| {
            let p = proto.cell_center(i, j, k);
            let body = primitives::cuboid_sdf(
                p,
                glam::Vec3::new(-0.4, -0.3, -0.35),
                glam::Vec3::new(0.4, 0.3, 0.35),
            );
            let plate = primitives::cuboid_sdf(
                p,
                glam::Vec3::new(-0.6, 0.48, -0.5),
                glam::Vec3::new(0.6, 0.52, 0.5),
            );
            body.min(plate).clamp(-0.1, 0.1)
        })
    }

    #[test]
    fn the_tensor_decode_is_the_decode() {
        let model = tiny_model();
        let truth = plated_box(64);
        let x0 = model.coarse_of(&truth, &Device::Cpu).expect("x0");
        let x0 =
            (&x0 + Tensor::randn(0f32, 0.3, x0.dims(), &Device::Cpu).expect("noise")).expect("x0");
        let want = model.decode(&x0).expect("decode");
        let decoder = TensorDecoder::new(&model, &Device::Cpu).expect("decoder");
        let got: Vec<f32> = decoder
            .decode(&model, &x0)
            .and_then(|t| t.flatten_all())
            .and_then(|t| t.to_vec1())
            .expect("tensor decode");
        assert_eq!(got.len(), want.data.len());
        let worst = got
            .iter()
            .zip(&want.data)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 1e-5, "the tensor decode differs by {worst}");
    }

    #[test]
    fn the_fit_decodes_closer_to_the_shape_than_its_coarse_volume() {
        // The tiny model's detail decoder is random: the true coarse volume decodes to the
        // shape blurred and disturbed, and the fit has something to win back.
        let model = tiny_model();
        let truth = plated_box(64);
        let x0 = model.coarse_of(&truth, &Device::Cpu).expect("x0");
        let config = CoarseFitConfig {
            steps: 40,
            ..CoarseFitConfig::default()
        };
        let mut losses = Vec::new();
        let fitted = model
            .fit_coarse(&x0, &truth, &config, |step, loss| {
                losses.push((step, loss));
                Ok(())
            })
            .expect("fits");
        assert_eq!(losses.len(), 40);
        assert_eq!(losses[0].0, 1);
        let (first, last) = (losses[0].1, losses[39].1);
        assert!(last < 0.7 * first, "the loss went {first} -> {last}");
        let before = crate::measure::iou(&model.decode(&x0).expect("decode"), &truth);
        let after = crate::measure::iou(&model.decode(&fitted).expect("decode"), &truth);
        assert!(after > before + 0.01, "IoU {before} -> {after}");
    }

    #[test]
    fn no_steps_keep_the_coarse_volume_and_bad_settings_are_refused() {
        let model = tiny_model();
        let truth = plated_box(64);
        let x0 = model.coarse_of(&truth, &Device::Cpu).expect("x0");
        let none = CoarseFitConfig {
            steps: 0,
            ..CoarseFitConfig::default()
        };
        let kept = model
            .fit_coarse(&x0, &truth, &none, |_, _| panic!("no step"))
            .expect("no fit");
        let same = (kept - &x0)
            .and_then(|d| d.abs()?.max_all()?.to_scalar::<f32>())
            .expect("difference");
        assert_eq!(same, 0.0);
        let config = CoarseFitConfig {
            steps: 2,
            ..CoarseFitConfig::default()
        };
        let small = plated_box(32);
        let err = model
            .fit_coarse(&x0, &small, &config, |_, _| Ok(()))
            .expect_err("wrong resolution");
        assert!(err.to_string().contains("32^3"), "{err}");
        for band in [0.0, -1.0, f64::NAN] {
            let bad = CoarseFitConfig { band, ..config };
            let err = model
                .fit_coarse(&x0, &truth, &bad, |_, _| Ok(()))
                .expect_err("bad band");
            assert!(err.to_string().contains("band"), "{err}");
        }
        // The callback stops the fit.
        let mut seen = 0;
        let stopped = model.fit_coarse(&x0, &truth, &config, |_, _| {
            seen += 1;
            Err(Error::Cancelled)
        });
        assert!(matches!(stopped, Err(Error::Cancelled)) && seen == 1);
    }

    #[test]
    fn the_settings_read_strictly_with_defaults() {
        let partial: CoarseFitConfig = serde_json::from_str(r#"{"steps": 7}"#).expect("reads");
        assert_eq!(
            partial,
            CoarseFitConfig {
                steps: 7,
                ..CoarseFitConfig::default()
            }
        );
        assert!(serde_json::from_str::<CoarseFitConfig>(r#"{"stepz": 7}"#).is_err());
    }
}
