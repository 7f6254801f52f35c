//! `cns-edit encode` and `cns-edit decode`: a shape file to its latent (`.cnslatent`: the code
//! z and the partially noised x_t edits start from) and a latent back to a mesh. The shipped
//! default latents are made with `encode`.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use cns_edit_engine::edit::{EditConfig, EditEngine, LATENT_EXTENSION, ShapeLatent};
use cns_edit_engine::geometry::{atomic, export, marching_cubes};

use crate::cli::edit::{frame_name, in_frame, is_latent, load_input};

/// Arguments of `cns-edit encode`.
#[derive(Debug, Args)]
pub struct EncodeArgs {
    /// A mesh (.obj, .stl, .ply, .off) or voxel file (.binvox).
    pub input: PathBuf,
    /// The latent to write (.cnslatent).
    #[arg(long)]
    pub out: PathBuf,
    /// Also write the model's decode of the latent (its reconstruction of the shape) as a
    /// mesh here (.glb, .gltf, .obj, .stl), in the input's frame unless `--canonical`.
    #[arg(long)]
    pub mesh: Option<PathBuf>,
    /// Write `--mesh` in the canonical frame instead of the input's.
    #[arg(long)]
    pub canonical: bool,
    /// Model folder; default: the shipped bench model.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// z refinement steps (default: the edit engine's).
    #[arg(long)]
    pub refine_steps: Option<usize>,
    /// Overwrite existing files.
    #[arg(long)]
    pub force: bool,
    /// Resolution of the exact TSDF saved in the latent (64-256).
    #[arg(long, default_value_t = cns_edit_engine::edit::composite::DEFAULT_RESOLUTION)]
    pub res: usize,
}

/// Arguments of `cns-edit decode`.
#[derive(Debug, Args)]
pub struct DecodeArgs {
    /// A saved latent (.cnslatent).
    pub input: PathBuf,
    /// The mesh to write (.glb, .gltf, .obj, .stl), in the frame of the file the latent was
    /// encoded from when it records one, else canonical.
    #[arg(long)]
    pub out: PathBuf,
    /// Write the canonical frame even when the latent records the input's.
    #[arg(long)]
    pub canonical: bool,
    /// Write the model's decode even when the latent carries the exact shape.
    #[arg(long)]
    pub model_decode: bool,
    /// Model folder; default: the shipped bench model.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Overwrite an existing file.
    #[arg(long)]
    pub force: bool,
}

fn engine(model: Option<&PathBuf>, refine_steps: Option<usize>) -> Result<EditEngine> {
    Ok(engine_with_fit(model, refine_steps)?.0)
}

/// The engine and what opened shapes are judged by (the model folder's prior and limits).
fn engine_with_fit(
    model: Option<&PathBuf>,
    refine_steps: Option<usize>,
) -> Result<(EditEngine, crate::engine_link::FitReference)> {
    let (dir, model) = crate::assets::load_model(model.map(PathBuf::as_path), "bench")?;
    let mut config = EditConfig::default();
    if let Some(steps) = refine_steps {
        config.refine_steps = steps;
    }
    let fit = crate::engine_link::FitReference::load(&dir);
    Ok((EditEngine::new(model, config)?, fit))
}

/// Runs `cns-edit encode`.
pub fn encode(args: &EncodeArgs) -> Result<()> {
    if is_latent(&args.input) {
        bail!("{} is already a latent", args.input.display());
    }
    if !is_latent(&args.out) {
        bail!(
            "{}: the latent's file name must end in .{LATENT_EXTENSION}",
            args.out.display()
        );
    }
    for path in std::iter::once(&args.out).chain(args.mesh.as_ref()) {
        if path.exists() && !args.force {
            bail!("{}: file exists (use --force to overwrite)", path.display());
        }
    }
    let (engine, fit) = engine_with_fit(args.model.as_ref(), args.refine_steps)?;
    let state = load_input(&engine, &args.input, args.res)?;
    let (measured, unfamiliar) = fit.judge(&state);
    println!(
        "model fit: reconstruction IoU {:.4}, code distance {}, denoising error {}, relative error {}",
        measured.recon_iou,
        measured
            .code_distance
            .map_or("-".into(), |d| format!("{d:.3}")),
        measured
            .denoising_error
            .map_or("-".into(), |e| format!("{e:.4}")),
        measured
            .relative_error
            .map_or("-".into(), |r| format!("{r:.4}"))
    );
    if let Some(why) = unfamiliar {
        println!("warning: the model does not know this shape well: {why}");
    }
    let latent_bytes = state.latent.encode(Some(&state.volume), &args.out)?;
    match &args.mesh {
        Some(mesh) => {
            let decoded = marching_cubes::extract(&state.model_volume, 0.0);
            let m = in_frame(&decoded, state.latent.frame, args.canonical);
            let mesh_bytes = export::encode_mesh(&m, mesh)?;
            if args.out.parent() == mesh.parent() {
                // Side by side: committed together (the old pair or the new, never a mix).
                atomic::write_pair(
                    [(&args.out, &latent_bytes), (mesh, &mesh_bytes)],
                    args.force,
                )?;
            } else {
                atomic::write_atomic(&args.out, args.force, |w| w.write_all(&latent_bytes))?;
                atomic::write_atomic(mesh, args.force, |w| w.write_all(&mesh_bytes))?;
            }
        }
        None => atomic::write_atomic(&args.out, args.force, |w| w.write_all(&latent_bytes))?,
    }
    println!(
        "{} -> {} (z: {} values, x_t at t = {})",
        args.input.display(),
        args.out.display(),
        state.latent.z.len(),
        state.latent.t
    );
    Ok(())
}

/// Runs `cns-edit decode`.
pub fn decode(args: &DecodeArgs) -> Result<()> {
    if args.out.exists() && !args.force {
        bail!(
            "{}: file exists (use --force to overwrite)",
            args.out.display()
        );
    }
    let (latent, exact) = ShapeLatent::load_shape(&args.input)?;
    let exact = exact.filter(|_| !args.model_decode);
    let what = if exact.is_some() {
        "the exact shape saved with the latent"
    } else {
        "the model's decode"
    };
    let engine = engine(args.model.as_ref(), None)?;
    let state = engine
        .from_latent_with(&latent, exact.map(std::sync::Arc::new), &mut |_, _| Ok(()))
        .with_context(|| format!("{}: decoding the latent failed", args.input.display()))?;
    let mesh = in_frame(&state.mesh, latent.frame, args.canonical);
    export::save_mesh(&mesh, &args.out, args.force)?;
    println!(
        "{} -> {} ({what}, {} frame)",
        args.input.display(),
        args.out.display(),
        frame_name(latent.frame, args.canonical)
    );
    Ok(())
}
