//! Edits on the shipped model (issue 5 item 6, issue 14): per operator, on the demo bench held
//! as its exact TSDF at `--res` (default 128), in the composite mode (the default: the exact
//! proposal with the model's change around the edit) and the whole-shape model mode in the
//! same run, the time to the first preview, the optimisation's time and steps, the final
//! decode and composite's time, Apply to final mesh, components and the geometry measures of
//! DESIGN §7; medians over `--reps` runs. With `--xt N`, also the x_t
//! study of DESIGN §4 on N validation benches of `../shared/data`: forward noising against
//! DDIM inversion, by reconstruction IoU and by preservation outside a delete.
//!
//! `cargo bench -p cns-edit-engine --bench edit -- [--model DIR] [--reps R] [--steps S]
//! [--preview-every K] [--coarse-preview] [--plateau R] [--only OPERATOR] [--modes LIST]
//! [--res R] [--xt N]` (a plain `main`; `--modes composite,model,geometry`).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use candle_core::Device;
use cns_edit_engine::data::split::{DEFAULT_VALIDATION_FRACTION, is_validation};
use cns_edit_engine::edit::composite::{self, CompositeMode};
use cns_edit_engine::edit::{EditConfig, EditEngine, ShapeState, XtMethod};
use cns_edit_engine::geometry::import::{self, LoadedShape};
use cns_edit_engine::geometry::marching_cubes;
use cns_edit_engine::geometry::tsdf::TsdfParams;
use cns_edit_engine::geometry::{Volume, pipeline, primitives};
use cns_edit_engine::measure::region as regions;
use cns_edit_engine::model::ShapeModel;
use cns_edit_engine::ops::{Operation, Region};
use cns_edit_engine::{Error, Result};
use glam::Vec3;

fn arg<T: std::str::FromStr>(args: &[String], name: &str) -> Option<T> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok())
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        return f64::NAN;
    }
    v[v.len() / 2]
}

fn tsdf_of(shape: &LoadedShape, model: &ShapeModel, n: usize) -> Result<Volume> {
    let rep = &model.config.representation;
    let params = TsdfParams {
        truncation: rep.truncation,
        ..TsdfParams::with_resolution(n)
    };
    Ok(pipeline::shape_tsdf(shape, &params, &|_, _| {})?.volume)
}

fn boxed(min: [f32; 3], max: [f32; 3]) -> Region {
    Region::Box {
        min: Vec3::from(min),
        max: Vec3::from(max),
    }
}

/// The operators as the tests and the README run them, with their measure.
fn cases() -> Vec<(&'static str, Operation)> {
    let leg = boxed([-0.9, -0.55, -0.35], [-0.7, -0.08, -0.15]);
    let pivot = Vec3::new(-0.8, -0.08, -0.25);
    vec![
        (
            "delete",
            Operation::Delete {
                region: boxed([-1.0, -0.6, -0.4], [-0.6, 0.6, 0.4]),
            },
        ),
        (
            "copy",
            Operation::Copy {
                region: leg.clone(),
                displacement: Vec3::new(0.5, 0.0, 0.0),
            },
        ),
        (
            "resize",
            Operation::Resize {
                region: leg.clone(),
                anchor: pivot,
                axis: Vec3::Y,
                factor: 1.5,
            },
        ),
        (
            "rotate",
            Operation::Rotate {
                region: leg.clone(),
                pivot,
                axis: Vec3::Z,
                angle_degrees: 30.0,
            },
        ),
        (
            "cut_paste",
            Operation::CutPaste {
                region: leg,
                displacement: Vec3::new(0.5, 0.0, 0.0),
            },
        ),
        (
            "drag",
            Operation::Drag {
                handle: Vec3::new(0.8, 0.45, 0.28),
                target: Vec3::new(0.8, 0.7, 0.28),
            },
        ),
    ]
}

/// The operator's geometric measure on the edited shape (the tests' criteria).
fn measure(
    op: &Operation,
    start: &ShapeState,
    edited: &ShapeState,
    drag_points: &[Vec3],
    cell: f32,
) -> String {
    let (a, b) = (&start.volume, &edited.volume);
    match op {
        Operation::Delete { region } => {
            let before = regions::occupied_in(a, region) as f64;
            let after = regions::occupied_in(b, region) as f64;
            format!(
                "removed {:.0}% (>= 80), IoU outside {:.3} (>= 0.9)",
                100.0 * (1.0 - after / before.max(1.0)),
                regions::iou_outside(b, a, region)
            )
        }
        Operation::Copy { displacement, .. } => {
            let target = boxed([-0.4, -0.55, -0.35], [-0.2, -0.08, -0.15]);
            format!(
                "target IoU {:.3} (>= 0.5)",
                regions::iou_shifted(b, &target, a, *displacement)
            )
        }
        Operation::CutPaste {
            region,
            displacement,
        } => {
            let target = boxed([-0.4, -0.55, -0.35], [-0.2, -0.08, -0.15]);
            let before = regions::occupied_in(a, region) as f64;
            let after = regions::occupied_in(b, region) as f64;
            format!(
                "target IoU {:.3}, source removed {:.0}%",
                regions::iou_shifted(b, &target, a, *displacement),
                100.0 * (1.0 - after / before.max(1.0))
            )
        }
        Operation::Resize { region, factor, .. } => {
            let grown = boxed([-0.9, -0.95, -0.35], [-0.7, -0.08, -0.15]);
            let before = regions::extent_along(a, region, Vec3::Y).unwrap_or(0.0);
            let after = regions::extent_along(b, &grown, Vec3::Y).unwrap_or(0.0);
            format!(
                "extent ratio {:.3} (asked {factor}, +-20%)",
                after / before.max(1e-6)
            )
        }
        Operation::Rotate {
            region,
            angle_degrees,
            ..
        } => {
            let around = boxed([-1.0, -0.6, -0.35], [-0.4, -0.08, -0.15]);
            let turned = match (
                regions::principal_axis(a, region),
                regions::principal_axis(b, &around),
            ) {
                (Some((_, u)), Some((_, v))) => regions::line_angle_degrees(u, v),
                _ => f32::NAN,
            };
            format!("axis turned {turned:.1} deg (asked {angle_degrees}, +-15)")
        }
        Operation::Drag { target, .. } => {
            let d = drag_points
                .first()
                .map_or(f32::NAN, |p| p.distance(*target));
            format!(
                "tracked point {:.2} F cells from the target (<= 1)",
                d / cell
            )
        }
    }
}

fn main() -> Result<()> {
    cns_edit_engine::allocator::tune();
    cns_edit_engine::threads::configure();
    // On a rayon worker, as the editor's engine thread runs its jobs and the CLI its command.
    cns_edit_engine::threads::on_pool(run)
}

fn run() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let model_dir: PathBuf =
        arg(&args, "--model").unwrap_or_else(|| root.join("assets/models/bench"));
    let reps: usize = arg(&args, "--reps").unwrap_or(3);
    let model = ShapeModel::load(&model_dir, &Device::Cpu)?;
    let mut config = EditConfig::default();
    if let Some(s) = arg(&args, "--steps") {
        config.cns.max_steps = s;
    }
    if let Some(r) = arg(&args, "--plateau") {
        config.cns.plateau_ratio = r;
    }
    if let Some(k) = arg(&args, "--preview-every") {
        config.preview_every = k;
    }
    config.preview_detail = !args.iter().any(|a| a == "--coarse-preview");
    let xt: usize = arg(&args, "--xt").unwrap_or(0);
    let res: usize = arg(&args, "--res").unwrap_or(composite::DEFAULT_RESOLUTION);
    composite::check_resolution(res, "--res")?;
    let modes: Vec<CompositeMode> = arg::<String>(&args, "--modes")
        .unwrap_or_else(|| "composite,model".into())
        .split(',')
        .map(CompositeMode::parse)
        .collect::<Result<_>>()?;
    println!(
        "model {}, document {res}^3, {:?}",
        model_dir.display(),
        config
    );

    let tsdf = tsdf_of(&LoadedShape::Mesh(primitives::demo_bench()), &model, res)?;
    let mut engine = EditEngine::new(model, config.clone())?;
    let load_start = Instant::now();
    let shape = engine.from_volume(&tsdf, &mut |_, _| Ok(()))?;
    println!(
        "load (encode + {} refinement steps + decode): {:.2} s; the model's reconstruction IoU \
         {:.3} (the document shows the input itself)",
        config.refine_steps,
        load_start.elapsed().as_secs_f32(),
        cns_edit_engine::measure::iou(&shape.model_volume.resampled(res), &tsdf)
    );
    let cell = engine.grid().feature_cell_size();
    println!(
        "\n| operator | mode | first preview (s) | optimisation (s) | steps | decode + composite (s) | Apply to final mesh (s) | components in / proposal / out | model share | measure (last run) |"
    );
    println!("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |");
    let only: Option<String> = arg(&args, "--only");
    for (name, op) in cases() {
        if only.as_deref().is_some_and(|o| o != name) {
            continue;
        }
        for &mode in &modes {
            let mut mode_config = config.clone();
            mode_config.composite.mode = mode;
            engine.set_config(mode_config);
            let (mut first, mut opt, mut steps, mut dec, mut total) =
                (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
            let mut last = String::new();
            let mut report = None;
            for _ in 0..reps {
                let start = Instant::now();
                let (edited, outcome) =
                    engine
                        .apply_detailed(&shape, std::slice::from_ref(&op), None, &mut |_| Ok(()))?;
                // Apply to the final mesh: the surface the viewport and export use.
                let mesh = marching_cubes::extract(&edited.volume, 0.0);
                total.push(start.elapsed().as_secs_f64());
                std::hint::black_box(mesh);
                first.push(
                    outcome
                        .first_preview
                        .map_or(f64::NAN, |d: Duration| d.as_secs_f64()),
                );
                opt.push(outcome.optimize_time.as_secs_f64());
                steps.push(outcome.steps as f64);
                dec.push(outcome.decode_time.as_secs_f64());
                last = measure(&op, &shape, &edited, &outcome.drag_points, cell);
                report = Some(outcome.composite);
            }
            let c = report.unwrap_or_default();
            println!(
                "| {name} | {} | {:.2} | {:.2} | {:.0} | {:.2} | {:.2} | {} / {} / {} | {:.2} | {last} |",
                mode.name(),
                median(first),
                median(opt),
                median(steps),
                median(dec),
                median(total),
                c.input_components,
                c.proposal_components,
                c.components,
                c.model_share
            );
        }
    }
    if xt > 0 {
        xt_study(&root, &model_dir, &config, xt)?;
    }
    Ok(())
}

/// Forward noising against DDIM inversion on `count` validation benches: reconstruction IoU
/// with the input TSDF (no edit), and after deleting the left end, the occupancy removed and
/// the IoU outside the region with the input (preservation).
fn xt_study(root: &Path, model_dir: &Path, config: &EditConfig, count: usize) -> Result<()> {
    let data = root.join("../shared/data/shapenet-bench");
    let mut ids: Vec<PathBuf> = std::fs::read_dir(&data)
        .map_err(|e| Error::io(&data, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_stem()
                .and_then(|s| s.to_str())
                .is_some_and(|id| is_validation(id, DEFAULT_VALIDATION_FRACTION))
        })
        .collect();
    ids.sort();
    ids.truncate(count);
    let region = boxed([-1.0, -1.0, -1.0], [-0.5, 1.0, 1.0]);
    println!(
        "\nx_t study on {} validation benches (delete x < -0.5)",
        ids.len()
    );
    println!(
        "| x_t | reconstruction IoU | delete: removed | delete: IoU outside vs input | delete: IoU outside vs reconstruction |"
    );
    println!("| --- | --- | --- | --- | --- |");
    for method in [XtMethod::ForwardNoise, XtMethod::DdimInversion] {
        let model = ShapeModel::load(model_dir, &Device::Cpu)?;
        let mut study = EditConfig {
            x_t_method: method,
            preview_every: 0,
            ..config.clone()
        };
        // The study is of the model's own decode.
        study.composite.mode = CompositeMode::Model;
        let engine = EditEngine::new(model, study)?;
        let (mut recon, mut removed, mut out_in, mut out_rec) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for path in &ids {
            let shape = import::load_shape(path)?;
            let n = engine.resolution();
            let tsdf = tsdf_of(&shape, engine.model(), n)?;
            let state = engine.from_volume(&tsdf, &mut |_, _| Ok(()))?;
            recon.push(cns_edit_engine::measure::iou(&state.model_volume, &tsdf));
            let op = Operation::Delete {
                region: region.clone(),
            };
            let (edited, _) = engine.apply_detailed(&state, &[op], None, &mut |_| Ok(()))?;
            let before = regions::occupied_in(&state.model_volume, &region) as f64;
            let after = regions::occupied_in(&edited.model_volume, &region) as f64;
            removed.push(1.0 - after / before.max(1.0));
            out_in.push(regions::iou_outside(&edited.model_volume, &tsdf, &region));
            out_rec.push(regions::iou_outside(
                &edited.model_volume,
                &state.model_volume,
                &region,
            ));
        }
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
        println!(
            "| {method:?} | {:.3} | {:.0}% | {:.3} | {:.3} |",
            mean(&recon),
            100.0 * mean(&removed),
            mean(&out_in),
            mean(&out_rec)
        );
    }
    Ok(())
}
