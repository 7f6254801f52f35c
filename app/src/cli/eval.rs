//! `cns-edit eval`: the edit benchmark (issue 7). Runs every case of a suite on its
//! validation shape, held as its exact TSDF at `--res` (default 128, from the shape's own
//! binvox), in the edit path's modes (`composite`, `model`: the coupled optimisation's
//! whole-shape decode, `geometry`: the exact proposal) and the `wavelet` baseline (the
//! operator applied to the coarse wavelet volume), scores them on geometry
//! ([`cns_edit_engine::measure::edit_quality`]) and writes `results.csv`, `summary.md` and
//! `renders/<case>.png` (input | methods, side by side, one camera for the whole row so that
//! sizes compare).
//!
//! `--t`, `--feature-block` and `--x-t` give the ablations (the edit's timestep, the U-Net
//! output block F is read at, and how x_t is made from the input).

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use cns_edit_engine::candle_core::Device;
use cns_edit_engine::data::representation::{self, RepresentationConfig};
use cns_edit_engine::edit::composite::{self, CompositeForm};
use cns_edit_engine::edit::{EditConfig, EditEngine, XtMethod};
use cns_edit_engine::eval::{self, CaseRun, EvalSettings, Evaluator, Method, report, suite};
use cns_edit_engine::geometry::Volume;
use cns_edit_engine::geometry::atomic::write_atomic;
use cns_edit_engine::geometry::binvox::read_binvox;
use cns_edit_engine::geometry::tsdf;
use cns_edit_engine::measure::edit_quality::{self as quality, Plausibility};
use image::{Rgba, RgbaImage};
use indicatif::{ProgressBar, ProgressStyle};

use crate::cli::dataset::load_dataset;
use crate::cli::edit::OptimizeArg;
use crate::cli::render::save_png;
use crate::viewport::{OrbitCamera, SdfScene, ViewSettings, ViewUniforms, cpu_reference};

/// How the model's output enters the composite (`--composite-form`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum FormArg {
    /// The model's change only: `P + w (M_after - op(M_before))`.
    Residual,
    /// The zone replaced by the model's output: `P + w (M_after - P)`.
    Replace,
}

/// How the edit's x_t is made (the x_t ablation).
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum XtArg {
    /// Deterministic DDIM inversion of the input (the default).
    Inversion,
    /// Forward noising of the input with the seed.
    Forward,
}

/// Arguments of `cns-edit eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// The suite (JSON; e.g. assets/eval/bench_suite.json).
    #[arg(long)]
    pub suite: PathBuf,
    /// Output folder: results.csv, summary.md, renders/.
    #[arg(long)]
    pub out: PathBuf,
    /// The data folder (holding `shapenet-bench/`).
    #[arg(long, default_value = "../shared/data")]
    pub data: PathBuf,
    /// Dataset cache folder (default: `~/.cache/cns-edit`).
    #[arg(long)]
    pub cache: Option<PathBuf>,
    /// Model folder (default: the shipped bench model).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Run only the first N cases.
    #[arg(long)]
    pub limit: Option<usize>,
    /// Load only the first N shapes of the dataset (quick checks: cases whose shape is not
    /// among them are refused).
    #[arg(long)]
    pub max_shapes: Option<usize>,
    /// Step budget of our optimisation (default 300).
    #[arg(long)]
    pub max_steps: Option<usize>,
    /// The composite's step budget of the model (default: the engine's; the lower of this and
    /// `--max-steps` applies).
    #[arg(long)]
    pub max_model_steps: Option<usize>,
    /// Model calls of the DDIM inversion to x_t (default: the engine's).
    #[arg(long)]
    pub inversion_steps: Option<usize>,
    /// Model calls of the DDIM decode from x_t (default: the engine's).
    #[arg(long)]
    pub decode_steps: Option<usize>,
    /// Methods to run, comma-separated (`ours` and `warp` are the earlier names of `model`
    /// and `geometry`).
    #[arg(long, default_value = "composite,model,wavelet,geometry")]
    pub methods: String,
    /// How the model's output enters the composite's zone (the composite's ablation).
    #[arg(long, value_enum, default_value_t = FormArg::Residual)]
    pub composite_form: FormArg,
    /// The composite's trust region: the most the model may move the proposal, in cells of
    /// the document's grid (`inf`: no cap; default: the engine's).
    #[arg(long)]
    pub max_change_cells: Option<f32>,
    /// The least occupancy IoU the composite keeps with the proposal over its zone (0: no
    /// such check; default: the engine's).
    #[arg(long)]
    pub min_zone_iou: Option<f32>,
    /// Resolution of the inputs' exact TSDFs and of every result (64-256).
    #[arg(long, default_value_t = composite::DEFAULT_RESOLUTION)]
    pub res: usize,
    /// Diffusion timestep of the edit (ablation: 100 / 200 / 400).
    #[arg(long, default_value_t = 200)]
    pub t: usize,
    /// U-Net output block J that F is read at (ablation; default: the model's).
    #[arg(long)]
    pub feature_block: Option<usize>,
    /// How x_t is made from the input (ablation).
    #[arg(long, value_enum, default_value_t = XtArg::Inversion)]
    pub x_t: XtArg,
    /// What our optimisation moves (ablation: the paper's z, or x_t near the edit).
    #[arg(long, value_enum, default_value_t = OptimizeArg::XT)]
    pub optimize: OptimizeArg,
    /// Start the x_t optimisation from x_t itself instead of the operator applied to it
    /// (ablation).
    #[arg(long)]
    pub no_operator_start: bool,
    /// z refinement steps when encoding a shape (default: the engine's).
    #[arg(long)]
    pub refine_steps: Option<usize>,
    /// Surface samples per shape of the preservation Chamfer distance.
    #[arg(long, default_value_t = 1000)]
    pub chamfer_samples: usize,
    /// Surface samples per shape of the plausibility measures (0: skip them).
    #[arg(long, default_value_t = 256)]
    pub plausibility_samples: usize,
    /// Tile size of the renders in pixels (0: no renders).
    #[arg(long, default_value_t = 192)]
    pub tile: u32,
    /// Replace an earlier run's files in the output folder.
    #[arg(long)]
    pub force: bool,
}

/// The edit settings of a run.
fn edit_config(args: &EvalArgs) -> EditConfig {
    let mut config = EditConfig::default();
    config.cns.t = args.t;
    if let Some(steps) = args.max_steps {
        config.cns.max_steps = steps;
    }
    if let Some(steps) = args.max_model_steps {
        config.composite.max_model_steps = steps;
    }
    if let Some(steps) = args.inversion_steps {
        config.inversion_steps = steps;
    }
    if let Some(steps) = args.decode_steps {
        config.decode_steps = steps;
    }
    if let Some(steps) = args.refine_steps {
        config.refine_steps = steps;
    }
    config.x_t_method = match args.x_t {
        XtArg::Inversion => XtMethod::DdimInversion,
        XtArg::Forward => XtMethod::ForwardNoise,
    };
    args.optimize.apply(&mut config.cns);
    if args.no_operator_start {
        config.cns.x_t_start_from_operator = false;
    }
    config.preview_every = 0;
    config.composite.form = match args.composite_form {
        FormArg::Residual => CompositeForm::Residual,
        FormArg::Replace => CompositeForm::Replace,
    };
    if let Some(cells) = args.max_change_cells {
        config.composite.max_change_cells = cells;
    }
    if let Some(iou) = args.min_zone_iou {
        config.composite.min_zone_iou = iou;
    }
    config
}

/// Runs `cns-edit eval`.
pub fn eval(args: &EvalArgs) -> Result<()> {
    let methods = Method::parse_list(&args.methods).context("--methods")?;
    composite::check_resolution(args.res, "--res")?;
    let suite = suite::load(&args.suite)?;
    let count = args
        .limit
        .unwrap_or(suite.cases.len())
        .min(suite.cases.len());
    if count == 0 {
        bail!("--limit 0: no case to run");
    }
    let cases = &suite.cases[..count];
    let csv_path = args.out.join("results.csv");
    let md_path = args.out.join("summary.md");
    for path in [&csv_path, &md_path] {
        if path.exists() && !args.force {
            bail!(
                "{}: an earlier run's file exists (use --force to replace it)",
                path.display()
            );
        }
    }
    let model_dir = crate::assets::model_dir_for(args.model.as_deref(), &suite.category);
    let model =
        eval::load_model(&model_dir, args.feature_block, &Device::Cpu).with_context(|| {
            format!(
                "loading the model from {} (pass --model DIR or set {})",
                model_dir.display(),
                crate::assets::MODEL_DIR_ENV
            )
        })?;
    if model.config.category != suite.category {
        bail!(
            "{}: the suite is for {}s, the model in {} for {}s",
            args.suite.display(),
            suite.category,
            model_dir.display(),
            model.config.category
        );
    }
    let feature_block = model.config.unet.feature_block;
    let engine = EditEngine::new(model, edit_config(args))?;
    // Every case's operations, before any work.
    for (i, case) in cases.iter().enumerate() {
        engine.validate(&case.operations).with_context(|| {
            format!(
                "{}: case {} ({:?}) does not fit the model's grid",
                args.suite.display(),
                i + 1,
                case.name
            )
        })?;
    }
    let rep = engine.model().config.representation.clone();
    let dataset = load_dataset(
        &args.data,
        &suite.category,
        args.cache.as_deref(),
        &rep,
        args.max_shapes,
    )?;
    let split = dataset.validation();
    let index_of: HashMap<&str, usize> = split
        .ids()
        .iter()
        .enumerate()
        .map(|(i, id)| (id.as_str(), i))
        .collect();
    for (i, case) in cases.iter().enumerate() {
        if index_of.contains_key(case.id.as_str()) {
            continue;
        }
        if dataset.train().ids().contains(&case.id) {
            bail!(
                "case {} ({:?}): shape {} is in the training split (cases must use held-out \
                 shapes)",
                i + 1,
                case.name,
                case.id
            );
        }
        bail!(
            "case {} ({:?}): shape {} is not in the dataset{}",
            i + 1,
            case.name,
            case.id,
            if args.max_shapes.is_some() {
                " (--max-shapes loads only the first shapes)"
            } else {
                ""
            }
        );
    }
    let renders = args.out.join("renders");
    std::fs::create_dir_all(&renders)
        .with_context(|| format!("{}: cannot create the output folder", renders.display()))?;

    let bar = ProgressBar::new(count as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "eval [{bar:30}] {pos}/{len} cases {msg} ({elapsed}, eta {eta})",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    let started = Instant::now();
    let settings = EvalSettings {
        chamfer_samples: args.chamfer_samples,
    };
    let mut evaluator = Evaluator::new(&engine, methods.clone(), settings, Device::Cpu);
    let mut runs: Vec<CaseRun> = Vec::with_capacity(count);
    for (i, case) in cases.iter().enumerate() {
        let index = index_of[case.id.as_str()];
        let input = exact_input(args, &suite.category, &case.id, &rep)
            .transpose()
            .unwrap_or_else(|| {
                // No source file to rebuild it from: the dataset's TSDF, resampled.
                let tsdf =
                    representation::decode(split.coarse(index), Some(split.fine(index)), &rep)?;
                Ok(tsdf.resampled(args.res))
            })?;
        let run = evaluator
            .run_case(i + 1, case, &input, &mut |stage, done, total| {
                bar.set_message(format!("{}: {stage} {done}/{total}", case.name));
                Ok(())
            })
            .with_context(|| format!("case {} ({:?}) on {}", i + 1, case.name, case.id))?;
        if args.tile > 0 {
            let mut volumes = vec![input];
            volumes.extend(run.runs.iter().map(|r| r.volume.clone()));
            let row = render_row(&volumes, args.tile, rep.truncation);
            save_png(&row, &renders.join(format!("{}.png", run.key)), true)?;
        }
        runs.push(run);
        bar.inc(1);
    }
    bar.finish_and_clear();
    let edit_secs = started.elapsed().as_secs_f64();

    let plausibility = if args.plausibility_samples > 0 {
        plausibility_of(&runs, &methods, split, &rep, args.plausibility_samples)?
    } else {
        Vec::new()
    };
    let heading = format!(
        "## cns-edit eval: {count} of {} cases{}\n\n\
         Suite `{}`, model `{}` (feature block J = {feature_block}), t = {}, x_t by {:?}, \
         ours optimises {:?}{}, at most {} optimisation steps, methods {}; {:.0} s in all on \
         this machine.\n\n\
         Command: `cns-edit {}`",
        suite.cases.len(),
        if count < suite.cases.len() {
            " (partial run)"
        } else {
            ""
        },
        args.suite.display(),
        model_dir.display(),
        args.t,
        args.x_t,
        engine.config().cns.variables,
        if engine.config().cns.x_t_start_from_operator && args.optimize != OptimizeArg::Z {
            " from the operator's x_t"
        } else {
            ""
        },
        engine.config().cns.max_steps,
        args.methods,
        edit_secs,
        command_line(args),
    );
    let markdown = report::markdown(&heading, &runs, &methods, &plausibility);
    write_atomic(&csv_path, true, |w| {
        w.write_all(report::csv(&runs).as_bytes())
    })
    .with_context(|| format!("writing {}", csv_path.display()))?;
    write_atomic(&md_path, true, |w| w.write_all(markdown.as_bytes()))
        .with_context(|| format!("writing {}", md_path.display()))?;
    println!("{markdown}");
    println!(
        "wrote {}, {} and {} renders in {}",
        csv_path.display(),
        md_path.display(),
        if args.tile > 0 { runs.len() } else { 0 },
        renders.display()
    );
    Ok(())
}

/// The exact TSDF at `--res` of validation shape `id`, from its own binvox solid (benches),
/// or `None` when the category has no per-shape source file.
fn exact_input(
    args: &EvalArgs,
    category: &str,
    id: &str,
    rep: &RepresentationConfig,
) -> Result<Option<Volume>> {
    if category != "bench" {
        return Ok(None);
    }
    let path = args
        .data
        .join("shapenet-bench")
        .join(format!("{id}.binvox"));
    let grid = read_binvox(&path)?;
    let frame = tsdf::voxel_frame(&grid)
        .with_context(|| format!("{}: no occupied voxel", path.display()))?;
    let params = rep.tsdf_params(args.res);
    let volume = tsdf::tsdf_from_voxels(&grid, &frame, &params)
        .with_context(|| format!("{}: building the TSDF", path.display()))?;
    Ok(Some(volume))
}

/// `volumes` side by side, every tile from the same camera (framed on the first volume's
/// bounds, so sizes compare), rendered in parallel with the viewport's CPU reference renderer.
fn render_row(volumes: &[Volume], tile: u32, truncation: f32) -> RgbaImage {
    let scenes: Vec<SdfScene> = volumes
        .iter()
        .map(|v| SdfScene::new(Arc::new(v.clone()), truncation))
        .collect();
    let mut camera = OrbitCamera::default();
    if let Some((lo, hi)) = scenes.first().and_then(|s| s.bounds) {
        camera.frame(lo, hi, 1.0);
    }
    let tiles: Vec<RgbaImage> = std::thread::scope(|s| {
        let handles: Vec<_> = scenes
            .iter()
            .map(|scene| {
                let camera = &camera;
                s.spawn(move || {
                    let uniforms = ViewUniforms::new(
                        camera,
                        tile as f32,
                        tile as f32,
                        Some(scene),
                        &ViewSettings::default(),
                        true,
                    );
                    let image = cpu_reference::render(Some(scene), &uniforms, tile, tile);
                    let mut out = RgbaImage::from_raw(tile, tile, image.rgba)
                        .unwrap_or_else(|| RgbaImage::new(tile, tile));
                    for p in out.pixels_mut() {
                        p.0[3] = 255;
                    }
                    out
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_else(|_| RgbaImage::new(tile, tile)))
            .collect()
    });
    let gap = 2;
    let n = tiles.len().max(1) as u32;
    let mut row = RgbaImage::from_pixel(n * (tile + gap) - gap, tile, Rgba([20, 21, 24, 255]));
    for (i, t) in tiles.iter().enumerate() {
        image::imageops::overlay(&mut row, t, i64::from(i as u32 * (tile + gap)), 0);
    }
    row
}

/// The command that reproduces a run (the flags that change results).
fn command_line(args: &EvalArgs) -> String {
    let mut parts = vec![format!(
        "eval --suite {} --out {}",
        args.suite.display(),
        args.out.display()
    )];
    let mut flag = |name: &str, value: Option<String>| {
        if let Some(v) = value {
            parts.push(format!("--{name} {v}"));
        }
    };
    flag("limit", args.limit.map(|v| v.to_string()));
    flag("max-shapes", args.max_shapes.map(|v| v.to_string()));
    flag("max-steps", args.max_steps.map(|v| v.to_string()));
    flag(
        "max-model-steps",
        args.max_model_steps.map(|v| v.to_string()),
    );
    flag(
        "inversion-steps",
        args.inversion_steps.map(|v| v.to_string()),
    );
    flag("decode-steps", args.decode_steps.map(|v| v.to_string()));
    flag("refine-steps", args.refine_steps.map(|v| v.to_string()));
    flag("feature-block", args.feature_block.map(|v| v.to_string()));
    flag("methods", Some(args.methods.clone()));
    flag("res", Some(args.res.to_string()));
    flag(
        "composite-form",
        (args.composite_form == FormArg::Replace).then(|| "replace".into()),
    );
    flag(
        "max-change-cells",
        args.max_change_cells.map(|v| v.to_string()),
    );
    flag("min-zone-iou", args.min_zone_iou.map(|v| v.to_string()));
    flag("t", Some(args.t.to_string()));
    flag("optimize", Some(args.optimize.name().into()));
    flag(
        "x-t",
        Some(match args.x_t {
            XtArg::Inversion => "inversion".into(),
            XtArg::Forward => "forward".into(),
        }),
    );
    if args.no_operator_start {
        parts.push("--no-operator-start".into());
    }
    parts.join(" ")
}

/// MMD and 1-NN accuracy of each method's edited shapes against the validation shapes.
fn plausibility_of(
    runs: &[CaseRun],
    methods: &[Method],
    split: &cns_edit_engine::data::dataset::ShapeSplit,
    rep: &cns_edit_engine::model::weights::RepresentationConfig,
    samples: usize,
) -> Result<Vec<(Method, Option<Plausibility>)>> {
    let mut real = Vec::with_capacity(split.len());
    for i in 0..split.len() {
        let volume = representation::decode(split.coarse(i), Some(split.fine(i)), rep)?;
        real.push(quality::shape_samples(&volume, samples, i as u64));
    }
    let ids = split.ids();
    Ok(methods
        .iter()
        .map(|&method| {
            let edited: Vec<_> = runs
                .iter()
                .filter_map(|c| {
                    let r = c.runs.iter().find(|r| r.method == method)?;
                    let own = ids.iter().position(|id| *id == c.case.id);
                    Some((
                        quality::shape_samples(&r.volume, samples, 1000 + c.index as u64),
                        own,
                    ))
                })
                .collect();
            (method, quality::plausibility(&edited, &real))
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use cns_edit_engine::cns::OptimizedVariables;

    #[test]
    fn the_ablation_flags_reach_the_edit_config() {
        use clap::Parser;
        #[derive(Parser)]
        struct Cli {
            #[command(flatten)]
            args: EvalArgs,
        }
        let cli = Cli::try_parse_from([
            "eval",
            "--suite",
            "s.json",
            "--out",
            "o",
            "--t",
            "400",
            "--x-t",
            "forward",
            "--max-steps",
            "7",
            "--max-model-steps",
            "5",
            "--inversion-steps",
            "3",
            "--decode-steps",
            "4",
            "--optimize",
            "z",
        ])
        .expect("parses");
        let config = edit_config(&cli.args);
        assert_eq!(config.cns.variables, OptimizedVariables::Z);
        assert_eq!(config.cns.t, 400);
        assert_eq!(config.cns.max_steps, 7);
        assert_eq!(config.composite.max_model_steps, 5);
        assert_eq!(config.inversion_steps, 3);
        assert_eq!(config.decode_steps, 4);
        assert_eq!(config.x_t_method, XtMethod::ForwardNoise);
        assert_eq!(config.preview_every, 0);
    }
}
