//! `cns-edit eval-samples`: how well a model's samples ([`crate::cli::sample`]: codes from
//! the prior, coarse volumes denoised from the model's sketch or from pure noise, details
//! decoded) match real shapes it
//! never trained on. As many validation shapes as samples are the reference set (the first
//! of the split, so that 1-NNA's 0.5 means "indistinguishable"); both sides are meshed at the
//! model's resolution and compared by the Chamfer distance (surface samples to the other's
//! exact surface):
//! MMD, coverage and 1-NNA ([`cns_edit_engine::measure::samples`]). Beside them, what the
//! Chamfer distance hardly sees: how many pieces the samples' solids fall into, against the
//! validation shapes' ([`Parts`]).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use cns_edit_engine::data::representation;
use cns_edit_engine::geometry::Volume;
use cns_edit_engine::geometry::components::components;
use cns_edit_engine::measure::SURFACE_TOLERANCE;
use cns_edit_engine::measure::samples::{SampleQuality, sample_quality};
use cns_edit_engine::measure::surface::SampledSurface;
use cns_edit_engine::model::prior::{LatentPrior, PRIOR_FILE};
use indicatif::{ProgressBar, ProgressStyle};

use crate::cli::dataset::{Validation, ValidationArgs};
use crate::cli::render::{render_grid, save_png};
use crate::cli::sample::{SamplerArgs, chain_start_name, sample_volumes};

/// How a set of shapes falls into pieces: means over the shapes with a solid.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Parts {
    /// Shapes with a solid (the means are over these).
    pub shapes: usize,
    /// Solid components (6-connected) per shape.
    pub components: f64,
    /// Share of each shape's solid in its largest component.
    pub largest_share: f64,
}

impl Parts {
    /// The means over `volumes` (those without a solid are left out); zeros when none has one.
    pub fn of(volumes: &[Volume]) -> Self {
        let parts: Vec<_> = volumes
            .iter()
            .map(|v| components(v, -SURFACE_TOLERANCE))
            .filter_map(|c| c.largest_share().map(|share| (c.count(), share)))
            .collect();
        let n = parts.len().max(1) as f64;
        Self {
            shapes: parts.len(),
            components: parts.iter().map(|p| p.0 as f64).sum::<f64>() / n,
            largest_share: parts.iter().map(|p| p.1).sum::<f64>() / n,
        }
    }
}

/// Arguments of `cns-edit eval-samples`.
#[derive(Debug, Args)]
pub struct EvalSamplesArgs {
    /// The model, the data (the validation split is the reference set).
    #[command(flatten)]
    pub validation: ValidationArgs,
    /// Samples drawn, and validation shapes compared against (at most the split's size).
    #[arg(long, default_value_t = 64)]
    pub count: usize,
    /// The sampler's seed, steps and noise.
    #[command(flatten)]
    pub sampler: SamplerArgs,
    /// Surface samples per shape for the Chamfer distance.
    #[arg(long, default_value_t = 2048)]
    pub points: usize,
    /// Write a PNG grid of the samples here.
    #[arg(long)]
    pub grid: Option<PathBuf>,
    /// Write the metrics as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Replace the grid or JSON file if it exists.
    #[arg(long)]
    pub force: bool,
}

/// Runs `cns-edit eval-samples`.
pub fn eval_samples(args: &EvalSamplesArgs) -> Result<()> {
    if args.count == 0 || args.points == 0 {
        bail!("--count and --points must be at least 1");
    }
    args.sampler.check()?;
    for path in [&args.grid, &args.json].into_iter().flatten() {
        if path.exists() && !args.force {
            bail!("{} exists: pass --force to replace it", path.display());
        }
    }
    let Validation {
        dir,
        model,
        dataset,
        count: available,
    } = args.validation.load()?;
    let sampler = args.sampler.with_model_defaults(&dir)?;
    let prior = LatentPrior::load(&dir).with_context(|| {
        format!(
            "the model in {} has no code prior ({PRIOR_FILE}); write one with `cns-edit export-model`",
            dir.display()
        )
    })?;
    let sketch_t = args.sampler.start.sketch_t(&model)?;
    let count = args.count.min(available);
    if count < args.count {
        tracing::warn!(
            samples = args.count,
            references = count,
            "fewer validation shapes than samples: 1-NNA's 0.5 no longer means indistinguishable"
        );
    }
    let split = dataset.validation();
    let rep = &model.config.representation;
    let bar = ProgressBar::new((args.count + count) as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "eval-samples [{bar:30}] {pos}/{len} shapes ({elapsed}, eta {eta})",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    let started = Instant::now();
    let volumes = sample_volumes(&model, &prior, args.count, &sampler, |_| bar.inc(1))?;
    let sample_secs = started.elapsed().as_secs_f64() / args.count as f64;
    let samples: Vec<SampledSurface> = volumes
        .iter()
        .enumerate()
        .map(|(i, v)| SampledSurface::of_volume(v, args.points, i as u64))
        .collect();
    let mut references = Vec::with_capacity(count);
    let mut truths = Vec::with_capacity(count);
    for i in 0..count {
        let truth = representation::decode(split.coarse(i), Some(split.fine(i)), rep)?;
        references.push(SampledSurface::of_volume(
            &truth,
            args.points,
            1_000_000 + i as u64,
        ));
        truths.push(truth);
        bar.inc(1);
    }
    let sample_parts = Parts::of(&volumes);
    let reference_parts = Parts::of(&truths);
    bar.set_message("distances");
    let quality = sample_quality(&samples, &references)
        .context("neither the samples nor the validation shapes have a surface")?;
    bar.finish_and_clear();
    print_quality(&quality, &dir, args, &sampler, sketch_t, sample_secs);
    println!(
        "pieces: samples {:.2} solid components, {:.1}% of the solid in the largest ({} of {} with a solid); \
         validation shapes {:.2}, {:.1}%",
        sample_parts.components,
        100.0 * sample_parts.largest_share,
        sample_parts.shapes,
        volumes.len(),
        reference_parts.components,
        100.0 * reference_parts.largest_share
    );
    if let Some(path) = &args.grid {
        save_png(&render_grid(&volumes, None, 256), path, args.force)?;
        println!("sample grid: {}", path.display());
    }
    if let Some(path) = &args.json {
        let json = serde_json::to_string_pretty(&serde_json::json!({
            "model": dir,
            "category": model.config.category,
            "samples": quality.samples,
            "drawn": args.count,
            "references": quality.references,
            "seed": args.sampler.seed,
            "ddim_steps": args.sampler.steps,
            "eta": sampler.eta(),
            "guidance": sampler.guidance(),
            "temperature": args.sampler.temperature,
            "sketch_t": sketch_t,
            "points": args.points,
            "mmd": quality.mmd,
            "cov": quality.cov,
            "nna": quality.nna,
            "sample_parts": sample_parts,
            "reference_parts": reference_parts,
            "secs_per_sample": sample_secs,
        }))?;
        cns_edit_engine::geometry::atomic::write_atomic(path, args.force, |w| {
            w.write_all(json.as_bytes())
        })
        .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

fn print_quality(
    q: &SampleQuality,
    dir: &std::path::Path,
    args: &EvalSamplesArgs,
    sampler: &SamplerArgs,
    sketch_t: Option<usize>,
    secs: f64,
) {
    let start = chain_start_name(sketch_t);
    println!(
        "{} samples of {} ({} DDIM steps from {start}, eta {}, guidance {}, temperature {}, seed {}) \
         against {} validation shapes, Chamfer of {} surface points:",
        args.count,
        dir.display(),
        sampler.steps,
        sampler.eta(),
        sampler.guidance(),
        sampler.temperature,
        sampler.seed,
        q.references,
        args.points
    );
    println!(
        "{:>10} {:>10} {:>10} {:>12} {:>10}",
        "MMD", "COV", "1-NNA", "with surface", "s/sample"
    );
    println!(
        "{:>10.5} {:>10.3} {:>10.3} {:>12} {:>10.2}",
        q.mmd, q.cov, q.nna, q.samples, secs
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parts_average_the_shapes_with_a_solid() {
        let n = 12;
        let boxes = |two: bool| {
            Volume::from_fn(n, move |i, j, k| {
                let a = (2..5).contains(&i) && (2..5).contains(&j) && (2..5).contains(&k);
                let b = two && (8..11).contains(&i) && (2..5).contains(&j) && (2..5).contains(&k);
                if a || b { -1.0 } else { 1.0 }
            })
        };
        let empty = Volume::from_fn(n, |_, _, _| 1.0);
        let parts = Parts::of(&[boxes(true), boxes(false), empty.clone()]);
        assert_eq!(parts.shapes, 2);
        assert_eq!(parts.components, 1.5);
        assert_eq!(parts.largest_share, 0.75);
        let none = Parts::of(&[empty]);
        assert_eq!(
            (none.shapes, none.components, none.largest_share),
            (0, 0.0, 0.0)
        );
    }
}
