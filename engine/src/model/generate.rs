//! Generating coarse volumes with a shape model: DDIM from pure noise, from the sketch or from
//! a partially noised `x_t`, conditioned on a code z, optionally with code guidance
//! ([`CodeGuidance`]); and the z refinement of DESIGN §3 (Adam on z against the diffusion loss
//! of one input shape).

use candle_core::{Module, Tensor, Var};

use super::weights::ShapeModel;
use crate::diffusion::{NoiseSchedule, SeededRng, randn, randn_like};
use crate::nn::optim::{AdamW, AdamWConfig};
use crate::{Error, Result};

fn cerr(e: candle_core::Error) -> Error {
    Error::from_candle("shape model", e)
}

/// Settings of the z refinement (DESIGN §3: a few hundred Adam steps at lr 5e-2 on a GPU;
/// far fewer by default here).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RefineConfig {
    /// Adam steps on z (0: keep the encoder's code).
    pub steps: usize,
    /// Adam learning rate.
    pub lr: f64,
    /// Noisy copies of the input per step (each with its own t and noise).
    pub batch: usize,
    /// Largest timestep drawn (edits decode from t <= 200, so small t matter most).
    pub max_t: usize,
    /// Seed of the timesteps and noise.
    pub seed: u64,
}

impl Default for RefineConfig {
    fn default() -> Self {
        Self {
            steps: 0,
            lr: 5e-2,
            batch: 4,
            max_t: 500,
            seed: 0,
        }
    }
}

/// Guidance of the sampler by the code: each step's noise prediction is pushed away from the
/// prediction with a `reference` code (the prior's mean: what any shape shares) along what
/// the sample's own code changes, `scale` times as far (1: no guidance). The model was not
/// trained with a null code, so the mean code stands in for classifier-free guidance's
/// unconditional branch; it costs a second U-Net pass per step (batched).
#[derive(Clone, Debug)]
pub struct CodeGuidance {
    /// The reference code, `[1, z_dim]`.
    pub reference: Tensor,
    /// How far along the code's change to go (1: the plain prediction).
    pub scale: f64,
}

impl ShapeModel {
    /// The noise schedule the model was trained with.
    pub fn schedule(&self) -> Result<NoiseSchedule> {
        NoiseSchedule::new(self.config.schedule)
    }

    /// The diffusion loss of the clean coarse volume `x0` (`[1, c, s, s, s]`) with code `z`
    /// (`[1, z_dim]`): the mean squared error of the predicted noise over `timesteps`, one
    /// noised copy each (fixed noise from `seed`), in one batched U-Net call. How well the
    /// model explains a shape: low on the shapes it was trained on, high on shapes unlike them.
    pub fn denoising_error(
        &self,
        x0: &Tensor,
        z: &Tensor,
        timesteps: &[usize],
        seed: u64,
    ) -> Result<f64> {
        let mse = self
            .denoising_loss(x0, z, timesteps, seed)?
            .to_scalar::<f32>()
            .map_err(cerr)?;
        Ok(f64::from(mse))
    }

    /// [`Self::denoising_error`] and its gradient with respect to the code `z` (`z_dim`
    /// values): one backward through the same batched U-Net call. How hard the shape pulls
    /// at the code: small where the model explains the shape with it (what the z refinement
    /// would follow, at the price of one step instead of ten).
    pub fn denoising_error_and_gradient(
        &self,
        x0: &Tensor,
        z: &Tensor,
        timesteps: &[usize],
        seed: u64,
    ) -> Result<(f64, Vec<f32>)> {
        let var = Var::from_tensor(&z.detach()).map_err(cerr)?;
        let loss = self.denoising_loss(x0, var.as_tensor(), timesteps, seed)?;
        let error = f64::from(loss.to_scalar::<f32>().map_err(cerr)?);
        let grads = loss.backward().map_err(cerr)?;
        let gradient = match grads.get(var.as_tensor()) {
            Some(g) => g.flatten_all().and_then(|g| g.to_vec1()).map_err(cerr)?,
            // A code the U-Net ignores (e.g. zero-initialised z layers) has no gradient.
            None => vec![0.0; var.elem_count()],
        };
        Ok((error, gradient))
    }

    /// [`Self::denoising_error`] as a scalar tensor: differentiable in `z` (and `x0`) when
    /// they are variables.
    pub fn denoising_loss(
        &self,
        x0: &Tensor,
        z: &Tensor,
        timesteps: &[usize],
        seed: u64,
    ) -> Result<Tensor> {
        let k = timesteps.len();
        if k == 0 {
            return Err(Error::Invalid(
                "no timesteps for the denoising error".into(),
            ));
        }
        let schedule = self.schedule()?;
        let dims = x0.dims().to_vec();
        let mut batch_dims = dims.clone();
        batch_dims[0] = k;
        let x0s = x0
            .broadcast_as(batch_dims.as_slice())
            .and_then(|t| t.contiguous())
            .map_err(cerr)?;
        let mut rng = SeededRng::new(seed);
        let noise = randn_like(&x0s, &mut rng).map_err(cerr)?;
        let x_t = schedule.q_sample(&x0s, timesteps, &noise).map_err(cerr)?;
        let t = Tensor::from_vec(
            timesteps.iter().map(|&t| t as f32).collect::<Vec<_>>(),
            k,
            x0.device(),
        )
        .map_err(cerr)?;
        let z = z
            .broadcast_as((k, z.dim(1).map_err(cerr)?))
            .and_then(|z| z.contiguous())
            .map_err(cerr)?;
        let output = self.unet.forward(&x_t, &t, &z).map_err(cerr)?;
        let eps = schedule
            .eps_from_output(&x_t, timesteps, &output)
            .map_err(cerr)?;
        (eps - noise)
            .and_then(|d| d.sqr())
            .and_then(|d| d.mean_all())
            .map_err(cerr)
    }

    /// Predicted noise for `x` (`[b, c, s, s, s]`) at timestep `t` (the same for the whole
    /// batch) with codes `z` (`[b, z_dim]`, or `[1, z_dim]` broadcast to the batch).
    pub fn eps(&self, x: &Tensor, t: usize, z: &Tensor) -> candle_core::Result<Tensor> {
        let b = x.dim(0)?;
        let tt = Tensor::full(t as f32, b, x.device())?;
        let z = if z.dim(0)? == b {
            z.clone()
        } else {
            z.broadcast_as((b, z.dim(1)?))?.contiguous()?
        };
        let output = self.unet.forward(x, &tt, &z)?;
        self.schedule()
            .map_err(candle_core::Error::wrap)?
            .eps_from_output(x, &[t], &output)
    }

    /// Deterministic DDIM (eta = 0) from `x_t` at timestep `t_start` to a clean coarse volume
    /// in `steps` model calls, conditioned on `z`.
    pub fn denoise(
        &self,
        x_t: &Tensor,
        t_start: usize,
        z: &Tensor,
        steps: usize,
    ) -> Result<Tensor> {
        let schedule = self.schedule()?;
        let mut rng = SeededRng::new(0);
        schedule
            .ddim_sample(|x, t| self.eps(x, t, z), x_t, t_start, steps, 0.0, &mut rng)
            .map_err(cerr)
    }

    /// A new coarse volume for code `z` (`[b, z_dim]`), denoised in `steps` DDIM steps from
    /// where the model starts its chain: its sketch of z noised to the sketch's `start_t`
    /// when it has one, else seeded pure noise at the last timestep.
    pub fn generate(&self, z: &Tensor, seed: u64, steps: usize) -> Result<Tensor> {
        self.generate_with_eta(z, seed, steps, 0.0)
    }

    /// [`Self::generate`] with the DDIM noise scale `eta` in [0, 1]: 0 is the deterministic
    /// chain, 1 adds the DDPM posterior's noise at every step (drawn from the same seed), which
    /// lets the chain correct its own early errors.
    pub fn generate_with_eta(
        &self,
        z: &Tensor,
        seed: u64,
        steps: usize,
        eta: f64,
    ) -> Result<Tensor> {
        let start = self.config.sketch.as_ref().map(|s| s.start_t);
        self.generate_from(z, seed, steps, eta, start)
    }

    /// [`Self::generate_with_eta`] from a chosen start: `sketch_t = Some(t)` noises the
    /// sketch of z to timestep t (0: the sketch itself is the result), which needs a model
    /// with a sketch; `None` starts from seeded pure noise at the last timestep, as a model
    /// without one does.
    pub fn generate_from(
        &self,
        z: &Tensor,
        seed: u64,
        steps: usize,
        eta: f64,
        sketch_t: Option<usize>,
    ) -> Result<Tensor> {
        self.generate_guided(z, seed, steps, eta, sketch_t, None)
    }

    /// The noise predicted for `x` with codes `z`, pushed along what the codes change:
    /// `eps(z_ref) + scale (eps(z) - eps(z_ref))` with the guidance's reference code, both in
    /// one batched U-Net call (scale 1 is [`Self::eps`] itself).
    pub fn eps_guided(
        &self,
        x: &Tensor,
        t: usize,
        z: &Tensor,
        guidance: &CodeGuidance,
    ) -> candle_core::Result<Tensor> {
        let b = x.dim(0)?;
        let d = z.dim(1)?;
        let z = z.broadcast_as((b, d))?;
        let reference = guidance.reference.broadcast_as((b, d))?;
        let both = self.eps(
            &Tensor::cat(&[x, x], 0)?,
            t,
            &Tensor::cat(&[&z, &reference], 0)?.contiguous()?,
        )?;
        let conditional = both.narrow(0, 0, b)?;
        let unconditional = both.narrow(0, b, b)?;
        let push = ((conditional - &unconditional)? * guidance.scale)?;
        unconditional + push
    }

    /// [`Self::generate_from`] with code guidance (`None`: the plain chain).
    pub fn generate_guided(
        &self,
        z: &Tensor,
        seed: u64,
        steps: usize,
        eta: f64,
        sketch_t: Option<usize>,
        guidance: Option<&CodeGuidance>,
    ) -> Result<Tensor> {
        if let Some(g) = guidance
            && !(g.scale.is_finite() && g.scale >= 0.0)
        {
            return Err(Error::Invalid(format!(
                "the sampler's guidance scale must be a number >= 0, not {}",
                g.scale
            )));
        }
        if !(0.0..=1.0).contains(&eta) {
            return Err(Error::Invalid(format!(
                "the sampler's eta must be between 0 and 1, not {eta}"
            )));
        }
        let last_t = self.config.schedule.num_train_timesteps - 1;
        let [c, s, _, _] = self.coarse_shape();
        let b = z.dim(0).map_err(cerr)?;
        let mut rng = SeededRng::new(seed);
        let schedule = self.schedule()?;
        let (x_t, t_start) = match sketch_t {
            None => {
                let noise = randn(&mut rng, (b, c, s, s, s), z.dtype(), z.device());
                (noise.map_err(cerr)?, last_t)
            }
            Some(t) => {
                let Some(sketch) = &self.sketch else {
                    return Err(Error::Invalid(
                        "this model has no sketch to start the sampler from".into(),
                    ));
                };
                if t > last_t {
                    return Err(Error::Invalid(format!(
                        "the sampler cannot start at timestep {t}: the schedule's last is {last_t}"
                    )));
                }
                let x0 = sketch.forward(z).map_err(cerr)?;
                if t == 0 {
                    return Ok(x0);
                }
                let noise = randn_like(&x0, &mut rng).map_err(cerr)?;
                let x_t = schedule.q_sample(&x0, &vec![t; b], &noise).map_err(cerr)?;
                (x_t, t)
            }
        };
        schedule
            .ddim_sample(
                |x, t| match guidance {
                    Some(g) if g.scale != 1.0 => self.eps_guided(x, t, z, g),
                    _ => self.eps(x, t, z),
                },
                &x_t,
                t_start,
                steps,
                eta,
                &mut rng,
            )
            .map_err(cerr)
    }

    /// `x0` forward-noised to timestep `t` with a seeded noise, then denoised in `steps` DDIM
    /// steps with `z`: the round trip an edit makes when nothing is edited.
    pub fn renoise_denoise(
        &self,
        x0: &Tensor,
        z: &Tensor,
        t: usize,
        seed: u64,
        steps: usize,
    ) -> Result<Tensor> {
        let schedule = self.schedule()?;
        let mut rng = SeededRng::new(seed);
        let noise = randn_like(x0, &mut rng).map_err(cerr)?;
        let b = x0.dim(0).map_err(cerr)?;
        let x_t = schedule.q_sample(x0, &vec![t; b], &noise).map_err(cerr)?;
        self.denoise(&x_t, t, z, steps)
    }

    /// `[channels, size, size, size]` of the coarse volume the U-Net works on.
    pub fn coarse_shape(&self) -> [usize; 4] {
        let rep = &self.config.representation;
        let size = rep.resolution >> rep.levels;
        [self.config.unet.in_channels, size, size, size]
    }

    /// Refines the code `z0` (`[1, z_dim]`) of the clean input `x0` (`[1, c, s, s, s]`) by
    /// Adam on the diffusion loss `|eps(q(x0, t, n), t, z) - n|^2`; `on_step(step, loss)`
    /// sees every step and may stop the loop by returning an error.
    pub fn refine_code(
        &self,
        x0: &Tensor,
        z0: &Tensor,
        config: &RefineConfig,
        mut on_step: impl FnMut(usize, f32) -> Result<()>,
    ) -> Result<Tensor> {
        if config.steps == 0 {
            return Ok(z0.detach());
        }
        if config.batch == 0 {
            return Err(Error::Invalid(
                "z refinement needs a batch of at least 1".into(),
            ));
        }
        let schedule = self.schedule()?;
        let max_t = config
            .max_t
            .clamp(1, self.config.schedule.num_train_timesteps);
        let z = Var::from_tensor(&z0.detach()).map_err(cerr)?;
        let mut adam = AdamW::new(
            vec![("z".into(), z.clone())],
            AdamWConfig {
                lr: config.lr,
                weight_decay: 0.0,
                ..AdamWConfig::default()
            },
        )
        .map_err(cerr)?;
        let mut rng = SeededRng::new(config.seed);
        let b = config.batch;
        let dims = x0.dims().to_vec();
        let xb = x0
            .broadcast_as([vec![b], dims[1..].to_vec()].concat())
            .and_then(|t| t.contiguous())
            .map_err(cerr)?;
        for step in 1..=config.steps {
            use crate::diffusion::RandomSource;
            let ts: Vec<usize> = (0..b).map(|_| rng.below(max_t as u64) as usize).collect();
            let noise = randn_like(&xb, &mut rng).map_err(cerr)?;
            let x_t = schedule.q_sample(&xb, &ts, &noise).map_err(cerr)?;
            let t = Tensor::from_vec(
                ts.iter().map(|&t| t as f32).collect::<Vec<_>>(),
                b,
                x0.device(),
            )
            .map_err(cerr)?;
            let zb = z
                .as_tensor()
                .broadcast_as((b, z.dim(1).map_err(cerr)?))
                .map_err(cerr)?;
            let loss = self
                .unet
                .forward(&x_t, &t, &zb)
                .and_then(|output| schedule.eps_from_output(&x_t, &ts, &output))
                .and_then(|eps| (eps - &noise)?.sqr()?.mean_all())
                .map_err(cerr)?;
            on_step(step, loss.to_scalar::<f32>().map_err(cerr)?)?;
            let grads = loss.backward().map_err(cerr)?;
            adam.step(&grads, config.lr, 1.0).map_err(cerr)?;
        }
        Ok(z.as_tensor().detach())
    }
}

#[cfg(test)]
mod tests {
    use candle_core::{DType, Device};
    use candle_nn::{VarBuilder, VarMap};

    use super::*;
    use crate::model::ModelConfig;

    /// A model of `config` with every weight random (a fresh one zero-initialises its output
    /// convolutions, so nothing would depend on z).
    fn random_model(config: ModelConfig, seed: u64) -> ShapeModel {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let model = ShapeModel::from_var_builder(vb, config).unwrap();
        let mut rng = SeededRng::new(seed);
        for var in varmap.all_vars() {
            let r = randn_like(var.as_tensor(), &mut rng).unwrap();
            var.set(&(r * 0.2).unwrap()).unwrap();
        }
        model
    }

    /// A tiny model with every weight random.
    fn tiny_model() -> ShapeModel {
        random_model(ModelConfig::tiny(8, 16), 11)
    }

    /// The largest absolute difference between two tensors.
    fn max_diff(x: &Tensor, y: &Tensor) -> f32 {
        let d = (x - y).unwrap().abs().unwrap().max_all().unwrap();
        d.to_scalar::<f32>().unwrap()
    }

    /// The deterministic DDIM in `steps` steps from the seeded pure noise of `seed` at the last
    /// timestep, with `z` (`[b, z_dim]`): what `generate` was before it took an eta or a sketch.
    fn noise_chain(model: &ShapeModel, z: &Tensor, seed: u64, steps: usize) -> Tensor {
        let [c, s, _, _] = model.coarse_shape();
        let b = z.dim(0).unwrap();
        let noise = randn(
            &mut SeededRng::new(seed),
            (b, c, s, s, s),
            DType::F32,
            &Device::Cpu,
        );
        let last_t = model.config.schedule.num_train_timesteps - 1;
        model.denoise(&noise.unwrap(), last_t, z, steps).unwrap()
    }

    #[test]
    fn generate_is_deterministic_and_shaped() {
        let model = tiny_model();
        let z = Tensor::ones((2, model.config.unet.z_dim), DType::F32, &Device::Cpu).unwrap();
        let a = model.generate(&z, 7, 3).unwrap();
        let b = model.generate(&z, 7, 3).unwrap();
        let c = model.generate(&z, 8, 3).unwrap();
        let [ch, s, _, _] = model.coarse_shape();
        assert_eq!(a.dims(), &[2, ch, s, s, s]);
        assert_eq!(max_diff(&a, &b), 0.0);
        assert!(max_diff(&a, &c) > 0.0, "another seed gives another sample");
    }

    #[test]
    fn stochastic_generation_is_seeded_and_differs_from_the_deterministic_chain() {
        let model = tiny_model();
        let z = Tensor::ones((1, model.config.unet.z_dim), DType::F32, &Device::Cpu).unwrap();
        // At eta 0 the chain is the deterministic DDIM from the seed's noise (what `generate`
        // was before it took an eta).
        let deterministic = noise_chain(&model, &z, 7, 3);
        let zero_eta = model.generate_with_eta(&z, 7, 3, 0.0).unwrap();
        assert_eq!(max_diff(&deterministic, &zero_eta), 0.0);
        assert_eq!(max_diff(&model.generate(&z, 7, 3).unwrap(), &zero_eta), 0.0);
        let a = model.generate_with_eta(&z, 7, 3, 1.0).unwrap();
        let b = model.generate_with_eta(&z, 7, 3, 1.0).unwrap();
        assert_eq!(max_diff(&a, &b), 0.0, "the same seed, the same sample");
        assert!(
            max_diff(&a, &deterministic) > 1e-3,
            "eta 1 adds noise along the chain"
        );
        for bad in [-0.1, 1.5, f64::NAN] {
            let err = model.generate_with_eta(&z, 7, 3, bad).unwrap_err();
            assert!(err.to_string().contains("eta"), "{err}");
        }
    }

    #[test]
    fn a_model_with_a_sketch_starts_its_chain_there() {
        let plain = tiny_model();
        let z = Tensor::ones((2, plain.config.unet.z_dim), DType::F32, &Device::Cpu).unwrap();
        let err = plain.generate_from(&z, 7, 3, 0.0, Some(400)).unwrap_err();
        assert!(err.to_string().contains("no sketch"), "{err}");
        // The same tiny model with a random sketch beside it.
        let mut config = plain.config.clone();
        let sketch = crate::model::SketchConfig::tiny(8, config.unet.z_dim);
        config.sketch = Some(sketch.clone());
        config.validate().unwrap();
        let sketched = random_model(config, 5);
        let model = ShapeModel {
            sketch: sketched.sketch.clone(),
            config: sketched.config.clone(),
            ..plain.clone()
        };
        let by_default = model.generate(&z, 7, 3).unwrap();
        let at_start = model
            .generate_from(&z, 7, 3, 0.0, Some(sketch.start_t))
            .unwrap();
        assert_eq!(max_diff(&by_default, &at_start), 0.0);
        // From noise the sketch plays no part: the deterministic DDIM from the seed's noise,
        // which is what the model without a sketch generates.
        let chain = noise_chain(&model, &z, 7, 3);
        let from_noise = model.generate_from(&z, 7, 3, 0.0, None).unwrap();
        assert_eq!(max_diff(&from_noise, &chain), 0.0);
        assert_eq!(max_diff(&plain.generate(&z, 7, 3).unwrap(), &chain), 0.0);
        assert!(max_diff(&by_default, &from_noise) > 1e-3);
        // At t = 0 the sketch is the result; a start past the schedule is refused.
        let sketch_out = model.sketch.as_ref().unwrap().forward(&z).unwrap();
        let at_zero = model.generate_from(&z, 7, 3, 0.0, Some(0)).unwrap();
        assert_eq!(max_diff(&sketch_out, &at_zero), 0.0);
        assert!(max_diff(&sketch_out, &by_default) > 1e-3);
        let err = model.generate_from(&z, 7, 3, 0.0, Some(1000)).unwrap_err();
        assert!(err.to_string().contains("1000"), "{err}");
    }

    #[test]
    fn code_guidance_extrapolates_the_codes_change() {
        let model = tiny_model();
        let d = model.config.unet.z_dim;
        let [c, s, _, _] = model.coarse_shape();
        let x = randn(
            &mut SeededRng::new(2),
            (2, c, s, s, s),
            DType::F32,
            &Device::Cpu,
        )
        .unwrap();
        let z = randn(&mut SeededRng::new(3), (2, d), DType::F32, &Device::Cpu).unwrap();
        let reference = Tensor::zeros((1, d), DType::F32, &Device::Cpu).unwrap();
        let guided = |scale| CodeGuidance {
            reference: reference.clone(),
            scale,
        };
        let t = 600;
        let conditional = model.eps(&x, t, &z).unwrap();
        let unconditional = model.eps(&x, t, &reference).unwrap();
        // Scale 1 is the plain prediction, 0 the reference code's, 3 three times its change.
        let at_one = model.eps_guided(&x, t, &z, &guided(1.0)).unwrap();
        assert!(max_diff(&at_one, &conditional) < 1e-5);
        let at_zero = model.eps_guided(&x, t, &z, &guided(0.0)).unwrap();
        assert!(max_diff(&at_zero, &unconditional) < 1e-5);
        let at_three = model.eps_guided(&x, t, &z, &guided(3.0)).unwrap();
        let expected = ((&conditional - &unconditional).unwrap() * 3.0)
            .and_then(|d| d + &unconditional)
            .unwrap();
        assert!(max_diff(&at_three, &expected) < 1e-4);
        assert!(max_diff(&at_three, &conditional) > 1e-3, "the push is felt");
        // The chain: scale 1 is the plain chain bit for bit, another scale another sample;
        // a negative or non-finite scale is refused.
        let plain = model.generate_from(&z, 7, 3, 0.0, None).unwrap();
        let one = model
            .generate_guided(&z, 7, 3, 0.0, None, Some(&guided(1.0)))
            .unwrap();
        assert_eq!(max_diff(&plain, &one), 0.0);
        let two = model
            .generate_guided(&z, 7, 3, 0.0, None, Some(&guided(2.0)))
            .unwrap();
        assert!(max_diff(&plain, &two) > 1e-3);
        for bad in [-1.0, f64::NAN, f64::INFINITY] {
            let err = model
                .generate_guided(&z, 7, 3, 0.0, None, Some(&guided(bad)))
                .unwrap_err();
            assert!(err.to_string().contains("guidance"), "{err}");
        }
    }

    #[test]
    fn refinement_moves_z_and_can_be_stopped() {
        let model = tiny_model();
        let [ch, s, _, _] = model.coarse_shape();
        let mut rng = SeededRng::new(3);
        let x0 = randn(&mut rng, (1, ch, s, s, s), DType::F32, &Device::Cpu).unwrap();
        let z0 = Tensor::zeros((1, model.config.unet.z_dim), DType::F32, &Device::Cpu).unwrap();
        let cfg = RefineConfig {
            steps: 12,
            lr: 0.1,
            batch: 2,
            max_t: 1000,
            seed: 1,
        };
        let mut losses = Vec::new();
        let z = model
            .refine_code(&x0, &z0, &cfg, |_, l| {
                losses.push(l);
                Ok(())
            })
            .unwrap();
        assert_eq!(losses.len(), 12);
        let moved = (&z - &z0).unwrap().abs().unwrap().sum_all().unwrap();
        assert!(moved.to_scalar::<f32>().unwrap() > 0.0, "z changed");
        let mut calls = 0;
        let stopped = model.refine_code(&x0, &z0, &cfg, |step, _| {
            calls += 1;
            if step == 2 {
                Err(Error::Cancelled)
            } else {
                Ok(())
            }
        });
        assert!(matches!(stopped, Err(Error::Cancelled)));
        assert_eq!(calls, 2);
    }

    #[test]
    fn the_denoising_gradient_matches_finite_differences() {
        let model = tiny_model();
        let [ch, s, _, _] = model.coarse_shape();
        let mut rng = SeededRng::new(5);
        let x0 = randn(&mut rng, (1, ch, s, s, s), DType::F32, &Device::Cpu).unwrap();
        let zd = model.config.unet.z_dim;
        let z = (randn(&mut rng, (1, zd), DType::F32, &Device::Cpu).unwrap() * 0.5).unwrap();
        let ts = [25, 150, 400];
        let (error, g) = model.denoising_error_and_gradient(&x0, &z, &ts, 3).unwrap();
        assert_eq!(g.len(), zd);
        let direct = model.denoising_error(&x0, &z, &ts, 3).unwrap();
        assert!((error - direct).abs() < 1e-6, "{error} vs {direct}");
        let norm = g.iter().map(|v| f64::from(*v).powi(2)).sum::<f64>().sqrt();
        assert!(norm > 0.0, "the code matters to the loss");
        // Along the gradient and along a random direction, the central difference of the
        // error equals the gradient's dot product with the direction.
        let random: Vec<f32> = randn(&mut rng, zd, DType::F32, &Device::Cpu)
            .unwrap()
            .to_vec1()
            .unwrap();
        for dir in [g.clone(), random] {
            let len = dir
                .iter()
                .map(|v| f64::from(*v).powi(2))
                .sum::<f64>()
                .sqrt();
            let unit: Vec<f32> = dir.iter().map(|v| (f64::from(*v) / len) as f32).collect();
            let h = 1e-2f32;
            let at = |sign: f32| {
                let u = Tensor::from_vec(unit.clone(), (1, zd), &Device::Cpu).unwrap();
                let zz = (&z + (u * f64::from(sign * h)).unwrap()).unwrap();
                model.denoising_error(&x0, &zz, &ts, 3).unwrap()
            };
            let numeric = (at(1.0) - at(-1.0)) / (2.0 * f64::from(h));
            let analytic: f64 = g
                .iter()
                .zip(&unit)
                .map(|(a, b)| f64::from(*a) * f64::from(*b))
                .sum();
            assert!(
                (numeric - analytic).abs() < 0.02 * norm,
                "numeric {numeric}, analytic {analytic}, |g| {norm}"
            );
        }
    }
}
