//! Diffusion schedules and samplers for the wavelet-domain decoder (DESIGN §3-§5).
//!
//! Everything here is model-agnostic: the U-Net is an `FnMut(&Tensor, usize) -> Result<Tensor>`
//! that predicts epsilon for a batch at one timestep (a v-model's output converted by
//! [`NoiseSchedule::eps_from_output`]; [`Prediction`] says which the config's network is). Scalar schedule math is done in `f64`;
//! the tensors (any device, usually `f32`) only ever see the final per-step coefficients.
//!
//! - [`ScheduleConfig`] / [`NoiseSchedule`]: linear betas (T = 1000, 1e-4..0.02 by default),
//!   `alphas_cumprod`, forward noising [`NoiseSchedule::q_sample`] and the conversions
//!   [`NoiseSchedule::x0_from_eps`] / [`NoiseSchedule::eps_from_x0`], all with a per-item
//!   timestep for a batch.
//! - [`NoiseSchedule::ddpm_step`]: ancestral DDPM step with Ho et al.'s posterior and the
//!   "fixed small" variance ([`Posterior`]).
//! - [`NoiseSchedule::ddim_step`]: DDIM step with `eta` (Song et al. eq. 12) between any two
//!   timesteps, and [`NoiseSchedule::ddim_invert_step`], its deterministic inverse direction.
//! - [`respaced_timesteps`]: the decreasing timesteps of an `n`-step sampler that starts at a
//!   given `t` ("trailing" spacing, see there for whether 0 is included).
//! - [`NoiseSchedule::ddim_sample`] / [`NoiseSchedule::ddim_invert`]: the generic loops, with
//!   a per-step callback ([`SampleStep`]) for previews and cancellation.
//! - [`TimestepSampler`]: uniform or small-t-weighted training timesteps, with the loss
//!   weight that keeps the weighted objective unbiased.
//! - [`RandomSource`] / [`SeededRng`] / [`randn`]: the explicit, seedable noise source
//!   (candle's CPU `randn` cannot be seeded, and the engine does not depend on `rand`).
//!
//! # Timestep convention
//!
//! Timesteps are 0-based indices `t in 0..T`, as in guided-diffusion: `x_t` has noise level
//! `abar_t = prod_{i <= t} (1 - beta_i)`, so even `t = 0` carries a little noise
//! (`abar_0 = 1 - beta_start`). The clean sample (called `x0` throughout) sits one level
//! below `t = 0`; wherever a function takes a level as `Option<usize>`, `None` is the clean
//! sample (its `abar` is exactly 1). A sampler therefore always ends with a step
//! `t -> None`, and an inversion starts with one from `None`.

mod ddim;
mod ddpm;
mod respacing;
mod rng;
mod sampling;
mod schedule;
mod timestep_sampler;

#[cfg(test)]
mod tests;

pub use ddim::StepOutput;
pub use ddpm::Posterior;
pub use respacing::respaced_timesteps;
pub use rng::{RandomSource, SeededRng, randn, randn_like};
pub use sampling::{InversionTimestep, SampleStep};
pub use schedule::{NoiseSchedule, Prediction, ScheduleConfig};
pub use timestep_sampler::{TimestepSampler, TimestepSampling};

/// A candle error carrying [`crate::Error::Invalid`] (bad timestep, shape or parameter).
pub(crate) fn invalid(msg: impl Into<String>) -> candle_core::Error {
    candle_core::Error::wrap(crate::Error::Invalid(msg.into()))
}
