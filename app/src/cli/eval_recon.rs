//! `cns-edit eval-recon`: how well a model reconstructs the validation split (shapes it never
//! trained on). Each shape is encoded (z from the encoder, optionally refined as in DESIGN §3)
//! and decoded up to six ways, each scored against the shape's own 64^3 TSDF by occupancy IoU and
//! Chamfer distance, with the time per shape:
//!
//! - `coarse`: the true coarse volume with zero details (the representation's own bound);
//! - `detail`: the true coarse volume through the detail decoder (the decoder's bound);
//! - `fitted`: the coarse volume fitted to the detail decoder (`--fit-steps`,
//!   [`ShapeModel::fit_coarse`]) through it: what the latent is made to decode to;
//! - `renoise`: the (fitted) coarse volume noised to t = 200 with a fixed seed and denoised
//!   with z;
//! - `invert`: the (fitted) coarse volume DDIM-inverted to t = 200 with z, corrected
//!   (`--fit-rounds`) and denoised again (the edit engine's default load: what an edit that
//!   changes nothing returns; `--fit-steps 0 --fit-rounds 0` gives the model's plain round
//!   trip);
//! - `generate`: the chain a new shape takes, denoised with z (the code alone: the latent
//!   space's test): from the model's sketch of z noised to its start timestep when it has
//!   one (`--start-t`, `--from-noise` choose), else from pure noise.
//!
//! Each decode's solid components are counted against the truth's, and the benches with thin
//! parts (`--slatted`: at least that share of the solid is thinner than two cells,
//! [`measure::thickness`]) get a table of their own: slats are where a decode falls apart.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use cns_edit_engine::candle_core::{Device, Tensor};
use cns_edit_engine::data::representation;
use cns_edit_engine::diffusion::InversionTimestep;
use cns_edit_engine::edit::EditConfig;
use cns_edit_engine::geometry::Volume;
use cns_edit_engine::geometry::components::count_components;
use cns_edit_engine::measure;
use cns_edit_engine::measure::SURFACE_TOLERANCE;
use cns_edit_engine::measure::surface::volume_chamfer;
use cns_edit_engine::model::ShapeModel;
use cns_edit_engine::model::coarse_fit::CoarseFitConfig;
use cns_edit_engine::model::generate::RefineConfig;
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use crate::cli::dataset::{Validation, ValidationArgs};
use crate::cli::sample::{ChainStartArgs, chain_start_name};

/// Arguments of `cns-edit eval-recon`.
#[derive(Debug, Args)]
pub struct EvalReconArgs {
    /// The model, the data and how many validation shapes.
    #[command(flatten)]
    pub validation: ValidationArgs,
    /// Adam steps of z refinement per shape (0: the encoder's code).
    #[arg(long, default_value_t = 0)]
    pub refine_steps: usize,
    /// Adam steps fitting the coarse volume to the detail decoder before the `fitted`,
    /// `renoise` and `invert` decodes, as the edit engine's load does (0: the true coarse
    /// volume, the model's own reconstruction; the code stays the encoder's of the true one).
    #[arg(long, default_value_t = CoarseFitConfig::default().steps)]
    pub fit_steps: usize,
    /// Learning rate of the coarse fit.
    #[arg(long, default_value_t = CoarseFitConfig::default().lr)]
    pub fit_lr: f64,
    /// Rounds correcting the `invert` decode's start towards the (fitted) coarse volume, as
    /// the edit engine's load does: each inverts again from the start plus what the last
    /// round's decode missed.
    #[arg(long, default_value_t = EditConfig::default().inversion_rounds)]
    pub fit_rounds: usize,
    /// Half-width, in cells, of the band around the surface the coarse fit compares in.
    #[arg(long, default_value_t = CoarseFitConfig::default().band)]
    pub fit_band: f64,
    /// Weight of the coarse fit's pull back to the true coarse volume.
    #[arg(long, default_value_t = CoarseFitConfig::default().anchor)]
    pub fit_anchor: f64,
    /// DDIM steps of the `renoise` and `generate` decodes.
    #[arg(long, default_value_t = 10)]
    pub steps: usize,
    /// Where the `generate` decode's chain starts.
    #[command(flatten)]
    pub start: ChainStartArgs,
    /// Timestep of the `renoise` and `invert` decodes.
    #[arg(long, default_value_t = 200)]
    pub t: usize,
    /// Surface samples per shape for the Chamfer distance.
    #[arg(long, default_value_t = 2000)]
    pub chamfer_samples: usize,
    /// A shape counts as slatted when at least this share of its solid cells is thinner
    /// than two cells (no 2x2x2 block of solid covers them).
    #[arg(long, default_value_t = 0.25)]
    pub slatted: f64,
    /// The decodes to run, comma-separated, from `coarse,detail,fitted,renoise,invert,generate`
    /// (`coarse,detail` needs no denoising: it scores a detail decoder on all shapes in
    /// seconds; `fitted` is the coarse fit through the decoder, with `--fit-steps`).
    #[arg(long, value_delimiter = ',', default_values_t = DEFAULT_MODES.map(String::from))]
    pub modes: Vec<String>,
    /// Write the per-shape numbers and the means as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// The decodes compared, in report order.
pub const MODES: [&str; 6] = [
    "coarse", "detail", "fitted", "renoise", "invert", "generate",
];

/// The decodes run unless `--modes` says otherwise.
pub const DEFAULT_MODES: [&str; 5] = ["coarse", "detail", "renoise", "invert", "generate"];

/// Scores of one decode of one shape.
#[derive(Clone, Debug, Serialize)]
pub struct Score {
    /// The decode, one of [`MODES`].
    pub mode: String,
    /// Occupancy IoU at the model's resolution.
    pub iou: f64,
    /// Chamfer distance (world units over [-1, 1]^3), `None` if a surface is empty.
    pub chamfer: Option<f64>,
    /// Seconds this decode took (encoding and refinement counted in every mode but `coarse`
    /// and `detail`).
    pub secs: f64,
    /// Solid components (6-connected) of the decode.
    pub components: usize,
}

/// One validation shape's scores, by mode.
#[derive(Clone, Debug, Serialize)]
pub struct ShapeScores {
    /// The shape id.
    pub id: String,
    /// Solid components of the shape's own TSDF.
    pub components: usize,
    /// Share of the shape's solid cells thinner than two cells.
    pub thin_fraction: f64,
    /// Scores of the decodes run, in [`MODES`] order.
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
    /// Mean solid components of the decodes (the truth's mean is in [`Group`]).
    pub components: f64,
    /// Share of the shapes whose decode has as many solid components as the shape.
    pub same_components: f64,
}

/// The means of one group of shapes.
#[derive(Clone, Debug, Serialize)]
pub struct Group {
    /// `all`, or `slatted`.
    pub name: String,
    /// Shapes in the group.
    pub shapes: usize,
    /// Mean solid components of the shapes themselves.
    pub components: f64,
    /// Means by decode run, in [`MODES`] order.
    pub modes: Vec<Summary>,
}

fn score(mode: &str, truth: &Volume, decoded: &Volume, samples: usize, secs: f64) -> Score {
    Score {
        mode: mode.to_owned(),
        iou: measure::iou(truth, decoded),
        chamfer: volume_chamfer(truth, decoded, samples, 0),
        secs,
        components: count_components(decoded, -SURFACE_TOLERANCE),
    }
}

/// Evaluates `model` on validation records `indices` of the dataset; the `generate` decode
/// starts as `sketch_t` says ([`ChainStartArgs::sketch_t`]).
pub fn evaluate(
    model: &ShapeModel,
    split: &cns_edit_engine::data::dataset::ShapeSplit,
    indices: &[usize],
    args: &EvalReconArgs,
    sketch_t: Option<usize>,
    mut on_shape: impl FnMut(),
) -> Result<Vec<ShapeScores>> {
    let device = Device::Cpu;
    let rep = &model.config.representation;
    let refine = RefineConfig {
        steps: args.refine_steps,
        ..RefineConfig::default()
    };
    let fit = CoarseFitConfig {
        steps: args.fit_steps,
        lr: args.fit_lr,
        band: args.fit_band,
        anchor: args.fit_anchor,
    };
    let wants = |mode: &str| args.modes.iter().any(|m| m == mode);
    let samples = args.chamfer_samples;
    let mut out = Vec::with_capacity(indices.len());
    for &i in indices {
        let truth = representation::decode(split.coarse(i), Some(split.fine(i)), rep)?;
        let mut scores = Vec::with_capacity(MODES.len());

        if wants("coarse") {
            let started = Instant::now();
            let coarse_only = representation::decode(split.coarse(i), None, rep)?;
            let secs = started.elapsed().as_secs_f64();
            scores.push(score("coarse", &truth, &coarse_only, samples, secs));
        }

        let x0: Tensor = model.x0_from_raw(split.coarse(i), &device)?;
        if wants("detail") {
            let started = Instant::now();
            let with_detail = model.decode(&x0)?;
            let secs = started.elapsed().as_secs_f64();
            scores.push(score("detail", &truth, &with_detail, samples, secs));
        }

        // The coarse volume the decodes below start from: the true one, or its fit.
        let started = Instant::now();
        let fitted = model.fit_coarse(&x0, &truth, &fit, |_, _| Ok(()))?;
        let fit_secs = started.elapsed().as_secs_f64();
        if wants("fitted") {
            let started = Instant::now();
            let decoded = model.decode(&fitted)?;
            let secs = fit_secs + started.elapsed().as_secs_f64();
            scores.push(score("fitted", &truth, &decoded, samples, secs));
        }

        // The decodes through the diffusion model share the code z.
        if ["renoise", "invert", "generate"].iter().any(|m| wants(m)) {
            let started = Instant::now();
            let z0 = model.encode(&x0)?;
            let z = model.refine_code(&x0, &z0, &refine, |_, _| Ok(()))?;
            let code_secs = started.elapsed().as_secs_f64() + fit_secs;

            if wants("renoise") {
                let started = Instant::now();
                let renoised = model.renoise_denoise(&fitted, &z, args.t, 0, args.steps)?;
                let renoised = model.decode(&renoised)?;
                let secs = code_secs + started.elapsed().as_secs_f64();
                scores.push(score("renoise", &truth, &renoised, samples, secs));
            }

            if wants("invert") {
                let started = Instant::now();
                let schedule = model.schedule()?;
                let invert = |x0: &Tensor| {
                    schedule
                        .ddim_invert(
                            |x, t| model.eps(x, t, &z),
                            x0,
                            args.t,
                            args.steps,
                            InversionTimestep::default(),
                        )
                        .map_err(|e| anyhow::anyhow!("DDIM inversion: {e}"))
                };
                let mut start = fitted.clone();
                let mut x_t = invert(&start)?;
                let mut out = model.denoise(&x_t, args.t, &z, args.steps)?;
                for _ in 0..args.fit_rounds {
                    start = (&start + (&fitted - &out)?)?;
                    x_t = invert(&start)?;
                    out = model.denoise(&x_t, args.t, &z, args.steps)?;
                }
                let inverted = model.decode(&out)?;
                let secs = code_secs + started.elapsed().as_secs_f64();
                scores.push(score("invert", &truth, &inverted, samples, secs));
            }

            if wants("generate") {
                let started = Instant::now();
                let generated = model.generate_from(&z, 0, args.steps, 0.0, sketch_t)?;
                let generated = model.decode(&generated)?;
                let secs = code_secs + started.elapsed().as_secs_f64();
                scores.push(score("generate", &truth, &generated, samples, secs));
            }
        }

        out.push(ShapeScores {
            id: split.ids()[i].clone(),
            components: count_components(&truth, -SURFACE_TOLERANCE),
            thin_fraction: measure::thickness::thickness(&truth).thin_fraction(),
            scores,
        });
        on_shape();
    }
    Ok(out)
}

/// Means of `results` for each decode of `modes` (those not run are left out).
pub fn summarize(results: &[&ShapeScores], modes: &[String]) -> Vec<Summary> {
    let n = results.len().max(1) as f64;
    MODES
        .iter()
        .filter(|mode| modes.iter().any(|m| m == *mode))
        .map(|mode| {
            let of_mode: Vec<(&ShapeScores, &Score)> = results
                .iter()
                .filter_map(|r| r.scores.iter().find(|s| s.mode == *mode).map(|s| (*r, s)))
                .collect();
            let mean = |f: &dyn Fn(&ShapeScores, &Score) -> f64| {
                of_mode.iter().map(|(r, s)| f(r, s)).sum::<f64>() / n
            };
            let chamfers: Vec<f64> = of_mode.iter().filter_map(|(_, s)| s.chamfer).collect();
            Summary {
                mode: (*mode).to_owned(),
                iou: mean(&|_, s| s.iou),
                chamfer: chamfers.iter().sum::<f64>() / chamfers.len().max(1) as f64,
                secs: mean(&|_, s| s.secs),
                components: mean(&|_, s| s.components as f64),
                same_components: mean(&|r, s| f64::from(u8::from(s.components == r.components))),
            }
        })
        .collect()
}

/// The group of all shapes and the slatted group (thin fraction at least `slatted`).
pub fn groups(results: &[ShapeScores], modes: &[String], slatted: f64) -> Vec<Group> {
    let all: Vec<&ShapeScores> = results.iter().collect();
    let thin: Vec<&ShapeScores> = results
        .iter()
        .filter(|r| r.thin_fraction >= slatted)
        .collect();
    [("all", all), ("slatted", thin)]
        .into_iter()
        .map(|(name, members)| Group {
            name: name.to_owned(),
            shapes: members.len(),
            // A fold from +0.0: an empty group's mean is 0, not the -0.0 of `f64::sum`.
            components: members.iter().fold(0.0, |sum, r| sum + r.components as f64)
                / members.len().max(1) as f64,
            // An empty group has no means (a mean over nothing would read as 0).
            modes: if members.is_empty() {
                Vec::new()
            } else {
                summarize(&members, modes)
            },
        })
        .collect()
}

/// Runs `cns-edit eval-recon`.
pub fn eval_recon(args: &EvalReconArgs) -> Result<()> {
    if args.steps == 0 {
        bail!("--steps must be at least 1");
    }
    if let Some(bad) = args.modes.iter().find(|m| !MODES.contains(&m.as_str())) {
        bail!("--modes: unknown decode {bad:?}: choose from {MODES:?}");
    }
    if !(0.0..=1.0).contains(&args.slatted) {
        bail!(
            "--slatted must be a share between 0 and 1, not {}",
            args.slatted
        );
    }
    let Validation {
        dir,
        model,
        dataset,
        count,
    } = args.validation.load()?;
    let sketch_t = args.start.sketch_t(&model)?;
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
    let results = evaluate(&model, split, &indices, args, sketch_t, || bar.inc(1))?;
    bar.finish_and_clear();
    let groups = groups(&results, &args.modes, args.slatted);
    println!(
        "{} validation shapes ({}, never trained on), model {}, refine {} steps, coarse fit {} steps, {} DDIM steps, t = {}, generate from {}",
        count,
        model.config.category,
        dir.display(),
        args.refine_steps,
        args.fit_steps,
        args.steps,
        args.t,
        chain_start_name(sketch_t)
    );
    for g in &groups {
        let title = if g.name == "slatted" {
            format!(
                "slatted: {} shapes with at least {:.0}% of their solid thinner than 2 cells",
                g.shapes,
                args.slatted * 100.0
            )
        } else {
            format!("all {} shapes", g.shapes)
        };
        if g.shapes == 0 {
            println!("\n{title}");
            continue;
        }
        println!(
            "\n{title}; solid components of the shapes: {:.2} on average",
            g.components
        );
        println!(
            "{:<10} {:>8} {:>10} {:>10} {:>8} {:>10}",
            "decode", "IoU@64", "Chamfer", "s/shape", "comps", "same comps"
        );
        for s in &g.modes {
            println!(
                "{:<10} {:>8.4} {:>10.5} {:>10.3} {:>8.2} {:>10.2}",
                s.mode, s.iou, s.chamfer, s.secs, s.components, s.same_components
            );
        }
    }
    if let Some(path) = &args.json {
        let json = serde_json::to_string_pretty(&serde_json::json!({
            "model": dir,
            "shapes": count,
            "refine_steps": args.refine_steps,
            "fit_steps": args.fit_steps,
            "fit_lr": args.fit_lr,
            "fit_band": args.fit_band,
            "fit_anchor": args.fit_anchor,
            "fit_rounds": args.fit_rounds,
            "ddim_steps": args.steps,
            "t": args.t,
            "generate_sketch_t": sketch_t,
            "modes": args.modes,
            "slatted": args.slatted,
            "groups": groups,
            "per_shape": results,
        }))?;
        cns_edit_engine::geometry::atomic::write_atomic(path, true, |w| {
            w.write_all(json.as_bytes())
        })
        .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shape(
        id: &str,
        components: usize,
        thin: f64,
        decodes: &[(&str, f64, usize)],
    ) -> ShapeScores {
        ShapeScores {
            id: id.to_owned(),
            components,
            thin_fraction: thin,
            scores: decodes
                .iter()
                .map(|&(mode, iou, components)| Score {
                    mode: mode.to_owned(),
                    iou,
                    chamfer: Some(iou / 10.0),
                    secs: 1.0,
                    components,
                })
                .collect(),
        }
    }

    #[test]
    fn groups_split_the_slatted_shapes_and_count_matching_components() {
        let results = [
            shape("solid", 1, 0.0, &[("coarse", 0.9, 1), ("detail", 1.0, 1)]),
            shape("slats", 3, 0.6, &[("coarse", 0.5, 1), ("detail", 0.7, 3)]),
        ];
        let modes: Vec<String> = ["coarse", "detail"].map(String::from).to_vec();
        let g = groups(&results, &modes, 0.25);
        assert_eq!((g[0].name.as_str(), g[0].shapes), ("all", 2));
        assert_eq!((g[1].name.as_str(), g[1].shapes), ("slatted", 1));
        assert_eq!(g[0].components, 2.0);
        let [coarse, detail] = [&g[0].modes[0], &g[0].modes[1]];
        assert_eq!(
            (coarse.mode.as_str(), detail.mode.as_str()),
            ("coarse", "detail")
        );
        assert!((coarse.iou - 0.7).abs() < 1e-12);
        // Coarse keeps the solid shape's one piece but not the slats' three; detail keeps both.
        assert_eq!(coarse.same_components, 0.5);
        assert_eq!(detail.same_components, 1.0);
        assert_eq!(g[1].modes[0].same_components, 0.0);
        assert!((g[1].modes[1].iou - 0.7).abs() < 1e-12);
    }

    #[test]
    fn decodes_not_run_are_left_out_of_the_summary() {
        let results = [shape("a", 1, 0.0, &[("detail", 0.8, 1)])];
        let only_detail = vec!["detail".to_owned()];
        let s = summarize(&results.iter().collect::<Vec<_>>(), &only_detail);
        assert_eq!(s.len(), 1);
        assert_eq!(s[0].mode, "detail");
        // An empty slatted group reports no means beyond its (zero) size.
        let g = groups(&results, &only_detail, 0.5);
        assert_eq!(g[1].shapes, 0);
        assert!(g[1].modes.is_empty(), "{:?}", g[1].modes);
        assert!(
            g[1].components == 0.0 && g[1].components.is_sign_positive(),
            "{}",
            g[1].components
        );
    }
}
