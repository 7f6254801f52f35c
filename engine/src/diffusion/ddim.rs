//! DDIM (Song et al. 2021): the generalised step between any two noise levels with `eta`,
//! and the deterministic inversion step towards more noise.

use candle_core::{Result, Tensor};

use super::schedule::lin_comb;
use super::{NoiseSchedule, RandomSource, invalid, randn_like};

/// The result of one sampler step.
#[derive(Clone, Debug)]
pub struct StepOutput {
    /// The sample at the new level (`x_{t_prev}`, or `x_{t'}` for an inversion step).
    pub sample: Tensor,
    /// The clean-sample estimate at the old level, from the eps used for the step.
    pub x0_hat: Tensor,
}

impl NoiseSchedule {
    /// The DDIM noise scale `sigma = eta sqrt((1 - abar_prev) / (1 - abar_t))
    /// sqrt(1 - abar_t / abar_prev)` for the step `t -> t_prev` (`None`: the clean sample).
    ///
    /// `eta = 0` is deterministic DDIM, `eta = 1` the DDPM posterior's standard deviation
    /// between the two levels. Needs `t_prev < t` and `0 <= eta <= 1`.
    pub fn ddim_sigma(&self, t: usize, t_prev: Option<usize>, eta: f64) -> crate::Result<f64> {
        let (abar_t, abar_prev) = self.step_levels(t, t_prev)?;
        if !(0.0..=1.0).contains(&eta) {
            return Err(crate::Error::Invalid(format!(
                "ddim: eta must be in [0, 1], got {eta}"
            )));
        }
        Ok(sigma(abar_t, abar_prev, eta))
    }

    /// One DDIM step `x_t -> x_{t_prev}` (Song et al. eq. 12) for any `t_prev < t`, `None`
    /// being the clean sample:
    ///
    /// `x_prev = sqrt(abar_prev) x0_hat + sqrt(1 - abar_prev - sigma^2) eps + sigma z`,
    /// `x0_hat = (x_t - sqrt(1 - abar_t) eps) / sqrt(abar_t)`, `sigma` from
    /// [`Self::ddim_sigma`]. The noise `z` is drawn from `rng` only when `sigma > 0` (so
    /// `eta = 0`, and every step onto the clean sample, leave `rng` untouched).
    pub fn ddim_step(
        &self,
        x_t: &Tensor,
        t: usize,
        t_prev: Option<usize>,
        eps: &Tensor,
        eta: f64,
        rng: &mut impl RandomSource,
    ) -> Result<StepOutput> {
        let s = self
            .ddim_sigma(t, t_prev, eta)
            .map_err(candle_core::Error::wrap)?;
        let noise = if s > 0.0 {
            Some(randn_like(x_t, rng)?)
        } else {
            None
        };
        self.ddim_step_impl(x_t, t, t_prev, eps, eta, noise.as_ref())
    }

    /// [`Self::ddim_step`] with the noise `z` given (same shape as `x_t`; unused when
    /// `sigma = 0`).
    pub fn ddim_step_with_noise(
        &self,
        x_t: &Tensor,
        t: usize,
        t_prev: Option<usize>,
        eps: &Tensor,
        eta: f64,
        noise: &Tensor,
    ) -> Result<StepOutput> {
        self.ddim_step_impl(x_t, t, t_prev, eps, eta, Some(noise))
    }

    fn ddim_step_impl(
        &self,
        x_t: &Tensor,
        t: usize,
        t_prev: Option<usize>,
        eps: &Tensor,
        eta: f64,
        noise: Option<&Tensor>,
    ) -> Result<StepOutput> {
        let s = self
            .ddim_sigma(t, t_prev, eta)
            .map_err(candle_core::Error::wrap)?;
        let abar_t = self.abar(t)?;
        let abar_prev = self.abar_at(t_prev)?;
        let x0_hat = self.x0_from_eps(x_t, &[t], eps)?;
        // sigma <= sqrt(1 - abar_prev) for eta <= 1; the max only guards rounding.
        let dir = (1.0 - abar_prev - s * s).max(0.0).sqrt();
        let (cx, ce) = transfer_coefficients(abar_t, abar_prev, dir);
        let mut sample = lin_comb(x_t, &[cx], eps, &[ce])?;
        if let Some(z) = noise
            && s > 0.0
        {
            if z.dims() != x_t.dims() {
                return Err(invalid(format!(
                    "ddim: noise shape {:?} differs from x_t {:?}",
                    z.dims(),
                    x_t.dims()
                )));
            }
            sample = (sample + z.affine(s, 0.0)?)?;
        }
        Ok(StepOutput { sample, x0_hat })
    }

    /// One deterministic DDIM inversion step `x_t -> x_{t_next}` towards more noise
    /// (`t_next > t`; `t = None` starts from the clean sample), using the noise `eps`
    /// predicted at the current point:
    ///
    /// `x_next = sqrt(abar_next) x0_hat + sqrt(1 - abar_next) eps`,
    /// `x0_hat = (x_t - sqrt(1 - abar_t) eps) / sqrt(abar_t)`.
    ///
    /// This is the eta = 0 step run backwards; with the exact eps of `x_t` it equals
    /// [`Self::q_sample`] at `t_next` with that eps.
    pub fn ddim_invert_step(
        &self,
        x_t: &Tensor,
        t: Option<usize>,
        t_next: usize,
        eps: &Tensor,
    ) -> Result<StepOutput> {
        if let Some(t) = t
            && t >= t_next
        {
            return Err(invalid(format!(
                "ddim inversion: need t < t_next, got {t} -> {t_next}"
            )));
        }
        let abar_t = self.abar_at(t)?;
        let abar_next = self.abar(t_next)?;
        let x0_hat = match t {
            Some(t) => self.x0_from_eps(x_t, &[t], eps)?,
            None => x_t.clone(),
        };
        let (cx, ce) = transfer_coefficients(abar_t, abar_next, (1.0 - abar_next).sqrt());
        let sample = lin_comb(x_t, &[cx], eps, &[ce])?;
        Ok(StepOutput { sample, x0_hat })
    }

    /// `(abar_t, abar_prev)` of a sampling step, checking `t_prev < t < T`.
    fn step_levels(&self, t: usize, t_prev: Option<usize>) -> crate::Result<(f64, f64)> {
        if let Some(p) = t_prev
            && p >= t
        {
            return Err(crate::Error::Invalid(format!(
                "sampler step: need t_prev < t, got {t} -> {p}"
            )));
        }
        Ok((self.alpha_bar(t)?, self.alpha_bar_at(t_prev)?))
    }
}

/// Song et al.'s sigma for the given levels (`abar_prev >= abar_t`, `abar_t < 1`).
fn sigma(abar_t: f64, abar_prev: f64, eta: f64) -> f64 {
    let v = (1.0 - abar_prev) / (1.0 - abar_t) * (1.0 - abar_t / abar_prev);
    eta * v.max(0.0).sqrt()
}

/// `sqrt(abar_to) x0_hat + dir eps` written directly in `x_t` and `eps` (one rounding step in
/// `f32` instead of two): `x0_hat = sqrt(1 / abar_from) x_t - sqrt(1 / abar_from - 1) eps`.
fn transfer_coefficients(abar_from: f64, abar_to: f64, dir: f64) -> (f64, f64) {
    let cx = (abar_to / abar_from).sqrt();
    let ce = dir - (abar_to * (1.0 / abar_from - 1.0)).sqrt();
    (cx, ce)
}
