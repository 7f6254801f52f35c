//! `cns-edit edit`: apply an edit spec (JSON) to a mesh, voxel file or saved latent with the
//! shipped model, stream the optimisation on a progress bar (and optionally as preview
//! meshes), and write the result with its latent beside it so edits chain. The shape is held
//! as its exact TSDF at `--res` (default 128); `--mode` picks the result: the composite
//! (the exact proposal with the model's change around the edit), the proposal alone, or the
//! model's whole-shape decode.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use cns_edit_engine::cns::{CnsConfig, OptimizedVariables};
use cns_edit_engine::edit::composite::{self, CompositeMode};
use cns_edit_engine::edit::spec::{self, EditSpec};
use cns_edit_engine::edit::{EditConfig, EditEngine, LATENT_EXTENSION, ShapeLatent, ShapeState};
use cns_edit_engine::geometry::frame::CanonicalFrame;
use cns_edit_engine::geometry::{TriMesh, atomic, export, import, pipeline};

use crate::progress::Progress;

/// Arguments of `cns-edit edit`.
#[derive(Debug, Args)]
pub struct EditArgs {
    /// The shape: a mesh (.obj, .stl, .ply, .off), a voxel file (.binvox) or a saved latent
    /// (.cnslatent, e.g. an earlier edit's).
    #[arg(long)]
    pub input: PathBuf,
    /// The edit spec (JSON: one operation, a list, or {"operations": [..], "protect": ..}).
    #[arg(long)]
    pub spec: PathBuf,
    /// Output mesh (.glb, .gltf, .obj, .stl), in the input's frame (where the input file had
    /// the shape; see `--canonical`); the latent is written beside it with the extension
    /// .cnslatent and remembers that frame, so chained edits keep it.
    #[arg(long)]
    pub out: PathBuf,
    /// Folder for the streamed preview meshes (one per optimisation step).
    #[arg(long)]
    pub previews: Option<PathBuf>,
    /// Model folder (config.json + model.safetensors); default: the shipped bench model.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Overwrite existing output files.
    #[arg(long)]
    pub force: bool,
    /// Step budget of the optimisation (default 300).
    #[arg(long)]
    pub max_steps: Option<usize>,
    /// z refinement steps when encoding a mesh or voxel input.
    #[arg(long)]
    pub refine_steps: Option<usize>,
    /// Write the output (and previews) in the canonical frame the spec's coordinates use,
    /// instead of the input's.
    #[arg(long)]
    pub canonical: bool,
    /// What the optimisation moves: x_t near the edit (default) or the paper's code z.
    #[arg(long, value_enum, default_value_t = OptimizeArg::XT)]
    pub optimize: OptimizeArg,
    /// What the result is made of.
    #[arg(long, value_enum, default_value_t = ModeArg::Composite)]
    pub mode: ModeArg,
    /// Resolution of the shape's exact TSDF (64-256) for mesh and voxel inputs; a latent
    /// input keeps the one saved in it.
    #[arg(long, default_value_t = composite::DEFAULT_RESOLUTION)]
    pub res: usize,
}

/// What an edit's result is made of (`--mode`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ModeArg {
    /// The exact geometric proposal with the model's change blended in around the edit.
    Composite,
    /// The exact geometric proposal alone.
    Geometry,
    /// The model's decode of the whole shape (the paper's way).
    Model,
}

impl ModeArg {
    /// The engine's mode.
    pub fn mode(self) -> CompositeMode {
        match self {
            ModeArg::Composite => CompositeMode::Composite,
            ModeArg::Geometry => CompositeMode::Geometry,
            ModeArg::Model => CompositeMode::Model,
        }
    }
}

/// What the optimisation moves (`--optimize`; `eval` ablates it).
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum OptimizeArg {
    /// x_t near the edit, started from the operator applied to x_t (the default).
    XT,
    /// The code z only, from the unedited x_t (the paper).
    Z,
    /// z and x_t together, started from the operator applied to x_t.
    ZAndXT,
}

impl OptimizeArg {
    /// Sets the variables (and the x_t start that goes with them) in `cns`.
    pub fn apply(self, cns: &mut CnsConfig) {
        cns.variables = match self {
            OptimizeArg::XT => OptimizedVariables::Xt,
            OptimizeArg::Z => OptimizedVariables::Z,
            OptimizeArg::ZAndXT => OptimizedVariables::ZAndXt,
        };
    }

    /// The flag's value as written on the command line.
    pub fn name(self) -> &'static str {
        match self {
            OptimizeArg::XT => "xt",
            OptimizeArg::Z => "z",
            OptimizeArg::ZAndXT => "z-and-xt",
        }
    }
}

/// The latent file written beside an output mesh.
pub fn latent_path(out: &Path) -> PathBuf {
    out.with_extension(LATENT_EXTENSION)
}

/// True when `path` names a saved latent (`.cnslatent`).
pub fn is_latent(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case(LATENT_EXTENSION))
}

/// `cns-edit edit`.
pub fn edit(args: &EditArgs) -> Result<()> {
    // Everything that can be checked without the model, first.
    let ext = args
        .out
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    if !export::export_extensions().contains(&ext.as_str()) {
        bail!(
            "{}: unknown output format (supported: {})",
            args.out.display(),
            export::export_extensions().join(", ")
        );
    }
    let latent_out = latent_path(&args.out);
    for path in [&args.out, &latent_out] {
        if path.is_dir() {
            bail!("{}: a folder is in the way of the output", path.display());
        }
        if path.exists() && !args.force {
            bail!("{}: file exists (use --force to overwrite)", path.display());
        }
    }
    atomic::check_writable(args.out.parent().unwrap_or(Path::new(".")))
        .context("the output folder is not writable")?;
    composite::check_resolution(args.res, "--res")?;
    let spec: EditSpec = spec::load(&args.spec)?;
    let (_, model) = crate::assets::load_model(args.model.as_deref(), "bench")?;
    let mut config = EditConfig::default();
    if let Some(steps) = args.max_steps {
        config.cns.max_steps = steps;
    }
    if let Some(steps) = args.refine_steps {
        config.refine_steps = steps;
    }
    args.optimize.apply(&mut config.cns);
    config.composite.mode = args.mode.mode();
    config.preview_every = usize::from(args.previews.is_some());
    let engine = EditEngine::new(model, config)?;
    // The grid-dependent checks, still before any work on the shape.
    engine
        .validate(&spec.operations)
        .with_context(|| format!("{}: bad edit spec", args.spec.display()))?;
    if let Some(region) = &spec.protect
        && region.feature_cells(engine.grid()).is_empty()
    {
        bail!(
            "{}: field `protect`: the region is empty or outside the grid",
            args.spec.display()
        );
    }
    if let Some(dir) = &args.previews {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create the previews folder", dir.display()))?;
        atomic::check_writable(dir).context("the previews folder is not writable")?;
    }

    let start = Instant::now();
    let shape = load_input(&engine, &args.input, args.res)?;
    let loaded_secs = start.elapsed().as_secs_f32();

    let progress = Progress::new("edit");
    let mut preview_error = None;
    let names: Vec<&str> = spec.operations.iter().map(|op| op.name()).collect();
    let result = engine.apply_symmetric(
        &shape,
        &spec.operations,
        spec.protect.as_ref(),
        spec.symmetry,
        &mut |p| {
            progress.set(
                &format!("step {}/{} loss {:.4}", p.step, p.max_steps, p.loss),
                p.step as f32 / p.max_steps as f32,
            );
            if let (Some(dir), Some(mesh)) = (&args.previews, &p.preview)
                && preview_error.is_none()
                && !mesh.is_empty()
            {
                let path = dir.join(format!("step_{:03}.{ext}", p.step));
                let mesh = in_frame(mesh, shape.latent.frame, args.canonical);
                if let Err(e) = export::save_mesh(&mesh, &path, args.force) {
                    // Stop at once: the previews were asked for.
                    preview_error = Some(e);
                    return Err(cns_edit_engine::Error::Cancelled);
                }
            }
            Ok(())
        },
    );
    progress.finish();
    if let Some(e) = preview_error {
        return Err(e).context("writing a preview mesh (the edit was stopped)");
    }
    let (edited, outcome) = result?;
    if edited.mesh.is_empty() {
        bail!("the edited shape has an empty surface (nothing left to write)");
    }
    let out_mesh = in_frame(&edited.mesh, edited.latent.frame, args.canonical);
    // The mesh and its latent are committed together (the old pair or the new, never a mix).
    let mesh_bytes = export::encode_mesh(&out_mesh, &args.out)?;
    let latent_bytes = edited.latent.encode(Some(&edited.volume), &latent_out)?;
    atomic::write_pair(
        [(&latent_out, &latent_bytes), (&args.out, &mesh_bytes)],
        args.force,
    )?;
    let first = outcome.losses.first().copied().unwrap_or(0.0);
    let last = outcome.losses.last().copied().unwrap_or(0.0);
    println!(
        "edit [{}]: {} steps ({:?}), loss {first:.4} -> {last:.4}; load {loaded_secs:.2} s, \
         first preview {}, optimisation {:.2} s, decode {:.2} s",
        names.join(", "),
        outcome.steps,
        outcome.stop,
        outcome
            .first_preview
            .map(|d| format!("{:.2} s", d.as_secs_f32()))
            .unwrap_or_else(|| "none".into()),
        outcome.optimize_time.as_secs_f32(),
        outcome.decode_time.as_secs_f32()
    );
    for (i, p) in outcome.drag_points.iter().enumerate() {
        println!("drag {}: tracked point ended at {:?}", i + 1, p.to_array());
    }
    let c = &outcome.composite;
    println!(
        "{} at {}^3: model share {:.2}, components {} (input {}, proposal {}), {} cells \
         flipped against the proposal, mean change {:.5} over {} zone cells",
        c.mode.name(),
        edited.volume.n,
        c.model_share,
        c.components,
        c.input_components,
        c.proposal_components,
        c.flipped_cells,
        c.mean_change,
        c.zone_cells
    );
    let stats = out_mesh.stats();
    println!(
        "wrote {} ({} frame; {} vertices, {} triangles, watertight: {}) and {}",
        args.out.display(),
        frame_name(edited.latent.frame, args.canonical),
        stats.vertices,
        stats.triangles,
        stats.watertight,
        latent_out.display()
    );
    Ok(())
}

/// `mesh` (canonical frame) moved into `frame` (the input's), unless `canonical` or the frame
/// is unknown.
pub fn in_frame(mesh: &TriMesh, frame: Option<CanonicalFrame>, canonical: bool) -> TriMesh {
    match (frame, canonical) {
        (Some(frame), false) => frame.mesh_to_input(mesh),
        _ => mesh.clone(),
    }
}

/// Which frame [`in_frame`] writes in, for messages.
pub fn frame_name(frame: Option<CanonicalFrame>, canonical: bool) -> &'static str {
    match (frame, canonical) {
        (Some(_), false) => "input",
        _ => "canonical",
    }
}

/// A mesh or voxel file through the geometry pipeline at `res`^3 (the document's exact
/// TSDF; the latent remembers the file's frame), then encoded; or a saved latent, with the
/// exact TSDF saved in it when it has one.
pub fn load_input(engine: &EditEngine, input: &Path, res: usize) -> Result<ShapeState> {
    if is_latent(input) {
        let (latent, exact) = ShapeLatent::load_shape(input)?;
        return engine
            .from_latent_with(&latent, exact.map(std::sync::Arc::new), &mut |_, _| Ok(()))
            .with_context(|| format!("{}: decoding the latent failed", input.display()));
    }
    composite::check_resolution(res, "--res")?;
    let shape = import::load_shape(input)?;
    let params = engine.model().config.representation.tsdf_params(res);
    let progress = Progress::new("load");
    let tsdf = pipeline::shape_tsdf(&shape, &params, &|stage, f| progress.set(stage, f * 0.5))
        .with_context(|| format!("{}: building the TSDF failed", input.display()))?;
    let mut state = engine
        .from_volume(&tsdf.volume, &mut |done, total| {
            progress.set("encoding", 0.5 + 0.5 * done as f32 / total.max(1) as f32);
            Ok(())
        })
        .with_context(|| format!("{}: encoding the shape failed", input.display()))?;
    progress.finish();
    state.latent.frame = Some(tsdf.frame);
    Ok(state)
}
