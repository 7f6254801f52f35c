//! Coupled neural shape optimisation (DESIGN §4, paper Sections 4.2-4.4): from a shape's
//! partially noised coarse volume x_t and code z0, the feature volume F0 = U-Net output block
//! J; then Adam so that F sampled at the edit's points Gamma matches the target values V (L1).
//! The operators (copy, resize, delete, drag) build Gamma and V; this module only optimises.
//!
//! What moves ([`OptimizedVariables`]): z alone, as the paper does, or x_t (alone or with z),
//! as DragDiffusion optimises its noisy latent. With the shipped model z steers the whole shape
//! (a delete by z emptied the region and everything else with it), so the default moves x_t,
//! only within reach of the edit ([`CnsSession::set_x_t_support`]), starting from the operator
//! applied to x_t itself ([`CnsSession::set_x_t_start`]: the source pasted at a copy's target,
//! empty space in a delete's region); F then pulls the start toward what the model expects.
//!
//! Stopping: the paper's loss rule (below a third of the unedited shape's mismatch, i.e. of the
//! first loss when the start is x_t itself), a plateau rule (the loss fell by under 5% over
//! the last 10 steps), the target source's goal (drag), or the budget (300 steps).

pub mod coords;
pub mod sample;

use candle_core::{Device, Tensor, Var};
use glam::Vec3;
use serde::{Deserialize, Serialize};

use crate::diffusion::{NoiseSchedule, SeededRng, randn_like};
use crate::model::{FeatureCut, UNet};
use crate::nn::optim::{AdamW, AdamWConfig};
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
    /// What the optimisation moves: z alone (the paper), or z and x_t together.
    #[serde(default)]
    pub variables: OptimizedVariables,
    /// Adam learning rate on x_t (when it is optimised).
    #[serde(default = "default_x_t_lr")]
    pub x_t_lr: f64,
    /// Also stop once the loss fell by less than this fraction over the last
    /// [`Self::plateau_steps`] steps (0: never).
    #[serde(default = "default_plateau_ratio")]
    pub plateau_ratio: f32,
    /// The window of the plateau rule.
    #[serde(default = "default_plateau_steps")]
    pub plateau_steps: usize,
    /// Start the x_t optimisation from the operator applied to x_t (see
    /// [`CnsSession::set_x_t_start`]) instead of x_t itself.
    #[serde(default = "default_true")]
    pub x_t_start_from_operator: bool,
    /// x_t changes only within this many F cells of where the edit acts (0: anywhere).
    #[serde(default = "default_x_t_radius")]
    pub x_t_radius: f32,
}

fn default_plateau_ratio() -> f32 {
    0.05
}

fn default_true() -> bool {
    true
}

fn default_plateau_steps() -> usize {
    10
}

fn default_x_t_radius() -> f32 {
    0.5
}

fn default_x_t_lr() -> f64 {
    0.1
}

/// The unknowns of the co-optimisation.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OptimizedVariables {
    /// The code z only, as the paper does: every change goes through the global code.
    Z,
    /// The code z and the partially noised volume x_t: F follows through both, and x_t's
    /// spatial layout keeps the change near the edited cells.
    ZAndXt,
    /// x_t alone (the code stays z0): the most local; with an x_t support (see
    /// [`CnsSession::set_x_t_support`]) nothing outside it changes before the decode. The
    /// default: with the shipped model, z moves the whole shape (see `docs/EVAL.md`).
    #[default]
    Xt,
}

impl OptimizedVariables {
    fn z(self) -> bool {
        matches!(self, Self::Z | Self::ZAndXt)
    }

    fn x_t(self) -> bool {
        matches!(self, Self::Xt | Self::ZAndXt)
    }
}

impl Default for CnsConfig {
    fn default() -> Self {
        Self {
            t: 200,
            lr: 3e-2,
            max_steps: 300,
            stop_ratio: 1.0 / 3.0,
            seed: 0,
            variables: OptimizedVariables::Xt,
            x_t_lr: default_x_t_lr(),
            x_t_radius: default_x_t_radius(),
            x_t_start_from_operator: true,
            plateau_ratio: default_plateau_ratio(),
            plateau_steps: default_plateau_steps(),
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
    /// The x_t to decode from: the session's own, or the optimised one.
    pub x_t: Tensor,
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
    /// Where x_t may change (`[1, 1, s, s, s]`, 1 inside), when limited.
    x_t_mask: Option<Tensor>,
    /// The x_t update the optimisation starts from (zero: x_t itself).
    x_t_start: Option<Tensor>,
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
        let c = |e: candle_core::Error| Error::from_candle("edit setup", e);
        let mut rng = SeededRng::new(config.seed);
        let noise = randn_like(x0, &mut rng).map_err(c)?;
        let x_t = schedule.q_sample(x0, &[config.t], &noise).map_err(c)?;
        Self::from_x_t(unet, x_t, z0, config)
    }

    /// A session over an already computed x_t (e.g. from DDIM inversion).
    pub fn from_x_t(unet: &'m UNet, x_t: Tensor, z0: &Tensor, config: CnsConfig) -> Result<Self> {
        let c = |e: candle_core::Error| Error::from_candle("edit setup", e);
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
            x_t_mask: None,
            x_t_start: None,
        })
    }

    /// Starts the x_t optimisation from the operator applied to x_t itself: each x_t cell
    /// within reach of a target point `p` of `moves` ((target, source) pairs in F cells) takes
    /// x_t's value at the matching point of the source, `source + (cell - p)` (the nearest
    /// target wins). So a copy starts with the source's x_t pasted at the target, a delete
    /// with empty space in the region.
    pub fn set_x_t_start(&mut self, moves: &[(Vec3, Vec3)]) -> Result<()> {
        if moves.is_empty() {
            self.x_t_start = None;
            return Ok(());
        }
        let c = |e: candle_core::Error| Error::from_candle("x_t start", e);
        let (_, channels, s, _, _) = self.x_t.dims5().map_err(c)?;
        let (_, _, m, _, _) = self.f0.dims5().map_err(c)?;
        let ratio = m as f32 / s as f32;
        let to_f = |i: usize| (i as f32 + 0.5) * ratio - 0.5;
        let reach = 0.5 * 3f32.sqrt() * ratio.max(1.0);
        let mut cells = Vec::new();
        let mut sources = Vec::new();
        for i in 0..s {
            for j in 0..s {
                for k in 0..s {
                    let q = Vec3::new(to_f(i), to_f(j), to_f(k));
                    let nearest = moves
                        .iter()
                        .map(|(p, src)| (p.distance_squared(q), *p, *src))
                        .min_by(|a, b| a.0.total_cmp(&b.0));
                    if let Some((d2, p, src)) = nearest
                        && d2 <= reach * reach
                    {
                        cells.push((i * s + j) * s + k);
                        // F-cell point -> x_t-cell point.
                        sources.push((src + (q - p) + Vec3::splat(0.5)) / ratio - Vec3::splat(0.5));
                    }
                }
            }
        }
        if cells.is_empty() {
            self.x_t_start = None;
            return Ok(());
        }
        let picked = sample_trilinear(&self.x_t, &sources)
            .and_then(|t| t.to_dtype(candle_core::DType::F32))
            .and_then(|t| t.to_vec2::<f32>())
            .map_err(c)?;
        let now = self
            .x_t
            .to_dtype(candle_core::DType::F32)
            .and_then(|t| t.flatten_all())
            .and_then(|t| t.to_vec1::<f32>())
            .map_err(c)?;
        let n = s * s * s;
        let mut delta = vec![0f32; channels * n];
        for (ch, row) in picked.iter().enumerate() {
            for (&cell, &v) in cells.iter().zip(row) {
                delta[ch * n + cell] = v - now[ch * n + cell];
            }
        }
        let delta = Tensor::from_vec(delta, self.x_t.dims(), self.x_t.device())
            .and_then(|t| t.to_dtype(self.x_t.dtype()))
            .map_err(c)?;
        self.x_t_start = Some(delta);
        Ok(())
    }

    /// Limits the x_t update to the cells of x_t within reach of `points` (F-cell coordinates
    /// with a radius in F cells each, e.g. the edit's Gamma and the drags' paths). No points:
    /// no limit.
    pub fn set_x_t_support(&mut self, points: &[(Vec3, f32)]) -> Result<()> {
        if points.is_empty() {
            self.x_t_mask = None;
            return Ok(());
        }
        let c = |e: candle_core::Error| Error::from_candle("x_t support", e);
        let (_, _, s, _, _) = self.x_t.dims5().map_err(c)?;
        let (_, _, m, _, _) = self.f0.dims5().map_err(c)?;
        // x_t cell centre -> F-cell coordinates (both cell-centred over the same cube).
        let ratio = m as f32 / s as f32;
        let to_f = |i: usize| (i as f32 + 0.5) * ratio - 0.5;
        let mut mask = vec![0f32; s * s * s];
        for i in 0..s {
            for j in 0..s {
                for k in 0..s {
                    let q = Vec3::new(to_f(i), to_f(j), to_f(k));
                    if points.iter().any(|(p, r)| p.distance_squared(q) <= r * r) {
                        mask[(i * s + j) * s + k] = 1.0;
                    }
                }
            }
        }
        let mask = Tensor::from_vec(mask, (1, 1, s, s, s), self.x_t.device())
            .and_then(|m| m.to_dtype(self.x_t.dtype()))
            .map_err(c)?;
        self.x_t_mask = Some(mask);
        Ok(())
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
        sample_trilinear(&self.f0, points).map_err(|e| Error::from_candle("sampling F0", e))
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
        let c = |e: candle_core::Error| Error::from_candle("edit optimisation", e);
        let z = Var::from_tensor(&self.z0).map_err(c)?;
        let adam_config = |lr| AdamWConfig {
            lr,
            weight_decay: 0.0,
            ..AdamWConfig::default()
        };
        let mut adam =
            AdamW::new(vec![("z".into(), z.clone())], adam_config(self.config.lr)).map_err(c)?;
        let variables = self.config.variables;
        // x_t = x_t0 + mask * delta, with Adam on delta.
        let mut x_t = if variables.x_t() {
            let start = match &self.x_t_start {
                Some(d) => d.clone(),
                None => self.x_t.zeros_like().map_err(c)?,
            };
            let delta = Var::from_tensor(&start).map_err(c)?;
            let adam = AdamW::new(
                vec![("x_t".into(), delta.clone())],
                adam_config(self.config.x_t_lr),
            )
            .map_err(c)?;
            Some((delta, adam))
        } else {
            None
        };
        let current_x_t = |delta: &Var| -> candle_core::Result<Tensor> {
            let d = match &self.x_t_mask {
                Some(mask) => delta.as_tensor().broadcast_mul(mask)?,
                None => delta.as_tensor().clone(),
            };
            self.x_t.detach() + d
        };
        let protect = match protect {
            Some(p) if !p.points.is_empty() => Some((p.points.as_slice(), p.values.detach())),
            _ => None,
        };
        let j = self.unet.config().feature_block;
        let mut losses = Vec::new();
        let mut reference: Option<f32> = None;
        let mut stop = StopReason::Budget;
        for step in 1..=self.config.max_steps {
            let x_t_now = match &x_t {
                Some((delta, _)) => current_x_t(delta).map_err(c)?,
                None => self.x_t.clone(),
            };
            let z_now = if variables.z() {
                z.as_tensor().clone()
            } else {
                self.z0.clone()
            };
            let cut = self
                .unet
                .features(&x_t_now, &self.t, &z_now, j)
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
            if reference.is_none() {
                // The loss rule measures against the unedited shape's mismatch: F0's.
                reference = Some(if self.x_t_start.is_some() && variables.x_t() {
                    l1(&self.f0, &targets.points, &targets.values)
                        .and_then(|l| l.to_scalar::<f32>())
                        .map_err(c)?
                } else {
                    loss_value
                });
            }
            on_step(&StepView {
                report: StepReport {
                    step,
                    loss: loss_value,
                },
                protect_loss: protect_value,
                cut: &cut,
                x_t: &x_t_now,
            })?;
            if source.loss_rule()
                && loss_value < self.config.stop_ratio * reference.unwrap_or(loss_value)
            {
                stop = StopReason::LossRule;
                break;
            }
            let w = self.config.plateau_steps;
            if source.loss_rule()
                && self.config.plateau_ratio > 0.0
                && w > 0
                && losses.len() > w
                && loss_value > (1.0 - self.config.plateau_ratio) * losses[losses.len() - 1 - w]
            {
                stop = StopReason::Plateau;
                break;
            }
            let grads = loss.backward().map_err(c)?;
            if variables.z() {
                adam.step(&grads, self.config.lr, 1.0).map_err(c)?;
            }
            if let Some((_, adam)) = x_t.as_mut() {
                adam.step(&grads, self.config.x_t_lr, 1.0).map_err(c)?;
            }
        }
        Ok(Optimized {
            z: z.as_tensor().detach(),
            x_t: match &x_t {
                Some((delta, _)) => current_x_t(delta).map_err(c)?.detach(),
                None => self.x_t.clone(),
            },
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
    /// The x_t this step ran on (the preview's x0_hat is taken from it).
    pub x_t: &'a Tensor,
}

/// Why the optimisation stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StopReason {
    /// The loss fell below `stop_ratio` of its first value.
    LossRule,
    /// The loss stopped falling (the plateau rule).
    Plateau,
    /// The target source reached its goal (drag: the point is at the target).
    Goal,
    /// The step budget ran out.
    Budget,
    /// No optimisation ran (an edit in `geometry` mode).
    Skipped,
}

#[cfg(test)]
pub(crate) mod test_support;
#[cfg(test)]
mod tests;
