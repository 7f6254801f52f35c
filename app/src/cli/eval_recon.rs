//! `cns-edit eval-recon`: how well a model reconstructs the validation split (shapes it never
//! trained on). Each shape is encoded (z from the encoder, optionally refined as in DESIGN §3)
//! and decoded four ways, each scored against the shape's own 64^3 TSDF by occupancy IoU and
//! Chamfer distance, with the time per shape:
//!
//! - `coarse`: the true coarse volume with zero details (the representation's own bound);
//! - `detail`: the true coarse volume through the detail decoder (the decoder's bound);
//! - `renoise`: the coarse volume noised to t = 200 with a fixed seed and denoised with z;
//! - `invert`: the coarse volume DDIM-inverted to t = 200 with z and denoised again (the edit
//!   engine's default x_t: what an edit that changes nothing returns);
//! - `generate`: pure noise denoised with z (the code alone: the latent space's test).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use cns_edit_engine::candle_core::{Device, Tensor};
use cns_edit_engine::data::representation;
use cns_edit_engine::diffusion::InversionTimestep;
use cns_edit_engine::geometry::Volume;
use cns_edit_engine::measure;
use cns_edit_engine::measure::surface::volume_chamfer;
use cns_edit_engine::model::ShapeModel;
use cns_edit_engine::model::generate::RefineConfig;
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use crate::cli::dataset::{Validation, ValidationArgs};

/// Arguments of `cns-edit eval-recon`.
#[derive(Debug, Args)]
pub struct EvalReconArgs {
    /// The model, the data and how many validation shapes.
    #[command(flatten)]
    pub validation: ValidationArgs,
    /// Adam steps of z refinement per shape (0: the encoder's code).
    #[arg(long, default_value_t = 0)]
    pub refine_steps: usize,
    /// DDIM steps of the `renoise` and `generate` decodes.
    #[arg(long, default_value_t = 10)]
    pub steps: usize,
    /// Timestep of the `renoise` and `invert` decodes.
    #[arg(long, default_value_t = 200)]
    pub t: usize,
    /// Surface samples per shape for the Chamfer distance.
    #[arg(long, default_value_t = 2000)]
    pub chamfer_samples: usize,
    /// Write the per-shape numbers and the means as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// The decodes compared, in report order.
pub const MODES: [&str; 5] = ["coarse", "detail", "renoise", "invert", "generate"];

/// Scores of one decode of one shape.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Score {
    /// Occupancy IoU at the model's resolution.
    pub iou: f64,
    /// Chamfer distance (world units over [-1, 1]^3), `None` if a surface is empty.
    pub chamfer: Option<f64>,
    /// Seconds this decode took (encoding and refinement counted in every mode but `coarse`
    /// and `detail`).
    pub secs: f64,
}

/// One validation shape's scores, by mode.
#[derive(Clone, Debug, Serialize)]
pub struct ShapeScores {
    /// The shape id.
    pub id: String,
    /// Scores in [`MODES`] order.
    pub scores: Vec<Score>,
}

/// Means over the evaluated shapes, by mode.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    /// The mode.
    pub mode: String,
    /// Mean occupancy IoU.
    pub iou: f64,
    /// Mean Chamfer distance over the shapes where both surfaces exist.
    pub chamfer: f64,
    /// Mean seconds per shape.
    pub secs: f64,
}

fn score(truth: &Volume, decoded: &Volume, samples: usize, secs: f64) -> Score {
    Score {
        iou: measure::iou(truth, decoded),
        chamfer: volume_chamfer(truth, decoded, samples, 0),
        secs,
    }
}

/// Evaluates `model` on validation records `indices` of the dataset.
pub fn evaluate(
    model: &ShapeModel,
    split: &cns_edit_engine::data::dataset::ShapeSplit,
    indices: &[usize],
    args: &EvalReconArgs,
    mut on_shape: impl FnMut(),
) -> Result<Vec<ShapeScores>> {
    let device = Device::Cpu;
    let rep = &model.config.representation;
    let refine = RefineConfig {
        steps: args.refine_steps,
        ..RefineConfig::default()
    };
    let mut out = Vec::with_capacity(indices.len());
    for &i in indices {
        let truth = representation::decode(split.coarse(i), Some(split.fine(i)), rep)?;
        let mut scores = Vec::with_capacity(MODES.len());

        let started = Instant::now();
        let coarse_only = representation::decode(split.coarse(i), None, rep)?;
        scores.push(score(
            &truth,
            &coarse_only,
            args.chamfer_samples,
            started.elapsed().as_secs_f64(),
        ));

        let x0: Tensor = model.x0_from_raw(split.coarse(i), &device)?;
        let started = Instant::now();
        let with_detail = model.decode(&x0)?;
        scores.push(score(
            &truth,
            &with_detail,
            args.chamfer_samples,
            started.elapsed().as_secs_f64(),
        ));

        let started = Instant::now();
        let z0 = model.encode(&x0)?;
        let z = model.refine_code(&x0, &z0, &refine, |_, _| Ok(()))?;
        let code_secs = started.elapsed().as_secs_f64();

        let started = Instant::now();
        let renoised = model.renoise_denoise(&x0, &z, args.t, 0, args.steps)?;
        let renoised = model.decode(&renoised)?;
        let secs = code_secs + started.elapsed().as_secs_f64();
        scores.push(score(&truth, &renoised, args.chamfer_samples, secs));

        let started = Instant::now();
        let schedule = model.schedule()?;
        let x_t = schedule
            .ddim_invert(
                |x, t| model.eps(x, t, &z),
                &x0,
                args.t,
                args.steps,
                InversionTimestep::default(),
            )
            .map_err(|e| anyhow::anyhow!("DDIM inversion: {e}"))?;
        let inverted = model.decode(&model.denoise(&x_t, args.t, &z, args.steps)?)?;
        let secs = code_secs + started.elapsed().as_secs_f64();
        scores.push(score(&truth, &inverted, args.chamfer_samples, secs));

        let started = Instant::now();
        let generated = model.generate(&z, 0, args.steps)?;
        let generated = model.decode(&generated)?;
        let secs = code_secs + started.elapsed().as_secs_f64();
        scores.push(score(&truth, &generated, args.chamfer_samples, secs));

        out.push(ShapeScores {
            id: split.ids()[i].clone(),
            scores,
        });
        on_shape();
    }
    Ok(out)
}

/// Means of `results` by mode.
pub fn summarize(results: &[ShapeScores]) -> Vec<Summary> {
    MODES
        .iter()
        .enumerate()
        .map(|(m, mode)| {
            let n = results.len().max(1) as f64;
            let chamfers: Vec<f64> = results.iter().filter_map(|r| r.scores[m].chamfer).collect();
            Summary {
                mode: (*mode).to_owned(),
                iou: results.iter().map(|r| r.scores[m].iou).sum::<f64>() / n,
                chamfer: chamfers.iter().sum::<f64>() / chamfers.len().max(1) as f64,
                secs: results.iter().map(|r| r.scores[m].secs).sum::<f64>() / n,
            }
        })
        .collect()
}

/// Runs `cns-edit eval-recon`.
pub fn eval_recon(args: &EvalReconArgs) -> Result<()> {
    if args.steps == 0 {
        bail!("--steps must be at least 1");
    }
    let Validation {
        dir,
        model,
        dataset,
        count,
    } = args.validation.load()?;
    let split = dataset.validation();
    let indices: Vec<usize> = (0..count).collect();
    let bar = ProgressBar::new(count as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "eval-recon [{bar:30}] {pos}/{len} shapes ({elapsed}, eta {eta})",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    let results = evaluate(&model, split, &indices, args, || bar.inc(1))?;
    bar.finish_and_clear();
    let summary = summarize(&results);
    println!(
        "{} validation shapes ({}, never trained on), model {}, refine {} steps, {} DDIM steps, t = {}",
        count,
        model.config.category,
        dir.display(),
        args.refine_steps,
        args.steps,
        args.t
    );
    println!(
        "{:<10} {:>8} {:>10} {:>10}",
        "decode", "IoU@64", "Chamfer", "s/shape"
    );
    for s in &summary {
        println!(
            "{:<10} {:>8.4} {:>10.5} {:>10.3}",
            s.mode, s.iou, s.chamfer, s.secs
        );
    }
    if let Some(path) = &args.json {
        let json = serde_json::to_string_pretty(&serde_json::json!({
            "model": dir,
            "shapes": count,
            "refine_steps": args.refine_steps,
            "ddim_steps": args.steps,
            "t": args.t,
            "summary": summary,
            "per_shape": results,
        }))?;
        cns_edit_engine::geometry::atomic::write_atomic(path, true, |w| {
            w.write_all(json.as_bytes())
        })
        .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
