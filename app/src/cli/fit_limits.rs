//! `cns-edit fit-limits`: measures how well a model knows the shapes of its validation split
//! (never trained on), each loaded through the editor's own path (encoder, z refinement, x_t,
//! decode, with the default edit settings), and with `--write` stores the limits the editor
//! judges opened shapes by ([`FitLimits`], `fit_limits.json` in the model folder).

use anyhow::{Context, Result, bail};
use clap::Args;
use cns_edit_engine::data::representation;
use cns_edit_engine::edit::model_fit::{FitLimits, LIMITS_FILE, ModelFit};
use cns_edit_engine::edit::{EditConfig, EditEngine};
use indicatif::{ProgressBar, ProgressStyle};

use crate::cli::dataset::{Validation, ValidationArgs};

/// Arguments of `cns-edit fit-limits`.
#[derive(Debug, Args)]
pub struct FitLimitsArgs {
    /// The model, the data and how many validation shapes.
    #[command(flatten)]
    pub validation: ValidationArgs,
    /// Write the limits into the model folder (`fit_limits.json`).
    #[arg(long)]
    pub write: bool,
    /// Replace a `fit_limits.json` already there.
    #[arg(long)]
    pub force: bool,
}

/// Runs `cns-edit fit-limits`.
pub fn fit_limits(args: &FitLimitsArgs) -> Result<()> {
    let limits_path = args.validation.model_dir().join(LIMITS_FILE);
    if args.write && !args.force && limits_path.exists() {
        bail!(
            "{} exists: pass --force to replace it",
            limits_path.display()
        );
    }
    let Validation {
        dir,
        model,
        dataset,
        count,
    } = args.validation.load()?;
    // The editor's own reference (a missing prior is logged, and its measure left out).
    let prior = crate::engine_link::FitReference::load(&dir).prior;
    let rep = model.config.representation.clone();
    let split = dataset.validation();
    let engine = EditEngine::new(model, EditConfig::default())?;
    let bar = ProgressBar::new(count as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "fit-limits [{bar:30}] {pos}/{len} shapes ({elapsed}, eta {eta})",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    let mut fits = Vec::with_capacity(count);
    for i in 0..count {
        let shape = representation::decode(split.coarse(i), Some(split.fine(i)), &rep)?;
        let state = engine
            .from_volume(&shape, &mut |_, _| Ok(()))
            .with_context(|| format!("loading validation shape {}", split.ids()[i]))?;
        let fit = ModelFit::of(&state, prior.as_ref());
        bar.suspend(|| {
            println!(
                "{:<40} IoU {:.4}  code distance {}  denoising error {}  relative error {}",
                split.ids()[i],
                fit.recon_iou,
                fit.code_distance.map_or("-".into(), |d| format!("{d:.3}")),
                fit.denoising_error
                    .map_or("-".into(), |e| format!("{e:.4}")),
                fit.relative_error.map_or("-".into(), |r| format!("{r:.4}"))
            )
        });
        fits.push(fit);
        bar.inc(1);
    }
    bar.finish_and_clear();
    let limits = FitLimits::from_fits(&fits)?;
    let partly = |measured: usize, limit: bool| measured > 0 && !limit;
    if partly(
        fits.iter().filter(|f| f.denoising_error.is_some()).count(),
        limits.max_denoising_error.is_some(),
    ) || partly(
        fits.iter().filter(|f| f.relative_error.is_some()).count(),
        limits.max_relative_error.is_some(),
    ) {
        tracing::warn!(
            "some validation shapes lack a denoising or relative error (an empty volume?): \
             that measure gets no limit"
        );
    }
    println!(
        "{count} validation shapes, model {}: IoU median {:.4}, limit {:.4}; code distance median {}, limit {}",
        dir.display(),
        limits.median_recon_iou,
        limits.min_recon_iou,
        limits
            .median_code_distance
            .map_or("-".into(), |d| format!("{d:.3}")),
        limits
            .max_code_distance
            .map_or("-".into(), |d| format!("{d:.3}")),
    );
    println!(
        "denoising error median {}, limit {}; relative error median {}, limit {}",
        limits
            .median_denoising_error
            .map_or("-".into(), |e| format!("{e:.4}")),
        limits
            .max_denoising_error
            .map_or("-".into(), |e| format!("{e:.4}")),
        limits
            .median_relative_error
            .map_or("-".into(), |r| format!("{r:.4}")),
        limits
            .max_relative_error
            .map_or("-".into(), |r| format!("{r:.4}")),
    );
    let outside = fits.iter().filter(|f| limits.judge(f).is_some()).count();
    println!(
        "validation shapes these limits call unfamiliar: {outside} of {count} ({:.1}%)",
        100.0 * outside as f64 / count.max(1) as f64
    );
    if args.write {
        limits
            .save(&dir, args.force)
            .with_context(|| format!("writing {}", dir.join(LIMITS_FILE).display()))?;
        println!("wrote {}", dir.join(LIMITS_FILE).display());
    }
    Ok(())
}
