//! Coupled neural shape optimisation (DESIGN §4, paper Sections 4.2-4.4): from a shape's
//! coarse volume x0 and code z0, the partially noised x_t at the edit's t and the feature
//! volume F0 = U-Net output block J; then Adam on z so that F sampled at the edit's points
//! Gamma matches the target values V (L1), until the loss falls below a third of its first
//! value or the step budget ends. The operators (copy, resize, delete, drag) build Gamma and V;
//! this module only optimises.

pub mod coords;
pub mod sample;

use candle_core::{Device, Tensor, Var};
use glam::Vec3;
use serde::{Deserialize, Serialize};

use crate::diffusion::{NoiseSchedule, SeededRng, randn_like};
use crate::model::{FeatureCut, UNet};
use crate::train::optim::{AdamW, AdamWConfig};
use crate::{Error, Result};
pub use sample::sample_trilinear;

/// Settings of the co-optimisation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CnsConfig {
    /// Diffusion timestep of x_t and F (the paper's t = 200).
    pub t: usize,
    /// Adam learning rate on z.
    pub lr: f64,
    /// Step budget.
    pub max_steps: usize,
    /// Stop once the loss is below this fraction of the first step's loss.
    pub stop_ratio: f32,
    /// Seed of the forward-noising of x0 into x_t.
    pub seed: u64,
}

impl Default for CnsConfig {
    fn default() -> Self {
        Self {
            t: 200,
            lr: 3e-2,
            max_steps: 300,
            stop_ratio: 1.0 / 3.0,
            seed: 0,
        }
    }
}

/// Where F should take which values: points in F-cell coordinates (cell centres at integers,
/// axes x, y, z = tensor dims 2, 3, 4) and the target features `[channels, points]`.
#[derive(Clone, Debug)]
pub struct FeatureTargets {
    /// Gamma: where F is sampled.
    pub points: Vec<Vec3>,
    /// V: the values F should take there (treated as constants).
    pub values: Tensor,
}

/// One optimisation step, as reported to the caller.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepReport {
    /// Step number (1-based).
    pub step: usize,
    /// L1 loss before this step's update.
    pub loss: f32,
}

/// The result of [`CnsSession::optimize`].
#[derive(Clone, Debug)]
pub struct Optimized {
    /// The optimised code z_N.
    pub z: Tensor,
    /// Steps taken.
    pub steps: usize,
    /// Loss of each step.
    pub losses: Vec<f32>,
    /// Why it stopped.
    pub stop: StopReason,
}

/// The fixed part of one edit: x_t, t and F0 for a shape.
pub struct CnsSession<'m> {
    unet: &'m UNet,
    config: CnsConfig,
    x_t: Tensor,
    t: Tensor,
    z0: Tensor,
    f0: Tensor,
}

impl<'m> CnsSession<'m> {
    /// Forward-noises `x0` (`[1, c, n, n, n]`) to the config's t with a seeded noise, and
    /// computes F0 with `z0` (`[1, z_dim]`).
    pub fn new(
        unet: &'m UNet,
        schedule: &NoiseSchedule,
        x0: &Tensor,
        z0: &Tensor,
        config: CnsConfig,
    ) -> Result<Self> {
        let c = |e: candle_core::Error| Error::Invalid(format!("edit setup: {e}"));
        let mut rng = SeededRng::new(config.seed);
        let noise = randn_like(x0, &mut rng).map_err(c)?;
        let x_t = schedule.q_sample(x0, &[config.t], &noise).map_err(c)?;
        Self::from_x_t(unet, x_t, z0, config)
    }

    /// A session over an already computed x_t (e.g. from DDIM inversion).
    pub fn from_x_t(unet: &'m UNet, x_t: Tensor, z0: &Tensor, config: CnsConfig) -> Result<Self> {
        let c = |e: candle_core::Error| Error::Invalid(format!("edit setup: {e}"));
        let device: &Device = x_t.device();
        let t = Tensor::new(&[config.t as f32], device).map_err(c)?;
        let j = unet.config().feature_block;
        let f0 = unet
            .features(&x_t, &t, &z0.detach(), j)
            .map_err(c)?
            .features
            .detach();
        Ok(Self {
            unet,
            config,
            x_t,
            t,
            z0: z0.detach(),
            f0,
        })
    }

    /// F0, the unedited feature volume `[1, C, m, m, m]`.
    pub fn f0(&self) -> &Tensor {
        &self.f0
    }

    /// x_t, the partially noised volume the edit decodes from.
    pub fn x_t(&self) -> &Tensor {
        &self.x_t
    }

    /// F0 sampled at `points` (`[C, points]`), e.g. a copy's source values.
    pub fn f0_at(&self, points: &[Vec3]) -> Result<Tensor> {
        sample_trilinear(&self.f0, points).map_err(|e| Error::Invalid(format!("sampling F0: {e}")))
    }

    /// Optimises z from z0 until F[Gamma] matches V. `on_step` sees each step's loss and can
    /// stop the loop (cancel) by returning an error.
    pub fn optimize(
        &self,
        targets: &FeatureTargets,
        mut on_step: impl FnMut(StepReport) -> Result<()>,
    ) -> Result<Optimized> {
        let mut source = targets.clone();
        self.optimize_with(&mut source, None, &mut |view: &StepView<'_>| {
            on_step(view.report)
        })
    }

    /// The general loop: each step runs the U-Net to output block J with the current z
    /// (giving F_k), asks `source` for this step's targets from F_k (`None`: its goal is
    /// reached, stop), takes the L1 loss (plus, with `protect`, the L1 distance of F to its
    /// given values there), shows the step to `on_step` (an error cancels) and makes one
    /// Adam step on z. Stops by the loss rule (when the source uses it), the source's goal, or
    /// the budget.
    pub fn optimize_with(
        &self,
        source: &mut dyn TargetSource,
        protect: Option<&FeatureTargets>,
        on_step: &mut dyn FnMut(&StepView<'_>) -> Result<()>,
    ) -> Result<Optimized> {
        let c = |e: candle_core::Error| Error::Invalid(format!("edit optimisation: {e}"));
        let z = Var::from_tensor(&self.z0).map_err(c)?;
        let mut adam = AdamW::new(
            vec![("z".into(), z.clone())],
            AdamWConfig {
                lr: self.config.lr,
                weight_decay: 0.0,
                ..AdamWConfig::default()
            },
        )
        .map_err(c)?;
        let protect = match protect {
            Some(p) if !p.points.is_empty() => Some((p.points.as_slice(), p.values.detach())),
            _ => None,
        };
        let j = self.unet.config().feature_block;
        let mut losses = Vec::new();
        let mut stop = StopReason::Budget;
        for step in 1..=self.config.max_steps {
            let cut = self
                .unet
                .features(&self.x_t, &self.t, z.as_tensor(), j)
                .map_err(c)?;
            let Some(targets) = source.targets(step, &cut.features.detach())? else {
                stop = StopReason::Goal;
                break;
            };
            if targets.points.is_empty() {
                return Err(Error::Invalid("the edit region is empty".into()));
            }
            let edit_loss = l1(&cut.features, &targets.points, &targets.values).map_err(c)?;
            let loss_value = edit_loss.to_scalar::<f32>().map_err(c)?;
            let (loss, protect_value) = match &protect {
                Some((points, values)) => {
                    let p = l1(&cut.features, points, values).map_err(c)?;
                    let v = p.to_scalar::<f32>().map_err(c)?;
                    ((edit_loss + p).map_err(c)?, v)
                }
                None => (edit_loss, 0.0),
            };
            losses.push(loss_value);
            on_step(&StepView {
                report: StepReport {
                    step,
                    loss: loss_value,
                },
                protect_loss: protect_value,
                cut: &cut,
            })?;
            if source.loss_rule() && loss_value < self.config.stop_ratio * losses[0] {
                stop = StopReason::LossRule;
                break;
            }
            let grads = loss.backward().map_err(c)?;
            adam.step(&grads, self.config.lr, 1.0).map_err(c)?;
        }
        Ok(Optimized {
            z: z.as_tensor().detach(),
            steps: losses.len(),
            losses,
            stop,
        })
    }

    /// The session's settings.
    pub fn config(&self) -> &CnsConfig {
        &self.config
    }

    /// The start code z0.
    pub fn z0(&self) -> &Tensor {
        &self.z0
    }
}

/// Mean absolute difference of F sampled at `points` and `values`.
fn l1(features: &Tensor, points: &[Vec3], values: &Tensor) -> candle_core::Result<Tensor> {
    (sample_trilinear(features, points)? - values)?
        .abs()?
        .mean_all()
}

/// Targets per step: fixed ones (copy, delete, resize, ...) or recomputed from the current F
/// (drag's motion supervision and point tracking).
pub trait TargetSource {
    /// The targets of step `step` (1-based) given the current F (`[1, C, m, m, m]`, detached),
    /// or `None` once the source's goal is reached (the loop stops before updating z).
    fn targets(&mut self, step: usize, features: &Tensor) -> Result<Option<FeatureTargets>>;

    /// Whether the loss rule (stop below `stop_ratio` of the first loss) applies.
    fn loss_rule(&self) -> bool {
        true
    }
}

impl TargetSource for FeatureTargets {
    fn targets(&mut self, _step: usize, _features: &Tensor) -> Result<Option<FeatureTargets>> {
        Ok(Some(self.clone()))
    }
}

/// What the per-step callback of [`CnsSession::optimize_with`] sees.
pub struct StepView<'a> {
    /// Step number and edit loss.
    pub report: StepReport,
    /// The protect term's L1 value (0 without one).
    pub protect_loss: f32,
    /// This step's U-Net pass cut at block J (F_k and what [`UNet::finish`] needs for the
    /// noise prediction, i.e. the preview).
    pub cut: &'a FeatureCut,
}

/// Why the optimisation stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StopReason {
    /// The loss fell below `stop_ratio` of its first value.
    LossRule,
    /// The target source reached its goal (drag: the point is at the target).
    Goal,
    /// The step budget ran out.
    Budget,
}

#[cfg(test)]
pub(crate) mod test_support;
#[cfg(test)]
mod tests;
