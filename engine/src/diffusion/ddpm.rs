//! Ancestral DDPM sampling (Ho et al. 2020): the posterior `q(x_{t-1} | x_t, x0)` and one
//! reverse step with the "fixed small" variance.

use candle_core::{Result, Tensor};

use super::schedule::lin_comb;
use super::{NoiseSchedule, RandomSource, StepOutput, invalid, randn_like};

/// The Gaussian posterior `q(x_{t-1} | x_t, x0) = N(coef_x0 x0 + coef_xt x_t, variance)`
/// of Ho et al. eq. 6-7, with `abar_{-1} = 1` (the step from `t = 0` lands on the clean
/// sample: `coef_x0 = 1`, `coef_xt = 0`, `variance = 0`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Posterior {
    /// `beta_t sqrt(abar_{t-1}) / (1 - abar_t)`.
    pub coef_x0: f64,
    /// `(1 - abar_{t-1}) sqrt(alpha_t) / (1 - abar_t)`.
    pub coef_xt: f64,
    /// `beta~_t = beta_t (1 - abar_{t-1}) / (1 - abar_t)`, the "fixed small" variance.
    pub variance: f64,
}

impl NoiseSchedule {
    /// The posterior coefficients at timestep `t` ([`crate::Error::Invalid`] if `t >= T`).
    pub fn posterior(&self, t: usize) -> crate::Result<Posterior> {
        let abar_t = self.alpha_bar(t)?;
        if t == 0 {
            // abar_{-1} = 1: exactly the clean-sample estimate (the general formula gives
            // beta_0 / (1 - abar_0) = 1 only up to rounding).
            return Ok(Posterior {
                coef_x0: 1.0,
                coef_xt: 0.0,
                variance: 0.0,
            });
        }
        let abar_prev = self.alpha_bar(t - 1)?;
        let beta = self.betas()[t];
        let alpha = 1.0 - beta;
        let denom = 1.0 - abar_t;
        Ok(Posterior {
            coef_x0: beta * abar_prev.sqrt() / denom,
            coef_xt: (1.0 - abar_prev) * alpha.sqrt() / denom,
            variance: beta * (1.0 - abar_prev) / denom,
        })
    }

    /// The posterior mean `coef_x0 x0 + coef_xt x_t` at timestep `t` (one `t` for the batch)
    /// and its variance.
    pub fn posterior_mean_variance(
        &self,
        x0: &Tensor,
        x_t: &Tensor,
        t: usize,
    ) -> Result<(Tensor, f64)> {
        let p = self.posterior(t).map_err(candle_core::Error::wrap)?;
        let mean = lin_comb(x0, &[p.coef_x0], x_t, &[p.coef_xt])?;
        Ok((mean, p.variance))
    }

    /// One ancestral DDPM step `x_t -> x_{t-1}` (the clean sample when `t = 0`) from the
    /// model's noise prediction `eps`, with fresh noise from `rng`.
    ///
    /// `x_{t-1} = mu(x0_hat, x_t) + sqrt(beta~_t) z`, `x0_hat` from [`Self::x0_from_eps`]
    /// (not clipped: wavelet coefficients have no fixed range). No noise is drawn, and `rng`
    /// is not advanced, at `t = 0`. For respaced (non-adjacent) steps use
    /// [`Self::ddim_step`] with `eta = 1`, which is the same posterior between any two levels.
    pub fn ddpm_step(
        &self,
        x_t: &Tensor,
        t: usize,
        eps: &Tensor,
        rng: &mut impl RandomSource,
    ) -> Result<StepOutput> {
        let p = self.posterior(t).map_err(candle_core::Error::wrap)?;
        let noise = if p.variance > 0.0 {
            Some(randn_like(x_t, rng)?)
        } else {
            None
        };
        self.ddpm_step_impl(x_t, t, eps, noise.as_ref())
    }

    /// [`Self::ddpm_step`] with the noise `z` given (same shape as `x_t`; ignored at `t = 0`).
    pub fn ddpm_step_with_noise(
        &self,
        x_t: &Tensor,
        t: usize,
        eps: &Tensor,
        noise: &Tensor,
    ) -> Result<StepOutput> {
        self.ddpm_step_impl(x_t, t, eps, Some(noise))
    }

    fn ddpm_step_impl(
        &self,
        x_t: &Tensor,
        t: usize,
        eps: &Tensor,
        noise: Option<&Tensor>,
    ) -> Result<StepOutput> {
        let x0_hat = self.x0_from_eps(x_t, &[t], eps)?;
        let (mean, variance) = self.posterior_mean_variance(&x0_hat, x_t, t)?;
        let sample = match noise {
            Some(z) if variance > 0.0 => {
                if z.dims() != x_t.dims() {
                    return Err(invalid(format!(
                        "ddpm: noise shape {:?} differs from x_t {:?}",
                        z.dims(),
                        x_t.dims()
                    )));
                }
                (mean + z.affine(variance.sqrt(), 0.0)?)?
            }
            _ => mean,
        };
        Ok(StepOutput { sample, x0_hat })
    }
}
