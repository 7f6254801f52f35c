//! Fitting a shape's coarse volume to the detail decoder. The true coarse volume x0 of a shape
//! is its wavelet approximation, and the detail decoder guesses the finest bands from it, so a
//! decode of the true x0 loses what the guess misses (the decoder's bound in `eval-recon`).
//! [`ShapeModel::fit_coarse`] looks for the x0 whose decode matches the shape's own TSDF
//! instead: Adam on x0 through a differentiable decode ([`TensorDecoder`]: the coarse level's
//! inverse DWT, the decoder, the finest level's inverse DWT), on the TSDF error near the
//! surface (both TSDFs clamped to a narrow band, [`CoarseFitConfig::band`]; cells within one
//! cell of the true surface weighted [`SURFACE_WEIGHT`](super::tensor_decode::SURFACE_WEIGHT)
//! times, as in the decoder's own surface loss), with an optional pull back to the start.
//! The loss is a proxy: the fit keeps the x0 whose decode has the best occupancy IoU with the
//! shape ([`crate::measure::iou`], the one occupancy test), the true coarse volume's among
//! them, so it never returns a worse decode than that.

use candle_core::{Tensor, Var};
use serde::{Deserialize, Serialize};

use super::fit_ops::{BandLoss, Corners, TrilinearGather};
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
    /// `truth` (a TSDF at any resolution: the decode is sampled at its cells) best: `config.steps` Adam steps on the band
    /// loss, and of the x0s they pass through (`x0` itself included) the one whose decode has
    /// the highest occupancy IoU with `truth`. `on_step(step, loss)` sees every step (the loss
    /// before it) and may stop the loop by returning an error. Returns `x0` itself for 0
    /// steps.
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
        if truth.n < 4 {
            return Err(Error::Invalid(format!(
                "the shape to fit is {}^3, too small to fit",
                truth.n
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
        // The decode is compared with the shape at the shape's resolution, sampled as a
        // composite samples it (trilinear); the band and the weights are in the model's cells.
        let (n, m) = (rep.resolution, truth.n);
        let truncation = f64::from(rep.truncation);
        let clip = (config.band * 2.0 / n as f64).min(truncation);
        let sampler = DecodeSampler::new(n, truth, 4.0 / n as f64).map_err(cerr)?;
        let decode = |x: &Tensor| sampler.sample(&decoder.decode(self, x)?);
        let target =
            Tensor::from_slice(&sampler.truth, sampler.truth.len(), device).map_err(cerr)?;
        let weight: Vec<f32> = surface_weights(&target, 2.0 / n as f64)
            .and_then(|w| w.to_vec1())
            .map_err(cerr)?;
        let total: f64 = weight.iter().copied().map(f64::from).sum();
        let norm = total.max(1.0) * clip * clip;
        let band = BandLoss::new(&sampler.truth, weight, clip as f32, norm).map_err(cerr)?;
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
        let loss_of = |values: &Tensor, x: &Tensor| {
            let fit = band.apply(values)?;
            if config.anchor > 0.0 {
                fit + ((x - &start)?.sqr()?.mean_all()? * config.anchor)?
            } else {
                Ok(fit)
            }
        };
        // The loss is the fit's proxy; what it is for is the occupancy, so the x0 whose
        // decode has the best IoU with the shape (over the cells compared) is kept, the
        // start's included. Each step scores the x0 before its update; the last update is
        // scored after the loop.
        let iou_of = |values: &Tensor| -> Result<f64> {
            let values: Vec<f32> = values.to_vec1().map_err(cerr)?;
            Ok(crate::measure::iou_values(&values, &sampler.truth))
        };
        let mut best = (f64::NEG_INFINITY, start.clone());
        for step in 1..=config.steps {
            let values = decode(var.as_tensor()).map_err(cerr)?;
            let iou = iou_of(&values)?;
            if iou > best.0 {
                best = (iou, var.as_tensor().detach().copy().map_err(cerr)?);
            }
            let loss = loss_of(&values, var.as_tensor()).map_err(cerr)?;
            on_step(step, loss.to_scalar::<f32>().map_err(cerr)?)?;
            let grads = loss.backward().map_err(cerr)?;
            adam.step(&grads, config.lr, 1.0).map_err(cerr)?;
        }
        let last = var.as_tensor().detach();
        if iou_of(&decode(&last).map_err(cerr)?)? > best.0 {
            best.1 = last;
        }
        // Compared on part of the cells, the choice is checked against the start on all.
        if !sampler.is_full() {
            let whole = |x: &Tensor| -> Result<f64> {
                Ok(crate::measure::iou(&self.decode(x)?.resampled(m), truth))
            };
            if whole(&best.1)? < whole(&start)? {
                return Ok(start);
            }
        }
        Ok(best.1)
    }
}

/// Where the fit compares a decode (`n^3`) with the shape (`m^3`): every cell when the two
/// grids are one; else every cell of the decode against the shape resampled to it (the far
/// field, what keeps the inside inside) and the shape's own cells within a margin of its
/// surface, each sampled from the decode trilinearly (as [`Volume::sample`] does: a
/// [`TrilinearGather`]), where the finer grid places the surface.
struct DecodeSampler {
    /// The shape's values at the compared cells, in [`Self::sample`]'s order.
    truth: Vec<f32>,
    /// The decode's cells and the shape's near its surface (`None`: the decode's cells only).
    gather: Option<TrilinearGather>,
}

impl DecodeSampler {
    fn new(n: usize, truth: &Volume, margin: f64) -> candle_core::Result<Self> {
        let m = truth.n;
        if m == n {
            return Ok(Self {
                truth: truth.data.clone(),
                gather: None,
            });
        }
        // Per axis: the output cell's two neighbours in the decode's grid and the weight of
        // the second (clamped to the centres, as `Volume::sample`).
        let axis: Vec<(usize, usize, f32)> = (0..m)
            .map(|o| {
                let world = (o as f32 + 0.5) / m as f32 * 2.0 - 1.0;
                let g = ((world + 1.0) * 0.5 * n as f32 - 0.5).clamp(0.0, (n - 1) as f32);
                let i0 = g.floor() as usize;
                (i0, (i0 + 1).min(n - 1), g - i0 as f32)
            })
            .collect();
        let mut values = truth.resampled(n).data;
        let mut points = Vec::new();
        for (idx, &v) in truth.data.iter().enumerate() {
            if f64::from(v.abs()) >= margin {
                continue;
            }
            values.push(v);
            let (a, b, c) = (idx / (m * m), (idx / m) % m, idx % m);
            let mut corners = Corners {
                index: [0; 8],
                weight: [0.0; 8],
            };
            for corner in 0..8usize {
                let pick = |(i0, i1, f): (usize, usize, f32), bit: usize| {
                    if corner >> bit & 1 == 1 {
                        (i1, f)
                    } else {
                        (i0, 1.0 - f)
                    }
                };
                let (i, wi) = pick(axis[a], 2);
                let (j, wj) = pick(axis[b], 1);
                let (k, wk) = pick(axis[c], 0);
                corners.index[corner] = ((i * n + j) * n + k) as u32;
                corners.weight[corner] = wi * wj * wk;
            }
            points.push(corners);
        }
        Ok(Self {
            truth: values,
            gather: Some(TrilinearGather::new(n * n * n, points)?),
        })
    }

    /// Whether every cell is compared (the two grids are one).
    fn is_full(&self) -> bool {
        self.gather.is_none()
    }

    /// The decode `[1, n, n, n]`'s values at the compared cells, `[len]` (its own cells
    /// first, then the shape's near its surface).
    fn sample(&self, decode: &Tensor) -> candle_core::Result<Tensor> {
        let flat = decode.flatten_all()?;
        match &self.gather {
            Some(gather) => gather.apply(&flat),
            None => Ok(flat),
        }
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
    fn the_sampler_takes_the_decode_as_volume_sample_does() {
        let n = 8;
        let decode = Volume::from_fn(n, |i, j, k| {
            ((i * 7 + j * 3 + k * 5) % 11) as f32 * 0.1 - 0.5 + (i as f32 * 0.3).sin()
        });
        let x = Tensor::from_slice(&decode.data, (1, n, n, n), &Device::Cpu).expect("x");
        for m in [8, 12, 16, 5] {
            // A shape whose every cell is near its surface: all are compared.
            let truth = Volume::filled(m, 0.01);
            let sampler = DecodeSampler::new(n, &truth, 0.1).expect("sampler");
            assert_eq!(sampler.is_full(), m == n);
            let got: Vec<f32> = sampler
                .sample(&x)
                .and_then(|t| t.to_vec1())
                .expect("sample");
            assert_eq!(got.len(), sampler.truth.len());
            // The decode's own cells, then the shape's (all near its surface here).
            let want = if m == n {
                decode.data.clone()
            } else {
                [decode.data.clone(), decode.resampled(m).data].concat()
            };
            assert_eq!(got.len(), want.len());
            let worst = got
                .iter()
                .zip(&want)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            assert!(worst < 1e-5, "{n} -> {m}: differs by {worst}");
        }
        // Only the cells within the margin of the shape's surface are compared.
        let truth = Volume::from_fn(16, |i, _, _| (i as f32 - 7.5) * 0.02);
        let sampler = DecodeSampler::new(n, &truth, 0.045).expect("sampler");
        assert_eq!(sampler.truth.len(), n * n * n + 4 * 16 * 16);
    }

    #[test]
    fn a_finer_shape_is_fitted_at_its_own_resolution() {
        // The document's TSDF is finer than the model's: the decode is sampled at its cells,
        // and the fit improves the decode there.
        let model = tiny_model();
        let fine = plated_box(96);
        let x0 = model
            .coarse_of(&fine.resampled(64), &Device::Cpu)
            .expect("x0");
        let config = CoarseFitConfig {
            steps: 30,
            ..CoarseFitConfig::default()
        };
        let fitted = model
            .fit_coarse(&x0, &fine, &config, |_, _| Ok(()))
            .expect("fits");
        let at_96 = |x: &Tensor| {
            let decoded = model.decode(x).expect("decode").resampled(96);
            crate::measure::iou(&decoded, &fine)
        };
        let (before, after) = (at_96(&x0), at_96(&fitted));
        assert!(after > before + 0.01, "IoU at 96^3 {before} -> {after}");
    }

    #[test]
    fn a_fit_that_diverges_returns_the_start() {
        // At a learning rate far too large every update makes the decode worse: the fit keeps
        // the true coarse volume, whose decode is the best it saw.
        let model = tiny_model();
        let truth = plated_box(64);
        let x0 = model.coarse_of(&truth, &Device::Cpu).expect("x0");
        let config = CoarseFitConfig {
            steps: 5,
            lr: 50.0,
            ..CoarseFitConfig::default()
        };
        let fitted = model
            .fit_coarse(&x0, &truth, &config, |_, _| Ok(()))
            .expect("fits");
        let moved = (&fitted - &x0)
            .and_then(|d| d.abs()?.max_all()?.to_scalar::<f32>())
            .expect("difference");
        assert_eq!(moved, 0.0, "the diverged fit was kept");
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
        let tiny = plated_box(3);
        let err = model
            .fit_coarse(&x0, &tiny, &config, |_, _| Ok(()))
            .expect_err("too small");
        assert!(err.to_string().contains("3^3"), "{err}");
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
