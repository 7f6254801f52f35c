//! The generic DDIM sampling and inversion loops around an eps-model closure.

use candle_core::{Result, Tensor};

use super::{NoiseSchedule, RandomSource, invalid, respaced_timesteps};

/// What the per-step callback of [`NoiseSchedule::ddim_sample_with_callback`] sees.
#[derive(Clone, Copy, Debug)]
pub struct SampleStep<'a> {
    /// 0-based index of the step (`0..timesteps.len()`).
    pub index: usize,
    /// The timestep the model was called at.
    pub t: usize,
    /// The level the step went to (`None`: the clean sample, always the last step).
    pub t_prev: Option<usize>,
    /// The clean-sample estimate from this step's eps (the preview of DESIGN §4).
    pub x0_hat: &'a Tensor,
    /// The sample after the step (at `t_prev`).
    pub sample: &'a Tensor,
}

/// Which timestep the eps-model is told during DDIM inversion.
///
/// Both are first-order approximations of the inverse of a DDIM step; which keeps unedited
/// regions better is to be measured (DESIGN §4).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum InversionTimestep {
    /// `model(x_t, t)` at the current point and its own level (the explicit Euler step of
    /// the probability-flow ODE towards more noise; exact for a perfect model). From the
    /// clean sample the model is called at `t = 0`.
    #[default]
    Current,
    /// `model(x_t, t_next)`: the current point but the target level, so the inversion step
    /// uses the same timestep as the sampling step it undoes (diffusers'
    /// `DDIMInverseScheduler`, null-text inversion).
    Target,
}

impl NoiseSchedule {
    /// DDIM sampling from `x_t` at timestep `t_start` to the clean sample in `n_steps` model
    /// calls ([`respaced_timesteps`]), with noise scale `eta` (0: deterministic).
    ///
    /// `model(x, t)` predicts eps for the batch `x` at timestep `t`.
    pub fn ddim_sample(
        &self,
        model: impl FnMut(&Tensor, usize) -> Result<Tensor>,
        x_t: &Tensor,
        t_start: usize,
        n_steps: usize,
        eta: f64,
        rng: &mut impl RandomSource,
    ) -> Result<Tensor> {
        let timesteps = respaced_timesteps(self.num_train_timesteps(), n_steps, t_start)
            .map_err(candle_core::Error::wrap)?;
        self.ddim_sample_with_callback(model, x_t, &timesteps, eta, rng, |_| Ok(()))
    }

    /// DDIM sampling over an explicit, strictly decreasing list of timesteps (the model is
    /// called once per entry; the first entry is the level of `x_t`, the last step goes to
    /// the clean sample), calling `on_step` after every step.
    ///
    /// An error from `on_step` stops the loop and is returned (the way to cancel).
    pub fn ddim_sample_with_callback(
        &self,
        mut model: impl FnMut(&Tensor, usize) -> Result<Tensor>,
        x_t: &Tensor,
        timesteps: &[usize],
        eta: f64,
        rng: &mut impl RandomSource,
        mut on_step: impl FnMut(&SampleStep<'_>) -> Result<()>,
    ) -> Result<Tensor> {
        self.check_timesteps(timesteps)?;
        let mut x = x_t.clone();
        for (index, &t) in timesteps.iter().enumerate() {
            let t_prev = timesteps.get(index + 1).copied();
            let eps = model(&x, t)?;
            let out = self.ddim_step(&x, t, t_prev, &eps, eta, rng)?;
            on_step(&SampleStep {
                index,
                t,
                t_prev,
                x0_hat: &out.x0_hat,
                sample: &out.sample,
            })?;
            x = out.sample;
        }
        Ok(x)
    }

    /// Deterministic DDIM inversion of the clean sample `x0` up to timestep `t_end` in
    /// `n_steps` model calls: the levels of [`respaced_timesteps`]`(T, n_steps, t_end)`
    /// visited bottom-up, so that [`Self::ddim_sample`] with the same `(t_end, n_steps)`
    /// and `eta = 0` approximately returns `x0`.
    pub fn ddim_invert(
        &self,
        model: impl FnMut(&Tensor, usize) -> Result<Tensor>,
        x0: &Tensor,
        t_end: usize,
        n_steps: usize,
        eps_at: InversionTimestep,
    ) -> Result<Tensor> {
        let timesteps = respaced_timesteps(self.num_train_timesteps(), n_steps, t_end)
            .map_err(candle_core::Error::wrap)?;
        self.ddim_invert_timesteps(model, x0, &timesteps, eps_at)
    }

    /// DDIM inversion over an explicit timestep list, given in the same strictly decreasing
    /// order as for sampling and walked from its end: clean `-> t_last -> .. -> t_first`.
    pub fn ddim_invert_timesteps(
        &self,
        mut model: impl FnMut(&Tensor, usize) -> Result<Tensor>,
        x0: &Tensor,
        timesteps: &[usize],
        eps_at: InversionTimestep,
    ) -> Result<Tensor> {
        self.check_timesteps(timesteps)?;
        let mut x = x0.clone();
        let mut current: Option<usize> = None;
        for &t_next in timesteps.iter().rev() {
            let t_model = match eps_at {
                InversionTimestep::Current => current.unwrap_or(0),
                InversionTimestep::Target => t_next,
            };
            let eps = model(&x, t_model)?;
            x = self.ddim_invert_step(&x, current, t_next, &eps)?.sample;
            current = Some(t_next);
        }
        Ok(x)
    }

    /// Non-empty, strictly decreasing, all below T.
    fn check_timesteps(&self, timesteps: &[usize]) -> Result<()> {
        let Some(&first) = timesteps.first() else {
            return Err(invalid("sampler: empty timestep list"));
        };
        if first >= self.num_train_timesteps() {
            return Err(invalid(format!(
                "sampler: timestep {first} out of range 0..{}",
                self.num_train_timesteps()
            )));
        }
        if timesteps.windows(2).any(|w| w[1] >= w[0]) {
            return Err(invalid(format!(
                "sampler: timesteps must be strictly decreasing, got {timesteps:?}"
            )));
        }
        Ok(())
    }
}
