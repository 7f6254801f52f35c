//! `cns-edit sample`: new shapes from a model's prior: codes drawn from the fitted Gaussian
//! over training codes, coarse volumes denoised with them (from the model's sketch of the code
//! noised to a middle timestep when it has one, else from seeded noise), details added by the
//! detail decoder. Writes one mesh per shape and a PNG grid of them all.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use cns_edit_engine::candle_core::{Device, Tensor};
use cns_edit_engine::diffusion::SeededRng;
use cns_edit_engine::geometry::{Volume, export, marching_cubes};
use cns_edit_engine::model::ShapeModel;
use cns_edit_engine::model::generate::CodeGuidance;
use cns_edit_engine::model::prior::{LatentPrior, PRIOR_FILE};
use cns_edit_engine::model::sampler_defaults::{self, SamplerDefaults};
use indicatif::{ProgressBar, ProgressStyle};

use crate::cli::render::{render_grid, save_png};

/// Arguments of `cns-edit sample`.
#[derive(Debug, Args)]
pub struct SampleArgs {
    /// Model folder (default: the shipped bench model).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// How many shapes.
    #[arg(long, default_value_t = 16)]
    pub count: usize,
    /// The sampler's seed, steps and noise.
    #[command(flatten)]
    pub sampler: SamplerArgs,
    /// Output folder: `sample_NNN.glb` and `grid.png`.
    #[arg(long)]
    pub out: PathBuf,
    /// Replace files that exist.
    #[arg(long)]
    pub force: bool,
}

/// How samples are drawn from the prior: shared by `sample` and `eval-samples`.
#[derive(Debug, Args)]
pub struct SamplerArgs {
    /// Seed of the codes and the noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// DDIM steps from where the chain starts.
    #[arg(long, default_value_t = 25)]
    pub steps: usize,
    /// DDIM noise scale: 0 the deterministic chain, 1 the DDPM posterior's noise each step
    /// (default: the model folder's `sampler.json`, else 0).
    #[arg(long)]
    pub eta: Option<f64>,
    /// Code guidance: each step's noise prediction pushed this many times as far along what
    /// the sample's code changes against the prior's mean code (1: none; costs a second U-Net
    /// pass per step; default: the model folder's `sampler.json`, else 1).
    #[arg(long)]
    pub guidance: Option<f64>,
    /// The codes' temperature in (0, 1]: their offsets from the prior's mean scaled by it
    /// (1: the fitted prior itself).
    #[arg(long, default_value_t = 1.0)]
    pub temperature: f64,
    /// Where the chain starts.
    #[command(flatten)]
    pub start: ChainStartArgs,
}

/// Where a chain from a code starts: shared by the sampler and `eval-recon`'s `generate`.
#[derive(Clone, Copy, Debug, Args)]
pub struct ChainStartArgs {
    /// Start from the model's sketch of the code noised to this timestep (default: the
    /// model's `sketch.start_t`; 0 takes the sketch itself). Needs a model with a sketch.
    #[arg(long, conflicts_with = "from_noise")]
    pub start_t: Option<usize>,
    /// Start from pure noise at the last timestep even when the model has a sketch.
    #[arg(long)]
    pub from_noise: bool,
}

impl ChainStartArgs {
    /// The sketch timestep the chain starts at for `model` (`None`: pure noise), refusing a
    /// `--start-t` that the model cannot use.
    pub fn sketch_t(&self, model: &ShapeModel) -> Result<Option<usize>> {
        if self.from_noise {
            return Ok(None);
        }
        let last = model.config.schedule.num_train_timesteps - 1;
        match (self.start_t, &model.config.sketch) {
            (Some(_), None) => {
                bail!(
                    "--start-t: this model has no sketch to start from (see `train --only sketch`)"
                )
            }
            (Some(t), Some(_)) if t > last => {
                bail!("--start-t {t} is past the schedule's last timestep {last}")
            }
            (Some(t), Some(_)) => Ok(Some(t)),
            (None, sketch) => Ok(sketch.as_ref().map(|s| s.start_t)),
        }
    }
}

impl SamplerArgs {
    /// Refuses settings the sampler cannot run with, naming the flag.
    pub fn check(&self) -> Result<()> {
        if self.steps == 0 {
            bail!("--steps must be at least 1");
        }
        for (flag, problem) in [
            ("--eta", self.eta.and_then(sampler_defaults::eta_problem)),
            (
                "--guidance",
                self.guidance.and_then(sampler_defaults::guidance_problem),
            ),
        ] {
            if let Some(problem) = problem {
                bail!("{flag} {problem}");
            }
        }
        if !(self.temperature > 0.0 && self.temperature <= 1.0) {
            bail!("--temperature must be in (0, 1], not {}", self.temperature);
        }
        Ok(())
    }

    /// These settings with the model folder `dir`'s defaults ([`SamplerDefaults`]) where a
    /// flag was not given: what [`sample_volumes`] and the reports use.
    pub fn with_model_defaults(&self, dir: &Path) -> Result<Self> {
        let defaults = SamplerDefaults::load(dir)?;
        Ok(Self {
            eta: Some(self.eta.unwrap_or(defaults.eta)),
            guidance: Some(self.guidance.unwrap_or(defaults.guidance)),
            ..*self
        })
    }

    /// The DDIM noise scale these settings run with (0 where neither the flag nor a model's
    /// defaults set it).
    pub fn eta(&self) -> f64 {
        self.eta.unwrap_or(SamplerDefaults::default().eta)
    }

    /// The code guidance these settings run with (1, none, where neither the flag nor a
    /// model's defaults set it).
    pub fn guidance(&self) -> f64 {
        self.guidance.unwrap_or(SamplerDefaults::default().guidance)
    }
}

/// Where a chain with `sketch_t` ([`ChainStartArgs::sketch_t`]) starts, in words for reports.
pub fn chain_start_name(sketch_t: Option<usize>) -> String {
    match sketch_t {
        Some(t) => format!("the sketch at t = {t}"),
        None => "pure noise".to_owned(),
    }
}

/// Draws `count` shapes from the prior of `model` (coarse volumes, then the TSDFs).
pub fn sample_volumes(
    model: &ShapeModel,
    prior: &LatentPrior,
    count: usize,
    sampler: &SamplerArgs,
    mut on_shape: impl FnMut(usize),
) -> Result<Vec<Volume>> {
    let SamplerArgs {
        seed,
        steps,
        temperature,
        start,
        ..
    } = *sampler;
    let eta = sampler.eta();
    let guidance = sampler.guidance();
    let sketch_t = start.sketch_t(model)?;
    let device = Device::Cpu;
    let mut rng = SeededRng::new(seed);
    let z = prior.sample_at(count, &mut rng, &device, temperature)?;
    // Scale 1 is the plain chain: the engine then makes no second pass.
    let guidance = CodeGuidance {
        reference: Tensor::from_slice(&prior.mean, (1, prior.dim()), &device)?,
        scale: guidance,
    };
    let mut volumes = Vec::with_capacity(count);
    for (chunk, start) in (0..count).step_by(8).enumerate() {
        let n = (count - start).min(8);
        let zc: Tensor = z.narrow(0, start, n)?;
        let chunk_seed = seed.wrapping_add(1 + chunk as u64);
        let x0 = model.generate_guided(&zc, chunk_seed, steps, eta, sketch_t, Some(&guidance))?;
        for i in 0..n {
            volumes.push(model.decode(&x0.narrow(0, i, 1)?)?);
            on_shape(start + i);
        }
    }
    Ok(volumes)
}

/// Runs `cns-edit sample`.
pub fn sample(args: &SampleArgs) -> Result<()> {
    if args.count == 0 {
        bail!("--count must be at least 1");
    }
    args.sampler.check()?;
    let (dir, model) = crate::assets::load_model(args.model.as_deref(), "bench")?;
    let sampler = args.sampler.with_model_defaults(&dir)?;
    let prior = LatentPrior::load(&dir).with_context(|| {
        format!(
            "the model in {} has no code prior ({PRIOR_FILE}); write one with `cns-edit export-model`",
            dir.display()
        )
    })?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let bar = ProgressBar::new(args.count as u64);
    bar.set_style(
        ProgressStyle::with_template("sample [{bar:30}] {pos}/{len} shapes ({elapsed})")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    let started = Instant::now();
    let volumes = sample_volumes(&model, &prior, args.count, &sampler, |_| bar.inc(1))?;
    bar.finish_and_clear();
    let secs = started.elapsed().as_secs_f64();
    for (i, v) in volumes.iter().enumerate() {
        let path = args.out.join(format!("sample_{i:03}.glb"));
        let mesh = marching_cubes::extract(v, 0.0);
        export::save_mesh(&mesh, &path, args.force)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    let grid = render_grid(&volumes, None, 256);
    let grid_path = args.out.join("grid.png");
    save_png(&grid, &grid_path, args.force)?;
    println!(
        "{} shapes in {secs:.1} s ({:.2} s each) -> {} and {}",
        volumes.len(),
        secs / volumes.len() as f64,
        args.out.display(),
        grid_path.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sampler(eta: f64, guidance: f64, temperature: f64) -> SamplerArgs {
        SamplerArgs {
            seed: 0,
            steps: 25,
            eta: Some(eta),
            guidance: Some(guidance),
            temperature,
            start: ChainStartArgs {
                start_t: None,
                from_noise: false,
            },
        }
    }

    #[test]
    fn the_sampler_settings_are_checked_by_flag() {
        sampler(0.0, 1.0, 1.0).check().expect("the defaults");
        sampler(1.0, 3.0, 0.5).check().expect("in range");
        for (args, flag) in [
            (sampler(1.5, 1.0, 1.0), "--eta"),
            (sampler(0.0, -1.0, 1.0), "--guidance"),
            (sampler(0.0, f64::NAN, 1.0), "--guidance"),
            (sampler(0.0, 1.0, 0.0), "--temperature"),
            (sampler(0.0, 1.0, 1.2), "--temperature"),
        ] {
            let err = args.check().expect_err(flag).to_string();
            assert!(err.contains(flag), "{err}");
        }
        let mut none = sampler(0.0, 1.0, 1.0);
        none.steps = 0;
        assert!(none.check().unwrap_err().to_string().contains("--steps"));
    }
}
