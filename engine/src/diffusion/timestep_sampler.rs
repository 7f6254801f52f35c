//! Training timesteps: uniform, or weighted towards the small t that edits decode from.
//!
//! Edits only ever decode from `t <= 200` (DESIGN §5), so training may spend more of its
//! samples there, as long as large t are still trained (sampling from pure noise must keep
//! working). [`TimestepSampling::Weighted`] draws `t` uniformly from `0..=small_t_max` with
//! probability `small_t_prob` and uniformly from `small_t_max + 1..T` otherwise.
//!
//! Two ways to use it, and they optimise different things:
//!
//! - Multiply each sample's loss by [`TimestepSampler::loss_weight`]`(t) = (1 / T) / p(t)`:
//!   importance sampling. The expected weighted loss equals the uniform-t objective exactly
//!   (`E_p[w(t) L(t)] = sum_t L(t) / T`), so the model is trained on the same objective as with
//!   uniform t; the weights average 1 under `p`. Only the gradient noise changes (less for
//!   the oversampled small t, more for the rest).
//! - Ignore the weights: the objective itself becomes `sum_t p(t) L(t)`, i.e. small t weigh
//!   more, which is what "weight small t more" asks for. Since every `p(t) > 0`
//!   (`0 < small_t_prob < 1` is enforced), every t is still trained.

use serde::{Deserialize, Serialize};

use super::RandomSource;

/// How training timesteps are drawn (the serialisable part of the training config).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum TimestepSampling {
    /// Uniform over `0..T`.
    #[default]
    Uniform,
    /// `t <= small_t_max` with probability `small_t_prob` (uniform within each part).
    Weighted {
        /// The largest "small" timestep (e.g. 200, the edits' t); must be below `T - 1`.
        small_t_max: usize,
        /// Probability of drawing a small timestep, strictly between 0 and 1.
        small_t_prob: f32,
    },
}

/// A [`TimestepSampling`] validated against the number of training timesteps.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TimestepSampler {
    sampling: TimestepSampling,
    num_train_timesteps: usize,
}

impl TimestepSampler {
    /// Checks the parameters against `T = num_train_timesteps`
    /// ([`crate::Error::Invalid`]: `T == 0`, `small_t_max >= T - 1`, or `small_t_prob`
    /// not strictly inside `(0, 1)`).
    pub fn new(sampling: TimestepSampling, num_train_timesteps: usize) -> crate::Result<Self> {
        if num_train_timesteps == 0 {
            return Err(crate::Error::Invalid(
                "timestep sampler: num_train_timesteps must be at least 1".into(),
            ));
        }
        if let TimestepSampling::Weighted {
            small_t_max,
            small_t_prob,
        } = sampling
        {
            if small_t_max + 1 >= num_train_timesteps {
                return Err(crate::Error::Invalid(format!(
                    "timestep sampler: small_t_max = {small_t_max} leaves no large timesteps \
                     (T = {num_train_timesteps})"
                )));
            }
            if !(small_t_prob > 0.0 && small_t_prob < 1.0) {
                return Err(crate::Error::Invalid(format!(
                    "timestep sampler: small_t_prob must be in (0, 1), got {small_t_prob}"
                )));
            }
        }
        Ok(Self {
            sampling,
            num_train_timesteps,
        })
    }

    /// The uniform sampler over `0..T`.
    pub fn uniform(num_train_timesteps: usize) -> crate::Result<Self> {
        Self::new(TimestepSampling::Uniform, num_train_timesteps)
    }

    /// The distribution this sampler draws from.
    pub fn sampling(&self) -> TimestepSampling {
        self.sampling
    }

    /// T.
    pub fn num_train_timesteps(&self) -> usize {
        self.num_train_timesteps
    }

    /// One timestep in `0..T`.
    pub fn sample(&self, rng: &mut impl RandomSource) -> usize {
        let n = self.num_train_timesteps;
        match self.sampling {
            TimestepSampling::Uniform => rng.below(n as u64) as usize,
            TimestepSampling::Weighted {
                small_t_max,
                small_t_prob,
            } => {
                if rng.next_f64() < f64::from(small_t_prob) {
                    rng.below(small_t_max as u64 + 1) as usize
                } else {
                    small_t_max + 1 + rng.below((n - small_t_max - 1) as u64) as usize
                }
            }
        }
    }

    /// `n` independent timesteps.
    pub fn sample_batch(&self, n: usize, rng: &mut impl RandomSource) -> Vec<usize> {
        (0..n).map(|_| self.sample(rng)).collect()
    }

    /// The probability `p(t)` of drawing `t` (0 for `t >= T`).
    pub fn probability(&self, t: usize) -> f64 {
        let n = self.num_train_timesteps;
        if t >= n {
            return 0.0;
        }
        match self.sampling {
            TimestepSampling::Uniform => 1.0 / n as f64,
            TimestepSampling::Weighted {
                small_t_max,
                small_t_prob,
            } => {
                let p = f64::from(small_t_prob);
                if t <= small_t_max {
                    p / (small_t_max + 1) as f64
                } else {
                    (1.0 - p) / (n - small_t_max - 1) as f64
                }
            }
        }
    }

    /// The importance weight `(1 / T) / p(t)` that makes the expected weighted loss equal
    /// the uniform-t objective (1 for [`TimestepSampling::Uniform`]; 0 for `t >= T`). See the
    /// module docs for when to apply it.
    pub fn loss_weight(&self, t: usize) -> f32 {
        let p = self.probability(t);
        if p > 0.0 {
            (1.0 / (self.num_train_timesteps as f64 * p)) as f32
        } else {
            0.0
        }
    }

    /// [`Self::loss_weight`] for each timestep of a batch.
    pub fn loss_weights(&self, t: &[usize]) -> Vec<f32> {
        t.iter().map(|&t| self.loss_weight(t)).collect()
    }
}
