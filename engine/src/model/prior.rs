//! A Gaussian prior over codes z for sampling new shapes: the mean and covariance of the
//! training set's codes (the encoder's output), stored beside the weights as
//! `prior.safetensors` (`mean` `[d]`, `scale_tril` `[d, d]`, the lower Cholesky factor).
//!
//! A diffusion autoencoder's codes are not standard normal, so sampling z ~ N(0, I) would
//! leave the region the decoder was trained on; a full-covariance Gaussian fitted to the
//! codes keeps their correlations. (DiffAE trains a second, latent diffusion model instead;
//! a Gaussian is its cheapest stand-in.)

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Tensor};

use crate::diffusion::RandomSource;
use crate::{Error, Result};

/// File name of the prior inside a model folder.
pub const PRIOR_FILE: &str = "prior.safetensors";

/// A multivariate normal over codes.
#[derive(Clone, Debug, PartialEq)]
pub struct LatentPrior {
    /// Mean code, `d` values.
    pub mean: Vec<f32>,
    /// Lower-triangular `L` with `L L^T` = the covariance, `d * d` values row-major.
    pub scale_tril: Vec<f32>,
}

impl LatentPrior {
    /// Dimension of the codes.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Fits the prior to `codes` (each of the same length `d`, at least 2 of them). The
    /// covariance is shrunk towards its diagonal by `shrinkage` in [0, 1] (with fewer codes
    /// than dimensions the sample covariance is singular).
    pub fn fit(codes: &[Vec<f32>], shrinkage: f64) -> Result<Self> {
        let n = codes.len();
        let d = codes.first().map_or(0, Vec::len);
        if n < 2 || d == 0 {
            return Err(Error::Invalid(format!(
                "a code prior needs at least 2 codes of length >= 1 (got {n} of length {d})"
            )));
        }
        if codes.iter().any(|c| c.len() != d) {
            return Err(Error::Invalid("codes of different lengths".into()));
        }
        if codes.iter().flatten().any(|v| !v.is_finite()) {
            return Err(Error::Invalid("codes hold NaN or infinite values".into()));
        }
        let mut mean = vec![0f64; d];
        for c in codes {
            for (m, &v) in mean.iter_mut().zip(c) {
                *m += f64::from(v) / n as f64;
            }
        }
        let mut cov = vec![0f64; d * d];
        for c in codes {
            for i in 0..d {
                let a = f64::from(c[i]) - mean[i];
                for j in 0..=i {
                    cov[i * d + j] += a * (f64::from(c[j]) - mean[j]) / (n - 1) as f64;
                }
            }
        }
        let s = shrinkage.clamp(0.0, 1.0);
        // A floor on the variances keeps constant dimensions (and rounding) from making the
        // matrix singular.
        let mean_var = (0..d).map(|i| cov[i * d + i]).sum::<f64>() / d as f64;
        let floor = 1e-6 * mean_var + 1e-12;
        for i in 0..d {
            for j in 0..i {
                cov[i * d + j] *= 1.0 - s;
            }
            cov[i * d + i] += floor;
        }
        let l = cholesky(&cov, d)?;
        Ok(Self {
            mean: mean.iter().map(|&m| m as f32).collect(),
            scale_tril: l.iter().map(|&v| v as f32).collect(),
        })
    }

    /// How far code `z` lies from the prior: the Mahalanobis distance over the square root of
    /// the dimension (about 1 for a code drawn from the prior, larger the further out), or
    /// `None` when `z` has another length.
    pub fn code_distance(&self, z: &[f32]) -> Option<f64> {
        let d = self.dim();
        if z.len() != d {
            return None;
        }
        // Solve L y = z - mean by forward substitution; the distance squared is |y|^2.
        let mut y = vec![0f64; d];
        for i in 0..d {
            let mut v = f64::from(z[i]) - f64::from(self.mean[i]);
            for (j, yj) in y.iter().enumerate().take(i) {
                v -= f64::from(self.scale_tril[i * d + j]) * yj;
            }
            y[i] = v / f64::from(self.scale_tril[i * d + i]);
        }
        Some((y.iter().map(|v| v * v).sum::<f64>() / d as f64).sqrt())
    }

    /// The size of a gradient `g` with respect to the code in the prior's own units: `|L^T g|`
    /// (the change of the function per standard deviation of the codes, along the direction
    /// it changes fastest), or `None` when `g` has another length. A gradient along a
    /// direction the codes barely vary in counts little; one along their spread counts fully.
    pub fn whitened_norm(&self, g: &[f32]) -> Option<f64> {
        let d = self.dim();
        if g.len() != d {
            return None;
        }
        // (L^T g)_j = sum over i >= j of L[i][j] g[i].
        let sq: f64 = (0..d)
            .map(|j| {
                (j..d)
                    .map(|i| f64::from(self.scale_tril[i * d + j]) * f64::from(g[i]))
                    .sum::<f64>()
                    .powi(2)
            })
            .sum();
        Some(sq.sqrt())
    }

    /// Draws `count` codes as a `[count, d]` tensor.
    pub fn sample(
        &self,
        count: usize,
        rng: &mut impl RandomSource,
        device: &Device,
    ) -> Result<Tensor> {
        self.sample_at(count, rng, device, 1.0)
    }

    /// [`Self::sample`] at a `temperature` in (0, 1]: each code's offset from the mean scaled
    /// by it (the truncation trick: the codes kept nearer the typical, less varied). The same
    /// random draws as [`Self::sample`], so a lower temperature pulls the same codes inwards.
    pub fn sample_at(
        &self,
        count: usize,
        rng: &mut impl RandomSource,
        device: &Device,
        temperature: f64,
    ) -> Result<Tensor> {
        if !(temperature > 0.0 && temperature <= 1.0) {
            return Err(Error::Invalid(format!(
                "the code prior's temperature must be in (0, 1], not {temperature}"
            )));
        }
        let d = self.dim();
        let mut out = Vec::with_capacity(count * d);
        for _ in 0..count {
            let mut normal = Vec::with_capacity(d + 1);
            while normal.len() < d {
                let (a, b) = rng.standard_normal_pair();
                normal.push(a);
                normal.push(b);
            }
            for i in 0..d {
                let mut v = f64::from(self.mean[i]);
                for (j, n) in normal.iter().enumerate().take(i + 1) {
                    v += temperature * f64::from(self.scale_tril[i * d + j]) * n;
                }
                out.push(v as f32);
            }
        }
        Tensor::from_vec(out, (count, d), device).map_err(|e| Error::from_candle("code prior", e))
    }

    /// Writes `dir/prior.safetensors`.
    pub fn save(&self, dir: &Path) -> Result<()> {
        let d = self.dim();
        let c = |e: candle_core::Error| Error::from_candle("code prior", e);
        let tensors: HashMap<String, Tensor> = [
            (
                "mean".to_owned(),
                Tensor::from_vec(self.mean.clone(), d, &Device::Cpu).map_err(c)?,
            ),
            (
                "scale_tril".to_owned(),
                Tensor::from_vec(self.scale_tril.clone(), (d, d), &Device::Cpu).map_err(c)?,
            ),
        ]
        .into_iter()
        .collect();
        let path = dir.join(PRIOR_FILE);
        let tmp = dir.join(format!(".{PRIOR_FILE}.tmp"));
        candle_core::safetensors::save(&tensors, &tmp).map_err(c)?;
        std::fs::rename(&tmp, &path).map_err(|e| Error::io(&path, e))
    }

    /// Reads `dir/prior.safetensors`, checking shapes and values.
    pub fn load(dir: &Path) -> Result<Self> {
        let path = dir.join(PRIOR_FILE);
        let bad = |why: String| Error::import(&path, why);
        let tensors = candle_core::safetensors::load(&path, &Device::Cpu)
            .map_err(|e| bad(format!("not a readable safetensors file: {e}")))?;
        let get = |name: &str| {
            tensors
                .get(name)
                .ok_or_else(|| bad(format!("no tensor {name:?}")))
                .and_then(|t| {
                    t.flatten_all()
                        .and_then(|t| t.to_dtype(candle_core::DType::F32))
                        .and_then(|t| t.to_vec1::<f32>())
                        .map_err(|e| bad(format!("tensor {name:?}: {e}")))
                })
        };
        let mean = get("mean")?;
        let scale_tril = get("scale_tril")?;
        let d = mean.len();
        if d == 0 || scale_tril.len() != d * d {
            return Err(bad(format!(
                "mean has {d} values and scale_tril {} (needs {})",
                scale_tril.len(),
                d * d
            )));
        }
        if mean.iter().chain(&scale_tril).any(|v| !v.is_finite()) {
            return Err(bad("NaN or infinite values".into()));
        }
        Ok(Self { mean, scale_tril })
    }
}

/// Lower Cholesky factor of the symmetric positive definite `d x d` matrix whose lower
/// triangle is `a` (row-major).
fn cholesky(a: &[f64], d: usize) -> Result<Vec<f64>> {
    let mut l = vec![0f64; d * d];
    for i in 0..d {
        for j in 0..=i {
            let mut sum = a[i * d + j];
            for k in 0..j {
                sum -= l[i * d + k] * l[j * d + k];
            }
            if i == j {
                if sum <= 0.0 {
                    return Err(Error::Invalid(format!(
                        "code covariance is not positive definite (pivot {i}: {sum:e})"
                    )));
                }
                l[i * d + i] = sum.sqrt();
            } else {
                l[i * d + j] = sum / l[j * d + j];
            }
        }
    }
    Ok(l)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::diffusion::SeededRng;

    #[test]
    fn fit_recovers_mean_and_covariance_of_a_correlated_gaussian() {
        // z = (a, 0.5 a + b, 3): a, b standard normal, the last dimension constant.
        let mut rng = SeededRng::new(4);
        let codes: Vec<Vec<f32>> = (0..4000)
            .map(|_| {
                let (a, b) = rng.standard_normal_pair();
                vec![a as f32 + 1.0, (0.5 * a + b) as f32, 3.0]
            })
            .collect();
        let prior = LatentPrior::fit(&codes, 0.0).unwrap();
        assert!((prior.mean[0] - 1.0).abs() < 0.06, "{:?}", prior.mean);
        assert!((prior.mean[2] - 3.0).abs() < 1e-5);
        let samples = prior.sample(4000, &mut rng, &Device::Cpu).unwrap();
        let rows = samples.to_vec2::<f32>().unwrap();
        let n = rows.len() as f32;
        let m0 = rows.iter().map(|r| r[0]).sum::<f32>() / n;
        let m1 = rows.iter().map(|r| r[1]).sum::<f32>() / n;
        let c01 = rows.iter().map(|r| (r[0] - m0) * (r[1] - m1)).sum::<f32>() / n;
        let v1 = rows.iter().map(|r| (r[1] - m1).powi(2)).sum::<f32>() / n;
        assert!((c01 - 0.5).abs() < 0.08, "cov(z0, z1) = {c01}");
        assert!((v1 - 1.25).abs() < 0.12, "var(z1) = {v1}");
        // The constant dimension keeps only the variance floor (1e-6 of the mean variance).
        assert!(rows.iter().all(|r| (r[2] - 3.0).abs() < 1e-2));
    }

    #[test]
    fn a_lower_temperature_pulls_the_same_codes_towards_the_mean() {
        let mut rng = SeededRng::new(5);
        let codes: Vec<Vec<f32>> = (0..500)
            .map(|_| {
                let (a, b) = rng.standard_normal_pair();
                vec![a as f32 + 2.0, (a - b) as f32]
            })
            .collect();
        let prior = LatentPrior::fit(&codes, 0.0).unwrap();
        let draw = |temperature| {
            prior
                .sample_at(6, &mut SeededRng::new(8), &Device::Cpu, temperature)
                .unwrap()
                .to_vec2::<f32>()
                .unwrap()
        };
        let full = draw(1.0);
        let plain = prior
            .sample(6, &mut SeededRng::new(8), &Device::Cpu)
            .unwrap();
        assert_eq!(plain.to_vec2::<f32>().unwrap(), full);
        let half = draw(0.5);
        for (h, f) in half.iter().zip(&full) {
            for ((h, f), m) in h.iter().zip(f).zip(&prior.mean) {
                assert!((h - m - 0.5 * (f - m)).abs() < 1e-5, "{h} {f} {m}");
            }
        }
        for bad in [0.0, -0.5, 1.5, f64::NAN] {
            let err = prior
                .sample_at(1, &mut SeededRng::new(8), &Device::Cpu, bad)
                .unwrap_err();
            assert!(err.to_string().contains("temperature"), "{err}");
        }
    }

    #[test]
    fn code_distance_is_about_one_for_its_own_samples_and_grows_outside() {
        let mut rng = SeededRng::new(9);
        let codes: Vec<Vec<f32>> = (0..3000)
            .map(|_| {
                let (a, b) = rng.standard_normal_pair();
                vec![2.0 * a as f32, (a + 0.1 * b) as f32 - 1.0]
            })
            .collect();
        let prior = LatentPrior::fit(&codes, 0.0).unwrap();
        let mean_sq = codes
            .iter()
            .map(|c| prior.code_distance(c).unwrap().powi(2))
            .sum::<f64>()
            / codes.len() as f64;
        assert!(
            (mean_sq - 1.0).abs() < 0.05,
            "mean squared distance {mean_sq}"
        );
        assert_eq!(prior.code_distance(&prior.mean.clone()), Some(0.0));
        // Along the correlation the spread is wide; across it a small step is far out.
        let along = prior.code_distance(&[2.0, 0.0]).unwrap();
        let across = prior.code_distance(&[0.0, -0.5]).unwrap();
        assert!(across > 2.0 * along, "along {along}, across {across}");
        assert_eq!(prior.code_distance(&[0.0]), None);
    }

    #[test]
    fn whitened_norm_measures_a_gradient_in_the_codes_spread() {
        // Covariance diag(4, 0.01): L = diag(2, 0.1).
        let prior = LatentPrior {
            mean: vec![0.0, 0.0],
            scale_tril: vec![2.0, 0.0, 0.0, 0.1],
        };
        let wide = prior.whitened_norm(&[1.0, 0.0]).unwrap();
        let narrow = prior.whitened_norm(&[0.0, 1.0]).unwrap();
        assert!((wide - 2.0).abs() < 1e-6 && (narrow - 0.1).abs() < 1e-6);
        // A correlated prior: L = [[1, 0], [1, 1]]: L^T g = (g0 + g1, g1).
        let tilted = LatentPrior {
            mean: vec![0.0, 0.0],
            scale_tril: vec![1.0, 0.0, 1.0, 1.0],
        };
        let n = tilted.whitened_norm(&[1.0, 2.0]).unwrap();
        assert!((n - (9.0f64 + 4.0).sqrt()).abs() < 1e-6, "{n}");
        assert_eq!(tilted.whitened_norm(&[1.0]), None);
    }

    #[test]
    fn save_load_round_trip_and_bad_files() {
        let dir = tempfile::tempdir().unwrap();
        let codes = vec![vec![0.0, 1.0], vec![1.0, 0.0], vec![0.5, 0.7]];
        let prior = LatentPrior::fit(&codes, 0.1).unwrap();
        prior.save(dir.path()).unwrap();
        assert_eq!(LatentPrior::load(dir.path()).unwrap(), prior);
        std::fs::write(dir.path().join(PRIOR_FILE), b"not safetensors").unwrap();
        let err = LatentPrior::load(dir.path()).unwrap_err().to_string();
        assert!(err.contains("prior.safetensors"), "{err}");
        assert!(LatentPrior::fit(&codes[..1], 0.0).is_err());
        assert!(LatentPrior::fit(&[vec![f32::NAN, 0.0], vec![0.0, 0.0]], 0.0).is_err());
    }
}
