//! The linear beta schedule, `alphas_cumprod`, forward noising, the eps/x0 conversions and
//! what the network predicts ([`Prediction`]: eps, or v = `sqrt(abar) eps - sqrt(1 - abar) x0`).

use candle_core::{DType, Result, Tensor};
use serde::{Deserialize, Serialize};

use super::invalid;

/// The noise schedule of the model, as stored in its JSON config.
///
/// `betas` are `linspace(beta_start, beta_end, num_train_timesteps)` (numpy's `linspace`,
/// both ends included), the schedule of Ho et al. and guided-diffusion's `"linear"`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScheduleConfig {
    /// Number of training timesteps T; timesteps are `0..T`.
    pub num_train_timesteps: usize,
    /// `beta_0`, the noise variance added by the first step (default `1e-4`).
    pub beta_start: f64,
    /// `beta_{T-1}`, the noise variance added by the last step (default `0.02`).
    pub beta_end: f64,
    /// What the network's output is (absent in a config: eps, the models before v).
    #[serde(default, skip_serializing_if = "Prediction::is_epsilon")]
    pub prediction: Prediction,
}

/// What the denoising network predicts. Every sampler works on eps: a v-model's output goes
/// through [`NoiseSchedule::eps_from_output`] first.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Prediction {
    /// The noise `eps` (Ho et al.). At large t its x0 is the output's error times
    /// `sqrt(1 / abar - 1)` (about 156 at t = 999 of the linear schedule).
    #[default]
    Epsilon,
    /// `v = sqrt(abar) eps - sqrt(1 - abar) x0` (Salimans & Ho, 2022): its x0
    /// (`sqrt(abar) x_t - sqrt(1 - abar) v`) never multiplies the output's error by more than 1.
    V,
}

impl Prediction {
    /// Whether this is [`Prediction::Epsilon`] (the serialised default).
    pub fn is_epsilon(&self) -> bool {
        *self == Self::Epsilon
    }
}

impl Default for ScheduleConfig {
    /// T = 1000, betas `1e-4..0.02` (DESIGN §3).
    fn default() -> Self {
        Self {
            num_train_timesteps: 1000,
            beta_start: 1e-4,
            beta_end: 0.02,
            prediction: Prediction::Epsilon,
        }
    }
}

impl ScheduleConfig {
    /// Checks `T >= 1` and `0 < beta_start <= beta_end < 1` (all finite).
    pub fn validate(&self) -> crate::Result<()> {
        if self.num_train_timesteps == 0 {
            return Err(crate::Error::Invalid(
                "schedule: num_train_timesteps must be at least 1".into(),
            ));
        }
        let ok = self.beta_start.is_finite()
            && self.beta_end.is_finite()
            && self.beta_start > 0.0
            && self.beta_start <= self.beta_end
            && self.beta_end < 1.0;
        if !ok {
            return Err(crate::Error::Invalid(format!(
                "schedule: need 0 < beta_start <= beta_end < 1, got beta_start = {}, beta_end = {}",
                self.beta_start, self.beta_end
            )));
        }
        Ok(())
    }
}

/// A validated schedule with its derived quantities, all in `f64`.
///
/// Timestep `t` is 0-based (see the module docs): `abar_t = prod_{i <= t} (1 - beta_i)`.
#[derive(Clone, Debug, PartialEq)]
pub struct NoiseSchedule {
    config: ScheduleConfig,
    betas: Vec<f64>,
    alphas_cumprod: Vec<f64>,
}

impl Default for NoiseSchedule {
    /// The schedule of [`ScheduleConfig::default`].
    fn default() -> Self {
        Self::build(ScheduleConfig::default())
    }
}

impl NoiseSchedule {
    /// Builds the schedule; fails with [`crate::Error::Invalid`] for a bad config.
    pub fn new(config: ScheduleConfig) -> crate::Result<Self> {
        config.validate()?;
        Ok(Self::build(config))
    }

    /// The derivation itself; `config` must be valid.
    fn build(config: ScheduleConfig) -> Self {
        let n = config.num_train_timesteps;
        let betas: Vec<f64> = if n == 1 {
            vec![config.beta_start]
        } else {
            let step = (config.beta_end - config.beta_start) / (n - 1) as f64;
            (0..n)
                .map(|i| {
                    if i + 1 == n {
                        config.beta_end
                    } else {
                        config.beta_start + step * i as f64
                    }
                })
                .collect()
        };
        let mut acc = 1.0f64;
        let alphas_cumprod = betas
            .iter()
            .map(|b| {
                acc *= 1.0 - b;
                acc
            })
            .collect();
        Self {
            config,
            betas,
            alphas_cumprod,
        }
    }

    /// The config this schedule was built from.
    pub fn config(&self) -> &ScheduleConfig {
        &self.config
    }

    /// T, the number of training timesteps.
    pub fn num_train_timesteps(&self) -> usize {
        self.betas.len()
    }

    /// `beta_t` for `t in 0..T`.
    pub fn betas(&self) -> &[f64] {
        &self.betas
    }

    /// `abar_t = prod_{i <= t} (1 - beta_i)` for `t in 0..T` (decreasing, `abar_0 = 1 - beta_0`).
    pub fn alphas_cumprod(&self) -> &[f64] {
        &self.alphas_cumprod
    }

    /// `abar_t`; [`crate::Error::Invalid`] when `t >= T`.
    pub fn alpha_bar(&self, t: usize) -> crate::Result<f64> {
        self.alphas_cumprod.get(t).copied().ok_or_else(|| {
            crate::Error::Invalid(format!(
                "timestep {t} out of range 0..{}",
                self.num_train_timesteps()
            ))
        })
    }

    /// `abar` of a level: `Some(t)` is timestep `t`, `None` the clean sample (`abar = 1`).
    pub fn alpha_bar_at(&self, level: Option<usize>) -> crate::Result<f64> {
        match level {
            Some(t) => self.alpha_bar(t),
            None => Ok(1.0),
        }
    }

    /// [`Self::alpha_bar`] with a candle error, for the tensor functions.
    pub(super) fn abar(&self, t: usize) -> Result<f64> {
        self.alpha_bar(t).map_err(candle_core::Error::wrap)
    }

    /// [`Self::alpha_bar_at`] with a candle error.
    pub(super) fn abar_at(&self, level: Option<usize>) -> Result<f64> {
        self.alpha_bar_at(level).map_err(candle_core::Error::wrap)
    }

    /// Forward noising `x_t = sqrt(abar_t) x0 + sqrt(1 - abar_t) noise`.
    ///
    /// `x0` and `noise` have the same shape `(N, ...)` (e.g. `(N, C, D, H, W)`); `t` holds one
    /// timestep per batch item (`t.len() == N`), or a single timestep for the whole batch.
    pub fn q_sample(&self, x0: &Tensor, t: &[usize], noise: &Tensor) -> Result<Tensor> {
        let abar = self.batch_abar(x0, t)?;
        let c0: Vec<f64> = abar.iter().map(|a| a.sqrt()).collect();
        let c1: Vec<f64> = abar.iter().map(|a| (1.0 - a).sqrt()).collect();
        lin_comb(x0, &c0, noise, &c1)
    }

    /// The clean sample implied by a noise prediction:
    /// `x0 = (x_t - sqrt(1 - abar_t) eps) / sqrt(abar_t)` (the preview of DESIGN §4).
    ///
    /// Batch and `t` rules as in [`Self::q_sample`].
    pub fn x0_from_eps(&self, x_t: &Tensor, t: &[usize], eps: &Tensor) -> Result<Tensor> {
        let abar = self.batch_abar(x_t, t)?;
        let cx: Vec<f64> = abar.iter().map(|a| (1.0 / a).sqrt()).collect();
        let ce: Vec<f64> = abar.iter().map(|a| -(1.0 / a - 1.0).sqrt()).collect();
        lin_comb(x_t, &cx, eps, &ce)
    }

    /// The noise implied by a clean-sample prediction:
    /// `eps = (x_t - sqrt(abar_t) x0) / sqrt(1 - abar_t)`, the inverse of [`Self::x0_from_eps`].
    ///
    /// Batch and `t` rules as in [`Self::q_sample`].
    pub fn eps_from_x0(&self, x_t: &Tensor, t: &[usize], x0: &Tensor) -> Result<Tensor> {
        let abar = self.batch_abar(x_t, t)?;
        let cx: Vec<f64> = abar.iter().map(|a| 1.0 / (1.0 - a).sqrt()).collect();
        let c0: Vec<f64> = abar.iter().map(|a| -(a / (1.0 - a)).sqrt()).collect();
        lin_comb(x_t, &cx, x0, &c0)
    }

    /// What the network predicts.
    pub fn prediction(&self) -> Prediction {
        self.config.prediction
    }

    /// The noise a network output stands for at `x_t`: the output itself for an eps-model,
    /// `sqrt(abar_t) v + sqrt(1 - abar_t) x_t` for a v-model. Batch and `t` rules as in
    /// [`Self::q_sample`].
    pub fn eps_from_output(&self, x_t: &Tensor, t: &[usize], output: &Tensor) -> Result<Tensor> {
        let abar = self.batch_abar(x_t, t)?;
        match self.config.prediction {
            Prediction::Epsilon => Ok(output.clone()),
            Prediction::V => {
                let cv: Vec<f64> = abar.iter().map(|a| a.sqrt()).collect();
                let cx: Vec<f64> = abar.iter().map(|a| (1.0 - a).sqrt()).collect();
                lin_comb(output, &cv, x_t, &cx)
            }
        }
    }

    /// What the network should output for `x_t = q_sample(x0, t, noise)`: `noise` for an
    /// eps-model, `v = sqrt(abar_t) noise - sqrt(1 - abar_t) x0` for a v-model. Batch and `t`
    /// rules as in [`Self::q_sample`].
    pub fn target(&self, x0: &Tensor, t: &[usize], noise: &Tensor) -> Result<Tensor> {
        let abar = self.batch_abar(x0, t)?;
        match self.config.prediction {
            Prediction::Epsilon => Ok(noise.clone()),
            Prediction::V => {
                let cn: Vec<f64> = abar.iter().map(|a| a.sqrt()).collect();
                let c0: Vec<f64> = abar.iter().map(|a| -(1.0 - a).sqrt()).collect();
                lin_comb(noise, &cn, x0, &c0)
            }
        }
    }

    /// `abar` per batch item of `x`, checking that `t` has one entry per item (or just one).
    fn batch_abar(&self, x: &Tensor, t: &[usize]) -> Result<Vec<f64>> {
        let n = x.dims().first().copied().ok_or_else(|| {
            invalid("diffusion: expected a batched tensor (N, ...), got a scalar")
        })?;
        if t.is_empty() || (t.len() != 1 && t.len() != n) {
            return Err(invalid(format!(
                "diffusion: {} timesteps for a batch of {n} (need {n} or 1)",
                t.len()
            )));
        }
        t.iter().map(|&t| self.abar(t)).collect()
    }
}

/// `ca * a + cb * b` with one coefficient per batch item (leading dimension) or one for all.
pub(super) fn lin_comb(a: &Tensor, ca: &[f64], b: &Tensor, cb: &[f64]) -> Result<Tensor> {
    if a.dims() != b.dims() {
        return Err(invalid(format!(
            "diffusion: shape mismatch {:?} vs {:?}",
            a.dims(),
            b.dims()
        )));
    }
    if ca.len() != cb.len() || ca.is_empty() {
        return Err(invalid("diffusion: coefficient count mismatch"));
    }
    if ca.len() == 1 {
        return a.affine(ca[0], 0.0)? + b.affine(cb[0], 0.0)?;
    }
    let ta = per_item(a, ca)?;
    let tb = per_item(b, cb)?;
    a.broadcast_mul(&ta)? + b.broadcast_mul(&tb)?
}

/// Coefficients as an `(N, 1, .., 1)` tensor matching `x`'s rank, dtype and device.
fn per_item(x: &Tensor, c: &[f64]) -> Result<Tensor> {
    let mut shape = vec![1usize; x.rank()];
    if let Some(first) = shape.first_mut() {
        *first = c.len();
    }
    if x.dtype() == DType::F64 {
        Tensor::from_vec(c.to_vec(), shape, x.device())
    } else {
        let v: Vec<f32> = c.iter().map(|&v| v as f32).collect();
        Tensor::from_vec(v, shape, x.device())?.to_dtype(x.dtype())
    }
}
